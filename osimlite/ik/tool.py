"""What ``python -m osimlite.ik SETUP`` does: read the setup, solve, write OpenSim's files."""
from __future__ import annotations

import math
import time
import warnings
from pathlib import Path

from ..model.model import Model
from .problem import CoordinateTask, IKError, IKWarning
from .result import IKResult, solve_ik


# ====================================================================== setup files
def write_ik_outputs(result: IKResult, motion: Path | None, results_dir: Path | None, name: str,
                     report_errors: bool = True, report_marker_locations: bool = False,
                     protect: tuple = ()) -> list[Path]:
    """Write OpenSim's IK files (motion, marker errors, marker locations) plus
    ``<name>_ik_per_marker_errors.sto``; returns the paths written."""
    from ..formats.storage import write_mot, write_sto
    written = []
    if motion is not None:
        write_mot(motion, result.coordinates_table(in_degrees=True), in_degrees=True, protect=protect)
        written.append(motion)
    if results_dir is not None:
        if report_errors:
            p = results_dir / f"{name}_ik_marker_errors.sto"
            write_sto(p, result.errors_table(), "Model Marker Errors from IK", protect=protect)
            p2 = results_dir / f"{name}_ik_per_marker_errors.sto"
            write_sto(p2, result.per_marker_table(), "Per-Marker Errors from IK (m)", protect=protect)
            written += [p, p2]
        if report_marker_locations:
            p = results_dir / f"{name}_ik_model_marker_locations.sto"
            write_sto(p, result.locations_table(), "Model Marker Locations from IK", protect=protect)
            written.append(p)
    return written


def setup_tasks(setup) -> tuple[dict[str, float], list[CoordinateTask]]:
    """Marker weights and coordinate tasks of an :class:`IKSetup` (applied tasks only)."""
    weights = setup.marker_weights()
    ctasks = [CoordinateTask(t.name, t.weight, t.value_type, t.value) for t in setup.coordinate_tasks if t.apply]
    return weights, ctasks


def run_ik_setup(path, output=None, results_dir=None, model=None, markers=None, time_range=None,
                 write: bool = True, progress: bool = False, constraint_weight=None,
                 marker_locations: bool | None = None) -> IKResult:
    """Do what ``python -m osimlite.ik SETUP`` does: read the setup, solve, write OpenSim's files.

    ``output`` overrides ``output_motion_file``, ``results_dir`` the ``results_directory``;
    ``model`` (path or :class:`Model`) and ``markers`` (path) override the setup's files;
    ``time_range`` overrides the setup's. Relative paths in the setup are resolved against
    its folder, then the working directory. A setup without ``time_range`` is solved over
    the whole file (OpenSim would stop at 2 s; a warning says so).

    ``constraint_weight``: None (default) enforces the model's constraints exactly whatever the
    setup's ``constraint_weight``, as OpenSim 4.6's InverseKinematicsTool does (it never passes
    the setup's value on; a warning says so when it is finite and the model has constraints);
    ``"setup"`` uses the setup's value and a number that value, as the weight w of the penalty
    w·‖qerr‖²/2 that replaces the constraints (OpenSim's InverseKinematicsSolver with a finite
    weight; Inf: exact; 0: constraints ignored) — see docs/ik.md. ``marker_locations`` overrides
    the setup's ``report_marker_locations``; ``result.written`` lists the files written.
    """
    from ..formats.osim import read_model
    from ..formats.storage import read_mot
    from ..formats.markers import read_markers
    from .setup import read_ik_setup
    t0 = time.perf_counter()
    setup = read_ik_setup(path)
    if model is None:
        if setup.model_file is None:
            raise IKError(f"{path}: the setup names no model_file; pass --model")
        model_path = setup.resolve_path(setup.model_file, "model_file")
        model = read_model(model_path)
    elif not isinstance(model, Model):
        model_path = Path(model)
        model = read_model(model_path)
    else:
        model_path = model.path
    marker_path = Path(markers) if markers is not None else setup.resolve_path(setup.marker_file, "marker_file")
    if marker_path is None:
        raise IKError(f"{path}: the setup names no marker_file; pass --markers")
    trc = read_markers(marker_path, rotate=setup.marker_rotation)
    weights, ctasks = setup_tasks(setup)
    coord_data = None
    coord_path = None
    if any(t.value_type == "from_file" for t in ctasks):
        coord_path = setup.resolve_path(setup.coordinate_file, "coordinate_file")
        coord_data = read_mot(coord_path) if coord_path is not None else None
    tr = time_range if time_range is not None else setup.time_range
    if tr is not None and len(trc.times) and (tr[1] < trc.times[0] or tr[0] > trc.times[-1] or tr[1] < tr[0]):
        from ..errors import ReadError   # name the file and line (issue 23), before any work
        raise ReadError(f"expected a time range overlapping the marker data ({trc.times[0]:g}..{trc.times[-1]:g} s "
                        f"in {marker_path}), got {tr[0]:g}..{tr[1]:g} s", path=path if time_range is None else None,
                        line=setup.lines.get("time_range") if time_range is None else None,
                        element="/InverseKinematicsTool/time_range" if time_range is None else "--time-range")
    if tr is None:
        warnings.warn(f"{path}: no <time_range>: solving the whole marker file "
                      f"({trc.times[0]:g}–{trc.times[-1]:g} s); OpenSim 4.6 would stop at the frame nearest 2 s",
                      IKWarning, stacklevel=2)
    if constraint_weight is None:
        weight = math.inf   # OpenSim 4.6's InverseKinematicsTool: the setup's value is never used
        constrained = ([c.name for c in model.couplers if c.enforced]
                       + [c.name for c in model.constraints if c.enforced]
                       + [c.name for c in model.coordinates if c.locked or (c.prescribed and c.prescribed_function)])
        if constrained and math.isfinite(setup.constraint_weight):
            warnings.warn(f"{path}: constraint_weight {setup.constraint_weight:g} is ignored, as by OpenSim 4.6's "
                          f"InverseKinematicsTool: the constraints ({', '.join(constrained[:5])}"
                          f"{', …' if len(constrained) > 5 else ''}) are enforced exactly (pass constraint_weight="
                          "'setup', CLI --constraint-weight setup, to penalise them with that weight instead, as "
                          "OpenSim's InverseKinematicsSolver does)", IKWarning, stacklevel=2)
    elif constraint_weight == "setup":
        weight = setup.constraint_weight
    else:
        weight = float(constraint_weight)
    if write:   # refuse an output over an input before solving, not after
        from ..fileio import refuse_overwrite
        mo = Path(output) if output is not None else setup.output_path(setup.output_motion_file)
        rd = Path(results_dir) if results_dir is not None else setup.output_path(setup.results_directory)
        outs = [mo] + ([rd / f"{setup.name}_ik_{k}.sto" for k in ("marker_errors", "per_marker_errors",
                                                                    "model_marker_locations")] if rd else [])
        refuse_overwrite(outs, (path, model_path, marker_path, coord_path))
    result = solve_ik(model, trc, weights, ctasks, tr, setup.accuracy, coord_data, name=setup.name,
                      progress=progress, constraint_weight=weight)
    result.seconds = time.perf_counter() - t0
    if write:
        motion = Path(output) if output is not None else setup.output_path(setup.output_motion_file)
        rdir = Path(results_dir) if results_dir is not None else setup.output_path(setup.results_directory)
        if rdir is not None:
            rdir.mkdir(parents=True, exist_ok=True)
        if motion is not None:
            motion.parent.mkdir(parents=True, exist_ok=True)
        protect = tuple(p for p in (path, model_path, marker_path, coord_path) if p is not None)
        result.written = write_ik_outputs(result, motion, rdir, setup.name, setup.report_errors,
                                          setup.report_marker_locations if marker_locations is None
                                          else marker_locations, protect=protect)   # the files, for the CLI
    return result


