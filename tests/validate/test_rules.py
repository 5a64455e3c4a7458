"""Every validation rule: one minimal failing input and one passing input.

Inputs are the small fixtures in ``fixtures/validate/`` mutated as strings and written to
``tmp_path``. ``test_every_rule_has_a_case`` keeps this table complete.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from osimlite.validate import RULES, validate_paths

FIX = Path(__file__).resolve().parents[2] / "fixtures" / "validate"
MODEL = (FIX / "minimal.osim").read_text()
MODEL3 = (FIX / "minimal_3x.osim").read_text()
TRIAL = (FIX / "trial.trc").read_text()
SETUP = (FIX / "ik_setup.xml").read_text()


def sub(text: str, old: str, new: str, count: int = 1) -> str:
    assert old in text, old
    return text.replace(old, new, count)


@dataclass
class Case:
    files: dict[str, str]
    paths: list[str] = field(default_factory=list)
    trc: list[str] = field(default_factory=list)
    setups: list[str] = field(default_factory=list)
    element: str | None = None          # expected substring of the finding's element or message
    severity: str | None = None         # expected severity of the finding
    patch: object = None                # callable(monkeypatch) applied before running

    def run(self, tmp_path: Path, monkeypatch=None):
        for name, text in self.files.items():
            (tmp_path / name).write_text(text)
        if self.patch is not None:
            self.patch(monkeypatch)
        j = lambda xs: [str(tmp_path / x) for x in xs]   # noqa: E731
        return validate_paths(j(self.paths), trc=j(self.trc), setups=j(self.setups))


def model(text: str = MODEL, **kw) -> Case:
    return Case({"model.osim": text}, ["model.osim"], **kw)


def model3(text: str = MODEL3, **kw) -> Case:
    return Case({"model.osim": text}, ["model.osim"], **kw)


def setup(text: str = SETUP, model_text: str = MODEL, trial: str | None = None, **kw) -> Case:
    return Case({"ik_setup.xml": text, "minimal.osim": model_text, "trial.trc": trial or TRIAL},
                ["ik_setup.xml"], **kw)


REFINE = """<?xml version="1.0" encoding="UTF-8" ?>
<OpenSimDocument Version="40000">
	<MarkerRefinementTool name="r">
		<model_file>minimal.osim</model_file>
		<trials><ik_setup_file>ik_setup.xml</ik_setup_file></trials>
		{extra}
	</MarkerRefinementTool>
</OpenSimDocument>
"""


def refine_setup(extra: str, **kw) -> Case:
    """A <MarkerRefinementTool> naming the fixture IK setup (OSL912)."""
    return Case({"refine.xml": REFINE.format(extra=extra), "ik_setup.xml": SETUP, "minimal.osim": MODEL,
                 "trial.trc": TRIAL}, ["refine.xml"], **kw)


def trial(text: str, **kw) -> Case:
    return Case({"trial.trc": text}, ["trial.trc"], **kw)


def pair(trial_text: str = TRIAL, model_text: str = MODEL, **kw) -> Case:
    return Case({"minimal.osim": model_text, "trial.trc": trial_text}, ["minimal.osim"], trc=["trial.trc"], **kw)


# ---------------------------------------------------------------- TRC builders
def _trc_arrays():
    lines = TRIAL.splitlines()
    names = [n for n in lines[3].split("\t")[2:] if n]
    rows = np.array([[float(v) for v in ln.split("\t")] for ln in lines[6:] if ln.strip()])
    return rows[:, 1], names, rows[:, 2:].reshape(len(rows), len(names), 3)


def make_trc(times, names, pos, units="mm", blank_at=None) -> str:
    """OpenSim .trc text; NaN positions are written as empty fields."""
    n, m = len(times), len(names)
    out = ["PathFileType\t4\t(X/Y/Z)\ttrial.trc",
           "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
           f"60\t60\t{n}\t{m}\t{units}\t60\t1\t{n}",
           "Frame#\tTime\t" + "\t\t\t".join(names) + "\t\t",
           "\t\t" + "\t".join(f"X{i}\tY{i}\tZ{i}" for i in range(1, m + 1)), ""]
    for k in range(n):
        vals = ["" if np.isnan(v) else f"{v:.6g}" for v in np.asarray(pos[k]).ravel()]
        out.append(f"{k + 1}\t{times[k]:.5f}\t" + "\t".join(vals))
        if blank_at == k:
            out.append("")
    return "\n".join(out) + "\n"


T, NAMES, POS = _trc_arrays()


def trc_variant(fn=None, units="mm", names=None, times=None, blank_at=None) -> str:
    pos = POS.copy()
    if fn is not None:
        pos = fn(pos)
    return make_trc(T if times is None else times, names or NAMES, pos, units, blank_at)


def _gap(pos, frac, j=2):
    """Marker ``j`` missing in ``frac`` of the frames (all of them for frac >= 1)."""
    pos = pos.copy()
    if frac >= 1:
        pos[:, j, :] = np.nan
    else:
        k = int(round(frac * len(pos)))
        pos[5:5 + k, j, :] = np.nan
    return pos


# ---------------------------------------------------------------- model snippets
FORCESET = ("<ForceSet name=\"forceset\"><objects><CoordinateActuator name=\"act\"><coordinate>hip_flexion</coordinate>"
            "</CoordinateActuator></objects></ForceSet>")
CONTROLLER = ("<ControllerSet name=\"controllerset\"><objects><PrescribedController name=\"ctl\">"
              "<actuator_list>{}</actuator_list></PrescribedController></objects></ControllerSet>")


def with_sets(extra: str, text: str = MODEL) -> str:
    return sub(text, "<MarkerSet name=\"markerset\">", extra + "<MarkerSet name=\"markerset\">")


def boom(mp):
    from osimlite.validate import rules_model

    def explode(mx, rep):
        raise RuntimeError("kaboom")
    mp.setattr(rules_model, "XML_CHECKS", [explode] + list(rules_model.XML_CHECKS))


def tiny_limit(mp):
    from osimlite.validate import xmldoc
    mp.setattr(xmldoc, "MAX_BYTES", 100)


def unloadable(mp):
    from osimlite.errors import ReadError
    from osimlite.formats import osim

    def fail(data, path=None):
        raise ReadError("something osimlite cannot handle", path=path)
    mp.setattr(osim, "read_model_bytes", fail)


SCALE_TOOL = '<?xml version="1.0"?>\n<OpenSimDocument Version="40000"><ScaleTool name="s"/></OpenSimDocument>\n'
# an OpenSim document the validator does not check in depth (ScaleTool setups are checked now: OSL95x)
EXTERNAL_LOADS = ('<?xml version="1.0"?>\n<OpenSimDocument Version="40000"><ExternalLoads name="x"/>'
                  '</OpenSimDocument>\n')
MM_MODEL = MODEL
for _a, _b in (("<translation>-0.07 -0.07 0.08</translation>", "<translation>-70 -70 80</translation>"),
               ("<translation>0 -0.4 0</translation>", "<translation>0 -400 0</translation>"),
               ("<mass_center>0 -0.17 0</mass_center>", "<mass_center>0 -170 0</mass_center>"),
               ("<mass_center>0 -0.18 0</mass_center>", "<mass_center>0 -180 0</mass_center>"),
               ("<mass_center>-0.07 0 0</mass_center>", "<mass_center>-70 0 0</mass_center>")):
    MM_MODEL = MM_MODEL.replace(_a, _b)

# knee rotation1's function, the first TransformAxis function in the knee
KNEE_R1 = """<coordinates>knee_angle</coordinates>
							<axis>0 0 1</axis>
							<LinearFunction name="function">
								<coefficients>1 0</coefficients>
							</LinearFunction>"""
SPLINE_X = "<x>-2.0 -1.2 -0.5 0 0.1</x>"
SPLINE_Y = "<y>-0.003 0.002 0.004 0.0 -0.001</y>"
FROM_FILE = """<IKCoordinateTask name="knee_angle">
					<apply>true</apply>
					<weight>0.1</weight>
					<value_type>from_file</value_type>
				</IKCoordinateTask>"""
DEFAULT_TASK = """<IKCoordinateTask name="knee_angle">
					<apply>true</apply>
					<weight>0.1</weight>
					<value_type>default_value</value_type>
				</IKCoordinateTask>"""
MOT = ("Coordinates\nversion=1\nnRows=2\nnColumns=2\ninDegrees=yes\nendheader\ntime\tknee_angle\n"
       "0\t-5\n0.5\t-10\n")

SCALE = """<?xml version="1.0" encoding="UTF-8" ?>
<OpenSimDocument Version="40000">
	<ScaleTool name="subject">
		<mass>70</mass>
		<GenericModelMaker><model_file>minimal.osim</model_file></GenericModelMaker>
		<ModelScaler>
			<apply>true</apply>
			<scaling_order> measurements </scaling_order>
			<MeasurementSet><objects>
				<Measurement name="thigh"><apply>true</apply>
					<MarkerPairSet><objects><MarkerPair><markers> THIGH KNEE </markers></MarkerPair></objects></MarkerPairSet>
					<BodyScaleSet><objects><BodyScale name="femur"><axes> X Y Z </axes></BodyScale></objects></BodyScaleSet>
				</Measurement>
			</objects></MeasurementSet>
			<marker_file>trial.trc</marker_file>
			<time_range> 0 0.4 </time_range>
			<output_model_file>scaled.osim</output_model_file>
		</ModelScaler>
		<MarkerPlacer>
			<apply>true</apply>
			<IKTaskSet><objects>
				<IKMarkerTask name="ASIS"><apply>true</apply><weight>10</weight></IKMarkerTask>
				<IKMarkerTask name="KNEE"><apply>true</apply><weight>1</weight></IKMarkerTask>
				<IKCoordinateTask name="knee_angle"><apply>true</apply><weight>1</weight></IKCoordinateTask>
			</objects></IKTaskSet>
			<marker_file>trial.trc</marker_file>
			<time_range> 0 0.4 </time_range>
			<output_model_file>placed.osim</output_model_file>
		</MarkerPlacer>
	</ScaleTool>
</OpenSimDocument>
"""


def scale_setup(edit=lambda t: t, trial_text: str | None = None, **kw) -> Case:
    """A <ScaleTool> on the fixture model and trial (OSL951-OSL961)."""
    return Case({"scale.xml": edit(SCALE), "minimal.osim": MODEL, "trial.trc": trial_text or TRIAL}, ["scale.xml"],
                **kw)


def _nan_trial() -> str:
    t, names, pos = _trc_arrays()
    pos = pos.copy()
    pos[3, names.index("KNEE")] = np.nan
    return make_trc(t, names, pos)


CASES: dict[str, tuple[Case, Case]] = {
    "OSL000": (model(patch=boom), model()),
    "OSL101": (Case({}, ["missing.osim"]), model()),
    "OSL102": (model(sub(MODEL, "</Model>", "")), model()),
    "OSL103": (model(sub(sub(MODEL, "<OpenSimDocument Version=\"40000\">", "<Foo>"), "</OpenSimDocument>", "</Foo>")),
               model()),
    "OSL104": (model(sub(MODEL, 'Version="40000"', 'Version="10900"')), model()),
    "OSL105": (model(sub(MODEL, 'Version="40000"', 'Version="40700"'), severity="warning"), model()),
    "OSL106": (model(sub(MODEL, "<mass>7</mass>", "<mass>heavy</mass>"), element="/bodyset/femur/mass"), model()),
    "OSL107": (model(patch=tiny_limit), model()),
    "OSL108": (Case({"loads.xml": EXTERNAL_LOADS}, ["loads.xml"]), setup()),
    "OSL109": (model(patch=unloadable), model()),
    "OSL110": (model(sub(MODEL, '<Body name="femur">', '<Body name="femur" note="' + "x" * 5000 + '">'),
                     element="/bodyset/femur"), model()),
    "OSL151": (model(sub(MODEL, "<OpenSimDocument", '<!DOCTYPE x [<!ENTITY a "aaaa">]>\n<OpenSimDocument')), model()),
    "OSL152": (model(sub(MODEL, "<OpenSimDocument", '<!DOCTYPE OpenSimDocument SYSTEM "http://x/y.dtd">\n'
                                                    "<OpenSimDocument")), model()),
    "OSL201": (model(sub(MODEL, "<socket_parent_frame>/bodyset/femur</socket_parent_frame>",
                         "<socket_parent_frame>/bodyset/femurX</socket_parent_frame>"),
                     element="/markerset/THIGH/socket_parent_frame"), model()),
    "OSL202": (model(sub(MODEL, "<coordinates>knee_angle</coordinates>", "<coordinates>knee_anglX</coordinates>"),
                     element="/jointset/knee/SpatialTransform/rotation1"), model()),
    "OSL203": (setup(sub(SETUP, '<IKMarkerTask name="KNEE">', '<IKMarkerTask name="KNEX">'),
                     element="/InverseKinematicsTool/IKTaskSet/KNEX"), setup()),
    "OSL204": (setup(sub(SETUP, '<IKCoordinateTask name="knee_angle">', '<IKCoordinateTask name="knee_anglX">'),
                     element="knee_anglX"), setup()),
    "OSL205": (model(with_sets(FORCESET + CONTROLLER.format("act2")), element="actuator_list"),
               model(with_sets(FORCESET + CONTROLLER.format("act")))),
    "OSL301": (model(sub(MODEL, '<Marker name="SACR">', '<Marker name="ASIS">'), element="/markerset/ASIS"), model()),
    "OSL302": (model(sub(MODEL, "</objects>\n\t\t</BodySet>",
                         "<Body name=\"foot\"><mass>1</mass><inertia>0.01 0.01 0.01 0 0 0</inertia></Body>"
                         "</objects>\n\t\t</BodySet>"), element="/bodyset/foot"), model()),
    "OSL303": (model(sub(MODEL, "\t\t\t</objects>\n\t\t</JointSet>",
                         "<WeldJoint name=\"extra\"><socket_parent_frame>/ground</socket_parent_frame>"
                         "<socket_child_frame>/bodyset/tibia</socket_child_frame></WeldJoint>"
                         "\t\t\t</objects>\n\t\t</JointSet>"), element="/jointset/extra", severity="warning"),
               model()),
    "OSL304": (model(sub(MODEL, "<axis>1 0 0</axis>", "<axis>0 0 2</axis>"),
                     element="/jointset/ground_pelvis/SpatialTransform/rotation2"), model()),
    "OSL305": (model(sub(MODEL, "<ConstraintSet name=\"constraintset\">\n\t\t\t<objects />",
                         "<ConstraintSet name=\"constraintset\">\n\t\t\t<objects><ConstantDistanceConstraint name=\"weld\">"
                         "<isEnforced>true</isEnforced></ConstantDistanceConstraint></objects>"), element="/constraintset/weld"),
               model(sub(MODEL, "<ConstraintSet name=\"constraintset\">\n\t\t\t<objects />",
                         "<ConstraintSet name=\"constraintset\">\n\t\t\t<objects><ConstantDistanceConstraint name=\"weld\">"
                         "<isEnforced>false</isEnforced></ConstantDistanceConstraint></objects>")))
    ,
    "OSL306": (model(with_sets(FORCESET), severity="info"), model()),
    "OSL307": (model(sub(MODEL, "</Coordinate>\n\t\t\t\t\t</coordinates>\n\t\t\t\t\t<frames>\n\t\t\t\t\t\t"
                                "<PhysicalOffsetFrame name=\"pelvis_offset\">\n\t\t\t\t\t\t\t<socket_parent>"
                                "/bodyset/pelvis</socket_parent>\n\t\t\t\t\t\t\t<translation>-0.07",
                         "</Coordinate><Coordinate name=\"hip_extra\"/>\n\t\t\t\t\t</coordinates>\n\t\t\t\t\t"
                         "<frames>\n\t\t\t\t\t\t<PhysicalOffsetFrame name=\"pelvis_offset\">\n\t\t\t\t\t\t\t"
                         "<socket_parent>/bodyset/pelvis</socket_parent>\n\t\t\t\t\t\t\t<translation>-0.07"),
                     element="/jointset/hip"), model()),
    "OSL401": (model(sub(MODEL, KNEE_R1, "<coordinates>knee_angle</coordinates>\n\t\t\t\t\t\t\t<axis>0 0 1</axis>"),
                     element="/jointset/knee/SpatialTransform/rotation1"), model()),
    "OSL402": (model(sub(MODEL, SPLINE_X, "<x>-2.0 -1.2 -1.2 0 0.1</x>"),
                     element="/jointset/knee/SpatialTransform/translation1"), model()),
    "OSL403": (model(sub(MODEL, SPLINE_Y, "<y>-0.003 0.002 0.004 0.0</y>")), model()),
    "OSL404": (model(sub(sub(MODEL, SPLINE_X, "<x>0</x>"), SPLINE_Y, "<y>0</y>")), model()),
    "OSL405": (model(sub(MODEL, '<LinearFunction name="function">\n\t\t\t\t\t\t\t\t<coefficients>1 0</coefficients>\n'
                                "\t\t\t\t\t\t\t</LinearFunction>",
                         '<FancyFunction name="function"><a>1</a></FancyFunction>')), model()),
    "OSL406": (model(sub(MODEL, "<coefficients>1 0</coefficients>", "<coefficients>1 abc</coefficients>")), model()),
    "OSL501": (model(sub(MODEL, "<default_value>0</default_value>\n\t\t\t\t\t\t\t<range>-1 2</range>",
                         "<default_value>3</default_value>\n\t\t\t\t\t\t\t<range>-1 2</range>"),
                     element="/jointset/hip/hip_flexion/default_value", severity="error"), model()),
    "OSL502": (model(sub(MODEL, "<range>-2.0 0.1</range>", "<range>0.1 -2.0</range>")), model()),
    "OSL503": (model(sub(MODEL, "<clamped>false</clamped>", "<clamped>false</clamped><prescribed>true</prescribed>")),
               model()),
    "OSL504": (model(sub(MODEL, "<range>-2.0 0.1</range>\n\t\t\t\t\t\t</Coordinate>",
                         "<range>-2.0 0.1</range>\n\t\t\t\t\t\t</Coordinate><Coordinate name=\"knee_extra\"/>"),
                     element="knee_extra"), model()),
    "OSL601": (model(sub(MODEL, "<mass>7</mass>", "<mass>-7</mass>")), model()),
    "OSL602": (model(sub(MODEL, "<inertia>0.1 0.02 0.1 0 0 0</inertia>", "<inertia>0.1 -0.02 0.1 0 0 0</inertia>"),
                     element="/bodyset/femur/inertia"), model()),
    "OSL603": (model(sub(MODEL, "<inertia>0.1 0.02 0.1 0 0 0</inertia>", "<inertia>0.01 0.02 0.1 0 0 0</inertia>"),
                     element="/bodyset/femur/inertia"), model()),
    "OSL701": (model(sub(MODEL, "<location>0.02 -0.2 0.07</location>", "<location>0.02 -2.0 0.07</location>"),
                     element="/markerset/THIGH"), model()),
    "OSL702": (model(sub(MODEL, "<socket_parent_frame>/bodyset/tibia</socket_parent_frame>",
                         "<socket_parent_frame>/ground</socket_parent_frame>")), model()),
    "OSL751": (trial(trc_variant(units="m")), trial(TRIAL)),
    "OSL752": (trial(sub(TRIAL, "\tmm\t", "\tMeters\t")), trial(TRIAL)),
    "OSL753": (model(sub(MODEL, "<length_units>meters</length_units>", "<length_units>millimeters</length_units>")),
               model()),
    "OSL754": (model(MM_MODEL), model()),
    "OSL755": (pair(trc_variant(lambda p: p * 1000)), pair()),
    "OSL801": (trial(sub(TRIAL, "DataRate\tCameraRate", "Rate\tCameraRate")), trial(TRIAL)),
    "OSL802": (trial(trc_variant(blank_at=20)), trial(TRIAL)),
    "OSL803": (trial(trc_variant(times=np.r_[T[:10], T[9:-1]])), trial(TRIAL)),
    "OSL804": (trial(trc_variant(lambda p: _gap(p, 1.0)), element="THIGH"), trial(trc_variant(lambda p: _gap(p, 0.05)))),
    "OSL805": (trial(trc_variant(lambda p: _gap(p, 0.3)), element="THIGH"), trial(trc_variant(lambda p: _gap(p, 0.05)))),
    "OSL806": (setup(trial=trc_variant(lambda p: np.where(np.arange(len(p))[:, None, None] == 4, np.nan, p))),
               setup(trial=trc_variant(lambda p: np.where(np.arange(len(p))[:, None, None] == 28, np.nan, p)))),
    "OSL807": (setup(trial=trc_variant(lambda p: p[:, :5], names=NAMES[:5]), element="ANKLE"), setup()),
    "OSL808": (pair(trc_variant(names=NAMES[:5] + ["EXTRA"]), severity="info"), pair()),
    "OSL809": (pair(trc_variant(names=[n.lower() for n in NAMES])), pair()),
    "OSL810": (pair(trc_variant(lambda p: p[:, :5], names=NAMES[:5]), severity="info"), pair()),
    "OSL811": (trial("\n".join(TRIAL.split("\n")[:6]) + "\n", severity="error"), trial(TRIAL)),
    "OSL812": (trial(sub(TRIAL, "\t53.33\t", "\t12.3.4\t"), element="ASIS X", severity="error"), trial(TRIAL)),
    "OSL813": (trial("\ufeff" + TRIAL, severity="error"), trial(TRIAL)),
    "OSL814": (Case({"m.mot": MOT.replace("inDegrees=yes\n", "")}, ["m.mot"], element="inDegrees"),
               Case({"m.mot": MOT}, ["m.mot"])),
    "OSL901": (setup(sub(SETUP, "<accuracy>1e-05</accuracy>", "<accuracy>abc</accuracy>")), setup()),
    "OSL902": (setup(sub(SETUP, "<time_range>0 0.4</time_range>", "<time_range>5 6</time_range>"), severity="error"),
               setup()),
    "OSL903": (setup(sub(SETUP, "<time_range>0 0.4</time_range>", ""), trial=trc_variant(times=T * 10)), setup()),
    "OSL904": (setup(sub(SETUP, "<weight>10</weight>", "<weight>0</weight>"), element="ASIS"), setup()),
    "OSL905": (setup(SETUP.replace("<apply>true</apply>", "<apply>false</apply>"), severity="error"), setup()),
    "OSL906": (setup(sub(SETUP, "<model_file>minimal.osim</model_file>", "<model_file>nope.osim</model_file>"),
                     element="/InverseKinematicsTool/model_file"), setup()),
    "OSL907": (setup(sub(SETUP, "<marker_file>trial.trc</marker_file>", "<marker_file>nope.trc</marker_file>")),
               setup()),
    "OSL908": (setup(sub(SETUP, DEFAULT_TASK, FROM_FILE)),
               Case({"ik_setup.xml": sub(sub(SETUP, DEFAULT_TASK, FROM_FILE), "<coordinate_file>Unassigned",
                                         "<coordinate_file>coords.mot"), "minimal.osim": MODEL, "trial.trc": TRIAL,
                     "coords.mot": MOT}, ["ik_setup.xml"])),
    "OSL909": (setup(severity="info"), Case({}, [], setups=["ik_setup.xml"])),
    "OSL910": (setup(model_text=sub(MODEL, "<range>-2.0 0.1</range>", "<range>-2.0 0.1</range><locked>true</locked>")),
               setup()),
    "OSL911": (setup(sub(SETUP, "<output_motion_file>trial_ik.mot", "<output_motion_file>nodir/trial_ik.mot"),
                     element="/InverseKinematicsTool/output_motion_file", severity="error"), setup()),
    "OSL912": (refine_setup("<tilt_weight>1O</tilt_weight>", element="/MarkerRefinementTool/tilt_weight"),
               refine_setup("<tilt_weight>10</tilt_weight>")),
    "OSL951": (scale_setup(lambda t: t.replace("<model_file>minimal.osim", "<model_file>nope.osim"), severity="error"),
               scale_setup()),
    "OSL952": (scale_setup(lambda t: t.replace("<apply>true</apply>\n\t\t\t<scaling", "<apply>false</apply>\n\t\t\t<scaling")
                           .replace("<apply>true</apply>\n\t\t\t<IKTaskSet>", "<apply>false</apply>\n\t\t\t<IKTaskSet>"),
                           severity="error"), scale_setup()),
    "OSL953": (scale_setup(lambda t: t.replace("<mass>70</mass>", "<mass>0</mass>"), element="/ScaleTool/mass"),
               scale_setup()),
    "OSL954": (scale_setup(lambda t: t.replace("THIGH KNEE", "THIGH KNE"), element="thigh"), scale_setup()),
    "OSL955": (scale_setup(trial_text=_nan_trial(), element="thigh"), scale_setup()),
    "OSL956": (scale_setup(lambda t: t.replace("<MarkerPair><markers> THIGH KNEE </markers></MarkerPair>", "")),
               scale_setup()),
    "OSL957": (scale_setup(lambda t: t.replace('<BodyScale name="femur">', '<BodyScale name="femurr">')),
               scale_setup()),
    "OSL958": (scale_setup(lambda t: t.replace("<time_range> 0 0.4 </time_range>\n\t\t\t<output_model_file>placed",
                                               "<time_range> 7 8 </time_range>\n\t\t\t<output_model_file>placed"),
                           element="/ScaleTool/MarkerPlacer/time_range", severity="error"), scale_setup()),
    "OSL959": (scale_setup(lambda t: t.replace('<IKCoordinateTask name="knee_angle">', '<IKCoordinateTask name="knee">'),
                           element="knee", severity="error"), scale_setup()),
    "OSL960": (scale_setup(lambda t: t.replace('<IKMarkerTask name="KNEE">', '<IKMarkerTask name="KNE">')),
               scale_setup()),
    "OSL961": (scale_setup(lambda t: t.replace("<output_model_file>scaled.osim", "<output_model_file>minimal.osim"),
                           severity="error"), scale_setup()),
}


def _matching(findings, rule):
    return [f for f in findings if f.rule == rule]


def test_every_rule_has_a_case():
    assert set(CASES) == set(RULES)


@pytest.mark.parametrize("rule", sorted(CASES))
def test_rule_fails_on_bad_input(rule, tmp_path, monkeypatch):
    bad, _ = CASES[rule]
    if rule == "OSL909":
        (tmp_path / "sub").mkdir()
        tmp_path = tmp_path / "sub"
    findings = bad.run(tmp_path, monkeypatch)
    hits = _matching(findings, rule)
    assert hits, f"{rule} not reported; got {[(f.rule, f.message) for f in findings]}"
    f = hits[0]
    assert f.message and f.hint and f.file
    if bad.element:
        assert any(bad.element in (h.element or "") or bad.element in h.message for h in hits), \
            [(h.element, h.message) for h in hits]
    if bad.severity:
        assert any(h.severity == bad.severity for h in hits), [(h.severity, h.message) for h in hits]
    assert not _matching(findings, "OSL000") or rule == "OSL000", [f.message for f in findings if f.rule == "OSL000"]


@pytest.mark.parametrize("rule", sorted(CASES))
def test_rule_passes_on_good_input(rule, tmp_path, monkeypatch):
    _, good = CASES[rule]
    if rule == "OSL909":
        # the setup and its files in the working directory: nothing to report
        for name, text in {"ik_setup.xml": SETUP, "minimal.osim": MODEL, "trial.trc": TRIAL}.items():
            (tmp_path / name).write_text(text)
        monkeypatch.chdir(tmp_path)
        findings = validate_paths([], setups=["ik_setup.xml"])
    else:
        findings = good.run(tmp_path, monkeypatch)
    assert not _matching(findings, rule), [(f.rule, f.message) for f in _matching(findings, rule)]
    assert not _matching(findings, "OSL000"), [f.message for f in findings if f.rule == "OSL000"]


# ---------------------------------------------------------------- extra coverage of variants
def test_fixtures_are_clean(tmp_path, monkeypatch):
    monkeypatch.chdir(FIX)
    findings = validate_paths(["minimal.osim", "minimal_3x.osim"], setups=["ik_setup.xml"])
    assert findings == [], [(f.rule, f.message) for f in findings]


@pytest.mark.parametrize("old,new,rule,element", [
    ("<body>femur</body>", "<body>femurX</body>", "OSL201", "/markerset/KNEE/body"),
    ("<parent_body>pelvis</parent_body>", "<parent_body>pelvisX</parent_body>", "OSL201", "/jointset/hip/parent_body"),
    ("<coordinates>pelvis_ty</coordinates>", "<coordinates>pelvis_tX</coordinates>", "OSL202",
     "/jointset/ground_pelvis/SpatialTransform/translation2"),
    ("<Marker name=\"KNEE\">", "<Marker name=\"ASIS\">", "OSL301", "/markerset/ASIS"),
    ("<inertia_yy>0.02</inertia_yy>", "<inertia_yy>-0.02</inertia_yy>", "OSL602", "/bodyset/femur"),
    ("<default_value>0</default_value>\n\t\t\t\t\t\t\t\t\t\t<range>-1 2</range>",
     "<default_value>5</default_value>\n\t\t\t\t\t\t\t\t\t\t<range>-1 2</range>", "OSL501", "/jointset/hip/hip_flexion"),
])
def test_3x_variants(old, new, rule, element, tmp_path):
    findings = model3(sub(MODEL3, old, new)).run(tmp_path)
    hits = _matching(findings, rule)
    assert hits and any(element in (h.element or "") for h in hits), [(f.rule, f.element, f.message) for f in findings]


def test_default_outside_range_unclamped_is_warning(tmp_path):
    text = sub(MODEL, "<default_value>0</default_value>\n\t\t\t\t\t\t\t<range>-1.57 1.57</range>",
               "<default_value>2</default_value>\n\t\t\t\t\t\t\t<range>-1.57 1.57</range>")
    hits = _matching(model(text).run(tmp_path), "OSL501")
    assert hits and hits[0].severity == "warning"


def test_coupler_names_missing_coordinate(tmp_path):
    text = sub(MODEL, "<ConstraintSet name=\"constraintset\">\n\t\t\t<objects />",
               "<ConstraintSet name=\"constraintset\">\n\t\t\t<objects><CoordinateCouplerConstraint name=\"cc\">"
               "<coupled_coordinates_function><LinearFunction><coefficients>1 0</coefficients></LinearFunction>"
               "</coupled_coordinates_function><independent_coordinate_names>hip_flexion</independent_coordinate_names>"
               "<dependent_coordinate_name>knee_anglX</dependent_coordinate_name></CoordinateCouplerConstraint>"
               "</objects>")
    hits = _matching(model(text).run(tmp_path), "OSL202")
    assert hits and "/constraintset/cc/dependent_coordinate_name" == hits[0].element


def test_joint_parent_missing(tmp_path):
    text = sub(MODEL, "<socket_parent_frame>femur_offset</socket_parent_frame>",
               "<socket_parent_frame>femur_offsetX</socket_parent_frame>")
    findings = model(text).run(tmp_path)
    hits = _matching(findings, "OSL201")
    assert hits and hits[0].element == "/jointset/knee/socket_parent_frame"
    assert not _matching(findings, "OSL302")           # not double-reported as a missing joint


def test_unknown_joint_type_is_error(tmp_path):
    text = MODEL.replace("PinJoint", "MysteryJoint")
    hits = _matching(model(text).run(tmp_path), "OSL305")
    assert hits and hits[0].severity == "error" and hits[0].element == "/jointset/hip"


def test_many_problems_are_all_reported(tmp_path):
    text = sub(MODEL, "<mass>7</mass>", "<mass>-7</mass>")
    text = sub(text, "<range>-2.0 0.1</range>", "<range>0.1 -2.0</range>")
    text = sub(text, SPLINE_Y, "<y>1 2</y>")
    text = sub(text, "<socket_parent_frame>/bodyset/femur</socket_parent_frame>",
               "<socket_parent_frame>/bodyset/nope</socket_parent_frame>")
    rules = {f.rule for f in model(text).run(tmp_path)}
    assert {"OSL601", "OSL502", "OSL403", "OSL201"} <= rules


def test_time_range_partly_outside_is_warning(tmp_path):
    hits = _matching(setup(sub(SETUP, "<time_range>0 0.4</time_range>", "<time_range>0 10</time_range>")).run(tmp_path),
                     "OSL902")
    assert hits and hits[0].severity == "warning"


def test_every_weight_zero_is_error(tmp_path):
    import re
    hits = _matching(setup(re.sub(r"<weight>[\d.]+</weight>", "<weight>0</weight>", SETUP)).run(tmp_path), "OSL905")
    assert hits and hits[0].severity == "error" and "weight 0" in hits[0].message


def test_negative_weight_is_error(tmp_path):
    hits = _matching(setup(sub(SETUP, "<weight>10</weight>", "<weight>-1</weight>")).run(tmp_path), "OSL904")
    assert hits and hits[0].severity == "error"


def test_select_and_ignore(tmp_path):
    text = sub(MODEL, "<mass>7</mass>", "<mass>-7</mass>")
    (tmp_path / "m.osim").write_text(text)
    p = [str(tmp_path / "m.osim")]
    assert {f.rule for f in validate_paths(p, select="OSL6")} == {"OSL601"}
    assert not validate_paths(p, ignore=["inertia"])
    with pytest.raises(ValueError):
        validate_paths(p, select="OSL999")


@pytest.mark.parametrize("text", [
    "", "<", "<OpenSimDocument>", "\x00\x01\x02", "<OpenSimDocument Version='40000'><Model/></OpenSimDocument>",
    "<OpenSimDocument Version='40000'><Model><BodySet><objects><Body/></objects></BodySet></Model></OpenSimDocument>",
    "<OpenSimDocument Version='40000'><Model><JointSet><objects><PinJoint name='j'/></objects></JointSet></Model>"
    "</OpenSimDocument>",
    "<OpenSimDocument Version='x'><Model><MarkerSet><objects><Marker name='m'><location>a</location></Marker>"
    "</objects></MarkerSet></Model></OpenSimDocument>",
])
def test_garbage_models_never_crash(text, tmp_path):
    (tmp_path / "g.osim").write_text(text)
    findings = validate_paths([str(tmp_path / "g.osim")])
    assert not _matching(findings, "OSL000"), [f.message for f in findings]


@pytest.mark.parametrize("text", ["", "PathFileType\n", "PathFileType\t4\n" * 7, TRIAL[: len(TRIAL) // 2]])
def test_garbage_trials_never_crash(text, tmp_path):
    (tmp_path / "g.trc").write_text(text)
    (tmp_path / "g.mot").write_text(text)
    findings = validate_paths([str(tmp_path / "g.trc"), str(tmp_path / "g.mot")])
    assert not _matching(findings, "OSL000"), [f.message for f in findings]


def test_directory_is_searched(tmp_path):
    for name, text in {"ik_setup.xml": SETUP, "minimal.osim": MODEL, "trial.trc": trc_variant(lambda p: _gap(p, 0.5)),
                       "notes.xml": "<notes/>"}.items():
        (tmp_path / name).write_text(text)
    findings = validate_paths([str(tmp_path)])
    assert _matching(findings, "OSL805")
    bad = [f for f in findings if f.rule == "OSL103"]
    assert all(f.severity == "info" for f in bad)      # a foreign .xml found in a directory is only noted


@pytest.mark.parametrize("body,severity", [("femur", "warning"), ("tibia", "warning")])
def test_zero_mass_on_moving_body_is_warning(body, severity, tmp_path):
    mass = {"femur": "<mass>7</mass>", "tibia": "<mass>3</mass>"}[body]
    hits = _matching(model(sub(MODEL, mass, "<mass>0</mass>")).run(tmp_path), "OSL601")
    assert hits and hits[0].severity == severity and hits[0].element == f"/bodyset/{body}/mass"


def test_zero_inertia_with_mass_is_info_and_singular_a_warning(tmp_path):
    """A point mass (zero inertia, OpenSim's double pendulum) is a valid idealisation: info; a
    singular non-zero inertia (leg39's toes) stays a warning."""
    hits = _matching(model(sub(MODEL, "<inertia>0.1 0.02 0.1 0 0 0</inertia>", "<inertia>0 0 0 0 0 0</inertia>"))
                     .run(tmp_path), "OSL602")
    assert hits and hits[0].severity == "info"
    (tmp_path / "b").mkdir()
    hits = _matching(model(sub(MODEL, "<inertia>0.1 0.02 0.1 0 0 0</inertia>", "<inertia>0 0 0.1 0 0 0</inertia>"))
                     .run(tmp_path / "b"), "OSL602")
    assert hits and hits[0].severity == "warning"


def test_setup_in_osim_is_not_a_model(tmp_path):
    hits = _matching(model(SETUP).run(tmp_path), "OSL103")
    assert hits and hits[0].severity == "error"


def test_jointless_body_reported_next_to_dangling_joint(tmp_path):
    text = sub(MODEL, "<socket_child_frame>tibia_offset</socket_child_frame>",
               "<socket_child_frame>tibia_offsetX</socket_child_frame>")
    text = sub(text, "</objects>\n\t\t</BodySet>",
               "<Body name=\"foot\"><mass>1</mass><inertia>0.01 0.01 0.01 0 0 0</inertia></Body></objects>\n\t\t</BodySet>")
    findings = model(text).run(tmp_path)
    assert [f.element for f in _matching(findings, "OSL302")] == ["/bodyset/foot"]
    assert _matching(findings, "OSL201")


def test_3x_function_wrapper_empty_is_identity_not_reported(tmp_path):
    """An empty <function/> on a one-coordinate axis is LinearFunction(1, 0) in OpenSim 4.6 (the
    oracle test tests/formats/test_osim_sweep.py measures it), so OSL401 must not fire."""
    text = sub(MODEL3, """<function>
										<LinearFunction>
											<coefficients> 1 0</coefficients>
										</LinearFunction>
									</function>
									<coordinates>pelvis_tilt</coordinates>""", """<function />
									<coordinates>pelvis_tilt</coordinates>""")
    findings = model3(text).run(tmp_path)
    assert not _matching(findings, "OSL401")
    assert not [f for f in findings if f.severity == "error"], findings
    # without any <function> at all the axis keeps Constant(0): still reported
    text = sub(text, "<function />\n", "")
    hits = _matching(model3(text).run(tmp_path), "OSL401")
    assert hits and hits[0].element == "/jointset/ground_pelvis/SpatialTransform/rotation1"


@pytest.mark.parametrize("doctype", [
    '<!DOCTYPE lolz [<!ENTITY lol "lol"><!ENTITY lol2 "&lol;&lol;&lol;&lol;">]>',
    '<!DOCTYPE foo [<!ENTITY xxe SYSTEM "file:///etc/passwd">]>',
    '<!DOCTYPE foo [<!ENTITY % p SYSTEM "http://example.com/p.dtd"> %p;]>',
])
def test_entity_attacks_rejected(doctype, tmp_path):
    text = sub(MODEL, "<OpenSimDocument", doctype + "\n<OpenSimDocument").replace("<mass>7</mass>", "<mass>&lol2;</mass>")
    findings = model(text).run(tmp_path)
    assert _matching(findings, "OSL151")
    assert not [f for f in findings if f.rule.startswith(("OSL2", "OSL3", "OSL6"))]   # not parsed further


def test_entities_in_setup_rejected(tmp_path):
    text = sub(SETUP, "<OpenSimDocument", '<!DOCTYPE x [<!ENTITY m "minimal.osim">]>\n<OpenSimDocument')
    assert _matching(setup(text).run(tmp_path), "OSL151")


def test_docs_cover_every_rule():
    doc = (Path(__file__).resolve().parents[2] / "docs" / "validate.md").read_text()
    for rid, r in RULES.items():
        assert f"### {rid}\n" in doc, rid
        assert r.hint in doc, rid
        section = doc.split(f"### {rid}\n", 1)[1].split("\n### ", 1)[0].split("\n## ", 1)[0]
        assert "Bad:" in section and "Good:" in section, f"{rid}: the docs need a bad and a good example"
        assert f"default severity *{r.severity}*" in section, f"{rid}: severity in the docs differs from RULES"


@pytest.mark.parametrize("old,new,element", [
    ("<socket_parent_frame>/bodyset/femur</socket_parent_frame>", "<socket_parent_frame>femur</socket_parent_frame>",
     "/markerset/THIGH/socket_parent_frame"),                                   # bare name
    ("<socket_parent_frame>/bodyset/femur</socket_parent_frame>",
     "<socket_parent_frame>../bodyset/femur</socket_parent_frame>", "/markerset/THIGH/socket_parent_frame"),  # one '..' short
    ("<socket_child_frame>tibia_offset</socket_child_frame>", "<socket_child_frame>tibia</socket_child_frame>",
     "/jointset/knee/socket_child_frame"),
])
def test_paths_opensim_cannot_resolve_are_errors(old, new, element, tmp_path):
    hits = _matching(model(sub(MODEL, old, new)).run(tmp_path), "OSL201")
    assert hits and hits[0].severity == "error" and hits[0].element == element
    assert "ComponentNotFoundOnSpecifiedPath" in hits[0].message


def test_relative_paths_that_resolve_are_clean(tmp_path):
    text = sub(MODEL, "<socket_parent_frame>/bodyset/femur</socket_parent_frame>",
               "<socket_parent_frame>../../bodyset/femur</socket_parent_frame>")
    text = sub(text, "<socket_parent>/bodyset/tibia</socket_parent>", "<socket_parent>../../../bodyset/tibia</socket_parent>")
    assert not _matching(model(text).run(tmp_path), "OSL201")


@pytest.mark.parametrize("enc", ["utf-16", "utf-16-le", "utf-32"])
def test_entities_hidden_by_encoding_are_rejected(enc, tmp_path):
    text = sub(MODEL, "<OpenSimDocument", '<!DOCTYPE x [<!ENTITY a "aaaa">]>\n<OpenSimDocument')
    text = text.replace('encoding="UTF-8"', f'encoding="{enc.upper()}"')
    (tmp_path / "m.osim").write_bytes(text.encode(enc))
    hits = _matching(validate_paths([str(tmp_path / "m.osim")]), "OSL151")
    assert hits and hits[0].line == 3


def test_linear_function_arity_in_transform_axis(tmp_path):
    text = sub(MODEL, "<coefficients>1 0</coefficients>", "<coefficients>1 0 0.5</coefficients>")
    hits = _matching(model(text).run(tmp_path), "OSL406")
    assert hits and hits[0].element == "/jointset/ground_pelvis/SpatialTransform/rotation1/function"
    assert "needs 2 coefficients" in hits[0].message


def test_joint_frame_that_is_a_station_defined_frame_reaches_its_body(tmp_path):
    """A StationDefinedFrame has no socket_parent: it sits on the frame of its stations (here
    the tibia), so the knee joint whose child frame it is connects the tibia (no OSL302)."""
    st = "".join(f'<Station name="s{k}"><socket_parent_frame>/bodyset/tibia</socket_parent_frame>'
                 f"<location>{loc}</location></Station>"
                 for k, loc in enumerate(("0 0 0", "0 -0.1 0", "0.1 0 0", "0 0 0")))
    sdf = ('<StationDefinedFrame name="tibia_sdf"><socket_point_a>/s0</socket_point_a><socket_point_b>/s1'
           '</socket_point_b><socket_point_c>/s2</socket_point_c><socket_origin_point>/s3</socket_origin_point>'
           '</StationDefinedFrame>')
    text = sub(MODEL, "<ConstraintSet", f"<components>{st}{sdf}</components>\n\t\t<ConstraintSet")
    text = sub(text, "<socket_child_frame>tibia_offset</socket_child_frame>",
               "<socket_child_frame>/tibia_sdf</socket_child_frame>")
    i = text.index('<PhysicalOffsetFrame name="tibia_offset">')             # the knee's own tibia frame goes
    text = text[:i] + text[text.index("</PhysicalOffsetFrame>", i) + len("</PhysicalOffsetFrame>"):]
    findings = model(text).run(tmp_path)
    assert not [f for f in findings if f.severity == "error"], findings
