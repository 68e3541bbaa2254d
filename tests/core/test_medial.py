"""Medial line, thinning, second derivative and contour on synthetic shapes with exact answers."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from limbscope.core.medial import (
    arc_length,
    contour_of,
    longest_path,
    medial_line,
    resample_polyline,
    second_derivative,
    skeleton_graph,
    skeleton_nodes,
    smooth_polyline,
    zhang_suen,
)


def _capsule(shape, a, b, r):
    m = np.zeros(shape, np.uint8)
    cv2.line(m, a, b, 255, 2 * r)
    cv2.circle(m, a, r, 255, -1)
    cv2.circle(m, b, r, 255, -1)
    return m


def _corner(theta_deg: float, arm: float = 200.0, step: float = 1.0) -> np.ndarray:
    """A polyline with one corner of turning angle theta at the origin."""
    t = math.radians(theta_deg)
    a = np.array([[-arm, 0.0], [0.0, 0.0], [arm * math.cos(t), arm * math.sin(t)]])
    return resample_polyline(a, step)


def test_zhang_suen_thins_a_bar_to_its_centre_line():
    m = np.zeros((60, 200), np.uint8)
    m[20:41, 10:190] = 1  # 21 rows: centre row 30
    sk = zhang_suen(m)
    cols = np.flatnonzero(sk.any(axis=0))
    inner = cols[(cols > 30) & (cols < 170)]
    assert inner.size > 100
    for c in inner:
        rows = np.flatnonzero(sk[:, c])
        assert len(rows) == 1 and abs(rows[0] - 30) <= 1


def test_longest_path_of_an_l_skeleton_runs_end_to_end():
    sk = np.zeros((100, 100), np.uint8)
    sk[10, 10:80] = 1
    sk[10:90, 79] = 1
    sk[50, 79:95] = 1  # a spur of 15 px
    path = longest_path(sk)
    ends = {tuple(path[0]), tuple(path[-1])}
    assert ends == {(10.0, 10.0), (79.0, 89.0)}
    # length = 69 + 79 along 4-connected steps (no diagonals needed)
    assert arc_length(path)[-1] == pytest.approx(69 + 79, abs=1.5)


@pytest.mark.parametrize("theta", [10, 18.4, 30, 70, 120])
def test_second_derivative_at_a_corner_is_2_sin_half_angle(theta):
    pts = _corner(theta)
    D = second_derivative(pts, h=40.0)
    assert np.nanmax(D) == pytest.approx(2 * math.sin(math.radians(theta) / 2), abs=0.01)
    i = int(np.nanargmax(D))
    assert np.hypot(*pts[i]) <= 1.0  # the peak is at the corner


def test_second_derivative_is_zero_on_a_line_and_scale_free():
    line = resample_polyline(np.array([[0.0, 0.0], [300.0, 100.0]]), 1.0)
    assert np.nanmax(second_derivative(line, 30.0)) < 1e-9
    small, big = _corner(50, arm=100), _corner(50, arm=300)
    d_small = np.nanmax(second_derivative(small, 0.12 * 200))
    d_big = np.nanmax(second_derivative(big, 0.12 * 600))
    assert d_small == pytest.approx(d_big, abs=0.01)


def test_second_derivative_on_a_circle_closed():
    t = np.linspace(0, 2 * np.pi, 629, endpoint=False)
    r = 100.0
    circle = np.c_[r * np.cos(t), r * np.sin(t)]
    h = 10.0  # chord geometry: |x(s+h)-2x(s)+x(s-h)| = 2 r (1 - cos(h/r))
    D = second_derivative(circle, h, closed=True)
    assert np.allclose(D, 2 * r * (1 - math.cos(h / r)) / h, rtol=0.02)


def test_smooth_polyline_keeps_a_straight_line_in_place():
    line = resample_polyline(np.array([[0.0, 0.0], [100.0, 50.0]]), 1.0)
    sm = smooth_polyline(line, 5.0)
    assert np.abs(sm - line).max() < 1e-9


def test_medial_line_of_a_capsule_is_its_axis_extended_to_the_tips():
    m = _capsule((300, 500), (100, 150), (400, 150), 20)
    ml = medial_line(m)
    assert np.abs(ml.points[:, 1] - 150).max() <= 1.5
    xs = sorted([ml.points[0, 0], ml.points[-1, 0]])
    # the line ends on the boundary of the round caps: x = 80 and x = 420 (+-2 px)
    assert xs[0] == pytest.approx(80, abs=2.5) and xs[1] == pytest.approx(420, abs=2.5)
    assert ml.length == pytest.approx(340, abs=5)
    mid = ml.radius[len(ml.radius) // 2]
    assert mid == pytest.approx(20, abs=1.5)


def test_medial_line_is_empty_for_an_empty_mask():
    ml = medial_line(np.zeros((50, 50), np.uint8))
    assert ml.length == 0 and ml.points.shape == (0, 2)


@pytest.mark.parametrize("shape", [(1, 1), (1, 2), (4, 1)])
def test_a_silhouette_of_one_pixel_row_or_column_is_thinned_without_error(shape):
    """A 1 x 1 box (a lone pixel) once crashed the thinning: OpenCV reads a 1 x 1
    array as a scalar, so comparing it gave a 4 x 1 result (light-lab4 elbow session)."""
    from limbscope.core.medial import thin_silhouette

    m = np.zeros((20, 20), np.uint8)
    m[5 : 5 + shape[0], 7 : 7 + shape[1]] = 255
    t = thin_silhouette(m)
    assert t is not None and t.box == (7, 5, shape[1], shape[0])
    assert t.crop.shape == (shape[0] + 2 * t.pad, shape[1] + 2 * t.pad)
    assert int(t.crop.sum()) == 255 * shape[0] * shape[1]
    assert medial_line(m).length < 5.0  # a speck has no meaningful medial line


def test_contour_points_lie_on_the_mask_boundary():
    m = _capsule((200, 300), (60, 100), (240, 120), 18)
    c = contour_of(m)
    assert c.shape[1] == 2 and len(c) > 100
    xi, yi = c[:, 0].astype(int), c[:, 1].astype(int)
    assert (m[yi, xi] > 0).all()
    er = cv2.erode(m, np.ones((3, 3), np.uint8))
    assert (er[yi, xi] == 0).all()  # every contour pixel touches the background


def test_skeleton_nodes_by_crossing_number():
    """A one-pixel T has three ends and its junction where the stem meets the bar; the
    staircase of a 4-connected diagonal is a line (2 ends, no junction), although its
    step pixels have three 8-neighbours."""
    t = np.zeros((60, 80), np.uint8)
    t[10, 10:71] = 1
    t[11:50, 40] = 1
    ends, junc = skeleton_nodes(t)
    assert sorted(zip(*np.nonzero(ends), strict=True)) == [(10, 10), (10, 70), (49, 40)]
    assert np.argwhere(junc).tolist() == [[10, 40]]
    stair = np.zeros((40, 80), np.uint8)
    cv2.line(stair, (5, 5), (70, 30), 1, 1, lineType=cv2.LINE_4)  # L-shaped steps
    ends, junc = skeleton_nodes(stair)
    xs, ys, g = skeleton_graph(stair)
    assert np.count_nonzero(ends) == 2 and not junc.any()
    assert len(xs) == np.count_nonzero(stair) and (g != g.T).nnz == 0
    deg = np.diff(g.indptr)
    assert deg.max() >= 3  # staircase steps: the neighbour count would call them junctions


def test_thinning_is_reused_for_the_same_pixels_anywhere_in_the_image():
    """split_limbs and medial_line thin the same arm: the second call reuses the first's
    work (read-only), shifted to its own box; any other pixels are thinned afresh."""
    from limbscope.core import medial

    mask = np.zeros((120, 160), np.uint8)
    cv2.line(mask, (20, 30), (130, 90), 255, 11)
    medial._THINNED.clear()
    first = medial.thin_silhouette(mask)
    crop = mask[20:110, 10:145].copy()  # the same silhouette in a smaller image
    again = medial.thin_silhouette(crop)
    assert again.skeleton is first.skeleton and not again.skeleton.flags.writeable
    assert again.box == (first.box[0] - 10, first.box[1] - 20, *first.box[2:])
    medial._THINNED.clear()
    fresh = medial.thin_silhouette(crop)
    assert fresh.skeleton is not first.skeleton
    for name in ("crop", "dt", "small", "skeleton"):
        assert np.array_equal(getattr(fresh, name), getattr(again, name))
    assert fresh.box == again.box
    other = mask.copy()
    other[60, 75] = 0  # one pixel differs: thinned again
    assert medial.thin_silhouette(other).skeleton is not first.skeleton
    np.testing.assert_allclose(medial_line(crop).points + [10, 20], medial_line(mask).points,
                               rtol=0, atol=1e-9)
