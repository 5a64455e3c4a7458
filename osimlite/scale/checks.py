"""Checks of a ScaleTool setup before any work: the one rule table the Scale tool and
``python -m osimlite.validate`` share.

:func:`check_scale_setup` reads the setup and everything it names and returns every problem found
(not only the first): inputs that are missing or unreadable, a subject mass that is not a mass,
a setup with every step off, measurements naming markers missing from the model or the trial or
NaN over the time range, BodyScales and manual scales naming no body, time ranges outside the
trial, IK tasks naming unknown coordinates or markers, outputs over inputs. ``severity`` is
``error`` where the Scale tool refuses to run and ``warning`` where OpenSim's ScaleTool goes on
(the tool then warns the same words).
"""
from __future__ import annotations

import difflib
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import OsimliteError
from .setup import TOOL, ScaleSetup, read_scale_setup


@dataclass
class ScaleProblem:
    """One problem of a ScaleTool setup: ``code`` is a stable key (see :data:`CODES`)."""
    severity: str
    code: str
    message: str
    file: str | None = None
    line: int | None = None
    element: str | None = None

    def __str__(self) -> str:
        where = f"{self.file}:{self.line}" if self.line else f"{self.file}"
        return f"{where}: {self.element + ': ' if self.element else ''}{self.message}"


#: code -> what it means (the validator's rule titles)
CODES = {
    "unreadable": "a file the setup needs is missing or cannot be read",
    "nothing-to-do": "neither ModelScaler nor MarkerPlacer is applied",
    "mass": "subject mass is not a mass",
    "measurement-marker": "a measurement names a marker missing from the model or the static trial",
    "measurement-nan": "a measurement's marker pair is missing (NaN) over the time range",
    "measurement-empty": "a measurement has no marker pair",
    "unknown-body": "a BodyScale or manual Scale names no body of the model",
    "time-range": "a time range lies outside the static trial",
    "task-coordinate": "an IK coordinate task names no coordinate of the model",
    "task-marker": "an IK marker task names a marker missing from the model or the trial",
    "overwrite": "an output would overwrite an input",
}


def _close(name: str, names) -> str:
    c = difflib.get_close_matches(name, list(names), n=1)
    return f" (did you mean {c[0]!r}?)" if c else ""


def check_scale_setup(path, setup: ScaleSetup | None = None, model=None,
                      loaded: dict | None = None) -> tuple[ScaleSetup | None, list[ScaleProblem]]:
    """Every problem of the ScaleTool setup at ``path`` (reading what it names); ``model`` (a path or
    a :class:`~osimlite.Model`) replaces the setup's ``model_file``. ``loaded``: a dict filled with
    what was read, for the tool to reuse — ``generic`` (the model as read), ``model`` (with the marker
    set file's markers), ``ModelScaler/marker_file`` and ``MarkerPlacer/marker_file`` (TRCData)."""
    loaded = {} if loaded is None else loaded
    from ..fileio import exists
    from ..formats.markers import read_markers
    from ..formats.osim import read_model
    from .markerset import marker_set_model, read_marker_set
    probs: list[ScaleProblem] = []
    file = str(path)

    def add(sev, code, msg, line=None, element=None, f=file):
        probs.append(ScaleProblem(sev, code, msg, f, line, element))

    def error_of(exc: OsimliteError, code="unreadable"):
        probs.append(ScaleProblem("error", code, getattr(exc, "reason", None) or str(exc),
                                  str(getattr(exc, "path", None) or file), getattr(exc, "line", None),
                                  getattr(exc, "element", None)))
    if setup is None:
        try:
            setup = read_scale_setup(path)
        except OsimliteError as exc:
            error_of(exc)
            return None, probs
    ms, mp = setup.model_scaler, setup.marker_placer
    L = setup.lines
    scaler_on, placer_on = ms.present and ms.apply, mp.present and mp.apply
    if not scaler_on and not placer_on:
        add("error", "nothing-to-do", "neither a ModelScaler nor a MarkerPlacer with <apply>true</apply>: nothing to do",
            element=f"/{TOOL}")
    if setup.mass == 0 or (setup.mass < 0 and setup.mass != -1) or not math.isfinite(setup.mass):
        add("error", "mass", f"expected the subject mass in kg (> 0, or -1 for none), got {setup.mass:g}",
            L.get("mass"), f"/{TOOL}/mass")
    inputs: dict[str, Path | None] = {}

    def resolve(raw, key, needed=True):
        if raw is None:
            if needed:
                add("error", "unreadable", f"expected a file name in <{key.split('/')[-1]}>, got none", L.get(key),
                    f"/{TOOL}/{key}")
            return None
        try:
            p = setup.input(raw, key)
        except OsimliteError as exc:
            error_of(exc)
            return None
        inputs[key] = p
        return p
    from ..model.model import Model
    if isinstance(model, Model):
        model_path = None
    elif model is not None:
        model_path, model = Path(model), None
        inputs["model_file"] = model_path
    else:
        model_path = resolve(setup.model_file, "model_file")
    if model_path is not None:
        try:
            model = read_model(model_path)
        except OsimliteError as exc:
            error_of(exc)
    loaded["generic"] = model
    if model is not None and setup.marker_set_file:
        ms_path = resolve(setup.marker_set_file, "marker_set_file")
        if ms_path is not None:
            try:
                model = marker_set_model(model, read_marker_set(ms_path, model), setup.name)
            except OsimliteError as exc:
                error_of(exc)
    loaded["model"] = model
    uses_meas = scaler_on and "measurements" in ms.scaling_order and any(m.apply for m in ms.measurements)
    trcs = loaded
    for key, raw, on in (("ModelScaler/marker_file", ms.marker_file, uses_meas),
                         ("MarkerPlacer/marker_file", mp.marker_file, placer_on)):
        if not on:
            continue
        p = resolve(raw, key)
        if p is not None:
            try:
                same = [v for k, v in trcs.items() if k.endswith("marker_file") and getattr(v, "path", None) == p]
                trcs[key] = same[0] if same else read_markers(p)   # one read when both steps name one file
            except OsimliteError as exc:
                error_of(exc)
    if placer_on and any(t.apply and t.value_type == "from_file" for t in mp.coordinate_tasks):
        resolve(mp.coordinate_file, "MarkerPlacer/coordinate_file")
    # ---------------------------------------------------------------- time ranges
    for key, tr, on in (("ModelScaler", ms.time_range, uses_meas), ("MarkerPlacer", mp.time_range, placer_on)):
        trc = trcs.get(f"{key}/marker_file")
        if not on:
            continue
        if tr is None:
            add("error", "time-range", "expected <time_range> (start end, s), got none", L.get(f"{key}/time_range"),
                f"/{TOOL}/{key}/time_range")
            continue
        if trc is None or not len(trc.times):
            continue
        t0, t1 = float(trc.times[0]), float(trc.times[-1])
        if tr[1] < t0 or tr[0] > t1 or tr[0] > tr[1]:
            add("error", "time-range", f"expected a time range inside the marker data {trc.path} ({t0:g}..{t1:g} s), "
                f"got {tr[0]:g}..{tr[1]:g} s", L.get(f"{key}/time_range"), f"/{TOOL}/{key}/time_range")
        elif tr[0] < t0 - 1e-9 or tr[1] > t1 + 1e-9:
            add("warning", "time-range", f"time range {tr[0]:g}..{tr[1]:g} s reaches outside the marker data "
                f"{trc.path} ({t0:g}..{t1:g} s); clipped to it, as OpenSim does", L.get(f"{key}/time_range"),
                f"/{TOOL}/{key}/time_range")
    if model is None:
        return setup, probs
    bodies = [b.name for b in model.bodies]
    known = set(bodies) | {model.ground_name} | {f.name for f in model.frames.values()}
    markers = set(model.marker_names)
    # ---------------------------------------------------------------- measurements
    trc = trcs.get("ModelScaler/marker_file")
    if uses_meas:
        from .factors import frame_range
        for m in (m for m in ms.measurements if m.apply):
            el = f"/{TOOL}/ModelScaler/MeasurementSet/{m.name}"
            if not m.pairs:
                add("warning", "measurement-empty", f"measurement {m.name!r} has no marker pair; it is not used", m.line, el)
            for pair in m.pairs:
                for n in pair.markers:
                    if n not in markers:
                        add("warning", "measurement-marker", f"measurement {m.name!r} is not used: marker {n!r} is not in "
                            f"the model" + _close(n, markers), pair.line, el)
                    elif trc is not None and n not in trc.marker_names:
                        add("warning", "measurement-marker", f"measurement {m.name!r} is not used: marker {n!r} is not in "
                            f"{trc.path}" + _close(n, trc.marker_names), pair.line, el)
                if trc is not None and ms.time_range is not None and all(n in trc.marker_names for n in pair.markers):
                    try:
                        s, e = frame_range(trc.times, *ms.time_range)
                    except OsimliteError:
                        continue
                    block = trc.positions[s:e + 1][:, [trc.marker_names.index(n) for n in pair.markers]]
                    if not np.all(np.isfinite(block)):
                        add("warning", "measurement-nan", f"measurement {m.name!r} is not used: markers "
                            f"{' '.join(pair.markers)} are missing (NaN) in frames {s + 1}..{e + 1} of {trc.path}",
                            pair.line, el)
            for bs in m.bodies:
                if bs.name not in known:
                    add("warning", "unknown-body", f"measurement {m.name!r} scales {bs.name!r}, which is not a body of "
                        f"the model; ignored, as OpenSim ignores it" + _close(bs.name, bodies), bs.line, el + "/BodyScaleSet")
    if scaler_on and "manualScale" in ms.scaling_order:
        for s in (s for s in ms.manual_scales if s.apply):
            if s.segment not in known:
                add("warning", "unknown-body", f"manual <Scale> for {s.segment!r}, which is not a body of the model; "
                    "ignored, as OpenSim ignores it" + _close(s.segment, bodies), s.line, f"/{TOOL}/ModelScaler/ScaleSet")
            elif not all(v > 0 and math.isfinite(v) for v in s.scales):
                add("error", "unknown-body", f"manual <Scale> for {s.segment!r}: expected positive finite factors, got "
                    f"{' '.join('%g' % v for v in s.scales)}", s.line, f"/{TOOL}/ModelScaler/ScaleSet")
    # ---------------------------------------------------------------- MarkerPlacer tasks
    if placer_on:
        coords = set(model.coordinate_names)
        ptrc = trcs.get("MarkerPlacer/marker_file")
        for t in (t for t in mp.coordinate_tasks if t.apply):
            if t.name not in coords:
                add("error", "task-coordinate", f"IKCoordinateTask {t.name!r} names no coordinate of the model"
                    + _close(t.name, coords), t.line, f"/{TOOL}/MarkerPlacer/IKTaskSet/{t.name}")
        for t in (t for t in mp.marker_tasks if t.apply):
            if t.name not in markers:
                add("warning", "task-marker", f"IKMarkerTask {t.name!r} names no marker of the model; ignored"
                    + _close(t.name, markers), t.line, f"/{TOOL}/MarkerPlacer/IKTaskSet/{t.name}")
            elif ptrc is not None and t.name not in ptrc.marker_names:
                add("warning", "task-marker", f"IKMarkerTask {t.name!r}: the marker is not in {ptrc.path}; ignored",
                    t.line, f"/{TOOL}/MarkerPlacer/IKTaskSet/{t.name}")
    # ---------------------------------------------------------------- outputs over inputs
    outs = []
    if scaler_on:
        outs += [("ModelScaler/output_model_file", ms.output_model_file), ("ModelScaler/output_scale_file",
                                                                          ms.output_scale_file)]
    if placer_on:
        outs += [("MarkerPlacer/output_model_file", mp.output_model_file),
                 ("MarkerPlacer/output_marker_file", mp.output_marker_file),
                 ("MarkerPlacer/output_motion_file", mp.output_motion_file)]
    ins = {Path(p).resolve() for p in list(inputs.values()) + [Path(path)] if p is not None}
    for key, raw in outs:
        p = setup.output(raw)
        if p is not None and exists(p) and p.resolve() in ins:
            add("error", "overwrite", f"output {raw!r} would overwrite an input", L.get(key), f"/{TOOL}/{key}")
    return setup, probs
