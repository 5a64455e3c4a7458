"""Rules for model documents (.osim).

XML-level rules walk :class:`ModelXml` so every problem is reported; only the marker
distance and model-scale rules need the model loaded with :func:`osimlite.read_model`.
"""
from __future__ import annotations

import difflib
import math
import warnings
from typing import Any, Callable

import numpy as np

from ..errors import ReadError
from ..formats.osim import JOINT_TYPES
from ..model.functions import FUNCTION_TAGS
from .findings import Reporter
from .model_xml import FRAME_KINDS, STANDARD_DOF, Comp, ModelResult, ModelXml, connector_ref
from .rules_functions import check_functions
from .rules_kinematics import check_marker_distance, check_model_scale
from .xmldoc import SQRT_EPS, XmlDoc, boolean, kids, leaf_text, numbers

LATEST_VERSION = 40600
_AXIS_NAMES = ("rotation1", "rotation2", "rotation3", "translation1", "translation2", "translation3")
_DEFAULT_AXES = ((1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 0, 0), (0, 1, 0), (0, 0, 1))

# numeric properties of kinematic components: tag -> count (None: any count >= 1)
_NUM_PROPS = {"location": 3, "location_in_parent": 3, "orientation_in_parent": 3, "orientation": 3,
              "translation": 3, "mass_center": 3, "gravity": 3, "radii_x_y_z": 3, "mass": 1, "default_value": 1,
              "default_speed_value": 1, "scale_factor": 1, "inertia": 6, "range": 2,
              **{f"inertia_{k}": 1 for k in ("xx", "yy", "zz", "xy", "xz", "yz")}}
_BOOL_PROPS = ("clamped", "locked", "prescribed", "fixed", "reverse", "isDisabled", "isEnforced",
               "is_free_to_satisfy_constraints")
_PROP_OWNERS = frozenset({"body", "joint", "frame", "coordinate", "marker", "ground"})


def _close(name: str, options) -> str:
    m = difflib.get_close_matches(name, list(options), n=1, cutoff=0.6)
    return f" (did you mean {m[0]!r}?)" if m else ""


def _list(names, n: int = 8) -> str:
    names = sorted(names)
    if not names:
        return "(none: the model has no such components)"
    s = ", ".join(names[:n])
    return s + (f", ... ({len(names)} in all)" if len(names) > n else "")


def _desc(c: Comp | None) -> str:
    if c is None:
        return "the model"
    return f"{c.tag} {c.name!r}"


# ====================================================================== document level
def check_version(doc: XmlDoc, rep: Reporter) -> bool:
    """OSL104/OSL105; False when the version makes the document unreadable."""
    raw = doc.root.get("Version")
    line = doc.root.sourceline
    if raw is None:
        rep.add("OSL104", "<OpenSimDocument> has no Version attribute; expected e.g. Version=\"40000\"",
                doc.file, line, "/")
        return True
    if doc.version is None:
        rep.add("OSL104", f"Version attribute must be an integer such as 40000, got {raw!r}", doc.file, line, "/")
        return True
    if doc.version < 10901:  # what OpenSim 4.6 (Model.cpp) and osimlite's reader refuse
        rep.add("OSL104", f"document version {doc.version} is older than OpenSim 1.9.1; expected 10901 or "
                "newer (OpenSim 4.6 and osimlite refuse it: open and save it in OpenSim 3.3 to upgrade it)",
                doc.file, line, "/")
        return False
    if doc.version < 30000:
        rep.add("OSL104", f"document version {doc.version} predates OpenSim 3.0; OpenSim 4.6 and osimlite "
                "convert it when reading (save it in OpenSim 4.x to upgrade the file)", doc.file, line, "/",
                severity="info")
    if doc.version > LATEST_VERSION:
        rep.add("OSL105", f"document version {doc.version} is newer than OpenSim 4.6 ({LATEST_VERSION}); "
                "properties added since may be ignored", doc.file, line, "/")
    return True


# ====================================================================== XML-level rules
def check_duplicates(mx: ModelXml, rep: Reporter) -> None:
    f = mx.doc.file
    for new, first in mx.duplicates:
        rep.add("OSL301", f"duplicate {new.tag} name {new.name!r}: already defined at line {first.el.sourceline} "
                f"({first.path}); expected unique names", f, new.el.sourceline, new.path)
    seen: dict[str, Comp] = {}
    for c in mx.coordinates:
        first = seen.get(c.name)
        if first is not None and first.path != c.path:
            # OpenSim 4.6 loads it (both coordinates are in its CoordinateSet), but a name in an IK
            # task, a coupler constraint or a .mot column header means the first: the model silently does
            # the wrong thing, an error (issue 23)
            rep.add("OSL301", f"duplicate coordinate name {c.name!r}: also defined at line {first.el.sourceline} "
                    f"({first.path}); expected unique names: OpenSim 4.6 and osimlite load both, but an IK task, a "
                    f"coupler constraint or a motion column named {c.name!r} means {first.path}, and the IK .mot has "
                    f"two {c.name!r} columns", f, c.el.sourceline, c.path, severity="error",
                    hint="Rename one of the coordinates so that every name addresses one coordinate.")
        seen.setdefault(c.name, c)


def check_properties(mx: ModelXml, rep: Reporter) -> None:
    """OSL106 for numeric / boolean properties of kinematic components."""
    f = mx.doc.file
    owners = [c for c in mx.comps.values() if c.kind in _PROP_OWNERS]
    owners += [c for c in mx.members.get("ConstraintSet", [])]
    for c in [None] + owners:
        el = mx.model_el if c is None else c.el
        base = "" if c is None else c.path
        for p in kids(el):
            if p.tag in _NUM_PROPS:
                n = _NUM_PROPS[p.tag]
                if c is None and p.tag != "gravity":
                    continue
                txt = (p.text or "").strip()
                vals = numbers(txt)
                where = f"{base}/{p.tag}"
                if vals is None:
                    rep.add("OSL106", f"{_desc(c)}: <{p.tag}> must hold {n} number(s), got {txt[:60]!r}", f,
                            p.sourceline, where)
                elif len(vals) != n:
                    rep.add("OSL106", f"{_desc(c)}: <{p.tag}> must hold {n} number(s), got {len(vals)}", f,
                            p.sourceline, where)
                elif p.tag != "range" and not all(math.isfinite(v) for v in vals):
                    rep.add("OSL106", f"{_desc(c)}: <{p.tag}> must hold finite numbers, got {txt[:60]!r}", f,
                            p.sourceline, where)
                elif p.tag == "range" and any(math.isnan(v) for v in vals):
                    rep.add("OSL106", f"{_desc(c)}: <range> must hold numbers, got {txt!r}", f, p.sourceline, where)
            elif p.tag in _BOOL_PROPS and c is not None:
                txt = (p.text or "").strip()
                if txt and boolean(txt) is None:
                    rep.add("OSL106", f"{_desc(c)}: <{p.tag}> must be true or false, got {txt[:40]!r}", f,
                            p.sourceline, f"{base}/{p.tag}")


def _socket_kind(tag: str) -> tuple[str, str]:
    """(socket name, 'frame' | 'coordinate' | 'other') of a socket/connector element tag."""
    name = tag.split("_", 1)[1] if "_" in tag else tag
    for suffix in ("_connectee_name", "_connectee_names"):
        if name.endswith(suffix):
            name = name[: -len(suffix)]
    if name in ("parent", "child") or name.endswith("frame") or name.endswith("body"):
        return name, "frame"
    if "coordinate" in name:
        return name, "coordinate"
    return name, "other"


def check_references(mx: ModelXml, rep: Reporter) -> None:
    """OSL201/OSL202/OSL205 over every socket, body name and coordinate name in the document."""
    f = mx.doc.file
    bodies = mx.body_names()
    coords = mx.coordinate_names()
    wraps = {c.name for c in mx.comps.values() if c.kind == "wrap"}
    forces = {c.name for c in mx.members.get("ForceSet", [])}
    frame_paths = sorted(p for p, c in mx.comps.items() if c.kind in FRAME_KINDS)
    for r in mx.refs:
        owner = mx.comps.get(r.owner)
        where = f"{r.owner}/{r.tag}"
        line = r.el.sourceline
        who = _desc(owner)
        if r.tag.startswith(("socket_", "connector_")):
            sname, skind = _socket_kind(r.tag)
            if not r.text:
                if skind == "frame" and owner is not None and owner.kind in ("joint", "frame", "marker"):
                    rule = "OSL201"
                    rep.add(rule, f"{who}: <{r.tag}> is empty; expected the path of a body or frame "
                            "(e.g. /bodyset/pelvis)", f, line, where)
                continue
            for tok in r.text.split():
                if "|" in tok:
                    continue
                want = FRAME_KINDS if skind == "frame" else frozenset({"coordinate"}) if skind == "coordinate" \
                    else None
                rule = "OSL201" if skind == "frame" else "OSL202" if skind == "coordinate" else "OSL205"
                path, exact = mx.resolve(r.owner, tok, want)
                if path is None:
                    other, _ = mx.resolve(r.owner, tok, None)
                    what = "body or frame" if skind == "frame" else "coordinate" if skind == "coordinate" \
                        else "component"
                    if other is not None and want is not None:
                        rep.add(rule, f"{who}: <{r.tag}> names {tok!r}, which is a {mx.comps[other].tag}, not a "
                                f"{what}", f, line, where)
                    else:
                        options = frame_paths if skind == "frame" else \
                            [c.path for c in mx.coordinates] if skind == "coordinate" else list(mx.comps)
                        rep.add(rule, f"{who}: <{r.tag}> names {tok!r}, which is not a {what} of the model; "
                                f"expected one of {_list(options)}{_close(tok, options)}", f, line, where)
                elif not exact:
                    sev = "warning" if (mx.doc.version or 0) < 40000 else "error"
                    rep.add(rule, f"{who}: <{r.tag}> {tok!r} does not resolve from {r.owner} (OpenSim 4.6 fails "
                            f"with ComponentNotFoundOnSpecifiedPath; osimlite finds {path} by name); expected the "
                            f"path {path}", f, line, where, severity=sev)
        elif r.tag in ("parent_body", "body", "body_name", "body_1", "body_2"):
            if not r.text:
                if r.tag == "parent_body" or (r.tag == "body" and owner is not None and owner.kind == "marker"):
                    rep.add("OSL201", f"{who}: <{r.tag}> is empty; expected the name of a body or ground", f, line,
                            where)
                continue
            if r.text not in bodies:
                rep.add("OSL201", f"{who}: <{r.tag}> names {r.text!r}, which is not a body of the model; expected "
                        f"one of {_list(bodies)}{_close(r.text, bodies)}", f, line, where)
        elif r.tag == "wrap_object":
            if r.text and r.text not in wraps:
                rep.add("OSL205", f"{who}: <wrap_object> names {r.text!r}, which is not a wrap object of the model"
                        f"{_close(r.text, wraps)}", f, line, where)
        elif r.tag == "actuator_list":
            for tok in r.text.split():
                if tok.upper() != "ALL" and tok not in forces:
                    rep.add("OSL205", f"{who}: <actuator_list> names {tok!r}, which is not a force/actuator of the "
                            f"model{_close(tok, forces)}", f, line, where)
        else:   # coordinate names
            toks = r.text.split()
            if not toks:
                if r.tag in ("independent_coordinate_names", "dependent_coordinate_name"):
                    rep.add("OSL202", f"{who}: <{r.tag}> is empty; expected coordinate name(s)", f, line, where)
                continue
            for tok in toks:
                if tok not in coords:
                    rep.add("OSL202", f"{who}: <{r.tag}> names {tok!r}, which is not a coordinate of the model; "
                            f"expected one of {_list(coords)}{_close(tok, coords)}", f, line, where)
    for j in mx.joints:
        if mx.is3x and j.comp.el.getparent() is not None and j.comp.el.getparent().tag == "Joint":
            if j.parent_ref is None:
                rep.add("OSL201", f"joint {j.comp.name!r} has no <parent_body>; expected the name of its parent body",
                        f, j.comp.el.sourceline, j.comp.path)
            continue
        for side in ("parent", "child"):
            if getattr(j, f"{side}_ref") is None:
                rep.add("OSL201", f"joint {j.comp.name!r} has no <socket_{side}_frame>; expected the path of its "
                        f"{side} frame (e.g. {'/ground' if side == 'parent' else '/bodyset/<body>'})", f,
                        j.comp.el.sourceline, f"{j.comp.path}/socket_{side}_frame")
    for c in mx.frames:
        for tag in ("socket_parent", "socket_parent_connectee_name", "connector_parent_connectee_name"):
            el, txt = leaf_text(c.el, tag)
            if el is not None:
                p, _ = mx.resolve(c.path, txt or "", FRAME_KINDS)
                if p is not None and mx.frame_base(c.path) is None:
                    rep.add("OSL201", f"frame {c.name!r}: its chain of socket_parent frames never reaches a body "
                            "(circular reference); expected a chain ending at a body or ground", f,
                            el.sourceline, f"{c.path}/{tag}")
                break
        else:
            if c.tag == "PhysicalOffsetFrame":
                rep.add("OSL201", f"frame {c.name!r} has no <socket_parent>; expected the path of the frame it is "
                        "attached to", f, c.el.sourceline, c.path)


def _graph(mx: ModelXml):
    """(edges accepted into the tree, parent of each body, children of each node); cached."""
    if getattr(mx, "_graph_cache", None) is not None:
        return mx._graph_cache
    nodes = ["/ground"] + [b.path for b in mx.bodies]
    uf = {n: n for n in nodes}

    def find(n):
        while uf[n] != n:
            uf[n] = uf[uf[n]]
            n = uf[n]
        return n
    tree, loops, self_loops = [], [], []
    for j in mx.joints:
        a, b = mx.frame_base(j.parent), mx.frame_base(j.child)
        if a is None or b is None or a not in uf or b not in uf:
            continue
        if a == b:
            self_loops.append((j, a))
        elif find(a) == find(b):
            loops.append((j, a, b))
        else:
            uf[find(a)] = find(b)
            tree.append((j, a, b))
    adj: dict[str, list] = {n: [] for n in nodes}
    for j, a, b in tree:
        adj[a].append((b, j))
        adj[b].append((a, j))
    inboard: dict[str, Any] = {}
    children: dict[str, list[str]] = {n: [] for n in nodes}
    seen = {"/ground"}
    queue = ["/ground"]
    while queue:
        n = queue.pop()
        for m, j in adj[n]:
            if m not in seen:
                seen.add(m)
                inboard[m] = j
                children[n].append(m)
                queue.append(m)
    used = {x for _, a, b in tree for x in (a, b)} | {x for _, a, b in loops for x in (a, b)} | \
        {a for _, a in self_loops}
    mx._graph_cache = (tree, loops, self_loops, inboard, children, seen, used)
    return mx._graph_cache


def check_graph(mx: ModelXml, rep: Reporter) -> None:
    """OSL302 bodies not reached from ground, OSL303 kinematic loops."""
    f = mx.doc.file
    tree, loops, self_loops, inboard, children, reached, used = _graph(mx)
    for j, a in self_loops:
        rep.add("OSL303", f"joint {j.comp.name!r} connects {a} to itself (parent and child frames are both on it); "
                "expected frames on two different bodies (OpenSim cannot build such a joint either)", f,
                j.comp.el.sourceline, j.comp.path, severity="error")
    for j, a, b in loops:
        rep.add("OSL303", f"joint {j.comp.name!r} ({a} -> {b}) closes a kinematic loop: both bodies are already "
                "connected through other joints. This can be a valid OpenSim model (OpenSim 4.6 cuts the loop with a "
                "weld constraint), but it is not evaluable by osimlite, which needs a tree (each body the child of one "
                "joint)", f, j.comp.el.sourceline, j.comp.path)
    hidden = _names_in_unresolved_joints(mx)
    cascade = _cut_off_by_dangling_joints(mx, tree, reached)
    for joint_path, bodies in cascade.items():     # one cause, reported once (OSL201), not per body
        names = [b.rsplit("/", 1)[-1] for b in bodies]
        for fd in rep.findings:
            if fd.rule == "OSL201" and fd.file == f and (fd.element or "").startswith(joint_path):
                fd.message += (f"; so {len(names)} bod{'y is' if len(names) == 1 else 'ies are'} not connected to "
                               f"ground ({', '.join(names)}; not reported again as OSL302)")
                break
    cut = {b for bodies in cascade.values() for b in bodies}
    for b in mx.bodies:
        if b.path in reached or b.path in cut:
            continue
        if b.path not in used:
            if b.name in hidden:
                continue   # its joint has a dangling frame, reported by OSL201
            rep.add("OSL302", f"body {b.name!r} has no joint; expected one joint whose child (or parent) frame is "
                    "on this body, connecting it towards ground", f, b.el.sourceline, b.path)
        else:
            rep.add("OSL302", f"body {b.name!r} is connected by joints only to bodies that do not reach ground; "
                    "expected a chain of joints from ground", f, b.el.sourceline, b.path)


def _cut_off_by_dangling_joints(mx: ModelXml, tree, reached) -> dict[str, list[str]]:
    """joint path -> the unreached bodies connected (through accepted joints) to the resolved
    end of that joint, whose other end does not resolve: the bodies it should have connected."""
    adj: dict[str, set[str]] = {}
    for _, a, b in tree:
        adj.setdefault(a, set()).add(b)
        adj.setdefault(b, set()).add(a)
    out: dict[str, list[str]] = {}
    taken: set[str] = set()
    for j in mx.joints:
        ends = [mx.frame_base(j.parent), mx.frame_base(j.child)]
        known = [e for e in ends if e is not None]
        if len(known) != 1 or known[0] in reached or known[0] in taken:
            continue
        comp, stack = [], [known[0]]
        while stack:
            n = stack.pop()
            if n in taken or n in reached or n == "/ground":
                continue
            taken.add(n)
            comp.append(n)
            stack.extend(adj.get(n, ()))
        if comp:
            out[j.comp.path] = comp
    return out


def _names_in_unresolved_joints(mx: ModelXml) -> set[str]:
    """Names mentioned by joints whose parent/child frame does not resolve to a body (their
    bodies look jointless only because of that dangling reference)."""
    out: set[str] = set()
    for j in mx.joints:
        if mx.frame_base(j.parent) is not None and mx.frame_base(j.child) is not None:
            continue
        texts = [(r.text or "") for r in (j.parent_ref, j.child_ref) if r is not None]
        if mx.is3x and j.comp.el.getparent() is not None and j.comp.el.getparent().tag == "Joint":
            texts.append(j.comp.el.getparent().getparent().get("name") or "")
        for fr in mx.frames:
            if fr.path.startswith(j.comp.path + "/"):
                texts.append(leaf_text(fr.el, "socket_parent")[1] or "")
        texts.extend((e.text or "") for e in j.comp.el.iter("connectee_name"))   # pre-4.0 <connectors>
        for t in texts:
            parts = [p for p in t.replace("/", " ").split() if p not in ("..", ".")]
            out.update(parts)
            out.update(p[: -len("_offset")] for p in parts if p.endswith("_offset"))
    return out


def _fn_children(ta) -> list:
    out = []
    for c in kids(ta):
        if c.tag in ("coordinates", "axis"):
            continue
        if c.tag == "function":
            inner = kids(c)
            if inner:
                out.append(inner[0])
            continue
        if c.get("name") == "function" or c.tag in FUNCTION_TAGS:
            out.append(c)
    return out


# OpenSim 4.6 joint types osimlite does not evaluate (``dir(opensim)``, measured): a model using one
# is valid for OpenSim, so the validator warns instead of failing it
OPENSIM_ONLY_JOINTS: frozenset[str] = frozenset()  # none at present (ConstantCurvatureJoint is evaluated)

# what osimlite's reader says when a valid OpenSim feature is beyond it (not a defect of the file)
_LIMITATION_MARKERS = ("(not supported by osimlite)",)


def check_joints(mx: ModelXml, rep: Reporter) -> None:
    """Joint types, coordinate counts, CustomJoint axes and their coordinates/functions."""
    f = mx.doc.file
    for j in mx.joints:
        c = j.comp
        names = [ce.get("name") or "" for ce in j.coords]
        if c.tag not in JOINT_TYPES:
            if c.tag in OPENSIM_ONLY_JOINTS:
                rep.add("OSL305", f"joint {c.name!r} is a <{c.tag}>: valid OpenSim model, not evaluable by osimlite "
                        f"(osimlite's kinematics and IK refuse it; supported types: {', '.join(JOINT_TYPES)})", f,
                        c.el.sourceline, c.path, severity="warning")
            else:
                rep.add("OSL305", f"joint {c.name!r} is a <{c.tag}>, which osimlite cannot evaluate (it affects "
                        f"kinematics) and which is not an OpenSim 4.6 joint type either; supported types: "
                        f"{', '.join(JOINT_TYPES)}", f, c.el.sourceline, c.path, severity="error")
            continue
        if c.tag != "CustomJoint":
            n = STANDARD_DOF[c.tag]
            if len(names) > n:
                rep.add("OSL307", f"{c.tag} {c.name!r} lists {len(names)} coordinates {names}; expected at most {n}",
                        f, c.el.sourceline, c.path)
            continue
        st = leaf_text(c.el, "SpatialTransform")[0]
        if st is None:
            rep.add("OSL106", f"CustomJoint {c.name!r} has no <SpatialTransform>; expected six TransformAxis "
                    "elements (without them the joint does not move)", f, c.el.sourceline, c.path)
            continue
        axes: dict[str, Any] = {}
        for ta in kids(st, "TransformAxis"):
            an = ta.get("name") or ""
            w = f"{c.path}/SpatialTransform/{an}"
            if an not in _AXIS_NAMES:
                rep.add("OSL106", f"CustomJoint {c.name!r}: TransformAxis name {an!r} is not one of "
                        f"{', '.join(_AXIS_NAMES)}", f, ta.sourceline, w)
                continue
            if an in axes:
                rep.add("OSL301", f"CustomJoint {c.name!r}: TransformAxis {an!r} appears twice (first at line "
                        f"{axes[an].sourceline}); expected each axis once", f, ta.sourceline, w)
                continue
            axes[an] = ta
        used: set[str] = set()
        vecs: dict[str, np.ndarray] = {}
        for i, an in enumerate(_AXIS_NAMES):
            ta = axes.get(an)
            w = f"{c.path}/SpatialTransform/{an}"
            if ta is None:
                vecs[an] = np.array(_DEFAULT_AXES[i], float)
                continue
            ael, atxt = leaf_text(ta, "axis")
            if ael is None:
                vecs[an] = np.array(_DEFAULT_AXES[i], float)
            else:
                v = numbers(atxt)
                if v is None or len(v) != 3 or not all(math.isfinite(x) for x in v):
                    rep.add("OSL106", f"CustomJoint {c.name!r}: <axis> of {an} must hold 3 finite numbers, got "
                            f"{atxt!r}", f, ael.sourceline, w + "/axis")
                else:
                    vec = np.array(v, float)
                    if not np.linalg.norm(vec) > 0:
                        rep.add("OSL304", f"CustomJoint {c.name!r}: {an} has a zero-length axis; expected a "
                                "non-zero direction", f, ael.sourceline, w + "/axis")
                    else:
                        vecs[an] = vec / np.linalg.norm(vec)
            cel, ctxt = leaf_text(ta, "coordinates")
            cn = (ctxt or "").split()
            for name in cn:
                used.add(name)
                if name not in names:
                    rep.add("OSL202", f"CustomJoint {c.name!r}: {an} names coordinate {name!r}, which the joint "
                            f"does not define; expected one of {names}{_close(name, names)}", f,
                            (cel if cel is not None else ta).sourceline, w + "/coordinates")
            empty_fn = leaf_text(ta, "function")[0] is not None and not kids(leaf_text(ta, "function")[0])
            if cn and not _fn_children(ta) and not (empty_fn and len(cn) == 1):
                # an empty <function/> on a one-coordinate axis is LinearFunction(1, 0) in OpenSim 4.6
                # (SpatialTransform::connectToJoint), as in osimlite's reader; a missing one is Constant(0)
                rep.add("OSL401", f"CustomJoint {c.name!r}: {an} names coordinate {cn[0]!r} but has no function; "
                        "expected a <function> (OpenSim uses Constant(0) and the coordinate silently has no effect)",
                        f, ta.sourceline, w)
        for trip in (_AXIS_NAMES[:3], _AXIS_NAMES[3:]):
            for a in range(3):
                for b in range(a + 1, 3):
                    va, vb = vecs.get(trip[a]), vecs.get(trip[b])
                    if va is None or vb is None:
                        continue
                    if np.linalg.norm(np.cross(va, vb)) < 1e-5:
                        line = (axes.get(trip[b]) if axes.get(trip[b]) is not None else st).sourceline
                        rep.add("OSL304", f"CustomJoint {c.name!r}: axes {trip[a]} {np.round(va, 6).tolist()} and "
                                f"{trip[b]} {np.round(vb, 6).tolist()} are collinear; expected non-parallel axes "
                                "(OpenSim refuses to load the model)", f, line,
                                f"{c.path}/SpatialTransform/{trip[b]}")
        for ce, name in zip(j.coords, names):
            if name and name not in used:
                rep.add("OSL504", f"CustomJoint {c.name!r}: coordinate {name!r} is named by no TransformAxis; "
                        "expected it in the <coordinates> of at least one axis (as is it moves nothing)", f,
                        ce.sourceline, f"{c.path}/{name}")


def check_coordinates(mx: ModelXml, rep: Reporter) -> None:
    """OSL501 default outside range, OSL502 min > max, OSL503 prescribed without function."""
    f = mx.doc.file
    for c in mx.coordinates:
        el = c.el
        rel, rtxt = leaf_text(el, "range")
        rng = numbers(rtxt) if rel is not None else [-10.0, 10.0]
        dval = 0.0
        del_, dtxt = leaf_text(el, "default_value")
        if del_ is not None:
            v = numbers(dtxt)
            dval = v[0] if v and len(v) == 1 else None
        clamped = boolean(leaf_text(el, "clamped")[1]) or False
        if rng is None or len(rng) != 2 or any(math.isnan(x) for x in rng):
            continue                                   # OSL106
        lo, hi = rng
        if lo > hi:
            rep.add("OSL502", f"coordinate {c.name!r}: range is {lo:g} {hi:g}; expected min <= max", f,
                    rel.sourceline, f"{c.path}/range")
            continue
        if dval is not None and math.isfinite(dval) and not (lo - SQRT_EPS <= dval <= hi + SQRT_EPS):
            line = del_.sourceline if del_ is not None else el.sourceline
            if clamped:
                rep.add("OSL501", f"coordinate {c.name!r}: default_value {dval:g} is outside its range [{lo:g}, "
                        f"{hi:g}] and the coordinate is clamped; expected a default inside the range (OpenSim "
                        "refuses to initialise the model)", f, line, f"{c.path}/default_value", severity="error")
            else:
                rep.add("OSL501", f"coordinate {c.name!r}: default_value {dval:g} is outside its range [{lo:g}, "
                        f"{hi:g}]; expected a default inside the range (it is IK's initial guess)", f, line,
                        f"{c.path}/default_value")
        pel, ptxt = leaf_text(el, "prescribed")
        if boolean(ptxt):
            fn = leaf_text(el, "prescribed_function")[0]
            has_fn = fn is not None and bool(kids(fn)) or any(k.get("name") == "prescribed_function" for k in kids(el))
            if not has_fn:
                rep.add("OSL503", f"coordinate {c.name!r}: prescribed is true but there is no prescribed_function; "
                        "expected a function of time (OpenSim silently resets prescribed to false)", f,
                        pel.sourceline, f"{c.path}/prescribed")


def _inertia(el) -> list[float] | None:
    iel, itxt = leaf_text(el, "inertia")
    if iel is not None:
        v = numbers(itxt)
        return v if v is not None and len(v) == 6 and all(map(math.isfinite, v)) else None
    out = []
    for k in ("xx", "yy", "zz", "xy", "xz", "yz"):
        kel, ktxt = leaf_text(el, f"inertia_{k}")
        v = numbers(ktxt) if kel is not None else [0.0]
        if v is None or len(v) != 1 or not math.isfinite(v[0]):
            return None
        out.append(v[0])
    return out


def check_inertia(mx: ModelXml, rep: Reporter) -> None:
    """OSL601 mass, OSL602 positive (semi-)definiteness, OSL603 triangle inequality."""
    f = mx.doc.file
    tree, loops, self_loops, inboard, children, reached, used = _graph(mx)
    for b in mx.bodies:
        mel, mtxt = leaf_text(b.el, "mass")
        mass = 0.0
        if mel is not None:
            v = numbers(mtxt)
            if v is None or len(v) != 1 or not math.isfinite(v[0]):
                mass = None
            else:
                mass = v[0]
        line = mel.sourceline if mel is not None else b.el.sourceline
        if mass is not None:
            if mass < 0:
                rep.add("OSL601", f"body {b.name!r}: mass is {mass:g} kg; expected a positive mass", f, line,
                        f"{b.path}/mass")
            elif mass == 0:
                j = inboard.get(b.path)
                dof = 0 if j is None else len(j.coords) if j.comp.tag == "CustomJoint" else \
                    STANDARD_DOF.get(j.comp.tag, len(j.coords))
                if j is None:
                    pass                                  # not connected: OSL302
                elif dof == 0:
                    rep.add("OSL601", f"body {b.name!r}: mass is 0 kg; the body is welded to its parent by "
                            f"{j.comp.name!r}, so this is harmless", f, line, f"{b.path}/mass", severity="info")
                elif not children.get(b.path):
                    rep.add("OSL601", f"body {b.name!r}: mass is 0 kg on a leaf body moved by joint "
                            f"{j.comp.name!r}; expected a positive mass (the mass matrix is singular for dynamics)",
                            f, line, f"{b.path}/mass", severity="warning")
                else:
                    rep.add("OSL601", f"body {b.name!r}: mass is 0 kg on a body moved by joint {j.comp.name!r}; "
                            "expected a positive mass (kinematics are unaffected; dynamics need its children to "
                            "carry mass)", f, line, f"{b.path}/mass", severity="warning")
        I = _inertia(b.el)
        if I is None:
            continue
        M = np.array([[I[0], I[3], I[4]], [I[3], I[1], I[5]], [I[4], I[5], I[2]]])
        ev = np.linalg.eigvalsh(M)
        scale = max(float(np.abs(ev).max()), 1e-300)
        iel = leaf_text(b.el, "inertia")[0]
        ln = (iel if iel is not None else b.el).sourceline
        w = f"{b.path}/inertia"
        if ev[0] < -1e-9 * scale:
            rep.add("OSL602", f"body {b.name!r}: inertia {I} has principal moments {np.round(ev, 9).tolist()}; "
                    "expected all >= 0 (not positive definite; OpenSim 4.6 loads it, kinematics are unaffected, dynamics "
                    "are meaningless)", f, ln, w)
            continue
        if ev[0] <= 1e-9 * scale or ev.max() == 0:
            if mass:
                what = "zero (a point mass)" if ev.max() == 0 else \
                    f"singular (principal moments {np.round(ev, 9).tolist()})"
                # a point mass (zero inertia) is a valid idealisation (OpenSim's double pendulum): info
                rep.add("OSL602", f"body {b.name!r}: inertia is {what} with mass {mass:g} kg; expected a positive "
                        "definite inertia for a rigid body (kinematics are unaffected)", f, ln, w,
                        severity="info" if ev.max() == 0 else "warning")
            continue
        if ev[0] + ev[1] < ev[2] * (1 - 1e-6):
            rep.add("OSL603", f"body {b.name!r}: principal moments {np.round(ev, 9).tolist()} violate the triangle "
                    f"inequality ({ev[0]:.4g} + {ev[1]:.4g} < {ev[2]:.4g}); expected each moment <= the sum of the "
                    "other two", f, ln, w)


def check_markers_xml(mx: ModelXml, rep: Reporter) -> None:
    """OSL702: markers attached to ground."""
    f = mx.doc.file
    for m in mx.markers:
        ref = None
        for tag in ("socket_parent_frame", "socket_parent_frame_connectee_name", "connector_parent_frame_connectee_name",
                    "body"):
            el, txt = leaf_text(m.el, tag)
            if el is not None:
                ref = (el, txt, tag)
                break
        if ref is None:                                  # 30500..30507: <connectors><Connector_X_ name="parent_frame">
            el = connector_ref(m.el, "parent")
            if el is not None:
                ref = (el, (el.text or "").strip(), "connectee_name")
        if ref is None:
            rep.add("OSL201", f"marker {m.name!r} names no frame; expected <socket_parent_frame> (4.x) or <body> "
                    "(3.x)", f, m.el.sourceline, m.path)
            continue
        el, txt, tag = ref
        if tag == "body":
            target = "/ground" if txt in ("ground", mx.ground_name) else None
        else:
            target, _ = mx.resolve(m.path, txt or "", FRAME_KINDS)
            target = mx.frame_base(target) if target else None
        if target == "/ground":
            rep.add("OSL702", f"marker {m.name!r} is attached to ground; expected the body it sits on (a ground "
                    "marker never moves with the model)", f, el.sourceline, f"{m.path}/{tag}")


def _enforced(c: Comp, version: int) -> bool:
    """OpenSim's reading: ``isDisabled`` counts only below Version 30509, else ``isEnforced`` (default true)."""
    dis = boolean(leaf_text(c.el, "isDisabled")[1])
    if dis is not None and version < 30509:
        return not dis
    enf = boolean(leaf_text(c.el, "isEnforced")[1])
    return True if enf is None else enf


EVALUATED_CONSTRAINTS = ("CoordinateCouplerConstraint", "PointConstraint", "WeldConstraint")  # = ik.problem.SUPPORTED_CONSTRAINTS


def check_unsupported(mx: ModelXml, rep: Reporter) -> None:
    """OSL305 components that affect kinematics but that osimlite ignores; OSL306 the others."""
    f = mx.doc.file
    version = mx.doc.version or 0
    for c in mx.members.get("ConstraintSet", []):
        if c.tag in EVALUATED_CONSTRAINTS:
            continue
        if _enforced(c, version):
            rep.add("OSL305", f"{c.tag} {c.name!r} is enforced and constrains the kinematics, but osimlite does not "
                    "evaluate it (IK results will differ from OpenSim's)", f, c.el.sourceline, c.path)
    for c in mx.frames:
        if c.tag not in ("PhysicalOffsetFrame", "StationDefinedFrame"):
            rep.add("OSL305", f"frame {c.name!r} is a <{c.tag}>, which osimlite does not evaluate; components "
                    "attached to it cannot be placed", f, c.el.sourceline, c.path)
    ignored: dict[str, dict[str, int]] = {}
    for set_tag, members in mx.members.items():
        if set_tag == "FrameSet" and version < 30512:
            continue   # a 4.0-beta FrameSet: its frames are read as the model's components (evaluated)
        if set_tag in ("BodySet", "JointSet", "MarkerSet"):
            for c in members:
                if set_tag == "MarkerSet" and c.tag != "Marker":
                    ignored.setdefault(set_tag, {}).setdefault(c.tag, 0)
                    ignored[set_tag][c.tag] += 1
            continue
        for c in members:
            if set_tag == "ConstraintSet" and c.tag in EVALUATED_CONSTRAINTS:
                continue
            if set_tag == "ConstraintSet" and _enforced(c, version):
                continue
            ignored.setdefault(set_tag, {}).setdefault(c.tag, 0)
            ignored[set_tag][c.tag] += 1
    for set_tag, tags in ignored.items():
        n = sum(tags.values())
        parts = ", ".join(f"{t} x{k}" for t, k in sorted(tags.items(), key=lambda kv: -kv[1]))
        set_el = next((s for s in kids(mx.model_el, set_tag)), None)
        rep.add("OSL306", f"{set_tag}: {n} component(s) not evaluated by osimlite ({parts}); kinematics unaffected",
                f, set_el.sourceline if set_el is not None else None,
                "/" + ((set_el.get("name") if set_el is not None else None) or set_tag.lower()))


def check_length_units(mx: ModelXml, rep: Reporter) -> None:
    el, txt = leaf_text(mx.model_el, "length_units")
    if el is not None and txt and txt.lower() not in ("meters", "meter", "m", "metres", "metre"):
        rep.add("OSL753", f"length_units is {txt!r}; expected meters (OpenSim ignores length_units and reads every "
                "length as metres)", mx.doc.file, el.sourceline, "/length_units")


XML_CHECKS: list[Callable[[ModelXml, Reporter], None]] = [
    check_duplicates, check_properties, check_references, check_graph, check_joints, check_functions,
    check_coordinates, check_inertia, check_markers_xml, check_unsupported, check_length_units,
]


MODEL_CHECKS: list[Callable[[ModelResult, Reporter], None]] = [check_marker_distance, check_model_scale]


# ====================================================================== loading
_LOAD_RULES = (
    ("not well-formed", "OSL102"), ("entities", "OSL151"), ("not an OpenSim document", "OSL103"),
    ("no <Model>", "OSL103"), ("document version", "OSL104"), ("Version attribute", "OSL104"),
    ("duplicate", "OSL301"), ("collinear", "OSL304"), ("zero-length axis", "OSL304"),
    ("closes a kinematic loop", "OSL303"), ("not connected to ground", "OSL302"), ("have no joint", "OSL302"),
    ("unknown joint type", "OSL305"), ("unsupported body type", "OSL305"), ("at most one coordinate", "OSL305"),
    ("not supported", "OSL305"), ("not implemented", "OSL305"),
    ("names coordinate", "OSL202"), ("socket path", "OSL201"), ("is attached to", "OSL201"),
    ("parent body", "OSL201"), ("socket_parent", "OSL201"), ("no <socket", "OSL201"),
    ("strictly increasing", "OSL402"), ("non-decreasing", "OSL402"), ("values but", "OSL403"),
    ("x has", "OSL403"), ("needs at least", "OSL404"), ("unsupported function type", "OSL405"),
    ("coordinates, expected", "OSL307"), ("no <SpatialTransform>", "OSL106"),
    ("must hold", "OSL106"), ("must be a number", "OSL106"), ("must be true or false", "OSL106"),
    ("malformed number", "OSL406"), ("half_order", "OSL406"), ("coefficients", "OSL406"),
    ("StepFunction", "OSL406"), ("function", "OSL406"),
)


def load_rule(message: str) -> str:
    """The rule a read_model error message belongs to (OSL109 if none matches)."""
    for key, rule_id in _LOAD_RULES:
        if key in message:
            return rule_id
    return "OSL109"


def load_model(res: ModelResult, rep: Reporter) -> None:
    """Load the model with read_model; on failure report its error under the matching rule."""
    from ..formats.osim import read_model_bytes
    doc = res.doc
    try:
        res.model = read_model_bytes(doc.data, doc.path)
        return
    except ReadError as exc:
        msg, line, element = exc.reason, exc.line, exc.element
    except Exception as exc:  # a bug or an unexpected input in the reader
        msg, line, element = f"{type(exc).__name__}: {exc}", None, None
    rule_id = load_rule(msg)
    if element and element.startswith("/OpenSimDocument"):
        element = None          # the reader's raw XML path; our rules give the component path
    if rule_id != "OSL109" and rep.has(doc.file, rule_id):
        rep.add("OSL109", f"osimlite cannot load the model ({msg}); marker-distance and unit checks were skipped",
                doc.file, line, element, severity="info")
        return
    if rule_id == "OSL109" and rep.has(doc.file, severity="error"):
        rep.add("OSL109", f"osimlite cannot load the model ({msg}); marker-distance and unit checks were skipped",
                doc.file, line, element, severity="info")
        return
    if any(k in msg for k in _LIMITATION_MARKERS) and not rep.has(doc.file, severity="error"):
        # the XML checks found nothing wrong: a valid OpenSim model that osimlite cannot evaluate
        rep.add(rule_id, f"valid OpenSim model, not evaluable by osimlite: {msg} (osimlite's kinematics and IK "
                "cannot run on it; marker-distance and unit checks were skipped)", doc.file, line, element,
                severity="warning")
        return
    rep.add(rule_id, f"{msg} (osimlite cannot load the model; marker-distance and unit checks were skipped)",
            doc.file, line, element, severity="error")


def check_model(doc: XmlDoc, rep: Reporter) -> ModelResult:
    """Run every model rule on a parsed model document."""
    res = ModelResult(doc.file, doc, None)
    with rep.guard(doc.file, "version"):
        if not check_version(doc, rep):
            return res
    with rep.guard(doc.file, "index"):
        res.mx = ModelXml(doc)
    if res.mx is None:
        return res
    for chk in XML_CHECKS:
        with rep.guard(doc.file, chk.__name__):
            chk(res.mx, rep)
    with rep.guard(doc.file, "load_model"):
        load_model(res, rep)
    if res.model is not None:
        for chk in MODEL_CHECKS:
            try:
                with np.errstate(all="ignore"), warnings.catch_warnings():
                    warnings.simplefilter("ignore", RuntimeWarning)
                    chk(res, rep)
            except Exception as exc:  # the loaded model is inconsistent (already reported) or a bug
                if rep.has(doc.file, severity="error"):
                    rep.add("OSL109", f"kinematic check {chk.__name__} could not run on this model "
                            f"({type(exc).__name__}: {exc}); fix the errors above", doc.file, severity="info")
                else:
                    rep.add("OSL000", f"check '{chk.__name__}' failed: {type(exc).__name__}: {exc}", doc.file)
    return res
