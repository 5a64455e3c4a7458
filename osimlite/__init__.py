"""osimlite: OpenSim-compatible models, kinematics and inverse kinematics in NumPy/SciPy.

Units are SI throughout: metres, radians, seconds. Positions are expressed in ground
unless a name says otherwise.
"""
from .errors import ModelError, OsimliteError, ReadError, WriteError
from .formats.osim import read_model, write_model
from .model import Body, Coordinate, CoordinateCoupler, Joint, Marker, Model, OffsetFrame

__version__ = "0.1.0"

__all__ = [
    "Body", "Coordinate", "CoordinateCoupler", "Joint", "Marker", "Model", "ModelError", "OffsetFrame",
    "OsimliteError", "ReadError", "WriteError", "read_model", "write_model",
]
