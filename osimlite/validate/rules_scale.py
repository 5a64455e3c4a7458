"""Rules for ScaleTool setup files: the Scale tool's own checks (``osimlite/scale/checks.py``),
reported as findings (OSL951–OSL961), so that the tool and the validator say the same thing."""
from __future__ import annotations

from .findings import SCALE_RULES, Reporter


def check_scale(doc, rep: Reporter) -> None:
    """Every problem of the ScaleTool setup ``doc`` (an :class:`XmlDoc`) and what it names."""
    from ..scale.checks import check_scale_setup
    _, problems = check_scale_setup(doc.path)
    for p in problems:
        file = doc.file if p.file is None or str(p.file) == str(doc.path) else str(p.file)
        rep.add(SCALE_RULES[p.code], p.message, file, p.line, p.element, severity=p.severity)
