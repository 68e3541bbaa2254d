"""The 3D stage of the reconstruction engine (thesis section 4.8, Fig. 4.21).

Input per frame: for each joint and camera, the two contour points of the
joint found by the 2D stage (distorted pixels, ``(2, 2)``) or None.  Output:
one cross-section :class:`~limbscope.core.anatomy.JointEllipse` per joint, or
None with a reason.

Steps:

1. joint centres: the midpoint of each view's two contour points (thesis
   eq. 4.7), triangulated over every view that saw the joint, views whose
   reprojection error exceeds ``outlier_px`` rejected;
2. cross-section planes through the centres with the normals of thesis
   eq. 4.8;
3. the original ellipse (OE) in each plane, by one of two methods:

   ``"thesis"``
       the perspective ellipse (PE) in the reference view, through its two
       contour points and tangent to the epipolar lines of the other views'
       points (Fig. 4.22); eight points of the PE back-projected as rays and
       intersected with the plane; an ellipse fitted to those points
       (Fig. 4.27).  Exact when every silhouette ray touches the planar
       cross-section itself.
   ``"multi"``
       every view's silhouette rays treated alike: the limb is locally a
       cylinder along the plane normal, so the plane through a silhouette ray
       and the normal is a tangent plane of the limb, and its trace on the
       cross-section plane (the ray projected orthogonally onto it) is a
       tangent line of the OE.  The OE is fitted to all 2V tangent lines
       (dual conic, then least squares in metres).  Exact for an elliptical
       cylinder wherever along the limb the contour points lie; uses the
       reference view no differently from the others.  The centre's
       position along the limb is the eq. 4.7 one less its perspective bias,
       predicted on the fitted cylinder.

   The PE construction is *not* exact for a cylinder: a silhouette ray
   touches the limb off the section plane, so its epipolar line cuts the
   reference view's image of the section (by up to 14 px of a 17 px
   ellipse in the synthetic tests) and the fit collapses (axes off by
   1-40 mm).  ``"multi"`` is the default for that reason; ``"thesis"``
   stays for comparison with the thesis.

4. a second pass re-derives the normals from the fitted ellipse centres
   (``passes``), then the diameter gate (thesis 4.8, last paragraph) rejects
   an ellipse whose major diameter differs from the previous accepted one of
   that joint by more than ``gate_rel``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from limbscope.core.anatomy import JOINTS, JointEllipse
from limbscope.core.camera import (
    Camera,
    Rig,
    epipolar_lines,
    fundamental_matrix,
    triangulate_normalized,
    triangulate_robust,
)
from limbscope.core.ellipse import (
    Ellipse2D,
    EllipseFit,
    fit_ellipse,
    fit_ellipse_to_tangents,
    fit_perspective_ellipse,
    tangent_residuals,
)
from limbscope.core.memo import Memo
from limbscope.core.vec import finite, row_norms
from limbscope.core.vec import norm as vnorm
from numpy.typing import NDArray

__all__ = [
    "DEFAULT_GATE_REL",
    "DEFAULT_OUTLIER_PX",
    "JointReconstruction",
    "JointPoints",
    "cross_section_normals",
    "diameter_gate",
    "joint_centres",
    "original_ellipse_known_shape",
    "original_ellipse_multi",
    "original_ellipse_thesis",
    "reconstruct_joints",
    "silhouette_points",
    "tangent_direction_condition",
]

#: Starting values only: the engine passes its own (EngineParams, scaled by resolution).
DEFAULT_GATE_REL = 0.3
DEFAULT_OUTLIER_PX = 5.0

#: ``points[joint][camera]``: (2, 2) distorted pixels of the joint's two contour points, or None.
JointPoints = Mapping[str, Mapping[str, "NDArray | None"]]
Method = Literal["thesis", "multi"]

_BIAS_TOL_M = 1e-6  # fixed-point tolerance of the midpoint bias correction (metres)
_PE_SAMPLES = 8  # thesis: eight points on the perspective ellipse (Fig. 4.27)


@dataclass(frozen=True)
class JointReconstruction:
    """Result of :func:`reconstruct_joints` for one frame.

    Attributes
    ----------
    ellipses : dict[str, JointEllipse | None]
        Per joint of ``JOINTS``; None where not estimated.
    reasons : dict[str, str]
        Per joint: empty when estimated, else why not.
    centres : dict[str, (3,) array]
        Triangulated midpoint centres (eq. 4.7); NaN where unknown.
    views : dict[str, tuple[str, ...]]
        Cameras whose points were used for the joint.
    rejected : dict[str, tuple[str, ...]]
        Cameras that saw the joint but were rejected as outliers.
    shape_condition : dict[str, float]
        ``"multi"`` only: :func:`tangent_direction_condition` of the joint's
        tangent lines (above ~10 the axes and major direction are poorly
        determined by this rig from this pose; the centre is not affected).
        NaN for ``"thesis"`` or when not estimated.
    """

    ellipses: dict[str, JointEllipse | None]
    reasons: dict[str, str]
    centres: dict[str, NDArray] = field(default_factory=dict)
    views: dict[str, tuple[str, ...]] = field(default_factory=dict)
    rejected: dict[str, tuple[str, ...]] = field(default_factory=dict)
    shape_condition: dict[str, float] = field(default_factory=dict)


# ------------------------------------------------------------------ centres
def _valid_points(p: object) -> NDArray | None:
    if p is None:
        return None
    arr = np.asarray(p, dtype=np.float64)
    if arr.shape != (2, 2):
        raise ValueError(f"joint contour points must have shape (2, 2), got {arr.shape}")
    return arr if finite(arr) else None


def joint_centres(
    rig: Rig,
    points: JointPoints,
    outlier_px: float = DEFAULT_OUTLIER_PX,
    joints: Sequence[str] = JOINTS,
) -> tuple[NDArray, NDArray, NDArray]:
    """Triangulate the joint centres from the contour-point midpoints (thesis eq. 4.7).

    The midpoint is taken in undistorted normalized coordinates and mapped
    back to pixels, then all joints are triangulated in one batch over every
    camera that saw them (:func:`triangulate_robust`).

    Returns
    -------
    X : (J, 3) array
        Centres; NaN where fewer than two views saw the joint.
    err_px : (V, J) array
        Reprojection error per view.
    used : (V, J) bool
        Views kept after outlier rejection.
    """
    cams = rig.cameras
    V, J = len(cams), len(joints)
    valid = [[_valid_points(points.get(joint, {}).get(cam.name)) for cam in cams]
             for joint in joints]
    X, err, used = np.full((J, 3), np.nan), np.full((V, J), np.nan), np.zeros((V, J), bool)
    # each joint is triangulated on its own (views rejected per point), so a joint whose
    # points did not change since an earlier call (the fusion's passes) is not solved again
    cam_ids = tuple(id(c) for c in cams)
    keys, todo = [], []
    for j, per_cam in enumerate(valid):
        key = (cam_ids, float(outlier_px),
               tuple(None if p is None else p.tobytes() for p in per_cam))
        keys.append(key)
        hit = _CENTRE_MEMO.get(key)
        if hit is None:
            todo.append(j)
        else:
            X[j], err[:, j], used[:, j] = hit
    if not todo:
        return X, err, used
    mids = np.full((V, len(todo), 2), np.nan)
    for v, cam in enumerate(cams):  # one undistortion per camera for all its joints
        seen = [(k, p) for k, j in enumerate(todo) if (p := valid[j][v]) is not None]
        if seen:
            xn = cam.normalized(np.concatenate([p for _, p in seen])).reshape(-1, 2, 2)
            mids[v, [k for k, _ in seen]] = cam.distort_normalized(xn.mean(axis=1))  # eq. 4.7
    Xt, et, ut = triangulate_robust(cams, mids, outlier_px)
    for k, j in enumerate(todo):
        X[j], err[:, j], used[:, j] = Xt[k], et[:, k], ut[:, k]
        _CENTRE_MEMO.put(keys[j], (Xt[k].copy(), et[:, k].copy(), ut[:, k].copy()), cams)
    return X, err, used


#: Recent joint centres by the exact contour points of every view (see
#: :func:`joint_centres`); the cameras stay alive so their ids stay theirs.
_CENTRE_MEMO = Memo(32)


def cross_section_normals(centres: Mapping[str, NDArray]) -> dict[str, NDArray | None]:
    """Unit normals of the joint cross-section planes (thesis eq. 4.8).

    ``V_WR = C_EL - C_WR``, ``V_EL = C_SH - C_WR``, ``V_SH = C_EL - C_SH``;
    None where a needed centre is unknown or the two coincide.
    """
    sh, el, wr = (
        np.asarray(centres.get(j, np.full(3, np.nan)), dtype=np.float64)
        for j in ("shoulder", "elbow", "wrist")
    )
    raw = {"wrist": el - wr, "elbow": sh - wr, "shoulder": el - sh}  # thesis eq. 4.8
    out: dict[str, NDArray | None] = {}
    for joint, v in raw.items():
        n = vnorm(v)
        out[joint] = v / n if np.isfinite(n) and n > 1e-6 else None
    return out


def _cross(a: NDArray, b: NDArray) -> NDArray:
    """Cross product of two 3-vectors (``np.cross`` costs ~10x more on single vectors)."""
    a0, a1, a2 = a.tolist()
    b0, b1, b2 = b.tolist()
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def _plane_basis(normal: NDArray) -> NDArray:
    """(2, 3) orthonormal in-plane axes ``e1, e2`` with ``e1 x e2 = normal``."""
    n0, n1, n2 = np.asarray(normal, dtype=np.float64).tolist()
    if abs(n2) < 0.9:  # e1 = z x n
        e1 = np.array([-n1, n0, 0.0])
    else:  # e1 = x x n
        e1 = np.array([0.0, -n2, n1])
    e1 /= math.sqrt(float(e1 @ e1))
    return np.stack([e1, _cross(np.asarray(normal, dtype=np.float64), e1)])


def _to_joint_ellipse(e: Ellipse2D, centre: NDArray, normal: NDArray) -> JointEllipse:
    basis = _plane_basis(normal)
    major = np.cos(e.phi) * basis[0] + np.sin(e.phi) * basis[1]
    return JointEllipse(centre + e.centre @ basis, normal.copy(), major, e.a, e.b)


# ------------------------------------------------------------- thesis method
def original_ellipse_thesis(
    ref: Camera,
    others: Sequence[Camera],
    ref_points: NDArray,
    other_points: Sequence[NDArray],
    centre: NDArray,
    normal: NDArray,
) -> tuple[JointEllipse | None, str]:
    """Original ellipse from the reference view's perspective ellipse (thesis 4.8).

    Parameters
    ----------
    ref : Camera
        The perspective-ellipse view.
    others : sequence of Camera
        Views whose contour points give epipolar tangent lines in ``ref``.
    ref_points : (2, 2) array
        ``P0, P0'`` in distorted pixels of ``ref``.
    other_points : sequence of (2, 2) arrays
        Contour points of each of ``others``.
    centre, normal : (3,) arrays
        The cross-section plane (eq. 4.7 centre, eq. 4.8 normal).

    Returns
    -------
    (JointEllipse or None, reason)
    """
    p0 = ref.undistort_pixels(ref_points)
    lines = [
        epipolar_lines(fundamental_matrix(cam, ref), cam.undistort_pixels(p))
        for cam, p in zip(others, other_points, strict=True)
    ]
    lines_arr = np.vstack(lines) if lines else np.empty((0, 3))
    c_img = ref.undistort_pixels(ref.project(centre[None]))[0]
    half = float(np.linalg.norm(p0[1] - p0[0])) / 2
    init = None
    if np.all(np.isfinite(c_img)) and half > 0:
        d = p0[1] - p0[0]
        init = Ellipse2D(c_img, half, 0.6 * half, float(np.arctan2(d[1], d[0])))
    pe = fit_perspective_ellipse(p0, lines_arr, init=init)
    if pe.ellipse is None:
        return None, f"perspective ellipse in {ref.name}: {pe.reason}"
    # eight PE points -> rays -> cross-section plane (Fig. 4.27)
    origin, dirs = ref.rays(pe.ellipse.points(_PE_SAMPLES), distorted=False)
    hits = _intersect_plane(origin, dirs, centre, normal)
    if hits is None:
        return None, f"rays of the perspective ellipse in {ref.name} miss the cross-section plane"
    fit = fit_ellipse((hits - centre) @ _plane_basis(normal).T)
    if fit.ellipse is None:
        return None, f"original ellipse: {fit.reason}"
    return _to_joint_ellipse(fit.ellipse, centre, normal), ""


def _intersect_plane(
    origin: NDArray, dirs: NDArray, point: NDArray, normal: NDArray
) -> NDArray | None:
    """(N, 3) intersections of rays with a plane, or None if any ray is parallel or behind."""
    denom = dirs @ normal
    if np.any(np.abs(denom) < 1e-9):
        return None
    s = ((point - origin) @ normal) / denom
    if np.any(s <= 0):
        return None
    return origin + s[:, None] * dirs


# -------------------------------------------------------------- multi method
def _tangent_lines_in_plane(
    cams: Sequence[Camera], pts: Sequence[NDArray], centre: NDArray, normal: NDArray
) -> tuple[NDArray, NDArray]:
    """Silhouette rays projected orthogonally onto the plane.

    Returns
    -------
    lines : (L, 3) array
        ``(a, b, c)`` with unit normals, in the plane coordinates of
        :func:`_plane_basis` about ``centre``.  Rays within ~3 degrees of the
        normal (looking along the limb) constrain nothing and are skipped.
    rays : (L, 7) array
        Per line, the ray origin and direction relative to the plane,
        ``(q_1, q_2, o_n, u_1, u_2, d_n)`` (in-plane and normal components),
        and the view's pixels per metre at ``centre``.
    """
    if not cams:
        return np.empty((0, 3)), np.empty((0, 7))
    o, d, f = _stacked_rays(cams, pts)
    basis = _plane_basis(normal)
    d_n = d @ normal
    dp = d - d_n[:, None] * normal  # in-plane component of the ray direction
    keep = row_norms(dp, axis=1) >= 0.05  # a ray nearly along the limb: no constraint
    o, d_n, dp, f = o[keep], d_n[keep], dp[keep], f[keep]
    rel = o - centre
    q = rel @ basis.T  # ray origin projected into plane coordinates
    u = dp @ basis.T
    nrm = np.column_stack([-u[:, 1], u[:, 0]]) / row_norms(u, axis=1)[:, None]
    lines = np.column_stack([nrm, -np.sum(nrm * q, axis=1)])
    px_per_m = f / row_norms(rel, axis=1)
    rays = np.column_stack([q, rel @ normal, u, d_n, px_per_m])
    return lines, rays


#: Silhouette rays of recent contour points by camera and exact pixels: the fusion
#: fits a joint's plane several times a frame (passes, re-measured points, palm
#: sections share none), always from the same rays.
_RAYS_MEMO = Memo(64)


#: The stacked rays of recent (views, contour points) sets: a joint's plane is fitted
#: from the same views and points with two or three normals a frame (passes).
_STACKED_MEMO = Memo(32)


def _stacked_rays(
    cams: Sequence[Camera], pts: Sequence[NDArray]
) -> tuple[NDArray, NDArray, NDArray]:
    """Origins ``(L, 3)``, directions ``(L, 3)`` and focal lengths ``(L,)`` of all views' rays.

    Read-only arrays, remembered by the exact cameras and points.
    """
    arrs = [np.ascontiguousarray(p, dtype=np.float64) for p in pts]
    key = (tuple(id(c) for c in cams), tuple(a.shape for a in arrs),
           b"".join(a.tobytes() for a in arrs))
    hit = _STACKED_MEMO.get(key)
    if hit is not None:
        return hit
    origins, dirs, focal = [], [], []
    for cam, p in zip(cams, arrs, strict=True):
        o, d = _rays(cam, p)
        origins.append(np.broadcast_to(o, d.shape))
        dirs.append(d)
        focal.append(np.full(len(d), 0.5 * (cam.K[0, 0] + cam.K[1, 1])))
    out = (np.vstack(origins), np.vstack(dirs), np.concatenate(focal))
    for a in out:
        a.setflags(write=False)
    return _STACKED_MEMO.put(key, out, owners=tuple(cams))


def _rays(cam: Camera, p: NDArray) -> tuple[NDArray, NDArray]:
    """``cam.rays(p)``, remembered (read-only arrays: callers copy before changing them)."""
    arr = np.ascontiguousarray(p, dtype=np.float64)
    key = (id(cam), arr.shape, arr.tobytes())
    hit = _RAYS_MEMO.get(key)
    if hit is not None:
        return hit
    o, d = cam.rays(arr)
    o.setflags(write=False)
    d.setflags(write=False)
    return _RAYS_MEMO.put(key, (o, d), owners=cam)


def tangent_direction_condition(lines: NDArray) -> float:
    """Condition number of the cross-section's shape given tangent-line directions.

    A tangent line with unit normal ``n`` measures the support function
    ``sqrt(n^T M n)`` of the ellipse's shape matrix ``M``, linear in
    ``(M11, M12, M22)`` with the row ``(cos^2, 2 sin cos, sin^2)`` of the normal's
    angle.  This returns that design's condition number: about 1.4 for
    directions 60 degrees apart, 16 for directions spanning only 40 degrees,
    infinite for two directions (e.g. two facing cameras) - the shape is then
    undetermined along one axis even though the centre is fine.
    """
    th = np.arctan2(lines[:, 1], lines[:, 0])
    A = np.column_stack([np.cos(th) ** 2, 2 * np.sin(th) * np.cos(th), np.sin(th) ** 2])
    sv = np.linalg.svd(A, compute_uv=False)
    return float(sv[0] / sv[-1]) if len(sv) == 3 and sv[-1] > 0 else float("inf")


def original_ellipse_multi(
    cams: Sequence[Camera],
    pts: Sequence[NDArray],
    centre: NDArray,
    normal: NDArray,
    robust_px: float | None = None,
    *,
    bias: bool = True,
) -> tuple[JointEllipse | None, str, float]:
    """Original ellipse tangent to every view's silhouette planes (the ``"multi"`` method).

    Each silhouette ray and the plane normal span a tangent plane of the limb
    (locally a cylinder along the normal); its trace on the cross-section
    plane, the ray projected orthogonally onto it, is a tangent line of the
    section.  The ellipse is fitted to all those lines (in metres).

    Parameters
    ----------
    cams : sequence of Camera
        Views that saw the joint (at least three for five tangent lines).
    pts : sequence of (2, 2) arrays
        Their contour points, distorted pixels.
    centre : (3,) array
        The eq. 4.7 centre (triangulated contour-point midpoints of ``cams``).
    normal : (3,) array
        The cross-section plane's normal (eq. 4.8).
    robust_px : float, optional
        Scale of a soft-L1 loss on the tangency residuals, in pixels of each
        line's view (residuals are weighted by ``f / distance``); None for
        plain least squares.
    bias : bool
        Correct the centre for the midpoints' perspective bias along the
        normal; without it the centre stays in the plane through ``centre``
        (callers that use only the axes and semi-axes, which the correction
        keeps, skip its cost).

    Returns
    -------
    ellipse : JointEllipse or None
        Centre = ``centre`` moved within the plane to the fitted centre and
        (with ``bias``) along the normal by minus the midpoints' predicted
        bias (see :func:`_midpoint_bias`).
    reason : str
        Empty on success.
    condition : float
        :func:`tangent_direction_condition` of the lines (shape reliability).
    """
    key = (*_memo_key(cams, pts, centre, normal, robust_px), bias)
    hit = _MULTI_MEMO.get(key)
    if hit is not None:
        return hit
    out = _original_ellipse_multi(cams, pts, centre, normal, robust_px, correct_bias=bias)
    return _MULTI_MEMO.put(key, out, owners=tuple(cams))


#: Results of recent :func:`original_ellipse_multi` calls by their exact inputs.  The
#: fusion reconstructs a frame more than once (first pass, re-measured points, second
#: pass); a joint whose points and plane did not change is not fitted again.
_MULTI_MEMO = Memo(32)


def _memo_key(cams, pts, centre, normal, robust_px) -> tuple:
    return (
        tuple(id(c) for c in cams),
        b"".join(np.ascontiguousarray(p, dtype=np.float64).tobytes() for p in pts),
        np.ascontiguousarray(centre, dtype=np.float64).tobytes(),
        np.ascontiguousarray(normal, dtype=np.float64).tobytes(),
        robust_px,
    )


def _original_ellipse_multi(
    cams: Sequence[Camera],
    pts: Sequence[NDArray],
    centre: NDArray,
    normal: NDArray,
    robust_px: float | None,
    correct_bias: bool = True,
) -> tuple[JointEllipse | None, str, float]:
    lines, rays = _tangent_lines_in_plane(cams, pts, centre, normal)
    if len(lines) < 5:
        return (
            None,
            (f"{len(lines)} silhouette tangent lines from {len(cams)} views, need >= 5 (3 views)"),
            float("inf"),
        )
    cond = tangent_direction_condition(lines)
    fit = _fit_tangents(lines, rays[:, 6], robust_px)
    if fit.ellipse is None:
        return None, f"original ellipse: {fit.reason} (shape condition {cond:.0f})", cond
    first = _to_joint_ellipse(fit.ellipse, centre, normal)
    est, last = first, 0.0
    if not correct_bias:  # built as the corrected one is (major normalised again), in the plane
        return JointEllipse(first.centre, normal, first.major, first.a, first.b), "", cond
    for _ in range(3):  # fixed point: the bias of the section where it really is
        bias = _midpoint_bias(cams, est)
        if not np.isfinite(bias):
            break
        est = JointEllipse(first.centre - bias * normal, normal, first.major, first.a, first.b)
        if abs(bias - last) < _BIAS_TOL_M:
            break  # converged (it contracts by ~1e-3 per step: the next one moves < 1e-9 m)
        last = bias
    return est, "", cond


def original_ellipse_known_shape(
    cams: Sequence[Camera],
    pts: Sequence[NDArray],
    centre: NDArray,
    normal: NDArray,
    a: float,
    b: float,
    max_residual_px: float,
) -> tuple[JointEllipse | None, str]:
    """Orientation of a cross-section whose semi-axes are known (beyond the thesis).

    A limb's cross-section keeps its size: only its orientation turns with
    the bones.  With ``a`` and ``b`` known from earlier frames, the tangent
    lines of even two views (two directions, where the free five-parameter
    fit of :func:`original_ellipse_multi` is undetermined) fix the major-axis
    angle: each line's distance from the centre must equal the ellipse's
    support ``sqrt(a² (n·u)² + b² (n·v)²)``.  The angle is found on a 0.5°
    grid and refined by a parabola through the best grid cell.

    Returns
    -------
    ellipse : JointEllipse or None
        Centred on ``centre``; None with a reason when the residual of the best
        angle exceeds ``max_residual_px`` (RMS, in each line's view pixels) —
        the known shape does not fit this frame.
    reason : str
    """
    lines, rays = _tangent_lines_in_plane(cams, pts, centre, normal)
    if len(lines) < 3:
        return None, f"{len(lines)} silhouette tangent lines, need >= 3 with a known shape"
    n, c, px = lines[:, :2], np.abs(lines[:, 2]), rays[:, 6]
    phi = np.deg2rad(np.arange(0.0, 180.0, 0.5))
    u = np.stack([np.cos(phi), np.sin(phi)], axis=1)                     # (K, 2)
    nu, nv = n @ u.T, n @ np.stack([-u[:, 1], u[:, 0]], axis=1).T        # (L, K)
    support = np.sqrt((a * nu) ** 2 + (b * nv) ** 2)
    cost = np.mean(((support - c[:, None]) * px[:, None]) ** 2, axis=0)  # px²
    k = int(np.argmin(cost))
    c0, c1, c2 = cost[k - 1], cost[k], cost[(k + 1) % len(cost)]
    curv = c0 - 2 * c1 + c2
    step = 0.5 * (c0 - c2) / curv if curv > 0 else 0.0
    best = phi[k] + np.clip(step, -1, 1) * np.deg2rad(0.5)
    rms = float(np.sqrt(c1))
    if rms > max_residual_px:
        return None, f"known shape does not fit: RMS {rms:.1f} px > {max_residual_px:.1f} px"
    e = Ellipse2D([0.0, 0.0], a, b, float(np.arctan2(np.sin(2 * best), np.cos(2 * best)) / 2))
    return _to_joint_ellipse(e, centre, normal), ""


def _fit_tangents(lines: NDArray, px_per_m: NDArray, robust_px: float | None) -> EllipseFit:
    """In-plane ellipse from tangent lines; with ``robust_px``, outlier lines removed.

    Robust variant: a soft-L1 fit with residuals in pixels of each line's
    view, then the line whose residual exceeds ``5 * robust_px`` most is
    dropped and the rest refitted by least squares, while at least six lines
    (one spare constraint) remain.
    """
    r0 = float(np.median(np.abs(lines[:, 2])))
    init = Ellipse2D([0.0, 0.0], r0, r0, 0.0)
    if robust_px is None:
        return fit_ellipse_to_tangents(lines, init=init)
    fit = fit_ellipse_to_tangents(lines, init=init, weights=px_per_m, loss="soft_l1",
                                  f_scale=robust_px)
    keep = np.ones(len(lines), dtype=bool)
    while fit.ellipse is not None and keep.sum() > 6:
        r_px = np.where(keep, np.abs(tangent_residuals(fit.ellipse, lines)) * px_per_m, 0.0)
        worst = int(np.argmax(r_px))
        if r_px[worst] <= 5 * robust_px:
            break
        keep[worst] = False
        fit = fit_ellipse_to_tangents(lines[keep], init=fit.ellipse, weights=px_per_m[keep])
    return fit


def silhouette_points(e: JointEllipse, apex: NDArray) -> NDArray | None:
    """Points of ``e`` where a cylinder along its normal has a tangent plane through ``apex``.

    They are the tangent points of the ellipse from ``apex`` projected on its
    plane: the contour points a camera at ``apex`` sees of an elliptical
    cylinder, at the section.

    Returns
    -------
    (2, 3) array or None
        None when ``apex`` lies inside the cylinder.
    """
    u, v = e.major, _cross(e.normal, e.major)
    o = np.array([(apex - e.centre) @ u / e.a, (apex - e.centre) @ v / e.b])
    r = vnorm(o)
    if r <= 1.0:
        return None
    t = np.arctan2(o[1], o[0]) + np.array([1.0, -1.0]) * np.arccos(1.0 / r)
    return e.centre + np.outer(e.a * np.cos(t), u) + np.outer(e.b * np.sin(t), v)


def _midpoint_bias(cams: Sequence[Camera], e: JointEllipse) -> float:
    """Axial offset that eq. 4.7 midpoints triangulate to for a cylinder ``e`` (m, along n).

    Under perspective a view's two silhouette points are not symmetric about
    the axis (the chord of contact of a circle of radius r seen from distance
    D lies r^2/D towards the camera); their midpoints triangulate off the
    section along the axis (about 1 mm for a shoulder at 1.5-2 m).  Simulating
    the same views on the fitted cylinder predicts that offset, which is then
    removed; the axial position keeps the midpoints' noise behaviour.

    All views at once: :func:`silhouette_points` per view, the midpoint in
    undistorted normalized coordinates (what :func:`joint_centres` takes, so
    the lens distortion cancels), the N-view DLT of
    :func:`~limbscope.core.camera.triangulate_normalized`.
    """
    u, v = e.major, _cross(e.normal, e.major)
    centres, Rs, ts = _pose_stacks(cams)
    apex = centres - e.centre  # (V, 3)
    o = np.column_stack([apex @ u / e.a, apex @ v / e.b])
    r = np.hypot(o[:, 0], o[:, 1])
    if np.any(r <= 1.0):
        return float("nan")  # a camera inside the cylinder
    t = np.arctan2(o[:, 1], o[:, 0])[:, None] + np.array([1.0, -1.0]) * np.arccos(1.0 / r)[:, None]
    q = e.centre + (e.a * np.cos(t))[..., None] * u + (e.b * np.sin(t))[..., None] * v  # (V, 2, 3)
    Xc = np.einsum("vij,vkj->vki", Rs, q) + ts[:, None, :]  # (V, 2, 3) in each camera's frame
    use = np.all(Xc[..., 2] > 0.0, axis=1)  # both points in front of the camera
    if use.sum() < 2:
        return float("nan")
    xn = np.mean(Xc[use, :, :2] / Xc[use, :, 2:3], axis=1)  # (V, 2) midpoints, eq. 4.7
    X = triangulate_normalized([c for c, u in zip(cams, use, strict=True) if u], xn[:, None, :])
    return float((X[0] - e.centre) @ e.normal)


#: Camera centres, rotations and translations stacked per camera tuple (read-only):
#: :func:`_midpoint_bias` runs a dozen times a frame with the same few view subsets.
_POSE_MEMO = Memo(64)


def _pose_stacks(cams: Sequence[Camera]) -> tuple[NDArray, NDArray, NDArray]:
    """``(V, 3)`` centres, ``(V, 3, 3)`` rotations and ``(V, 3)`` translations of ``cams``."""
    key = tuple(id(c) for c in cams)
    hit = _POSE_MEMO.get(key)
    if hit is not None:
        return hit
    out = (np.array([cam.centre for cam in cams]), np.stack([cam.R for cam in cams]),
           np.stack([cam.t for cam in cams]))
    for a in out:
        a.setflags(write=False)
    return _POSE_MEMO.put(key, out, owners=tuple(cams))


# --------------------------------------------------------------------- gate
def diameter_gate(
    new: JointEllipse, previous: JointEllipse | None, gate_rel: float = DEFAULT_GATE_REL
) -> str:
    """Thesis 4.8: refuse a major diameter too different from the last accepted one.

    Returns
    -------
    str
        Empty when accepted, else the reason.
    """
    if previous is None:
        return ""
    change = (new.a - previous.a) / previous.a
    if abs(change) > gate_rel:
        return (
            f"major diameter {200 * new.a:.1f} cm vs {200 * previous.a:.1f} cm previously "
            f"({100 * change:+.0f}%, gate {100 * gate_rel:.0f}%)"
        )
    return ""


# ------------------------------------------------------------------- driver
def reconstruct_joints(
    rig: Rig,
    points: JointPoints,
    previous: Mapping[str, JointEllipse] | None = None,
    *,
    reference: str | None = None,
    method: Method = "multi",
    gate_rel: float = DEFAULT_GATE_REL,
    outlier_px: float = DEFAULT_OUTLIER_PX,
    passes: int = 2,
    robust: bool = True,
) -> JointReconstruction:
    """Reconstruct the shoulder, elbow and wrist cross-section ellipses of one frame.

    Parameters
    ----------
    rig : Rig
        Calibrated cameras with extrinsics.
    points : dict[joint, dict[camera, (2, 2) array | None]]
        The 2D stage's contour points (distorted pixels).
    previous : dict[joint, JointEllipse], optional
        Last accepted ellipse per joint, for the diameter gate.
    reference : str, optional
        PE view for ``"thesis"`` (default: the rig's reference camera).
    method : {"thesis", "multi"}
        See the module docstring.
    gate_rel : float
        Largest accepted relative change of the major diameter.
    outlier_px : float
        Reprojection error above which a view is rejected for a joint.
    passes : int
        1 = thesis (normals from the triangulated midpoints); 2 = normals
        re-derived from the first pass's ellipse centres.
    robust : bool
        ``"multi"``: soft-L1 tangent fit with scale ``outlier_px / 10`` pixels
        and removal of lines off by more than ``outlier_px / 2`` (a single
        contour point a few pixels off, whose midpoint still passes the
        outlier test, otherwise skews the section).

    Returns
    -------
    JointReconstruction
    """
    if method not in ("thesis", "multi"):
        raise ValueError(
            f"Invalid value for the 'method' parameter. Allowed values are "
            f"'thesis', 'multi', but got {method!r} instead."
        )
    ref = rig.reference if reference is None else reference
    if ref not in rig:
        raise ValueError(f"reference camera {ref!r} is not in the rig ({', '.join(rig.names)})")
    X, _, used = joint_centres(rig, points, outlier_px)
    views = {
        j: tuple(rig.names[v] for v in np.flatnonzero(used[:, i])) for i, j in enumerate(JOINTS)
    }
    rejected = {
        j: tuple(
            n
            for n in rig.names
            if n not in views[j] and _valid_points(points.get(j, {}).get(n)) is not None
        )
        for j in JOINTS
    }
    centres = {j: X[i] for i, j in enumerate(JOINTS)}
    ellipses: dict[str, JointEllipse | None] = {}
    reasons: dict[str, str] = {}
    cond: dict[str, float] = {}
    normal_points = dict(centres)  # centres the eq. 4.8 normals are taken from
    for _ in range(max(1, passes)):
        normals = cross_section_normals(normal_points)
        for j in JOINTS:
            ellipses[j], reasons[j], cond[j] = _one_joint(
                rig, points, j, views[j], centres[j], normals[j], method, ref,
                outlier_px / 10 if robust else None,
            )  # the plane through the eq. 4.7 centre; only its normal is re-derived
        normal_points = {
            j: (ellipses[j].centre if ellipses[j] is not None else centres[j]) for j in JOINTS
        }
    for j in JOINTS:
        e = ellipses[j]
        if e is not None and previous is not None:
            why = diameter_gate(e, previous.get(j), gate_rel)
            if why:
                ellipses[j], reasons[j] = None, why
    return JointReconstruction(ellipses, reasons, centres, views, rejected, cond)


def _one_joint(
    rig: Rig,
    points: JointPoints,
    joint: str,
    views: tuple[str, ...],
    centre: NDArray,
    normal: NDArray | None,
    method: Method,
    ref: str,
    robust_px: float | None = None,
) -> tuple[JointEllipse | None, str, float]:
    nan = float("nan")
    if not finite(centre):
        seen = sum(_valid_points(p) is not None for p in points.get(joint, {}).values())
        return None, f"centre not triangulated: seen by {seen} view(s), need 2", nan
    if normal is None:
        return (
            None,
            ("no cross-section normal (eq. 4.8): a neighbouring joint centre is unknown"),
            nan,
        )
    pts = {n: _valid_points(points[joint][n]) for n in views}
    if method == "multi":
        return original_ellipse_multi(
            [rig[n] for n in views], [pts[n] for n in views], centre, normal, robust_px
        )
    if ref not in views:
        return None, f"reference camera {ref} did not see the joint (or was rejected)", nan
    others = [n for n in views if n != ref]
    e, why = original_ellipse_thesis(
        rig[ref], [rig[n] for n in others], pts[ref], [pts[n] for n in others], centre, normal
    )
    return e, why, nan
