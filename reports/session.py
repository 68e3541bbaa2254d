"""The session report: one visit's range of motion, bone lengths and data quality.

``build_session_report(data, out, generated_at=...)`` writes the PDF
atomically and owner-only (it holds the patient id).  Same inputs and the
same ``generated_at`` give the same bytes (reportlab ``invariant=1``); the
footer's "generated" timestamp is the only time-dependent content.
"""

from __future__ import annotations

import datetime as dt
import os
from pathlib import Path

from limbscope.core.atomic import atomic_write_bytes
from limbscope.core.version import limbscope_version
from limbscope.reports import sections
from limbscope.reports.model import SessionReportData
from limbscope.reports.styles import build_pdf
from reportlab.platypus import Flowable

TITLE = "Range-of-motion report"


def session_story(data: SessionReportData) -> list[Flowable]:
    """The report's flowables, section by section."""
    story: list[Flowable] = []
    story += sections.header(data.visit, TITLE, limbscope_version())
    story += sections.rom_table(data.summary)
    story += sections.dof_table(data.summary)
    story += sections.bone_table(data.summary)
    story += sections.quality(data)
    story += sections.angle_plots(data)
    story += sections.images("3D view", data.snapshots, 2,
                             "No 3D snapshot was supplied for this report.")
    story += sections.images("Camera views", data.thumbnails, 4,
                             "No camera thumbnails were supplied for this report.")
    story += sections.references()
    return story


def render_session_report(data: SessionReportData, *, generated_at: dt.datetime) -> bytes:
    """The session report as PDF bytes."""
    return build_pdf(session_story(data), title=TITLE, subject_id=data.visit.patient_id,
                     generated_at=generated_at)


def build_session_report(data: SessionReportData, out: str | os.PathLike[str], *,
                         generated_at: dt.datetime) -> Path:
    """Write the session report PDF to ``out`` (atomic, 0600); return its path."""
    path = Path(out)
    atomic_write_bytes(path, render_session_report(data, generated_at=generated_at),
                       private=True)
    return path
