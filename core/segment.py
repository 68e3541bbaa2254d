"""Silhouette of the studied arm in one camera view (thesis section 4.6.1-4.6.3).

Steps, each a small function:

1. :class:`BackgroundModel` -- learned from the session's background frames,
   then frozen (thesis 4.6.1: "background is learned during the first 10
   seconds ... Then background is considered as static").  Shadows are
   labelled and removed.
2. Skin model, evaluated only on foreground pixels:

   * :func:`thesis_hsv_skin` -- eq. 4.1, literally (see its notes on scales);
   * :func:`chroma_skin_prior` -- a luminance-independent hue / chroma gate;
   * :class:`SkinModel` -- the prior refined per session by a Gaussian fitted
     in normalised (r, g) to the foreground's own skin pixels (iterated, blended over
     frames), so a very light or very dark subject gets their own model;
   * :func:`recover_skin_outline` -- the outline pixels that mix skin and the
     wall behind it (the skin test rejects their in-between colour), unmixed
     per pixel against the learned background (``skin_unmix_outline``; off
     by default, see :class:`~limbscope.core.params.EngineParams`).

3. :func:`clean_mask` -- opening, closing, hole filling, small components out.
4. :func:`remove_head` -- removes the head and neck (the thickest part of
   the person's foreground near its top, lab "up" from the calibration),
   then :func:`isolate_arm` picks the studied arm among the remaining skin
   components by the rules documented there (3D hints, previous frame
   checked against the body midline, studied side, elongation), joins again
   an arm the head removal cut in two where it passed in front of the face or
   neck, and
   :func:`split_limbs` cuts the chosen component into limbs where limbs
   touch or cross (a forearm across the other arm, the arm in front of the
   other shoulder), the same rules picking among the limbs.

Shadows: the shadow test also takes light skin in front of a lighter wall for
shadow; :func:`rescue_shadowed_skin` gives such pixels back when the
per-session skin model accepts them and their chromaticity differs from the
wall's (a cast shadow keeps the wall's).

Known limits (measured on the phantom): a hand on or in front of the face is
removed with the head unless the 3D stage passes its prediction (``hints``);
two limbs meeting end to end (the hand on the other shoulder, an L) are one
limb to :func:`split_limbs`; skin-coloured clothing or furniture inside the
foreground is skin to the chroma models.

Everything is numpy / OpenCV; images are BGR ``uint8 (H, W, 3)``; masks are
``uint8 (H, W)`` with 0 / 255.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import cv2
import numpy as np
from limbscope.core.medial import skeleton_graph, skeleton_nodes, thin_silhouette
from limbscope.core.params import EngineParams
from numpy.typing import NDArray
from scipy.sparse import csgraph

__all__ = [
    "BackgroundModel",
    "SkinModel",
    "Segmentation",
    "thesis_hsv_skin",
    "chroma_skin_prior",
    "skin_mask",
    "rescue_shadowed_skin",
    "recover_skin_outline",
    "clean_mask",
    "isolate_arm",
    "split_limbs",
    "side_direction",
    "up_direction",
    "lab_direction",
    "remove_head",
    "segment_view",
]


def _check_image(image: NDArray, name: str = "image") -> NDArray:
    if (
        not isinstance(image, np.ndarray)
        or image.dtype != np.uint8
        or image.ndim != 3
        or image.shape[2] != 3
    ):
        raise ValueError(
            f"{name}: expected a BGR uint8 array of shape (H, W, 3), got "
            f"{getattr(image, 'dtype', type(image))} {getattr(image, 'shape', '')}"
        )
    return image


# ---------------------------------------------------------------------------
# 1. background
# ---------------------------------------------------------------------------
class BackgroundModel:
    """Static background learned from background frames; shadows removed.

    ``kind="mog2"`` uses ``cv2.createBackgroundSubtractorMOG2(detectShadows=True)``
    (the thesis' KadewTraKuPong-Bowden mixture [54] lives in ``cv2.bgsegm``,
    which opencv-headless lacks; MOG2 is its successor with the same shadow
    test).  It learns with OpenCV's automatic rate over the background frames
    and is then frozen (``learningRate=0``).  ``kind="gaussian"`` keeps one
    Gaussian per pixel and channel (mean and standard deviation of the
    background frames, floored at ``bg_min_sigma``) and applies the same
    brightness/colour-distortion shadow test; it is several times faster.

    Parameters
    ----------
    params : EngineParams
    """

    def __init__(self, params: EngineParams | None = None) -> None:
        self.params = params or EngineParams()
        self.kind = self.params.background
        self._mog: cv2.BackgroundSubtractorMOG2 | None = None
        self._mean: NDArray | None = None
        self._mean_u8: NDArray | None = None
        self._thresh_u8: NDArray | None = None
        self._planes: tuple[NDArray, NDArray, NDArray, NDArray] | None = None
        self._shape: tuple[int, ...] | None = None

    @property
    def ready(self) -> bool:
        """True once :meth:`learn` has seen at least one frame."""
        return self._shape is not None

    def learn(self, frames: Iterable[NDArray]) -> BackgroundModel:
        """Learn the background from an iterable of BGR frames (the session's background frames).

        Raises
        ------
        ValueError
            If no frame is given or the frames differ in size.
        """
        frames = [_check_image(f, "background frame") for f in frames]
        if not frames:
            raise ValueError("background frames: none given (background_frames must be >= 1)")
        shape = frames[0].shape
        if any(f.shape != shape for f in frames):
            raise ValueError("background frames: frames differ in size")
        self._shape = shape
        self._mean_u8 = None
        p = self.params
        if self.kind == "mog2":
            mog = cv2.createBackgroundSubtractorMOG2(
                history=max(2, len(frames)), varThreshold=p.bg_var_threshold, detectShadows=True
            )
            mog.setShadowThreshold(p.shadow_tau)
            for f in frames:
                mog.apply(f)  # automatic learning rate 1/min(n, history)
            self._mog = mog
        else:
            stack = np.stack(frames).astype(np.float32)
            self._mean = stack.mean(axis=0)
            sigma = np.maximum(stack.std(axis=0), p.bg_min_sigma)
            k = float(np.sqrt(p.bg_var_threshold))
            self._mean_u8 = np.clip(np.round(self._mean), 0, 255).astype(np.uint8)
            self._thresh_u8 = np.clip(np.round(k * sigma), 1, 255).astype(np.uint8)
            # the shadow test's per-pixel constants, as contiguous planes (float32, the
            # same operations as the per-pixel formula, so the same values)
            mb, mg, mr = (np.ascontiguousarray(self._mean[..., c]) for c in range(3))
            self._planes = (mb, mg, mr, mb * mb + mg * mg + mr * mr + 1e-6)
        return self

    def foreground(self, image: NDArray) -> NDArray:
        """Foreground mask of one frame, shadows removed (model stays frozen).

        Returns
        -------
        (H, W) uint8
            255 where foreground, 0 for background and shadow.
        """
        return self.foreground_and_shadow(image)[0]

    def foreground_and_shadow(self, image: NDArray) -> tuple[NDArray, NDArray]:
        """Foreground mask of one frame and the pixels the shadow test took out of it.

        Returns
        -------
        foreground, shadow : (H, W) uint8
            255 where foreground (shadows removed), resp. where a pixel differs
            from the background but was labelled shadow.
        """
        _check_image(image)
        if self._shape is None:
            raise RuntimeError("BackgroundModel.foreground called before learn()")
        if image.shape != self._shape:
            raise ValueError(
                f"image: size {image.shape} differs from the background frames' {self._shape}"
            )
        if self._mog is not None:
            raw = self._mog.apply(image, learningRate=0)
            fg = cv2.compare(raw, 255, cv2.CMP_EQ)
            return fg, cv2.compare(raw, 127, cv2.CMP_EQ)  # 127 = shadow
        return self._gaussian_foreground(image)

    def background_image(self) -> NDArray:
        """The learned background, BGR uint8 ``(H, W, 3)`` (the per-pixel mean, or MOG2's)."""
        if self._shape is None:
            raise RuntimeError("BackgroundModel.background_image called before learn()")
        if self._mean_u8 is None:
            self._mean_u8 = self._mog.getBackgroundImage()
        return self._mean_u8

    def _gaussian_foreground(self, image: NDArray) -> tuple[NDArray, NDArray]:
        """Per-channel test |I - mu| > k sigma (k = sqrt(bg_var_threshold)), then the shadow test.

        The test runs in uint8 OpenCV arithmetic over the whole image; the
        shadow test (brightness ratio in [shadow_tau, 1), colour distortion
        below ``shadow_chroma``, Horprasert et al. 1999, as MOG2's) only on the
        candidate pixels: densely over their bounding box when it is compact,
        else on the list of candidate pixels (the same float32 arithmetic per
        pixel either way, so the same result).
        """
        diff = cv2.absdiff(image, self._mean_u8)
        fg3 = cv2.compare(diff, self._thresh_u8, cv2.CMP_GT)
        # any channel over its threshold: the grey level of a 0/255 image is > 0 exactly then
        fg = cv2.compare(cv2.cvtColor(fg3, cv2.COLOR_BGR2GRAY), 0, cv2.CMP_GT)
        sh = np.zeros_like(fg)
        n = cv2.countNonZero(fg)
        if n == 0:
            return fg, sh
        x, y, w, h = cv2.boundingRect(fg)
        if w * h <= 3 * n:
            box = (slice(y, y + h), slice(x, x + w))
            px = cv2.split(image[box].astype(np.float32))
            shadow = self._shadow(*px, *(q[box] for q in self._planes))
            shadow &= fg[box] > 0
            fg[box][shadow] = 0
            sh[box][shadow] = 255
            return fg, sh
        idx = np.flatnonzero(fg.ravel())
        px = [c.ravel()[idx].astype(np.float32) for c in cv2.split(image)]
        shadow = self._shadow(*px, *(q.ravel()[idx] for q in self._planes))
        fg.reshape(-1)[idx[shadow]] = 0
        sh.reshape(-1)[idx[shadow]] = 255
        return fg, sh

    def _shadow(self, b, g, r, mb, mg, mr, den) -> NDArray:
        """Shadow test per pixel (float32 arrays of one shape; ``den = |mu|^2 + 1e-6``).

        ``alpha = (b mb + g mg + r mr) / den``, ``cd2 = |(b, g, r) - alpha mu|^2 / den``,
        evaluated in place in that order (``b``, ``g``, ``r`` are overwritten).
        """
        p = self.params
        t = np.multiply(g, mg)
        alpha = np.multiply(b, mb)
        alpha += t
        alpha += np.multiply(r, mr, out=t)
        alpha /= den
        for c, mc in ((b, mb), (g, mg), (r, mr)):
            c -= np.multiply(alpha, mc, out=t)  # the colour distortion, per channel
            c *= c
        b += g
        b += r
        b /= den
        return (alpha >= p.shadow_tau) & (alpha < 1.0) & (b < p.shadow_chroma**2)


# ---------------------------------------------------------------------------
# 2. skin
# ---------------------------------------------------------------------------
def thesis_hsv_skin(image: NDArray) -> NDArray:
    """Thesis eq. 4.1, the HSV skin rule, applied literally.

    ``S <= 21, V >= 2.5 S, 158 <= H + V <= 400, H + V > 13 S, H > 0.2 V, H > 4 S``.

    Scales: the thesis does not state them, and the source it cites ([55],
    Jones & Rehg) is a histogram classifier, not this rule.  We read H in
    degrees ``[0, 360)`` (OpenCV's 8-bit H in ``[0, 180)`` doubled) and S, V in
    OpenCV's ``[0, 255]``.  Note: under every standard scale we tried (H in
    [0,1], [0,100], [0,180), [0,255], [0,360); S and V in [0,1], [0,100],
    [0,255]) the rule accepts at most 1 of the 10 Monk Skin Tone scale colours,
    so it is kept for fidelity only (``skin_filter="thesis_hsv"``); the
    thesis preset uses :func:`chroma_skin_prior` instead.

    Parameters
    ----------
    image : (H, W, 3) uint8 BGR, or (N, 1, 3) pixel list

    Returns
    -------
    (H, W) bool
    """
    hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV).astype(np.float32)
    h = hsv[..., 0] * 2.0
    s = hsv[..., 1]
    v = hsv[..., 2]
    hv = h + v
    # thesis eq. 4.1
    return (
        (s <= 21)
        & (v >= 2.5 * s)
        & (hv >= 158)
        & (hv <= 400)
        & (hv > 13 * s)
        & (h > 0.2 * v)
        & (h > 4 * s)
    )


def chroma_skin_prior(pixels: NDArray, params: EngineParams | None = None) -> NDArray:
    """Luminance-independent skin gate on hue and normalised chroma.

    Skin of every tone, lit by near-white light, has red as its largest
    channel and a hue between slightly magenta and yellow; darker skin has
    lower *value*, not a different hue.  The gate therefore ignores brightness
    (beyond a floor that makes hue measurable) and keeps pixels with

    * hue in ``[skin_hue_min_deg, skin_hue_max_deg]`` (R the largest channel),
    * normalised chroma ``(max - min) / max`` in ``[skin_min_chroma, skin_max_chroma]``
      (greys and whites out; fully saturated paints and fabrics out),
    * ``max(R, G, B) >= skin_min_value``.

    Parameters
    ----------
    pixels : (..., 3) uint8 BGR
    params : EngineParams, optional

    Returns
    -------
    (...) bool
    """
    p = params or EngineParams()
    px = pixels.astype(np.float32)
    b, g, r = px[..., 0], px[..., 1], px[..., 2]
    mx = np.maximum(np.maximum(r, g), b)
    mn = np.minimum(np.minimum(r, g), b)
    c = mx - mn
    ok = (
        (r >= mx)
        & (mx >= p.skin_min_value)
        & (c >= p.skin_min_chroma * mx)
        & (c <= p.skin_max_chroma * mx)
    )
    # hue when R is the maximum: 60 * (G - B) / C, in (-60, 60]
    hue = 60.0 * (g - b) / np.maximum(c, 1e-6)
    return ok & (hue >= p.skin_hue_min_deg) & (hue <= p.skin_hue_max_deg)


def _rg(pixels: NDArray) -> NDArray:
    """(N, 3) uint8 BGR -> (N, 2) float32 normalised chromaticity (r, g) * 255.

    ``r = R / (R + G + B)``, ``g = G / (R + G + B)``: independent of the
    light's intensity, unlike (Cr, Cb), which shrink toward neutral on dark
    pixels (dark skin and a warm white wall have nearly the same CrCb).
    """
    px = pixels.reshape(-1, 3).astype(np.float32)
    # the channel sum of uint8 pixels is an integer <= 765: exact in float32 in any order
    tot = px[:, 0] + px[:, 1]
    tot += px[:, 2]
    np.maximum(tot, 1.0, out=tot)
    out = px[:, 2:0:-1] / tot[:, None]
    out *= 255.0
    return out


class SkinModel:
    """Skin classifier for one camera: fixed rule, prior, or per-session adaptive Gaussian.

    With ``skin_filter="adaptive"`` each frame's foreground pixels accepted by
    :func:`chroma_skin_prior` give a Gaussian in normalised (r, g) of their dominant
    colour cluster (histogram mode, then ``skin_adapt_iterations`` truncated
    refits, so skin-coloured clothing or furniture in the minority drops
    out), blended with the previous frames' estimate.  Pixels are skin when
    they pass the prior *and* lie within the
    Mahalanobis radius.  Chromaticity (r, g) does not depend on luminance, so the
    model adapts to the subject's tone rather than assuming one.

    Parameters
    ----------
    params : EngineParams
    blend : float
        Weight of the current frame's fit in the running estimate.
    """

    def __init__(self, params: EngineParams | None = None, blend: float = 0.3) -> None:
        self.params = params or EngineParams()
        self.blend = float(blend)
        self.mean: NDArray | None = None  # (2,)
        self.cov: NDArray | None = None  # (2, 2)

    def classify(self, pixels: NDArray, update: bool = True) -> NDArray:
        """Skin test of a list of foreground pixels.

        Parameters
        ----------
        pixels : (N, 3) uint8 BGR
        update : bool
            Adaptive model: refit (and blend) the Gaussian on these pixels
            first; False tests them against the current model only.

        Returns
        -------
        (N,) bool
        """
        kind = self.params.skin_filter
        if len(pixels) == 0:
            return np.zeros(0, dtype=bool)
        if kind == "none":
            return np.ones(len(pixels), dtype=bool)
        if kind == "thesis_hsv":
            return thesis_hsv_skin(pixels.reshape(-1, 1, 3)).reshape(-1)
        prior = chroma_skin_prior(pixels, self.params)
        if kind == "chroma":
            return prior
        return self._adaptive(pixels, prior, update)

    def _adaptive(self, pixels: NDArray, prior: NDArray, update: bool = True) -> NDArray:
        p = self.params
        # only the prior's pixels are fitted and tested: their chromaticity alone is needed
        rg = _rg(pixels[prior])
        if update and len(rg) >= p.skin_min_samples:
            step = max(1, len(rg) // 4000)  # a regular subsample is enough for 5 numbers
            mean, cov = _robust_gaussian(rg[::step], p.skin_adapt_iterations)
            if self.mean is not None:
                mean = (1 - self.blend) * self.mean + self.blend * mean
                cov = (1 - self.blend) * self.cov + self.blend * cov
            self.mean, self.cov = mean, cov
        if self.mean is None:
            return prior
        out = prior.copy()
        out[prior] = _mahalanobis2(rg, self.mean, self.cov) <= p.skin_mahalanobis**2
        return out


def _robust_gaussian(x: NDArray, iterations: int) -> tuple[NDArray, NDArray]:
    """Gaussian of the dominant colour cluster of ``x`` (N, 2) in (r, g) * 255.

    Starts at the mode of a lightly blurred 2D histogram (so a skin-coloured
    minority -- wood, a beige wall -- does not pull the estimate), then
    refits mean and covariance on the points within 2.5 Mahalanobis units.
    """
    q = np.clip((x * 0.25).astype(np.int64), 0, 63)  # x >= 0: truncation is floor(x / 4)
    hist = np.bincount(q[:, 0] * 64 + q[:, 1], minlength=64 * 64).reshape(64, 64)
    hist = cv2.GaussianBlur(hist.astype(np.float32), (5, 5), 1.0)
    i, j = np.unravel_index(int(np.argmax(hist)), hist.shape)
    mean = np.array([i * 4 + 2.0, j * 4 + 2.0])
    cov = np.eye(2) * 16.0
    last = None
    for _ in range(max(1, iterations)):
        sel = _mahalanobis2(x, mean, cov) <= 2.5**2
        if int(sel.sum()) < 10:
            break
        if last is not None and np.array_equal(sel, last):
            break  # converged: refitting the same points gives the same Gaussian
        last = sel
        mean, cov = _fit_gaussian(x[sel])
        cov = cov * 1.3  # a 2.5-sigma truncated sample underestimates the spread
    return mean, cov


def _fit_gaussian(x: NDArray) -> tuple[NDArray, NDArray]:
    mean = x.mean(axis=0).astype(np.float64)
    # (2, N) rows made contiguous first: np.cov of the strided transpose took 3x longer
    # (the same value: np.cov copies its input either way)
    xt = np.ascontiguousarray(x.T, dtype=np.float64)
    cov = np.cov(xt) + np.eye(2) * 1.0  # floor: 1 grey level^2 (quantisation)
    return mean, cov


def _mahalanobis2(x: NDArray, mean: NDArray, cov: NDArray) -> NDArray:
    inv = np.linalg.inv(cov)
    d0 = x[:, 0] - np.float32(mean[0])
    d1 = x[:, 1] - np.float32(mean[1])
    return (
        np.float32(inv[0, 0]) * d0 * d0
        + np.float32(2 * inv[0, 1]) * d0 * d1
        + np.float32(inv[1, 1]) * d1 * d1
    )


def skin_mask(
    image: NDArray, foreground: NDArray | None, skin_model: SkinModel, half: bool = False
) -> NDArray:
    """Skin test of an image's foreground pixels (thesis 4.6.2: foreground AND skin).

    The image is first smoothed (5 x 5 Gaussian, sigma 1; with ``half`` a 2 x 2
    area average to half resolution instead): on very dark skin the channel
    differences are a few grey levels, the size of sensor noise, and the
    smoothing restores a stable hue.  Only foreground pixels are classified
    (fast, and the adaptive model learns from them alone).  With ``half`` the
    classification runs at half resolution and is brought back by nearest
    neighbour and ANDed with the full-resolution foreground, so the
    silhouette's outline against the background keeps full resolution; only
    the skin / clothing border is 2-px quantised.

    Parameters
    ----------
    image : (H, W, 3) uint8 BGR
    foreground : (H, W) uint8 0/255, or None for every pixel

    Returns
    -------
    (H, W) uint8 0/255
    """
    _check_image(image)
    H, W = image.shape[:2]
    fg = foreground
    if half and H >= 4 and W >= 4:
        small = cv2.resize(image, (W // 2, H // 2), interpolation=cv2.INTER_AREA)
        fg_small = None
        if fg is not None:
            fg_small = cv2.resize(fg, (W // 2, H // 2), interpolation=cv2.INTER_AREA)
            fg_small = cv2.compare(fg_small, 0, cv2.CMP_GT)
        sk = _classify_image(small, fg_small, skin_model)
        up = cv2.resize(sk, (W // 2 * 2, H // 2 * 2), interpolation=cv2.INTER_NEAREST)
        out = np.zeros((H, W), np.uint8)
        out[: up.shape[0], : up.shape[1]] = up
        return out if fg is None else cv2.bitwise_and(out, fg)
    return _classify_image(cv2.GaussianBlur(image, (5, 5), 1.0), fg, skin_model)


def rescue_shadowed_skin(
    image: NDArray,
    shadow: NDArray,
    background: BackgroundModel,
    skin_model: SkinModel,
    params: EngineParams | None = None,
) -> NDArray:
    """The shadow-labelled pixels that are skin: skin in front of a lighter background.

    The shadow test (brightness ratio in ``[shadow_tau, 1)``, small colour
    distortion relative to the background's brightness) also takes light,
    low-chroma skin in front of a light grey wall for its shadow: the skin is
    darker than the wall and its colour distortion, scaled by the wall's
    brightness, is small.  A cast shadow keeps the chromaticity of the surface
    it falls on; skin in front of a non-skin surface does not.  A shadow pixel
    is therefore given back to the foreground when (a) the per-session skin
    model accepts it (without learning from it) and (b) its normalised
    chromaticity (r, g) * 255 lies at least ``shadow_skin_min_shift`` from the
    background's at that pixel.  Colours are those of the pixel's 2 x 2 cell
    mean (what the half-resolution skin test sees; sensor noise in (r, g) is a
    few units on single pixels).  The rescued set is then opened with the
    clean-up's opening kernel (``open_frac``): what comes back are regions of
    shaded skin, not the one- or two-pixel rims of mixed skin and wall colour
    along a lit limb's outline (measured on the default phantom: such rims
    and shaded-face specks were most of the rescued pixels, and the ragged
    outline they gave cost elbow detections).  ``shadow_rescue_open_px`` sets the
    opening's size apart from the clean-up's (0, the default, uses ``open_frac``);
    on light-lab4 motion 1 (no opening), 3 and 7 px all measured worse than the
    clean-up's 5 px (coverage 22/60/45, 48/52/44, 49/47/50 against 55/57/44).

    Only with the adaptive skin model, once it has been fitted: the chroma
    prior alone accepts shadows on warm surfaces (wood, beige walls).

    Parameters
    ----------
    image : (H, W, 3) uint8 BGR
    shadow : (H, W) uint8 0/255, from :meth:`BackgroundModel.foreground_and_shadow`

    Returns
    -------
    (H, W) uint8 0/255 of the rescued pixels (a subset of ``shadow``).
    """
    p = params or skin_model.params
    out = np.zeros_like(shadow)
    if p.skin_filter != "adaptive" or skin_model.mean is None:
        return out
    nz = cv2.findNonZero(shadow)  # C speed: the shadow is a few thousand pixels of a frame
    if nz is None:
        return out
    nz = nz.reshape(-1, 2)
    xs, ys = nz[:, 0], nz[:, 1]
    H, W = shadow.shape
    # the pixel's 2 x 2 cell (clamped at the last row / column of an odd-sized image)
    y0 = np.minimum(ys & ~1, H - 2) if H >= 2 else ys
    x0 = np.minimum(xs & ~1, W - 2) if W >= 2 else xs
    dy = (np.minimum(y0 + 1, H - 1) - y0) * W
    dx = np.minimum(x0 + 1, W - 1) - x0
    flat = image.reshape(-1, 3)
    i = y0 * W + x0
    acc = flat.take(i, axis=0).astype(np.uint16)
    acc += flat.take(i + dx, axis=0)
    i += dy
    acc += flat.take(i, axis=0)
    acc += flat.take(i + dx, axis=0)
    acc += 2
    acc >>= 2
    cell = acc.astype(np.uint8)
    ok = skin_model.classify(cell, update=False)
    if not ok.any():
        return out
    ys, xs = ys[ok], xs[ok]
    d = _rg(cell[ok]) - _rg(background.background_image().reshape(-1, 3).take(ys * W + xs, axis=0))
    far = np.einsum("ij,ij->i", d, d) >= np.float32(p.shadow_skin_min_shift) ** 2
    out[ys[far], xs[far]] = 255
    k = p.shadow_rescue_open_px or p.scaled((W, H)).open_px
    if k > 1 and far.any():
        # a strip thinner than the clean-up's opening is a rim of mixed skin / wall pixels
        # along a lit limb's outline, not shaded skin: only whole regions come back
        x, y, w, h = cv2.boundingRect(out)
        x0, y0 = max(0, x - k), max(0, y - k)
        box = (slice(y0, min(H, y + h + k)), slice(x0, min(W, x + w + k)))
        out[box] = cv2.morphologyEx(out[box], cv2.MORPH_OPEN, _ellipse(k))
    return out


def recover_skin_outline(
    image: NDArray,
    skin: NDArray,
    candidates: NDArray,
    background_image: NDArray,
    params: EngineParams | None = None,
    image_size: tuple[int, int] | None = None,
) -> NDArray:
    """Skin pixels along the skin mask's outline that are mixtures of skin and background.

    Along a limb's outline a pixel sees partly the skin and partly the wall
    behind it; at half resolution the skin test sees 2 x 2 of them.  Its
    colour lies between the two, with the hue and chroma of neither, so the
    skin test rejects it: a very dark limb before a light wall lost a band
    of 1-4 px on each side (0.14-0.25 of its pixels, dark-ring3 phantom).
    :func:`segment_view` runs it with ``skin_unmix_outline`` (off by default).
    Per pixel the two colours are known: the background's ``b`` (the learned
    background image) and the skin's ``s`` (mean of the skin mask's pixels
    within ``skin_edge_frac`` of the diagonal; only pixels of regions the
    clean-up keeps -- opened, at least ``min_component_frac`` of the image --
    so that a speck the skin test let through, on a dark shoe or in a
    shadow, does not grow into a blob of its own colour that passes the
    clean-up: the recovery adds no component).  The pixel's colour ``c`` is
    unmixed along the line between them, ``alpha = (c - b).(s - b) / |s - b|^2``;
    it is skin when the skin covers the majority (``alpha >=
    skin_edge_min_alpha``; up to ``skin_edge_max_alpha``, beyond 1 the
    skin's own shading), its colour lies near that line (distance at most
    ``skin_edge_max_residual |s - b| + skin_edge_noise``: clothing or another
    surface next to the skin is off it), and the two colours differ enough to unmix
    (``|s - b| >= skin_edge_min_contrast`` grey levels).  A cast shadow on the
    wall is darker than the wall along ``b`` itself, not toward the skin, and
    stays out -- unless the skin's colour is itself near a darkened wall's
    (light, low-chroma skin before a light wall, where the background model
    takes the skin for shadow): then the skin-wall line runs along the shadow
    line and a light cast shadow unmixes as half skin.  Two opt-in guards
    (off by default, measured on the phantom and not yet better on all three
    variants, see :class:`~limbscope.core.params.EngineParams`):
    ``skin_edge_shadow_line`` leaves out pixels within ``skin_edge_noise`` of
    the background's shadow segment ``t b``, ``t`` in ``[shadow_tau, 1)``
    (what the background model could call a shadow; very dark skin is on the
    same line but below ``shadow_tau``, so its mixtures of more than about
    ``(1 - shadow_tau) / (1 - t_skin)`` skin stay in), and
    ``skin_edge_skip_concave`` leaves out the pixels the closing of the skin
    by the band's disc adds (between two skin parts, e.g. the corner between
    hand and forearm: not an outline against the background).

    Parameters
    ----------
    image : (H, W, 3) uint8 BGR
    skin : (H, W) uint8 0/255, the skin mask
    candidates : (H, W) uint8 0/255
        Pixels that may be given back (foreground and shadow-labelled pixels).
    background_image : (H, W, 3) uint8 BGR, the background at the same pixels
    image_size : (width, height), optional
        Size of the full image when these are crops of it (sets the band width).

    Returns
    -------
    (H, W) uint8 0/255: the recovered pixels (not in ``skin``).
    """
    p = params or EngineParams()
    H, W = skin.shape
    w, h = image_size or (W, H)
    r = max(1, int(round(p.skin_edge_frac * math.hypot(w, h))))
    out = np.zeros_like(skin)
    k = 2 * r + 1
    # the skin regions the clean-up keeps (opened, components of at least min_component_px):
    # specks of a dark shoe or a shadow the skin test let through would otherwise grow into
    # blobs of their own colour, large enough to pass the clean-up
    px = p.scaled((w, h))
    if px.open_px > 1:
        seed = cv2.morphologyEx(skin, cv2.MORPH_OPEN, _ellipse(px.open_px))
    else:
        seed = skin.copy()
    seed = _without_small(seed, px.min_component_px)
    near = cv2.dilate(seed, _ellipse(k))
    cand = cv2.bitwise_and(cv2.subtract(candidates, skin), near)
    if p.skin_edge_skip_concave:
        # pixels enclosed between two skin parts within the band (a concave corner, the gap
        # between hand and forearm) are not outline pixels against the background: the
        # closing of the seed by the band's disc marks them
        cand = cv2.subtract(cand, cv2.morphologyEx(seed, cv2.MORPH_CLOSE, _ellipse(k)))
    nz = cv2.findNonZero(cand)
    if nz is None:
        return out
    xs, ys = nz.reshape(-1, 2).T
    # window sums of the seed's colours (B, G, R) and its pixel count at the candidates,
    # from one 4-channel integral image
    on = cv2.threshold(seed, 0, 1, cv2.THRESH_BINARY)[1]
    ii = cv2.integral(cv2.merge([*cv2.split(cv2.bitwise_and(image, image, mask=seed)), on]))
    ii = ii.reshape(-1, 4)
    y0, y1 = np.maximum(ys - r, 0) * (W + 1), np.minimum(ys + r + 1, H) * (W + 1)
    x0, x1 = np.maximum(xs - r, 0), np.minimum(xs + r + 1, W)
    win = ii[y1 + x1] - ii[y0 + x1] - ii[y1 + x0] + ii[y0 + x0]  # (N, 4) int32
    ok = win[:, 3] > 0
    xs, ys, win = xs[ok], ys[ok], win[ok].astype(np.float32)
    sk = win[:, :3] / win[:, 3:]
    b = background_image[ys, xs].astype(np.float32)
    d = sk - b
    n2 = np.einsum("ij,ij->i", d, d)
    e = image[ys, xs].astype(np.float32) - b
    alpha = np.einsum("ij,ij->i", e, d) / np.maximum(n2, 1e-6)
    res2 = np.einsum("ij,ij->i", e, e) - alpha * alpha * n2
    keep = (
        (n2 >= np.float32(p.skin_edge_min_contrast) ** 2)
        & (alpha >= p.skin_edge_min_alpha)
        & (alpha <= p.skin_edge_max_alpha)
        & (res2 <= (np.float32(p.skin_edge_max_residual) * np.sqrt(n2) + p.skin_edge_noise) ** 2)
    )
    if p.skin_edge_shadow_line:
        # a cast shadow is the background's colour scaled, t b, with t in [shadow_tau, 1)
        # (the background model's shadow test): a pixel within noise of that segment may be
        # one, whatever the unmixing says.  When the skin's colour is itself near a darkened
        # background's (light, low-chroma skin before a light wall) the skin-background line
        # runs along the shadow segment and a shadow unmixes as skin.  (Very dark skin is on
        # the same line but below shadow_tau: its mixtures of more than about half skin are
        # darker than any shadow the model labels, and stay in.)
        c = e + b
        bb = np.maximum(np.einsum("ij,ij->i", b, b), 1e-6)
        t = np.einsum("ij,ij->i", c, b) / bb
        off2 = np.einsum("ij,ij->i", c, c) - t * t * bb
        keep &= (off2 > np.float32(p.skin_edge_noise) ** 2) | (t < p.shadow_tau) | (t >= 1.0)
    out[ys[keep], xs[keep]] = 255
    return out


def _classify_image(smooth: NDArray, foreground: NDArray | None, skin_model: SkinModel) -> NDArray:
    flat = smooth.reshape(-1, 3)
    if foreground is None:
        idx = np.arange(flat.shape[0])
    else:
        idx = np.flatnonzero(foreground.ravel())
    out = np.zeros(flat.shape[0], np.uint8)
    if idx.size:
        out[idx[skin_model.classify(flat[idx])]] = 255
    return out.reshape(smooth.shape[:2])


# ---------------------------------------------------------------------------
# 3. clean-up
# ---------------------------------------------------------------------------
def _ellipse(k: int) -> NDArray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))


def fill_holes(mask: NDArray) -> NDArray:
    """Fill holes of a 0/255 mask (regions of 0 not connected to the border)."""
    h, w = mask.shape
    pad = np.zeros((h + 2, w + 2), np.uint8)
    pad[1:-1, 1:-1] = mask
    flood = pad.copy()
    cv2.floodFill(flood, None, (0, 0), 255)
    holes = cv2.bitwise_not(flood)[1:-1, 1:-1]
    return cv2.bitwise_or(mask, holes)


def clean_mask(
    mask: NDArray, params: EngineParams | None = None, image_size: tuple[int, int] | None = None
) -> NDArray:
    """Silhouette clean-up: opening, closing, hole filling, small components removed.

    Kernel sizes are fractions of the image diagonal (``open_frac``,
    ``close_frac``); components smaller than ``min_component_frac`` of the
    image area are dropped (thesis 4.6.3: noise from hair and lighting).

    Parameters
    ----------
    mask : (H, W) uint8 0/255 or bool
    image_size : (width, height), optional
        Size of the full image when ``mask`` is a crop of it (sets the kernels).

    Returns
    -------
    (H, W) uint8 0/255
    """
    p = params or EngineParams()
    if mask.dtype == np.uint8:
        m = cv2.compare(mask, 0, cv2.CMP_NE)
    else:
        m = np.where(mask, 255, 0).astype(np.uint8)
    px = p.scaled(image_size or (m.shape[1], m.shape[0]))
    if px.open_px > 1:
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, _ellipse(px.open_px))
    if px.close_px > 1:
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, _ellipse(px.close_px))
    return _without_small(fill_holes(m), px.min_component_px)


def _without_small(m: NDArray, min_px: int) -> NDArray:
    """``m`` (0/255, changed in place) without its components smaller than ``min_px``."""
    n, labels, stats = _components(m)
    keep = stats[:, cv2.CC_STAT_AREA] >= min_px
    keep[0] = False
    drop = np.flatnonzero(~keep[1:]) + 1
    if drop.size > 16:
        return np.where(keep, 255, 0).astype(np.uint8)[labels]
    for i in drop:  # a few specks: clear them in their boxes
        x, y, w, h = (int(v) for v in stats[i, :4])
        m[y : y + h, x : x + w][labels[y : y + h, x : x + w] == i] = 0
    return m


def _components(mask: NDArray) -> tuple[int, NDArray, NDArray]:
    """``cv2.connectedComponentsWithStats`` (8-connected) of a 0/255 mask: n, labels, stats.

    Labels are 16-bit where OpenCV's provisional-label bound allows it (half
    the memory traffic of 32-bit; the same labels and stats).
    """
    h, w = mask.shape
    ltype = cv2.CV_16U if ((h + 1) // 2) * ((w + 1) // 2) + 1 < 65535 else cv2.CV_32S
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8, ltype=ltype)
    return n, labels, stats


# ---------------------------------------------------------------------------
# 4. isolation of the studied arm
# ---------------------------------------------------------------------------
def lab_direction(camera: object, axis: NDArray, depth_m: float = 2.5) -> NDArray | None:
    """Image direction of a lab-frame axis, seen ``depth_m`` in front of the camera.

    Projects a 0.1 m lab segment along ``axis`` starting on the optical axis.
    Works with any object with ``has_extrinsics``, ``centre``, ``R`` and
    ``project`` (core.camera.Camera).

    Returns
    -------
    (2,) unit vector in pixels, or None without extrinsics or when degenerate.
    """
    if camera is None or not getattr(camera, "has_extrinsics", False):
        return None
    x0 = np.asarray(camera.centre) + depth_m * np.asarray(camera.R)[2]
    pts = camera.project(np.array([x0, x0 + 0.1 * np.asarray(axis, float)]))
    d = pts[1] - pts[0]
    n = float(np.hypot(*d))
    if not np.isfinite(n) or n < 1e-6:
        return None
    return d / n


def side_direction(camera: object, side: str, depth_m: float = 2.5) -> NDArray | None:
    """Image direction of the studied side: lab ``+x`` for a right arm, ``-x`` for a left."""
    if side not in ("right", "left"):
        raise ValueError(f"side: expected 'right' or 'left', got {side!r}")
    sgn = 1.0 if side == "right" else -1.0
    return lab_direction(camera, np.array([sgn, 0.0, 0.0]), depth_m)


def up_direction(camera: object, depth_m: float = 2.5) -> NDArray | None:
    """Image direction of lab ``+z`` (up; FORMATS.md fixes z up)."""
    return lab_direction(camera, np.array([0.0, 0.0, 1.0]), depth_m)


def remove_head(
    skin: NDArray,
    foreground: NDArray | None = None,
    up_dir: NDArray | None = None,
    params: EngineParams | None = None,
    image_size: tuple[int, int] | None = None,
    protect: NDArray | None = None,
    avoid: NDArray | None = None,
    prior: tuple[NDArray, float] | None = None,
    fit: list[str] | None = None,
    template: tuple[NDArray, NDArray] | None = None,
) -> tuple[NDArray, tuple[NDArray, float] | None]:
    """Remove the head and neck from a skin mask (face and neck are skin too).

    Rule: the head is the thickest part of the *trunk* near its top.  The
    trunk is the part of the person (foreground, hair included, closed and
    filled) at least ``head_trunk_ratio`` typical limb radii thick (median
    distance value on the skin mask's ridge) that holds the person's thickest
    point, grown back by that radius: torso, neck and head (a neck is thicker
    than a limb), but not a hand raised above the head, which hangs on a
    wrist thinner than a limb.  The head centre is the distance-transform
    maximum of the foreground within the top ``head_top_frac`` of the trunk's
    extent along ``up_dir`` (lab up from the calibration; image up when None),
    the extent measured without ``avoid`` (the previous frame's arm: a hand
    held on the head tops the trunk).  It counts as a head only if its radius
    is at least ``head_radius_ratio`` times the limb radius.  When the top
    ``head_top_frac`` of the whole person holds a point that thick outside the
    trunk and outside the skin, that is the head (hair whose face and neck,
    as light as the wall, dropped out of the foreground; a raised hand is
    skin), removed without the trunk bound.  Removed from the
    skin, within the trunk (grown by the clean-up kernel: the nose): the band
    above the neck base (``neck_length_scale`` head radii below the centre,
    along ``-up_dir``) within ``head_half_width_scale`` head radii either
    side of the head's vertical -- the whole head with the face, which
    protrudes from the skull's inscribed circle, and the neck; the shoulders
    lie lower or farther out, and a hand raised over the head, outside the
    trunk, stays.

    With a ``prior`` head (this view's recent heads), a head whose radius is
    not within ``head_prior_ratio`` of the prior radius (either way) or whose
    centre lies more than ``head_prior_shift`` prior radii from the prior
    centre is not this head (a forearm across the face swells the fitted
    circle and drags it to the arm; a hand raised over the head tops the
    trunk): the head is then the foreground point at least ``1 /
    head_prior_ratio`` prior radii thick that is nearest the prior centre,
    its radius capped at the prior radius (the arm merged with the head
    thickens it); with no such point within ``head_prior_ratio`` prior radii
    of the prior centre, the head found without the prior stands.  With a
    ``template`` (the head-and-neck skin removed in a recent frame whose arm
    stayed clear of the face), only its pixels, moved to this head's centre
    and grown by the clean-up kernel, are removed: a forearm across the face
    keeps what lies outside the face's outline.  The template is moved to the
    prior centre (a head centre fitted with the arm against the face is drawn
    towards the arm), or to this head's centre when there is no prior.

    Limits: a forearm held in front of the face is part of the trunk there
    and is cut where it crosses the head band; a neck thinner than the limbs
    in the foreground leaves the head out of the trunk.

    Parameters
    ----------
    skin : (H, W) uint8 0/255
    foreground : (H, W) uint8 0/255, optional (default: the skin mask itself)
    protect : (H, W) uint8 0/255, optional
        Pixels never removed (the arm where the 3D prediction put it: a hand
        on the head stays part of the arm).
    avoid : (H, W) uint8 0/255, optional
        Pixels that are not the head's top (the previous frame's arm mask).
    prior : ((2,) centre, radius), optional
        The head expected in this frame (pixels of ``skin``).
    fit : list, optional
        Receives how the head was found: ``"measured"`` (no prior, or
        consistent with it), ``"prior"`` (the thick point nearest the prior
        centre), ``"inconsistent"`` (far from the prior, nothing near it), or
        ``"none"``.
    template : ((H, W) uint8 0/255, (2,) centre), optional
        Head-and-neck pixels of a recent frame (pixels of ``skin``) and that
        frame's head centre.

    Returns
    -------
    mask : (H, W) uint8 0/255 without head and neck
    head : ((2,) centre, radius) or None when no head was found
    """
    p = params or EngineParams()
    up = _image_up(up_dir)
    body = skin if foreground is None else cv2.bitwise_or(foreground, skin)
    x, y, w, h = cv2.boundingRect(body)
    if w < 3 or h < 3:
        return skin, None
    # measured at half resolution (a head is tens of pixels across): 4x less work
    f = 2 if min(w, h) >= 40 else 1
    sw, sh = max(1, w // f), max(1, h // f)
    crop = np.zeros((sh + 2, sw + 2), np.uint8)
    crop[1:-1, 1:-1] = _shrink(body[y : y + h, x : x + w], sw, sh)
    # the raw foreground has holes (eyes, hair highlights): close and fill before measuring
    k_close = p.scaled(image_size or skin.shape[::-1]).close_px
    crop = fill_holes(cv2.morphologyEx(crop, cv2.MORPH_CLOSE, _ellipse(k_close // f | 1)))
    dt = cv2.distanceTransform(crop, cv2.DIST_L2, 3)[1:-1, 1:-1]
    sk = skin[y : y + h, x : x + w]
    sk_small = _shrink(sk, sw, sh)
    dts = cv2.distanceTransform(sk_small, cv2.DIST_L2, 3)
    ridge = (dts >= cv2.dilate(dts, np.ones((3, 3), np.uint8))) & (dts > 1.5 / f)
    if not ridge.any():
        return skin, None
    limb_r = float(np.median(dts[ridge]))
    # the trunk: the part of the person at least head_trunk_ratio limb radii thick that
    # holds its thickest point (torso or head); the neck is thicker than a limb, a wrist
    # thinner, so a raised hand (as thick as the head's lower bound) falls out of it
    core = cv2.compare(dt, max(p.head_trunk_ratio * limb_r, 1.0), cv2.CMP_GE)
    _, _, _, top = cv2.minMaxLoc(dt)
    n, labels, _ = _components(core)
    if n <= 1 or labels[top[1], top[0]] == 0:
        return skin, None
    trunk = cv2.compare(labels, int(labels[top[1], top[0]]), cv2.CMP_EQ)
    r_t = int(math.ceil(p.head_trunk_ratio * limb_r))
    trunk = cv2.bitwise_and(cv2.dilate(trunk, _ellipse(2 * r_t + 1)), crop[1:-1, 1:-1])
    search = trunk
    if avoid is not None:
        # a hand held against the head joins the trunk and may top it: not where the arm was
        gone = cv2.dilate(_shrink(avoid[y : y + h, x : x + w], sw, sh), _ellipse(2 * r_t + 1))
        left = cv2.subtract(trunk, gone)
        if cv2.countNonZero(left):
            search = left
    across_dir = np.array([-up[1], up[0]])
    band = cv2.bitwise_and(_top_band(search, up, across_dir, p.head_top_frac), search)
    _, r_h, _, loc = cv2.minMaxLoc(dt, mask=band)
    # the person's top, trunk or not: there the head is hair the trunk lost (a face and
    # neck as light as the wall, missing from the foreground) unless it is skin (a hand)
    person = crop[1:-1, 1:-1]
    _, r_a, _, loc_a = cv2.minMaxLoc(dt, mask=_top_band(person, up, across_dir, p.head_top_frac))
    lost = (
        r_a >= p.head_radius_ratio * limb_r
        and not trunk[loc_a[1], loc_a[0]]
        and not sk_small[loc_a[1], loc_a[0]]
    )
    if lost:
        r_h, loc = r_a, loc_a
    found = r_h > 0 and r_h >= p.head_radius_ratio * limb_r
    r_h *= f
    c = np.array((loc[0] * f + (f - 1) / 2, loc[1] * f + (f - 1) / 2), float)
    how = "measured" if found else "none"
    if prior is not None:
        pc, pr = np.asarray(prior[0], float) - [x, y], float(prior[1])
        consistent = (
            found
            and 1 / p.head_prior_ratio <= r_h / pr <= p.head_prior_ratio
            and float(np.hypot(*(c - pc))) <= p.head_prior_shift * pr
        )
        if not consistent:
            near = _near_prior(dt, pc, pr, f, p.head_prior_ratio)
            if near is not None:
                c, r_h, (i, j) = near
                r_h = min(r_h, pr)
                lost = not trunk[j, i]
                how = "prior"
            elif found:
                how = "inconsistent"
    if fit is not None:
        fit.append(how)
    if how == "none":
        return skin, None
    # the head-and-neck band: from above the head down to the neck base, +- half-width
    # (the whole head with the face, which protrudes from the skull's inscribed circle);
    # within the trunk (a hand raised over the head is not cut off), with a margin for the nose
    (lo, hi), (lo_x, hi_x) = _head_band_limits(c, r_h, up, across_dir, p)
    kill = _band(w, h, up, across_dir, lo, hi)
    side = _band(w, h, across_dir, up, lo_x, hi_x)
    kill = cv2.bitwise_and(kill, side)
    if not lost:
        near = cv2.dilate(trunk, _ellipse(k_close // f | 1))
        near = cv2.resize(near, (sw * f, sh * f), interpolation=cv2.INTER_NEAREST)
        if near.shape != (h, w):
            near = cv2.copyMakeBorder(
                near, 0, h - near.shape[0], 0, w - near.shape[1], cv2.BORDER_REPLICATE
            )
        kill = cv2.bitwise_and(kill, near)
    if template is not None:
        # the face's outline seen before, where this head is now (a forearm over the face
        # keeps its parts beyond it)
        anchor = c + [x, y] if prior is None else np.asarray(prior[0], float)
        d = anchor - np.asarray(template[1], float)
        shift = np.float32([[1, 0, d[0] - x], [0, 1, d[1] - y]])
        moved = cv2.warpAffine(template[0], shift, (w, h), flags=cv2.INTER_NEAREST)
        kill = cv2.bitwise_and(kill, cv2.dilate(moved, _ellipse(k_close | 1)))
    if protect is not None:
        kill = cv2.bitwise_and(kill, cv2.bitwise_not(protect[y : y + h, x : x + w]))
    out = skin.copy()
    out[y : y + h, x : x + w] = cv2.bitwise_and(sk, cv2.bitwise_not(kill))
    return out, (c + np.array([x, y], float), float(r_h))


def _head_band_limits(
    c: NDArray, r: float, up: NDArray, across: NDArray, p: EngineParams
) -> tuple[tuple[float, float], tuple[float, float]]:
    """:func:`remove_head`'s head-and-neck band around head ``c``, radius ``r``: its extent
    along ``up`` (neck base to above the head) and along ``across`` (either side)."""
    along = (float(c @ up) - p.neck_length_scale * r, float(c @ up) + 4 * r)
    side = (
        float(c @ across) - p.head_half_width_scale * r,
        float(c @ across) + p.head_half_width_scale * r,
    )
    return along, side


def head_band(
    head: tuple[NDArray, float], up_dir: NDArray | None, params: EngineParams | None = None
) -> NDArray:
    """(4, 2) image polygon of the head-and-neck band :func:`remove_head` cleared for
    ``head`` (centre, radius): where the studied arm, crossing the face or neck, may have
    been cut away with the head."""
    p = params or EngineParams()
    up = _image_up(up_dir)
    across = np.array([-up[1], up[0]])
    (lo, hi), (lo_x, hi_x) = _head_band_limits(np.asarray(head[0], float), head[1], up, across, p)
    return np.array(
        [lo * up + lo_x * across, lo * up + hi_x * across,
         hi * up + hi_x * across, hi * up + lo_x * across]
    )


def _near_prior(
    dt: NDArray, centre: NDArray, radius: float, f: int, ratio: float
) -> tuple[NDArray, float, tuple[int, int]] | None:
    """The point of ``dt`` (distance transform at 1/``f`` scale) at least ``radius / ratio``
    thick (full-scale pixels) nearest ``centre``, within ``ratio * radius`` of it: full-scale
    position, thickness and (column, row) in ``dt``; None when there is none."""
    ys, xs = np.nonzero(dt * f >= radius / ratio)
    if not len(xs):
        return None
    pts = np.column_stack([xs, ys]) * f + (f - 1) / 2
    d = np.hypot(*(pts - centre).T)
    k = int(np.argmin(d))
    if d[k] > ratio * radius:
        return None
    return pts[k].astype(float), float(dt[ys[k], xs[k]]) * f, (int(xs[k]), int(ys[k]))


def _shrink(m: NDArray, w: int, h: int) -> NDArray:
    if m.shape == (h, w):
        return m
    return cv2.compare(cv2.resize(m, (w, h), interpolation=cv2.INTER_AREA), 127, cv2.CMP_GT)


def _top_band(mask: NDArray, up: NDArray, across: NDArray, frac: float) -> NDArray:
    """The band of ``mask``'s frame holding the top ``frac`` of its extent along ``up``.

    The extent is measured on the outline (cheaper than all pixels).
    """
    cs, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    height = np.vstack([c.reshape(-1, 2) for c in cs]).astype(float) @ up
    top = height.max() - frac * (height.max() - height.min())
    return _band(mask.shape[1], mask.shape[0], up, across, top, height.max() + 1)


def _image_up(up_dir: NDArray | None) -> NDArray:
    """The lab's up direction in the image (:func:`up_direction`), image up when None."""
    return np.array([0.0, -1.0]) if up_dir is None else np.asarray(up_dir, float)


def _band(w: int, h: int, d: NDArray, e: NDArray, lo: float, hi: float) -> NDArray:
    """(h, w) uint8 mask of the pixels p with lo <= p . d <= hi (d, e orthonormal)."""
    big = 4.0 * (w + h)
    quad = np.array([lo * d - big * e, lo * d + big * e, hi * d + big * e, hi * d - big * e])
    m = np.zeros((h, w), np.uint8)
    cv2.fillConvexPoly(m, np.round(quad * 16).astype(np.int32), 255, lineType=cv2.LINE_8, shift=4)
    return m


def isolate_arm(
    skin: NDArray,
    *,
    hints_px: NDArray | None = None,
    previous: NDArray | None = None,
    side_dir: NDArray | None = None,
    midline_px: NDArray | None = None,
    params: EngineParams | None = None,
    cut: NDArray | None = None,
    up_dir: NDArray | None = None,
) -> tuple[NDArray, str]:
    """Keep the skin component that is the studied arm.

    Rules, in order (the first that applies decides):

    1. ``hints_px`` (e.g. the 3D stage's predicted joints projected into this
       view): the component holding most hint points (within 3 % of the image
       diagonal).
    2. ``previous`` arm mask (temporal continuity): the component overlapping
       it most -- unless ``side_dir`` and ``midline_px`` (the head centre) are
       given and that component does not reach past the body's midline
       toward the studied side: the studied arm always starts at the studied
       shoulder, beyond the midline, even when its hand crosses the body, so
       a component wholly on the other side is the other arm, and tracking
       that locked onto it is dropped.
    3. ``side_dir`` (the studied side's image direction from the calibration,
       :func:`side_direction`): among components at least 20 % of the largest,
       the one reaching farthest toward the studied side (its extreme pixel
       along ``side_dir``) -- the arm extends away from the body on its side,
       the head is central and the other arm is on the opposite side.
    4. Otherwise the most elongated of the components at least 20 % of the
       largest (second-moment axis ratio): arms are long, heads round.

    With ``cut`` (the skin pixels :func:`remove_head` took, the head and neck) and
    ``params``, a limb that the head removal cut in two is joined again before that:
    another component whose end at the cut faces the chosen one's end at the cut, with
    cut skin between them and one of them coming from below the head (``up_dir``, lab
    up; image up when None), joins it with the cut pixels between the two ends (see
    :func:`_rejoin_cut`).  Otherwise an upper arm passing under the face leaves a
    shoulder stub and a forearm-and-hand piece, and the previous-frame rule keeps
    whichever the last frame held, for as long as the arm stays there.

    With ``params`` the chosen component is then split into limbs where limbs
    touch or cross (:func:`split_limbs`), and the same rules, in the same
    order, pick the studied arm among its limbs.

    Parameters
    ----------
    skin : (H, W) uint8 0/255 cleaned skin-and-foreground mask

    Returns
    -------
    mask : (H, W) uint8 0/255
        The chosen component (all zeros when there is none).
    rule : str
        Which rule decided, or why nothing was chosen.
    """
    n, labels, stats = _components(skin)
    if n <= 1:
        return np.zeros_like(skin), "no skin component"
    areas = stats[1:, cv2.CC_STAT_AREA]
    cand = [i + 1 for i in range(n - 1)]
    if n == 2:
        return _split_pick(
            cv2.compare(labels, 1, cv2.CMP_EQ),
            "single component",
            params,
            hints_px,
            previous,
            side_dir,
            midline_px,
        )
    pick, rule = None, ""
    if hints_px is not None and len(hints_px):
        pick, rule = _pick_by_hints(labels, hints_px, skin.shape), "hints"
    if pick is None and previous is not None and previous.any():
        ov = np.bincount(labels[previous > 0].ravel(), minlength=n)[1:]
        if ov.max() > 0:
            pick, rule = int(np.argmax(ov)) + 1, "previous frame"
            if side_dir is not None and midline_px is not None:
                mid = float(np.asarray(midline_px, float) @ np.asarray(side_dir, float))
                if _extreme(labels, stats[pick], pick, side_dir) < mid:
                    pick, rule = None, ""
    big = [i for i in cand if areas[i - 1] >= 0.2 * areas.max()]
    if pick is None and side_dir is not None:
        best = {i: _extreme(labels, stats[i], i, side_dir) for i in big}
        pick = max(big, key=lambda i: best[i])
        rule = "studied side"
    if pick is None:
        pick = max(big, key=lambda i: _elongation(labels == i))
        rule = "most elongated"
    comp = cv2.compare(labels, int(pick), cv2.CMP_EQ)
    if cut is not None and params is not None and params.head_cut_join_deg > 0:
        joined = _rejoin_cut(labels, int(pick), cut, params, up_dir)
        if joined is not None:
            comp, rule = joined, rule + "; rejoined across the head cut"
    return _split_pick(
        comp,
        rule,
        params,
        hints_px,
        previous,
        side_dir,
        midline_px,
    )


def _cut_end(piece: NDArray, near_cut: NDArray) -> tuple[NDArray, NDArray, NDArray] | None:
    """A component's end at the head cut: its pixels touching the cut (``near_cut``, the cut
    grown by one pixel), their centre, and the unit direction out of the component there
    (from the centre of the component's pixels within the end's extent of it)."""
    end = cv2.bitwise_and(piece, near_cut)
    ys, xs = np.nonzero(end)
    if len(xs) < 2:
        return None
    pts = np.column_stack([xs, ys]).astype(float)
    c = pts.mean(axis=0)
    reach = max(2.0, float(np.hypot(*(pts.max(axis=0) - pts.min(axis=0)))))
    disc = np.zeros_like(piece)
    cv2.circle(disc, (int(round(c[0])), int(round(c[1]))), int(math.ceil(reach)), 255, -1)
    ys, xs = np.nonzero(cv2.bitwise_and(piece, disc))
    u = c - np.array([xs.mean(), ys.mean()])
    n = float(np.hypot(*u))
    if n < 1e-6:
        return None
    return end, c, u / n


def _rejoin_cut(
    labels: NDArray, pick: int, cut: NDArray, p: EngineParams, up_dir: NDArray | None = None
) -> NDArray | None:
    """Component ``pick`` joined with the component the head removal cut off it, or None.

    A component that touches ``cut`` continues ``pick`` across it when

    * each one's end at the cut (:func:`_cut_end`) points at the other's within
      ``head_cut_join_deg`` (two arms cut at the neck point down and outwards at their
      cuts, not at each other);
    * at least ``head_cut_join_fill`` of the convex hull of the two ends, outside the two
      components, is cut skin (a limb passing in front of the face or neck is skin all the
      way; a bridge from a raised arm to the other arm's shoulder crosses clothing);
    * one of the two ends lies on the cut's lowest level along ``up_dir`` (the neck base):
      the limb's root, the shoulder, is below the head, so the join restores a limb from its
      shoulder side.  Two distal pieces (an elbow and a hand beside the head, the shoulder
      hidden behind it) are not joined: the joined forearm alone was taken for a whole arm,
      shoulder at the elbow (measured on light-lab4, cam1, where the wrong orientation then
      stayed for the rest of the session).

    The most aligned such component joins, with the cut pixels within that hull (the limb
    through the band, not the face or neck beside it).
    """
    near_cut = cv2.dilate(cut, np.ones((3, 3), np.uint8))
    touching = np.unique(labels[near_cut > 0])
    touching = [int(i) for i in touching if i > 0]
    if pick not in touching or len(touching) < 2:
        return None
    own = cv2.compare(labels, pick, cv2.CMP_EQ)
    a = _cut_end(own, near_cut)
    if a is None:
        return None
    up = _image_up(up_dir)
    ys, xs = np.nonzero(cut)
    bottom = float((np.column_stack([xs, ys]) @ up).min()) + 1.5  # the neck base's level

    def from_below(end: NDArray) -> bool:
        ys, xs = np.nonzero(end)
        return float((np.column_stack([xs, ys]) @ up).min()) <= bottom

    a_below = from_below(a[0])
    cos_max = math.cos(math.radians(p.head_cut_join_deg))
    best, best_cos = None, -2.0
    for i in touching:
        if i == pick:
            continue
        other = cv2.compare(labels, i, cv2.CMP_EQ)
        b = _cut_end(other, near_cut)
        if b is None:
            continue
        g = b[1] - a[1]
        d = float(np.hypot(*g))
        if d < 1e-6:
            continue
        g /= d
        worst = min(float(a[2] @ g), float(-(b[2] @ g)))
        if worst < cos_max or worst <= best_cos:
            continue
        ys, xs = np.nonzero(cv2.bitwise_or(a[0], b[0]))
        hull = cv2.convexHull(np.column_stack([xs, ys]).astype(np.int32))
        bridge = np.zeros_like(own)
        cv2.fillConvexPoly(bridge, hull, 255)
        gap = cv2.subtract(bridge, cv2.bitwise_or(own, other))
        fill = cv2.countNonZero(cv2.bitwise_and(gap, cut)) / max(1, cv2.countNonZero(gap))
        if fill >= p.head_cut_join_fill and (a_below or from_below(b[0])):
            best, best_cos = (other, bridge), worst
    if best is None:
        return None
    other, bridge = best
    return cv2.bitwise_or(cv2.bitwise_or(own, other), cv2.bitwise_and(bridge, cut))


def _split_pick(
    comp: NDArray,
    rule: str,
    params: EngineParams | None,
    hints_px: NDArray | None,
    previous: NDArray | None,
    side_dir: NDArray | None,
    midline_px: NDArray | None,
) -> tuple[NDArray, str]:
    """The chosen component, or its limb that :func:`isolate_arm`'s rules pick."""
    if params is None:
        return comp, rule
    pieces = split_limbs(comp, params)
    if len(pieces) == 1:
        return comp, rule
    k, why = None, ""
    if hints_px is not None and len(hints_px):
        lab = np.zeros(comp.shape, np.int32)
        for i, m in enumerate(pieces):  # overlaps go to the later piece: only votes near them
            lab[m > 0] = i + 1
        k = _pick_by_hints(lab, hints_px, comp.shape)
        k, why = (None, "") if k is None else (k - 1, "hints")
    if k is None and previous is not None and previous.any():
        ov = [cv2.countNonZero(cv2.bitwise_and(m, previous)) for m in pieces]
        if max(ov) > 0:
            k, why = int(np.argmax(ov)), "previous frame"
            if side_dir is not None and midline_px is not None:
                mid = float(np.asarray(midline_px, float) @ np.asarray(side_dir, float))
                if _mask_extreme(pieces[k], side_dir) < mid:
                    k, why = None, ""
    if k is None and side_dir is not None:
        k, why = int(np.argmax([_mask_extreme(m, side_dir) for m in pieces])), "studied side"
    if k is None:
        k, why = int(np.argmax([_elongation(m > 0) for m in pieces])), "most elongated"
    return pieces[k], f"{rule}; limb {k + 1}/{len(pieces)} by {why}"


def _mask_extreme(m: NDArray, d: NDArray) -> float:
    cs, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    pts = np.vstack([c.reshape(-1, 2) for c in cs]).astype(float)
    return float((pts @ np.asarray(d, float)).max())


def split_limbs(mask: NDArray, params: EngineParams | None = None) -> list[NDArray]:
    """Split one skin component into limbs where limbs touch or cross.

    Two limbs that touch or overlap in the image (a forearm across the other
    arm, the studied arm in front of the other shoulder) make one component
    whose skeleton branches where they meet; the thesis' longest branch then
    runs from one limb into the other.  A limb runs *through* such a junction
    nearly straight (good continuation), the limb it touches leaves it at an
    angle.  Rule:

    * the skeleton (the same downsampled Zhang-Suen thinning as the medial
      line) has ends and junctions (crossing number); an end is a *limb end*
      when its branch is at least ``limb_branch_radii`` junction radii long
      (shorter ones are thumbs, fingers, bumps, and are kept with any limb);
    * with at most two limb ends there is nothing to split: ``[mask]``;
    * otherwise every skeleton path between two limb ends that turns by at most
      ``limb_turn_deg`` at each junction it passes (directions over two
      junction radii either side) is a limb; the straightest first (then the
      longest), a path half covered by an accepted limb is a duplicate (the
      two halves of an X); each limb end left over is a limb from it to the
      nearest accepted one (the stem of a T);
    * each limb's mask is the component less the discs (distance-transform
      radius) of the other limbs' skeleton pixels, its own discs kept, and
      only the connected part holding its skeleton.

    When no path passes its junctions straight (three limbs meeting in a Y),
    the component is returned whole.  Limits: two limbs meeting end to end
    (a hand on the other shoulder, an L) stay one limb; a limb end whose
    branch is shorter than ``limb_branch_radii`` junction radii (a shoulder
    end next to a wide blob) is not a limb end, so a face joined at the
    shoulder is not cut off (measured on the phantom, default motion, 2 of
    250 frames).

    Parameters
    ----------
    mask : (H, W) uint8 0/255, one component

    Returns
    -------
    list of (H, W) uint8 0/255 masks, ``[mask]`` when it is one limb.
    """
    p = params or EngineParams()
    t = thin_silhouette(mask, p)
    if t is None or min(t.box[2:]) < 3:
        return [mask]
    (x, y, w, h), pad = t.box, t.pad
    crop, f, small, sk = t.crop, t.factor, t.small, t.skeleton
    ends, junc = skeleton_nodes(sk)
    if np.count_nonzero(ends) <= 2 or not junc.any():
        return [mask]
    xs, ys, g = skeleton_graph(sk)
    n = len(xs)
    index = np.full(sk.shape, -1, np.int64)
    index[ys, xs] = np.arange(n)
    rad = cv2.distanceTransform(small, cv2.DIST_L2, 3)[ys, xs].astype(float)
    e_id, j_id = index[ends], index[junc]
    dj, _, src = csgraph.dijkstra(
        g, directed=False, indices=j_id, min_only=True, return_predecessors=True
    )
    limb = [
        int(e)
        for e in e_id
        if np.isfinite(dj[e]) and dj[e] >= p.limb_branch_radii * max(rad[src[e]], 1.0)
    ]
    if len(limb) <= 2:
        return [mask]
    limb = sorted(limb, key=lambda e: -dj[e])[:8]  # more limbs than that: the longest
    dist, pred = csgraph.dijkstra(g, directed=False, indices=limb, return_predecessors=True)
    # a shortest path can cut past a junction pixel diagonally: its 3 x 3 neighbourhood counts
    is_j = cv2.dilate(junc.astype(np.uint8), np.ones((3, 3), np.uint8))[ys, xs] > 0
    pts = np.stack([xs, ys], axis=1).astype(float)
    paths = []
    for a in range(len(limb)):
        prev = pred[a].tolist()
        for b in range(a + 1, len(limb)):
            if not np.isfinite(dist[a, limb[b]]):
                continue
            path = [limb[b]]
            while path[-1] != limb[a]:
                path.append(prev[path[-1]])
            path = np.array(path[::-1])
            turn = _max_turn(pts[path], is_j[path], rad[path])
            if turn <= p.limb_turn_deg:
                paths.append((turn, -float(dist[a, limb[b]]), path))
    if not paths:
        return [mask]
    paths.sort(key=lambda t: t[:2])
    pieces: list[NDArray] = []
    covered = np.zeros(n, bool)
    for _, _, path in paths:
        if covered[path].mean() >= 0.5:
            continue
        pieces.append(path)
        covered[path] = True
    left = [e for e in limb if not covered[e]]
    if left:
        _, back, _ = csgraph.dijkstra(
            g,
            directed=False,
            indices=np.flatnonzero(covered),
            min_only=True,
            return_predecessors=True,
        )
        back = back.tolist()
        for e in left:
            stub = [e]
            while not covered[stub[-1]] and back[stub[-1]] >= 0:
                stub.append(back[stub[-1]])
            pieces.append(np.array(stub))
            covered[stub] = True
    if len(pieces) <= 1:
        return [mask]

    def discs(ids: NDArray) -> NDArray:
        m = np.zeros_like(crop)
        for i in ids:
            c = (int(round((xs[i] + 0.5) * f - 0.5)), int(round((ys[i] + 0.5) * f - 0.5)))
            cv2.circle(m, c, int(math.ceil((rad[i] + 1.0) * f)), 255, -1)
        return m

    own = [discs(pc) for pc in pieces]
    out = []
    for i, pc in enumerate(pieces):
        others = np.setdiff1d(np.concatenate([q for j, q in enumerate(pieces) if j != i]), pc)
        m = cv2.subtract(crop, cv2.subtract(discs(others), own[i]))
        k, labels, stats = _components(m)
        if k > 2:
            ov = np.bincount(labels[own[i] > 0].ravel(), minlength=k)[1:]
            m = cv2.compare(labels, int(np.argmax(ov)) + 1, cv2.CMP_EQ)
        full = np.zeros_like(mask)
        full[y : y + h, x : x + w] = m[pad:-pad, pad:-pad]
        out.append(full)
    return out


def _max_turn(pts: NDArray, at_junction: NDArray, rad: NDArray) -> float:
    """Largest turn (degrees) of a skeleton path at its junctions, over 2 radii either side."""
    worst = 0.0
    last = len(pts) - 1
    for k in np.flatnonzero(at_junction):
        m = max(2, int(math.ceil(2.0 * rad[k])))
        i0, i1 = max(0, k - m), min(last, k + m)
        if i0 == k or i1 == k:
            continue
        u, v = pts[k] - pts[i0], pts[i1] - pts[k]
        c = float(u @ v) / max(float(np.hypot(*u) * np.hypot(*v)), 1e-9)
        worst = max(worst, math.degrees(math.acos(min(1.0, max(-1.0, c)))))
    return worst


def _extreme(labels: NDArray, stat: NDArray, i: int, d: NDArray) -> float:
    """Largest projection on ``d`` of component ``i``'s outline."""
    x, y, w, h = (int(v) for v in stat[:4])
    m = cv2.compare(labels[y : y + h, x : x + w], int(i), cv2.CMP_EQ)
    cs, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    pts = np.vstack([c.reshape(-1, 2) for c in cs]).astype(float) + [x, y]
    return float((pts @ np.asarray(d, float)).max())


def _pick_by_hints(labels: NDArray, hints_px: NDArray, shape: tuple[int, int]) -> int | None:
    h, w = shape
    r = max(1, int(0.03 * math.hypot(w, h)))
    votes: dict[int, int] = {}
    for x, y in np.asarray(hints_px, float).reshape(-1, 2):
        if not (np.isfinite(x) and np.isfinite(y)):
            continue
        xi, yi = int(round(x)), int(round(y))
        y0, y1, x0, x1 = max(0, yi - r), min(h, yi + r + 1), max(0, xi - r), min(w, xi + r + 1)
        if y0 >= y1 or x0 >= x1:
            continue
        win = labels[y0:y1, x0:x1]
        for lab in np.unique(win[win > 0]):
            votes[int(lab)] = votes.get(int(lab), 0) + 1
    if not votes:
        return None
    return max(votes, key=votes.get)


def _elongation(m: NDArray) -> float:
    ys, xs = np.nonzero(m)
    if len(xs) < 3:
        return 0.0
    ev = np.linalg.eigvalsh(np.cov(np.stack([xs, ys]).astype(float)))
    return float(math.sqrt(ev[1] / max(ev[0], 1e-9)))


# ---------------------------------------------------------------------------
# whole step
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Segmentation:
    """Products of :func:`segment_view` (kept for the viewer's overlays).

    Attributes
    ----------
    foreground : (H, W) uint8  background subtraction, shadows removed
    skin : (H, W) uint8        foreground and skin, cleaned (all components)
    arm : (H, W) uint8         the studied arm's component
    rule : str                 which :func:`isolate_arm` rule chose it
    head : ((2,) centre, radius) or None   the head found by :func:`remove_head`
    head_fit : str             how: "measured", "prior", "inconsistent", "none" (see
                               :func:`remove_head`); "" when no head was searched
    head_template : ((H, W) uint8, (2,) centre) or None   the removed head-and-neck skin
                               and the head centre when the arm stayed clear of the face
                               (see :func:`segment_view`)
    rejoined : (H, W) uint8 or None   the head-and-neck pixels ``arm`` took back where
                               :func:`isolate_arm` joined an arm the head removal cut in two
                               (not to be tracked as the arm into the next frame: that arm
                               mask over the face hides the head from the next head search,
                               and the face, kept, then overlaps it)
    """

    foreground: NDArray
    skin: NDArray
    arm: NDArray
    rule: str
    head: tuple[NDArray, float] | None = None
    head_fit: str = ""
    head_template: tuple[NDArray, NDArray] | None = None
    rejoined: NDArray | None = None


def segment_view(
    image: NDArray,
    background: BackgroundModel,
    skin_model: SkinModel,
    params: EngineParams | None = None,
    *,
    hints_px: NDArray | None = None,
    previous: NDArray | None = None,
    side_dir: NDArray | None = None,
    up_dir: NDArray | None = None,
    head_prior: tuple[NDArray, float] | None = None,
    head_template: tuple[NDArray, NDArray] | None = None,
) -> Segmentation:
    """Background removal, skin filter, clean-up and arm isolation of one frame.

    Thesis 4.6.1-4.6.2: silhouette = foreground AND skin.  ``head_prior``
    (image pixels, centre and radius) is the head this view expects
    (:func:`remove_head`'s ``prior``), ``head_template`` (image-sized mask,
    centre) its ``template``; the result's ``head_template`` is this frame's
    removed head-and-neck skin when the arm stayed clear of the face (nothing
    of it above the chin, one head radius below the head centre, within the
    head band's width).
    """
    p = params or EngineParams()
    fg, shadow = background.foreground_and_shadow(image)
    fg = cv2.bitwise_or(fg, rescue_shadowed_skin(image, shadow, background, skin_model, p))
    H, W = fg.shape
    size = (W, H)
    # work inside the person's bounding box (specks opened away first): same result, less work
    pad = p.scaled(size).close_px + 2
    x, y, w, h = _opened_box(fg)
    x0, y0 = max(0, x - pad), max(0, y - pad)
    x1, y1 = min(W, x + w + pad), min(H, y + h + pad)
    box = (slice(y0, y1), slice(x0, x1))
    skin = np.zeros_like(fg)
    arm = np.zeros_like(fg)
    if w == 0 or h == 0:
        return Segmentation(foreground=fg, skin=skin, arm=arm, rule="no foreground")
    fg_c = fg[box]
    skin_c = skin_mask(image[box], fg_c, skin_model, half=p.skin_half_resolution)
    if p.skin_unmix_outline and p.skin_filter == "adaptive":
        more = recover_skin_outline(
            image[box], skin_c, cv2.bitwise_or(fg_c, shadow[box]),
            background.background_image()[box], p, image_size=size,
        )
        skin_c = cv2.bitwise_or(skin_c, more)
        fg[box] = cv2.bitwise_or(fg_c, more)
    skin_c = clean_mask(skin_c, p, image_size=size)
    skin[box] = skin_c
    if not p.arm_isolation:
        # thesis: the silhouette is used as is; keep its largest component
        arm[box], rule = _largest(skin_c), "largest component (thesis)"
        return Segmentation(foreground=fg, skin=skin, arm=arm, rule=rule)
    hints = None if hints_px is None else np.asarray(hints_px, float).reshape(-1, 2) - [x0, y0]
    prev = None if previous is None else previous[box]
    protect = _protected(prev, hints, fg_c.shape, p, size)
    prior = None
    if head_prior is not None:
        prior = (np.asarray(head_prior[0], float) - [x0, y0], float(head_prior[1]))
    template = None
    if head_template is not None:
        template = (head_template[0][box], np.asarray(head_template[1], float) - [x0, y0])
    fit: list[str] = []
    body, head = remove_head(
        skin_c,
        fg_c,
        up_dir,
        p,
        image_size=size,
        protect=protect,
        avoid=prev,
        prior=prior,
        fit=fit,
        template=template,
    )
    midline = None if head is None else head[0]
    cut = None if head is None or p.head_cut_join_deg <= 0 else cv2.subtract(skin_c, body)
    arm[box], rule = isolate_arm(
        body,
        hints_px=hints,
        previous=prev,
        side_dir=side_dir,
        midline_px=midline,
        params=p,
        cut=cut,
        up_dir=up_dir,
    )
    rejoined = None
    if cut is not None:
        taken = cv2.bitwise_and(arm[box], cut)  # body holds no cut pixel: only a join adds them
        if cv2.countNonZero(taken):
            rejoined = np.zeros_like(fg)
            rejoined[box] = taken
    clear = None
    if head is not None:
        rule += " (head removed)"
        if p.head_prior and p.head_prior_template:
            clear = _clear_head(skin_c, body, arm[box], head, up_dir, p, (H, W), (y0, x0))
        head = (head[0] + np.array([x0, y0], float), head[1])
    return Segmentation(
        foreground=fg,
        skin=skin,
        arm=arm,
        rule=rule,
        head=head,
        head_fit=fit[0] if fit else "none",
        head_template=clear,
        rejoined=rejoined,
    )


def _clear_head(
    skin: NDArray,
    body: NDArray,
    arm: NDArray,
    head: tuple[NDArray, float],
    up_dir: NDArray | None,
    p: EngineParams,
    shape: tuple[int, int],
    origin: tuple[int, int],
) -> tuple[NDArray, NDArray] | None:
    """The removed head-and-neck skin (image-sized mask, head centre) when the arm stays
    clear of the face: none of it above the chin (one head radius below the centre) within
    ``head_half_width_scale`` head radii of the head's vertical; None otherwise."""
    up = _image_up(up_dir)
    across = np.array([-up[1], up[0]])
    c, r = np.asarray(head[0], float), float(head[1])
    h, w = skin.shape
    face = cv2.bitwise_and(
        _band(w, h, up, across, float(c @ up) - r, float(c @ up) + 4 * r),
        _band(
            w,
            h,
            across,
            up,
            float(c @ across) - p.head_half_width_scale * r,
            float(c @ across) + p.head_half_width_scale * r,
        ),
    )
    if cv2.countNonZero(cv2.bitwise_and(arm, face)):
        return None
    y0, x0 = origin
    full = np.zeros(shape, np.uint8)
    full[y0 : y0 + h, x0 : x0 + w] = cv2.subtract(skin, body)
    return full, c + [x0, y0]


def _opened_box(fg: NDArray) -> tuple[int, int, int, int]:
    """Bounding box of ``fg`` opened by a 3 x 3 ellipse (specks out), in image coordinates.

    The opening runs in the raw foreground's box with a 2 px margin: a radius-1
    kernel sees nothing beyond it, so the result is that of the whole image.
    """
    H, W = fg.shape
    x, y, w, h = cv2.boundingRect(fg)
    if w == 0 or h == 0:
        return 0, 0, 0, 0
    x0, y0 = max(0, x - 2), max(0, y - 2)
    crop = fg[y0 : min(H, y + h + 2), x0 : min(W, x + w + 2)]
    bx, by, bw, bh = cv2.boundingRect(cv2.morphologyEx(crop, cv2.MORPH_OPEN, _ellipse(3)))
    if bw == 0 or bh == 0:
        return 0, 0, 0, 0
    return bx + x0, by + y0, bw, bh


def _protected(
    previous: NDArray | None,
    hints: NDArray | None,
    shape: tuple[int, int],
    params: EngineParams,
    size: tuple[int, int],
) -> NDArray | None:
    """Pixels kept by the head removal: the 3D prediction's arm (hint points joined in
    order, as thick as the limb).  (Protecting the previous frame's arm mask instead was
    measured on the phantom: once a face slips into the arm it is kept for good.)"""
    k = params.scaled(size).close_px
    if hints is not None and len(hints) >= 2 and np.isfinite(hints).all():
        m = np.zeros(shape, np.uint8)
        pts = np.round(hints).astype(np.int32)
        cv2.polylines(m, [pts.reshape(-1, 1, 2)], False, 255, thickness=max(3, 3 * k))
        return m
    return None


def _largest(mask: NDArray) -> NDArray:
    n, labels, stats = _components(mask)
    if n <= 1:
        return np.zeros_like(mask)
    k = int(np.argmax(stats[1:, cv2.CC_STAT_AREA])) + 1
    return cv2.compare(labels, k, cv2.CMP_EQ)
