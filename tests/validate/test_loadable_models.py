"""Models OpenSim 4.6 loads and osimlite evaluates must pass the validator: no error-level finding.

``fixtures/models/`` holds hand-written models of features osimlite reads (pre-3.0 documents,
30500..30507 ``<connectors>``, nameless 3.x joints, empty ``<function/>`` wrappers, multi-coordinate
TransformAxes, StationDefinedFrames, ScapulothoracicJoint, ...); each is checked against OpenSim's
forward kinematics at random poses in ``tests/model/test_kinematics.py`` (1e-9 m). The validator
once reported errors on six of them (found by ``benchmarks/sweep_models.py`` on opensim-core's
test models): a validator error there is a false alarm a CI job would fail on.
"""
from __future__ import annotations

import pytest

import osimlite
from osimlite.validate import validate_paths
from tests.conftest import FIXTURES, oracle
from tests.oracle_util import run_opensim

MODELS = sorted((FIXTURES / "models").glob("*.osim"))

# Loadable by OpenSim, but silently wrong, so an error by design (issue 23): every look-up of the
# name (an IK task, a coupler, a .mot column) reaches only the first of two coordinates called so.
EXPECTED_ERRORS = {"duplicate_coordinate_names.osim": {"OSL301"},
                   # translation3 names pelvis_tx with no function: OpenSim's Constant(0), pelvis_tx drives nothing
                   "legacy_20302.osim": {"OSL401"}}


@pytest.mark.parametrize("path", MODELS, ids=lambda p: p.name)
def test_fixture_model_has_no_validator_error(path):
    osimlite.read_model(path)                       # osimlite evaluates it
    findings = validate_paths([str(path)])
    expected = EXPECTED_ERRORS.get(path.name, set())
    assert {f.rule for f in findings if f.severity == "error"} == expected
    errors = [f"{f.line}: {f.rule} {f.message}" for f in findings if f.severity == "error" and f.rule not in expected]
    assert not errors, "\n".join(errors)


@oracle
def test_opensim_loads_every_fixture_model():
    """The premise of the test above, measured: OpenSim 4.6 loads and initialises each fixture."""
    out = run_opensim(f"""
res = {{}}
for f in {[str(p) for p in MODELS]!r}:
    try:
        m = osim.Model(f)
        m.initSystem()
        res[f] = "ok"
    except Exception as e:
        res[f] = str(e)[:300]
print(json.dumps(res))
""")
    bad = {k: v for k, v in out.items() if v != "ok"}
    assert not bad, bad


CCJ_COORDS = """<coordinates>
						<Coordinate name="hip_flexion">
							<default_value>0</default_value>
							<range>-1 2</range>
							<clamped>true</clamped>
						</Coordinate>
						<Coordinate name="hip_adduction"><range>-1 1</range></Coordinate>
						<Coordinate name="hip_rotation"><range>-1 1</range></Coordinate>
					</coordinates>
					<neutral_angle_x_z_y>0 0 0</neutral_angle_x_z_y>
					<length>0.05</length>"""


def _ccj_model(tmp_path):
    """The validator's minimal model with its hip a ConstantCurvatureJoint (an OpenSim 4.6 joint
    type, evaluated by osimlite/model/joints.py)."""
    text = (FIXTURES / "validate" / "minimal.osim").read_text()
    start, end = text.index('<PinJoint name="hip">'), text.index("</PinJoint>") + len("</PinJoint>")
    hip = text[start:end].replace("PinJoint", "ConstantCurvatureJoint")
    c0, c1 = hip.index("<coordinates>"), hip.index("</coordinates>") + len("</coordinates>")
    hip = hip[:c0] + CCJ_COORDS + hip[c1:]
    p = tmp_path / "ccj.osim"
    p.write_text(text[:start] + hip + text[end:])
    return p


def test_constant_curvature_joint_reads_and_validates(tmp_path):
    p = _ccj_model(tmp_path)
    model = osimlite.read_model(p)
    assert model.joint("hip").kind == "ConstantCurvatureJoint"
    assert len([c for c in model.coordinates if c.joint == "hip"]) == 3
    findings = validate_paths([str(p)])
    assert not [f for f in findings if f.severity == "error"], findings
    assert not [f for f in findings if f.rule == "OSL305"], findings
    # a joint type OpenSim does not know either is an error
    q = tmp_path / "mystery.osim"
    q.write_text(p.read_text().replace("ConstantCurvatureJoint", "MysteryJoint"))
    assert [f for f in validate_paths([str(q)]) if f.rule == "OSL305" and f.severity == "error"]
    with pytest.raises(osimlite.ReadError, match="MysteryJoint"):
        osimlite.read_model(q)                      # a clear refusal, not a traceback


@oracle
def test_opensim_loads_the_constant_curvature_model(tmp_path):
    p = _ccj_model(tmp_path)
    out = run_opensim(f"""
m = osim.Model({str(p)!r})
s = m.initSystem()
print(json.dumps({{"type": m.getJointSet().get("hip").getConcreteClassName(),
                   "n": m.getCoordinateSet().getSize()}}))
""")
    assert out == {"type": "ConstantCurvatureJoint", "n": 7}   # pelvis 3 + hip 3 + knee 1
