"""Sweep a model collection through ``Model::scale``: osimlite's :func:`osimlite.scale_model`
against OpenSim 4.6's ``Model.scale`` on every ``.osim`` file OpenSim loads.

Usage (from the repository root)::

    python benchmarks/sweep_scale.py FOLDER [FOLDER|FILE ...] [--poses 3] [--timeout 300]
        [--seed 0] [--json results.json] [--markdown results.md]

For each ``.osim`` file (folders searched recursively), with a seed drawn from the file's path:

* **factors**: per body, non-uniform factors uniform in [0.8, 1.25]; the base body of the parent
  frame of a translational CoordinateCouplerConstraint's dependent coordinate's joint gets one
  uniform factor (OpenSim throws "Non-uniform scaling of CoordinateCoupler constraints not
  implemented" otherwise). ``preserve_mass_distribution`` and the subject mass (−1, or 1.1 × the
  model's total mass) cycle through the four combinations from file to file.
* **osimlite**: ``osimlite.scale_model(model, factors, preserve, mass)``, its document written to a
  temporary file next to the model (contact meshes must sit beside the file OpenSim loads).
* **OpenSim** (subprocess with a timeout): ``initSystem``, ``applyDefaultConfiguration`` (the
  pre-scale pose ``Model::scale`` measures at), ``model.scale(state, scaleSet, preserve, mass)``,
  ``printToXML``; then, on its scaled model in memory and on osimlite's written file loaded anew:
  the default pose (``initSystem``) and ``--poses`` random poses (uniform in each coordinate's
  range clipped to ±π, constraints not enforced), every body's transform and marker in ground,
  and at the default pose the length of every GeometryPath.
* **compared**: body masses (relative), mass centres (m), inertias (kg m²), offset-frame
  translations (m), marker locations in their frames (m) — osimlite's scaled model against
  OpenSim's printed file read back; body transforms and markers in ground at the poses (``fk``;
  m / rotation entries) and path lengths at the default pose (``paths``, m; paths osimlite cannot
  evaluate are skipped and counted) — osimlite's model at OpenSim's poses against OpenSim's model
  in memory; the same, computed by OpenSim on osimlite's written file (``os_fk`` at the random
  poses, ``os_paths``: every path, wrapping included); every ``optimal_fiber_length``,
  ``tendon_slack_length``, ``resting_length``, ``slack_length`` read from both files
  (``lengths``, relative; forces whose path osimlite cannot evaluate are skipped); the default
  poses (``pose_q``: OpenSim's assembled ones before and after scaling against osimlite's
  ``default_pose``) and, when they differ, ``pose_lengths``: OpenSim's scaled length properties
  against the original values × osimlite's path-length ratio at OpenSim's own poses.

Categories: ``ok`` (every difference ≤ ``--tol``, 1e-9; OpenSim's measurements of osimlite's
written file, ``os_fk``/``os_paths``, of a Version < 30505 document ≤ ``--legacy-tol``, 5e-6 m:
osimlite writes such files back in their own format, whose joint offsets OpenSim and osimlite
round to 6 significant digits when reading them — the returned model holds them as OpenSim
holds them in memory, and is compared at 1e-9), ``ok-assembly`` (only the length properties
differ, by ≤ 1e-6, and only by the pose: OpenSim's assembler stops short of the optimum of its
own problem, ``pose_q`` > 1e-9, while ``pose_lengths`` ≤ 1e-9), ``assembly-pose`` (the same with
a difference over 1e-6: a flat assembly objective, or OpenSim's assembly failing and relaxing),
``mismatch`` (the quantities over the tolerance are named), ``osimlite-refuses`` (a clear
osimlite error), ``crash`` (any other osimlite exception: a bug), ``output-rejected`` (OpenSim
cannot load osimlite's file), ``opensim-fails`` (OpenSim cannot load the input),
``opensim-scale-fails`` (OpenSim's ``Model.scale`` throws; osimlite's verdict is in the
message), ``timeout``.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import textwrap
import time
import warnings
import zlib
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from _common import HAVE_OPENSIM  # first: puts this checkout on sys.path before osimlite

import osimlite
from osimlite.errors import OsimliteError
from osimlite.model.model import TRANSLATIONAL
from osimlite.xmlsafe import parse_xml_bytes
from osimlite.scale.scaler import evaluable_path_lengths, frame_bases

QUANTITIES = ("mass", "com", "inertia", "frames", "markers", "fk", "paths", "lengths", "os_fk", "os_paths", "pose_lengths")
LENGTH_TAGS = ("optimal_fiber_length", "tendon_slack_length", "resting_length", "slack_length")
COMBOS = ((False, False), (True, True), (False, True), (True, False))   # (preserve, subject mass)

ORACLE = r"""
import json, sys
import numpy as np
import opensim as osim
src, job, out, ours = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4]
job = json.load(open(job))
osim.Logger.setLevelString("error")
m = osim.Model(src)
s = m.initSystem()
cs = m.getCoordinateSet()
m.applyDefaultConfiguration(s)   # what Model::scale measures the pre-scale path lengths at
q_before = {cs.get(i).getName(): cs.get(i).getValue(s) for i in range(cs.getSize())}
ss = osim.ScaleSet()
for n, f in job["factors"]:
    sc = osim.Scale(); sc.setSegmentName(n); sc.setScaleFactors(osim.Vec3(*f)); sc.setApply(True)
    ss.cloneAndAppend(sc)
try:
    m.scale(s, ss, bool(job["preserve"]), float(job["mass"]))
except Exception as exc:
    print(json.dumps({"scale_error": str(exc).strip().splitlines()[-1][:300] if str(exc).strip() else repr(exc)}))
    sys.exit(0)
m.printToXML(out)


def measure(m, Q=None, names=None):
    # default pose (initSystem), then FK at Q (columns named by names), paths at the default
    s = m.initSystem()
    cs = m.getCoordinateSet()
    nc = cs.getSize()
    here = [cs.get(i).getName() for i in range(nc)]
    q0 = np.array([cs.get(i).getValue(s) for i in range(nc)])
    if Q is None:
        lo = np.array([max(cs.get(i).getRangeMin(), -np.pi) for i in range(nc)])
        hi = np.array([min(cs.get(i).getRangeMax(), np.pi) for i in range(nc)])
        lo, hi = np.minimum(lo, hi), np.maximum(lo, hi)
        rng = np.random.default_rng(job["seed"])
        Q = np.vstack([q0[None], rng.uniform(lo, hi, size=(job["poses"], nc))])
        names = here
    else:
        Q = np.array(Q) if here == names else np.array(Q)[:, [names.index(n) for n in here]]   # names may repeat
        Q[0] = q0
    m.realizeVelocity(s)
    paths = {}
    for c in m.getComponentsList():
        gp = osim.GeometryPath.safeDownCast(c)
        if gp is not None:
            try:
                paths[gp.getOwner().getName()] = gp.getLength(s)
            except Exception:
                pass
    bodies = list(m.getBodyList())
    ms = m.getMarkerSet()
    for i in range(nc):
        cs.get(i).setLocked(s, False)
    P, B, R = [], [], []
    for q in Q:
        for i in range(nc):
            cs.get(i).setValue(s, float(q[i]), False)
        m.realizePosition(s)
        P.append([[ms.get(k).getLocationInGround(s).get(j) for j in range(3)] for k in range(ms.getSize())])
        Tb = [b.getTransformInGround(s) for b in bodies]
        B.append([[t.p().get(j) for j in range(3)] for t in Tb])
        R.append([[[t.R().get(a, b) for b in range(3)] for a in range(3)] for t in Tb])
    return {"names": here, "Q": Q.tolist(), "bodies": [b.getName() for b in bodies],
            "markers": [ms.get(k).getName() for k in range(ms.getSize())], "P": P, "B": B, "R": R,
            "paths": paths, "total": m.getTotalMass(s)}


res = measure(m)
res["q_before"] = q_before
try:   # OpenSim on osimlite's scaled file, at the same poses
    res["ours"] = measure(osim.Model(ours), res["Q"], res["names"])
except Exception as exc:
    res["ours_error"] = (str(exc).strip().splitlines() or [repr(exc)])[-1][:300]
print(json.dumps(res))
"""


@dataclass
class Row:
    """One model file's outcome: the worst difference per quantity (None: nothing to compare)."""
    file: str
    version: int = 0
    preserve: bool = False
    mass: float = -1.0
    worst: dict = field(default_factory=dict)
    where: dict = field(default_factory=dict)
    skipped_paths: int = 0
    compared_paths: int = 0
    category: str = ""
    message: str = ""
    seconds: float = 0.0


def draw_factors(model, seed: int) -> dict[str, np.ndarray]:
    """Body name → (3,) factors: non-uniform in [0.8, 1.25], uniform where OpenSim requires it."""
    rng = np.random.default_rng(seed)
    factors = {b.name: rng.uniform(0.8, 1.25, 3) for b in model.bodies}
    base = frame_bases(model)
    for c in model.couplers:
        try:
            co = model.coordinate(c.dependent)
        except OsimliteError:
            continue
        if co.motion_type == TRANSLATIONAL:
            b = base[model.joint(co.joint).parent_frame]
            if b in factors:
                factors[b] = np.full(3, factors[b][0])
    return factors


def run_oracle(path: Path, job: dict, out: Path, ours: Path, timeout: float) -> tuple[dict | None, str]:
    with tempfile.NamedTemporaryFile("w", suffix=".json", delete=False) as fh:
        json.dump(job, fh)
    try:
        proc = subprocess.run([sys.executable, "-c", ORACLE, str(path.resolve()), fh.name, str(out.resolve()), str(ours.resolve())], cwd=path.parent,
                              capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return None, "timeout"
    finally:
        Path(fh.name).unlink(missing_ok=True)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
    if proc.returncode != 0 or not lines:
        text = (proc.stderr + proc.stdout).strip().splitlines()
        why = next((ln for ln in reversed(text) if ln.strip()), f"exit status {proc.returncode}")
        for ln in text:
            if "Exception" in ln or "Error" in ln or "error" in ln:
                why = ln
                break
        return None, f"no: {why.strip()[:300]}"
    return json.loads(lines[-1]), "yes"


def length_properties(path) -> dict[tuple[str, str], float]:
    """(force name, property) → value of every muscle/ligament length property in the file."""
    data = Path(path).read_bytes()
    try:   # osimlite's parser ("::" element names)
        root = parse_xml_bytes(data, path).getroot()
    except OsimliteError:   # a file declared UTF-8 holding Latin-1 bytes (OpenSim reads it)
        root = parse_xml_bytes(data.decode("latin-1").encode("utf-8"), path).getroot()
    out = {}
    for el in root.iter(*LENGTH_TAGS):
        owner = el.getparent()
        try:
            out[(owner.get("name") or owner.tag, el.tag)] = float((el.text or "").strip())
        except ValueError:
            pass
    return out


def _worst(row: Row, key: str, value: float, where: str) -> None:
    if key not in row.worst or not value <= row.worst[key]:   # NaN counts as worst
        row.worst[key] = float(value)
        row.where[key] = where


def kinematics(row: Row, ours, ref: dict, fk: str, paths: str) -> set[str]:
    """Body transforms and markers in ground at OpenSim's poses (quantity ``fk``) and path lengths
    at its default pose (``paths``) of an osimlite model against OpenSim's scaled model in memory.
    Returns the names of the paths osimlite cannot evaluate."""
    # FK against OpenSim's scaled model in memory
    names = ours.coordinate_names
    if sorted(ref["names"]) != sorted(names):
        _worst(row, fk, float("inf"), "coordinates differ")
        return set()
    order = list(range(len(names))) if ref["names"] == names else [ours.coordinate_index(n) for n in ref["names"]]
    Q = np.zeros((len(ref["Q"]), len(names)))
    Q[:, order] = np.array(ref["Q"]).reshape(len(ref["Q"]), -1)
    X = ours.body_transforms(Q)
    bn = ours.body_names
    B, Rr = np.array(ref["B"]), np.array(ref["R"])
    for k, b in enumerate(ref["bodies"]):
        if b not in bn:
            _worst(row, fk, float("inf"), f"body {b} missing in osimlite's")
            continue
        i = bn.index(b)
        e = max(float(np.max(np.abs(X[:, i, :3, 3] - B[:, k]))), float(np.max(np.abs(X[:, i, :3, :3] - Rr[:, k]))))
        _worst(row, fk, e, f"body {b}")
    if ref["markers"]:
        if ref["markers"] == ours.marker_names:
            P = ours.marker_positions(Q)
            e = np.abs(P - np.array(ref["P"])).max(axis=(0, 2))
            _worst(row, fk, float(e.max()), f"marker {ref['markers'][int(e.argmax())]}")
        else:
            _worst(row, fk, float("inf"), "marker names/order differ")
    # path lengths at OpenSim's default pose, and the length properties of those paths' forces
    skip: set[str] = set()
    if ours.path_names:
        lengths, bad = evaluable_path_lengths(ours, Q[0])
        skip = set(bad)
        if paths == "paths":
            row.skipped_paths = len(bad)
        for n, l in lengths.items():
            if n in ref["paths"]:
                row.compared_paths += paths == "paths"
                _worst(row, paths, abs(l - ref["paths"][n]), n)
    return skip


def pose_check(row: Row, model, ours, ref: dict, src: Path, theirs_file: Path) -> None:
    """OpenSim's default pose is assembled (``Model::assemble``: the non-dependent coordinates'
    defaults as goals, to ``assembly_accuracy``), osimlite's is exact (``default_pose``); with
    coupler constraints whose dependent defaults do not satisfy them, OpenSim's pose moves the
    independent coordinates by up to ~1e-5 rad. ``pose_q``: that difference (rad or m);
    ``pose_lengths``: OpenSim's scaled length properties against the original values × osimlite's
    path-length ratio taken at OpenSim's own poses before and after scaling (relative)."""
    from osimlite.scale.scaler import default_pose
    names = model.coordinate_names
    qb = np.array([ref["q_before"].get(n, np.nan) for n in names])
    if not names:
        return
    idx = [ref["names"].index(n) for n in names]
    qa = np.array(ref["Q"][0])[idx]
    eb, ea = float(np.nanmax(np.abs(qb - default_pose(model)))), float(np.nanmax(np.abs(qa - default_pose(ours))))
    row.worst["pose_q"] = max(eb, ea)
    row.where["pose_q"] = "default pose before scaling" if eb >= ea else "default pose after scaling"
    if not row.worst["pose_q"] > 1e-12 or not model.path_names:
        return
    before, _ = evaluable_path_lengths(model, qb)
    after, _ = evaluable_path_lengths(ours, qa)
    orig, theirs = length_properties(src), length_properties(theirs_file)
    for key, v in theirs.items():
        n = key[0]
        if n in before and n in after and key in orig and before[n] > 0:
            w = orig[key] * (after[n] / before[n])
            _worst(row, "pose_lengths", abs(w - v) / max(abs(v), 1e-300), f"{n}.{key[1]}")


def compare(row: Row, ours, theirs, ref: dict, ours_file: Path, theirs_file: Path) -> None:
    """Fill ``row.worst``/``row.where`` with the largest differences per quantity."""
    tb = {b.name: b for b in theirs.bodies}
    for b in ours.bodies:
        q = tb.get(b.name)
        if q is None:
            _worst(row, "mass", float("inf"), f"body {b.name} missing in OpenSim's")
            continue
        _worst(row, "mass", abs(b.mass - q.mass) / max(abs(q.mass), 1e-12), b.name)
        _worst(row, "com", float(np.max(np.abs(b.mass_center - q.mass_center))), b.name)
        _worst(row, "inertia", float(np.max(np.abs(b.inertia - q.inertia))), b.name)
    for k, f in theirs.frames.items():
        g = ours.frames.get(k)
        if g is None:
            continue   # 3.x files written back as 3.x: frames OpenSim's converter names differently
        _worst(row, "frames", float(np.max(np.abs(g.translation - f.translation))), k)
    tm = {m.name: m for m in theirs.markers}
    for m in ours.markers:
        q = tm.get(m.name)
        if q is None:
            _worst(row, "markers", float("inf"), f"marker {m.name} missing in OpenSim's")
            continue
        _worst(row, "markers", float(np.max(np.abs(m.location - q.location))), m.name)
    skip = kinematics(row, ours, ref, "fk", "paths")
    a, b = length_properties(ours_file), length_properties(theirs_file)
    for key, v in b.items():
        if key[0] in skip:
            continue
        if key not in a:
            _worst(row, "lengths", float("inf"), f"{key[0]}.{key[1]} missing in osimlite's")
            continue
        _worst(row, "lengths", abs(a[key] - v) / max(abs(v), 1e-300), f"{key[0]}.{key[1]}")


def compare_opensim_on_ours(row: Row, ref: dict) -> None:
    """OpenSim's FK at the random poses and path lengths at the default pose (all paths, wrapping
    included) of osimlite's scaled file against those of its own scaled model."""
    o = ref["ours"]
    # the random poses only: each default pose is OpenSim's assembly of that file, compared
    # through pose_q (and on models whose assembly fails, e.g. CoupledCoordinatesMPPsMomentArmTest,
    # OpenSim relaxes the constraints and lands anywhere)
    B, Rr, P = np.array(ref["B"])[1:], np.array(ref["R"])[1:], np.array(ref["P"])[1:]
    ob, oR, oP = np.array(o["B"])[1:], np.array(o["R"])[1:], np.array(o["P"])[1:]
    idx = {b: k for k, b in enumerate(o["bodies"])}
    for k, b in enumerate(ref["bodies"]):
        j = idx.get(b)
        if j is None:
            _worst(row, "os_fk", float("inf"), f"body {b} missing")
            continue
        e = max(float(np.max(np.abs(ob[:, j] - B[:, k]))), float(np.max(np.abs(oR[:, j] - Rr[:, k]))))
        _worst(row, "os_fk", e, f"body {b}")
    if ref["markers"]:
        if o["markers"] == ref["markers"]:
            e = np.abs(oP - P).max(axis=(0, 2))
            _worst(row, "os_fk", float(e.max()), f"marker {ref['markers'][int(e.argmax())]}")
        else:
            _worst(row, "os_fk", float("inf"), "marker names/order differ")
    for n, v in ref["paths"].items():
        if n not in o["paths"]:
            _worst(row, "os_paths", float("inf"), f"{n} missing")
        else:
            _worst(row, "os_paths", abs(o["paths"][n] - v), n)


def sweep_one(path: Path, root: Path, i: int, args) -> Row:
    t0 = time.perf_counter()
    rel = str(path.relative_to(root.parent)) if path.is_relative_to(root.parent) else str(path)
    row = Row(file=rel)
    seed = (zlib.crc32(rel.encode()) + args.seed) % 2**32
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model = osimlite.read_model(path)
    except Exception as exc:
        row.category, row.message = "crash" if not isinstance(exc, OsimliteError) else "osimlite-refuses", \
            f"read: {type(exc).__name__}: {exc}"[:300]
        row.seconds = time.perf_counter() - t0
        return row
    row.version = int(model.version)
    row.preserve, use_mass = COMBOS[i % len(COMBOS)]
    factors = draw_factors(model, seed)
    total0 = float(sum(b.mass for b in model.bodies))
    row.mass = 1.1 * total0 if use_mass and total0 > 0 else -1.0
    job = {"factors": [(k, v.tolist()) for k, v in factors.items()], "preserve": row.preserve, "mass": row.mass,
           "seed": seed, "poses": args.poses}
    # next to the model (contact meshes must sit beside the file OpenSim loads); removed afterwards
    tag = f".sweep_scale_{os.getpid()}"
    theirs_file, ours_file = path.parent / f"{tag}_opensim.osim", path.parent / f"{tag}_osimlite.osim"
    try:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                ours = osimlite.scale_model(model, factors, row.preserve, row.mass).model
            ours_file.write_bytes(ours.document.data)
            ours_err = ""
        except OsimliteError as exc:
            ours, ours_err = None, f"osimlite refuses: {str(exc).splitlines()[0][:250]}"
        except Exception as exc:
            ours, ours_err = None, f"osimlite crash: {type(exc).__name__}: {exc}"[:300]
        ref, status = run_oracle(path, job, theirs_file, ours_file, args.timeout)
        if ref is None:
            row.category = "timeout" if status == "timeout" else "opensim-fails"
            row.message = status if status != "timeout" else f"OpenSim over {args.timeout:g} s"
        elif "scale_error" in ref:
            row.category = "opensim-scale-fails"
            row.message = f"OpenSim: {ref['scale_error']}; {ours_err or 'osimlite scales it'}"
        elif ours is None:
            row.category = "crash" if "crash" in ours_err else "osimlite-refuses"
            row.message = ours_err
        else:
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    theirs = osimlite.read_model(theirs_file)
                    compare(row, ours, theirs, ref, ours_file, theirs_file)
                    pose_check(row, model, ours, ref, path, theirs_file)
                if "ours" in ref:
                    compare_opensim_on_ours(row, ref)
                # the file as written: a 3.x/2.x document's joint offsets are re-read to 6 digits
                tol_file = args.tol if row.version >= 30505 else args.legacy_tol
                bad = [k for k in QUANTITIES if k in row.worst and not row.worst[k] <= (
                    tol_file if k.startswith("os_") else args.tol)]
                if bad == ["lengths"] and row.worst.get("pose_q", 0) > args.tol \
                        and row.worst.get("pose_lengths", np.inf) <= args.tol:
                    # the lengths differ only by the pose OpenSim measured the paths at (pose_q): its
                    # default pose is assembled; at OpenSim's own poses the ratios give its lengths
                    bad = []
                    row.category = "ok-assembly" if row.worst["lengths"] <= 1e-6 else "assembly-pose"
                    if row.category == "assembly-pose":
                        row.message = (f"lengths {row.worst['lengths']:.1e} at {row.where['lengths']}: OpenSim "
                                       f"measures at its assembled default pose ({row.where['pose_q']}, "
                                       f"{row.worst['pose_q']:.1e} from osimlite's)")
                if "ours_error" in ref:
                    row.category = "output-rejected"
                    row.message = f"OpenSim cannot load osimlite's scaled file: {ref['ours_error']}"
                else:
                    row.category = "mismatch" if bad else (row.category or "ok")
                    row.message = "; ".join(f"{k} {row.worst[k]:.1e} at {row.where[k]}" for k in bad)[:400]
            except Exception as exc:
                row.category, row.message = "crash", f"compare: {type(exc).__name__}: {exc}"[:300]
    finally:
        for f in (theirs_file, ours_file):
            f.unlink(missing_ok=True)
    row.seconds = time.perf_counter() - t0
    return row


def _fmt(v) -> str:
    return "" if v is None else f"{v:.1e}"


def markdown(rows: list[Row]) -> str:
    out = ["| file | ver | preserve | mass | " + " | ".join(QUANTITIES) + " | skipped paths | category | message |",
           "|---|---|---|---|" + "---|" * len(QUANTITIES) + "---|---|---|"]
    for r in rows:
        vals = " | ".join(_fmt(r.worst.get(k)) for k in QUANTITIES)
        m = f"{r.mass:.4g}" if r.mass > 0 else "-1"
        out.append(f"| {r.file} | {r.version} | {'y' if r.preserve else 'n'} | {m} | {vals} | {r.skipped_paths} | "
                   f"{r.category} | {r.message.replace('|', '/')} |")
    return "\n".join(out) + "\n\n" + summary(rows)


def summary(rows: list[Row]) -> str:
    counts: dict[str, int] = {}
    for r in rows:
        counts[r.category] = counts.get(r.category, 0) + 1
    out = ["| category | files |", "|---|---|"] + [f"| {k} | {v} |" for k, v in sorted(counts.items())]
    out += ["", "| quantity | worst, 4.x files (≥ 30505) | worst, 3.x/2.x files | files compared |", "|---|---|---|---|"]
    for k in QUANTITIES:
        new = [r.worst[k] for r in rows if k in r.worst and r.version >= 30505 and r.category in ("ok", "mismatch")]
        old = [r.worst[k] for r in rows if k in r.worst and r.version < 30505 and r.category in ("ok", "mismatch")]
        out.append(f"| {k} | {_fmt(max(new)) if new else ''} | {_fmt(max(old)) if old else ''} | {len(new) + len(old)} |")
    sk = sum(r.skipped_paths for r in rows)
    cp = sum(r.compared_paths for r in rows)
    out += ["", f"paths compared: {cp}; skipped (osimlite cannot evaluate them yet): {sk}"]
    return "\n".join(out) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=textwrap.dedent(__doc__).split("\n\n")[0])
    p.add_argument("paths", nargs="+", help=".osim files or folders (searched recursively)")
    p.add_argument("--poses", type=int, default=3, help="random poses besides the default (default 3)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--timeout", type=float, default=300, help="seconds allowed for OpenSim per file")
    p.add_argument("--tol", type=float, default=1e-9)
    p.add_argument("--legacy-tol", type=float, default=5e-6, help="tolerance (m) of OpenSim's FK and path lengths of "
                   "osimlite's written file for Version < 30505 (6-digit joint offsets); default 5e-6")
    p.add_argument("--markdown", help="also write the table to this file")
    p.add_argument("--json", help="also write the rows as JSON to this file")
    args = p.parse_args(argv)
    if not HAVE_OPENSIM:
        print("sweep_scale.py needs OpenSim (import opensim) as the reference", file=sys.stderr)
        return 2
    files: list[tuple[Path, Path]] = []
    for a in map(Path, args.paths):
        if a.is_dir():
            files += [(f, a) for f in sorted(a.rglob("*.osim")) if not f.name.startswith(".sweep_scale_")]
        elif a.is_file():
            files.append((a, a.parent))
        else:
            p.error(f"{a}: not found")
    rows = []
    for i, (f, root) in enumerate(files):
        row = sweep_one(f, root, i, args)
        rows.append(row)
        w = " ".join(f"{k}={row.worst[k]:.0e}" for k in QUANTITIES + ("pose_q",) if k in row.worst)
        print(f"[{i + 1}/{len(files)}] {row.category:19s} {row.file} ({row.seconds:.0f} s) {w} {row.message[:200]}",
              file=sys.stderr, flush=True)
        if args.json:   # rewritten after every file: a long run can be watched and survives a kill
            Path(args.json).write_text(json.dumps([asdict(r) for r in rows], indent=1, default=lambda x: None))
    table = markdown(rows)
    sys.stdout.write(table)
    if args.markdown:
        Path(args.markdown).write_text(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
