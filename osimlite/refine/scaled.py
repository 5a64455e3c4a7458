"""The whole subject in one command: scale and place markers on the static trial (OpenSim's
Scale tool, ``osimlite.scale``), then refine the placed markers on the dynamic trials with
validation (subject mode), one report for both.

``python -m osimlite.refine --subject DIR --scale SETUP.xml`` (``docs/refine.md``, "Scale, place,
refine"). The Scale setup's own outputs are written as the Scale tool writes them; the refined
model, the report (JSON with its .txt summary) and the search log default to
``<placed model>_refined.osim``, ``..._refine_report.json`` and ``..._refine.log`` next to the working
directory, as the subject mode's.
"""
from __future__ import annotations

from pathlib import Path

from ..errors import WriteError
from .problem import RefineResult
from .scale_report import scale_report, scale_summary


def refine_scaled_subject(scale_setup, subject, n_fit: int = 3, method: str = "gradient", locked=None,
                          tilt_weight: float = 10.0, **kwargs) -> tuple[RefineResult, object]:
    """Scale (``scale_setup``), then refine the placed model on the subject's IK setups
    (``subject``: folder, glob or list; see :func:`~osimlite.refine_subject`). ``locked`` None: the
    paper's anchors the model has. Returns (the refinement result — ``settings["scale"]`` holds
    the Scale run's factors, measurements and static-pose error — and the Scale tool's result)."""
    from ..scale.tool import run_scale_setup
    from .subject import default_locks, refine_subject
    sres = run_scale_setup(scale_setup)
    model = sres.model
    if locked is None:
        locked = default_locks(model)
    if tilt_weight and "pelvis_tilt" not in model.coordinate_names:
        tilt_weight = 0.0
    res = refine_subject(subject, model=model, n_fit=n_fit, method=method, locked=list(locked),
                         tilt_weight=tilt_weight, **kwargs)
    res.settings["scale"] = scale_report(sres)
    return res, sres


def run_scaled_subject(scale_setup, subject, output=None, report=None, log=None, n_fit: int = 3,
                       method: str = "gradient", locked=None, tilt_weight: float = 10.0,
                       quiet: bool = True) -> RefineResult:
    """``python -m osimlite.refine --subject DIR --scale SETUP.xml``: scale, place, refine, write."""
    from .subject import find_subject_setups
    from .tool import write_refine_outputs
    paths = find_subject_setups(subject)
    lines: list[str] = []
    res, sres = refine_scaled_subject(scale_setup, paths, n_fit=n_fit, method=method, locked=locked,
                                      tilt_weight=tilt_weight, log=lines.append, progress=not quiet)
    placed = next((p for p in reversed(sres.written) if p.suffix == ".osim"), None)
    stem = placed.stem if placed is not None else (sres.setup.name or "subject")
    out_model = Path(output) if output else Path(f"{stem}_refined.osim")
    inputs = [Path(scale_setup), *paths, *sres.written]
    if any(out_model.resolve() == Path(p).resolve() for p in inputs):
        raise WriteError(f"{out_model}: refusing to overwrite an input or a Scale output; choose another --output")
    rep = Path(report) if report else Path(f"{stem}_refine_report.json")
    lg = Path(log) if log else Path(f"{stem}_refine.log")
    write_refine_outputs(res, out_model, rep, lg, scale_summary(res.settings["scale"]) + lines,
                         protect=tuple(inputs), extra=dict(subject=str(subject), scale_setup_file=str(scale_setup)))
    return res


def scaled_summary(res: RefineResult) -> str:
    """The subject mode's summary with the Scale run's lines first."""
    rep = res.settings.get("scale")
    return "\n".join((scale_summary(rep) if rep else []) + [res.summary()])
