"""Skin at the extremes of the Monk scale before walls of similar brightness (exact answers).

Scenes are drawn at 4 x 4 supersampling and area-averaged, so every outline
pixel is an exact mixture of skin and wall with a known skin fraction: the
true silhouette is the set of pixels at least half covered by skin.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from limbscope.core.params import EngineParams
from limbscope.core.segment import (
    BackgroundModel,
    SkinModel,
    recover_skin_outline,
    segment_view,
    skin_mask,
)

SS = 4  # supersampling


def bgr(hexs: str) -> np.ndarray:
    r, g, b = (int(hexs[i : i + 2], 16) for i in (0, 2, 4))
    return np.array([b, g, r], float)


def _render(layers, h, w, wall):
    """Area-averaged image and per-layer coverage of (mask_fn(hi-res canvas), colour) layers."""
    H, W = h * SS, w * SS
    img = np.empty((H, W, 3), np.float32)
    img[:] = wall
    cover = []
    for draw, colour in layers:
        m = np.zeros((H, W), np.uint8)
        draw(m)
        img[m > 0] = colour
        cover.append(cv2.resize(m.astype(np.float32) / 255, (w, h), interpolation=cv2.INTER_AREA))
    small = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
    return small, cover


def _noisy(img, rng, sigma=2.0):
    return np.clip(np.round(img + rng.normal(0, sigma, img.shape)), 0, 255).astype(np.uint8)


def _bar(x0, y0, x1, y1, angle=8.0):
    """A slanted bar (limb) on the hi-res canvas: outline pixels get every skin fraction."""
    c = ((x0 + x1) / 2 * SS, (y0 + y1) / 2 * SS)
    size = ((x1 - x0) * SS, (y1 - y0) * SS)
    box = cv2.boxPoints((c, size, angle)).astype(np.int32)
    return lambda m: cv2.fillPoly(m, [box], 255)


def _learn(bg_img, rng, p):
    return BackgroundModel(p).learn(_noisy(bg_img, rng) for _ in range(10))


@pytest.mark.parametrize("tone", ["292420", "3a312a"])  # MST-10, MST-9
def test_dark_skin_outline_before_a_light_wall_is_recovered_by_unmixing(tone):
    """Very dark skin before a light grey wall: the skin test rejects the mixed outline
    pixels (about 2 px each side); unmixing them against the wall gives back exactly the
    pixels at least half skin, and neither the blue top touching the arm nor the arm's
    cast shadow on the wall."""
    rng = np.random.default_rng(11)
    h, w = 360, 480  # diagonal 600: skin_edge_frac 0.004 -> a 2 px band
    wall = bgr("c8ccd0")
    p = EngineParams()
    model = _learn(np.full((h, w, 3), wall, np.float32), rng, p)
    layers = [
        (_bar(60, 120, 420, 180), bgr(tone)),  # the arm
        (lambda m: cv2.rectangle(m, (300 * SS, 180 * SS), (400 * SS, 300 * SS), 255, -1),
         bgr("2a4f8c")),  # the blue top, touching the arm
    ]
    img_f, (arm_c, top_c) = _render(layers, h, w, wall)
    shadow = np.zeros((h, w), bool)
    shadow[190:230, 60:250] = True  # cast shadow on the wall, next to the arm
    shadow &= (arm_c == 0) & (top_c == 0)
    img_f[shadow] *= 0.6
    img = _noisy(img_f, rng)
    fg, sh = model.foreground_and_shadow(img)
    skin_model = SkinModel(p)
    skin = skin_mask(img, fg, skin_model, half=True)
    truth = arm_c >= 0.5
    inner = cv2.erode(truth.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
    # the outline against the wall (the top is drawn over the arm: its pixels are the top's)
    near_top = cv2.dilate((top_c > 0).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    band = truth & ~inner & ~near_top
    inner &= ~near_top
    got = skin > 0
    assert got[inner].mean() >= 0.9
    assert got[band].mean() <= 0.9  # the problem: the skin test loses the outline
    more = recover_skin_outline(img, skin, cv2.bitwise_or(fg, sh), model.background_image(), p)
    both = got | (more > 0)
    assert both[band].mean() >= 0.95
    # what comes back is the arm's own outline: at least half skin, nothing else
    assert (more > 0)[arm_c < 0.5].sum() <= 0.02 * band.sum()
    assert not (more > 0)[(top_c == 1) & (arm_c == 0)].any()  # the top itself
    assert (more > 0)[(top_c >= 0.75) & (arm_c <= 0.25)].mean() <= 0.05
    assert not (more > 0)[shadow].any()
    # very dark skin lies on the wall's shadow line too, but below shadow_tau: the test
    # against cast shadows keeps its outline where the mixture is darker than any shadow the
    # background model labels, skin fraction a >= (1 - tau) / (1 - t_skin) (t = brightness
    # ratio to the wall; 0.05 for noise); between 0.5 and that, a pixel is a shadow's colour
    guarded = recover_skin_outline(
        img,
        skin,
        cv2.bitwise_or(fg, sh),
        model.background_image(),
        p.with_(skin_edge_shadow_line=True, skin_edge_skip_concave=True),
    )
    t_skin = float(bgr(tone) @ wall / (wall @ wall))
    a_min = (1 - p.shadow_tau) / (1 - t_skin) + 0.05
    sure = band & (arm_c >= a_min)
    assert sure.sum() >= 0.7 * band.sum()
    assert (got | (guarded > 0))[sure].mean() >= 0.95
    assert not (guarded > 0)[shadow].any()
    # the whole step: segment_view keeps the recovered outline in the skin mask
    on = p.with_(arm_isolation=False, skin_unmix_outline=True)
    seg = segment_view(img, model, SkinModel(p), on)
    assert (seg.skin > 0)[band].mean() >= 0.95


def test_unmixing_needs_contrast_between_skin_and_background():
    """Skin before a wall of the same colour: nothing to unmix, nothing recovered."""
    rng = np.random.default_rng(12)
    h, w = 240, 320
    tone = bgr("a07e56")
    p = EngineParams()
    img_f, (arm_c,) = _render([(_bar(40, 80, 280, 130), tone)], h, w, tone + 6)
    img = _noisy(img_f, rng)
    bg = np.full((h, w, 3), tone + 6, np.float32).astype(np.uint8)
    skin = np.where(arm_c >= 1.0, 255, 0).astype(np.uint8)
    every = np.full((h, w), 255, np.uint8)
    assert not recover_skin_outline(img, skin, every, bg, p).any()
    # with contrast, the same call recovers the outline
    assert recover_skin_outline(img, skin, every, bg, p.with_(skin_edge_min_contrast=1.0)).any()


MONK = ["f6ede4", "f3e7db", "f7ead0", "eadaba", "d7bd96", "a07e56", "825c43", "604134",
        "3a312a", "292420"]  # Monk Skin Tone scale, MST-1 (lightest) to MST-10


@pytest.mark.parametrize("wall", ["c8d0dc", "7a7f86"])  # light cool wall, mid-grey wall
@pytest.mark.parametrize("tone", MONK)
def test_segment_view_outline_of_every_tone_is_the_half_coverage_outline(tone, wall):
    """A slanted limb of each Monk tone before a plain wall, lit from one side (the far
    side 30 % darker): the skin mask is the set of pixels at least half covered by skin,
    to within the pixels at exactly the boundary (IoU >= 0.97)."""
    rng = np.random.default_rng(int(tone, 16) % 1000)
    h, w = 360, 480
    p = EngineParams(skin_unmix_outline=True)
    wall_c = bgr(wall)
    model = _learn(np.full((h, w, 3), wall_c, np.float32), rng, p)
    H, W = h * SS, w * SS
    hi = np.empty((H, W, 3), np.float32)
    hi[:] = wall_c
    m = np.zeros((H, W), np.uint8)
    _bar(60, 140, 420, 200, angle=6.0)(m)
    yy = np.arange(H, dtype=np.float32)[:, None] / SS
    shade = np.clip(1.0 - 0.3 * (yy - 140) / 60, 0.7, 1.0)  # lit from above
    hi[m > 0] = (bgr(tone) * shade[..., None].repeat(W, 1))[m > 0]
    img = _noisy(cv2.resize(hi, (w, h), interpolation=cv2.INTER_AREA), rng)
    truth = cv2.resize(m.astype(np.float32) / 255, (w, h), interpolation=cv2.INTER_AREA) >= 0.5
    skin_model = SkinModel(p)
    for _ in range(3):  # a few frames: the per-session model settles
        seg = segment_view(img, model, skin_model, p.with_(arm_isolation=False))
    got = seg.skin > 0
    iou = (got & truth).sum() / (got | truth).sum()
    assert iou >= 0.97, iou


def test_unmixing_leaves_a_cast_shadow_when_the_skin_looks_like_a_darkened_wall():
    """Very light, low-chroma skin before a light grey wall: the skin's colour is almost the
    wall's, darkened (the background model takes it for shadow), so the skin-wall line runs
    along the wall's shadow line and a light cast shadow next to the arm unmixes as 50 %
    skin.  With ``skin_edge_shadow_line`` a pixel within noise of the shadow line (the
    wall's colour scaled) stays out; the arm's own mixed outline, off that line by
    alpha |s_perp| (here 21.6 grey levels at alpha 1), still comes back."""
    rng = np.random.default_rng(13)
    h, w = 240, 320
    wall = np.array([220.0, 220.0, 220.0])
    tone = np.array([170.0, 180.0, 195.0])  # BGR: |s - b| 68.7, off the shadow line by 21.6
    p = EngineParams()
    img_f, (arm_c,) = _render([(_bar(40, 80, 280, 120, angle=2.0), tone)], h, w, wall)
    shadow = np.zeros((h, w), bool)
    shadow[120:140, 40:160] = True  # a light cast shadow (0.9) under the arm's left half
    shadow &= arm_c == 0
    img_f[shadow] *= 0.9
    img = _noisy(img_f, rng)
    bg = np.full((h, w, 3), wall, np.float32).astype(np.uint8)
    model = _learn(bg.astype(np.float32), rng, p)
    fg, sh = model.foreground_and_shadow(img)
    assert (sh > 0)[arm_c >= 1].mean() > 0.9  # the premise: the skin itself is "shadow"
    skin = np.where(arm_c >= 1.0, 255, 0).astype(np.uint8)
    every = np.full((h, w), 255, np.uint8)
    off = recover_skin_outline(img, skin, every, bg, p) > 0
    on = recover_skin_outline(img, skin, every, bg, p.with_(skin_edge_shadow_line=True)) > 0
    r = max(1, int(round(p.skin_edge_frac * np.hypot(w, h))))
    reach = shadow & (cv2.dilate(skin, np.ones((2 * r + 1, 2 * r + 1), np.uint8)) > 0)
    assert off[reach].mean() > 0.5  # the problem: the shadow next to the arm unmixes as skin
    assert on[reach].sum() <= 0.01 * reach.sum()
    # the arm's own outline against the plain wall (right half, no shadow): the pixels at
    # least 60 % skin come back (at 50 % the offset is 10.8, under 2 noise sigmas from 6)
    band = (arm_c >= 0.6) & (arm_c < 1.0)
    band[:, :170] = False
    assert on[band].mean() >= 0.9
    assert not on[(arm_c < 0.25) & ~shadow].any()


def test_unmixing_skips_the_concave_corner_between_two_limbs():
    """A forearm and a hand meeting at a right angle: with ``skin_edge_skip_concave`` no
    recovered pixel lies in the corner the closing of the skin by the band's disc fills
    (between two skin parts), while the straight outline elsewhere is recovered as without it."""
    rng = np.random.default_rng(14)
    h, w = 240, 320
    wall = bgr("c8ccd0")
    tone = bgr("3a312a")
    p = EngineParams()
    forearm = _bar(40, 100, 200, 130, angle=3.0)
    hand = _bar(185, 30, 215, 130, angle=3.0)
    img_f, (a_c, h_c) = _render([(forearm, tone), (hand, tone)], h, w, wall)
    cov = np.maximum(a_c, h_c)
    img = _noisy(img_f, rng)
    bg = np.full((h, w, 3), wall, np.float32).astype(np.uint8)
    skin = np.where(cov >= 1.0, 255, 0).astype(np.uint8)
    every = np.full((h, w), 255, np.uint8)
    r = max(1, int(round(p.skin_edge_frac * np.hypot(w, h))))
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    corner = (cv2.morphologyEx(skin, cv2.MORPH_CLOSE, disc) > 0) & (skin == 0)
    assert corner.any()
    base = recover_skin_outline(img, skin, every, bg, p) > 0
    got = recover_skin_outline(img, skin, every, bg, p.with_(skin_edge_skip_concave=True)) > 0
    assert not got[corner].any()
    assert np.array_equal(got & ~corner, base & ~corner)
    band = (cov >= 0.6) & (cov < 1.0)  # at 0.5, noise decides (alpha >= 0.5)
    band[:, 170:] = False  # the forearm's outline, away from the corner
    assert got[band].mean() >= 0.9
