"""Critical points of the arm in one camera view (thesis section 4.7, figures 4.18-4.20).

For each joint (shoulder, elbow, wrist) a view yields two contour points on
opposite sides of the limb (the "joint area" the 3D stage uses), or ``None``
with a reason.  Not finding a joint is data, never an exception.

Thesis steps (``method="thesis"``)
    * elbow: the point of highest second derivative ``D`` of the medial line,
      accepted if ``D > D_min`` (fig. 4.18); ``D`` is defined in
      :func:`limbscope.core.medial.second_derivative`;
    * wrist and shoulder: the two ends of the longest medial branch, invalid
      when the branch is shorter than 100 px at 640 x 480 (scaled);
    * elbow / shoulder contour points: the contour point nearest the medial
      joint point on each side of the limb (fig. 4.19);
    * wrist contour points: WR1, WR2 = the far points of the two convexity
      defects of the forearm-hand hull closest to the elbow, one per side;
    * derivative-based fallback (fig. 4.20, eq. 4.2) when a joint is not
      found: within R (5 % of the medial length) of the previous frame's
      point, first on the medial line, then on the contour, the point of
      highest ``D`` is accepted if ``|D1 - D0| < Delta`` and ``D1 > D_min``.

Which end is the shoulder is not stated in the thesis.  Both methods use the
cues of :func:`_orient` (3D prediction, an end on the image border is the
hand, the median of this view's recent shoulders, the thicker end -- the
upper arm is wider than the forearm).  The shoulder point is the medial
point one limb radius in from the shoulder end (the skeleton's own end
before it is extended to the boundary).

Additions of ``method="default"`` (each measurable against the thesis path)
    * elbow candidates are the local maxima of D at least 1.5 h from the
      ends and before a provisional wrist (a bent wrist is a corner too),
      tried nearest the previous elbow first;
    * each candidate is refined to the intersection of lines fitted to the
      limb axis (midpoints of perpendicular contour chords) on either side of
      the corner -- the thinning and smoothing round the corner off, the two
      segment axes meet at the joint -- and accepted when the fitted bend
      ``D_fit = 2 sin(theta / 2)`` exceeds D_min (exactly the thesis' angle
      meaning of D_min: an elbow angle below ~161.6 degrees);
    * when no corner passes (straight arm): the 3D stage's predicted elbow
      projected on the medial line, else the elbow placed between the
      shoulder and wrist points at the anthropometric ratio
      ``elbow_length_ratio`` (a straight arm projects to a line, so the ratio
      survives projection; the running ratio of this view's own bent frames
      was measured worse on the phantom: foreshortening differs per segment);
    * wrist defects nearer the elbow than 25 % of the forearm are ignored; if
      no defect pair is found, the 3D stage's predicted wrist if given;
    * a branch of 6 limb radii also passes the 100 px rule (small subjects);
    * contour points by intersecting the perpendicular to the medial line (the
      angle bisector at a corner) with the contour polyline: sub-pixel and on
      opposite sides by construction;
    * confidences: ordinal scores in [0, 1] by how the point was found (corner
      0.5-1.0 by the margin over D_min, fallbacks 0.3-0.6); not probabilities.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field, replace

import cv2
import numpy as np
from limbscope.core.medial import (
    EMPTY_MEDIAL,
    MedialLine,
    contour_of,
    medial_line,
    second_derivative,
    smooth_polyline,
)
from limbscope.core.params import EngineParams
from limbscope.core.segment import (
    BackgroundModel,
    Segmentation,
    SkinModel,
    head_band,
    segment_view,
    side_direction,
    up_direction,
)
from limbscope.core.vec import finite, row_norms
from limbscope.core.vec import norm as vnorm
from numpy.typing import NDArray
from scipy.spatial import cKDTree

JOINTS = ("shoulder", "elbow", "wrist")

__all__ = [
    "JOINTS",
    "ViewObservation",
    "ViewState",
    "ViewTracker",
    "contour_points_at",
    "contour_points_many",
    "locate_joints",
    "ray_contour_hits",
]


@dataclass(frozen=True)
class ViewObservation:
    """What one camera view says about the arm in one frame.

    Attributes
    ----------
    camera : str
    frame : int
    points : dict[str, (2, 2) float64 | None]
        Per joint the two contour points (x, y), one per side of the limb.
    confidence : dict[str, float]
        Ordinal score in [0, 1] (0 when not found).
    reason : dict[str, str]
        Empty string when found, otherwise why not.
    medial : (M, 2) float64
        Medial polyline ordered from the shoulder end.
    contour : (C, 2) float64
        Silhouette contour.
    mask_area : int
        Arm silhouette area in pixels.
    centres : dict[str, (2,) float64 | None]
        The joint's location on the medial line.
    source : dict[str, str]
        How each joint was found ("corner", "fallback-medial", ...).
    mask : (H, W) uint8 | None
        The arm silhouette, for the viewer's overlays.
    isolation : str
        Which arm-isolation rule chose the silhouette.
    hidden : (4, 2) float64 | None
        The head-and-neck band the head removal cleared
        (:func:`~limbscope.core.segment.head_band`): the arm may have been cut away
        there, so this view cannot tell whether a joint lies in it.  None without a head.
    """

    camera: str
    frame: int
    points: dict[str, NDArray | None]
    confidence: dict[str, float]
    reason: dict[str, str]
    medial: NDArray
    contour: NDArray
    mask_area: int
    centres: dict[str, NDArray | None] = field(default_factory=dict)
    source: dict[str, str] = field(default_factory=dict)
    mask: NDArray | None = None
    isolation: str = ""
    hidden: NDArray | None = None

    def found(self, joint: str) -> bool:
        """True when ``joint`` has its two contour points."""
        return self.points.get(joint) is not None


@dataclass
class ViewState:
    """Previous-frame state of one view (needed by eq. 4.2 and tracking)."""

    centres: dict[str, NDArray] = field(default_factory=dict)
    d_medial: dict[str, float] = field(default_factory=dict)
    contour_pts: dict[str, NDArray] = field(default_factory=dict)
    d_contour: dict[str, NDArray] = field(default_factory=dict)
    shoulders: deque = field(default_factory=lambda: deque(maxlen=15))
    mask: NDArray | None = None
    #: frames in a row the torso cue contradicted ``shoulders`` (joints2d._orient)
    torso_against: int = 0


# ---------------------------------------------------------------------------
# geometry helpers
# ---------------------------------------------------------------------------
def _unit(v: NDArray) -> NDArray:
    n = float(np.hypot(*v))
    return v / n if n > 1e-12 else v * 0.0


def _tangent(pts: NDArray, i: int, half: int) -> NDArray:
    a, b = max(0, i - half), min(len(pts) - 1, i + half)
    return _unit(pts[b] - pts[a])


def _fit_line(pts: NDArray) -> tuple[NDArray, NDArray]:
    c = pts.mean(axis=0)
    _, _, vt = np.linalg.svd(pts - c, full_matrices=False)
    return c, vt[0]


def _intersect(c1: NDArray, d1: NDArray, c2: NDArray, d2: NDArray) -> NDArray | None:
    a = np.array([d1, -d2]).T
    if abs(np.linalg.det(a)) < 1e-6:
        return None
    t = np.linalg.solve(a, c2 - c1)
    return c1 + t[0] * d1


def ray_contour_hits(
    contour: NDArray, p: NDArray, n: NDArray, seg: NDArray | None = None
) -> tuple[NDArray | None, NDArray | None]:
    """First contour crossings of the line ``p + lam n`` for lam > 0 and lam < 0 (sub-pixel).

    ``seg`` restricts the test to the segments starting at those contour indices.
    """
    if seg is None:
        seg = np.arange(len(contour))
    a = contour[seg]
    b = contour[(seg + 1) % len(contour)]
    e = b - a
    den = n[0] * e[:, 1] - n[1] * e[:, 0]
    ok = np.abs(den) > 1e-12
    w = a - p
    lam = np.where(ok, (w[:, 0] * e[:, 1] - w[:, 1] * e[:, 0]) / np.where(ok, den, 1), np.nan)
    mu = np.where(ok, (w[:, 0] * n[1] - w[:, 1] * n[0]) / np.where(ok, den, 1), np.nan)
    valid = ok & (mu >= 0) & (mu <= 1)
    out = []
    for sign in (1, -1):
        cand = np.where(valid & (sign * lam > 1e-9), sign * lam, np.inf)
        k = int(np.argmin(cand))
        out.append(p + sign * cand[k] * n if np.isfinite(cand[k]) else None)
    return out[0], out[1]


def contour_points_at(obs: ViewObservation, x: NDArray, max_offset_px: float) -> NDArray | None:
    """The limb's two contour points across the medial line at image point ``x``.

    Parameters
    ----------
    obs : ViewObservation
        Needs its ``medial`` polyline and ``contour``.
    x : (2,) array
        A predicted joint location in this view (distorted pixels).
    max_offset_px : float
        The prediction must lie within this distance of the medial line.

    Returns
    -------
    (2, 2) array or None
        The crossings of the perpendicular to the medial line with the contour.
    """
    return contour_points_many(obs, np.asarray(x, float)[None, :], max_offset_px)[0]


def contour_points_many(
    obs: ViewObservation, xs: NDArray, max_offset_px: float
) -> list[NDArray | None]:
    """:func:`contour_points_at` of several image points at once.

    The medial-line distances and the contour crossings (those of
    :func:`ray_contour_hits`) of all the rays are computed in one pass over
    the view's medial line and contour.

    Parameters
    ----------
    obs : ViewObservation
    xs : (S, 2) array
        Image points (distorted pixels); NaN rows give None.
    max_offset_px : float

    Returns
    -------
    list of (2, 2) arrays or None, one per row of ``xs``
    """
    med, con = obs.medial, obs.contour
    out: list[NDArray | None] = [None] * len(xs)
    if med.shape[0] < 5 or con.shape[0] < 8 or len(xs) == 0:
        return out
    m = med.shape[0]
    dist = row_norms(med[None, :, :] - xs[:, None, :], axis=2)  # (S, M)
    h = max(2, m // 40)
    rows, origins, normals = [], [], []
    for r, x in enumerate(xs):
        if not finite(x):
            continue
        i = int(np.argmin(dist[r]))
        if dist[r, i] > max_offset_px or i in (0, m - 1):
            continue
        t = med[min(i + h, m - 1)] - med[max(i - h, 0)]
        norm = vnorm(t)
        if norm == 0:
            continue
        t /= norm
        rows.append(r)
        origins.append(med[i])
        normals.append(np.array([-t[1], t[0]]))
    if not rows:
        return out
    P, N = np.array(origins), np.array(normals)  # (R, 2)
    a = con
    e = con[(np.arange(len(con)) + 1) % len(con)] - a
    den = N[:, :1] * e[None, :, 1] - N[:, 1:] * e[None, :, 0]  # (R, C)
    ok = np.abs(den) > 1e-12
    w0, w1 = a[None, :, 0] - P[:, :1], a[None, :, 1] - P[:, 1:]
    safe = np.where(ok, den, 1)
    lam = np.where(ok, (w0 * e[None, :, 1] - w1 * e[None, :, 0]) / safe, np.nan)
    mu = np.where(ok, (w0 * N[:, 1:] - w1 * N[:, :1]) / safe, np.nan)
    valid = ok & (mu >= 0) & (mu <= 1)
    hits = []
    for sign in (1, -1):
        cand = np.where(valid & (sign * lam > 1e-9), sign * lam, np.inf)
        hits.append((cand, np.argmin(cand, axis=1)))
    for q, r in enumerate(rows):
        ends = []
        for sign, (cand, k) in zip((1, -1), hits, strict=True):
            c = cand[q, k[q]]
            ends.append(P[q] + sign * c * N[q] if np.isfinite(c) else None)
        if ends[0] is not None and ends[1] is not None:
            out[r] = np.array(ends)
    return out


# ---------------------------------------------------------------------------
# per-frame analysis
# ---------------------------------------------------------------------------
@dataclass
class _Frame:
    """Everything computed once per frame and shared by the joint steps."""

    params: EngineParams
    med: MedialLine
    s: NDArray  # (M,) arc length from the shoulder end
    D: NDArray  # (M,) medial second derivative
    h: float
    R: float
    contour: NDArray  # (C, 2)
    c_side: NDArray  # (C,) +1 / -1 side of each contour point
    c_near: NDArray  # (C,) index of nearest medial point
    c_D: NDArray | None  # (C,) contour second derivative, see _contour_d
    c_tree: cKDTree | None
    size: tuple[int, int] = (640, 480)
    elbow_max_s: float | None = None


def _prepare(mask: NDArray, params: EngineParams) -> _Frame | str:
    med = medial_line(mask, params)
    contour = contour_of(mask)
    if med.length <= 2 or len(contour) < 8:
        return "empty silhouette"
    fr = _frame_from(med, contour, params)
    fr.size = (mask.shape[1], mask.shape[0])
    return fr


def _frame_from(med: MedialLine, contour: NDArray, params: EngineParams) -> _Frame:
    L = med.length
    h = params.derivative_step_frac * L
    D = second_derivative(med.points, h)
    tree = cKDTree(med.points)
    _, near = tree.query(contour)
    half = max(1, int(0.02 * L))
    idx = np.arange(len(med.points))
    tang = med.points[np.minimum(idx + half, len(idx) - 1)] - med.points[np.maximum(idx - half, 0)]
    tang /= np.maximum(np.hypot(*tang.T), 1e-12)[:, None]
    rel = contour - med.points[near]
    side = np.sign(tang[near, 0] * rel[:, 1] - tang[near, 1] * rel[:, 0])
    return _Frame(
        params,
        med,
        med.s,
        D,
        h,
        params.search_radius_frac * L,
        contour,
        side,
        near,
        None,
        cKDTree(contour),
    )


def _contour_d(fr: _Frame) -> NDArray:
    """Second derivative of the smoothed contour (computed on first use: only eq. 4.2 needs it)."""
    if fr.c_D is None:
        L = fr.med.length
        cs = smooth_polyline(fr.contour, max(1.0, fr.params.contour_smooth_frac * L), closed=True)
        fr.c_D = second_derivative(cs, fr.h, closed=True)
    return fr.c_D


def _orient(
    fr: _Frame,
    state: ViewState,
    predicted: dict | None,
    head_px: NDArray | None = None,
    contact: tuple[float, float] | None = None,
) -> int:
    """Reorder the medial line so that index 0 is the shoulder end.

    Cues, first decisive one wins: the 3D prediction; an end on the image
    border is the hand's (a framed subject's shoulder is in view, the hand
    can leave it); the end clearly nearer (ratio 0.7) the median of the last
    15 shoulders of this view (the previous frame alone locks in a single
    wrong frame); the thicker end (upper arm wider than forearm, 5-30 % in
    from each end); when the thickness differs by under 5 %, the end nearer
    the head.  (Nearer-the-head first was measured worse on the phantom: a
    forearm across the chest puts the hand nearer the head than the shoulder.)

    The recent shoulders lock in whatever the first frames decided.  The
    torso cue (``contact``; default method with ``orient_torso``, opt-in:
    the end that runs into the trunk, :func:`_end_contacts`) checks them:
    when it contradicts them in more than ``orient_torso_patience`` frames
    in a row (a frame where it
    agrees resets the count) it wins and the history restarts from its end.
    It decides nothing on its own: a hand lying on the trunk makes it point
    at the hand.  Measured on the phantoms' motion sessions, all views,
    frames whose two ends the truth tells apart (the 2D stage replayed on
    saved masks), frames with the shoulder end wrong:
    light-lab4 135 -> 39 of 828 (one view locked the wrong way for 100
    frames from frame 1), default 14 -> 15 of 863, dark-ring3 7 -> 7 of 656.
    Ranked above the thickness (deciding wherever the history is not
    decisive) it gave 108 / 11 / 81, and 80 / 18 / 79 with the looser
    thresholds 0.25 / 0.5: early or brief wrong votes then lock in.

    Returns the new count of frames in a row the torso cue contradicted
    the recent shoulders, or -1 when it overruled them (the caller restarts
    this view's shoulder history).
    """
    p0, p1 = fr.med.points[0], fr.med.points[-1]
    against = state.torso_against
    flip: bool | None = None
    if predicted:
        if predicted.get("shoulder") is not None:
            q = np.asarray(predicted["shoulder"], float)
            flip = bool(np.hypot(*(p1 - q)) < np.hypot(*(p0 - q)))
        elif predicted.get("wrist") is not None:
            q = np.asarray(predicted["wrist"], float)
            flip = bool(np.hypot(*(p0 - q)) < np.hypot(*(p1 - q)))
    if flip is None:
        b0, b1 = _on_border(p0, fr.size), _on_border(p1, fr.size)
        if b0 != b1:
            flip = b0
    torso = None if contact is None or flip is not None else _torso_vote(contact, fr.params)
    if flip is None and state.shoulders:
        # the shoulder barely moves: anchor on the median of recent shoulders, when decisive
        q = np.median(np.array(state.shoulders), axis=0)
        d0, d1 = np.hypot(*(p0 - q)), np.hypot(*(p1 - q))
        if min(d0, d1) < 0.7 * max(d0, d1):
            flip = bool(d1 < d0)
            if torso is not None:
                against = against + 1 if torso != flip else 0
                if against > fr.params.orient_torso_patience:
                    flip, against = torso, -1
    if flip is None:
        r, s, L = fr.med.radius, fr.s, fr.med.length
        a = r[(s >= 0.05 * L) & (s <= 0.3 * L)]
        b = r[(s >= 0.7 * L) & (s <= 0.95 * L)]
        ma = float(np.mean(a)) if a.size else 0.0
        mb = float(np.mean(b)) if b.size else 0.0
        flip = mb > ma
        if head_px is not None and abs(mb - ma) < 0.05 * max(ma, mb, 1e-9):
            flip = bool(np.hypot(*(p1 - head_px)) < np.hypot(*(p0 - head_px)))
    if flip:
        fr.med = fr.med.reversed()
        fr.s = fr.med.s
        fr.D = fr.D[::-1].copy()
        fr.c_near = len(fr.med.points) - 1 - fr.c_near
        fr.c_side = -fr.c_side
    return against


def _torso_vote(contact: tuple[float, float], params: EngineParams) -> bool | None:
    """True (flip) when end 1 runs into the body and end 0 does not; None when not decisive."""
    c0, c1 = contact
    hi, lo = max(c0, c1), min(c0, c1)
    if hi >= params.orient_torso_min and lo <= params.orient_torso_ratio * hi:
        return bool(c1 > c0)
    return None


def _end_contacts(
    fr: _Frame, mask: NDArray, foreground: NDArray, skin: NDArray
) -> tuple[float, float] | None:
    """How much each end of the medial line runs into the body: the torso cue of :func:`_orient`.

    The shoulder end of an arm silhouette continues into the trunk (shirt,
    torso: foreground that is not skin); the hand end ends in background, or
    touches the body only where the hand lies on it.  For each end, the
    band ``orient_torso_band_frac`` limb radii wide just outside the arm
    silhouette, within ``orient_torso_reach_frac`` radii of the end point
    and not behind it (its half-plane along the end's outward direction,
    from half a radius back), and the fraction of that band that is
    non-skin foreground after an opening by a disc
    ``orient_torso_open_frac`` radii across (fingers, mixed edge pixels and
    specks are thinner than the limb; a trunk is not).  Every length is in
    units of the limb's median radius, so the cue is free of image scale.
    Returns (end 0, end 1), or None when no band pixel exists (a mask
    filling its image).
    """
    p = fr.params
    pts = fr.med.points
    r = max(float(np.median(fr.med.radius)), 1.0)
    band = max(2, int(np.ceil(p.orient_torso_band_frac * r)))
    reach = p.orient_torso_reach_frac * r
    k_open = 2 * int(round(0.5 * p.orient_torso_open_frac * r)) + 1
    H, W = mask.shape
    L = fr.med.length
    out = []
    for end in (0, len(pts) - 1):
        q = pts[end]
        s_in = min(2.0 * r, 0.25 * L)  # the end's outward direction from this far in
        i = int(np.argmin(np.abs(fr.s - (s_in if end == 0 else L - s_in))))
        u = _unit(q - pts[i])
        half = int(np.ceil(reach)) + band + 1
        x0, y0 = max(0, int(q[0]) - half), max(0, int(q[1]) - half)
        x1, y1 = min(W, int(q[0]) + half + 1), min(H, int(q[1]) + half + 1)
        m = k_open  # the opening needs the body around the window too
        X0, Y0, X1, Y1 = max(0, x0 - m), max(0, y0 - m), min(W, x1 + m), min(H, y1 + m)
        body = cv2.bitwise_and(foreground[Y0:Y1, X0:X1], cv2.bitwise_not(skin[Y0:Y1, X0:X1]))
        if k_open > 1:
            disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k_open, k_open))
            body = cv2.morphologyEx(body, cv2.MORPH_OPEN, disc)
        body = body[y0 - Y0 : y1 - Y0, x0 - X0 : x1 - X0]
        arm = mask[y0:y1, x0:x1]
        disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * band + 1, 2 * band + 1))
        ring = (cv2.dilate(arm, disc) > 0) & (arm == 0)
        yy, xx = np.mgrid[y0:y1, x0:x1]
        dx, dy = xx - q[0], yy - q[1]
        ring &= dx * dx + dy * dy <= (reach + band) ** 2
        ring &= dx * u[0] + dy * u[1] >= -0.5 * r
        n = int(np.count_nonzero(ring))
        if n == 0:
            return None
        out.append(float(np.count_nonzero(body[ring])) / n)
    return out[0], out[1]


def _on_border(q: NDArray, size: tuple[int, int], margin: float = 2.0) -> bool:
    w, h = size
    return bool(
        q[0] <= margin or q[1] <= margin or q[0] >= w - 1 - margin or q[1] >= h - 1 - margin
    )


def _contour_pair(fr: _Frame, i: int, normal: NDArray | None) -> NDArray | None:
    """Two contour points of the joint at medial index ``i``.

    Thesis: the nearest contour point on each side; default: the perpendicular's crossings.
    """
    m = fr.med.points[i]
    if normal is not None:
        a, b = _hits_near(fr, m, normal, 4.0 * max(float(np.max(fr.med.radius)), 1.0))
        if a is not None and b is not None:
            return np.array([a, b])
    out = []
    d = np.hypot(*(fr.contour - m).T)
    for sd in (1, -1):
        sel = fr.c_side == sd
        if not sel.any():
            return None
        k = np.flatnonzero(sel)[int(np.argmin(d[sel]))]
        out.append(fr.contour[k])
    return np.array(out)


def _hits_near(
    fr: _Frame, m: NDArray, normal: NDArray, rmax: float
) -> tuple[NDArray | None, NDArray | None]:
    """:func:`ray_contour_hits` on the contour segments within ``rmax`` of ``m`` only."""
    seg = _segments_near(fr.contour, m[None, :], rmax)
    if seg.size == 0:
        return None, None
    return ray_contour_hits(fr.contour, m, normal, seg)


def _segments_near(contour: NDArray, centres: NDArray, rmax: float) -> NDArray:
    """Sorted indices of the contour segments with an end within ``rmax`` of a point of ``centres``.

    Segment ``i`` runs from contour point ``i`` to point ``i + 1`` (cyclically).
    The distances are tested as a ball query of a KD-tree tests them
    (``dx^2 + dy^2 <= rmax^2``), for all ``(R, 2)`` centres against all contour
    points at once: a few hundred contour points, where building and querying
    a tree per frame cost several times more.  Empty when no point is that near.
    """
    dx = contour[None, :, 0] - centres[:, :1]
    dy = contour[None, :, 1] - centres[:, 1:]
    near = (dx * dx + dy * dy <= rmax * rmax).any(axis=0)  # (C,)
    return np.flatnonzero(near | np.roll(near, -1))  # segment i ends at point i + 1


def _normal_at(fr: _Frame, i: int) -> NDArray:
    t = _tangent(fr.med.points, i, max(1, int(0.03 * fr.med.length)))
    return np.array([-t[1], t[0]])


def _normals_at(fr: _Frame, idx: NDArray) -> NDArray:
    """(R, 2) :func:`_normal_at` of every medial index in ``idx``, elementwise the same."""
    pts, half = fr.med.points, max(1, int(0.03 * fr.med.length))
    v = pts[np.minimum(idx + half, len(pts) - 1)] - pts[np.maximum(idx - half, 0)]
    n = np.hypot(v[:, 0], v[:, 1])[:, None]
    t = np.divide(v, n, out=v * 0.0, where=n > 1e-12)  # as _unit
    return np.stack([-t[:, 1], t[:, 0]], axis=1)


def _nearest_index(fr: _Frame, q: NDArray) -> tuple[int, float]:
    d = np.hypot(*(fr.med.points - q).T)
    i = int(np.argmin(d))
    return i, float(d[i])


def _eq42(d1: float, d0: float | None, params: EngineParams) -> bool:
    """Thesis eq. 4.2: |D1 - D0| < Delta and D1 > D_min (D0 None: only the second test)."""
    ok = d1 > params.d_min
    return bool(ok and (d0 is None or abs(d1 - d0) < params.delta))


class _Result:
    def __init__(self) -> None:
        self.points: dict[str, NDArray | None] = dict.fromkeys(JOINTS)
        self.centres: dict[str, NDArray | None] = dict.fromkeys(JOINTS)
        self.conf = dict.fromkeys(JOINTS, 0.0)
        self.reason = dict.fromkeys(JOINTS, "")
        self.source = dict.fromkeys(JOINTS, "")
        self.d_med: dict[str, float] = {}
        self.s_at: dict[str, float] = {}

    def set(
        self,
        joint: str,
        pts: NDArray | None,
        centre: NDArray,
        conf: float,
        source: str,
        fail: str = "",
    ) -> None:
        if pts is None:
            self.reason[joint] = fail or "no contour points on both sides of the limb"
            return
        self.points[joint], self.centres[joint] = pts, centre
        self.conf[joint], self.source[joint], self.reason[joint] = float(conf), source, ""


def _elbow(fr: _Frame, st: ViewState, res: _Result, predicted: dict | None) -> None:
    """Elbow on the medial line (fig. 4.18), else eq. 4.2 fallbacks (fig. 4.20)."""
    p = fr.params
    D = np.where(np.isfinite(fr.D), fr.D, -np.inf)
    if not np.isfinite(D).any():
        res.reason["elbow"] = "medial line too short for the second derivative"
        return
    if p.method == "thesis":
        i = int(np.argmax(D))
        if D[i] > p.d_min:  # thesis fig. 4.18 test
            _set_elbow(fr, res, i, fr.med.points[i], None, float(D[i]), "corner")
            return
    elif _default_corner(fr, st, res, D):
        return
    why = f"no medial corner: max D = {max(D.max(), 0.0):.3f} <= D_min = {p.d_min}"
    prev = st.centres.get("elbow")
    if prev is not None:  # thesis fig. 4.20 on the medial line
        near = np.flatnonzero(np.hypot(*(fr.med.points - prev).T) <= fr.R)
        if near.size:
            j = int(near[int(np.argmax(D[near]))])
            x, normal, j2, d1 = fr.med.points[j], None, j, float(D[j])
            if p.method != "thesis":
                x, normal, j2, d1 = _refine_corner(fr, j)
            if np.isfinite(d1) and _eq42(d1, st.d_medial.get("elbow"), p):
                _set_elbow(fr, res, j2, x, normal, d1, "fallback-medial", 0.6)
                return
        if _elbow_on_contour(fr, st, res):
            return
        why += "; eq. 4.2 fallback failed"
    if p.method != "thesis" and _elbow_guess(fr, st, res, predicted):
        return
    res.reason["elbow"] = why


def _default_corner(fr: _Frame, st: ViewState, res: _Result, D: NDArray) -> bool:
    """Default method: corners are local maxima of D at least 1.5 h from the ends, tried nearest
    the previous elbow first (else strongest first); each is refined by line intersection and
    accepted if the fitted bend satisfies D_fit = 2 sin(theta / 2) > D_min."""
    p, s, L = fr.params, fr.s, fr.med.length
    inner = (s >= 1.5 * fr.h) & (s <= L - 1.5 * fr.h)
    if fr.elbow_max_s is not None:  # the elbow lies before the wrist, not in the hand
        inner &= s <= fr.elbow_max_s
    peaks = np.flatnonzero(
        inner & (D > 0.5 * p.d_min) & (D >= np.roll(D, 1)) & (D >= np.roll(D, -1))
    )
    if peaks.size == 0:
        return False
    prev = st.centres.get("elbow")
    if prev is not None:
        order = np.argsort(np.hypot(*(fr.med.points[peaks] - prev).T))
    else:
        order = np.argsort(-D[peaks])
    for i in peaks[order][:3]:
        x, normal, j, d_fit = _refine_corner(fr, int(i))
        if d_fit > p.d_min:
            conf = 0.5 + 0.5 * min(1.0, (d_fit - p.d_min) / p.d_min)
            _set_elbow(fr, res, j, x, normal, d_fit, "corner", conf)
            return True
    return False


def _set_elbow(
    fr: _Frame,
    res: _Result,
    i: int,
    centre: NDArray,
    normal: NDArray | None,
    d: float,
    source: str,
    conf: float | None = None,
) -> None:
    p = fr.params
    if conf is None:
        conf = 0.5 + 0.5 * min(1.0, (d - p.d_min) / p.d_min)
    res.set("elbow", _contour_pair(fr, i, normal), centre, conf, source)
    res.d_med["elbow"] = d
    res.s_at["elbow"] = float(fr.s[i])


def _refine_corner(fr: _Frame, i: int) -> tuple[NDArray, NDArray | None, int, float]:
    """Intersect lines fitted to the limb axis on both sides of medial index ``i``.

    Returns the corner point, the bisector normal (perpendicular to the mean
    axis direction), the nearest medial index and ``D_fit = |d2 - d1| = 2 sin(theta / 2)``
    for unit directions d1 (into the corner) and d2 (out of it).  Falls back to
    the medial point and its D when the windows are too short.
    """
    s, pts, h = fr.s, fr.med.points, fr.h
    a = (s >= s[i] - 2.5 * h) & (s <= s[i] - 0.8 * h)
    b = (s >= s[i] + 0.8 * h) & (s <= s[i] + 2.5 * h)
    d_med = float(fr.D[i]) if np.isfinite(fr.D[i]) else 0.0
    if a.sum() < 5 or b.sum() < 5:
        return pts[i], _normal_at(fr, i), i, d_med
    c1, d1 = _fit_line(_chord_midpoints(fr, np.flatnonzero(a)))
    c2, d2 = _fit_line(_chord_midpoints(fr, np.flatnonzero(b)))
    d1 = d1 if np.dot(d1, pts[i] - c1) > 0 else -d1  # toward the corner
    d2 = d2 if np.dot(d2, c2 - pts[i]) > 0 else -d2  # away from the corner
    x = _intersect(c1, d1, c2, d2)
    d_fit = float(np.hypot(*(d2 - d1)))
    if x is None or np.hypot(*(x - pts[i])) > h:
        return pts[i], _normal_at(fr, i), i, d_fit
    t = _unit(d1 + d2)
    j, _ = _nearest_index(fr, x)
    return x, np.array([-t[1], t[0]]), j, d_fit


def _chord_midpoints(fr: _Frame, idx: NDArray, n: int = 10) -> NDArray:
    """Midpoints of the contour chords perpendicular to the medial line at ~n of ``idx``.

    The thinned skeleton sits up to half a (downsampled) pixel off the true
    axis; the chord midpoint is the axis of a tube to sub-pixel precision.
    All rays are intersected with the nearby contour segments at once.
    """
    sel = idx[np.linspace(0, len(idx) - 1, min(n, len(idx))).round().astype(int)]
    P = fr.med.points[sel]
    rmax = 3.0 * max(float(np.max(fr.med.radius)), 1.0)
    seg = _segments_near(fr.contour, P, rmax)
    if seg.size == 0:
        return P
    N = _normals_at(fr, sel)
    a0, a1 = fr.contour[seg, 0], fr.contour[seg, 1]  # (S,)
    nxt = fr.contour[(seg + 1) % len(fr.contour)]
    e0, e1 = nxt[:, 0] - a0, nxt[:, 1] - a1
    n0, n1 = N[:, :1], N[:, 1:]  # (R, 1)
    w0, w1 = a0 - P[:, :1], a1 - P[:, 1:]  # (R, S)
    den = n0 * e1 - n1 * e0
    ok = np.abs(den) > 1e-12
    den[~ok] = 1.0
    lam = (w0 * e1 - w1 * e0) / den
    mu = (w0 * n1 - w1 * n0) / den
    valid = ok & (mu >= 0) & (mu <= 1)
    pos = np.where(valid & (lam > 1e-9), lam, np.inf).min(axis=1)
    neg = np.where(valid & (lam < -1e-9), -lam, np.inf).min(axis=1)
    good = np.isfinite(pos) & np.isfinite(neg)
    mid = P + 0.5 * (np.where(good, pos, 0.0) - np.where(good, neg, 0.0))[:, None] * N
    return mid


def _elbow_on_contour(fr: _Frame, st: ViewState, res: _Result) -> bool:
    """Thesis fig. 4.20 directly on the contour, around each previous contour point."""
    p = fr.params
    prev = st.contour_pts.get("elbow")
    if prev is None or fr.c_tree is None:
        return False
    found = []
    for k in range(2):
        idx = np.asarray(fr.c_tree.query_ball_point(prev[k], fr.R), int)
        if idx.size == 0:
            return False
        c_d = _contour_d(fr)
        dd = np.where(np.isfinite(c_d[idx]), c_d[idx], -np.inf)
        j = int(idx[int(np.argmax(dd))])
        d0 = st.d_contour.get("elbow")
        if not _eq42(float(c_d[j]), None if d0 is None else float(d0[k]), p):
            return False
        found.append(fr.contour[j])
    pts = np.array(found)
    i, _ = _nearest_index(fr, pts.mean(axis=0))
    res.set("elbow", pts, fr.med.points[i], 0.5, "fallback-contour")
    res.d_med["elbow"] = float(fr.D[i]) if np.isfinite(fr.D[i]) else 0.0
    res.s_at["elbow"] = float(fr.s[i])
    return True


def _elbow_guess(fr: _Frame, st: ViewState, res: _Result, predicted: dict | None) -> bool:
    """Default method, straight arm: predicted elbow, else the running length ratio."""
    p = fr.params
    q = None if not predicted else predicted.get("elbow")
    if q is not None:
        i, dist = _nearest_index(fr, np.asarray(q, float))
        if dist <= p.prediction_radius_frac * fr.med.length and 0 < i < len(fr.s) - 1:
            res.set(
                "elbow",
                _contour_pair(fr, i, _normal_at(fr, i)),
                fr.med.points[i],
                0.4,
                "prediction",
            )
            res.s_at["elbow"] = float(fr.s[i])
            return res.points["elbow"] is not None
    s_w, s_s = res.s_at.get("wrist"), res.s_at.get("shoulder")
    if s_w is not None and s_s is not None and s_w > s_s:
        # a straight arm is one line: the elbow divides shoulder-wrist by the segment ratio
        i = int(np.argmin(np.abs(fr.s - (s_s + p.elbow_length_ratio * (s_w - s_s)))))
        res.set(
            "elbow", _contour_pair(fr, i, _normal_at(fr, i)), fr.med.points[i], 0.3, "length-ratio"
        )
        res.s_at["elbow"] = float(fr.s[i])
        return res.points["elbow"] is not None
    return False


def _end_joints(fr: _Frame, res: _Result) -> None:
    """Shoulder at the shoulder end of the longest branch (one radius in from the tip)."""
    p = fr.params
    min_len = p.scaled(fr.size).min_branch_px
    if p.method != "thesis":
        # the thesis' 100 px (at 640 x 480) was about a third of an arm in its rig; in
        # a rig where the subject is smaller in the image the pixel rule discards whole
        # arms, so the default method also accepts a branch of min_branch_radii limb radii
        min_len = min(min_len, p.min_branch_radii * float(np.median(fr.med.radius)))
    if fr.med.length < min_len:
        why = f"longest medial branch {fr.med.length:.0f} px < {min_len:.0f} px"
        res.reason["shoulder"] = res.reason["wrist"] = why
        return
    r0 = float(np.median(fr.med.radius[fr.s <= 0.15 * fr.med.length]))
    i = int(np.argmin(np.abs(fr.s - min(r0, 0.2 * fr.med.length))))
    normal = None if p.method == "thesis" else _normal_at(fr, i)
    res.set("shoulder", _contour_pair(fr, i, normal), fr.med.points[i], 0.7, "branch end")
    res.s_at["shoulder"] = float(fr.s[i])


def _wrist(fr: _Frame, res: _Result, predicted: dict | None) -> None:
    """Wrist from the convexity defects of the forearm-hand hull (thesis fig. 4.15-4.16)."""
    p = fr.params
    if res.reason["wrist"]:
        return  # branch too short
    L = fr.med.length
    s_e = res.s_at.get("elbow", 0.5 * L)
    fore = fr.s[fr.c_near] > s_e
    run = _longest_run(fore)
    if run.size < 8:
        res.reason["wrist"] = "no forearm contour beyond the elbow"
        return
    chain = fr.contour[run]
    r_fore = float(np.median(fr.med.radius[fr.s > s_e])) if (fr.s > s_e).any() else 1.0
    defects = _defects(chain, p.wrist_min_depth_frac * r_fore)
    best: dict[int, tuple[float, NDArray]] = {}
    min_s = s_e + (p.wrist_min_offset_frac * (L - s_e) if p.method != "thesis" else 0.0)
    for far in defects:
        k = run[far]
        sd, sk = int(fr.c_side[k]), float(fr.s[fr.c_near[k]])
        if sd == 0 or sk < min_s or sk >= L - 1:
            continue
        if sd not in best or sk < best[sd][0]:
            best[sd] = (sk, fr.contour[k])
    if 1 in best and -1 in best:
        pts = np.array([best[1][1], best[-1][1]])
        i, _ = _nearest_index(fr, pts.mean(axis=0))
        res.set("wrist", pts, fr.med.points[i], 0.8, "convexity defects")
        res.s_at["wrist"] = float(fr.s[i])
        return
    why = f"convexity defects found on {len(best)} of 2 sides"
    if p.method == "thesis":
        res.reason["wrist"] = why
        return
    q = None if not predicted else predicted.get("wrist")
    if q is not None:
        i, dist = _nearest_index(fr, np.asarray(q, float))
        if dist <= p.prediction_radius_frac * L and s_e < fr.s[i] < L:
            res.set(
                "wrist",
                _contour_pair(fr, i, _normal_at(fr, i)),
                fr.med.points[i],
                0.4,
                "prediction",
                why,
            )
            res.s_at["wrist"] = float(fr.s[i])
            return
    # (a "narrowest distal forearm" fallback was tried here and measured on the
    # phantom at ~145 px median error: worse than reporting no wrist)
    res.reason["wrist"] = why


def _provisional_wrist(fr: _Frame, res: _Result) -> None:
    """Default method: a first wrist from the distal 65 % bounds the elbow search.

    A bent wrist is a medial corner too; without this bound the hand's bend
    can beat a nearly straight elbow.
    """
    prov = _Result()
    prov.reason = dict(res.reason)
    prov.s_at = {"elbow": 0.35 * fr.med.length}
    _wrist(fr, prov, None)
    if prov.source.get("wrist") == "convexity defects":
        fr.elbow_max_s = prov.s_at["wrist"] - 0.5 * fr.h


def _longest_run(flag: NDArray) -> NDArray:
    """Indices of the longest cyclic run of True in a boolean array."""
    n = len(flag)
    if flag.all():
        return np.arange(n)
    if not flag.any():
        return np.zeros(0, int)
    start = int(np.argmin(flag))  # a False position: unroll the cycle there
    order = (np.arange(n) + start) % n
    f = flag[order]
    edges = np.diff(np.concatenate([[0], f.astype(int), [0]]))
    a, b = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    k = int(np.argmax(b - a))
    return order[a[k] : b[k]]


def _defects(chain: NDArray, min_depth: float) -> list[int]:
    """Far-point indices (into ``chain``) of convexity defects deeper than ``min_depth`` px."""
    c = np.round(chain).astype(np.int32).reshape(-1, 1, 2)
    hull = cv2.convexHull(c, returnPoints=False)
    if hull is None or len(hull) < 3:
        return []
    hull = np.sort(hull.ravel())[::-1].reshape(-1, 1).astype(np.int32)
    try:
        d = cv2.convexityDefects(c, hull)
    except cv2.error:
        return []
    if d is None:
        return []
    d = d.reshape(-1, 4)
    return [int(far) for _, _, far, depth in d if depth / 256.0 >= min_depth]


def locate_joints(
    mask: NDArray,
    params: EngineParams | None = None,
    state: ViewState | None = None,
    predicted: dict[str, Iterable[float]] | None = None,
    head_px: NDArray | None = None,
    foreground: NDArray | None = None,
    skin: NDArray | None = None,
) -> tuple[_Result, MedialLine, NDArray]:
    """Find shoulder, elbow and wrist contour points in one arm silhouette.

    Parameters
    ----------
    mask : (H, W) uint8 0/255 arm silhouette
    params : EngineParams
    state : ViewState, optional
        Previous-frame state of this view (read, not modified).
    predicted : dict joint -> (x, y), optional
        Joint positions predicted by the 3D stage, projected into this view
        (default method only; ignored by ``method="thesis"``).
    head_px : (2,), optional
        The head centre from the segmentation: breaks a thickness tie in
        favour of the end nearer to it (default method only).
    foreground, skin : (H, W) uint8, optional
        The frame's foreground and skin masks (:class:`~limbscope.core.segment.Segmentation`):
        with both, an end that runs into non-skin foreground (the trunk) is the
        shoulder's (default method with ``orient_torso``; see :func:`_end_contacts`).

    Returns
    -------
    result, medial line (ordered from the shoulder end), contour (C, 2)
    """
    res, med, contour, _, _ = _locate(mask, params, state, predicted, head_px, foreground, skin)
    return res, med, contour


def _locate(
    mask: NDArray,
    params: EngineParams | None,
    state: ViewState | None,
    predicted: dict[str, Iterable[float]] | None,
    head_px: NDArray | None,
    foreground: NDArray | None = None,
    skin: NDArray | None = None,
) -> tuple[_Result, MedialLine, NDArray, _Frame | None, int]:
    """:func:`locate_joints`, also returning the frame analysis (None when empty) and
    :func:`_orient`'s torso count (-1: restart the shoulder history)."""
    p = params or EngineParams()
    st = state or ViewState()
    pred = None if p.method == "thesis" else predicted
    res = _Result()
    fr = _prepare(mask, p)
    if isinstance(fr, str):
        for j in JOINTS:
            res.reason[j] = fr
        empty = contour_of(mask) if mask.any() else np.zeros((0, 2))
        return res, EMPTY_MEDIAL, empty, None, st.torso_against
    contact = None
    if (
        p.method != "thesis"
        and p.orient_torso
        and st.shoulders  # the cue only checks the recent shoulders
        and foreground is not None
        and skin is not None
    ):
        contact = _end_contacts(fr, mask, foreground, skin)
    against = _orient(fr, st, pred, None if p.method == "thesis" else head_px, contact)
    _end_joints(fr, res)
    if p.method != "thesis":
        _provisional_wrist(fr, res)
    _elbow(fr, st, res, None)
    _wrist(fr, res, pred)
    if res.points["elbow"] is None and p.method != "thesis":
        _elbow_guess(fr, st, res, pred)
    return res, fr.med, fr.contour, fr, against


def _update_state(
    st: ViewState,
    res: _Result,
    fr_contour: NDArray,
    params: EngineParams,
    mask: NDArray,
    med: MedialLine,
    frame: _Frame | None = None,
) -> None:
    """Store this frame's joints in ``st``; ``frame`` (the analysis of ``fr_contour``) lends
    its contour tree and contour second derivative instead of computing them again."""
    st.mask = mask
    h = params.derivative_step_frac * med.length
    c_D = None
    for j in JOINTS:
        if res.centres[j] is None:
            st.centres.pop(j, None)
            st.d_medial.pop(j, None)
            st.contour_pts.pop(j, None)
            st.d_contour.pop(j, None)
            continue
        st.centres[j] = np.asarray(res.centres[j], float)
        st.d_medial[j] = res.d_med.get(j, 0.0)
        st.contour_pts[j] = np.asarray(res.points[j], float)
        if c_D is None and frame is not None:
            c_D, tree = _contour_d(frame), frame.c_tree
        elif c_D is None and len(fr_contour) >= 8:
            cs = smooth_polyline(
                fr_contour, max(1.0, params.contour_smooth_frac * med.length), closed=True
            )
            c_D = second_derivative(cs, h, closed=True)
            tree = cKDTree(fr_contour)
        if c_D is not None:
            _, k = tree.query(st.contour_pts[j])
            st.d_contour[j] = c_D[k]
    if res.centres["shoulder"] is not None:
        st.shoulders.append(np.asarray(res.centres["shoulder"], float))


class ViewTracker:
    """Per-camera 2D stage: background, skin model and previous-frame state.

    Parameters
    ----------
    camera : str
        Camera name (copied into observations).
    params : EngineParams
    side : {"right", "left"}, optional
        Studied arm; with ``camera_model`` it gives the image direction used
        to pick the arm among skin components.
    camera_model : core.camera.Camera, optional
    keep_mask : bool
        Keep the arm silhouette in each observation (for overlays).
    """

    def __init__(
        self,
        camera: str,
        params: EngineParams | None = None,
        *,
        side: str | None = None,
        camera_model: object | None = None,
        keep_mask: bool = True,
    ) -> None:
        self.camera = camera
        self.params = params or EngineParams()
        self.background = BackgroundModel(self.params)
        self.skin = SkinModel(self.params)
        self.state = ViewState()
        self.keep_mask = keep_mask
        self.side_dir = (
            side_direction(camera_model, side) if side and camera_model is not None else None
        )
        self.up_dir = up_direction(camera_model) if camera_model is not None else None
        self.last_segmentation = None
        # the head prior: recent consistent heads' radii and centres (the median of each),
        # the frames since the last consistent head (EngineParams.head_prior)
        self._head_radii: deque[float] = deque(maxlen=int(self.params.head_prior_history))
        self._head_centres: deque[NDArray] = deque(maxlen=int(self.params.head_prior_history))
        self._head_misses = 0
        self._head_template: tuple[NDArray, NDArray] | None = None
        # no prior yet: the last heads, a prior once head_prior_quorum of them agree
        self._head_seed: deque[tuple[NDArray, float]] = deque(
            maxlen=int(self.params.head_prior_quorum)
        )

    def learn_background(self, frames: Iterable[NDArray]) -> None:
        """Learn the background model from the session's background frames (thesis 4.6.1)."""
        self.background.learn(frames)

    def process(
        self, frame: int, image: NDArray | None, predicted: dict[str, Iterable[float]] | None = None
    ) -> ViewObservation:
        """Segment one image and locate the joints; a hole (``image is None``) gives no points."""
        if image is None:
            return self._empty(frame, "no image (frame hole)")
        hints = None
        if predicted and self.params.method != "thesis":
            vals = [np.asarray(v, float) for v in predicted.values() if v is not None]
            hints = np.array(vals).reshape(-1, 2) if vals else None
        use_prior = self.params.head_prior and self.params.method != "thesis"
        prior = None
        if use_prior and self._head_centres and self._head_radii:
            prior = (
                np.median(np.array(self._head_centres), axis=0),
                float(np.median(self._head_radii)),
            )
        seg = segment_view(
            image,
            self.background,
            self.skin,
            self.params,
            hints_px=hints,
            previous=self.state.mask,
            side_dir=self.side_dir,
            up_dir=self.up_dir,
            head_prior=prior,
            head_template=self._head_template if prior is not None else None,
        )
        self.last_segmentation = seg
        if use_prior:
            self._carry_head(seg)
        head = None if seg.head is None else seg.head[0]
        obs = self.observe(
            frame, seg.arm, predicted, isolation=seg.rule, head_px=head, segmentation=seg
        )
        if seg.rejoined is not None and self.state.mask is not None:
            # the next frame tracks the arm without the pixels taken back from the head band
            # (an arm mask over the face hides the head from the next head search)
            self.state.mask = cv2.subtract(self.state.mask, seg.rejoined)
        if seg.head is None:
            return obs
        return replace(obs, hidden=head_band(seg.head, self.up_dir, self.params))

    def _carry_head(self, seg: Segmentation) -> None:
        """Update the head prior: it is made of the first ``head_prior_quorum`` successive
        heads that agree (radii within ``head_prior_ratio`` of their median, centres within
        ``head_prior_shift`` of it: one bad early head, the foreground still settling, does
        not become the prior); then a measured head (consistent with the prior) joins it, a
        head found near the prior joins its centres only (its radius is capped by the
        prior); the prior is dropped after ``head_prior_frames`` frames without a measured
        head."""
        if not self._head_radii:
            if seg.head is not None and seg.head_fit == "measured":
                self._head_seed.append((np.asarray(seg.head[0], float), float(seg.head[1])))
                if len(self._head_seed) == self._head_seed.maxlen and self._seed_agrees():
                    self._head_centres.extend(c for c, _ in self._head_seed)
                    self._head_radii.extend(r for _, r in self._head_seed)
                    self._head_seed.clear()
                    self._head_misses = 0
            return
        if seg.head is not None and seg.head_fit in ("measured", "prior"):
            self._head_centres.append(np.asarray(seg.head[0], float))
        if seg.head is not None and seg.head_fit == "measured":
            if seg.head_template is not None and self.params.head_prior_template:
                self._head_template = seg.head_template
            self._head_radii.append(float(seg.head[1]))
            self._head_misses = 0
            return
        self._head_misses += 1
        if self._head_misses > self.params.head_prior_frames:
            self._head_radii.clear()
            self._head_centres.clear()
            self._head_template = None
            self._head_misses = 0

    def _seed_agrees(self) -> bool:
        p = self.params
        centres = np.array([c for c, _ in self._head_seed])
        radii = np.array([r for _, r in self._head_seed])
        rm, cm = float(np.median(radii)), np.median(centres, axis=0)
        return bool(
            rm > 0
            and np.all(np.abs(np.log(radii / rm)) <= np.log(p.head_prior_ratio))
            and np.all(np.hypot(*(centres - cm).T) <= p.head_prior_shift * rm)
        )

    def observe(
        self,
        frame: int,
        mask: NDArray,
        predicted: dict[str, Iterable[float]] | None = None,
        isolation: str = "",
        head_px: NDArray | None = None,
        segmentation: Segmentation | None = None,
    ) -> ViewObservation:
        """Locate the joints in a given arm silhouette and update this view's state.

        ``segmentation`` (the frame's :func:`~limbscope.core.segment.segment_view`
        products) lends its foreground and skin masks to the torso cue of :func:`_orient`.
        """
        fg = None if segmentation is None else segmentation.foreground
        skin = None if segmentation is None else segmentation.skin
        res, med, contour, fr, against = _locate(
            mask, self.params, self.state, predicted, head_px, fg, skin
        )
        area = cv2.countNonZero(mask) if mask.dtype == np.uint8 else int(np.count_nonzero(mask))
        if against < 0:  # the torso cue overruled the recent shoulders: they restart here
            self.state.shoulders.clear()
        self.state.torso_against = max(against, 0)
        if med.length > 0:
            _update_state(self.state, res, contour, self.params, mask, med, fr)
        else:
            self.state = ViewState(
                shoulders=self.state.shoulders, torso_against=self.state.torso_against
            )
        return ViewObservation(
            camera=self.camera,
            frame=int(frame),
            points=res.points,
            confidence=res.conf,
            reason=res.reason,
            medial=med.points,
            contour=contour,
            mask_area=area,
            centres=res.centres,
            source=res.source,
            mask=mask if self.keep_mask else None,
            isolation=isolation,
        )

    def _empty(self, frame: int, why: str) -> ViewObservation:
        return ViewObservation(
            self.camera,
            int(frame),
            dict.fromkeys(JOINTS),
            dict.fromkeys(JOINTS, 0.0),
            dict.fromkeys(JOINTS, why),
            np.zeros((0, 2)),
            np.zeros((0, 2)),
            0,
            dict.fromkeys(JOINTS),
            dict.fromkeys(JOINTS, ""),
        )
