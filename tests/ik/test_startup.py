"""What a ``python -m osimlite.ik`` run pays before and around the solve.

* The coarse-to-fine seed between solved frames is the natural cubic spline of
  ``scipy.interpolate.CubicSpline`` (``bc_type="natural"``), computed in NumPy: equal to SciPy's
  to 1e-12 (relative to the values' scale) for any increasing knots.
* A whole IK run (read, solve, write its files) imports none of ``scipy.interpolate``,
  ``scipy.optimize``, ``pandas``, ezc3d and the refinement, report and validator packages
  (``osimlite/__init__.py`` imports its public names on first use): importing them costs 0.2–0.6 s each on the 2-core CI machine,
  more than the solve of a 267-frame trial (``benchmarks/bench_cli.py``).
"""
from __future__ import annotations

import subprocess
import sys

import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from scipy.interpolate import CubicSpline

from osimlite.ik.solver import _interpolate


@given(n=st.integers(2, 40), k=st.integers(1, 6), seed=st.integers(0, 2**32 - 1))
def test_seed_is_scipy_natural_cubic_spline(n, k, seed):
    rng = np.random.default_rng(seed)
    knots = np.sort(rng.choice(10 * n + 5, n, replace=False)).astype(float)
    values = rng.normal(scale=rng.uniform(0.01, 10), size=(n, k))
    at = np.setdiff1d(np.arange(knots[0], knots[-1] + 1), knots)
    if n >= 4:
        expected = CubicSpline(knots, values, axis=0, bc_type="natural")(at)
    else:  # fewer than four knots: linear
        expected = np.stack([np.interp(at, knots, values[:, c]) for c in range(k)], axis=1)
    got = _interpolate(knots, values, at)
    assert got.shape == (len(at), k)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12 * max(1.0, np.abs(values).max()))


def test_an_ik_run_does_not_import_heavy_modules(demo_dir):
    code = ("import sys\n"
            "from osimlite.ik.__main__ import main\n"
            "rc = main(['demo_walk_IK_Setup.xml', '--output', 'out.mot', '--results-dir', 'res', '-q'])\n"
            "heavy = [m for m in ('scipy.interpolate', 'scipy.optimize', 'pandas', 'ezc3d', 'osimlite.refine',\n"
            "                     'osimlite.formats.c3d', 'osimlite.report', 'osimlite.validate') if m in sys.modules]\n"
            "print(rc, heavy)\n")
    out = subprocess.run([sys.executable, "-c", code], check=False, cwd=demo_dir, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split()[0] == "0", out.stdout + out.stderr
    assert out.stdout.strip().endswith("[]"), f"expected no heavy import, got {out.stdout!r}"
    assert (demo_dir / "out.mot").is_file()


def _fresh(code: str, **env) -> subprocess.CompletedProcess:
    """``code`` in a fresh interpreter that imports this checkout's osimlite."""
    import os
    from pathlib import Path
    repo = str(Path(__file__).resolve().parents[2])
    e = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS",
                                                         "GOTO_NUM_THREADS", "OSIMLITE_BLAS_THREADS")}
    e.update(PYTHONPATH=repo + os.pathsep + os.environ.get("PYTHONPATH", ""), **env)
    return subprocess.run([sys.executable, "-c", code], check=False, capture_output=True, text=True, timeout=120, env=e)


def test_the_ik_package_and_its_help_import_no_numpy():
    code = ("import sys, runpy\n"
            "import osimlite.ik\n"
            "before = 'numpy' in sys.modules\n"
            "sys.argv = ['osimlite.ik', '--help']\n"
            "try:\n"
            "    runpy.run_module('osimlite.ik', run_name='__main__')\n"
            "except SystemExit:\n"
            "    pass\n"
            "print(before, 'numpy' in sys.modules)\n"
            "from osimlite.ik import run_ik_setup, solve_ik, IKSetup, BatchSolver\n"   # the names still import
            "import osimlite.ik.solver as s\n"
            "print(callable(run_ik_setup), osimlite.ik.solver is s)\n")
    out = _fresh(code)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split()[-4:] == ["False", "False", "True", "True"], out.stdout


def test_the_cli_starts_openblas_on_one_thread_unless_told_otherwise():
    code = ("import os, sys, runpy\n"
            "sys.argv = ['osimlite.ik', '--help']\n"
            "try:\n"
            "    runpy.run_module('osimlite.ik', run_name='__main__')\n"
            "except SystemExit:\n"
            "    pass\n"
            "print('BLAS', os.environ.get('OPENBLAS_NUM_THREADS'))\n")
    assert _fresh(code).stdout.split()[-2:] == ["BLAS", "1"]
    assert _fresh(code, OMP_NUM_THREADS="2").stdout.split()[-2:] == ["BLAS", "None"]       # the user's choice
    assert _fresh(code, OSIMLITE_BLAS_THREADS="2").stdout.split()[-2:] == ["BLAS", "None"]
    imported = "import numpy\n" + code       # NumPy already loaded: too late to matter, left alone
    assert _fresh(imported).stdout.split()[-2:] == ["BLAS", "None"]
    console = code.replace("['osimlite.ik', '--help']", "['osimlite', 'ik', '--help']").replace(
        "run_module('osimlite.ik'", "run_module('osimlite'")       # the `osimlite ik` command too
    assert _fresh(console).stdout.split()[-2:] == ["BLAS", "1"]
