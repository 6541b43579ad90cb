"""The session report as one self-contained HTML page: inline CSS, thumbnails of accepted
shots as base64 PNG data URIs with each shot's trajectory overlay (``overlay_uv`` in its
metadata, image pixels) drawn on them. Numbers come from :func:`engine.report.build_report`;
table cells carry ``data-key`` (e.g. ``left.ap.xrays``) so tests and scripts can read them.
Any thread.
"""

from __future__ import annotations

import base64
from html import escape

import cv2
import numpy as np

from engine.session_store import SessionError, read_meta
from engine.workflow_model import PHASES, VIEW_NAMES, VIEWS

_CSS = """
body{font-family:system-ui,sans-serif;margin:24px;color:#1b1f24;background:#fff}
.notice{background:#b3261e;color:#fff;font-weight:700;padding:8px 12px;border-radius:6px}
table{border-collapse:collapse;margin:12px 0}th,td{border:1px solid #9aa0a6;padding:4px 10px;text-align:right}
th{background:#eef1f5}td.l,th.l{text-align:left}.shots{display:flex;flex-wrap:wrap;gap:12px}
figure{margin:0}figcaption{font-size:13px;color:#444}.problems li{color:#8a5300}
small{color:#555}
"""


def _td(value, key: str = "", left: bool = False) -> str:
    attrs = (f' data-key="{escape(key)}"' if key else "") + (' class="l"' if left else "")
    return f"<td{attrs}>{escape(str(value))}</td>"


def thumbnail_uri(session, shot_id: str, color=(40, 200, 60)) -> str:
    """The shot's thumbnail with its overlay polyline drawn, as a ``data:image/png`` URI
    ("" when the thumbnail cannot be read)."""
    try:
        meta = read_meta(session.shots_dir, shot_id)
        data = (session.shots_dir / shot_id / meta.get("thumbnail", "thumb.png")).read_bytes()
    except (OSError, SessionError):
        return ""
    gray = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE)
    if gray is None:
        return ""
    img = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)
    pts = meta.get("overlay_uv")
    if pts and meta.get("width"):
        s = gray.shape[1] / float(meta["width"])
        # pixel centres: u' = (u + 0.5) s - 0.5, as for scaled intrinsics (DESIGN.md)
        poly = np.round((np.asarray(pts, dtype=np.float64) + 0.5) * s - 0.5).astype(np.int32)
        cv2.polylines(img, [poly.reshape(-1, 1, 2)], False, color, 2, cv2.LINE_AA)
    ok, png = cv2.imencode(".png", img)
    return "data:image/png;base64," + base64.b64encode(png.tobytes()).decode("ascii") if ok else ""


def _xray_table(report: dict) -> list[str]:
    head = "".join(f"<th>{VIEW_NAMES[v]}</th>" for v in VIEWS)
    out = ['<table id="xrays"><tr><th class="l">Side</th>' + head + "<th>Total</th>"
           "<th>Fluoroscopy (est.)</th><th>Total time</th><th>Max safe diameter, 60 mm screw</th>"
           "<th>90 mm screw</th><th>Predicted at Start drilling, 60 / 90 mm</th></tr>"]
    for side, d in report["sides"].items():
        md = d["max_safe_diameter_mm"] or {}
        cells = [_td(side.capitalize(), left=True)]
        cells += [_td(d["views"][v]["xrays"], f"{side}.{v}.xrays") for v in VIEWS]
        cells += [_td(d["total_xrays"], f"{side}.total_xrays"),
                  _td(f"{d['fluoro_time_s_estimated']:.2f} s", f"{side}.fluoro_time_s_estimated"),
                  _td(f"{d['total_time_s']:.1f} s", f"{side}.total_time_s")]
        cells += [_td(f"{md[k]:.2f} mm" if k in md else "–", f"{side}.max_safe_diameter_mm.{k}")
                  for k in ("60", "90")]
        pd = d.get("predicted_safe_diameter_mm") or {}
        cells.append(_td(" / ".join(f"{pd[k]:.2f}" if k in pd else "–" for k in ("60", "90"))
                         + (" mm" if pd else ""), f"{side}.predicted_safe_diameter_mm"))
        out.append("<tr>" + "".join(cells) + "</tr>")
    return out + ["</table>"]


def _breakdown_table(report: dict) -> list[str]:
    fields = ("xrays", "hunting", "verification", "accepted", "rejected", "retaken", "superseded", "pending",
              "shared")
    out = ['<table id="breakdown"><tr><th class="l">Side</th><th class="l">View</th>'
           + "".join(f"<th>{f}</th>" for f in fields) + "</tr>"]
    for side, d in report["sides"].items():
        for v in VIEWS:
            c = dict(d["views"][v], hunting=d["views"][v]["by_purpose"]["hunting"])
            out.append(f"<tr>{_td(side, left=True)}{_td(VIEW_NAMES[v], left=True)}"
                       + "".join(_td(c[f], f"{side}.{v}.{f}") for f in fields) + "</tr>")
    return out + ["</table>"]


def _phase_table(report: dict) -> list[str]:
    out = ['<table id="phases"><tr><th class="l">Side</th>' + "".join(f"<th>{p}</th>" for p in PHASES)
           + "<th>total</th></tr>"]
    for side, d in report["sides"].items():
        out.append(f"<tr>{_td(side, left=True)}"
                   + "".join(_td(f"{d['phase_times_s'][p]:.1f} s", f"{side}.phase_times_s.{p}")
                             for p in PHASES)
                   + _td(f"{d['total_time_s']:.1f} s", f"{side}.phase_times_s.total") + "</tr>")
    return out + ["</table>"]


def _shots(report: dict, session) -> list[str]:
    out = []
    for side, d in report["sides"].items():
        items = [(VIEW_NAMES[v], sid) for v, sid in d["accepted_shots"].items()]
        items += [("Verification", sid) for sid in d["accepted_verification_shots"]]
        figs = []
        for label, sid in items:
            uri = thumbnail_uri(session, sid)
            img = f'<img alt="shot {escape(sid)}" src="{uri}">' if uri else "<p>(thumbnail unreadable)</p>"
            figs.append(f"<figure>{img}<figcaption>{escape(side)} {escape(label)}: shot {escape(sid)}"
                        "</figcaption></figure>")
        out += [f"<h3>{escape(side.capitalize())}: accepted shots</h3>", '<div class="shots">', *figs,
                "</div>"]
    return out


def render_html(report: dict, session) -> str:
    """The whole page (UTF-8 text)."""
    s, t = report["session"], report["totals"]
    body = [f'<p class="notice">{escape(report["notice"])}</p>',
            f"<h1>X-GuideAR session report</h1><p>Session {escape(s['id'])}, started "
            f"{escape(str(s['started_utc']))}; software {escape(str(s['software_version']))}; "
            f"config SHA-256 {escape(str(s['config_sha256']))}; CT SHA-256 {escape(str(s['ct_sha256']))}</p>"]
    if "patient" in report:
        body.append(f"<p>Patient: {escape(str(report['patient']))}</p>")
    body += ["<h2>X-rays per view</h2><p><small>Every exposure of a view counts in its column, verification "
             "shots included (as in the paper's Table I); fluoroscopy time is estimated from the configured "
             "exposure per shot.</small></p>", *_xray_table(report),
             "<h2>By purpose and decision</h2>", *_breakdown_table(report),
             "<h2>Time per phase</h2>", *_phase_table(report),
             f"<p>Distinct X-rays: <span data-key='totals.xrays'>{t['xrays']}</span> (calibration "
             f"{t['calibration_xrays']}, no side {t['unassigned_xrays']}); shots on disk "
             f"<span data-key='shots_on_disk'>{report['shots_on_disk']}</span>, counted "
             f"<span data-key='shots_counted'>{report['shots_counted']}</span>.</p>",
             *_shots(report, session)]
    if report["problems"]:
        body += ["<h2>Problems found in the record</h2><ul class='problems'>",
                 *[f"<li>{escape(p)}</li>" for p in report["problems"]], "</ul>"]
    body.append(f'<p class="notice">{escape(report["notice"])}</p>')
    return ("<!DOCTYPE html>\n<html lang='en'><head><meta charset='utf-8'>"
            f"<title>X-GuideAR report {escape(s['id'])} - {escape(report['notice'])}</title>"
            f"<style>{_CSS}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n")
