"""The refinement setup file (``<MarkerRefinementTool>``, OpenSim style), documented in
``docs/refine.md``. Paths are relative to the setup file's folder, then the working directory.
"""
from __future__ import annotations

from contextvars import ContextVar
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import ReadError, combine_errors
from ..ik.setup import UNASSIGNED, find_tool, parse_ik_tool, read_ik_setup, resolve_input
from .objective import Penalty
from ..xmlsafe import child, children, text

TEMPLATE = """<?xml version="1.0" encoding="UTF-8" ?>
<!-- osimlite marker refinement setup: python -m osimlite.refine THIS_FILE
     Paths are relative to this file's folder (then the working directory).
     Lengths in metres unless a property says mm; angles in radians. -->
<OpenSimDocument Version="40000">
	<MarkerRefinementTool name="S01_refine">
		<!-- The model whose markers are refined (never overwritten). -->
		<model_file>../models/S01_RRA_Model_newmass.osim</model_file>
		<!-- Trials the objective is summed over: an IK setup each (it gives the .trc, the marker
		     weights and the time range); <marker_file> and <time_range> may override it, or an
		     <InverseKinematicsTool> element may be written inline instead. -->
		<trials>
			<Trial name="S01_PSF_T06">
				<ik_setup_file>S01_PSF_T06_IK_Settings.xml</ik_setup_file>
				<!-- <time_range>0.43 1.53833</time_range> -->
			</Trial>
		</trials>
		<!-- Trials held out of the objective: their IK RMS is tracked during the search and
		     scored before and after; a trial that got worse is flagged (and fails with
		     the strict option). Without any, the report says "not validated". -->
		<validation_trials>
			<ik_setup_file>S01_PSF_T09_IK_Settings.xml</ik_setup_file>
		</validation_trials>
		<!-- Trials only scored before and after (RMS and max error per trial and per marker). -->
		<evaluation_trials>
		</evaluation_trials>
		<!-- Subject mode instead of <trials>: every IK setup of the subject (a folder or a glob,
		     relative to this file); <n_fit_trials> of them, spanning the conditions, are fitted
		     and the others validate.
		<subject>../ik_setup</subject>
		<n_fit_trials>3</n_fit_trials> -->
		<!-- Markers to refine, in search order; empty = every marker with an applied IK task. -->
		<markers></markers>
		<!-- Marker coordinates that stay fixed ("<marker> <x|y|z>"), one per <lock>. -->
		<locked_marker_coordinates>
			<lock>Sternum x</lock> <lock>Sternum y</lock> <lock>Sternum z</lock>
			<lock>R.ASIS x</lock> <lock>R.ASIS y</lock> <lock>R.ASIS z</lock>
			<lock>L.ASIS x</lock> <lock>L.ASIS y</lock> <lock>L.ASIS z</lock>
		</locked_marker_coordinates>
		<!-- Joint frames placed by the search (amputee workflow); <frame> is parent, child or the
		     name of one of the joint's bodies (the frame fixed in it), e.g.
		<joints>
			<JointPlacement name="socket">
				<frame>pylon_socket</frame>
				<locked>rx ry</locked>
			</JointPlacement>
		</joints> -->
		<!-- Coordinate lock states for the IK during refinement (true = locked at default). -->
		<coordinate_locks>
			<!-- <CoordinateLock name="mtp_angle_r">false</CoordinateLock> -->
		</coordinate_locks>
		<!-- toolbox: sum over frames 3..N-3 of (1000*TSE)^2 + penalties (Price et al.'s code);
		     least_squares: the IK objective summed over all frames, in mm^2, + penalties. -->
		<objective>toolbox</objective>
		<!-- k in k*mean(pelvis_tilt in degrees^2); 0 = no tilt penalty. -->
		<tilt_weight>10</tilt_weight>
		<tilt_coordinate>pelvis_tilt</tilt_coordinate>
		<!-- More coordinate penalties: weight*mean over frames of (q - target)^2, q in degrees
		     (rotational) or mm (translational); frames = IK frame indices, empty = all.
		<penalties>
			<CoordinatePenalty name="socket_flexion"><weight>30</weight><frames>40</frames><target>0</target></CoordinatePenalty>
		</penalties> -->
		<!-- Penalties applied only when <optimize_zeros> is true (the toolbox's optZerosFlag), e.g. the
		     amputee workflow's socket flexion at row flexionZero (= frame flexionZero - 1) and pistoning:
		<optimize_zeros>true</optimize_zeros>
		<zero_penalties>
			<CoordinatePenalty name="socket_flexion"><weight>20</weight><frames>39</frames></CoordinatePenalty>
			<CoordinatePenalty name="socket_ty"><weight>10</weight><frames>0</frames></CoordinatePenalty>
		</zero_penalties> -->
		<!-- Write <coordinate_locks> into the saved model (default false: it keeps its own):
		<save_coordinate_locks>true</save_coordinate_locks> -->
		<!-- Stages: when run after another stage (python -m osimlite.refine stage1.xml stage2.xml),
		     refine its output instead of <model_file>:
		<model_from_previous_stage>true</model_from_previous_stage> -->
		<!-- gradient (derivatives, seconds) or pattern (the paper's fixed-step search). -->
		<method>gradient</method>
		<!-- Pattern search steps: markers and joint locations (m), joint orientations (rad). -->
		<step_size>0.001</step_size>
		<angle_step_size>0.005</angle_step_size>
		<!-- Pattern search convergence threshold (mm). -->
		<convergence_threshold>5</convergence_threshold>
		<!-- Safeguards (docs/refine.md): the largest distance a marker may move (m, Euclidean)
		     and the weight of the displacement prior (lambda: moving every searched marker 10 mm
		     costs lambda x the starting objective). Empty = the method's default: gradient
		     0.08 m and 0.02; pattern none (the paper's search). 0 disables. With validation
		     trials the gradient method starts from this lambda and lets the validation RMS
		     choose along lambda, lambda/10, lambda/100, lambda/1000.
		     <max_marker_displacement> (m) adds an optional per-axis box for the gradient method. -->
		<max_marker_move></max_marker_move>
		<regularization></regularization>
		<!-- With validation trials, the gradient method keeps the iterate with the best mean
		     validation RMS among those where no validation trial is worse (default true). -->
		<early_stopping></early_stopping>
		<!-- Outputs (relative to this file). -->
		<output_model_file>S01_refined.osim</output_model_file>
		<report_file>S01_refine_report.json</report_file>
		<log_file>S01_refine.log</log_file>
	</MarkerRefinementTool>
</OpenSimDocument>
"""


@dataclass
class TrialSpec:
    """A trial: its IK setup (or an inline one), with optional overrides."""
    name: str
    setup: object                          # IKSetup
    marker_file: str | None = None
    time_range: tuple | None = None


@dataclass
class JointPlacement:
    joint: str
    frame: str = "child"
    locked: list = field(default_factory=list)


@dataclass
class RefineSetup:
    """The contents of a ``<MarkerRefinementTool>`` setup file."""
    path: Path
    name: str = ""
    model_file: str | None = None
    trials: list = field(default_factory=list)
    evaluation_trials: list = field(default_factory=list)
    markers: list | None = None
    locked: list = field(default_factory=list)
    joints: list = field(default_factory=list)
    coordinate_locks: dict = field(default_factory=dict)
    objective: str = "toolbox"
    tilt_weight: float = 10.0
    tilt_coordinate: str = "pelvis_tilt"
    penalties: list = field(default_factory=list)
    method: str = "gradient"
    step_size: float = 0.001
    angle_step_size: float = 0.005
    convergence_threshold_mm: float = 5.0
    max_marker_displacement: float | None = None
    validation_trials: list = field(default_factory=list)   # see _read_validation_and_subject
    subject: str | None = None
    n_fit_trials: int = 3
    scale_setup_file: str | None = None   # a ScaleTool setup run first: its placed model is refined
    max_marker_move: float | None = None
    regularization: float | None = None
    early_stopping: bool | None = None
    output_model_file: str | None = None
    report_file: str | None = None
    log_file: str | None = None
    lines: dict = field(default_factory=dict)
    # ---- stages (amputee workflow, docs/refine.md "Stages"); see _read_stage_settings
    stages: list = field(default_factory=list)          # stage setup files (Paths), run in order
    model_from_previous_stage: bool = False             # input = the previous stage's output
    optimize_zeros: bool = False                        # the toolbox's optZerosFlag
    zero_penalties: list = field(default_factory=list)  # Penalty, applied only if optimize_zeros
    save_coordinate_locks: bool = False                 # write <coordinate_locks> into the output

    @property
    def directory(self) -> Path:
        return Path(self.path).parent

    def resolve(self, raw: str | None, what: str) -> Path | None:
        """An input path: the setup's folder, then the working directory; error lists both."""
        return resolve_input(raw, self.path, what, "MarkerRefinementTool", self.lines.get(what))

    def output(self, raw: str | None) -> Path | None:
        if raw is None or raw.strip() in UNASSIGNED:
            return None
        p = Path(raw.strip())
        return p if p.is_absolute() else self.directory / p


_COLLECT: ContextVar[list | None] = ContextVar("refine_setup_errors", default=None)


def _fail(exc: ReadError, default=None):
    """Raise ``exc``, or, while :func:`read_refine_setup` collects (every error of one file is
    reported together), record it and carry on with ``default``."""
    errors = _COLLECT.get()
    if errors is None:
        raise exc
    errors.append(exc)
    return default


def _num(el, tag, default, path):
    c = child(el, tag)
    if c is None or not (c.text or "").strip():
        return default
    try:
        return float(c.text.strip())
    except ValueError:
        where = "/MarkerRefinementTool" + (f"/{el.tag}[@name={el.get('name')!r}]"
                                           if el.tag != "MarkerRefinementTool" and el.get("name") else "")
        return _fail(ReadError(f"expected a number, got {c.text.strip()!r}", path=path, line=c.sourceline,
                               element=f"{where}/{tag}"), default)


def _ik_setup_path(setup: RefineSetup, raw: str | None, el, path) -> Path:
    """The IK setup a trial names (ReadError when empty/Unassigned or missing)."""
    f = setup.resolve(raw, "ik_setup_file")
    if f is None:
        raise ReadError("<ik_setup_file> is empty; expected the path of an InverseKinematicsTool setup", path=path,
                        line=el.sourceline, element="/MarkerRefinementTool/trials/ik_setup_file")
    return f


def _trial(el, setup: RefineSetup, path) -> TrialSpec:
    """<Trial> (or a bare <ik_setup_file>) → TrialSpec."""
    if el.tag == "ik_setup_file":
        f = _ik_setup_path(setup, (el.text or "").strip(), el, path)
        st = read_ik_setup(f)
        return TrialSpec(st.name or f.stem, st)
    if el.tag != "Trial":
        raise ReadError(f"expected <Trial> or <ik_setup_file>, got <{el.tag}>", path=path, line=el.sourceline)
    inline = child(el, "InverseKinematicsTool")
    if inline is not None:
        st = parse_ik_tool(inline, path)
    else:
        raw = text(el, "ik_setup_file")
        if not raw:
            raise ReadError("a <Trial> needs an <ik_setup_file> or an inline <InverseKinematicsTool>", path=path,
                            line=el.sourceline, element="/MarkerRefinementTool/trials/Trial")
        st = read_ik_setup(_ik_setup_path(setup, raw, el, path))
    tr = None
    raw_tr = text(el, "time_range")
    if raw_tr:
        parts = raw_tr.split()
        try:
            tr = (float(parts[0]), float(parts[1]))
        except (ValueError, IndexError):
            raise ReadError(f"<time_range> must hold two numbers, got {raw_tr!r}", path=path,
                            line=el.sourceline) from None
    mf = text(el, "marker_file")
    return TrialSpec(el.get("name") or st.name, st, mf or None, tr)


def read_refine_setup(path) -> RefineSetup:
    """Read a ``<MarkerRefinementTool>`` setup file. Every value error of the file (and every
    trial's IK setup that cannot be read) is reported in one ReadError."""
    path = Path(path)
    tool, _ = find_tool(path, "MarkerRefinementTool")
    errors: list[ReadError] = []
    token = _COLLECT.set(errors)
    try:
        s = _read_refine_tool(tool, path)
    finally:
        _COLLECT.reset(token)
    if errors:
        raise combine_errors(errors)
    return s


def _trials(el, s, path) -> list:
    out = []
    for e in children(el) if el is not None else []:
        try:
            out.append(_trial(e, s, path))
        except ReadError as exc:
            _fail(exc)
    return out


def _read_refine_tool(tool, path) -> RefineSetup:
    s = RefineSetup(path=path, name=tool.get("name", "") or "")
    for el in children(tool):
        s.lines[el.tag] = el.sourceline
    s.model_file = text(tool, "model_file") or None
    s.trials = _trials(child(tool, "trials"), s, path)
    s.evaluation_trials = _trials(child(tool, "evaluation_trials"), s, path)
    mk = text(tool, "markers")
    s.markers = mk.split() if mk else None
    locks = child(tool, "locked_marker_coordinates")
    if locks is not None:
        s.locked = [" ".join((c.text or "").split()) for c in children(locks, "lock")]
        s.lines.update({f"lock:{' '.join((c.text or '').split())}": c.sourceline for c in children(locks, "lock")})
        if not s.locked and (locks.text or "").strip():  # also accept "Sternum x; Sternum y"
            s.locked = [" ".join(x.split()) for x in locks.text.split(";") if x.strip()]
    joints = child(tool, "joints")
    for j in children(joints, "JointPlacement") if joints is not None else []:
        s.joints.append(JointPlacement(j.get("name", ""), text(j, "frame", "child") or "child",
                                       (text(j, "locked", "") or "").split()))
    cl = child(tool, "coordinate_locks")
    for c in children(cl, "CoordinateLock") if cl is not None else []:
        val = (c.text or "").strip().lower()
        if val not in ("true", "false"):
            _fail(ReadError(f"expected true or false, got {val!r}", path=path, line=c.sourceline,
                            element=f"/MarkerRefinementTool/coordinate_locks/CoordinateLock[@name={c.get('name')!r}]"))
            continue
        s.coordinate_locks[c.get("name", "")] = val == "true"
    s.objective = (text(tool, "objective", "toolbox") or "toolbox").strip()
    s.tilt_weight = _num(tool, "tilt_weight", 10.0, path)
    s.tilt_coordinate = text(tool, "tilt_coordinate", "pelvis_tilt") or "pelvis_tilt"
    pens = child(tool, "penalties")
    for p in children(pens, "CoordinatePenalty") if pens is not None else []:
        frames = (text(p, "frames", "") or "").split()
        try:
            fr = [int(x) for x in frames] or None
        except ValueError:
            _fail(ReadError(f"expected integers, got {frames}", path=path, line=p.sourceline,
                            element=f"/MarkerRefinementTool/penalties/CoordinatePenalty[@name={p.get('name')!r}]/frames"))
            fr = None
        s.penalties.append(Penalty(p.get("name", ""), _num(p, "weight", 0.0, path), fr, _num(p, "target", 0.0, path)))
    s.method = (text(tool, "method", "gradient") or "gradient").strip()
    s.step_size = _num(tool, "step_size", 0.001, path)
    s.angle_step_size = _num(tool, "angle_step_size", 0.005, path)
    s.convergence_threshold_mm = _num(tool, "convergence_threshold", 5.0, path)
    s.max_marker_displacement = _num(tool, "max_marker_displacement", None, path)
    _read_validation_and_subject(tool, s, path)
    s.output_model_file = text(tool, "output_model_file") or None
    s.report_file = text(tool, "report_file") or None
    s.log_file = text(tool, "log_file") or None
    _read_stage_settings(tool, s, path)
    return s


# ====================================================================== stages (amputee workflow)
TOOLBOX_JOINT_AXES = {"JOINT_CENTER": ("tx", "ty", "tz"), "JOINT_ORIENT": ("rx", "ry", "rz")}


def toolbox_lock_name(entry: str, frames: dict | None = None) -> str:
    """The toolbox's joint pseudo-coordinate names ("socket_JOINT_CENTER z", "socket_JOINT_ORIENT
    x": the joint frame's location / body-fixed XYZ orientation in the joint's owner body) as
    osimlite's "socket/<frame> tz" / "socket/<frame> rx", <frame> that of the joint's
    ``<JointPlacement>`` (``frames``: joint → frame; default child); other entries unchanged."""
    parts = entry.rsplit(" ", 1)
    if len(parts) == 2 and parts[1] in ("x", "y", "z"):
        for key, names in TOOLBOX_JOINT_AXES.items():
            if parts[0].endswith("_" + key):
                joint = parts[0][:-len(key) - 1]
                return f"{joint}/{(frames or {}).get(joint, 'child')} {names['xyz'.index(parts[1])]}"
    return entry


def _penalty(p, path) -> Penalty:
    frames = (text(p, "frames", "") or "").split()
    try:
        fr = [int(x) for x in frames] or None
    except ValueError:
        raise ReadError(f"<frames> must be integers, got {frames}", path=path, line=p.sourceline) from None
    return Penalty(p.get("name", ""), _num(p, "weight", 0.0, path), fr, _num(p, "target", 0.0, path))


def _bool(tool, tag, default, path) -> bool:
    c = child(tool, tag)
    if c is None or not (c.text or "").strip():
        return default
    v = c.text.strip().lower()
    if v not in ("true", "false"):
        return _fail(ReadError(f"expected true or false, got {c.text.strip()!r}", path=path, line=c.sourceline,
                               element=f"/MarkerRefinementTool/{tag}"), default)
    return v == "true"


def _read_stage_settings(tool, s: RefineSetup, path) -> None:
    """The multi-stage elements: ``<stages>`` (stage setup files run in order),
    ``<model_from_previous_stage>``, ``<optimize_zeros>`` with its ``<zero_penalties>``, and the
    toolbox's pseudo-coordinate names in ``<locked_marker_coordinates>``."""
    st = child(tool, "stages")
    for el in children(st) if st is not None else []:
        if el.tag != "stage_file":
            raise ReadError(f"<stages> holds <stage_file> elements, got <{el.tag}>", path=path, line=el.sourceline,
                            element="/MarkerRefinementTool/stages")
        f = resolve_input((el.text or "").strip(), path, "stage_file", "MarkerRefinementTool", el.sourceline)
        if f is None:
            raise ReadError("empty <stage_file>", path=path, line=el.sourceline, element="/MarkerRefinementTool/stages")
        s.stages.append(f)
    s.model_from_previous_stage = _bool(tool, "model_from_previous_stage", False, path)
    s.optimize_zeros = _bool(tool, "optimize_zeros", False, path)
    s.save_coordinate_locks = _bool(tool, "save_coordinate_locks", False, path)
    zp = child(tool, "zero_penalties")
    s.zero_penalties = [_penalty(p, path) for p in children(zp, "CoordinatePenalty")] if zp is not None else []
    if s.optimize_zeros and not s.zero_penalties:
        raise ReadError("<optimize_zeros> is true but <zero_penalties> lists no <CoordinatePenalty>", path=path,
                        line=s.lines.get("optimize_zeros"), element="/MarkerRefinementTool/optimize_zeros")
    frames = {j.joint: j.frame for j in s.joints}
    s.locked = [toolbox_lock_name(e, frames) for e in s.locked]


def active_penalties(s: RefineSetup) -> list:
    """The stage's coordinate penalties: ``<penalties>`` plus, when ``<optimize_zeros>`` is true,
    ``<zero_penalties>`` (the toolbox's SOCKETcost)."""
    return list(s.penalties) + (list(s.zero_penalties) if s.optimize_zeros else [])
# ---------------------------------------------------------------- validation and subject mode
def _read_validation_and_subject(tool, s: RefineSetup, path) -> None:
    """``<validation_trials>`` (same forms as ``<trials>``), ``<subject>`` (a folder or glob of
    the subject's IK setups, relative to the setup file), ``<n_fit_trials>``,
    ``<max_marker_move>`` (m) and ``<regularization>`` (λ)."""
    s.validation_trials = _trials(child(tool, "validation_trials"), s, path)
    raw = text(tool, "subject")
    if raw:
        p = Path(raw.strip())
        s.subject = str(p if p.is_absolute() else s.directory / p)
    raw = text(tool, "scale_setup_file")
    if raw and raw.strip() not in ("", "Unassigned"):
        p = Path(raw.strip())
        p = p if p.is_absolute() else s.directory / p
        if not p.is_file():
            c = child(tool, "scale_setup_file")
            _fail(ReadError(f"expected an existing ScaleTool setup file, got {raw.strip()!r} (not found: {p})",
                            path=path, line=c.sourceline, element="/MarkerRefinementTool/scale_setup_file"))
        s.scale_setup_file = str(p)
    n = _num(tool, "n_fit_trials", 3, path)
    if n != int(n) or n < 1:
        c = child(tool, "n_fit_trials")
        _fail(ReadError(f"expected a whole number ≥ 1, got {c.text.strip()!r}", path=path,
                        line=c.sourceline, element="/MarkerRefinementTool/n_fit_trials"))
        n = 3
    s.n_fit_trials = int(n)
    s.max_marker_move = _num(tool, "max_marker_move", None, path)
    s.regularization = _num(tool, "regularization", None, path)
    es = (text(tool, "early_stopping", "") or "").strip().lower()
    if es not in ("", "true", "false"):
        c = child(tool, "early_stopping")
        _fail(ReadError(f"expected true or false, got {es!r}", path=path, line=c.sourceline,
                        element="/MarkerRefinementTool/early_stopping"))
        es = ""
    s.early_stopping = None if not es else es == "true"
