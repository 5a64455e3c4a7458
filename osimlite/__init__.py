"""osimlite: OpenSim-compatible models, kinematics, inverse kinematics and marker
refinement in NumPy/SciPy.

Units are SI throughout: metres, radians, seconds. Positions are expressed in ground
unless a name says otherwise.
"""
from .analyze import MuscleAnalysis, muscle_analysis
from .errors import ModelError, OsimliteError, ReadError, WriteError
from .formats.c3d import read_c3d
from .formats.markers import read_markers
from .formats.osim import read_model, write_model
from .formats.storage import read_mot, read_sto, write_mot, write_sto
from .formats.trc import TRCData, read_trc, write_trc
from .ik import (CoordinateTask, IKError, IKResult, IKSetup, IKTrial, IKWarning, read_ik_setup, run_ik_setup, solve_ik,
                 solve_ik_many)
from .model import Body, Coordinate, CoordinateCoupler, Joint, Marker, Model, OffsetFrame
from .refine import (Penalty, RefineError, RefineResult, RefineWarning, Trial, evaluate_trials, refine_markers,
                     refine_subject)
from .scale import ScaledModel, ScaleSetup, ScaleToolResult, read_scale_setup, run_scale_setup, scale_model
from .version import __version__  # noqa: F401

__all__ = [
    "Body", "Coordinate", "CoordinateCoupler", "CoordinateTask", "IKError", "IKResult", "IKSetup", "IKTrial",
    "IKWarning", "Joint", "Marker", "Model", "ModelError", "MuscleAnalysis", "OffsetFrame", "OsimliteError", "Penalty",
    "ReadError", "RefineError", "RefineResult", "RefineWarning", "TRCData", "Trial", "WriteError", "evaluate_trials",
    "muscle_analysis", "read_c3d", "read_ik_setup", "read_markers", "read_model", "read_mot", "read_sto", "read_trc",
    "read_scale_setup", "refine_markers", "refine_subject", "run_ik_setup", "run_scale_setup", "scale_model",
    "ScaledModel", "ScaleSetup", "ScaleToolResult", "solve_ik", "solve_ik_many", "write_model", "write_mot", "write_sto",
    "write_trc",
]
