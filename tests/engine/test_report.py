"""The session report: Table I numbers per side and view, JSON per the CLI contract and its
schema, text, CSV and a self-contained HTML page; the ``report`` command's errors."""

import base64
import csv
import io
import json
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path

import cv2
import numpy as np
import pytest

from engine.config import Config, ReportConfig, SessionConfig
from engine.report import NOTICE, build_report, format_csv, format_text, write_exports
from engine.report_html import render_html
from engine.session import Session

ROOT = Path(__file__).resolve().parents[2]
SCHEMA = json.loads((ROOT / "resources" / "schemas" / "report.schema.json").read_text())
CFG = Config(session=SessionConfig(min_free_gb=0.0))
K = np.array([[500.0, 0, 31.5], [0, 500.0, 31.5], [0, 0, 1]])


class Clock:
    t = 0.0

    def __call__(self):
        return self.t


def procedure(folder) -> Session:
    """A bilateral procedure, hand counted:

    left:  AP rejected, AP accepted (shared), inlet accepted (shared), teardrop rejected,
           teardrop accepted, drill (alignment 50 s, drilling 80 s), verification: teardrop
           accepted, AP accepted -> AP 2 + 1 verif = 3, inlet 1, teardrop 2 + 1 verif = 3, total 7
    right: starts at teardrop (AP, inlet shared): teardrop accepted, drill, verification
           teardrop accepted -> AP 1 (shared), inlet 1 (shared), teardrop 1 + 1 verif = 2, total 4
    one calibration shot before anything. Distinct exposures: 1 + 7 + 2 = 10.
    """
    c = Clock()
    s = Session.create(folder, CFG, ct_sha256="e" * 64, clock=c, patient={"name": "ROE^RICHARD"})
    img = np.add.outer(np.arange(64.0), np.arange(64.0))

    def shoot(decision=None, dt=10.0, **kw):
        c.t += dt
        r = s.record_shot(img, K, np.eye(4), {"CarmToTracker": np.eye(4)}, **kw)
        if decision:
            getattr(s, decision)()
        return r.shot_id

    shoot(purpose="calibration")
    s.select_side("left")
    shoot("reject")
    shoot("accept", overlay_uv=[[0, 0], [63, 63]])
    shoot("accept")
    shoot("reject")
    shoot("accept")
    c.t += 50
    s.start_drilling()
    c.t += 80
    s.drilling_done()
    shoot("accept")
    s.select_view("ap")
    shoot("accept")
    s.next()
    s.record_assessment("left", {60: 7.25, 90: 5.5})
    s.select_side("right")
    shoot("accept")
    c.t += 40
    s.start_drilling()
    c.t += 60
    s.drilling_done()
    shoot("accept")
    return s


@pytest.fixture(scope="module")
def session_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("rep") / "session"
    procedure(folder).close()
    return folder


@pytest.fixture
def report(session_dir):
    return build_report(Session.open(session_dir, readonly=True))


def test_report_counts_match_the_hand_count(report):
    L, R = report["sides"]["left"], report["sides"]["right"]
    assert {v: c["xrays"] for v, c in L["views"].items()} == {"ap": 3, "inlet": 1, "teardrop": 3}
    assert {v: c["xrays"] for v, c in R["views"].items()} == {"ap": 1, "inlet": 1, "teardrop": 2}
    assert (L["total_xrays"], R["total_xrays"]) == (7, 4)        # sums of the view columns
    assert L["views"]["ap"] | {"by_purpose": None} == {
        "xrays": 3, "accepted": 2, "rejected": 1, "verification": 1, "retaken": 0, "superseded": 0,
        "pending": 0, "shared": 0, "by_purpose": None}
    assert L["views"]["ap"]["by_purpose"] == {"hunting": 2, "verification": 1}
    assert (R["views"]["ap"]["shared"], R["views"]["ap"]["accepted"]) == (1, 1)
    assert report["totals"] == {"xrays": 10, "calibration_xrays": 1, "unassigned_xrays": 0,
                                "fluoro_time_s_estimated": pytest.approx(1.0)}
    # the shared AP and inlet shots count under both sides and once on disk
    assert report["shots_on_disk"] == 10 and report["shots_counted"] == 10
    assert L["fluoro_time_s_estimated"] == pytest.approx(0.7)
    assert R["fluoro_time_s_estimated"] == pytest.approx(0.4)
    # hand count of time, left: AP 10 + 10 = 20, inlet 10, teardrop 20, alignment 50, drilling 80,
    # verification 10 + 10 = 20 -> 200 s; right: teardrop 10, alignment 40, drilling 60, verification 10
    assert L["phase_times_s"] == {"hunting_ap": 20, "hunting_inlet": 10, "hunting_teardrop": 20,
                                  "alignment": 50, "drilling": 80, "verification": 20}
    assert L["total_time_s"] == 200 and R["total_time_s"] == 120
    assert L["max_safe_diameter_mm"] == {"60": 7.25, "90": 5.5} and R["max_safe_diameter_mm"] is None
    assert L["status"] == "done" and R["status"] == "in_progress"


def test_report_json_follows_the_contract_and_its_schema(report, schema_errors):
    assert schema_errors(report, SCHEMA) == []
    assert report["schema"] == "report/1" and report["research_use_only"] is True
    assert report["notice"] == NOTICE
    assert "patient" not in report and "ROE" not in json.dumps(report)
    bad = json.loads(json.dumps(report))
    del bad["sides"]["left"]["views"]["ap"]["verification"]
    assert schema_errors(bad, SCHEMA) == ["$.sides.left.views.ap: missing verification"]


def test_a_side_never_started_is_absent(tmp_path):
    s = Session.create(tmp_path / "s", CFG)
    s.select_side("right")
    s.record_shot(np.ones((8, 8)), K)
    s.close()
    rep = build_report(Session.open(tmp_path / "s", readonly=True))
    assert list(rep["sides"]) == ["right"] and rep["sides"]["right"]["views"]["ap"]["pending"] == 1


def test_patient_identity_only_when_configured(session_dir):
    s = Session.open(session_dir, readonly=True)
    rep = build_report(s, include_patient_identity=True)
    assert rep["patient"] == {"name": "ROE^RICHARD"}
    assert "ROE" in format_text(rep) and "ROE" not in format_text(build_report(s))


def test_text_table(report):
    text = format_text(report)
    assert NOTICE in text
    rows = {line.split()[0]: line.split() for line in text.splitlines()
            if line.startswith(("Left ", "Right "))}
    assert rows["Left"][1:8] == ["3", "(1)", "1", "(0)", "3", "(1)", "7"]
    assert rows["Right"][1:8] == ["1", "(0)", "1", "(0)", "2", "(1)", "4"]
    assert "7.25" in rows["Left"] and "shots on disk 10, counted 10" in text


def test_csv_one_row_per_side(report):
    rows = list(csv.DictReader(io.StringIO(format_csv(report))))
    assert [r["side"] for r in rows] == ["left", "right"]
    left = rows[0]
    assert (left["ap_xrays"], left["ap_verification"], left["teardrop_rejected"],
            left["total_xrays"]) == ("3", "1", "1", "7")
    assert (left["drilling_s"], left["max_safe_diameter_60_mm"], left["notice"]) == ("80.0", "7.25", NOTICE)


class Page(HTMLParser):
    def __init__(self):
        super().__init__()
        self.cells, self.imgs, self.links, self._key, self.text = {}, [], [], None, []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        self._key = a.get("data-key")
        if tag == "img":
            self.imgs.append(a)
        if tag in ("link", "script") or (tag == "img" and not a.get("src", "").startswith("data:")):
            self.links.append((tag, a))

    def handle_data(self, data):
        self.text.append(data)
        if self._key:
            self.cells[self._key] = data
            self._key = None


def test_html_report_renders_self_contained_with_the_numbers(session_dir, report, tmp_path):
    s = Session.open(session_dir, readonly=True)
    paths = write_exports(report, s, tmp_path / "out")
    page = Page()
    page.feed(paths["html"].read_text(encoding="utf-8"))
    assert page.links == []                               # no external resources
    assert NOTICE in "".join(page.text)
    c = page.cells
    assert (c["left.ap.xrays"], c["left.inlet.xrays"], c["left.teardrop.xrays"],
            c["left.total_xrays"]) == ("3", "1", "3", "7")
    assert (c["right.ap.xrays"], c["right.teardrop.xrays"], c["right.total_xrays"]) == ("1", "2", "4")
    assert c["left.ap.verification"] == "1" and c["left.ap.rejected"] == "1" and c["right.ap.shared"] == "1"
    assert c["left.max_safe_diameter_mm.60"] == "7.25 mm" and c["left.phase_times_s.drilling"] == "80.0 s"
    assert (c["shots_on_disk"], c["shots_counted"]) == ("10", "10")
    # thumbnails of accepted shots: left AP, inlet, teardrop + 2 verification; right the shared
    # AP and inlet, teardrop + 1 verification
    assert len(page.imgs) == 9
    png = base64.b64decode(page.imgs[0]["src"].split(",", 1)[1])
    thumb = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    assert thumb.shape == (64, 64, 3)
    green = (thumb[:, :, 1].astype(int) - thumb[:, :, 2]) > 60      # the overlay diagonal
    assert green[5, 5] and green[58, 58] and not green[5, 58]
    assert json.loads(paths["json"].read_text())["shots_counted"] == 10
    assert paths["csv"].read_text().startswith("side,status,")


def test_html_escapes_and_survives_a_missing_thumbnail(session_dir, report, tmp_path):
    import shutil
    copy = tmp_path / "copy"
    shutil.copytree(session_dir, copy)
    (copy / "shots" / "000003" / "thumb.png").unlink()
    html = render_html(report, Session.open(copy, readonly=True))
    assert "(thumbnail unreadable)" in html and "<script" not in html


def test_report_cli_json_via_subprocess_matches_the_schema(session_dir, schema_errors):
    r = subprocess.run([sys.executable, str(ROOT / "main.py"), "report", str(session_dir), "--json"],
                       capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert schema_errors(out, SCHEMA) == [] and out["sides"]["left"]["total_xrays"] == 7


def test_report_cli_text_and_errors(session_dir, tmp_path, capsys):
    import main
    assert main.main(["report", str(session_dir)]) == 0
    out = capsys.readouterr()
    assert NOTICE in out.out and out.err == ""
    for folder, words in ((tmp_path / "nope", "no such session folder"), (tmp_path, "not a session folder")):
        assert main.main(["report", str(folder)]) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: ") and words in err and err.count("\n") == 1
    outer = tmp_path / "autopilot-out"                   # an autopilot's --out DIR holds DIR/session
    outer.mkdir()
    (outer / "session").symlink_to(session_dir, target_is_directory=True)
    assert main.main(["report", str(outer)]) == 2
    err = capsys.readouterr().err
    assert "not a session folder" in err and str(outer / "session") in err and err.count("\n") == 1


def test_report_honours_include_patient_identity_from_config(session_dir, tmp_path, capsys):
    from engine.cli import report_cmd

    class Args:
        json, export = True, None
        cfg = Config(report=ReportConfig(include_patient_identity=True))
    Args.session_dir = str(session_dir)
    assert report_cmd.run(Args) == 0
    assert json.loads(capsys.readouterr().out)["patient"] == {"name": "ROE^RICHARD"}
