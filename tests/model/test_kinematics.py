"""Forward kinematics and Jacobians against OpenSim 4.6's own numbers.

Tolerances: 1e-9 m for positions against the stored references and the oracle (OpenSim's
round-off is ~1e-15 m; the margin covers libm differences), 1e-9 for rotation matrices;
Jacobians against central differences to 1e-6 relative (step 1e-6).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import osimlite
from tests.conftest import FIXTURES, SHARED, oracle, requires_shared
from tests.oracle_util import run_opensim

FK_INDEX = SHARED / "fk-reference" / "index.json"
FK_IDS = sorted(json.loads(FK_INDEX.read_text())) if FK_INDEX.exists() else []


def all_shared_models() -> list[Path]:
    return sorted(SHARED.rglob("*.osim")) if SHARED.is_dir() else []


def fixture_models() -> list[Path]:
    return sorted((FIXTURES / "models").glob("*.osim"))


@requires_shared
@pytest.mark.parametrize("fk_id", FK_IDS)
def test_fk_matches_opensim_reference(fk_id):
    info = json.loads(FK_INDEX.read_text())[fk_id]
    ref = np.load(SHARED / info["file"])
    model = osimlite.read_model(SHARED / info["model"])
    assert model.coordinate_names == list(ref["coord_names"])
    assert model.marker_names == list(ref["marker_names"])
    assert model.body_names == list(ref["body_names"])
    np.testing.assert_array_equal(model.motion_types(), ref["coord_motion_type"])
    np.testing.assert_allclose(model.default_coordinates(), ref["coord_default"], rtol=0, atol=0)
    assert [c.locked for c in model.coordinates] == list(ref["coord_locked"])
    assert [c.clamped for c in model.coordinates] == list(ref["coord_clamped"])
    np.testing.assert_array_equal([c.range for c in model.coordinates], ref["coord_range"])
    assert [m.parent_frame for m in model.markers] == list(ref["marker_parent_frame"])
    if len(model.markers):
        np.testing.assert_array_equal([m.location for m in model.markers], ref["marker_location_in_parent"])
    Q = ref["coord_values"]
    X = model.body_transforms(Q)
    np.testing.assert_allclose(X[..., :3, 3], ref["body_pos_ground"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(X[..., :3, :3], ref["body_R_ground"], rtol=0, atol=1e-9)
    if len(model.markers):
        P = model.marker_positions(Q)
        assert P.shape == ref["marker_pos_ground"].shape
        np.testing.assert_allclose(P, ref["marker_pos_ground"], rtol=0, atol=1e-9)


def random_poses(model, n, seed=0):
    rng = np.random.default_rng(seed)
    lo = np.array([max(c.range[0], -np.pi) for c in model.coordinates])
    hi = np.array([min(c.range[1], np.pi) for c in model.coordinates])
    lo, hi = np.minimum(lo, hi), np.maximum(lo, hi)
    Q = rng.uniform(lo, hi, size=(n, model.n_coordinates))
    # a few poses outside the range: OpenSim evaluates functions there too (extrapolation)
    Q[-2:] = model.default_coordinates() + rng.normal(0, 1.5, size=(2, model.n_coordinates))
    return Q


@pytest.mark.parametrize("path", fixture_models() + all_shared_models(), ids=lambda p: p.name)
def test_jacobian_matches_finite_differences(path):
    model = osimlite.read_model(path)
    if not model.markers:
        pytest.skip("no markers")
    Q = random_poses(model, 4, seed=1)
    J = model.marker_jacobian(Q)
    h = 1e-6
    for k in range(model.n_coordinates):
        dQ = np.zeros(model.n_coordinates)
        dQ[k] = h
        fd = (model.marker_positions(Q + dQ) - model.marker_positions(Q - dQ)) / (2 * h)
        np.testing.assert_allclose(J[..., k], fd, rtol=1e-6, atol=1e-8, err_msg=f"coordinate {model.coordinate_names[k]}")


def test_shapes_single_and_batched():
    model = osimlite.read_model(FIXTURES / "models" / "all_joints.osim")
    q = model.default_coordinates()
    assert model.marker_positions(q).shape == (len(model.markers), 3)
    assert model.marker_positions(q[None].repeat(5, 0)).shape == (5, len(model.markers), 3)
    assert model.body_transforms(q).shape == (len(model.bodies), 4, 4)
    assert model.marker_jacobian(q).shape == (len(model.markers), 3, model.n_coordinates)
    np.testing.assert_allclose(model.marker_positions(q[None])[0], model.marker_positions(q))


ORACLE_FK = """
import numpy as np
d = np.load(sys.argv[1] if len(sys.argv) > 1 else {npz!r})
m = osim.Model({model!r})
s = m.initSystem()
cs = m.getCoordinateSet()
names = [cs.get(i).getName() for i in range(cs.getSize())]
ms = m.getMarkerSet(); bs = m.getBodySet()
BB = [bs.get(k) for k in range(bs.getSize())]   # then the bodies in <components> lists
inset = {{b.getAbsolutePathString() for b in BB}}
BB += [osim.Body.safeDownCast(c) for c in m.getComponentsList()
       if c.getConcreteClassName() == "Body" and c.getAbsolutePathString() not in inset]
P, B, R = [], [], []
for i in range(cs.getSize()):  # OpenSim refuses setValue on a locked coordinate
    cs.get(i).setLocked(s, False)
for q in d["Q"]:
    for i in range(cs.getSize()):
        cs.get(i).setValue(s, float(q[i]), False)
    m.realizePosition(s)
    P.append([[ms.get(k).getLocationInGround(s).get(j) for j in range(3)] for k in range(ms.getSize())])
    Tb = [b.getTransformInGround(s) for b in BB]
    B.append([[t.p().get(j) for j in range(3)] for t in Tb])
    R.append([[[t.R().get(a, b) for b in range(3)] for a in range(3)] for t in Tb])
print(json.dumps({{"names": names, "P": P, "B": B, "R": R, "paths": [b.getAbsolutePathString() for b in BB]}}))
"""


@oracle
@pytest.mark.parametrize("path", fixture_models() + all_shared_models(), ids=lambda p: p.name)
def test_fk_matches_oracle_at_random_poses(path, tmp_path):
    """Unlocked, constraint-free FK: coordinates are set without enforcing constraints."""
    model = osimlite.read_model(path)
    Q = random_poses(model, 6, seed=7)
    np.savez(tmp_path / "q.npz", Q=Q)
    out = run_opensim(ORACLE_FK.format(npz=str(tmp_path / "q.npz"), model=str(path)), cwd=tmp_path)
    assert out["names"] == model.coordinate_names
    order = [out["paths"].index(b.path) for b in model.bodies]    # OpenSim's body order -> ours
    assert len(order) == len(out["paths"])
    Bo, Ro = np.array(out["B"])[:, order], np.array(out["R"])[:, order]
    X = model.body_transforms(Q)
    np.testing.assert_allclose(X[..., :3, 3], Bo, rtol=0, atol=1e-9)
    np.testing.assert_allclose(X[..., :3, :3], Ro, rtol=0, atol=1e-9)
    if model.markers:
        np.testing.assert_allclose(model.marker_positions(Q), np.array(out["P"]), rtol=0, atol=1e-9)


@oracle
def test_constant_curvature_joint_branches_and_clamp_match_oracle(tmp_path):
    """ConstantCurvatureJoint at the poses random ones miss: the default pose (the neck's straight
    branch, s = 0), either side of the branch switches s = 0.001 and s = 0.999 (s = |(R_FM's y
    axis)_xz|), and angles beyond the joint's ±(π/2 − 0.01) clamp (OpenSim clamps and warns)."""
    path = FIXTURES / "models" / "constant_curvature.osim"
    model = osimlite.read_model(path)
    names = model.coordinate_names
    base = model.default_coordinates()
    poses = [base.copy()]
    for nz in (0.000999, 0.001001, np.arcsin(0.999) - 0.001, np.arcsin(0.999) + 0.001):   # neck_z alone: s = |sin|
        q = base.copy()
        q[names.index("neck_z")] = -nz
        poses.append(q)
    for v in (1.5, 1.6, -2.0):   # at, and beyond, the joint's clamp (1.5608 rad)
        q = base.copy()
        q[names.index("neck_x")] = v
        q[names.index("lumbar_y")] = -v
        poses.append(q)
    Q = np.array(poses)
    np.savez(tmp_path / "q.npz", Q=Q)
    out = run_opensim(ORACLE_FK.format(npz=str(tmp_path / "q.npz"), model=str(path)), cwd=tmp_path)
    order = [out["paths"].index(b.path) for b in model.bodies]
    X = model.body_transforms(Q)
    np.testing.assert_allclose(X[..., :3, 3], np.array(out["B"])[:, order], rtol=0, atol=1e-12)
    np.testing.assert_allclose(X[..., :3, :3], np.array(out["R"])[:, order], rtol=0, atol=1e-12)
    np.testing.assert_allclose(model.marker_positions(Q), np.array(out["P"]), rtol=0, atol=1e-12)
