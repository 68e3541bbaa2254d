"""``limbscope report``: PDF range-of-motion reports.

* ``limbscope report SESSION --out report.pdf``: the session report of one
  processed session (results from ``SESSION/results`` or ``--results DIR``).
* ``limbscope report SESSION SESSION... --out followup.pdf``: a follow-up
  report over those sessions (one patient).
* ``limbscope report --patient ID [--registry DB] --out followup.pdf``: a
  follow-up over every visit of the patient in the registry (each visit's
  latest result version).

``--mdc MEASURE=DEG`` overrides a minimal detectable change; ``--snapshot``
and ``--thumbnail`` add images (PNG) to a session report.  The footer's
"generated" time is ``$SOURCE_DATE_EPOCH`` when set (for byte-reproducible
reports), else now.  The PDF is written atomically, owner-only.
"""

from __future__ import annotations

import argparse
import datetime as dt
import logging
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from limbscope.core.errors import LimbscopeError
from limbscope.core.kinematics import ANGLE_COLUMNS
from limbscope.core.registry import Registry, VisitRecord, default_registry_path
from limbscope.core.results import Results, read_results
from limbscope.core.session import Session, load_session, sync_plan
from limbscope.reports.clinical import MEASURE_KEYS
from limbscope.reports.followup import build_followup_report
from limbscope.reports.model import FollowupVisit, ReportImage, SessionReportData, VisitInfo
from limbscope.reports.session import build_session_report

log = logging.getLogger(__name__)

NAME = "report"
HELP = "range-of-motion PDF report for one session, or a follow-up over several visits"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the sessions, ``--patient``, ``--registry``, ``--out`` and options."""
    parser.add_argument("sessions", metavar="SESSION", nargs="*",
                        help="processed session folder(s)")
    parser.add_argument("--patient", metavar="ID", help="follow-up over this registry patient")
    parser.add_argument("--registry", metavar="DB", type=Path, default=None,
                        help=f"registry database (default {default_registry_path()})")
    parser.add_argument("--out", metavar="PDF", type=Path, required=True, help="output PDF")
    parser.add_argument("--results", metavar="DIR", type=Path, default=None,
                        help="results folder of a single SESSION (default SESSION/results)")
    parser.add_argument("--mdc", metavar="MEASURE=DEG", action="append", default=[],
                        help="override a minimal detectable change; measures: "
                             + ", ".join(MEASURE_KEYS))
    parser.add_argument("--snapshot", metavar="PNG", type=Path, action="append", default=[],
                        help="3D view image for a session report (repeatable)")
    parser.add_argument("--thumbnail", metavar="PNG", type=Path, action="append", default=[],
                        help="camera view image for a session report (repeatable)")


def generated_at() -> dt.datetime:
    """``$SOURCE_DATE_EPOCH`` (seconds) when set, else the current UTC time."""
    epoch = os.environ.get("SOURCE_DATE_EPOCH")
    if epoch:
        try:
            return dt.datetime.fromtimestamp(int(epoch), dt.UTC)
        except ValueError:
            raise LimbscopeError(f"SOURCE_DATE_EPOCH must be an integer, got {epoch!r}") from None
    return dt.datetime.now(dt.UTC).replace(microsecond=0)


def parse_mdc(items: Sequence[str]) -> dict[str, float]:
    """``["elbow_flexion=8"]`` -> ``{"elbow_flexion": 8.0}`` (LimbscopeError naming --mdc)."""
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        try:
            deg = float(value)
        except ValueError:
            deg = float("nan")
        if not sep or key not in MEASURE_KEYS or not (deg >= 0):
            raise LimbscopeError(f"--mdc {item!r}: expected MEASURE=DEG with DEG >= 0 and "
                                 f"MEASURE one of {', '.join(MEASURE_KEYS)}")
        out[key] = deg
    return out


def visit_from_session(session: Session, results: Results) -> VisitInfo:
    """Visit facts from a loaded session and its results."""
    return VisitInfo(
        patient_id=session.subject.id, side=session.subject.side, session_name=session.name,
        recorded_at=session.acquisition.recorded_at, protocol=session.acquisition.protocol,
        cameras=session.camera_names,
        calibration_rms_px={c.name: c.rms_px for c in session.cameras},
        engine_version=results.summary.get("limbscope_version"))


def visit_from_record(rec: VisitRecord) -> VisitInfo:
    """Visit facts from a registry record."""
    return VisitInfo(
        patient_id=rec.patient_id, side=rec.side, session_name=rec.session_name,
        recorded_at=rec.recorded_at, protocol=rec.protocol, cameras=rec.cameras,
        calibration_rms_px=rec.calibration_rms_px, engine_version=rec.engine_version,
        result_version=rec.version, content_hash=rec.content_hash)


def session_report_data(visit: VisitInfo, results: Results, *,
                        snapshots: Sequence[ReportImage] = (),
                        thumbnails: Sequence[ReportImage] = ()) -> SessionReportData:
    """Plain report data from results (angle series, per-frame joint coverage)."""
    mask = np.stack([results.ellipses[j].present for j in ("shoulder", "elbow", "wrist")], axis=1)
    return SessionReportData(
        visit=visit, summary=results.summary, time_s=results.time_s,
        angles={c: results.columns[c] for c in ANGLE_COLUMNS}, coverage_mask=mask,
        snapshots=tuple(snapshots), thumbnails=tuple(thumbnails))


def snapshot_frames(results: Results) -> dict[str, int]:
    """Rows of maximum elbow flexion and maximum extension (for the 3D snapshots).

    Returns
    -------
    dict
        ``{"max flexion": row, "max extension": row}`` (row indices into
        ``results.frames``); empty when elbow flexion was never estimated.
    """
    flex = np.asarray(results.columns["elbow_flexion_deg"], float)
    if not np.isfinite(flex).any():
        return {}
    return {"max flexion": int(np.nanargmax(flex)), "max extension": int(np.nanargmin(flex))}


def rendered_images(session: Session, results: Results) -> tuple[list[ReportImage],
                                                                 list[ReportImage]]:
    """3D snapshots and camera thumbnails rendered for the report (through ``limbscope.viz``).

    For each row of :func:`snapshot_frames` the bones and ellipses are
    rendered off screen (``viz.screenshot.screenshot``); the camera views of
    the maximum-flexion frame get the reprojected reconstruction drawn on
    them (``viz.overlays.draw_overlays``).  When the session's videos are
    unreadable the thumbnails are left out and the report says so; a
    rendering failure is an error, not a silent omission.
    """
    from limbscope.viz.frame_source import full_resolution
    from limbscope.viz.overlays import draw_overlays
    from limbscope.viz.review_data import ReviewData
    from limbscope.viz.screenshot import screenshot

    data = ReviewData.from_results(results)
    rows = snapshot_frames(results)
    snaps = []
    for name, row in rows.items():
        img = screenshot(data, row, rig=session.rig, size=(640, 480))
        label = name.replace("_", " ")
        snaps.append(ReportImage(img, f"{label}, frame {int(results.frames[row])}", channels="bgr"))
    thumbs: list[ReportImage] = []
    n_sets = len(sync_plan(session).times)
    if rows:
        row = next(iter(rows.values()))
        frame = int(results.frames[row])
        if not 0 <= frame < n_sets:  # results that do not belong to these videos
            log.warning("frame %d is not among the session's %d frame sets: no camera "
                        "thumbnails", frame, n_sets)
            return snaps, thumbs
        images = full_resolution(session, frame)
        geometry = data.frame(row)
        for cam in session.rig:
            image = images.get(cam.name)
            if image is None:
                continue
            drawn = draw_overlays(image, cam, geometry)
            thumbs.append(ReportImage(drawn, f"{cam.name}, frame {frame}", channels="bgr"))
    return snaps, thumbs


def _check_out(out: Path, sessions: Sequence[Session]) -> None:
    if not out.parent.is_dir():
        raise LimbscopeError("output folder does not exist", out.parent)
    target = out.resolve()
    for s in sessions:
        inside = target.is_relative_to(s.root)
        if inside and not target.is_relative_to(s.root / "results"):
            raise LimbscopeError(f"refusing to write into the session folder {s.root} outside "
                                 "its results/ (raw session data is read-only)", out)


def _load(path: str, results_dir: Path | None) -> tuple[Session, Results]:
    session = load_session(path)
    folder = results_dir if results_dir is not None else session.root / "results"
    if not folder.is_dir():
        raise LimbscopeError("no results folder; run `limbscope process` first", folder)
    return session, read_results(folder)


def run(args: argparse.Namespace) -> int:
    """Build the requested report; bad input raises ``LimbscopeError`` (exit 2)."""
    mdc = parse_mdc(args.mdc)
    if args.patient and args.sessions:
        raise LimbscopeError("give either SESSION... or --patient, not both")
    if not args.patient and not args.sessions:
        raise LimbscopeError("give a SESSION (or several), or --patient ID")
    if args.results is not None and len(args.sessions) != 1:
        raise LimbscopeError("--results applies to a single SESSION")
    when = generated_at()
    if args.patient:
        _check_out(args.out, [])
        with Registry(args.registry, create=False) as reg:
            records = reg.visits(args.patient)
        if not records:
            raise LimbscopeError(f"patient {args.patient} has no visits in the registry",
                                 args.registry or default_registry_path())
        visits = [FollowupVisit(visit_from_record(r), r.summary) for r in records]
        build_followup_report(visits, args.out, generated_at=when, mdc=mdc)
        print(f"follow-up report for {args.patient} ({len(visits)} visits) -> {args.out}")
        return 0
    loaded = [_load(p, args.results) for p in args.sessions]
    _check_out(args.out, [s for s, _ in loaded])
    if len(loaded) == 1:
        session, results = loaded[0]
        snaps, thumbs = rendered_images(session, results)
        snaps += [ReportImage(p, p.stem) for p in args.snapshot]
        thumbs += [ReportImage(p, p.stem) for p in args.thumbnail]
        data = session_report_data(visit_from_session(session, results), results,
                                   snapshots=snaps, thumbnails=thumbs)
        build_session_report(data, args.out, generated_at=when)
        print(f"session report for {session.subject.id} ({session.name}) -> {args.out}")
        return 0
    visits = [FollowupVisit(visit_from_session(s, r), r.summary) for s, r in loaded]
    build_followup_report(visits, args.out, generated_at=when, mdc=mdc)
    print(f"follow-up report for {loaded[0][0].subject.id} ({len(visits)} visits) -> {args.out}")
    return 0
