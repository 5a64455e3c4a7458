"""An index of a model document built from the XML alone (3.x or 4.x), tolerant of errors.

It registers every named component under its OpenSim path (3.x joints as ``/jointset/J``,
the 3.x ground body as ``/ground``), resolves socket paths and name references, and
builds the joint graph. Rules in :mod:`rules_model` walk this index, so one broken
element never hides the others.
"""
from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from typing import Any

from .xmldoc import _LIST_PROPS, XmlDoc, kids, leaf_text

FRAME_KINDS = frozenset({"ground", "body", "frame"})
UNIQUE_KINDS = frozenset({"body", "joint", "coordinate", "marker", "frame", "member", "wrap", "ground"})


@dataclass
class Comp:
    """A named component of the document."""
    tag: str
    name: str
    path: str
    el: Any
    kind: str
    set_tag: str | None = None       # the model-level set holding it (BodySet, ForceSet, ...)


@dataclass
class Ref:
    """A reference-bearing leaf element (socket, body name, coordinate name, ...)."""
    el: Any
    owner: str          # path of the owning component
    owner_el: Any
    tag: str
    text: str


@dataclass
class JointInfo:
    comp: Comp
    parent_ref: Any = None          # element holding the parent reference
    child_ref: Any = None
    parent: str | None = None       # resolved frame path
    child: str | None = None
    coords: list = field(default_factory=list)   # Coordinate elements
    reverse: bool = False


def _is_3x(doc: XmlDoc) -> bool:
    model = doc.top
    version = doc.version or 0
    if version < 30505:
        return True
    if any(c.tag == "JointSet" for c in model):
        return False
    for bs in kids(model, "BodySet"):
        for objs in kids(bs, "objects"):
            for b in kids(objs):
                for jw in kids(b, "Joint"):
                    if kids(jw):
                        return True
    return False


from ..formats.components import normpath as _norm  # noqa: E402  (OpenSim socket path rules, one place)


class ModelXml:
    """Components, references and joints of a model document."""

    def __init__(self, doc: XmlDoc):
        self.doc = doc
        self.model_el = doc.top
        self.is3x = _is_3x(doc)
        self.comps: dict[str, Comp] = {}
        self.by_name: dict[str, list[str]] = defaultdict(list)
        self.duplicates: list[tuple[Comp, Comp]] = []        # (new, first)
        self.refs: list[Ref] = []
        self.bodies: list[Comp] = []
        self.joints: list[JointInfo] = []
        self.coordinates: list[Comp] = []
        self.markers: list[Comp] = []
        self.frames: list[Comp] = []
        self.members: dict[str, list[Comp]] = defaultdict(list)    # set tag -> members
        self.ground_name = "ground"
        self._frame_parent: dict[str, str | None] = {}
        self._joint_comps: list[Comp] = []        # every joint, duplicates included
        self._joint_names = self._name_nameless_joints() if self.is3x else {}
        self._walk()
        if "/ground" not in self.comps and not self.is3x:
            # a 4.0-beta document (30505..30511) may have no <Ground> element: its ground is implicit
            self._register(Comp("Ground", self.ground_name, "/ground", self.model_el, "ground"))
        self._collect_joints()

    # ------------------------------------------------------------------ walk
    def _walk(self) -> None:
        stack: list[tuple[Any, str, Any, str | None]] = [(self.model_el, "", self.model_el, None)]
        while stack:
            el, base, owner_el, set_tag = stack.pop()
            todo = []
            for c in el:
                tag = c.tag
                if not isinstance(tag, str) or (el is self.model_el and tag == "defaults"):
                    continue                      # <defaults> holds templates, not components
                has_kids = any(isinstance(g.tag, str) for g in c)
                name = self._joint_names.get(c) or c.get("name")
                path, comp_kind, cset = self._segment(c, el, base, name, set_tag)
                if not has_kids:
                    self._leaf(c, base, owner_el)
                if comp_kind is not None:
                    comp = Comp(tag, name or tag.lower(), path, c, comp_kind, cset)
                    self._register(comp)
                    todo.append((c, path, c, cset))
                elif has_kids:
                    todo.append((c, path, owner_el, cset))
            stack.extend(reversed(todo))

    def _name_nameless_joints(self) -> dict:
        """3.x joints inside bodies with no (or a blank) name: the lower-case class name, made
        unique as OpenSim 4.6 and osimlite's reader do (``pinjoint``, ``pinjoint_0``, ...)."""
        jels = [j for bs in kids(self.model_el, "BodySet") for objs in kids(bs, "objects") for b in kids(objs)
                for jw in kids(b, "Joint") for j in kids(jw)]
        seen = {"".join((j.get("name") or "").split()) for j in jels} - {""}
        out = {}
        for j in jels:
            if "".join((j.get("name") or "").split()):
                continue
            base = uniq = str(j.tag).lower()
            k = 0
            while uniq in seen:
                uniq = f"{base}_{k}"
                k += 1
            seen.add(uniq)
            out[j] = uniq
        return out

    def _segment(self, c, parent, base: str, name: str | None, set_tag: str | None):
        """(path, component kind or None, set tag) of child ``c`` of ``parent``."""
        tag = c.tag
        gp = parent.getparent()
        if parent.tag == "Joint" and gp is not None and gp.tag == "Body":      # 3.x joint in its body
            return f"/jointset/{name or tag}", "joint", "JointSet"
        if tag == "Ground":
            self.ground_name = name or "ground"
            return "/ground", "ground", None
        if tag == "Body" and name == "ground" and self.is3x and parent.tag == "objects":
            return "/ground", "ground", "BodySet"
        if (self.doc.version or 0) < 30512 and parent.tag == "objects" and gp is not None and gp.tag == "FrameSet" \
                and gp.getparent() is self.model_el and name is not None:
            # a 4.0-beta <FrameSet>'s frames: OpenSim 4.6 moves them into the model's components
            return f"/{name}", self._kind(tag, parent, "FrameSet"), "FrameSet"
        if parent is self.model_el and tag.endswith("Set"):
            return f"/{name or tag.lower()}", None, tag
        if name is not None and tag[:1].isupper():
            kind = self._kind(tag, parent, set_tag)
            return f"{base}/{name}", kind, set_tag
        if tag in _LIST_PROPS and len(c):
            return base, None, set_tag
        return f"{base}/{tag}", None, set_tag

    def _kind(self, tag: str, parent, set_tag: str | None) -> str:
        if tag == "Body":
            return "body"
        if tag.endswith("Joint") and tag != "Joint":
            return "joint"
        if tag == "Coordinate":
            return "coordinate"
        if tag == "Marker":
            return "marker"
        if tag.endswith("Frame") and tag != "FrameGeometry":
            return "frame"
        if tag.startswith("Wrap") and not tag.endswith("Set"):
            return "wrap"
        gp = parent.getparent()
        if parent.tag == "objects" and gp is not None and gp.getparent() is self.model_el:
            return "member"
        return "other"

    def _register(self, comp: Comp) -> None:
        first = self.comps.get(comp.path)
        if comp.kind == "joint":
            self._joint_comps.append(comp)
        if first is not None:
            if comp.kind in UNIQUE_KINDS and first.kind in UNIQUE_KINDS:
                self.duplicates.append((comp, first))
            return
        self.comps[comp.path] = comp
        self.by_name[comp.name].append(comp.path)
        if comp.kind == "body":
            self.bodies.append(comp)
        elif comp.kind == "coordinate":
            self.coordinates.append(comp)
        elif comp.kind == "marker":
            self.markers.append(comp)
        elif comp.kind == "frame":
            self.frames.append(comp)
        parent = comp.el.getparent()
        if comp.kind == "joint":
            self.members["JointSet"].append(comp)
        elif parent is not None and parent.tag == "objects" and parent.getparent() is not None \
                and parent.getparent().getparent() is self.model_el:
            self.members[parent.getparent().tag].append(comp)

    _REF_TAGS = frozenset({"parent_body", "body", "body_name", "body_1", "body_2", "coordinate",
                           "independent_coordinate_names", "dependent_coordinate_name", "x_coordinate",
                           "y_coordinate", "z_coordinate", "coordinate_name", "wrap_object", "actuator_list"})

    def _leaf(self, c, base: str, owner_el) -> None:
        tag = c.tag
        if tag.startswith("socket_") or tag.startswith("connector_") or tag in self._REF_TAGS:
            self.refs.append(Ref(c, base, c.getparent(), tag, (c.text or "").strip()))

    # ------------------------------------------------------------------ resolution
    def resolve(self, owner: str, ref: str, want: frozenset | None = None) -> tuple[str | None, bool]:
        """(path, exact) of socket path ``ref`` owned by ``owner``; exact is False when only a
        search by name found it (what osimlite's reader falls back to)."""
        if not ref:
            return None, False
        cands = [_norm(ref) if ref.startswith("/") else _norm(owner + "/" + ref)]
        if ref == "/" + self.ground_name:
            cands.append("/ground")

        def ok(p: str) -> bool:
            c = self.comps.get(p)
            return c is not None and (want is None or c.kind in want)

        for c in cands:
            if c == "/" + self.ground_name:
                c = "/ground"
            if ok(c):
                return c, True
        # what osimlite's reader also accepts but OpenSim 4.6 does not (ComponentNotFoundOnSpecifiedPath)
        stripped = ref
        while stripped.startswith("../"):
            stripped = stripped[3:]
        alt = _norm("/" + stripped)
        if ok(alt):
            return alt, False
        if ref in ("ground", self.ground_name) and ok("/ground"):
            return "/ground", False
        name = ref.rstrip("/").split("/")[-1]
        matches = [p for p in self.by_name.get(name, ()) if ok(p)]
        if len(matches) == 1:
            return matches[0], False
        return None, False

    def frame_base(self, path: str | None, _depth: int = 0) -> str | None:
        """The body (or /ground) a frame path is ultimately attached to."""
        if path is None or _depth > 64:
            return None
        if path == "/ground":          # also when the document has no ground element (30500..30504)
            return path
        c = self.comps.get(path)
        if c is None:
            return None
        if c.kind in ("ground", "body"):
            return path
        if c.kind != "frame":
            return None
        if path not in self._frame_parent:
            parent = None
            for tag in ("socket_parent", "socket_parent_connectee_name", "connector_parent_connectee_name"):
                el, txt = leaf_text(c.el, tag)
                if el is not None:
                    parent, _ = self.resolve(path, txt or "", FRAME_KINDS)
                    break
            else:
                if c.el.tag == "StationDefinedFrame":     # placed on the frame of its stations
                    el, txt = leaf_text(c.el, "socket_point_a")
                    st, _ = self.resolve(path, txt or "") if el is not None else (None, False)
                    sc = self.comps.get(st) if st else None
                    if sc is not None:
                        el, txt = leaf_text(sc.el, "socket_parent_frame")
                        if el is not None:
                            parent, _ = self.resolve(st, txt or "", FRAME_KINDS)
            self._frame_parent[path] = parent
        return self.frame_base(self._frame_parent[path], _depth + 1)

    def body_names(self) -> set[str]:
        return {b.name for b in self.bodies} | {"ground", self.ground_name}

    def coordinate_names(self) -> set[str]:
        names = {c.name for c in self.coordinates}
        for j in self.joints:                              # OpenSim's default names for missing ones
            n = STANDARD_DOF.get(j.comp.tag)
            if n is not None:
                names |= {f"{j.comp.name}_coord_{k}" for k in range(len(j.coords), n)}
        return names

    # ------------------------------------------------------------------ joints
    def _collect_joints(self) -> None:
        for comp in self._joint_comps:
            el = comp.el
            j = JointInfo(comp)
            ce = leaf_text(el, "coordinates")[0]
            if ce is None:
                cs = leaf_text(el, "CoordinateSet")[0]
                ce = leaf_text(cs, "objects")[0] if cs is not None else None
            j.coords = kids(ce, "Coordinate") if ce is not None else []
            rev_el, rev = leaf_text(el, "reverse")
            j.reverse = (rev or "").lower() == "true"
            if self.is3x and el.getparent() is not None and el.getparent().tag == "Joint":
                body = el.getparent().getparent()
                j.child = f"/bodyset/{body.get('name')}"
                pel, pname = leaf_text(el, "parent_body")
                j.parent_ref = pel
                if pname is not None:
                    if pname in ("ground", self.ground_name):
                        j.parent = "/ground"
                    elif f"/bodyset/{pname}" in self.comps and self.comps[f"/bodyset/{pname}"].kind == "body":
                        j.parent = f"/bodyset/{pname}"
                if j.reverse:
                    j.parent, j.child = j.child, j.parent
            else:
                for side in ("parent", "child"):
                    ref_el = None
                    for tag in (f"socket_{side}_frame", f"socket_{side}_frame_connectee_name",
                                f"connector_{side}_frame_connectee_name", f"socket_{side}_body"):
                        ref_el = leaf_text(el, tag)[0]
                        if ref_el is not None:
                            break
                    path = None
                    if ref_el is None:
                        ref_el = connector_ref(el, side)
                        if ref_el is not None:  # 30500..30507: cut to the last path element, a body name
                            name = (ref_el.text or "").strip().rstrip("/").split("/")[-1]
                            path = "/ground" if name in ("ground", self.ground_name) else f"/bodyset/{name}"
                            if path != "/ground" and (self.comps.get(path) is None or self.comps[path].kind != "body"):
                                path = None
                    elif ref_el is not None:
                        path, _ = self.resolve(comp.path, (ref_el.text or "").strip(), FRAME_KINDS)
                    setattr(j, f"{side}_ref", ref_el)
                    setattr(j, side, path)
            self.joints.append(j)


def connector_ref(el: Any, side: str) -> Any:
    """The ``<connectee_name>`` of a pre-30508 ``<connectors><Connector_X_ name="{side}_body"|"{side}_frame">``
    (OpenSim 4.6 converts these joints in ``Joint::updateFromXMLNode``), or None."""
    conns = leaf_text(el, "connectors")[0]
    for c in kids(conns) if conns is not None else []:
        if c.get("name") in (f"{side}_body", f"{side}_frame"):
            return leaf_text(c, "connectee_name")[0]
    return None


STANDARD_DOF = {"WeldJoint": 0, "PinJoint": 1, "SliderJoint": 1, "UniversalJoint": 2, "BallJoint": 3,
                "GimbalJoint": 3, "EllipsoidJoint": 3, "FreeJoint": 6, "PlanarJoint": 3,
                "ScapulothoracicJoint": 4, "ConstantCurvatureJoint": 3}


@dataclass
class ModelResult:
    """What the session keeps about a checked model."""
    file: str
    doc: XmlDoc | None
    mx: ModelXml | None
    model: Any = None          # osimlite.Model when it loads
