"""Time-series plots of the six angle columns and the angle/length readout, drawn with OpenCV.

The same images serve the off-screen window screenshot and the Qt
workstation (shown there as a picture the user can click to jump to a
frame), so both show identical plots.  ``AnglePlots`` draws the curves once
and per frame only copies that background and adds the cursor, which keeps a
frame change cheap.  Gaps (frames where a column is empty) are shaded.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from limbscope.viz.review_data import (
    ANGLE_COLUMNS,
    BONES,
    JOINTS,
    FrameGeometry,
    ReviewData,
    percentile,
)
from numpy.typing import NDArray

__all__ = [
    "AnglePlots",
    "draw_readout",
    "readout_footer",
    "readout_notes",
    "readout_values",
    "ANGLE_LABELS",
    "READOUT_LABELS",
]

ANGLE_LABELS = {
    "shoulder_yaw_deg": "shoulder yaw",
    "shoulder_pitch_deg": "shoulder pitch",
    "shoulder_roll_deg": "shoulder roll",
    "elbow_angle_deg": "elbow angle",
    "elbow_flexion_deg": "elbow flexion",
    "wrist_roll_deg": "wrist roll",
}
#: (key, label) of the readout's values: the angle columns, then the bone lengths
READOUT_LABELS = tuple((c, ANGLE_LABELS[c]) for c in ANGLE_COLUMNS) + tuple(
    (b, f"{b} length") for b in BONES
)
CURVE_BGR = (150, 70, 20)
GAP_BGR = (205, 205, 245)
CURSOR_BGR = (20, 20, 200)
BG_BGR = (252, 252, 252)
FONT = cv2.FONT_HERSHEY_SIMPLEX


def _text(
    img: NDArray,
    s: str,
    org: tuple[int, int],
    scale: float,
    colour: tuple[int, int, int] = (40, 40, 40),
    thick: int = 1,
) -> None:
    cv2.putText(img, s, org, FONT, scale, colour, thick, cv2.LINE_AA)


def _gap_runs(valid: NDArray) -> list[tuple[int, int]]:
    """Index ranges ``[i, j)`` where ``valid`` is False."""
    runs, start = [], None
    for i, ok in enumerate(np.append(valid, True)):
        if not ok and start is None:
            start = i
        elif ok and start is not None:
            runs.append((start, i))
            start = None
    return runs


class AnglePlots:
    """Six stacked-in-a-grid angle plots over the whole session with a frame cursor.

    Parameters
    ----------
    data : ReviewData
    size : (2,) int
        Image width and height in pixels.
    cols : int
        Plots per row (6 plots in ``6 / cols`` rows).

    Examples
    --------
    >>> plots = AnglePlots(data, (900, 300))      # doctest: +SKIP
    >>> img = plots.image(row=10)                 # (300, 900, 3) BGR
    """

    def __init__(self, data: ReviewData, size: tuple[int, int], cols: int = 3) -> None:
        self.data = data
        self.size = (int(size[0]), int(size[1]))
        self.cols = cols
        self.rows = math.ceil(len(ANGLE_COLUMNS) / cols)
        self.scale = max(0.32, min(0.5, self.size[1] / self.rows / 110))
        t = np.asarray(data.time_s, dtype=np.float64)
        self.t0 = float(np.nanmin(t)) if len(t) else 0.0
        self.t1 = float(np.nanmax(t)) if len(t) else 1.0
        if self.t1 <= self.t0:
            self.t1 = self.t0 + 1.0
        self._boxes: dict[str, tuple[int, int, int, int]] = {}
        self._background = self._draw_background()

    # ----------------------------------------------------------- geometry
    def _cell(self, i: int) -> tuple[int, int, int, int]:
        """Plot area ``(x0, y0, x1, y1)`` of plot ``i``."""
        w, h = self.size
        cw, ch = w / self.cols, h / self.rows
        r, c = divmod(i, self.cols)
        pad_l, pad_r = int(34 * self.scale / 0.4), 8
        pad_t, pad_b = int(18 * self.scale / 0.4), int(14 * self.scale / 0.4)
        return (
            int(c * cw + pad_l),
            int(r * ch + pad_t),
            int((c + 1) * cw - pad_r),
            int((r + 1) * ch - pad_b),
        )

    def x_of_time(self, t: NDArray | float, box: tuple[int, int, int, int]) -> NDArray:
        """Pixel column of time ``t`` in a plot box."""
        x0, _, x1, _ = box
        return x0 + (np.asarray(t, dtype=np.float64) - self.t0) / (self.t1 - self.t0) * (x1 - x0)

    def row_at(self, x: float, y: float) -> int | None:
        """The data row nearest to the time under pixel ``(x, y)``; None outside every plot."""
        for box in self._boxes.values():
            x0, y0, x1, y1 = box
            if x0 <= x <= x1 and y0 - 4 <= y <= y1 + 4:
                t = self.t0 + (x - x0) / max(1, x1 - x0) * (self.t1 - self.t0)
                return int(np.nanargmin(np.abs(self.data.time_s - t)))
        return None

    # -------------------------------------------------------------- drawing
    def _draw_background(self) -> NDArray:
        w, h = self.size
        img = np.full((h, w, 3), BG_BGR, dtype=np.uint8)
        t = self.data.time_s
        for i, col in enumerate(ANGLE_COLUMNS):
            box = self._cell(i)
            self._boxes[col] = box
            x0, y0, x1, y1 = box
            v = self.data.angles[col]
            ok = np.isfinite(v)
            # robust range: the 5th-95th percentile widened by a quarter on each side, so a
            # few wild frames do not flatten the curve; values beyond it touch the edge
            lo, hi = (
                (float(percentile(v[ok], 5)), float(percentile(v[ok], 95)))
                if ok.any()
                else (-90.0, 90.0)
            )
            lo, hi = lo - 0.25 * (hi - lo), hi + 0.25 * (hi - lo)
            if hi - lo < 10:
                mid = (hi + lo) / 2
                lo, hi = mid - 5, mid + 5
            pad = 0.08 * (hi - lo)
            lo, hi = lo - pad, hi + pad
            cv2.rectangle(img, (x0, y0), (x1, y1), (255, 255, 255), -1)
            dt = (t[1] - t[0]) / 2 if len(t) > 1 else 0.5
            for a, b in _gap_runs(ok):
                xa = int(self.x_of_time(t[a] - dt, box))
                xb = int(self.x_of_time(t[b - 1] + dt, box))
                cv2.rectangle(img, (max(x0, xa), y0 + 1), (min(x1, xb), y1 - 1), GAP_BGR, -1)
            cv2.rectangle(img, (x0, y0), (x1, y1), (170, 170, 170), 1)
            ys = np.clip(y1 - (v - lo) / (hi - lo) * (y1 - y0), y0, y1)
            pts = np.column_stack([self.x_of_time(t, box), ys])
            runs = [
                np.round(pts[a:b] * 16).astype(np.int32) for a, b in _gap_runs(~ok) if b - a >= 1
            ]
            if runs:
                cv2.polylines(img, runs, False, CURVE_BGR, 1, cv2.LINE_AA, 4)
            _text(img, ANGLE_LABELS[col], (x0, y0 - 5), self.scale)
            for val, y in ((hi - pad, y0 + 10), (lo + pad, y1 - 2)):
                _text(
                    img,
                    f"{round(val) + 0:d}",
                    (x0 - int(32 * self.scale / 0.4), y),
                    self.scale * 0.85,
                    (110, 110, 110),
                )
        _text(
            img, f"{self.t0:.1f} s", (self._cell(0)[0], h - 3), self.scale * 0.85, (110, 110, 110)
        )
        return img

    def cursor_boxes(self, row: int) -> list[tuple[int, int, int, int]]:
        """Pixel boxes ``(x0, y0, x1, y1)`` (inclusive) ``image(row)`` draws over the curves.

        The cursor line of every plot and the space its value is written in:
        a window that shows ``image(row)`` after ``image(old)`` only needs to
        repaint these boxes of both rows.
        """
        t = float(self.data.time_s[row])
        (tw, th), base = cv2.getTextSize("+888.8", FONT, self.scale, 1)
        out = []
        for x0, y0, x1, y1 in self._boxes.values():
            x = int(round(float(self.x_of_time(t, (x0, y0, x1, y1)))))
            out.append((x - 2, y0 - 1, x + 2, y1 + 1))
            out.append((x1 - tw - 3, y0 - 5 - th - 3, x1 + 2, y0 - 5 + base + 2))
        return out

    def image(self, row: int) -> NDArray:
        """``(H, W, 3)`` BGR plots with the cursor and current values at ``row``."""
        img = self._background.copy()
        t = float(self.data.time_s[row])
        for col, box in self._boxes.items():
            x0, y0, x1, y1 = box
            x = int(round(float(self.x_of_time(t, box))))
            cv2.line(img, (x, y0), (x, y1), CURSOR_BGR, 1)
            v = float(self.data.angles[col][row])
            s = f"{v:+.1f}" if math.isfinite(v) else "gap"
            (tw, _), _ = cv2.getTextSize(s, FONT, self.scale, 1)
            _text(
                img,
                s,
                (x1 - tw, y0 - 5),
                self.scale,
                CURSOR_BGR if math.isfinite(v) else (60, 60, 200),
            )
        return img


def readout_values(g: FrameGeometry, degree: str = " deg") -> list[tuple[str, str, str | None]]:
    """``(key, label, text)`` per :data:`READOUT_LABELS` entry of frame ``g``; text None = gap.

    Angles in degrees with one decimal and the unit ``degree``, bone lengths in cm.
    """
    out = []
    for key, label in READOUT_LABELS:
        if key in g.angles:
            v, text = g.angles[key], f"{g.angles[key]:.1f}{degree}"
        else:
            v, text = g.lengths[key], f"{g.lengths[key] * 100:.1f} cm"
        out.append((key, label, text if math.isfinite(v) else None))
    return out


#: Elbow angle above which the readout warns that shoulder roll is imprecise.  Roll
#: is the forearm's direction about the humerus: a centre error moves it by an
#: angle proportional to ``1 / sin(180 - elbow angle)``, which at 150 degrees is
#: twice its value at a right-angled elbow (FORMATS.md leaves roll undefined
#: above 160).
ROLL_IMPRECISE_ELBOW_ANGLE_DEG = 150.0


def readout_notes(g: FrameGeometry) -> list[str]:
    """Short warnings about values of frame ``g`` that are shown but weak, or missing for a reason.

    * shoulder roll with the arm nearly straight (see
      :data:`ROLL_IMPRECISE_ELBOW_ANGLE_DEG`);
    * wrist roll missing although the elbow and wrist were found: the palm
      was not measured in this frame (the engine reports wrist roll only from
      the palm).
    """
    notes = []
    angle = g.angles.get("elbow_angle_deg", math.nan)
    roll = g.angles.get("shoulder_roll_deg", math.nan)
    if math.isfinite(roll) and math.isfinite(angle) and angle > ROLL_IMPRECISE_ELBOW_ANGLE_DEG:
        factor = 1.0 / math.sin(math.radians(180.0 - angle))
        notes.append(f"shoulder roll: arm nearly straight (error x{factor:.1f})")
    both = g.ellipses.get("elbow") is not None and g.ellipses.get("wrist") is not None
    if both and not math.isfinite(g.angles.get("wrist_roll_deg", math.nan)):
        notes.append("wrist roll: palm not measured in this frame")
    return notes


def readout_footer(g: FrameGeometry) -> list[str]:
    """Lines under the readout's values: the joints not estimated, then :func:`readout_notes`."""
    missing = [j for j in JOINTS if g.ellipses[j] is None]
    lines = [f"not estimated: {', '.join(missing)}"] if missing else []
    return lines + readout_notes(g)


def draw_readout(g: FrameGeometry, size: tuple[int, int], *, title: str = "") -> NDArray:
    """The current angles and bone lengths as a text panel.

    Parameters
    ----------
    g : FrameGeometry
    size : (2,) int
        Width and height in pixels.
    title : str
        First line (session / subject).

    Returns
    -------
    (H, W, 3) uint8 BGR array
    """
    w, h = size
    img = np.full((h, w, 3), BG_BGR, dtype=np.uint8)
    dark, gap = (40, 40, 40), (60, 60, 200)
    lines: list[tuple[str, str, tuple[int, int, int]]] = []
    if title:
        lines.append((title, "", dark))
    lines.append((f"frame {g.frame}", f"t = {g.time_s:.2f} s", dark))
    for _, label, text in readout_values(g):
        lines.append((label, text or "gap", dark if text else gap))
    lines += [(line, "", (30, 30, 210)) for line in readout_footer(g)]
    step = h / (len(lines) + 0.5)
    scale = max(0.3, min(0.55, step / 30, w / 640))
    for i, (label, value, col) in enumerate(lines):
        y = int(step * (i + 0.9))
        _text(img, label, (8, y), scale, col)
        if value:
            (tw, _), _ = cv2.getTextSize(value, FONT, scale, 1)
            _text(img, value, (w - 10 - tw, y), scale, col)
    return img
