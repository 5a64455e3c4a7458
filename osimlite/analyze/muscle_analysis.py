"""Muscle-tendon lengths and moment arms over a motion, written as OpenSim 4.6's MuscleAnalysis.

The motion becomes poses as OpenSim's AnalyzeTool makes them (``AnalyzeTool::run``,
``SimbodyEngine::formCompleteStorages``, ``Model::assemble``): columns are matched to coordinates
by name (or ``/jointset/J/C/value`` path), a file ``inDegrees=yes`` has its rotational coordinates
converted to radians, coordinates the motion lacks take their default value, locked coordinates are
held at their default value, prescribed ones at q(t), and the dependent coordinate of every
enforced CoordinateCouplerConstraint is set from its independent ones. Models with enforced
PointConstraints or WeldConstraints (closed loops) are refused: OpenSim would re-assemble them.

The files are ``<name>_MuscleAnalysis_Length.sto`` (m) and, per coordinate,
``<name>_MuscleAnalysis_MomentArm_<coordinate>.sto`` (m; for translational coordinates 1), with
the muscles of the ForceSet (every force whose class is a Muscle) as columns, in its order, and
OpenSim's header and number format.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ModelError, ReadError
from ..formats.storage import read_mot, write_sto
from ..model.model import ROTATIONAL, Model

DESCRIPTION = ["", "This analysis gathers basic information about muscles during a simulation (e.g., forces, tendon "
               "lengths, moment arms, etc).", "Units are S.I. units (second, meters, Newtons, ...)",
               "If the header above contains a line with 'inDegrees', this indicates whether rotational values are in "
               "degrees (yes) or radians (no).", ""]
CHUNK = 500   # frames evaluated at once (bounds memory; one progress step each)


def is_muscle(kind: str) -> bool:
    """Whether a force class is one of OpenSim's Muscles (MuscleAnalysis's ``dynamic_cast<Muscle*>``)."""
    return "Muscle" in kind


@dataclass
class MuscleAnalysis:
    """Lengths (T, m) in m and moment arms (T, m, n) at ``times`` (s) for ``muscles`` and
    ``coordinates`` (names), and the poses Q (T, n_coords) they were computed at."""
    times: np.ndarray
    muscles: list[str]
    coordinates: list[str]
    lengths: np.ndarray
    moment_arms: np.ndarray
    Q: np.ndarray

    def write(self, results_dir, name: str, protect: tuple = ()) -> list[Path]:
        """Write OpenSim's files into ``results_dir``; returns their paths."""
        d = Path(results_dir)
        d.mkdir(parents=True, exist_ok=True)
        labels = ["time"] + self.muscles
        out = []
        p = d / f"{name}_MuscleAnalysis_Length.sto"
        write_sto(p, (labels, np.column_stack([self.times, self.lengths])), "Length", description=DESCRIPTION,
                  protect=protect)
        out.append(p)
        for k, c in enumerate(self.coordinates):
            p = d / f"{name}_MuscleAnalysis_MomentArm_{c}.sto"
            write_sto(p, (labels, np.column_stack([self.times, self.moment_arms[:, :, k]])), f"MomentArm_{c}",
                      description=DESCRIPTION, protect=protect)
            out.append(p)
        return out

    def summary(self) -> str:
        if not len(self.times):
            return "MuscleAnalysis: no frame."
        return (f"MuscleAnalysis: {len(self.times)} frames ({self.times[0]:g}–{self.times[-1]:g} s), "
                f"{len(self.muscles)} muscles, {len(self.coordinates)} coordinates; muscle-tendon lengths "
                f"{np.nanmin(self.lengths):.4f}–{np.nanmax(self.lengths):.4f} m")


def poses_from_motion(model: Model, df, time_range=None) -> tuple[np.ndarray, np.ndarray]:
    """(times (T,), Q (T, n_coords) rad/m) from a motion table (``read_mot``'s DataFrame), as
    OpenSim's AnalyzeTool forms its states (see the module docstring)."""
    path = df.attrs.get("path")
    where = str(path) if path else "motion"
    if "time" not in df.columns:
        raise ReadError("the motion has no time column", path=path)
    t = np.asarray(df["time"], float)
    sel = np.ones(len(t), bool)
    if time_range is not None:
        t0, t1 = float(time_range[0]), float(time_range[1])
        if not t0 <= t1:
            raise ModelError(f"time range must be T0 <= T1, got {t0} {t1}")
        sel = (t >= t0 - 1e-12) & (t <= t1 + 1e-12)
        if not sel.any():
            raise ReadError(f"no frame of the motion lies in the time range {t0}–{t1} s (it spans "
                            f"{t[0]:g}–{t[-1]:g} s)", path=path)
    t = t[sel]
    Q = np.tile(model.default_coordinates(), (len(t), 1))
    cols = {}
    for col in df.columns:
        name = str(col)
        parts = [p for p in name.split("/") if p]
        if len(parts) >= 2 and parts[-1] == "value":
            name = parts[-2]
        elif len(parts) >= 2 and parts[-1] == "speed":
            continue
        cols.setdefault(name, col)
    deg = bool(df.attrs.get("inDegrees"))
    matched = 0
    for i, c in enumerate(model.coordinates):
        col = cols.get(c.name)
        if col is None:
            continue
        v = np.asarray(df[col], float)[sel]
        if not np.all(np.isfinite(v)):
            raise ReadError(f"column {c.name!r} holds values that are not finite numbers", path=path)
        Q[:, i] = np.deg2rad(v) if deg and c.motion_type == ROTATIONAL else v
        matched += 1
    if matched == 0:
        raise ReadError(f"{where}: no column names a coordinate of model {model.name!r} (expected some of "
                        f"{', '.join(model.coordinate_names[:6])}, …)", path=path)
    if any(bc.enforced for bc in model.constraints):
        raise ModelError(f"model {model.name!r} has enforced point or weld constraints (a closed loop): OpenSim's "
                         "AnalyzeTool re-assembles such models at every frame, which osimlite's analyze does not do")
    for i, c in enumerate(model.coordinates):
        if c.locked:
            Q[:, i] = c.default_value
        elif c.prescribed and c.prescribed_function is not None:
            Q[:, i] = np.asarray(c.prescribed_function.value(t), float)
    _apply_couplers(model, Q)
    return t, Q


def _apply_couplers(model: Model, Q: np.ndarray) -> None:
    """q_dep = s·f(q_indep) for every enforced coupler, a coupler whose input is another's
    dependent after that one."""
    todo = [c for c in model.couplers if c.enforced]
    done: set[str] = set()
    deps = {c.dependent for c in todo}
    while todo:
        ready = [c for c in todo if not (set(c.independent) & (deps - done))] or todo[:1]
        for cp in ready:
            d = model.coordinate_index(cp.dependent)
            ind = [model.coordinate_index(n) for n in cp.independent]
            if len(ind) == 1:
                v = cp.function.value(Q[:, ind[0]])
            else:
                v = cp.function.value_n(Q[:, ind])
            Q[:, d] = cp.scale_factor * np.asarray(v, float)
            done.add(cp.dependent)
            todo.remove(cp)


def muscle_analysis(model: Model, motion, time_range=None, muscles=None, coordinates=None,
                    progress: bool = False) -> MuscleAnalysis:
    """Lengths and moment arms of ``model``'s muscles over ``motion`` (a file or ``read_mot``
    table). ``muscles``/``coordinates``: names (default all, in model order). ``progress``: a tqdm
    bar on stderr for motions longer than one chunk of frames."""
    df = read_mot(motion) if isinstance(motion, (str, Path)) else motion
    t, Q = poses_from_motion(model, df, time_range)
    all_m = [j for j, p in enumerate(model.paths) if is_muscle(p.kind) and p.in_forceset]   # MuscleAnalysis: the ForceSet's
    names = [model.paths[j].name for j in all_m]
    if muscles is not None:
        missing = [m for m in muscles if m not in names]
        if missing:
            raise ModelError(f"model {model.name!r} has no muscle {', '.join(map(repr, missing))}")
        all_m = [all_m[names.index(m)] for m in muscles]
        names = list(muscles)
    cidx = list(range(model.n_coordinates)) if coordinates is None else [model.coordinate_index(c) for c in coordinates]
    T = len(t)
    L = np.empty((T, len(all_m)))
    MA = np.empty((T, len(all_m), len(cidx)))
    bar = None
    if progress and T > CHUNK:
        from tqdm import tqdm
        bar = tqdm(total=T, desc="MuscleAnalysis", unit="frame", file=sys.stderr)
    try:
        for s in range(0, T, CHUNK):
            Lc, Mc = model.path_lengths_and_moment_arms(Q[s:s + CHUNK], errors="nan")
            bad = [model.paths[j].name for j in all_m if np.isnan(Lc[0, j])]
            if bad:
                model._path_evaluator().check("raise")   # names the first path it cannot evaluate
            L[s:s + CHUNK] = Lc[:, all_m]
            MA[s:s + CHUNK] = Mc[:, all_m][:, :, cidx]
            if bar is not None:
                bar.update(min(CHUNK, T - s))
    finally:
        if bar is not None:
            bar.close()
    return MuscleAnalysis(t, names, [model.coordinates[i].name for i in cidx], L, MA, Q)
