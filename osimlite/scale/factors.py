"""ModelScaler's scale factors: measurements (marker-pair distances, static trial / model) and
manual scales, applied in the setup's ``scaling_order`` (opensim-core ``Tools/ModelScaler.cpp``).

* A measurement's factor is the mean over its marker pairs of (experimental distance / model
  distance). The model distance is between the two model markers at the default pose; the
  experimental one the mean over the static trial's frames from the last frame at or before
  ``time_range[0]`` to the first frame at or after ``time_range[1]`` of the per-frame distance.
  A marker missing from the model or the trial, or a NaN over the range, skips the measurement
  with a warning (OpenSim's ``'<name>' measurement not used``); a measurement with no marker pair
  is skipped too.
* The factor is written into the listed axes of each BodyScale's body; a manual ``<Scale>``
  replaces all three factors of its segment; later steps overwrite earlier ones; bodies no step
  names keep 1.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from ..errors import ModelError
from ..formats.trc import TRCData
from ..model.model import Model
from .scaler import default_pose
from .setup import Measurement, ModelScalerSetup


class ScaleWarning(UserWarning):
    """Something OpenSim's ScaleTool goes on with after a message; osimlite warns likewise."""


@dataclass
class PairMeasure:
    markers: tuple[str, str]
    model: float          # m
    experimental: float   # m


@dataclass
class MeasurementResult:
    name: str
    factor: float                      # NaN: skipped
    pairs: list[PairMeasure] = field(default_factory=list)
    reason: str = ""


def frame_range(times: np.ndarray, t0: float, t1: float) -> tuple[int, int]:
    """MarkerData::findFrameRange: (last frame with time ≤ t0, first frame from there with time ≥ t1)."""
    n = len(times)
    if t0 > t1:
        raise ModelError(f"time_range start {t0:g} s is after its end {t1:g} s")
    start, end = 0, n - 1
    for i in range(n - 1, -1, -1):
        if times[i] <= t0:
            start = i
            break
    for i in range(start, n):
        if times[i] >= t1:
            end = i
            break
    return start, end


def measure(model: Model, trc: TRCData, m: Measurement, time_range: tuple[float, float]) -> MeasurementResult:
    """One measurement's factor (NaN with ``reason`` when OpenSim would skip it)."""
    res = MeasurementResult(m.name, float("nan"))
    if not m.pairs:
        res.reason = "it has no marker pair"
        return res
    q = default_pose(model)
    P = model.marker_positions(q)
    s, e = frame_range(trc.times, *time_range)
    total = 0.0
    for pair in m.pairs:
        a, b = pair.markers
        missing = [n for n in (a, b) if n not in model._marker_index]
        if missing:
            res.reason = f"marker {missing[0]} is not in the model"
            return res
        missing = [n for n in (a, b) if n not in trc.marker_names]
        if missing:
            res.reason = f"marker {missing[0]} is not in the marker file {trc.path}"
            return res
        # OpenSim: marker 1's location minus marker 2 expressed in marker 1's frame (a distance)
        model_len = float(np.linalg.norm(P[model.marker_index(a)] - P[model.marker_index(b)]))
        ia, ib = trc.marker_names.index(a), trc.marker_names.index(b)
        d = np.linalg.norm(trc.positions[s:e + 1, ib] - trc.positions[s:e + 1, ia], axis=1)
        exp_len = float(sum(d.tolist()) / (e - s + 1))   # summed in frame order, as OpenSim
        if not np.isfinite(exp_len) or not np.isfinite(model_len):
            res.reason = (f"markers {a}, {b} are missing (NaN) in frames {s + 1}..{e + 1} of {trc.path}"
                          if not np.isfinite(exp_len) else f"model markers {a}, {b} are not finite")
            return res
        if model_len == 0.0:
            res.reason = f"model markers {a} and {b} coincide (distance 0)"
            return res
        res.pairs.append(PairMeasure((a, b), model_len, exp_len))
        total += exp_len / model_len
    res.factor = total / len(m.pairs)
    return res


def compute_scale_factors(model: Model, ms: ModelScalerSetup, trc: TRCData | None,
                          where: str = "") -> tuple[dict[str, np.ndarray], list[MeasurementResult]]:
    """Body name → (3,) factors after every step of ``ms.scaling_order``; and each measurement's
    result (for the log). ``trc``: the static trial (needed when measurements are used)."""
    bodies = [b.name for b in model.bodies]
    known = set(bodies) | {model.ground_name}
    frames = {f.name for f in model.frames.values()}
    factors = {n: np.ones(3) for n in [model.ground_name] + bodies}
    results: list[MeasurementResult] = []
    for step in ms.scaling_order:
        if step == "measurements":
            used = [m for m in ms.measurements if m.apply]
            if used and trc is None:
                raise ModelError(f"{where}: ModelScaler uses measurements but names no <marker_file>")
            tr = ms.time_range
            if used and tr is None:
                raise ModelError(f"{where}: ModelScaler <time_range> is unspecified (OpenSim needs it for "
                                 "measurements)")
            for m in used:
                for bs in m.bodies:
                    if bs.name not in known and bs.name not in frames:
                        # OpenSim applies the factor to the ScaleSet entries of that name: none, silently
                        warnings.warn(f"{where}: measurement {m.name!r} scales body {bs.name!r}, which the model "
                                      f"{model.name!r} lacks; ignored, as OpenSim ignores it"
                                      + _close(bs.name, bodies), ScaleWarning, stacklevel=2)
                r = measure(model, trc, m, tr)
                results.append(r)
                if not np.isfinite(r.factor):
                    warnings.warn(f"{where}: measurement {m.name!r} not used to scale the model: {r.reason}",
                                  ScaleWarning, stacklevel=2)
                    continue
                for bs in m.bodies:
                    if bs.name in factors:
                        for ax in bs.axes:
                            factors[bs.name][ax] = r.factor
        elif step == "manualScale":
            for s in ms.manual_scales:
                if not s.apply:
                    continue
                if s.segment not in known and s.segment not in frames:
                    warnings.warn(f"{where}: manual <Scale> for {s.segment!r}, which is not a body of the model; "
                                  "ignored, as OpenSim ignores it" + _close(s.segment, bodies), ScaleWarning,
                                  stacklevel=2)
                    continue
                if s.segment in factors:
                    factors[s.segment] = np.array(s.scales, float)
    for n, f in factors.items():
        if not np.all(np.isfinite(f)) or np.any(f <= 0):
            raise ModelError(f"{where}: scale factors of {n!r} must be positive and finite, got {f.tolist()}")
    return factors, results


def _close(name: str, names) -> str:
    import difflib
    c = difflib.get_close_matches(name, list(names), n=1)
    return f" (did you mean {c[0]!r}?)" if c else ""
