"""The model and its exact kinematics.

:mod:`.model` holds the dataclasses that mirror an OpenSim model (bodies, frames, joints,
coordinates, markers, couplers); :mod:`.functions` the OpenSim Function types; and
:mod:`.kinematics` the vectorised forward kinematics and Jacobians. This package imports
only :mod:`osimlite.errors` (``Model.save`` reaches the writer in :mod:`osimlite.formats`
inside the method, the one documented exception in ``docs/architecture.md``).
"""
from .kinematics import GROUND, Kinematics, rotation_xyz
from .model import (COUPLED, ROTATIONAL, TRANSLATIONAL, Body, Coordinate, CoordinateCoupler, Joint, Marker, Model,
                    OffsetFrame, TransformAxis, UnsupportedComponent)

__all__ = ["COUPLED", "GROUND", "ROTATIONAL", "TRANSLATIONAL", "Body", "Coordinate", "CoordinateCoupler", "Joint",
           "Kinematics", "Marker", "Model", "OffsetFrame", "TransformAxis", "UnsupportedComponent", "rotation_xyz"]
