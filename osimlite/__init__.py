"""osimlite: OpenSim-compatible models, kinematics and IK in NumPy/SciPy."""
__version__ = "0.1.0"
