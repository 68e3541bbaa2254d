"""Pinhole cameras with OpenCV distortion, epipolar geometry and N-view triangulation.

The camera model is FORMATS.md section 2: a world point ``X`` goes to the
camera frame as ``x_cam = R @ X + t`` and then through OpenCV's pinhole and
distortion model (``k1 k2 p1 p2 k3``), exactly what ``cv2.projectPoints``
computes.  Everything here is vectorised over points; NaN marks a missing
point and propagates.

Examples
--------
>>> import numpy as np
>>> K = np.array([[800.0, 0, 320], [0, 800, 240], [0, 0, 1]])
>>> cam = Camera("cam0", (640, 480), K, np.zeros(5), np.eye(3), np.array([0.0, 0, 2.5]))
>>> cam.project(np.array([[0.0, 0.0, 0.0]]))
array([[320., 240.]])
"""

from __future__ import annotations

import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from functools import cached_property

import cv2
import numpy as np
from limbscope.core.errors import CalibrationError
from limbscope.core.memo import Memo
from limbscope.core.vec import row_norms
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "CAMERA_NAME",
    "Camera",
    "Rig",
    "epipolar_lines",
    "fundamental_matrix",
    "triangulate",
    "triangulate_robust",
]

#: Allowed camera names (FORMATS.md section 1).
CAMERA_NAME = re.compile(r"[A-Za-z0-9_-]{1,32}")

_ROTATION_TOL = 1e-6
# Undistortion iterates to convergence instead of OpenCV's fixed 5 steps
# (see the cv2.undistortPoints note), so round trips stay far below 1e-3 px.
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-12)
_UNDISTORT_MEMO_SIZE = 64  # per camera: a few frames' contour points and midpoints


def _matrix(value: ArrayLike, shape: tuple[int, ...], what: str, name: str) -> NDArray:
    """Return ``value`` as a read-only float64 array of ``shape`` or raise CalibrationError."""
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise CalibrationError(f"camera {name!r}: {what} is not numeric") from None
    if arr.shape != shape:
        raise CalibrationError(f"camera {name!r}: {what} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise CalibrationError(f"camera {name!r}: {what} holds NaN or infinite values")
    arr.setflags(write=False)
    return arr


def _points(x: ArrayLike, dim: int, what: str = "points") -> NDArray:
    """Return ``x`` as float64 ``(N, dim)``; a single point ``(dim,)`` becomes ``(1, dim)``."""
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim == 1 and arr.shape[0] == dim:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != dim:
        raise ValueError(f"{what} must have shape (N, {dim}), got {arr.shape}")
    return arr


@dataclass(frozen=True, eq=False)
class Camera:
    """One calibrated camera (FORMATS.md section 2).

    Parameters
    ----------
    name : str
        Unique name matching ``[A-Za-z0-9_-]{1,32}``.
    image_size : (2,) int
        ``(width, height)`` in pixels.
    K : (3, 3) array
        Intrinsic matrix ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` (OpenCV has no skew).
    dist : (5,) array
        OpenCV distortion ``k1 k2 p1 p2 k3``.
    R : (3, 3) array or None
        World -> camera rotation; ``None`` for an intrinsics-only camera.
    t : (3,) array or None
        World -> camera translation in metres.
    rms_px : float or None
        Reprojection RMS the calibration reached, if known.

    Raises
    ------
    CalibrationError
        One line naming the camera and the problem (non-finite values, K not
        an upper-triangular pinhole matrix, R not a rotation, ...).

    Notes
    -----
    Arrays are stored as read-only float64 copies.  Equality is identity
    (``eq=False``): arrays have no single truth value.
    """

    name: str
    image_size: tuple[int, int]
    K: NDArray
    dist: NDArray
    R: NDArray | None = None
    t: NDArray | None = None
    rms_px: float | None = None

    def __post_init__(self) -> None:
        name = self.name
        if not isinstance(name, str) or not CAMERA_NAME.fullmatch(name):
            raise CalibrationError(f"camera name {name!r} must match [A-Za-z0-9_-]{{1,32}}")
        set_ = object.__setattr__
        set_(self, "image_size", _image_size(self.image_size, name))
        K = _matrix(self.K, (3, 3), "K", name)
        _check_K(K, name)
        set_(self, "K", K)
        set_(self, "dist", _matrix(self.dist, (5,), "dist", name))
        if (self.R is None) != (self.t is None):
            raise CalibrationError(f"camera {name!r}: R and t must be given together or not at all")
        if self.R is not None:
            R = _matrix(self.R, (3, 3), "R", name)
            _check_rotation(R, name)
            set_(self, "R", R)
            set_(self, "t", _matrix(self.t, (3,), "t", name))
        if self.rms_px is not None:
            rms = self.rms_px
            if isinstance(rms, bool) or not isinstance(rms, int | float | np.floating | np.integer):
                raise CalibrationError(f"camera {name!r}: rms_px must be a number, got {rms!r}")
            if not np.isfinite(rms) or rms < 0:
                raise CalibrationError(
                    f"camera {name!r}: rms_px must be finite and >= 0, got {rms!r}"
                )
            set_(self, "rms_px", float(rms))

    # ----------------------------------------------------------------- geometry
    @property
    def has_extrinsics(self) -> bool:
        """True when R and t are known (the camera is placed in the world)."""
        return self.R is not None

    def _require_extrinsics(self) -> tuple[NDArray, NDArray]:
        if self.R is None or self.t is None:
            raise CalibrationError(f"camera {self.name!r} has no extrinsics (R, t)")
        return self.R, self.t

    @cached_property
    def centre(self) -> NDArray:
        """(3,) camera centre in world coordinates, ``-R^T t``."""
        R, t = self._require_extrinsics()
        c = -R.T @ t
        c.setflags(write=False)
        return c

    @cached_property
    def P(self) -> NDArray:
        """(3, 4) projection matrix ``K [R | t]`` (no distortion)."""
        R, t = self._require_extrinsics()
        P = self.K @ np.hstack([R, t[:, None]])
        P.setflags(write=False)
        return P

    @cached_property
    def K_inv(self) -> NDArray:
        """(3, 3) inverse of K."""
        Ki = np.linalg.inv(self.K)
        Ki.setflags(write=False)
        return Ki

    @cached_property
    def has_distortion(self) -> bool:
        """True when any distortion coefficient is non-zero."""
        return bool(np.any(self.dist != 0.0))

    # --------------------------------------------------------------- projection
    def to_camera(self, X: ArrayLike) -> NDArray:
        """World points ``(N, 3)`` -> camera-frame points ``(N, 3)``."""
        R, t = self._require_extrinsics()
        return _points(X, 3) @ R.T + t

    @cached_property
    def _lens(self) -> tuple[float, ...]:
        """``(k1, k2, p1, p2, k3, fx, cx, fy, cy)`` as Python floats (the projection's constants).

        Scalar arithmetic on Python floats is the same IEEE double arithmetic as
        on numpy scalars, several times cheaper per operation.
        """
        k1, k2, p1, p2, k3 = (float(v) for v in self.dist)
        K = self.K
        return k1, k2, p1, p2, k3, float(K[0, 0]), float(K[0, 2]), float(K[1, 1]), float(K[1, 2])

    def distort_normalized(self, xn: ArrayLike) -> NDArray:
        """Apply OpenCV distortion and K: normalized coordinates ``(N, 2)`` -> pixels ``(N, 2)``."""
        xn = _points(xn, 2)
        k1, k2, p1, p2, k3, fx, cx, fy, cy = self._lens
        x, y = xn[:, 0], xn[:, 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        out = np.empty((len(xn), 2))
        out[:, 0] = fx * xd + cx
        out[:, 1] = fy * yd + cy
        return out

    def project(self, X: ArrayLike) -> NDArray:
        """Project world points to distorted pixels, as ``cv2.projectPoints``.

        Parameters
        ----------
        X : (N, 3) array
            World points in metres; NaN rows allowed.

        Returns
        -------
        (N, 2) array
            Pixel coordinates; NaN where the input is NaN or the point is not
            in front of the camera (camera-frame ``z <= 0``).
        """
        Xc = self.to_camera(X)
        z = Xc[:, 2]
        with np.errstate(invalid="ignore", divide="ignore"):
            z = np.where(z > 0.0, z, np.nan)
            xn = Xc[:, :2] / z[:, None]
        return self.distort_normalized(xn)

    # ------------------------------------------------------------- undistortion
    def normalized(self, x: ArrayLike) -> NDArray:
        """Distorted pixels ``(N, 2)`` -> undistorted normalized coordinates ``(N, 2)``.

        Iterates ``cv2.undistortPoints`` to convergence; NaN rows stay NaN.
        """
        x = _points(x, 2)
        if not self.has_distortion:
            out = np.full_like(x, np.nan)
            ok = np.all(np.isfinite(x), axis=1)
            Ki = self.K_inv
            out[ok] = x[ok] @ Ki[:2, :2].T + Ki[:2, 2]
            return out
        # the iterated undistortion costs far more than a lookup, and the 3D stage
        # undistorts the same few contour points several times a frame
        x = np.ascontiguousarray(x)
        key = (len(x), x.tobytes())
        hit = self._undistorted.get(key)
        if hit is not None:
            return hit.copy()
        out = np.full_like(x, np.nan)
        ok = np.all(np.isfinite(x), axis=1)
        if np.any(ok):
            src = np.ascontiguousarray(x[ok]).reshape(-1, 1, 2)
            und = cv2.undistortPoints(src, self.K, self.dist, criteria=_UNDISTORT_CRITERIA)
            out[ok] = und.reshape(-1, 2)
        self._undistorted.put(key, out.copy())
        return out

    @cached_property
    def _undistorted(self) -> Memo:
        """Recent :meth:`normalized` results by their exact input pixels."""
        return Memo(_UNDISTORT_MEMO_SIZE)

    def undistort_pixels(self, x: ArrayLike) -> NDArray:
        """Distorted pixels ``(N, 2)`` -> undistorted pixels ``(N, 2)`` (same K, no distortion)."""
        if not self.has_distortion:
            return _points(x, 2).copy()
        xn = self.normalized(x)
        K = self.K
        return np.column_stack([K[0, 0] * xn[:, 0] + K[0, 2], K[1, 1] * xn[:, 1] + K[1, 2]])

    def rays(self, x: ArrayLike, *, distorted: bool = True) -> tuple[NDArray, NDArray]:
        """Back-project pixels to world rays.

        Parameters
        ----------
        x : (N, 2) array
            Pixel coordinates: as observed (distorted), or undistorted pixels
            when ``distorted`` is False.
        distorted : bool
            Whether ``x`` still holds the lens distortion.

        Returns
        -------
        origin : (3,) array
            The camera centre.
        directions : (N, 3) array
            Unit world directions; NaN rows where ``x`` is NaN.
        """
        R, _ = self._require_extrinsics()
        if distorted:
            xn = self.normalized(x)
        else:
            Ki = self.K_inv
            xn = _points(x, 2) @ Ki[:2, :2].T + Ki[:2, 2]
        d = np.column_stack([xn, np.ones(len(xn))]) @ R  # = (R^T d_cam)^T
        d /= row_norms(d, axis=1, keepdims=True)
        return self.centre.copy(), d


def _image_size(value: object, name: str) -> tuple[int, int]:
    try:
        w, h = value  # type: ignore[misc]
    except (TypeError, ValueError):
        raise CalibrationError(f"camera {name!r}: image_size must be [width, height]") from None
    out = []
    for v in (w, h):
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or v <= 0:
            raise CalibrationError(
                f"camera {name!r}: image_size must be two positive integers, got {value!r}"
            )
        out.append(int(v))
    return out[0], out[1]


def _check_K(K: NDArray, name: str) -> None:
    if K[1, 0] != 0.0 or K[2, 0] != 0.0 or K[2, 1] != 0.0 or K[2, 2] != 1.0:
        raise CalibrationError(
            f"camera {name!r}: K must be upper-triangular with last row [0, 0, 1]"
        )
    if not (K[0, 0] > 0.0 and K[1, 1] > 0.0):
        raise CalibrationError(
            f"camera {name!r}: K is singular or has non-positive fx, fy ({K[0, 0]!r}, {K[1, 1]!r})"
        )
    if abs(K[0, 1]) > 1e-9 * K[0, 0]:
        raise CalibrationError(
            f"camera {name!r}: K has skew {K[0, 1]!r}; the OpenCV model has none"
        )


def _check_rotation(R: NDArray, name: str) -> None:
    err = float(np.max(np.abs(R @ R.T - np.eye(3))))
    if err > _ROTATION_TOL:
        raise CalibrationError(
            f"camera {name!r}: R is not orthonormal (max |R R^T - I| = {err:.3g})"
        )
    det = float(np.linalg.det(R))
    if det < 0:
        raise CalibrationError(
            f"camera {name!r}: R has determinant {det:.6g}, not +1 (a reflection)"
        )


@dataclass(frozen=True, eq=False)
class Rig:
    """A set of cameras with unique names and a reference camera.

    Parameters
    ----------
    cameras : tuple of Camera
    reference : str
        Name of the reference camera (the thesis' camera 0).
    """

    cameras: tuple[Camera, ...]
    reference: str

    def __post_init__(self) -> None:
        cams = tuple(self.cameras)
        object.__setattr__(self, "cameras", cams)
        if not cams:
            raise CalibrationError("rig has no cameras")
        for c in cams:
            if not isinstance(c, Camera):
                raise TypeError(f"rig cameras must be Camera objects, got {type(c).__name__}")
        names = [c.name for c in cams]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise CalibrationError(f"duplicate camera name(s): {', '.join(dup)}")
        if self.reference not in names:
            raise CalibrationError(
                f"reference camera {self.reference!r} is not among the cameras ({', '.join(names)})"
            )

    @property
    def names(self) -> tuple[str, ...]:
        """Camera names in rig order."""
        return tuple(c.name for c in self.cameras)

    @property
    def has_extrinsics(self) -> bool:
        """True when every camera has R and t."""
        return all(c.has_extrinsics for c in self.cameras)

    @property
    def reference_camera(self) -> Camera:
        """The reference camera object."""
        return self[self.reference]

    def __getitem__(self, name: str) -> Camera:
        for c in self.cameras:
            if c.name == name:
                return c
        raise KeyError(f"camera {name!r} not in rig ({', '.join(self.names)})")

    def __contains__(self, name: object) -> bool:
        return name in self.names

    def __iter__(self) -> Iterator[Camera]:
        return iter(self.cameras)

    def __len__(self) -> int:
        return len(self.cameras)


# ------------------------------------------------------------------ epipolar
def _skew(v: NDArray) -> NDArray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def fundamental_matrix(a: Camera, b: Camera) -> NDArray:
    """Fundamental matrix from camera ``a`` to camera ``b`` in undistorted pixels.

    ``x_b^T F x_a = 0`` for homogeneous undistorted pixel coordinates of the
    same world point (Hartley & Zisserman eq. 9.2, ``F = K_b^-T [t]_x R K_a^-1``
    with the relative pose ``R = R_b R_a^T``, ``t = t_b - R t_a``).

    Returns
    -------
    (3, 3) array
        Scaled to unit Frobenius norm.
    """
    Ra, ta = a._require_extrinsics()
    Rb, tb = b._require_extrinsics()
    R = Rb @ Ra.T
    t = tb - R @ ta
    F = b.K_inv.T @ _skew(t) @ R @ a.K_inv
    return F / np.linalg.norm(F)


def epipolar_lines(F: ArrayLike, x_a: ArrayLike) -> NDArray:
    """Epipolar lines in view b of undistorted pixels ``x_a`` of view a.

    Parameters
    ----------
    F : (3, 3) array
        From :func:`fundamental_matrix` ``(a, b)``.
    x_a : (N, 2) array
        Undistorted pixel coordinates in view a.

    Returns
    -------
    (N, 3) array
        Lines ``(a, b, c)`` with ``a^2 + b^2 = 1``, so ``a u + b v + c`` is the
        signed distance in pixels; NaN rows for NaN input.
    """
    x = _points(x_a, 2)
    lines = np.column_stack([x, np.ones(len(x))]) @ np.asarray(F, dtype=np.float64).T
    with np.errstate(invalid="ignore", divide="ignore"):
        return lines / np.hypot(lines[:, 0], lines[:, 1])[:, None]


# -------------------------------------------------------------- triangulation
def _views(cams: Sequence[Camera], x: ArrayLike) -> NDArray:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim == 2 and x.shape[1] == 2:
        x = x[:, None, :]
    if x.ndim != 3 or x.shape[2] != 2 or x.shape[0] != len(cams):
        raise ValueError(f"x must have shape (V, N, 2) with V = {len(cams)} cameras, got {x.shape}")
    return x


def _normalized_views(cams: Sequence[Camera], x: NDArray) -> NDArray:
    """(V, N, 2) pixels -> (V, N, 2) undistorted normalized coordinates."""
    return np.stack([c.normalized(xv) for c, xv in zip(cams, x, strict=True)])


def _dlt(Rt: NDArray, xn: NDArray, use: NDArray) -> NDArray:
    """Batched N-view DLT in normalized coordinates.

    Rt : (V, 3, 4) ``[R | t]``; xn : (V, N, 2); use : (V, N) bool.  Each
    equation row ``x P3 - P1``, ``y P3 - P2`` is scaled to unit norm so every
    view weighs the same (Hartley & Zisserman 12.2).  Returns (N, 3), NaN
    where fewer than two views are used or the solution is at infinity.
    """
    V, N = use.shape
    xs = np.where(use[..., None], xn, 0.0)
    rows = np.empty((N, V, 2, 4))
    rows[:, :, 0, :] = (xs[..., 0:1] * Rt[:, None, 2, :] - Rt[:, None, 0, :]).transpose(1, 0, 2)
    rows[:, :, 1, :] = (xs[..., 1:2] * Rt[:, None, 2, :] - Rt[:, None, 1, :]).transpose(1, 0, 2)
    rows /= row_norms(rows, axis=-1, keepdims=True)
    rows *= use.T[:, :, None, None]
    A = rows.reshape(N, 2 * V, 4)
    # The null vector of A is the smallest eigenvector of A^T A (4x4, batched, cheap).
    _, vecs = np.linalg.eigh(np.einsum("nki,nkj->nij", A, A))
    Xh = vecs[:, :, 0]
    with np.errstate(invalid="ignore", divide="ignore"):
        X = Xh[:, :3] / Xh[:, 3:4]
    bad = (use.sum(axis=0) < 2) | (np.abs(Xh[:, 3]) < 1e-12)
    X[bad] = np.nan
    return X


def triangulate_normalized(cams: Sequence[Camera], xn: ArrayLike) -> NDArray:
    """N-view DLT of points given in undistorted normalized coordinates.

    Parameters
    ----------
    cams : sequence of V Camera
        Cameras with extrinsics.
    xn : (V, N, 2) array
        ``K^-1``-normalized, undistorted image coordinates; NaN = not seen.

    Returns
    -------
    (N, 3) array
        World points; NaN where fewer than two views saw the point.
    """
    xn = _views(cams, xn)
    return _dlt(_rt_stack(cams), xn, np.all(np.isfinite(xn), axis=2))


def _reprojection_errors(cams: Sequence[Camera], X: NDArray, x: NDArray) -> NDArray:
    """(V, N) pixel distance between ``project(X)`` and ``x`` (with distortion)."""
    return np.stack(
        [row_norms(c.project(X) - xv, axis=1) for c, xv in zip(cams, x, strict=True)]
    )


#: ``[R | t]`` stacks of recent camera tuples (the fusion triangulates with the same
#: few view subsets many times a frame); the cameras are kept so their ids stay theirs.
_RT_MEMO = Memo(64)


def _rt_stack(cams: Sequence[Camera]) -> NDArray:
    """(V, 3, 4) ``[R | t]`` of ``cams`` (read-only, remembered per camera tuple)."""
    key = tuple(id(c) for c in cams)
    hit = _RT_MEMO.get(key)
    if hit is not None:
        return hit
    pairs = (c._require_extrinsics() for c in cams)
    Rt = np.stack([np.hstack([R, t[:, None]]) for R, t in pairs])
    Rt.setflags(write=False)
    return _RT_MEMO.put(key, Rt, owners=tuple(cams))


def triangulate(cams: Sequence[Camera], x: ArrayLike) -> tuple[NDArray, NDArray]:
    """N-view linear (DLT) triangulation, batched over points.

    Parameters
    ----------
    cams : sequence of V Camera
        Cameras with extrinsics.
    x : (V, N, 2) array
        Observed (distorted) pixels of N points in each view; NaN = not seen.

    Returns
    -------
    X : (N, 3) array
        World points; NaN where fewer than two views saw the point.
    err_px : (V, N) array
        Reprojection error in pixels per view (distortion included); NaN
        where the view did not see the point.

    Notes
    -----
    Pixels are undistorted and normalized first, so the DLT is well
    conditioned without further data normalisation.  The error is exact
    (zero) for noise-free data; with noise it is the algebraic least-squares
    solution, close to the maximum-likelihood one for well-spread views.
    """
    x = _views(cams, x)
    xn = _normalized_views(cams, x)
    use = np.all(np.isfinite(xn), axis=2)
    X = _dlt(_rt_stack(cams), xn, use)
    return X, _reprojection_errors(cams, X, x)


def triangulate_robust(
    cams: Sequence[Camera], x: ArrayLike, max_err_px: float
) -> tuple[NDArray, NDArray, NDArray]:
    """Triangulate, rejecting the most inconsistent view while an error exceeds ``max_err_px``.

    While a used view's reprojection error exceeds ``max_err_px`` and at
    least three views are in use, the point is re-triangulated with each used
    view left out in turn, and the view whose removal leaves the smallest
    worst-case error is rejected.  (Rejecting simply the view with the largest
    error fails when the linear solution spreads one view's error over the
    others.)  A point seen by two views is never rejected.

    Parameters
    ----------
    cams : sequence of V Camera
    x : (V, N, 2) array
        Observed pixels; NaN = not seen.
    max_err_px : float
        Largest acceptable reprojection error of a used view, pixels.

    Returns
    -------
    X : (N, 3) array
        Points from the retained views.
    err_px : (V, N) array
        Reprojection error of every observed view against the final ``X``
        (also for rejected views).
    used : (V, N) bool
        Views that contributed to ``X``.
    """
    if not max_err_px > 0:
        raise ValueError(f"max_err_px must be > 0, got {max_err_px!r}")
    x = _views(cams, x)
    xn = _normalized_views(cams, x)
    Rt = _rt_stack(cams)
    used = np.all(np.isfinite(xn), axis=2)
    X = _dlt(Rt, xn, used)
    err = _reprojection_errors(cams, X, x)
    for _ in range(max(len(cams) - 2, 0)):
        worst = np.max(np.where(used, err, -np.inf), axis=0)
        todo = np.flatnonzero((worst > max_err_px) & (used.sum(axis=0) >= 3))
        if todo.size == 0:
            break
        drop = _best_view_to_drop(cams, Rt, x[:, todo], xn[:, todo], used[:, todo])
        used[drop, todo] = False
        X[todo] = _dlt(Rt, xn[:, todo], used[:, todo])
        err[:, todo] = _reprojection_errors(cams, X[todo], x[:, todo])
    return X, err, used


def _best_view_to_drop(
    cams: Sequence[Camera], Rt: NDArray, x: NDArray, xn: NDArray, used: NDArray
) -> NDArray:
    """(N,) index of the view whose omission leaves the smallest worst reprojection error.

    Every (view, point) omission is triangulated in one batch: the DLT and the
    reprojection are per point, so the values are those of one call per view.
    """
    V, N = used.shape
    score = np.full((V, N), np.inf)
    drop_v, pt = np.nonzero(used)  # each used view of each point, left out in turn
    if drop_v.size:
        u = used[:, pt]
        u[drop_v, np.arange(drop_v.size)] = False
        Xv = _dlt(Rt, xn[:, pt], u)
        ev = _reprojection_errors(cams, Xv, x[:, pt])
        score[drop_v, pt] = np.max(np.where(u, ev, -np.inf), axis=0)
    score[np.isnan(score)] = np.inf
    return np.argmin(score, axis=0)
