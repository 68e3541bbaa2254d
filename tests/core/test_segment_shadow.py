"""The shadow rescue's opening (exact answers on a synthetic wall with shaded light skin)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from limbscope.core.params import EngineParams
from limbscope.core.segment import BackgroundModel, SkinModel, rescue_shadowed_skin, skin_mask


def _bgr(hexs: str) -> np.ndarray:
    r, g, b = (int(hexs[i : i + 2], 16) for i in (0, 2, 4))
    return np.array([b, g, r], np.uint8)


def _noisy(img, rng, sigma=2.0):
    return np.clip(np.round(img + rng.normal(0, sigma, img.shape)), 0, 255).astype(np.uint8)


def _scene():
    """Lit MST-1 skin (trains the skin model), a shaded block of it that the shadow test
    takes for shadow, and shaded strips 2 and 4 px wide hanging from the block."""
    rng = np.random.default_rng(21)
    h, w = 240, 320  # open_frac 0.004 of the diagonal 400 -> a 3 px opening (odd of 1.6)
    bg = np.full((h, w, 3), _bgr("b4bec8"), np.uint8)
    p = EngineParams()
    model = BackgroundModel(p).learn(_noisy(bg, rng) for _ in range(10))
    frame = bg.copy()
    lit = np.zeros((h, w), np.uint8)
    cv2.rectangle(lit, (20, 20), (80, 150), 255, -1)
    frame[lit > 0] = _bgr("f6ede4")
    shade = (_bgr("f6ede4").astype(float) * 0.6).astype(np.uint8)
    dim = np.zeros((h, w), np.uint8)
    cv2.rectangle(dim, (120, 20), (200, 100), 255, -1)
    strips = {}
    for width, x in ((2, 130), (4, 170)):
        m = np.zeros((h, w), np.uint8)
        m[101:180, x : x + width] = 255  # hangs from the block's lower edge
        strips[width] = m > 0
        dim |= m
    frame[dim > 0] = shade
    img = _noisy(frame, rng)
    fg, shadow = model.foreground_and_shadow(img)
    skin = SkinModel(p)
    skin_mask(img, fg, skin)  # fits the per-session model on the lit skin
    return p, img, shadow, model, skin, strips


@pytest.mark.parametrize("k, kept", [(0, (4,)), (1, (2, 4)), (3, (4,)), (5, ())])
def test_rescue_opening_size_decides_which_strips_of_shaded_skin_come_back(k, kept):
    """``shadow_rescue_open_px`` k: the rescued pixels are opened with a k x k ellipse, so a
    strip of shaded skin comes back when it is at least k px wide (1: no opening; 0: the
    clean-up's opening, 3 px at this size; 5 takes the 4 px strip too)."""
    p, img, shadow, model, skin, strips = _scene()
    for m in strips.values():
        assert (shadow > 0)[m].mean() > 0.9  # the premise: the shadow test took them
    got = rescue_shadowed_skin(img, shadow, model, skin, p.with_(shadow_rescue_open_px=k)) > 0
    for width, m in strips.items():
        inner = m.copy()
        inner[101:110] = False  # the strip's top joins the block: the opening keeps a foot
        inner[170:] = False  # and its bottom end is rounded off
        frac = got[inner].mean()
        if width in kept:
            assert frac >= 0.9, (k, width, frac)
        else:
            assert frac <= 0.1, (k, width, frac)


@pytest.mark.parametrize("k", [-1, 2, 4, True, 2.0])
def test_rescue_opening_size_must_be_zero_or_odd(k):
    with pytest.raises(ValueError, match="shadow_rescue_open_px"):
        EngineParams(shadow_rescue_open_px=k)
