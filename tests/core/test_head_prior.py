"""The per-view head prior (EngineParams.head_prior): remove_head with a prior and a
template on synthetic masks with known answers, and the ViewTracker's bookkeeping."""

import cv2
import numpy as np
import pytest
from limbscope.core.joints2d import ViewTracker
from limbscope.core.params import EngineParams
from limbscope.core.segment import Segmentation, remove_head

UP = np.array([0.0, -1.0])
HEAD_C, HEAD_R = np.array([200.0, 80.0]), 36.0


def _person():
    """Foreground (head with hair r = 36 at (200, 80), torso, arm) and skin (face, neck,
    shoulders, arm) of a frontal person, as in test_segment."""
    fg = np.zeros((400, 400), np.uint8)
    skin = np.zeros_like(fg)
    cv2.circle(fg, (200, 80), 36, 255, -1)
    cv2.ellipse(skin, (200, 88), (28, 32), 0, 0, 360, 255, -1)  # face
    cv2.rectangle(skin, (188, 110), (212, 140), 255, -1)  # neck
    cv2.rectangle(fg, (150, 135), (250, 300), 255, -1)  # torso
    cv2.rectangle(skin, (150, 135), (250, 150), 255, -1)  # bare shoulders
    other = np.zeros_like(fg)
    cv2.line(other, (155, 150), (110, 290), 255, 26)
    skin |= other
    fg |= other
    return fg, skin


def _raised_forearm(x: int = 164, width: int = 26) -> np.ndarray:
    """The studied arm: upper arm out to the side, forearm raised past the cheek to above
    the head (its top tops the trunk)."""
    m = np.zeros((400, 400), np.uint8)
    pts = np.array([(245, 150), (x, 170), (x, 30)], np.int32)
    cv2.polylines(m, [pts.reshape(-1, 1, 2)], False, 255, width)
    return m


def _with(fg, skin, arm):
    return fg | arm, skin | arm


def test_a_forearm_raised_past_the_face_misleads_the_fit_and_the_prior_restores_the_head():
    fg, skin = _with(*_person(), _raised_forearm())
    _, head = remove_head(skin, fg, UP)
    # without the prior the top of the trunk is the forearm beside the face: no head, or
    # a small one far from it
    assert head is None or (head[1] < HEAD_R / 1.15 or np.hypot(*(head[0] - HEAD_C)) > 9)
    fit: list[str] = []
    out, head = remove_head(skin, fg, UP, prior=(HEAD_C, HEAD_R), fit=fit)
    assert fit == ["prior"] and head is not None
    assert np.hypot(*(head[0] - HEAD_C)) <= 2 and head[1] == pytest.approx(HEAD_R, abs=2)
    assert out[88, 200] == 0 and out[125, 200] == 0  # face and neck removed


def test_a_prior_that_agrees_changes_nothing():
    fg, skin = _person()
    ref, head0 = remove_head(skin, fg, UP)
    fit: list[str] = []
    out, head = remove_head(skin, fg, UP, prior=(HEAD_C + [3, -2], HEAD_R * 1.05), fit=fit)
    assert fit == ["measured"] and np.array_equal(out, ref)
    assert np.array_equal(head[0], head0[0]) and head[1] == head0[1]


def test_a_prior_with_nothing_thick_near_it_leaves_the_fit_alone():
    fg, skin = _person()
    ref, head0 = remove_head(skin, fg, UP)
    fit: list[str] = []
    out, head = remove_head(skin, fg, UP, prior=(np.array([350.0, 350.0]), HEAD_R), fit=fit)
    assert fit == ["inconsistent"] and np.array_equal(out, ref)
    assert np.array_equal(head[0], head0[0])


def test_a_prior_radius_far_below_the_head_is_refused_and_capped():
    """A fit 1.5 times the prior radius is not this view's head: the thick point nearest
    the prior centre stands, no thicker than the prior."""
    fg, skin = _person()
    fit: list[str] = []
    _, head = remove_head(skin, fg, UP, prior=(HEAD_C, HEAD_R / 1.5), fit=fit)
    assert fit == ["prior"] and head[1] == pytest.approx(HEAD_R / 1.5)
    assert np.hypot(*(head[0] - HEAD_C)) <= 2


def test_the_template_keeps_a_forearm_beside_the_face():
    fg0, skin0 = _person()
    clear, head0 = remove_head(skin0, fg0, UP)
    template = (cv2.subtract(skin0, clear), head0[0])  # head and neck of the clear frame
    arm = _raised_forearm(x=150, width=22)  # beside the cheek, inside the head band
    fg, skin = _with(fg0, skin0, arm)
    banded, _ = remove_head(skin, fg, UP, prior=(HEAD_C, HEAD_R))
    out, head = remove_head(skin, fg, UP, prior=(HEAD_C, HEAD_R), template=template)
    assert np.hypot(*(head[0] - HEAD_C)) <= 2
    outside = cv2.subtract(arm, cv2.dilate(template[0], np.ones((25, 25), np.uint8)))
    assert (banded[outside > 0] > 0).mean() < 0.8  # the head band takes the forearm
    assert (out[outside > 0] > 0).all()  # the template keeps it
    assert out[88, 200] == 0 and out[125, 200] == 0  # face and neck still removed
    # the template goes where the prior is: the same person 12 px to the right
    shift = np.float32([[1, 0, 12], [0, 1, 0]])
    fg2, skin2 = (cv2.warpAffine(m, shift, (400, 400)) for m in (fg, skin))
    out2, head2 = remove_head(skin2, fg2, UP, prior=(HEAD_C + [12, 0], HEAD_R), template=template)
    assert np.hypot(*(head2[0] - HEAD_C - [12, 0])) <= 2
    assert out2[88, 212] == 0 and out2[125, 212] == 0
    moved = cv2.warpAffine(arm, shift, (400, 400))
    kept = cv2.subtract(
        moved,
        cv2.warpAffine(cv2.dilate(template[0], np.ones((25, 25), np.uint8)), shift, (400, 400)),
    )
    assert (out2[kept > 0] > 0).all()


def _seg(head, fit, template=None):
    z = np.zeros((4, 4), np.uint8)
    return Segmentation(z, z, z, "", head=head, head_fit=fit, head_template=template)


def test_tracker_starts_the_prior_from_agreeing_heads():
    t = ViewTracker("c", EngineParams(head_prior_quorum=3))
    heads = [(30.0, 60.0), (42.0, 100.0), (40.0, 102.0), (41.0, 101.0)]  # a bad first head
    for i, (r, x) in enumerate(heads):
        t._carry_head(_seg((np.array([x, 50.0]), r), "measured"))
        assert bool(t._head_radii) == (i == 3)  # the first three do not agree
    assert list(t._head_radii) == [42.0, 40.0, 41.0]


def test_tracker_carries_measured_heads_and_drops_a_stale_prior():
    p = EngineParams(head_prior_history=3, head_prior_frames=4, head_prior_quorum=1)
    t = ViewTracker("c", p)
    for r, x in ((40.0, 90.0), (42.0, 100.0), (60.0, 140.0), (41.0, 102.0)):
        t._carry_head(_seg((np.array([x, 50.0]), r), "measured"))
    # the last three measured heads make the prior: medians of radius and centre
    assert list(t._head_radii) == [42.0, 60.0, 41.0] and np.median(t._head_radii) == 42.0
    assert np.array_equal(np.median(np.array(t._head_centres), axis=0), [102.0, 50.0])
    t._carry_head(_seg((np.array([104.0, 52.0]), 30.0), "prior"))  # a centre, no radius
    assert np.array_equal(t._head_centres[-1], [104.0, 52.0]) and len(t._head_radii) == 3
    for _ in range(3):  # with the prior fit, four frames without a measured head: held
        t._carry_head(_seg(None, "none"))
    assert t._head_centres and t._head_radii
    t._carry_head(_seg(None, "none"))  # the fifth drops it
    assert not t._head_centres and not t._head_radii


def test_tracker_takes_a_template_only_from_a_measured_head():
    t = ViewTracker("c", EngineParams(head_prior_quorum=1))
    t._carry_head(_seg((np.array([1.0, 1.0]), 2.0), "measured"))
    tpl = (np.full((4, 4), 255, np.uint8), np.array([1.0, 1.0]))
    t._carry_head(_seg((np.array([1.0, 1.0]), 2.0), "prior", tpl))
    assert t._head_template is None
    t._carry_head(_seg((np.array([1.0, 1.0]), 2.0), "measured", tpl))
    assert t._head_template is tpl
    off = ViewTracker("c", EngineParams(head_prior_template=False, head_prior_quorum=1))
    off._carry_head(_seg((np.array([1.0, 1.0]), 2.0), "measured"))
    off._carry_head(_seg((np.array([1.0, 1.0]), 2.0), "measured", tpl))
    assert off._head_template is None


@pytest.mark.parametrize(
    "field, value",
    [
        ("head_prior_ratio", 1.0),
        ("head_prior_shift", 0.0),
        ("head_prior_history", 0),
        ("head_prior_quorum", 0),
        ("head_prior_frames", 2.5),
        ("head_prior", 1),
    ],
)
def test_head_prior_fields_are_validated(field, value):
    with pytest.raises(ValueError, match=field):
        EngineParams(**{field: value})
