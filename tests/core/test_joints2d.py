"""Critical points (thesis 4.7) on synthetic bent-arm silhouettes with known joints.

The synthetic arm: an upper arm (tapered capsule, radius 24 -> 20 px, 180 px
from shoulder S to elbow E), a forearm (radius 20 -> 13 px, 160 px from E to
wrist W) and a hand (ellipse 42 x 21 px starting just before W).  The elbow
angle is the interior angle at E (180 = straight).
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from limbscope.core.joints2d import JOINTS, ViewTracker, _eq42, locate_joints
from limbscope.core.params import EngineParams


def _tapered(img, a, b, ra, rb):
    t = np.linspace(0, 2 * np.pi, 90, endpoint=False)
    pts = np.vstack(
        [
            np.c_[a[0] + ra * np.cos(t), a[1] + ra * np.sin(t)],
            np.c_[b[0] + rb * np.cos(t), b[1] + rb * np.sin(t)],
        ]
    )
    hull = cv2.convexHull(np.round(pts * 16).astype(np.int32))
    cv2.fillPoly(img, [hull], 255, lineType=cv2.LINE_8, shift=4)


def arm_mask(angle=110.0, size=(640, 480), S=(150.0, 150.0), k=1.0, dir0=0.0, hand=True):
    """Silhouette and true (S, E, W); ``k`` scales every length."""
    img = np.zeros((size[1], size[0]), np.uint8)
    S = np.array(S, float) * k
    d1 = np.array([math.cos(dir0), math.sin(dir0)])
    E = S + 180 * k * d1
    turn = math.radians(180 - angle)
    c, s = math.cos(turn), math.sin(turn)
    d2 = np.array([c * d1[0] - s * d1[1], s * d1[0] + c * d1[1]])
    W = E + 160 * k * d2
    _tapered(img, S, E, 24 * k, 20 * k)
    _tapered(img, E, W, 20 * k, 13 * k)
    if hand:
        hc = W + 38 * k * d2
        cv2.ellipse(
            img,
            (int(round(hc[0])), int(round(hc[1]))),
            (int(42 * k), int(21 * k)),
            math.degrees(math.atan2(d2[1], d2[0])),
            0,
            360,
            255,
            -1,
        )
    return img, S, E, W


def _dist_to_polyline(p, poly):
    a, b = poly, np.roll(poly, -1, axis=0)
    e = b - a
    t = np.clip(((p - a) * e).sum(1) / np.maximum((e * e).sum(1), 1e-12), 0, 1)
    return float(np.min(np.hypot(*(a + t[:, None] * e - p).T)))


DEFAULT = EngineParams()
THESIS = EngineParams.thesis()


@pytest.mark.parametrize("angle", [60, 90, 110, 140, 155])
def test_default_elbow_within_2px(angle):
    m, S, E, W = arm_mask(angle)
    obs = ViewTracker("c", DEFAULT).observe(0, m)
    assert obs.found("elbow"), obs.reason["elbow"]
    assert np.hypot(*(obs.centres["elbow"] - E)) <= 2.0
    assert obs.source["elbow"] == "corner"


@pytest.mark.parametrize("angle", [70, 110, 140])
def test_thesis_elbow_within_one_limb_radius(angle):
    # argmax D on the thinned, smoothed medial line sits inside the rounded corner:
    # off the joint by less than the limb radius (20-24 px here)
    m, S, E, W = arm_mask(angle)
    obs = ViewTracker("c", THESIS).observe(0, m)
    assert obs.found("elbow"), obs.reason["elbow"]
    assert np.hypot(*(obs.centres["elbow"] - E)) < 20.0


def test_straight_arm_has_no_elbow():
    m, *_ = arm_mask(178)
    obs = ViewTracker("c", THESIS).observe(0, m)
    assert obs.points["elbow"] is None
    assert "D_min" in obs.reason["elbow"]
    assert obs.confidence["elbow"] == 0.0


@pytest.mark.parametrize("params", [DEFAULT, THESIS], ids=["default", "thesis"])
@pytest.mark.parametrize("angle", [80, 120, 150])
def test_wrist_and_shoulder_located(params, angle):
    m, S, E, W = arm_mask(angle)
    obs = ViewTracker("c", params).observe(0, m)
    # the wrist's defects lie where the forearm taper meets the hand, a few px around W
    assert obs.found("wrist"), obs.reason["wrist"]
    assert np.hypot(*(obs.centres["wrist"] - W)) <= 6.0
    assert obs.source["wrist"] == "convexity defects"
    # shoulder: one radius in from the shoulder tip, i.e. at S (+- 1/4 radius)
    assert obs.found("shoulder"), obs.reason["shoulder"]
    assert np.hypot(*(obs.centres["shoulder"] - S)) <= 6.0
    # the medial line runs from the shoulder end
    assert np.hypot(*(obs.medial[0] - S)) < np.hypot(*(obs.medial[-1] - S))


@pytest.mark.parametrize("params", [DEFAULT, THESIS], ids=["default", "thesis"])
def test_contour_points_on_boundary_and_straddle_the_medial_line(params):
    m, S, E, W = arm_mask(115, dir0=0.3)
    obs = ViewTracker("c", params).observe(0, m)
    for j in JOINTS:
        pts = obs.points[j]
        assert pts is not None and pts.shape == (2, 2), (j, obs.reason[j])
        for q in pts:
            assert _dist_to_polyline(q, obs.contour) <= 0.75
        # the segment between the two points crosses the medial line: the points'
        # signed distances to the medial tangent at the joint differ in sign
        c = obs.centres[j]
        i = int(np.argmin(np.hypot(*(obs.medial - c).T)))
        a, b = obs.medial[max(0, i - 10)], obs.medial[min(len(obs.medial) - 1, i + 10)]
        t = (b - a) / np.hypot(*(b - a))
        side = [np.sign(t[0] * (q - c)[1] - t[1] * (q - c)[0]) for q in pts]
        assert side[0] * side[1] < 0, j


def test_default_contour_points_lie_on_the_perpendicular():
    m, S, E, W = arm_mask(180, hand=False)
    obs = ViewTracker("c", DEFAULT).observe(0, m)
    a, b = obs.points["shoulder"]
    # straight horizontal arm: the perpendicular is vertical, the points straddle y = 150
    assert abs(a[0] - b[0]) < 1.0
    assert sorted([a[1], b[1]]) == pytest.approx([150 - 24, 150 + 24], abs=1.5)


def test_elbow_is_scale_free():
    small = ViewTracker("c", DEFAULT).observe(0, arm_mask(120)[0])
    m2, S2, E2, W2 = arm_mask(120, size=(1280, 960), k=2.0)
    big = ViewTracker("c", DEFAULT).observe(0, m2)
    assert big.found("elbow") and small.found("elbow")
    assert np.hypot(*(big.centres["elbow"] - E2)) <= 2.0
    assert big.confidence["elbow"] == pytest.approx(small.confidence["elbow"], abs=0.05)


def test_short_branch_invalidates_wrist_and_shoulder():
    m, *_ = arm_mask(120, k=0.2, S=(700.0, 700.0))  # medial line ~ 90 px < 100 px
    obs = ViewTracker("c", THESIS).observe(0, m)
    for j in ("wrist", "shoulder"):
        assert obs.points[j] is None
        assert "longest medial branch" in obs.reason[j]


def test_empty_mask_and_hole_are_data_not_errors():
    tr = ViewTracker("c", DEFAULT)
    obs = tr.observe(3, np.zeros((480, 640), np.uint8))
    assert obs.frame == 3 and obs.mask_area == 0
    assert all(obs.points[j] is None and obs.reason[j] for j in JOINTS)
    hole = tr.process(4, None)
    assert all(hole.points[j] is None and "hole" in hole.reason[j] for j in JOINTS)


def test_eq_4_2_acceptance():
    p = EngineParams()
    assert _eq42(0.50, 0.45, p)  # |D1 - D0| = 0.05 < 0.078, D1 > 0.32
    assert not _eq42(0.50, 0.40, p)  # change 0.10 >= Delta
    assert not _eq42(0.30, 0.29, p)  # below D_min
    assert _eq42(0.33, None, p)


def test_predicted_elbow_used_on_a_straight_arm():
    m, S, E, W = arm_mask(179)
    res, med, _ = locate_joints(m, DEFAULT, predicted={"elbow": (E[0] + 3.0, E[1] + 5.0)})
    assert res.source["elbow"] == "prediction"
    assert np.hypot(*(res.centres["elbow"] - E)) <= 4.0  # projection of the prediction on the line
    thesis, _, _ = locate_joints(m, THESIS, predicted={"elbow": tuple(E)})
    assert thesis.points["elbow"] is None  # the thesis path ignores predictions


def test_length_ratio_elbow_on_a_straight_arm():
    # shoulder-elbow / shoulder-wrist is 180 / 340 = 0.53 here, the default prior 0.56:
    # the estimate lands (0.56 - 0.53) * 340 = 10 px distal of the joint, plus rounding
    m, S, E, W = arm_mask(179)
    obs = ViewTracker("c", DEFAULT).observe(0, m)
    assert obs.source["elbow"] == "length-ratio" and obs.found("elbow")
    assert np.hypot(*(obs.centres["elbow"] - E)) <= 15.0
    assert obs.confidence["elbow"] < 0.5
    exact = ViewTracker("c", DEFAULT.with_(elbow_length_ratio=180 / 340)).observe(0, m)
    assert np.hypot(*(exact.centres["elbow"] - E)) <= 6.0


def test_tracking_keeps_the_previous_elbow():
    tr = ViewTracker("c", DEFAULT)
    first = tr.observe(0, arm_mask(100)[0])
    second = tr.observe(1, arm_mask(104)[0])
    assert first.found("elbow") and second.found("elbow")
    assert np.hypot(*(first.centres["elbow"] - second.centres["elbow"])) < 3.0


def test_an_end_on_the_image_border_is_the_hand():
    # the hand leaves the image at the top: the thin end is cut by the border, the
    # thickness rule alone would not decide it (both ends are cut wide)
    m, S, E, W = arm_mask(140, S=(300.0, 400.0), dir0=-math.pi / 2)
    m[:60] = 0
    obs = ViewTracker("c", DEFAULT).observe(0, m)
    assert np.hypot(*(obs.medial[0] - S)) < np.hypot(*(obs.medial[-1] - S))
    assert obs.found("shoulder") and np.hypot(*(obs.centres["shoulder"] - S)) <= 8


def test_predicted_shoulder_sets_the_orientation():
    m, S, E, W = arm_mask(120)
    res, med, _ = locate_joints(m, DEFAULT, predicted={"shoulder": tuple(W)})
    assert np.hypot(*(med.points[0] - W)) < np.hypot(*(med.points[-1] - W))  # trusted as given


def test_phantom_views_find_the_joints_near_the_truth(phantom_session):
    """The 2D stage on the shared small phantom session (12 frames, 4 views, 320 x 240).

    Measured when written: shoulder found in 100 % of views (median error
    3 px), elbow 77 % (10 px), wrist 92 % (7 px); the bounds leave about 2x
    margin, while an isolation or orientation failure moves a joint by
    50-150 px and drops coverage.
    """
    import csv

    from limbscope.core.session import (
        iter_background_frames,
        iter_camera_frames,
        load_session,
        sync_plan,
    )

    root = phantom_session()
    ses = load_session(root)
    plan = sync_plan(ses)
    gt = list(csv.DictReader(open(root / "ground_truth.csv")))
    found = {j: [] for j in JOINTS}
    err = {j: [] for j in JOINTS}
    for cam in ses.rig:
        tr = ViewTracker(cam.name, DEFAULT, side=ses.subject.side, camera_model=cam)
        tr.learn_background(iter_background_frames(ses, cam.name, plan))
        for k, img in iter_camera_frames(ses, cam.name, plan):
            obs = tr.process(k, img)
            truth = cam.project(
                np.array([[float(gt[k][f"{j}_{a}"]) for a in "xyz"] for j in JOINTS])
            )
            for i, j in enumerate(JOINTS):
                found[j].append(obs.found(j))
                if obs.found(j):
                    err[j].append(np.hypot(*(obs.points[j].mean(axis=0) - truth[i])))
    bounds = {"shoulder": (0.9, 8.0), "elbow": (0.6, 20.0), "wrist": (0.75, 15.0)}
    for j, (min_found, max_median) in bounds.items():
        assert np.mean(found[j]) >= min_found, (j, np.mean(found[j]))
        assert np.median(err[j]) <= max_median, (j, np.median(err[j]))
