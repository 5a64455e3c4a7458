"""``osimlite refine --marker-set``: the refined model's markers as an OpenSim <MarkerSet> document
(``scale/markerset.py``'s writer, as OpenSim's Model::writeMarkerFile), read back by OpenSim 4.6 itself
(names, parent frames, locations exact) and carried onto the model with ``Model.updateMarkerSet``
(issue 23)."""
from __future__ import annotations

import numpy as np

import osimlite
from osimlite.scale.markerset import write_marker_set_file
from tests.conftest import copy_demo, oracle
from tests.oracle_util import run_opensim


@oracle
def test_opensim_reads_the_marker_set_and_updates_a_model_with_it(tmp_path):
    d = copy_demo(tmp_path)
    m = osimlite.read_model(d / "demo_manual.osim")
    m.set_marker_location(m.markers[0].name, m.markers[0].location + [0.0123456789, 0, 1e-9 / 3])
    write_marker_set_file(m, tmp_path / "markers.xml")
    got = run_opensim(f"""
ms = osim.MarkerSet({str(tmp_path / "markers.xml")!r})
out = {{}}
for i in range(ms.getSize()):
    mk = ms.get(i)
    loc = mk.get_location()
    out[mk.getName()] = [mk.getSocket("parent_frame").getConnecteePath(), [loc[0], loc[1], loc[2]]]
model = osim.Model({str(d / "demo_manual.osim")!r})
model.updateMarkerSet(ms)
model.initSystem()
k = model.getMarkerSet().get({m.markers[0].name!r}).get_location()
print(json.dumps({{"markers": out, "updated": [k[0], k[1], k[2]]}}))
""")
    assert list(got["markers"]) == m.marker_names
    for mk in m.markers:
        parent, loc = got["markers"][mk.name]
        assert parent == mk.parent_frame
        assert np.array_equal(np.array(loc), mk.location)            # %.17g: exact
    assert np.array_equal(np.array(got["updated"]), m.markers[0].location)


def test_refine_cli_writes_the_marker_set(tmp_path, monkeypatch, capsys):
    from osimlite.refine.__main__ import main
    d = copy_demo(tmp_path)
    monkeypatch.chdir(d)
    assert main(["demo_refine_setup.xml", "--marker-set", "refined_markers.xml"]) == 0
    out = capsys.readouterr().out
    assert out.rstrip().endswith("wrote demo_refined.osim, demo_refine_report.json, demo_refine_report.txt, "
                                 "demo_refine.log, refined_markers.xml")
    refined = osimlite.read_model(d / "demo_refined.osim")
    write_marker_set_file(refined, tmp_path / "expected.xml")
    assert (d / "refined_markers.xml").read_text() == (tmp_path / "expected.xml").read_text()
    assert main(["demo_refine_setup.xml", "--marker-set", "demo_refine_setup.xml"]) == 2   # never over an input
