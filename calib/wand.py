"""LED-wand extrinsic calibration (thesis section 4.4).

A stick with a bright marker at each end is waved through the volume.  Per
camera and frame, :func:`detect_blobs` finds the two brightest compact blobs
(after subtracting a per-camera median background, so lamps and windows
drop out) and locates them to sub-pixel precision by an intensity-weighted
centroid.

Which end is which
    The two ends need not be distinguishable.  :func:`label_ends` resolves the
    correspondence *by epipolar consistency*: for a camera pair, a RANSAC over
    frames samples three frames and the four end-to-end assignments of two of
    them, fits essential matrices (OpenCV's 5-point solver on normalised
    coordinates; a linear 8-point fit proved too noise-sensitive on wand data),
    and scores every frame by whether exactly one of its two assignments fits;
    the winning matrix then decides each frame's assignment (frames where both
    assignments fit about equally -- the wand along an epipolar line -- are
    dropped for that camera).  Cameras
    are labelled in turn against those already labelled, so labels are
    consistent across the rig.  When the markers differ in size or colour this
    is not needed but does no harm: the geometry decides either way.

Then frame sets where at least two cameras see both ends are kept, the
cameras are chained (:mod:`limbscope.calib.extrinsics`) and the bundle
adjustment (:mod:`limbscope.calib.bundle`) refines poses and wand points, with
the wand length fixing the scale.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np
from limbscope.calib.bundle import BundleResult, Observations, bundle_adjust
from limbscope.calib.extrinsics import initial_poses
from limbscope.core.camera import Camera, Rig, triangulate
from limbscope.core.errors import CalibrationError
from numpy.typing import NDArray

log = logging.getLogger(__name__)


#: Half-angle (degrees) of the marker outline toward the stick that the circle fit ignores.
STICK_SECTOR_DEG = 80.0


@dataclass(frozen=True)
class BlobOptions:
    """Blob detection settings (pixel sizes for a 640x480 image, scaled by image width).

    Attributes
    ----------
    min_peak : int
        Frames whose brightest background-subtracted pixel is below this show no LED.
    rel_threshold : float
        A blob pixel is brighter than ``rel_threshold`` times the frame's peak.
    min_area, max_area : float
        Blob area limits in pixels at 640 px width.
    circle_fit : bool
        Locate markers by a circle fit to their outer boundary (robust to the stick
        hiding part of a marker, see :func:`_outer_circle`); else intensity centroid.
    """

    min_peak: int = 60
    rel_threshold: float = 0.5
    min_area: float = 2.0
    max_area: float = 2500.0
    circle_fit: bool = True


def brightness(image: NDArray) -> NDArray:
    """Brightest channel per pixel, ``(H, W)`` uint8 (coloured LEDs count as bright)."""
    if image.ndim == 2:
        return image
    b, g, r = cv2.split(image)
    return cv2.max(cv2.max(b, g), r)


def background(frames: list[NDArray]) -> NDArray:
    """Per-pixel median of a few frames (the wand moves, so it drops out), ``(H, W)`` float32."""
    stack = np.stack([brightness(f) for f in frames])
    return np.median(stack, axis=0).astype(np.float32)


def detect_blobs(image: NDArray, bg: NDArray | None = None,
                 options: BlobOptions | None = None) -> NDArray | None:
    """The two wand markers in one image.

    Parameters
    ----------
    image : (H, W, 3) uint8 BGR or (H, W) uint8
    bg : (H, W) float32, optional
        Background from :func:`background`, subtracted first.
    options : BlobOptions, optional

    Returns
    -------
    (2, 2) array or None
        Sub-pixel centroids (x, y) of the two markers, the larger first; None when
        fewer than two blobs are found, or when a third blob is nearly as strong
        (ambiguous frame).
    """
    opt = options or BlobOptions()
    v = brightness(image).astype(np.float32)
    if bg is not None:
        v = np.clip(v - bg, 0, None)
    v = cv2.GaussianBlur(v, (3, 3), 0)
    peak = float(v.max())
    if peak < opt.min_peak:
        return None
    scale = (image.shape[1] / 640.0) ** 2
    mask = (v > opt.rel_threshold * peak).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    blobs = []
    for i in range(1, n):
        area = stats[i, cv2.CC_STAT_AREA]
        if not opt.min_area * scale <= area <= opt.max_area * scale:
            continue
        w, h = stats[i, cv2.CC_STAT_WIDTH], stats[i, cv2.CC_STAT_HEIGHT]
        if area < 0.3 * w * h or max(w, h) > 4 * min(w, h) + 2:  # not compact
            continue
        x0, y0 = stats[i, cv2.CC_STAT_LEFT], stats[i, cv2.CC_STAT_TOP]
        pad = 3
        ys, xs = slice(max(y0 - pad, 0), y0 + h + pad), slice(max(x0 - pad, 0), x0 + w + pad)
        win = v[ys, xs]
        floor = opt.rel_threshold * peak * 0.5
        wgt = np.clip(win - floor, 0, None)
        yy, xx = np.mgrid[ys.start:ys.start + win.shape[0], xs.start:xs.start + win.shape[1]]
        total = wgt.sum()
        centroid = np.array([(xx * wgt).sum(), (yy * wgt).sum()]) / total
        blobs.append((total, centroid, win, np.array([xs.start, ys.start], float)))
    if len(blobs) < 2:
        return None
    blobs.sort(key=lambda b: -b[0])
    if len(blobs) > 2 and blobs[2][0] > 0.5 * blobs[1][0]:
        return None
    out = np.array([blobs[0][1], blobs[1][1]])
    if opt.circle_fit:
        for j in (0, 1):
            _, _, win, origin = blobs[j]
            toward = out[1 - j] - out[j]
            centre = _outer_circle(win, toward / max(np.linalg.norm(toward), 1e-9))
            if centre is not None:  # else a small blob: keep the intensity centroid
                out[j] = centre + origin
    return out


def _outer_circle(win: NDArray, toward: NDArray, up: int = 8) -> NDArray | None:
    """Centre of a bright disc by a circle fit to its boundary facing away from the stick.

    The stick of a wand hides part of each marker from most viewpoints, which
    pulls an intensity centroid away from the stick (about 0.9 px for a 3 px
    marker on the phantom wand).  The stick lies toward the other marker
    (``toward``, a unit image direction), so the boundary arc facing away from
    it (the 200 degrees centred on ``-toward``) is never cut: fit a circle
    (algebraic, Kasa) to that arc of the half-level contour of the 8x upsampled
    window, dropping points well inside the circle (other occluders) and refitting.

    A circle is the exact model for a ball (its perspective image is an ellipse
    elongated by about ``(r / d)**2``, 0.01 px here), so the fit is unbiased for real
    spherical markers whatever hides the other side.  It is not for an outline that
    is not round: a coarse 16x12-facet sphere (the phantom's LEDs until it
    switched to 64x48) is pointed toward its poles (on the wand axis), 1.4 % of
    the radius, and the centre comes out that much outward; see
    docs/calibration-notes.md.

    Returns None when the blob is too small (radius < 1.5 px) for a fit.
    """
    lo = float(np.median(np.concatenate([win[0], win[-1], win[:, 0], win[:, -1]])))
    level = 0.5 * (float(win.max()) + lo)
    big = cv2.resize(win, None, fx=up, fy=up, interpolation=cv2.INTER_CUBIC)
    contours, _ = cv2.findContours((big > level).astype(np.uint8), cv2.RETR_EXTERNAL,
                                   cv2.CHAIN_APPROX_NONE)
    if not contours:
        return None
    pts = (max(contours, key=len).reshape(-1, 2).astype(float) + 0.5) / up - 0.5
    if len(pts) < 12:
        return None
    rough = pts.mean(axis=0)
    u = pts - rough
    keep = (u @ toward) < np.cos(np.radians(STICK_SECTOR_DEG)) * np.linalg.norm(u, axis=1)
    if keep.sum() < 10:
        return None
    pts = pts[keep]
    keep = np.ones(len(pts), bool)
    for _ in range(4):
        A = np.column_stack([2 * pts[keep], np.ones(keep.sum())])
        b = (pts[keep] ** 2).sum(axis=1)
        (cx, cy, k), *_ = np.linalg.lstsq(A, b, rcond=None)
        r = np.sqrt(max(k + cx * cx + cy * cy, 0.0))
        if r < 1.5:
            return None
        d = np.linalg.norm(pts - [cx, cy], axis=1) - r
        new = d > -max(0.15, 2.5 * 1.4826 * float(np.median(np.abs(d[keep]))))
        if new.sum() < 0.4 * len(pts) or np.array_equal(new, keep):
            break
        keep = new
    return _geometric_circle(pts[keep], np.array([cx, cy]), r)


def _geometric_circle(pts: NDArray, c: NDArray, r: float) -> NDArray:
    """Gauss-Newton on the geometric distance (the algebraic fit pulls the centre toward
    the arc it sees)."""
    for _ in range(10):
        d = pts - c
        n = np.linalg.norm(d, axis=1)
        if np.any(n < 1e-9):
            break
        J = np.column_stack([-d / n[:, None], -np.ones(len(pts))])
        step, *_ = np.linalg.lstsq(J, r - n, rcond=None)
        c, r = c + step[:2], r + step[2]
        if np.linalg.norm(step) < 1e-6:
            break
    return c


def _sampson(E: NDArray, a: NDArray, b: NDArray) -> NDArray:
    """Sampson distance of normalised homogeneous correspondences (N,3)."""
    Ea = a @ E.T
    Etb = b @ E
    num = np.sum(b * Ea, axis=1) ** 2
    den = Ea[:, 0] ** 2 + Ea[:, 1] ** 2 + Etb[:, 0] ** 2 + Etb[:, 1] ** 2
    return num / np.maximum(den, 1e-30)


def _h(x: NDArray) -> NDArray:
    return np.concatenate([x, np.ones(x.shape[:-1] + (1,))], axis=-1)


def _scores(E: NDArray, ha: NDArray, hb: NDArray, hb_sw: NDArray,
            ) -> tuple[NDArray, NDArray]:
    """Per frame: Sampson distance (worse end) of the kept and of the swapped assignment."""
    K = len(ha)
    d0 = _sampson(E, ha.reshape(-1, 3), hb.reshape(-1, 3)).reshape(K, 2).max(axis=1)
    d1 = _sampson(E, ha.reshape(-1, 3), hb_sw.reshape(-1, 3)).reshape(K, 2).max(axis=1)
    return d0, d1


def _unambiguous(d0: NDArray, d1: NDArray, tol: float) -> NDArray:
    lo, hi = np.minimum(d0, d1), np.maximum(d0, d1)
    return (lo < tol) & (hi > 9 * np.maximum(lo, tol / 9))


def _essentials(a: NDArray, b: NDArray, threshold: float) -> list[NDArray]:
    """Essential matrix of six normalised correspondences: OpenCV's 5-point solver on
    five-point subsets (a few RANSAC rounds), the solution that fits all six kept."""
    try:
        E, _ = cv2.findEssentialMat(a, b, np.eye(3), cv2.RANSAC, 0.99, threshold, 6)
    except cv2.error:
        return []
    if E is None:
        return []
    return [E[k:k + 3] for k in range(0, E.shape[0] - 2, 3)]


def pair_assignment(na: NDArray, nb: NDArray, threshold: float, rng: np.random.Generator,
                    iterations: int = 300) -> tuple[NDArray | None, NDArray, NDArray]:
    """Epipolar RANSAC over unordered end pairs (see module notes).

    A sample is three frames (six points, the 5-point solver's minimum plus one);
    the first frame's assignment is fixed and the other two's four combinations
    are tried.  A hypothesis scores the frames it explains unambiguously (one
    assignment fits, the other does not: a degenerate matrix fits both).  The
    winner is refitted by OpenCV's RANSAC on all frames it explains.

    Parameters
    ----------
    na, nb : (K, 2, 2) arrays
        Normalised coordinates of both ends in frames both cameras see.
    threshold : float
        Sampson distance threshold (normalised units, squared).

    Returns
    -------
    E : (3, 3) or None
    swap : (K,) bool
        True where end 0 of ``a`` matches end 1 of ``b``.
    good : (K,) bool
        Frames consistent with ``E`` and unambiguous.
    """
    K = len(na)
    none = (None, np.zeros(K, bool), np.zeros(K, bool))
    if K < 4:
        return none
    ha, hb = _h(na), _h(nb)
    hb_sw = hb[:, ::-1]
    best, best_E = -1, None
    needed, it = iterations, 0
    while it < needed:
        it += 1
        pick = rng.choice(K, 3, replace=False)
        for mask in range(4):
            sw = np.array([False, bool(mask & 1), bool(mask & 2)])
            bb = np.where(sw[:, None, None], nb[pick][:, ::-1], nb[pick]).reshape(-1, 2)
            for E in _essentials(na[pick].reshape(-1, 2), bb, float(np.sqrt(threshold))):
                score = int(_unambiguous(*_scores(E, ha, hb, hb_sw), threshold).sum())
                if score > best:
                    best, best_E = score, E
                    w = max(score / K, 1e-3) ** 3  # adaptive stop, 99.9 % confidence
                    needed = min(iterations, max(20, int(np.ceil(
                        np.log(1e-3) / np.log1p(-min(w, 0.999))))))
    if best_E is None:
        return none
    E = best_E
    for _ in range(2):  # refit on every frame the hypothesis explains
        d0, d1 = _scores(E, ha, hb, hb_sw)
        inl = _unambiguous(d0, d1, threshold)
        if inl.sum() < 4:
            break
        bb = np.where((d1 < d0)[inl][:, None, None], nb[inl][:, ::-1], nb[inl]).reshape(-1, 2)
        E2, _ = cv2.findEssentialMat(na[inl].reshape(-1, 2), bb, np.eye(3), method=cv2.RANSAC,
                                     prob=0.999, threshold=float(np.sqrt(threshold)))
        if E2 is None:
            break
        E = E2[:3]
    d0, d1 = _scores(E, ha, hb, hb_sw)
    return E, d1 < d0, _unambiguous(d0, d1, threshold)


def label_ends(cams: list[Camera], ends: NDArray, threshold_px: float = 2.0,
               seed: int = 0) -> NDArray:
    """Make end 0 the same physical marker in every camera.

    Parameters
    ----------
    cams : list of Camera
        Intrinsics.
    ends : (C, K, 2, 2) array
        Per camera and frame set, the two blobs (x, y); NaN = not seen.
    threshold_px : float
        Epipolar consistency threshold, pixels.
    seed : int
        RANSAC seed.

    Returns
    -------
    (C, K, 2, 2) array
        Ends re-ordered; observations that could not be labelled set to NaN.
    """
    rng = np.random.default_rng(seed)
    C = len(cams)
    seen = np.isfinite(ends).all(axis=(2, 3))
    norm = np.full(ends.shape, np.nan)
    for c in range(C):
        if seen[c].any():
            norm[c, seen[c]] = cams[c].normalized(ends[c, seen[c]].reshape(-1, 2)).reshape(-1, 2, 2)
    out = np.full(ends.shape, np.nan)
    order = list(np.argsort(-seen.sum(axis=1)))
    first = order.pop(0)
    out[first, seen[first]] = ends[first, seen[first]]  # one end only: which is unknown
    labelled = {first}
    while order:
        # the unlabelled camera sharing most frames with the labelled ones
        shared = {c: max(int((seen[c] & seen[d]).sum()) for d in labelled) for c in order}
        c = max(order, key=lambda k: shared[k])
        order.remove(c)
        decided = np.zeros(ends.shape[1], bool)
        for d in sorted(labelled, key=lambda d: -int((seen[c] & seen[d]).sum())):
            both = seen[c] & np.isfinite(out[d]).all(axis=(1, 2)) & ~decided
            idx = np.nonzero(both)[0]
            if len(idx) < 8:
                continue
            f = 0.5 * (cams[c].K[0, 0] + cams[d].K[0, 0])
            nd = np.where(_is_swapped(out[d, idx], ends[d, idx])[:, None, None],
                          norm[d, idx][:, ::-1], norm[d, idx])
            _, swap, good = pair_assignment(nd, norm[c, idx], (threshold_px / f) ** 2, rng)
            sel = idx[good]
            out[c, sel] = np.where(swap[good][:, None, None], ends[c, sel][:, ::-1], ends[c, sel])
            decided[sel] = True
        # frames no labelled camera sees: arbitrary but fixed labels (others label against them)
        alone = seen[c] & ~decided & ~np.any([seen[d] for d in labelled], axis=0)
        out[c, alone] = ends[c, alone]
        labelled.add(c)
    return out


def _is_swapped(labelled: NDArray, raw: NDArray) -> NDArray:
    """Whether the labelled ends are the raw ends in swapped order, per frame."""
    return np.all(np.isclose(labelled[:, 0], raw[:, 1]), axis=1) & ~np.all(
        np.isclose(labelled[:, 0], raw[:, 0]), axis=1)


@dataclass(frozen=True)
class WandCalibration:
    """Outcome of :func:`calibrate_wand`.

    Attributes
    ----------
    rig : Rig
        Reference camera at the origin, metres.
    bundle : BundleResult
    wand_lengths : (W,) array
        Reconstructed wand length per used frame set, metres.
    frames_used : (W,) int
        Frame-set indices used.
    wand_length : float
        Nominal length, metres.
    ends_3d : (W, 2, 3) array
        Wand ends triangulated with the final cameras, per used frame set.
    """

    rig: Rig
    bundle: BundleResult
    wand_lengths: NDArray
    frames_used: NDArray
    wand_length: float
    ends_3d: NDArray

    def summary(self) -> str:
        """Human report: per-camera RMS and wand-length error."""
        err = (self.wand_lengths - self.wand_length) * 1000
        lines = [f"wand: {len(self.frames_used)} frame sets with >= 2 cameras seeing both ends; "
                 f"length {np.mean(self.wand_lengths) * 1000:.2f} mm (nominal "
                 f"{self.wand_length * 1000:.2f}), error RMS {np.sqrt(np.mean(err ** 2)):.2f} mm, "
                 f"max {np.max(np.abs(err)):.2f} mm"]
        for name, rms in self.bundle.rms_per_camera.items():
            lines.append(f"  {name}: reprojection RMS {rms:.3f} px")
        if self.bundle.dropped:
            lines.append(f"  {self.bundle.dropped} outlier observations dropped")
        return "\n".join(lines)


def calibrate_wand(cams: list[Camera], reference: str, ends: NDArray, wand_length: float, *,
                   refine_intrinsics: bool = False, label: bool = True,
                   max_length_error: float = 0.05, seed: int = 0) -> WandCalibration:
    """Extrinsics of every camera from wand observations.

    Parameters
    ----------
    cams : list of Camera
        Intrinsics of each camera (R, t ignored).
    reference : str
        Reference camera name (placed at the origin).
    ends : (C, K, 2, 2) array
        Blob positions per camera and frame set, NaN = not seen.
    wand_length : float
        Distance between the markers, metres.
    refine_intrinsics : bool
        Let the bundle adjustment refine fx, fy, cx, cy.
    label : bool
        Resolve which end is which (:func:`label_ends`); False if ``ends`` are already
        consistently ordered.
    max_length_error : float
        Relative RMS wand-length error above which the wand data are called
        inconsistent (wrong ``wand_length`` units, a marker mistaken, cameras moved).

    Raises
    ------
    CalibrationError
        Bad length, no usable frame sets, a camera seeing nothing or never overlapping,
        inconsistent wand lengths.
    """
    if not (np.isfinite(wand_length) and wand_length > 0):
        raise CalibrationError(f"--wand-length must be a positive number of metres, "
                               f"got {wand_length}")
    names = [c.name for c in cams]
    if reference not in names:
        raise CalibrationError(f"reference camera {reference!r} is not among {', '.join(names)}")
    ref = names.index(reference)
    ends = np.asarray(ends, dtype=float)
    both = np.isfinite(ends).all(axis=(2, 3))
    for c, name in enumerate(names):
        if not both[c].any():
            raise CalibrationError(f"camera {name} never sees both wand markers "
                                   f"({ends.shape[1]} frame sets); check its exposure and that "
                                   f"the LEDs are the brightest things in view")
    if label:
        ends = label_ends(cams, ends, seed=seed)
        both = np.isfinite(ends).all(axis=(2, 3))
    use = both.sum(axis=0) >= 2
    if use.sum() < 10:
        raise CalibrationError(
            f"only {int(use.sum())} frame sets where at least two cameras see both wand markers "
            f"(need 10); each camera alone: " + ", ".join(
                f"{n} {int(both[c].sum())}" for c, n in enumerate(names)))
    frames = np.nonzero(use)[0]
    e = ends[:, frames]  # (C, W, 2, 2)
    x = e.reshape(len(cams), -1, 2)  # point 2w + end
    R, t, X, _ = initial_poses(cams, ref, x)
    pairs = np.arange(2 * len(frames)).reshape(-1, 2)
    d = np.linalg.norm(X[pairs[:, 0]] - X[pairs[:, 1]], axis=1)
    s = wand_length / np.nanmedian(d)
    t = [ti * s for ti in t]
    X = X * s
    X = np.where(np.isfinite(X), X, np.nanmedian(X, axis=0))
    obs = Observations.from_array(x)
    result = bundle_adjust(cams, ref, R, t, X, obs, wand_pairs=pairs, wand_length=wand_length,
                           refine_intrinsics=refine_intrinsics)
    # wand lengths from triangulating with the final cameras (independent of the length term)
    kept = np.full_like(x, np.nan)
    o = result.observations
    kept[o.cam, o.point] = o.xy
    X_final, _ = triangulate(result.cameras, kept)
    lengths = np.linalg.norm(X_final[pairs[:, 0]] - X_final[pairs[:, 1]], axis=1)
    ok = np.isfinite(lengths)
    lengths, frames = lengths[ok], frames[ok]
    ends_3d = X_final.reshape(-1, 2, 3)[ok]
    rel = np.sqrt(np.mean((lengths - wand_length) ** 2)) / wand_length
    if rel > max_length_error:
        raise CalibrationError(
            f"inconsistent wand lengths: RMS error {rel * 100:.1f} % of {wand_length} m after "
            f"bundle adjustment; check --wand-length (metres), that only the two LEDs are lit, "
            f"and that no camera moved during the recording")
    rig = Rig(tuple(result.cameras), reference)
    return WandCalibration(rig, result, lengths, frames, wand_length, ends_3d)
