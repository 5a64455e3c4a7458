"""OpenSim's inverse kinematics problem, solved to its optimum.

:mod:`.problem` poses the problem (markers in use, weights, locks, couplers, bounds,
targets); :mod:`.solver` solves every frame at once; :mod:`.result` holds
:func:`solve_ik` and the result with OpenSim's reported errors; :mod:`.setup` reads
``InverseKinematicsTool`` setup files; :mod:`.tool` runs a setup and writes OpenSim's
files; ``python -m osimlite.ik`` is :mod:`.__main__`.
"""
from .problem import CoordinateTask, IKError, IKProblem, IKWarning, build_problem
from .result import IKResult, IKTrial, solve_ik, solve_ik_many
from .setup import IKSetup, read_ik_setup
from .solver import BatchSolver, SolverOptions
from .tool import run_ik_setup, setup_tasks, write_ik_outputs

__all__ = ["BatchSolver", "CoordinateTask", "IKError", "IKProblem", "IKResult", "IKSetup", "IKTrial", "IKWarning",
           "SolverOptions", "build_problem", "read_ik_setup", "run_ik_setup", "setup_tasks", "solve_ik",
           "solve_ik_many", "write_ik_outputs"]
