"""OpenSim's inverse kinematics problem, solved to its optimum.

:mod:`.problem` poses the problem (markers in use, weights, locks, couplers, bounds,
targets); :mod:`.solver` solves every frame at once; :mod:`.result` holds
:func:`solve_ik` and the result with OpenSim's reported errors; :mod:`.setup` reads
``InverseKinematicsTool`` setup files; :mod:`.tool` runs a setup and writes OpenSim's
files; ``python -m osimlite.ik`` is :mod:`.__main__`.

The names below are imported on first use (PEP 562), so that ``python -m osimlite.ik``
reaches its ``__main__`` before NumPy is imported (it starts OpenBLAS on one thread,
see :mod:`.__main__`); ``from osimlite.ik import X`` works as a plain import would.
"""
from __future__ import annotations

_LAZY = {
    **dict.fromkeys(("CoordinateTask", "IKError", "IKProblem", "IKWarning", "build_problem"), "problem"),
    **dict.fromkeys(("IKResult", "IKTrial", "solve_ik", "solve_ik_many"), "result"),
    **dict.fromkeys(("IKSetup", "read_ik_setup"), "setup"),
    **dict.fromkeys(("BatchSolver", "SolverOptions"), "solver"),
    **dict.fromkeys(("run_ik_setup", "setup_tasks", "write_ik_outputs"), "tool"),
}

__all__ = ["BatchSolver", "CoordinateTask", "IKError", "IKProblem", "IKResult", "IKSetup", "IKTrial", "IKWarning",
           "SolverOptions", "build_problem", "read_ik_setup", "run_ik_setup", "setup_tasks", "solve_ik",
           "solve_ik_many", "write_ik_outputs"]


from ..lazy import lazy_names

__getattr__, __dir__ = lazy_names(__name__, _LAZY, globals())
