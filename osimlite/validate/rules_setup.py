"""Rules for InverseKinematicsTool setup files.

The setup XML is walked here (so every bad task is reported); paths are resolved with
:meth:`osimlite.ik.setup.IKSetup.resolve_path` (setup folder, then working directory) and
:func:`osimlite.ik.setup.read_ik_setup` is run as a cross-check.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import ReadError
from ..fileio import exists, is_dir
from ..ik.setup import OPENSIM_DEFAULT_TIME_RANGE, UNASSIGNED, VALUE_TYPES, IKSetup, read_ik_setup, resolve_input
from .findings import Reporter
from .rules_model import LATEST_VERSION, _close, _list
from .xmldoc import XmlDoc, boolean, kids, load_xml, numbers

_TOOL = "/InverseKinematicsTool"


@dataclass
class Task:
    kind: str            # "marker" or "coordinate"
    name: str
    apply: bool
    weight: float
    line: int | None
    value_type: str = "default_value"


@dataclass
class SetupResult:
    """What the session keeps about a checked IK setup."""
    file: str
    doc: XmlDoc
    lines: dict[str, int] = field(default_factory=dict)
    raw: dict[str, str | None] = field(default_factory=dict)
    time_range: tuple[float, float] | None = None
    time_range_valid: bool = True
    marker_tasks: list[Task] = field(default_factory=list)
    coordinate_tasks: list[Task] = field(default_factory=list)
    model_path: Path | None = None
    marker_path: Path | None = None
    coordinate_path: Path | None = None
    ik: IKSetup | None = None

    @property
    def effective_time_range(self) -> tuple[float, float]:
        return self.time_range if self.time_range is not None else OPENSIM_DEFAULT_TIME_RANGE


def _num(txt: str | None) -> float | None:
    v = numbers(txt)
    return v[0] if v is not None and len(v) == 1 else None


def _tasks(taskset, res: SetupResult, rep: Reporter, file: str) -> None:
    objs = next(iter(kids(taskset, "objects")), None)
    seen: dict[tuple[str, str], int | None] = {}
    for el in kids(objs) if objs is not None else []:
        name = (el.get("name") or "").strip()
        where = f"{_TOOL}/IKTaskSet/{name or el.tag}"
        line = el.sourceline
        if el.tag not in ("IKMarkerTask", "IKCoordinateTask"):
            rep.add("OSL901", f"unknown task type <{el.tag}>; expected IKMarkerTask or IKCoordinateTask", file, line,
                    where)
            continue
        kind = "marker" if el.tag == "IKMarkerTask" else "coordinate"
        if not name:
            rep.add("OSL901", f"<{el.tag}> has no name; expected the {kind} name as its name attribute", file, line,
                    where)
            continue
        if (kind, name) in seen:
            rep.add("OSL301", f"duplicate {el.tag} {name!r} (first at line {seen[(kind, name)]}); expected one task "
                    f"per {kind}", file, line, where)
            continue
        seen[(kind, name)] = line
        props = {c.tag: c for c in kids(el)}
        apply_ = True
        if "apply" in props:
            txt = (props["apply"].text or "").strip()
            b = boolean(txt) if txt else True
            if b is None:
                rep.add("OSL901", f"task {name!r}: expected true or false, got {txt!r}", file,
                        props["apply"].sourceline, where + "/apply")
                b = True
            apply_ = b
        weight = 0.0
        if "weight" in props:
            txt = (props["weight"].text or "").strip()
            w = _num(txt) if txt else 0.0
            if w is None or math.isnan(w):
                rep.add("OSL901", f"task {name!r}: expected a number, got {txt!r}", file,
                        props["weight"].sourceline, where + "/weight")
                w = 1.0
            weight = w
        t = Task(kind, name, apply_, weight, line)
        if kind == "coordinate":
            vt_el = props.get("value_type")
            vt = ((vt_el.text or "").strip().lower() if vt_el is not None else "") or "default_value"
            if vt not in VALUE_TYPES:
                import difflib
                close = difflib.get_close_matches(vt, VALUE_TYPES, n=1)
                rep.add("OSL901", f"task {name!r}: expected one of {', '.join(VALUE_TYPES)}, got {vt!r}"
                        + (f" (did you mean {close[0]!r}?)" if close else "") + " (OpenSim aborts)", file,
                        vt_el.sourceline, where + "/value_type")
            t.value_type = vt
            if "value" in props:
                txt = (props["value"].text or "").strip()
                if txt and _num(txt) is None:
                    rep.add("OSL901", f"task {name!r}: expected a number (rad or m), got {txt!r}", file,
                            props["value"].sourceline, where + "/value")
            res.coordinate_tasks.append(t)
        else:
            res.marker_tasks.append(t)
        wl = props["weight"].sourceline if "weight" in props else line
        if apply_ and weight == 0:
            rep.add("OSL904", f"{kind} task {name!r} is applied with weight 0"
                    f"{'' if 'weight' in props else ' (no <weight>: the default is 0)'}; expected a positive weight "
                    "(the task then has no influence on the solution)", file, wl, where + "/weight")
        elif weight < 0 or math.isinf(weight):
            rep.add("OSL904", f"{kind} task {name!r} has weight {weight:g}; expected a finite positive weight", file,
                    wl, where + "/weight", severity="error")


def _version(doc: XmlDoc, rep: Reporter) -> None:
    if doc.root.tag != "OpenSimDocument":
        return
    raw = doc.root.get("Version")
    if raw is None:
        rep.add("OSL104", "<OpenSimDocument> has no Version attribute; expected e.g. Version=\"40000\"", doc.file,
                doc.root.sourceline, "/", severity="warning")
    elif doc.version is None:
        rep.add("OSL104", f"Version attribute must be an integer such as 40000, got {raw!r}", doc.file,
                doc.root.sourceline, "/")
    elif doc.version < 20300 or kids(doc.top, "IKTrialSet"):
        rep.add("OSL104", f"setup version {doc.version} uses the pre-2.3 IKTrialSet layout; expected 20300 or newer "
                "(re-save it with OpenSim 3.x or 4.x)", doc.file, doc.root.sourceline, "/")
    elif doc.version > LATEST_VERSION:
        rep.add("OSL105", f"setup version {doc.version} is newer than OpenSim 4.6 ({LATEST_VERSION})", doc.file,
                doc.root.sourceline, "/")


def _resolve(res: SetupResult, key: str, rule: str, rep: Reporter, required: bool) -> Path | None:
    raw = res.raw.get(key)
    line = res.lines.get(key)
    where = f"{_TOOL}/{key}"
    if raw is None or raw.strip() in UNASSIGNED:
        if required:
            sev = "warning" if key == "model_file" else "error"
            extra = " (the setup can then only be run from a script that calls setModel())" \
                if key == "model_file" else ""
            rep.add(rule, f"<{key}> is {'missing' if raw is None else 'empty or Unassigned'}; expected a path"
                    f"{extra}", res.file, line, where, severity=sev)
        return None
    try:
        p = res.ik.resolve_path(raw, key)
    except ReadError as exc:
        rep.add(rule, f"{exc.reason}; expected an existing file", res.file, line, where)
        return None
    if p is not None and is_dir(p):
        rep.add(rule, f"<{key}> {raw!r} is a directory; expected a file", res.file, line, where)
        return None
    return p


def check_setup(doc: XmlDoc, rep: Reporter) -> SetupResult:
    """Setup rules that need only the setup file (and the existence of the files it names)."""
    file = doc.file
    res = SetupResult(file, doc)
    with rep.guard(file, "setup_version"):
        _version(doc, rep)
    tool = doc.top
    for el in kids(tool):
        tag = el.tag
        res.lines.setdefault(tag, el.sourceline)
        txt = (el.text or "").strip()
        where = f"{_TOOL}/{tag}"
        if tag in ("model_file", "marker_file", "coordinate_file", "output_motion_file", "results_directory"):
            res.raw[tag] = txt
        elif tag == "time_range":
            v = numbers(txt)
            if not txt:
                continue  # <time_range/>: OpenSim's default range, as when the element is missing
            if v is None or len(v) != 2 or any(math.isnan(x) for x in v):
                rep.add("OSL901", f"expected two numbers (start end), got {txt!r}", file,
                        el.sourceline, where)
                res.time_range_valid = False
            elif v[0] > v[1]:
                rep.add("OSL901", f"<time_range> starts at {v[0]:g} s after its end {v[1]:g} s; expected start <= end "
                        "(OpenSim aborts)", file, el.sourceline, where)
                res.time_range_valid = False
            else:
                res.time_range = (v[0], v[1])
        elif tag == "accuracy" and txt:
            v = _num(txt)
            if v is None or not v > 0 or not math.isfinite(v):
                rep.add("OSL901", f"expected a positive number, got {txt!r}", file, el.sourceline, where)
        elif tag == "constraint_weight" and txt:
            v = _num(txt)
            if v is None or math.isnan(v) or v < 0:
                rep.add("OSL901", f"expected a non-negative number or Inf, got {txt!r}", file,
                        el.sourceline, where)
        elif tag in ("report_errors", "report_marker_locations") and txt:
            if boolean(txt) is None:
                rep.add("OSL901", f"expected true or false, got {txt!r}", file, el.sourceline, where)
        elif tag == "IKTaskSet":
            with rep.guard(file, "ik_tasks"):
                ts, tfile = el, file
                if el.get("file"):
                    sub = resolve_input(el.get("file"), doc.path, "IKTaskSet", "InverseKinematicsTool",
                                        must_exist=False)
                    sub = sub if sub is not None and exists(sub) else None
                    if sub is not None and sub.resolve() == doc.path.resolve():
                        rep.add("OSL901", f"<IKTaskSet file={el.get('file')!r}> names this setup file itself; "
                                "expected a separate file holding an <IKTaskSet>", file, el.sourceline, where)
                        ts = None
                    elif sub is None:
                        rep.add("OSL901", f"<IKTaskSet file={el.get('file')!r}>: file not found; expected the task "
                                "set file next to the setup", file, el.sourceline, where)
                        ts = None
                    else:
                        sdoc = load_xml(sub, str(sub), rep)
                        ts = None if sdoc is None else (sdoc.root if sdoc.root.tag == "IKTaskSet" else
                                                         next(iter(kids(sdoc.root, "IKTaskSet")), None))
                        tfile = str(sub)
                if ts is not None:
                    _tasks(ts, res, rep, tfile)
    res.ik = IKSetup(path=doc.path, lines=dict(res.lines))
    with rep.guard(file, "read_ik_setup"):
        try:
            read_ik_setup(doc.path)
        except ReadError as exc:
            if not rep.has(file, "OSL9", "error") and not rep.has(file, "OSL3"):
                rep.add("OSL901", exc.reason, file, exc.line, exc.element)
    _check_marker_tasks(res, rep)
    with rep.guard(file, "setup_outputs"):
        _check_output_folder(res, rep)
    with rep.guard(file, "setup_paths"):
        res.model_path = _resolve(res, "model_file", "OSL906", rep, True)
        if res.model_path is not None:
            raw = res.raw["model_file"].strip()
            if not Path(raw).is_absolute() and not exists(Path(os.getcwd()) / raw):
                rep.add("OSL909", f"model_file {raw!r} exists only relative to the setup folder; OpenSim 4.6 opens it "
                        "relative to the working directory, so run OpenSim from the setup folder", file,
                        res.lines.get("model_file"), f"{_TOOL}/model_file")
        res.marker_path = _resolve(res, "marker_file", "OSL907", rep, True)
        from_file = [t for t in res.coordinate_tasks if t.apply and t.value_type == "from_file"]
        if from_file:
            res.coordinate_path = _resolve(res, "coordinate_file", "OSL908", rep, True)
    return res


def _check_marker_tasks(res: SetupResult, rep: Reporter) -> None:
    """OSL905: IK needs at least one applied marker task with a positive weight."""
    n = len(res.marker_tasks)
    applied = [t for t in res.marker_tasks if t.apply]
    where, line = f"{_TOOL}/IKTaskSet", res.lines.get("IKTaskSet")
    if not n:
        rep.add("OSL905", "the setup has no IKMarkerTask; OpenSim 4.6 then tracks every TRC marker with weight 1 "
                "(osimlite does the same); expected explicit marker tasks", res.file, line, where, severity="warning")
    elif not applied:
        rep.add("OSL905", f"all {n} IKMarkerTask(s) have apply=false, so IK has no marker to track as set up: "
                "OpenSim 4.6 (and osimlite, to agree with it) then silently tracks every TRC marker with weight 1, "
                "ignoring the tasks; expected at least one task with apply=true", res.file, line, where)
    elif not any(t.weight > 0 for t in applied):
        rep.add("OSL905", f"all {len(applied)} applied IKMarkerTask(s) have weight 0 (or less), so the IK objective "
                "is identically zero: OpenSim 4.6's IK fails ('calcGoal() ... returned a non-finite value') and "
                "osimlite's IK skips every frame (no weighted marker); expected at least one positive weight", res.file, line,
                where)


def _check_output_folder(res: SetupResult, rep: Reporter) -> None:
    """OSL911: the folder of output_motion_file must exist (OpenSim does not create it)."""
    raw = res.raw.get("output_motion_file")
    if raw is None or raw.strip() in UNASSIGNED:
        return
    out = Path(raw.strip())
    if not out.is_absolute():
        out = res.doc.path.parent / out          # OpenSim runs in the setup's folder
    folder = out.parent
    if is_dir(folder):
        return
    what = "is a file, not a folder" if exists(folder) else "does not exist"
    rep.add("OSL911", f"<output_motion_file> {raw.strip()!r}: its folder {str(folder)!r} {what}; OpenSim 4.6 runs IK "
            "but cannot open the motion file ('failed to open'), so the result is lost (osimlite's IK creates the "
            "folder); expected an existing folder", res.file, res.lines.get("output_motion_file"),
            f"{_TOOL}/output_motion_file")


def check_setup_links(res: SetupResult, model_res, trial_res, coord_res, rep: Reporter) -> None:
    """Rules that need the model, trial and coordinate file the setup names."""
    from .rules_trc import check_pair
    file = res.file
    if model_res is not None and (model_res.model is not None or model_res.mx is not None):
        if model_res.model is not None:
            markers = set(model_res.model.marker_names)
            coords = {c.name: c for c in model_res.model.coordinates}
            locked = {n for n, c in coords.items() if c.locked}
        else:
            markers = {m.name for m in model_res.mx.markers}
            coords = {c.name: c for c in model_res.mx.coordinates}
            locked = {c.name for c in model_res.mx.coordinates if boolean(_leaf(c.el, "locked")) is True}
        for t in res.marker_tasks:
            if t.name not in markers:
                rep.add("OSL203", f"marker task {t.name!r} names no marker of model {model_res.file}; expected one of "
                        f"{_list(markers)}{_close(t.name, markers)}", file, t.line, f"{_TOOL}/IKTaskSet/{t.name}",
                        severity=None if t.apply else "warning")
        for t in res.coordinate_tasks:
            if t.name not in coords:
                rep.add("OSL204", f"coordinate task {t.name!r} names no coordinate of model {model_res.file}; "
                        f"expected one of {_list(coords)}{_close(t.name, coords)}", file, t.line,
                        f"{_TOOL}/IKTaskSet/{t.name}", severity=None if t.apply else "warning")
            elif t.apply and t.name in locked:
                rep.add("OSL910", f"coordinate task {t.name!r}: the coordinate is locked in the model, so OpenSim "
                        "drops the task and keeps its default value", file, t.line, f"{_TOOL}/IKTaskSet/{t.name}")
    if coord_res is not None and coord_res.table is not None:
        cols = set(coord_res.table.columns)
        for t in res.coordinate_tasks:
            if t.apply and t.value_type == "from_file" and t.name not in cols:
                rep.add("OSL908", f"coordinate task {t.name!r} is from_file but {coord_res.file} has no column "
                        f"{t.name!r}; expected a column per from_file task (OpenSim aborts)", file, t.line,
                        f"{_TOOL}/IKTaskSet/{t.name}")
    trc = trial_res.trc if trial_res is not None else None
    if trc is not None and trc.n_frames:
        first, last = float(trc.times[0]), float(trc.times[-1])
        dt = float(max(last - first, 0.0) / max(trc.n_frames - 1, 1))
        line = res.lines.get("time_range")
        where = f"{_TOOL}/time_range"
        if not res.time_range_valid:
            pass                                            # OSL901 already
        elif res.time_range is None:
            if last > 2.0:
                n_lost = int((trc.times > 2.0 + 0.5 * dt).sum())
                rep.add("OSL903", f"no <time_range>: OpenSim then solves only up to t = 2 s, so the last {n_lost} of "
                        f"{trc.n_frames} frames of {trial_res.file} (which runs to {last:.4g} s) are silently skipped; "
                        "expected an explicit time_range", file, None, where)
            else:
                rep.add("OSL903", f"no <time_range>: OpenSim then stops at t = 2 s; {trial_res.file} ends at "
                        f"{last:.4g} s, so nothing is lost here, but add an explicit time_range", file, None, where,
                        severity="info")
        else:
            t0, t1 = res.time_range
            if t0 <= t1 and (t0 > last + 0.5 * dt or t1 < first - 0.5 * dt):
                rep.add("OSL902", f"time_range {t0:g}-{t1:g} s does not overlap the trial {trial_res.file} "
                        f"({first:.6g}-{last:.6g} s); expected a range inside the data (OpenSim aborts)", file, line,
                        where, severity="error")
            elif t0 <= t1 and ((math.isfinite(t0) and t0 < first - dt) or (math.isfinite(t1) and t1 > last + dt)):
                rep.add("OSL902", f"time_range {t0:g}-{t1:g} s extends beyond the trial {trial_res.file} "
                        f"({first:.6g}-{last:.6g} s); OpenSim clips it to the data; expected a range inside the data",
                        file, line, where)
    elif res.time_range is None and res.time_range_valid:
        rep.add("OSL903", "no <time_range>: OpenSim then solves only up to t = 2 s; expected an explicit time_range",
                file, None, f"{_TOOL}/time_range")
    if trial_res is not None and trial_res.trc is not None and model_res is not None and res.time_range_valid:
        check_pair(model_res, trial_res, rep, res)


def _leaf(el: Any, tag: str) -> str | None:
    for c in el:
        if c.tag == tag:
            return (c.text or "").strip()
    return None
