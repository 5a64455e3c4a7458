"""The path sweep: every shared model with muscle paths against OpenSim 4.6 (lengths, every path,
default + one random pose, one OpenSim process), and — with ``OSIMLITE_PATH_SWEEP=FOLDER[:FOLDER]``
set, e.g. checkouts of opensim-core and opensim-models — ``benchmarks/sweep_paths.py`` over those
folders (lengths and moment arms; it fails on any mismatch). ``docs/paths.md`` has the table."""
from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

import osimlite
from tests.conftest import REPO, SHARED, oracle, requires_shared
from tests.model.paths_oracle import random_poses
from tests.oracle_util import run_opensim

SCRIPT = """
import numpy as np
out = {}
for path, qfile in json.load(open(%r)):
    Q = np.load(qfile)
    m = osim.Model(path)
    s = m.initSystem()
    cs = m.getCoordinateSet()
    coords = [cs.get(i) for i in range(cs.getSize())]
    paths = []
    for f in m.getComponentsList():
        for cls in (osim.PathActuator, osim.Ligament, osim.PathSpring):
            o = cls.safeDownCast(f)
            if o is not None:
                paths.append(o.getPath() if hasattr(o, 'getPath') else o.getGeometryPath())
                break
    L = []
    for q in Q:
        for c, v in zip(coords, q):
            if c.getLocked(s):
                c.setLocked(s, False)
            c.setValue(s, float(v), False)
        m.realizePosition(s)
        L.append([p.getLength(s) for p in paths])
    out[path] = L
print(json.dumps(out))
"""


def shared_models():
    return sorted(p for p in SHARED.rglob("*.osim") if b"<GeometryPath" in p.read_bytes()) if SHARED.is_dir() else []


@oracle
@requires_shared
def test_every_shared_model_with_paths_equals_opensim():
    models = shared_models()
    assert len(models) >= 15
    with tempfile.TemporaryDirectory() as d:
        jobs, ours = [], {}
        for k, f in enumerate(models):
            m = osimlite.read_model(f)
            Q = random_poses(m, 1, seed=k)
            np.save(Path(d) / f"{k}.npy", Q)
            jobs.append((str(f), str(Path(d) / f"{k}.npy")))
            ours[str(f)] = m.path_lengths(Q)
        (Path(d) / "jobs.json").write_text(__import__("json").dumps(jobs))
        theirs = run_opensim(SCRIPT % str(Path(d) / "jobs.json"), timeout=900)
    worst = {f: float(np.abs(np.asarray(theirs[f]) - ours[f]).max()) for f in ours}
    print("\n".join(f"{w:.1e}  {f}" for f, w in worst.items()))
    assert max(worst.values()) < 1e-9, worst


@pytest.mark.skipif(not os.environ.get("OSIMLITE_PATH_SWEEP"), reason="set OSIMLITE_PATH_SWEEP=FOLDER[:FOLDER] to sweep")
@oracle
def test_path_sweep_of_a_model_collection():
    folders = os.environ["OSIMLITE_PATH_SWEEP"].split(os.pathsep)
    proc = subprocess.run([sys.executable, str(REPO / "benchmarks" / "sweep_paths.py"), *folders, "--poses", "3"],
                          capture_output=True, text=True, cwd=REPO)
    print(proc.stdout[-20000:])
    assert proc.returncode == 0, proc.stdout[-5000:] + proc.stderr[-3000:]
