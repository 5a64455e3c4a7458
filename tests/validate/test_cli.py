"""The command line: exit codes, output formats, pyproject settings."""
from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
from lxml import etree

from osimlite.validate.__main__ import main

FIX = Path(__file__).resolve().parents[2] / "fixtures" / "validate"
MODEL = (FIX / "minimal.osim").read_text()
BAD_MASS = MODEL.replace("<mass>7</mass>", "<mass>-7</mass>")          # OSL601 error
WARN_ONLY = MODEL.replace("<length_units>meters</length_units>", "<length_units>millimeters</length_units>")  # OSL753


@pytest.fixture
def files(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)          # no pyproject.toml above tmp_path is assumed; use --no-config where needed
    (tmp_path / "good.osim").write_text(MODEL)
    (tmp_path / "bad.osim").write_text(BAD_MASS)
    (tmp_path / "warn.osim").write_text(WARN_ONLY)
    return tmp_path


def run(argv, capsys):
    code = main(argv)
    out = capsys.readouterr()
    return code, out.out, out.err


def test_exit_codes(files, capsys):
    assert run(["good.osim", "--no-config"], capsys)[0] == 0
    assert run(["bad.osim", "--no-config"], capsys)[0] == 1
    assert run(["warn.osim", "--no-config"], capsys)[0] == 0
    assert run(["warn.osim", "--strict", "--no-config"], capsys)[0] == 1
    code, _, err = run(["missing.osim", "--no-config"], capsys)
    assert code == 2 and "not found" in err
    assert run(["--no-config"], capsys)[0] == 2
    code, _, err = run(["good.osim", "--select", "OSL999", "--no-config"], capsys)
    assert code == 2 and "unknown rule" in err
    with pytest.raises(SystemExit) as e:
        main(["good.osim", "--format", "yaml"])
    assert e.value.code == 2


def test_text_output_names_file_line_element(files, capsys):
    code, out, _ = run(["bad.osim", "--no-config"], capsys)
    assert re.search(r"^bad\.osim:\d+: /bodyset/femur/mass: OSL601 error: .*expected a positive mass", out, re.M)
    assert "hint:" in out and "1 error(s)" in out


def test_json_schema(files, capsys):
    code, out, _ = run(["bad.osim", "warn.osim", "--format", "json", "--no-config"], capsys)
    data = json.loads(out)
    assert isinstance(data, list) and data
    for f in data:
        assert {"rule", "severity", "file", "line", "element", "message"} <= set(f)
        assert re.fullmatch(r"OSL\d{3}", f["rule"])
        assert f["severity"] in ("error", "warning", "info")
        assert isinstance(f["file"], str)
        assert f["line"] is None or isinstance(f["line"], int)
        assert f["element"] is None or isinstance(f["element"], str)
        assert isinstance(f["message"], str) and f["message"]
    assert {"OSL601", "OSL753"} <= {f["rule"] for f in data}


def test_junit_is_valid_xml(files, capsys, tmp_path):
    code, out, _ = run(["good.osim", "bad.osim", "--format", "junit", "--no-config"], capsys)
    root = etree.fromstring(out.encode())
    assert root.tag == "testsuites"
    suites = {s.get("name"): s for s in root.iter("testsuite")}
    assert {"good.osim", "bad.osim"} <= set(suites)
    assert suites["bad.osim"].get("failures") == "1" and suites["good.osim"].get("failures") == "0"
    fail = next(root.iter("failure"))
    assert "OSL601" in fail.getparent().get("name") and fail.get("type") == "error"
    assert int(root.get("tests")) >= 2 and root.get("failures") == "1"
    # --output writes the report to a file and a text summary to stdout
    code, out, _ = run(["bad.osim", "--format", "junit", "-o", "report.xml", "--no-config"], capsys)
    assert code == 1 and etree.parse(str(tmp_path / "report.xml")).getroot().tag == "testsuites"
    assert "OSL601" in out


def test_github_annotations(files, capsys):
    code, out, _ = run(["bad.osim", "warn.osim", "--format", "github", "--no-config"], capsys)
    lines = out.strip().splitlines()
    assert any(re.fullmatch(r"::error file=bad\.osim,line=\d+,title=OSL601 [^:]*::OSL601: .+", ln) for ln in lines)
    assert any(ln.startswith("::warning file=warn.osim,line=") for ln in lines)
    for ln in lines:
        assert re.match(r"^::(error|warning|notice) file=[^,]+(,line=\d+)?,title=[^:]+::.+$", ln), ln
        assert "\n" not in ln


def test_pyproject_settings(files, capsys):
    (files / "pyproject.toml").write_text('[tool.osimlite.validate]\nignore = ["OSL601"]\nformat = "json"\n'
                                          'strict = true\n')
    code, out, _ = run(["bad.osim"], capsys)
    assert code == 0 and json.loads(out) == []
    code, out, _ = run(["warn.osim"], capsys)                  # strict from the config
    assert code == 1
    code, out, _ = run(["warn.osim", "--no-strict"], capsys)
    assert code == 0
    code, out, _ = run(["bad.osim", "--ignore", "OSL7", "--format", "text"], capsys)   # CLI overrides config
    assert code == 1 and "OSL601" in out
    (files / "pyproject.toml").write_text('[tool.osimlite.validate]\nselect = "OSL6"\nwhatever = 1\n')
    code, out, err = run(["bad.osim"], capsys)
    assert code == 1 and "unknown key 'whatever'" in err
    (files / "pyproject.toml").write_text('[tool.osimlite.validate\n')
    code, _, err = run(["bad.osim"], capsys)
    assert code == 2 and "invalid TOML" in err


def test_trc_and_setup_options(files, capsys):
    for name in ("trial.trc", "ik_setup.xml"):
        (files / name).write_text((FIX / name).read_text())
    (files / "minimal.osim").write_text(MODEL)
    assert run(["minimal.osim", "--trc", "trial.trc", "--no-config"], capsys)[0] == 0
    code, out, _ = run(["--setup", "ik_setup.xml", "--format", "json", "--no-config"], capsys)
    assert code == 0 and all(f["severity"] != "error" for f in json.loads(out))


def test_list_rules(capsys):
    code, out, _ = run(["--list-rules"], capsys)
    assert code == 0 and "OSL201" in out and "references:" in out


def test_module_entry_point(files):
    p = subprocess.run([sys.executable, "-m", "osimlite.validate", "bad.osim", "--format", "json", "--no-config"],
                       capture_output=True, text=True, cwd=files, timeout=120)
    assert p.returncode == 1, p.stderr
    assert json.loads(p.stdout)[0]["rule"] == "OSL601"
