"""Intrinsic calibration with Zhang's method (thesis section 4.4, ``cv2.calibrateCamera``).

Pipeline: detect the board in every image (:mod:`limbscope.calib.boards`),
reject blurred views (Laplacian variance far below the median), pick a
diverse subset when a video gives many near-identical views, calibrate, then
drop outlier views (per-view RMS far above the median) and calibrate again.
The distortion model is OpenCV's five-coefficient ``k1 k2 p1 p2 k3``
(FORMATS.md section 2).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from limbscope.calib.boards import BoardSpec, BoardView, detect_board, iter_images, no_board_error
from limbscope.core.camera import Camera
from limbscope.core.errors import CalibrationError
from numpy.typing import NDArray

log = logging.getLogger(__name__)

FLAG_NAMES = {
    "fix_aspect_ratio": cv2.CALIB_FIX_ASPECT_RATIO,
    "fix_principal_point": cv2.CALIB_FIX_PRINCIPAL_POINT,
    "zero_tangent": cv2.CALIB_ZERO_TANGENT_DIST,
    "fix_k3": cv2.CALIB_FIX_K3,
}


@dataclass(frozen=True)
class IntrinsicsOptions:
    """Settings of an intrinsic calibration.

    Attributes
    ----------
    flags : tuple of str
        Keys of :data:`FLAG_NAMES` (OpenCV ``CALIB_*`` flags).
    min_views : int
        Fewest usable views accepted.
    max_views : int
        A larger set (videos) is thinned to this many diverse views.
    blur_ratio : float
        A view whose sharpness is below ``blur_ratio`` times the median is dropped.
    outlier_ratio, outlier_floor_px : float
        A view whose RMS exceeds both ``outlier_ratio`` times the median view RMS and
        ``outlier_floor_px`` is dropped and the camera recalibrated.
    min_corners : int
        ChArUco views with fewer corners are not used.
    """

    flags: tuple[str, ...] = ()
    min_views: int = 5
    max_views: int = 40
    blur_ratio: float = 0.25
    outlier_ratio: float = 3.0
    outlier_floor_px: float = 1.0
    min_corners: int = 6

    def cv_flags(self) -> int:
        """OR of the OpenCV flags."""
        value = 0
        for name in self.flags:
            if name not in FLAG_NAMES:
                raise CalibrationError(
                    f"unknown calibration flag {name!r}; allowed: {', '.join(FLAG_NAMES)}")
            value |= FLAG_NAMES[name]
        return value


@dataclass(frozen=True)
class IntrinsicsResult:
    """Outcome of :func:`calibrate_intrinsics`.

    Attributes
    ----------
    camera : Camera
        Intrinsics-only camera (``R = t = None``), ``rms_px`` set.
    rms_px : float
        Total RMS reprojection error over the used views, pixels.
    per_view_rms : dict of str to float
        RMS of each used view.
    rejected : dict of str to str
        View name -> reason (blurred, outlier, too few corners, not diverse).
    coverage : float
        Fraction of a 10x10 grid of image cells that the used views' corners touch.
    found, total : int
        Images where the board was found / images looked at.
    std_px : dict of str to float
        Standard deviations of ``fx``, ``fy``, ``cx``, ``cy`` (pixels) from
        ``cv2.calibrateCameraExtended`` (the fit's covariance scaled by its residual):
        how well the views pin each down.  A difference to another calibration of the
        same camera well beyond a few of these is a real difference, not noise.
    """

    camera: Camera
    rms_px: float
    per_view_rms: dict[str, float]
    rejected: dict[str, str]
    coverage: float
    found: int
    total: int
    std_px: dict[str, float] | None = None

    def summary(self) -> str:
        """Multi-line human report."""
        cam = self.camera
        k = cam.K
        lines = [
            f"camera {cam.name}: {len(self.per_view_rms)} views used of {self.found} with the "
            f"board ({self.total} looked at), RMS {self.rms_px:.3f} px, "
            f"coverage {self.coverage * 100:.0f} %",
            f"  fx {k[0, 0]:.2f}  fy {k[1, 1]:.2f}  cx {k[0, 2]:.2f}  cy {k[1, 2]:.2f}  "
            f"dist {np.array2string(cam.dist, precision=5)}",
        ]
        if self.std_px:
            lines.append("  standard deviations: " + "  ".join(
                f"{n} {v:.2f}" for n, v in self.std_px.items()) + " px")
        worst = sorted(self.per_view_rms.items(), key=lambda kv: -kv[1])[:3]
        lines.append("  worst views: " + ", ".join(f"{n} {r:.3f} px" for n, r in worst))
        for name, why in self.rejected.items():
            lines.append(f"  rejected {name}: {why}")
        if self.coverage < 0.3:
            lines.append("  WARNING: the board covered little of the image; distortion near the "
                         "edges is poorly constrained -- add views with the board near the corners")
        return "\n".join(lines)


def detect_views(board: BoardSpec, images: str | Path | None = None,
                 video: str | Path | None = None, every: int = 1,
                 max_frames: int | None = None, subpix_window: int | None = None,
                 ) -> tuple[list[BoardView], int, tuple[int, int]]:
    """Detect the board in an image folder or a video.

    Returns
    -------
    views : list of BoardView
    total : int
        Images/frames looked at.
    image_size : (width, height)

    Raises
    ------
    CalibrationError
        Images of different sizes.
    """
    views: list[BoardView] = []
    size: tuple[int, int] | None = None
    total = 0
    for name, img in iter_images(images, video, every, max_frames):
        total += 1
        this = (img.shape[1], img.shape[0])
        if size is None:
            size = this
        elif this != size:
            raise CalibrationError(f"{name} is {this[0]}x{this[1]} but earlier images are "
                                   f"{size[0]}x{size[1]}; one camera, one resolution",
                                   images or video)
        view = detect_board(board, img, name, subpix_window=subpix_window)
        if view is not None:
            views.append(view)
        log.debug("%s: board %s", name, "found" if view else "not found")
    assert size is not None  # iter_images raises on empty input
    return views, total, size


def coverage(views: list[BoardView], image_size: tuple[int, int], cells: int = 10) -> float:
    """Fraction of a ``cells x cells`` image grid touched by any view's board hull."""
    w, h = image_size
    grid = np.zeros((cells, cells), np.uint8)
    for v in views:
        hull = cv2.convexHull((v.image_points * [cells / w, cells / h] * 16).astype(np.int32))
        mask = np.zeros((cells * 16, cells * 16), np.uint8)
        cv2.fillConvexPoly(mask, hull, 1, shift=0)
        grid |= (mask.reshape(cells, 16, cells, 16).max(axis=(1, 3)) > 0).astype(np.uint8)
    return float(grid.mean())


def _view_features(v: BoardView, image_size: tuple[int, int]) -> NDArray:
    """Position, scale and tilt of a view, for picking diverse views."""
    w, h = image_size
    c = v.image_points.mean(axis=0) / [w, h]
    span = np.ptp(v.image_points, axis=0) / [w, h]
    H, _ = cv2.findHomography(v.object_points[:, :2], v.image_points)
    tilt = np.zeros(2) if H is None else (H[2, :2] / (np.linalg.norm(H[2, :2]) + 1e-12)
                                          * min(np.linalg.norm(H[2, :2]) * 0.3, 1.0))
    return np.concatenate([c, span, tilt])


def select_diverse(views: list[BoardView], image_size: tuple[int, int], n: int) -> list[int]:
    """Indices of ``n`` views picked by farthest-point sampling in (position, scale, tilt)."""
    if len(views) <= n:
        return list(range(len(views)))
    f = np.array([_view_features(v, image_size) for v in views])
    chosen = [int(np.argmax([v.sharpness for v in views]))]
    d = np.linalg.norm(f - f[chosen[0]], axis=1)
    while len(chosen) < n:
        i = int(np.argmax(d))
        chosen.append(i)
        d = np.minimum(d, np.linalg.norm(f - f[i], axis=1))
    return sorted(chosen)


def _calibrate(views: list[BoardView], image_size: tuple[int, int], flags: int,
               ) -> tuple[float, NDArray, NDArray, NDArray, dict[str, float]]:
    obj = [v.object_points.astype(np.float32) for v in views]
    img = [v.image_points.astype(np.float32).reshape(-1, 1, 2) for v in views]
    K0 = np.eye(3)  # with CALIB_FIX_ASPECT_RATIO only its ratio fx/fy = 1 is used
    try:
        rms, K, dist, rvecs, tvecs, std, _, _ = cv2.calibrateCameraExtended(
            obj, img, image_size, K0, None, flags=flags)
    except cv2.error as exc:
        raise CalibrationError(f"cv2.calibrateCamera failed: {exc.msg}") from exc
    per_view = np.array([
        np.sqrt(np.mean(np.sum((cv2.projectPoints(o, r, t, K, dist)[0].reshape(-1, 2)
                                - i.reshape(-1, 2)) ** 2, axis=1)))
        for o, i, r, t in zip(obj, img, rvecs, tvecs, strict=True)])
    sd = std.ravel()[:4]
    if flags & cv2.CALIB_FIX_ASPECT_RATIO:  # OpenCV reports fy's; fx = fy * ratio moves with it
        sd[0] = sd[1] * K[0, 0] / K[1, 1]
    names = ("fx", "fy", "cx", "cy")
    return float(rms), K, dist.ravel()[:5], per_view, {n: float(v) for n, v in
                                                      zip(names, sd, strict=True)}


def calibrate_views(name: str, views: list[BoardView], image_size: tuple[int, int],
                    total: int, options: IntrinsicsOptions | None = None,
                    where: str | Path = "images", board: BoardSpec | None = None,
                    ) -> IntrinsicsResult:
    """Select views and calibrate one camera from detected board views.

    Parameters
    ----------
    name : str
        Camera name.
    views : list of BoardView
    image_size : (width, height)
    total : int
        Images looked at (for messages).
    options : IntrinsicsOptions, optional
    where : path or str
        Image folder or video, for messages.
    board : BoardSpec, optional
        For the "board not found" message.

    Raises
    ------
    CalibrationError
        Fewer than ``min_views`` usable views (message says how many were found
        and what to try), or OpenCV failing.
    """
    opt = options or IntrinsicsOptions()
    rejected: dict[str, str] = {}
    usable = []
    for v in views:
        if len(v.ids) < opt.min_corners:
            rejected[v.source] = f"only {len(v.ids)} corners"
        else:
            usable.append(v)
    if usable:
        med = float(np.median([v.sharpness for v in usable]))
        keep = []
        for v in usable:
            if v.sharpness < opt.blur_ratio * med:
                rejected[v.source] = f"blurred (sharpness {v.sharpness:.0f} vs median {med:.0f})"
            else:
                keep.append(v)
        usable = keep
    idx = select_diverse(usable, image_size, opt.max_views)
    for i, v in enumerate(usable):
        if i not in idx:
            rejected[v.source] = "too similar to other views (thinned)"
    usable = [usable[i] for i in idx]
    if len(usable) < opt.min_views:
        if board is not None and len(views) < opt.min_views:
            raise no_board_error(board, len(views), total, where, opt.min_views)
        raise CalibrationError(
            f"only {len(usable)} usable views (board found in {len(views)} of {total}); need "
            f"{opt.min_views}; record more sharp views of the whole board at different "
            f"positions and tilts", where)
    flags = opt.cv_flags()
    rms, K, dist, per_view, std = _calibrate(usable, image_size, flags)
    for _ in range(3):  # outlier views: recalibrate without them
        limit = max(opt.outlier_ratio * float(np.median(per_view)), opt.outlier_floor_px)
        bad = per_view > limit
        if not bad.any() or len(usable) - bad.sum() < opt.min_views:
            break
        for v, r in zip(usable, per_view, strict=True):
            if r > limit:
                rejected[v.source] = f"outlier view (RMS {r:.2f} px > {limit:.2f} px)"
        usable = [v for v, b in zip(usable, bad, strict=True) if not b]
        rms, K, dist, per_view, std = _calibrate(usable, image_size, flags)
    camera = Camera(name, image_size, K, dist, rms_px=rms)
    return IntrinsicsResult(camera, rms, {v.source: float(r) for v, r in
                                          zip(usable, per_view, strict=True)},
                            rejected, coverage(usable, image_size), len(views), total, std)


def calibrate_intrinsics(name: str, board: BoardSpec, images: str | Path | None = None,
                         video: str | Path | None = None,
                         options: IntrinsicsOptions | None = None, every: int = 1,
                         subpix_window: int | None = None) -> IntrinsicsResult:
    """Calibrate one camera's K and dist from an image folder or a video.

    Parameters
    ----------
    name : str
        Camera name for the result.
    board : BoardSpec
    images, video : path
        Exactly one.
    options : IntrinsicsOptions, optional
    every : int
        Use every ``every``-th image/frame.
    subpix_window : int, optional
        ``cornerSubPix`` half-window (see :func:`limbscope.calib.boards.detect_board`).

    Returns
    -------
    IntrinsicsResult
    """
    views, total, size = detect_views(board, images, video, every, subpix_window=subpix_window)
    return calibrate_views(name, views, size, total, options, images or video, board)
