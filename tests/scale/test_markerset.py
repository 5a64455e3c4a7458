"""GenericModelMaker's marker set in memory (scale/markerset.py ``marker_set_model``): scaling it
writes, in one pass, the bytes that writing it first (``update_marker_set``, a re-read) and then
scaling write; written alone (``materialized``) it is ``update_marker_set``'s document; an unwritten
one is never saved silently."""
from __future__ import annotations

import warnings

import numpy as np
import pytest

from osimlite.errors import WriteError
from osimlite.formats.osim import model_to_bytes, read_model
from osimlite.scale.markerset import (MarkerSpec, marker_set_model, materialized, read_marker_set,
                                      update_marker_set)
from osimlite.scale.scaler import scale_model
from tests.conftest import SHARED, requires_shared

CASE = SHARED / "opensim-scale" / "gait2392_subject01"


@requires_shared
def test_one_pass_equals_write_then_scale():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        generic = read_model(CASE / "gait2392_thelen2003muscle.osim")
        specs = read_marker_set(CASE / "gait2392_Scale_MarkerSet.xml", generic)
        # one marker also on the model already (replaced), one at a -0.0 coordinate, one on ground
        specs.append(MarkerSpec("extra", "/bodyset/pelvis", np.array([-0.0, 0.1, 0.2])))
        specs.append(MarkerSpec("floor", "/ground", np.array([0.5, 0.0, -0.25]), fixed=True))
        rng = np.random.default_rng(4)
        factors = {b.name: rng.uniform(0.8, 1.25, 3) for b in generic.bodies}
        written = update_marker_set(generic, specs, "subject")
        pending = marker_set_model(generic, specs, "subject")
        assert [m.name for m in pending.markers] == [m.name for m in written.markers]
        for a, b in zip(pending.markers, written.markers):
            assert a.parent_frame == b.parent_frame and a.fixed == b.fixed
            np.testing.assert_array_equal(a.location, b.location)
        q = generic.default_coordinates()
        np.testing.assert_array_equal(pending.marker_positions(q), written.marker_positions(q))
        assert model_to_bytes(materialized(pending)) == model_to_bytes(written)
        for preserve in (False, True):
            one = scale_model(pending, factors, preserve, 80.0, name="subject").model
            two = scale_model(written, factors, preserve, 80.0, name="subject").model
            assert model_to_bytes(one) == model_to_bytes(two)


@requires_shared
def test_an_unwritten_marker_set_is_not_saved():
    generic = read_model(CASE / "gait2392_thelen2003muscle.osim")
    pending = marker_set_model(generic, read_marker_set(CASE / "gait2392_Scale_MarkerSet.xml", generic))
    with pytest.raises(WriteError, match="not written"):
        model_to_bytes(pending)
