"""Findings and the rule registry of ``osimlite.validate``.

Every rule has a stable ID (``OSL<group><nn>``), a group, a default severity, a
one-line title and a fix hint. A :class:`Finding` is one occurrence of a rule in a
file; its severity may differ from the rule's default (e.g. a default value outside
its range is an error when the coordinate is clamped, a warning otherwise).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Iterable

SEVERITIES = ("error", "warning", "info")


from ..formats.checks import FILE_RULES, Rule  # noqa: E402 - the rules the tools apply too: one table


@dataclass
class Finding:
    """One problem found in one file."""
    rule: str
    severity: str
    file: str | None
    line: int | None
    element: str | None
    message: str
    hint: str | None = None

    def to_dict(self) -> dict:
        return asdict(self)

    @property
    def title(self) -> str:
        r = RULES.get(self.rule)
        return r.title if r else self.rule

    def sort_key(self) -> tuple:
        return (self.file or "", self.line or 0, self.rule, self.element or "", self.message)


#: Group name -> ID prefix, in documentation order.
GROUPS = {
    "internal": "OSL0",
    "document": "OSL10",
    "security": "OSL15",
    "references": "OSL2",
    "structure": "OSL3",
    "functions": "OSL4",
    "coordinates": "OSL5",
    "inertia": "OSL6",
    "markers": "OSL70",
    "units": "OSL75",
    "trial": "OSL8",
    "setup": "OSL9",
}

_R = [
    # internal
    Rule("OSL000", "internal", "error", "internal error in a check",
         "This is a bug in osimlite.validate; please report it with the file."),
    # document
    Rule("OSL101", "document", "error", "file cannot be read",
         "Check that the path exists and is readable."),
    Rule("OSL102", "document", "error", "not well-formed XML",
         "Fix the XML syntax at the reported line (unclosed tag, stray '&' or '<', bad encoding)."),
    Rule("OSL103", "document", "error", "not an OpenSim document",
         "The root must be <OpenSimDocument Version=\"40000\"> holding one <Model> or one tool "
         "(e.g. <InverseKinematicsTool>)."),
    Rule("OSL104", "document", "error", "unsupported document version",
         "OpenSim 4.6 reads Version 10901 and later (older than 30000 as info); re-save older files with OpenSim 3.3."),
    Rule("OSL105", "document", "warning", "document newer than OpenSim 4.6",
         "osimlite follows OpenSim 4.6 (Version 40600); check the file with the OpenSim that wrote it."),
    Rule("OSL106", "document", "error", "malformed property value",
         "Write the expected number of finite numbers (or true/false) in the property."),
    Rule("OSL107", "document", "warning", "file too large; checks skipped",
         "Split the file, or validate it with a larger limit (OSIMLITE_VALIDATE_MAX_MB)."),
    Rule("OSL108", "document", "info", "document kind not checked",
         "Only models, IK, Scale and refinement setups, .trc trials and .mot/.sto motions are checked in depth."),
    Rule("OSL109", "document", "error", "model cannot be loaded by osimlite",
         "Fix the reported problem; kinematic checks (marker distances, units) need a loadable model."),
    Rule("OSL110", "document", "warning", "absurdly long attribute value",
         "Names and attributes are a few dozen characters; a value this long is an export or copy-paste accident "
         "(OpenSim loads it): shorten it."),
    # security
    Rule("OSL151", "security", "error", "XML entity declarations",
         "Remove the <!DOCTYPE ...> block with <!ENTITY>; OpenSim files never need entities and "
         "osimlite refuses to expand them (billion-laughs, XXE)."),
    Rule("OSL152", "security", "error", "external DTD, entity or XInclude reference",
         "Remove the SYSTEM/PUBLIC identifier or xi:include; osimlite never loads external resources."),
    # references
    Rule("OSL201", "references", "error", "dangling frame or body reference",
         "Point the socket/body at an existing body or frame path, e.g. /bodyset/femur_r or /ground."),
    Rule("OSL202", "references", "error", "dangling coordinate reference",
         "Name a coordinate the model (or, for a TransformAxis, the joint) defines."),
    Rule("OSL203", "references", "error", "IK marker task names a marker not in the model",
         "Rename the task to a model marker, add the marker to the model, or remove the task."),
    Rule("OSL204", "references", "error", "IK coordinate task names a coordinate not in the model",
         "Rename the task to a model coordinate or remove it (OpenSim aborts the run)."),
    Rule("OSL205", "references", "error", "dangling reference to another component",
         "Point the socket/property at an existing component (wrap object, actuator, ...)."),
    # structure
    Rule("OSL301", "structure", "error", "duplicate name",
         "Give every body, joint, coordinate, marker, frame, constraint, force and task a unique name."),
    Rule("OSL302", "structure", "error", "body not connected to ground by joints",
         "Give the body a joint whose parent chain reaches ground."),
    Rule("OSL303", "structure", "warning", "kinematic loop",
         "OpenSim 4.6 closes a joint loop itself (it splits the body and welds the halves), but osimlite evaluates "
         "tree-structured models only: use OpenSim for this model, or close the loop with a constraint."),
    Rule("OSL304", "structure", "error", "collinear or degenerate CustomJoint axes",
         "Use three non-parallel rotation axes and three non-parallel translation axes (OpenSim refuses "
         "collinear axes)."),
    Rule("OSL305", "structure", "warning", "component osimlite cannot evaluate (affects kinematics)",
         "osimlite's kinematics/IK ignore this component, so results differ from OpenSim's; remove it or "
         "use OpenSim for this model."),
    Rule("OSL306", "structure", "info", "components osimlite ignores (kinematics unaffected)",
         "Nothing to do for kinematics and IK."),
    Rule("OSL307", "structure", "error", "wrong number of coordinates for the joint type",
         "List exactly as many coordinates as the joint type has degrees of freedom."),
    # functions
    Rule("OSL401", "functions", "error", "TransformAxis names a coordinate but has no function",
         "Add a <function> (e.g. LinearFunction 1 0); without one OpenSim uses Constant(0) and the coordinate "
         "silently does nothing."),
    Rule("OSL402", "functions", "error", "function x values not strictly increasing",
         "Sort the x (and matching y) values and remove repeated x."),
    Rule("OSL403", "functions", "error", "function x/y length mismatch",
         "Give <x> and <y> the same number of values."),
    Rule("OSL404", "functions", "error", "function has too few points",
         "Give splines at least 2 points (GCVSpline: 2 x half_order)."),
    Rule("OSL405", "functions", "error", "unknown function type",
         "Use an OpenSim function: Constant, LinearFunction, PolynomialFunction, SimmSpline, GCVSpline, "
         "PiecewiseLinearFunction, PiecewiseConstantFunction, MultiplierFunction, Sine, StepFunction."),
    Rule("OSL406", "functions", "error", "malformed function parameters",
         "Write finite numbers with the count the function type expects."),
    # coordinates
    Rule("OSL501", "coordinates", "warning", "coordinate default value outside its range",
         "Move default_value inside range (OpenSim refuses the model when the coordinate is clamped)."),
    Rule("OSL502", "coordinates", "error", "coordinate range min > max",
         "Write the range as 'min max'."),
    Rule("OSL503", "coordinates", "warning", "prescribed coordinate without a prescribed_function",
         "Add a prescribed_function or set prescribed to false (OpenSim silently ignores the flag)."),
    Rule("OSL504", "coordinates", "warning", "coordinate used by no TransformAxis",
         "Name the coordinate in a TransformAxis of its CustomJoint, or remove it; as is it moves nothing."),
    # inertia
    Rule("OSL601", "inertia", "error", "non-positive mass",
         "Give the body a positive mass (a massless leaf body makes the mass matrix singular)."),
    Rule("OSL602", "inertia", "warning", "inertia not positive definite",
         "Principal moments must be >= 0 (about the mass centre, kg m^2); check signs of the products."),
    Rule("OSL603", "inertia", "info", "inertia violates the triangle inequality",
         "Each principal moment must be <= the sum of the other two; this inertia is physically impossible (it matters "
         "for dynamics only: kinematics and IK never use it, and OpenSim's own gait2392 toes carry it)."),
    # markers
    Rule("OSL701", "markers", "warning", "marker implausibly far from its body",
         "Check the marker's body (socket_parent_frame/body) and that its location is in metres."),
    Rule("OSL702", "markers", "warning", "marker attached to ground",
         "Attach the marker to the body it sits on; a ground marker never moves with the model."),
    # units
    *(r for r in FILE_RULES if r.id == "OSL751"),
    Rule("OSL752", "units", "error", "TRC Units not accepted by OpenSim",
         "Use one of mm, millimeters, cm, centimeters, m, meters (or their upper-case forms)."),
    Rule("OSL753", "units", "warning", "model length_units not meters",
         "OpenSim ignores length_units and reads every length in metres; convert the model to metres."),
    Rule("OSL754", "units", "warning", "model dimensions implausible for metres",
         "Segment lengths look like millimetres or centimetres; convert the model to metres."),
    Rule("OSL755", "units", "warning", "trial and model scales disagree",
         "The trial's marker cloud is much larger/smaller than the model's: check the TRC Units."),
    # trial
    Rule("OSL801", "trial", "error", "trial or motion file cannot be read",
         "Fix the file layout (see docs/formats.md); OpenSim rejects it too."),
    Rule("OSL802", "trial", "warning", "file layout OpenSim handles differently",
         "Rewrite the file in OpenSim's layout (tab-separated, consistent header)."),
    *(r for r in FILE_RULES if r.id == "OSL803"),
    *(r for r in FILE_RULES if r.id == "OSL804"),
    Rule("OSL805", "trial", "warning", "marker has large gaps",
         "Fill the gaps (interpolate in the capture software) or lower the marker's weight."),
    Rule("OSL806", "trial", "error", "frame with every marker missing",
         "OpenSim's IK aborts the whole run on such a frame; trim the time range or fill the data."),
    Rule("OSL807", "trial", "warning", "marker with an IK task missing from the trial",
         "OpenSim silently ignores the task; fix the TRC label or the task name."),
    Rule("OSL808", "trial", "info", "trial markers that match no model marker",
         "These columns are ignored by IK; rename them to model markers if they are meant to be used."),
    Rule("OSL809", "trial", "error", "no trial marker matches a model marker",
         "OpenSim aborts ('Marker data does not correspond to any model markers'); check names and model."),
    Rule("OSL810", "trial", "info", "model markers with no data in the trial",
         "These model markers take no part in IK for this trial."),
    Rule("OSL811", "trial", "error", "trial has no data rows",
         "Export the trial again with its frames; OpenSim 4.6 hangs on a .trc whose header is complete but has no "
         "rows."),
    Rule("OSL812", "trial", "error", "malformed or infinite number in the data",
         "Write plain numbers (12.34) and leave missing values empty or NaN; OpenSim reads only the numeric prefix of "
         "a cell such as 12.3.4, osimlite reads it as missing."),
    Rule("OSL813", "trial", "error", "text encoding OpenSim reads differently",
         "Save the file as UTF-8 without a byte-order mark (not UTF-16, not Latin-1)."),
    Rule("OSL814", "trial", "warning", "motion without inDegrees",
         "Add inDegrees=yes (or no) to the header; without it OpenSim's Storage takes rotations as radians while "
         "motion files are usually in degrees."),
    # setup
    Rule("OSL901", "setup", "error", "invalid IK setup property",
         "Fix the value (numbers for accuracy/weights/time_range, true/false for flags, a known value_type)."),
    Rule("OSL902", "setup", "warning", "time_range outside the data",
         "Choose a time_range inside the trial's time column (an error when they do not overlap)."),
    Rule("OSL903", "setup", "warning", "no time_range",
         "Add <time_range>start end</time_range>; without it OpenSim stops at t = 2 s."),
    Rule("OSL904", "setup", "warning", "task weight zero or negative",
         "Give applied tasks a positive weight (weight defaults to 0 when omitted)."),
    Rule("OSL905", "setup", "error", "no usable marker task",
         "Enable (apply=true) marker tasks with positive weights; with every task disabled OpenSim silently tracks "
         "every TRC marker with weight 1, and with every weight 0 its IK fails."),
    Rule("OSL906", "setup", "error", "model_file does not resolve",
         "Point model_file at the .osim (relative to the setup folder or the working directory)."),
    Rule("OSL907", "setup", "error", "marker_file does not resolve",
         "Point marker_file at the .trc (relative to the setup folder)."),
    Rule("OSL908", "setup", "error", "coordinate_file missing or incomplete for from_file tasks",
         "Set coordinate_file to a .mot/.sto with a column for every from_file coordinate task."),
    Rule("OSL909", "setup", "info", "model_file resolved relative to the setup folder",
         "OpenSim 4.6 resolves model_file against the process working directory: run it from the setup "
         "folder or use a path relative to where you run it."),
    Rule("OSL910", "setup", "warning", "coordinate task on a locked coordinate",
         "OpenSim drops tasks on locked coordinates and keeps the default value; unlock it or remove the task."),
    Rule("OSL912", "setup", "error", "invalid refinement setup",
         "Fix the value or the path at the reported line (numbers, true/false, existing IK setup files); every error "
         "of the file is listed, as osimlite refine reports them."),
    Rule("OSL911", "setup", "error", "output folder does not exist",
         "Create the folder, or point output_motion_file at an existing folder: OpenSim 4.6 runs IK but cannot "
         "write the motion, and the result is lost."),
]

# ScaleTool setups: the Scale tool's own checks (osimlite/scale/checks.py), one rule per check
_R += [
    Rule("OSL951", "setup", "error", "ScaleTool input missing or unreadable",
         "Point model_file, marker_set_file, marker_file and coordinate_file at existing files (relative "
         "paths are resolved against the setup's folder)."),
    Rule("OSL952", "setup", "error", "ScaleTool has nothing to do",
         "Set <apply>true</apply> in the ModelScaler and/or the MarkerPlacer."),
    Rule("OSL953", "setup", "error", "subject mass is not a mass",
         "Give the subject's mass in kg, or -1 to keep the model's masses."),
    Rule("OSL954", "setup", "warning", "measurement names a marker missing from the model or the trial",
         "OpenSim skips such a measurement (its bodies keep factor 1): fix the marker name."),
    Rule("OSL955", "setup", "warning", "measurement markers missing (NaN) over the time range",
         "OpenSim skips the measurement: choose a time range where both markers are seen."),
    Rule("OSL956", "setup", "warning", "measurement without marker pairs",
         "Add a MarkerPair or remove the measurement."),
    Rule("OSL957", "setup", "warning", "scale names no body of the model",
         "Use a body name of the model in <BodyScale name> / <Scale><segment>; OpenSim ignores others."),
    Rule("OSL958", "setup", "error", "ScaleTool time_range outside the static trial",
         "Give a time range (s) inside the static trial's times."),
    Rule("OSL959", "setup", "error", "IK coordinate task names no coordinate",
         "Use a coordinate name of the model (OpenSim stops with an exception)."),
    Rule("OSL960", "setup", "warning", "IK marker task names a marker missing from the model or the trial",
         "The task is ignored; fix the name or remove the task."),
    Rule("OSL961", "setup", "error", "ScaleTool output would overwrite an input",
         "Name the outputs differently from the inputs."),
]
SCALE_RULES = {"unreadable": "OSL951", "nothing-to-do": "OSL952", "mass": "OSL953", "measurement-marker": "OSL954",
               "measurement-nan": "OSL955", "measurement-empty": "OSL956", "unknown-body": "OSL957",
               "time-range": "OSL958", "task-coordinate": "OSL959", "task-marker": "OSL960", "overwrite": "OSL961"}
RULES: dict[str, Rule] = {r.id: r for r in _R}


def rule(rule_id: str) -> Rule:
    """The registered rule ``rule_id`` (KeyError if unknown)."""
    return RULES[rule_id]


def expand_patterns(patterns: Iterable[str] | str | None) -> list[str] | None:
    """Normalise a select/ignore spec: comma/space separated codes, code prefixes or group names.

    Returns None for "no restriction". Raises ValueError for a pattern that matches no rule.
    """
    if patterns is None:
        return None
    if isinstance(patterns, str):
        patterns = [patterns]
    out: list[str] = []
    for p in patterns:
        for tok in str(p).replace(",", " ").split():
            t = tok.strip()
            if not t:
                continue
            if t.lower() in GROUPS:
                out.extend(r.id for r in _R if r.group == t.lower())
                continue
            t = t.upper()
            if t == "ALL":
                t = "OSL"
            if not any(r.startswith(t) for r in RULES):
                raise ValueError(f"unknown rule or group {tok!r}; expected a code such as OSL201, a prefix such "
                                 f"as OSL2, or a group ({', '.join(GROUPS)})")
            out.append(t)
    return out


def selected(rule_id: str, select: list[str] | None, ignore: list[str] | None) -> bool:
    """Whether findings of ``rule_id`` pass the select/ignore filters (prefix match)."""
    if select is not None and not any(rule_id.startswith(p) for p in select):
        return False
    if ignore and any(rule_id.startswith(p) for p in ignore):
        return False
    return True


class Reporter:
    """Collects findings; every check runs inside :meth:`guard` so a crash becomes OSL000."""

    def __init__(self) -> None:
        self.findings: list[Finding] = []
        self._seen: set[tuple] = set()

    def add(self, rule_id: str, message: str, file: str | None, line: int | None = None,
            element: str | None = None, severity: str | None = None, hint: str | None = None) -> Finding:
        r = RULES[rule_id]
        f = Finding(rule_id, severity or r.severity, file, line, element, message, hint or r.hint)
        key = (f.rule, f.file, f.line, f.element, f.message)
        if key not in self._seen:
            self._seen.add(key)
            self.findings.append(f)
        return f

    def has(self, file: str | None, rule_prefix: str = "", severity: str | None = None) -> bool:
        return any(f.file == file and f.rule.startswith(rule_prefix) and (severity is None or f.severity == severity)
                   for f in self.findings)

    def guard(self, file: str | None, what: str):
        return _Guard(self, file, what)


class _Guard:
    def __init__(self, rep: Reporter, file: str | None, what: str):
        self.rep, self.file, self.what = rep, file, what

    def __enter__(self):
        return self

    def __exit__(self, et, ev, tb):
        if et is None:
            return False
        if issubclass(et, (KeyboardInterrupt, SystemExit, GeneratorExit)):
            return False
        self.rep.add("OSL000", f"check '{self.what}' failed: {et.__name__}: {ev}", self.file)
        return True
