"""osimlite: OpenSim-compatible models, kinematics, inverse kinematics and marker
refinement in NumPy/SciPy.

Units are SI throughout: metres, radians, seconds. Positions are expressed in ground
unless a name says otherwise.
"""
from .errors import ModelError, OsimliteError, ReadError, WriteError
from .formats.osim import read_model, write_model
from .formats.storage import read_mot, read_sto, write_mot, write_sto
from .formats.trc import TRCData, read_trc, write_trc
from .ik_setup import IKSetup, read_ik_setup
from .model import Body, Coordinate, CoordinateCoupler, Joint, Marker, Model, OffsetFrame

# osimlite.ik and osimlite.refine are also command lines (python -m osimlite.ik): they are
# imported on first use, so that running them as __main__ does not import them twice.
_LAZY = {
    "CoordinateTask": "ik", "IKError": "ik", "IKResult": "ik", "IKWarning": "ik", "run_ik_setup": "ik",
    "solve_ik": "ik", "RefineError": "refine", "RefineResult": "refine", "Trial": "refine",
    "evaluate_trials": "refine", "refine_markers": "refine", "Penalty": "refine_objective",
}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module 'osimlite' has no attribute {name!r}")

__version__ = "0.1.0"

__all__ = [
    "Body", "Coordinate", "CoordinateCoupler", "CoordinateTask", "IKError", "IKResult", "IKSetup", "IKWarning",
    "Joint", "Marker", "Model", "ModelError", "OffsetFrame", "OsimliteError", "Penalty", "ReadError",
    "RefineError", "RefineResult", "TRCData", "Trial", "WriteError", "evaluate_trials", "read_ik_setup",
    "read_model", "read_mot", "read_sto", "read_trc", "refine_markers", "run_ik_setup", "solve_ik",
    "write_model", "write_mot", "write_sto", "write_trc",
]
