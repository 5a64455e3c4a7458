"""The demo osimlite ships: a synthetic two-leg model and a walking-like trial in which some
cluster markers were displaced on the model by known amounts.

Everything here is generated (nothing is copied from OpenSim's or the paper's data): the
model is written from templates, the trial is the model's own forward kinematics along a
gait-like motion plus soft-tissue-like noise (a smooth per-marker wobble of ~1.5 mm and
0.3 mm white noise). ``python -m osimlite.refine --demo`` refines the displaced model on
the trial and prints how far each recovered marker ends from the truth.

Regenerate the shipped files with ``python -m osimlite.demo`` (deterministic, seeded).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

DEMO_DIR = Path(__file__).resolve().parent / "demo"
SEED = 20191119

# marker: (body, location in the body frame, m)
MARKERS = {
    "R.ASIS": ("pelvis", (0.02, 0.03, 0.12)), "L.ASIS": ("pelvis", (0.02, 0.03, -0.12)),
    "R.PSIS": ("pelvis", (-0.14, 0.05, 0.045)), "L.PSIS": ("pelvis", (-0.14, 0.05, -0.045)),
    "V.Sacral": ("pelvis", (-0.16, 0.02, 0.0)),
}
for side, z in (("R", 1.0), ("L", -1.0)):
    s = side
    MARKERS.update({
        f"{s}.Thigh.Upper.Ant": (f"femur_{s.lower()}", (0.06, -0.12, z * 0.06)),
        f"{s}.Thigh.Upper.Post": (f"femur_{s.lower()}", (-0.03, -0.14, z * 0.07)),
        f"{s}.Thigh.Lower.Ant": (f"femur_{s.lower()}", (0.05, -0.26, z * 0.065)),
        f"{s}.Thigh.Lower.Post": (f"femur_{s.lower()}", (-0.035, -0.28, z * 0.06)),
        f"{s}.Knee.Lat": (f"femur_{s.lower()}", (0.0, -0.40, z * 0.05)),
        f"{s}.Knee.Med": (f"femur_{s.lower()}", (0.0, -0.40, -z * 0.045)),
        f"{s}.Shank.Upper.Ant": (f"tibia_{s.lower()}", (0.05, -0.10, z * 0.05)),
        f"{s}.Shank.Upper.Post": (f"tibia_{s.lower()}", (-0.04, -0.12, z * 0.055)),
        f"{s}.Shank.Lower.Ant": (f"tibia_{s.lower()}", (0.045, -0.25, z * 0.045)),
        f"{s}.Shank.Lower.Post": (f"tibia_{s.lower()}", (-0.035, -0.27, z * 0.05)),
        f"{s}.Ankle.Lat": (f"tibia_{s.lower()}", (0.0, -0.40, z * 0.04)),
        f"{s}.Ankle.Med": (f"tibia_{s.lower()}", (0.005, -0.39, -z * 0.035)),
        f"{s}.Heel": (f"foot_{s.lower()}", (-0.05, -0.03, 0.0)),
        f"{s}.Toe": (f"foot_{s.lower()}", (0.16, -0.04, z * 0.0)),
        f"{s}.Foot.Lat": (f"foot_{s.lower()}", (0.09, -0.03, z * 0.045)),
    })

# cluster markers displaced on the "manual" model: the truth minus these (m, body frame)
DISPLACED = {
    "R.Thigh.Upper.Ant": (0.012, -0.008, 0.005),
    "L.Thigh.Lower.Post": (-0.009, 0.010, -0.006),
    "R.Shank.Lower.Ant": (0.007, 0.011, -0.008),
    "L.Shank.Upper.Post": (-0.010, -0.006, 0.009),
}
# the markers refined: the thigh and shank clusters (anatomical markers are trusted: they fix
# every segment's pose, so the cluster locations are identifiable)
CLUSTERS = [n for n in MARKERS if ".Thigh." in n or ".Shank." in n]
WEIGHTS = {n: (20.0 if "ASIS" in n else 10.0 if ("Thigh" in n or "Shank" in n or "PSIS" in n) else 1.0)
           for n in MARKERS}


def _coord(name, default=0.0, lo=-3.1416, hi=3.1416):
    return (f'\t\t\t\t\t\t<Coordinate name="{name}">\n\t\t\t\t\t\t\t<default_value>{default}</default_value>\n'
            f'\t\t\t\t\t\t\t<range>{lo} {hi}</range>\n\t\t\t\t\t\t\t<clamped>false</clamped>\n'
            f'\t\t\t\t\t\t\t<locked>false</locked>\n\t\t\t\t\t\t</Coordinate>\n')


def _axis(name, coord, axis, fn):
    return (f'\t\t\t\t\t\t<TransformAxis name="{name}">\n\t\t\t\t\t\t\t<coordinates>{coord}</coordinates>\n'
            f'\t\t\t\t\t\t\t<axis>{axis}</axis>\n{fn}\t\t\t\t\t\t</TransformAxis>\n')


def _lin(a=1, b=0):
    return f'\t\t\t\t\t\t\t<LinearFunction name="function">\n\t\t\t\t\t\t\t\t<coefficients>{a} {b}</coefficients>\n\t\t\t\t\t\t\t</LinearFunction>\n'


def _const(v=0):
    return f'\t\t\t\t\t\t\t<Constant name="function">\n\t\t\t\t\t\t\t\t<value>{v}</value>\n\t\t\t\t\t\t\t</Constant>\n'


_KNEE_X = "-2.0944 -1.5708 -1.0472 -0.5236 0 0.5236"
_KNEE_TX = "-0.0032 0.0024 0.0041 0.0021 -0.0052 -0.0055"


def _spline(x, y):
    return (f'\t\t\t\t\t\t\t<SimmSpline name="function">\n\t\t\t\t\t\t\t\t<x>{x}</x>\n\t\t\t\t\t\t\t\t<y>{y}</y>\n'
            f'\t\t\t\t\t\t\t</SimmSpline>\n')


def _joint(kind, name, parent, child, coords, pt, st=""):
    pn, cn = parent.split("/")[-1] + "_offset", child.split("/")[-1] + "_offset"
    return (f'\t\t\t\t<{kind} name="{name}">\n\t\t\t\t\t<socket_parent_frame>{pn}</socket_parent_frame>\n'
            f'\t\t\t\t\t<socket_child_frame>{cn}</socket_child_frame>\n\t\t\t\t\t<coordinates>\n{"".join(coords)}'
            f'\t\t\t\t\t</coordinates>\n\t\t\t\t\t<frames>\n'
            f'\t\t\t\t\t\t<PhysicalOffsetFrame name="{pn}">\n\t\t\t\t\t\t\t<socket_parent>{parent}</socket_parent>\n'
            f'\t\t\t\t\t\t\t<translation>{pt}</translation>\n\t\t\t\t\t\t\t<orientation>0 0 0</orientation>\n'
            f'\t\t\t\t\t\t</PhysicalOffsetFrame>\n'
            f'\t\t\t\t\t\t<PhysicalOffsetFrame name="{cn}">\n\t\t\t\t\t\t\t<socket_parent>{child}</socket_parent>\n'
            f'\t\t\t\t\t\t\t<translation>0 0 0</translation>\n\t\t\t\t\t\t\t<orientation>0 0 0</orientation>\n'
            f'\t\t\t\t\t\t</PhysicalOffsetFrame>\n\t\t\t\t\t</frames>\n{st}\t\t\t\t</{kind}>\n')


def model_xml() -> str:
    """The demo model (OpenSim 4.x): pelvis (6 DOF), hips (3), knees (1, with a spline
    translation), ankles (1) on each side."""
    bodies = ["pelvis", "femur_r", "tibia_r", "foot_r", "femur_l", "tibia_l", "foot_l"]
    mass = {"pelvis": 11.0, "femur_r": 8.5, "tibia_r": 3.5, "foot_r": 1.2, "femur_l": 8.5, "tibia_l": 3.5,
            "foot_l": 1.2}
    bxml = "".join(f'\t\t\t\t<Body name="{b}">\n\t\t\t\t\t<mass>{mass[b]}</mass>\n\t\t\t\t\t<mass_center>0 -0.1 0</mass_center>\n'
                   f'\t\t\t\t\t<inertia>0.1 0.03 0.1 0 0 0</inertia>\n\t\t\t\t</Body>\n' for b in bodies)
    pelvis_st = ("\t\t\t\t\t<SpatialTransform>\n" + _axis("rotation1", "pelvis_tilt", "0 0 1", _lin())
                 + _axis("rotation2", "pelvis_list", "1 0 0", _lin()) + _axis("rotation3", "pelvis_rotation", "0 1 0", _lin())
                 + _axis("translation1", "pelvis_tx", "1 0 0", _lin()) + _axis("translation2", "pelvis_ty", "0 1 0", _lin())
                 + _axis("translation3", "pelvis_tz", "0 0 1", _lin()) + "\t\t\t\t\t</SpatialTransform>\n")
    joints = [_joint("CustomJoint", "ground_pelvis", "/ground", "/bodyset/pelvis",
                     [_coord("pelvis_tilt"), _coord("pelvis_list"), _coord("pelvis_rotation"),
                      _coord("pelvis_tx", 0, -5, 5), _coord("pelvis_ty", 0.95, -1, 2), _coord("pelvis_tz", 0, -3, 3)],
                     "0 0 0", pelvis_st)]
    for s, z in (("r", 1), ("l", -1)):
        hip_st = ("\t\t\t\t\t<SpatialTransform>\n" + _axis("rotation1", f"hip_flexion_{s}", "0 0 1", _lin())
                  + _axis("rotation2", f"hip_adduction_{s}", f"{z} 0 0", _lin())
                  + _axis("rotation3", f"hip_rotation_{s}", f"0 {z} 0", _lin())
                  + _axis("translation1", "", "1 0 0", _const()) + _axis("translation2", "", "0 1 0", _const())
                  + _axis("translation3", "", "0 0 1", _const()) + "\t\t\t\t\t</SpatialTransform>\n")
        knee_st = ("\t\t\t\t\t<SpatialTransform>\n" + _axis("rotation1", f"knee_angle_{s}", "0 0 1", _lin())
                   + _axis("rotation2", "", "1 0 0", _const()) + _axis("rotation3", "", "0 1 0", _const())
                   + _axis("translation1", f"knee_angle_{s}", "1 0 0", _spline(_KNEE_X, _KNEE_TX))
                   + _axis("translation2", "", "0 1 0", _const(-0.0))
                   + _axis("translation3", "", "0 0 1", _const()) + "\t\t\t\t\t</SpatialTransform>\n")
        joints.append(_joint("CustomJoint", f"hip_{s}", "/bodyset/pelvis", f"/bodyset/femur_{s}",
                             [_coord(f"hip_flexion_{s}"), _coord(f"hip_adduction_{s}"), _coord(f"hip_rotation_{s}")],
                             f"-0.07 -0.08 {z * 0.085}", hip_st))
        joints.append(_joint("CustomJoint", f"knee_{s}", f"/bodyset/femur_{s}", f"/bodyset/tibia_{s}",
                             [_coord(f"knee_angle_{s}", 0, -2.0944, 0.1745)], "0 -0.40 0", knee_st))
        joints.append(_joint("PinJoint", f"ankle_{s}", f"/bodyset/tibia_{s}", f"/bodyset/foot_{s}",
                             [_coord(f"ankle_angle_{s}", 0, -0.7, 0.5)], "0 -0.42 0"))
    mxml = "".join(f'\t\t\t\t<Marker name="{n}">\n\t\t\t\t\t<socket_parent_frame>/bodyset/{b}</socket_parent_frame>\n'
                   f'\t\t\t\t\t<location>{" ".join(repr(float(v)) for v in loc)}</location>\n'
                   f'\t\t\t\t\t<fixed>false</fixed>\n\t\t\t\t</Marker>\n' for n, (b, loc) in MARKERS.items())
    return ('<?xml version="1.0" encoding="UTF-8" ?>\n'
            '<!-- osimlite demo model: generated by osimlite.demo (synthetic, not a real subject) -->\n'
            '<OpenSimDocument Version="40000">\n\t<Model name="osimlite_demo">\n'
            '\t\t<length_units>meters</length_units>\n\t\t<force_units>N</force_units>\n'
            '\t\t<gravity>0 -9.80665 0</gravity>\n\t\t<Ground name="ground" />\n'
            f'\t\t<BodySet name="bodyset">\n\t\t\t<objects>\n{bxml}\t\t\t</objects>\n\t\t</BodySet>\n'
            f'\t\t<JointSet name="jointset">\n\t\t\t<objects>\n{"".join(joints)}\t\t\t</objects>\n\t\t</JointSet>\n'
            f'\t\t<MarkerSet name="markerset">\n\t\t\t<objects>\n{mxml}\t\t\t</objects>\n\t\t</MarkerSet>\n'
            '\t</Model>\n</OpenSimDocument>\n')


def gait_motion(model, times: np.ndarray) -> np.ndarray:
    """(T, n_coords) a walking-like motion (rad / m): ~1 stride per second at 1.2 m/s."""
    ph = 2 * np.pi * times
    q = {
        "pelvis_tilt": np.deg2rad(-4 + 2 * np.sin(2 * ph)), "pelvis_list": np.deg2rad(3 * np.sin(ph)),
        "pelvis_rotation": np.deg2rad(5 * np.sin(ph + 0.3)), "pelvis_tx": 1.2 * times,
        "pelvis_ty": 0.93 + 0.015 * np.cos(2 * ph), "pelvis_tz": 0.02 * np.sin(ph),
    }
    for s, off in (("r", 0.0), ("l", np.pi)):
        q[f"hip_flexion_{s}"] = np.deg2rad(10 + 25 * np.sin(ph + off))
        q[f"hip_adduction_{s}"] = np.deg2rad(3 * np.sin(ph + off + 0.5))
        q[f"hip_rotation_{s}"] = np.deg2rad(4 * np.sin(ph + off + 1.0))
        q[f"knee_angle_{s}"] = np.deg2rad(-(30 + 30 * np.sin(ph + off + 1.2)))
        q[f"ankle_angle_{s}"] = np.deg2rad(8 * np.sin(ph + off - 0.4))
    return np.stack([q[n] for n in model.coordinate_names], axis=1)


def ik_setup_xml(name: str, model_file: str, marker_file: str, time_range) -> str:
    tasks = "".join(f'\t\t\t\t<IKMarkerTask name="{n}">\n\t\t\t\t\t<apply>true</apply>\n'
                    f'\t\t\t\t\t<weight>{w:g}</weight>\n\t\t\t\t</IKMarkerTask>\n' for n, w in WEIGHTS.items())
    return ('<?xml version="1.0" encoding="UTF-8" ?>\n<OpenSimDocument Version="40000">\n'
            f'\t<InverseKinematicsTool name="{name}">\n\t\t<results_directory>./</results_directory>\n'
            f'\t\t<model_file>{model_file}</model_file>\n\t\t<constraint_weight>Inf</constraint_weight>\n'
            f'\t\t<accuracy>1e-05</accuracy>\n\t\t<IKTaskSet>\n\t\t\t<objects>\n{tasks}\t\t\t</objects>\n\t\t</IKTaskSet>\n'
            f'\t\t<marker_file>{marker_file}</marker_file>\n\t\t<coordinate_file>Unassigned</coordinate_file>\n'
            f'\t\t<time_range>{time_range[0]:g} {time_range[1]:g}</time_range>\n'
            f'\t\t<report_errors>true</report_errors>\n\t\t<output_motion_file>{name}_ik.mot</output_motion_file>\n'
            '\t\t<report_marker_locations>false</report_marker_locations>\n'
            '\t</InverseKinematicsTool>\n</OpenSimDocument>\n')


def refine_setup_xml() -> str:
    markers = " ".join(CLUSTERS)
    return ('<?xml version="1.0" encoding="UTF-8" ?>\n<OpenSimDocument Version="40000">\n'
            '\t<MarkerRefinementTool name="demo">\n'
            '\t\t<model_file>demo_manual.osim</model_file>\n'
            '\t\t<trials>\n\t\t\t<ik_setup_file>demo_walk_IK_Setup.xml</ik_setup_file>\n\t\t</trials>\n'
            f'\t\t<markers>{markers}</markers>\n'
            '\t\t<objective>least_squares</objective>\n\t\t<tilt_weight>0</tilt_weight>\n'
            '\t\t<method>gradient</method>\n'
            '\t\t<output_model_file>demo_refined.osim</output_model_file>\n'
            '\t\t<report_file>demo_refine_report.json</report_file>\n'
            '\t\t<log_file>demo_refine.log</log_file>\n'
            '\t</MarkerRefinementTool>\n</OpenSimDocument>\n')


def generate(out: Path = DEMO_DIR) -> dict:
    """Write the demo files into ``out``; returns the truth (marker locations, displacements)."""
    from .formats.osim import read_model_bytes
    from .formats.trc import TRCData, write_trc
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    xml = model_xml()
    (out / "demo_true.osim").write_text(xml)
    model = read_model_bytes(xml.encode(), out / "demo_true.osim")
    rng = np.random.default_rng(SEED)
    times = np.round(np.arange(0, 1.2 + 1e-9, 0.01), 5)
    Q = gait_motion(model, times)
    X = model.marker_positions(Q)                                  # (T, M, 3) m
    T, M, _ = X.shape
    # soft-tissue-like artefact: a smooth wobble per marker (≈1.5 mm) + 0.3 mm white noise
    amp = rng.uniform(0.0008, 0.0015, size=(M, 3))
    freq = rng.uniform(0.8, 2.5, size=(M, 3))
    phase = rng.uniform(0, 2 * np.pi, size=(M, 3))
    wobble = amp * np.sin(2 * np.pi * freq * times[:, None, None] + phase)
    X = X + wobble + rng.normal(0, 0.0003, size=X.shape)
    write_trc(out / "demo_walk.trc", TRCData.from_arrays(times, model.marker_names, X, rate=100.0, units="mm"))
    manual = read_model_bytes(xml.encode(), out / "demo_true.osim")
    for name, d in DISPLACED.items():
        manual.set_marker_location(name, manual.marker_location(name) - np.asarray(d))
    from .formats.osim import model_to_bytes
    (out / "demo_manual.osim").write_bytes(model_to_bytes(manual))
    (out / "demo_walk_IK_Setup.xml").write_text(ik_setup_xml("demo_walk", "demo_manual.osim", "demo_walk.trc",
                                                             (times[0], times[-1])))
    (out / "demo_refine_setup.xml").write_text(refine_setup_xml())
    truth = {"true_locations": {n: list(loc) for n, (b, loc) in MARKERS.items()},
             "displaced_by": {n: list(d) for n, d in DISPLACED.items()},
             "note": "demo_manual.osim = demo_true.osim with the 'displaced_by' markers moved by minus those "
                     "amounts (m, body frame); demo_walk.trc = FK of demo_true.osim along a gait-like motion + noise"}
    (out / "truth.json").write_text(json.dumps(truth, indent=1))
    return truth


if __name__ == "__main__":  # regenerate the shipped demo
    print(f"wrote the demo to {DEMO_DIR}")
    generate()
