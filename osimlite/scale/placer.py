"""MarkerPlacer: the static pose by IK on the time-averaged static trial, then every marker that
is not ``fixed`` moved onto its averaged experimental position in its parent frame
(opensim-core ``Tools/MarkerPlacer.cpp``).

Two averages, as in OpenSim: the IK sees the rows with t0 ≤ t ≤ t1 averaged (a marker missing
in any of them is missing; ``TimeSeriesTable::averageRow``), the markers are moved to the average
over the frames from the last at or before t0 to the first at or after t1 with NaN frames skipped
per marker (``MarkerData::averageFrames``, which also warns when a marker moves more than
``max_marker_movement`` in any axis). The time range is clipped to the file. Model markers absent
from the static trial are deleted first. The IK is OpenSim's problem (marker and coordinate tasks,
constraints exact), solved to its optimum from the default pose.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from ..errors import ModelError
from ..formats.trc import TRCData
from ..ik.problem import CoordinateTask
from ..ik.result import IKResult, solve_ik
from ..model.model import Model
from .factors import ScaleWarning, frame_range
from .markerset import delete_unused_markers
from .setup import MarkerPlacerSetup


@dataclass
class Placement:
    """The result of :func:`place_markers`.

    ``model``: the model with its markers moved (and unused ones deleted); ``pose``: (n_coords,)
    the static pose (rad / m); ``ik``: the one-frame IK result (its errors are the static pose's
    *before* the markers move, as OpenSim logs them); ``time``: the IK frame's time (s);
    ``moved``: marker → displacement (m) of its location in its frame; ``deleted``: markers
    removed because the static trial lacks them."""
    model: Model
    pose: np.ndarray
    ik: IKResult
    time: float
    moved: dict[str, float] = field(default_factory=dict)
    deleted: list[str] = field(default_factory=list)
    frames: tuple[int, int] = (0, 0)

    @property
    def total_squared_error(self) -> float:
        return float(self.ik.total_squared_error[0])

    @property
    def rms(self) -> float:
        return float(self.ik.marker_error_rms[0])

    @property
    def max_error(self) -> float:
        return float(self.ik.marker_error_max[0])

    @property
    def worst_marker(self) -> str:
        return self.ik.worst_marker[0]

    def log_line(self) -> str:
        """The static pose's errors, worded as OpenSim's MarkerPlacer logs them."""
        return (f"Frame at (t = {self.time:g}):\t total squared error = {self.total_squared_error!r}, marker error: "
                f"RMS = {self.rms!r}, max = {self.max_error!r} ({self.worst_marker})")


def averaged_rows(trc: TRCData, t0: float, t1: float) -> np.ndarray:
    """(M, 3) TimeSeriesTable::averageRow over t0 ≤ t ≤ t1 (NaN propagates)."""
    sel = (trc.times >= t0) & (trc.times <= t1)
    if not np.any(sel):
        raise ModelError(f"{trc.path}: no frame lies in the time range {t0:g}..{t1:g} s")
    return trc.positions[sel].sum(axis=0) / int(sel.sum())


def averaged_frames(trc: TRCData, t0: float, t1: float, threshold: float = -1.0,
                    where: str = "") -> tuple[np.ndarray, tuple[int, int]]:
    """(M, 3) MarkerData::averageFrames (NaN frames skipped per marker), and the frame range used."""
    s, e = frame_range(trc.times, t0, t1)
    block = trc.positions[s:e + 1]
    ok = np.all(np.isfinite(block), axis=2)
    n = ok.sum(axis=0)
    total = np.where(ok[..., None], block, 0.0).sum(axis=0)
    avg = np.where(n[:, None] > 0, total / np.maximum(n, 1)[:, None], np.nan)
    if threshold > 0:
        for j, name in enumerate(trc.marker_names):
            if n[j] == 0:
                warnings.warn(f"{where}: marker {name} is missing in frames {s + 1} to {e + 1} of {trc.path}; its "
                              "coordinates are set to NaN", ScaleWarning, stacklevel=3)
                continue
            span = block[ok[:, j], j].max(axis=0) - block[ok[:, j], j].min(axis=0)
            if np.any(span > threshold):
                warnings.warn(f"{where}: movement of marker {name} in {trc.path} is {span.max():g} m "
                              f"(max_marker_movement = {threshold:g})", ScaleWarning, stacklevel=3)
    return avg, (s, e)


def place_markers(model: Model, trc: TRCData, mp: MarkerPlacerSetup, coordinate_data=None,
                  where: str = "") -> Placement:
    """MarkerPlacer on ``model`` (not changed) with the static trial ``trc``."""
    if mp.time_range is None:
        raise ModelError(f"{where}: MarkerPlacer <time_range> is unspecified")
    t0, t1 = mp.time_range
    t0, t1 = max(t0, float(trc.times[0])), min(t1, float(trc.times[-1]))
    if not t1 > t0:
        raise ModelError(f"{where}: MarkerPlacer time_range {mp.time_range[0]:g}..{mp.time_range[1]:g} s lies "
                         f"outside the marker data {trc.path} ({trc.times[0]:g}..{trc.times[-1]:g} s), or is empty")
    ik_row = averaged_rows(trc, t0, t1)
    move_to, frames = averaged_frames(trc, t0, t1, mp.max_marker_movement, where)
    model, deleted = delete_unused_markers(model, trc.marker_names)
    static = TRCData.from_arrays([t0], trc.marker_names, ik_row[None], units=trc.units)
    static.path = trc.path
    weights = mp.marker_weights()
    ctasks = [CoordinateTask(t.name, t.weight, t.value_type, t.value) for t in mp.coordinate_tasks if t.apply]
    for t in ctasks:
        model.coordinate(t.name)   # a task on an unknown coordinate: ModelError naming it
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        ik = solve_ik(model, static, weights, ctasks, None, None, coordinate_data, name="static pose")
    q = np.asarray(ik.coordinates[0], float)
    placed = model.copy()
    kin = placed.kinematics
    moved = {}
    for m in list(placed.markers):
        if m.fixed:
            continue
        if m.name not in trc.marker_names:
            continue
        p = move_to[trc.marker_names.index(m.name)]
        if not np.all(np.isfinite(p)):
            warnings.warn(f"{where}: marker {m.name} has no valid coordinates in {trc.path}; it is not moved",
                          ScaleWarning, stacklevel=2)
            continue
        X = kin.frame_transform(m.parent_frame, q)
        loc = X[:3, :3].T @ (p - X[:3, 3])
        moved[m.name] = float(np.linalg.norm(loc - m.location))
        placed.set_marker_location(m.name, loc)
    return Placement(placed, q, ik, t0, moved, deleted, frames)
