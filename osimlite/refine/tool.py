"""What ``python -m osimlite.refine SETUP`` does: read the setup, refine, write the model,
the report and the log; and the shipped demo."""
from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

import numpy as np

from ..errors import OsimliteError, WriteError
from ..fileio import atomic_write


def run_refine_setup(path, method=None, threshold_mm=None, output=None, report=None, log=None,
                     quiet: bool = True, subject=None, previous=None):
    """Run a refinement setup file; writes the refined model, the report (JSON and .txt) and
    the log; returns the :class:`RefineResult`. ``subject`` (a folder or glob of IK setups)
    overrides ``<subject>``: subject mode instead of ``<trials>`` (see :func:`refine_subject`).
    A setup with ``<stages>`` runs its stage files in order (:func:`run_refine_stages`) and
    returns a :class:`StagesResult`. ``previous``: (model, path) of the previous stage's
    output, used when the setup says ``<model_from_previous_stage>true</model_from_previous_stage>``."""
    from .markers import refine_markers
    from .setup import active_penalties, read_refine_setup
    s = read_refine_setup(path)
    if s.stages:
        return run_refine_stages(s.stages, method, threshold_mm, quiet=quiet)
    sres = None
    if s.scale_setup_file:   # scale and place first (docs/refine.md, "Scale, place, refine")
        from ..scale.tool import run_scale_setup
        sres = run_scale_setup(s.scale_setup_file)
        model, model_path = sres.model, None
    else:
        model, model_path = _stage_input(s, path, previous)
    out_model = Path(output) if output else s.output(s.output_model_file)
    if out_model is not None and out_model.exists() and model_path is not None and \
            out_model.resolve() == Path(model_path).resolve():
        raise WriteError(f"{out_model}: refusing to overwrite the input model; choose another output_model_file")
    own_locks = {name: model.coordinate(name).locked for name in s.coordinate_locks}
    from ..fileio import refuse_overwrite   # outputs over inputs are refused before any work
    rep_out = Path(report) if report else s.output(s.report_file)
    log_out = Path(log) if log else s.output(s.log_file)
    specs = (*s.trials, *s.validation_trials, *s.evaluation_trials)
    inputs = [path, model_path, *(t.setup.path for t in specs),
              *(t.setup.resolve_path(t.marker_file or t.setup.marker_file, "marker_file") for t in specs)]
    refuse_overwrite([out_model, rep_out, rep_out.with_suffix(".txt") if rep_out else None, log_out], inputs)
    for name, locked in s.coordinate_locks.items():
        model.coordinate(name).locked = locked
    sides = {f"{j.joint}/{j.frame}": f"{j.joint}/{joint_frame_side(model, j.joint, j.frame)}" for j in s.joints}
    joints = list(sides.values())
    locked = [_side_lock(e, sides) for e in s.locked] + [f"{sides[f'{j.joint}/{j.frame}']} {p}" for j in s.joints
                                                         for p in j.locked]
    _check_locks(model, s, path, dict(zip(locked, s.locked)))
    lines = []
    meth = method or s.method
    kw = dict(markers=s.markers, locked=locked, objective=s.objective,
              tilt_weight=s.tilt_weight, tilt_coordinate=s.tilt_coordinate, method=meth,
              threshold=(threshold_mm if threshold_mm is not None else s.convergence_threshold_mm) / 1000.0,
              step=s.step_size, angle_step=s.angle_step_size, joints=joints, penalties=active_penalties(s),
              max_displacement=s.max_marker_displacement, max_move=s.max_marker_move,
              regularization=s.regularization, early_stopping=s.early_stopping, log=lines.append,
              progress=not quiet)
    subject = subject or s.subject
    if subject:
        res = _run_subject_mode(subject, model, s, path, kw)
    else:
        trials = _setup_trials(s.trials, path)
        if not trials:
            raise OsimliteError(f"{path}: <trials> lists no trial (or give <subject>)")
        res = refine_markers(model, trials, validation_trials=_setup_trials(s.validation_trials, path),
                             evaluation_trials=_setup_trials(s.evaluation_trials, path), **kw)
    if not s.save_coordinate_locks:  # the saved model keeps its own lock states
        for name, locked in own_locks.items():
            res.model.coordinate(name).locked = locked
    if sres is not None:
        from .scale_report import scale_report, scale_summary
        res.settings["scale"] = scale_report(sres)
        lines[:0] = scale_summary(res.settings["scale"])
    write_refine_outputs(res, out_model, rep_out, log_out, lines, protect=tuple(x for x in (model_path, path) if x is not None),
                         extra=dict(setup=str(path), model_file=str(model_path), joint_moves=joint_moves(res)))
    return res


def _check_locks(model, s, path, original: dict) -> None:
    """Every locked entry that names nothing of the model, as one ReadError naming the setup's
    ``<lock>`` lines (with close matches), before any work."""
    from ..errors import ReadError, combine_errors
    from .problem import lock_errors
    bad = lock_errors(model, list(original))
    if bad:
        raise combine_errors([ReadError(msg, path=path, line=s.lines.get(f"lock:{original.get(e, e)}",
                                                                         s.lines.get("locked_marker_coordinates")),
                                        element="/MarkerRefinementTool/locked_marker_coordinates/lock")
                              for e, msg in bad])


# ---------------------------------------------------------------- validation and subject mode
def _setup_trials(specs, path):
    """TrialSpec list (from a setup file) → :class:`Trial` list."""
    from ..ik.tool import setup_tasks
    from .problem import Trial
    out = []
    for spec in specs:
        st = spec.setup
        w, ct = setup_tasks(st)
        mf = st.resolve_path(spec.marker_file or st.marker_file, "marker_file")
        if st.marker_rotation:   # the IK setup's lab-to-model rotation (osimlite <marker_rotation>)
            from ..formats.markers import read_markers
            mf = read_markers(mf, rotate=st.marker_rotation)
        out.append(Trial(spec.name, mf, w, ct, spec.time_range or st.time_range, st.path))
    return out


def _run_subject_mode(subject, model, s, path, kw):
    """Subject mode from a setup file: the setup's settings, the subject's IK setups as trials
    (``<trials>``/``<validation_trials>`` must then be empty)."""
    from .subject import refine_subject
    if s.trials or s.validation_trials:
        raise OsimliteError(f"{path}: give either <subject> or <trials>/<validation_trials>, not both")
    return refine_subject(subject, model=model, n_fit=s.n_fit_trials,
                          evaluation_trials=_setup_trials(s.evaluation_trials, path), **kw)


def subject_inputs(subject, model=None, locked=None, tilt_weight: float = 10.0):
    """What ``--subject`` without a setup file refines: (IK setup paths, model path, model,
    locks, tilt weight). The model is the IK setups' ``model_file`` (or ``model``); ``locked``
    None: the paper's anchors, Sternum, R.ASIS and L.ASIS x, y, z (those the model has; none,
    with a warning, if it has none of them); the tilt penalty is dropped for a model without
    ``pelvis_tilt``."""
    from ..formats.osim import read_model
    from .subject import find_subject_setups
    from ..ik.setup import read_ik_setup
    from .validation import RefineWarning
    paths = find_subject_setups(subject)
    if model is None:
        st = read_ik_setup(paths[0])
        model = st.resolve_path(st.model_file, "model_file") if st.model_file else None
        if model is None:
            raise OsimliteError(f"{paths[0]}: the IK setup names no model_file; give --model")
    model_path = Path(model)
    model_obj = read_model(model_path)
    if locked is None:  # the paper's anchors (Sternum, both ASIS), those the model has
        from .subject import PAPER_LOCKS, default_locks
        locked = default_locks(model_obj)
        if not locked:
            import warnings
            names = sorted({e.rsplit(" ", 1)[0] for e in PAPER_LOCKS})
            warnings.warn(f"{model_path}: no marker is locked (the model has none of {', '.join(names)}; give "
                          "--lock): without anchors the marker placement is not unique", RefineWarning, stacklevel=2)
    if tilt_weight and "pelvis_tilt" not in model_obj.coordinate_names:
        tilt_weight = 0.0
    return paths, model_path, model_obj, list(locked), tilt_weight


def run_subject(subject, model=None, output=None, report=None, log=None, n_fit: int = 3,
                method: str = "gradient", locked=None, tilt_weight: float = 10.0, quiet: bool = True):
    """``python -m osimlite.refine --subject DIR_OR_GLOB`` without a setup file (inputs as
    :func:`subject_inputs`); outputs default to ``<model>_refined.osim``,
    ``<model>_refine_report.json/.txt`` and ``<model>_refine.log`` in the working directory."""
    from .subject import refine_subject
    paths, model_path, model_obj, locked, tilt_weight = subject_inputs(subject, model, locked, tilt_weight)
    stem = model_path.stem
    out_model = Path(output) if output else Path(f"{stem}_refined.osim")
    if out_model.exists() and out_model.resolve() == model_path.resolve():
        raise WriteError(f"{out_model}: refusing to overwrite the input model; choose another --output")
    lines = []
    res = refine_subject(paths, model=model_obj, n_fit=n_fit, method=method, tilt_weight=tilt_weight,
                         locked=list(locked), log=lines.append, progress=not quiet)
    rep = Path(report) if report else Path(f"{stem}_refine_report.json")
    lg = Path(log) if log else Path(f"{stem}_refine.log")
    write_refine_outputs(res, out_model, rep, lg, lines, protect=(model_path, *paths),
                         extra=dict(subject=str(subject), model_file=str(model_path)))
    return res


def write_refine_outputs(res, out_model, report, log, lines, protect=(), extra=None) -> None:
    """The refined model, the JSON report with its .txt summary, and the search log (each
    written atomically, never over an input); ``res.written`` lists them."""
    res.written = [Path(p) for p in (out_model, report, Path(report).with_suffix(".txt") if report else None, log)
                   if p is not None]
    if out_model is not None:
        if any(Path(p).resolve() == Path(out_model).resolve() for p in protect if p is not None):
            raise WriteError(f"{out_model}: refusing to overwrite an input file; choose another output")
        res.model.save(out_model)
    if report is not None:
        data = res.report()
        data.update(extra or {})
        data["output_model_file"] = str(out_model) if out_model else None
        with atomic_write(report, protect=protect) as fh:
            json.dump(data, fh, indent=1)
        with atomic_write(Path(report).with_suffix(".txt"), protect=protect) as fh:
            fh.write(res.summary() + "\n")
    if log is not None:
        with atomic_write(log, protect=protect) as fh:
            fh.write("\n".join(lines) + "\n")


# ====================================================================== stages (amputee workflow)
def _stage_input(s, path, previous):
    """The model a stage refines: the previous stage's output when the setup asks for it and
    one is given, else its ``model_file``. Returns (model, path of its file)."""
    from ..formats.osim import read_model
    if s.model_from_previous_stage and previous is not None:
        model, model_path = previous
        return model.copy(), Path(model_path) if model_path is not None else None
    model_path = s.resolve(s.model_file, "model_file")
    if model_path is None:
        hint = " (it takes the previous stage's output only when run after it: give both setups)" \
            if s.model_from_previous_stage else ""
        raise OsimliteError(f"{path}: the setup names no model_file{hint}")
    return read_model(model_path), model_path


def joint_frame_side(model, joint: str, frame: str) -> str:
    """``parent`` or ``child`` for a ``<JointPlacement>`` frame given as either word or as the
    name of one of the joint's two bodies: the joint frame fixed in that body. (The toolbox's
    JOINT_CENTER/ORIENT are the frame in the OpenSim 3.x owner body, ``<location>`` /
    ``<orientation>``; in a 3.x joint with ``<reverse>true</reverse>``, as A01's socket, that
    frame is the joint's parent frame once the model is read as OpenSim reads it.)"""
    from .problem import RefineError
    if frame in ("parent", "child"):
        return frame
    try:
        j = model.joint(joint)
    except Exception as exc:  # ModelError naming the joints that exist
        raise RefineError(f"<JointPlacement name={joint!r}>: {exc}") from None
    kin = model.kinematics
    bodies = {}
    for side, path in (("parent", j.parent_frame), ("child", j.child_frame)):
        b = kin.frame_in_base(path)[0]
        bodies[side] = "ground" if b < 0 else model.bodies[b].name
    hits = [side for side, b in bodies.items() if b == frame]
    if len(hits) != 1:
        raise RefineError(f"<JointPlacement name={joint!r}>: <frame> must be parent, child or one of the joint's "
                          f"bodies ({bodies['parent']}, {bodies['child']}), got {frame!r}")
    return hits[0]


def _side_lock(entry: str, sides: dict) -> str:
    name, _, par = entry.rpartition(" ")
    return f"{sides[name]} {par}" if name in sides else entry


def joint_moves(res) -> dict:
    """Each placed joint frame's change, in mm (translation, its length) and degrees
    (orientation, body-fixed XYZ, and the largest component)."""
    out = {}
    for key, d in res.joint_changes.items():
        d = np.asarray(d, dtype=float)
        out[key] = {"translation_mm": [round(float(v) * 1000, 4) for v in d[:3]],
                    "distance_mm": round(float(np.linalg.norm(d[:3])) * 1000, 4),
                    "orientation_deg": [round(float(np.degrees(v)), 4) for v in d[3:]],
                    "max_rotation_deg": round(float(np.degrees(np.abs(d[3:]).max())), 4)}
    return out


class StagesResult(list):
    """The results of a chain of stages (one :class:`RefineResult` each, in order)."""

    @property
    def worse_trials(self) -> list[str]:
        """Trials any stage made worse (``stage k: name``)."""
        return [f"stage {k}: {t}" for k, r in enumerate(self, start=1) for t in r.worse_trials]

    def summary(self) -> str:
        parts = []
        for k, r in enumerate(self, start=1):
            parts.append(f"stage {k}: " + r.summary())
            for key, mv in joint_moves(r).items():
                parts.append(f"  joint frame {key}: moved {mv['distance_mm']:.2f} mm "
                             f"({', '.join(f'{v:+.2f}' for v in mv['translation_mm'])} mm), rotated "
                             f"{', '.join(f'{v:+.3f}' for v in mv['orientation_deg'])} deg")
        return "\n".join(parts)


def run_refine_stages(paths, method=None, threshold_mm=None, quiet: bool = True) -> StagesResult:
    """Run stage setups in order (``python -m osimlite.refine stage1.xml stage2.xml``). A stage
    with ``<model_from_previous_stage>true`` refines the previous stage's refined model (its
    ``model_file`` is then only used when the stage runs alone); every stage writes its own
    outputs. ``method``/``threshold_mm`` override every stage."""
    from ..formats.osim import model_to_bytes, read_model_bytes
    from .setup import read_refine_setup
    results = StagesResult()
    previous = None
    for k, p in enumerate(paths):
        s = read_refine_setup(p)
        if s.stages:
            raise OsimliteError(f"{p}: a stage file cannot itself list <stages>")
        res = run_refine_setup(p, method, threshold_mm, quiet=quiet, previous=previous)
        out = s.output(s.output_model_file)
        # the next stage starts from this stage's model exactly as saved (its own lock states,
        # not the ones this stage used for its IK)
        previous = (read_model_bytes(model_to_bytes(res.model), out), out)
        results.append(res)
    return results


def run_demo(out_dir=None, quiet=False) -> int:
    """Copy the shipped demo to ``out_dir`` (or a temporary folder), refine, print recovery."""
    from .. import demo
    work = Path(out_dir) if out_dir else Path(tempfile.mkdtemp(prefix="osimlite-demo-"))
    work.mkdir(parents=True, exist_ok=True)
    for f in demo.DEMO_DIR.iterdir():
        if f.is_file():
            shutil.copy2(f, work / f.name)
    truth = json.loads((work / "truth.json").read_text())
    res = run_refine_setup(work / "demo_refine_setup.xml", quiet=quiet)
    print(f"osimlite demo: refined {len(res.displacements)} cluster markers of a synthetic two-leg model on a "
          f"{len(res.before[0].per_marker_mm) if res.before else 0}-marker walking trial "
          f"({res.evaluations} IK evaluations, {res.seconds:.2f} s).")
    print(f"{'marker':22s} {'displaced by (mm)':>20s} {'error before':>13s} {'error after':>12s}")
    worst_displaced = 0.0
    for name, true_loc in truth["true_locations"].items():
        if name not in res.displacements:
            continue
        before = np.linalg.norm(res.model.marker_location(name) - res.displacements[name] - np.array(true_loc)) * 1000
        after = np.linalg.norm(res.model.marker_location(name) - np.array(true_loc)) * 1000
        disp = truth["displaced_by"].get(name)
        if disp is not None:
            worst_displaced = max(worst_displaced, after)
        tag = f"{np.linalg.norm(disp) * 1000:8.1f}" if disp is not None else "       -"
        print(f"{name:22s} {tag:>20s} {before:10.2f} mm {after:9.2f} mm")
    b, a = res.before[0], res.after[0]
    print(f"IK marker RMS on the trial: {b.rms_mm:.2f} mm -> {a.rms_mm:.2f} mm; the displaced markers end "
          f"{worst_displaced:.2f} mm or less from their true locations.")
    print(f"outputs in {work}: demo_refined.osim, demo_refine_report.json/.txt, demo_refine.log")
    return 0 if worst_displaced <= 2.0 else 1


