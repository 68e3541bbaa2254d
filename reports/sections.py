"""Session-report sections: one small builder per section, each returning flowables."""

from __future__ import annotations

import io
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from limbscope.core.kinematics import ANGLE_COLUMNS
from limbscope.reports.clinical import (
    FLAG_TOLERANCE_DEG,
    MEASURES,
    SOURCES,
    bone_checks,
    bone_stats,
    extreme_at_gap,
)
from limbscope.reports.model import ReportImage, SessionReportData, VisitInfo
from limbscope.reports.plots import runs, time_series
from limbscope.reports.styles import CONTENT_WIDTH, esc, num, para, table
from reportlab.lib.units import mm
from reportlab.platypus import Flowable, Image, KeepTogether, Spacer, Table

CM_PER_INCH = 2.54
#: ROM-table flag of a reduction whose extreme may lie in a gap of the series.
GAP_FLAG = "gap at extreme"
JOINT_NAMES = ("shoulder", "elbow", "wrist")
ANGLE_TITLES = {
    "shoulder_yaw_deg": "Shoulder yaw (thesis eq. 5.1)",
    "shoulder_pitch_deg": "Shoulder pitch (thesis eq. 5.2)",
    "shoulder_roll_deg": "Shoulder roll (thesis eqs. 5.3-5.10)",
    "elbow_angle_deg": "Elbow angle (thesis eq. 5.11)",
    "elbow_flexion_deg": "Elbow flexion = 180 - elbow angle",
    "wrist_roll_deg": "Wrist roll (thesis eq. 5.13, signed)",
}


def rms_text(rms: Mapping[str, float | None]) -> str:
    """``cam0 0.31, cam1 0.40 px (max 0.40)`` or ``not recorded``."""
    known = {k: v for k, v in rms.items() if v is not None}
    if not known:
        return "not recorded"
    parts = ", ".join(f"{esc(k)} {v:.2f}" for k, v in known.items())
    return f"{parts} px (max {max(known.values()):.2f})"


def header(visit: VisitInfo, title: str, report_version: str) -> list[Flowable]:
    """Title and the visit facts (patient, side, date, protocol, cameras, RMS, versions)."""
    rows = [
        ["Patient", esc(visit.patient_id), "Side", visit.side],
        ["Recorded", visit.date_text, "Session", esc(visit.session_name)],
        ["Protocol", para(esc(visit.protocol or "-"), "cell"), "Cameras",
         para(esc(", ".join(visit.cameras) or "-"), "cell")],
        ["Calibration RMS", para(rms_text(visit.calibration_rms_px), "cell"), "Software",
         para(f"results {esc(visit.engine_version or 'unknown')}; report {esc(report_version)}",
              "cell")],
    ]
    if visit.result_version is not None:
        rows.append(["Registry", f"result version {visit.result_version}", "Content hash",
                     (visit.content_hash or "-")[:16]])
    w = CONTENT_WIDTH
    t = table(rows, [0.16 * w, 0.34 * w, 0.14 * w, 0.36 * w], header_rows=0, align_right_from=99)
    return [para(esc(title), "title"), t]


def rom_table(summary: Mapping[str, Any]) -> list[Flowable]:
    """Clinical measures with normative ranges and flags.

    A reduction whose extreme may lie in a gap of the series
    (:func:`~limbscope.reports.clinical.extreme_at_gap`) is shown as "gap at
    extreme" instead of "REDUCED": the data cannot tell.
    """
    rom = summary.get("rom", {})
    rows: list[list[Any]] = [["Measure", "Thesis DoF", "Measured", "Normative", "Source", "Flag"]]
    flagged = []
    for i, m in enumerate(MEASURES, start=1):
        value = m.value(rom)
        red = m.reduced(value)
        flag = {True: "REDUCED", False: "within norm", None: "-"}[red]
        # m.endpoint is the raw column's endpoint (the sign only turns it into the measure)
        if red and extreme_at_gap(rom.get(m.column, {}), m.endpoint):
            red, flag = False, GAP_FLAG
        if value is None:
            flag = "not measured"
        if red:
            flagged += [(2, i), (5, i)]
        rows.append([para(esc(m.label), "cell"), para(esc(m.thesis_dof), "cell"), num(value),
                     para(esc(m.normal_text), "cell"), m.norm_source or "-", flag])
    w = CONTENT_WIDTH
    t = table(rows, [0.25 * w, 0.22 * w, 0.09 * w, 0.18 * w, 0.12 * w, 0.14 * w], flagged=flagged,
              align_right_from=2, align_right_to=2)
    note = para(
        f"Degrees. REDUCED: short of the normative value by more than {FLAG_TOLERANCE_DEG:g} "
        "degrees (the error the thesis, section 5.3.5, calls acceptable for ROM assessment); "
        "a flag only means something for a movement the protocol asked for. Elbow flexion is "
        "compared with the active norm (135). Shoulder flexion/extension come from the "
        "sagittal projection (pitch) and hold while the humerus moves near the sagittal "
        "plane; rotation is compared as an arc because the roll zero depends on arm position. "
        f"{GAP_FLAG}: short of the norm, but the recording has a gap where the movement was "
        "near its measured extreme, so the true extreme may lie in the gap and a reduction "
        "cannot be concluded; re-record or review the gap.",
        "small")
    return [para("Range of motion", "h2"), t, Spacer(1, 1 * mm), note]


def dof_table(summary: Mapping[str, Any]) -> list[Flowable]:
    """The raw thesis DoF: min, max, range and valid frames per angle column."""
    rom = summary.get("rom", {})
    frames = summary.get("frames", 0)
    rows: list[list[Any]] = [["Angle (results column)", "Min", "Max", "Range", "Valid frames"]]
    for col in ANGLE_COLUMNS:
        r = rom.get(col, {})
        n = r.get("n")
        rows.append([col, num(r.get("min")), num(r.get("max")), num(r.get("range")),
                     "-" if n is None else f"{n} / {frames}"])
    w = CONTENT_WIDTH
    return [para("Thesis degrees of freedom", "h2"),
            table(rows, [0.4 * w, 0.14 * w, 0.14 * w, 0.14 * w, 0.18 * w])]


def bone_table(summary: Mapping[str, Any]) -> list[Flowable]:
    """Bone lengths (mean and SD in cm and inches) with consistency checks."""
    stats = bone_stats(summary)
    rows: list[list[Any]] = [["Bone", "Mean [cm]", "SD [cm]", "Mean [in]", "SD [in]",
                              "Frames", "CV"]]
    for bone, s in stats.items():
        mean, sd, cv = s["mean_cm"], s["sd_cm"], s["cv"]
        rows.append([bone, num(mean, 2), num(sd, 2),
                     num(None if mean is None else mean / CM_PER_INCH, 2),
                     num(None if sd is None else sd / CM_PER_INCH, 2), str(s["n"]),
                     "-" if cv is None else f"{100 * cv:.1f}%"])
    checks = bone_checks(stats)
    crow: list[list[Any]] = [["Consistency check", "Result"]]
    flagged = []
    for i, (text, ok) in enumerate(checks, start=1):
        crow.append([text, {True: "pass", False: "CHECK", None: "-"}[ok]])
        if ok is False:
            flagged.append((1, i))
    w = CONTENT_WIDTH
    note = para("Bone ends follow thesis section 4.9 (FORMATS.md): humerus and ulna end at the "
                "olecranon point, which moves around the elbow ellipse with the bend, so their "
                "lengths vary slightly with flexion by definition.", "small")
    return [KeepTogether([
        para("Bone lengths", "h2"),
        table(rows, [0.2 * w, 0.14 * w, 0.13 * w, 0.14 * w, 0.13 * w, 0.13 * w, 0.13 * w]),
        Spacer(1, 1.5 * mm), table(crow, [0.7 * w, 0.3 * w], flagged=flagged), note])]


def _gap_facts(data: SessionReportData) -> tuple[int, int, float]:
    """(frames with any joint missing, longest such run in frames, its duration in s)."""
    mask = data.coverage_mask
    if mask is None or len(mask) == 0:
        return 0, 0, 0.0
    gaps = ~np.all(mask, axis=1)
    longest = max((b - a for a, b in runs(gaps)), default=0)
    period = float(np.median(np.diff(data.time_s))) if len(data.time_s) > 1 else 0.0
    return int(gaps.sum()), int(longest), longest * period


def quality(data: SessionReportData) -> list[Flowable]:
    """Coverage per joint, gaps, calibration RMS: how far to trust each number."""
    s = data.summary
    frames = int(s.get("frames", 0))
    cov = s.get("coverage", {})
    n_gap, longest, longest_s = _gap_facts(data)
    rows: list[list[Any]] = [["Item", "Value"], ["Frame sets", str(frames)]]
    for j in JOINT_NAMES:
        c = cov.get(j)
        rows.append([f"{j.capitalize()} estimated", "-" if c is None else f"{100 * c:.1f}%"])
    all_j = s.get("frames_all_joints")
    rows.append(["Frames with all three joints", "-" if all_j is None else str(all_j)])
    if data.coverage_mask is not None:
        rows.append(["Frames with a gap (any joint)", str(n_gap)])
        rows.append(["Longest gap", f"{longest} frames ({longest_s:.2f} s)"])
    rows.append(["Calibration RMS", para(rms_text(data.visit.calibration_rms_px), "cell")])
    w = CONTENT_WIDTH
    note = para("A measure is only as good as the frames behind it: the thesis reports "
                "2-5 degrees error for shoulder and elbow angles and up to 8 degrees for wrist "
                "roll (Tables 5.3-5.9); few valid frames or low coverage of a joint weaken "
                "every number that uses it.", "small")
    return [KeepTogether([para("Data quality", "h2"), table(rows, [0.5 * w, 0.5 * w]),
                          Spacer(1, 1 * mm), note])]


def angle_plots(data: SessionReportData) -> list[Flowable]:
    """One time-series plot per angle column, gaps as grey bands."""
    out: list[Flowable] = [para("Angles over time", "h2"),
                           para("Grey bands: no estimate in those frames (gaps are never "
                                "bridged).", "small")]
    half = CONTENT_WIDTH / 2 - 2 * mm
    drawings = []
    for col in ANGLE_COLUMNS:
        y = data.angles.get(col)
        if y is None:
            continue
        refs = [(0.0, "0")] if col in ("wrist_roll_deg", "elbow_flexion_deg") else []
        drawings.append(time_series(data.time_s, y, title=ANGLE_TITLES[col], width=half,
                                    references=refs))
    grid = [drawings[i:i + 2] + [""] * (2 - len(drawings[i:i + 2]))
            for i in range(0, len(drawings), 2)]
    if grid:
        out.append(Table(grid, colWidths=[half + 2 * mm] * 2))
    return out


def image_flowable(img: ReportImage, width: float, max_height: float) -> list[Flowable]:
    """An image scaled to ``width`` (and at most ``max_height``) with its caption."""
    png = img.png_bytes()
    from PIL import Image as PILImage

    with PILImage.open(io.BytesIO(png)) as im:
        w_px, h_px = im.size
    scale = min(width / w_px, max_height / h_px)
    flow = Image(io.BytesIO(png), width=w_px * scale, height=h_px * scale)
    return [flow, para(esc(img.caption), "small")]


def images(title: str, items: Sequence[ReportImage], columns: int, missing: str
           ) -> list[Flowable]:
    """A titled grid of images; a one-line note when none were supplied."""
    out: list[Flowable] = [para(title, "h2")]
    if not items:
        return out + [para(esc(missing), "small")]
    cell_w = CONTENT_WIDTH / columns - 2 * mm
    cells = [image_flowable(img, cell_w, cell_w * 0.9) for img in items]
    rows = [cells[i:i + columns] + [""] * (columns - len(cells[i:i + columns]))
            for i in range(0, len(cells), columns)]
    out.append(Table(rows, colWidths=[cell_w + 2 * mm] * columns))
    return out


def references(keys: Sequence[str] = tuple(SOURCES)) -> list[Flowable]:
    """The cited sources."""
    items = [para(f"[{k}] {esc(SOURCES[k])}", "small") for k in keys]
    return [KeepTogether([para("Sources", "h2"), *items])]


def finite_or_none(value: float | None) -> float | None:
    """``value`` when finite, else None."""
    return value if value is not None and math.isfinite(value) else None
