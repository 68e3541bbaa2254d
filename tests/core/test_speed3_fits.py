"""Speed changes of the 3D stage's fits and the skin model (helper speed3).

* remembered camera constants, ``[R | t]`` stacks and undistortions give the values
  computed afresh;
* the skin Gaussian's covariance from contiguous rows is ``np.cov``'s.
"""

from __future__ import annotations

import numpy as np
import pytest
from limbscope.core import camera as C
from limbscope.core import reconstruct as R
from limbscope.core import segment as S


def _camera(dist, name="c0"):
    K = np.array([[800.0, 0, 320], [0, 790, 240], [0, 0, 1]])
    a = 0.2
    Rm = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    return C.Camera(name, (640, 480), K, np.asarray(dist, float), Rm, np.array([0.1, 0, 2.5]))


@pytest.mark.parametrize("dist", [[0.0] * 5, [-0.2, 0.05, 0.001, -0.002, 0.01]])
def test_projection_matches_opencv_and_undistortion_memo_is_safe(dist):
    import cv2

    cam = _camera(dist)
    X = np.random.default_rng(1).uniform(-0.3, 0.3, (20, 3))
    ref = cv2.projectPoints(X, cv2.Rodrigues(cam.R)[0], cam.t, cam.K, cam.dist)[0][:, 0]
    np.testing.assert_allclose(cam.project(X), ref, atol=1e-9)
    x = cam.project(X)
    x[3] = np.nan
    first = cam.normalized(x)
    first[0] = 99.0  # callers may change what they get: the memo keeps its own copy
    again = cam.normalized(x)
    fresh = _camera(dist).normalized(x)
    np.testing.assert_array_equal(again, fresh)
    assert np.all(np.isnan(again[3])) and not np.any(again[0] == 99.0)
    np.testing.assert_allclose(cam.distort_normalized(again[np.isfinite(again[:, 0])]),
                               np.delete(x, 3, axis=0), atol=1e-6)


def test_pose_stacks_are_the_cameras_own_and_read_only():
    cams = [_camera([0.0] * 5, "a"), _camera([0.0] * 5, "b")]
    Rt = C._rt_stack(cams)
    assert Rt is C._rt_stack(cams) and not Rt.flags.writeable
    np.testing.assert_array_equal(Rt[1], np.hstack([cams[1].R, cams[1].t[:, None]]))
    centres, Rs, ts = R._pose_stacks(cams)
    np.testing.assert_array_equal(centres[0], cams[0].centre)
    np.testing.assert_array_equal(Rs[1], cams[1].R)
    np.testing.assert_array_equal(ts[1], cams[1].t)
    assert not (centres.flags.writeable or Rs.flags.writeable or ts.flags.writeable)


def test_skin_gaussian_covariance_is_numpys():
    rng = np.random.default_rng(2)
    x = (rng.normal(size=(5000, 2)) * [6.0, 3.0] + [110.0, 80.0]).astype(np.float32)
    mean, cov = S._fit_gaussian(x)
    np.testing.assert_array_equal(mean, x.mean(axis=0).astype(np.float64))
    np.testing.assert_array_equal(cov, np.cov(x.T.astype(np.float64)) + np.eye(2))


def test_adaptive_skin_test_equals_the_whole_list_computation():
    """Fitting and testing only the prior's pixels gives the whole-list answer."""
    from limbscope.core.params import EngineParams

    rng = np.random.default_rng(4)
    skin = np.clip(rng.normal([90, 120, 190], [12, 14, 16], (6000, 3)), 0, 255)
    other = rng.uniform(0, 255, (4000, 3))
    pixels = np.vstack([skin, other]).astype(np.uint8)[rng.permutation(10000)]
    params = EngineParams(skin_filter="adaptive")
    model = S.SkinModel(params)
    for _ in range(3):  # a blended model after a few frames
        got = model.classify(pixels)
    prior = S.chroma_skin_prior(pixels, params)
    ref = prior & (S._mahalanobis2(S._rg(pixels), model.mean, model.cov)
                   <= params.skin_mahalanobis**2)
    np.testing.assert_array_equal(got, ref)
    assert 0.3 * len(pixels) < got.sum() < 0.8 * len(pixels)
    # the fitted Gaussian is the one of the prior's pixels (subsampled as before)
    fresh = S.SkinModel(params)
    fresh.classify(pixels)
    rg = S._rg(pixels)[prior]
    mean, cov = S._robust_gaussian(rg[:: max(1, len(rg) // 4000)], params.skin_adapt_iterations)
    np.testing.assert_array_equal(fresh.mean, mean)
    np.testing.assert_array_equal(fresh.cov, cov)


def test_joint_centres_remembered_per_joint_equal_one_batch():
    """Joints triangulated on their own (and remembered) give the all-joints batch's values."""
    from limbscope.core.anatomy import JOINTS

    cams = [_camera([-0.1, 0.02, 0.0, 0.0, 0.0], f"c{i}") for i in range(4)]
    # spread the views: turn each camera about the vertical axis
    rig_cams = []
    for i, c in enumerate(cams):
        a = 0.5 * i - 0.75
        Rm = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
        rig_cams.append(C.Camera(c.name, c.image_size, c.K, c.dist, Rm, np.array([0.0, 0, 2.5])))
    rig = C.Rig(tuple(rig_cams), "c0")
    rng = np.random.default_rng(7)
    centres = rng.uniform(-0.2, 0.2, (3, 3))
    points = {}
    for j, X in zip(JOINTS, centres, strict=True):
        points[j] = {}
        for cam in rig:
            ends = np.array([X - [0.03, 0, 0], X + [0.03, 0, 0]])
            points[j][cam.name] = cam.project(ends) + rng.normal(0, 0.3, (2, 2))
    points["elbow"]["c2"] = points["elbow"]["c2"] + 40.0  # an outlier view to reject
    points["wrist"]["c3"] = None

    def batch(pts):  # the formulation before the per-joint memo
        mids = np.full((4, 3, 2), np.nan)
        for v, cam in enumerate(rig):
            for j, joint in enumerate(JOINTS):
                p = R._valid_points(pts[joint][cam.name])
                if p is not None:
                    xn = cam.normalized(p)
                    mids[v, j] = cam.distort_normalized(xn.mean(axis=0)[None])[0]
        return C.triangulate_robust(rig.cameras, mids, 10.0)

    R._CENTRE_MEMO.clear()
    got = R.joint_centres(rig, points, 10.0)
    ref = batch(points)
    for g, r in zip(got, ref, strict=True):
        np.testing.assert_allclose(g, r, rtol=0, atol=1e-9)
    assert not got[2][2, 1] and got[2][:, 0].all()  # the elbow's bad view was rejected
    # one joint changed: the others come from the memo, the values stay the batch's
    points["shoulder"]["c1"] = points["shoulder"]["c1"] + 0.5
    got2 = R.joint_centres(rig, points, 10.0)
    ref2 = batch(points)
    for g, r in zip(got2, ref2, strict=True):
        np.testing.assert_allclose(g, r, rtol=0, atol=1e-9)
    assert not np.allclose(got2[0][0], got[0][0], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(got2[0][1:], got[0][1:])
    got2[0][:] = 0.0  # callers own what they get
    np.testing.assert_array_equal(R.joint_centres(rig, points, 10.0)[0], ref2[0])
