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
                     quiet: bool = True, previous=None):
    """Run a refinement setup file; writes the refined model, the report (JSON and .txt) and
    the log; returns the :class:`RefineResult`. A setup with ``<stages>`` runs its stage files
    in order (:func:`run_refine_stages`) and returns a :class:`StagesResult`. ``previous``:
    (model, path) of the previous stage's output, used when the setup says
    ``<model_from_previous_stage>true</model_from_previous_stage>``."""
    from .problem import Trial
    from .markers import refine_markers
    from .setup import active_penalties, read_refine_setup
    from ..ik.tool import setup_tasks
    s = read_refine_setup(path)
    if s.stages:
        return run_refine_stages(s.stages, method, threshold_mm, quiet=quiet)
    model, model_path = _stage_input(s, path, previous)
    out_model = Path(output) if output else s.output(s.output_model_file)
    if out_model is not None and out_model.exists() and model_path is not None and \
            out_model.resolve() == Path(model_path).resolve():
        raise WriteError(f"{out_model}: refusing to overwrite the input model; choose another output_model_file")
    own_locks = {name: model.coordinate(name).locked for name in s.coordinate_locks}
    for name, locked in s.coordinate_locks.items():
        model.coordinate(name).locked = locked

    def trial(spec):
        st = spec.setup
        w, ct = setup_tasks(st)
        mf = st.resolve_path(spec.marker_file or st.marker_file, "marker_file")
        return Trial(spec.name, mf, w, ct, spec.time_range or st.time_range, st.path)

    trials = [trial(t) for t in s.trials]
    if not trials:
        raise OsimliteError(f"{path}: <trials> lists no trial")
    evals = [trial(t) for t in s.evaluation_trials]
    sides = {f"{j.joint}/{j.frame}": f"{j.joint}/{joint_frame_side(model, j.joint, j.frame)}" for j in s.joints}
    joints = list(sides.values())
    locked = [_side_lock(e, sides) for e in s.locked] + [f"{sides[f'{j.joint}/{j.frame}']} {p}" for j in s.joints
                                                         for p in j.locked]
    lines = []
    meth = method or s.method
    res = refine_markers(model, trials, markers=s.markers, locked=locked, objective=s.objective,
                         tilt_weight=s.tilt_weight, tilt_coordinate=s.tilt_coordinate, method=meth,
                         threshold=(threshold_mm if threshold_mm is not None else s.convergence_threshold_mm) / 1000.0,
                         step=s.step_size, angle_step=s.angle_step_size, joints=joints, penalties=active_penalties(s),
                         max_displacement=s.max_marker_displacement, evaluation_trials=evals, log=lines.append,
                         progress=not quiet)
    if not s.save_coordinate_locks:  # the saved model keeps its own lock states
        for name, locked in own_locks.items():
            res.model.coordinate(name).locked = locked
    if out_model is not None:
        res.model.save(out_model)
    rep = Path(report) if report else s.output(s.report_file)
    if rep is not None:
        data = res.report()
        data.update(setup=str(path), model_file=str(model_path), output_model_file=str(out_model) if out_model else None)
        data["joint_moves"] = joint_moves(res)
        with atomic_write(rep, protect=tuple(x for x in (model_path, path) if x is not None)) as fh:
            json.dump(data, fh, indent=1)
        with atomic_write(rep.with_suffix(".txt"), protect=tuple(x for x in (model_path, path) if x is not None)) as fh:
            fh.write(res.summary() + "\n")
    lg = Path(log) if log else s.output(s.log_file)
    if lg is not None:
        with atomic_write(lg, protect=tuple(x for x in (model_path, path) if x is not None)) as fh:
            fh.write("\n".join(lines) + "\n")
    return res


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


