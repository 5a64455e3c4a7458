"""Marker-placement refinement (Price et al. 2019).

:mod:`.objective` is the bilevel objective of one trial with its exact derivatives;
:mod:`.problem` the trials, searched parameters and result; :mod:`.pattern` the paper's
search and :mod:`.gradient` the same objective with exact gradients; :mod:`.markers` the
entry point :func:`refine_markers`; :mod:`.setup` reads ``<MarkerRefinementTool>`` files;
:mod:`.tool` runs one and the demo; ``python -m osimlite.refine`` is :mod:`.__main__`.
"""
from .markers import evaluate_trials, refine_markers
from .objective import Penalty
from .problem import RefineError, RefineResult, Trial, TrialStats
from .setup import read_refine_setup
from .tool import run_demo, run_refine_setup

__all__ = ["Penalty", "RefineError", "RefineResult", "Trial", "TrialStats", "evaluate_trials", "read_refine_setup",
           "refine_markers", "run_demo", "run_refine_setup"]
