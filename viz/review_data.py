"""Per-frame geometry the review scene, the camera overlays and the screenshot draw.

``ReviewData`` is a plain, array-based view of one session's results
(FORMATS.md section 3) or of a phantom's ``ground_truth.csv`` (section 4):
joint ellipses, bone ends, angles and bone lengths as ``(K, ...)`` arrays with
NaN for "not estimated".  It is built once from ``core.results.Results`` (or a
ground-truth file) so that changing frame is only array indexing.

Nothing here imports VTK.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from limbscope.core.anatomy import BONE_END_NAMES, JOINTS
from limbscope.core.errors import ResultsError
from limbscope.core.kinematics import ANGLE_COLUMNS
from numpy.typing import NDArray

__all__ = [
    "ANGLE_COLUMNS",
    "BONES",
    "BONE_END_NAMES",
    "JOINTS",
    "EllipseTrack",
    "FrameGeometry",
    "ReviewData",
    "gap_reason",
    "percentile",
]

#: bone -> (proximal end, distal end, joints whose ellipses it needs)
BONES: dict[str, tuple[str, str, tuple[str, ...]]] = {
    "humerus": ("humerus_proximal", "humerus_distal", ("shoulder", "elbow")),
    "radius": ("radius_proximal", "radius_distal", ("elbow", "wrist")),
    "ulna": ("ulna_proximal", "ulna_distal", ("elbow", "wrist")),
}
LENGTH_COLUMNS = {"humerus": "humerus_len_m", "radius": "radius_len_m", "ulna": "ulna_len_m"}


def percentile(values: NDArray, q: float, axis: int = 0) -> NDArray:
    """``np.percentile(values, q, axis)`` (its default linear method) by sorting.

    ``np.percentile`` and ``np.median`` import ``numpy.ma`` on first use
    (through ``np.unique``), 0.15 s of the workstation's launch.

    Parameters
    ----------
    values : array
        Finite values, non-empty along ``axis``.
    q : float
        Percentile in [0, 100].
    """
    a = np.sort(np.asarray(values, dtype=np.float64), axis=axis)
    pos = (a.shape[axis] - 1) * q / 100.0
    lo = int(np.floor(pos))
    hi = min(lo + 1, a.shape[axis] - 1)
    frac = pos - lo
    low, high = np.take(a, lo, axis=axis), np.take(a, hi, axis=axis)
    return low + (high - low) * frac


# Display colours (RGB 0..1), shared by the 3D scene, the overlays and the screenshot.
BONE_COLOUR = (0.93, 0.88, 0.76)
JOINT_COLOURS = {
    "shoulder": (1.0, 0.55, 0.1),
    "elbow": (0.85, 0.2, 0.75),
    "wrist": (0.1, 0.7, 0.95),
}
TRUTH_COLOUR = (0.1, 0.75, 0.25)
GHOST_COLOUR = (0.55, 0.6, 0.75)
CAMERA_COLOUR = (0.3, 0.3, 0.35)
GAP_COLOUR = (0.85, 0.05, 0.05)


@dataclass(frozen=True)
class EllipseTrack:
    """One joint's cross-section ellipse over all frames; NaN rows = not estimated.

    Attributes
    ----------
    centre, normal, major : (K, 3) arrays
        Centre, unit plane normal, unit major-axis direction (FORMATS.md ``ellipses.csv``).
    a, b : (K,) arrays
        Semi-major and semi-minor axes in metres.
    """

    centre: NDArray
    normal: NDArray
    major: NDArray
    a: NDArray
    b: NDArray

    @classmethod
    def empty(cls, n: int) -> EllipseTrack:
        """A track of ``n`` frames with nothing estimated."""
        nan3 = np.full((n, 3), np.nan)
        return cls(nan3.copy(), nan3.copy(), nan3.copy(), np.full(n, np.nan), np.full(n, np.nan))

    def valid(self, k: int) -> bool:
        """True when frame row ``k`` has a complete, finite ellipse."""
        vals = np.concatenate(
            [self.centre[k], self.normal[k], self.major[k], [self.a[k], self.b[k]]]
        )
        return bool(np.all(np.isfinite(vals)))


@dataclass(frozen=True)
class FrameGeometry:
    """What one frame shows: ``None`` / NaN marks what was not estimated.

    Attributes
    ----------
    row, frame : int
        Row in the arrays and frame-set index (FORMATS.md section 1).
    time_s : float
    ellipses : dict of str -> dict or None
        Per joint ``{"centre", "normal", "major": (3,), "a", "b": float}``.
    centres : dict of str -> (3,) array
        Joint centres (kinematics columns), NaN when missing.
    ends : dict of str -> (3,) array
        Bone ends, NaN when missing.
    angles : dict of str -> float
    lengths : dict of str -> float
    """

    row: int
    frame: int
    time_s: float
    ellipses: dict[str, dict[str, Any] | None]
    centres: dict[str, NDArray]
    ends: dict[str, NDArray]
    angles: dict[str, float]
    lengths: dict[str, float]

    def bone_ok(self, bone: str) -> bool:
        """True when both ends of ``bone`` are known."""
        p, d, _ = BONES[bone]
        return bool(np.all(np.isfinite(self.ends[p])) and np.all(np.isfinite(self.ends[d])))


@dataclass(frozen=True)
class ReviewData:
    """All frames of one result set as arrays (see module docstring).

    Attributes
    ----------
    frames : (K,) int array
        Frame-set indices, one per row.
    time_s : (K,) array
    centres : dict of str -> (K, 3) array
    ellipses : dict of str -> EllipseTrack
        Empty tracks (all NaN) for ground truth, which has no ellipses.
    ends : dict of str -> (K, 3) array
    angles : dict of str -> (K,) array
    lengths : dict of str -> (K,) array
    side : str
    summary : dict
    """

    frames: NDArray
    time_s: NDArray
    centres: dict[str, NDArray]
    ellipses: dict[str, EllipseTrack]
    ends: dict[str, NDArray]
    angles: dict[str, NDArray]
    lengths: dict[str, NDArray]
    side: str = "right"
    summary: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.frames)

    # ------------------------------------------------------------ construction
    @classmethod
    def from_results(cls, results: Any) -> ReviewData:
        """Build from a ``limbscope.core.results.Results`` (see ``read_results``).

        Parameters
        ----------
        results : Results
            ``frames``, ``time_s``, ``columns`` (kinematics), ``ellipses``,
            ``bone_ends`` and ``summary`` as ``core.results`` defines them.
        """
        frames = np.asarray(results.frames, dtype=np.int64)
        n = len(frames)
        cols = {k: np.asarray(v, dtype=np.float64) for k, v in dict(results.columns).items()}
        ends_src = results.bone_ends
        ends = {name: _take3(ends_src, name, n) for name in BONE_END_NAMES}
        ellipses = {j: _ellipse_track(results.ellipses, j, frames) for j in JOINTS}
        summary = dict(getattr(results, "summary", {}) or {})
        side = str(summary.get("subject", {}).get("side", "right"))
        return cls._assemble(
            frames,
            np.asarray(results.time_s, dtype=np.float64),
            cols,
            ellipses,
            ends,
            side,
            summary,
        )

    @classmethod
    def from_ground_truth(cls, path: str | Path, side: str = "right") -> ReviewData:
        """Read a phantom session's ``ground_truth.csv`` (FORMATS.md section 4).

        Raises
        ------
        ResultsError
            When the file is missing or malformed (from ``core.results.read_ground_truth``).
        """
        from limbscope.core.results import read_ground_truth

        gt = read_ground_truth(path)
        n = len(gt.frames)
        cols = {k: np.asarray(v, dtype=np.float64) for k, v in gt.columns.items()}
        ends = {name: _take3(gt.bone_ends, name, n) for name in BONE_END_NAMES}
        ellipses = {j: EllipseTrack.empty(n) for j in JOINTS}
        return cls._assemble(
            np.asarray(gt.frames, dtype=np.int64),
            np.asarray(gt.time_s, float),
            cols,
            ellipses,
            ends,
            side,
            {},
        )

    @classmethod
    def _assemble(
        cls,
        frames: NDArray,
        time_s: NDArray,
        cols: Mapping[str, NDArray],
        ellipses: dict[str, EllipseTrack],
        ends: dict[str, NDArray],
        side: str,
        summary: dict,
    ) -> ReviewData:
        n = len(frames)
        nan = np.full(n, np.nan)
        centres = {}
        for j in JOINTS:
            keys = [f"{j}_{c}" for c in "xyz"]
            if all(k in cols for k in keys):
                centres[j] = np.column_stack([cols[k] for k in keys])
            else:
                centres[j] = ellipses[j].centre.copy()
        angles = {c: np.asarray(cols.get(c, nan), dtype=np.float64) for c in ANGLE_COLUMNS}
        lengths = {
            b: np.asarray(cols.get(c, nan), dtype=np.float64) for b, c in LENGTH_COLUMNS.items()
        }
        return cls(frames, time_s, centres, ellipses, ends, angles, lengths, side, summary)

    # ----------------------------------------------------------------- access
    def row_of(self, frame: int) -> int:
        """Row holding frame-set index ``frame``.

        Raises
        ------
        ValueError
            When no row has that frame.
        """
        hits = np.flatnonzero(self.frames == int(frame))
        if hits.size == 0:
            lo, hi = (int(self.frames.min()), int(self.frames.max())) if len(self) else (0, -1)
            raise ValueError(f"frame {frame} is not in the results (frames {lo}..{hi})")
        return int(hits[0])

    def frame(self, row: int) -> FrameGeometry:
        """Geometry of row ``row`` (``0 <= row < len(self)``)."""
        if not 0 <= row < len(self):
            raise IndexError(f"row {row} out of range 0..{len(self) - 1}")
        ell: dict[str, dict[str, Any] | None] = {}
        for j, tr in self.ellipses.items():
            ell[j] = (
                dict(
                    centre=tr.centre[row],
                    normal=tr.normal[row],
                    major=tr.major[row],
                    a=float(tr.a[row]),
                    b=float(tr.b[row]),
                )
                if tr.valid(row)
                else None
            )
        return FrameGeometry(
            row=row,
            frame=int(self.frames[row]),
            time_s=float(self.time_s[row]),
            ellipses=ell,
            centres={j: v[row] for j, v in self.centres.items()},
            ends={k: v[row] for k, v in self.ends.items()},
            angles={k: float(v[row]) for k, v in self.angles.items()},
            lengths={k: float(v[row]) for k, v in self.lengths.items()},
        )


def gap_reason(g: FrameGeometry, *, has_ellipses: bool = True) -> str | None:
    """One line saying what is missing in frame ``g`` and why, or ``None`` when complete.

    Parameters
    ----------
    g : FrameGeometry
    has_ellipses : bool
        False for data without ellipses (ground truth): judge joints by centres.
    """
    if has_ellipses:
        missing = [j for j in JOINTS if g.ellipses[j] is None]
    else:
        missing = [j for j in JOINTS if not np.all(np.isfinite(g.centres[j]))]
    hidden = [b for b in BONES if not g.bone_ok(b)]
    undefined = [c for c in ANGLE_COLUMNS if not math.isfinite(g.angles[c])]
    if not missing and not hidden:
        return None
    parts = []
    if missing:
        parts.append(f"{', '.join(missing)} not estimated in this frame")
    if hidden:
        parts.append(f"hidden: {', '.join(hidden)}")
    if undefined:
        parts.append(f"{len(undefined)} angle(s) undefined")
    return f"GAP frame {g.frame}: " + "; ".join(parts)


# --------------------------------------------------------------------- helpers
def _take3(src: Mapping[str, Any], name: str, n: int) -> NDArray:
    """Bone end ``name`` as (n, 3) from ``Results.bone_ends`` (name -> (n, 3) array)."""
    arr = np.asarray(src.get(name, np.empty((0, 3))), dtype=np.float64)
    if arr.shape != (n, 3):
        raise ResultsError(f"results bone end {name!r} has shape {arr.shape}, expected ({n}, 3)")
    return arr


def _ellipse_track(src: Mapping[str, Any], joint: str, frames: NDArray) -> EllipseTrack:
    """A joint's track from ``Results.ellipses`` (``core.results.EllipseTrack`` per joint)."""
    n = len(frames)
    data = src.get(joint)
    if data is None:
        return EllipseTrack.empty(n)
    tr = EllipseTrack(
        *(
            np.asarray(getattr(data, k), dtype=np.float64)
            for k in ("centre", "normal", "major", "a", "b")
        )
    )
    if tr.centre.shape != (n, 3) or tr.a.shape != (n,):
        raise ResultsError(f"results ellipses for {joint!r}: {len(tr.centre)} rows for {n} frames")
    return tr
