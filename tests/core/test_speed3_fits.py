"""Speed changes of the 3D stage's fits and the skin model (helper speed3).

* a tangent-only ellipse fit whose linear (dual-conic) start is not an ellipse tries the
  caller's start before the 13-start grid search;
* remembered camera constants, ``[R | t]`` stacks and undistortions give the values
  computed afresh;
* the skin Gaussian's covariance from contiguous rows is ``np.cov``'s.
"""

from __future__ import annotations

import numpy as np
import pytest
from limbscope.core import camera as C
from limbscope.core import ellipse as E
from limbscope.core import reconstruct as R
from limbscope.core import segment as S


def _tangents(e: E.Ellipse2D, angles: np.ndarray, noise: float, rng) -> np.ndarray:
    n = np.column_stack([np.cos(angles), np.sin(angles)])
    u, v = e.axes
    h = np.sqrt(e.a**2 * (n @ u) ** 2 + e.b**2 * (n @ v) ** 2)
    return np.column_stack([n, -(n @ e.centre) - h + noise * rng.normal(size=len(angles))])


def _hyperbolic_cases(count: int):
    """Noisy tangents of a flat ellipse whose dual-conic fit is not an ellipse."""
    out = []
    for seed in range(1000):
        rng = np.random.default_rng(seed)
        e = E.Ellipse2D([0.0, 0.0], 1.0, 0.35, rng.uniform(-1.5, 1.5))
        lines = _tangents(e, np.sort(rng.uniform(0, 2 * np.pi, 7)), 0.08, rng)
        mu, s = E._line_normaliser(lines)
        if E._dual_fit(E._lines_normalised(lines, mu, s))[0] is None:
            out.append(lines)
            if len(out) == count:
                return out
    raise AssertionError("too few hyperbolic cases")


def test_failed_dual_start_tries_the_callers_start_before_the_grid(monkeypatch):
    calls = []
    coarse = E._coarse_batch
    monkeypatch.setattr(E, "_coarse_batch", lambda *a: calls.append(1) or coarse(*a))
    init = E.Ellipse2D([0.0, 0.0], 0.7, 0.7, 0.0)
    same = both = init_only = grid_after_init = 0
    for lines in _hyperbolic_cases(60):
        calls.clear()
        fit = E.fit_ellipse_to_tangents(lines, init=init)
        searched = bool(calls)
        calls.clear()
        grid = E.fit_ellipse_to_tangents(lines)  # no caller's start: the grid at once
        assert calls, "without a caller's start a failed dual fit must search the grid"
        if fit.ellipse is not None and not searched:
            # the caller's start converged: no grid, and a proper ellipse that fits
            assert fit.ellipse.b > 0 and np.isfinite(fit.rms)
            init_only += 1
        else:
            grid_after_init += searched
        if fit.ellipse is not None and grid.ellipse is not None:
            both += 1
            assert fit.rms <= 2.0 * grid.rms  # a local optimum at worst, not a wild one
            same += abs(fit.rms - grid.rms) <= 1e-6 * grid.rms
    assert init_only >= 20 and grid_after_init >= 10  # both paths are exercised
    assert same >= 0.75 * both  # mostly the grid's own optimum


def test_dual_start_still_comes_first():
    rng = np.random.default_rng(5)
    e = E.Ellipse2D([0.2, -0.1], 0.06, 0.035, 0.3)
    lines = _tangents(e, np.linspace(0, 2 * np.pi, 8, endpoint=False), 0.0, rng)
    far = E.Ellipse2D([5.0, 5.0], 3.0, 0.1, 1.0)  # a poor caller's start is not used
    fit = E.fit_ellipse_to_tangents(lines, init=far)
    assert fit.rms < 1e-9
    np.testing.assert_allclose(fit.ellipse.centre, e.centre, atol=1e-9)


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
