"""The bad-input corpus ``formats/bad/``: every file gets the verdict its table row expects.

``formats/bad/expected.json`` (written by ``formats/bad/make_corpus.py``) gives, per file, the
rule, severity and line the validator must report, the other error-level rules the file may
legitimately trigger (``also``), and what OpenSim 4.6 does with it. A file without a row, or a
row without a file, fails ``test_table_covers_the_corpus``.
"""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from osimlite.validate import validate_paths

BAD = Path(__file__).resolve().parents[2] / "formats" / "bad"
TABLE = json.loads((BAD / "expected.json").read_text(encoding="utf-8"))["cases"]
BY_FILE = {c["file"]: c for c in TABLE}


def test_table_covers_the_corpus():
    on_disk = {p.name for p in BAD.iterdir() if p.is_file() and p.suffix in (".trc", ".mot", ".sto", ".osim", ".xml")}
    assert on_disk == set(BY_FILE)
    assert len(TABLE) >= 60
    kinds = {Path(c["file"]).suffix for c in TABLE}
    assert {".trc", ".mot", ".sto", ".osim", ".xml"} <= kinds


@pytest.mark.parametrize("name", sorted(BY_FILE))
def test_bad_file_verdict(name, monkeypatch):
    c = BY_FILE[name]
    if c.get("max_mb") is not None:
        from osimlite.validate import xmldoc
        monkeypatch.setattr(xmldoc, "MAX_BYTES", int(c["max_mb"] * 1024 * 1024))
    monkeypatch.chdir(BAD)
    path = BAD / name
    if name.endswith(".xml"):
        findings = validate_paths([], setups=[str(path)])
    else:
        findings = validate_paths([str(path)])
    shown = [(f.rule, f.severity, f.file, f.line, f.message[:120]) for f in findings]
    assert not [f for f in findings if f.rule == "OSL000"], shown
    errors = {f.rule for f in findings if f.severity == "error"}
    if c["rule"] is None:
        assert not errors, shown
        return
    hits = [f for f in findings if f.rule == c["rule"] and f.severity == c["severity"]]
    assert hits, f"expected {c['rule']} {c['severity']}; got {shown}"
    if c["line"] is not None:
        assert any(f.line == c["line"] for f in hits), f"expected line {c['line']}; got {shown}"
    for f in hits:
        assert f.message and f.hint and f.file
    assert errors <= {c["rule"], *c.get("also", [])}, f"unexpected error-level rules; got {shown}"
