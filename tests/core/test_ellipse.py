"""2D ellipse utilities (core.ellipse): conics, fits, residuals, the perspective ellipse."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from limbscope.core.ellipse import (
    Ellipse2D,
    conic_from_ellipse,
    ellipse_from_conic,
    fit_ellipse,
    fit_ellipse_constraints,
    fit_ellipse_dual,
    fit_ellipse_to_tangents,
    fit_perspective_ellipse,
    point_residuals,
    tangent_residuals,
)

PROPS = settings(max_examples=60, deadline=None)


@st.composite
def ellipses(draw, min_ratio: float = 0.2) -> Ellipse2D:
    """Ellipses of image size: 5-200 px, anywhere in a 2000 px frame, any orientation."""
    cx = draw(st.floats(-100, 2000))
    cy = draw(st.floats(-100, 2000))
    a = draw(st.floats(5.0, 200.0))
    b = a * draw(st.floats(min_ratio, 1.0))
    phi = draw(st.floats(-np.pi, np.pi))
    return Ellipse2D([cx, cy], a, b, phi)


def tangent_line(e: Ellipse2D, t: float) -> np.ndarray:
    """Unit-normal tangent line of ``e`` at parameter ``t`` (eq. 4.3)."""
    p = e.points(np.array([t]))[0]
    u, v = e.axes
    d = -e.a * np.sin(t) * u + e.b * np.cos(t) * v
    n = np.array([-d[1], d[0]]) / np.linalg.norm(d)
    return np.array([n[0], n[1], -n @ p])


def same(e: Ellipse2D, f: Ellipse2D, tol: float) -> None:
    """Same ellipse to ``tol`` (relative to its size); the axis angle only when not a circle."""
    scale = e.a
    np.testing.assert_allclose(f.centre, e.centre, atol=tol * scale)
    np.testing.assert_allclose([f.a, f.b], [e.a, e.b], atol=tol * scale)
    if e.a - e.b > 1e-3 * e.a:
        assert abs(np.sin(f.phi - e.phi)) < tol * 10 * e.a / (e.a - e.b)


# -------------------------------------------------------------- parametric
def test_parametric_form_eq_4_3():
    e = Ellipse2D([10.0, 20.0], 5.0, 2.0, np.pi / 6)
    p = e.points(np.array([0.0, np.pi / 2]))
    np.testing.assert_allclose(p[0], [10 + 5 * np.cos(np.pi / 6), 20 + 5 * np.sin(np.pi / 6)])
    np.testing.assert_allclose(p[1], [10 - 2 * np.sin(np.pi / 6), 20 + 2 * np.cos(np.pi / 6)])
    assert e.points(8).shape == (8, 2)


def test_ellipse_normalisation():
    e = Ellipse2D([0.0, 0.0], 2.0, 3.0, 0.25)  # b > a: axes swap, phi turns 90 degrees
    assert (e.a, e.b) == (3.0, 2.0) and np.isclose(e.phi, 0.25 + np.pi / 2 - np.pi)
    assert Ellipse2D([0, 0], 2, 1, np.pi).phi == 0.0
    assert Ellipse2D([0, 0], 2, 1, -np.pi / 2).phi == np.pi / 2
    with pytest.raises(ValueError):
        Ellipse2D([0, 0], 1.0, 0.0, 0.0)
    with pytest.raises(ValueError):
        Ellipse2D([np.nan, 0], 1.0, 1.0, 0.0)


@PROPS
@given(ellipses(min_ratio=0.05))
def test_conic_round_trip(e):
    C = conic_from_ellipse(e)
    xh = np.column_stack([e.points(16), np.ones(16)])
    q = np.einsum("ni,ij,nj->n", xh, C, xh)
    assert np.max(np.abs(q)) < 1e-9 * np.max(np.abs(C)) * np.max(np.abs(xh)) ** 2
    same(e, ellipse_from_conic(C), 1e-7)
    same(e, ellipse_from_conic(-3.0 * C), 1e-7)  # a conic is defined up to scale


def test_conic_coefficient_form_and_non_ellipses():
    # x^2/4 + y^2 = 1 as A x^2 + B xy + C y^2 + D x + E y + F
    e = ellipse_from_conic(np.array([0.25, 0, 1, 0, 0, -1]))
    assert np.isclose(e.a, 2) and np.isclose(e.b, 1) and np.isclose(e.phi, 0)
    assert ellipse_from_conic(np.array([1.0, 0, -1, 0, 0, -1])) is None  # hyperbola
    assert ellipse_from_conic(np.array([1.0, 0, 0, 0, -1, 0])) is None   # parabola
    assert ellipse_from_conic(np.array([1.0, 0, 1, 0, 0, 1])) is None    # imaginary
    assert ellipse_from_conic(np.array([1.0, 0, 1, 0, 0, 0])) is None    # a point
    assert ellipse_from_conic(np.full((3, 3), np.nan)) is None


# ------------------------------------------------------------------ residuals
def test_point_residuals_are_distances_near_the_curve():
    circle = Ellipse2D([3.0, -1.0], 10.0, 10.0, 0.0)
    d = np.array([-0.1, 0.0, 0.05, 0.2])
    p = circle.centre + np.outer(10 + d, [np.cos(0.7), np.sin(0.7)])
    r = point_residuals(circle, p)
    # Sampson distance of a circle: d (2r + d) / (2 (r + d)) = d - d^2 / (2 (r + d))
    np.testing.assert_allclose(r, d * (20 + d) / (2 * (10 + d)), rtol=1e-12, atol=1e-15)
    e = Ellipse2D([0.0, 0.0], 30.0, 10.0, 0.3)
    np.testing.assert_allclose(point_residuals(e, e.points(32)), 0.0, atol=1e-12)


@PROPS
@given(ellipses(), st.floats(0, 2 * np.pi), st.floats(-0.9, 5.0))
def test_tangent_residual_is_the_gap_to_the_parallel_tangent(e, t, shift):
    """A tangent moved by ``shift`` px (inward less than the semi-minor axis b >= 1 px)."""
    line = tangent_line(e, t)
    assert abs(tangent_residuals(e, line)[0]) < 1e-9 * e.a
    # move the line outward (away from the centre) by `shift` pixels
    side = np.sign(line[:2] @ e.centre + line[2])
    moved = line + np.array([0, 0, side * shift])
    np.testing.assert_allclose(tangent_residuals(e, moved), [shift], atol=1e-9 * e.a)
    # dual-conic check: l^T C* l = 0 for the tangent line
    Cs = np.linalg.inv(conic_from_ellipse(e))
    assert abs(line @ Cs @ line) < 1e-7 * np.linalg.norm(Cs) * np.linalg.norm(line) ** 2


# ---------------------------------------------------------------- point fit
@PROPS
@given(ellipses(), st.integers(5, 12), st.floats(0, 2 * np.pi), st.floats(0.5, 2 * np.pi))
def test_fit_ellipse_exact_points(e, n, t0, span):
    """Five or more exact points (even on an arc) give the ellipse back exactly."""
    t = t0 + np.linspace(0, span, n, endpoint=False)
    fit = fit_ellipse(e.points(t))
    assert fit.ellipse is not None, fit.reason
    same(e, fit.ellipse, 1e-6)
    assert fit.rms < 1e-6 * e.a


def test_fit_ellipse_eight_points_to_round_off():
    """The thesis' eight back-projected points (metres, plane coordinates)."""
    e = Ellipse2D([0.0123, -0.004], 0.045, 0.034, 1.1)
    fit = fit_ellipse(e.points(8))
    same(e, fit.ellipse, 1e-10)


def test_fit_ellipse_noise_and_failures():
    rng = np.random.default_rng(0)
    e = Ellipse2D([320.0, 240.0], 80.0, 40.0, 0.4)
    p = e.points(rng.uniform(0, 2 * np.pi, 200))
    fit = fit_ellipse(p + rng.normal(scale=0.5, size=p.shape))
    # 200 points with 0.5 px noise: parameters to well under a pixel, rms ~ 0.5 px
    same(e, fit.ellipse, 0.5 / 80)
    assert 0.35 < fit.rms < 0.65
    assert fit_ellipse(e.points(4)).ellipse is None
    assert "need >= 5" in fit_ellipse(e.points(4)).reason
    line = np.column_stack([np.arange(8.0), 2 * np.arange(8.0) + 1])
    assert fit_ellipse(line).ellipse is None
    p8 = e.points(8)
    p8[3] = np.nan
    assert fit_ellipse(p8).ellipse is not None  # 7 finite points remain


# ---------------------------------------------------------------- line fits
@PROPS
@given(ellipses(), st.integers(5, 10), st.integers(0, 2**32 - 1))
def test_fit_to_tangents_exact(e, n, seed):
    t = np.sort(np.random.default_rng(seed).uniform(0, 2 * np.pi, n))
    t[1:] = np.maximum(t[1:], t[:-1] + 0.3)  # distinct tangent directions
    lines = np.array([tangent_line(e, ti) for ti in t])
    fit = fit_ellipse_to_tangents(lines)
    assert fit.ellipse is not None, fit.reason
    same(e, fit.ellipse, 1e-6)


def test_fit_to_tangents_under_determined():
    e = Ellipse2D([0.0, 0.0], 3.0, 2.0, 0.0)
    fit = fit_ellipse_to_tangents(np.array([tangent_line(e, t) for t in (0, 1, 2, 3)]))
    assert fit.ellipse is None and "under-determined" in fit.reason


# ------------------------------------------------------- perspective ellipse
@PROPS
@given(ellipses(), st.integers(0, 2**32 - 1), st.integers(5, 8))
def test_perspective_ellipse_exact(e, seed, n_lines):
    """Two points on the ellipse and >= 5 tangent lines (overdetermined): the ellipse.

    With five or more lines the linear dual-conic fit is among the starts.
    """
    rng = np.random.default_rng(seed)
    t_pts = rng.uniform(0, 2 * np.pi) + np.array([0.0, np.pi + rng.uniform(-0.3, 0.3)])
    t_lines = rng.uniform(0, 2 * np.pi) + np.linspace(0, 2 * np.pi, n_lines, endpoint=False) \
        + rng.uniform(-0.2, 0.2, n_lines)
    lines = np.array([tangent_line(e, t) for t in t_lines])
    fit = fit_perspective_ellipse(e.points(t_pts), lines)
    assert fit.ellipse is not None, fit.reason
    same(e, fit.ellipse, 1e-6)


def test_perspective_ellipse_four_lines():
    """2 points + 4 lines (one constraint spare): the grid search finds the exact fit.

    Arbitrary configurations can have a competing local minimum the search
    misses (0 of 400 random trials here, but hypothesis found one with the
    points 0.3 rad off the major axis of a 4:1 ellipse); in the thesis
    geometry the points are near the ends of a diameter across the limb.
    """
    rng = np.random.default_rng(5)
    for _ in range(30):
        a = rng.uniform(10, 100)
        e = Ellipse2D(rng.uniform(0, 640, 2), a, a * rng.uniform(0.3, 1.0), rng.uniform(-3, 3))
        t0 = rng.uniform(-0.3, 0.3) + rng.choice([0.0, np.pi / 2])
        pts = e.points(np.array([t0, t0 + np.pi + rng.uniform(-0.2, 0.2)]))
        t_lines = rng.uniform(0, 2 * np.pi) + np.linspace(0, 2 * np.pi, 4, endpoint=False)
        fit = fit_perspective_ellipse(pts, np.array([tangent_line(e, t) for t in t_lines]))
        same(e, fit.ellipse, 1e-6)


def test_perspective_ellipse_minimal_with_init():
    """2 points + 3 lines: up to four exact solutions; a start near the truth finds it."""
    e = Ellipse2D([320.5, 211.0], 55.0, 23.0, 0.7)
    lines = np.array([tangent_line(e, t) for t in (0.3, 1.9, 4.0)])
    p = e.points(np.array([0.2, 3.5]))
    init = Ellipse2D(e.centre + 5, 50.0, 30.0, 0.5)
    fit = fit_perspective_ellipse(p, lines, init=init)
    same(e, fit.ellipse, 1e-6)
    # whatever solution the default starts find, it satisfies all five constraints
    free = fit_perspective_ellipse(p, lines)
    assert free.rms < 1e-6


def test_perspective_ellipse_reasons():
    e = Ellipse2D([0.0, 0.0], 3.0, 2.0, 0.0)
    lines = np.array([tangent_line(e, t) for t in (0.0, 2.0)])
    fit = fit_perspective_ellipse(e.points(2), lines)
    assert fit.ellipse is None and "need >= 3" in fit.reason
    fit = fit_perspective_ellipse(e.points(1), np.vstack([lines, lines]))
    assert fit.ellipse is None and "2 contour points" in fit.reason
    nan_lines = np.vstack([lines, np.full((1, 3), np.nan)])
    assert fit_perspective_ellipse(e.points(2), nan_lines).ellipse is None


def test_perspective_ellipse_noise():
    """0.5 px noise on the points and lines of a 60 x 30 px ellipse: errors of the same order."""
    rng = np.random.default_rng(1)
    e = Ellipse2D([400.0, 300.0], 60.0, 30.0, -0.4)
    errs = []
    for _ in range(20):
        lines = np.array([tangent_line(e, t) for t in np.linspace(0.3, 6.0, 6)])
        lines[:, 2] += rng.normal(scale=0.5, size=6)
        p = e.points(np.array([1.0, 1.0 + np.pi])) + rng.normal(scale=0.5, size=(2, 2))
        f = fit_perspective_ellipse(p, lines).ellipse
        errs.append(max(np.linalg.norm(f.centre - e.centre), abs(f.a - e.a), abs(f.b - e.b)))
    assert np.median(errs) < 1.5  # 8 constraints, 5 unknowns: ~ noise * sqrt(5/3) at worst


def test_robust_loss_resists_one_bad_line():
    e = Ellipse2D([0.0, 0.0], 40.0, 25.0, 0.2)
    lines = np.array([tangent_line(e, t) for t in np.linspace(0, 2 * np.pi, 9, endpoint=False)])
    lines[4, 2] += 15.0  # one line 15 px off
    plain = fit_ellipse_constraints(np.empty((0, 2)), lines).ellipse
    robust = fit_ellipse_constraints(np.empty((0, 2)), lines, loss="soft_l1", f_scale=1.0).ellipse
    err = lambda f: max(np.linalg.norm(f.centre - e.centre), abs(f.a - e.a), abs(f.b - e.b))  # noqa: E731
    assert err(robust) < 0.5 * err(plain)


def test_weighted_tangent_fit():
    e = Ellipse2D([0.01, -0.02], 0.04, 0.03, 0.5)
    lines = np.array([tangent_line(e, t) for t in np.linspace(0, 2 * np.pi, 8, endpoint=False)])
    w = np.linspace(200.0, 600.0, 8)  # pixels per metre of each line's view
    same(e, fit_ellipse_to_tangents(lines, weights=w).ellipse, 1e-8)
    same(e, fit_ellipse_to_tangents(lines, weights=w, loss="soft_l1", f_scale=0.5).ellipse, 1e-6)
    with pytest.raises(ValueError, match="line_weights"):
        fit_ellipse_to_tangents(lines, weights=w[:3])


# ------------------------------------------------------ closed-form dual fit
@PROPS
@given(ellipses(), st.integers(5, 10), st.integers(0, 2**32 - 1))
def test_dual_conic_fit_exact(e, n, seed):
    """Exact tangent lines: the linear dual-conic fit is the ellipse to round-off."""
    t = np.sort(np.random.default_rng(seed).uniform(0, 2 * np.pi, n))
    t[1:] = np.maximum(t[1:], t[:-1] + 0.3)
    fit = fit_ellipse_dual(np.array([tangent_line(e, ti) for ti in t]))
    assert fit.ellipse is not None, fit.reason
    same(e, fit.ellipse, 1e-9)
    assert fit.rms < 1e-9 * e.a


def test_dual_conic_fit_metric_scale():
    """A limb section in metres (the multi-view method's units), eight lines: to 1e-12 m."""
    e = Ellipse2D([0.0123, -0.004], 0.045, 0.034, 1.1)
    lines = np.array([tangent_line(e, t) for t in np.linspace(0, 2 * np.pi, 8, endpoint=False)])
    f = fit_ellipse_dual(lines).ellipse
    np.testing.assert_allclose([*f.centre, f.a, f.b], [0.0123, -0.004, 0.045, 0.034], atol=1e-12)
    assert abs(f.phi - 1.1) < 1e-9


def test_dual_conic_fit_noise_and_refinement():
    """0.5 px line noise on a 60 x 30 px ellipse: the linear fit is close, least squares closer."""
    rng = np.random.default_rng(3)
    e = Ellipse2D([400.0, 300.0], 60.0, 30.0, -0.4)
    err = lambda f: max(np.linalg.norm(f.centre - e.centre), abs(f.a - e.a), abs(f.b - e.b))  # noqa: E731
    lin, ref = [], []
    for _ in range(30):
        lines = np.array([tangent_line(e, t) for t in np.linspace(0.2, 6.2, 8)])
        lines[:, 2] += rng.normal(scale=0.5, size=8)
        d, f = fit_ellipse_dual(lines), fit_ellipse_to_tangents(lines)
        lin.append(err(d.ellipse))
        ref.append(err(f.ellipse))
        assert f.rms <= d.rms + 1e-12  # the refinement lowers the geometric residual
    assert np.median(lin) < 2.0 and np.median(ref) < 1.0
    assert np.median(ref) <= np.median(lin)


def test_dual_conic_fit_degenerate_inputs_give_reasons():
    e = Ellipse2D([0.0, 0.0], 3.0, 2.0, 0.0)
    four = np.array([tangent_line(e, t) for t in (0, 1, 2, 3)])
    assert "need >= 5" in fit_ellipse_dual(four).reason
    assert "need >= 5" in fit_ellipse_dual(np.vstack([four, np.full((2, 3), np.nan)])).reason
    # five lines through one point (a pencil): no conic is determined
    th = np.linspace(0.1, 2.9, 5)
    pencil = np.column_stack([np.cos(th), np.sin(th), -(np.cos(th) * 2 + np.sin(th) * 1)])
    fit = fit_ellipse_dual(pencil)
    assert fit.ellipse is None and "do not determine" in fit.reason
    # the same line five times
    fit = fit_ellipse_dual(np.repeat(four[:1], 5, axis=0))
    assert fit.ellipse is None and fit.reason
    # lines through two points only (two pencils): a degenerate dual conic
    p, q = np.array([-5.0, 0.0]), np.array([5.0, 0.0])
    rows = []
    for c, angles in ((p, (0.3, 1.2, 2.0)), (q, (0.5, 1.6, 2.6))):
        for a in angles:
            n = np.array([np.cos(a), np.sin(a)])
            rows.append([n[0], n[1], -n @ c])
    fit = fit_ellipse_dual(np.array(rows))
    assert fit.ellipse is None and fit.reason
    # tangents of a hyperbola x^2 - y^2 = 1 (lines x cosh t - y sinh t = 1, normalised)
    t = np.linspace(-1.5, 1.5, 6)
    h = np.column_stack([np.cosh(t), -np.sinh(t), -np.ones_like(t)])
    h /= np.hypot(h[:, 0], h[:, 1])[:, None]
    fit = fit_ellipse_dual(h)
    assert fit.ellipse is None and "hyperbola" in fit.reason


# ------------------------------------------------------- the small LM solver
@pytest.mark.parametrize("loss", ["linear", "soft_l1"])
def test_levenberg_marquardt_matches_scipy(loss):
    """The fits' own solver reaches scipy least_squares' optimum (same cost) to 1e-9."""
    from limbscope.core import ellipse as E
    from scipy.optimize import least_squares

    rng = np.random.default_rng(11)
    flat = 0
    for _ in range(10):
        e = Ellipse2D(rng.uniform(-1, 1, 2), rng.uniform(0.5, 2), rng.uniform(0.3, 0.5),
                      rng.uniform(-3, 3))
        lines = np.array([tangent_line(e, t) for t in np.sort(rng.uniform(0, 2 * np.pi, 9))])
        lines[:, 2] += rng.normal(scale=0.05, size=9)
        lines[3, 2] += 0.5  # one outlier line
        w = rng.uniform(0.5, 2.0, 9)
        pts = np.empty((0, 2))

        def evaluate(p, pts=pts, lines=lines, w=w):
            r, J = E._residuals_jacobian(p, pts, lines)
            return r * w, J * w[:, None]

        p0 = E._pack(Ellipse2D(e.centre + 0.1, e.a * 1.1, e.b * 0.9, e.phi + 0.1))
        f_scale = None if loss == "linear" else 0.1
        ours = E._levenberg_marquardt(evaluate, p0, f_scale, 200, 1e-12)
        ref = least_squares(lambda p: evaluate(p)[0], p0, jac=lambda p: evaluate(p)[1],
                            loss=loss, f_scale=f_scale or 1.0, xtol=1e-15, ftol=1e-15,
                            gtol=1e-15, max_nfev=2000)
        if not E._proper(ref.x):  # the optimum is a flat conic: ours must say so too
            assert not E._proper(ours.x)
            flat += 1
            continue
        assert ours.cost <= ref.cost * (1 + 1e-9)
        np.testing.assert_allclose(ours.x[:4], ref.x[:4], atol=1e-6)
        assert abs(np.sin(ours.x[4] - ref.x[4])) < 1e-6
    assert flat <= 2


def test_batched_residuals_equal_the_single_ones():
    """The multi-start screen evaluates K starts at once: the same numbers as one by one."""
    from limbscope.core import ellipse as E

    rng = np.random.default_rng(2)
    pts = rng.normal(size=(2, 2))
    lines = np.array([tangent_line(Ellipse2D([0.1, -0.2], 1.3, 0.7, 0.4), t)
                      for t in np.linspace(0, 6, 7)])
    P = np.column_stack([rng.normal(size=(6, 2)), rng.normal(size=(6, 2)) * 0.3,
                         rng.uniform(-3, 3, 6)])
    for points in (pts, np.empty((0, 2))):
        r, J = E._residuals_jacobian_batch(P, points, lines)
        for k, p in enumerate(P):
            r1, J1 = E._residuals_jacobian(p, points, lines)
            np.testing.assert_allclose(r[k], r1, rtol=1e-13, atol=1e-13)
            np.testing.assert_allclose(J[k], J1, rtol=1e-13, atol=1e-13)
    assert list(E._proper_rows(np.array([[0, 0, 0, -1, 0], [0, 0, 0, -10, 0],
                                         [np.nan, 0, 0, 0, 0], [0, 0, 31, 30.5, 0]]))) == \
        [True, False, False, False]
