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


@pytest.mark.parametrize("path", MODELS, ids=lambda p: p.name)
def test_fixture_model_has_no_validator_error(path):
    osimlite.read_model(path)                       # osimlite evaluates it
    findings = validate_paths([str(path)])
    errors = [f"{f.line}: {f.rule} {f.message}" for f in findings if f.severity == "error"]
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
