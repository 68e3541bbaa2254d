"""The follow-up report: every visit of one patient, changes and trends.

Visits are shown in date order (undated visits last, in the order given).
For every clinical measure (``limbscope.reports.clinical``): its value per
visit, the change from the baseline (first visit) and from the previous
visit, each flagged IMPROVED / WORSE only when it exceeds the measure's
minimal detectable change (defaults with sources, overridable), and a trend
plot.  Bone lengths across visits are a quality check: they should not
change, and a change of more than 1.27 cm from baseline is marked CHECK.
"""

from __future__ import annotations

import datetime as dt
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from limbscope.core.atomic import atomic_write_bytes
from limbscope.core.errors import LimbscopeError
from limbscope.core.kinematics import ANGLE_COLUMNS
from limbscope.core.version import limbscope_version
from limbscope.reports.clinical import (
    BONE_CHANGE_CHECK_CM,
    MEASURES,
    SOURCES,
    Measure,
    bone_stats,
    change,
    extreme_at_gap,
    mdc_table,
)
from limbscope.reports.model import FollowupVisit
from limbscope.reports.plots import trend
from limbscope.reports.sections import references, rms_text
from limbscope.reports.styles import CONTENT_WIDTH, build_pdf, esc, num, para, table
from reportlab.lib.units import mm
from reportlab.platypus import Flowable, KeepTogether, Spacer, Table

TITLE = "Range-of-motion follow-up"


def ordered(visits: Sequence[FollowupVisit]) -> list[FollowupVisit]:
    """Visits by recording time, undated ones last (stable)."""
    dated = [v for v in visits if v.visit.recorded_at is not None]
    undated = [v for v in visits if v.visit.recorded_at is None]
    return sorted(dated, key=lambda v: _naive(v.visit.recorded_at)) + undated


def _naive(t: dt.datetime | None) -> dt.datetime:
    assert t is not None
    return t.astimezone(dt.UTC).replace(tzinfo=None) if t.tzinfo else t


def check_same_patient(visits: Sequence[FollowupVisit]) -> None:
    """Refuse visits of different patients or arms (LimbscopeError)."""
    ids = sorted({(v.visit.patient_id, v.visit.side) for v in visits})
    if len(ids) > 1:
        raise LimbscopeError("a follow-up report needs visits of one patient and arm, got "
                             + ", ".join(f"{i} ({s})" for i, s in ids))
    if not visits:
        raise LimbscopeError("a follow-up report needs at least one visit")


def _label(i: int) -> str:
    return f"V{i + 1}"


def header(visits: Sequence[FollowupVisit]) -> list[Flowable]:
    """Title, patient and the list of visits."""
    first = visits[0].visit
    rows: list[list[Any]] = [["Visit", "Recorded", "Session", "Protocol", "Version",
                              "Frames", "Calibration RMS", "Engine"]]
    for i, fv in enumerate(visits):
        v = fv.visit
        rows.append([_label(i), v.date_text, para(esc(v.session_name), "cell"),
                     para(esc(v.protocol or "-"), "cell"),
                     "-" if v.result_version is None else str(v.result_version),
                     str(fv.summary.get("frames", "-")), para(rms_text(v.calibration_rms_px),
                                                              "cell"),
                     esc(v.engine_version or "-")])
    w = CONTENT_WIDTH
    facts = table([["Patient", esc(first.patient_id), "Side", first.side, "Visits",
                    str(len(visits)), "Report version", esc(limbscope_version())]],
                  [0.1 * w, 0.18 * w, 0.07 * w, 0.1 * w, 0.08 * w, 0.07 * w, 0.14 * w, 0.26 * w],
                  header_rows=0, align_right_from=99)
    vt = table(rows, [0.05 * w, 0.13 * w, 0.17 * w, 0.16 * w, 0.08 * w, 0.07 * w, 0.22 * w,
                      0.12 * w], align_right_from=4, align_right_to=5)
    return [para(TITLE, "title"), facts, Spacer(1, 2 * mm), vt]


def measure_block(m: Measure, visits: Sequence[FollowupVisit], mdc: float) -> Flowable:
    """One measure: per-visit value and changes (left), trend plot (right)."""
    values = [m.value(v.summary.get("rom", {})) for v in visits]
    at_gap = [extreme_at_gap(v.summary.get("rom", {}).get(m.column, {}), m.endpoint)
              for v in visits]
    rows: list[list[Any]] = [["Visit", "Value", "vs baseline", "vs previous"]]
    flagged = []
    for i, value in enumerate(values):
        cells = []
        for col, j in ((2, 0), (3, i - 1)):
            if i == 0:
                cells.append("baseline" if col == 2 else "-")
                continue
            ch = change(m, value, values[j], mdc, new_at_gap=at_gap[i], old_at_gap=at_gap[j])
            cells.append(f"{num(ch.delta, signed=True)} {ch.flag}".strip())
            if ch.flag in ("IMPROVED", "WORSE"):
                flagged.append((col, i + 1))
        rows.append([f"{_label(i)} {visits[i].visit.date_text[:10]}", num(value), *cells])
    half = CONTENT_WIDTH / 2
    t = table(rows, [0.3 * half, 0.14 * half, 0.28 * half, 0.28 * half], flagged=flagged)
    refs = [] if m.normal is None else [(m.normal, f"norm {m.normal:g}")]
    plot = trend([_label(i) for i in range(len(visits))], values, title=m.label,
                 width=half - 3 * mm, references=refs)
    title = para(f"<b>{esc(m.label)}</b> ({esc(m.thesis_dof)}); minimal detectable change "
                 f"{mdc:g} deg [{m.mdc_source}]", "body")
    return KeepTogether([title, Table([[t, plot]], colWidths=[half, half])])


def dof_per_visit(visits: Sequence[FollowupVisit]) -> list[Flowable]:
    """Min / max of every thesis DoF per visit (what the registry holds)."""
    rows: list[list[Any]] = [["Visit", *(c.replace("_deg", "") for c in ANGLE_COLUMNS)]]
    for i, fv in enumerate(visits):
        rom = fv.summary.get("rom", {})
        rows.append([_label(i), *(f"{num(rom.get(c, {}).get('min'))} / "
                                  f"{num(rom.get(c, {}).get('max'))}" for c in ANGLE_COLUMNS)])
    w = CONTENT_WIDTH
    return [para("Thesis degrees of freedom per visit (min / max, degrees)", "h2"),
            table(rows, [0.1 * w] + [0.15 * w] * 6)]


def bones_per_visit(visits: Sequence[FollowupVisit]) -> list[Flowable]:
    """Bone lengths per visit with the change from baseline (they should not change)."""
    stats = [bone_stats(v.summary) for v in visits]
    bones = list(stats[0]) if stats else []
    rows: list[list[Any]] = [["Visit", *(f"{b} [cm]" for b in bones),
                              *(f"{b} vs V1" for b in bones)]]
    flagged = []
    for i, s in enumerate(stats):
        cells, deltas = [], []
        for j, b in enumerate(bones):
            mean, sd = s.get(b, {}).get("mean_cm"), s.get(b, {}).get("sd_cm")
            cells.append("-" if mean is None else f"{mean:.2f} \u00b1 {num(sd, 2)}")
            base = stats[0].get(b, {}).get("mean_cm")
            if i == 0 or mean is None or base is None:
                deltas.append("-" if i else "baseline")
                continue
            d = mean - base
            bad = abs(d) > BONE_CHANGE_CHECK_CM
            deltas.append(f"{num(d, 2, signed=True)}{' CHECK' if bad else ''}")
            if bad:
                flagged.append((1 + len(bones) + j, i + 1))
        rows.append([_label(i), *cells, *deltas])
    w = CONTENT_WIDTH
    note = para(f"Mean \u00b1 SD within each visit. CHECK: the mean moved by more than "
                f"{BONE_CHANGE_CHECK_CM} cm (half an inch, thesis section 5.3.5) from the first "
                "visit; bones do not grow in adults, so such a change points at the measurement "
                "(calibration, camera placement, coverage).", "small")
    return [para("Bone lengths across visits (quality check)", "h2"),
            table(rows, [0.08 * w] + [0.17 * w] * len(bones) + [0.136 * w] * len(bones),
                  flagged=flagged), note]


def mdc_section(mdc: Mapping[str, float]) -> list[Flowable]:
    """The minimal detectable changes in use, with sources."""
    rows: list[list[Any]] = [["Measure", "MDC [deg]", "Default", "Source"]]
    for m in MEASURES:
        rows.append([m.label, f"{mdc[m.key]:g}", f"{m.mdc_deg:g}", m.mdc_source])
    w = CONTENT_WIDTH
    note = para("A change is flagged only when it exceeds the measure's minimal detectable "
                "change (MDC). Defaults are goniometry reliability figures between examiners; "
                "they are overridable (limbscope report --mdc MEASURE=DEG). The MDC of this "
                "system itself is not yet established.", "small")
    return [para("Minimal detectable change", "h2"),
            table(rows, [0.45 * w, 0.15 * w, 0.15 * w, 0.25 * w], align_right_to=2), note]


def followup_story(visits: Sequence[FollowupVisit],
                   mdc: Mapping[str, float] | None = None) -> list[Flowable]:
    """The follow-up report's flowables."""
    check_same_patient(visits)
    vs = ordered(visits)
    table_mdc = mdc_table(mdc)
    story: list[Flowable] = header(vs)
    story.append(para("Range of motion by visit", "h2"))
    story.append(para("IMPROVED / WORSE: the change exceeds the minimal detectable change; "
                      "smaller changes are not flagged. GAP: it would be flagged, but the "
                      "visit it hinges on lost the movement near its extreme in a gap of the "
                      "recording, so the true value may be better and the data cannot tell. "
                      "Degrees.", "small"))
    for m in MEASURES:
        story += [measure_block(m, vs, table_mdc[m.key]), Spacer(1, 2 * mm)]
    story += dof_per_visit(vs)
    story += bones_per_visit(vs)
    story += mdc_section(table_mdc)
    story += references(tuple(SOURCES))
    return story


def render_followup_report(visits: Sequence[FollowupVisit], *, generated_at: dt.datetime,
                           mdc: Mapping[str, float] | None = None) -> bytes:
    """The follow-up report as PDF bytes."""
    story = followup_story(visits, mdc)
    return build_pdf(story, title=TITLE, subject_id=visits[0].visit.patient_id,
                     generated_at=generated_at)


def build_followup_report(visits: Sequence[FollowupVisit], out: str | os.PathLike[str], *,
                          generated_at: dt.datetime,
                          mdc: Mapping[str, float] | None = None) -> Path:
    """Write the follow-up report PDF to ``out`` (atomic, 0600); return its path."""
    path = Path(out)
    atomic_write_bytes(path, render_followup_report(visits, generated_at=generated_at, mdc=mdc),
                       private=True)
    return path
