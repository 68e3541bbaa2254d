"""The frame-set fusion's pieces on synthetic inputs with exact answers."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from limbscope.core.anatomy import JointEllipse
from limbscope.core.axes import closest_point_between, segment_axis, split_medial
from limbscope.core.camera import Camera, Rig
from limbscope.core.fusion import FrameFusion, _circle_point, _plane_normal, contour_points_at
from limbscope.core.joints2d import ViewObservation
from limbscope.core.phantom import look_at


def _look_at(name: str, centre, target) -> Camera:
    return look_at(name, tuple(centre), tuple(target), (640, 480), 800.0)


@pytest.fixture(scope="module")
def rig() -> Rig:
    target = [0.2, 0.2, 1.4]
    cams = (_look_at("a", [0.2, 2.6, 1.6], target), _look_at("b", [2.5, 0.5, 1.5], target),
            _look_at("c", [-1.8, 1.8, 2.2], target))
    return Rig(cams, "a")


def _obs(medial: np.ndarray, contour: np.ndarray) -> ViewObservation:
    none = dict.fromkeys(("shoulder", "elbow", "wrist"))
    return ViewObservation("a", 0, dict(none), dict.fromkeys(none, 0.0), dict.fromkeys(none, ""),
                           medial, contour, 0)


def test_contour_points_across_a_straight_limb():
    # a 200 x 40 px horizontal band: medial line y = 100, contour at y = 80 and y = 120
    medial = np.column_stack([np.linspace(100, 300, 201), np.full(201, 100.0)])
    contour = np.array([[100, 80], [300, 80], [300, 120], [100, 120]], float)
    contour = np.vstack([np.linspace(contour[i], contour[(i + 1) % 4], 50, endpoint=False)
                         for i in range(4)])
    pts = contour_points_at(_obs(medial, contour), np.array([180.0, 103.0]), max_offset_px=10)
    assert pts is not None
    assert sorted(pts[:, 1].tolist()) == pytest.approx([80.0, 120.0], abs=1e-9)
    assert pts[:, 0] == pytest.approx([180.0, 180.0], abs=1e-9)
    # a prediction far off the limb is refused
    assert contour_points_at(_obs(medial, contour), np.array([180.0, 160.0]), 10) is None


def test_elbow_on_the_circle_of_segment_lengths():
    S, W = np.array([0.0, 0.0, 0.0]), np.array([0.3, 0.2, 0.0])
    near = np.array([0.25, -0.05, 0.1])
    E = _circle_point(S, W, 0.28, 0.26, near)
    assert np.linalg.norm(E - S) == pytest.approx(0.28, abs=1e-12)
    assert np.linalg.norm(E - W) == pytest.approx(0.26, abs=1e-12)
    # a straight (over-stretched) arm puts it on the line, split by the lengths
    E2 = _circle_point(S, np.array([0.6, 0.0, 0.0]), 0.28, 0.26, near)
    assert E2 == pytest.approx([0.6 * 0.28 / 0.54, 0.0, 0.0], abs=1e-12)


def test_limb_axis_from_three_views(rig):
    p0, d = np.array([0.2, 0.1, 1.3]), np.array([0.6, 0.3, 0.74])  # seen side-on by every view
    d /= np.linalg.norm(d)
    X = p0 + np.linspace(0.05, 0.25, 30)[:, None] * d
    segments = {cam.name: cam.project(X) for cam in rig}
    axis = segment_axis(list(rig), segments)
    assert axis is not None and set(axis.views) == {"a", "b", "c"}
    assert abs(axis.direction @ d) == pytest.approx(1.0, abs=1e-9)
    assert np.linalg.norm(axis.project(p0) - p0) < 1e-9
    # one view contradicting the others: the three that agree define the axis, exactly
    four = list(rig) + [_look_at("d", [1.5, 2.4, 2.4], [0.2, 0.2, 1.4])]
    segments["d"] = four[3].project(X)
    bad = dict(segments, c=segments["c"] + np.array([0.0, 150.0]))
    axis2 = segment_axis(four, bad)
    assert axis2 is not None and set(axis2.views) == {"a", "b", "d"}
    assert abs(axis2.direction @ d) == pytest.approx(1.0, abs=1e-9)


def _rotated(pts: np.ndarray, deg: float) -> np.ndarray:
    """Image points turned by ``deg`` about their mean (a view's wrongly angled medial line)."""
    t = math.radians(deg)
    R = np.array([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]])
    m = pts.mean(axis=0)
    return (pts - m) @ R.T + m


def test_limb_axis_chord_settles_what_coinciding_planes_cannot(rig):
    # Views a and e see the axis in the same plane (e's centre lies in the plane of the
    # axis and a's centre), so a and e agree with any third view: {a, e, b} and {a, e, c}
    # are both consistent although c's line is turned by 12 degrees.  Residuals cannot
    # tell them apart; the chord between the joint centres, a few degrees off, can.
    p0, d = np.array([0.2, 0.1, 1.3]), np.array([0.6, 0.3, 0.74])
    d /= np.linalg.norm(d)
    X = p0 + np.linspace(0.05, 0.25, 30)[:, None] * d
    a = rig["a"]
    e_centre = a.centre + 0.9 * d + 0.3 * (a.centre - p0)
    views = [a, rig["b"], rig["c"], _look_at("e", e_centre, p0 + 0.15 * d)]
    segments = {cam.name: cam.project(X) for cam in views}
    segments["c"] = _rotated(segments["c"], 12.0)
    near = np.cross(d, [0.0, 0.0, 1.0])
    chord = d + math.tan(math.radians(3.0)) * near / np.linalg.norm(near)
    prior = (p0 + 0.01 * near, p0 + 0.01 * near + 0.25 * chord)  # joint centres 1 cm off
    axis = segment_axis(views, segments, prior)
    assert axis is not None and set(axis.views) == {"a", "b", "e"}
    assert abs(axis.direction @ d) == pytest.approx(1.0, abs=1e-9)
    # without the chord the choice between the two consistent triples is arbitrary
    plain = segment_axis(views, segments)
    assert plain is not None and len(plain.views) == 3 and {"a", "e"} <= set(plain.views)


def test_axes_meet_at_the_elbow(rig):
    E = np.array([0.25, 0.25, 1.45])
    u = np.array([0.0, -1.0, 0.0])
    f = np.array([-0.8, 0.0, 0.6])
    f /= np.linalg.norm(f)
    up = segment_axis(list(rig), {c.name: c.project(E + np.linspace(0.05, 0.2, 20)[:, None] * u)
                                  for c in rig})
    fo = segment_axis(list(rig), {c.name: c.project(E + np.linspace(0.05, 0.2, 20)[:, None] * f)
                                  for c in rig})
    point, bend = closest_point_between(up, fo)
    assert np.linalg.norm(point - E) < 1e-9
    assert bend == pytest.approx(90.0, abs=1e-6)


def test_split_medial_trims_each_part():
    medial = np.column_stack([np.arange(101.0), np.zeros(101)])
    upper, fore = split_medial(medial, np.array([0.0, 0.0]), np.array([40.0, 1.0]),
                               np.array([100.0, 0.0]), trim=0.2)
    assert upper[0, 0] == 8 and upper[-1, 0] == 32
    assert fore[0, 0] == 52 and fore[-1, 0] == 88


def test_plane_normals_follow_eq_4_8():
    S, E, W = np.zeros(3), np.array([0.0, 0.3, 0.0]), np.array([0.0, 0.3, 0.3])
    known = {"shoulder": S, "elbow": E, "wrist": W}
    assert _plane_normal("shoulder", S, {}, known) == pytest.approx([0, 1, 0])
    n = _plane_normal("elbow", E, {}, known)
    assert n == pytest.approx((S - W) / np.linalg.norm(S - W))
    assert _plane_normal("wrist", W, {}, known) == pytest.approx([0, 0, -1])
    assert _plane_normal("wrist", W, {}, {"shoulder": S}) is None


def _ellipse(x: float) -> JointEllipse:
    return JointEllipse(centre=np.array([x, 0.0, 1.0]), normal=np.array([1.0, 0, 0]),
                        major=np.array([0, 0, 1.0]), a=0.04, b=0.03)


@pytest.mark.parametrize("n", [1, 2, 3, 7, 12])
def test_temporal_filter_emits_every_frame_once_in_order(rig, n):
    fusion = FrameFusion(rig, "right", smooth=True, window=5)
    xs = [0.01 * k * k for k in range(n)]
    fusion._reconstruct = lambda frame, obs: {"shoulder": _ellipse(xs[frame]), "elbow": None,
                                               "wrist": None}
    out = []
    for k in range(n):
        out += fusion.push(k, k / 15, {})
    out += fusion.flush()
    assert [r.frame for r in out] == list(range(n))
    for r in out:  # centred mean over the window that fits, never across the ends
        lo, hi = max(0, r.frame - 2), min(n, r.frame + 3)
        assert r.ellipses["shoulder"].centre[0] == pytest.approx(np.mean(xs[lo:hi]), abs=1e-12)
        assert math.isnan(r.angles["elbow_angle_deg"])


def test_temporal_filter_averages_axes_as_lines(rig):
    # wrist axes turning 2 degrees a frame in the plane x = const, every other one stored
    # with the opposite sign (an axis is a line): the centred mean is the middle frame's
    fusion = FrameFusion(rig, "right", smooth=True, window=5)
    angles = np.radians(10.0 + 2.0 * np.arange(7))

    def wrist(k: int) -> JointEllipse:
        m = (-1) ** k * np.array([0.0, np.cos(angles[k]), np.sin(angles[k])])
        return JointEllipse(np.array([0.0, 0.0, 1.0]), np.array([1.0, 0, 0]), m, 0.03, 0.02)

    elbow = JointEllipse(np.array([0.0, 0.0, 1.3]), np.array([0, 0, 1.0]),
                         np.array([1.0, 0, 0]), 0.04, 0.03)  # a wrist is reported with its elbow
    fusion._reconstruct = lambda frame, obs: {"shoulder": None, "elbow": elbow,
                                               "wrist": wrist(frame)}
    out = []
    for k in range(7):
        out += fusion.push(k, k / 15, {})
    out += fusion.flush()
    m = out[3].ellipses["wrist"].major
    assert abs(m @ [0.0, np.cos(angles[3]), np.sin(angles[3])]) == pytest.approx(1.0, abs=1e-12)
    # at the ends the window is cut: frame 0 averages frames 0-2, centred on frame 1's axis
    m0 = out[0].ellipses["wrist"].major
    assert abs(m0 @ [0.0, np.cos(angles[1]), np.sin(angles[1])]) == pytest.approx(1.0, abs=1e-12)


def _elbow_obs(name: str, source: str) -> ViewObservation:
    none = dict.fromkeys(("shoulder", "elbow", "wrist"))
    pts = dict(none, elbow=np.array([[10.0, 0.0], [10.0, 8.0]]))
    return ViewObservation(name, 0, pts, dict.fromkeys(none, 0.5), dict.fromkeys(none, ""),
                           np.zeros((0, 2)), np.zeros((0, 2)), 0,
                           source=dict(none, elbow=source))


def test_length_ratio_elbows_give_way_to_bent_arm_lengths(rig):
    fusion = FrameFusion(rig, "right")
    obs = {"a": _elbow_obs("a", "length-ratio"), "b": _elbow_obs("b", "corner"),
           "c": _elbow_obs("c", "length-ratio")}

    def points():
        return {j: {n: o.points[j] for n, o in obs.items()} for j in ("shoulder", "elbow", "wrist")}

    # no bent-arm frame yet: the 2D length-ratio elbows are all there is
    for _ in range(20):
        fusion.lengths["upper"].append(0.33)
        fusion.lengths["fore"].append(0.22)
    pts = points()
    fusion._drop_length_ratio_elbows(obs, pts)
    assert all(pts["elbow"][n] is not None for n in obs)
    assert fusion._segment_lengths() == pytest.approx((0.33, 0.22))
    # after five bent-arm frames the session's own lengths win and ratio elbows are dropped
    for i in range(5):
        fusion.bent_lengths["upper"].append(0.28 + 0.001 * i)
        fusion.bent_lengths["fore"].append(0.26)
    pts = points()
    fusion._drop_length_ratio_elbows(obs, pts)
    assert pts["elbow"]["a"] is None and pts["elbow"]["c"] is None
    assert pts["elbow"]["b"] is not None  # a corner is a measurement: kept
    assert fusion._segment_lengths() == pytest.approx((0.282, 0.26))


@pytest.mark.parametrize(("scale", "flagged"), [(1.1, set()), (0.8, {"elbow"}), (1.2, {"elbow"})])
def test_segment_length_check(rig, scale, flagged):
    """A segment 20 % off its running length marks its distal joint (the centre
    noise is about 7 % of a segment); 10 % is noise."""
    fusion = FrameFusion(rig, "right")
    for _ in range(10):
        fusion.lengths["upper"].append(0.28)
        fusion.shoulder_track.append(np.array([0.2, 0.0, 1.4]))
    S = np.array([0.2, 0.0, 1.4])
    E = S + scale * 0.28 * np.array([0.0, 0.0, -1.0])
    assert fusion._implausible({"shoulder": S, "elbow": E, "wrist": None}) == flagged


def _bent_arm() -> dict[str, JointEllipse]:
    """Shoulder, elbow and wrist sections of a right arm bent 90 degrees at the elbow."""
    S, E, W = np.array([0.2, 0.0, 1.4]), np.array([0.2, 0.0, 1.12]), np.array([0.2, 0.25, 1.12])
    hinge = np.array([1.0, 0.0, 0.0])
    return {
        "shoulder": JointEllipse(S, np.array([0, 0, -1.0]), hinge, 0.05, 0.04),
        "elbow": JointEllipse(E, np.array([0, 0.7071, 0.7071]), hinge, 0.04, 0.03),
        "wrist": JointEllipse(W, np.array([0, 1.0, 0]), np.array([0, 0, 1.0]), 0.03, 0.02),
    }


@pytest.mark.parametrize("smooth", [False, True])
def test_wrist_roll_is_a_gap_without_the_palm(rig, monkeypatch, smooth):
    """Frames whose palm sections failed keep their wrist but report no wrist roll."""
    import limbscope.core.fusion as fusion_module

    ellipses = _bent_arm()
    palm = np.array([1.0, 0.0, 1.0]) / math.sqrt(2.0)  # 45 degrees from the wrist's own axis
    frame_of = {}
    monkeypatch.setattr(fusion_module, "palm_axis",
                        lambda rig, obs, e, w: None if frame_of["k"] % 2 else (palm, 3))
    fusion = FrameFusion(rig, "right", smooth=smooth, window=3)
    monkeypatch.setattr(fusion, "_consistent", lambda frame, obs, points: dict(ellipses))
    out = []
    for k in range(6):
        frame_of["k"] = k
        out += fusion.push(k, k / 15, {})
    out += fusion.flush()
    assert [r.frame for r in out] == list(range(6))
    for r in out:
        assert r.ellipses["wrist"] is not None
        assert math.isfinite(r.angles["elbow_angle_deg"])
        if r.frame % 2:
            assert math.isnan(r.angles["wrist_roll_deg"])
        else:  # the palm's axis, 45 degrees from the hinge about the forearm
            assert abs(r.angles["wrist_roll_deg"]) == pytest.approx(45.0, abs=1e-6)
    assert len(fusion._roll_unmeasured) <= fusion.window  # bounded: only the buffer's frames


def test_gated_wrist_keeps_its_centre_at_the_known_size(rig, monkeypatch):
    """The diameter gate drops a wrist *section* whose size jumped, not the wrist:
    its centre is refitted at the running size (wrist roll a gap); a gated elbow is a gap."""
    import limbscope.core.fusion as fusion_module
    from limbscope.core.reconstruct import JointReconstruction

    fusion = FrameFusion(rig, "right")
    S, E, W = np.array([0.2, 0.0, 1.4]), np.array([0.2, 0.0, 1.12]), np.array([0.2, 0.25, 1.12])
    hinge = np.array([1.0, 0.0, 0.0])
    for _ in range(5):  # a history of 50 x 40 mm elbows and 30 x 20 mm wrists
        fusion.diameters["elbow"].append(2 * math.sqrt(0.025 * 0.020))
        fusion.diameters["wrist"].append(2 * math.sqrt(0.015 * 0.010))
        fusion.shapes["wrist"].append((0.015, 0.010))
    scale = 1.5  # both sections 50 % too big this frame: beyond gate_rel = 0.3
    ellipses = {
        "shoulder": None,
        "elbow": JointEllipse(E, np.array([0, 0.7071, 0.7071]), hinge, scale * 0.025,
                              scale * 0.020),
        "wrist": JointEllipse(W, np.array([0, 1.0, 0]), np.array([0, 0, 1.0]), scale * 0.015,
                              scale * 0.010),
    }
    views = tuple(rig.names)
    rec = JointReconstruction(ellipses, dict.fromkeys(ellipses, ""),
                              {"shoulder": np.full(3, np.nan), "elbow": E, "wrist": W},
                              {"shoulder": (), "elbow": views, "wrist": views},
                              shape_condition={"elbow": 1.0, "wrist": 1.0})
    seen = {}

    def known_shape(cams, pts, centre, normal, a, b, max_residual_px):
        seen["size"] = (a, b)
        return JointEllipse(np.asarray(centre), normal, np.array([0, 0, 1.0]), a, b), ""

    monkeypatch.setattr(fusion_module, "original_ellipse_known_shape", known_shape)
    points = {j: dict.fromkeys(views) for j in ("shoulder", "elbow", "wrist")}
    known = {"shoulder": S, "elbow": E, "wrist": W}
    out = fusion._sections(rec, {}, points, known)
    assert out["elbow"] is None  # gated: a gap
    assert out["wrist"] is not None and seen["size"] == pytest.approx((0.015, 0.010))
    assert out["wrist"].centre == pytest.approx(W, abs=1e-12)
    assert (out["wrist"].a, out["wrist"].b) == pytest.approx((0.015, 0.010))
    assert len(fusion.shapes["wrist"]) == 5  # the gated fit's size was not learned
    fusion._palm_roll(7, {}, dict(out, elbow=ellipses["elbow"]))  # wrist roll: a gap
    assert fusion._roll_unmeasured == {7}
    # a wrist of the usual size passes the gate as fitted
    fusion2 = FrameFusion(rig, "right")
    for _ in range(5):
        fusion2.diameters["wrist"].append(2 * math.sqrt(0.015 * 0.010))
    ok = dict(ellipses, elbow=None, wrist=JointEllipse(W, np.array([0, 1.0, 0]),
                                                        np.array([0, 0, 1.0]), 0.016, 0.011))
    rec2 = JointReconstruction(ok, rec.reasons, rec.centres, rec.views,
                               shape_condition=rec.shape_condition)
    out2 = fusion2._sections(rec2, {}, points, known)
    assert (out2["wrist"].a, out2["wrist"].b) == pytest.approx((0.016, 0.011))
    assert fusion2._section_gated == set()


def test_a_view_cannot_contradict_a_joint_hidden_by_its_head_removal(rig):
    """The off-silhouette check: a view whose arm misses the joint's projection drops it,
    unless the projection lies in the head-and-neck band that view's head removal cleared
    (an arm crossing the face is cut there)."""
    fusion = FrameFusion(rig, "right")
    X = np.array([0.2, 0.2, 1.4])
    x = rig["a"].project(X[None])[0]
    medial = np.array([x + [150.0, 0.0], x + [250.0, 0.0]])  # the arm seen 150 px away
    contour = np.vstack([medial + [0, 12], medial[::-1] - [0, 12]])
    obs = _obs(medial, contour)
    obs.points["shoulder"] = np.array([medial[0] + [0, 12], medial[0] - [0, 12]])
    assert fusion._off_silhouette({"a": obs}, {"shoulder": X}) == {"shoulder"}
    band = np.array([x + [-40, -60], x + [40, -60], x + [40, 20], x + [-40, 20]])
    hidden = replace(obs, hidden=band)
    assert fusion._off_silhouette({"a": hidden}, {"shoulder": X}) == set()
    elsewhere = replace(obs, hidden=band + [0.0, 100.0])  # a band that does not hold it
    assert fusion._off_silhouette({"a": elsewhere}, {"shoulder": X}) == {"shoulder"}


@pytest.mark.parametrize("smooth", [False, True])
def test_a_wrist_is_reported_only_with_its_elbow(rig, monkeypatch, smooth):
    """Frames without an elbow report no wrist (nothing ties it to the forearm); the
    tracker's own state keeps it, and frames with both keep both."""
    full = _bent_arm()
    W = full["wrist"].centre
    fusion = FrameFusion(rig, "right", smooth=smooth, window=3)
    monkeypatch.setattr(
        fusion, "_consistent",
        lambda frame, obs, points: {**full, "elbow": None} if frame % 2 else dict(full),
    )
    monkeypatch.setattr(fusion, "_palm_roll", lambda frame, obs, ellipses: ellipses)
    out = []
    for k in range(6):
        out += fusion.push(k, k / 15, {})
    out += fusion.flush()
    assert [r.frame for r in out] == list(range(6))
    for r in out:
        if r.frame % 2:
            assert r.ellipses["wrist"] is None and r.ellipses["elbow"] is None
            assert r.ellipses["shoulder"] is not None
        else:
            assert r.ellipses["wrist"] is not None
            np.testing.assert_allclose(r.ellipses["wrist"].centre, W, atol=1e-12)
    # the 3D state still holds the last measured wrist (it tracks the arm through the gap)
    np.testing.assert_allclose(fusion.previous["wrist"].centre, W, atol=1e-12)


@pytest.mark.parametrize(("upper", "fore", "kept"), [(0.28, 0.26, True), (0.14, 0.34, False),
                                                     (0.40, 0.20, False)])
def test_segment_lengths_out_of_human_proportion_are_forgotten(rig, upper, fore, kept):
    fusion = FrameFusion(rig, "right")
    for memory in (fusion.lengths, fusion.bent_lengths):
        memory["upper"].extend([upper] * 6)
        memory["fore"].extend([fore] * 6)
    fusion._update_state(0, {"shoulder": None, "elbow": None, "wrist": None})
    for memory in (fusion.lengths, fusion.bent_lengths):
        assert (len(memory["upper"]), len(memory["fore"])) == ((6, 6) if kept else (0, 0))
