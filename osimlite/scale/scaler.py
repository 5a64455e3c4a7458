"""OpenSim's ``Model::scale`` on a model's document: every component scales itself by the factors
of its base body, then body inertias and masses, then path-length-dependent properties.

What each component does follows OpenSim 4.6's ``extendScale``/``extendPostScale`` (opensim-core
``Simulation/``; ``docs/scale.md`` lists them with their sources). Factors are looked up by the
*base body* of the component's frame (a PhysicalOffsetFrame defers to its parent's base):

* Body: ``mass_center`` × f; attached geometry ``scale_factors`` × f (any frame's, OffsetFrames too);
  inertia and mass by ``Body::scaleInertialProperties`` (uniform f: I·f², and ×|f₀f₁f₂| when the
  mass scales; non-uniform: OpenSim's cylinder approximation); then, with a subject mass > 0, every
  mass and inertia × (mass / total mass).
* PhysicalOffsetFrame ``translation``, Marker/Station/PathPoint/ConditionalPathPoint ``location``:
  × f of the parent frame's base body; 3.x joints' ``location_in_parent`` (parent body) and
  ``location`` (child body) likewise.
* MovingPathPoint: each ``x/y/z_location`` function driven by a coordinate is wrapped in a
  MultiplierFunction (or its ``scale`` multiplied) by f's component.
* CustomJoint: each translation axis's function, unless it is ``LinearFunction(1, 0)`` (a true
  degree of freedom), wrapped in a MultiplierFunction with scale Σᵢ|axisᵢ|·fᵢ (the axis as written,
  parent frame's base body).
* EllipsoidJoint ``radii_x_y_z`` × f (parent); ScapulothoracicJoint ellipsoid radii × f (parent) and
  winging origin × f₀, f₁ (child); ConstantCurvatureJoint ``length`` × f₁ (child);
  CoordinateCouplerConstraint ``scale_factor`` × f₀ when its dependent coordinate is translational
  (non-uniform factors: an error, as in OpenSim).
* Wrap objects: ``translation`` × f; sphere radius × mean(f); cylinder radius × mean(|R̂ₓ∘f|, |R̂ᵧ∘f|)
  and length × |R̂_z∘f|; ellipsoid dimensions × |R̂ᵢ∘f|; torus radii × mean(|R̂ₓ∘f|, |R̂ᵧ∘f|), with R̂ᵢ
  the wrap frame's axes in its body.
* After scaling, at the default pose: muscles' ``optimal_fiber_length`` and ``tendon_slack_length``,
  ligaments' and path springs' ``resting_length``, Blankevoort1991Ligament's ``slack_length`` ×
  L_after / L_before of their path — forces of the ForceSet and of the model's ``<components>``
  (OpenSim post-scales every ModelComponent). The default pose is ``applyDefaultConfiguration``'s:
  couplers applied and, with Point/WeldConstraints, assembled (:func:`assemble`). A path osimlite
  cannot evaluate leaves its force's lengths unchanged (with a warning), not the others'.
* Older layouts as OpenSim's converters read them: 1.x/2.x muscle points (``MusclePointSet`` in the
  muscle; ``MusclePoint``/``MuscleViaPoint``/``MovingMusclePoint``, ``XAttachment`` functions),
  sockets as ``<connectors>``, ``connector_*``/``socket_*_connectee_name``, and 30500..30504
  joints whose ``location_in_parent``/``location_in_child`` are still joint properties.

The scaled document is the input text with only those values changed (the project's minimal-diff
promise); it is read back into a :class:`~osimlite.Model` whose document is the scaled text.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from ..errors import ModelError
from ..formats.components import normpath
from ..formats.components import socket_text as _socket
from ..formats.osim import read_model_bytes
from ..formats.osim_edit import SourceEditor, fmt_number, fmt_vector, reindent, with_leaf_edits
from ..model.model import TRANSLATIONAL, Model
from ..xmlsafe import child, children
from .markerset import MarkerSpec, edit_marker_set, g17, materialized, own_markers

# muscles whose postScale multiplies optimal_fiber_length and tendon_slack_length by the path ratio
FIBER_MUSCLES = frozenset({
    "Thelen2003Muscle", "Millard2012EquilibriumMuscle", "Millard2012AccelerationMuscle",
    "DeGrooteFregly2016Muscle", "MeyerFregly2016Muscle", "Thelen2003Muscle_Deprecated",
    "Schutte1993Muscle_Deprecated", "Delp1990Muscle_Deprecated", "Schutte1993Muscle", "Delp1990Muscle",
    "ActivationFiberLengthMuscle"})
RESTING_LENGTH = {"Ligament": ("resting_length",), "PathSpring": ("resting_length",),
                  "ExpressionBasedPathForce": ("resting_length",), "Blankevoort1991Ligament": ("slack_length",)}
# OpenSim's renamed types (RegisterTypes_osimSimulation: Object::renameType) of 1.x/2.x files
LEGACY_POINTS = {"MusclePoint": "PathPoint", "MuscleViaPoint": "ConditionalPathPoint",
                 "MovingMusclePoint": "MovingPathPoint"}
WRAP_TAGS = ("WrapSphere", "WrapCylinder", "WrapEllipsoid", "WrapTorus")
_SIG = 1.8e-14   # SimTK::SignificantReal, the tolerance of isNumericallyEqual


@dataclass
class ScaledModel:
    """The result of :func:`scale_model`.

    ``model``: the scaled model (its document is the scaled text); ``factors``: the applied scale
    factors of every PhysicalFrame (name → (3,)), in OpenSim's component order, as written to
    ``output_scale_file``; ``path_ratios``: force name → L_after / L_before at the default pose.
    """
    model: Model
    factors: list[tuple[str, np.ndarray]]
    path_ratios: dict[str, float] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    @property
    def total_mass(self) -> float:
        return float(sum(b.mass for b in self.model.bodies))


# ====================================================================== frames
def physical_frames(model: Model) -> list[tuple[str, str]]:
    """(name, base body name) of every PhysicalFrame, in OpenSim's component-list order: ground,
    the bodies, then the offset frames (ground's, the bodies', the joints', the rest)."""
    out = [(model.ground_name, model.ground_name)]
    out += [(b.name, b.name) for b in model.bodies]
    base = frame_bases(model)

    def rank(p):
        return 0 if p.startswith("/ground/") else 1 if p.startswith("/bodyset/") else \
            2 if p.startswith("/jointset/") else 3
    paths = sorted((p for p in model.frames), key=rank)   # sorted() is stable: file order within a section
    out += [(model.frames[p].name, base[p]) for p in paths]
    return out


def frame_bases(model: Model) -> dict[str, str]:
    """Frame path → the name of its base body (``model.ground_name`` for ground)."""
    base = {"/ground": model.ground_name}
    for b in model.bodies:
        base[b.path] = b.name

    def find(p, seen=()):
        if p in base:
            return base[p]
        f = model.frames.get(p)
        if f is None or p in seen:
            raise ModelError(f"frame {p} has no base body")
        base[p] = find(f.parent, seen + (p,))
        return base[p]
    for p in model.frames:
        find(p)
    return base


class _Resolver:
    """Socket strings and 3.x body names → base body name."""

    def __init__(self, model: Model):
        self.model = model
        self.base = frame_bases(model)
        self.by_name: dict[str, list[str]] = {}
        for p in self.base:
            self.by_name.setdefault(p.rstrip("/").split("/")[-1], []).append(p)
        self.body_names = {b.name for b in model.bodies} | {model.ground_name}

    def body(self, ref: str, owner: str = "") -> str:
        ref = ref.strip()
        if not ref:
            raise ModelError("empty frame reference")
        if ref in (self.model.ground_name, "ground"):
            return self.model.ground_name
        cands = [normpath(ref)] if ref.startswith("/") else [normpath(owner + "/" + ref),
                                                              normpath("/" + ref.lstrip("./"))]
        for c in cands:
            if c in self.base:
                return self.base[c]
        name = ref.rstrip("/").split("/")[-1]
        hits = self.by_name.get(name, [])
        if len(hits) == 1:
            return self.base[hits[0]]
        if name in self.body_names:
            return name
        raise ModelError(f"frame reference {ref!r} names no body or frame of model {self.model.name!r}")


# ====================================================================== helpers
def _floats(el) -> np.ndarray:
    return np.array([float(v) for v in (el.text or "").split()], dtype=float)


def _rotation_xyz(a) -> np.ndarray:
    """Body-fixed X-Y-Z rotation matrix (rad), as SimTK's setRotationToBodyFixedXYZ."""
    cx, cy, cz = np.cos(a)
    sx, sy, sz = np.sin(a)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return Rx @ Ry @ Rz


def _equal(a: float, b: float) -> bool:
    scale = max(abs(a), abs(b), 1.0)
    return abs(a - b) <= _SIG * scale


def scale_inertia(inertia6, mass0: float, mass: float, f, scale_mass: bool) -> np.ndarray:
    """``Body::scaleInertialProperties``: the inertia (xx, yy, zz, xy, xz, yz) about the mass
    centre after scaling by ``f``; ``mass0`` the unscaled mass, ``mass`` the mass after its own
    scaling (kg). Uniform factors scale exactly (f², and |f₀f₁f₂| with the mass); otherwise the
    body is taken as a cylinder along its smallest principal moment, as OpenSim does."""
    xx, yy, zz, xy, xz, yz = (float(v) for v in inertia6)
    I = np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])
    f = np.asarray(f, float)
    msf = abs(f[0] * f[1] * f[2])
    if mass <= np.finfo(float).eps:
        I = I * 0.0
    elif _equal(f[0], f[1]) and _equal(f[1], f[2]):
        if scale_mass:
            I = I * msf
        I = I * (f[0] * f[0])
    else:
        if I[0, 0] <= I[1, 1]:
            axis = 0 if I[0, 0] <= I[2, 2] else 2
        elif I[1, 1] <= I[2, 2]:
            axis = 1
        else:
            axis = 2
        term = 2.0 * I[axis, axis] / mass0
        radius = 0.0 if term < 0.0 else math.sqrt(term)
        oa = 1 if axis == 0 else 0
        term = 12.0 * (I[oa, oa] - 0.25 * mass0 * radius * radius) / mass0
        length = 0.0 if term < 0.0 else math.sqrt(term)
        length *= f[axis]
        others = [i for i in range(3) if i != axis]
        rad_sqr = radius * f[others[0]] * radius * f[others[1]]
        for i in range(3):
            I[i, i] = 0.5 * mass * rad_sqr if i == axis else mass * ((length * length / 12.0) + 0.25 * rad_sqr)
        for i in range(3):
            for j in range(3):
                if i != j:
                    I[i, j] *= f[i] * f[j]
                    if scale_mass:
                        I[i, j] *= msf
    return np.array([I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]])


def default_pose(model: Model) -> np.ndarray:
    """(n_coords,) the pose OpenSim's ``applyDefaultConfiguration`` puts the model in: the default
    coordinates with enforced couplers applied (q_dep = s·f(q_indep)), and, when the model has
    enforced Point/WeldConstraints, assembled as ``Model::assemble`` does (see :func:`assemble`)."""
    q = _couple(model, model.default_coordinates())
    if any(c.enforced for c in getattr(model, "constraints", []) or []):
        q = assemble(model, q)
    return q


def _couple(model: Model, q: np.ndarray) -> np.ndarray:
    """``q`` with every enforced coupler's dependent set to s·f(q_indep), in dependency order."""
    q = np.array(q, float)
    done = set()
    pending = [c for c in model.couplers if c.enforced]
    for _ in range(len(pending) + 1):
        rest = []
        deps = {c.dependent for c in pending}
        for c in pending:
            if any(n in deps and n not in done for n in c.independent if n != c.dependent):
                rest.append(c)
                continue
            x = np.array([[q[model.coordinate_index(n)] for n in c.independent]])
            q[model.coordinate_index(c.dependent)] = c.scale_factor * float(np.asarray(c.function.value_n(x)).ravel()[0])
            done.add(c.dependent)
        if not rest:
            break
        pending = rest
    return q


def assemble(model: Model, q0: np.ndarray) -> np.ndarray:
    """The pose ``Model::assemble`` finds from ``q0`` (Model::createAssemblySolver): every
    coordinate that is not a coupler's dependent (and not locked) tracks its value in ``q0``
    with weight 1, the constraints (couplers, Point/WeldConstraints) are exact: min Σ (qᵢ − q0ᵢ)²
    subject to c(q) = 0, solved here to the optimum (OpenSim stops at its ``assembly_accuracy``;
    coordinate ranges are not imposed). A scaled model's point constraints
    are violated at its default coordinates, and OpenSim measures the post-scale path lengths at
    this pose (opensim-core's ThoracoscapularShoulderModel: lengths 22 % off without it).
    Returns ``q0`` with a warning if the constraints cannot be closed."""
    from ..ik.problem import _constraint_errors, _constraint_items
    items = _constraint_items(model)
    if not items:
        return q0
    kin = model.kinematics
    deps = {model.coordinate_index(c.dependent) for c in model.couplers if c.enforced}
    free = np.array([i for i, c in enumerate(model.coordinates)
                     if i not in deps and not c.locked and not c.prescribed], dtype=int)
    goal = q0[free].copy()

    def full(x):
        q = q0.copy()
        q[free] = x
        return _couple(model, q)

    def cons(x):
        return _constraint_errors(kin, items, full(x)[None], False, simbody_weld=False)[0][0]

    def cjac(x):
        _, J = _constraint_errors(kin, items, full(x)[None], True, simbody_weld=False)
        D = np.zeros((len(q0), len(free)))
        for k in range(len(free)):   # ∂q/∂x through the couplers (central differences; exact if linear)
            h = 1e-6 * max(1.0, abs(x[k]))
            xp, xm = x.copy(), x.copy()
            xp[k] += h
            xm[k] -= h
            D[:, k] = (full(xp) - full(xm)) / (2 * h)
        return J[0] @ D

    # SQP on the KKT system of min ½‖x − goal‖² s.t. c(x) = 0 (Gauss-Newton: the constraints'
    # curvature left out of the Lagrangian's Hessian; linear convergence, fast for the small
    # multipliers a nearly closed default pose has)
    x = goal.copy()
    n = len(x)
    for _ in range(100):   # a flat valley creeps on at ~1e-11 after ~50 steps (PushUpToesOnGround)
        c, J = cons(x), cjac(x)
        K = np.block([[np.eye(n), J.T], [J, np.zeros((len(c), len(c)))]])
        rhs = -np.concatenate([x - goal, c])
        step = np.linalg.lstsq(K, rhs, rcond=None)[0][:n]
        x = x + step
        if np.abs(step).max() <= 1e-13 * max(1.0, np.abs(x).max()):
            break
    q = full(x)
    gap = float(np.abs(cons(x)).max()) if len(cons(x)) else 0.0
    if not gap <= 1e-10:
        return _assemble_relaxed(model, q0, items, gap)
    return q


RELAXED_WEIGHT = 20.0
"""Model::assemble's last resort when the constraints cannot be satisfied: the assembler again
with the constraints as errors of weight 20 (``setConstraintWeight(20.0)``)."""


def _assemble_relaxed(model: Model, q0: np.ndarray, items: list, gap: float) -> np.ndarray:
    """The pose OpenSim's relaxed assembly finds when the constraints cannot be closed (e.g. a
    non-uniformly scaled loop that no longer reaches its constraint point): min over the
    unlocked coordinates of Σ (qᵢ − q0ᵢ)² (non-dependent ones) + w·‖qerr‖², qerr Simbody's
    position errors of the couplers (s·f(q_indep) − q_dep) and Point/WeldConstraints, w = 20
    (measured: at OpenSim's relaxed pose of a scaled loop that cannot close, (q − q0) + 20·Jᵀqerr
    = 0 to 3e-11). Warns, since OpenSim logs "Model unable to assemble ... relaxing constraints"
    there too."""
    import warnings

    from scipy.optimize import least_squares

    from ..ik.problem import _constraint_errors
    warnings.warn(f"model {model.name!r}: its constraints cannot be closed at the default pose (largest error "
                  f"{gap:.2g} m); assembled with the constraints relaxed (weight {RELAXED_WEIGHT:g}), as OpenSim's "
                  "Model::assemble does", UserWarning, stacklevel=4)
    kin = model.kinematics
    couplers = [c for c in model.couplers if c.enforced]
    deps = {model.coordinate_index(c.dependent) for c in couplers}
    var = np.array([i for i, c in enumerate(model.coordinates) if not c.locked and not c.prescribed], dtype=int)
    goal = np.array([i for i in var if i not in deps], dtype=int)
    gpos = np.searchsorted(var, goal)
    k = math.sqrt(RELAXED_WEIGHT)

    def qof(x):
        q = q0.copy()
        q[var] = x
        return q

    def fun(x):
        q = qof(x)
        r = [x[gpos] - q0[goal]]
        for c in couplers:
            xin = np.array([[q[model.coordinate_index(n)] for n in c.independent]])
            r.append(k * np.array([c.scale_factor * float(np.asarray(c.function.value_n(xin)).ravel()[0])
                                   - q[model.coordinate_index(c.dependent)]]))
        r.append(k * _constraint_errors(kin, items, q[None], False, simbody_weld=True)[0][0])
        return np.concatenate(r)

    def jac(x):
        q = qof(x)
        nc = len(q)
        rows = [np.eye(nc)[goal]]
        for c in couplers:
            ii = [model.coordinate_index(n) for n in c.independent]
            row = np.zeros(nc)
            row[ii] = c.scale_factor * np.asarray(c.function.gradient_n(q[ii][None]), float).reshape(-1)
            row[model.coordinate_index(c.dependent)] -= 1.0
            rows.append(k * row[None])
        rows.append(k * _constraint_errors(kin, items, q[None], True, simbody_weld=True)[1][0])
        return np.vstack(rows)[:, var]

    res = least_squares(fun, q0[var].copy(), jac=jac, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    return qof(res.x)


def path_lengths_at_default(model: Model) -> dict[str, float]:
    """Force name → its path length (m) at the default pose (empty if the model has no paths).

    Paths osimlite cannot evaluate (see :func:`evaluable_path_lengths`) are left out with a
    warning naming them: their forces' lengths are then not rescaled, the others' are."""
    if not list(getattr(model, "path_names", []) or []):
        return {}
    lengths, skipped = evaluable_path_lengths(model, default_pose(model))
    if skipped:
        import warnings
        first = next(iter(skipped.values()))
        warnings.warn(f"model {model.name!r}: {len(skipped)} path(s) cannot be evaluated, so their forces' fibre, "
                      f"tendon and resting lengths are not rescaled by the path-length change as OpenSim does "
                      f"({', '.join(list(skipped)[:5])}{', ...' if len(skipped) > 5 else ''}): {first}",
                      UserWarning, stacklevel=3)
    return lengths


def evaluable_path_lengths(model: Model, q) -> tuple[dict[str, float], dict[str, str]]:
    """(force name → path length (m) at ``q``, for every path osimlite can evaluate;
    force name → why not, for the others). One path osimlite cannot evaluate does not stop the
    others from being evaluated."""
    names = list(model.path_names)
    L = np.asarray(model.path_lengths(q, errors="nan"), float).reshape(-1)
    bad = {n: "" for n, v in zip(names, L) if not np.isfinite(v)}
    if bad:
        try:
            model.path_lengths(q)
        except ModelError as exc:
            why = str(exc)
            bad = {n: why for n in bad}
    return {n: float(v) for n, v in zip(names, L) if np.isfinite(v)}, bad


# ====================================================================== the walk
class _Scaler:
    def __init__(self, model: Model, factors: Mapping[str, np.ndarray], preserve_mass_distribution: bool,
                 mass: float):
        self.model = model
        self.doc = model.document
        if self.doc is None:
            raise ModelError("scale_model needs a model read from a file (its document is edited)")
        self.text = self.doc.data.decode(self.doc.text_encoding or self.doc.tree.docinfo.encoding or "UTF-8")
        self.root = self.doc.tree.getroot()
        self.ed = SourceEditor(self.text, self.root)
        self.f = {k: np.asarray(v, float) for k, v in factors.items()}
        self.preserve = preserve_mass_distribution
        self.mass = mass
        self.res = _Resolver(model)
        self.legacy = model.version < 30000
        self.notes: list[str] = []
        self.pending = getattr(model, "pending_markers", None)

    def fac(self, body: str) -> np.ndarray:
        return self.f.get(body, np.ones(3))

    def frame_of(self, el, owner: str = "", sockets=("parent_frame",), plain=("body", "parent_frame")) -> str | None:
        """Base body of the frame a component names: a socket in any layout OpenSim 4.6 reads
        (:func:`_socket`), else a plain element (3.x ``<body>``)."""
        for s in sockets:
            ref = _socket(el, s)
            if ref:
                return self.res.body(ref, owner)
        for t in plain:
            c = child(el, t)
            if c is not None and (c.text or "").strip():
                return self.res.body((c.text or "").strip(), owner)
        return None

    def set_vec(self, el, vals) -> None:
        if el is not None:
            old = _floats(el)
            vals = np.asarray(vals, float)
            if old.shape != vals.shape or not np.array_equal(old, vals):
                self.ed.set_vector(el, vals)

    def scale_leaf(self, owner, tag: str, f) -> None:
        el = child(owner, tag)
        if el is not None and (el.text or "").strip():
            self.set_vec(el, _floats(el) * f)

    # ---------------------------------------------------------------- functions
    def scale_function(self, holder, f: float, unwrapped_name: str | None = None) -> None:
        """Multiply the function held by ``holder`` (a wrapper element like <x_location>, or the
        unwrapped function element itself) by ``f`` as OpenSim does: a MultiplierFunction's
        scale is multiplied, any other function is wrapped in a new MultiplierFunction."""
        if unwrapped_name is None:
            kids = children(holder)
            if not kids:
                return
            fel = kids[0]
        else:
            fel = holder
        if fel.tag == "MultiplierFunction":
            sc = child(fel, "scale")
            if sc is None:
                self.ed.insert_before_end(fel, f"\n{self.ed.indent_of(fel)}\t<scale>{fmt_number(f)}</scale>")
            else:
                self.ed.set_text(sc, fmt_number(float((sc.text or "1").strip() or 1) * f))
            return
        ind = self.ed.indent_of(fel)
        name = fel.get("name")
        attr = f' name="{name}"' if unwrapped_name is not None and name is not None else ""
        inner = reindent(self.ed.source(fel), ind, ind + "\t\t")
        new = (f"<MultiplierFunction{attr}>\n{ind}\t<function>\n{ind}\t\t{inner}\n{ind}\t</function>\n"
               f"{ind}\t<scale>{fmt_number(f)}</scale>\n{ind}</MultiplierFunction>")
        self.ed.replace(fel, new)

    def axis_function(self, tax):
        """(element to pass to scale_function, unwrapped?) of a TransformAxis' function, or None."""
        wrapper = child(tax, "function")
        if wrapper is not None:
            kids = children(wrapper)
            return (wrapper, None) if kids else None
        for c in children(tax):
            if c.get("name") == "function":
                return (c, "function")
        return None

    # ---------------------------------------------------------------- components
    def body(self, el, name: str) -> None:
        f = self.fac(name)
        self.scale_leaf(el, "mass_center", f)

    def geometry(self, frame_el, body: str) -> None:
        f = self.fac(body)
        ag = child(frame_el, "attached_geometry")
        if ag is not None:
            for g in children(ag):
                self.scale_leaf(g, "scale_factors", f)
        vo = child(frame_el, "VisibleObject")
        if vo is not None:
            self.scale_leaf(vo, "scale_factors", f)

    def custom_joint(self, jel, parent_body: str) -> None:
        st = child(jel, "SpatialTransform")
        if st is None:
            return
        f = self.fac(parent_body)
        for tax in children(st):
            if tax.tag != "TransformAxis" or (tax.get("name") or "") not in ("translation1", "translation2",
                                                                              "translation3"):
                continue
            found = self.axis_function(tax)
            if found is None:
                continue
            holder, unwrapped = found
            fel = holder if unwrapped else children(holder)[0]
            if fel.tag == "LinearFunction":
                co = child(fel, "coefficients")
                c = _floats(co) if co is not None else np.array([1.0, 0.0])
                if len(c) >= 2 and c[0] == 1.0 and c[1] == 0.0:
                    continue
            ax_el = child(tax, "axis")
            axis = _floats(ax_el) if ax_el is not None else np.array([1.0, 0.0, 0.0])
            self.scale_function(holder, float(np.abs(axis) @ f), unwrapped)

    def moving_point(self, el, body: str) -> None:
        f = self.fac(body)
        for i, ax in enumerate("xyz"):
            coord = child(el, f"socket_{ax}_coordinate")
            if coord is None:
                coord = child(el, f"{ax}_coordinate")
            if coord is None or not (coord.text or "").strip():
                continue
            holder = child(el, f"{ax}_location")
            if holder is None and self.legacy:
                holder = child(el, f"{ax.upper()}Attachment")   # below 30000 (MovingPathPoint's converter)
            if holder is not None and children(holder):
                self.scale_function(holder, float(f[i]))

    def wrap(self, el, body: str) -> None:
        f = self.fac(body)
        self.scale_leaf(el, "translation", f)
        rot = child(el, "xyz_body_rotation")
        R = _rotation_xyz(_floats(rot)) if rot is not None and (rot.text or "").strip() else np.eye(3)
        n = [float(np.linalg.norm(R[:, i] * f)) for i in range(3)]
        tag = el.tag
        if tag == "WrapSphere":
            self.scale_leaf(el, "radius", f.sum() / 3.0)
        elif tag == "WrapCylinder":
            self.scale_leaf(el, "radius", (n[0] + n[1]) * 0.5)
            self.scale_leaf(el, "length", n[2])
        elif tag == "WrapEllipsoid":
            self.scale_leaf(el, "dimensions", np.array(n))
        elif tag == "WrapTorus":
            self.scale_leaf(el, "inner_radius", (n[0] + n[1]) * 0.5)
            self.scale_leaf(el, "outer_radius", (n[0] + n[1]) * 0.5)

    # ---------------------------------------------------------------- walk
    def walk(self) -> None:
        model_el = child(self.root, "Model") if self.root.tag == "OpenSimDocument" else self.root
        self._walk(model_el, "")
        self.couplers(model_el)

    def _walk(self, el, path: str, owner_body: str | None = None) -> None:
        for c in children(el):
            tag = c.tag
            name = c.get("name")
            cpath = path if tag in ("objects", "groups") or name is None else f"{path}/{name}"
            if tag == "Model" or (tag == "MarkerSet" and self.pending is not None):
                continue   # a pending MarkerSet is written anew, scaled (:meth:`marker_set`)
            if tag == "Body":
                bname = name or ""
                self.body(c, bname)
                self.geometry(c, bname)
                self._walk(c, cpath, bname)
                continue
            if tag == "Ground":
                self.geometry(c, self.model.ground_name)
                self._walk(c, cpath, self.model.ground_name)
                continue
            if tag == "PhysicalOffsetFrame":
                b = self.frame_of(c, cpath, ("parent",), ())
                self.scale_leaf(c, "translation", self.fac(b))
                self.geometry(c, b)
                self._walk(c, cpath, b)
                continue
            tag = LEGACY_POINTS.get(tag, tag)
            if tag in ("Marker", "Station", "PathPoint", "ConditionalPathPoint"):
                b = self.frame_of(c, cpath)
                if b is not None:
                    self.scale_leaf(c, "location", self.fac(b))
                comps = child(c, "components")   # frames and markers a marker owns (testScale's case 4)
                if comps is not None:
                    self._walk(comps, cpath, owner_body)
                continue
            if tag == "MovingPathPoint":
                b = self.frame_of(c, cpath)
                if b is not None:
                    self.moving_point(c, b)
                continue
            if tag in WRAP_TAGS:
                b = self.frame_of(c, cpath, ("frame",), ()) if _socket(c, "frame") else owner_body
                if b is not None:
                    self.wrap(c, b)
                continue
            if tag.endswith("Joint") and tag not in ("Joint",):
                self.joint(c, cpath, owner_body)
                continue
            if tag in ("FrameGeometry", "Appearance", "SpatialTransform"):
                continue
            self._walk(c, cpath, owner_body)

    def joint(self, jel, jpath: str, owner_body: str | None) -> None:
        # 3.x: the joint sits inside its child body and names its parent body
        pb_el = child(jel, "parent_body")
        if pb_el is not None:
            parent = self.res.body((pb_el.text or "").strip())
            child_body = owner_body
            self.scale_leaf(jel, "location_in_parent", self.fac(parent))
            if child_body is not None:
                self.scale_leaf(jel, "location", self.fac(child_body))
        elif child(jel, "location_in_parent") is not None or child(jel, "location_in_child") is not None:
            # 30500..30504: <connectors> name the bodies, the offsets are still properties of the
            # joint (Joint::updateFromXMLNode turns them into offset frames of these bodies)
            pref = _socket(jel, "parent_body") or _socket(jel, "parent_frame")
            cref = _socket(jel, "child_body") or _socket(jel, "child_frame")
            parent = self.res.body(pref, jpath) if pref else None
            child_body = self.res.body(cref, jpath) if cref else owner_body
            if parent is not None:
                self.scale_leaf(jel, "location_in_parent", self.fac(parent))
            if child_body is not None:
                loc = "location_in_child" if child(jel, "location_in_child") is not None else "location"
                self.scale_leaf(jel, loc, self.fac(child_body))
        else:
            ps, cs = _socket(jel, "parent_frame"), _socket(jel, "child_frame")
            parent = self.res.body(ps, jpath) if ps else None
            child_body = self.res.body(cs, jpath) if cs else None
            for own in (child(jel, "frames"), child(jel, "components")):
                if own is not None:
                    self._walk(own, jpath, owner_body)
        if parent is None:
            return
        fp = self.fac(parent)
        tag = jel.tag
        if tag == "CustomJoint":
            self.custom_joint(jel, parent)
        elif tag == "EllipsoidJoint":
            self.scale_leaf(jel, "radii_x_y_z", fp)
        elif tag == "ScapulothoracicJoint":
            self.scale_leaf(jel, "thoracic_ellipsoid_radii_x_y_z", fp)
            if child_body is not None:
                fc = self.fac(child_body)
                self.scale_leaf(jel, "scapula_winging_axis_origin", np.array([fc[0], fc[1]]))
        elif tag == "ConstantCurvatureJoint" and child_body is not None:
            self.scale_leaf(jel, "length", self.fac(child_body)[1])

    def marker_set(self) -> None:
        """GenericModelMaker's pending MarkerSet (:class:`~.markerset.PendingMarkerSet`) written in
        place of the document's, each marker's location scaled as the walk scales a marker of the
        document: the same text :func:`~.markerset.rewrite_markers` and a walk of its result write."""
        if self.pending is None:
            return
        model_el = child(self.root, "Model") if self.root.tag == "OpenSimDocument" else self.root
        mset = child(model_el, "MarkerSet")
        owner = f"/{mset.get('name')}" if mset is not None and mset.get("name") else "/markerset"

        def location_text(m):
            if isinstance(m, MarkerSpec):
                old = np.array([float(g17(v)) for v in m.location])
                new = old * self.fac(self.res.body(m.parent))
                return None if np.array_equal(old, new) else fmt_vector(new)
            el = child(m, "location")
            b = self.frame_of(m, f"{owner}/{m.get('name')}")
            if el is None or not (el.text or "").strip() or b is None:
                return None
            old = _floats(el)
            new = old * self.fac(b)
            if np.array_equal(old, new):
                return None
            t = el.text or ""
            return t[:len(t) - len(t.lstrip())] + fmt_vector(new)
        edit_marker_set(self.ed, self.root, self.model, self.pending.markers, None, location_text)

    def couplers(self, model_el) -> None:
        for cel in model_el.iter("CoordinateCouplerConstraint"):
            dep_el = child(cel, "dependent_coordinate_name")
            dep = (dep_el.text or "").strip() if dep_el is not None else ""
            try:
                c = self.model.coordinate(dep)
            except ModelError:
                continue
            if c.motion_type != TRANSLATIONAL:
                continue
            parent = self.model.joint(c.joint).parent_frame
            f = self.fac(self.res.base[parent])
            if not (f[0] == f[1] == f[2]):
                raise ModelError(f"CoordinateCouplerConstraint {cel.get('name')!r}: non-uniform scaling of a "
                                 f"coupler with a translational dependent coordinate is not defined (OpenSim "
                                 f"refuses it too); got factors {fmt_vector(f)}")
            sf = child(cel, "scale_factor")
            if sf is None:
                self.ed.insert_before_end(cel, f"\n{self.ed.indent_of(cel)}\t<scale_factor>{fmt_number(f[0])}"
                                               "</scale_factor>")
            else:
                self.set_vec(sf, _floats(sf) * f[0])

    # ---------------------------------------------------------------- inertia and mass
    def inertial(self) -> None:
        model_el = child(self.root, "Model") if self.root.tag == "OpenSimDocument" else self.root
        body_els = {b.get("name"): b for b in model_el.iter("Body")}
        new_mass, new_inertia = {}, {}
        for b in self.model.bodies:
            el = body_els.get(b.name)
            f = self.fac(b.name)
            m = b.mass * abs(f[0] * f[1] * f[2]) if not self.preserve else b.mass
            new_mass[b.name] = m
            I0 = b.inertia
            if self.model.version < 30500:
                # OpenSim's 3.x converter writes inertia_xx.. into <inertia> with 6 significant digits
                # (as it does the joint offsets): the scaling starts from those (measured, oracle test)
                I0 = np.array([float("%g" % v) for v in I0])
            new_inertia[b.name] = scale_inertia(I0, b.mass, m, f, not self.preserve)
        if self.mass > 0:
            total = sum(new_mass[b.name] for b in self.model.bodies)
            if total > 0:
                k = self.mass / total
                for n in new_mass:
                    new_mass[n] *= k
                    new_inertia[n] = new_inertia[n] * k
        for b in self.model.bodies:
            el = body_els.get(b.name)
            if el is None:
                continue
            m_el = child(el, "mass")
            if m_el is not None:
                if float((m_el.text or "0").strip() or 0) != new_mass[b.name]:
                    self.ed.set_text(m_el, fmt_number(new_mass[b.name]))
            elif new_mass[b.name] != 0.0:
                self.ed.insert_before_end(el, f"\n{self.ed.indent_of(el)}\t<mass>{fmt_number(new_mass[b.name])}</mass>")
            I = new_inertia[b.name]
            i_el = child(el, "inertia")
            if i_el is not None:
                self.set_vec(i_el, I)
            else:
                for k, tag in enumerate(("inertia_xx", "inertia_yy", "inertia_zz", "inertia_xy", "inertia_xz",
                                         "inertia_yz")):
                    e = child(el, tag)
                    if e is not None:
                        self.set_vec(e, np.array([I[k]]))

    def result(self) -> bytes:
        return self.ed.result().encode(self.doc.text_encoding or self.doc.tree.docinfo.encoding or "UTF-8")


def _rescale_lengths(sc: "_Scaler", before: dict[str, float], after: dict[str, float]) -> dict[str, float]:
    """Post-scale: add the edits that multiply path forces' length properties by L_after / L_before
    (on the unscaled document's elements; their text spans are the same)."""
    ratios = {}
    model_el = child(sc.root, "Model") if sc.root.tag == "OpenSimDocument" else sc.root
    fset = child(model_el, "ForceSet")
    objs = child(fset, "objects") if fset is not None else None
    comps = child(model_el, "components")   # OpenSim post-scales every ModelComponent, not only the ForceSet's
    for fel in (children(objs) if objs is not None else []) + (children(comps) if comps is not None else []):
        name = fel.get("name")
        if name not in before or name not in after or not before[name] > 0.0:
            continue
        props = ("optimal_fiber_length", "tendon_slack_length") if fel.tag in FIBER_MUSCLES else \
            RESTING_LENGTH.get(fel.tag, ())
        if not props:
            continue
        r = after[name] / before[name]
        ratios[name] = r
        for p in props:
            e = child(fel, p)
            if e is not None and (e.text or "").strip():
                v0 = float(e.text.strip())
                if v0 * r != v0:
                    sc.ed.set_text(e, fmt_number(v0 * r))
    return ratios


def scale_model(model: Model, scale_set, preserve_mass_distribution: bool = False, mass: float = -1.0,
                path=None, name: str | None = None) -> ScaledModel:
    """OpenSim's ``Model::scale``: a new, scaled model (the input is not changed).

    ``scale_set``: body name → (sx, sy, sz) factors (bodies not named keep 1), or a list of
    :class:`~osimlite.scale.setup.ManualScale` (``apply`` honoured; later entries win).
    ``preserve_mass_distribution``: masses not scaled by the segment volume; ``mass`` (kg) > 0:
    every mass and inertia then multiplied so that the total is ``mass``. ``path``: the file name
    the scaled model will be known by (for messages); ``name``: a new ``<Model name>``. Raises :class:`~osimlite.ModelError` for
    factors that are not finite and positive or name no body.
    """
    factors = _factor_map(model, scale_set)
    pending = getattr(model, "pending_markers", None)
    own = own_markers(model.document.tree.getroot()) if pending is not None else {}
    if any(child(el, "components") is not None for el in own.values()):
        model = materialized(model)   # markers owning components: written first, then walked as any
        pending = None
    before = path_lengths_at_default(model)
    sc = _Scaler(model, factors, preserve_mass_distribution, mass)
    sc.walk()
    sc.marker_set()
    sc.inertial()
    doc_name = pending.doc_name if pending is not None else model.name
    name = name or (pending.name if pending is not None else None)
    if name and name != doc_name:
        sc.ed.set_attribute(child(sc.root, "Model") if sc.root.tag == "OpenSimDocument" else sc.root, "name", name)
    scaled = _in_memory_offsets(model, read_model_bytes(sc.result(), path), factors)
    n_edits = len(sc.ed.edits)
    ratios = _rescale_lengths(sc, before, path_lengths_at_default(scaled)) if before else {}
    if len(sc.ed.edits) > n_edits:   # only leaf texts no Model field holds: the document is swapped, not re-read
        with_leaf_edits(scaled, sc.result())
    applied = [(name, factors.get(base, np.ones(3)) if name == base else np.ones(3))
               for name, base in physical_frames(model)]
    return ScaledModel(scaled, applied, ratios, sc.notes)


def _in_memory_offsets(model: Model, scaled: Model, factors: Mapping[str, np.ndarray]) -> Model:
    """The scaled model's offset-frame translations as OpenSim holds them in memory: the loaded
    value × the factors of its parent's base body. (A 3.x document's joint offsets are rounded to 6
    significant digits whenever it is read, by OpenSim and osimlite alike, so the re-read scaled
    text alone would hold them rounded once more; for 4.x documents this changes nothing.)"""
    base = frame_bases(model)
    changed = False
    for p, fr in model.frames.items():
        new = scaled.frames.get(p)
        if new is not None and fr.rotation is None:
            t = fr.translation * factors.get(base[fr.parent], np.ones(3))
            if not np.array_equal(t, new.translation):
                new.translation = t
                changed = True
    if changed:
        scaled._kin = None
    return scaled


def _factor_map(model: Model, scale_set) -> dict[str, np.ndarray]:
    names = {b.name for b in model.bodies} | {model.ground_name}
    out: dict[str, np.ndarray] = {}
    items = scale_set.items() if isinstance(scale_set, Mapping) else \
        [(s.segment, s.scales) for s in scale_set if getattr(s, "apply", True)]
    for body, f in items:
        f = np.asarray(f, float).reshape(3)
        if body not in names:
            frames = {fr.name for fr in model.frames.values()}
            if body in frames:
                continue   # OpenSim's ScaleSet also lists offset frames; they take their base body's factors
            raise ModelError(f"scale factors for {body!r}: model {model.name!r} has no such body")
        if not np.all(np.isfinite(f)) or np.any(f == 0):
            raise ModelError(f"scale factors for body {body!r} must be finite and non-zero, got {fmt_vector(f)}")
        out[body] = f
    return out
