"""The ``osimlite`` command (``osimlite/__main__.py``): ``run`` dispatching on the setup's tool,
every command forwarded to its module, ``--version``, ``--help`` with an example per command,
and commands whose package is not installed (yet) failing with one line and exit 2."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from osimlite.__main__ import COMMANDS, TOOLS, main, tool_of

REPO = Path(__file__).resolve().parents[1]
FIX = REPO / "fixtures" / "validate"
DEMO = REPO / "osimlite" / "demo"


@pytest.fixture
def work(tmp_path, monkeypatch):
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


def test_version_and_help(capsys):
    from osimlite import __version__
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"osimlite {__version__}"
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    for name in COMMANDS:
        assert f"\n  {name} " in out and f"e.g. osimlite {name}" in out
    assert main([]) == 2                               # no command: the usage on stderr


def test_python_dash_m_osimlite_and_the_console_script():
    r = subprocess.run([sys.executable, "-m", "osimlite", "--version"], cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.startswith("osimlite ")
    text = (REPO / "pyproject.toml").read_text()
    assert '[project.scripts]\nosimlite = "osimlite.__main__:main"' in text


def test_unknown_command_suggests_the_close_one(capsys):
    assert main(["valdate", "x"]) == 2
    assert "unknown command 'valdate' (did you mean 'validate'?)" in capsys.readouterr().err


def test_a_command_whose_package_is_missing_is_one_line_and_exit_2(monkeypatch, capsys):
    monkeypatch.setitem(COMMANDS, "scale", ("osimlite.no_such_tool.__main__", "x", "osimlite scale x"))
    assert main(["scale", "setup.xml"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("osimlite: error: osimlite scale: this installation has no osimlite.no_such_tool package")
    assert "\n" not in err


def test_a_package_that_lands_later_works_without_an_edit(tmp_path, monkeypatch, capsys):
    """What happens when osimlite.scale / osimlite.analyze arrive: the table already names them."""
    pkg = tmp_path / "late_pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "__main__.py").write_text("def main(argv=None) -> int:\n    print('late', argv)\n    return 3\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(COMMANDS, "late", ("late_pkg.__main__", "x", "osimlite late x"))
    monkeypatch.setitem(TOOLS, "LateTool", "late")
    setup = tmp_path / "a.xml"
    setup.write_text('<OpenSimDocument Version="40000"><LateTool name="a"/></OpenSimDocument>')
    assert main(["late", "A", "B"]) == 3
    assert main(["run", str(setup), "-q"]) == 3
    assert capsys.readouterr().out.split("\n")[:2] == ["late ['A', 'B']", f"late ['{setup}', '-q']"]
    assert COMMANDS["scale"][0] == "osimlite.scale.__main__" and TOOLS["ScaleTool"] == "scale"
    assert COMMANDS["analyze"][0] == "osimlite.analyze.__main__"


def test_run_dispatches_on_the_tool_element(work):
    assert tool_of("ik_setup.xml")[0] == "ik"
    assert tool_of("demo_refine_setup.xml")[0] == "refine"
    assert tool_of("manifest.json")[0] == "report"
    scale = work / "s.xml"
    scale.write_text('<?xml version="1.0"?>\n<!-- <InverseKinematicsTool> -->\n<OpenSimDocument Version="40000">'
                     '<ScaleTool name="s"/></OpenSimDocument>')
    assert tool_of(str(scale))[0] == "scale"
    assert tool_of("minimal.osim") == (None, "<Model>")


def test_run_refuses_what_is_not_a_setup(work, capsys):
    assert main(["run", "minimal.osim"]) == 2
    err = capsys.readouterr().err
    assert "minimal.osim: expected a setup file whose tool element is one of <InverseKinematicsTool>" in err
    assert "got <Model>" in err
    assert main(["run", "nope.xml"]) == 2


def test_run_one_setup_of_each_tool_kind(work, capsys):
    """``osimlite run`` on an IK setup, a refinement setup, a report manifest and, when the
    package exists on this branch, a ScaleTool setup."""
    assert main(["run", "ik_setup.xml", "-q"]) == 0
    assert (work / "trial_ik.mot").is_file()
    assert main(["run", "demo_refine_setup.xml", "-q"]) == 0
    assert (work / "demo_refined.osim").is_file()
    assert main(["run", "manifest.json", "-o", "r.html", "--jobs", "1", "-q"]) == 0
    assert (work / "r.html").is_file()
    import importlib.util
    from tests.conftest import SHARED
    case = SHARED / "opensim-scale" / "gait2392_subject01"
    if importlib.util.find_spec("osimlite.scale") is None:
        assert main(["run", str(_scale_setup(work))]) == 2            # not on this branch: one error line
        assert "no osimlite.scale package" in capsys.readouterr().err
    elif case.is_dir():                                               # the shared ScaleTool case
        d = work / "scale_case"
        shutil.copytree(case, d, ignore=shutil.ignore_patterns("reference"))
        s = d / "scale_setup.xml"
        s.write_text(s.read_text().replace("reference/opensim-4.6/", "out/"))
        assert tool_of(str(s))[0] == "scale"
        assert main(["run", str(s), "-q"]) == 0
        assert (d / "out" / "scaled_placed.osim").is_file()


def _scale_setup(work: Path) -> Path:
    p = work / "scale.xml"
    p.write_text('<OpenSimDocument Version="40000"><ScaleTool name="s"/></OpenSimDocument>')
    return p


@pytest.mark.parametrize("command", [c for c in COMMANDS if c != "run"])
def test_every_command_is_forwarded(command, capsys):
    assert main([command, "--help"]) == 0
    assert "usage:" in capsys.readouterr().out
