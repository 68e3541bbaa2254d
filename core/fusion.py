"""Frame-set fusion: the 3D stage with multi-view consistency and 3D tracking.

:class:`FrameFusion` receives, frame set by frame set, every camera's
:class:`~limbscope.core.joints2d.ViewObservation`, reconstructs the joint
ellipses (thesis 4.8, :func:`limbscope.core.reconstruct.reconstruct_joints`)
and returns :class:`~limbscope.core.results.FrameResult` rows.

``method="thesis"`` is the thesis' 3D stage and nothing else: the perspective
ellipse in the reference view, the diameter gate, and a gap wherever a joint
was not found in two views.

``method="default"`` adds, each measurable by ``benchmarks/accuracy.py``:

* the original ellipse fitted to every view's silhouette tangent planes at once
  (``reconstruct_joints(method="multi")``: exact for a limb that is locally a
  cylinder, where the thesis' reference-view perspective ellipse is biased
  because silhouette rays touch the limb off the cross-section plane), with
  planes re-derived from the first pass's centres;
* **3D tracking of a joint the 2D stage missed** — the straight arm with no
  elbow corner, the forearm occluding the elbow, a wrist aligned with the
  hand.  The joint's 3D centre is predicted from the previous 3D state (the
  elbow from the shoulder and wrist of this frame and the segment lengths
  measured so far, the others from their last position), projected into every
  view, and the limb's two contour points are measured there on the
  perpendicular to the view's medial line.  The joint is then reconstructed
  from those *measured* contour points like any other, so the prediction only
  chooses where along the limb the cross-section is taken; its centre, plane
  and axes still come from the images;
* an optional gap-aware temporal filter of the joint centres (``smooth``).
"""

from __future__ import annotations

import itertools
import math
from collections import deque
from collections.abc import Mapping

import cv2
import numpy as np
from limbscope.core.anatomy import JOINTS, JointEllipse
from limbscope.core.axes import Axis3D, closest_point_between, segment_axis, split_medial
from limbscope.core.camera import Rig, triangulate
from limbscope.core.hand import palm_axis, with_palm_axis
from limbscope.core.joints2d import ViewObservation, contour_points_at
from limbscope.core.reconstruct import (
    JointReconstruction,
    original_ellipse_known_shape,
    original_ellipse_multi,
    reconstruct_joints,
)
from limbscope.core.results import FrameResult, frame_result
from numpy.typing import NDArray

#: Frames a tracked joint may be carried without any view detecting it.
TRACK_HORIZON = 15
#: Segment-length memory (frames) for the elbow prediction.
LENGTH_MEMORY = 60
#: Anatomically plausible semi-axes of a limb cross-section (metres): from a
#: child's wrist depth to a large adult's shoulder; outside this the fit is degenerate.
AXIS_RANGE_M = (0.005, 0.15)
#: View-outlier reprojection threshold at 640 x 480 (scaled with the image diagonal).
OUTLIER_PX_REF = 10.0
#: How far the shoulder centre may stray from its running median (metres):
#: the shoulder girdle's own excursion in the ROM protocols plus noise.
SHOULDER_WANDER_M = 0.10
#: Relative change of the upper-arm or forearm length (centre to centre) that
#: marks a joint centre as wrong.  Segments are rigid; accepted joint centres
#: scatter about 1-1.5 cm each (phantom benchmark, median error), i.e. about 7 %
#: of a 27 cm segment length in their difference, so 15 % is about two sigma.
#: (25 % let through elbows 7 cm off the truth.)
SEGMENT_LENGTH_TOL = 0.15
#: How many limb half-widths (plus the outlier threshold) a joint centre may
#: project from a view's medial line before that view contradicts it.
SILHOUETTE_MARGIN = 2.0
#: Largest tangent-direction condition (``JointReconstruction.shape_condition``)
#: of a free fit whose semi-axes are remembered as the joint's size.
SHAPE_CONDITION_MAX = 10.0
#: Centre-to-centre segment lengths any patient old enough for this exam has
#: (metres): from a small child's upper arm / forearm to a very tall adult's
#: (adult humerus 0.26-0.37 m, radius 0.20-0.29 m; anthropometric tables).
SEGMENT_RANGE_M = {"upper": (0.12, 0.45), "fore": (0.10, 0.40)}
#: Upper-arm to forearm length ratio (joint centre to joint centre) of a human
#: arm: about 1.27 in anthropometric tables (Winter: 0.186 and 0.146 of the
#: height), 1.05-1.06 on the phantoms; the range leaves room for joint-centre
#: noise and other proportions.  Segment lengths remembered out of it are
#: forgotten (:meth:`FrameFusion._forget_disproportionate_lengths`).
SEGMENT_RATIO_RANGE = (0.75, 1.6)
#: Entries each length memory needs before its proportion is judged.
SEGMENT_RATIO_MIN_ENTRIES = 5
#: Frames over which the shoulder end must be the more stationary one, and
#: the spread (metres) above which a moving "shoulder" is taken seriously.
END_TRACK_FRAMES = 30
END_SPREAD_MIN_M = 0.08
#: Interior elbow angle below which a pose is anatomically impossible (full
#: active flexion is about 150 degrees, i.e. an elbow angle of 30; Hall & Brody).
MIN_ELBOW_ANGLE_DEG = 25.0
#: Frames in a row the views' own shoulder/wrist labels may contradict the 3D
#: track before the views win (:meth:`FrameFusion._relabel_ends`).
RELABEL_PATIENCE = 5
#: Report wrist roll only where the palm gave the forearm's roll axis
#: (:func:`~limbscope.core.hand.palm_axis`).  The wrist section alone is about
#: 10 x 6 px at 640 x 480, too small for its major axis to be a measurement: on
#: the default phantom's motion session, in the frames where both exist, the
#: wrist's own axis is off the true styloid line by a mean 18.7 degrees (p90
#: 59) against 6.8 (p90 12) for the palm's.  A frame without a palm then has a
#: gap in wrist roll rather than a value that is wrong by tens of degrees.
ROLL_NEEDS_PALM = True
#: Report a wrist only in frames that also have an elbow.  Without the elbow
#: nothing ties the distal end the views found to the forearm: where the hand
#: is at the head, the views' arms end at the elbow (the head removal cuts the
#: forearm away) and that end, taken for the wrist, triangulates consistently.
#: Measured on the motion phantoms, wrists reported without an elbow were a
#: median 248 / 53 / 80 mm from the truth (default / dark-ring3 / light-lab4;
#: 10, 19 and 21 of them over 100 mm) against 8 / 24 / 32 mm with one.  The
#: tracker keeps such a wrist (its state is unchanged); only the output omits it.
#: No angle changes: elbow angle and wrist roll need the elbow anyway.
WRIST_NEEDS_ELBOW = True
#: Joints whose contour points are re-measured in every view at the projection
#: of their triangulated centre, so that all views cut the same cross-section.
#: The 2D wrist is the deepest convexity defect between hand and forearm, which
#: each view sees at a different place along the limb (the hand widens there),
#: so the views' points belong to sections centimetres apart and the fitted
#: section's size swings (about 20 % frame to frame) until the diameter gate
#: drops it.  Default phantom, motion: wrist coverage 72 -> 78 %, elbow angle
#: estimated in 171 frames instead of 158 at the same MAE.  The elbow corner and
#: the shoulder end are placed consistently enough: re-cutting them too made
#: shoulder yaw and roll worse there (max 4.2 -> 5.3 and 8.4 -> 8.6 degrees).
RECUT_JOINTS = ("wrist",)
#: Joints whose diameter gate (:meth:`FrameFusion._gate`) rejects only the
#: fitted section, not the joint: a gated section is refitted at the joint's
#: running size (:meth:`FrameFusion._known_shape_fallback`, which leaves a gap
#: when that size does not fit the frame's tangent lines).  The wrist section
#: is about 10 x 6 px at 640 x 480, so eight tangent lines pin its size to
#: about a third: on the motion sessions the wrists the gate dropped had
#: centres as good as the accepted ones (default phantom: median 8.9 mm from
#: the truth, 18 frames, against 8.5 mm for the 200 accepted).  Effect, same 2D:
#: wrist coverage 80 -> 87 % (default), 58 -> 63 (dark-ring3), 48 -> 54
#: (light-lab4), elbow angle in 18/6/5 more frames at an equal or lower MAE.
#: Gating the shoulder and elbow sections this way too cost light-lab4 14 of
#: its 54 elbow-angle frames.  Such a frame's wrist roll is a gap: the palm
#: rolls of the 18 default frames were off by a mean 16.1 degrees (8.97 in the
#: others), the wrist being hard to see there.
GATE_SECTION_ONLY = ("wrist",)
#: Estimates the running-median diameter gate remembers.
GATE_MEMORY = 31
#: Smallest bend (angle between the limb axes, degrees) at which the axes'
#: intersection places the elbow; below it the axes are too nearly parallel.
MIN_BEND_DEG = 15.0
#: Smallest bend at which ``upper x fore`` gives the hinge axis: their
#: direction errors grow as 1 / sin(bend) in the cross product.  Measured on the
#: default phantom's motion session against the true hinge: at 15-30 degrees of
#: bend the axes' hinge is off by 4.8 degrees (mean), the fitted elbow section's
#: own major axis by 10.7; below 15 the section's axis is better (6.8 vs 8.5).
HINGE_MIN_BEND_DEG = 15.0
#: Bent-arm frames whose segment lengths must be known before straight-arm
#: elbows are placed at those lengths instead of the 2D length ratio.
BENT_LENGTHS_MIN = 5
#: The axes' intersection may move the elbow at most this far (metres, about
#: the elbow's diameter) from its silhouette estimate.
MAX_ELBOW_SHIFT_M = 0.08


def _circle_point(S: NDArray, W: NDArray, lu: float, lf: float, near: NDArray) -> NDArray:
    """The elbow position at distances ``lu`` from S and ``lf`` from W nearest ``near``."""
    sw = W - S
    d = float(np.linalg.norm(sw))
    axis = sw / d
    if d >= lu + lf:  # straight (or over-stretched): on the line, humerus length from S
        return S + axis * lu * d / (lu + lf)
    along = (lu * lu - lf * lf + d * d) / (2 * d)
    radius = math.sqrt(max(lu * lu - along * along, 0.0))
    centre = S + along * axis
    off = near - centre
    off -= (off @ axis) * axis
    n = np.linalg.norm(off)
    if n < 1e-9:
        return centre
    return centre + radius * off / n


def _unit(v: NDArray) -> NDArray:
    return v / np.linalg.norm(v)


def _moved(
    e: JointEllipse, centre: NDArray, normal: NDArray, major: NDArray | None = None
) -> JointEllipse:
    """``e`` at a new centre and plane normal, its major axis kept in the new plane."""
    n = _unit(np.asarray(normal, float))
    m = e.major if major is None else np.asarray(major, float)
    m = m - (m @ n) * n
    if np.linalg.norm(m) < 1e-6:  # old major along the new normal: any in-plane axis
        m = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    return JointEllipse(centre=np.asarray(centre, float), normal=n, major=_unit(m), a=e.a, b=e.b)


#: Eq. 4.8: each joint's cross-section normal as the difference of two centres.
_NORMAL_PAIRS = {
    "shoulder": ("elbow", "shoulder"),
    "elbow": ("shoulder", "wrist"),
    "wrist": ("elbow", "wrist"),
}


def _plane_normal(
    joint: str,
    centre: NDArray | None,
    ellipses: Mapping[str, JointEllipse | None],
    known: Mapping[str, NDArray | None],
) -> NDArray | None:
    """Eq. 4.8 normal of ``joint`` at ``centre``; neighbours measured or predicted this frame."""
    if centre is None or not np.all(np.isfinite(centre)):
        return None
    ends = []
    for k in _NORMAL_PAIRS[joint]:
        e = ellipses.get(k)
        p = centre if k == joint else (e.centre if e is not None else known.get(k))
        if p is None or not np.all(np.isfinite(p)):
            return None
        ends.append(np.asarray(p, float))
    d = ends[0] - ends[1]
    n = np.linalg.norm(d)
    return d / n if n > 0 else None


def _mean_axis(e: JointEllipse, window: list[JointEllipse]) -> NDArray:
    """The window's mean major axis (axes are lines) in ``e``'s plane.

    The principal eigenvector of the summed outer products ``m m^T`` of the
    axes projected onto ``e``'s plane; ``e.major`` when they cancel out.
    """
    n = e.normal
    proj = np.array([w.major - (w.major @ n) * n for w in window])
    vals, vecs = np.linalg.eigh(proj.T @ proj)
    if vals[-1] - vals[-2] < 1e-9:
        return e.major
    m = vecs[:, -1] - (vecs[:, -1] @ n) * n
    return m / np.linalg.norm(m)


def _points_changed(a: Mapping[str, Mapping[str, NDArray | None]],
                    b: Mapping[str, Mapping[str, NDArray | None]]) -> bool:
    """Whether any view's contour points of any joint differ between ``a`` and ``b``."""
    for j, views in b.items():
        for n, p in views.items():
            q = a[j][n]
            if (p is None) != (q is None) or (p is not None and not np.array_equal(p, q)):
                return True
    return False


def _in_hidden(obs: ViewObservation, x: NDArray) -> bool:
    """True when image point ``x`` lies in ``obs``'s hidden band (its edge included)."""
    if obs.hidden is None:
        return False
    poly = np.asarray(obs.hidden, np.float32).reshape(-1, 1, 2)
    return cv2.pointPolygonTest(poly, (float(x[0]), float(x[1])), False) >= 0


def _plausible(e: JointEllipse | None) -> JointEllipse | None:
    """``e`` if its semi-axes are anatomically possible (:data:`AXIS_RANGE_M`), else None."""
    if e is None:
        return None
    lo, hi = AXIS_RANGE_M
    return e if lo <= e.b <= e.a <= hi else None


class FrameFusion:
    """Stateful 3D stage over a session's frame sets (see the module docstring).

    Parameters
    ----------
    rig : Rig
    side : {"right", "left"}
    method : {"default", "thesis"}
    smooth : bool
        Centred moving median/mean filter of joint centres over ``window``
        frames, never across gaps (default method only).
    gate_rel, outlier_px : float
        Diameter gate and view-outlier threshold of the 3D stage.
    """

    def __init__(
        self,
        rig: Rig,
        side: str,
        *,
        method: str = "default",
        smooth: bool = False,
        window: int = 5,
        gate_rel: float = 0.3,
        outlier_px: float | None = None,
    ) -> None:
        self.rig = rig
        self.side = side
        self.method = method
        self.smooth = smooth and method != "thesis"
        self.window = window
        self.gate_rel = gate_rel
        diag = max(math.hypot(*c.image_size) for c in rig)
        self.outlier_px = outlier_px if outlier_px is not None else OUTLIER_PX_REF * diag / 800.0
        self.previous: dict[str, JointEllipse] = {}
        self.last_seen: dict[str, int] = {}
        self.lengths: dict[str, deque] = {
            "upper": deque(maxlen=LENGTH_MEMORY),
            "fore": deque(maxlen=LENGTH_MEMORY),
        }
        # segment lengths of frames whose elbow the limb axes' crossing placed (a bent arm)
        self.bent_lengths: dict[str, deque] = {
            "upper": deque(maxlen=LENGTH_MEMORY),
            "fore": deque(maxlen=LENGTH_MEMORY),
        }
        self._bent_now = False
        self._section_gated: set[str] = set()  # this frame's GATE_SECTION_ONLY joints gated
        self._label_disagreement = 0
        self._end_tracks: tuple[deque, deque] = (deque(maxlen=END_TRACK_FRAMES),
                                                 deque(maxlen=END_TRACK_FRAMES))
        self.shapes: dict[str, deque] = {j: deque(maxlen=LENGTH_MEMORY) for j in JOINTS}
        self.shoulder_track: deque = deque(maxlen=LENGTH_MEMORY)
        self.diameters: dict[str, deque] = {j: deque(maxlen=GATE_MEMORY) for j in JOINTS}
        # frames whose wrist roll had no palm measurement (a gap, ROLL_NEEDS_PALM)
        self._roll_unmeasured: set[int] = set()
        self._buffer: deque = deque()
        self._buffer_start = 0
        self._emitted = 0

    # ----------------------------------------------------------------- public
    def push(
        self, frame: int, time_s: float, observations: Mapping[str, ViewObservation]
    ) -> list[FrameResult]:
        """Fuse one frame set; returns the results that are final (in frame order)."""
        ellipses = self._reconstruct(frame, observations)
        if WRIST_NEEDS_ELBOW and self.method != "thesis" and ellipses.get("elbow") is None:
            ellipses = {**ellipses, "wrist": None}
        result = frame_result(frame, time_s, ellipses, self.side)
        if not self.smooth:
            result = self._roll_checked(result)
            self._roll_unmeasured.discard(frame)
            return [result]
        self._buffer.append(result)
        return self._emit(final=False)

    def flush(self) -> list[FrameResult]:
        """Results still held by the temporal filter at the end of the session."""
        return self._emit(final=True) if self.smooth else []

    def _emit(self, final: bool) -> list[FrameResult]:
        """Smoothed results whose centred window is complete (all of them when ``final``).

        ``self._buffer[0]`` is result number ``self._buffer_start`` of the
        session; ``self._emitted`` results have gone out.  A result needs
        ``window // 2`` successors before it is final; the buffer keeps
        ``window // 2`` predecessors of the next one to emit.
        """
        half = self.window // 2
        out = []
        end = self._buffer_start + len(self._buffer)
        while self._emitted < end and (final or self._emitted + half < end):
            out.append(self._smoothed(self._emitted - self._buffer_start))
            self._emitted += 1
        while self._buffer and self._buffer_start < self._emitted - half:
            self._roll_unmeasured.discard(self._buffer.popleft().frame)
            self._buffer_start += 1
        return out

    # --------------------------------------------------------------- 3D stage
    def _points(
        self, observations: Mapping[str, ViewObservation]
    ) -> dict[str, dict[str, NDArray | None]]:
        return {
            j: {
                name: (observations[name].points.get(j) if name in observations else None)
                for name in self.rig.names
            }
            for j in JOINTS
        }

    def _reconstruct(
        self, frame: int, observations: Mapping[str, ViewObservation]
    ) -> dict[str, JointEllipse | None]:
        points = self._points(observations)
        if self.method == "thesis":
            rec = self._run(points, "thesis", passes=1)
            ellipses = {j: _plausible(e) for j, e in rec.ellipses.items()}
        else:
            ellipses = self._consistent(frame, observations, points)
            ellipses = self._palm_roll(frame, observations, ellipses)
        self._update_state(frame, ellipses)
        return ellipses

    def _palm_roll(
        self,
        frame: int,
        observations: Mapping[str, ViewObservation],
        ellipses: dict[str, JointEllipse | None],
    ) -> dict[str, JointEllipse | None]:
        """The wrist turned to the forearm's roll axis measured across the palm (core.hand).

        Where no palm section can be fitted the frame is noted in
        :attr:`_roll_unmeasured`: its wrist roll becomes a gap (see
        :data:`ROLL_NEEDS_PALM`) while the wrist centre and section stay.
        """
        elbow, wrist = ellipses.get("elbow"), ellipses.get("wrist")
        if elbow is None or wrist is None:
            return ellipses
        if "wrist" in self._section_gated:
            # the wrist section failed the gate (refitted at its running size): the
            # frames where it does carry palm rolls about twice the usual error
            self._roll_unmeasured.add(frame)
            return ellipses
        found = palm_axis(self.rig, observations, elbow.centre, wrist)
        if found is None:
            if ROLL_NEEDS_PALM:
                self._roll_unmeasured.add(frame)
            return ellipses
        return {**ellipses, "wrist": with_palm_axis(wrist, found[0])}

    def _roll_checked(self, result: FrameResult) -> FrameResult:
        """``result`` with its wrist roll a gap where the palm was not measured."""
        if result.frame in self._roll_unmeasured:
            result.angles["wrist_roll_deg"] = math.nan
        return result

    def _run(self, points: dict, method: str = "multi", passes: int = 2) -> JointReconstruction:
        # The thesis gates against the last accepted ellipse inside the 3D stage;
        # the default method gates once per frame against a running median (_gate).
        previous = self.previous if method == "thesis" else None
        return reconstruct_joints(
            self.rig,
            points,
            previous,
            method=method,
            gate_rel=self.gate_rel,
            outlier_px=self.outlier_px,
            passes=passes,
        )

    def _consistent(
        self,
        frame: int,
        observations: Mapping[str, ViewObservation],
        points: dict[str, dict[str, NDArray | None]],
    ) -> dict[str, JointEllipse | None]:
        """Multi-view consistency, then 3D tracking (see the module docstring).

        1. Reconstruct from the 2D stage's points; views whose midpoints
           disagree with the others are rejected by reprojection error.
        2. A joint centre triangulated from >= 2 consistent views is projected
           into every view that missed or contradicted it (every view, for the
           :data:`RECUT_JOINTS`), and that view's contour points are
           re-measured there.
        3. A joint with no centre is predicted from the previous 3D state and
           measured the same way in every view.
        """
        self._relabel_ends(points)
        self._bent_now = False
        self._drop_length_ratio_elbows(observations, points)
        rec = self._run(points, passes=1)  # centres, views and outliers; the final run refines
        before = {j: dict(v) for j, v in points.items()}
        centres = {}
        for j in JOINTS:
            e = rec.ellipses[j]
            centres[j] = e.centre if e is not None else rec.centres.get(j)
        implausible = self._implausible(centres)
        anchored = set()
        for j in JOINTS:
            c = centres[j]
            if (
                c is None
                or not np.all(np.isfinite(c))
                or len(rec.views.get(j, ())) < 2
                or j in implausible
            ):
                continue
            anchored.add(j)
            if j in RECUT_JOINTS:
                redo = set(self.rig.names)
            else:
                redo = set(rec.rejected.get(j, ())) | {
                    n for n in self.rig.names if points[j][n] is None
                }
            self._remeasure(observations, points, j, c, redo)
        known: dict[str, NDArray | None] = {
            k: (centres[k] if k in anchored else None) for k in JOINTS
        }
        axes: tuple[Axis3D | None, Axis3D | None] = (None, None)
        if len(anchored) < len(JOINTS):
            axes = self._axes(observations, known)
        for j in ("shoulder", "elbow", "wrist"):
            if j in anchored or frame - self.last_seen.get(j, -(10**9)) > TRACK_HORIZON:
                continue
            X = self._predict(j, known, axes)
            if X is not None:
                known[j] = X
                self._remeasure(observations, points, j, X, set(self.rig.names))
        if _points_changed(before, points):
            rec = self._run(points)
        return self._sections(rec, observations, points, known)

    def _sections(
        self,
        rec: JointReconstruction,
        observations: Mapping[str, ViewObservation],
        points: dict[str, dict[str, NDArray | None]],
        known: Mapping[str, NDArray | None],
    ) -> dict[str, JointEllipse | None]:
        """The frame's sections from the final reconstruction: fill-ins, limb axes, checks, gate.

        The :data:`GATE_SECTION_ONLY` joints are gated before the known-shape
        fallback, which then refits a gated section at the joint's running
        size; the other joints are gated last, a gated one being a gap.
        """
        ellipses = {j: _plausible(e) for j, e in rec.ellipses.items()}
        ellipses = self._fill_missing_normals(rec, points, ellipses, known)
        gated = self._gate({j: ellipses[j] for j in GATE_SECTION_ONLY})
        self._section_gated = {j for j, e in gated.items() if e is None and ellipses[j] is not None}
        ellipses.update(gated)
        self._learn_shapes(rec, ellipses)
        ellipses = self._known_shape_fallback(rec, points, ellipses, known)
        ellipses = self._refine_with_axes(observations, ellipses)
        centres = {j: (None if e is None else e.centre) for j, e in ellipses.items()}
        for j in self._implausible(centres) | self._off_silhouette(observations, centres):
            ellipses[j] = None  # a gap rather than a wrong value
        rest = {j: e for j, e in ellipses.items() if j not in GATE_SECTION_ONLY}
        ellipses.update(self._gate(rest))
        return ellipses

    def _off_silhouette(
        self, observations: Mapping[str, ViewObservation], centres: Mapping[str, NDArray | None]
    ) -> set[str]:
        """Joints whose 3D centre projects off the arm in some view.

        Two views can always be triangulated, right or wrong; every other view
        that sees the arm checks the result: the centre must project within
        :data:`SILHOUETTE_MARGIN` limb half-widths of that view's medial line.
        A view abstains where the centre projects inside the head-and-neck band
        its head removal cleared (``ViewObservation.hidden``): an arm crossing
        the face is cut there, so its silhouette there is unknown.  (Within the
        margin of the band instead, light-lab4's shoulders, beside the neck,
        went unchecked: yaw errors of 180 degrees came through.)
        """
        bad: set[str] = set()
        for cam in self.rig:
            obs = observations.get(cam.name)
            if obs is None or obs.medial.shape[0] < 2:
                continue
            widths = [np.linalg.norm(p[1] - p[0]) / 2 for p in obs.points.values() if p is not None]
            if not widths:
                continue
            limit = SILHOUETTE_MARGIN * float(np.median(widths)) + self.outlier_px
            seg_a, seg_b = obs.medial[:-1], obs.medial[1:]
            for j, c in centres.items():
                if c is None or j in bad:
                    continue
                x = cam.project(np.asarray(c)[None, :])[0]
                if not np.all(np.isfinite(x)) or _in_hidden(obs, x):
                    continue
                d = seg_b - seg_a
                t = np.clip(
                    np.einsum("ij,ij->i", x - seg_a, d)
                    / np.maximum(np.einsum("ij,ij->i", d, d), 1e-12),
                    0.0,
                    1.0,
                )
                dist = float(np.min(np.linalg.norm(seg_a + t[:, None] * d - x, axis=1)))
                if dist > limit:
                    bad.add(j)
        return bad

    def _learn_shapes(
        self, rec: JointReconstruction, ellipses: Mapping[str, JointEllipse | None]
    ) -> None:
        """Remember the semi-axes of well-conditioned free fits (a limb section keeps its size)."""
        for j, e in ellipses.items():
            cond = rec.shape_condition.get(j, math.inf) if rec.shape_condition else math.inf
            if e is not None and cond <= SHAPE_CONDITION_MAX:
                self.shapes[j].append((e.a, e.b))

    def _known_shape_fallback(
        self,
        rec: JointReconstruction,
        points: dict[str, dict[str, NDArray | None]],
        ellipses: dict[str, JointEllipse | None],
        known: Mapping[str, NDArray | None],
    ) -> dict[str, JointEllipse | None]:
        """Joints with a measured centre but no free ellipse fit (two views, or a failed fit).

        The section's semi-axes are the running medians of this joint's
        well-conditioned fits; only its orientation is measured in this frame
        (:func:`~limbscope.core.reconstruct.original_ellipse_known_shape`).
        """
        out = dict(ellipses)
        for j in JOINTS:
            c, views = rec.centres.get(j), rec.views.get(j, ())
            if out[j] is not None or len(views) < 2 or len(self.shapes[j]) < 5:
                continue
            normal = _plane_normal(j, c, ellipses, known)
            if normal is None:
                continue
            a, b = np.median(np.array(self.shapes[j]), axis=0)
            e, _ = original_ellipse_known_shape(
                [self.rig[n] for n in views],
                [points[j][n] for n in views],
                c,
                normal,
                float(a),
                float(b),
                self.outlier_px,
            )
            out[j] = _plausible(e)
        return out

    def _fill_missing_normals(
        self,
        rec: JointReconstruction,
        points: dict[str, dict[str, NDArray | None]],
        ellipses: dict[str, JointEllipse | None],
        known: Mapping[str, NDArray | None],
    ) -> dict[str, JointEllipse | None]:
        """Joints measured in the images whose plane (eq. 4.8) lacked a neighbouring centre.

        Eq. 4.8 needs the neighbouring joints' centres; where one was not
        measured this frame, its 3D prediction (:meth:`_predict`) stands in,
        so one missing wrist no longer takes the elbow and shoulder with it.
        """
        out = dict(ellipses)
        for j in JOINTS:
            c, views = rec.centres.get(j), rec.views.get(j, ())
            if (
                out[j] is not None
                or len(views) < 3
                or not rec.reasons.get(j, "").startswith("no cross-section normal")
            ):
                continue
            normal = _plane_normal(j, c, ellipses, known)
            if normal is not None:
                e, _, _ = original_ellipse_multi(
                    [self.rig[n] for n in views], [points[j][n] for n in views], c, normal
                )
                out[j] = _plausible(e)
        return out

    def _implausible(self, centres: Mapping[str, NDArray | None]) -> set[str]:
        """Joints whose 3D centre contradicts the body's recent state.

        The shoulder stays within :data:`SHOULDER_WANDER_M` of its running
        median position; the upper arm and forearm keep their length within
        :data:`SEGMENT_LENGTH_TOL` of their running medians (segments are rigid;
        the tolerance covers the joint-centre noise).  Before enough history
        exists only the anatomical bounds :data:`SEGMENT_RANGE_M` apply.
        """
        bad: set[str] = set()
        ok = {j: c is not None and bool(np.all(np.isfinite(c))) for j, c in centres.items()}
        if ok["shoulder"] and len(self.shoulder_track) >= 5:
            ref = np.median(np.array(self.shoulder_track), axis=0)
            if np.linalg.norm(centres["shoulder"] - ref) > SHOULDER_WANDER_M:
                bad.add("shoulder")
        for (a, b), key in ((("shoulder", "elbow"), "upper"), (("elbow", "wrist"), "fore")):
            lo, hi = SEGMENT_RANGE_M[key]
            if ok[a] and ok[b] and not lo <= np.linalg.norm(centres[b] - centres[a]) <= hi:
                # the shoulder end collapses onto the elbow when the upper arm points at
                # a camera; a too-short forearm is a wrist found at the elbow
                bad.add("shoulder" if key == "upper" else "wrist")
        for (a, b), key in ((("shoulder", "elbow"), "upper"), (("elbow", "wrist"), "fore")):
            hist = self.lengths[key]
            if ok[a] and ok[b] and a not in bad and len(hist) >= 5:
                length = np.linalg.norm(centres[b] - centres[a])
                if abs(length / float(np.median(hist)) - 1.0) > SEGMENT_LENGTH_TOL:
                    bad.add(b)
        if ok["shoulder"] and ok["elbow"] and ok["wrist"] and not bad:
            u, f = centres["shoulder"] - centres["elbow"], centres["wrist"] - centres["elbow"]
            cosang = u @ f / max(np.linalg.norm(u) * np.linalg.norm(f), 1e-12)
            if math.degrees(math.acos(np.clip(cosang, -1.0, 1.0))) < MIN_ELBOW_ANGLE_DEG:
                bad.add("wrist")  # beyond full flexion: the "wrist" is on the upper arm
        return bad

    def _relabel_ends(self, points: dict[str, dict[str, NDArray | None]]) -> None:
        """Decide, per view, which end of the arm is the shoulder and which the wrist.

        A straight arm's silhouette looks alike from both ends, so a view can
        call the wrist end the shoulder.  Two cues, in order:

        1. *Multi-view consensus*: the per-view labellings (keep or swap each
           view's two ends) whose two triangulated ends reproject best.  This
           fixes single views that disagree with the others but cannot tell a
           labelling from its global mirror image.
        2. *Which end is the shoulder*: the previous frame's 3D state (the
           shoulder barely moves between frames), unless most views' own
           labels have contradicted it for :data:`RELABEL_PATIENCE` frames in
           a row — then the views win, so one wrong start cannot lock in, and
           the overruled track is dropped (:meth:`_restart_shoulder_track`).
        """
        names = [
            n
            for n in self.rig.names
            if points["shoulder"][n] is not None or points["wrist"][n] is not None
        ]
        if len(names) < 2:
            return
        cams = [self.rig[n] for n in names]
        nan = np.full(2, np.nan)

        def mid(p: NDArray | None) -> NDArray:
            return nan if p is None else p.mean(axis=0)

        ends = np.array([[mid(points["shoulder"][n]), mid(points["wrist"][n])] for n in names])
        combos = np.array(list(itertools.product((False, True), repeat=len(names) - 1)))
        combos = np.column_stack([np.zeros(len(combos), bool), combos])  # view 0 fixed
        x = np.empty((len(names), 2 * len(combos), 2))
        for c, flips in enumerate(combos):
            for v, flip in enumerate(flips):
                x[v, 2 * c], x[v, 2 * c + 1] = ends[v, ::-1] if flip else ends[v]
        X, err = triangulate(cams, x)
        cost = np.nansum(np.minimum(err, 10 * self.outlier_px), axis=0).reshape(-1, 2).sum(axis=1)
        seen = np.isfinite(err).sum(axis=0).reshape(-1, 2).sum(axis=1)
        cost = np.where(seen >= 2, cost, np.inf)
        best = int(np.argmin(cost))
        flips = combos[best]
        A, B = X[2 * best], X[2 * best + 1]
        # which of the consensus ends is the shoulder?
        majority_mirror = flips.sum() > len(flips) / 2  # most views' own labels say: mirror
        mirror = majority_mirror
        S = self.previous.get("shoulder")
        if S is not None and np.all(np.isfinite(A)) and np.all(np.isfinite(B)):
            # the shoulder barely moves, the wrist a lot: only the shoulder is trusted
            tracked_mirror = bool(np.linalg.norm(B - S.centre) < np.linalg.norm(A - S.centre))
            strong = abs(flips.sum() - len(flips) / 2) >= len(flips) / 4  # a clear majority
            if tracked_mirror != majority_mirror and strong:
                self._label_disagreement += 1
            else:
                self._label_disagreement = 0
            if self._label_disagreement <= RELABEL_PATIENCE:
                mirror = tracked_mirror
            else:
                self._label_disagreement = 0
                self._restart_shoulder_track()
        if np.all(np.isfinite(A)) and np.all(np.isfinite(B)):
            shoulder, wrist = (B, A) if mirror else (A, B)
            if self._stationary_end_disagrees(shoulder, wrist):
                mirror = not mirror
        for v, n in enumerate(names):
            if flips[v] != mirror:
                points["shoulder"][n], points["wrist"][n] = (
                    points["wrist"][n],
                    points["shoulder"][n],
                )

    def _restart_shoulder_track(self) -> None:
        """Drop a shoulder track the views' labels have overruled (it followed the hand).

        The shoulder's and wrist's last states and the shoulder track restart
        and the two end tracks swap.  Kept, the overruled track came back the
        next frame: the true shoulder, far from the remembered one
        (:data:`SHOULDER_WANDER_M`), was rejected as implausible, the last
        shoulder state stayed on the hand, and after another
        :data:`RELABEL_PATIENCE` frames the same happened again (light-lab4
        motion, skin2's o1 2D set: shoulder coverage 22 %, the hand tracked
        as the shoulder over most of the session).  Measured (fusion only,
        light-lab4 motion): o1 coverage S/E/W 22/60/41 -> 44/54/52 %, yaw MAE
        25.7 -> 20.5 deg (n 38 -> 50), elbow 10.0 -> 7.4 (n 20 -> 35); U0
        52/64/49 -> 52/66/47, yaw 12.8 -> 10.9.  Swapping the ends' section
        sizes and the segment lengths as well was measured worse on U0 (yaw
        MAE 15.8, elbow coverage 48 %): those were learned mostly from frames
        whose labels were right.
        """
        self.shoulder_track = deque(maxlen=LENGTH_MEMORY)
        for j in ("shoulder", "wrist"):
            self.previous.pop(j, None)
        self._end_tracks = (self._end_tracks[1], self._end_tracks[0])

    def _stationary_end_disagrees(self, shoulder: NDArray, wrist: NDArray) -> bool:
        """True when the arm's two ends have been labelled the wrong way round for a while.

        In a range-of-motion exam the shoulder is the proximal, nearly
        stationary end and the hand travels: over the last
        :data:`END_TRACK_FRAMES` frames the labelled shoulder must not move
        much more than the labelled wrist.  When it does (three times the spread
        and more than :data:`END_SPREAD_MIN_M`), the labels were inherited
        from a wrong start; the tracks are swapped and the 3D shoulder state
        restarted from the other end.
        """
        self._end_tracks[0].append(shoulder)
        self._end_tracks[1].append(wrist)
        if len(self._end_tracks[0]) < END_TRACK_FRAMES:
            return False

        def spread(track: deque) -> float:
            pts = np.array(track)
            return float(np.median(np.linalg.norm(pts - np.median(pts, axis=0), axis=1)))

        s_spread, w_spread = spread(self._end_tracks[0]), spread(self._end_tracks[1])
        if s_spread > END_SPREAD_MIN_M and s_spread > 3.0 * w_spread:
            self._end_tracks = (self._end_tracks[1], self._end_tracks[0])
            self.shoulder_track = deque(self._end_tracks[0], maxlen=LENGTH_MEMORY)
            for j in ("shoulder", "wrist"):
                self.previous.pop(j, None)
            self._label_disagreement = 0
            return True
        return False

    def _gate(self, ellipses: dict[str, JointEllipse | None]) -> dict[str, JointEllipse | None]:
        """The thesis' diameter gate (section 4.8) against a running median.

        The thesis compares with the last accepted ellipse, so one bad early
        estimate can lock out every later good one; here the reference is the
        median major diameter of the last :data:`GATE_MEMORY` plausible
        estimates, accepted or not, which follows the true size.  The
        diameter compared is the section's mean diameter ``2 sqrt(a b)`` (the
        equal-area circle's), not the major one: a section fitted to eight
        tangent lines pins its size far better than its shape, and ``a``
        alone swings by a quarter between frames of a small section while
        its centre and plane stay right.
        """
        out = dict(ellipses)
        for j, e in ellipses.items():
            if e is None:
                continue
            hist = self.diameters[j]
            d = 2.0 * math.sqrt(e.a * e.b)
            if len(hist) >= 3 and abs(d / float(np.median(hist)) - 1.0) > self.gate_rel:
                out[j] = None
            hist.append(d)
        return out

    def _axes(
        self, observations: Mapping[str, ViewObservation], centres: Mapping[str, NDArray | None]
    ) -> tuple[Axis3D | None, Axis3D | None]:
        """Upper-arm and forearm 3D axes from the views' medial lines split at the elbow.

        Each view's medial line is cut at the projection of ``centres["elbow"]``
        (or, without one, at the view's own 2D elbow), the shoulder and wrist
        ends likewise.  The chords between the centres choose among the
        views that agree on an axis (:func:`.axes.segment_axis`).
        """
        upper_parts: dict[str, NDArray] = {}
        fore_parts: dict[str, NDArray] = {}
        for cam in self.rig:
            obs = observations.get(cam.name)
            if obs is None or obs.medial.shape[0] == 0:
                continue
            proj = []
            for j in JOINTS:
                c = centres.get(j)
                if c is not None and np.all(np.isfinite(c)):
                    proj.append(cam.project(np.asarray(c)[None, :])[0])
                else:
                    proj.append(obs.centres.get(j))
            u, f = split_medial(obs.medial, *proj)
            if u is not None:
                upper_parts[cam.name] = u
            if f is not None:
                fore_parts[cam.name] = f
        cams = list(self.rig)

        def chord(a: str, b: str) -> tuple[NDArray, NDArray] | None:
            pa, pb = centres.get(a), centres.get(b)
            if pa is None or pb is None or not np.all(np.isfinite(pa) & np.isfinite(pb)):
                return None
            pa, pb = np.asarray(pa, float), np.asarray(pb, float)
            return (pa, pb) if np.linalg.norm(pb - pa) > 0 else None

        return (
            segment_axis(cams, upper_parts, chord("shoulder", "elbow")),
            segment_axis(cams, fore_parts, chord("elbow", "wrist")),
        )

    def _refine_with_axes(
        self, observations: Mapping[str, ViewObservation], ellipses: dict[str, JointEllipse | None]
    ) -> dict[str, JointEllipse | None]:
        """Put the joint centres on the 3D limb axes of the views' medial lines (:mod:`.axes`).

        The shoulder and wrist move onto their segment's axis, the elbow to
        where the two axes meet (when the arm is bent enough for that to be
        well conditioned), and the elbow ellipse's major axis becomes the
        hinge axis ``upper × fore`` (thesis Fig. 4.28: the epicondylar line).
        Cross-section planes are re-derived from the new centres (eq. 4.8).
        """
        S, E, W = (ellipses[j] for j in JOINTS)
        if E is None:
            return ellipses
        upper, fore = self._axes(
            observations, {j: (None if e is None else e.centre) for j, e in ellipses.items()}
        )
        if upper is None or fore is None:
            return ellipses
        e_new, bend = closest_point_between(upper, fore)
        bent = bend >= MIN_BEND_DEG and np.linalg.norm(e_new - E.centre) <= MAX_ELBOW_SHIFT_M
        self._bent_now = bool(bent)
        if not bent:
            e_new = 0.5 * (upper.project(E.centre) + fore.project(E.centre))
        s_new = None if S is None else upper.project(S.centre)
        w_new = None if W is None else fore.project(W.centre)
        hinge = (
            _unit(np.cross(upper.direction, fore.direction)) if bend >= HINGE_MIN_BEND_DEG else None
        )
        out = dict(ellipses)
        if S is not None:
            out["shoulder"] = _moved(S, s_new, e_new - s_new)
        if W is not None:
            out["wrist"] = _moved(W, w_new, e_new - w_new)
        normal_e = (s_new - w_new) if (S is not None and W is not None) else E.normal
        out["elbow"] = _moved(E, e_new, normal_e, major=hinge)
        return out

    def _segment_lengths(self) -> tuple[float | None, float | None]:
        """Running upper-arm and forearm lengths (centre to centre, metres).

        Those of bent-arm frames once :data:`BENT_LENGTHS_MIN` exist (their elbow
        is where the limb axes cross, a measurement), else of every frame.
        """
        src = self.bent_lengths if self._bent_lengths_known() else self.lengths
        return tuple(  # type: ignore[return-value]
            float(np.median(src[k])) if src[k] else None for k in ("upper", "fore")
        )

    def _bent_lengths_known(self) -> bool:
        return min(len(v) for v in self.bent_lengths.values()) >= BENT_LENGTHS_MIN

    def _drop_length_ratio_elbows(
        self,
        observations: Mapping[str, ViewObservation],
        points: dict[str, dict[str, NDArray | None]],
    ) -> None:
        """Forget 2D elbows placed by a fixed length ratio once 3D lengths are known.

        A straight arm has no elbow corner; the 2D stage then puts the elbow at
        ``elbow_length_ratio`` of the medial line, a population constant that
        misses a given patient's elbow by centimetres along the limb (and moves
        with the medial line's ends).  Once this session's own upper-arm and
        forearm lengths are known from bent-arm frames, the elbow is instead
        predicted at those lengths from the shoulder and wrist
        (:meth:`_predict`) and re-measured on the silhouette there.
        """
        if not self._bent_lengths_known():
            return
        for name, obs in observations.items():
            if obs.source.get("elbow") == "length-ratio" and name in points["elbow"]:
                points["elbow"][name] = None

    def _remeasure(
        self,
        observations: Mapping[str, ViewObservation],
        points: dict[str, dict[str, NDArray | None]],
        joint: str,
        X: NDArray,
        views: set[str],
    ) -> None:
        """Replace ``views``' points of ``joint`` by contour points measured at X's projection."""
        for name in views:
            obs = observations.get(name)
            if obs is None:
                continue
            x = self.rig[name].project(X[None, :])[0]
            radius = max(0.15 * max(obs.medial.shape[0], 1), self.outlier_px)
            points[joint][name] = contour_points_at(obs, x, max_offset_px=radius)

    def _predict(
        self,
        joint: str,
        known: Mapping[str, NDArray | None],
        axes: tuple[Axis3D | None, Axis3D | None],
    ) -> NDArray | None:
        """A 3D centre for a joint no view measured, from the body's 3D state.

        * elbow: at the segment lengths from this frame's shoulder and wrist
          (nearest the previous elbow), else where the limb axes meet;
        * wrist: the forearm length along the forearm axis from the elbow;
        * shoulder: the previous shoulder, put on the upper-arm axis.

        Falls back to the previous position; None without any history.
        """
        prev = self.previous.get(joint)
        upper, fore = axes
        lu, lf = self._segment_lengths()
        S, E, W = (known.get(j) for j in JOINTS)
        if joint == "elbow":
            if S is not None and W is not None and lu and lf and prev is not None:
                return _circle_point(S, W, lu, lf, prev.centre)
            if upper is not None and fore is not None:
                e, bend = closest_point_between(upper, fore)
                if bend >= MIN_BEND_DEG:
                    return e
        if joint == "wrist" and E is not None and fore is not None and lf:
            base = fore.project(E)
            ends = [base + lf * fore.direction, base - lf * fore.direction]
            ref = prev.centre if prev is not None else None
            if S is not None:  # the wrist is on the far side of the elbow from the shoulder...
                far = [np.linalg.norm(x - S) for x in ends]
                if ref is None or abs(far[0] - far[1]) > 0.5 * lf:
                    return ends[int(np.argmax(far))]
            if ref is not None:  # ...or, for a folded arm, nearest where it was
                return ends[int(np.argmin([np.linalg.norm(x - ref) for x in ends]))]
        if prev is None:
            return None
        if joint == "shoulder" and upper is not None:
            return upper.project(prev.centre)
        return prev.centre

    def _update_state(self, frame: int, ellipses: Mapping[str, JointEllipse | None]) -> None:
        frame_joints = [j for j in JOINTS if ellipses[j] is not None]
        for j in frame_joints:
            self.previous[j] = ellipses[j]
        S, E, W = (ellipses.get(j) for j in JOINTS)
        if S is not None:
            self.shoulder_track.append(np.asarray(S.centre))
        if S is not None and E is not None:
            self.lengths["upper"].append(float(np.linalg.norm(E.centre - S.centre)))
        if E is not None and W is not None:
            self.lengths["fore"].append(float(np.linalg.norm(W.centre - E.centre)))
        self._forget_disproportionate_lengths()
        if self._bent_now and S is not None and E is not None and W is not None:
            self.bent_lengths["upper"].append(float(np.linalg.norm(E.centre - S.centre)))
            self.bent_lengths["fore"].append(float(np.linalg.norm(W.centre - E.centre)))
        for j in frame_joints:
            self.last_seen[j] = frame

    def _forget_disproportionate_lengths(self) -> None:
        """Forget segment lengths learnt out of human proportion (:data:`SEGMENT_RATIO_RANGE`).

        The lengths judge every later elbow (:meth:`_implausible`) and place the
        predicted ones (:meth:`_predict`), so lengths learnt from wrong early
        elbows lock in: right elbows then fail the length check and predicted
        ones keep the wrong lengths.  Measured on light-lab4 with ``orient_torso``:
        the memory settled at 0.14 m upper arm and 0.34 m forearm (truth 0.25 and
        0.24) by frame 40 and kept it; the humerus came out 4.05 in short.
        Forgetting them: humerus +0.34 in, elbow angles in 84 frames instead of 60.
        (It never fires on the three phantoms with the default 2D stage.)
        """
        lo, hi = SEGMENT_RATIO_RANGE
        for memory in (self.lengths, self.bent_lengths):
            if min(len(v) for v in memory.values()) < SEGMENT_RATIO_MIN_ENTRIES:
                continue
            ratio = float(np.median(memory["upper"])) / float(np.median(memory["fore"]))
            if not lo <= ratio <= hi:
                for v in memory.values():
                    v.clear()

    # --------------------------------------------------------- temporal filter
    def _smoothed(self, i: int) -> FrameResult:
        """The buffered result ``i`` with joint centres averaged over its gap-free window."""
        mid = self._buffer[i]
        half = self.window // 2
        lo, hi = max(0, i - half), min(len(self._buffer), i + half + 1)
        ellipses: dict[str, JointEllipse | None] = {}
        for j in JOINTS:
            e = mid.ellipses.get(j)
            if e is None:
                ellipses[j] = None
                continue
            results = list(self._buffer)[lo:hi]
            window = [r.ellipses.get(j) for r in results]
            if any(w is None for w in window):  # never filter across a gap
                ellipses[j] = e
                continue
            c = np.mean([w.centre for w in window], axis=0)
            axes = window
            if j == "wrist" and mid.frame not in self._roll_unmeasured:  # palm axes only
                axes = [w for r, w in zip(results, window, strict=True)
                        if r.frame not in self._roll_unmeasured]
            ellipses[j] = JointEllipse(centre=c, normal=e.normal, major=_mean_axis(e, axes),
                                       a=e.a, b=e.b)
        return self._roll_checked(frame_result(mid.frame, mid.time_s, ellipses, self.side))
