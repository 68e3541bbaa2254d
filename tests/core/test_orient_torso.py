"""The torso cue of joints2d._orient on synthetic masks.

A straight arm bar whose right end runs into a torso block (non-skin
foreground, a shirt) and whose left end carries a hand wider than the upper
arm, so that the thickness cue alone picks the hand end.  The torso cue
measures how much of a band just outside each end is non-skin foreground
(joints2d._end_contacts); it overrules a view's recent shoulders once it
has contradicted them for more than ``orient_torso_patience`` frames.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from limbscope.core import joints2d as J
from limbscope.core.params import EngineParams
from limbscope.core.segment import Segmentation

DEFAULT = EngineParams(orient_torso=True)  # opt-in


def scene(k: float = 1.0, hand_on_torso: bool = False):
    """(arm, foreground, skin) masks at scale ``k``; the torso end is at x = 380 k."""
    W, H = int(640 * k), int(480 * k)
    arm = np.zeros((H, W), np.uint8)
    torso = np.zeros((H, W), np.uint8)
    cv2.rectangle(torso, (int(380 * k), int(100 * k)), (int(520 * k), int(420 * k)), 255, -1)
    # upper arm 15 px half-width from the torso's edge, forearm 12, hand 24 (thicker)
    cv2.line(arm, (int(385 * k), int(215 * k)), (int(260 * k), int(215 * k)), 255, int(30 * k))
    cv2.line(arm, (int(260 * k), int(215 * k)), (int(170 * k), int(215 * k)), 255, int(24 * k))
    cv2.ellipse(arm, (int(140 * k), int(215 * k)), (int(40 * k), int(24 * k)), 0, 0, 360, 255, -1)
    if hand_on_torso:  # a second block under the hand: the hand lies on the body
        cv2.rectangle(torso, (int(60 * k), int(150 * k)), (int(190 * k), int(300 * k)), 255, -1)
    fg = cv2.bitwise_or(torso, arm)
    return arm, fg, arm.copy()


def torso_end_is_shoulder(obs: J.ViewObservation, k: float = 1.0) -> bool:
    return obs.centres["shoulder"] is not None and obs.centres["shoulder"][0] > 300 * k


def test_contacts_tell_the_torso_end_and_are_scale_free():
    found = []
    for k in (1.0, 2.0):
        arm, fg, skin = scene(k)
        fr = J._prepare(arm, DEFAULT)
        assert not isinstance(fr, str)
        c = J._end_contacts(fr, arm, fg, skin)
        assert c is not None
        torso_end = 0 if fr.med.points[0][0] > fr.med.points[-1][0] else 1
        found.append((c[torso_end], c[1 - torso_end]))
        assert c[torso_end] >= DEFAULT.orient_torso_min  # most of the band is trunk
        assert c[1 - torso_end] <= 0.02  # the hand end ends in background
        assert J._torso_vote(c, DEFAULT) == (torso_end == 1)
    assert found[0] == pytest.approx(found[1], abs=0.1)  # a 2x image measures the same


def test_thicker_hand_wins_alone_and_the_torso_cue_overrules_it():
    patience = DEFAULT.orient_torso_patience
    arm, fg, skin = scene()
    seg = Segmentation(foreground=fg, skin=skin, arm=arm, rule="")
    with_cue, without = J.ViewTracker("c", DEFAULT), J.ViewTracker("c", DEFAULT)
    ok_with, ok_without = [], []
    for f in range(patience + 4):
        ok_with.append(torso_end_is_shoulder(with_cue.observe(f, arm, segmentation=seg)))
        ok_without.append(torso_end_is_shoulder(without.observe(f, arm)))
    # the thickness cue takes the wider hand end and the recent shoulders keep it...
    assert not any(ok_without)
    # ...until the torso cue has contradicted them for more than `patience` frames
    assert not any(ok_with[: patience + 1])
    assert all(ok_with[patience + 1 :])
    # the cue can be switched off (and is by default)
    assert not EngineParams().orient_torso
    off = J.ViewTracker("c", DEFAULT.with_(orient_torso=False))
    assert not any(torso_end_is_shoulder(off.observe(f, arm, segmentation=seg)) for f in range(10))


def test_a_hand_on_the_body_is_not_decisive_and_agreement_resets_the_count():
    arm, fg, skin = scene()
    fr = J._prepare(arm, DEFAULT)
    _, fg_on, _ = scene(hand_on_torso=True)
    c = J._end_contacts(fr, arm, fg_on, skin)
    assert c is not None and min(c) > 0.2  # both ends touch the body
    assert J._torso_vote(c, DEFAULT) is None
    # a view whose recent shoulders are right: brief contradictions do not flip it
    tr = J.ViewTracker("c", DEFAULT)
    seg = Segmentation(foreground=fg, skin=skin, arm=arm, rule="")
    for f in range(DEFAULT.orient_torso_patience + 2):
        tr.observe(f, arm, segmentation=seg)
    assert torso_end_is_shoulder(tr.observe(20, arm, segmentation=seg))
    assert tr.state.torso_against == 0
    # the hand on a body block, the shoulder end in the open: the cue points at the hand,
    # for `patience` frames that is not enough to flip the view
    hand_only = cv2.bitwise_or(cv2.subtract(fg_on, fg), arm)
    wrong = Segmentation(foreground=hand_only, skin=skin, arm=arm, rule="")
    for f in range(21, 21 + DEFAULT.orient_torso_patience):
        assert torso_end_is_shoulder(tr.observe(f, arm, segmentation=wrong))
    assert tr.state.torso_against == DEFAULT.orient_torso_patience
    assert torso_end_is_shoulder(tr.observe(40, arm, segmentation=seg))
    assert tr.state.torso_against == 0  # one agreeing frame resets the count


def test_thesis_method_ignores_the_torso_cue():
    arm, fg, skin = scene()
    seg = Segmentation(foreground=fg, skin=skin, arm=arm, rule="")
    thesis = EngineParams.thesis()
    a, b = J.ViewTracker("c", thesis), J.ViewTracker("c", thesis)
    for f in range(thesis.orient_torso_patience + 3):
        oa, ob = a.observe(f, arm, segmentation=seg), b.observe(f, arm)
        assert np.array_equal(oa.medial, ob.medial)
