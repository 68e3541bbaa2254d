"""FrameFusion._relabel_ends: when the views overrule a wrong shoulder track, it restarts."""

from __future__ import annotations

import numpy as np
import pytest
from limbscope.core.anatomy import JointEllipse
from limbscope.core.camera import Rig
from limbscope.core.fusion import RELABEL_PATIENCE, FrameFusion
from limbscope.core.phantom import look_at

S_TRUE = np.array([0.2, 0.2, 1.4])
W_TRUE = np.array([0.75, 0.35, 1.25])


@pytest.fixture(scope="module")
def rig() -> Rig:
    cams = tuple(
        look_at(n, c, tuple(S_TRUE), (640, 480), 800.0)
        for n, c in (("a", (0.2, 2.6, 1.6)), ("b", (2.5, 0.5, 1.5)), ("c", (-1.8, 1.8, 2.2)))
    )
    return Rig(cams, "a")


def _points(rig: Rig) -> dict:
    """Every view labels both ends right: a pair of contour points about each end's projection."""
    pair = np.array([[0.0, -6.0], [0.0, 6.0]])
    return {
        "shoulder": {c.name: c.project(S_TRUE).reshape(2) + pair for c in rig},
        "elbow": {c.name: None for c in rig},
        "wrist": {c.name: c.project(W_TRUE).reshape(2) + pair for c in rig},
    }


def _labelled_shoulder_is_true(rig: Rig, points: dict) -> bool:
    return all(
        np.allclose(points["shoulder"][c.name].mean(axis=0), c.project(S_TRUE).reshape(2))
        for c in rig
    )


def test_views_overrule_a_hand_tracked_as_shoulder_and_it_does_not_come_back(rig):
    fu = FrameFusion(rig, "right")
    # a session that started on the hand: the 3D shoulder state is at the wrist
    hand = JointEllipse(centre=W_TRUE, normal=np.array([1.0, 0, 0]),
                        major=np.array([0, 1.0, 0]), a=0.03, b=0.02)
    fu.previous["shoulder"] = hand
    fu.shoulder_track.extend([W_TRUE] * 10)
    labels = []
    for _ in range(RELABEL_PATIENCE + 4):
        points = _points(rig)
        fu._relabel_ends(points)
        labels.append(_labelled_shoulder_is_true(rig, points))
        if not labels[-1]:
            fu.previous["shoulder"] = hand  # the wrong track goes on as long as it wins
    # the track wins while the views contradict it for RELABEL_PATIENCE frames...
    assert not any(labels[:RELABEL_PATIENCE])
    # ...then the views win and stay winning: the hand's memory went with the track
    assert all(labels[RELABEL_PATIENCE:])
    assert "shoulder" not in fu.previous
    assert len(fu.shoulder_track) == 0
    centres = {"shoulder": S_TRUE, "elbow": None, "wrist": None}
    assert "shoulder" not in fu._implausible(centres)  # the true shoulder is plausible now
