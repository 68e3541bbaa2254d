"""The palm's breadth axis (core.hand) on an exact synthetic hand."""

from __future__ import annotations

import numpy as np
import pytest
from limbscope.core.anatomy import JointEllipse
from limbscope.core.camera import Rig
from limbscope.core.hand import palm_axis, with_palm_axis
from limbscope.core.joints2d import ViewObservation
from limbscope.core.phantom import look_at

TARGET = np.array([0.3, 0.2, 1.3])
ELBOW = np.array([0.05, 0.2, 1.3])
WRIST = TARGET  # forearm along +x, 25 cm
AXIS = np.array([1.0, 0.0, 0.0])
PALM_A, PALM_B = 0.040, 0.016  # a flat hand: semi-axes of its section
PALM_MAJOR = np.array([0.0, np.cos(0.6), np.sin(0.6)])  # breadth axis, perpendicular to AXIS


@pytest.fixture(scope="module")
def rig() -> Rig:
    cams = [
        look_at(name, tuple(c), tuple(TARGET + [0.1, 0, 0]), (640, 480), 800.0)
        for name, c in (("a", [0.3, 2.6, 1.6]), ("b", [0.6, -1.9, 1.1]), ("c", [0.0, 0.3, 3.8]),
                        ("d", [0.4, 2.0, -0.6]))
    ]
    return Rig(cams, "a")


def _silhouette(cam, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray]:
    """Medial line and contour of an elliptic cylinder along AXIS over [t0, t1] beyond WRIST.

    The silhouette generators touch the section where the plane through the
    camera centre and the generator is tangent: the tangents to the section
    ellipse from the camera centre projected along AXIS onto the section's plane.
    """
    minor = np.cross(AXIS, PALM_MAJOR)
    q = cam.centre - WRIST
    qx, qy = q @ PALM_MAJOR / PALM_A, q @ minor / PALM_B
    r, phi = np.hypot(qx, qy), np.arctan2(qy, qx)
    gens = []
    for sign in (1, -1):
        t = phi + sign * np.arccos(1.0 / r)
        gens.append(PALM_A * np.cos(t) * PALM_MAJOR + PALM_B * np.sin(t) * minor)
    s = np.linspace(t0, t1, 120)[:, None] * AXIS
    side1 = cam.project(WRIST + gens[0] + s)
    side2 = cam.project(WRIST + gens[1] + s)[::-1]
    contour = np.vstack([side1, side2])
    medial = cam.project(WRIST + s)
    return medial, contour


def _observations(rig: Rig, t0=0.0, t1=0.14) -> dict[str, ViewObservation]:
    none = dict.fromkeys(("shoulder", "elbow", "wrist"))
    out = {}
    for cam in rig:
        medial, contour = _silhouette(cam, t0, t1)
        out[cam.name] = ViewObservation(cam.name, 0, dict(none), dict.fromkeys(none, 0.0),
                                        dict.fromkeys(none, ""), medial, contour, 0)
    return out


def _wrist(major: np.ndarray, a: float = 0.029, b: float = 0.027) -> JointEllipse:
    return JointEllipse(WRIST, AXIS, major, a, b)


def test_palm_sections_recover_the_breadth_axis(rig):
    # a nearly round wrist whose fitted axis is 90 degrees off: as a doubled angle it points
    # exactly against the palm's, so the weighted mean keeps the palm's direction exactly
    wrong = np.cross(AXIS, PALM_MAJOR)
    found = palm_axis(rig, _observations(rig), ELBOW, _wrist(wrong))
    assert found is not None
    axis, used = found
    assert used == 5
    assert abs(axis @ AXIS) < 1e-12
    # the multi-view tangent fit is exact for a cylinder (0.0 degrees here); the tolerance
    # covers the contour's sampling (120 points along 14 cm)
    assert np.degrees(np.arccos(min(1.0, abs(axis @ PALM_MAJOR)))) < 0.05


def test_wrist_axis_stands_without_a_hand(rig):
    # the silhouette ends at the wrist: no section beyond it meets a medial line
    obs = _observations(rig, t0=-0.20, t1=-0.01)
    assert palm_axis(rig, obs, ELBOW, _wrist(PALM_MAJOR)) is None
    # two views are too few for a section (five tangent lines)
    two = dict(list(_observations(rig).items())[:2])
    assert palm_axis(rig, two, ELBOW, _wrist(PALM_MAJOR)) is None


def test_a_section_wider_than_a_hand_is_not_one(rig):
    # a wrist this small makes the 4 cm palm more than three wrist widths: refused
    assert palm_axis(rig, _observations(rig), ELBOW, _wrist(PALM_MAJOR, 0.012, 0.011)) is None


def test_with_palm_axis_turns_only_the_axis():
    w = _wrist(np.array([0.0, 1.0, 0.0]))
    turned = with_palm_axis(w, PALM_MAJOR + 0.3 * AXIS)  # off-plane part projected away
    assert turned.major == pytest.approx(PALM_MAJOR, abs=1e-12)
    assert turned.centre == pytest.approx(w.centre)
    assert turned.normal == pytest.approx(w.normal)
    assert (turned.a, turned.b) == (w.a, w.b)
    assert with_palm_axis(w, AXIS) is w  # no direction in the plane: unchanged


def test_contour_points_many_equals_contour_points_at(rig):
    """The palm's batched crossings are exactly the per-point ones (hits, misses, NaN)."""
    from limbscope.core.joints2d import contour_points_at, contour_points_many

    rng = np.random.default_rng(7)
    for obs in _observations(rig).values():
        xs = obs.medial[rng.integers(0, len(obs.medial), 12)] + rng.normal(0, 12, (12, 2))
        xs[3] = np.nan
        xs[5] = obs.medial[0]  # the line's end: no pair
        many = contour_points_many(obs, xs, 15.0)
        ones = [contour_points_at(obs, x, 15.0) for x in xs]
        assert [m is None for m in many] == [o is None for o in ones]
        assert any(o is not None for o in ones) and any(o is None for o in ones)
        for m, o in zip(many, ones, strict=True):
            if o is not None:
                assert np.array_equal(m, o)
