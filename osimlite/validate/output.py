"""Render a validation :class:`~osimlite.validate.Report` as text, JSON, JUnit XML or GitHub annotations."""
from __future__ import annotations

import json
from collections import defaultdict

from lxml import etree

from . import Report
from .findings import Finding

FORMATS = ("text", "json", "junit", "github")


def _where(f: Finding) -> str:
    loc = f.file or "<no file>"
    if f.line is not None:
        loc += f":{f.line}"
    return loc


def render_text(report: Report, strict: bool = False) -> str:
    """One line per finding, ``file:line: element: RULE severity: message``; a finding repeated with
    the same message in other files (15 setups naming one model) is printed once with the list of
    the others, and each rule's hint once, after its first finding."""
    out = []
    same: dict[tuple, list[Finding]] = defaultdict(list)
    for f in report.findings:
        same[(f.rule, f.severity, f.element, f.message)].append(f)
    hinted: set[str] = set()
    for f in report.findings:
        group = same[(f.rule, f.severity, f.element, f.message)]
        if group[0] is not f:
            continue
        el = f" {f.element}:" if f.element else ""      # one style: file:line: element: message
        out.append(f"{_where(f)}:{el} {f.rule} {f.severity}: {f.message}")
        if len(group) > 1:
            others = [_where(g) for g in group[1:]]
            shown = ", ".join(others[:5]) + (f", ... ({len(others)} in all)" if len(others) > 5 else "")
            out.append(f"    (the same in {len(others)} other file(s): {shown})")
        if f.hint and f.rule not in hinted:
            hinted.add(f.rule)
            out.append(f"    hint: {f.hint}")
    e, w, i = report.count("error"), report.count("warning"), report.count("info")
    verdict = "FAILED" if report.failed(strict) else "passed"
    out.append(f"{len(report.files)} file(s) checked: {e} error(s), {w} warning(s), {i} info; {verdict}"
               + (" (--strict: warnings count as errors)" if strict and w else ""))
    return "\n".join(out) + "\n"


def render_json(report: Report, strict: bool = False) -> str:
    return json.dumps([f.to_dict() for f in report.findings], indent=2) + "\n"


def render_junit(report: Report, strict: bool = False) -> str:
    """One <testsuite> per file, one <testcase> per finding (a passing case for a clean file)."""
    failing = ("error", "warning") if strict else ("error",)
    by_file: dict[str, list[Finding]] = defaultdict(list)
    for f in report.findings:
        by_file[f.file or "<no file>"].append(f)
    files = list(dict.fromkeys(list(report.files) + list(by_file)))
    root = etree.Element("testsuites", name="osimlite.validate")
    total = fails = 0
    for file in files:
        items = by_file.get(file, [])
        suite = etree.SubElement(root, "testsuite", name=file)
        n_fail = 0
        if not items:
            etree.SubElement(suite, "testcase", classname=file, name="validate")
        for f in items:
            name = f"{f.rule} {f.element or ''}".strip() + (f" (line {f.line})" if f.line is not None else "")
            case = etree.SubElement(suite, "testcase", classname=file, name=name)
            body = f"{_where(f)}: {f.message}" + (f"\nhint: {f.hint}" if f.hint else "")
            if f.severity in failing:
                fail = etree.SubElement(case, "failure", message=f.message, type=f.severity)
                fail.text = body
                n_fail += 1
            else:
                out = etree.SubElement(case, "system-out")
                out.text = f"{f.severity}: {body}"
        suite.set("tests", str(max(len(items), 1)))
        suite.set("failures", str(n_fail))
        suite.set("errors", "0")
        total += max(len(items), 1)
        fails += n_fail
    root.set("tests", str(total))
    root.set("failures", str(fails))
    root.set("errors", "0")
    return etree.tostring(root, pretty_print=True, xml_declaration=True, encoding="UTF-8").decode("utf-8")


def _esc_data(s: str) -> str:
    return s.replace("%", "%25").replace("\r", "%0D").replace("\n", "%0A")


def _esc_prop(s: str) -> str:
    return _esc_data(s).replace(":", "%3A").replace(",", "%2C")


def render_github(report: Report, strict: bool = False) -> str:
    """GitHub Actions workflow commands: ``::error file=F,line=L,title=T::message``."""
    out = []
    for f in report.findings:
        level = {"error": "error", "warning": "error" if strict else "warning"}.get(f.severity, "notice")
        props = []
        if f.file:
            props.append(f"file={_esc_prop(f.file)}")
        if f.line is not None:
            props.append(f"line={f.line}")
        props.append(f"title={_esc_prop(f.rule + ' ' + f.title)}")
        msg = f"{f.rule}: {f.message}" + (f" [{f.element}]" if f.element else "") + \
            (f" Hint: {f.hint}" if f.hint else "")
        out.append(f"::{level} {','.join(props)}::{_esc_data(msg)}")
    return "\n".join(out) + ("\n" if out else "")


def render(report: Report, fmt: str = "text", strict: bool = False) -> str:
    if fmt not in FORMATS:
        raise ValueError(f"unknown format {fmt!r}; expected one of {', '.join(FORMATS)}")
    return {"text": render_text, "json": render_json, "junit": render_junit, "github": render_github}[fmt](
        report, strict)
