"""Rules that need the model loaded with :func:`osimlite.read_model`: marker distances (OSL701)
and the model's overall scale (OSL754)."""
from __future__ import annotations

import math

import numpy as np

from .findings import Reporter
from .model_xml import ModelResult


def body_sizes(model) -> np.ndarray:
    """(n_bodies,) a length scale per body: the largest distance from its origin to its mass centre,
    its joint frames and the origins of adjacent bodies at the default pose (m)."""
    k = model.kinematics
    nb = len(model.bodies)
    size = np.array([float(np.linalg.norm(b.mass_center)) for b in model.bodies] + [0.0])
    X = model.body_transforms(model.default_coordinates())
    X = np.asarray(X).reshape(nb, 4, 4)
    for j in model.joints:
        pb, _, pp = k.frame_in_base(j.parent_frame)
        cb, _, pc = k.frame_in_base(j.child_frame)
        for b, p in ((pb, pp), (cb, pc)):
            size[b] = max(size[b], float(np.linalg.norm(p)))
        if pb >= 0 and cb >= 0:
            d = X[cb, :3, 3] - X[pb, :3, 3]
            size[pb] = max(size[pb], float(np.linalg.norm(X[pb, :3, :3].T @ d)))
            size[cb] = max(size[cb], float(np.linalg.norm(X[cb, :3, :3].T @ d)))
        elif pb < 0 <= cb or cb < 0 <= pb:
            b = cb if cb >= 0 else pb
            size[b] = max(size[b], 0.0)
    return size[:nb]


def check_marker_distance(res: ModelResult, rep: Reporter) -> None:
    """OSL701: markers farther from their body than max(0.5 m, 2.5 x the body's size), capped at 3 m."""
    model = res.model
    if not model.markers:
        return
    k = model.kinematics
    size = body_sizes(model)
    for i, m in enumerate(model.markers):
        b = int(k.marker_body[i])
        if b < 0:
            continue
        d = float(np.linalg.norm(k.marker_offset[i]))
        bound = min(max(0.5, 2.5 * float(size[b])), 3.0)
        if not math.isfinite(d) or d > bound:
            body = model.bodies[b].name
            rep.add("OSL701", f"marker {m.name!r} is {d:.3f} m from the origin of its body {body!r}; expected at "
                    f"most {bound:.2f} m (max(0.5 m, 2.5 x the body's size {size[b]:.3f} m)): wrong body, or a "
                    "location not in metres?", res.file, m.line, f"/markerset/{m.name}")


def check_model_scale(res: ModelResult, rep: Reporter) -> None:
    """OSL754: typical segment size far outside what a model in metres has."""
    model = res.model
    if not model.bodies:
        return
    size = body_sizes(model)
    nz = size[size > 0]
    if nz.size == 0:
        return
    typ = float(np.median(nz))
    if typ > 5.0:
        guess = "millimetres" if typ > 50 else "centimetres"
        rep.add("OSL754", f"typical segment size is {typ:.3g} (median over bodies); expected 0.01-2 m for a model in "
                f"metres: lengths look like {guess}", res.file, None, "/bodyset")
