"""Run IK for every model × trial of a manifest: in parallel, with a progress bar and a cache.

Each run is ``osimlite.ik.run_ik_setup(setup, model=<model file>, markers=<override>,
write=False)`` — exactly what ``python -m osimlite.ik SETUP --model MODEL`` solves. A
run's cache key is the SHA-256 of the model, setup, marker and coordinate file bytes plus
the osimlite code version (``__version__`` and a hash of the IK sources), so
a rerun computes only the runs whose inputs changed. Cache entries are ``<key>.npz``.

Runs go to local processes, or with ``scheduler=`` to a Dask distributed cluster, one task
per run (:func:`osimlite.parallel.imap_unordered`); results come back through the scheduler
and are cached here, by the process that builds the report.
"""
from __future__ import annotations

import hashlib
import json
import os
import sys
import tempfile
import time
import warnings
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..cli import terminal_shape
from ..parallel import default_jobs, imap_unordered
from .manifest import Manifest

CACHE_FORMAT = 1
# the package sources that decide an IK result (model and file readers, kinematics, solver)
IK_SOURCES = ("ik/problem.py", "ik/result.py", "ik/solver.py", "ik/setup.py", "ik/tool.py", "model/model.py",
              "model/kinematics.py", "model/functions.py", "xmlsafe.py", "formats/osim.py", "formats/trc.py",
              "formats/storage.py", "formats/markers.py", "formats/c3d.py")


@dataclass(frozen=True)
class RunSpec:
    """One IK run: a subject's trial solved with one of its models."""
    subject: str
    trial: str
    condition: str
    model: str                     # model label
    model_path: Path
    setup: Path
    markers: Path | None = None    # marker-file override (None: the setup's marker_file)

    @property
    def id(self) -> tuple[str, str, str]:
        return (self.subject, self.trial, self.model)


@dataclass
class RunResult:
    """The IK output the report needs (SI units: s, rad / m, m)."""
    spec: RunSpec
    key: str
    times: np.ndarray                  # (T,) s
    coordinates: np.ndarray            # (T, nc) rad / m
    coordinate_names: list[str]
    motion_types: np.ndarray           # (nc,) 1 rotational, 2 translational, 3 coupled
    marker_names: list[str]            # markers in use
    marker_errors: np.ndarray          # (T, m) m, 0 where missing (as IKResult)
    observed: np.ndarray               # (T, m) bool: the marker was present in that frame
    seconds: float = 0.0               # IK wall time when computed
    warnings: list[str] = field(default_factory=list)
    cached: bool = False
    error: str | None = None

    @property
    def ok(self) -> bool:
        return self.error is None

    @property
    def marker_error_rms(self) -> np.ndarray:
        """(T,) m; OpenSim's definition (denominator = every marker in use)."""
        return np.sqrt((self.marker_errors ** 2).sum(axis=1) / max(1, len(self.marker_names)))

    @property
    def marker_error_max(self) -> np.ndarray:
        """(T,) m: the largest marker error of each frame."""
        return self.marker_errors.max(axis=1) if self.marker_errors.size else np.zeros(len(self.times))


@dataclass
class RunSet:
    """All runs of a report, with what was computed and what came from the cache."""
    results: dict[tuple[str, str, str], RunResult]
    computed: list[tuple[str, str, str]]
    cached: list[tuple[str, str, str]]
    failed: list[tuple[str, str, str]]
    seconds: float
    jobs: int

    def get(self, subject: str, trial: str, model: str) -> RunResult | None:
        return self.results.get((subject, trial, model))


# ---------------------------------------------------------------------- specs and keys
def run_specs(manifest: Manifest) -> list[RunSpec]:
    """Every (subject, trial, model) to solve; sweep-only models run on the sweep condition."""
    specs = []
    for s in manifest.subjects:
        for t in s.trials:
            for label, path in s.models.items():
                if label in s.sweep_only and t.condition != manifest.sweep_condition:
                    continue
                specs.append(RunSpec(s.id, t.name, t.condition, label, path, t.setup, t.markers))
    return specs


@lru_cache(maxsize=None)
def code_version() -> str:
    """``__version__`` + a short hash of :data:`IK_SOURCES` (so edits to IK invalidate the cache)."""
    from ..version import __version__
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for name in IK_SOURCES:
        p = root / name
        if p.is_file():
            h.update(name.encode())
            h.update(p.read_bytes())
    return f"{__version__}+{h.hexdigest()[:12]}"


@lru_cache(maxsize=None)
def _file_digest(path: str, mtime_ns: int, size: int) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def file_digest(path: Path) -> str:
    """SHA-256 of a file's bytes (memoised per path, mtime and size)."""
    st = os.stat(path)
    return _file_digest(str(path), st.st_mtime_ns, st.st_size)


@dataclass(frozen=True)
class _Inputs:
    trc: Path
    coordinate_file: Path | None
    duration: float


def _setup_inputs(spec: RunSpec) -> _Inputs:
    from ..ik.setup import read_ik_setup
    setup = read_ik_setup(spec.setup)
    trc = spec.markers if spec.markers is not None else setup.resolve_path(setup.marker_file, "marker_file")
    if trc is None:
        from ..errors import ReadError
        raise ReadError("the setup names no marker_file", path=spec.setup)
    coord = None
    if any(t.apply and t.value_type == "from_file" for t in setup.coordinate_tasks):
        coord = setup.resolve_path(setup.coordinate_file, "coordinate_file")
    tr = setup.time_range
    duration = (tr[1] - tr[0]) if tr is not None and np.all(np.isfinite(tr)) else float("inf")
    return _Inputs(Path(trc), coord, duration)


def run_key(spec: RunSpec, inputs: _Inputs) -> str:
    """SHA-256 hex of everything that decides the run's result."""
    h = hashlib.sha256()
    h.update(f"osimlite-report-run/{CACHE_FORMAT}/{code_version()}\n".encode())
    for tag, p in (("model", spec.model_path), ("setup", spec.setup), ("trc", inputs.trc),
                   ("coordinates", inputs.coordinate_file)):
        h.update(f"{tag}:{file_digest(p) if p is not None else '-'}\n".encode())
    return h.hexdigest()


# ---------------------------------------------------------------------- compute (worker side)
def compute_run(spec: RunSpec, trc_path: Path) -> dict:
    """Solve one run (in a worker process); returns plain arrays or ``{'error': ...}``."""
    from ..formats.markers import read_markers
    from ..ik.tool import run_ik_setup
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            t0 = time.perf_counter()
            res = run_ik_setup(spec.setup, model=str(spec.model_path), markers=spec.markers, write=False)
            seconds = time.perf_counter() - t0
            trc = read_markers(trc_path)
        idx = {n: i for i, n in enumerate(trc.marker_names)}
        if all(n in idx for n in res.marker_names):
            obs = trc.positions[res.rows][:, [idx[n] for n in res.marker_names]]
            observed = np.all(np.isfinite(obs), axis=2)
        else:
            observed = res.marker_errors > 0
        msgs = list(dict.fromkeys([*res.warnings, *(str(w.message) for w in caught)]))
        return dict(times=res.times, coordinates=res.coordinates, coordinate_names=list(res.coordinate_names),
                    motion_types=np.asarray(res.motion_types, dtype=int), marker_names=list(res.marker_names),
                    marker_errors=res.marker_errors, observed=observed, seconds=seconds, warnings=msgs,
                    code=code_version())
    except Exception as exc:  # reported per run; the report goes on
        return {"error": f"{type(exc).__name__}: {exc}"}


def _worker_init() -> None:
    warnings.simplefilter("ignore")


def _to_result(spec: RunSpec, key: str, d: dict, cached: bool) -> RunResult:
    if "error" in d:
        z = np.zeros(0)
        return RunResult(spec, key, z, np.zeros((0, 0)), [], np.zeros(0, int), [], np.zeros((0, 0)),
                         np.zeros((0, 0), bool), error=d["error"])
    return RunResult(spec, key, np.asarray(d["times"], float), np.asarray(d["coordinates"], float),
                     list(d["coordinate_names"]), np.asarray(d["motion_types"], int), list(d["marker_names"]),
                     np.asarray(d["marker_errors"], float), np.asarray(d["observed"], bool),
                     float(d["seconds"]), list(d["warnings"]), cached)


# ---------------------------------------------------------------------- cache
def _cache_file(cache_dir: Path, key: str) -> Path:
    return cache_dir / f"{key}.npz"


def cache_load(cache_dir: Path | None, key: str) -> dict | None:
    """The cached arrays of a run, or None (missing or unreadable)."""
    if cache_dir is None:
        return None
    p = _cache_file(cache_dir, key)
    if not p.is_file():
        return None
    try:
        with np.load(p, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            if meta.get("format") != CACHE_FORMAT or meta.get("key") != key:
                return None
            return dict(times=z["times"], coordinates=z["coordinates"], motion_types=z["motion_types"],
                        marker_errors=z["marker_errors"], observed=z["observed"],
                        coordinate_names=meta["coordinate_names"], marker_names=meta["marker_names"],
                        seconds=meta["seconds"], warnings=meta["warnings"])
    except (OSError, ValueError, KeyError):
        return None


def cache_store(cache_dir: Path | None, key: str, d: dict) -> None:
    """Write a run's arrays atomically (a failed write only costs a recompute)."""
    if cache_dir is None or "error" in d:
        return
    meta = dict(format=CACHE_FORMAT, key=key, coordinate_names=d["coordinate_names"],
                marker_names=d["marker_names"], seconds=d["seconds"], warnings=d["warnings"])
    try:
        cache_dir.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{key[:16]}.", suffix=".tmp", dir=cache_dir)
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, meta=np.array(json.dumps(meta)), times=d["times"], coordinates=d["coordinates"],
                     motion_types=d["motion_types"], marker_errors=d["marker_errors"], observed=d["observed"])
        os.replace(tmp, _cache_file(cache_dir, key))
    except OSError:
        try:
            os.unlink(tmp)
        except (OSError, UnboundLocalError):
            pass


# ---------------------------------------------------------------------- driver
def run_all(specs: list[RunSpec], cache_dir: Path | None = None, jobs: int | None = None,
            progress: bool = True, scheduler=None) -> RunSet:
    """Solve every spec not in the cache and collect all results.

    ``scheduler`` None: ``jobs`` local processes (None: every core). Otherwise a Dask
    scheduler address, cluster or client (see :func:`osimlite.parallel.scheduler_client`):
    one task per run on the cluster, the results returned through the scheduler and cached
    here; the progress bar follows the scheduler's completions. A worker running another
    osimlite version (code hash) is reported as a failed run, never mixed into the tables.
    """
    from tqdm.auto import tqdm
    t0 = time.perf_counter()
    jobs = default_jobs() if not jobs or jobs < 1 else int(jobs)
    results: dict[tuple[str, str, str], RunResult] = {}
    todo: list[tuple[RunSpec, str, _Inputs]] = []
    cached, computed, failed = [], [], []
    for spec in specs:
        try:
            inputs = _setup_inputs(spec)
            key = run_key(spec, inputs)
        except Exception as exc:
            results[spec.id] = _to_result(spec, "", {"error": f"{type(exc).__name__}: {exc}"}, False)
            failed.append(spec.id)
            continue
        hit = cache_load(cache_dir, key)
        if hit is not None:
            results[spec.id] = _to_result(spec, key, hit, True)
            cached.append(spec.id)
        else:
            todo.append((spec, key, inputs))
    todo.sort(key=lambda x: -x[2].duration)      # longest first balances the pool
    bar = None
    here = code_version()

    def start(link) -> None:
        nonlocal bar       # after the workers exist (tqdm may start a monitor thread)
        desc = "IK runs" if scheduler is None else "IK runs (Dask)"
        bar = tqdm(total=len(todo), desc=desc, unit="run", disable=not progress or not todo or not sys.stderr.isatty(),
                   leave=False, **terminal_shape())   # a bare pty reports 0 x 0: tqdm would hide the bar
        if link and progress and todo:
            bar.write(f"Dask dashboard: {link}")

    def done(spec: RunSpec, key: str, d: dict) -> None:
        if "error" not in d and d.get("code", here) != here:
            d = {"error": f"the worker runs osimlite {d.get('code')}, this process {here}; install the same "
                          "version on every worker"}
        results[spec.id] = _to_result(spec, key, d, False)
        (failed if "error" in d else computed).append(spec.id)
        cache_store(cache_dir, key, d)
        if bar is not None:
            bar.set_postfix_str(f"{spec.subject} {spec.trial} {spec.model}", refresh=False)
            bar.update(1)

    try:
        items = [(spec, inputs.trc) for spec, _, inputs in todo]
        names = [f"ik-{spec.subject}-{spec.trial}-{spec.model}" for spec, _, _ in todo]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")     # in-process runs: compute_run records its own
            for i, d, exc in imap_unordered(compute_run, items, scheduler=scheduler, jobs=jobs,
                                            initializer=_worker_init, names=names, on_start=start):
                spec, key, _ = todo[i]
                if exc is not None:       # a worker died (compute_run itself never raises)
                    d = {"error": f"{type(exc).__name__}: {exc}"}
                done(spec, key, d)
    finally:
        if bar is not None:
            bar.close()
    ordered = {s.id: results[s.id] for s in specs}
    return RunSet(ordered, computed, cached, failed, time.perf_counter() - t0, jobs)
