"""``osimlite.validate``: a linter for OpenSim models, trials and IK setups.

>>> from osimlite.validate import validate_paths
>>> findings = validate_paths(["models/"], trc=["trial.trc"])      # doctest: +SKIP

Each PATH may be a model (.osim), a trial (.trc), a motion (.mot/.sto), an IK setup
(.xml) or a directory searched for all of these. A setup pulls in the model and trial it
names and they are checked together; ``trc`` trials are checked against every model
given. See ``docs/validate.md`` for the rules.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

from .findings import GROUPS, RULES, Finding, Reporter, Rule, expand_patterns, selected

__all__ = ["validate_paths", "run", "Report", "Finding", "Rule", "RULES", "GROUPS"]

DATA_SUFFIXES = (".osim", ".trc", ".mot", ".sto", ".xml", ".c3d")
_SKIP_DIRS = {".git", ".hg", ".svn", "__pycache__", "node_modules", ".venv", "venv", ".tox", ".mypy_cache"}


@dataclass
class Report:
    """The outcome of a run: findings (filtered, sorted) and the files that were checked."""
    findings: list[Finding]
    files: list[str] = field(default_factory=list)

    def count(self, severity: str) -> int:
        return sum(1 for f in self.findings if f.severity == severity)

    def failed(self, strict: bool = False) -> bool:
        bad = ("error", "warning") if strict else ("error",)
        return any(f.severity in bad for f in self.findings)


def _discover(root: Path) -> list[Path]:
    out = []
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames[:] = sorted(d for d in dirnames if d not in _SKIP_DIRS and not d.startswith("."))
        for fn in sorted(filenames):
            if fn.lower().endswith(DATA_SUFFIXES):
                out.append(Path(dirpath) / fn)
    return out


class Session:
    """Checks files once each (cached by resolved path) and pairs them."""

    def __init__(self, rep: Reporter):
        self.rep = rep
        self.cwd = Path(os.getcwd()).resolve()
        self.labels: dict[Path, str] = {}
        self.models: dict[Path, object] = {}
        self.trials: dict[Path, object] = {}
        self.motions: dict[Path, object] = {}
        self.setups: dict[Path, object] = {}
        self.pairs: set[tuple[Path, Path]] = set()

    # ------------------------------------------------------------------ helpers
    def key(self, path: Path) -> Path:
        try:
            return path.resolve()
        except OSError:
            return path.absolute()

    def label(self, path: Path, given: str | None = None) -> str:
        k = self.key(path)
        if k not in self.labels:
            if given is not None:
                self.labels[k] = given
            else:
                try:
                    rel = os.path.relpath(k, self.cwd)
                except ValueError:
                    rel = str(k)
                self.labels[k] = str(k) if rel.startswith("..") else rel
        return self.labels[k]

    # ------------------------------------------------------------------ single files
    def model(self, path: Path, given: str | None = None):
        from .model_xml import ModelResult
        from .rules_model import check_model
        from .xmldoc import load_xml
        k = self.key(path)
        if k in self.models:
            return self.models[k]
        file = self.label(path, given)
        res = ModelResult(file, None, None)
        self.models[k] = res
        with self.rep.guard(file, "model"):
            doc = load_xml(path, file, self.rep)
            if doc is not None:
                if doc.kind != "model":
                    what = f"<{doc.top.tag}>" if doc.kind in ("tool", "opensim_other", "ik_setup") else None
                    if what is not None:
                        self.rep.add("OSL103", f"<OpenSimDocument> holds {what}; expected a <Model> in a model "
                                     "file", file, doc.top.sourceline, "/")
                    else:
                        self._not_kind(doc, "a model (<OpenSimDocument><Model>)", True)
                else:
                    res = check_model(doc, self.rep)
                    self.models[k] = res
        return res

    def trial(self, path: Path, given: str | None = None):
        from .rules_trc import check_c3d, check_motion, check_trc
        k = self.key(path)
        cache = self.trials if path.suffix.lower() in (".trc", ".c3d") else self.motions
        if k in cache:
            return cache[k]
        file = self.label(path, given)
        res = None
        with self.rep.guard(file, "trial"):
            res = check_trc(path, file, self.rep) if path.suffix.lower() == ".trc" else \
                check_c3d(path, file, self.rep) if path.suffix.lower() == ".c3d" else check_motion(path, file, self.rep)
        cache[k] = res
        return res

    def setup(self, path: Path, given: str | None = None, explicit: bool = True):
        from .rules_setup import check_setup
        from .xmldoc import load_xml
        k = self.key(path)
        if k in self.setups:
            return self.setups[k]
        file = self.label(path, given)
        self.setups[k] = None
        with self.rep.guard(file, "setup"):
            doc = load_xml(path, file, self.rep)
            if doc is None:
                return None
            if doc.kind == "model":
                return self.model(path, given)
            if doc.kind != "ik_setup":
                self._not_kind(doc, "an IK setup (<OpenSimDocument><InverseKinematicsTool>)", explicit)
                return None
            self.setups[k] = check_setup(doc, self.rep)
        return self.setups[k]

    def xml(self, path: Path, given: str | None, explicit: bool) -> None:
        """An .xml file given as a PATH: a model, an IK setup, or something we do not check."""
        from .xmldoc import load_xml
        k = self.key(path)
        if k in self.models or k in self.setups:
            return
        file = self.label(path, given)
        with self.rep.guard(file, "xml"):
            doc = load_xml(path, file, self.rep)
            if doc is None:
                return
            if doc.kind == "model":
                from .rules_model import check_model
                self.models[k] = check_model(doc, self.rep)
            elif doc.kind == "ik_setup":
                from .rules_setup import check_setup
                self.setups[k] = check_setup(doc, self.rep)
            elif doc.kind == "tool" and doc.top.tag == "ScaleTool":
                from .rules_scale import check_scale
                check_scale(doc, self.rep)
            else:
                self._not_kind(doc, "an OpenSim model or IK setup", explicit)

    def refine_setup(self, doc) -> None:
        """A <MarkerRefinementTool>: every error its reader finds (OSL912), and its trials' IK setups."""
        from ..errors import ReadError
        from ..refine.setup import read_refine_setup
        try:
            s = read_refine_setup(doc.path)
        except ReadError as exc:
            for e in getattr(exc, "errors", [exc]):
                self.rep.add("OSL912", e.reason, doc.file, e.line, e.element)
            return
        for spec in (*s.trials, *s.validation_trials, *s.evaluation_trials):
            if spec.setup.path is not None and Path(spec.setup.path).suffix.lower() == ".xml" and \
                    Path(spec.setup.path).resolve() != Path(doc.path).resolve():
                self.setup(Path(spec.setup.path), explicit=True)

    def _not_kind(self, doc, expected: str, explicit: bool) -> None:
        if doc.kind == "tool" and doc.top.tag == "MarkerRefinementTool":
            return self.refine_setup(doc)
        if doc.kind in ("tool", "opensim_other"):
            if not explicit:
                return                   # found while searching a directory: not ours to check
            self.rep.add("OSL108", f"<{doc.top.tag}> documents are not checked beyond XML safety; expected "
                         f"{expected}", doc.file, doc.top.sourceline)
        elif doc.kind == "empty":
            self.rep.add("OSL103", "<OpenSimDocument> is empty; expected a <Model> or a tool element", doc.file,
                         doc.root.sourceline, "/")
        else:
            sev = "error" if explicit or doc.path.suffix.lower() == ".osim" else "info"
            self.rep.add("OSL103", f"root element is <{doc.root.tag}>; expected <OpenSimDocument> holding "
                         f"{expected}", doc.file, doc.root.sourceline, "/", severity=sev)

    # ------------------------------------------------------------------ dispatch
    def check(self, path: Path, given: str | None, explicit: bool) -> None:
        suf = path.suffix.lower()
        if suf == ".osim":
            self.model(path, given)
        elif suf in (".trc", ".mot", ".sto", ".c3d"):
            self.trial(path, given)
        elif suf == ".xml":
            self.xml(path, given, explicit)
        else:
            file = self.label(path, given)
            with self.rep.guard(file, "sniff"):
                head = path.open("rb").read(512) if path.is_file() else b""
                if head.lstrip().startswith(b"PathFileType"):
                    from .rules_trc import check_trc
                    self.trials[self.key(path)] = check_trc(path, file, self.rep)
                elif head.lstrip().startswith(b"<"):
                    self.xml(path, given, explicit)
                else:
                    self.rep.add("OSL108", f"unknown file type {suf or '(no suffix)'}; expected .osim, .trc, .mot, "
                                 ".sto or .xml", file)

    def link_setups(self) -> None:
        from .rules_setup import check_setup_links
        for k, res in list(self.setups.items()):
            if res is None:
                continue
            with self.rep.guard(res.file, "setup_links"):
                model_res = self.model(res.model_path) if res.model_path is not None else None
                trial_res = self.trial(res.marker_path) if res.marker_path is not None else None
                coord_res = self.trial(res.coordinate_path) if res.coordinate_path is not None else None
                check_setup_links(res, model_res, trial_res, coord_res, self.rep)
                if model_res is not None and trial_res is not None:
                    self.pairs.add((self.key(Path(model_res.doc.path)) if model_res.doc is not None else None,
                                    self.key(trial_res.path)))

    def link_trials(self, models: Sequence[Path], trials: Sequence[Path]) -> None:
        from .rules_trc import check_pair
        for t in trials:
            tres = self.trial(t)
            if tres is None or tres.kind != "trc" or tres.trc is None:
                continue
            for m in models:
                mres = self.model(m)
                if mres is None or (self.key(m), self.key(t)) in self.pairs:
                    continue
                with self.rep.guard(tres.file, "trial_vs_model"):
                    check_pair(mres, tres, self.rep, None)

    def standalone_content(self) -> None:
        from .rules_trc import check_content
        for res in self.trials.values():
            if res is not None and res.trc is not None and not res.paired:
                with self.rep.guard(res.file, "trial_content"):
                    check_content(res, self.rep)


def run(paths: Iterable[str | os.PathLike] = (), trc: Iterable[str | os.PathLike] = (),
        setups: Iterable[str | os.PathLike] = (), select=None, ignore=None) -> Report:
    """Validate ``paths`` (files or directories), ``trc`` trials and ``setups``; see :func:`validate_paths`."""
    sel = expand_patterns(select)
    ign = expand_patterns(ignore) or []
    rep = Reporter()
    s = Session(rep)
    models: list[Path] = []
    trials: list[Path] = [Path(t) for t in trc]
    for raw in paths:
        p = Path(raw)
        if p.is_dir():
            for f in _discover(p):
                s.check(f, str(f), explicit=False)
                if f.suffix.lower() == ".osim":
                    models.append(f)
        elif p.exists():
            s.check(p, str(raw), explicit=True)
            if p.suffix.lower() == ".osim" or (p.suffix.lower() == ".xml" and s.key(p) in s.models):
                models.append(p)
        else:
            rep.add("OSL101", "file not found", str(raw))
    for t in trials:
        if t.exists():
            s.trial(t, str(t))
        else:
            rep.add("OSL101", "trial not found", str(t))
    for raw in setups:
        p = Path(raw)
        if p.exists():
            s.setup(p, str(raw), explicit=True)
        else:
            rep.add("OSL101", "setup not found", str(raw))
    s.link_setups()
    s.link_trials(models, trials)
    s.standalone_content()
    findings = [f for f in rep.findings if selected(f.rule, sel, ign)]
    findings.sort(key=Finding.sort_key)
    files = sorted(set(s.labels.values()) | {f.file for f in findings if f.file})
    return Report(findings, files)


def validate_paths(paths: Sequence[str | os.PathLike], trc: Sequence[str | os.PathLike] = (),
                   setups: Sequence[str | os.PathLike] = (), select=None, ignore=None) -> list[Finding]:
    """Validate models, trials, motions, setups and directories; return every finding.

    ``select``/``ignore``: rule codes (``OSL201``), prefixes (``OSL2``) or group names
    (``references``), as a list or a comma-separated string. Raises ValueError for an
    unknown code. Never raises for bad input files: problems become findings.
    """
    return run(paths, trc, setups, select, ignore).findings
