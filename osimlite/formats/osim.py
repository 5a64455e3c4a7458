"""Read ``.osim`` models (OpenSim 3.x ``Version="30000"`` and 4.x) into :class:`osimlite.Model`,
and write them back with minimal changes.

3.x files are converted exactly as OpenSim 4.6 converts them on load
(``opensim-semantics.md`` §1.4): each joint gets two PhysicalOffsetFrames named
``<parent>_offset`` and ``<child>_offset`` whose numbers are rounded to 6 significant
digits, ``reverse`` swaps the sockets, markers' ``<body>`` becomes a frame path.

Writing (:func:`write_model`) patches the original text: only the values changed
through the API (marker locations and parents, offset-frame translations and
orientations) are rewritten; every other byte of the input is kept.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import ModelError, ReadError, WriteError
from ..fileio import atomic_write
from ..model.model import (COUPLED, ROTATIONAL, TRANSLATIONAL, Body, BodyConstraint, Coordinate, CoordinateCoupler, Joint, Marker, Model, OffsetFrame, TransformAxis, UnsupportedComponent)
from ..xmlsafe import child, children, read_xml, text
from .textmap import TextMap as _TextMap
from .components import normpath

JOINT_TYPES = ("CustomJoint", "PinJoint", "SliderJoint", "WeldJoint", "UniversalJoint", "BallJoint",
               "GimbalJoint", "FreeJoint", "PlanarJoint", "EllipsoidJoint", "ScapulothoracicJoint",
               "ConstantCurvatureJoint")

# Joint types with their own X_FM(q) (osimlite/model/joints.py): coordinate count, and their order
_OWN_MOBILITY = {"ScapulothoracicJoint": (4, ""), "ConstantCurvatureJoint": (3, " (x, z, y)")}

# Axes of the non-Custom joint types: (kind, axis, index of the joint coordinate), see §2.4.
_EX, _EY, _EZ = (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)
_STANDARD_AXES = {
    "WeldJoint": [],
    "PinJoint": [("r", _EZ, 0)],
    "SliderJoint": [("t", _EX, 0)],
    "UniversalJoint": [("r", _EX, 0), ("r", _EY, 1)],
    "BallJoint": [("r", _EX, 0), ("r", _EY, 1), ("r", _EZ, 2)],
    "GimbalJoint": [("r", _EX, 0), ("r", _EY, 1), ("r", _EZ, 2)],
    "EllipsoidJoint": [("r", _EX, 0), ("r", _EY, 1), ("r", _EZ, 2)],
    "FreeJoint": [("r", _EX, 0), ("r", _EY, 1), ("r", _EZ, 2), ("t", _EX, 3), ("t", _EY, 4), ("t", _EZ, 5)],
    "PlanarJoint": [("r", _EZ, 0), ("t", _EX, 1), ("t", _EY, 2)],
}
_STANDARD_MOTION = {"SliderJoint": [TRANSLATIONAL], "FreeJoint": [ROTATIONAL] * 3 + [TRANSLATIONAL] * 3,
                    "PlanarJoint": [ROTATIONAL, TRANSLATIONAL, TRANSLATIONAL]}
_AXIS_NAMES = ("rotation1", "rotation2", "rotation3", "translation1", "translation2", "translation3")



class Identity:
    """f(q) = q: the function of every non-Custom joint axis."""
    kind = "Identity"
    linear_slope = 1.0

    @staticmethod
    def value(x):
        return np.asarray(x, dtype=float)

    @staticmethod
    def derivative(x):
        return np.ones_like(np.asarray(x, dtype=float))


IDENTITY = Identity()


def _g6(v: float) -> float:
    """Round like a default C++ stream (6 significant digits), as OpenSim's 3.x converter does."""
    return float("%g" % v)


@dataclass
class Document:
    """The source of a model, kept for write-back."""
    path: str | None
    data: bytes
    tree: Any
    markers: dict = field(default_factory=dict)   # name -> (element, location, parent_frame)
    frames: dict = field(default_factory=dict)    # frame path -> (t_elem, o_elem, translation, orientation)
    text_encoding: str | None = None              # how the bytes were decoded when not as declared (Latin-1)
    coordinates: dict = field(default_factory=dict)  # (joint, name) -> (Coordinate element, locked as read)


class _Reader:
    def __init__(self, path, data, tree):
        self.path = str(path) if path is not None else None
        self.data = data
        self.tree = tree
        self.root = tree.getroot()
        self.unsupported: list[UnsupportedComponent] = []
        self.doc = Document(self.path, data, tree)

    # ---------------------------------------------------------------- helpers
    def err(self, msg, elem=None, element=None):
        return ReadError(msg, path=self.path, line=None if elem is None else elem.sourceline, element=element)

    def floats(self, elem, tag, n=None, default=None, where=""):
        c = child(elem, tag)
        if c is None:
            if default is None:
                raise self.err(f"missing <{tag}>", elem, where)
            return np.array(default, dtype=float)
        try:
            vals = np.array([float(t) for t in (c.text or "").split()], dtype=float)
        except ValueError:
            raise self.err(f"<{tag}> must hold numbers, got {(c.text or '').strip()!r}", c, where) from None
        if n is not None and vals.size != n:
            raise self.err(f"<{tag}> must hold {n} numbers, got {vals.size}", c, where)
        return vals

    def number(self, elem, tag, default, where=""):
        c = child(elem, tag)
        if c is None or not (c.text or "").strip():
            return float(default)
        s = c.text.strip()
        try:
            return float(s)
        except ValueError:
            raise self.err(f"<{tag}> must be a number, got {s!r}", c, where) from None

    def boolean(self, elem, tag, default, where=""):
        c = child(elem, tag)
        if c is None or not (c.text or "").strip():
            return default
        s = c.text.strip().lower()
        if s in ("true", "1"):
            return True
        if s in ("false", "0"):
            return False
        raise self.err(f"<{tag}> must be true or false, got {c.text.strip()!r}", c, where)

    def function(self, elem, where):
        from ..model.functions import read_function
        try:
            return read_function(elem, path=self.path)
        except ReadError as e:
            if e.element is None:
                e.element = where
                e.args = (f"{e.path}:{e.line}, {where}: {e.reason}" if e.path else f"{where}: {e.reason}",)
            raise

    @staticmethod
    def socket(el, name):
        """The element holding socket ``name``'s connectee path, in any layout OpenSim 4.6 reads:
        ``<socket_N>`` (30517+), ``<socket_N_connectee_name>`` (30510..30516),
        ``<connector_N_connectee_name>`` (30508, 30509) or ``<connectors><Connector_X_ name="N">
        <connectee_name>`` (30500..30507). None if absent."""
        for tag in (f"socket_{name}", f"socket_{name}_connectee_name", f"connector_{name}_connectee_name"):
            c = child(el, tag)
            if c is not None:
                return c
        conns = child(el, "connectors")
        for c in children(conns) if conns is not None else []:
            if c.get("name") == name:
                return child(c, "connectee_name")
        return None

    def cname(self, el) -> str:
        """A component's name as OpenSim 4.6 sees it: below Version 30500 whitespace is removed
        from names and a missing name becomes the lower-case class name (``Component::
        updateFromXMLNode``); an empty name becomes the lower-case class name in any version
        (``Component::finalizeFromProperties``)."""
        name = el.get("name")
        if name is not None and self.version < 30500:
            name = "".join(name.split())
        return name if name else str(el.tag).lower()

    def name_joints(self, jels) -> None:
        """Names of the joints in JointSet order. Nameless joints (old files) get the lower-case
        class name, made unique as OpenSim does (the second ``pinjoint`` becomes ``pinjoint_0``,
        then ``pinjoint_1`` … — ``Component::finalizeFromProperties``). A name the file repeats
        explicitly is left alone, and refused later as a duplicate."""
        self.joint_names = {}
        seen = {self.cname(j) for j in jels if "".join((j.get("name") or "").split())}
        for jel in jels:
            base = uniq = self.cname(jel)
            if "".join((jel.get("name") or "").split()):
                continue
            k = 0
            while uniq in seen:
                uniq = f"{base}_{k}"
                k += 1
            seen.add(uniq)
            self.joint_names[jel] = uniq

    def jname(self, jel) -> str:
        return self.joint_names.get(jel) or self.cname(jel)

    # ---------------------------------------------------------------- top level
    def read(self) -> Model:
        root = self.root
        if root.tag != "OpenSimDocument":
            raise self.err(f"not an OpenSim document: root element is <{root.tag}>, expected <OpenSimDocument>", root)
        try:
            version = int(root.get("Version", "0"))
        except ValueError:
            raise self.err(f"Version attribute must be an integer, got {root.get('Version')!r}", root) from None
        model_el = child(root, "Model")
        if model_el is None:
            raise self.err("no <Model> element inside <OpenSimDocument>", root)
        if version < 10901:  # OpenSim 4.6 refuses these too (Model.cpp)
            raise self.err(f"unsupported OpenSim document version {version}: OpenSim 4.6 and osimlite read "
                           "Version 10901 and later; open the model and save it in OpenSim 3.3 to upgrade it", root)
        self.version = version
        self.model_el = model_el
        self.name = model_el.get("name", "")
        self.length_units = text(model_el, "length_units", "meters") or "meters"
        if child(model_el, "JointSet") is None and (version < 30505 or self._has_nested_joints(model_el)):
            model = self.read_3x(model_el)
        else:
            model = self.read_4x(model_el)
        try:
            model.kinematics  # checks the tree: every body reached from ground, no loops
        except ModelError as exc:
            raise self.err(str(exc), model_el, "/jointset") from None
        return model

    @staticmethod
    def _has_nested_joints(model_el) -> bool:
        bs = child(model_el, "BodySet")
        if bs is None:
            return False
        objs = child(bs, "objects")
        for b in children(objs) if objs is not None else []:
            j = child(b, "Joint")
            if j is not None and children(j):
                return True
        return False

    def _set_objects(self, model_el, set_tag):
        s = child(model_el, set_tag)
        if s is None:
            return []
        objs = child(s, "objects")
        return children(objs) if objs is not None else []

    def _check_unique(self, kind, items):
        seen = {}
        for name, elem, where in items:
            if name in seen:
                raise self.err(f"duplicate {kind} name {name!r} (first defined at line {seen[name]})", elem, where)
            seen[name] = elem.sourceline

    # ---------------------------------------------------------------- coordinates
    def coordinate(self, el, joint_name, where) -> Coordinate:
        name = self.cname(el)
        if not name:
            raise self.err("a Coordinate has no name", el, where)
        w = f"{where}/{name}"
        rng = self.floats(el, "range", 2, default=(-10.0, 10.0), where=w)
        self.doc.coordinates[(joint_name, name)] = (el, self.boolean(el, "locked", False, w))
        prescribed = self.boolean(el, "prescribed", False, w)
        pfn = None
        if prescribed:  # OpenSim: prescribed only with a prescribed_function (wrapped or unwrapped form)
            from ..model.functions import read_function_property
            try:
                pfn = read_function_property(el, "prescribed_function", path=self.path)
            except ReadError as e:
                raise self.err(f"prescribed_function: {e.reason}", el, w) from None
            if pfn is not None and getattr(pfn, "nargs", 1) != 1 and pfn.kind != "Constant":
                raise self.err(f"prescribed_function must take one argument (time), its {pfn.kind} takes "
                               f"{pfn.nargs}", el, w)
        return Coordinate(name=name, joint=joint_name, prescribed_function=pfn,
                          default_value=self.number(el, "default_value", 0.0, w),
                          range=(float(rng[0]), float(rng[1])),
                          clamped=self.boolean(el, "clamped", False, w),
                          locked=self.boolean(el, "locked", False, w),
                          prescribed=prescribed and pfn is not None,
                          line=el.sourceline)

    @staticmethod
    def _has_function(el, tag):
        c = child(el, tag)
        return c is not None and (len(children(c)) > 0 or c.get("name") is not None and len(children(c)) > 0)

    def joint_coordinates(self, jel, where):
        coords_el = child(jel, "coordinates")
        if coords_el is None:
            cs = child(jel, "CoordinateSet")
            coords_el = child(cs, "objects") if cs is not None else None
        return [] if coords_el is None else children(coords_el, "Coordinate")

    # ---------------------------------------------------------------- joints
    def joint(self, jel, parent_frame, child_frame, where, path: str | None = None) -> tuple[Joint, list[Coordinate]]:
        """A joint and its coordinates; ``path`` is ``/jointset/NAME`` unless given (a joint in a
        ``<components>`` list)."""
        kind = jel.tag
        name = self.jname(jel)
        if kind not in JOINT_TYPES:
            raise self.err(f"unknown joint type <{kind}>; supported: {', '.join(JOINT_TYPES)}", jel, where)
        coord_els = self.joint_coordinates(jel, where)
        coords = {}
        order = []
        for cel in coord_els:
            c = self.coordinate(cel, name, where)
            if c.name in coords:
                raise self.err(f"duplicate coordinate {c.name!r} in joint {name!r}", cel, where)
            coords[c.name] = c
            order.append(c.name)
        axes: list[TransformAxis] = []
        radii = None
        params = None
        if kind in _OWN_MOBILITY:  # evaluated by osimlite/model/joints.py
            n, what = _OWN_MOBILITY[kind]
            if len(order) > n:
                raise self.err(f"{kind} {name!r} has {len(order)} coordinates, expected {n}{what}", jel, where)
            for k in range(len(order), n):   # missing ones: default coordinates, as OpenSim constructs them
                cn = f"{name}_coord_{k}"
                coords[cn] = Coordinate(name=cn, joint=name, line=jel.sourceline)
                order.append(cn)
            coord_order = order
        if kind == "ScapulothoracicJoint":
            params = {"radii": self.floats(jel, "thoracic_ellipsoid_radii_x_y_z", 3, where=where),
                      "winging_origin": self.floats(jel, "scapula_winging_axis_origin", 2, default=(0, 0), where=where),
                      "winging_direction": self.number(jel, "scapula_winging_axis_direction", 0.0, where)}
            if not np.all(np.isfinite(params["radii"])):
                raise self.err("<thoracic_ellipsoid_radii_x_y_z> must hold three finite numbers", jel, where)
        elif kind == "ConstantCurvatureJoint":
            params = {"neutral": self.floats(jel, "neutral_angle_x_z_y", 3, default=(0, 0, 0), where=where),
                      "length": self.number(jel, "length", 1.0, where)}
            if not (np.all(np.isfinite(params["neutral"])) and np.isfinite(params["length"])):
                raise self.err("<neutral_angle_x_z_y> and <length> must be finite numbers", jel, where)
        elif kind == "CustomJoint":
            st = child(jel, "SpatialTransform")
            if st is None:
                raise self.err("CustomJoint has no <SpatialTransform>", jel, where)
            tas = {ta.get("name"): ta for ta in children(st, "TransformAxis")}
            coord_order = []
            for i, an in enumerate(_AXIS_NAMES):
                ta = tas.get(an)
                w = f"{where}/SpatialTransform/{an}"
                if ta is None:
                    axes.append(TransformAxis(an, np.array(_EX if i in (0, 3) else _EY if i in (1, 4) else _EZ),
                                              None, None, None))
                    continue
                cnames = (text(ta, "coordinates", "") or "").split()
                for cn in cnames:
                    if cn not in coords:
                        raise self.err(f"TransformAxis {an} names coordinate {cn!r}, which joint {name!r} does not "
                                       f"define (its coordinates: {order})", ta, w)
                cname = cnames[0] if cnames else None
                axis = self.floats(ta, "axis", 3, default=_EX if i in (0, 3) else _EY if i in (1, 4) else _EZ,
                                   where=w)
                norm = float(np.linalg.norm(axis))
                if not norm > 0:
                    raise self.err(f"TransformAxis {an} has a zero-length axis", ta, w)
                fn_el = child(ta, "function")
                if fn_el is None:
                    # 4.x unwrapped form: a function element named "function"
                    for c in children(ta):
                        if c.get("name") == "function":
                            fn_el = c
                            break
                fn = None if fn_el is None else self.function(fn_el, w)
                if fn is None and fn_el is not None and cname is not None:
                    # an empty <function/> leaves the property empty, and OpenSim then gives an axis
                    # with one coordinate a LinearFunction(1, 0) (SpatialTransform::connectToJoint);
                    # a missing <function> keeps the default Constant(0)
                    fn = IDENTITY
                nargs = max(1, len(cnames))
                if len(cnames) > 1 and fn is None:
                    raise self.err(f"TransformAxis {an} names {len(cnames)} coordinates {cnames} but has no function "
                                   "(OpenSim refuses it: a multi-coordinate axis needs a function of as many "
                                   "arguments)", ta, w)
                if fn is not None and fn.kind != "Constant" and getattr(fn, "nargs", 1) != nargs:
                    if nargs == 1:
                        raise self.err(f"TransformAxis {an}: its {fn.kind} takes {fn.nargs} arguments, a TransformAxis "
                                       "function takes 1 (a LinearFunction needs exactly 2 coefficients: slope, "
                                       "intercept)", fn_el, w)
                    raise self.err(f"TransformAxis {an}: its {fn.kind} takes {fn.nargs} arguments, but the axis names "
                                   f"{nargs} coordinates {cnames}", fn_el, w)
                axes.append(TransformAxis(an, axis / norm, cname, fn, ta.sourceline,
                                          coordinates=list(cnames) if len(cnames) > 1 else None))
                for cn in cnames:
                    if cn not in coord_order:
                        coord_order.append(cn)
            # collinear axes make OpenSim refuse the model
            for trip in ((0, 1, 2), (3, 4, 5)):
                for a in range(3):
                    for b in range(a + 1, 3):
                        ia, ib = trip[a], trip[b]
                        if _cross_norm(axes[ia].axis, axes[ib].axis) < 1e-5:
                            raise self.err(f"CustomJoint {name!r} has collinear axes {_AXIS_NAMES[ia]} and "
                                           f"{_AXIS_NAMES[ib]} (OpenSim refuses to load it)", jel, where)
            for cn in order:  # coordinates listed but used by no axis come last
                if cn not in coord_order:
                    coord_order.append(cn)
            for c in coord_order:
                coords[c].motion_type = self._custom_motion_type(c, axes)
        else:
            spec = _STANDARD_AXES[kind]
            n = 0 if not spec else max(s[2] for s in spec) + 1
            if len(order) > n:
                raise self.err(f"{kind} {name!r} has {len(order)} coordinates, expected {n}", jel, where)
            for k in range(len(order), n):  # OpenSim's default names
                cn = f"{name}_coord_{k}"
                coords[cn] = Coordinate(name=cn, joint=name, line=jel.sourceline)
                order.append(cn)
            motion = _STANDARD_MOTION.get(kind, [ROTATIONAL] * n)
            for k, cn in enumerate(order):
                coords[cn].motion_type = motion[k]
            for i, (typ, ax, k) in enumerate(spec):
                axes.append(TransformAxis(("rotation" if typ == "r" else "translation") + str(i + 1),
                                          np.array(ax), order[k], IDENTITY))
            if kind == "EllipsoidJoint":
                radii = self.floats(jel, "radii_x_y_z", 3, default=(0.0, 0.0, 0.0), where=where)
            coord_order = order
        j = Joint(name=name, kind=kind, path=path or f"/jointset/{name}", parent_frame=parent_frame,
                  child_frame=child_frame, coordinates=list(coord_order), axes=axes, radii=radii,
                  line=jel.sourceline, params=params)
        return j, [coords[c] for c in coord_order]

    @staticmethod
    def _custom_motion_type(cname, axes) -> int:
        found = None
        for i, ax in enumerate(axes):
            if cname not in (ax.coordinates or [ax.coordinate]):
                continue
            slope = getattr(ax.function, "linear_slope", None) if ax.function is not None else None
            if slope is not None and abs(slope) == 1.0:
                found = ROTATIONAL if i < 3 else TRANSLATIONAL
            elif found is None:
                found = COUPLED
        return ROTATIONAL if found is None else found

    # ---------------------------------------------------------------- markers & constraints
    def markers(self, model_el, resolve) -> list[Marker]:
        out = []
        items = []
        for mel in self._set_objects(model_el, "MarkerSet"):
            if mel.tag != "Marker":
                self.unsupported.append(UnsupportedComponent(mel.tag, mel.get("name", ""), "/markerset", mel.sourceline,
                                                             False))
                continue
            name = self.cname(mel)
            where = f"/markerset/{name}"
            items.append((name, mel, where))
            if self.version < 30501 or child(mel, "body") is not None and child(mel, "socket_parent_frame") is None:
                body = text(mel, "body", "") or ""
                ref = "/ground" if body in ("ground", self.ground_name) else f"/bodyset/{body}"
                elem_parent = child(mel, "body")
            else:
                ref_el = self.socket(mel, "parent_frame")
                if ref_el is None:
                    raise self.err("marker has no <socket_parent_frame>", mel, where)
                ref = resolve(where, (ref_el.text or "").strip(), mel, where)
                elem_parent = ref_el
            if not ref or ref not in self.frame_paths:
                raise self.err(f"marker {name!r} is attached to {ref!r}, which is not a body or frame of the model",
                               mel, where)
            loc = self.floats(mel, "location", 3, default=(0.0, 0.0, 0.0), where=where)
            m = Marker(name=name, parent_frame=ref, location=loc, fixed=self.boolean(mel, "fixed", False, where),
                       line=mel.sourceline)
            self.doc.markers[name] = (mel, loc.copy(), ref, elem_parent)
            out.append(m)
        self._check_unique("marker", items)
        return out

    def constraints(self, model_el, coord_names) -> list[CoordinateCoupler]:
        out = []
        for cel in self._set_objects(model_el, "ConstraintSet"):
            name = self.cname(cel)
            where = f"/constraintset/{name}"
            if cel.tag != "CoordinateCouplerConstraint":
                enforced = not self.boolean(cel, "isDisabled", False, where) if self._legacy_disabled(cel) \
                    else self.boolean(cel, "isEnforced", True, where)
                if cel.tag in ("PointConstraint", "WeldConstraint"):
                    self.body_constraints.append(self._body_constraint(cel, name, where, enforced))
                    continue
                self.unsupported.append(UnsupportedComponent(cel.tag, name, where, cel.sourceline, enforced))
                continue
            if self._legacy_disabled(cel):
                enforced = not self.boolean(cel, "isDisabled", False, where)
            else:
                enforced = self.boolean(cel, "isEnforced", True, where)
            fel = child(cel, "coupled_coordinates_function")
            if fel is None:
                raise self.err("CoordinateCouplerConstraint has no <coupled_coordinates_function>", cel, where)
            fn = self.function(fel, where + "/coupled_coordinates_function")
            indep = (text(cel, "independent_coordinate_names", "") or "").split()
            dep = (text(cel, "dependent_coordinate_name", "") or "").strip()
            for cn in indep + [dep]:
                if cn not in coord_names:
                    raise self.err(f"CoordinateCouplerConstraint {name!r} names coordinate {cn!r}, which is not in "
                                   "the model", cel, where)
            if fn is None:
                raise self.err("CoordinateCouplerConstraint's coupled_coordinates_function is empty", fel, where)
            if getattr(fn, "nargs", 1) != len(indep):
                raise self.err(f"CoordinateCouplerConstraint {name!r}: its {fn.kind} takes {fn.nargs} arguments but "
                               f"{len(indep)} independent coordinates are named", fel, where)
            out.append(CoordinateCoupler(name=name, dependent=dep, independent=indep, function=fn,
                                         scale_factor=self.number(cel, "scale_factor", 1.0, where),
                                         enforced=enforced, line=cel.sourceline))
        return out

    def _body_constraint(self, cel, name, where, enforced) -> BodyConstraint:
        """A PointConstraint or WeldConstraint: 4.x sockets (``socket_body_1``/``socket_body_2`` or
        ``socket_frame1``/``socket_frame2``) or the old ``<body_1>``/``<body_2>`` body names, with
        ``location_body_1`` & co. (WeldConstraint also ``orientation_body_1/2``)."""
        sides = []
        for k, sock in ((1, ("body_1", "frame1")), (2, ("body_2", "frame2"))):
            ref_el = None
            for sname in sock:
                ref_el = self.socket(cel, sname)
                if ref_el is not None:
                    break
            if ref_el is not None:
                ref = (ref_el.text or "").strip()
                frame = self.resolve(where, ref, ref_el, where) if hasattr(self, "frame_paths") and \
                    self.version >= 30505 else self._body_path(ref, ref_el, where)
            else:
                b = child(cel, f"body_{k}")
                if b is None:
                    raise self.err(f"{cel.tag} has no <socket_body_{k}> (or <body_{k}>)", cel, where)
                frame = self._body_path((b.text or "").strip(), b, where)
            loc = self.floats(cel, f"location_body_{k}", 3, default=(0, 0, 0), where=where)
            ori = self.floats(cel, f"orientation_body_{k}", 3, default=(0, 0, 0), where=where)
            sides.append((frame, loc, ori))
        (f1, l1, o1), (f2, l2, o2) = sides
        return BodyConstraint(name, cel.tag, f1, l1, f2, l2, o1, o2, enforced, cel.sourceline)

    def _body_path(self, name, el, where) -> str:
        name = name.rstrip("/").split("/")[-1]
        path = "/ground" if name in ("ground", self.ground_name) else f"/bodyset/{name}"
        if path not in self.frame_paths:   # a body in a <components> list, if its name is unique
            named = [p for p in getattr(self, "body_paths", ()) if p.split("/")[-1] == name]
            path = named[0] if len(named) == 1 else path
        if path not in self.frame_paths:
            raise self.err(f"constraint names body {name!r}, which is not in the model", el, where)
        return path

    def _legacy_disabled(self, cel) -> bool:
        """OpenSim reads ``isDisabled`` (as ``isEnforced = !isDisabled``) only below Version 30509."""
        return self.version < 30509 and child(cel, "isDisabled") is not None

    def bodies_basic(self, bel, where, path: str | None = None) -> Body:
        """A Body element: at ``/bodyset/NAME`` unless ``path`` says otherwise (a Body in a
        ``<components>`` list)."""
        name = bel.get("name") or ""
        mass = self.number(bel, "mass", 0.0, where)
        com = self.floats(bel, "mass_center", 3, default=(0, 0, 0), where=where)
        if child(bel, "inertia") is not None:
            inertia = self.floats(bel, "inertia", 6, where=where)
        else:
            inertia = np.array([self.number(bel, f"inertia_{k}", 0.0, where)
                                for k in ("xx", "yy", "zz", "xy", "xz", "yz")])
        return Body(name=name, path=path or f"/bodyset/{name}", mass=mass, mass_center=com, inertia=inertia,
                    line=bel.sourceline)

    # ---------------------------------------------------------------- 3.x
    def read_3x(self, model_el) -> Model:
        self.ground_name = "ground"
        body_els = self._set_objects(model_el, "BodySet")
        ground = [b for b in body_els if b.get("name") == "ground"]
        if not ground:
            raise self.err("3.x model has no Body named 'ground'", model_el, "/bodyset")
        self._check_unique("body", [(b.get("name") or "", b, f"/bodyset/{b.get('name')}") for b in body_els])
        bodies, frames, joints, coords = [], {}, [], []
        for bel in body_els:
            if bel.get("name") == "ground":
                continue
            where = f"/bodyset/{bel.get('name')}"
            bodies.append(self.bodies_basic(bel, where))
        self.frame_paths = {"/ground"} | {b.path for b in bodies}
        jels_in_order = []
        for bel in body_els:
            jwrap = child(bel, "Joint")
            jels = children(jwrap) if jwrap is not None and bel.get("name") != "ground" else []
            if jels:
                jels_in_order.append(jels[0])
        self.name_joints(jels_in_order)
        for bel in body_els:
            bname = bel.get("name")
            if bname == "ground":
                continue
            jwrap = child(bel, "Joint")
            jels = children(jwrap) if jwrap is not None else []
            if not jels:
                continue  # a body without a joint (reported by the kinematic check)
            jel = jels[0]
            jname = self.jname(jel)
            where = f"/jointset/{jname}"
            pname = text(jel, "parent_body", "") or ""
            if pname != "ground" and f"/bodyset/{pname}" not in self.frame_paths:
                raise self.err(f"joint {jname!r} names parent body {pname!r}, which is not in the BodySet", jel, where)
            ppath = "/ground" if pname == "ground" else f"/bodyset/{pname}"
            fr = {}
            for side, bpath, tl, to in (("parent", ppath, "location_in_parent", "orientation_in_parent"),
                                        ("child", f"/bodyset/{bname}", "location", "orientation")):
                fname = f"{pname}_offset" if side == "parent" else f"{bname}_offset"
                t = np.array([_g6(v) for v in self.floats(jel, tl, 3, default=(0, 0, 0), where=where)])
                o = np.array([_g6(v) for v in self.floats(jel, to, 3, default=(0, 0, 0), where=where)])
                fpath = f"{where}/{fname}"
                frames[fpath] = OffsetFrame(fname, fpath, bpath, t, o, jel.sourceline, source=(tl, to))
                self.doc.frames[fpath] = (child(jel, tl), child(jel, to), t.copy(), o.copy(), jel, tl, to)
                fr[side] = fpath
            self.frame_paths |= set(frames)
            pf, cf = fr["parent"], fr["child"]
            if self.boolean(jel, "reverse", False, where):
                pf, cf = cf, pf
            j, jc = self.joint(jel, pf, cf, where)
            joints.append(j)
            coords.extend(jc)
        return self._model(model_el, bodies, frames, joints, coords, self._resolver_3x)

    def _resolver_3x(self, owner, ref, elem, where):
        return ref

    def _finish_names(self, joints, coords):
        seen = {}
        for j in joints:
            if j.name in seen:
                raise ReadError(f"duplicate joint name {j.name!r} (first defined at line {seen[j.name]})",
                                path=self.path, line=j.line, element=j.path)
            seen[j.name] = j.line
        # Two joints may own coordinates of the same name: OpenSim 4.6 loads such a model (both
        # are in its CoordinateSet, at /jointset/J/NAME) and a lookup by name (IK tasks, coupler
        # constraints, Model.coordinate) finds the first in CoordinateSet order.

    # ---------------------------------------------------------------- 4.x
    def read_4x(self, model_el) -> Model:
        ground_el = child(model_el, "Ground")
        self.ground_name = ground_el.get("name", "ground") if ground_el is not None else "ground"
        body_els = [b for b in self._set_objects(model_el, "BodySet")]
        self._check_unique("body", [(b.get("name") or "", b, f"/bodyset/{b.get('name')}") for b in body_els])
        bodies = []
        for bel in body_els:
            if bel.tag != "Body":
                raise self.err(f"unsupported body type <{bel.tag}>", bel, "/bodyset")
            bodies.append(self.bodies_basic(bel, f"/bodyset/{bel.get('name')}"))
        frames: dict[str, OffsetFrame] = {}
        pending = []  # (frame path, element)
        sdfs = []     # StationDefinedFrames: (path, element)
        self.stations = {}  # Station path -> element
        extra_bodies = []   # Bodies listed in a <components> list (Model::addComponent): (path, element)
        extra_joints = []   # Joints likewise: (path, element)

        def collect(container, owner_path):
            if container is None:
                return
            for el in children(container):
                if el.tag in ("PhysicalOffsetFrame", "StationDefinedFrame"):
                    p = f"{owner_path}/{el.get('name')}"
                    if p in dict(pending) or p in dict(sdfs):
                        raise self.err(f"duplicate frame {p}", el, p)
                    (pending if el.tag == "PhysicalOffsetFrame" else sdfs).append((p, el))
                    collect(child(el, "components"), p)
                elif el.tag == "Station":
                    self.stations[f"{owner_path}/{el.get('name')}"] = el
                elif el.tag == "Body":
                    # OpenSim 4.6 loads a Body anywhere in the component tree: it is a body at its
                    # component path (/NAME in the model's <components>, /bodyset/B/NAME in a body's)
                    p = f"{owner_path}/{self.cname(el)}"
                    extra_bodies.append((p, el))
                    collect(child(el, "components"), p)
                elif el.tag == "Marker":
                    # not in the MarkerSet: OpenSim 4.6 loads it, but its IK does not use it (measured);
                    # listed as a component that does not affect the kinematics (its own components
                    # are read: testScale's frames owned by a marker)
                    self.unsupported.append(UnsupportedComponent(el.tag, el.get("name", ""), owner_path or "/",
                                                                 el.sourceline, False))
                    collect(child(el, "components"), f"{owner_path}/{self.cname(el)}")
                elif el.tag in JOINT_TYPES or isinstance(el.tag, str) and el.tag.endswith("Joint"):
                    # a Joint likewise (its frames and coordinates below its path: /NAME/NAME_offset)
                    p = f"{owner_path}/{self.cname(el)}"
                    extra_joints.append((p, el))
                    collect(child(el, "frames"), p)
                    collect(child(el, "components"), p)
                elif isinstance(el.tag, str) and el.tag.endswith("Frame") and el.tag != "FrameGeometry":
                    self.unsupported.append(UnsupportedComponent(el.tag, el.get("name", ""), owner_path,
                                                                 el.sourceline, True))
                elif isinstance(el.tag, str):
                    # any other component (a force, a controller, ...) may own frames too
                    collect(child(el, "components"), f"{owner_path}/{self.cname(el)}")

        if ground_el is not None:
            collect(child(ground_el, "components"), "/ground")
        for bel in body_els:
            collect(child(bel, "components"), f"/bodyset/{bel.get('name')}")
        joint_els = self._set_objects(model_el, "JointSet")
        self.name_joints(joint_els)
        for jel in joint_els:
            collect(child(jel, "frames"), f"/jointset/{self.jname(jel)}")
            collect(child(jel, "components"), f"/jointset/{self.jname(jel)}")
        collect(child(model_el, "components"), "")
        for set_tag in ("ForceSet", "MarkerSet", "ControllerSet", "ProbeSet"):   # their members' own components
            for oel in self._set_objects(model_el, set_tag):
                collect(child(oel, "components"), f"/{set_tag.lower()}/{self.cname(oel)}")
        if self.version < 30512:   # a <FrameSet>'s frames become the model's components (Model.cpp)
            fs = child(model_el, "FrameSet")
            collect(child(fs, "objects") if fs is not None else None, "")
        seen_paths = {b.path: b.line for b in bodies}
        for p, bel in extra_bodies:
            if p in seen_paths:
                raise self.err(f"duplicate body {p} (first defined at line {seen_paths[p]})", bel, p)
            seen_paths[p] = bel.sourceline
            bodies.append(self.bodies_basic(bel, p, path=p))
        for cel in self._set_objects(model_el, "ConstraintSet"):  # a WeldConstraint's own frames
            collect(child(cel, "frames"), f"/constraintset/{self.cname(cel)}")
        legacy = {}  # 30500..30504: joint name -> (parent frame path, child frame path)
        if self.version < 30505:
            for jel in joint_els:
                legacy[self.jname(jel)] = self._legacy_joint_frames(jel, frames)
        self.body_paths = {b.path for b in bodies}
        self.frame_paths = ({"/ground"} | self.body_paths | {p for p, _ in pending} | set(frames)
                            | {p for p, _ in sdfs})
        for p, el in pending:
            w = p
            ref_el = self.socket(el, "parent")
            if ref_el is None:
                raise self.err("PhysicalOffsetFrame has no <socket_parent>", el, w)
            parent = self.resolve(p, (ref_el.text or "").strip(), el, w)
            t = self.floats(el, "translation", 3, default=(0, 0, 0), where=w)
            o = self.floats(el, "orientation", 3, default=(0, 0, 0), where=w)
            frames[p] = OffsetFrame(el.get("name"), p, parent, t, o, el.sourceline, source=("translation", "orientation"))
            self.doc.frames[p] = (child(el, "translation"), child(el, "orientation"), t.copy(), o.copy(), el,
                                  "translation", "orientation")
        self._station_defined_frames(sdfs, frames)
        joints, coords = [], []
        # OpenSim's CoordinateSet follows its component tree: the model's <components> first, then
        # Ground's, the BodySet's, the JointSet (measured: a joint in <components> comes first)
        def section(p):
            return 1 if p.startswith("/ground/") else 2 if p.startswith("/bodyset/") else \
                4 if p.startswith("/jointset/") else 0
        ordered = sorted(extra_joints, key=lambda pe: section(pe[0]))
        all_joints = [(e, p) for p, e in ordered if section(p) < 3] + \
            [(j, f"/jointset/{self.jname(j)}") for j in joint_els] + [(e, p) for p, e in ordered if section(p) > 3]
        for jel, where in all_joints:
            jname = self.jname(jel)
            if jel.tag not in JOINT_TYPES:
                raise self.err(f"unknown joint type <{jel.tag}>; supported: {', '.join(JOINT_TYPES)}", jel, where)
            refs = []
            if jname in legacy:
                refs = list(legacy[jname])
            for side in ("parent_frame", "child_frame") if not refs else ():
                ref_el = self.socket(jel, side)
                if ref_el is None:
                    raise self.err(f"joint has no <socket_{side}>", jel, where)
                refs.append(self.resolve(where, (ref_el.text or "").strip(), ref_el, where))
            pf, cf = refs
            # OpenSim applies <reverse> only below Version 30514 and ignores it from then on
            if self.version < 30514 and self.boolean(jel, "reverse", False, where):
                pf, cf = cf, pf
            j, jc = self.joint(jel, pf, cf, where, path=where)
            joints.append(j)
            coords.extend(jc)
        return self._model(model_el, bodies, frames, joints, coords, self.resolve)

    def _station_defined_frames(self, sdfs, frames) -> None:
        """StationDefinedFrames as OpenSim 4.6 computes them (``StationDefinedFrame::
        calcTransformInBaseFrame``): with the stations a, b, c and the origin o expressed in their
        common base frame, ab = unit(b − a), ab×ac = unit(ab × unit(c − a)) and ab×(ab×ac) are
        placed, signed, in the columns named by ``ab_axis`` (default ``+x``) and ``ab_x_ac_axis``
        (default ``+y``; the third column completes a right-handed frame), the origin is o. The
        frame becomes an offset frame of its base frame holding that exact rotation."""
        from ..model.kinematics import rotation_xyz

        body_paths = self.body_paths

        def in_base(path, seen=()):
            if path == "/ground" or path in body_paths:
                return path, np.eye(3), np.zeros(3)
            if path not in frames:
                return None
            f = frames[path]
            up = in_base(f.parent)
            if up is None:
                return None
            base, R0, p0 = up
            R1 = f.rotation if f.rotation is not None else rotation_xyz(f.orientation)
            return base, R0 @ R1, p0 + R0 @ np.asarray(f.translation, float)

        def station(owner, sock, el, w):
            ref_el = self.socket(el, sock)
            if ref_el is None:
                raise self.err(f"StationDefinedFrame has no <socket_{sock}>", el, w)
            ref = (ref_el.text or "").strip()
            cands = [normpath(ref)] if ref.startswith("/") else [normpath(owner + "/" + ref)]
            path = next((c for c in cands if c in self.stations), None)
            if path is None:
                raise self.err(f"socket_{sock} {ref!r} does not name a Station of the model", ref_el, w)
            sel = self.stations[path]
            pref = self.socket(sel, "parent_frame")
            if pref is None:
                raise self.err("Station has no <socket_parent_frame>", sel, path)
            parent = self.resolve(path, (pref.text or "").strip(), sel, path)
            return parent, self.floats(sel, "location", 3, default=(0, 0, 0), where=path)

        def direction(el, tag, default, w):
            raw = (text(el, tag, default) or default).strip()
            sign = -1.0 if raw.startswith("-") else 1.0
            ax = raw.lstrip("+-").lower()
            if ax not in ("x", "y", "z"):
                raise self.err(f"<{tag}> must be an axis such as +x, -y or z, got {raw!r}", child(el, tag), w)
            return "xyz".index(ax), sign

        todo = list(sdfs)
        while todo:
            progress = False
            for p, el in list(todo):
                pts = [station(p, k, el, p) for k in ("point_a", "point_b", "point_c", "origin_point")]
                located = [in_base(par) for par, _ in pts]
                if any(x is None for x in located):
                    continue  # a station sits on a frame not placed yet
                bases = {x[0] for x in located}
                if len(bases) != 1:
                    raise self.err(f"StationDefinedFrame stations lie on different base frames {sorted(bases)}; "
                                   "OpenSim requires one", el, p)
                a, b, c, o = (R @ loc + pp for (_, R, pp), (_, loc) in zip(located, pts))
                if np.array_equal(a, b) or np.array_equal(a, c) or np.array_equal(b, c):
                    raise self.err("StationDefinedFrame points a, b and c must be three different points", el, p)
                def unit(v):
                    return v / np.linalg.norm(v)
                ab = unit(b - a)
                abxac = unit(np.cross(ab, unit(c - a)))
                third = unit(np.cross(ab, abxac))
                (i1, s1), (i2, s2) = direction(el, "ab_axis", "+x", p), direction(el, "ab_x_ac_axis", "+y", p)
                if i1 == i2:  # OpenSim falls back to the next axis, with a warning
                    i2, s2 = (i1 + 1) % 3, 1.0
                i3 = 3 - i1 - i2
                e = np.eye(3)
                s3 = float(np.cross(s1 * e[i1], s2 * e[i2]) @ e[i3])
                R = np.empty((3, 3))
                R[:, i1], R[:, i2], R[:, i3] = s1 * ab, s2 * abxac, s3 * third
                name = el.get("name")
                frames[p] = OffsetFrame(name, p, bases.pop(), o, np.zeros(3), el.sourceline,
                                        source="StationDefinedFrame", rotation=R)
                todo.remove((p, el))
                progress = True
            if not progress:
                p, el = todo[0]
                raise self.err("StationDefinedFrame's stations cannot be placed (they sit on frames that depend on "
                               "each other)", el, p)

    def _legacy_joint_frames(self, jel, frames) -> tuple[str, str]:
        """A 30500..30504 joint (``<connectors>`` naming bodies, ``location_in_parent`` & co.)
        converted as OpenSim 4.6 does (``Joint::updateFromXMLNode``): the connectee names are cut
        to their last path element P and C, and the joint gets PhysicalOffsetFrames
        ``/jointset/J/P_offset`` and ``/jointset/J/C_offset`` whose numbers are printed with 6
        significant digits. Returns the (parent, child) frame paths; ``frames`` gets the frames."""
        jname = self.jname(jel)
        where = f"/jointset/{jname}"
        names = {}
        conns = child(jel, "connectors")
        for c in children(conns) if conns is not None else []:
            role = {"parent_body": "parent", "parent_frame": "parent", "child_body": "child",
                    "child_frame": "child"}.get(c.get("name") or "")
            if role is not None and role not in names:
                names[role] = (text(c, "connectee_name", "") or "").strip().rstrip("/").split("/")[-1]
        out = []
        for role, tl, to, alt_l, alt_o in (("parent", "location_in_parent", "orientation_in_parent", None, None),
                                           ("child", "location_in_child", "orientation_in_child", "location",
                                            "orientation")):
            name = names.get(role)
            if not name:
                raise self.err(f"joint has no <connectors> entry for its {role} body", jel, where)
            base = "/ground" if name in ("ground", self.ground_name) else f"/bodyset/{name}"
            if base != "/ground" and base not in {f"/bodyset/{b.get('name')}" for b in
                                                  self._set_objects(self.model_el, "BodySet")}:
                raise self.err(f"joint {jname!r} connects to {name!r}, which is not a body of the model", jel, where)
            if child(jel, tl) is None and alt_l is not None and child(jel, alt_l) is not None:
                tl, to = alt_l, alt_o  # below 30500 the child side is <location>/<orientation>
            t = np.array([_g6(v) for v in self.floats(jel, tl, 3, default=(0, 0, 0), where=where)])
            o = np.array([_g6(v) for v in self.floats(jel, to, 3, default=(0, 0, 0), where=where)])
            fname = f"{name}_offset"
            fpath = f"{where}/{fname}"
            frames[fpath] = OffsetFrame(fname, fpath, base, t, o, jel.sourceline, source=(tl, to))
            self.doc.frames[fpath] = (child(jel, tl), child(jel, to), t.copy(), o.copy(), jel, tl, to)
            out.append(fpath)
        return out[0], out[1]

    def _model(self, model_el, bodies, frames, joints, coords, resolver) -> Model:
        """The Model from its parts (shared by the 3.x and 4.x readers): names checked,
        markers and constraints read."""
        self._finish_names(joints, coords)
        markers = self.markers(model_el, resolver)
        self.body_constraints = []
        couplers = self.constraints(model_el, {c.name for c in coords})
        model = Model(self.name, bodies, frames, joints, coords, markers, couplers, version=self.version,
                      path=self.path, document=self.doc, unsupported=self.unsupported,
                      ground_name=self.ground_name, length_units=self.length_units,
                      constraints=self.body_constraints)
        model._path_loader = _read_paths   # the ForceSet's paths, read on first use (formats/osim_paths.py)
        return model

    def resolve(self, owner: str, ref: str, elem, where) -> str:
        """Resolve a socket path ``ref`` owned by component ``owner`` to an absolute frame path."""
        if not ref:
            raise self.err("empty socket path", elem, where)
        candidates = []
        if ref.startswith("/"):
            candidates.append(normpath(ref))
        else:
            candidates.append(normpath(owner + "/" + ref))
            stripped = ref
            while stripped.startswith("../"):
                stripped = stripped[3:]
            candidates.append(normpath("/" + stripped))
        if ref in ("ground", self.ground_name):
            candidates.append("/ground")
        for c in candidates:
            if c == f"/{self.ground_name}":
                c = "/ground"
            if c in self.frame_paths:
                return c
        name = ref.rstrip("/").split("/")[-1]
        matches = [p for p in self.frame_paths if p.split("/")[-1] == name]
        if len(matches) == 1:
            return matches[0]
        raise self.err(f"socket path {ref!r} does not name a body or frame of the model "
                       f"(tried {', '.join(dict.fromkeys(candidates))})", elem, where)


def _read_paths(model):
    """:func:`osimlite.formats.osim_paths.read_paths`, imported on first use: a model read for IK
    never imports the path and wrapping code (``model/paths.py``; ~3 ms per fresh process)."""
    from .osim_paths import read_paths
    return read_paths(model)


def _cross_norm(a, b) -> float:
    """|a × b| of two 3-vectors, in plain floats (np.cross costs ~20 µs a call)."""
    a0, a1, a2 = (float(x) for x in a)
    b0, b1, b2 = (float(x) for x in b)
    return math.sqrt((a1 * b2 - a2 * b1) ** 2 + (a2 * b0 - a0 * b2) ** 2 + (a0 * b1 - a1 * b0) ** 2)


def read_model(path) -> Model:
    """Read an OpenSim model file (3.x or 4.x) into an :class:`osimlite.Model`.

    Raises :class:`osimlite.ReadError` naming the file, line and element for malformed
    XML, unknown joint or function types, dangling references and duplicate names.
    """
    try:
        data, tree = read_xml(path)
    except ReadError as exc:
        if "Invalid bytes in character encoding" not in exc.reason:
            raise
        from pathlib import Path
        return read_model_bytes(Path(path).read_bytes(), path)
    return _Reader(path, data, tree).read()


def read_model_bytes(data: bytes, path=None) -> Model:
    """Like :func:`read_model` for an in-memory document.

    A document declared UTF-8 (or undeclared) that holds bytes invalid in UTF-8 — typically a
    Latin-1 ``–`` or ``é`` in ``<credits>``, which OpenSim 4.6 reads — is decoded as Latin-1, with a
    warning; saving it re-encodes as Latin-1, so every byte not edited is kept."""
    from ..xmlsafe import parse_xml_bytes
    try:
        tree = parse_xml_bytes(data, path)
    except ReadError as exc:
        if "Invalid bytes in character encoding" not in exc.reason:
            raise
        import warnings
        tree = parse_xml_bytes(data.decode("latin-1").encode("utf-8"), path)
        if (tree.docinfo.encoding or "UTF-8").upper().replace("-", "") != "UTF8":
            raise
        warnings.warn(f"{path or 'model'}: bytes invalid in UTF-8 ({exc.reason.split(':')[-1].strip()}); read as "
                      "Latin-1, as OpenSim does", UserWarning, stacklevel=2)
        reader = _Reader(path, data, tree)
        reader.doc.text_encoding = "latin-1"
        return reader.read()
    return _Reader(path, data, tree).read()


# ====================================================================== write-back

def _fmt(v: float) -> str:
    """``v`` as OpenSim 4.6 writes a double property: C's ``%.17g`` (reads back to exactly ``v``;
    every number of OpenSim 4.6's own scaled gait2392 model is this text, tests/formats)."""
    return format(float(v), ".17g")


def _fmt_vec(vals, old_text: str) -> str:
    lead = old_text[: len(old_text) - len(old_text.lstrip())] if old_text.strip() else " "
    return lead + " ".join(_fmt(v) for v in vals)


def _edits_for(model: Model, doc: Document, tmap: _TextMap) -> list[tuple[int, int, str]]:
    edits = []

    def set_leaf(elem, new_text, parent_elem=None, tag=None):
        if elem is None:
            # insert a new property right after the parent's start tag
            off = tmap.offsets[id(parent_elem)]
            end, selfclosing = tmap.tag_end(off)
            if selfclosing:
                raise WriteError(f"cannot add <{tag}> to an empty element at offset {off}")
            indent = _indent_after(tmap.text, end)
            edits.append((end, end, f"{indent}<{tag}>{new_text}</{tag}>"))
            return
        s, e, selfclosing = tmap.leaf_span(elem)
        if selfclosing:
            edits.append((s, e, f"<{elem.tag}>{new_text}</{elem.tag}>"))
        else:
            edits.append((s, e, new_text))

    removed = sorted(set(doc.markers) - {m.name for m in model.markers})
    if removed:  # the file would silently keep them
        raise WriteError(f"markers {removed} were removed or renamed through the API; removing markers is not "
                         "supported by write-back")
    for m in model.markers:
        rec = doc.markers.get(m.name)
        if rec is None:
            raise WriteError(f"marker {m.name!r} was added through the API; adding markers is not supported")
        mel, loc0, parent0, parent_el = rec
        if not np.array_equal(m.location, loc0):
            loc_el = child(mel, "location")
            old = "" if loc_el is None else (loc_el.text or "")
            set_leaf(loc_el, _fmt_vec(m.location, old), mel, "location")
        if m.parent_frame != parent0:
            if parent_el is not None and parent_el.tag == "body":
                if m.parent_frame == "/ground":
                    val = "ground"
                elif m.parent_frame.startswith("/bodyset/") and m.parent_frame.count("/") == 2:
                    val = m.parent_frame.split("/")[-1]
                else:
                    raise WriteError(f"marker {m.name!r}: a {model.version} (3.x) file can only attach markers to "
                                     f"bodies, not to {m.parent_frame}")
            else:
                val = m.parent_frame
            set_leaf(parent_el, val, mel, "socket_parent_frame")
    for path, f in model.frames.items():
        rec = doc.frames.get(path)
        if rec is None:
            continue
        t_el, o_el, t0, o0, owner, t_tag, o_tag = rec
        for el, val, val0, tag in ((t_el, f.translation, t0, t_tag), (o_el, f.orientation, o0, o_tag)):
            if not np.array_equal(val, val0):
                old = "" if el is None else (el.text or "")
                set_leaf(el, _fmt_vec(val, old), owner, tag)
    for c in model.coordinates:  # a coordinate's default lock state (<locked>), when changed
        rec = doc.coordinates.get((c.joint, c.name))
        if rec is not None and bool(c.locked) != rec[1]:
            set_leaf(child(rec[0], "locked"), "true" if c.locked else "false", rec[0], "locked")
    return edits


def _indent_after(t: str, pos: int) -> str:
    nl = t.find("\n", pos)
    if nl < 0:
        return ""
    j = nl + 1
    while j < len(t) and t[j] in " \t":
        j += 1
    return t[nl:j]


def _edited(model: Model, doc: Document) -> bool:
    """Whether the model holds any value _edits_for would write (checked without mapping the text)."""
    if set(doc.markers) != {m.name for m in model.markers}:
        return True
    for m in model.markers:
        rec = doc.markers.get(m.name)
        if rec is None or not np.array_equal(m.location, rec[1]) or m.parent_frame != rec[2]:
            return True
    for path, f in model.frames.items():
        rec = doc.frames.get(path)
        if rec is not None and (not np.array_equal(f.translation, rec[2]) or not np.array_equal(f.orientation, rec[3])):
            return True
    for c in model.coordinates:
        rec = doc.coordinates.get((c.joint, c.name))
        if rec is not None and bool(c.locked) != rec[1]:
            return True
    return False


def model_to_bytes(model: Model) -> bytes:
    """The model's document with the API's edits applied (the input bytes if unedited)."""
    doc: Document = model.document
    if doc is None:
        raise WriteError("this model was not read from a file; osimlite writes models by editing their source")
    if getattr(model, "pending_markers", None) is not None:
        raise WriteError("this model's marker set is not written into its document yet "
                         "(osimlite.scale.markerset.materialized writes it)")
    encoding = doc.text_encoding or doc.tree.docinfo.encoding or "UTF-8"
    try:
        src = doc.data.decode(encoding)
    except (LookupError, UnicodeDecodeError) as exc:
        raise WriteError(f"cannot decode the source document as {encoding}: {exc}") from None
    if not _edited(model, doc):
        return doc.data
    tmap = _TextMap.of(src, doc.tree.getroot())
    edits = _edits_for(model, doc, tmap)
    if not edits:
        return doc.data
    edits.sort()
    out, pos = [], 0
    for s, e, new in edits:
        out.append(src[pos:s])
        out.append(new)
        pos = e
    out.append(src[pos:])
    return "".join(out).encode(encoding)


def write_model(model: Model, path, overwrite_input: bool = False) -> None:
    """Write ``model`` to ``path`` atomically; refuses to overwrite the file it was read from."""
    data = model_to_bytes(model)
    protect = () if overwrite_input or model.path is None else (model.path,)
    with atomic_write(path, "wb", protect=protect) as fh:
        fh.write(data)
