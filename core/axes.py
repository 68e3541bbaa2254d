"""Limb axes in 3D from the views' medial lines (beyond the thesis).

The thesis places each joint from points the 2D stage finds *along* the limb
(the corner of the medial line, the ends of its longest branch), and the
angles inherit every along-limb error.  The direction of a limb segment is
much better determined than any point on it: the medial line of a segment's
silhouette is (to first order) the projection of the segment's axis, a 2D
line back-projects to a plane through the camera centre, and the planes of
several views meet in the 3D axis.  Shoulder yaw and pitch are the direction
of the upper-arm axis, the elbow angle is the angle between the two axes,
and the elbow hinge axis (the elbow ellipse's major axis in the thesis model,
Fig. 4.28) is their cross product.

Functions here are pure: numpy only.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from limbscope.core.camera import Camera
from limbscope.core.vec import finite, row_norms
from limbscope.core.vec import norm as vnorm
from numpy.typing import NDArray

#: Fraction of a segment's medial line trimmed at each end before the line
#: fit: the rounded elbow, the shoulder's junction with the torso and the hand
#: bend the medial line there.
TRIM_FRAC = 0.2
#: Fewest medial points a segment needs for a line fit.
MIN_POINTS = 8
#: Smallest angle between two views' back-projected planes for their
#: intersection to define an axis (degrees).
MIN_PLANE_ANGLE_DEG = 8.0
#: A view whose plane is farther than this from the others' axis (degrees,
#: measured as the angle between the plane and the axis) is rejected.
MAX_PLANE_RESIDUAL_DEG = 4.0
#: Consistent subsets of views whose axis is farther than this from the chord
#: between the segment's joint centres are passed over when others are not
#: (degrees): the chord's own error is a few degrees (a centre's along-limb
#: error of 2-3 cm over a 25-30 cm segment), a wrong subset's tens (phantom
#: motion frame 133: 22).
PRIOR_TOL_DEG = 10.0
#: ... or that passes farther than this from either joint centre (metres):
#: about a limb's diameter, within which the axis must cross the joint's
#: cross-section.
PRIOR_MISS_M = 0.08


@dataclass(frozen=True)
class Axis3D:
    """A 3D line: ``point + s * direction``; ``views`` are the cameras that defined it."""

    point: NDArray
    direction: NDArray
    views: tuple[str, ...]

    def project(self, x: NDArray) -> NDArray:
        """The point of the axis nearest ``x`` (3,)."""
        return self.point + ((x - self.point) @ self.direction) * self.direction


def fit_line_2d(points: NDArray) -> tuple[NDArray, float] | None:
    """Total-least-squares line through ``points`` (N, 2).

    Returns
    -------
    (l, rms) : ((3,) array, float) or None
        Homogeneous line ``l = (a, b, c)`` with ``a² + b² = 1`` and the RMS
        orthogonal residual; None for fewer than two distinct points.
    """
    p = np.asarray(points, float)
    p = p[np.all(np.isfinite(p), axis=1)]
    if p.shape[0] < 2:
        return None
    c = p.mean(axis=0)
    _, s, vt = np.linalg.svd(p - c, full_matrices=False)
    if s[0] == 0:
        return None
    n = vt[-1]
    rms = float(s[-1] / math.sqrt(p.shape[0])) if s.shape[0] > 1 else 0.0
    return np.array([n[0], n[1], -n @ c]), rms


def backproject_line(camera: Camera, line_n: NDArray) -> tuple[NDArray, float]:
    """The world plane ``n · X = d`` (unit n) through the camera centre and an image line."""
    n_cam = np.asarray(line_n, float)  # the plane through the optical centre: l · (x, y, 1) = 0
    n = camera.R.T @ n_cam
    n /= np.linalg.norm(n)
    return n, float(n @ camera.centre)


def intersect_planes(normals: NDArray, offsets: NDArray) -> tuple[NDArray, NDArray] | None:
    """Least-squares line common to planes ``normals[i] · X = offsets[i]``.

    Returns ``(point, direction)`` or None when the planes are too nearly
    parallel (:data:`MIN_PLANE_ANGLE_DEG`) to define a line.
    """
    N = np.asarray(normals, float)
    d = np.asarray(offsets, float)
    if N.shape[0] < 2:
        return None
    _, s, vt = np.linalg.svd(N, full_matrices=False)
    # s[1] is about sin(angle between the planes) for two unit normals
    if s.shape[0] < 3 and s[-1] < math.sin(math.radians(MIN_PLANE_ANGLE_DEG)):
        return None
    if s.shape[0] >= 2 and s[1] < math.sin(math.radians(MIN_PLANE_ANGLE_DEG)):
        return None
    direction = vt[2] if vt.shape[0] == 3 else np.cross(vt[0], vt[1])
    direction = direction / np.linalg.norm(direction)
    # the point on the line nearest the origin: solve N X = d with X ⟂ direction
    A = np.vstack([N, direction])
    b = np.concatenate([d, [0.0]])
    point, *_ = np.linalg.lstsq(A, b, rcond=None)
    return point, direction


def _plane_residual_deg(
    n: NDArray, d: float, point: NDArray, direction: NDArray, centre: NDArray
) -> float:
    """Angle at the camera between its plane and the axis' nearest point, degrees."""
    ang_dir = abs(float(n @ direction))  # sin of the angle between the axis and the plane
    q = point + ((centre - point) @ direction) * direction
    dist = abs(float(n @ q - d))
    depth = max(vnorm(q - centre), 1e-9)
    return math.degrees(max(math.asin(min(ang_dir, 1.0)), math.atan2(dist, depth)))


def segment_axis(
    cameras: Sequence[Camera],
    segments: Mapping[str, NDArray],
    prior: tuple[NDArray, NDArray] | None = None,
) -> Axis3D | None:
    """The 3D axis of a limb segment from its medial-line pieces in several views.

    Parameters
    ----------
    cameras : sequence of Camera
    segments : mapping of camera name to (N, 2) medial points (distorted pixels)
        Already trimmed to the segment's central part.
    prior : pair of (3,) arrays, optional
        The segment's two triangulated joint centres: an independent estimate
        of the axis (their chord) that rules out consistent subsets of views
        whose axis is far from it in direction or position.

    Returns
    -------
    Axis3D or None
        None with fewer than two usable, non-parallel views.  With three or
        more views the axis is that of the largest subset of views whose
        planes all lie within :data:`MAX_PLANE_RESIDUAL_DEG` of their common
        axis; among subsets of that size the most consistent one (smallest
        worst residual) near ``prior`` (within :data:`PRIOR_TOL_DEG` of its
        direction and :data:`PRIOR_MISS_M` of both centres), if any is.
        Dropping the worst view of the least-squares axis instead fails when
        one bad view pulls the axis towards itself: a good view then looks
        worst and goes (phantom motion frame 133: the forearm axis of cam1-3
        was 22 degrees off, that of cam0, 1, 3 0.6).  Two views whose planes
        nearly coincide make any third view look consistent, so residuals
        alone cannot tell cam0, 1, 3 from cam1, 2, 3 there; the chord between
        the joint centres can.  When no three views agree, the worst view is
        dropped until two are left.
    """
    planes: dict[str, tuple[NDArray, float]] = {}
    for cam in cameras:
        pts = segments.get(cam.name)
        if pts is None or len(pts) < MIN_POINTS:
            continue
        fit = fit_line_2d(cam.normalized(pts))
        if fit is None:
            continue
        planes[cam.name] = backproject_line(cam, fit[0])
    centres = {c.name: c.centre for c in cameras}
    for size in range(len(planes), 2, -1):
        fits = [
            fit
            for names in itertools.combinations(planes, size)
            if (fit := _subset_axis(planes, centres, names)) is not None
            and fit[0] <= MAX_PLANE_RESIDUAL_DEG
        ]
        if prior is not None:
            fits = [f for f in fits if _near(f[1], prior)] or fits
        if fits:
            return min(fits, key=lambda f: f[0])[1]
    names = tuple(planes)
    while len(names) >= 2:
        fit = _subset_axis(planes, centres, names)
        if fit is None:
            return None
        if len(names) == 2:
            return fit[1]
        names = tuple(n for n in names if n != fit[2])
    return None


def _near(axis: Axis3D, ends: tuple[NDArray, NDArray]) -> bool:
    """Whether ``axis`` runs along the chord between ``ends``.

    Within :data:`PRIOR_TOL_DEG` of its direction and :data:`PRIOR_MISS_M` of both ends.
    """
    a, b = (np.asarray(x, float) for x in ends)
    return _angle_deg(axis.direction, b - a) <= PRIOR_TOL_DEG and max(
        float(np.linalg.norm(axis.project(x) - x)) for x in (a, b)
    ) <= PRIOR_MISS_M


def _angle_deg(a: NDArray, b: NDArray) -> float:
    """Angle between two lines' directions (degrees, 0-90)."""
    c = abs(float(a @ b)) / max(float(np.linalg.norm(a) * np.linalg.norm(b)), 1e-12)
    return math.degrees(math.acos(min(c, 1.0)))


def _subset_axis(
    planes: Mapping[str, tuple[NDArray, float]],
    centres: Mapping[str, NDArray],
    names: Sequence[str],
) -> tuple[float, Axis3D, str] | None:
    """``(worst residual, axis, worst view)`` of the views ``names``, or None."""
    line = intersect_planes(
        np.array([planes[n][0] for n in names]), np.array([planes[n][1] for n in names])
    )
    if line is None:
        return None
    point, direction = line
    res = {n: _plane_residual_deg(*planes[n], point, direction, centres[n]) for n in names}
    name = max(res, key=res.get)
    return res[name], Axis3D(point, direction, tuple(names)), name


def split_medial(
    medial: NDArray,
    shoulder: NDArray | None,
    elbow: NDArray | None,
    wrist: NDArray | None,
    trim: float = TRIM_FRAC,
) -> tuple[NDArray | None, NDArray | None]:
    """Cut a view's medial polyline into its upper-arm and forearm parts.

    ``shoulder``, ``elbow``, ``wrist`` are the joints' image positions (or
    None: the medial line's ends stand in for the shoulder and wrist); each
    part is trimmed by ``trim`` of its length at both ends.
    """
    if medial.shape[0] < 2 * MIN_POINTS or elbow is None or not np.all(np.isfinite(elbow)):
        return None, None

    def nearest(x: NDArray | None, default: int) -> int:
        if x is None or not finite(x):
            return default
        return int(np.argmin(row_norms(medial - x, axis=1)))

    i_s = nearest(shoulder, 0)
    i_e = nearest(elbow, medial.shape[0] // 2)
    i_w = nearest(wrist, medial.shape[0] - 1)
    if i_s > i_w:  # medial line ordered from the wrist end
        i_s, i_w = i_w, i_s

    def part(a: int, b: int) -> NDArray | None:
        lo, hi = sorted((a, b))
        n = hi - lo
        cut = int(round(trim * n))
        seg = medial[lo + cut : hi - cut + 1]
        return seg if seg.shape[0] >= MIN_POINTS else None

    return part(i_s, i_e), part(i_e, i_w)


def closest_point_between(a: Axis3D, b: Axis3D) -> tuple[NDArray, float]:
    """Midpoint of the common perpendicular of two axes and the angle between them (degrees)."""
    u, v = a.direction, b.direction
    w0 = a.point - b.point
    uu, uv, vv = u @ u, u @ v, v @ v
    denom = uu * vv - uv * uv
    angle = math.degrees(math.acos(min(1.0, abs(float(uv)))))
    if denom < 1e-12:
        return 0.5 * (a.point + b.project(a.point)), angle
    s = (uv * (v @ w0) - vv * (u @ w0)) / denom
    t = (uu * (v @ w0) - uv * (u @ w0)) / denom
    return 0.5 * ((a.point + s * u) + (b.point + t * v)), angle
