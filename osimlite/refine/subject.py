"""Subject mode: refine one subject's model on a few of its trials and validate on the rest.

``refine_subject(setups)`` takes all of a subject's IK setups (a folder, a glob or a list),
fits the markers on ``n_fit`` trials chosen to span the recorded conditions and validates on
every other trial (``python -m osimlite.refine --subject DIR_OR_GLOB``; docs/refine.md).

Choosing the fitted trials (:func:`choose_fit_trials`): a trial's *condition* is its name
without the trailing trial number (``S01_PSF_T06`` → ``S01_PSF``; separators ``_ - . space``;
the number token is ``T06``, ``trial3``, ``06`` …). With at least ``n_fit`` conditions, one trial
from each of ``n_fit`` conditions spread over the sorted condition names; with fewer, every
condition gets one and the rest go to the largest conditions; within a condition the trials
are taken spread over its trial numbers (one trial: the middle one). With no conditions (all
names share one), ``n_fit`` trials spread over the trial numbers (recording order).
"""
from __future__ import annotations

import glob
import re
from pathlib import Path
from typing import Sequence

from ..model.model import ROTATIONAL, Model
from ..xmlsafe import tool_element
from .problem import RefineError, RefineResult, Trial

PAPER_LOCKS = tuple(f"{m} {a}" for m in ("Sternum", "R.ASIS", "L.ASIS") for a in "xyz")
"""Subject mode's default anchors, the paper's (Price et al. 2019): Sternum and both ASIS stay
fixed; each marker only when the model has it."""

ROOT_ANGLE_WARN_DEG = 2.5
"""Warn when refinement moves a rotational coordinate of the root joint (the one to ground: pelvis
tilt, list, rotation) by more than this: the mean over every frame of every trial of
|q_refined - q_manual|, degrees. The anchors (Sternum, both ASIS) exist to hold the pelvis; with
them S01 moves it <= 1.1 deg, with only Sternum locked pelvis tilt moved 5.5 deg (issue 23)."""
ANGLE_CHANGE_WARN_DEG = 7.5
"""The same for every other rotational coordinate. Distal, weakly observed joints move more
with any anchors (S01 with the paper's: subtalar_l 5.7, mtp_r 4.7, knee_l 4.5 deg); with only
Sternum locked hip flexion moved 8.4 deg."""

_NUMBER = re.compile(r"^(?:t|tr|trial|run|r)?\d+$", re.IGNORECASE)
_SPLIT = re.compile(r"[_\-. ]+")


def find_subject_setups(spec) -> list[Path]:
    """IK setup files of a subject: ``spec`` is a folder (its ``*.xml`` files holding an
    ``<InverseKinematicsTool>``, else those of its ``ik_setup/`` subfolder), a glob pattern,
    or a list of paths. Raises :class:`RefineError` naming the folder or pattern when empty."""
    if isinstance(spec, (list, tuple)):
        paths = [Path(p) for p in spec]
        if not paths:
            raise RefineError("subject: no IK setup files given")
        return paths
    raw = str(spec)
    p = Path(raw)
    if p.is_dir():
        for d in (p, p / "ik_setup"):
            found = _ik_setups(sorted(d.glob("*.xml")) if d.is_dir() else [], f"subject folder {d}")
            if found:
                return found
        raise RefineError(f"subject folder {p}: no IK setup (.xml with an <InverseKinematicsTool>) in it or in "
                          f"{p / 'ik_setup'}")
    files = sorted(Path(f) for f in glob.glob(raw) if Path(f).is_file())
    if not files:
        raise RefineError(f"subject: the pattern {raw!r} matches no file")
    found = _ik_setups(files, f"subject pattern {raw!r}")
    if not found:
        raise RefineError(f"subject: the pattern {raw!r} matches {len(files)} file(s) but no IK setup (.xml with an "
                          "<InverseKinematicsTool>)")
    return found


def _ik_setups(files: list[Path], where: str) -> list[Path]:
    """The IK setups among ``files``; the others are skipped with one RefineWarning naming them
    and their tool element (a refinement setup saved beside the trials' setups, ...)."""
    kinds = {f: tool_element(f) for f in files}
    found = [f for f in files if kinds[f] == "InverseKinematicsTool"]
    skipped = [f"{f.name} ({'<' + kinds[f] + '>' if kinds[f] else 'not an OpenSim setup'})"
               for f in files if f not in found]
    if found and skipped:
        import warnings
        from .validation import RefineWarning
        warnings.warn(f"{where}: skipped {len(skipped)} file(s) that are not IK setups (expected "
                      f"<InverseKinematicsTool>): {', '.join(skipped)}", RefineWarning, stacklevel=3)
    return found


def _is_ik_setup(path: Path) -> bool:
    return tool_element(path) == "InverseKinematicsTool"


def _natural(s: str):
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", s)]


def condition_of(name: str) -> str:
    """The trial name without its trailing trial-number token (``S01_PSF_T06`` → ``S01_PSF``)."""
    tokens = [t for t in _SPLIT.split(name) if t]
    if len(tokens) > 1 and _NUMBER.match(tokens[-1]):
        tokens = tokens[:-1]
    return "_".join(tokens)


def _spread(n_items: int, k: int) -> list[int]:
    """k indices spread evenly over range(n_items), centred (k = 1 → the middle one)."""
    k = min(k, n_items)
    return sorted({int((2 * j + 1) * n_items // (2 * k)) for j in range(k)})


def choose_fit_trials(names: Sequence[str], n_fit: int = 3) -> list[int]:
    """Indices of the trials to fit on (see the module docstring for the rule)."""
    if n_fit < 1:
        raise RefineError(f"subject: n_fit must be ≥ 1, got {n_fit}")
    order = sorted(range(len(names)), key=lambda i: _natural(names[i]))
    groups: dict[str, list[int]] = {}
    for i in order:
        groups.setdefault(condition_of(names[i]), []).append(i)
    conds = sorted(groups, key=_natural)
    if len(conds) <= 1:
        return sorted(order[j] for j in _spread(len(order), n_fit))
    if len(conds) >= n_fit:
        picked = [conds[j] for j in _spread(len(conds), n_fit)]
        counts = {c: 1 for c in picked}
    else:
        counts = {c: 1 for c in conds}
        left = n_fit - len(conds)
        while left > 0:
            room = [c for c in conds if counts[c] < len(groups[c])]
            if not room:
                break
            c = max(room, key=lambda c: (len(groups[c]) / (counts[c] + 1), -conds.index(c)))
            counts[c] += 1
            left -= 1
    out = []
    for c, k in counts.items():
        out += [groups[c][j] for j in _spread(len(groups[c]), k)]
    return sorted(out)


def refine_subject(setups, model: Model | str | Path | None = None, n_fit: int = 3,
                   fit_trials: Sequence[str] | None = None, max_added_trials: int = 2, **kwargs) -> RefineResult:
    """Refine a subject's model on ``n_fit`` of its trials and validate on all the others.

    ``setups``: a folder, a glob pattern or a list of IK setup files (one per trial).
    ``model``: the model (or its file); default: the setups' ``model_file`` (they must agree).
    ``fit_trials``: trial names to fit on instead of the automatic choice.
    ``max_added_trials``: validation trials that got worse may join the fitted ones (the
    worst first, see :func:`refine_markers`) at most this many times. Other keyword
    arguments go to :func:`refine_markers` (``locked``, ``tilt_weight``, ``method`` …);
    ``locked`` defaults to :data:`PAPER_LOCKS` (those of the model's markers).
    ``result.settings["subject"]`` records the fitted and validation trials and
    ``coordinate_changes_deg``: per rotational coordinate, the mean |change| of its IK angle
    over every frame of every trial; a RefineWarning names those over
    :data:`ANGLE_CHANGE_WARN_DEG`."""
    from ..formats.osim import read_model
    from ..ik.setup import read_ik_setup
    from .markers import refine_markers
    paths = find_subject_setups(setups)
    trials = [Trial.from_setup(p) for p in paths]
    names = [t.name for t in trials]
    if model is None:
        files = set()
        for p in paths:
            st = read_ik_setup(p)
            mf = st.resolve_path(st.model_file, "model_file") if st.model_file else None
            if mf is None:
                raise RefineError(f"{p}: the IK setup names no model_file; give the model to refine")
            files.add(Path(mf).resolve())
        if len(files) > 1:
            raise RefineError(f"subject: the IK setups name {len(files)} different models "
                              f"({', '.join(sorted(str(f) for f in files))}); give the model to refine")
        model = files.pop()
    if not isinstance(model, Model):
        model = read_model(model)
    if fit_trials:
        unknown = [n for n in fit_trials if n not in names]
        if unknown:
            raise RefineError(f"subject: fit trials not among the subject's trials: {', '.join(unknown)}")
        fit_idx = [names.index(n) for n in fit_trials]
    else:
        fit_idx = choose_fit_trials(names, n_fit)
    fit = [trials[i] for i in fit_idx]
    val = [t for i, t in enumerate(trials) if i not in fit_idx]
    if kwargs.get("locked") is None:
        kwargs["locked"] = default_locks(model)
    res = refine_markers(model, fit, validation_trials=val, max_added_trials=max_added_trials, **kwargs)
    added = [c.trial for c in res.validation.trials if c.role == "fitted" and c.trial not in {t.name for t in fit}]
    res.settings["subject"] = {"chosen": [t.name for t in fit], "added": added,
                               "fitted": [t.name for t in fit] + added,
                               "validation": [t.name for t in val if t.name not in added],
                               "setups": [str(p) for p in paths],
                               "locked": list(kwargs["locked"])}
    changes = coordinate_changes(model, res.model, trials, res.solutions)
    res.settings["subject"]["coordinate_changes_deg"] = {k: round(v, 4) for k, v in changes.items()}
    big = large_angle_changes(model, changes)
    if big:
        import warnings
        from .validation import RefineWarning
        shown = ", ".join(f"{k} {v:.1f} deg" for k, v in sorted(big.items(), key=lambda kv: -kv[1]))
        msg = (f"subject: the refined model changes joint angles a lot (mean over the trials' frames; more than "
               f"{ROOT_ANGLE_WARN_DEG:g} deg for the root joint, {ANGLE_CHANGE_WARN_DEG:g} deg for the others): "
               f"{shown}; expected the markers, not the joints, to move (lock the anchors: "
               f"{', '.join(sorted({e.rsplit(' ', 1)[0] for e in PAPER_LOCKS}))})")
        res.warnings.append(msg)
        warnings.warn(msg, RefineWarning, stacklevel=2)
    return res


def large_angle_changes(model: Model, changes: dict[str, float]) -> dict[str, float]:
    """The coordinates of ``changes`` (degrees) over :data:`ROOT_ANGLE_WARN_DEG` (root joint) or
    :data:`ANGLE_CHANGE_WARN_DEG` (others)."""
    kin = model.kinematics
    root = {c for j in model.joints if kin.frame_in_base(j.parent_frame)[0] < 0 for c in j.coordinates}
    return {k: v for k, v in changes.items()
            if v > (ROOT_ANGLE_WARN_DEG if k in root else ANGLE_CHANGE_WARN_DEG)}


def default_locks(model: Model) -> list[str]:
    """:data:`PAPER_LOCKS` restricted to the markers ``model`` has."""
    have = set(model.marker_names)
    return [e for e in PAPER_LOCKS if e.rsplit(" ", 1)[0] in have]


def coordinate_changes(before: Model, after: Model, trials: Sequence[Trial],
                       solutions: dict | None = None) -> dict[str, float]:
    """Per rotational coordinate, the mean over every frame of every trial of |q_after - q_before|
    in degrees, from IK of each model (one batched solve per model, :func:`solve_ik_many`) —
    or, with ``solutions`` (a :attr:`RefineResult.solutions` holding every trial), from the
    refinement's own before/after scoring IK of the same trials (no IK solved again)."""
    import warnings

    import numpy as np

    from ..ik import IKTrial, IKWarning, solve_ik_many
    from ..ik.problem import build_problem
    rot = [i for i, c in enumerate(before.coordinates) if c.motion_type == ROTATIONAL]
    names = before.coordinate_names
    diffs = []
    have = {} if solutions is None else {n: k for k, n in enumerate(solutions["trials"])}
    if trials and all(t.name in have for t in trials):
        for t in trials:
            k = have[t.name]
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", IKWarning)
                pb, pa = (build_problem(m, t.markers, t.marker_weights, t.coordinate_tasks, t.time_range)
                          for m in (before, after))
            zb, za = np.asarray(solutions["before"][k]), np.asarray(solutions["after"][k])
            ok = np.isfinite(zb).all(axis=1) & np.isfinite(za).all(axis=1)
            if ok.any():
                qb, _ = pb.expand(zb[ok], frames=np.flatnonzero(ok))
                qa, _ = pa.expand(za[ok], frames=np.flatnonzero(ok))
                diffs.append(np.abs(qa[:, rot] - qb[:, rot]))
    else:
        ik_trials = [IKTrial(t.markers, t.marker_weights, t.coordinate_tasks, t.time_range, name=t.name)
                     for t in trials]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", IKWarning)
            rb = solve_ik_many(before, ik_trials)
            ra = solve_ik_many(after, ik_trials)
        names = rb[0].coordinate_names
        for b, a in zip(rb, ra):
            common, ib, ia = np.intersect1d(b.times, a.times, return_indices=True)
            if common.size:
                diffs.append(np.abs(a.coordinates[ia][:, rot] - b.coordinates[ib][:, rot]))
    if not diffs:
        return {}
    mean = np.degrees(np.concatenate(diffs).mean(axis=0))
    return {names[i]: float(m) for i, m in zip(rot, mean)}
