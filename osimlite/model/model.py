"""The model: plain dataclasses mirroring an OpenSim model's kinematic content.

Everything is stored as OpenSim 4.x sees it after loading (a 3.x file is converted
on read exactly as OpenSim converts it, see ``formats/osim.py``). Units are SI:
metres, radians, kilograms. Frame paths are OpenSim component paths
(``/ground``, ``/bodyset/pelvis``, ``/jointset/hip_r/pelvis_offset``).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from ..errors import ModelError

ROTATIONAL, TRANSLATIONAL, COUPLED = 1, 2, 3
MOTION_TYPE_NAMES = {ROTATIONAL: "rotational", TRANSLATIONAL: "translational", COUPLED: "coupled"}


@dataclass
class Body:
    """A rigid body; ``path`` is ``/bodyset/<name>``. Mass in kg, inertia about the mass centre
    (xx, yy, zz, xy, xz, yz) in kg m^2, expressed in the body frame."""
    name: str
    path: str
    mass: float = 0.0
    mass_center: np.ndarray = field(default_factory=lambda: np.zeros(3))
    inertia: np.ndarray = field(default_factory=lambda: np.zeros(6))
    line: int | None = None


@dataclass
class OffsetFrame:
    """A PhysicalOffsetFrame: pose fixed relative to its parent frame ``parent``.

    ``translation`` (m) is the frame origin expressed in the parent; ``orientation`` are
    body-fixed X-Y-Z angles (rad) of the frame in the parent. ``source`` records which XML
    properties hold these numbers, for write-back.
    """
    name: str
    path: str
    parent: str
    translation: np.ndarray
    orientation: np.ndarray
    line: int | None = None
    source: Any = None
    rotation: np.ndarray | None = None   # exact R of the frame in its parent (StationDefinedFrame); overrides orientation


@dataclass
class TransformAxis:
    """One of a CustomJoint's six axes. ``axis`` is unit length, expressed in the parent
    frame F. ``coordinate`` is None for an axis driven by no coordinate (its function is
    evaluated at 0, i.e. a constant); ``function`` None means Constant(0)."""
    name: str
    axis: np.ndarray
    coordinate: str | None
    function: Any
    line: int | None = None
    coordinates: list[str] | None = None   # every coordinate of an axis driven by several (``coordinate`` = the first)


@dataclass
class Coordinate:
    """A generalised coordinate (rad for rotations, m for translations)."""
    name: str
    joint: str
    default_value: float = 0.0
    range: tuple[float, float] = (-10.0, 10.0)
    clamped: bool = False
    locked: bool = False
    prescribed: bool = False
    motion_type: int = ROTATIONAL
    line: int | None = None
    prescribed_function: Any = None   # q(t) (t in s) when ``prescribed``; OpenSim's IK holds q there


@dataclass
class Joint:
    """A joint between frame ``parent_frame`` (F) and ``child_frame`` (M).

    ``kind`` is the OpenSim class name. ``coordinates`` lists the joint's coordinate names
    in OpenSim's order. ``axes`` holds the six TransformAxis of a CustomJoint, and the
    equivalent axes of the other joint types (see ``formats/osim.py``); EllipsoidJoint
    also uses ``radii``.
    """
    name: str
    kind: str
    path: str
    parent_frame: str
    child_frame: str
    coordinates: list[str]
    axes: list[TransformAxis]
    radii: np.ndarray | None = None
    line: int | None = None
    params: dict | None = None   # parameters of the joint types of model/joints.py (e.g. ScapulothoracicJoint)


@dataclass
class Marker:
    """A marker fixed in ``parent_frame`` at ``location`` (m, expressed in that frame)."""
    name: str
    parent_frame: str
    location: np.ndarray
    fixed: bool = False
    line: int | None = None


@dataclass
class CoordinateCoupler:
    """CoordinateCouplerConstraint: q_dep = scale_factor * f(q_indep...)."""
    name: str
    dependent: str
    independent: list[str]
    function: Any
    scale_factor: float = 1.0
    enforced: bool = True
    line: int | None = None


@dataclass
class BodyConstraint:
    """A PointConstraint (``kind='PointConstraint'``: the point ``location1`` of ``frame1`` and the
    point ``location2`` of ``frame2`` coincide) or a WeldConstraint (``'WeldConstraint'``: the
    frames at ``location``/``orientation`` (m; body-fixed XYZ, rad) in ``frame1`` and ``frame2``
    coincide). Frames are frame paths; ``enforced`` is OpenSim's ``isEnforced``."""
    name: str
    kind: str
    frame1: str
    location1: np.ndarray
    frame2: str
    location2: np.ndarray
    orientation1: np.ndarray = field(default_factory=lambda: np.zeros(3))
    orientation2: np.ndarray = field(default_factory=lambda: np.zeros(3))
    enforced: bool = True
    line: int | None = None


@dataclass
class UnsupportedComponent:
    """A component that affects kinematics but that osimlite does not evaluate."""
    kind: str
    name: str
    element: str
    line: int | None
    affects_kinematics: bool


class Model:
    """An OpenSim model: bodies, frames, joints, coordinates, markers, couplers.

    Build one with :func:`osimlite.read_model`. Kinematics are vectorised over frames:
    pass coordinates ``Q`` of shape ``(n_coords,)`` or ``(T, n_coords)`` in CoordinateSet
    order (radians / metres).
    """

    def __init__(self, name: str, bodies: list[Body], frames: dict[str, OffsetFrame],
                 joints: list[Joint], coordinates: list[Coordinate], markers: list[Marker],
                 couplers: list[CoordinateCoupler], version: int = 40000,
                 path: str | None = None, document: Any = None,
                 unsupported: Sequence[UnsupportedComponent] = (),
                 ground_name: str = "ground", length_units: str = "meters",
                 constraints: Sequence[BodyConstraint] = ()):
        self.name = name
        self.bodies = bodies
        self.frames = frames
        self.joints = joints
        self.coordinates = coordinates
        self.markers = markers
        self.couplers = couplers
        self.constraints = list(constraints)   # PointConstraints and WeldConstraints
        self.version = version
        self.path = path
        self.document = document
        self.unsupported = list(unsupported)
        self.ground_name = ground_name
        self.length_units = length_units
        self._marker_index = {m.name: i for i, m in enumerate(markers)}
        self._coord_index: dict[str, int] = {}
        for i, c in enumerate(coordinates):   # a repeated name means the first, as OpenSim's CoordinateSet.get
            self._coord_index.setdefault(c.name, i)
        self._joint_index = {j.name: i for i, j in enumerate(joints)}
        self._kin = None
        self._path_loader = None   # set by the reader: model -> PathData (read on first use of .paths)
        self._path_data = None
        self._path_set = None

    # ------------------------------------------------------------------ names
    @property
    def coordinate_names(self) -> list[str]:
        """Coordinate names in CoordinateSet order (= IK .mot column order)."""
        return [c.name for c in self.coordinates]

    @property
    def marker_names(self) -> list[str]:
        return [m.name for m in self.markers]

    @property
    def body_names(self) -> list[str]:
        """Body names in BodySet order, ground excluded."""
        return [b.name for b in self.bodies]

    @property
    def joint_names(self) -> list[str]:
        return [j.name for j in self.joints]

    @property
    def n_coordinates(self) -> int:
        return len(self.coordinates)

    def coordinate(self, name: str) -> Coordinate:
        return self.coordinates[self.coordinate_index(name)]

    def coordinate_index(self, name: str) -> int:
        try:
            return self._coord_index[name]
        except KeyError:
            raise ModelError(f"model {self.name!r} has no coordinate {name!r}") from None

    def marker(self, name: str) -> Marker:
        return self.markers[self.marker_index(name)]

    def marker_index(self, name: str) -> int:
        try:
            return self._marker_index[name]
        except KeyError:
            raise ModelError(f"model {self.name!r} has no marker {name!r}") from None

    def joint(self, name: str) -> Joint:
        try:
            return self.joints[self._joint_index[name]]
        except KeyError:
            raise ModelError(f"model {self.name!r} has no joint {name!r}") from None

    def default_coordinates(self) -> np.ndarray:
        """(n_coords,) default values (rad / m) in CoordinateSet order."""
        return np.array([c.default_value for c in self.coordinates], dtype=float)

    def motion_types(self) -> np.ndarray:
        """(n_coords,) 1 rotational, 2 translational, 3 coupled (OpenSim's enum)."""
        return np.array([c.motion_type for c in self.coordinates], dtype=int)

    # ------------------------------------------------------------------ kinematics
    @property
    def kinematics(self):
        """The compiled kinematic tree (rebuilt after frame edits)."""
        if self._kin is None:
            from .kinematics import Kinematics
            self._kin = Kinematics(self)
        return self._kin

    def body_transforms(self, Q) -> np.ndarray:
        """(..., n_bodies, 4, 4) pose of each body in ground (X_GB), BodySet order."""
        return self.kinematics.body_transforms(Q)

    def marker_positions(self, Q) -> np.ndarray:
        """(..., n_markers, 3) marker positions in ground (m)."""
        return self.kinematics.marker_positions(Q)

    def marker_jacobian(self, Q) -> np.ndarray:
        """(..., n_markers, 3, n_coords): d(marker position in ground)/dq, analytic."""
        return self.kinematics.marker_jacobian(Q)

    # ------------------------------------------------------------------ paths
    def _paths(self):
        if self._path_data is None:
            from .paths import PathData
            self._path_data = PathData([]) if self._path_loader is None else self._path_loader(self)
        return self._path_data

    @property
    def paths(self) -> list:
        """The GeometryPaths of the ForceSet's forces (muscles, PathActuators, Ligaments,
        PathSprings), in ForceSet order (:class:`osimlite.model.paths.GeometryPath`)."""
        return self._paths().paths

    @property
    def wrap_objects(self) -> dict:
        """The wrap objects of the bodies (and ground) by name."""
        return self._paths().wrap_objects

    @property
    def path_names(self) -> list[str]:
        """Names of the path-carrying forces, in ForceSet order (the columns of :meth:`path_lengths`)."""
        return [p.name for p in self.paths]

    def _path_evaluator(self):
        kin = self.kinematics
        if self._path_set is None or self._path_set.kin is not kin:
            from .paths import PathSet
            self._path_set = PathSet(self, kin)
        return self._path_set

    def path_lengths(self, Q, errors: str = "raise") -> np.ndarray:
        """(n_paths,) or (T, n_paths) path lengths (m) at coordinates ``Q`` ((n_coords,) or
        (T, n_coords), CoordinateSet order, rad / m), as OpenSim's ``GeometryPath.getLength``.
        A path osimlite cannot evaluate raises ModelError naming it (``errors='nan'``: its column
        is NaN instead)."""
        return self._path_evaluator().lengths(Q, errors)

    def moment_arms(self, Q, errors: str = "raise") -> np.ndarray:
        """(n_paths, n_coords) or (T, n_paths, n_coords) moment arms (m, or dimensionless for
        translational coordinates) = −∂L/∂q, as OpenSim's ``computeMomentArm`` (coupled
        coordinates: along the constraint; see ``docs/paths.md``)."""
        return self._path_evaluator().lengths_and_moment_arms(Q, errors)[1]

    def path_lengths_and_moment_arms(self, Q, errors: str = "raise") -> tuple[np.ndarray, np.ndarray]:
        """:meth:`path_lengths` and :meth:`moment_arms` from one evaluation."""
        return self._path_evaluator().lengths_and_moment_arms(Q, errors)

    # ------------------------------------------------------------------ editing
    def marker_location(self, name: str) -> np.ndarray:
        """(3,) location of marker ``name`` in its parent frame (m)."""
        return self.marker(name).location.copy()

    def set_marker_location(self, name: str, xyz) -> None:
        """Move marker ``name`` to ``xyz`` (m, in its parent frame)."""
        xyz = np.asarray(xyz, dtype=float).reshape(3)
        if not np.all(np.isfinite(xyz)):
            raise ModelError(f"marker {name!r}: location must be finite, got {xyz}")
        self.marker(name).location = xyz.copy()
        if self._kin is not None:
            self._kin.update_marker(self.marker_index(name))

    def set_marker_parent(self, name: str, frame: str, keep_ground_position: bool = False,
                          Q=None) -> None:
        """Attach marker ``name`` to ``frame`` (a body name or a frame path).

        With ``keep_ground_position`` the location is re-expressed so that the marker stays
        where it is in ground at pose ``Q`` (default pose if None).
        """
        path = self.resolve_frame(frame)
        m = self.marker(name)
        if keep_ground_position:
            q = self.default_coordinates() if Q is None else np.asarray(Q, float)
            p_ground = self.marker_positions(q)[self.marker_index(name)]
            X_G = self.kinematics.frame_transform(path, q)
            m.location = X_G[:3, :3].T @ (p_ground - X_G[:3, 3])
        m.parent_frame = path
        self._kin = None

    def set_joint_frame(self, joint: str, which: str, translation=None, orientation=None) -> None:
        """Change a joint's parent (``which='parent'``) or child offset frame.

        ``translation`` (m) and ``orientation`` (body-fixed XYZ, rad) are relative to the
        offset frame's own parent frame.

        In a model read from a 3.x file (Version < 30505) the values are rounded to 6
        significant digits, as OpenSim 4.6 rounds ``location_in_parent`` & co. when it loads
        the saved file: the model then holds what OpenSim will compute with.
        """
        j = self.joint(joint)
        path = j.parent_frame if which == "parent" else j.child_frame if which == "child" else None
        if path is None:
            raise ModelError(f"joint {joint!r}: which must be 'parent' or 'child', got {which!r}")
        if path not in self.frames:
            raise ModelError(f"joint {joint!r}: its {which} frame {path} is a body, not an offset frame")
        f = self.frames[path]
        if f.rotation is not None:
            raise ModelError(f"joint {joint!r}: its {which} frame {path} is a StationDefinedFrame (defined by "
                             "stations); move the stations instead")

        def value(v):
            v = np.asarray(v, float).reshape(3).copy()
            if not np.all(np.isfinite(v)):
                raise ModelError(f"joint {joint!r}: {which} frame values must be finite, got {v}")
            if self.version < 30505:  # OpenSim's 3.x converter prints them with 6 significant digits
                v = np.array([float("%g" % x) for x in v])
            return v

        if translation is not None:
            f.translation = value(translation)
        if orientation is not None:
            f.orientation = value(orientation)
        self._kin = None

    def resolve_frame(self, frame: str) -> str:
        """Frame path for a body name, ``ground`` or a frame path."""
        if frame in (self.ground_name, "/ground", "ground"):
            return "/ground"
        if frame.startswith("/"):
            if frame in self.frames or frame in {b.path for b in self.bodies}:
                return frame
        else:
            for b in self.bodies:
                if b.name == frame:
                    return b.path
        raise ModelError(f"model {self.name!r} has no body or frame {frame!r}")

    def copy(self) -> "Model":
        """A deep copy (markers and frames can then be edited independently). The source
        document is shared: it is never modified, and both copies save against it; so are the
        paths read from it (never modified either: they name their frames, whose poses come
        from each copy's own kinematics)."""
        import copy
        kin, self._kin = self._kin, None
        doc, self.document = self.document, None
        pset, self._path_set = self._path_set, None
        pdata, self._path_data = self._path_data, None
        try:
            new = copy.deepcopy(self)
        finally:
            self._kin = kin
            self.document = doc
            self._path_set = pset
            self._path_data = pdata
        new.document = doc
        new._path_data = pdata
        return new

    def save(self, path, *, overwrite_input: bool = False) -> None:
        """Write the model to ``path``: the input document with only edited values changed."""
        from ..formats.osim import write_model
        write_model(self, path, overwrite_input=overwrite_input)

    def __repr__(self) -> str:
        return (f"<osimlite.Model {self.name!r}: {len(self.bodies)} bodies, {len(self.joints)} joints, "
                f"{len(self.coordinates)} coordinates, {len(self.markers)} markers>")
