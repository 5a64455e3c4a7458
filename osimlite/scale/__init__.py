"""OpenSim's Scale tool: ``python -m osimlite.scale SETUP.xml`` (``docs/scale.md``)."""
from .scaler import ScaledModel, scale_inertia, scale_model
from .setup import ScaleSetup, read_scale_setup
from .tool import ScaleToolResult, run_scale_setup

__all__ = ["ScaledModel", "ScaleSetup", "ScaleToolResult", "read_scale_setup", "run_scale_setup", "scale_inertia",
           "scale_model"]
