"""Parameters, background model, skin models, clean-up and arm isolation on synthetic images.

Skin colours: the ten Monk Skin Tone scale orbs (E. Monk, 2019; published by
Google as the "Monk Skin Tone Scale", sRGB hex values, MST-1 lightest to
MST-10 darkest).
"""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest
from limbscope.core.params import EngineParams
from limbscope.core.segment import (
    BackgroundModel,
    SkinModel,
    chroma_skin_prior,
    clean_mask,
    head_band,
    isolate_arm,
    remove_head,
    rescue_shadowed_skin,
    segment_view,
    skin_mask,
    split_limbs,
    thesis_hsv_skin,
)

MONK = [
    "f6ede4",
    "f3e7db",
    "f7ead0",
    "eadaba",
    "d7bd96",
    "a07e56",
    "825c43",
    "604134",
    "3a312a",
    "292420",
]
# not skin: neutral greys and whites, cool white wall, blue / green paint or fabric, black,
# saturated red paint
NOT_SKIN = [
    "808080",
    "404040",
    "c8c8c8",
    "f5f5f5",
    "e6ebf0",
    "3050c0",
    "2060a0",
    "40a040",
    "6b8e23",
    "0a0a0a",
    "ff0000",
]


def bgr(hexs: str) -> tuple[int, int, int]:
    r, g, b = (int(hexs[i : i + 2], 16) for i in (0, 2, 4))
    return b, g, r


def pixels(hexes, brightness=1.0) -> np.ndarray:
    a = np.array([bgr(h) for h in hexes], float) * brightness
    return np.clip(np.round(a), 0, 255).astype(np.uint8)


# ---------------------------------------------------------------------------- params
def test_params_defaults_are_the_thesis_values():
    p = EngineParams()
    assert (p.d_min, p.delta, p.search_radius_frac, p.min_branch_px_ref) == (0.32, 0.078, 0.05, 100)
    t = EngineParams.thesis()
    assert (t.method, t.background, t.arm_isolation) == ("thesis", "mog2", False)
    assert EngineParams.thesis(arm_isolation=True).arm_isolation


def test_params_scale_with_the_image_diagonal():
    p = EngineParams()
    assert p.scaled((640, 480)).min_branch_px == pytest.approx(100.0)
    assert p.scaled((1280, 960)).min_branch_px == pytest.approx(200.0)
    assert p.scaled((1920, 1080)).min_branch_px == pytest.approx(100 * np.hypot(1920, 1080) / 800)
    assert p.scaled((1280, 960)).close_px % 2 == 1


@pytest.mark.parametrize(
    "field, value",
    [
        ("d_min", -1.0),
        ("delta", float("nan")),
        ("method", "magic"),
        ("skin_filter", "x"),
        ("shadow_tau", 1.5),
        ("open_frac", 2.0),
        ("skin_adapt_iterations", 1.5),
        ("skin_unmix_outline", "yes"),
        ("skin_edge_min_alpha", 1.5),
        ("skin_edge_noise", -1.0),
        ("skin_edge_frac", 0.0 - 1e-3),
    ],
)
def test_params_reject_bad_values_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        EngineParams(**{field: value})


def test_params_from_mapping_rejects_unknown_keys():
    assert EngineParams.from_mapping({"d_min": 0.3}).d_min == 0.3
    with pytest.raises(ValueError, match="dmin"):
        EngineParams.from_mapping({"dmin": 0.3})


# ---------------------------------------------------------------------------- thesis HSV
def _from_hsv(h_deg, s, v):
    hsv = np.uint8([[[round(h_deg / 2), s, v]]])
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)


def test_thesis_hsv_rule_on_known_colours():
    # H = 120 deg, S = 10, V = 100: S <= 21, V >= 25, H+V = 220 in [158, 400], > 130, H > 20, H > 40
    img = _from_hsv(120, 10, 100)
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)[0, 0]
    assert abs(int(hsv[0]) * 2 - 120) <= 4 and abs(int(hsv[1]) - 10) <= 3
    assert thesis_hsv_skin(img)[0, 0]
    assert not thesis_hsv_skin(_from_hsv(120, 40, 100))[0, 0]  # S > 21
    assert not thesis_hsv_skin(_from_hsv(20, 10, 200))[0, 0]  # H < 0.2 V
    assert not thesis_hsv_skin(_from_hsv(300, 5, 200))[0, 0]  # H + V > 400


def test_thesis_hsv_rule_rejects_most_real_skin_tones():
    # documented limitation of eq. 4.1 as printed (see thesis_hsv_skin)
    acc = thesis_hsv_skin(pixels(MONK).reshape(-1, 1, 3)).ravel()
    assert acc.sum() <= 1


# ---------------------------------------------------------------------------- chroma skin
@pytest.mark.parametrize("brightness", [0.6, 1.0])
def test_chroma_prior_accepts_every_monk_tone(brightness):
    # brightness 0.6: the same skin in a dimmer part of the room
    assert chroma_skin_prior(pixels(MONK, brightness)).all()


def test_chroma_prior_rejects_typical_backgrounds():
    assert not chroma_skin_prior(pixels(NOT_SKIN)).any()


def _patch(hexs, n, rng, sigma=1.5):
    # sigma 1.5: sensor noise of about 3 grey levels after skin_mask's 5 x 5 smoothing
    base = np.array(bgr(hexs), float)
    return np.clip(np.round(base + rng.normal(0, sigma, (n, 3))), 0, 255).astype(np.uint8)


@pytest.mark.parametrize("tone", MONK)
def test_skin_mask_accepts_each_tone_under_sensor_noise(tone):
    # a skin disc on blue fabric, sensor noise sigma = 3 grey levels
    rng = np.random.default_rng(1)
    img = np.zeros((120, 160, 3), np.uint8)
    img[:] = bgr("3050c0")
    disc = np.zeros((120, 160), np.uint8)
    cv2.circle(disc, (80, 60), 40, 255, -1)
    img[disc > 0] = bgr(tone)
    img = _noisy(img, rng, 3.0)
    inner = cv2.erode(disc, np.ones((5, 5), np.uint8)) > 0  # the blur mixes colours at the edge
    for kind in ("adaptive", "chroma"):
        out = skin_mask(img, None, SkinModel(EngineParams(skin_filter=kind))) > 0
        assert out[inner].mean() >= 0.98, kind
        assert out[disc == 0].mean() <= 0.01, kind


@pytest.mark.parametrize(
    "skin, confusor",
    [
        ("f3e7db", "a0703c"),  # light skin; medium wood (the prior alone accepts wood)
        ("3a312a", "e8e4dc"),  # dark skin; warm white wall (the prior alone accepts it)
        ("a07e56", "e8e4dc"),
    ],
)
def test_adaptive_model_rejects_skin_coloured_surroundings(skin, confusor):
    rng = np.random.default_rng(2)
    px = np.vstack([_patch(skin, 3000, rng), _patch(confusor, 1200, rng)])
    assert chroma_skin_prior(px[3000:]).mean() > 0.5  # the static prior cannot tell them apart
    ok = SkinModel(EngineParams(skin_filter="adaptive")).classify(px)
    assert ok[:3000].mean() >= 0.9
    assert ok[3000:].mean() <= 0.05


# ---------------------------------------------------------------------------- background
def _textured_background(rng, h=240, w=320, colourful=True):
    if colourful:
        base = rng.integers(40, 200, (h // 8, w // 8, 3)).astype(np.uint8)
    else:  # a lab wall / curtain: grey levels with a slight cool tint
        grey = rng.integers(60, 220, (h // 8, w // 8, 1))
        base = np.clip(grey + np.array([8, 0, -8]), 0, 255).astype(np.uint8)
    img = cv2.resize(base, (w, h), interpolation=cv2.INTER_NEAREST)
    img[:, ::16] = (30, 30, 30)  # stripes
    return img


def _noisy(img, rng, sigma=2.0):
    return np.clip(img + rng.normal(0, sigma, img.shape), 0, 255).astype(np.uint8)


@pytest.mark.parametrize("kind", ["mog2", "gaussian"])
def test_background_subtraction_separates_a_subject_and_drops_shadows(kind):
    rng = np.random.default_rng(3)
    bg = _textured_background(rng)
    model = BackgroundModel(EngineParams(background=kind)).learn(_noisy(bg, rng) for _ in range(10))
    frame = bg.copy()
    truth = np.zeros(bg.shape[:2], np.uint8)
    cv2.ellipse(truth, (160, 120), (90, 30), 20, 0, 360, 255, -1)
    frame[truth > 0] = bgr("a07e56")
    shadow = np.zeros_like(truth)
    cv2.rectangle(shadow, (10, 170), (120, 230), 255, -1)
    frame[shadow > 0] = (frame[shadow > 0] * 0.7).astype(np.uint8)
    fg = model.foreground(_noisy(frame, rng))
    inter = np.count_nonzero((fg > 0) & (truth > 0))
    union = np.count_nonzero((fg > 0) | (truth > 0))
    assert inter / union >= 0.9
    assert np.count_nonzero(fg[shadow > 0]) / np.count_nonzero(shadow) <= 0.05


@pytest.mark.parametrize("kind", ["mog2", "gaussian"])
def test_light_skin_before_a_light_wall_is_given_back_and_cast_shadows_are_not(kind):
    """MST-1 skin (the lightest Monk orb) darkened to 60 % before a light grey wall
    passes the shadow test; the skin model and its chromaticity shift give it back,
    while a 70 % shadow on the same wall and on a skin-coloured (beige) patch stays out,
    and so does a one-pixel rim of that shade along lit skin (mixed outline pixels)."""
    rng = np.random.default_rng(5)
    h, w = 240, 320
    bg = np.full((h, w, 3), bgr("b4bec8"), np.uint8)  # light cool-grey wall
    beige = np.zeros((h, w), np.uint8)
    cv2.rectangle(beige, (200, 170), (300, 230), 255, -1)
    bg[beige > 0] = bgr("d7bd96")  # a skin-coloured patch of wall (MST-5)
    p = EngineParams(background=kind)
    model = BackgroundModel(p).learn(_noisy(bg, rng) for _ in range(10))
    frame = bg.copy()
    lit = np.zeros((h, w), np.uint8)  # skin the wall does not hide (trains the skin model)
    cv2.rectangle(lit, (20, 20), (80, 150), 255, -1)
    frame[lit > 0] = bgr(MONK[0])
    dim = np.zeros((h, w), np.uint8)  # the same skin, shaded: darker than the wall
    cv2.rectangle(dim, (100, 20), (160, 150), 255, -1)
    frame[dim > 0] = (np.array(bgr(MONK[0]), float) * 0.6).astype(np.uint8)
    rim = np.zeros((h, w), np.uint8)  # a 1-px strip of the same shade along the lit skin
    cv2.rectangle(rim, (81, 20), (81, 150), 255, -1)
    frame[rim > 0] = frame[dim > 0][0]
    cast = np.zeros((h, w), np.uint8)  # cast shadows on the grey wall and the beige patch
    cv2.rectangle(cast, (20, 170), (120, 230), 255, -1)
    cv2.rectangle(cast, (210, 180), (290, 220), 255, -1)
    frame[cast > 0] = (frame[cast > 0] * 0.7).astype(np.uint8)
    img = _noisy(frame, rng)
    fg, shadow = model.foreground_and_shadow(img)
    dim_shadow = (dim > 0) & (shadow > 0)
    if kind == "gaussian":  # the shadow test's error (MOG2's own test keeps this skin)
        assert np.count_nonzero(dim_shadow) > 0.5 * np.count_nonzero(dim)
    skin = SkinModel(p)
    assert not rescue_shadowed_skin(img, shadow, model, skin, p).any()  # no model fitted yet
    skin_mask(img, fg, skin)  # fits the model on the lit skin
    got = rescue_shadowed_skin(img, shadow, model, skin, p)
    if kind == "gaussian":  # a region of shaded skin comes back whole
        assert np.count_nonzero(got[dim_shadow]) / np.count_nonzero(dim_shadow) >= 0.9
    assert np.count_nonzero((fg | got)[dim > 0]) / np.count_nonzero(dim) >= 0.9
    rim_shadow = (rim > 0) & (shadow > 0)
    if kind == "gaussian":
        assert np.count_nonzero(rim_shadow) > 0.5 * np.count_nonzero(rim)
    assert np.count_nonzero(got[rim > 0]) <= 0.05 * np.count_nonzero(rim)  # a rim does not
    assert np.count_nonzero(got[cast > 0]) <= 0.01 * np.count_nonzero(cast)
    assert not (got & ~shadow).any()
    off = rescue_shadowed_skin(img, shadow, model, skin, p.with_(skin_filter="chroma"))
    assert not off.any()  # only the per-session model is specific enough
    skin = SkinModel(p)
    segment_view(img, model, skin, p)
    seg = segment_view(img, model, skin, p)  # a fitted model: the dim skin is foreground
    assert np.count_nonzero(seg.foreground[dim > 0]) / np.count_nonzero(dim) >= 0.9


def test_background_model_errors():
    with pytest.raises(ValueError, match="none given"):
        BackgroundModel().learn([])
    model = BackgroundModel().learn([np.zeros((10, 10, 3), np.uint8)])
    with pytest.raises(ValueError, match="size"):
        model.foreground(np.zeros((12, 10, 3), np.uint8))


# ---------------------------------------------------------------------------- clean-up, isolation
def test_clean_mask_fills_holes_and_drops_specks():
    m = np.zeros((240, 320), np.uint8)
    cv2.circle(m, (160, 120), 60, 255, -1)
    cv2.circle(m, (160, 120), 10, 0, -1)  # a hole
    m[10, 10] = 255  # a speck
    out = clean_mask(m)
    assert out[120, 160] == 255 and out[10, 10] == 0


def _scene(rng, tone="825c43"):
    """Head, torso in a blue top, the studied (image-right) arm and the other arm."""
    bg = _textured_background(rng, 240, 320, colourful=False)
    img = bg.copy()
    skin = bgr(tone)
    cv2.rectangle(img, (130, 90), (190, 200), bgr("203080"), -1)  # top
    cv2.circle(img, (160, 60), 22, skin, -1)  # head
    studied = np.zeros(bg.shape[:2], np.uint8)
    cv2.line(studied, (200, 100), (260, 150), 255, 14)
    cv2.line(studied, (260, 150), (300, 110), 255, 12)
    other = np.zeros_like(studied)
    cv2.line(other, (120, 100), (90, 190), 255, 14)
    img[studied > 0] = skin
    img[other > 0] = skin
    return bg, img, studied


@pytest.mark.parametrize("tone", [MONK[1], MONK[5], MONK[9]])
def test_segment_view_isolates_the_studied_arm(tone):
    rng = np.random.default_rng(4)
    bg, img, studied = _scene(rng, tone)
    p = EngineParams()
    model = BackgroundModel(p).learn(_noisy(bg, rng) for _ in range(10))
    seg = segment_view(_noisy(img, rng), model, SkinModel(p), p, side_dir=np.array([1.0, 0.0]))
    assert seg.rule == "studied side (head removed)"
    inter = np.count_nonzero((seg.arm > 0) & (studied > 0))
    assert inter / np.count_nonzero(studied) >= 0.85
    assert np.count_nonzero((seg.arm > 0) & (studied == 0)) <= 0.15 * np.count_nonzero(studied)


def test_isolation_rules_hints_and_previous_frame():
    m = np.zeros((200, 300), np.uint8)
    cv2.circle(m, (50, 100), 30, 255, -1)
    cv2.line(m, (150, 50), (280, 150), 255, 20)
    arm = np.zeros_like(m)
    cv2.line(arm, (150, 50), (280, 150), 255, 20)
    out, rule = isolate_arm(m, hints_px=np.array([[200.0, 90.0]]))
    assert rule == "hints" and np.array_equal(out > 0, arm > 0)
    out, rule = isolate_arm(m, previous=arm)
    assert rule == "previous frame" and np.array_equal(out > 0, arm > 0)
    out, rule = isolate_arm(m)
    assert rule == "most elongated" and np.array_equal(out > 0, arm > 0)
    out, rule = isolate_arm(np.zeros_like(m))
    assert not out.any() and rule == "no skin component"


# ---------------------------------------------------------------------------- head removal
def _person_masks():
    """Foreground (head with hair, torso, arms) and skin (face, neck, arms) of a frontal person."""
    fg = np.zeros((400, 400), np.uint8)
    skin = np.zeros_like(fg)
    cv2.circle(fg, (200, 80), 36, 255, -1)  # head incl. hair
    cv2.ellipse(skin, (200, 88), (28, 32), 0, 0, 360, 255, -1)  # face
    cv2.rectangle(skin, (188, 110), (212, 140), 255, -1)  # neck
    cv2.rectangle(fg, (150, 135), (250, 300), 255, -1)  # torso (top: not skin)
    cv2.rectangle(skin, (150, 135), (250, 150), 255, -1)  # bare shoulders join neck and arms
    arm = np.zeros_like(fg)
    cv2.line(arm, (245, 150), (320, 240), 255, 26)
    cv2.line(arm, (320, 240), (360, 170), 255, 22)
    other = np.zeros_like(fg)
    cv2.line(other, (155, 150), (110, 290), 255, 26)
    for m in (arm, other):
        skin |= m
        fg |= m
    return fg, skin, arm


def test_remove_head_takes_face_and_neck_and_keeps_the_arms():
    fg, skin, arm = _person_masks()
    out, head = remove_head(skin, fg, np.array([0.0, -1.0]))
    assert head is not None
    centre, r = head
    assert np.hypot(*(centre - [200, 80])) <= 4 and r == pytest.approx(36, abs=3)
    assert out[88, 200] == 0 and out[125, 200] == 0  # face and neck gone
    assert (out[arm > 0] > 0).mean() >= 0.97  # the studied arm intact


def test_head_band_holds_every_pixel_the_head_removal_cleared():
    fg, skin, _ = _person_masks()
    up = np.array([0.0, -1.0])
    out, head = remove_head(skin, fg, up)
    band = head_band(head, up).astype(np.float32).reshape(-1, 1, 2)
    ys, xs = np.nonzero((skin > 0) & (out == 0))
    assert len(xs) > 1000  # face and neck
    dist = [
        cv2.pointPolygonTest(band, (float(x), float(y)), True)
        for x, y in zip(xs, ys, strict=True)
    ]
    assert min(dist) >= -1  # within a pixel (rasterisation) of the polygon
    # and it is that band, not a larger box: the arm's hand (far right) lies outside
    assert cv2.pointPolygonTest(band, (360.0, 170.0), False) < 0


def test_remove_head_needs_a_head_thicker_than_the_limbs():
    m = np.zeros((300, 300), np.uint8)
    cv2.line(m, (50, 50), (250, 250), 255, 30)  # only an arm
    out, head = remove_head(m, None, np.array([0.0, -1.0]))
    assert head is None and np.array_equal(out, m)


def test_remove_head_spares_the_predicted_arm():
    fg, skin, arm = _person_masks()
    hand = np.zeros_like(skin)
    cv2.line(hand, (262, 60), (225, 95), 255, 20)  # a forearm laid against the face
    skin |= hand
    fg |= hand
    protect = np.zeros_like(skin)
    cv2.line(protect, (262, 60), (225, 95), 255, 26)
    out, _ = remove_head(skin, fg, np.array([0.0, -1.0]), protect=protect)
    assert (out[hand > 0] > 0).mean() >= 0.95
    out2, _ = remove_head(skin, fg, np.array([0.0, -1.0]))
    assert (out2[hand > 0] > 0).mean() < 0.7  # without protection it goes with the head


def test_previous_frame_is_dropped_when_it_holds_the_other_arm():
    # two arms either side of a head at x = 150; the studied side is image right
    m = np.zeros((300, 300), np.uint8)
    cv2.line(m, (190, 120), (260, 250), 255, 20)  # studied arm
    cv2.line(m, (110, 120), (60, 250), 255, 20)  # other arm
    other = np.zeros_like(m)
    cv2.line(other, (110, 120), (60, 250), 255, 20)
    side, mid = np.array([1.0, 0.0]), np.array([150.0, 60.0])
    out, rule = isolate_arm(m, previous=other, side_dir=side)
    assert rule == "previous frame" and out[250, 60] > 0  # plain tracking follows the other arm
    out, rule = isolate_arm(m, previous=other, side_dir=side, midline_px=mid)
    assert rule == "studied side" and out[250, 260] > 0 and out[250, 60] == 0


def test_isolate_arm_rejoins_an_arm_the_head_removal_cut_under_the_face():
    # an arm raised across the neck: the head-and-neck band cuts it into a shoulder stub and
    # the forearm-and-hand piece; the previous frame held only the stub (tracking locked on)
    fg = np.zeros((400, 400), np.uint8)
    skin = np.zeros_like(fg)
    cv2.circle(fg, (200, 80), 36, 255, -1)  # head incl. hair
    cv2.ellipse(skin, (200, 88), (28, 32), 0, 0, 360, 255, -1)  # face
    cv2.rectangle(skin, (188, 110), (212, 140), 255, -1)  # neck
    cv2.rectangle(fg, (150, 135), (250, 300), 255, -1)  # torso (clothed)
    arm = np.zeros_like(fg)
    cv2.line(arm, (160, 170), (330, 40), 255, 26)
    other = np.zeros_like(fg)
    cv2.line(other, (245, 150), (300, 290), 255, 26)  # the other arm, also touching the cut
    for m in (arm, other):
        skin |= m
        fg |= m
    body, head = remove_head(skin, fg, np.array([0.0, -1.0]))
    assert head is not None
    n, labels = cv2.connectedComponents(body, connectivity=8)
    stub = cv2.compare(labels, int(labels[165, 165]), cv2.CMP_EQ)
    assert n == 4 and (stub[arm > 0] > 0).mean() < 0.3  # stub, hand piece, other arm
    on = replace(EngineParams(), head_cut_join_deg=45.0)
    out, rule = isolate_arm(body, previous=stub, params=on)
    assert (out[arm > 0] > 0).mean() < 0.3  # without the cut: the stub alone
    cut = cv2.subtract(skin, body)
    out, rule = isolate_arm(body, previous=stub, params=on, cut=cut)
    assert "rejoined" in rule
    assert (out[arm > 0] > 0).mean() >= 0.97 and not (out[other > 0] > 0).any()
    face_neck = (skin > 0) & (arm == 0) & (other == 0)
    assert (out[face_neck] > 0).sum() <= 0.01 * face_neck.sum()  # not the face or the neck
    out, rule = isolate_arm(body, previous=stub, params=EngineParams(), cut=cut)
    assert (out[arm > 0] > 0).mean() < 0.3  # off by default (EngineParams.head_cut_join_deg)


# ---------------------------------------------------------------------------- limb split
def _limb(shape, pts, width):
    m = np.zeros(shape, np.uint8)
    cv2.polylines(m, [np.array(pts, np.int32).reshape(-1, 1, 2)], False, 255, width)
    return m


def test_split_limbs_keeps_the_limb_that_runs_straight_through_a_t():
    """A forearm across the other arm: the bar runs straight through the junction, the
    stem (the other arm) leaves it at a right angle and becomes a limb of its own."""
    bar = _limb((300, 400), [(40, 100), (360, 100)], 30)
    stem = _limb((300, 400), [(220, 100), (230, 280)], 26)
    pieces = split_limbs(bar | stem, EngineParams())
    assert len(pieces) == 2
    b = max(pieces, key=lambda m: np.count_nonzero(m[:, 40:80]))
    st = [m for m in pieces if m is not b][0]
    assert (b[bar > 0] > 0).mean() >= 0.97
    assert np.count_nonzero(b[130:, :]) == 0  # nothing of the stem beyond the bar
    assert (st[150:, :][stem[150:, :] > 0] > 0).mean() >= 0.97 and not st[:, :150].any()


def test_split_limbs_separates_two_crossing_limbs():
    a = _limb((300, 400), [(40, 60), (360, 240)], 26)
    b = _limb((300, 400), [(40, 240), (360, 60)], 26)
    pieces = split_limbs(a | b, EngineParams())
    assert len(pieces) == 2
    for m in (a, b):
        mine = [q for q in pieces if (q[m > 0] > 0).mean() >= 0.95]
        assert len(mine) == 1
        other = b if m is a else a
        far = cv2.subtract(other, cv2.dilate(m, np.ones((41, 41), np.uint8)))
        assert np.count_nonzero(mine[0][far > 0]) == 0  # the other limb away from the crossing


@pytest.mark.parametrize("flexion", [30, 90, 150])
def test_split_limbs_leaves_one_bent_arm_with_a_hand_whole(flexion):
    t = np.radians(flexion)
    elbow = np.array([200.0, 150.0])
    wrist = elbow + 130 * np.array([np.cos(t), np.sin(t)])
    m = _limb((400, 500), [(40, 150), tuple(elbow.astype(int)), tuple(wrist.astype(int))], 28)
    hand = wrist + 30 * np.array([np.cos(t), np.sin(t)])
    cv2.ellipse(m, tuple(hand.astype(int)), (34, 22), float(flexion), 0, 360, 255, -1)
    thumb = wrist + 25 * np.array([np.cos(t - 1.2), np.sin(t - 1.2)])
    cv2.line(m, tuple(wrist.astype(int)), tuple(thumb.astype(int)), 255, 12)
    pieces = split_limbs(m, EngineParams())
    assert len(pieces) == 1 and pieces[0] is m


def test_isolate_arm_splits_the_studied_arm_off_the_other_arm():
    """Side view: the studied arm (shoulder on the studied side, image left) reaches across
    the other shoulder, whose hanging arm joins it in one component."""
    studied = _limb((400, 400), [(60, 120), (180, 110), (340, 125)], 28)
    other = _limb((400, 400), [(200, 118), (215, 360)], 26)
    m = studied | other
    out, rule = isolate_arm(m, side_dir=np.array([-1.0, 0.0]))
    assert rule == "single component" and np.array_equal(out > 0, m > 0)
    out, rule = isolate_arm(m, side_dir=np.array([-1.0, 0.0]), params=EngineParams())
    assert rule.startswith("single component; limb") and rule.endswith("studied side")
    assert (out[studied > 0] > 0).mean() >= 0.97 and np.count_nonzero(out[170:, :]) == 0
    out, rule = isolate_arm(m, hints_px=np.array([[210.0, 340.0]]), params=EngineParams())
    assert rule.endswith("hints") and out[340, 212] > 0 and out[120, 60] == 0
    out, rule = isolate_arm(m, previous=other, params=EngineParams())
    assert rule.endswith("previous frame") and out[340, 212] > 0


def test_remove_head_is_not_fooled_by_a_hand_raised_above_it():
    """A hand raised higher than the head is as thick as the least head but hangs on a
    thin wrist: the head is the top of the trunk (head, neck, torso), the hand is kept."""
    fg, skin, arm = _person_masks()
    raised = np.zeros_like(fg)
    cv2.line(raised, (245, 150), (300, 90), 255, 26)  # upper arm
    cv2.line(raised, (300, 90), (305, 40), 255, 22)  # forearm
    cv2.ellipse(raised, (306, 18), (14, 20), 0, 0, 360, 255, -1)  # hand above the head
    cv2.line(raised, (305, 40), (306, 30), 255, 14)  # wrist
    skin |= raised
    fg |= raised
    out, head = remove_head(skin, fg, np.array([0.0, -1.0]), avoid=raised)
    assert head is not None
    centre, r = head
    assert np.hypot(*(centre - [200, 80])) <= 4 and r == pytest.approx(36, abs=3)
    assert out[88, 200] == 0 and out[125, 200] == 0  # face and neck gone
    hand = raised.copy()
    hand[100:] = 0  # forearm and hand, above the head's centre and outside the trunk
    assert (out[hand > 0] > 0).all()  # not cut off
    # the upper arm loses only its root beside the neck (within the head-and-neck band)
    assert (out[raised > 0] > 0).mean() >= 0.95


def test_remove_head_cuts_a_hand_off_the_other_shoulder():
    """The studied hand laid on the other shoulder beside the neck: the neck band,
    head_half_width_scale (1.5) head radii wide, parts the hand from that shoulder."""
    fg, skin, arm = _person_masks()
    hand = np.zeros_like(fg)
    cv2.line(hand, (245, 150), (205, 128), 255, 16)  # forearm across the chest, up to the neck
    cv2.circle(hand, (158, 128), 10, 255, -1)  # the hand on the other shoulder,
    cv2.line(hand, (205, 128), (158, 128), 255, 12)  # 42 px (1.2 head radii) beside the neck
    skin |= hand
    fg |= hand
    out, head = remove_head(skin, fg, np.array([0.0, -1.0]), avoid=arm | hand)
    assert head is not None and np.hypot(*(head[0] - [200, 80])) <= 4
    assert out[128, 164] == 0  # 36 px beside the vertical: inside the band
    assert out[150, 245] > 0  # the studied shoulder stays


def test_remove_head_finds_a_head_the_foreground_cut_off_at_the_neck():
    """Light skin before a light wall: face and neck drop out of the foreground and only
    the hair is left of the head, apart from the trunk; the head is still that hair, not the
    top of the torso, and an arm across the chest stays."""
    fg, skin, _ = _person_masks()
    fg[:] = 0
    skin[:] = 0
    cv2.ellipse(fg, (200, 66), (36, 26), 0, 180, 360, 255, -1)  # hair cap
    cv2.ellipse(fg, (200, 66), (36, 26), 0, 0, 180, 255, -1)
    cv2.rectangle(fg, (150, 135), (250, 300), 255, -1)  # torso
    across = _limb(fg.shape, [(120, 170), (320, 175)], 24)  # forearm across the chest
    skin |= across
    fg |= across
    out, head = remove_head(skin, fg, np.array([0.0, -1.0]))
    assert head is not None and np.hypot(*(head[0] - [200, 66])) <= 6
    assert (out[across > 0] > 0).mean() >= 0.97
