"""Camera-view overlays: the reprojected reconstruction lands where the camera model says."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from limbscope.core.anatomy import JointEllipse
from limbscope.core.camera import Camera
from limbscope.core.results import ResultsWriter, frame_result, read_results
from limbscope.viz.overlays import OverlayStyle, draw_overlays, tile_images
from limbscope.viz.review_data import JOINT_COLOURS, ReviewData


def look_at_camera(name: str, centre, target, size=(320, 240), f=300.0) -> Camera:
    """A pinhole camera at ``centre`` looking at ``target`` with z up."""
    c, t = np.asarray(centre, float), np.asarray(target, float)
    z = (t - c) / np.linalg.norm(t - c)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.vstack([x, y, z])
    K = np.array([[f, 0, size[0] / 2], [0, f, size[1] / 2], [0, 0, 1]])
    return Camera(name, size, K, np.zeros(5), R, -R @ c)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    out = tmp_path_factory.mktemp("res")
    S, E, W = np.array([0.2, 0, 1.4]), np.array([0.2, 0, 1.11]), np.array([0.2, 0.25, 1.11])
    ells = {
        "shoulder": JointEllipse(S, [0, 0, -1.0], [1.0, 0, 0], 0.06, 0.05),
        "elbow": JointEllipse(E, [0, 0.7071068, -0.7071068], [1.0, 0, 0], 0.045, 0.035),
        "wrist": JointEllipse(W, [0, 1.0, 0], [1.0, 0, 0], 0.03, 0.02),
    }
    with ResultsWriter(out, session_name="s", subject={"id": "P1", "side": "right"}) as w:
        w.add(frame_result(0, 0.0, ells, "right"))
        w.add(frame_result(1, 0.1, {**ells, "wrist": None}, "right"))
    return ReviewData.from_results(read_results(out))


@pytest.fixture(scope="module")
def camera():
    return look_at_camera("cam1", [0.9, 0.9, 1.35], [0.2, 0.1, 1.2])


def test_reprojected_wrist_centre_drawn_where_camera_projects_it(data, camera):
    img = np.zeros((240, 320, 3), np.uint8)
    out = draw_overlays(img, camera, data.frame(0), style=OverlayStyle(label=False))
    assert out is not img and not img.any()  # a copy; the input is untouched
    u, v = camera.project(data.centres["wrist"][0])[0]
    assert 0 <= u < 320 and 0 <= v < 240
    wrist_bgr = np.array(JOINT_COLOURS["wrist"][::-1]) * 255
    near = out[int(v) - 6 : int(v) + 7, int(u) - 6 : int(u) + 7].reshape(-1, 3).astype(float)
    # the centre marker (a cross in the wrist colour) is within a few pixels of the projection
    assert np.min(np.linalg.norm(near - wrist_bgr, axis=1)) < 40
    # the wrist ring passes through the projections of its major-axis ends
    ring_end = camera.project(data.centres["wrist"][0] + 0.03 * np.array([1.0, 0, 0]))[0]
    x, y = np.round(ring_end).astype(int)
    patch = out[y - 2 : y + 3, x - 2 : x + 3].reshape(-1, 3).astype(float)
    assert np.min(np.linalg.norm(patch - wrist_bgr, axis=1)) < 60


def test_gap_frame_draws_no_wrist_and_says_so(data, camera):
    img = np.zeros((240, 320, 3), np.uint8)
    full = draw_overlays(img, camera, data.frame(0), style=OverlayStyle(label=False))
    gap = draw_overlays(img, camera, data.frame(1), style=OverlayStyle(label=False))
    wrist_bgr = np.array(JOINT_COLOURS["wrist"][::-1]) * 255

    def wrist_pixels(im):
        # anti-aliased lines blend with the black background: match the colour's direction
        f = im.reshape(-1, 3).astype(float)
        norm = np.linalg.norm(f, axis=1)
        cos = f @ wrist_bgr / np.maximum(norm * np.linalg.norm(wrist_bgr), 1e-9)
        return int(((cos > 0.99) & (norm > 80)).sum())

    assert wrist_pixels(full) > 20 and wrist_pixels(gap) == 0
    labelled = draw_overlays(img, camera, data.frame(1))
    red = (labelled[..., 2] > 150) & (labelled[..., 1] < 60) & (labelled[..., 0] < 60)
    assert red[:40].sum() > 10  # "not estimated: wrist" in red at the top


def test_observation_contour_medial_and_points_drawn(camera):
    img = np.zeros((240, 320, 3), np.uint8)
    contour = np.array([[50, 50], [250, 50], [250, 190], [50, 190]], float)
    obs = SimpleNamespace(
        contour=contour,
        medial=np.array([[60, 120], [240, 120]], float),
        points={"elbow": np.array([[150, 60], [150, 180]], float), "wrist": None},
    )
    out = draw_overlays(img, camera, None, observation=obs, style=OverlayStyle(label=False))
    assert out[50, 150].any() and out[190, 100].any()  # contour edges
    assert out[120, 200].any()  # medial line
    elbow_bgr = np.array(JOINT_COLOURS["elbow"][::-1]) * 255
    patch = out[55:66, 145:156].reshape(-1, 3).astype(float)
    assert np.min(np.linalg.norm(patch - elbow_bgr, axis=1)) < 40
    assert not out[5:40, 5:40].any()  # nothing where nothing was given


def test_missing_image_gives_grey_view(camera):
    out = draw_overlays(None, camera, None)
    assert out.shape == (240, 320, 3) and out.dtype == np.uint8 and out.mean() > 50


def test_points_behind_camera_are_not_drawn(data):
    cam = look_at_camera("back", [0.2, -2.0, 1.2], [0.2, -4.0, 1.2])  # looks away from the arm
    out = draw_overlays(
        np.zeros((240, 320, 3), np.uint8), cam, data.frame(0), style=OverlayStyle(label=False)
    )
    assert not out.any()


def test_tile_images_grid_and_aspect():
    ims = [np.full((100, 200, 3), v, np.uint8) for v in (100, 150, 200)]
    grid = tile_images(ims, (100, 100), background=40)
    assert grid.shape == (200, 200, 3)
    # a 2:1 image in a square cell is letterboxed: rows 25..74 hold it, centred
    assert grid[24, 50].tolist() == [40] * 3 and grid[25, 50].tolist() == [100] * 3
    assert grid[74, 50].tolist() == [100] * 3 and grid[75, 50].tolist() == [40] * 3
    assert grid[50, 150].tolist() == [150] * 3 and grid[150, 50].tolist() == [200] * 3
    assert grid[150, 150].tolist() == [40] * 3  # empty 4th cell is background


def test_bad_image_shape(camera):
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        draw_overlays(np.zeros((10, 10), np.uint8), camera, None)


def test_overlay_on_downscaled_image_scales_camera_pixels(data, camera):
    full = draw_overlays(
        np.zeros((240, 320, 3), np.uint8), camera, data.frame(0), style=OverlayStyle(label=False)
    )
    half = draw_overlays(
        np.zeros((120, 160, 3), np.uint8), camera, data.frame(0), style=OverlayStyle(label=False)
    )
    ys, xs = np.nonzero(full.any(axis=-1))
    hy, hx = np.nonzero(half.any(axis=-1))
    # the drawing's extent halves with the image (within the line width)
    assert abs(hx.mean() - xs.mean() / 2) < 2 and abs(hy.mean() - ys.mean() / 2) < 2


def test_observation_reason_shown_for_missing_joint(camera):
    obs = SimpleNamespace(
        contour=None,
        medial=None,
        points={"wrist": None},
        reason={"wrist": "hand merged with torso"},
    )
    out = draw_overlays(
        np.zeros((240, 320, 3), np.uint8),
        camera,
        None,
        observation=obs,
        style=OverlayStyle(label=False),
    )
    assert out[180:240].any() and not out[:150].any()  # the note sits at the bottom


def test_angle_plots_cursor_gaps_and_click(data):
    from limbscope.viz.plots import CURSOR_BGR, GAP_BGR, AnglePlots, draw_readout

    plots = AnglePlots(data, (600, 200))
    a, b = plots.image(0), plots.image(1)
    assert a.shape == (200, 600, 3)
    # the cursor moves with the frame: the two images differ only near the cursor columns
    assert (a != b).any()
    cursor = np.all(b == CURSOR_BGR, axis=-1)
    box = plots._boxes["wrist_roll_deg"]
    x1 = int(round(float(plots.x_of_time(data.time_s[1], box))))
    assert cursor[box[1] : box[3], x1].sum() > 0.8 * (box[3] - box[1])
    # frame 1 has no wrist: the wrist roll plot shades it; shoulder yaw (known) has no shading
    gap = np.all(a == GAP_BGR, axis=-1)
    assert gap[box[1] : box[3], box[0] : box[2]].sum() > 0
    ybox = plots._boxes["shoulder_yaw_deg"]
    assert gap[ybox[1] : ybox[3], ybox[0] : ybox[2]].sum() == 0
    # clicking at frame 1's time selects row 1
    assert plots.row_at(x1, (box[1] + box[3]) / 2) == 1
    assert plots.row_at(-5, -5) is None
    panel = draw_readout(data.frame(1), (240, 260), title="P1")
    assert panel.shape == (260, 240, 3) and (panel < 128).any()


# ------------------------------------------------------------------ on a rendered phantom
@pytest.fixture(scope="module")
def phantom(phantom_session, tmp_path_factory):
    """The shared small phantom session, with results from the phantom's exact geometry.

    The results (written with ``ResultsWriter`` outside the read-only session)
    come from ``core.phantom`` for the same poses the renderer used, so they
    equal the ground truth; what is tested is that the overlay's camera model
    puts them where the renderer drew the arm.
    """
    from limbscope.core.phantom import Anthropometry, arm_geometry, protocol_poses
    from limbscope.core.session import load_session, sync_plan

    root = phantom_session()
    session = load_session(root)
    times = sync_plan(session).times
    anthro = Anthropometry()
    out = tmp_path_factory.mktemp("phantom-results") / "results"
    with ResultsWriter(out, session_name=root.name, subject=session.subject) as w:
        for k, pose in enumerate(protocol_poses("motion", len(times), 0)):
            g = arm_geometry(anthro, pose)
            w.add(frame_result(k, float(times[k]), g.ellipses, anthro.side, thumb_dir=g.radial))
    return (
        session,
        ReviewData.from_results(read_results(out)),
        ReviewData.from_ground_truth(root / "ground_truth.csv"),
    )


def test_overlays_land_on_the_rendered_arm(phantom):
    """Reprojected joint centres fall on the phantom's silhouette in every view and frame."""
    from limbscope.core.session import iter_background_frames, iter_camera_frames, sync_plan

    session, data, truth = phantom
    plan = sync_plan(session)
    checked = 0
    for name, cam in zip(session.camera_names, session.cameras, strict=True):
        bg0, bg1 = (b.astype(int) for b in list(iter_background_frames(session, name, plan))[:2])
        # foreground threshold from the sensor noise between the two empty-room frames
        noise = np.percentile(np.abs(bg0 - bg1).sum(axis=-1), 99.9) + 5
        for k, img in iter_camera_frames(session, name, plan):
            arm = np.abs(img.astype(int) - bg0).sum(axis=-1) > noise  # the subject, not the room
            assert arm.mean() < 0.3  # a mask of the subject, not of the noise
            g, t = data.frame(k), truth.frame(k)
            # the results' wrist centre reprojects within a pixel of the phantom's truth
            est, true = cam.project(np.vstack([g.centres["wrist"], t.centres["wrist"]]))
            assert np.linalg.norm(est - true) < 1.0
            for joint in ("elbow", "wrist"):
                u, v = np.round(cam.project(g.centres[joint])[0]).astype(int)
                if 0 <= u < img.shape[1] and 0 <= v < img.shape[0]:
                    assert arm[max(0, v - 2) : v + 3, max(0, u - 2) : u + 3].any(), (name, k, joint)
                    checked += 1
            out = draw_overlays(img, cam, g, truth=t, style=OverlayStyle(label=False))
            assert (out != img).any()
    assert checked >= 0.8 * 2 * len(data) * len(session.camera_names)  # most joints in view


@pytest.mark.parametrize(
    ("angle", "roll", "wrist_roll", "expected"),
    [
        (120.0, 30.0, 5.0, []),
        (155.0, 30.0, 5.0, ["shoulder roll: arm nearly straight (error x2.4)"]),
        (155.0, math.nan, 5.0, []),  # no roll shown: nothing to warn about
        (120.0, 30.0, math.nan, ["wrist roll: palm not measured in this frame"]),
    ],
)
def test_readout_notes(data, angle, roll, wrist_roll, expected):
    import dataclasses

    from limbscope.viz.plots import readout_notes

    g = data.frame(0)
    angles = {**g.angles, "elbow_angle_deg": angle, "shoulder_roll_deg": roll,
              "wrist_roll_deg": wrist_roll}
    assert readout_notes(dataclasses.replace(g, angles=angles)) == expected
    # a missing wrist is said by "not estimated", not as an unmeasured palm
    no_wrist = dataclasses.replace(g, angles=angles, ellipses={**g.ellipses, "wrist": None})
    assert readout_notes(no_wrist) == [n for n in expected if not n.startswith("wrist")]
