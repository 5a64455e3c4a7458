"""Marker-placement refinement (Price et al. 2019).

:mod:`.objective` is the bilevel objective of one trial with its exact derivatives;
:mod:`.problem` the trials, searched parameters and result; :mod:`.pattern` the paper's
search and :mod:`.gradient` the same objective with exact gradients; :mod:`.markers` the
entry point :func:`refine_markers`; :mod:`.setup` reads ``<MarkerRefinementTool>`` files;
:mod:`.validation` scores fitted and validation trials and tracks them during the search;
:mod:`.subject` is the subject mode (:func:`refine_subject`); :mod:`.tool` runs a setup, the
subject mode and the demo; ``python -m osimlite.refine`` is :mod:`.__main__`.
"""
from .markers import evaluate_trials, refine_markers
from .objective import Penalty
from .problem import RefineError, RefineResult, Trial, TrialStats
from .setup import read_refine_setup
from .subject import choose_fit_trials, find_subject_setups, refine_subject
from .tool import run_demo, run_refine_setup, run_subject
from .validation import RefineWarning, TrialCheck, ValidationReport

__all__ = ["Penalty", "RefineError", "RefineResult", "RefineWarning", "Trial", "TrialCheck", "TrialStats",
           "ValidationReport", "choose_fit_trials", "evaluate_trials", "find_subject_setups", "read_refine_setup",
           "refine_markers", "refine_subject", "run_demo", "run_refine_setup", "run_subject"]
