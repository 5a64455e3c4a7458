"""Writes the bad-input corpus ``formats/bad/`` and its table ``expected.json``.

Every case is a small variation of one valid file (``good/minimal.osim``, ``good/trial.trc``,
``good/coords.mot``, ``good/ik_setup.xml``, written here too). The expected line of each case is
found in the generated text (where the variation was put), not by running the validator.
Run ``python formats/bad/make_corpus.py`` from the repository root after editing a case; the
table drives ``tests/validate/test_bad_corpus.py``. See ``formats/bad/README.md``.
"""
from __future__ import annotations

import json
import re
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
FIX = REPO / "fixtures" / "validate"

MODEL = (FIX / "minimal.osim").read_text()
SETUP = (FIX / "ik_setup.xml").read_text()
_T = (FIX / "trial.trc").read_text().split("\n")
# a 6-marker, 8-frame trial in mm: header (5 lines), blank line 6, rows on lines 7-14
TRIAL = "\n".join([_T[0], _T[1], _T[2].replace("\t30\t", "\t8\t").replace("\t1\t30", "\t1\t8")] + _T[3:6] + _T[6:14]) \
    + "\n"
MOT = ("Coordinates\nversion=1\nnRows=4\nnColumns=3\ninDegrees=yes\nendheader\ntime\tknee_angle\thip_flexion\n"
       "0\t-5\t10\n0.1\t-10\t12\n0.2\t-15\t14\n0.3\t-20\t16\n")

CASES: list[dict] = []


def line_of(text: str, needle: str, nth: int = 0) -> int:
    """1-based line of the ``nth`` occurrence of ``needle`` in ``text``."""
    i = -1
    for _ in range(nth + 1):
        i = text.index(needle, i + 1)
    return text.count("\n", 0, i) + 1


def sub(text: str, old: str, new: str, count: int = 1) -> str:
    assert old in text, old
    return text.replace(old, new, count)


def case(name: str, data: str | bytes, rule: str | None, severity: str | None, line: int | None, why: str,
         opensim: str, **extra) -> None:
    """Write ``name`` and record its expected finding (rule None: no error-level finding at all)."""
    raw = data.encode("utf-8") if isinstance(data, str) else data
    (HERE / name).write_bytes(raw)
    CASES.append(dict(file=name, rule=rule, severity=severity, line=line, why=why, opensim=opensim, **extra))


def trc_rows(text: str) -> list[str]:
    return text.split("\n")


def with_row(text: str, k: int, fn) -> str:
    """``text`` with data row ``k`` (0-based; line 7 + k) replaced by ``fn(row)``."""
    lines = text.split("\n")
    lines[6 + k] = fn(lines[6 + k])
    return "\n".join(lines)


def cell(text: str, k: int, field: int, value: str) -> str:
    """Data row ``k``, tab field ``field`` (0 = Frame#, 1 = Time, 2 = marker 1 X, ...) set to ``value``."""
    def f(row):
        t = row.split("\t")
        t[field] = value
        return "\t".join(t)
    return with_row(text, k, f)


def model_case(name, text, rule, severity, needle, why, opensim, nth=0, **kw):
    if "line" in kw:
        line = kw.pop("line")
    else:
        line = line_of(text if isinstance(text, str) else text.decode("latin-1"), needle, nth) if needle else None
    case(name, text, rule, severity, line, why, opensim, **kw)


# ====================================================================== companions (valid)
(HERE / "good").mkdir(exist_ok=True)
(HERE / "good" / "minimal.osim").write_text(MODEL)
(HERE / "good" / "trial.trc").write_text(TRIAL)
(HERE / "good" / "coords.mot").write_text(MOT)

# ====================================================================== .trc
case("trc_empty.trc", "", "OSL801", "error", 1, "0 bytes: the message says the file is empty", "error")
case("trc_blank_lines_only.trc", "\n\n  \n\t\n", "OSL801", "error", 1, "only blank lines: empty", "error")
case("trc_truncated_header.trc", "\n".join(TRIAL.split("\n")[:3]) + "\n", "OSL801", "error", 3,
     "cut after line 3 of the header", "error")
cut = TRIAL.index("\n", TRIAL.index("\n3\t") + 1) - 40
case("trc_truncated_in_row.trc", TRIAL[:cut], "OSL801", "error", 9,
     "cut in the middle of the third data row (too few fields on line 9)", "error")
case("trc_header_only.trc", "\n".join(TRIAL.split("\n")[:6]) + "\n", "OSL811", "error", 6,
     "complete header, blank line, no data rows", "hangs (no return after 60 s)")
case("trc_header_only_no_blank.trc", "\n".join(TRIAL.split("\n")[:5]) + "\n", "OSL811", "error", 5,
     "complete header, no blank line, no data rows", "hangs")
case("trc_bom.trc", b"\xef\xbb\xbf" + TRIAL.encode(), "OSL813", "error", 1,
     "UTF-8 byte-order mark before PathFileType", "error (TRCFileAdapter.cpp:61)")
case("trc_utf16.trc", TRIAL.encode("utf-16"), "OSL813", "error", 1, "UTF-16 with BOM", "error")
case("trc_utf16le_no_bom.trc", TRIAL.encode("utf-16-le"), "OSL813", "error", 1, "UTF-16-LE without BOM (NUL bytes)",
     "error")
lat = TRIAL.replace("KNEE", "KN\u00c9E")
case("trc_latin1_name.trc", lat.encode("latin-1"), "OSL813", "warning", 4,
     "marker name KN\u00c9E in Latin-1: read as Latin-1, OpenSim compares bytes", "reads it (byte names)")
case("trc_crlf.trc", TRIAL.replace("\n", "\r\n"), None, None, None, "CRLF line endings throughout", "same")
mixed = TRIAL.split("\n")
case("trc_mixed_line_endings.trc", "".join(ln + ("\r\n" if i % 2 else "\n") for i, ln in enumerate(mixed[:-1])),
     None, None, None, "CRLF on every other line", "same")
case("trc_cr_only.trc", TRIAL.replace("\n", "\r"), "OSL801", "error", 1,
     "classic-Mac CR-only line endings: one long line", "error")
case("trc_space_separated.trc", "\n".join(TRIAL.split("\n")[:6] + [" ".join(r.split("\t")) for r in
                                                                    TRIAL.split("\n")[6:]]),
     "OSL802", "error", 7, "every data row separated by spaces", "error (tab-only)")
case("trc_one_row_spaces.trc", with_row(TRIAL, 2, lambda r: " ".join(r.split("\t"))), "OSL802", "error", 9,
     "row 3 separated by spaces, the others by tabs", "error")
hdr = TRIAL.split("\n")
hdr[1] = " ".join(hdr[1].split("\t"))
case("trc_header_spaces.trc", "\n".join(hdr), "OSL802", "error", 2, "header keys (line 2) separated by spaces",
     "error ('Incorrect number of keys')")
case("trc_trailing_tabs.trc", with_row(TRIAL, 1, lambda r: r + "\t\t\t"), "OSL802", "error", None,
     "a row ending in 3 tabs", "error ('Unexpected number of columns')")
case("trc_nan_cells.trc", cell(cell(TRIAL, 1, 2, "NaN"), 1, 3, "NaN"), None, None, None,
     "NaN tokens: a missing marker, not an error", "same")
case("trc_empty_cells.trc", cell(cell(cell(TRIAL, 2, 5, ""), 2, 6, ""), 2, 7, ""), None, None, None,
     "empty cells: a missing marker", "same")
case("trc_inf_cell.trc", cell(TRIAL, 3, 4, "inf"), "OSL812", "error", 10, "an 'inf' coordinate", "reads inf")
case("trc_malformed_number.trc", cell(TRIAL, 2, 2, "12.3.4"), "OSL812", "error", 9,
     "'12.3.4': osimlite reads missing, OpenSim 12.3", "reads 12.3")
case("trc_decimal_comma.trc", cell(TRIAL, 4, 3, "970,5"), "OSL812", "error", 11,
     "decimal comma '970,5'", "reads 970")
case("trc_text_cell.trc", cell(TRIAL, 0, 6, "n/a"), "OSL812", "error", 7, "a text cell 'n/a'", "reads NaN")
case("trc_huge_number.trc", cell(TRIAL, 5, 2, "1e300"), "OSL812", "error", 12, "1e300 mm: out of range",
     "reads it")
case("trc_overflow_number.trc", cell(TRIAL, 5, 2, "1e999"), "OSL812", "error", 12, "1e999 overflows to inf",
     "reads inf")
times = TRIAL.split("\n")
case("trc_time_backwards.trc", cell(TRIAL, 4, 1, "0.01"), "OSL803", "error", 11,
     "time 0.06667 -> 0.01 at row 5", "reads it (IK then fails)")
case("trc_time_duplicate.trc", cell(TRIAL, 3, 1, "0.03333"), "OSL803", "error", 10,
     "row 4 (line 10) repeats the time of row 3", "reads it")
case("trc_time_text.trc", cell(TRIAL, 2, 1, "t=0.03"), "OSL801", "error", 9, "non-numeric time", "reads NaN")
case("trc_duplicate_marker.trc", sub(TRIAL, "\tKNEE\t", "\tTHIGH\t"), "OSL301", "error", 4,
     "marker THIGH named twice", "error")
case("trc_units_Meters.trc", sub(TRIAL, "\tmm\t", "\tMeters\t"), "OSL752", "error", 3,
     "Units=Meters (case-sensitive list)", "table reads it, IK fails 'unspecified units'", also=["OSL751"])
case("trc_units_inches.trc", sub(TRIAL, "\tmm\t", "\tin\t"), "OSL752", "error", 3, "Units=in", "IK fails")
case("trc_units_mismatch.trc", sub(TRIAL, "\tmm\t", "\tm\t"), "OSL751", "error", 3,
     "Units=m but the numbers are mm (a 930 m marker cloud: osimlite's tools refuse it)",
     "reads it (a 1000x too large subject)")
case("trc_numframes_mismatch.trc", sub(TRIAL, "60\t60\t8\t", "60\t60\t80\t"), "OSL802", "warning", 3,
     "NumFrames=80, 8 rows", "ignores NumFrames")
case("trc_nummarkers_mismatch.trc", sub(TRIAL, "\t8\t6\tmm", "\t8\t7\tmm"), "OSL801", "error", 4,
     "NumMarkers=7, 6 names", "error")
case("trc_bad_xyz_labels.trc", sub(TRIAL, "\tZ3\t", "\tW3\t"), "OSL801", "error", 5, "W3 instead of Z3", "error")
case("trc_blank_inside_data.trc", with_row(TRIAL, 3, lambda r: "\n" + r), "OSL802", "warning", 10,
     "a blank line after row 3: the rest is ignored", "stops there too")
case("trc_binary.trc", bytes(range(1, 256)) * 8, "OSL801", "error", 1, "binary bytes (no NUL)", "error")
case("trc_all_markers_missing_frame.trc",
     with_row(TRIAL, 2, lambda r: "\t".join(r.split("\t")[:2] + [""] * 18)), "OSL806", "warning", 9,
     "frame 3 has no marker at all (standalone: IK over it would abort)", "IK aborts")
case("trc_frame_number_text.trc", cell(TRIAL, 1, 0, "two"), None, None, None,
     "Frame# 'two': ignored by both (info)", "ignores Frame#")

# ====================================================================== .mot / .sto
case("mot_empty.mot", "", "OSL801", "error", 1, "0 bytes: the message says the file is empty", "error")
case("mot_no_indegrees.mot", MOT.replace("inDegrees=yes\n", ""), "OSL814", "warning", 5,
     "no inDegrees line", "Storage: isInDegrees false (radians)")
case("mot_row_too_short.mot", sub(MOT, "0.1\t-10\t12\n", "0.1\t-10\n"), "OSL801", "error", 9,
     "row 2 has 2 of 3 fields", "Storage shifts values; table error")
case("mot_row_too_long.mot", sub(MOT, "0.2\t-15\t14\n", "0.2\t-15\t14\t3\n"), "OSL801", "error", 10,
     "row 3 has 4 of 3 fields", "table error")
case("mot_missing_endheader.mot", MOT.replace("endheader\n", ""), "OSL801", "error", None,
     "no endheader line", "error")
case("mot_truncated_header.mot", MOT[:30], "OSL801", "error", None, "cut inside the header", "error")
case("mot_malformed_number.mot", sub(MOT, "\t-15\t", "\t-1.5.0\t"), "OSL812", "error", 10,
     "'-1.5.0'", "reads -1.5")
case("mot_inf.mot", sub(MOT, "\t-15\t", "\tinf\t"), "OSL812", "error", 10, "an infinite coordinate", "reads inf")
case("mot_nan_cells.mot", sub(MOT, "\t-15\t", "\tNaN\t"), None, None, None, "NaN is a number here", "same")
case("mot_time_backwards.mot", sub(MOT, "0.2\t-15", "0.05\t-15"), "OSL803", "error", 10,
     "time 0.1 -> 0.05", "reads it")
case("mot_time_duplicate.mot", sub(MOT, "0.2\t-15", "0.1\t-15"), "OSL803", "error", 10,
     "time 0.1 twice (rows 2 and 3)", "reads it")
case("mot_duplicate_columns.mot", sub(MOT, "time\tknee_angle\thip_flexion", "time\tknee_angle\tknee_angle"),
     "OSL802", "warning", 7, "two columns knee_angle", "keeps both")
case("mot_first_label.mot", sub(MOT, "time\tknee", "frame\tknee"), "OSL801", "error", 7, "first label 'frame'",
     "error")
case("mot_crlf.mot", MOT.replace("\n", "\r\n"), None, None, None, "CRLF", "same")
case("mot_bom.mot", b"\xef\xbb\xbf" + MOT.encode(), None, None, None, "UTF-8 BOM before the name: both read it",
     "same")
case("mot_utf16.mot", MOT.encode("utf-16"), "OSL813", "error", 1, "UTF-16", "error")
case("mot_nrows_mismatch.mot", sub(MOT, "nRows=4", "nRows=40"), "OSL802", "warning", 3, "nRows=40, 4 rows",
     "Storage reads nRows rows")
case("sto_header_only.sto", MOT.replace("inDegrees=yes", "inDegrees=no").split("time\t")[0] +
     "time\tknee_angle\thip_flexion\n", "OSL811", "error", None, "labels but no data rows", "empty table")
case("mot_space_separated.mot", MOT.replace("\t", "   "), None, None, None,
     "runs of spaces: Storage reads it (the table reader does not)", "Storage same")

# ====================================================================== .osim
M = MODEL
case("osim_empty.osim", "", "OSL102", "error", 1, "0 bytes: the message says the file is empty", "error")
case("osim_truncated.osim", M[: len(M) // 2], "OSL102", "error", None, "cut in the middle", "error")
case("osim_utf16.osim", sub(M, 'encoding="UTF-8"', 'encoding="UTF-16"').encode("utf-16"), "OSL813", "error", 1,
     "UTF-16 with declaration: osimlite reads it", "error ('Node was not an Element')")
lat_m = sub(sub(M, 'encoding="UTF-8"', 'encoding="ISO-8859-1"'), '<Marker name="KNEE">', '<Marker name="KN\u00c9E">')
model_case("osim_latin1_declared.osim", lat_m.encode("latin-1"), None, None, None,
           "Latin-1 declared in the XML declaration", "not measured")
model_case("osim_latin1_undeclared.osim", sub(M, '<Marker name="KNEE">', '<Marker name="KN\u00c9E">').encode("latin-1"),
           "OSL102", "warning", None, "Latin-1 bytes in a document declared UTF-8: read as Latin-1",
           "loads it (the name keeps its raw byte)")
case("osim_bom.osim", b"\xef\xbb\xbf" + M.encode(), None, None, None, "UTF-8 BOM before <?xml", "loads it")
case("osim_crlf.osim", M.replace("\n", "\r\n"), None, None, None, "CRLF", "loads it")
case("osim_tabs_and_spaces.osim", re.sub(r"^\t+", lambda m: "  " * len(m.group(0)), M, flags=re.M), None, None, None,
     "indentation with spaces instead of tabs", "loads it")
deep = sub(M, "<Ground name=\"ground\" />", "<Ground name=\"ground\" />" + "<x>" * 3000 + "</x>" * 3000)
case("osim_deeply_nested.osim", deep, "OSL102", "error", None, "3000 nested elements (libxml2 limit 256)",
     "not measured")
model_case("osim_long_attribute.osim", sub(M, '<Body name="tibia">', '<Body name="tibia" note="' + "x" * 20000 + '">'),
           "OSL110", "warning", '<Body name="tibia"', "a 20,000-character attribute", "loads it")
model_case("osim_long_name.osim", sub(M, '<Marker name="ANKLE">', '<Marker name="' + "ANKLE" * 2000 + '">'),
           "OSL110", "warning", '<Marker name="ANKLEANKLE', "a 10,000-character marker name", "loads it")
big = sub(M, "<Ground name=\"ground\" />", "<Ground name=\"ground\" />\n" + ("<!-- padding -->\n" * 3000))
case("osim_enormous.osim", big, "OSL107", "warning", None,
     "above the size limit (the test sets OSIMLITE_VALIDATE_MAX_MB=0.02 for this case)", "loads it", max_mb=0.02)
bl = sub(M, "<OpenSimDocument", '<!DOCTYPE lolz [<!ENTITY lol "lol"><!ENTITY lol2 "&lol;&lol;&lol;&lol;&lol;">'
                                '<!ENTITY lol3 "&lol2;&lol2;&lol2;&lol2;&lol2;">]>\n<OpenSimDocument')
model_case("osim_billion_laughs.osim", bl, "OSL151", "error", "<!DOCTYPE", "nested internal entities", "not run")
xxe = sub(sub(M, "<OpenSimDocument", '<!DOCTYPE x [<!ENTITY xxe SYSTEM "file:///etc/passwd">]>\n<OpenSimDocument'),
          "<force_units>N</force_units>", "<force_units>&xxe;</force_units>")
model_case("osim_xxe.osim", xxe, "OSL151", "error", "<!DOCTYPE", "external entity", "not run", also=["OSL152"])
dtd = sub(M, "<OpenSimDocument", '<!DOCTYPE OpenSimDocument SYSTEM "http://example.com/osim.dtd">\n<OpenSimDocument')
model_case("osim_external_dtd.osim", dtd, "OSL152", "error", "<!DOCTYPE", "external DTD", "not run")
t = sub(M, "<socket_parent_frame>femur_offset</socket_parent_frame>",
        "<socket_parent_frame>/bodyset/thigh</socket_parent_frame>")
model_case("osim_joint_parent_missing.osim", t, "OSL201", "error", "/bodyset/thigh</socket_parent_frame>",
           "knee's parent frame names a body that does not exist", "error", also=["OSL302", "OSL504"])
t = sub(M, "<socket_parent_frame>pelvis_offset</socket_parent_frame>\n\t\t\t\t\t<socket_child_frame>femur_offset",
        "<socket_parent_frame>/bodyset/tibia</socket_parent_frame>\n\t\t\t\t\t<socket_child_frame>femur_offset")
model_case("osim_body_cycle.osim", t, "OSL302", "error", '<Body name="femur">',
           "hip's parent is tibia: femur -> tibia -> femur, not connected to ground", "error (invalid MobilizedBodyIndex)",
           also=["OSL201"])
FOURBAR = """<?xml version="1.0" encoding="UTF-8" ?>
<OpenSimDocument Version="40600">
	<Model name="fourbar">
		<Ground name="ground" />
		<BodySet name="bodyset">
			<objects>
				<Body name="A"><mass>1</mass><mass_center>0 0 0</mass_center><inertia>0.1 0.1 0.1 0 0 0</inertia></Body>
				<Body name="B"><mass>1</mass><mass_center>0 0 0</mass_center><inertia>0.1 0.1 0.1 0 0 0</inertia></Body>
				<Body name="C"><mass>1</mass><mass_center>0 0 0</mass_center><inertia>0.1 0.1 0.1 0 0 0</inertia></Body>
			</objects>
		</BodySet>
		<JointSet name="jointset">
			<objects>
{joints}
			</objects>
		</JointSet>
	</Model>
</OpenSimDocument>
"""


def pin(name, parent, child, py, cy):
    return f"""				<PinJoint name="{name}">
					<socket_parent_frame>{parent}_offset</socket_parent_frame>
					<socket_child_frame>{child}_offset</socket_child_frame>
					<coordinates><Coordinate name="{name}_q"><default_value>0</default_value></Coordinate></coordinates>
					<frames>
						<PhysicalOffsetFrame name="{parent}_offset"><socket_parent>{'/ground' if parent == 'ground' else '/bodyset/' + parent}</socket_parent><translation>{py}</translation><orientation>0 0 0</orientation></PhysicalOffsetFrame>
						<PhysicalOffsetFrame name="{child}_offset"><socket_parent>/bodyset/{child}</socket_parent><translation>{cy}</translation><orientation>0 0 0</orientation></PhysicalOffsetFrame>
					</frames>
				</PinJoint>"""


fb = FOURBAR.format(joints="\n".join([pin("jA", "ground", "A", "0 0 0", "0 1 0"), pin("jB", "A", "B", "0 0 0", "0 1 0"),
                                      pin("jC", "B", "C", "0 0 0", "0 1 0"),
                                      pin("close", "ground", "C", "1 0 0", "0 -1 0")]))
model_case("osim_joint_loop.osim", fb, "OSL303", "warning", '<PinJoint name="close">',
           "a four-bar linkage closed by a fourth PinJoint: valid for OpenSim, not evaluable by osimlite",
           "loads and assembles (measured)")
self_loop = FOURBAR.format(joints=pin("jA", "ground", "A", "0 0 0", "0 1 0") + "\n" +
                           pin("jB", "A", "B", "0 0 0", "0 1 0") + "\n" + pin("jC", "B", "C", "0 0 0", "0 1 0") + "\n"
                           + pin("twist", "C", "C", "0 0 0", "0 1 0").replace("C_offset</socket_child",
                                                                             "C_offset2</socket_child")
                           .replace('<PhysicalOffsetFrame name="C_offset"><socket_parent>/bodyset/C</socket_parent>'
                                    '<translation>0 1 0', '<PhysicalOffsetFrame name="C_offset2"><socket_parent>'
                                    '/bodyset/C</socket_parent><translation>0 1 0'))
model_case("osim_self_loop.osim", self_loop, "OSL303", "error", '<PinJoint name="twist">',
           "a joint whose parent and child frames are both on body C", "not measured")
model_case("osim_unknown_function.osim",
           sub(M, '<LinearFunction name="function">\n\t\t\t\t\t\t\t\t<coefficients>1 0</coefficients>\n'
                  "\t\t\t\t\t\t\t</LinearFunction>", '<CubicBezier name="function"><c>1 0</c></CubicBezier>'),
           "OSL405", "error", "<CubicBezier", "a function type OpenSim does not have", "error")
model_case("osim_duplicate_body.osim", sub(M, '<Body name="tibia">', '<Body name="femur">'), "OSL301", "error",
           '<Body name="femur">', "two bodies femur", "error", nth=1, also=["OSL201", "OSL302"])
model_case("osim_duplicate_coordinate.osim", sub(M, "knee_angle", "hip_flexion", count=-1),
           "OSL301", "error", '<Coordinate name="hip_flexion">', "coordinate hip_flexion in two joints (hip, knee)",
           "loads it, IK runs: an IK task named hip_flexion drives /jointset/hip/hip_flexion, the .mot has two "
           "hip_flexion columns (measured)", nth=1)
_TIBIA = M[M.index('\t\t\t\t<Body name="tibia">'):M.index("</Body>", M.index('<Body name="tibia">')) + len("</Body>\n")]
model_case("osim_body_in_components.osim",
           sub(M.replace(_TIBIA, ""), "\t\t<ConstraintSet", "\t\t<components>\n" + _TIBIA + "\t\t</components>\n"
               "\t\t<ConstraintSet").replace("/bodyset/tibia", "/tibia"), None, None, None,
           "body tibia in the model's <components> (/tibia), not in the BodySet", "loads it: a body at /tibia (measured)")
model_case("osim_gcv_smoothing.osim",
           sub(M, "<SimmSpline name=\"function\">\n\t\t\t\t\t\t\t\t<x>-2.0 -1.2 -0.5 0 0.1</x>\n"
                  "\t\t\t\t\t\t\t\t<y>-0.003 0.002 0.004 0.0 -0.001</y>\n\t\t\t\t\t\t\t</SimmSpline>",
               "<GCVSpline name=\"function\">\n\t\t\t\t\t\t\t\t<half_order>2</half_order>\n"
               "\t\t\t\t\t\t\t\t<error_variance>1e-06</error_variance>\n"
               "\t\t\t\t\t\t\t\t<x>-2.0 -1.6 -1.2 -0.8 -0.5 -0.2 0 0.1</x>\n"
               "\t\t\t\t\t\t\t\t<y>-0.003 -0.0012 0.002 0.0028 0.004 0.0011 0.0 -0.001</y>\n"
               "\t\t\t\t\t\t\t</GCVSpline>"), None, None, None,
           "a TransformAxis GCVSpline that smooths (error_variance 1e-6)", "loads it, fits the smoothing spline "
           "(measured)")
model_case("osim_duplicate_marker.osim", sub(M, '<Marker name="SHANK">', '<Marker name="KNEE">'), "OSL301", "error",
           '<Marker name="KNEE">', "two markers KNEE", "accepts (renames one KNEE_0)", nth=1)
model_case("osim_nan_mass.osim", sub(M, "<mass>7</mass>", "<mass>nan</mass>"), "OSL106", "error", "<mass>nan",
           "mass NaN", "not measured")
model_case("osim_inf_location.osim", sub(M, "<location>0 -0.4 0.05</location>", "<location>0 inf 0.05</location>"),
           "OSL106", "error", "<location>0 inf", "marker location inf", "not measured")
model_case("osim_huge_location.osim", sub(M, "<location>0 -0.4 0.05</location>", "<location>0 -4e30 0.05</location>"),
           "OSL701", "warning", '<Marker name="KNEE">', "a marker 4e30 m from its body", "loads it")
case("osim_binary.osim", bytes(range(1, 256)) * 4, "OSL102", "error", None, "binary bytes", "error")
model_case("osim_no_model.osim", SETUP, "OSL103", "error", "<InverseKinematicsTool", "an IK setup saved as .osim",
           "accepts (empty model)")
model_case("osim_old_version.osim", sub(M, 'Version="40000"', 'Version="10500"'), "OSL104", "error",
           "<OpenSimDocument", "Version 10500", "error")
model_case("osim_inertia_not_pd.osim", sub(M, "<inertia>0.1 0.02 0.1 0 0 0</inertia>",
                                           "<inertia>0.1 0.02 0.1 0.09 0 0</inertia>"), "OSL602", "warning",
           "<inertia>0.1 0.02 0.1 0.09", "inertia with a negative principal moment (xy product too large)",
           "loads it (realizes Dynamics)")
case("osim_mixed_line_endings.osim", "".join(ln + ("\r\n" if i % 3 == 0 else "\n")
                                             for i, ln in enumerate(M.split("\n")[:-1])), None, None, None,
     "CR LF on every third line", "loads it")

# ====================================================================== IK setups (companions in good/)
S = SETUP.replace("<model_file>minimal.osim</model_file>", "<model_file>good/minimal.osim</model_file>") \
    .replace("<marker_file>trial.trc</marker_file>", "<marker_file>good/trial.trc</marker_file>") \
    .replace("<time_range>0 0.4</time_range>", "<time_range>0 0.1</time_range>") \
    .replace("<output_motion_file>trial_ik.mot</output_motion_file>",
             "<output_motion_file>good/trial_ik.mot</output_motion_file>")
(HERE / "good" / "ik_setup.xml").write_text(S.replace("good/", ""))


def setup_case(name, text, rule, severity, needle, why, opensim="not measured", nth=0, **kw):
    model_case(name, text, rule, severity, needle, why, opensim, nth=nth, **kw)


setup_case("setup_missing_model.xml", sub(S, "good/minimal.osim", "good/nope.osim"), "OSL906", "error",
           "<model_file>", "model_file names a file that does not exist", "error")
setup_case("setup_missing_trc.xml", sub(S, "good/trial.trc", "good/nope.trc"), "OSL907", "error", "<marker_file>",
           "marker_file names a file that does not exist", "error")
setup_case("setup_model_is_itself.xml", sub(S, "good/minimal.osim", "setup_model_is_itself.xml"), "OSL103",
           "error", "<InverseKinematicsTool", "model_file points at the setup itself", "error",
           also=["OSL203", "OSL204"])
setup_case("setup_marker_file_is_itself.xml", sub(S, "good/trial.trc", "setup_marker_file_is_itself.xml"), "OSL801",
           "error", None, "marker_file points at the setup itself (read as a motion: no endheader)", "error")
setup_case("setup_taskset_file_is_itself.xml", sub(S, "<IKTaskSet>", '<IKTaskSet file="setup_taskset_file_is_itself.xml">'),
           "OSL901", "error", "<IKTaskSet", "IKTaskSet file= points at the setup itself (no recursion)", "not measured")
setup_case("setup_taskset_file_missing.xml", sub(S, "<IKTaskSet>", '<IKTaskSet file="good/tasks_nope.xml">'), "OSL901",
           "error", "<IKTaskSet", "IKTaskSet file= names a missing file", "error")
setup_case("setup_all_apply_false.xml", S.replace("<apply>true</apply>", "<apply>false</apply>"), "OSL905", "error",
           "<IKTaskSet", "every task apply=false", "runs, tracking every marker with weight 1 (measured)")
setup_case("setup_all_weights_zero.xml", re.sub(r"<weight>[\d.]+</weight>", "<weight>0</weight>", S), "OSL905",
           "error", "<IKTaskSet", "every weight 0", "IK fails (measured)")
setup_case("setup_output_folder_missing.xml", sub(S, "good/trial_ik.mot", "results/none/trial_ik.mot"), "OSL911",
           "error", "<output_motion_file>", "output folder does not exist", "runs, loses the motion (measured)")
setup_case("setup_bad_time_range.xml", sub(S, "<time_range>0 0.1</time_range>", "<time_range>0 abc</time_range>"),
           "OSL901", "error", "<time_range>", "time_range not numbers", "error")
setup_case("setup_time_range_outside.xml", sub(S, "<time_range>0 0.1</time_range>", "<time_range>5 6</time_range>"),
           "OSL902", "error", "<time_range>", "time_range after the end of the trial", "error")
setup_case("setup_unknown_marker_task.xml", sub(S, '<IKMarkerTask name="KNEE">', '<IKMarkerTask name="KNEX">'),
           "OSL203", "error", '<IKMarkerTask name="KNEX">', "a task for a marker the model lacks", "not measured")
setup_case("setup_negative_weight.xml", sub(S, "<weight>10</weight>", "<weight>-10</weight>"), "OSL904", "error",
           "<weight>-10", "a negative weight", "not measured")
setup_case("setup_duplicate_task.xml", sub(S, '<IKMarkerTask name="SACR">', '<IKMarkerTask name="ASIS">'), "OSL301",
           "error", '<IKMarkerTask name="ASIS">', "two tasks for ASIS", "not measured", nth=1, also=["OSL807"])
setup_case("setup_empty.xml", "", "OSL102", "error", None, "0 bytes", "error", line=1)
setup_case("setup_truncated.xml", S[: len(S) // 2], "OSL102", "error", None, "cut in the middle", "error")
case("setup_utf16.xml", sub(S, 'encoding="UTF-8"', 'encoding="UTF-16"').encode("utf-16"), "OSL813", "error", 1,
     "UTF-16 setup", "error")
setup_case("setup_entities.xml", sub(S, "<OpenSimDocument", '<!DOCTYPE x [<!ENTITY m "good/minimal.osim">]>\n'
                                                           "<OpenSimDocument"), "OSL151", "error", "<!DOCTYPE",
           "an internal entity", "not run")

table = {"_doc": "One entry per file of formats/bad/: the finding the validator must report (rule, severity, line; "
                 "rule null = no error-level finding). 'also' lists other error-level rules the file legitimately "
                 "triggers; any other error-level finding fails the test. 'opensim' is what OpenSim 4.6 does with "
                 "the file. Written by make_corpus.py; see README.md.",
         "cases": CASES}
(HERE / "expected.json").write_text(json.dumps(table, indent=1, ensure_ascii=False) + "\n")
print(f"{len(CASES)} cases written to {HERE}")
