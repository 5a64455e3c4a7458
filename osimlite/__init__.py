"""osimlite: OpenSim-compatible models, kinematics, inverse kinematics and marker
refinement in NumPy/SciPy.

Units are SI throughout: metres, radians, seconds. Positions are expressed in ground
unless a name says otherwise.
"""
from .errors import ModelError, OsimliteError, ReadError, WriteError
from .version import __version__  # noqa: F401

# The public API, imported on first use (PEP 562): ``import osimlite.ik.__main__`` (every
# ``python -m osimlite.ik`` run) then loads what the IK needs and not the refinement, the
# report or ezc3d. ``from osimlite import X`` and ``osimlite.X`` work as plain imports would.
_LAZY = {
    "read_c3d": "formats.c3d", "read_markers": "formats.markers", "read_model": "formats.osim",
    "write_model": "formats.osim", "read_mot": "formats.storage", "read_sto": "formats.storage",
    "write_mot": "formats.storage", "write_sto": "formats.storage", "TRCData": "formats.trc",
    "read_trc": "formats.trc", "write_trc": "formats.trc",
    **dict.fromkeys(("CoordinateTask", "IKError", "IKResult", "IKSetup", "IKTrial", "IKWarning", "read_ik_setup",
                     "run_ik_setup", "solve_ik", "solve_ik_many"), "ik"),
    **dict.fromkeys(("Body", "Coordinate", "CoordinateCoupler", "Joint", "Marker", "Model", "OffsetFrame"), "model"),
    **dict.fromkeys(("Penalty", "RefineError", "RefineResult", "RefineWarning", "Trial", "evaluate_trials",
                     "refine_markers", "refine_subject"), "refine"),
    **dict.fromkeys(("ScaledModel", "ScaleSetup", "ScaleToolResult", "read_scale_setup", "run_scale_setup",
                     "scale_model"), "scale"),
    **dict.fromkeys(("MuscleAnalysis", "muscle_analysis"), "analyze"),
}


from .lazy import lazy_names

__getattr__, __dir__ = lazy_names(__name__, _LAZY, globals())


__all__ = [
    "Body", "Coordinate", "CoordinateCoupler", "CoordinateTask", "IKError", "IKResult", "IKSetup", "IKTrial",
    "IKWarning", "Joint", "Marker", "Model", "ModelError", "MuscleAnalysis", "OffsetFrame", "OsimliteError", "Penalty",
    "ReadError", "RefineError", "RefineResult", "RefineWarning", "TRCData", "Trial", "WriteError", "evaluate_trials",
    "muscle_analysis", "read_c3d", "read_ik_setup", "read_markers", "read_model", "read_mot", "read_sto", "read_trc",
    "read_scale_setup", "refine_markers", "refine_subject", "run_ik_setup", "run_scale_setup", "scale_model",
    "ScaledModel", "ScaleSetup", "ScaleToolResult", "solve_ik", "solve_ik_many", "write_model", "write_mot", "write_sto",
    "write_trc",
]
