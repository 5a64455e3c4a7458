"""Every command line on unusable input: exit 2 and one clear ``error:`` line, never a traceback;
outputs never over an input; an interrupted run leaves no half-written output.

The exit-code convention (0 done, 1 ran but failed, 2 unusable input, 130 interrupted) is in
``osimlite/cli.py`` and docs/architecture.md. An unreadable file is made with ``chmod 000``;
as root (who may read it anyway) the refusal is emulated by making ``Path.open`` raise
``PermissionError`` for that one file, which is what every reader goes through.
"""
from __future__ import annotations

import json
import os
import pathlib
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
FIX = REPO / "fixtures" / "validate"
DEMO = REPO / "osimlite" / "demo"

CLIS = ("ik", "refine", "validate", "report")


def _main(cli: str):
    if cli == "ik":
        from osimlite.ik.__main__ import main
    elif cli == "refine":
        from osimlite.refine.__main__ import main
    elif cli == "validate":
        from osimlite.validate.__main__ import main
    else:
        from osimlite.report.__main__ import main
    return main


@pytest.fixture
def work(tmp_path, monkeypatch):
    """A folder with a valid IK setup (+ model, trial), a refine setup and a report manifest."""
    for f in ("minimal.osim", "trial.trc", "ik_setup.xml"):
        shutil.copy(FIX / f, tmp_path / f)
    for f in DEMO.iterdir():
        if f.is_file():
            shutil.copy(f, tmp_path / f.name)
    (tmp_path / "manifest.json").write_text(json.dumps({
        "title": "t", "subjects": [{"id": "S", "root": ".", "models": {"m": "minimal.osim"},
                                    "trials": [{"name": "trial", "condition": "C", "setup": "ik_setup.xml"}]}]}))
    monkeypatch.chdir(tmp_path)
    return tmp_path


GOOD_INPUT = {"ik": "ik_setup.xml", "refine": "demo_refine_setup.xml", "validate": "ik_setup.xml",
              "report": "manifest.json"}


def argv(cli: str, path: str) -> list[str]:
    """The command line that reads ``path`` as the tool's main input."""
    if cli == "validate":
        return ["--no-config", "--setup", path]
    if cli == "report":
        return [path, "-o", "out.html", "-q", "--no-cache", "--jobs", "1"]
    return [path, "-q"]


def run(cli, args, capsys):
    code = _main(cli)(args)
    out = capsys.readouterr()
    return code, out.out, out.err


def one_error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith(("warning:", "note:"))]
    assert len(lines) == 1, err
    assert "error" in lines[0] and "Traceback" not in err and "internal error" not in err, err
    return lines[0]


def unreadable(path: Path, monkeypatch) -> None:
    path.chmod(0)
    if os.geteuid() != 0:
        return
    target = path.resolve()
    real_open = pathlib.Path.open

    def guarded(self, *a, **k):
        if self.resolve() == target:
            raise PermissionError(13, "Permission denied", str(self))
        return real_open(self, *a, **k)
    monkeypatch.setattr(pathlib.Path, "open", guarded)


def corrupt(cli: str, work: Path) -> Path:
    """The tool's main input, truncated in the middle."""
    p = work / f"corrupt_{GOOD_INPUT[cli]}"
    text = (work / GOOD_INPUT[cli]).read_text()
    p.write_text(text[: len(text) // 2])
    return p


# ---------------------------------------------------------------- unusable input: exit 2, one line
@pytest.mark.parametrize("cli", CLIS)
def test_missing_file(cli, work, capsys):
    code, _, err = run(cli, argv(cli, "nope.xml"), capsys)
    assert code == 2
    assert "nope.xml" in one_error_line(err)


@pytest.mark.parametrize("cli", CLIS)
def test_directory_instead_of_a_file(cli, work, capsys):
    (work / "adir").mkdir()
    code, _, err = run(cli, argv(cli, "adir"), capsys)
    assert code == 2
    line = one_error_line(err)
    assert "adir" in line and "director" in line.lower(), line


@pytest.mark.parametrize("cli", CLIS)
def test_unreadable_file(cli, work, capsys, monkeypatch):
    p = work / GOOD_INPUT[cli]
    unreadable(p, monkeypatch)
    try:
        code, _, err = run(cli, argv(cli, p.name), capsys)
    finally:
        p.chmod(0o644)
    assert code == 2
    line = one_error_line(err)
    assert p.name in line and "ermission" in line, line


@pytest.mark.parametrize("cli", ("ik", "refine", "report"))
def test_corrupt_file(cli, work, capsys):
    p = corrupt(cli, work)
    code, _, err = run(cli, argv(cli, p.name), capsys)
    assert code == 2
    assert p.name in one_error_line(err)


def test_corrupt_file_validate_is_a_finding(work, capsys):
    """validate keeps its meaning: a corrupt file is what it reports (exit 1), with file:line."""
    p = corrupt("validate", work)
    code, out, err = run("validate", argv("validate", p.name), capsys)
    assert code == 1 and "Traceback" not in out + err
    assert f"{p.name}:" in out and "OSL102 error" in out, out


@pytest.mark.parametrize("cli", CLIS)
def test_corrupt_file_in_a_subprocess_prints_no_traceback(cli, work):
    p = corrupt(cli, work)
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.run([sys.executable, "-m", f"osimlite.{cli}", *argv(cli, p.name)], capture_output=True,
                          text=True, cwd=work, env=env, timeout=300)
    assert proc.returncode == (1 if cli == "validate" else 2), proc.stderr
    assert "Traceback" not in proc.stderr + proc.stdout, proc.stderr


@pytest.mark.parametrize("what", ["model", "trial"])
def test_ik_corrupt_model_or_trial_names_the_file(what, work, capsys):
    name = {"model": "minimal.osim", "trial": "trial.trc"}[what]
    text = (work / name).read_text()
    (work / name).write_text(text[: len(text) // 3])
    code, _, err = run("ik", ["ik_setup.xml", "-q"], capsys)
    assert code == 2 and name in one_error_line(err)


# ---------------------------------------------------------------- outputs never over an input
def _snapshot(work: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in work.iterdir() if p.is_file()}


@pytest.mark.parametrize("cli,args,victim", [
    ("ik", ["ik_setup.xml", "-q", "--output", "ik_setup.xml"], "ik_setup.xml"),
    ("ik", ["ik_setup.xml", "-q", "--output", "trial.trc"], "trial.trc"),
    ("ik", ["ik_setup.xml", "-q", "--output", "minimal.osim"], "minimal.osim"),
    ("refine", ["demo_refine_setup.xml", "-q", "--output", "demo_manual.osim"], "demo_manual.osim"),
    ("refine", ["demo_refine_setup.xml", "-q", "--report", "demo_refine_setup.xml"], "demo_refine_setup.xml"),
    ("refine", ["demo_refine_setup.xml", "-q", "--log", "demo_walk.trc"], "demo_walk.trc"),
    ("validate", ["--no-config", "--setup", "ik_setup.xml", "--format", "json", "--output", "ik_setup.xml"],
     "ik_setup.xml"),
    ("validate", ["--no-config", "--setup", "ik_setup.xml", "--output", "trial.trc"], "trial.trc"),
    ("report", ["manifest.json", "-q", "--no-cache", "-o", "manifest.json"], "manifest.json"),
    ("report", ["manifest.json", "-q", "--no-cache", "-o", "ik_setup.xml"], "ik_setup.xml"),
])
def test_output_over_an_input_is_refused(cli, args, victim, work, capsys):
    before = _snapshot(work)
    code, _, err = run(cli, args, capsys)
    assert code == 2
    line = one_error_line(err)
    assert "refusing" in line and victim in line, line
    after = _snapshot(work)
    assert after[victim] == before[victim]
    assert not [n for n in after if n.endswith(".tmp")]


# ---------------------------------------------------------------- interrupted runs
def _interrupt_on_call(monkeypatch, cls, name: str, n: int) -> None:
    real = getattr(cls, name)
    calls = {"n": 0}

    def wrapped(self, *a, **k):
        calls["n"] += 1
        if calls["n"] >= n:
            raise KeyboardInterrupt
        return real(self, *a, **k)
    monkeypatch.setattr(cls, name, wrapped)


def test_interrupted_ik_leaves_no_output(work, capsys, monkeypatch):
    from osimlite.ik.solver import BatchSolver
    name = "normal_equations" if hasattr(BatchSolver, "normal_equations") else "solve"
    _interrupt_on_call(monkeypatch, BatchSolver, name, 3)         # in the middle of the solve
    before = set(_snapshot(work))
    code, _, err = run("ik", ["ik_setup.xml", "-q", "--output", "out/motion.mot", "--results-dir", "out"], capsys)
    assert code == 130 and "interrupted" in one_error_line(err)
    assert set(_snapshot(work)) == before
    assert not (work / "out").exists() or not any((work / "out").iterdir())


def test_interrupted_refinement_leaves_no_output(work, capsys, monkeypatch):
    from osimlite.ik.solver import BatchSolver
    _interrupt_on_call(monkeypatch, BatchSolver, "solve", 3)      # after the first IK solves, in the search
    before = _snapshot(work)
    code, _, err = run("refine", ["demo_refine_setup.xml", "-q"], capsys)
    assert code == 130 and "interrupted" in one_error_line(err)
    after = _snapshot(work)
    assert after == before, sorted(set(after) - set(before))


def test_interrupt_while_writing_keeps_the_old_file(tmp_path):
    from osimlite.fileio import atomic_write
    p = tmp_path / "out.mot"
    p.write_text("old")
    with pytest.raises(KeyboardInterrupt):
        with atomic_write(p) as fh:
            fh.write("half of the new")
            raise KeyboardInterrupt
    assert p.read_text() == "old"
    assert [q.name for q in tmp_path.iterdir()] == ["out.mot"]


def test_exit_code_convention_is_documented():
    doc = (REPO / "docs" / "architecture.md").read_text()
    assert "Exit status" in doc
    for code in ("**0**", "**1**", "**2**", "**130**"):
        assert code in doc
