"""OpenSim's MuscleAnalysis of a motion: muscle-tendon lengths and moment arms.

:mod:`.muscle_analysis` turns a motion into poses as OpenSim's AnalyzeTool does and evaluates the
model's paths (``model/paths.py``); ``python -m osimlite.analyze MODEL MOTION`` is :mod:`.__main__`.
"""
from .muscle_analysis import MuscleAnalysis, muscle_analysis, poses_from_motion

__all__ = ["MuscleAnalysis", "muscle_analysis", "poses_from_motion"]
