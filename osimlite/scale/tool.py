"""What ``python -m osimlite.scale SETUP`` does: OpenSim's ScaleTool, file to file.

GenericModelMaker (read the generic model, its ``marker_set_file`` replacing markers of the same
name), ModelScaler (factors in ``scaling_order``, ``Model::scale``, ``output_model_file``,
``output_scale_file``) and MarkerPlacer (static pose, markers moved, ``output_model_file``,
``output_marker_file``, ``output_motion_file``), each step's outputs written atomically, none over
an input, only those the setup names. The model takes the ScaleTool's name, as in OpenSim.
"""
from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import ModelError, ReadError
from ..fileio import atomic_write, refuse_overwrite
from ..formats.osim import read_model, read_model_bytes
from ..formats.osim_edit import SourceEditor
from ..model.model import Model
from .factors import MeasurementResult, ScaleWarning, compute_scale_factors
from .markerset import marker_set_model, materialized, read_marker_set, write_marker_set_file
from .placer import Placement, place_markers
from .scaler import ScaledModel, physical_frames, scale_model
from .checks import check_scale_setup
from .setup import TOOL, ScaleSetup, read_scale_setup

_RUN_WARNS = frozenset({"measurement-marker", "measurement-nan", "measurement-empty", "unknown-body"})


class ScaleError(ModelError):
    """The Scale tool cannot run as set up (a setup with every step off, a bad subject mass, ...)."""


@dataclass
class ScaleToolResult:
    """What a ScaleTool run produced.

    ``model``: the final model (scaled and/or with its markers placed); ``factors``: the applied
    ScaleSet (frame name → (3,)), empty when ModelScaler did not run; ``measurements``: each
    measurement's pairs and factor; ``scaled``: ModelScaler's :class:`ScaledModel`;
    ``placement``: MarkerPlacer's :class:`Placement`; ``written``: the files written; ``log``: the
    lines OpenSim would log (measurements, the static pose's error); ``seconds``: the run's wall
    time; ``timings``: its steps' wall times (s): ``checks`` (reading and checking the setup and
    its inputs), ``scale``, ``place``, ``write``."""
    setup: ScaleSetup
    model: Model
    factors: list[tuple[str, np.ndarray]] = field(default_factory=list)
    measurements: list[MeasurementResult] = field(default_factory=list)
    scaled: ScaledModel | None = None
    placement: Placement | None = None
    written: list[Path] = field(default_factory=list)
    log: list[str] = field(default_factory=list)
    seconds: float = 0.0
    timings: dict[str, float] = field(default_factory=dict)

    def summary(self) -> str:
        lines = list(self.log)
        lines.append(f"total mass {sum(b.mass for b in self.model.bodies):.6g} kg; {len(self.model.markers)} markers")
        if self.written:
            lines.append("wrote: " + ", ".join(str(p) for p in self.written))
        lines.append(f"done in {self.seconds:.2f} s")
        return "\n".join(lines)


def rename_model(model: Model, name: str) -> Model:
    """The model with its ``<Model name=...>`` set to ``name`` (OpenSim names the subject's model
    after the ScaleTool)."""
    if not name or model.name == name or model.document is None:
        return model
    doc = model.document
    enc = doc.text_encoding or doc.tree.docinfo.encoding or "UTF-8"
    root = doc.tree.getroot()
    ed = SourceEditor(doc.data.decode(enc), root)
    model_el = root.find("Model") if root.tag == "OpenSimDocument" else root
    ed.set_attribute(model_el, "name", name)
    new = read_model_bytes(ed.result().encode(enc), model.path)
    return new


def write_scale_set(path, factors: list[tuple[str, np.ndarray]], protect: tuple = ()) -> None:
    """``output_scale_file`` as OpenSim 4.6 writes it (each factor to 6 significant digits)."""
    lines = ['<?xml version="1.0" encoding="UTF-8" ?>', '<OpenSimDocument Version="40600">',
             '\t<ScaleSet name="ScaleSet">', "\t\t<objects>"]
    for name, f in factors:
        lines += ["\t\t\t<Scale>", "\t\t\t\t<scales> " + " ".join("%g" % v for v in f) + "</scales>",
                  f"\t\t\t\t<segment>{name}</segment>", "\t\t\t\t<apply>true</apply>", "\t\t\t</Scale>"]
    lines += ["\t\t</objects>", "\t\t<groups />", "\t</ScaleSet>", "</OpenSimDocument>", ""]
    with atomic_write(path, protect=protect) as fh:
        fh.write("\n".join(lines))


def write_static_pose(path, model: Model, placement: Placement, protect: tuple = ()) -> None:
    """MarkerPlacer's ``output_motion_file``: the static pose as OpenSim's states storage
    (coordinate values and zero speeds, then the muscles' default activation and fibre length)."""
    from ..formats.storage import write_mot
    labels, values = ["time"], [placement.time]
    for c, q in zip(model.coordinates, placement.pose):
        jp = model.joint(c.joint).path
        labels += [f"{jp}/{c.name}/value", f"{jp}/{c.name}/speed"]
        values += [float(q), 0.0]
    for name, states in _muscle_states(model):
        for s, v in states:
            labels.append(f"/forceset/{name}/{s}")
            values.append(v)
    write_mot(path, (labels, np.array([values])), in_degrees=False, name="static pose", description="",
              protect=protect)


_STATEFUL = {"Thelen2003Muscle", "Thelen2003Muscle_Deprecated", "Schutte1993Muscle_Deprecated",
             "Delp1990Muscle_Deprecated", "Millard2012EquilibriumMuscle", "Millard2012AccelerationMuscle"}


def _muscle_states(model: Model):
    """(force name, [(state, default value)]) for the muscle types whose states osimlite knows."""
    doc = model.document
    if doc is None:
        return []
    root = doc.tree.getroot()
    model_el = root.find("Model") if root.tag == "OpenSimDocument" else root
    fset = model_el.find("ForceSet/objects") if model_el is not None else None
    out = []
    for fel in list(fset) if fset is not None else []:
        if not isinstance(fel.tag, str) or fel.tag not in _STATEFUL:
            continue
        def prop(tag, default):
            e = fel.find(tag)
            try:
                return float(e.text) if e is not None and (e.text or "").strip() else default
            except ValueError:
                return default
        def flag(tag):
            e = fel.find(tag)
            return e is not None and (e.text or "").strip().lower() == "true"
        if fel.tag.startswith("Millard2012Equilibrium"):
            st = []
            if not flag("ignore_activation_dynamics"):
                st.append(("activation", prop("default_activation", 0.05)))
            if not flag("ignore_tendon_compliance"):
                st.append(("fiber_length", prop("default_fiber_length", 0.1)))
        else:
            st = [("activation", prop("default_activation", 0.05)), ("fiber_length", prop("default_fiber_length", 0.1))]
        out.append((fel.get("name"), st))
    return out


def run_scale_setup(path, write: bool = True, model: Model | str | None = None,
                    exact_pose: bool = False) -> ScaleToolResult:
    """Run a ScaleTool setup as OpenSim 4.6 does (``docs/scale.md``); returns what it produced.

    ``model`` overrides GenericModelMaker's ``model_file``. ``exact_pose``: MarkerPlacer's static
    pose at the exact IK optimum instead of where OpenSim's optimizer stops (the default).
    Raises :class:`~osimlite.ReadError` / :class:`~osimlite.ModelError` (naming the file and
    element) on unusable input, before any output is written.
    """
    from ..formats.markers import read_markers
    from ..formats.storage import read_mot
    t_start = time.perf_counter()
    setup = read_scale_setup(path)
    where = str(path)
    ms, mp = setup.model_scaler, setup.marker_placer
    scaler_on = ms.present and ms.apply
    placer_on = mp.present and mp.apply
    # every problem of the setup and what it names, before any work (the validator's rule table)
    loaded: dict = {}
    clock = _Clock()
    _, problems = check_scale_setup(path, setup, model, loaded)
    errors = [p for p in problems if p.severity == "error"]
    if errors:
        raise ScaleError("; ".join(str(p) for p in errors) + (f" ({len(errors)} errors)" if len(errors) > 1 else ""))
    for p in problems:
        if p.code not in _RUN_WARNS:   # the others are warned by the step that meets them
            warnings.warn(str(p), ScaleWarning, stacklevel=2)
    # ------------------------------------------------------------- inputs
    if model is None:
        if setup.model_file is None:
            raise ReadError("the setup names no GenericModelMaker <model_file>", path=path,
                            element=f"/{TOOL}/GenericModelMaker/model_file")
        model_path = setup.input(setup.model_file, "model_file")
        generic = loaded.get("generic") or read_model(model_path)
    elif isinstance(model, Model):
        generic, model_path = model, model.path
    else:
        model_path = Path(model)
        generic = loaded.get("generic") or read_model(model_path)
    ms_file = setup.input(setup.marker_set_file, "marker_set_file") if setup.marker_set_file else None
    s_trc_path = setup.input(ms.marker_file, "ModelScaler/marker_file") if scaler_on and ms.marker_file and \
        "measurements" in ms.scaling_order and any(m.apply for m in ms.measurements) else None
    p_trc_path = setup.input(mp.marker_file, "MarkerPlacer/marker_file") if placer_on else None
    if placer_on and p_trc_path is None:
        raise ReadError("MarkerPlacer names no <marker_file>", path=path, element=f"/{TOOL}/MarkerPlacer/marker_file")
    needs_coords = placer_on and any(t.apply and t.value_type == "from_file" for t in mp.coordinate_tasks)
    c_path = setup.input(mp.coordinate_file, "MarkerPlacer/coordinate_file") if needs_coords else None
    inputs = tuple(p for p in (Path(path), model_path, ms_file, s_trc_path, p_trc_path, c_path) if p is not None)
    outs = {}
    if scaler_on:
        outs["scaled model"] = setup.output(ms.output_model_file)
        outs["scale set"] = setup.output(ms.output_scale_file)
    if placer_on:
        outs["placed model"] = setup.output(mp.output_model_file)
        outs["marker set"] = setup.output(mp.output_marker_file)
        outs["motion"] = setup.output(mp.output_motion_file)
    if write:
        refuse_overwrite([p for p in outs.values() if p is not None], inputs)
    result = ScaleToolResult(setup, generic, timings=clock.timings)
    clock.lap("checks")
    # ------------------------------------------------------------- GenericModelMaker
    work = generic
    if ms_file is not None:
        work = loaded.get("model") or marker_set_model(work, read_marker_set(ms_file, work), setup.name)
        if not scaler_on:   # the marker set written into the document now (the scaler writes it with its edits)
            work = materialized(work)
        result.log.append(f"Loaded marker set from '{ms_file}' ({len(work.markers)} markers in the model)")
    elif not scaler_on:
        work = rename_model(work, setup.name)
    protect = inputs
    # ------------------------------------------------------------- ModelScaler
    if scaler_on:
        trc = (loaded.get("ModelScaler/marker_file") or read_markers(s_trc_path)) if s_trc_path is not None else None
        factors, meas = compute_scale_factors(work, ms, trc, where)
        result.measurements = meas
        for r in meas:
            result.log.append(f"Measurement '{r.name}'")
            for i, pm in enumerate(r.pairs):
                result.log.append(f"\tpair {i} ({pm.markers[0]}, {pm.markers[1]}): model = {pm.model!r}, "
                                  f"experimental = {pm.experimental!r}")
            result.log.append(f"\toverall scale factor = {r.factor!r}" if np.isfinite(r.factor) else
                              f"\tnot used: {r.reason}")
        sc = scale_model(work, factors, ms.preserve_mass_distribution, setup.mass, path=None, name=setup.name)
        result.scaled, result.factors = sc, sc.factors
        work = sc.model
        clock.lap("scale")
        if write:
            if outs["scaled model"] is not None:
                _write_model(work, outs["scaled model"], protect)
                result.written.append(outs["scaled model"])
            if outs["scale set"] is not None:
                outs["scale set"].parent.mkdir(parents=True, exist_ok=True)
                write_scale_set(outs["scale set"], sc.factors, protect)
                result.written.append(outs["scale set"])
            clock.lap("write")
    elif ms.present:
        warnings.warn(f"{where}: ModelScaler <apply> is false: the model is not scaled", ScaleWarning, stacklevel=2)
    # ------------------------------------------------------------- MarkerPlacer
    if placer_on:
        trc = loaded.get("MarkerPlacer/marker_file") or read_markers(p_trc_path)
        cdata = read_mot(c_path) if c_path is not None else None
        pl = place_markers(work, trc, mp, cdata, where, exact=exact_pose)
        result.placement = pl
        clock.lap("place")
        if pl.deleted:
            result.log.append(f"Deleted {len(pl.deleted)} unused markers from model {work.name}: {', '.join(pl.deleted)}")
        result.log.append(f"Averaged frames from time {pl.time:g} to {min(mp.time_range[1], trc.times[-1]):g} in "
                          f"{p_trc_path} (frames {pl.frames[0] + 1} to {pl.frames[1] + 1})")
        result.log.append(pl.log_line())
        result.log.append(pl.pose_line())
        work = pl.model
        if write:
            if outs["placed model"] is not None:
                _write_model(work, outs["placed model"], protect)
                result.written.append(outs["placed model"])
            if outs["marker set"] is not None:
                outs["marker set"].parent.mkdir(parents=True, exist_ok=True)
                write_marker_set_file(work, outs["marker set"], protect)
                result.written.append(outs["marker set"])
            if outs["motion"] is not None:
                outs["motion"].parent.mkdir(parents=True, exist_ok=True)
                write_static_pose(outs["motion"], work, pl, protect)
                result.written.append(outs["motion"])
            clock.lap("write")
    elif mp.present:
        warnings.warn(f"{where}: MarkerPlacer <apply> is false: no marker was moved (OpenSim's ScaleTool.run() "
                      "returns false here, after writing the ModelScaler's outputs)", ScaleWarning, stacklevel=2)
    result.model = work
    result.seconds = time.perf_counter() - t_start
    return result


class _Clock:
    """Wall time of a run's steps: :meth:`lap` adds the time since the last lap to a step."""

    def __init__(self):
        self.timings: dict[str, float] = {}
        self._t = time.perf_counter()

    def lap(self, step: str) -> None:
        t = time.perf_counter()
        self.timings[step] = self.timings.get(step, 0.0) + t - self._t
        self._t = t


def _write_model(model: Model, out: Path, protect: tuple) -> None:
    from ..formats.osim import model_to_bytes
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(out, "wb", protect=protect) as fh:
        fh.write(model_to_bytes(model))


def frames_of(model: Model) -> list[str]:
    """PhysicalFrame names in OpenSim's order (what ``output_scale_file`` lists)."""
    return [n for n, _ in physical_frames(model)]
