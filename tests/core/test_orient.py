"""Which end of the medial line is the shoulder: the torso-contact cue (joints2d._orient)."""

from __future__ import annotations

import math

import numpy as np
from limbscope.core.joints2d import ViewTracker
from limbscope.core.params import EngineParams

from tests.core.test_joints2d import arm_mask


def test_contact_with_the_torso_marks_the_shoulder_end():
    # a straight arm without a hand: both ends alike, the thickness rule says S;
    # the clothed body touching the W end overrides it (the 3D stage predicts nothing)
    m, S, E, W = arm_mask(180, S=(120.0, 240.0), hand=False)
    plain = ViewTracker("c", EngineParams()).observe(0, m)
    assert np.hypot(*(plain.medial[0] - S)) < np.hypot(*(plain.medial[0] - W))
    touched = ViewTracker("c", EngineParams()).observe(0, m, contact_px=W + (12.0, 0.0))
    assert np.hypot(*(touched.medial[0] - W)) < np.hypot(*(touched.medial[0] - S))
    assert touched.found("shoulder") and np.hypot(*(touched.centres["shoulder"] - W)) <= 30


def test_contact_midway_decides_nothing():
    # a contact about equally far from both ends (ratio above 0.7) leaves the other cues
    m, S, E, W = arm_mask(180, S=(120.0, 240.0), hand=False)
    mid = 0.5 * (S + W) + (0.0, 40.0)
    obs = ViewTracker("c", EngineParams()).observe(0, m, contact_px=mid)
    assert np.hypot(*(obs.medial[0] - S)) < np.hypot(*(obs.medial[0] - W))


def test_thesis_method_ignores_the_contact():
    m, S, E, W = arm_mask(180, S=(120.0, 240.0), hand=False)
    thesis = EngineParams(method="thesis")
    a = ViewTracker("c", thesis).observe(0, m)
    b = ViewTracker("c", thesis).observe(0, m, contact_px=W)
    assert np.array_equal(a.medial, b.medial) and not math.isnan(a.medial[0][0])
