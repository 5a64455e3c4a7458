"""Sweep a folder of OpenSim models: path lengths and moment arms of every path-carrying force,
osimlite against OpenSim 4.6 (``GeometryPath.getLength``, ``computeMomentArm``).

Usage (from the repository root)::

    python benchmarks/sweep_paths.py FOLDER [FOLDER|FILE ...] [--poses 5] [--timeout 600]
        [--markdown results.md] [--json results.json]

For each ``.osim`` file with at least one GeometryPath (folders are searched recursively): the
default pose and ``--poses`` random poses uniform inside every coordinate's range (clipped to ±π),
OpenSim in a subprocess (``tests/model/paths_oracle.py``: each coordinate set with
``setValue(s, v, False)``, locked ones unlocked for the call) and osimlite
(``Model.path_lengths_and_moment_arms(Q, errors='nan')``). Reported per model: the number of
paths, of those with wrap objects, of those osimlite cannot evaluate, and the worst length (m) and
moment-arm (m or 1) differences over every path, pose and coordinate (the dependent coordinates
of enforced couplers separately, relative to max(1, |r|) and to the rounding noise of OpenSim's
coupling vector, 1e-15/(s·f')², reported scaled so that 1e-4 is the limit: OpenSim's u_dep comes out
of a cancellation). Categories: ``ok`` (lengths within ``--tol-length`` 1e-9 m, moment arms within
``--tol-ma`` 1e-6, dependent ones within that), ``mismatch``,
``constraint-not-evaluated`` (moment arms differ and the model has an enforced constraint type
osimlite does not evaluate, e.g. ConstantDistanceConstraint),
``unsupported`` (some path osimlite does not evaluate; the others compared), ``opensim-nan``
(OpenSim's moment arms are all NaN: ``MomentArmSolver`` keeps NaN body forces after a degenerate
pose), ``opensim-fails``,
``osimlite-fails``.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from _common import REPO  # noqa: F401  (puts this checkout first on sys.path)

import osimlite
from osimlite.errors import OsimliteError
from tests.model.paths_oracle import opensim_paths, random_poses


def sweep_one(path: Path, poses: int, timeout: float, seed: int = 0) -> dict:
    row = {"file": str(path), "paths": 0, "wrapped": 0, "unsupported": 0, "dL": None, "dMA": None}
    try:
        m = osimlite.read_model(path)
        n = len(m.paths)
    except OsimliteError as exc:
        row.update(status="osimlite-fails", note=str(exc)[:200])
        return row
    row["paths"] = n
    if n == 0:
        row["status"] = "no-paths"
        return row
    row["wrapped"] = sum(1 for p in m.paths if p.wraps)
    Q = random_poses(m, poses, seed)
    t0 = time.perf_counter()
    L, MA = m.path_lengths_and_moment_arms(Q, errors="nan")
    row["osimlite_s"] = time.perf_counter() - t0
    bad = np.isnan(L[0])
    row["unsupported"] = int(bad.sum())
    if bad.any():
        row["note"] = "; ".join(sorted({r for j in np.nonzero(bad)[0] for r in
                                        (m.paths[j].unsupported or [_reason(m, j)])}))[:300]
    try:
        t0 = time.perf_counter()
        names, coords, L0, MA0 = opensim_paths(path, Q, timeout=timeout)
        row["opensim_s"] = time.perf_counter() - t0
    except Exception as exc:   # OpenSim cannot load or evaluate it
        row.update(status="opensim-fails", note=str(exc).strip().splitlines()[-1][:200] if str(exc) else "")
        return row
    if names != m.path_names or coords != m.coordinate_names:
        row.update(status="mismatch", note="path or coordinate names differ from OpenSim's")
        return row
    ok = ~bad
    dep = np.zeros(len(coords), bool)   # dependents of enforced couplers: OpenSim's projectU tolerance
    for cp in m.couplers:
        if cp.enforced:
            dep[m.coordinate_index(cp.dependent)] = True
    row["constraints_not_evaluated"] = [u.kind for u in m.unsupported
                                        if u.affects_kinematics and u.element.startswith("/constraintset")]
    if ok.any() and dep.any():
        # OpenSim's coupling vector of a dependent coordinate has u_dep ≈ (s·f')² after a cancellation:
        # its moment arm (exactly r_indep / (s·f') for one coupler) carries rounding noise ≈ 1e-16/(s·f')²
        slope = np.ones((len(Q), len(coords)))
        for cp in m.couplers:
            if cp.enforced and len(cp.independent) == 1:
                q = Q[:, m.coordinate_index(cp.independent[0])]
                slope[:, m.coordinate_index(cp.dependent)] = np.abs(cp.scale_factor * cp.function.derivative(q))
        a, b = MA[:, ok][:, :, dep], MA0[:, ok][:, :, dep]
        tol = np.maximum(1e-4, 1e-15 / np.maximum(slope[:, dep], 1e-300) ** 2)[:, None, :]
        rel = np.abs(a - b) / np.maximum(1.0, np.abs(b)) / tol
        row["dMA_dependent_rel"] = float(np.nanmax(rel)) * 1e-4 if np.isfinite(rel).any() else float("nan")
    if ok.any():
        dL = np.abs(L[:, ok] - L0[:, ok])
        dM = np.abs(MA[:, ok][:, :, ~dep] - MA0[:, ok][:, :, ~dep])
        row["dL"] = float(np.nanmax(dL)) if np.isfinite(dL).any() else float("nan")
        row["dMA"] = float(np.nanmax(dM)) if np.isfinite(dM).any() else float("nan")
        both_nan = np.isnan(L[:, ok]) & np.isnan(L0[:, ok])
        row["nan_mismatch"] = int((np.isnan(L[:, ok]) != np.isnan(L0[:, ok])).sum() - 0 * both_nan.sum())
        if np.isnan(MA0[:, ok]).all() and np.isfinite(MA[:, ok]).any():
            row["status"] = "opensim-nan"
            row["note"] = ("OpenSim's computeMomentArm is NaN throughout (once a path had coincident points its "
                           "solver's body forces stay NaN); lengths compared")
        worst = np.nanargmax(np.nanmax(dM, axis=(0, 2))) if np.isfinite(dM).any() else 0
        row["worst_ma_path"] = names[int(np.nonzero(ok)[0][worst])]
    return row


def _reason(m, j) -> str:
    try:
        m._path_evaluator().check("raise")
    except OsimliteError as exc:
        return str(exc).split("cannot be evaluated: ")[-1]
    return "?"


def categorise(row, tol_l, tol_ma) -> str:
    if "status" in row:
        if row["status"] == "opensim-nan" and not row["dL"] <= tol_l:
            return "mismatch"
        return row["status"]
    if row["dL"] is not None and (not row["dL"] <= tol_l or not row["dMA"] <= tol_ma or row.get("nan_mismatch")
                                  or not row.get("dMA_dependent_rel", 0.0) <= 1e-4):
        return "constraint-not-evaluated" if row.get("constraints_not_evaluated") else "mismatch"
    return "unsupported" if row["unsupported"] else "ok"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("inputs", nargs="+", type=Path)
    ap.add_argument("--poses", type=int, default=5)
    ap.add_argument("--timeout", type=float, default=600)
    ap.add_argument("--tol-length", type=float, default=1e-9)
    ap.add_argument("--tol-ma", type=float, default=1e-6)
    ap.add_argument("--markdown", type=Path)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    files = []
    for p in args.inputs:
        files += sorted(p.rglob("*.osim")) if p.is_dir() else [p]
    rows = []
    for f in files:
        if b"<GeometryPath" not in f.read_bytes():
            continue
        row = sweep_one(f, args.poses, args.timeout)
        row["category"] = categorise(row, args.tol_length, args.tol_ma)
        rows.append(row)
        def fmt(v):
            return "-" if v is None else f"{v:.1e}"
        print(f"{row['category']:14s} {row['paths']:4d} paths {row['wrapped']:3d} wrapped {row['unsupported']:3d} unsup "
              f"dL {fmt(row['dL']):>8} dMA {fmt(row['dMA']):>8} dep {fmt(row.get('dMA_dependent_rel')):>8}  {f}"
              + (f"  [{row.get('note', '')}]" if row.get("note") else ""), flush=True)
    lines = ["| model | paths | wrapped | not evaluated | worst length diff (m) | worst moment-arm diff | "
             "dependent coords (rel) | category |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        fmt = (lambda v: "" if v is None else f"{v:.1e}")
        lines.append(f"| {r['file']} | {r['paths']} | {r['wrapped']} | {r['unsupported']} | {fmt(r['dL'])} | "
                     f"{fmt(r['dMA'])} | {fmt(r.get('dMA_dependent_rel'))} | {r['category']} |")
    counts = {}
    for r in rows:
        counts[r["category"]] = counts.get(r["category"], 0) + 1
    print("\n" + "\n".join(lines) + "\n\n" + ", ".join(f"{k}: {v}" for k, v in sorted(counts.items())))
    if args.markdown:
        args.markdown.write_text("\n".join(lines) + "\n")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0 if not counts.get("mismatch") else 1


if __name__ == "__main__":
    sys.exit(main())
