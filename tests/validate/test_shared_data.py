"""The validator calibrated on clean, real folders (issue 23): every folder of the shared OpenSim
data validates with no error and only the warnings a lab would act on, each counted here with
the reason it is right. Infos are not counted (they never fail a run, even with --strict).

What was noise before and is not a warning any more (docs/validate.md): the ``nColums`` header
key OpenSim 3.x wrote itself in the archived .sto files (OSL802 info, 45 per Price subject), the
gait2392 toes' inertia that violates the triangle inequality (OSL603 info: dynamics only, every
Price model carries it), a point mass (OSL602 info: the double pendulum's rods).
"""
from __future__ import annotations

from collections import Counter

import pytest

from osimlite.validate import run

# folder (relative to the shared data) -> {(rule, severity): count}, with the reason for each
EXPECTED_WARNINGS = {
    "price2019/S01": {},
    "price2019/S02": {},
    "lapre2017/A01": {},
    "opensim-models/arm26": {},
    "opensim-models/double_pendulum": {},
    # OutputReference/subject01_walk1_ik.mot, OpenSim's shipped output, has the nine ground-force
    # columns twice: a look-up by name reaches only the first, which a lab using the file must know;
    # subject01_Setup_Scale.xml's 'thigh' measurement scales patella_r and patella_l, bodies this model
    # does not have (OpenSim ignores them silently): stale entries to delete (OSL957, the Scale checks)
    "opensim-models/gait2392_simbody": {("OSL802", "warning"): 1, ("OSL957", "warning"): 2},
    "opensim-pipelines/gait10dof_walk": {},
    "opensim-pipelines/gait2354_walk": {},
    # model.osim's toes_r: a singular, rod-like inertia [0, 0, 9.0e-4] kg m^2 on a 0.19 kg body, a
    # modelling slip to fix before any dynamics (kinematics unaffected)
    "opensim-pipelines/leg39_swing": {("OSL602", "warning"): 1},
    "opensim-scale/gait2392_subject01": {("OSL957", "warning"): 2},   # the same setup's patella_r/l
}


@pytest.mark.parametrize("folder", sorted(EXPECTED_WARNINGS))
def test_clean_shared_folder_gives_only_the_warnings_a_lab_acts_on(shared, folder):
    report = run([str(shared / folder)])
    assert report.files
    errors = [f"{f.file}:{f.line}: {f.rule} {f.message}" for f in report.findings if f.severity == "error"]
    assert not errors, "\n".join(errors)
    got = Counter((f.rule, f.severity) for f in report.findings if f.severity == "warning")
    shown = "\n".join(f"{f.file}:{f.line}: {f.rule} {f.message}" for f in report.findings if f.severity == "warning")
    assert dict(got) == EXPECTED_WARNINGS[folder], shown


def test_every_shared_folder_is_counted(shared):
    """A new folder in the shared data must get its own expectation above."""
    have = {f"{p.parent.name}/{p.name}" for p in shared.glob("*/*") if p.is_dir()} - {"fk-reference"}
    have = {h for h in have if not h.startswith("fk-reference/")}
    assert have <= set(EXPECTED_WARNINGS), sorted(have - set(EXPECTED_WARNINGS))


def test_shared_setups_and_trials_together_have_no_errors(shared, capsys):
    """Every model and trial with every IK setup (the setups pull in their model and trial)."""
    models = sorted(shared.rglob("*.osim"))
    trials = sorted(shared.rglob("*.trc"))
    setups = sorted(p for p in shared.rglob("*.xml") if b"<InverseKinematicsTool" in p.read_bytes()[:4000])
    assert models and trials and setups
    findings = run([*map(str, models), *map(str, trials)], setups=[str(s) for s in setups]).findings
    errors = [f for f in findings if f.severity == "error"]
    assert not errors, "\n".join(f"{f.file}:{f.line}: {f.rule} {f.message}" for f in errors)
