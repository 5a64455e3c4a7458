"""The report manifest: which models to compare on which trials (TOML or JSON).

A manifest names a title, the baseline model, and per subject the models (label ->
``.osim``), the trials (IK setup + condition label) and optionally a threshold sweep.
Every path string may use ``${VAR}`` / ``${VAR:-default}`` environment expansion and,
when relative, is resolved against the subject's ``root`` (itself relative to the
manifest's folder). The schema is documented in ``docs/report.md``.
"""
from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import OsimliteError

DEFAULT_TRACKING = ("*.Thigh.*", "*.Shank.*")
DEFAULT_JOINT_ANGLES = ("pelvis_tilt", "hip_flexion_r", "hip_adduction_r", "knee_angle_r", "ankle_angle_r",
                        "hip_flexion_l", "hip_adduction_l", "knee_angle_l", "ankle_angle_l")
_ENV = re.compile(r"\$\{([A-Za-z_][A-Za-z0-9_]*)(?::-([^}]*))?\}")


class ManifestError(OsimliteError, ValueError):
    """A manifest is malformed or names files that do not exist."""


@dataclass(frozen=True)
class TrialSpec:
    """One trial: its name, condition label, IK setup and optional marker-file override."""
    name: str
    condition: str
    setup: Path
    markers: Path | None = None


@dataclass(frozen=True)
class SweepPoint:
    """One point of a threshold sweep: a refined model and the refinement's wall time (s)."""
    threshold_mm: float
    model: str                 # a model label of the subject
    seconds: float | None = None


@dataclass
class SubjectSpec:
    """A subject: models (label -> file), trials, the refinement trial and a threshold sweep."""
    id: str
    models: dict[str, Path]
    trials: list[TrialSpec]
    refinement_trial: str | None = None
    sweep: list[SweepPoint] = field(default_factory=list)
    sweep_only: set[str] = field(default_factory=set)   # model labels run on sweep-condition trials only
    fitted_on: dict[str, tuple[str, ...]] = field(default_factory=dict)   # model label -> trials it was fitted on

    def fitted_trials(self, model: str, baseline: str) -> tuple[str, ...] | None:
        """The trials ``model`` was fitted on: its ``fitted_on`` entry, else the subject's
        ``refinement_trial`` for every model but the baseline; None when unknown (the model
        is then "not validated": no trial is a validation trial)."""
        if model in self.fitted_on:
            return self.fitted_on[model]
        if model != baseline and self.refinement_trial is not None:
            return (self.refinement_trial,)
        return None

    def trial(self, name: str) -> TrialSpec:
        for t in self.trials:
            if t.name == name:
                return t
        raise KeyError(name)


@dataclass
class Manifest:
    """A whole report manifest (see ``docs/report.md``)."""
    path: Path | None
    title: str
    baseline: str
    models: list[str]                  # model labels in display order (baseline first)
    conditions: list[str]              # condition labels in display order
    subjects: list[SubjectSpec]
    tracking: tuple[str, ...] = DEFAULT_TRACKING
    joint_angles: tuple[str, ...] = DEFAULT_JOINT_ANGLES
    sweep_condition: str | None = None

    @property
    def has_sweep(self) -> bool:
        return any(s.sweep for s in self.subjects)


# ---------------------------------------------------------------------- helpers
def expand_env(s: str, where: str = "") -> str:
    """Expand ``${VAR}`` and ``${VAR:-default}``; an unset variable without default is an error."""
    def sub(m: re.Match) -> str:
        val = os.environ.get(m.group(1))
        if val is None or (val == "" and m.group(2) is not None):
            if m.group(2) is None:
                raise ManifestError(f"{where}: environment variable {m.group(1)} is not set (use ${{{m.group(1)}:-default}})")
            return m.group(2)
        return val
    return _ENV.sub(sub, s)


def _path(raw: Any, base: Path, where: str, must_exist: bool = True) -> Path:
    if not isinstance(raw, str) or not raw.strip():
        raise ManifestError(f"{where}: expected a path string, got {raw!r}")
    p = Path(expand_env(raw.strip(), where)).expanduser()
    if not p.is_absolute():
        p = base / p
    p = Path(os.path.normpath(p))
    if must_exist and not p.is_file():
        raise ManifestError(f"{where}: file not found: {p}")
    return p


def _str_list(raw: Any, where: str) -> tuple[str, ...]:
    if isinstance(raw, str):
        raw = [raw]
    if not isinstance(raw, (list, tuple)) or not all(isinstance(x, str) for x in raw):
        raise ManifestError(f"{where}: expected a list of strings, got {raw!r}")
    return tuple(raw)


def _check_keys(d: dict, allowed: set[str], where: str) -> None:
    extra = sorted(set(d) - allowed)
    if extra:
        raise ManifestError(f"{where}: unknown key(s) {', '.join(extra)}; allowed: {', '.join(sorted(allowed))}")


def _trial_name_from_setup(setup: Path) -> str:
    from ..ik.setup import read_ik_setup
    try:
        name = read_ik_setup(setup).name
    except OsimliteError:
        name = ""
    return name or re.sub(r"_(IK_)?(Settings|Setup)$", "", setup.stem, flags=re.I)


# ---------------------------------------------------------------------- parsing
def _subject(d: Any, i: int, mdir: Path) -> SubjectSpec:
    where = f"subjects[{i}]"
    if not isinstance(d, dict):
        raise ManifestError(f"{where}: expected a table")
    _check_keys(d, {"id", "root", "models", "trials", "refinement_trial", "sweep", "fitted_on"}, where)
    sid = d.get("id")
    if not isinstance(sid, str) or not sid:
        raise ManifestError(f"{where}: 'id' (a non-empty string) is required")
    where = f"subject {sid}"
    root = mdir
    if "root" in d:
        root = Path(expand_env(str(d["root"]), where)).expanduser()
        root = Path(os.path.normpath(root if root.is_absolute() else mdir / root))
        if not root.is_dir():
            raise ManifestError(f"{where}: root folder not found: {root}")
    models_raw = d.get("models")
    if not isinstance(models_raw, dict) or not models_raw:
        raise ManifestError(f"{where}: 'models' must be a table of label = \"file.osim\"")
    models = {str(k): _path(v, root, f"{where}: model {k}") for k, v in models_raw.items()}
    trials_raw = d.get("trials")
    if not isinstance(trials_raw, list) or not trials_raw:
        raise ManifestError(f"{where}: 'trials' must be a non-empty list")
    trials: list[TrialSpec] = []
    for j, t in enumerate(trials_raw):
        tw = f"{where}: trials[{j}]"
        if not isinstance(t, dict):
            raise ManifestError(f"{tw}: expected a table with setup and condition")
        _check_keys(t, {"name", "condition", "setup", "markers"}, tw)
        if "setup" not in t or "condition" not in t:
            raise ManifestError(f"{tw}: 'setup' and 'condition' are required")
        setup = _path(t["setup"], root, tw)
        markers = _path(t["markers"], root, tw) if t.get("markers") else None
        name = str(t.get("name") or _trial_name_from_setup(setup))
        trials.append(TrialSpec(name, str(t["condition"]), setup, markers))
    names = [t.name for t in trials]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ManifestError(f"{where}: duplicate trial name(s) {', '.join(dup)}")
    ref = d.get("refinement_trial")
    if ref is not None and ref not in names:
        raise ManifestError(f"{where}: refinement_trial {ref!r} is not one of its trials")
    sweep: list[SweepPoint] = []
    sweep_only: set[str] = set()
    for j, s in enumerate(d.get("sweep", []) or []):
        sw = f"{where}: sweep[{j}]"
        if not isinstance(s, dict):
            raise ManifestError(f"{sw}: expected a table")
        _check_keys(s, {"threshold_mm", "model", "file", "seconds"}, sw)
        try:
            thr = float(s["threshold_mm"])
        except (KeyError, TypeError, ValueError):
            raise ManifestError(f"{sw}: 'threshold_mm' (a number) is required") from None
        if ("model" in s) == ("file" in s):
            raise ManifestError(f"{sw}: give exactly one of 'model' (a label of this subject) or 'file'")
        if "model" in s:
            label = str(s["model"])
            if label not in models:
                raise ManifestError(f"{sw}: model {label!r} is not one of {', '.join(models)}")
        else:
            label = f"sweep_{thr:g}mm"
            models[label] = _path(s["file"], root, sw)
            sweep_only.add(label)
        secs = s.get("seconds")
        sweep.append(SweepPoint(thr, label, None if secs is None else float(secs)))
    fitted: dict[str, tuple[str, ...]] = {}
    fo = d.get("fitted_on", {}) or {}
    if not isinstance(fo, dict):
        raise ManifestError(f"{where}: 'fitted_on' must be a table of model label = [trial names]")
    for label, lst in fo.items():
        fw = f"{where}: fitted_on.{label}"
        if label not in models:
            raise ManifestError(f"{fw}: {label!r} is not one of the subject's models ({', '.join(models)})")
        tr = _str_list(lst, fw)
        bad = [t for t in tr if t not in names]
        if bad:
            raise ManifestError(f"{fw}: {', '.join(map(repr, bad))} is not one of the subject's trials")
        if len(set(tr)) != len(tr):
            raise ManifestError(f"{fw}: a trial is listed twice")
        fitted[str(label)] = tr
    return SubjectSpec(sid, models, trials, ref, sorted(sweep, key=lambda p: p.threshold_mm), sweep_only, fitted)


def parse_manifest(data: dict, path: Path | None = None) -> Manifest:
    """Build a :class:`Manifest` from the decoded TOML/JSON document."""
    if not isinstance(data, dict):
        raise ManifestError(f"{path}: the manifest must be a table/object at the top level")
    _check_keys(data, {"title", "baseline", "models", "conditions", "markers", "figures", "subjects"}, str(path))
    mdir = Path(path).resolve().parent if path is not None else Path.cwd()
    subjects_raw = data.get("subjects")
    if not isinstance(subjects_raw, list) or not subjects_raw:
        raise ManifestError(f"{path}: 'subjects' must be a non-empty list ([[subjects]] in TOML)")
    subjects = [_subject(s, i, mdir) for i, s in enumerate(subjects_raw)]
    ids = [s.id for s in subjects]
    if len(set(ids)) != len(ids):
        raise ManifestError(f"{path}: duplicate subject ids")
    seen: list[str] = []
    for s in subjects:
        for label in s.models:
            if label not in seen and label not in s.sweep_only:
                seen.append(label)
    order = list(_str_list(data["models"], "models")) if "models" in data else seen
    unknown = [m for m in order if m not in seen]
    if unknown:
        raise ManifestError(f"{path}: 'models' lists {', '.join(unknown)}, which no subject defines")
    order += [m for m in seen if m not in order]
    baseline = str(data.get("baseline", order[0]))
    if baseline not in order:
        raise ManifestError(f"{path}: baseline {baseline!r} is not a model label ({', '.join(order)})")
    missing = [s.id for s in subjects if baseline not in s.models]
    if missing:
        raise ManifestError(f"{path}: subject(s) {', '.join(missing)} lack the baseline model {baseline!r}")
    order = [baseline] + [m for m in order if m != baseline]
    conds_seen: list[str] = []
    for s in subjects:
        for t in s.trials:
            if t.condition not in conds_seen:
                conds_seen.append(t.condition)
    conditions = list(_str_list(data["conditions"], "conditions")) if "conditions" in data else conds_seen
    conditions += [c for c in conds_seen if c not in conditions]
    markers = data.get("markers", {}) or {}
    _check_keys(markers, {"tracking"}, "markers")
    tracking = _str_list(markers.get("tracking", list(DEFAULT_TRACKING)), "markers.tracking")
    figures = data.get("figures", {}) or {}
    _check_keys(figures, {"joint_angles", "sweep_condition"}, "figures")
    joints = _str_list(figures.get("joint_angles", list(DEFAULT_JOINT_ANGLES)), "figures.joint_angles")
    sweep_cond = figures.get("sweep_condition")
    if any(s.sweep for s in subjects):
        if sweep_cond is None:
            sweep_cond = "PSF" if "PSF" in conditions else conditions[0]
        if sweep_cond not in conditions:
            raise ManifestError(f"{path}: figures.sweep_condition {sweep_cond!r} is not a condition")
    title = str(data.get("title", "osimlite report"))
    return Manifest(Path(path) if path is not None else None, title, baseline, order, conditions, subjects,
                    tracking, joints, sweep_cond)


def load_manifest(path) -> Manifest:
    """Read a manifest file: ``.toml`` (tomllib) or ``.json``."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise ManifestError(f"{path}: cannot read manifest: {e.strerror or e}") from None
    if path.suffix.lower() == ".json":
        try:
            data = json.loads(raw.decode("utf-8-sig"))
        except (ValueError, UnicodeDecodeError) as e:
            raise ManifestError(f"{path}: invalid JSON: {e}") from None
    else:
        try:
            import tomllib
        except ModuleNotFoundError:  # Python 3.10
            try:
                import tomli as tomllib  # type: ignore[no-redef]
            except ModuleNotFoundError:
                raise ManifestError(f"{path}: TOML needs Python ≥ 3.11 (or the tomli package); "
                                    f"use a .json manifest") from None
        try:
            data = tomllib.loads(raw.decode("utf-8-sig"))
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
            raise ManifestError(f"{path}: invalid TOML: {e}") from None
    return parse_manifest(data, path)
