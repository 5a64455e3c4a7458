"""Every model, trial and IK setup of the shared OpenSim data validates with no error-level finding."""
from __future__ import annotations

from collections import Counter

from osimlite.validate import validate_paths


def test_shared_data_has_no_errors(shared, capsys):
    models = sorted(shared.rglob("*.osim"))
    trials = sorted(shared.rglob("*.trc"))
    setups = sorted(p for p in shared.rglob("*.xml") if b"<InverseKinematicsTool" in p.read_bytes()[:4000])
    assert models and trials and setups
    findings = validate_paths([*map(str, models), *map(str, trials)], setups=[str(s) for s in setups])
    errors = [f for f in findings if f.severity == "error"]
    warnings = [f for f in findings if f.severity == "warning"]
    with capsys.disabled():
        print(f"\nshared data: {len(models)} models, {len(trials)} trials, {len(setups)} setups; "
              f"{len(warnings)} warning(s), {sum(f.severity == 'info' for f in findings)} info")
        for (rule, msg), n in Counter((f.rule, f.message) for f in warnings).items():
            print(f"  {rule} x{n}: {msg}")
    assert not errors, "\n".join(f"{f.file}:{f.line}: {f.rule} {f.message}" for f in errors)
