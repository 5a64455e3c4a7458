"""Sweep a folder of OpenSim models: does OpenSim load it, does osimlite read it, does osimlite's
forward kinematics match OpenSim's, what does the validator say, does ``Model.save`` round-trip it.

Usage (from the repository root)::

    python benchmarks/sweep_models.py FOLDER [FOLDER|FILE ...] [--poses 5] [--timeout 120]
        [--markdown results.md] [--json results.json]

For each ``.osim`` file (folders are searched recursively):

* **OpenSim** (only if ``import opensim`` works; otherwise the column says ``n/a``): in a
  subprocess with a timeout (a failed load can crash or hang the interpreter) the model is loaded,
  ``initSystem()`` is called, and at the default pose plus ``--poses`` random poses (uniform within
  each coordinate's range, clipped to ±π; locked coordinates are unlocked, constraints are not
  enforced) every body's transform in ground and every marker's location in ground are recorded.
* **osimlite**: ``osimlite.read_model``; an osimlite error (ReadError/ModelError) is a refusal and
  its message is recorded; any other exception is a crash (a bug) and is reported as such.
* **FK error**: the largest difference (m, and unitless for rotation-matrix entries) between
  osimlite's and OpenSim's body origins, body rotations and marker positions at those poses.
* **validator**: the verdict of ``python -m osimlite.validate FILE --format json`` (run in-process):
  ``ok``, ``warn`` or ``error``, with the rule codes that fired.
* **round trip**: ``Model.save`` of the unmodified model: ``same bytes`` or the number of changed lines.

The table goes to stdout (and ``--markdown``/``--json`` files if given); it sorts every file into
one category: ``ok`` (FK within ``--tol``, default 1e-9 m), ``fk-mismatch``, ``refused``,
``crash``, ``opensim-fails`` (OpenSim itself cannot load it), ``validator-error`` (OpenSim and
osimlite read it but the validator reports an error).
"""
from __future__ import annotations

import argparse
import contextlib
import difflib
import io
import json
import subprocess
import sys
import tempfile
import textwrap
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from _common import HAVE_OPENSIM  # first: puts this checkout on sys.path before osimlite

import osimlite
from osimlite.errors import OsimliteError

ORACLE = r"""
import json, sys
import numpy as np
import opensim as osim
path, n_poses, seed = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
osim.Logger.setLevelString("error")
m = osim.Model(path)
s = m.initSystem()
cs = m.getCoordinateSet()
names = [cs.get(i).getName() for i in range(cs.getSize())]
default = np.array([cs.get(i).getDefaultValue() for i in range(cs.getSize())])
lo = np.array([max(cs.get(i).getRangeMin(), -np.pi) for i in range(cs.getSize())])
hi = np.array([min(cs.get(i).getRangeMax(), np.pi) for i in range(cs.getSize())])
lo, hi = np.minimum(lo, hi), np.maximum(lo, hi)
rng = np.random.default_rng(seed)
Q = np.vstack([default[None], rng.uniform(lo, hi, size=(n_poses, len(names)))])
bodies = list(m.getBodyList())
ms = m.getMarkerSet()
for i in range(cs.getSize()):  # OpenSim refuses setValue on a locked coordinate
    cs.get(i).setLocked(s, False)
P, B, R = [], [], []
for q in Q:
    for i in range(cs.getSize()):
        cs.get(i).setValue(s, float(q[i]), False)
    m.realizePosition(s)
    P.append([[ms.get(k).getLocationInGround(s).get(j) for j in range(3)] for k in range(ms.getSize())])
    Tb = [b.getTransformInGround(s) for b in bodies]
    B.append([[t.p().get(j) for j in range(3)] for t in Tb])
    R.append([[[t.R().get(a, b) for b in range(3)] for a in range(3)] for t in Tb])
print(json.dumps({"names": names, "Q": Q.tolist(), "bodies": [b.getName() for b in bodies],
                  "markers": [ms.get(k).getName() for k in range(ms.getSize())], "P": P, "B": B, "R": R}))
"""


@dataclass
class Row:
    """One model file's outcome."""
    file: str
    opensim: str = "n/a"          # "yes", "no: <reason>", "timeout", "n/a" (OpenSim not installed)
    osimlite: str = ""            # "yes", "refused", "crash"
    fk_error: float | None = None  # max |Δ| over body origins, rotations and markers (m / unitless)
    validator: str = ""           # "ok", "warn", "error" (+ rule codes)
    roundtrip: str = ""           # "same bytes", "N lines differ", "fails: ..."
    message: str = ""             # refusal / crash / OpenSim failure / FK mismatch detail
    category: str = ""
    seconds: float = 0.0
    rules: list[str] = field(default_factory=list)


def run_oracle(path: Path, n_poses: int, seed: int, timeout: float) -> tuple[dict | None, str]:
    """OpenSim's FK at the default + random poses, or (None, reason)."""
    if not HAVE_OPENSIM:
        return None, "n/a"
    try:
        proc = subprocess.run([sys.executable, "-c", ORACLE, str(path), str(n_poses), str(seed)],
                              cwd=path.parent, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return None, f"timeout after {timeout:g} s"
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
    if proc.returncode != 0 or not lines:
        text = (proc.stderr + proc.stdout).strip().splitlines()
        why = next((ln for ln in reversed(text) if ln.strip()), f"exit status {proc.returncode}")
        for ln in text:  # OpenSim's own exception text is the most useful line
            if "Exception" in ln or "Error" in ln or "error" in ln:
                why = ln
                break
        return None, f"no: {why.strip()[:300]}"
    return json.loads(lines[-1]), "yes"


def fk_error(model, ref: dict) -> tuple[float, str]:
    """Largest |osimlite - OpenSim| over body origins (m), rotation entries and markers (m)."""
    if ref["names"] != model.coordinate_names:
        missing = sorted(set(ref["names"]) ^ set(model.coordinate_names))
        if missing:
            return float("inf"), f"coordinates differ: {missing[:6]}"
    # same order as OpenSim's CoordinateSet (names may repeat across joints): position by position
    order = list(range(model.n_coordinates)) if ref["names"] == model.coordinate_names else \
        [model.coordinate_index(n) for n in ref["names"]]
    Q = np.zeros((len(ref["Q"]), model.n_coordinates))
    Q[:, order] = np.array(ref["Q"]).reshape(len(ref["Q"]), -1)
    X = model.body_transforms(Q)
    worst, where = 0.0, ""
    names = model.body_names
    for k, b in enumerate(ref["bodies"]):
        if b not in names:
            return float("inf"), f"body {b!r} missing in osimlite"
        i = names.index(b)
        e_p = float(np.max(np.abs(X[:, i, :3, 3] - np.array(ref["B"])[:, k])))
        e_r = float(np.max(np.abs(X[:, i, :3, :3] - np.array(ref["R"])[:, k])))
        if max(e_p, e_r) > worst:
            worst, where = max(e_p, e_r), f"body {b}"
    if ref["markers"]:
        if ref["markers"] != model.marker_names:
            return float("inf"), "marker names/order differ"
        P = model.marker_positions(Q)
        e = np.abs(P - np.array(ref["P"])).max(axis=(0, 2))
        if e.max() > worst:
            worst, where = float(e.max()), f"marker {ref['markers'][int(e.argmax())]}"
    return worst, where


def validate(path: Path) -> tuple[str, list[str], str]:
    """The validator's verdict (as ``python -m osimlite.validate PATH --format json`` would give)."""
    from osimlite.validate.__main__ import main
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = main([str(path), "--format", "json", "--no-config"])
    if status == 2:
        return "could not run", [], err.getvalue().strip()[:300]
    findings = json.loads(out.getvalue())
    rules = sorted({f["rule"] for f in findings if f["severity"] in ("error", "warning")})
    errors = [f for f in findings if f["severity"] == "error"]
    verdict = "error" if errors else ("warn" if any(f["severity"] == "warning" for f in findings) else "ok")
    return verdict, rules, (errors[0]["message"][:300] if errors else "")


def roundtrip(model, path: Path) -> str:
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / path.name
        model.save(out)
        a, b = path.read_bytes(), out.read_bytes()
        if a == b:
            return "same bytes"
        diff = [ln for ln in difflib.unified_diff(a.decode("utf-8", "replace").splitlines(),
                                                  b.decode("utf-8", "replace").splitlines(), lineterm="", n=0)
                if ln[:1] in "+-" and not ln.startswith(("+++", "---"))]
        return f"{len(diff)} lines differ"


def sweep_one(path: Path, root: Path, n_poses: int, seed: int, timeout: float, tol: float) -> Row:
    t0 = time.perf_counter()
    row = Row(file=str(path.relative_to(root)) if path.is_relative_to(root) else str(path))
    ref, row.opensim = run_oracle(path, n_poses, seed, timeout)
    model = None
    try:
        model = osimlite.read_model(path)
        row.osimlite = "yes"
    except OsimliteError as exc:
        row.osimlite, row.message = "refused", str(exc).splitlines()[0][:300]
    except Exception as exc:  # a bug in osimlite
        row.osimlite, row.message = "crash", f"{type(exc).__name__}: {exc}"[:300]
    try:
        row.validator, row.rules, vmsg = validate(path)
    except Exception as exc:
        row.validator, vmsg = "crash", f"{type(exc).__name__}: {exc}"[:300]
    if model is not None:
        try:
            row.roundtrip = roundtrip(model, path)
        except Exception as exc:
            row.roundtrip = f"fails: {type(exc).__name__}: {exc}"[:200]
        if ref is not None:
            try:
                row.fk_error, where = fk_error(model, ref)
                if row.fk_error > tol:
                    row.message = f"worst at {where}"
            except Exception as exc:
                row.fk_error, row.message = float("inf"), f"FK crash: {type(exc).__name__}: {exc}"[:300]
    if row.opensim.startswith("no") or row.opensim.startswith("timeout"):
        row.category = "opensim-fails"
        row.message = row.message or row.opensim
    elif row.osimlite == "crash":
        row.category = "crash"
    elif row.osimlite == "refused":
        row.category = "refused"
    elif row.fk_error is not None and not row.fk_error <= tol:
        row.category = "fk-mismatch"
    elif row.validator in ("error", "crash", "could not run"):
        row.category = "validator-error"
        row.message = row.message or vmsg
    else:
        row.category = "ok"
    row.seconds = time.perf_counter() - t0
    return row


def markdown(rows: list[Row]) -> str:
    out = ["| file | OpenSim loads | osimlite reads | max FK error | validator | round trip | category | message |",
           "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        fk = "" if r.fk_error is None else f"{r.fk_error:.1e}"
        v = r.validator + (f" ({', '.join(r.rules)})" if r.rules else "")
        op = r.opensim if len(r.opensim) < 40 else r.opensim[:37] + "..."
        msg = r.message.replace("|", "\\|")
        out.append(f"| {r.file} | {op.replace('|', '/')} | {r.osimlite} | {fk} | {v} | {r.roundtrip} | {r.category} | {msg} |")
    counts: dict[str, int] = {}
    for r in rows:
        counts[r.category] = counts.get(r.category, 0) + 1
    out += ["", "| category | files |", "|---|---|"] + [f"| {k} | {v} |" for k, v in sorted(counts.items())]
    return "\n".join(out) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=textwrap.dedent(__doc__).split("\n\n")[0])
    p.add_argument("paths", nargs="+", help=".osim files or folders (searched recursively)")
    p.add_argument("--poses", type=int, default=5, help="random poses besides the default (default 5)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--timeout", type=float, default=120, help="seconds allowed for OpenSim per file")
    p.add_argument("--tol", type=float, default=1e-9, help="FK tolerance (m), default 1e-9")
    p.add_argument("--markdown", help="also write the table to this file")
    p.add_argument("--json", help="also write the rows as JSON to this file")
    args = p.parse_args(argv)
    files: list[tuple[Path, Path]] = []
    for a in map(Path, args.paths):
        if a.is_dir():
            files += [(f, a) for f in sorted(a.rglob("*.osim"))]
        elif a.is_file():
            files.append((a, a.parent))
        else:
            p.error(f"{a}: not found")
    if not HAVE_OPENSIM:
        print("note: OpenSim is not installed; only osimlite's reading, validator and round trip are checked",
              file=sys.stderr)
    rows = []
    for i, (f, root) in enumerate(files):
        row = sweep_one(f, root, args.poses, args.seed, args.timeout, args.tol)
        rows.append(row)
        fk = "" if row.fk_error is None else f" fk={row.fk_error:.1e}"
        print(f"[{i + 1}/{len(files)}] {row.category:15s} {row.file}{fk} {row.message[:120]}", file=sys.stderr,
              flush=True)
    table = markdown(rows)
    sys.stdout.write(table)
    if args.markdown:
        Path(args.markdown).write_text(table)
    if args.json:
        Path(args.json).write_text(json.dumps([asdict(r) for r in rows], indent=1,
                                              default=lambda x: None))
    return 0


if __name__ == "__main__":
    sys.exit(main())
