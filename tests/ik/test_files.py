"""IK setup handling, the files IK writes, the CLI, and bad input."""
from __future__ import annotations

import warnings

import numpy as np
import pytest

import osimlite
from osimlite.formats.storage import read_mot
from osimlite.ik.problem import IKError, IKWarning, select_rows
from osimlite.ik.tool import run_ik_setup
from osimlite.ik.result import solve_ik
from osimlite.ik.__main__ import main as ik_main
from tests.conftest import SHARED, oracle, requires_shared
from tests.oracle_util import run_opensim



def test_frame_selection_is_nearest_row_ties_later():
    t = np.array([0.0, 0.25, 0.5, 0.75, 1.0])
    np.testing.assert_array_equal(select_rows(t, (0.125, 0.625)), [1, 2, 3])
    np.testing.assert_array_equal(select_rows(t, (-np.inf, 2.0)), [0, 1, 2, 3, 4])
    with pytest.raises(IKError, match="outside the data"):
        select_rows(t, (2.0, 3.0))


def test_cli_writes_opensim_files(demo_dir, capsys):
    setup = demo_dir / "demo_walk_IK_Setup.xml"
    setup.write_text(setup.read_text().replace("<report_marker_locations>false", "<report_marker_locations>true"))
    assert ik_main([str(setup)]) == 0
    out = capsys.readouterr().out
    assert "frames" in out and "worst markers" in out
    mot = read_mot(demo_dir / "demo_walk_ik.mot")
    model = osimlite.read_model(demo_dir / "demo_manual.osim")
    assert list(mot.columns) == ["time"] + model.coordinate_names
    errs = read_mot(demo_dir / "demo_walk_ik_marker_errors.sto")
    assert list(errs.columns) == ["time", "total_squared_error", "marker_error_RMS", "marker_error_max"]
    per = read_mot(demo_dir / "demo_walk_ik_per_marker_errors.sto")
    locs = read_mot(demo_dir / "demo_walk_ik_model_marker_locations.sto")
    assert len(per) == len(errs) == len(locs) == len(mot)
    # the per-marker file is consistent with OpenSim's summary columns
    e = per.drop(columns="time").to_numpy()
    np.testing.assert_allclose((e ** 2).sum(axis=1), errs["total_squared_error"], atol=2e-8)
    np.testing.assert_allclose(e.max(axis=1), errs["marker_error_max"], atol=2e-8)
    assert mot.attrs["inDegrees"] is True and errs.attrs["inDegrees"] is False
    # overrides
    assert ik_main([str(setup), "--output", str(demo_dir / "x.mot"), "--results-dir", str(demo_dir / "r"),
                    "--time-range", "0.1", "0.2", "-q"]) == 0
    x = read_mot(demo_dir / "x.mot")
    assert x["time"].iloc[0] == pytest.approx(0.1) and x["time"].iloc[-1] == pytest.approx(0.2)
    assert (demo_dir / "r" / "demo_walk_ik_marker_errors.sto").exists()


ORACLE_READ = """
mot = osim.Storage({mot!r})
errs = osim.TimeSeriesTable({errs!r})
locs = osim.TimeSeriesTable({locs!r})
labels = [mot.getColumnLabels().get(i) for i in range(mot.getColumnLabels().getSize())]
print(json.dumps({{"labels": labels, "rows": mot.getSize(), "deg": mot.isInDegrees(),
                   "errs": list(errs.getColumnLabels()), "err_rows": errs.getNumRows(),
                   "rms0": errs.getDependentColumn("marker_error_RMS")[0], "locs": locs.getNumColumns()}}))
"""


@oracle
def test_opensim_reads_the_files_we_write(demo_dir):
    setup = demo_dir / "demo_walk_IK_Setup.xml"
    setup.write_text(setup.read_text().replace("<report_marker_locations>false", "<report_marker_locations>true"))
    res = run_ik_setup(setup)
    out = run_opensim(ORACLE_READ.format(mot=str(demo_dir / "demo_walk_ik.mot"),
                                         errs=str(demo_dir / "demo_walk_ik_marker_errors.sto"),
                                         locs=str(demo_dir / "demo_walk_ik_model_marker_locations.sto")),
                      cwd=demo_dir)
    assert out["labels"] == ["time"] + res.coordinate_names
    assert out["rows"] == len(res.times) and out["deg"] is True
    assert out["errs"] == ["total_squared_error", "marker_error_RMS", "marker_error_max"]
    assert out["err_rows"] == len(res.times)
    assert out["rms0"] == pytest.approx(res.marker_error_rms[0], abs=1e-8)
    assert out["locs"] == 3 * len(res.marker_names)


@requires_shared
def test_written_files_match_opensim_column_for_column(tmp_path):
    setup = SHARED / "price2019" / "S01" / "ik_setup" / "S01_PSF_T06_IK_Settings.xml"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        run_ik_setup(setup, output=tmp_path / "S01_PSF_T06_ik.mot", results_dir=tmp_path)
    ref = SHARED / "price2019" / "S01" / "reference" / "opensim-4.6-acc1e-8" / "manual"
    for name in ("S01_PSF_T06_ik.mot", "S01_PSF_T06_ik_marker_errors.sto"):
        ours = (tmp_path / name).read_text().splitlines()
        theirs = (ref / name).read_text().splitlines()
        assert len(ours) == len(theirs)
        head = ours.index("endheader") + 2
        assert ours[:head] == theirs[:head]            # identical headers and labels
        for a, b in zip(ours[head:], theirs[head:]):   # same layout: %16.8f, tab-separated
            fa, fb = a.split("\t"), b.split("\t")
            assert len(fa) == len(fb) and all(len(x) == len(y) or len(x) > 16 for x, y in zip(fa, fb))
    e1 = read_mot(tmp_path / "S01_PSF_T06_ik_marker_errors.sto")
    e2 = read_mot(ref / "S01_PSF_T06_ik_marker_errors.sto")
    # OpenSim at accuracy 1e-8 is 0.006° off the optimum in the mtp angles: errors agree to 1 µm
    np.testing.assert_allclose(e1.to_numpy(), e2.to_numpy(), atol=1e-6)


# ------------------------------------------------------------------ bad input
def test_missing_files_list_every_place_tried(demo_dir, monkeypatch, tmp_path_factory):
    setup = demo_dir / "demo_walk_IK_Setup.xml"
    setup.write_text(setup.read_text().replace("demo_walk.trc", "nowhere.trc"))
    elsewhere = tmp_path_factory.mktemp("cwd")
    monkeypatch.chdir(elsewhere)
    with pytest.raises(osimlite.ReadError) as exc:
        run_ik_setup(setup)
    msg = str(exc.value)
    assert "nowhere.trc" in msg and str(demo_dir) in msg and str(elsewhere) in msg and "marker_file" in msg
    assert ik_main([str(setup), "-q"]) == 2   # unusable input (osimlite/cli.py)


def test_unknown_task_names_warn(demo_dir):
    setup = demo_dir / "demo_walk_IK_Setup.xml"
    text = setup.read_text().replace("</objects>", '<IKMarkerTask name="Ghost"><apply>true</apply><weight>1</weight>'
                                     '</IKMarkerTask><IKCoordinateTask name="no_such_q"><apply>true</apply>'
                                     '<weight>1</weight></IKCoordinateTask></objects>')
    setup.write_text(text)
    with pytest.warns(IKWarning) as rec:
        run_ik_setup(setup, write=False)
    msgs = " ".join(str(w.message) for w in rec)
    assert "Ghost" in msgs and "no_such_q" in msgs


def test_trc_sharing_no_marker_is_a_clear_error(demo_dir):
    trc = osimlite.read_trc(demo_dir / "demo_walk.trc")
    other = osimlite.TRCData.from_arrays(trc.times, [f"X{i}" for i in range(trc.n_markers)], trc.positions)
    model = osimlite.read_model(demo_dir / "demo_manual.osim")
    with pytest.raises(IKError, match="share no marker"):
        solve_ik(model, other)


def test_frames_with_no_marker_are_skipped_and_reported(demo_dir):
    trc = osimlite.read_trc(demo_dir / "demo_walk.trc")
    pos = trc.positions.copy()
    pos[5] = np.nan
    pos[9] = np.nan
    data = osimlite.TRCData.from_arrays(trc.times, trc.marker_names, pos)
    model = osimlite.read_model(demo_dir / "demo_manual.osim")
    with pytest.warns(IKWarning, match="skipped"):
        res = solve_ik(model, data)
    assert len(res.times) == trc.n_frames - 2
    np.testing.assert_allclose(res.skipped_times, trc.times[[5, 9]])
    full = solve_ik(model, trc)
    keep = np.setdiff1d(np.arange(trc.n_frames), [5, 9])
    np.testing.assert_allclose(res.coordinates, full.coordinates[keep], atol=1e-6)


def test_no_time_range_solves_whole_file_and_warns(demo_dir):
    setup = demo_dir / "demo_walk_IK_Setup.xml"
    text = setup.read_text()
    start = text.index("<time_range>")
    end = text.index("</time_range>") + len("</time_range>")
    setup.write_text(text[:start] + text[end:])
    with pytest.warns(IKWarning, match="2 s"):
        res = run_ik_setup(setup, write=False)
    assert len(res.times) == osimlite.read_trc(demo_dir / "demo_walk.trc").n_frames


def test_never_overwrites_inputs(demo_dir):
    setup = demo_dir / "demo_walk_IK_Setup.xml"
    before = (demo_dir / "demo_walk.trc").read_bytes()
    with pytest.raises(osimlite.WriteError):
        run_ik_setup(setup, output=demo_dir / "demo_walk.trc")
    assert (demo_dir / "demo_walk.trc").read_bytes() == before


def test_marker_file_may_be_a_sto_table(demo_dir):
    """OpenSim accepts a .sto of marker positions as marker_file: IK on the model-marker
    locations IK itself wrote reproduces them (zero error), in metres."""
    setup = demo_dir / "demo_walk_IK_Setup.xml"
    setup.write_text(setup.read_text().replace("<report_marker_locations>false", "<report_marker_locations>true"))
    first = run_ik_setup(setup)
    locs = demo_dir / "demo_walk_ik_model_marker_locations.sto"
    again = run_ik_setup(setup, markers=locs, write=False)
    assert again.marker_names == first.marker_names
    assert again.marker_error_max.max() < 1e-7
    np.testing.assert_allclose(again.coordinates, first.coordinates, atol=1e-6)
