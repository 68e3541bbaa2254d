"""Application state of the review workstation, free of Qt and VTK.

``ReviewModel`` holds what the window shows — the session, its results, the
phantom ground truth if any, the camera frames and the current frame — and
tells listeners when the frame changes (napari's model/view split).  The Qt
window, the off-screen screenshot and the tests all drive the same object.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from limbscope.core.camera import Rig
from limbscope.core.errors import LimbscopeError, ResultsError
from limbscope.core.results import read_results
from limbscope.core.session import load_session
from limbscope.viz.review_data import ReviewData

__all__ = ["ReviewModel", "open_review"]

log = logging.getLogger(__name__)

GROUND_TRUTH_FILE = "ground_truth.csv"


def session_rig(session: Any) -> Rig:
    """The calibrated cameras the session records, in stream order."""
    cams = tuple(session.cameras)
    ref = session.rig.reference if session.rig.reference in {c.name for c in cams} else cams[0].name
    return Rig(cams, ref)


@dataclass
class ReviewModel:
    """What the workstation shows.

    Attributes
    ----------
    session : Session
    results_dir : Path
    data : ReviewData
        The results as arrays.
    rig : Rig
        The session's cameras.
    truth : ReviewData or None
        ``ground_truth.csv`` of a phantom session.
    row : int
        Current row of ``data``.
    playing : bool
    """

    session: Any
    results_dir: Path
    data: ReviewData
    rig: Rig
    truth: ReviewData | None = None
    row: int = 0
    playing: bool = False
    _listeners: list[Callable[[int], None]] = field(default_factory=list, repr=False)
    _warming: threading.Thread | None = field(default=None, repr=False)

    # --------------------------------------------------------------- videos
    def warm_videos(self) -> None:
        """Start counting the camera videos' frames in the background (see ``wait_videos``).

        ``core.session.sync_plan`` counts every stream by decoding it once (about
        a second of CPU for four 250-frame videos); started here, the counting
        runs on other cores while the window's libraries are still importing.
        """
        if self._warming is None:
            from limbscope.viz.frame_source import warm_frame_counts

            self._warming = threading.Thread(
                target=warm_frame_counts, args=(self.session,), name="limbscope-warm", daemon=True
            )
            self._warming.start()

    def wait_videos(self) -> None:
        """Wait for ``warm_videos`` to finish (no-op when it was not started)."""
        if self._warming is not None:
            self._warming.join()

    # ------------------------------------------------------------ listeners
    def connect(self, callback: Callable[[int], None]) -> None:
        """Call ``callback(row)`` whenever the current frame changes."""
        self._listeners.append(callback)

    def disconnect(self, callback: Callable[[int], None]) -> None:
        """Stop calling ``callback``."""
        if callback in self._listeners:
            self._listeners.remove(callback)

    # ----------------------------------------------------------- navigation
    @property
    def n_rows(self) -> int:
        """Number of frames in the results."""
        return len(self.data)

    @property
    def frame(self) -> int:
        """Frame-set index of the current row."""
        return int(self.data.frames[self.row])

    def set_row(self, row: int) -> int:
        """Go to row ``row`` (clamped to the session); returns the row now current."""
        row = max(0, min(int(row), self.n_rows - 1))
        if row != self.row:
            self.row = row
            for cb in list(self._listeners):
                cb(row)
        return self.row

    def step(self, delta: int) -> int:
        """Move ``delta`` frames (negative: back)."""
        return self.set_row(self.row + int(delta))

    def jump_to_frame(self, frame: int) -> int:
        """Go to frame-set index ``frame``.

        Raises
        ------
        LimbscopeError
            When the results hold no such frame.
        """
        try:
            return self.set_row(self.data.row_of(frame))
        except ValueError as exc:
            raise LimbscopeError(str(exc), self.results_dir) from None

    def advance(self) -> int:
        """One playback tick: next frame, wrapping to the start at the end."""
        return self.set_row(0 if self.row >= self.n_rows - 1 else self.row + 1)

    @property
    def title(self) -> str:
        """``subject id - session name`` (pseudonymous)."""
        return f"{self.session.subject.id} - {self.session.name}"


def open_review(
    session_path: str | Path,
    results_dir: str | Path | None = None,
    calibration: str | Path | None = None,
    *,
    warm_videos: bool = False,
) -> ReviewModel:
    """Load a session, its results and any phantom ground truth.

    Parameters
    ----------
    session_path : path-like
        Session folder (FORMATS.md section 1).
    results_dir : path-like, optional
        Results folder; default ``SESSION/results``.
    calibration : path-like, optional
        Calibration to use instead of the session's.
    warm_videos : bool
        Start counting the videos' frames in the background now
        (``ReviewModel.warm_videos``; for the workstation, which needs them).

    Raises
    ------
    LimbscopeError
        Bad session, missing or malformed results (with the ``process`` hint).
    """
    session = load_session(session_path, calibration)
    rdir = Path(results_dir) if results_dir is not None else session.root / "results"
    if not rdir.is_dir():
        raise ResultsError(
            f"no results folder; run `limbscope process {session.root}` first "
            "or pass --results DIR",
            rdir,
        )
    data = ReviewData.from_results(read_results(rdir))
    if len(data) == 0:
        raise ResultsError("results hold no frames", rdir)
    truth = None
    gt = session.root / GROUND_TRUTH_FILE
    if gt.is_file():
        truth = ReviewData.from_ground_truth(gt, side=data.side)
        log.info("phantom ground truth: %s", gt)
    model = ReviewModel(
        session=session, results_dir=rdir, data=data, rig=session_rig(session), truth=truth
    )
    if warm_videos:
        model.warm_videos()
    return model
