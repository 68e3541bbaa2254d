"""Bundle adjustment over camera poses and scene points (``scipy.optimize.least_squares``).

Two kinds of scene are supported, sharing the camera parametrisation:

* free points (the LED wand): every wand end of every frame set is a free 3D
  point; a residual per frame set ties the two ends' distance to the known
  wand length, which fixes the scale;
* rigid boards: every frame's board pose (rotation vector, translation) is a
  parameter and the board's corners are known in its own frame, which fixes
  the scale by itself.

The reference camera is held at ``R = I, t = 0`` (the gauge); every other
camera has a rotation vector and a translation, and optionally its focal
lengths and principal point (``refine_intrinsics``).  Residuals are
reprojection errors in pixels through OpenCV's five-coefficient distortion
model (FORMATS.md section 2), with a soft-L1 loss in a first pass; the Jacobian is estimated by
finite differences over a sparsity pattern (``jac_sparsity``), so the cost
stays linear in the number of observations.  A second pass drops
observations far from the first solution.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from limbscope.core.camera import Camera
from limbscope.core.errors import CalibrationError
from numpy.typing import NDArray
from scipy.optimize import least_squares
from scipy.sparse import lil_matrix

log = logging.getLogger(__name__)


def rodrigues(rvec: NDArray) -> NDArray:
    """Rotation matrices from rotation vectors, vectorised.

    Parameters
    ----------
    rvec : (..., 3) array

    Returns
    -------
    (..., 3, 3) array
    """
    rvec = np.asarray(rvec, dtype=float)
    theta = np.linalg.norm(rvec, axis=-1, keepdims=True)
    small = theta < 1e-12
    k = np.where(small, 0.0, rvec / np.where(small, 1.0, theta))
    kx, ky, kz = k[..., 0], k[..., 1], k[..., 2]
    zero = np.zeros_like(kx)
    Kx = np.stack([np.stack([zero, -kz, ky], -1), np.stack([kz, zero, -kx], -1),
                   np.stack([-ky, kx, zero], -1)], -2)
    th = theta[..., None]
    eye = np.broadcast_to(np.eye(3), Kx.shape)
    return eye + np.sin(th) * Kx + (1 - np.cos(th)) * (Kx @ Kx)


def rotation_vector(R: NDArray) -> NDArray:
    """Rotation vector of a rotation matrix (``cv2.Rodrigues`` inverse), ``(3,)``."""
    import cv2

    return cv2.Rodrigues(np.asarray(R, dtype=float))[0].ravel()


def project_points(Xc: NDArray, f: NDArray, c: NDArray, dist: NDArray) -> NDArray:
    """OpenCV pinhole + ``k1 k2 p1 p2 k3`` projection of camera-frame points.

    Parameters
    ----------
    Xc : (N, 3) points in the camera frame
    f, c : (N, 2) focal lengths and principal points per point
    dist : (N, 5) distortion per point

    Returns
    -------
    (N, 2) pixels
    """
    z = Xc[:, 2:3]
    z = np.where(np.abs(z) < 1e-9, 1e-9, z)
    xy = Xc[:, :2] / z
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    k1, k2, p1, p2, k3 = dist.T
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([xd, yd], axis=1) * f + c


@dataclass(frozen=True)
class Observations:
    """2D observations of scene points.

    Attributes
    ----------
    cam : (M,) int
        Camera index of each observation.
    point : (M,) int
        Scene point (free points) or board frame (boards) index.
    xy : (M, 2) float
        Pixels.
    corner : (M,) int
        Board corner index (boards only; -1 for free points).
    """

    cam: NDArray
    point: NDArray
    xy: NDArray
    corner: NDArray

    @staticmethod
    def from_array(x: NDArray) -> Observations:
        """From a ``(C, N, 2)`` array, NaN = not seen."""
        x = np.asarray(x, dtype=float)
        seen = np.isfinite(x).all(axis=2)
        cam, point = np.nonzero(seen)
        return Observations(cam, point, x[cam, point], np.full(len(cam), -1))

    def subset(self, keep: NDArray) -> Observations:
        """Only the observations where ``keep`` is True."""
        return Observations(self.cam[keep], self.point[keep], self.xy[keep], self.corner[keep])


@dataclass(frozen=True)
class BundleResult:
    """Outcome of :func:`bundle_adjust`.

    Attributes
    ----------
    cameras : list of Camera
        With R, t (reference at the origin) and possibly refined K.
    points : (P, 3) array
        Free points (wand) or, for boards, ``(F, 6)`` board poses (rvec, t).
    errors : (M,) array
        Reprojection error of each kept observation, pixels.
    observations : Observations
        The observations kept after outlier removal.
    rms_per_camera : dict of str to float
    dropped : int
        Observations dropped as outliers.
    """

    cameras: list[Camera]
    points: NDArray
    errors: NDArray
    observations: Observations
    rms_per_camera: dict[str, float]
    dropped: int


class _Problem:
    """Parameter packing and residuals for one bundle adjustment."""

    def __init__(self, cams: list[Camera], ref: int, obs: Observations, n_points: int,
                 board: NDArray | None, wand_pairs: NDArray | None, wand_length: float,
                 wand_weight: float, refine_intrinsics: bool) -> None:
        self.cams, self.ref, self.obs, self.n_points = cams, ref, obs, n_points
        self.board, self.wand_pairs = board, wand_pairs
        self.wand_length, self.wand_weight = wand_length, wand_weight
        self.refine = refine_intrinsics
        self.n_cam = len(cams)
        self.others = [i for i in range(self.n_cam) if i != ref]
        self.pose_col = {c: 6 * k for k, c in enumerate(self.others)}
        self.intr_col = 6 * len(self.others)
        self.pt_col = self.intr_col + (4 * self.n_cam if refine_intrinsics else 0)
        self.pt_dim = 6 if board is not None else 3
        self.dist = np.array([c.dist for c in cams])

    def pack(self, R: list[NDArray], t: list[NDArray], points: NDArray) -> NDArray:
        parts = [np.concatenate([rotation_vector(R[c]), t[c]]) for c in self.others]
        if self.refine:
            parts += [np.array([c.K[0, 0], c.K[1, 1], c.K[0, 2], c.K[1, 2]]) for c in self.cams]
        parts.append(np.asarray(points, dtype=float).ravel())
        return np.concatenate(parts)

    def unpack(self, p: NDArray) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        rv = np.zeros((self.n_cam, 3))
        tt = np.zeros((self.n_cam, 3))
        for c in self.others:
            j = self.pose_col[c]
            rv[c], tt[c] = p[j:j + 3], p[j + 3:j + 6]
        if self.refine:
            intr = p[self.intr_col:self.pt_col].reshape(self.n_cam, 4)
        else:
            intr = np.array([[c.K[0, 0], c.K[1, 1], c.K[0, 2], c.K[1, 2]] for c in self.cams])
        pts = p[self.pt_col:].reshape(self.n_points, self.pt_dim)
        return rv, tt, intr, pts

    def world_points(self, pts: NDArray) -> NDArray:
        """World position of every observation."""
        o = self.obs
        if self.board is None:
            return pts[o.point]
        Rb = rodrigues(pts[:, :3])
        return np.einsum("nij,nj->ni", Rb[o.point], self.board[o.corner]) + pts[o.point, 3:]

    def reprojection(self, p: NDArray) -> NDArray:
        rv, tt, intr, pts = self.unpack(p)
        o = self.obs
        Rc = rodrigues(rv)
        X = self.world_points(pts)
        Xc = np.einsum("nij,nj->ni", Rc[o.cam], X) + tt[o.cam]
        uv = project_points(Xc, intr[o.cam, :2], intr[o.cam, 2:], self.dist[o.cam])
        return uv - o.xy

    def residuals(self, p: NDArray) -> NDArray:
        r = self.reprojection(p).ravel()
        if self.wand_pairs is None or len(self.wand_pairs) == 0:
            return r
        pts = self.unpack(p)[3]
        d = np.linalg.norm(pts[self.wand_pairs[:, 0]] - pts[self.wand_pairs[:, 1]], axis=1)
        return np.concatenate([r, self.wand_weight * (d - self.wand_length)])

    def sparsity(self) -> lil_matrix:
        o = self.obs
        n_wand = 0 if self.wand_pairs is None else len(self.wand_pairs)
        n_par = self.pt_col + self.n_points * self.pt_dim
        A = lil_matrix((2 * len(o.cam) + n_wand, n_par), dtype=np.int8)
        rows = np.arange(len(o.cam))
        for c in range(self.n_cam):
            sel = rows[o.cam == c]
            for k in (0, 1):
                rr = 2 * sel + k
                if c in self.pose_col:
                    for j in range(6):
                        A[rr, self.pose_col[c] + j] = 1
                if self.refine:
                    for j in range(4):
                        A[rr, self.intr_col + 4 * c + j] = 1
        for j in range(self.pt_dim):
            cols = self.pt_col + o.point * self.pt_dim + j
            A[2 * rows, cols] = 1
            A[2 * rows + 1, cols] = 1
        for w in range(n_wand):
            for end in self.wand_pairs[w]:
                for j in range(3):
                    A[2 * len(o.cam) + w, self.pt_col + end * 3 + j] = 1
        return A

    def cameras(self, p: NDArray) -> list[Camera]:
        rv, tt, intr, _ = self.unpack(p)
        Rc = rodrigues(rv)
        out = []
        for c, cam in enumerate(self.cams):
            K = cam.K.copy()
            K[0, 0], K[1, 1], K[0, 2], K[1, 2] = intr[c]
            out.append(Camera(cam.name, cam.image_size, K, cam.dist, Rc[c], tt[c]))
        return out


def _solve(prob: _Problem, p0: NDArray, max_nfev: int, robust: bool) -> NDArray:
    # robust pass: soft-L1 with dogbox (trf with a robust loss and the sparse LSMR solver
    # stalls on this problem); final pass on the trimmed data: plain least squares, trf
    kw = dict(loss="soft_l1", method="dogbox") if robust else dict(loss="linear", method="trf")
    res = least_squares(prob.residuals, p0, jac_sparsity=prob.sparsity(), f_scale=1.0,
                        x_scale="jac", max_nfev=max_nfev, xtol=1e-10, ftol=1e-10, **kw)
    if not np.all(np.isfinite(res.x)):
        raise CalibrationError("bundle adjustment diverged (non-finite parameters)")
    return res.x


def bundle_adjust(cams: list[Camera], ref: int, R: list[NDArray], t: list[NDArray],
                  points: NDArray, obs: Observations, *, board: NDArray | None = None,
                  wand_pairs: NDArray | None = None, wand_length: float = 0.0,
                  wand_weight: float | None = None, refine_intrinsics: bool = False,
                  outlier_px: float | None = None, max_nfev: int = 200) -> BundleResult:
    """Refine camera poses (and optionally K) and scene points jointly.

    Parameters
    ----------
    cams : list of Camera
        Intrinsics (K, dist) of each camera; their R, t are ignored.
    ref : int
        Index of the reference camera, held at ``R = I, t = 0``.
    R, t : list of (3, 3) and (3,) arrays
        Initial world -> camera poses (``R[ref] = I``, ``t[ref] = 0``).
    points : (P, 3) or (F, 6) array
        Initial free points, or board poses ``(rvec, t)`` board -> world.
    obs : Observations
    board : (B, 3) array, optional
        Board corners in the board frame; switches to the rigid-board model.
    wand_pairs : (W, 2) int array, optional
        Point indices of the two wand ends of each frame set.
    wand_length : float
        Known wand length, metres.
    wand_weight : float, optional
        Pixels per metre of wand-length error; default: median focal length over
        median depth (the image scale at the working distance).
    refine_intrinsics : bool
        Also refine fx, fy, cx, cy of every camera.
    outlier_px : float, optional
        After a first solve, drop observations with larger error and solve again.
        Default ``max(3 px, 5 * 1.4826 * MAD)``.
    max_nfev : int
        Function evaluations per solve.

    Returns
    -------
    BundleResult
    """
    if wand_pairs is not None and wand_weight is None:
        depth = np.median([np.linalg.norm(points[:, :3].mean(axis=0) @ R[c].T + t[c])
                           for c in range(len(cams))])
        focal = np.median([c.K[0, 0] for c in cams])
        wand_weight = float(focal / max(depth, 1e-6))
    prob = _Problem(cams, ref, obs, len(points), board, wand_pairs, wand_length,
                    wand_weight or 0.0, False)
    p = _solve(prob, prob.pack(R, t, points), max_nfev, robust=True)
    if refine_intrinsics:  # poses first: the focal/depth coupling slows a joint start
        rv, tt, _, pts = prob.unpack(p)
        prob = _Problem(cams, ref, obs, len(points), board, wand_pairs, wand_length,
                        wand_weight or 0.0, True)
        p = _solve(prob, prob.pack(list(rodrigues(rv)), list(tt), pts), max_nfev // 4,
                   robust=True)
    err = np.linalg.norm(prob.reprojection(p), axis=1)
    med = float(np.median(err))
    limit = outlier_px if outlier_px is not None else max(3.0, med + 5 * 1.4826 * float(
        np.median(np.abs(err - med))))
    keep = err <= limit
    dropped = int((~keep).sum())
    if dropped:
        log.info("bundle adjustment: dropping %d of %d observations over %.2f px",
                 dropped, len(err), limit)
    prob = _Problem(cams, ref, obs.subset(keep), len(points), board, wand_pairs, wand_length,
                    wand_weight or 0.0, refine_intrinsics)
    p = _solve(prob, p, max_nfev // 4 if refine_intrinsics else max_nfev, robust=False)
    err = np.linalg.norm(prob.reprojection(p), axis=1)
    cams_out = prob.cameras(p)
    rms = {}
    for c, cam in enumerate(cams_out):
        e = err[prob.obs.cam == c]
        rms[cam.name] = float(np.sqrt(np.mean(e ** 2))) if len(e) else float("nan")
    cams_out = [Camera(c.name, c.image_size, c.K, c.dist, c.R, c.t, rms_px=rms[c.name])
                if np.isfinite(rms[c.name]) else c for c in cams_out]
    return BundleResult(cams_out, prob.unpack(p)[3], err, prob.obs, rms, dropped)
