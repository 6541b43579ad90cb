"""Plans: 3D Slicer line markups read and written (LPS and RAS), S2AI angles, the automatic plan."""

import json
from pathlib import Path

import numpy as np
import pytest

from engine.assessment import Assessor, MaskParams, build_distance_map
from engine.ct.phantom import PHANTOM_LANDMARKS, build_phantom, s2ai_entry_seed
from engine.ct.phantom_bones import FORAMINA_DORSAL
from engine.ct.phantom_plans import clearance_along
from engine.markups import MARKUPS_SCHEMA, MarkupsError, read_line
from engine.planning import (Plan, Priors, auto_plan, export_plan, export_trajectory, load_plan,
                             s2ai_direction, trajectory_angles)

# DESIGN: the mean pelvis lives in ../shared/data/pelvis (beside the repo or its worktree folder)
_ROOT = Path(__file__).resolve().parents[3]
MEAN_PELVIS = next((r / "shared" / "data" / "pelvis" for r in (_ROOT, _ROOT.parent)
                    if (r / "shared" / "data" / "pelvis").is_dir()),
                   _ROOT.parent / "shared" / "data" / "pelvis")


def slicer_points_lps(path):
    """What 3D Slicer does with a line file, written out independently of engine.markups:
    it keeps positions in RAS internally (LPS files: x, y negated) and, saving as LPS, negates
    them back. Returns the control points in LPS and their labels."""
    m = json.loads(Path(path).read_text())["markups"][0]
    system = m.get("coordinateSystem", "LPS")
    ras = []
    for cp in m["controlPoints"]:
        x, y, z = cp["position"]
        ras.append((x, y, z) if system == "RAS" else (-x, -y, z))
    return [np.array([-x, -y, z]) for x, y, z in ras], [cp["label"] for cp in m["controlPoints"]]


def line_doc(points, system="LPS", **extra):
    cps = [{"id": str(i), "label": lab, "position": list(p), "positionStatus": "defined"}
           for i, (lab, p) in enumerate(points, 1)]
    m = {"type": "Line", "coordinateSystem": system, "controlPoints": cps, **extra}
    return {"@schema": MARKUPS_SCHEMA, "markups": [m]}


def test_plan_round_trip_reads_back_with_slicer_conventions(tmp_path):
    plan = Plan((27.7, 42.0, 35.3), (78.0, -29.7, -13.0), "S2AI left")
    path = export_plan(tmp_path / "plan.mrk.json", plan)
    doc = json.loads(path.read_text())
    assert doc["@schema"] == MARKUPS_SCHEMA
    m = doc["markups"][0]
    assert m["type"] == "Line" and m["coordinateSystem"] == "LPS" and m["coordinateUnits"] == "mm"
    assert [c["positionStatus"] for c in m["controlPoints"]] == ["defined", "defined"]
    pts, labels = slicer_points_lps(path)
    assert labels == ["entry", "target"]
    assert np.allclose(pts[0], plan.entry) and np.allclose(pts[1], plan.target)
    back = load_plan(path)
    assert np.allclose(back.entry, plan.entry) and np.allclose(back.target, plan.target)
    assert back.name == "S2AI left"
    assert m["measurements"][0]["value"] == pytest.approx(np.linalg.norm(np.subtract(plan.target, plan.entry)))


def test_ras_file_is_converted_to_lps(tmp_path):
    lps_entry, lps_target = np.array([27.7, 42.0, 35.3]), np.array([78.0, -29.7, -13.0])
    flip = np.array([-1.0, -1.0, 1.0])
    p = tmp_path / "ras.mrk.json"
    p.write_text(json.dumps(line_doc([("entry", lps_entry * flip), ("target", lps_target * flip)], "RAS")))
    plan = load_plan(p)
    assert np.allclose(plan.entry, lps_entry) and np.allclose(plan.target, lps_target)
    pts, _ = slicer_points_lps(p)                    # the independent reading agrees
    assert np.allclose(pts[0], plan.entry)
    # no coordinateSystem: Slicer reads LPS
    doc = line_doc([("a", lps_entry), ("b", lps_target)])
    del doc["markups"][0]["coordinateSystem"]
    p.write_text(json.dumps(doc))
    assert np.allclose(load_plan(p).entry, lps_entry)


def test_labels_decide_which_end_is_the_entry(tmp_path):
    p = tmp_path / "rev.mrk.json"
    p.write_text(json.dumps(line_doc([("target", (1, 2, 3)), ("entry", (4, 5, 6))])))
    plan = load_plan(p)
    assert plan.entry == (4, 5, 6) and plan.target == (1, 2, 3)


@pytest.mark.parametrize("mutate,reason", [
    (lambda d: d.update({"@schema": "https://example.org/other.json"}), "@schema"),
    (lambda d: d.pop("@schema"), "@schema"),
    (lambda d: d["markups"][0].update(type="Fiducial"), "not a 'Line'"),
    (lambda d: d["markups"][0].update(coordinateSystem="XYZ"), "coordinateSystem"),
    (lambda d: d["markups"][0].update(coordinateUnits="um"), "coordinateUnits"),
    (lambda d: d["markups"][0]["controlPoints"].pop(), "2 control points"),
    (lambda d: d["markups"][0]["controlPoints"][0].update(position=[1, 2]), "3 finite numbers"),
    (lambda d: d["markups"][0]["controlPoints"][0].update(position=["a", 2, 3]), "3 finite numbers"),
    (lambda d: d["markups"][0]["controlPoints"][1].update(positionStatus="undefined"), "not placed"),
    (lambda d: d.update(markups=[]), "no 'markups'"),
    (lambda d: d["markups"][0]["controlPoints"][1].update(position=[1, 2, 3]), "coincide"),
])
def test_bad_files_are_one_clear_error(tmp_path, mutate, reason):
    doc = line_doc([("entry", (1, 2, 3)), ("target", (4, 5, 6))])
    mutate(doc)
    p = tmp_path / "bad.mrk.json"
    p.write_text(json.dumps(doc))
    with pytest.raises(MarkupsError, match=reason) as exc:
        load_plan(p)
    assert exc.value.path == str(p) and "\n" not in str(exc.value)


def test_unreadable_files(tmp_path):
    with pytest.raises(MarkupsError, match="not found"):
        load_plan(tmp_path / "missing.mrk.json")
    p = tmp_path / "x.mrk.json"
    p.write_text("{ not json")
    with pytest.raises(MarkupsError, match="not JSON"):
        load_plan(p)


@pytest.mark.skipif(not (MEAN_PELVIS / "teardrop_left.mrk.json").exists(), reason="shared mean pelvis not present")
def test_reads_a_line_that_slicer_wrote():
    path = MEAN_PELVIS / "teardrop_left.mrk.json"
    p0, p1, facts = read_line(path)
    pts, _ = slicer_points_lps(path)
    assert np.allclose(p0, pts[0]) and np.allclose(p1, pts[1]) and facts["coordinate_system"] == "LPS"


def test_achieved_trajectory_export(tmp_path):
    n = np.array([0.5, -0.7, -0.5])
    path = export_trajectory(tmp_path / "achieved.mrk.json", "achieved left", (10, 20, 30), n, 90.0)
    (e, t), labels = slicer_points_lps(path)
    assert labels == ["entry", "tip"]
    assert np.allclose(e, (10, 20, 30)) and np.allclose(t - e, 90.0 * n / np.linalg.norm(n))


@pytest.mark.parametrize("side", ["left", "right"])
def test_s2ai_angles_invert(side):
    for lat, cau in ((30.0, 20.0), (35.0, 28.9), (40.0, 30.0)):
        d = s2ai_direction(side, lat, cau)
        assert np.isclose(np.linalg.norm(d), 1.0)
        assert np.allclose(trajectory_angles((0, 0, 0), d), (lat, cau))
        assert d[1] < 0 and d[2] < 0 and (d[0] > 0) == (side == "left")   # anterior, caudal, lateral


@pytest.fixture(scope="module")
def phantom_assessor():
    vol, plans = build_phantom(2.0)
    return Assessor(build_distance_map(vol, MaskParams(), threads=2)), plans


@pytest.mark.parametrize("side", ["left", "right"])
def test_automatic_plan_reaches_the_designed_corridor(phantom_assessor, side):
    a, plans = phantom_assessor
    designed = plans[side]["clearance_mm"]
    seed = s2ai_entry_seed(side)
    ap = auto_plan(a, side, seed, PHANTOM_LANDMARKS[f"aiis_{side}"])
    assert ap.clearance_mm >= designed - 1.0
    # the same plan on the phantom's continuous model, which knows no voxels
    assert clearance_along(np.array(ap.plan.entry), ap.plan.direction) >= designed - 1.0
    pr = Priors()
    lat, cau = trajectory_angles(ap.plan.entry, ap.plan.target)
    assert pr.lateral_deg[0] - 1e-6 <= lat <= pr.lateral_deg[1] + 1e-6
    assert pr.caudal_deg[0] - 1e-6 <= cau <= pr.caudal_deg[1] + 1e-6
    off = np.subtract(ap.plan.entry, seed)
    sign = 1.0 if side == "left" else -1.0
    assert -pr.medial_mm - 0.5 <= sign * off[0] <= pr.entry_radius_mm + 0.5   # near the seed,
    assert abs(off[2]) <= pr.entry_radius_mm + 0.5                             # lateral to the
    edge = max(abs(f[1][0]) + f[2] for f in FORAMINA_DORSAL[:2])                # S1-S2 foramina
    assert sign * ap.plan.entry[0] >= edge
    assert ap.assessment.by_length()["90"] == pytest.approx(2 * max(0.0, ap.clearance_mm), abs=0.01)
    assert ap.seconds < 10 and ap.evaluations > 100
    json.dumps(ap.to_json())
