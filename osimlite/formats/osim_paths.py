"""Read the GeometryPaths of a model's forces and its wrap objects (3.x and 4.x documents).

Called lazily: ``formats/osim.py`` gives each model it reads :func:`read_paths` as its path
loader, and :attr:`osimlite.Model.paths` calls it on first use, so reading a model costs nothing
more. Nothing here ever makes a model fail: an element osimlite cannot evaluate (an unknown point
type, a frame or coordinate that does not resolve, a malformed number or function) is recorded in
its path's ``unsupported`` list, and only asking for that path's length raises.

Layouts read (as OpenSim 4.6's ``updateFromXMLNode`` converts them):

* the force: any element of ``<ForceSet><objects>`` holding a ``<GeometryPath>`` (muscles,
  PathActuators, Ligaments, PathSprings, …);
* a point's frame: ``<socket_parent_frame>`` (4.x, any socket layout) or ``<body>`` (3.x, a body
  name; ``ground`` is ground);
* ConditionalPathPoint: ``<range>`` and ``<socket_coordinate>`` (4.x) or ``<coordinate>`` (3.x);
* MovingPathPoint: ``<x_location>`` … (``XAttachment`` below 30000) and ``<socket_x_coordinate>``
  (4.x) or ``<x_coordinate>`` (3.x);
* PathWrap: ``<wrap_object>``, ``<method>``, ``<range>``; wrap objects in each body's (and
  ground's) ``<WrapObjectSet>``.
"""
from __future__ import annotations

import numpy as np

from ..model.paths import POINT_KINDS, GeometryPath, PathData, PathPoint, PathWrap, WrapObject
from ..xmlsafe import child, children, text
from .components import normpath
from .components import socket_text as _socket

WRAP_KINDS = ("WrapCylinder", "WrapSphere", "WrapEllipsoid", "WrapTorus")


class _Bad(Exception):
    """A reason a path cannot be evaluated."""


def _floats(el, tag, n, default=None):
    c = child(el, tag)
    if c is None:
        if default is None:
            raise _Bad(f"<{el.tag}> at line {el.sourceline} has no <{tag}>")
        return np.array(default, float)
    try:
        v = np.array([float(t) for t in (c.text or "").split()], float)
    except ValueError:
        raise _Bad(f"<{tag}> at line {c.sourceline} must hold numbers, got {(c.text or '').strip()!r}") from None
    if v.size != n:
        raise _Bad(f"<{tag}> at line {c.sourceline} must hold {n} numbers, got {v.size}")
    return v


class _Context:
    """Frame and coordinate names of the model, for resolving references."""

    def __init__(self, model):
        self.model = model
        self.version = model.version
        self.frames = {"/ground"} | {b.path for b in model.bodies} | set(model.frames)
        self.by_last: dict[str, list[str]] = {}
        for f in self.frames:
            self.by_last.setdefault(f.rstrip("/").split("/")[-1], []).append(f)
        self.coord_by_joint = {}
        self.coord_by_name = {}
        for i, c in enumerate(model.coordinates):
            self.coord_by_joint.setdefault((c.joint, c.name), i)
            self.coord_by_name.setdefault(c.name, i)

    def frame(self, ref: str, line) -> str:
        if not ref:
            raise _Bad(f"empty frame reference at line {line}")
        ground = self.model.ground_name
        if ref in ("ground", ground, f"/{ground}"):
            return "/ground"
        cands = [normpath(ref)] if ref.startswith("/") else [normpath("/" + ref.lstrip("./"))]
        if not ref.startswith("/"):
            cands.append(f"/bodyset/{ref}")
        for c in cands:
            if c == f"/{ground}":
                return "/ground"
            if c in self.frames:
                return c
        last = ref.rstrip("/").split("/")[-1]
        if last in ("ground", ground):
            return "/ground"
        m = self.by_last.get(last, [])
        if len(m) == 1:
            return m[0]
        raise _Bad(f"frame {ref!r} at line {line} is not a body or frame of the model")

    def coordinate(self, ref: str, line) -> int:
        parts = [p for p in ref.split("/") if p and p not in (".", "..")]
        if not parts:
            raise _Bad(f"empty coordinate reference at line {line}")
        if len(parts) >= 2 and (parts[-2], parts[-1]) in self.coord_by_joint:
            return self.coord_by_joint[(parts[-2], parts[-1])]
        if parts[-1] in self.coord_by_name:
            return self.coord_by_name[parts[-1]]
        raise _Bad(f"coordinate {ref!r} at line {line} is not a coordinate of the model")


def _function(el, path):
    from ..model.functions import read_function
    try:
        return read_function(el, path=path)
    except Exception as exc:   # ReadError or anything a malformed function raises
        raise _Bad(f"<{el.tag}> at line {el.sourceline}: {exc}") from None


def _point(el, ctx: _Context, path) -> PathPoint:
    kind = POINT_KINDS.get(el.tag)
    name = el.get("name") or ""
    if kind is None:
        raise _Bad(f"path point <{el.tag}> {name!r} at line {el.sourceline} is not supported "
                   f"(supported: {', '.join(sorted(set(POINT_KINDS.values())))})")
    ref = _socket(el, "parent_frame")
    if ref is None:
        ref = (text(el, "body", "") or "").strip()
    frame = ctx.frame(ref, el.sourceline)
    pt = PathPoint(name, kind, frame, np.zeros(3), line=el.sourceline)
    if kind != "MovingPathPoint":
        pt.location = _floats(el, "location", 3, default=(0, 0, 0))
    if kind == "ConditionalPathPoint":
        pt.range = tuple(_floats(el, "range", 2, default=(0, 0)))
        cref = _socket(el, "coordinate")
        if cref is None:
            cref = (text(el, "coordinate", "") or text(el, "coordinates", "") or "").strip()
        pt.coordinate = ctx.coordinate(cref, el.sourceline) if cref else None
    elif kind == "MovingPathPoint":
        fns, crd = [], []
        for ax, old in (("x", "XAttachment"), ("y", "YAttachment"), ("z", "ZAttachment")):
            fe = child(el, f"{ax}_location")
            if fe is None and ctx.version < 30000:
                fe = child(el, old)
            fns.append(None if fe is None else _function(fe, path))
            cref = _socket(el, f"{ax}_coordinate")
            if cref is None:
                cref = (text(el, f"{ax}_coordinate", "") or "").strip()
            crd.append(ctx.coordinate(cref, el.sourceline) if cref else None)
        pt.functions, pt.coordinates = tuple(fns), tuple(crd)
    return pt


def _geometry_path(fel, gel, ctx: _Context, path) -> GeometryPath:
    name = fel.get("name") or fel.tag.lower()
    if ctx.version < 30500:
        name = "".join(name.split()) or fel.tag.lower()
    gp = GeometryPath(name, fel.tag, fel.sourceline, [])
    pps = child(gel, "PathPointSet")
    if pps is None:   # 1.x/2.x (Muscle::updateFromXMLNode renames it)
        pps = child(gel, "MusclePointSet")
    objs = child(pps, "objects") if pps is not None else None
    for pel in children(objs) if objs is not None else []:
        try:
            gp.points.append(_point(pel, ctx, path))
        except _Bad as exc:
            gp.unsupported.append(str(exc))
    pws = child(gel, "PathWrapSet")
    if pws is None:
        pws = child(gel, "MuscleWrapSet")
    objs = child(pws, "objects") if pws is not None else None
    for wel in children(objs) if objs is not None else []:
        try:
            rng = _floats(wel, "range", 2, default=(-1, -1))
            gp.wraps.append(PathWrap((text(wel, "wrap_object", "") or "").strip(),
                                     (text(wel, "method", "hybrid") or "hybrid").strip().lower(),
                                     (int(rng[0]), int(rng[1])), wel.sourceline))
        except _Bad as exc:
            gp.unsupported.append(str(exc))
    if len(gp.points) < 2 and not gp.unsupported:
        gp.unsupported.append(f"the path has {len(gp.points)} point(s); OpenSim requires at least 2")
    return gp


def _wrap_object(wel, frame: str) -> WrapObject:
    params = {}
    for tag in ("radius", "length", "inner_radius", "outer_radius"):
        c = child(wel, tag)
        if c is not None and (c.text or "").strip():
            params[tag] = float(c.text.strip())
    if child(wel, "dimensions") is not None:
        params["dimensions"] = _floats(wel, "dimensions", 3)
    active = (text(wel, "active", "true") or "true").strip().lower() not in ("false", "0")
    return WrapObject(wel.get("name") or "", wel.tag, frame,
                      _floats(wel, "translation", 3, default=(0, 0, 0)),
                      _floats(wel, "xyz_body_rotation", 3, default=(0, 0, 0)),
                      active, (text(wel, "quadrant", "all") or "all").strip(), params, wel.sourceline)


def _wrap_objects(model_el, ctx: _Context) -> tuple[dict[str, WrapObject], list[str]]:
    """Wrap objects by name (the first of a name), and why some could not be read."""
    out: dict[str, WrapObject] = {}
    bad: list[str] = []

    def collect(owner_el, frame):
        ws = child(owner_el, "WrapObjectSet")
        objs = child(ws, "objects") if ws is not None else None
        for wel in children(objs) if objs is not None else []:
            try:
                wo = _wrap_object(wel, frame)
            except (_Bad, ValueError) as exc:
                bad.append(f"wrap object {wel.get('name')!r} at line {wel.sourceline}: {exc}")
                continue
            out.setdefault(wo.name, wo)

    bs = child(model_el, "BodySet")
    objs = child(bs, "objects") if bs is not None else None
    for bel in children(objs) if objs is not None else []:
        name = bel.get("name") or ""
        frame = "/ground" if name == "ground" and ctx.version < 30505 else f"/bodyset/{name}"
        collect(bel, frame)
    g = child(model_el, "Ground")
    if g is not None:
        collect(g, "/ground")
    return out, bad


def _function_based_path(fel, el, ctx: _Context, path, in_fs: bool) -> GeometryPath:
    """A FunctionBasedPath (``coordinate_paths``, ``length_function``, optional
    ``moment_arm_functions``); what OpenSim would refuse is recorded as unsupported."""
    from ..model.paths import FunctionPath
    gp = GeometryPath(fel.get("name") or "", fel.tag, fel.sourceline, [], in_forceset=in_fs)
    try:
        refs = (text(el, "coordinate_paths", "") or "").split()
        if not refs:
            raise _Bad(f"<FunctionBasedPath> at line {el.sourceline}: expected at least one coordinate path in "
                       "<coordinate_paths>, got none")
        if len(set(refs)) != len(refs):
            raise _Bad(f"<coordinate_paths> at line {el.sourceline}: a coordinate is given more than once")
        coords = [ctx.coordinate(r, el.sourceline) for r in refs]
        lf = child(el, "length_function")
        fns = children(lf) if lf is not None else []
        if not fns:
            raise _Bad(f"<FunctionBasedPath> at line {el.sourceline}: expected a function in <length_function>, got none")
        length = _function(fns[0], path)
        maf = child(el, "moment_arm_functions")
        mas = [_function(f, path) for f in (children(maf) if maf is not None else [])]
        for f, what in [(length, "length_function")] + [(f, "moment_arm_functions") for f in mas]:
            n = getattr(f, "nargs", 1)
            if n != len(coords) and not (n == 1 and len(coords) == 1):
                raise _Bad(f"<{what}> at line {el.sourceline}: expected {len(coords)} argument(s) (one per "
                           f"coordinate path), got a function of {n}")
        if mas and len(mas) != len(coords):
            raise _Bad(f"<moment_arm_functions> at line {el.sourceline}: expected {len(coords)} functions (one per "
                       f"coordinate path), got {len(mas)}")
        gp.function = FunctionPath(coords, length, mas)
    except _Bad as exc:
        gp.unsupported.append(str(exc))
    return gp


_PATH_TAGS = ("GeometryPath", "FunctionBasedPath", "Scholz2015GeometryPath")


def _path_forces(model_el) -> list:
    """(element, in ForceSet) of every force with a path, in OpenSim's component order
    (``Model.getComponentsList``, depth first, a component's ``<components>`` before its other
    subcomponents): the model's ``<components>`` (and theirs) first, then the model's other
    subcomponents in document order — bodies, joints, … — with the ForceSet's objects. A path
    (GeometryPath and the other path classes) is not searched inside."""
    out: list = []

    def has_path(el) -> bool:
        return any(child(el, t) is not None for t in _PATH_TAGS) or (
            el.getparent() is not None and el.getparent().getparent() is not None
            and el.getparent().getparent().tag == "ForceSet" and child(el, "MusclePointSet") is not None)

    def visit(el, in_fs: bool) -> None:
        if el.tag in _PATH_TAGS:
            return
        if has_path(el):
            out.append((el, in_fs))
        walk(el, in_fs)

    def walk(el, in_fs: bool) -> None:
        comps = child(el, "components")
        if comps is not None:
            for c in children(comps):
                visit(c, False)
        for c in children(el):
            if c.tag == "components" or c.tag in _PATH_TAGS:
                continue
            objs = child(c, "objects")
            if objs is not None and c.tag.endswith("Set"):
                for o in children(objs):
                    visit(o, in_fs or c.tag == "ForceSet")
            elif c.get("name") is not None:
                visit(c, in_fs)

    walk(model_el, False)
    return out


def read_paths(model) -> PathData:
    """The paths of ``model``'s ForceSet and its wrap objects, from the document it was read from
    (an empty set for a model built otherwise)."""
    doc = getattr(model, "document", None)
    if doc is None or doc.tree is None:
        return PathData([])
    root = doc.tree.getroot()
    model_el = child(root, "Model")
    if model_el is None:
        return PathData([])
    ctx = _Context(model)
    try:
        wraps, wbad = _wrap_objects(model_el, ctx)
    except Exception as exc:   # never let a path element make a model unusable
        wraps, wbad = {}, [f"wrap objects: {exc}"]
    paths = []
    for fel, in_fs in _path_forces(model_el):
        gel = child(fel, "GeometryPath")
        if gel is None and ctx.version <= 20301 and child(fel, "MusclePointSet") is not None:
            gel = fel   # 1.x/2.x: the points sit in the muscle (Muscle::updateFromXMLNode moves them)
        if gel is None:
            fb = child(fel, "FunctionBasedPath")
            if fb is not None:
                paths.append(_function_based_path(fel, fb, ctx, model.path, in_fs))
                continue
            other = [c for c in children(fel) if c.tag in ("FunctionBasedPath", "Scholz2015GeometryPath")]
            if other:
                paths.append(GeometryPath(fel.get("name") or "", fel.tag, fel.sourceline, [],
                                          unsupported=[f"<{other[0].tag}> paths are not supported"],
                                          in_forceset=in_fs))
            continue
        try:
            gp = _geometry_path(fel, gel, ctx, model.path)
        except Exception as exc:
            gp = GeometryPath(fel.get("name") or "", fel.tag, fel.sourceline, [], unsupported=[str(exc)])
        gp.in_forceset = in_fs
        for w in gp.wraps:
            if w.wrap_object not in wraps:
                gp.unsupported.append(f"PathWrap at line {w.line} names wrap object {w.wrap_object!r}, which no "
                                      "body has" + (f" ({'; '.join(wbad)})" if wbad else ""))
        paths.append(gp)
    return PathData(paths, wraps, _distance_constraints(model, model_el, ctx))


def _distance_constraints(model, model_el, ctx: _Context) -> list:
    """The enforced ConstantDistanceConstraints (``model.unsupported`` records them for the
    kinematics): (name, frame1, location_body_1, frame2, location_body_2). One that cannot be read
    is left out (the moment arms then warn that they ignore it)."""
    wanted = {u.name for u in model.unsupported if u.kind == "ConstantDistanceConstraint" and u.affects_kinematics}
    out = []
    cs = child(model_el, "ConstraintSet")
    objs = child(cs, "objects") if cs is not None else None
    for cel in children(objs) if objs is not None else []:
        name = cel.get("name") or cel.tag.lower()
        if cel.tag != "ConstantDistanceConstraint" or name not in wanted:
            continue
        try:
            ends = []
            for k in (1, 2):
                ref = _socket(cel, f"body_{k}")
                if ref is None:
                    ref = (text(cel, f"body_{k}", "") or "").strip()
                ends += [ctx.frame(ref, cel.sourceline), _floats(cel, f"location_body_{k}", 3, default=(0, 0, 0))]
        except _Bad:
            continue
        out.append((name, *ends))
    return out
