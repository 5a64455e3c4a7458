"""IK against OpenSim 4.6's own results.

For every trial in ../shared/data with an OpenSim reference:
* the per-frame objective (OpenSim's J, §6.4) of our solution is ≤ the objective of
  OpenSim's default-accuracy solution + 1e-9 (we solve to the optimum, OpenSim stops early);
* our coordinates are within 0.01° (rotations) / 0.01 mm (translations) of OpenSim run
  at accuracy 1e-8 (stored references, or produced by the oracle when OpenSim is installed);
* the errors OpenSim reports for its own solution are what our error definitions give at
  OpenSim's coordinates (to the 1e-8 print precision).
"""
from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest

import osimlite
from osimlite.formats.storage import read_mot
from osimlite.ik.solver import BatchSolver
from osimlite.ik.problem import build_problem
from osimlite.ik.tool import run_ik_setup, setup_tasks
from osimlite.ik.setup import read_ik_setup
from osimlite.model.model import ROTATIONAL, TRANSLATIONAL
from tests.conftest import SHARED, oracle
from tests.oracle_util import run_opensim_ik

DEG_TOL = 0.01       # degrees, rotational coordinates vs OpenSim at accuracy 1e-8
M_TOL = 1e-5         # metres, translational coordinates
J_TOL = 1e-9         # objective margin vs OpenSim at default accuracy


def reference_cases():
    """(id, setup, model, reference dir, 1e-8 reference dir or None) for every reference."""
    cases = []
    for sdir in sorted((SHARED / "price2019").glob("S*")) if SHARED.is_dir() else []:
        manifest = json.loads((sdir / "manifest.json").read_text())
        for role, info in manifest["models"].items():
            ref = sdir / "reference" / "opensim-4.6" / role
            ref8 = sdir / "reference" / "opensim-4.6-acc1e-8" / role
            for setup in sorted((sdir / "ik_setup").glob("*_IK_Settings.xml")):
                trial = setup.name.replace("_IK_Settings.xml", "")
                if (ref / f"{trial}_ik.mot").exists():
                    r8 = ref8 if (ref8 / f"{trial}_ik.mot").exists() else None
                    cases.append((f"{sdir.name}-{role}-{trial}", setup, sdir / info["file"], ref, r8))
    for setup, refdir in (("arm26/arm26_Setup_InverseKinematics.xml", "arm26/reference/opensim-4.6"),
                          ("gait2392_simbody/subject01_Setup_IK.xml", "gait2392_simbody/reference/opensim-4.6")):
        s = SHARED / "opensim-models" / setup
        if s.exists():
            st = read_ik_setup(s)
            cases.append((s.stem, s, st.resolve_path(st.model_file, "model_file"), SHARED / "opensim-models" / refdir,
                          None))
    return cases


CASES = reference_cases()


def load_reference(path: Path, model) -> np.ndarray:
    ref = read_mot(path)
    Q = ref[model.coordinate_names].to_numpy(float).copy()
    rot = model.motion_types() == ROTATIONAL
    Q[:, rot] = np.deg2rad(Q[:, rot])
    return ref["time"].to_numpy(float), Q


def solve_case(setup_path, model_path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return run_ik_setup(setup_path, model=model_path, write=False)


def objective_at(setup_path, model, Q):
    setup = read_ik_setup(setup_path)
    w, ct = setup_tasks(setup)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pr = build_problem(model, setup.resolve_path(setup.marker_file, "marker_file"), w, ct,
                           setup.effective_time_range)
    return BatchSolver(pr).objective(Q[:, pr.free], np.arange(len(Q))), pr


def assert_coordinates_close(model, Q, Qref, what):
    mt = model.motion_types()
    d = np.abs(Q - Qref)
    for i, name in enumerate(model.coordinate_names):
        if mt[i] == TRANSLATIONAL:
            assert d[:, i].max() <= M_TOL, f"{what}: {name} differs by {d[:, i].max() * 1000:.4f} mm (expected ≤ 0.01 mm)"
        else:
            deg = np.rad2deg(d[:, i].max())
            assert deg <= DEG_TOL, f"{what}: {name} differs by {deg:.4f}° (expected ≤ {DEG_TOL}°)"


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_ik_reaches_opensim_optimum(case):
    cid, setup, model_path, refdir, ref8 = case
    model = osimlite.read_model(model_path)
    res = solve_case(setup, model_path)
    name = read_ik_setup(setup).name
    t_ref, Q_ref = load_reference(refdir / f"{name}_ik.mot", model)
    np.testing.assert_array_equal(np.round(res.times, 8), np.round(t_ref, 8))
    J_os, _ = objective_at(setup, model, Q_ref)
    excess = res.objective - J_os
    assert excess.max() <= J_TOL, f"objective above OpenSim's by {excess.max():.3g} at frame {excess.argmax()}"
    # OpenSim's reported errors are our error definitions evaluated at OpenSim's pose
    errs = read_mot(refdir / f"{name}_ik_marker_errors.sto")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        st = read_ik_setup(setup)
        pr = build_problem(model, st.resolve_path(st.marker_file, "marker_file"), st.marker_weights(),
                           time_range=st.effective_time_range)
    X = model.kinematics.marker_positions(Q_ref, pr.marker_index)
    e2 = np.nan_to_num(((X - pr.observed) ** 2).sum(axis=2))
    np.testing.assert_allclose(e2.sum(axis=1), errs["total_squared_error"], atol=1.5e-8)
    np.testing.assert_allclose(np.sqrt(e2.sum(axis=1) / len(pr.marker_names)), errs["marker_error_RMS"], atol=1.5e-8)
    np.testing.assert_allclose(np.sqrt(e2.max(axis=1)), errs["marker_error_max"], atol=1.5e-8)
    if ref8 is not None:
        _, Q8 = load_reference(ref8 / f"{name}_ik.mot", model)
        assert_coordinates_close(model, res.coordinates, Q8, cid)




def _oracle_cases():
    # one per distinct model and trial kind without a stored 1e-8 reference (keeps CI short)
    picked, seen = [], set()
    for c in CASES:
        if c[4] is None and str(c[2]) not in seen:
            seen.add(str(c[2]))
            picked.append(c)
    return picked


@oracle
@pytest.mark.parametrize("case", _oracle_cases(), ids=[c[0] for c in _oracle_cases()])
def test_ik_matches_oracle_at_tight_accuracy(case, tmp_path):
    cid, setup, model_path, refdir, _ = case
    name = read_ik_setup(setup).name
    mot = tmp_path / f"{name}_ik.mot"
    run_opensim_ik(setup, model_path, tmp_path, mot, accuracy=1e-8, cwd=Path(setup).parent)
    model = osimlite.read_model(model_path)
    res = solve_case(setup, model_path)
    _, Q8 = load_reference(mot, model)
    assert_coordinates_close(model, res.coordinates, Q8, cid)
