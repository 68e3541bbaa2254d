"""Medial line and contour of a silhouette (thesis sections 4.6.4-4.6.5).

The thesis chose the distance-transform skeleton for speed and noted that it
needs "smoothing the input image and pruning the skeleton".  Raw
distance-transform ridges are not connected, so we take the topology from a
thinning of the smoothed mask (a small vectorised Zhang-Suen, because
``cv2.ximgproc`` is not in opencv-headless and scikit-image is not a
dependency) and the geometry from the distance transform (the local limb
radius at every medial point, used to pick the downsampling and to extend the
ends).  Pruning is the thesis' own: only the **longest branch** of the
skeleton graph is kept (figures 4.18-4.19: "wrist and shoulder are located on
the two ends of the longest branch"), so every spur is discarded.

For speed the mask is cropped to its bounding box and downsampled until the
limb radius is about ``medial_target_radius_px``; the ordered line is mapped
back to full resolution, extended along its end tangents to the silhouette
boundary (thinning stops about one radius short of a rounded tip), resampled
at 1 px arc-length steps and smoothed with a Gaussian.

The contour is ``cv2.findContours`` on the cleaned mask instead of the
thesis' Canny edges: on a binary silhouette the two give the same boundary,
and the contour comes ordered and closed, which the convexity-defect and
perpendicular-intersection steps need.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, replace

import cv2
import numpy as np
from limbscope.core.params import EngineParams
from numpy.typing import NDArray
from scipy import sparse
from scipy.ndimage import gaussian_filter1d
from scipy.sparse import csgraph

__all__ = [
    "MedialLine",
    "zhang_suen",
    "longest_path",
    "skeleton_graph",
    "skeleton_nodes",
    "medial_line",
    "contour_of",
    "resample_polyline",
    "smooth_polyline",
    "second_derivative",
    "arc_length",
]


# ---------------------------------------------------------------------------
# thinning
# ---------------------------------------------------------------------------
def _zs_tables() -> tuple[NDArray, NDArray]:
    """Deletion tables of the two Zhang-Suen sub-iterations, indexed by the 8-neighbour code."""
    t1 = np.zeros(256, bool)
    t2 = np.zeros(256, bool)
    for code in range(256):
        p = [(code >> i) & 1 for i in range(8)]  # P2, P3, ..., P9 (N, NE, E, SE, S, SW, W, NW)
        b = sum(p)
        a = sum(p[i] == 0 and p[(i + 1) % 8] == 1 for i in range(8))
        p2, p4, p6, p8 = p[0], p[2], p[4], p[6]
        if 2 <= b <= 6 and a == 1:
            t1[code] = p2 * p4 * p6 == 0 and p4 * p6 * p8 == 0
            t2[code] = p2 * p4 * p8 == 0 and p2 * p6 * p8 == 0
    return t1.astype(np.uint8), t2.astype(np.uint8)


_ZS1, _ZS2 = _zs_tables()
# neighbour offsets (dy, dx) in P2..P9 order
_NBR = ((-1, 0), (-1, 1), (0, 1), (1, 1), (1, 0), (1, -1), (0, -1), (-1, -1))


# the 8-neighbour code as one 3 x 3 correlation: bit b weighs the neighbour _NBR[b]
_CODE_KERNEL = np.zeros((3, 3), np.float32)
for _bit, (_dy, _dx) in enumerate(_NBR):
    _CODE_KERNEL[1 + _dy, 1 + _dx] = 1 << _bit


# crossing number (0 -> 1 transitions around the 8 neighbours) of every neighbour code
_CROSSINGS = np.array(
    [sum(((c >> i) & 1) < ((c >> ((i + 1) % 8)) & 1) for i in range(8)) for c in range(256)],
    np.uint8,
)


def skeleton_nodes(skeleton: NDArray) -> tuple[NDArray, NDArray]:
    """End and junction pixels of a thin skeleton, by the crossing number.

    A skeleton pixel whose 8 neighbours, read around it, switch from background
    to skeleton once is an end; three or more times, a junction (a line pixel
    switches twice).  The staircase steps of an 8-connected line are not
    junctions by this count, unlike by the neighbour count.

    Parameters
    ----------
    skeleton : (H, W) 0/1 (e.g. :func:`zhang_suen`)

    Returns
    -------
    ends, junctions : (H, W) bool
    """
    img = (np.asarray(skeleton) > 0).astype(np.uint8)
    a = cv2.LUT(_codes(img), _CROSSINGS)
    on = img > 0
    return on & (a == 1), on & (a >= 3)


def _codes(img: NDArray) -> NDArray:
    """8-neighbour code (P2 = bit 0 ... P9 = bit 7) of every pixel of a 0/1 uint8 image.

    Outside the image counts as 0.  The weighted sum is an integer <= 255, exact
    in OpenCV's floating-point filter.
    """
    return cv2.filter2D(img, -1, _CODE_KERNEL, borderType=cv2.BORDER_CONSTANT)


def zhang_suen(mask: NDArray, max_iter: int = 500) -> NDArray:
    """Zhang-Suen thinning (Zhang & Suen 1984) of a binary image.

    Parameters
    ----------
    mask : (H, W) bool or uint8 (nonzero = object)

    Returns
    -------
    (H, W) uint8 with values 0/1, a thin 8-connected skeleton.
    """
    img = (np.asarray(mask) > 0).astype(np.uint8)
    for _ in range(max_iter):
        changed = False
        for table in (_ZS1, _ZS2):
            kill = cv2.bitwise_and(cv2.LUT(_codes(img), table), img)
            if cv2.countNonZero(kill):
                img = cv2.subtract(img, kill)  # 0/1 images, kill within img
                changed = True
        if not changed:
            break
    return img


# ---------------------------------------------------------------------------
# skeleton graph
# ---------------------------------------------------------------------------
def longest_path(skeleton: NDArray) -> NDArray:
    """Longest shortest path of an 8-connected skeleton (its longest branch).

    Two Dijkstra passes over the pixel graph (edge weights 1 and sqrt 2): the
    farthest pixel from an arbitrary one is an end of the longest branch; the
    farthest from that is the other end (exact on trees; on a skeleton with
    loops it is the graph diameter's usual two-sweep estimate).  Only the
    largest connected part of the skeleton is used.

    Parameters
    ----------
    skeleton : (H, W) 0/1

    Returns
    -------
    (M, 2) float64 ordered (x, y) pixel coordinates; empty (0, 2) when the skeleton is empty.
    """
    ys, xs = np.nonzero(skeleton)
    n = len(xs)
    if n == 0:
        return np.zeros((0, 2))
    if n == 1:
        return np.array([[xs[0], ys[0]]], float)
    g = _pixel_graph(xs, ys, skeleton.shape)
    start = 0
    d0 = csgraph.dijkstra(g, directed=False, indices=start)
    if not np.isfinite(d0).all():  # several parts: start in the largest
        _, comp = csgraph.connected_components(g, directed=False)
        big = np.argmax(np.bincount(comp))
        start = int(np.flatnonzero(comp == big)[0])
        d0 = csgraph.dijkstra(g, directed=False, indices=start)
    a = int(np.nanargmax(np.where(np.isfinite(d0), d0, -1)))
    d1, pred = csgraph.dijkstra(g, directed=False, indices=a, return_predecessors=True)
    b = int(np.nanargmax(np.where(np.isfinite(d1), d1, -1)))
    prev = pred.tolist()  # walking Python ints is several times faster than numpy scalars
    path = [b]
    while path[-1] != a:
        path.append(prev[path[-1]])
    path = np.array(path[::-1])
    return np.stack([xs[path], ys[path]], axis=1).astype(float)


def skeleton_graph(skeleton: NDArray) -> tuple[NDArray, NDArray, sparse.csr_matrix]:
    """Pixel graph of an 8-connected skeleton.

    Returns
    -------
    xs, ys : (n,) int pixel coordinates in raster order
    graph : (n, n) symmetric CSR matrix, weights 1 (4-neighbours) and sqrt 2 (diagonals)
    """
    ys, xs = np.nonzero(skeleton)
    g = _pixel_graph(xs, ys, skeleton.shape)
    return xs, ys, (g + g.T).tocsr()


def _pixel_graph(xs: NDArray, ys: NDArray, shape: tuple[int, int]) -> sparse.csr_matrix:
    """Upper-triangular CSR graph of 8-neighbour pixels (weights 1 and sqrt 2).

    ``xs, ys`` in raster order (``np.nonzero``).  Each pixel links to its E, SW,
    S and SE neighbours, which follow it in raster order in that order, so the
    rows come out in canonical form (sorted column indices): the arrays that
    ``csr_matrix((w, (i, j)))`` would build, assembled directly.
    """
    n = len(xs)
    h, w = shape
    index = np.full((h + 2, w + 2), -1, np.int64)
    index[ys + 1, xs + 1] = np.arange(n)
    offsets = ((0, 1), (1, -1), (1, 0), (1, 1))
    j = np.stack([index[ys + 1 + dy, xs + 1 + dx] for dy, dx in offsets], axis=1)  # (n, 4)
    ok = j >= 0
    wts = np.broadcast_to(np.array([np.hypot(dy, dx) for dy, dx in offsets]), j.shape)
    indptr = np.zeros(n + 1, np.int32)
    np.cumsum(ok.sum(axis=1), out=indptr[1:])
    return sparse.csr_matrix((wts[ok], j[ok].astype(np.int32), indptr), shape=(n, n))


# ---------------------------------------------------------------------------
# polylines
# ---------------------------------------------------------------------------
def arc_length(points: NDArray) -> NDArray:
    """Cumulative arc length of an (M, 2) polyline, (M,) starting at 0."""
    if len(points) == 0:
        return np.zeros(0)
    seg = np.hypot(*np.diff(points, axis=0).T)
    return np.concatenate([[0.0], np.cumsum(seg)])


def resample_polyline(points: NDArray, step: float = 1.0, closed: bool = False) -> NDArray:
    """Resample a polyline at uniform arc-length steps (about ``step`` px).

    Parameters
    ----------
    points : (M, 2)
    closed : bool
        Treat as a closed loop (the last point joins the first).

    Returns
    -------
    (K, 2), K >= 2 for an open line of positive length.
    """
    pts = np.asarray(points, float)
    if closed:
        pts = np.vstack([pts, pts[:1]])
    s = arc_length(pts)
    if len(pts) < 2 or s[-1] <= 0:
        return pts.copy()
    keep = np.concatenate([[True], np.diff(s) > 0])
    pts, s = pts[keep], s[keep]
    k = max(2, int(round(s[-1] / step)) + 1)
    t = np.linspace(0.0, s[-1], k)
    if closed:
        t = t[:-1]
    return np.stack([np.interp(t, s, pts[:, 0]), np.interp(t, s, pts[:, 1])], axis=1)


def smooth_polyline(points: NDArray, sigma: float, closed: bool = False) -> NDArray:
    """Gaussian smoothing of a uniformly sampled polyline (sigma in samples).

    Open lines are padded by point reflection (``2 x_0 - x_k``), which keeps a
    straight end straight and in place.
    """
    if sigma <= 0 or len(points) < 3:
        return np.asarray(points, float).copy()
    if closed:
        return gaussian_filter1d(points, sigma, axis=0, mode="wrap")
    pad = min(len(points) - 1, int(4 * sigma) + 1)
    head = 2 * points[0] - points[pad:0:-1]
    tail = 2 * points[-1] - points[-2 : -pad - 2 : -1]
    ext = np.vstack([head, points, tail])
    return gaussian_filter1d(ext, sigma, axis=0, mode="nearest")[pad : pad + len(points)]


def second_derivative(points: NDArray, h: float, closed: bool = False) -> NDArray:
    """Normalised second derivative D of a uniformly resampled curve.

    ``D(s) = |x(s + h) - 2 x(s) + x(s - h)| / h`` with ``x`` parametrised by arc
    length, i.e. ``h`` times the central second difference.  It is
    dimensionless and scale-free (the same for a curve and its enlargement
    when ``h`` scales with the curve, which is why ``h`` is a fraction of the
    medial length): 0 on a straight line, ``2 sin(theta / 2)`` at a corner of
    turning angle ``theta`` (both arms longer than ``h``), 2 at a U-turn.  This
    is how the thesis' D_min = 0.32 ("the minimum angle at the candidate
    points", section 4.7) keeps its meaning: corners sharper than 18.4 degrees,
    an elbow angle below about 161.6 degrees, which matches the thesis' report
    that the elbow is lost near full extension.

    Parameters
    ----------
    points : (M, 2) uniformly spaced (see :func:`resample_polyline`)
    h : float
        Step in the points' units.

    Returns
    -------
    (M,) float64; NaN within ``h`` of the ends of an open curve.
    """
    m = len(points)
    out = np.full(m, np.nan)
    if m < 3:
        return out
    ds = float(np.mean(np.hypot(*np.diff(points, axis=0).T)))
    k = max(1, int(round(h / max(ds, 1e-9))))
    if closed:
        d2 = np.roll(points, -k, axis=0) - 2 * points + np.roll(points, k, axis=0)
        return np.hypot(*d2.T) / (k * ds)
    if m <= 2 * k:
        return out
    d2 = points[2 * k :] - 2 * points[k:-k] + points[: -2 * k]
    out[k:-k] = np.hypot(*d2.T) / (k * ds)
    return out


# ---------------------------------------------------------------------------
# medial line
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class MedialLine:
    """Ordered, smoothed medial polyline of a silhouette.

    Attributes
    ----------
    points : (M, 2) float64
        Full-resolution (x, y), 1 px arc-length spacing, from one end of the
        longest branch to the other.
    radius : (M,) float64
        Distance-transform value (local limb half-width) at each point.
    length : float
        Arc length in pixels.
    """

    points: NDArray
    radius: NDArray
    length: float

    @property
    def s(self) -> NDArray:
        """Cumulative arc length (M,)."""
        return arc_length(self.points)

    def reversed(self) -> MedialLine:
        """The same line, ordered from the other end."""
        return MedialLine(self.points[::-1].copy(), self.radius[::-1].copy(), self.length)


EMPTY_MEDIAL = MedialLine(np.zeros((0, 2)), np.zeros(0), 0.0)


@dataclass(frozen=True)
class Thinned:
    """A silhouette thinned at reduced resolution (:func:`thin_silhouette`).

    Attributes
    ----------
    box : (x, y, w, h)
        Bounding box of the mask's pixels.
    pad : int
        Zero border around the box in ``crop`` and ``dt``.
    crop : (h + 2 pad, w + 2 pad) uint8 0/255
        The box of the mask, padded.
    dt : float32 array like ``crop``
        Its Euclidean distance transform.
    factor : int
        Downsampling factor of ``small`` and ``skeleton``.
    small : uint8 0/255
        ``crop`` downsampled and smoothed (thesis 4.6.4), thresholded.
    skeleton : uint8 0/1 like ``small``
        Zhang-Suen skeleton of ``small``; pixel ``(i, j)`` maps to
        ``((j, i) + 0.5) * factor - 0.5`` in ``crop``.
    """

    box: tuple[int, int, int, int]
    pad: int
    crop: NDArray
    dt: NDArray
    factor: int
    small: NDArray
    skeleton: NDArray


def thin_silhouette(mask: NDArray, params: EngineParams | None = None) -> Thinned | None:
    """Skeleton of a silhouette, thinned where its widest part is ``medial_target_radius_px``.

    Downsampling to that radius keeps the thinning cheap and its spurs short;
    None for an empty mask.
    """
    p = params or EngineParams()
    x, y, w, h = _box(mask)
    if w == 0 or h == 0:
        return None
    pad = 2
    inner = _binary(mask[y : y + h, x : x + w])
    key = (inner.shape, float(p.medial_target_radius_px))
    for k, seen, t in _THINNED:
        if k == key and np.array_equal(seen, inner):
            # the same silhouette again (split_limbs, then medial_line): its thinning
            # depends only on these pixels, not on where the box lies
            return replace(t, box=(x, y, w, h))
    crop = np.zeros((h + 2 * pad, w + 2 * pad), np.uint8)
    crop[pad:-pad, pad:-pad] = inner
    dt = cv2.distanceTransform(crop, cv2.DIST_L2, 3)
    f = max(1, int(float(dt.max()) / p.medial_target_radius_px))
    small = crop
    if f > 1:
        small = cv2.resize(
            crop,
            (max(1, crop.shape[1] // f), max(1, crop.shape[0] // f)),
            interpolation=cv2.INTER_AREA,
        )
    # smoothing of the input (thesis 4.6.4) before the skeleton
    small = cv2.compare(cv2.GaussianBlur(small, (5, 5), 1.0), 127, cv2.CMP_GT)
    t = Thinned((x, y, w, h), pad, crop, dt, f, small, zhang_suen(small))
    for arr in (crop, dt, small, t.skeleton, inner):
        arr.setflags(write=False)  # shared by every caller that thins the same pixels
    _THINNED.appendleft((key, inner, t))
    return t


#: The last few thinnings by their exact pixels: each frame's arm is thinned by
#: :func:`limbscope.core.segment.split_limbs` and again by :func:`medial_line`
#: (a worker runs several cameras in turn, so a few are kept).
_THINNED: deque = deque(maxlen=8)


def medial_line(mask: NDArray, params: EngineParams | None = None) -> MedialLine:
    """Medial line of a silhouette: longest branch of its skeleton (thesis 4.6.4).

    Parameters
    ----------
    mask : (H, W) uint8 0/255 (one component expected; the largest skeleton part is used)

    Returns
    -------
    MedialLine; empty (M = 0) when the mask is empty.
    """
    p = params or EngineParams()
    t = thin_silhouette(mask, p)
    if t is None:
        return EMPTY_MEDIAL
    sk, f, dt = t.skeleton, t.factor, t.dt
    (x, y, _, _), pad = t.box, t.pad
    r_max = float(dt.max())
    path = longest_path(sk)
    if len(path) == 0:
        return EMPTY_MEDIAL
    pts = (path + 0.5) * f - 0.5 + np.array([x - pad, y - pad], float)
    pts = _extend_ends(pts, mask, 3.0 * f + r_max * 0.5)
    pts = resample_polyline(pts, 1.0)
    length = float(arc_length(pts)[-1]) if len(pts) > 1 else 0.0
    pts = smooth_polyline(pts, max(1.0, p.medial_smooth_frac * length))
    xi = np.clip(np.round(pts[:, 0] - x + pad).astype(int), 0, dt.shape[1] - 1)
    yi = np.clip(np.round(pts[:, 1] - y + pad).astype(int), 0, dt.shape[0] - 1)
    return MedialLine(pts, dt[yi, xi].astype(float), length)


def _extend_ends(pts: NDArray, mask: NDArray, back: float) -> NDArray:
    """Extend both ends along their tangent (fitted over ``back`` px) to the mask boundary."""
    if len(pts) < 2:
        return pts
    out = [pts]
    for end in (0, 1):
        line = pts if end == 1 else pts[::-1]
        s = arc_length(line[::-1])
        tail = line[::-1][s <= max(back, 2.0)]
        if len(tail) < 2:
            tail = line[::-1][:2]
        d = tail[0] - tail[-1]
        n = float(np.hypot(*d))
        if n < 1e-9:
            continue
        d /= n
        ext = _march(line[-1], d, mask)
        out.insert(0 if end == 0 else len(out), ext[::-1] if end == 0 else ext)
    return np.vstack(out)


def _march(p0: NDArray, d: NDArray, mask: NDArray) -> NDArray:
    h, w = mask.shape
    steps = np.arange(1, int(np.hypot(h, w)))
    ray = p0 + steps[:, None] * d
    xi = np.round(ray[:, 0]).astype(int)
    yi = np.round(ray[:, 1]).astype(int)
    inside = (xi >= 0) & (xi < w) & (yi >= 0) & (yi < h)
    inside &= mask[np.clip(yi, 0, h - 1), np.clip(xi, 0, w - 1)] > 0
    stop = int(np.argmin(inside)) if not inside.all() else len(inside)
    return ray[:stop]


def _box(mask: NDArray) -> tuple[int, int, int, int]:
    """Bounding box ``(x, y, w, h)`` of the nonzero pixels of an (H, W) mask."""
    return cv2.boundingRect(mask if mask.dtype == np.uint8 else _binary(mask))


def _binary(mask: NDArray) -> NDArray:
    """(H, W) uint8: 255 where ``mask > 0``, else 0."""
    if mask.dtype == np.uint8 and mask.size > 1:
        # (OpenCV takes a 1 x 1 array for a scalar: cv2.compare then returns 4 x 1)
        return cv2.compare(mask, 0, cv2.CMP_GT)
    return np.where(mask > 0, 255, 0).astype(np.uint8)


def contour_of(mask: NDArray) -> NDArray:
    """Outer contour of the largest component (thesis 4.6.5), ordered and closed.

    Traced in the mask's bounding box with a one-pixel margin (where the image
    has one): the same raster order and neighbourhoods as the whole image, so
    the same contours.

    Returns
    -------
    (C, 2) float64 (x, y) boundary pixel centres, C = 0 for an empty mask.
    """
    x, y, w, h = _box(mask)
    if w == 0 or h == 0:
        return np.zeros((0, 2))
    H, W = mask.shape
    x0, y0 = max(0, x - 1), max(0, y - 1)
    crop = mask[y0 : min(H, y + h + 1), x0 : min(W, x + w + 1)]
    cs, _ = cv2.findContours(
        _binary(crop),
        cv2.RETR_EXTERNAL,
        cv2.CHAIN_APPROX_NONE,
        offset=(x0, y0),
    )
    if not cs:
        return np.zeros((0, 2))
    c = max(cs, key=cv2.contourArea)
    return c.reshape(-1, 2).astype(float)
