"""opensim-core's testScale cases built in code (``Applications/Scale/tests/testScale.cpp``): "Scale
PhysicalOffsetFrames in models with atypical ownership trees" (cases 1, 2a–c, 4, 5) and "Scaling Joints
and Constraints" (EllipsoidJoint, CoordinateCouplerConstraint), each model built by OpenSim 4.6 as the
test builds it, printed, and scaled by OpenSim's ``Model::scale``; osimlite's ``scale_model`` of the
printed file must write every frame translation, marker and path-point location OpenSim writes
(1e-12 m) and put every body, marker and path point where OpenSim's scaled model has them.
"""
from __future__ import annotations

import warnings

import numpy as np
import pytest
from lxml import etree

from osimlite.errors import ModelError
from osimlite.formats.osim import model_to_bytes, read_model
from osimlite.scale.scaler import scale_model

from tests.conftest import oracle
from tests.oracle_util import run_opensim

BUILD = r"""
from opensim import Vec3, Transform
out = {out!r}
keep = []
def scaleset(names, f):
    ss = osim.ScaleSet()
    for n in names:
        sc = osim.Scale(); sc.setSegmentName(n); sc.setScaleFactors(Vec3(*f)); sc.setApply(True)
        ss.cloneAndAppend(sc)
    return ss
def finish(model, name, ss):
    keep.append(model)
    model.finalizeConnections()
    model.printToXML(f"{{out}}/{{name}}.osim")
    s = model.initSystem()
    model.scale(s, ss, False)
    model.printToXML(f"{{out}}/{{name}}_os.osim")
def body(m, name):
    b = osim.Body(name, 1, Vec3(0), osim.Inertia(0)); m.addBody(b); return b
U = (1.234,) * 3
m = osim.Model(); b = body(m, "body")                                   # case 1
m.addJoint(osim.PinJoint("pin", m.getGround(), Vec3(0), Vec3(0), b, Vec3(0, 1, 0), Vec3(0)))
finish(m, "case1", scaleset(["body"], U))
for i in range(3):                                                     # case 2 (a, b, c)
    m = osim.Model(); b = body(m, "body")
    pin = osim.PinJoint(); pin.setName("pin"); m.addJoint(pin)
    pof = osim.PhysicalOffsetFrame("pof", b, Transform(Vec3(0, 1, 0)))
    pof.updSocket("parent").setConnecteePath("/bodyset/body")
    if i == 0: pin.append_frames(pof)
    elif i == 1: pin.addComponent(pof)
    else: m.addComponent(pof)
    pin.updSocket("parent_frame").setConnecteePath("/ground")
    pin.updSocket("child_frame").setConnecteePath("/pof" if i == 2 else "/jointset/pin/pof")
    finish(m, "case2" + "abc"[i], scaleset(["body"], U))
m = osim.Model(); b = body(m, "body")                                   # case 4
free = osim.FreeJoint("free", m.getGround(), b); m.addJoint(free)
o1 = Vec3(0.3, 0.6, 0.9); o2 = Vec3(0.15, 0.3, 0.45); o3 = Vec3(0.1, 0.2, 0.3)
mk1 = osim.Marker("marker1", b, o1); b.addComponent(mk1)
pof2 = osim.PhysicalOffsetFrame("pof2", b, Transform(o2)); m.addComponent(pof2)
free.addComponent(osim.Marker("marker2", pof2, o2))
pof3a = osim.PhysicalOffsetFrame("pof3a", b, Transform(o3)); mk1.addComponent(pof3a)
pof3b = osim.PhysicalOffsetFrame("pof3b", pof3a, Transform(o3)); mk1.addComponent(pof3b)
mk1.addComponent(osim.Marker("marker3", pof3b, o3))
finish(m, "case4", scaleset(["body"], U))
m = osim.Model(); b = body(m, "body")                                   # case 5
m.addJoint(osim.FreeJoint("free", m.getGround(), b))
a1 = osim.PathActuator(); a1.setName("pathActuator1")
a1.addNewPathPoint("point1a", m.updGround(), Vec3(0)); a1.addNewPathPoint("point1b", b, Vec3(0.2, 0.4, 0.6))
b.addComponent(a1)
pof2 = osim.PhysicalOffsetFrame("pof2", b, Transform(Vec3(0.1, 0.2, 0.3))); a1.addComponent(pof2)
a2 = osim.PathActuator(); a2.setName("pathActuator2")
a2.addNewPathPoint("point2a", m.updGround(), Vec3(0)); a2.addNewPathPoint("point2b", pof2, Vec3(0.1, 0.2, 0.3))
a1.addComponent(a2)
finish(m, "case5", scaleset(["body"], U))
F = (1.1, 2.22, 3.333)
m = osim.Model(); b1 = body(m, "body1"); b2 = body(m, "body2")          # EllipsoidJoint
r = Vec3(0.123, 0.456, 0.789)
m.addJoint(osim.EllipsoidJoint("ellipsoid1", m.getGround(), b1, r))
m.addJoint(osim.EllipsoidJoint("ellipsoid2", b2, m.getGround(), r))
finish(m, "ellipsoid", scaleset(["body1", "body2"], F))
m = osim.Model(); b1 = body(m, "body1"); b2 = body(m, "body2")          # CoordinateCouplerConstraint
s1 = osim.SliderJoint("slider1", m.getGround(), b1); s1.updCoordinate().setName("indepCoord"); m.addJoint(s1)
s2 = osim.SliderJoint("slider2", b1, b2); s2.updCoordinate().setName("depCoord"); m.addJoint(s2)
c = osim.CoordinateCouplerConstraint(); c.setIndependentCoordinateNames(osim.ArrayStr("indepCoord", 1))
c.setDependentCoordinateName("depCoord"); c.setFunction(osim.LinearFunction(1.234, 5.678)); m.addConstraint(c)
keep.append(m); m.finalizeConnections(); m.printToXML(f"{{out}}/coupler.osim")
s = m.initSystem()
try:
    m.scale(s, scaleset(["body1", "body2"], F), False); refused = False
except Exception:
    refused = True
m.scale(s, scaleset(["body1"], (1.23456,) * 3), False); m.printToXML(f"{{out}}/coupler_os.osim")
print(json.dumps({{"nonuniform_coupler_refused": refused}}))
"""

CASES = {"case1": {"body": [1.234] * 3}, "case2a": {"body": [1.234] * 3}, "case2b": {"body": [1.234] * 3},
         "case2c": {"body": [1.234] * 3}, "case4": {"body": [1.234] * 3}, "case5": {"body": [1.234] * 3},
         "ellipsoid": {"body1": [1.1, 2.22, 3.333], "body2": [1.1, 2.22, 3.333]},
         "coupler": {"body1": [1.23456] * 3}}


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    out = tmp_path_factory.mktemp("testscale")
    info = run_opensim(BUILD.format(out=str(out)))
    return out, info


def _numbers(root) -> dict:
    """(tag, name, property) → numbers of every location, translation and radii in a document."""
    out = {}
    for el in root.iter():
        for prop in ("location", "translation", "radii_x_y_z", "scale_factor"):
            p = el.find(prop) if isinstance(el.tag, str) else None
            if p is not None and el.get("name") is not None:
                out[(el.tag, el.get("name"), prop)] = np.array(p.text.split(), float)
    return out


@oracle
@pytest.mark.parametrize("name", list(CASES))
def test_scaled_like_opensims_model_scale(built, name):
    out, _ = built
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ours = scale_model(read_model(out / f"{name}.osim"), CASES[name]).model
        theirs = read_model(out / f"{name}_os.osim")
    a, b = _numbers(etree.fromstring(model_to_bytes(ours))), _numbers(etree.parse(str(out / f"{name}_os.osim")).getroot())
    assert set(a) == set(b)
    for k in a:
        np.testing.assert_allclose(a[k], b[k], rtol=0, atol=1e-12, err_msg=str(k))
    q = ours.default_coordinates()
    np.testing.assert_allclose(ours.body_transforms(q), theirs.body_transforms(q), atol=1e-12)
    if ours.markers:
        np.testing.assert_allclose(ours.marker_positions(q), theirs.marker_positions(q), atol=1e-12)
    if ours.paths:
        np.testing.assert_allclose(ours.path_lengths(q), theirs.path_lengths(q), atol=1e-12)
    for j in ours.joints:
        if j.radii is not None:
            np.testing.assert_allclose(j.radii, theirs.joint(j.name).radii, atol=1e-15)


@oracle
def test_nonuniform_coupler_scaling_is_refused_as_opensim_refuses_it(built):
    out, info = built
    assert info["nonuniform_coupler_refused"]
    with pytest.raises(ModelError, match="non-uniform scaling of a coupler"):
        scale_model(read_model(out / "coupler.osim"), CASES["ellipsoid"])
