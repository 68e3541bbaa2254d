"""Session report: read the PDF back and check it against summary.json."""

from __future__ import annotations

import csv
import json
import os
import re
import stat

import numpy as np
import pytest
from limbscope.app.cli import main
from limbscope.core.errors import LimbscopeError
from limbscope.core.kinematics import ANGLE_COLUMNS
from limbscope.reports.clinical import extreme_at_gap
from pypdf import PdfReader

GAPS = [(30, 40, "wrist"), (70, 72, "elbow"), (100, 101, "shoulder")]


def pdf_text(path):
    return " ".join(" ".join(p.extract_text().split()) for p in PdfReader(path).pages)


def one(v):
    text = f"{v:.1f}"
    return "0.0" if text == "-0.0" else text


def near_gap(series, end):
    """Whether a value next to a gap is within 10 deg of the series' ``end`` (min/max/range)."""
    vals = [v for v in series if v == v]
    top, bottom = max(vals), min(vals)
    hit = set()
    for i, v in enumerate(series):
        if v != v:
            continue
        if (i > 0 and series[i - 1] != series[i - 1]) or (
                i + 1 < len(series) and series[i + 1] != series[i + 1]):
            hit |= {"max"} if v >= top - 10 else set()
            hit |= {"min"} if v <= bottom + 10 else set()
    return bool(hit) if end == "range" else end in hit


def expected_measures(rom, series):
    """Clinical values and flags derived by hand from FORMATS.md + thesis chapter 3 norms.

    A reduction whose extreme lies next to a gap of the angle series is not
    conclusive ("gap at extreme").
    """
    flex, yaw = rom["elbow_flexion_deg"], rom["shoulder_yaw_deg"]
    wrist, pitch, roll = rom["wrist_roll_deg"], rom["shoulder_pitch_deg"], rom["shoulder_roll_deg"]

    def verdict(reduced, col, end):
        if not reduced:
            return "within norm"
        return "gap at extreme" if near_gap(series[col], end) else "REDUCED"

    def below(v, norm, col, end):
        return verdict(v < norm - 10, col, end)

    return [
        ("elbow pitch: max elbow_flexion_deg", flex["max"], "0-150 passive, 0-135 active",
         "hall2005", below(flex["max"], 135, "elbow_flexion_deg", "max")),
        ("elbow pitch: min elbow_flexion_deg", flex["min"], "0 (full extension)", "hall2005",
         verdict(flex["min"] > 10, "elbow_flexion_deg", "min")),
        ("wrist roll: max wrist_roll_deg", wrist["max"], "80", "hall2005",
         below(wrist["max"], 80, "wrist_roll_deg", "max")),
        ("wrist roll: -min wrist_roll_deg", -wrist["min"], "80", "hall2005",
         below(-wrist["min"], 80, "wrist_roll_deg", "min")),
        ("shoulder pitch: max + 90", pitch["max"] + 90, "165-180", "hall2005",
         below(pitch["max"] + 90, 165, "shoulder_pitch_deg", "max")),
        ("shoulder pitch: -(min + 90)", -(pitch["min"] + 90), "35-60", "hall2005",
         below(-(pitch["min"] + 90), 35, "shoulder_pitch_deg", "min")),
        ("shoulder yaw: max", yaw["max"], "none in source", "-", "-"),
        ("shoulder yaw: -min", -yaw["min"], "none in source", "-", "-"),
        ("shoulder roll: range", roll["range"], "90 + 70 = 160", "hall2005",
         below(roll["range"], 160, "shoulder_roll_deg", "range")),
    ]


def angle_series(session):
    """The angle columns of the session's kinematics.csv, NaN for empty cells."""
    with open(session / "results" / "kinematics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    return {col: [float(r[col]) if r[col] else float("nan") for r in rows] for col in ANGLE_COLUMNS}


@pytest.fixture
def report(tmp_path, processed_session, monkeypatch):
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "1797000000")
    session = processed_session(tmp_path / "visit-2026-12-14", patient="P0042", gaps=GAPS,
                                ranges={"flex": (4.0, 128.0), "wrist": (-85.0, 62.0)})
    out = tmp_path / "report.pdf"
    assert main(["report", str(session), "--out", str(out)]) == 0
    summary = json.loads((session / "results" / "summary.json").read_text())
    return session, out, summary


def test_report_text_matches_summary(report):
    session, out, summary = report
    text = pdf_text(out)
    assert "Patient P0042 Side right" in text
    assert "Recorded 2026-12-14 10:30" in text and "Protocol thesis motion" in text
    assert "cam0 0.25, cam1 0.35 px (max 0.35)" in text
    assert f"results {summary['limbscope_version']}" in text
    for col in ANGLE_COLUMNS:
        r = summary["rom"][col]
        row = f"{col} {one(r['min'])} {one(r['max'])} {one(r['range'])} {r['n']} / 120"
        assert row in text, row
    reduced = 0
    series = angle_series(session)
    for dof, value, normal, source, flag in expected_measures(summary["rom"], series):
        row = f"{dof} {one(value)} {normal} {source} {flag}"
        assert row in text, row
        reduced += flag == "REDUCED"
    assert text.count("REDUCED") == reduced + 1  # + the explanation under the table
    for bone in ("humerus", "radius", "ulna"):
        m = summary["bone_length_m"][bone]
        mean_cm, sd_cm = 100 * m["mean"], 100 * np.sqrt(m["var"])
        assert f"{bone} {mean_cm:.2f} {sd_cm:.2f} {mean_cm / 2.54:.2f}" in text
    cov = summary["coverage"]
    assert f"Wrist estimated {100 * cov['wrist']:.1f}%" in text
    assert "Frames with a gap (any joint) 16" in text  # 11 + 3 + 2 frames
    assert "Longest gap 11 frames (0.73 s)" in text
    assert "generated 2026-12-11" in text  # SOURCE_DATE_EPOCH 1797000000
    assert "Armstrong AD" in text and "Hall CM, Brody LT" in text
    # the 3D snapshots come through viz (app/commands/report.py rendered_images)
    assert "No 3D snapshot was supplied" not in text
    assert "max flexion, frame" in text


def test_flags_cover_every_outcome(report):
    session, _, summary = report
    flags = {flag for *_, flag in expected_measures(summary["rom"], angle_series(session))}
    # the fixture exercises all three (its shoulder gap sits at the pitch maximum)
    assert {"REDUCED", "within norm", "gap at extreme"} <= flags


def test_report_is_deterministic_and_private(report, tmp_path):
    session, out, _ = report
    again = tmp_path / "again.pdf"
    assert main(["report", str(session), "--out", str(again)]) == 0
    assert out.read_bytes() == again.read_bytes()
    assert stat.S_IMODE(os.stat(out).st_mode) == 0o600


def test_images_are_embedded(tmp_path, processed_session):
    import cv2

    session = processed_session(tmp_path / "s", frames=30)
    pngs = []
    for i in range(3):  # distinct pixels: reportlab stores identical images once
        png = tmp_path / f"view{i}.png"
        img = np.zeros((60, 80, 3), np.uint8)
        img[10:50, 20:60] = (0, 60 * i, 255)
        cv2.imwrite(str(png), img)
        pngs.append(str(png))
    out = tmp_path / "r.pdf"
    assert main(["report", str(session), "--out", str(out), "--snapshot", pngs[0],
                 "--thumbnail", pngs[1], "--thumbnail", pngs[2]]) == 0
    reader = PdfReader(out)
    # the three given images plus the two 3D snapshots rendered through viz (max flexion
    # and extension); no camera thumbnails: these synthetic results have no video frames
    assert sum(len(p.images) for p in reader.pages) == 3 + 2
    assert "No 3D snapshot" not in pdf_text(out)


def test_report_builder_accepts_arrays(tmp_path, synthetic_results):
    import datetime as dt

    from limbscope.app.commands.report import session_report_data
    from limbscope.core.results import read_results
    from limbscope.reports.model import ReportImage, VisitInfo
    from limbscope.reports.session import render_session_report

    res = read_results(synthetic_results(tmp_path / "s" / "results", frames=20, side="left"))
    visit = VisitInfo("P7", "left", "s")
    rgb = np.full((40, 50, 3), 200, np.uint8)
    data = session_report_data(visit, res, snapshots=[ReportImage(rgb, "max flexion")],
                               thumbnails=[ReportImage(rgb[..., ::-1], "cam0", channels="bgr")])
    when = dt.datetime(2026, 12, 14, tzinfo=dt.UTC)
    pdf = render_session_report(data, generated_at=when)
    assert pdf == render_session_report(data, generated_at=when)
    path = tmp_path / "r.pdf"
    path.write_bytes(pdf)
    text = pdf_text(path)
    assert "Patient P7 Side left" in text and "max flexion" in text
    flex = res.summary["rom"]["elbow_flexion_deg"]
    assert f"elbow_flexion_deg {one(flex['min'])} {one(flex['max'])}" in text
    with pytest.raises(ValueError, match="uint8"):
        ReportImage(np.zeros((4, 4)), "x").png_bytes()
    with pytest.raises(LimbscopeError, match="cannot read image"):
        ReportImage(tmp_path / "nope.png").png_bytes()


def test_bad_invocations_exit_2(tmp_path, processed_session, capsys):
    session = processed_session(tmp_path / "s", frames=10)
    inside = session / "report.pdf"
    assert main(["report", str(session), "--out", str(inside)]) == 2
    assert "read-only" in capsys.readouterr().err and not inside.exists()
    assert main(["report", "--out", str(tmp_path / "x.pdf")]) == 2
    assert main(["report", str(session), "--out", str(tmp_path / "no" / "x.pdf")]) == 2
    assert "output folder does not exist" in capsys.readouterr().err
    assert main(["report", str(session), "--out", str(tmp_path / "x.pdf"),
                 "--mdc", "elbow=3"]) == 2
    assert "--mdc 'elbow=3'" in capsys.readouterr().err
    (session / "results" / "summary.json").write_text("{")
    assert main(["report", str(session), "--out", str(tmp_path / "x.pdf")]) == 2
    err = capsys.readouterr().err
    assert "summary.json" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x.pdf").exists()


def test_gap_cells_stay_gaps_in_plots():
    from limbscope.reports.plots import nice_ticks, runs, time_series
    from reportlab.graphics.shapes import PolyLine, Rect

    y = np.array([1, 2, np.nan, np.nan, 3, 4, 5, np.nan, 6, 7], float)
    t = np.arange(10) / 10
    d = time_series(t, y, title="x", width=200)
    lines = [s for s in d.contents if isinstance(s, PolyLine)]
    bands = [s for s in d.contents if isinstance(s, Rect) and s.fillColor is not None]
    assert len(lines) == 3 and len(bands) == 2  # never bridged, each gap visible
    assert runs(np.isfinite(y)) == [(0, 2), (4, 7), (8, 10)]
    ticks = nice_ticks(-63.0, 71.0)
    assert ticks[0] <= -63 and ticks[-1] >= 71 and len(ticks) <= 8
    assert re.fullmatch(r"[-0-9., ]+", " ".join(map(str, ticks)))


def test_snapshot_frames(tmp_path, synthetic_results):
    from limbscope.app.commands.report import snapshot_frames
    from limbscope.core.results import read_results

    res = read_results(synthetic_results(tmp_path / "s" / "results", frames=40,
                                         gaps=[(0, 39, "wrist")]))
    assert snapshot_frames(res) == {}
    res = read_results(synthetic_results(tmp_path / "t" / "results", frames=40))
    rows = snapshot_frames(res)
    flex = res.columns["elbow_flexion_deg"]
    assert flex[rows["max flexion"]] == np.nanmax(flex)
    assert flex[rows["max extension"]] == np.nanmin(flex)


@pytest.mark.parametrize(
    ("margins", "endpoint", "expected"),
    [
        ({"gap_margin_max": 0.0, "gap_margin_min": 30.0}, "max", True),  # lost at the peak
        ({"gap_margin_max": 0.0, "gap_margin_min": 30.0}, "min", False),
        ({"gap_margin_max": 8.0, "gap_margin_min": 30.0}, "max", True),  # within 10 deg
        ({"gap_margin_max": 10.5, "gap_margin_min": 30.0}, "max", False),
        ({"gap_margin_max": 40.0, "gap_margin_min": 5.0}, "range", True),
        ({"gap_margin_max": 40.0, "gap_margin_min": 35.0}, "range", False),
        ({}, "max", False),  # no gap in the series (or a summary without margins)
    ],
)
def test_extreme_at_gap(margins, endpoint, expected):
    entry = {"min": 10.0, "max": 90.0, "range": 80.0, "n": 50, **margins}
    assert extreme_at_gap(entry, endpoint) is expected
