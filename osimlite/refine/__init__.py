"""Marker-placement refinement (Price et al. 2019).

:mod:`.objective` is the bilevel objective of one trial with its exact derivatives;
:mod:`.problem` the trials, searched parameters and result; :mod:`.pattern` the paper's
search and :mod:`.gradient` the same objective with exact gradients; :mod:`.markers` the
entry point :func:`refine_markers`; :mod:`.setup` reads ``<MarkerRefinementTool>`` files;
:mod:`.validation` scores fitted and validation trials and tracks them during the search;
:mod:`.subject` is the subject mode (:func:`refine_subject`); :mod:`.study` a study, one task
per subject, locally or on a Dask cluster (:func:`refine_study`); :mod:`.tool` runs a setup, the
subject mode and the demo; ``python -m osimlite.refine`` is :mod:`.__main__`.
"""
from .markers import evaluate_trials, refine_markers
from .objective import Penalty
from .problem import NumericalWarning, RefineError, RefineResult, Trial, TrialStats
from .setup import read_refine_setup
from .study import StudyOptions, refine_study
from .subject import choose_fit_trials, find_subject_setups, refine_subject
from .tool import run_demo, run_refine_setup, run_subject
from .validation import RefineWarning, TrialCheck, ValidationReport

__all__ = ["NumericalWarning", "Penalty", "RefineError", "RefineResult", "RefineWarning", "Trial", "TrialCheck", "TrialStats",
           "ValidationReport", "choose_fit_trials", "evaluate_trials", "find_subject_setups", "read_refine_setup",
           "StudyOptions", "refine_markers", "refine_study", "refine_subject", "run_demo", "run_refine_setup", "run_subject"]
