"""ScaleTool setup files, read as OpenSim 4.6 reads them (``opensim-semantics.md`` §8.2).

A ``<ScaleTool>`` holds the subject (``mass`` kg, ``height`` mm and ``age`` years — the last two
informational only, as in OpenSim), a ``GenericModelMaker`` (``model_file``, ``marker_set_file``),
a ``ModelScaler`` (``apply``, ``scaling_order``, ``MeasurementSet``, ``ScaleSet``, ``marker_file``,
``time_range``, ``preserve_mass_distribution``, ``output_model_file``, ``output_scale_file``) and a
``MarkerPlacer`` (``apply``, ``IKTaskSet``, ``marker_file``, ``coordinate_file``, ``time_range``,
``output_motion_file``, ``output_model_file``, ``output_marker_file``, ``max_marker_movement``).

Every path — inputs and outputs — is relative to the setup file's folder, as OpenSim's ScaleTool
resolves them (its ``getPathToSubject()``: the setup's directory). Sets may live in their own
files (``<MeasurementSet file="...">``, ``<ScaleSet file=...>``, ``<IKTaskSet file=...>``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import ReadError, combine_errors
from ..ik.setup import UNASSIGNED, IKCoordinateTask, IKMarkerTask, IKSetup, _tasks, find_tool, resolve_input
from ..xmlsafe import child, children, read_xml

TOOL = "ScaleTool"
SCALING_STEPS = ("measurements", "manualScale")


@dataclass
class MarkerPair:
    """Two marker names whose distance is one sample of a measurement."""
    markers: tuple[str, str]
    line: int | None = None


@dataclass
class BodyScale:
    """The body (``name``) and axes (subset of X, Y, Z) a measurement's factor is written to."""
    name: str
    axes: tuple[int, ...]
    line: int | None = None


@dataclass
class Measurement:
    name: str
    apply: bool = True
    pairs: list[MarkerPair] = field(default_factory=list)
    bodies: list[BodyScale] = field(default_factory=list)
    line: int | None = None


@dataclass
class ManualScale:
    """A ScaleSet ``<Scale>``: factors (x, y, z) for body ``segment``."""
    segment: str
    scales: tuple[float, float, float]
    apply: bool = True
    line: int | None = None


@dataclass
class ModelScalerSetup:
    apply: bool = True
    scaling_order: list[str] = field(default_factory=lambda: ["measurements"])
    measurements: list[Measurement] = field(default_factory=list)
    manual_scales: list[ManualScale] = field(default_factory=list)
    marker_file: str | None = None
    time_range: tuple[float, float] | None = None
    preserve_mass_distribution: bool = False
    output_model_file: str | None = None
    output_scale_file: str | None = None
    present: bool = False
    line: int | None = None


@dataclass
class MarkerPlacerSetup:
    apply: bool = True
    marker_tasks: list[IKMarkerTask] = field(default_factory=list)
    coordinate_tasks: list[IKCoordinateTask] = field(default_factory=list)
    marker_file: str | None = None
    coordinate_file: str | None = None
    time_range: tuple[float, float] | None = None
    output_motion_file: str | None = None
    output_model_file: str | None = None
    output_marker_file: str | None = None
    max_marker_movement: float = -1.0
    present: bool = False
    line: int | None = None

    def marker_weights(self) -> dict[str, float]:
        """Applied marker tasks: name -> weight, in task order."""
        return {t.name: t.weight for t in self.marker_tasks if t.apply}


@dataclass
class ScaleSetup:
    """The contents of a ScaleTool setup file (raw file strings; resolve with :meth:`input`)."""
    path: Path | None = None
    name: str = ""
    mass: float = -1.0            # kg; <= 0: masses are not normalised to a subject mass
    height: float = -1.0          # mm, informational (OpenSim does not use it)
    age: float = -1.0             # years, informational
    notes: str = ""
    model_file: str | None = None
    marker_set_file: str | None = None
    model_scaler: ModelScalerSetup = field(default_factory=ModelScalerSetup)
    marker_placer: MarkerPlacerSetup = field(default_factory=MarkerPlacerSetup)
    version: int | None = None
    lines: dict[str, int] = field(default_factory=dict)

    @property
    def directory(self) -> Path:
        return Path(self.path).parent if self.path is not None else Path(".")

    def input(self, raw: str | None, what: str, must_exist: bool = True) -> Path | None:
        """An input named by the setup, relative to its folder (None for ""/Unassigned)."""
        return resolve_input(raw, self.path, what, TOOL, self.lines.get(what), must_exist)

    def output(self, raw: str | None) -> Path | None:
        """Where an output property points (relative to the setup folder); None if unnamed."""
        if raw is None or raw.strip() in UNASSIGNED:
            return None
        p = Path(raw.strip())
        return p if p.is_absolute() else self.directory / p


# ====================================================================== reading
def _err(msg: str, path, el, element: str) -> ReadError:
    return ReadError(msg, path=path, line=None if el is None else el.sourceline, element=element)


def _number(el, what: str, path, where: str) -> float:
    s = (el.text or "").strip()
    low = s.lower()
    if low in ("inf", "infinity", "+inf"):
        return math.inf
    if low in ("-inf", "-infinity"):
        return -math.inf
    try:
        return float(s)
    except ValueError:
        raise _err(f"<{what}> must be a number, got {s!r}", path, el, where) from None


def _boolean(el, what: str, path, where: str) -> bool:
    s = (el.text or "").strip().lower()
    if s in ("true", "1"):
        return True
    if s in ("false", "0"):
        return False
    raise _err(f"<{what}> must be true or false, got {s!r}", path, el, where)


def _string(el) -> str | None:
    s = (el.text or "").strip()
    return None if s in UNASSIGNED else s


def _time_range(el, path, where: str) -> tuple[float, float] | None:
    parts = (el.text or "").split()
    if not parts:
        return None
    if len(parts) != 2:
        raise _err(f"<time_range> must hold two numbers (start end), got {(el.text or '').strip()!r}",
                   path, el, where)
    vals = []
    for p in parts:
        try:
            vals.append(float(p))
        except ValueError:
            raise _err(f"<time_range> must hold two numbers (start end), got {p!r}", path, el, where) from None
    return vals[0], vals[1]


def _set_element(el, tag: str, setup_path, what: str):
    """``el`` itself, or the set in the file its ``file=`` attribute names: (element, its file)."""
    ref = el.get("file")
    if not ref:
        return el, setup_path
    sub = resolve_input(ref, setup_path, what, TOOL, el.sourceline)
    if Path(sub).resolve() == Path(setup_path).resolve():
        raise _err(f"<{tag} file={ref!r}> names this setup file itself; expected a separate file holding a <{tag}>",
                   setup_path, el, f"/{TOOL}/{what}")
    _, tree = read_xml(sub)
    root = tree.getroot()
    found = root if root.tag == tag else child(root, tag)
    if found is None:
        raise ReadError(f"expected a <{tag}> as the root (or below <{root.tag}>)", path=sub, line=root.sourceline)
    return found, sub


def _measurements(mset, path) -> list[Measurement]:
    out = []
    objs = child(mset, "objects")
    for m in children(objs) if objs is not None else []:
        name = (m.get("name") or "").strip()
        where = f"/{TOOL}/ModelScaler/MeasurementSet/{name}"
        if m.tag != "Measurement":
            raise _err(f"expected <Measurement>, got <{m.tag}>", path, m, where)
        meas = Measurement(name, line=m.sourceline)
        for el in children(m):
            if el.tag == "apply":
                meas.apply = _boolean(el, "apply", path, where)
            elif el.tag == "MarkerPairSet":
                po = child(el, "objects")
                for pe in children(po) if po is not None else []:
                    names = (child(pe, "markers").text or "").split() if child(pe, "markers") is not None else []
                    if len(names) != 2:
                        raise _err(f"<MarkerPair><markers> must name two markers, got {names}", path, pe,
                                   where + "/MarkerPairSet")
                    meas.pairs.append(MarkerPair((names[0], names[1]), pe.sourceline))
            elif el.tag == "BodyScaleSet":
                bo = child(el, "objects")
                for be in children(bo) if bo is not None else []:
                    ax_el = child(be, "axes")
                    axes_txt = (ax_el.text or "").split() if ax_el is not None else []
                    axes = []
                    for a in axes_txt:
                        a = a.strip().upper()
                        if a not in ("X", "Y", "Z"):
                            raise _err(f"<BodyScale><axes> must list X, Y and/or Z, got {a!r}", path, ax_el,
                                       where + f"/BodyScaleSet/{be.get('name')}")
                        axes.append("XYZ".index(a))
                    meas.bodies.append(BodyScale((be.get("name") or "").strip(), tuple(axes), be.sourceline))
        out.append(meas)
    return out


def _manual_scales(sset, path) -> list[ManualScale]:
    out = []
    objs = child(sset, "objects")
    for s in children(objs) if objs is not None else []:
        where = f"/{TOOL}/ModelScaler/ScaleSet/Scale"
        if s.tag != "Scale":
            raise _err(f"expected <Scale>, got <{s.tag}>", path, s, where)
        seg_el, sc_el, ap_el = child(s, "segment"), child(s, "scales"), child(s, "apply")
        seg = (seg_el.text or "").strip() if seg_el is not None else ""
        vals = (sc_el.text or "").split() if sc_el is not None else ["1", "1", "1"]
        try:
            factors = tuple(float(v) for v in vals)
        except ValueError:
            factors = ()
        if len(factors) != 3:
            raise _err(f"<Scale><scales> must hold three numbers, got {' '.join(vals)!r}", path, sc_el or s, where)
        apply_ = _boolean(ap_el, "apply", path, where) if ap_el is not None else True
        out.append(ManualScale(seg, factors, apply_, s.sourceline))
    return out


def _model_scaler(el, setup: ScaleSetup, path) -> None:
    ms = setup.model_scaler
    ms.present, ms.line = True, el.sourceline
    base = f"/{TOOL}/ModelScaler"
    for e in children(el):
        tag, where = e.tag, f"{base}/{e.tag}"
        setup.lines.setdefault(f"ModelScaler/{tag}", e.sourceline)
        if tag == "apply":
            ms.apply = _boolean(e, tag, path, where)
        elif tag == "scaling_order":
            steps = (e.text or "").split()
            for s in steps:
                if s not in SCALING_STEPS:
                    raise _err(f"unrecognized <scaling_order> entry {s!r}; expected 'measurements' or 'manualScale'",
                               path, e, where)
            ms.scaling_order = steps
        elif tag == "MeasurementSet":
            mset, mpath = _set_element(e, tag, path, "MeasurementSet")
            ms.measurements = _measurements(mset, mpath)
        elif tag == "ScaleSet":
            sset, spath = _set_element(e, tag, path, "ScaleSet")
            ms.manual_scales = _manual_scales(sset, spath)
        elif tag in ("marker_file", "output_model_file", "output_scale_file"):
            setattr(ms, tag, _string(e))
        elif tag == "time_range":
            ms.time_range = _time_range(e, path, where)
        elif tag == "preserve_mass_distribution":
            ms.preserve_mass_distribution = _boolean(e, tag, path, where)


def _marker_placer(el, setup: ScaleSetup, path) -> None:
    mp = setup.marker_placer
    mp.present, mp.line = True, el.sourceline
    base = f"/{TOOL}/MarkerPlacer"
    for e in children(el):
        tag, where = e.tag, f"{base}/{e.tag}"
        setup.lines.setdefault(f"MarkerPlacer/{tag}", e.sourceline)
        if tag == "apply":
            mp.apply = _boolean(e, tag, path, where)
        elif tag == "IKTaskSet":
            scratch = IKSetup(path=path)
            scratch._errors = []            # the IK setup reader collects every value error of the set
            _tasks(e, scratch, path)
            if scratch._errors:
                raise combine_errors(scratch._errors)
            mp.marker_tasks, mp.coordinate_tasks = scratch.marker_tasks, scratch.coordinate_tasks
        elif tag in ("marker_file", "coordinate_file", "output_motion_file", "output_model_file",
                     "output_marker_file"):
            setattr(mp, tag, _string(e))
        elif tag == "time_range":
            mp.time_range = _time_range(e, path, where)
        elif tag == "max_marker_movement":
            mp.max_marker_movement = _number(e, tag, path, where)


def read_scale_setup(path) -> ScaleSetup:
    """Read a ScaleTool setup file (any document version OpenSim 4.6 reads)."""
    path = Path(path)
    tool, version = find_tool(path, TOOL)
    setup = ScaleSetup(path=path, name=(tool.get("name") or "").strip(), version=version)
    for e in children(tool):
        tag, where = e.tag, f"/{TOOL}/{e.tag}"
        setup.lines.setdefault(tag, e.sourceline)
        if tag in ("mass", "height", "age"):
            if (e.text or "").strip():
                setattr(setup, tag, _number(e, tag, path, where))
        elif tag == "notes":
            setup.notes = (e.text or "").strip()
        elif tag == "GenericModelMaker":
            for g in children(e):
                setup.lines.setdefault(g.tag, g.sourceline)
                if g.tag in ("model_file", "marker_set_file"):
                    setattr(setup, g.tag, _string(g))
        elif tag == "ModelScaler":
            _model_scaler(e, setup, path)
        elif tag == "MarkerPlacer":
            _marker_placer(e, setup, path)
    return setup
