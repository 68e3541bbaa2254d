"""The 3D review scene: actors sit where the results say, gaps hide what is missing.

Renders are tiny and without anti-aliasing; every scene is closed and a
fixture fails a test that leaves one alive.
"""

from __future__ import annotations

import gc

import numpy as np
import pytest

pytest.importorskip("vtkmodules.vtkRenderingOpenGL2")

from limbscope.core.anatomy import JointEllipse  # noqa: E402
from limbscope.core.results import (  # noqa: E402
    ResultsWriter,
    frame_result,
    read_results,
    write_ground_truth,
)
from limbscope.viz.review_data import BONES, ReviewData, gap_reason  # noqa: E402
from limbscope.viz.scene import (  # noqa: E402
    BONE_SHAPES,
    ReviewScene,
    SceneStyle,
    actor_matrix,
    bone_matrix,
    ring_points,
)
from vtkmodules.util.numpy_support import vtk_to_numpy  # noqa: E402

SIZE = (160, 120)


def _scenes() -> int:
    gc.collect()
    return ReviewScene.open_scenes()


@pytest.fixture(autouse=True)
def no_leaked_scenes():
    before = _scenes()
    yield
    assert _scenes() == before, "a test left an open ReviewScene behind"


def _perp(v: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    u = np.cross(v, rng.normal(size=3))
    return u / np.linalg.norm(u)


def synthetic_ellipses(n: int, gap_rows: tuple[int, ...], seed: int) -> list[dict]:
    """A right arm flexing its elbow 0 -> 120 deg; the wrist is lost in ``gap_rows``."""
    rng = np.random.default_rng(seed)
    out = []
    for k, bend in enumerate(np.linspace(0.0, np.radians(120), n)):
        S = np.array([0.2, 0.0, 1.4]) + rng.normal(0, 0.01, 3)
        E = S + [0.0, 0.0, -0.29]
        fore = np.array([0.0, np.sin(bend), -np.cos(bend)])
        W = E + 0.25 * fore
        hum = (E - S) / np.linalg.norm(E - S)
        nrm = {"shoulder": hum, "elbow": (hum + fore) / np.linalg.norm(hum + fore), "wrist": fore}
        sizes = {"shoulder": (0.06, 0.05), "elbow": (0.045, 0.035), "wrist": (0.03, 0.02)}
        frame = {}
        for j, c in (("shoulder", S), ("elbow", E), ("wrist", W)):
            a, b = sizes[j]
            frame[j] = JointEllipse(
                c, nrm[j], _perp(nrm[j], rng), a + rng.uniform(0, 0.01), b + rng.uniform(0, 0.005)
            )
        if k in gap_rows:
            frame["wrist"] = None
        out.append(frame)
    return out


def synthetic_results(out_dir, n: int = 12, gap_rows: tuple[int, ...] = (4,), seed: int = 0):
    """Results written with ``ResultsWriter`` and read back (FORMATS.md section 3)."""
    with ResultsWriter(
        out_dir, session_name="synthetic", subject={"id": "P0000", "side": "right"}
    ) as w:
        for k, ells in enumerate(synthetic_ellipses(n, gap_rows, seed)):
            w.add(frame_result(k, k / 15.0, ells, "right"))
    return read_results(out_dir)


def synthetic_data(tmp_path, **kw) -> ReviewData:
    return ReviewData.from_results(synthetic_results(tmp_path / f"res{kw.get('seed', 0)}", **kw))


@pytest.fixture
def scene(tmp_path):
    s = ReviewScene(
        synthetic_data(tmp_path), window_size=SIZE, style=SceneStyle(ghosts=(-2, 2), fast=True)
    )
    yield s
    s.close()


def test_bone_matrix_maps_canonical_ends():
    p, q = np.array([0.1, 0.2, 1.3]), np.array([0.15, 0.4, 1.0])
    m = bone_matrix(p, q)
    np.testing.assert_allclose(m @ [0, 0, 0, 1], [*p, 1], atol=1e-12)
    np.testing.assert_allclose(m @ [0, 0, 1, 1], [*q, 1], atol=1e-12)
    # uniform scale: the rotation part is the bone length times an orthonormal matrix
    L = np.linalg.norm(q - p)
    np.testing.assert_allclose(m[:3, :3].T @ m[:3, :3], L**2 * np.eye(3), atol=1e-12)


@pytest.mark.parametrize("row", [0, 7, 11])
def test_bone_actors_end_where_results_say(scene, row):
    g = scene.set_frame(row)
    for bone, (prox, dist, _) in BONES.items():
        a, b = scene.bone_endpoints(bone)
        np.testing.assert_allclose(a, g.ends[prox], atol=1e-9)
        np.testing.assert_allclose(b, g.ends[dist], atol=1e-9)
        # the surface VTK draws (mesh points through the actor's full matrix) spans the bone
        # from end to end and stays within its knob radius (BONE_SHAPES, units of the length;
        # 10 % slack for the smooth blend with the shaft) of the segment
        act = scene.bones[bone]
        m = np.array([[act.GetMatrix().GetElement(r, c) for c in range(4)] for r in range(4)])
        mesh = vtk_to_numpy(act.GetMapper().GetInput().GetPoints().GetData())
        pts = mesh @ m[:3, :3].T + m[:3, 3]
        L = np.linalg.norm(b - a)
        axis = (b - a) / L
        s_along = (pts - a) @ axis
        assert s_along.min() < 0 and s_along.max() > L
        seg = np.clip(s_along, 0, L)[:, None] * axis + a
        assert np.linalg.norm(pts - seg, axis=1).max() <= 1.1 * max(BONE_SHAPES[bone]) * L


@pytest.mark.parametrize("row", [0, 9])
def test_rings_have_the_results_axes(scene, row):
    g = scene.set_frame(row)
    for j, e in g.ellipses.items():
        pts = scene.ring_geometry(j)
        d = pts - e["centre"]
        along_u = d @ e["major"]
        v = np.cross(e["normal"], e["major"])
        along_v = d @ v
        # every ring point lies in the cross-section plane, on the ellipse (tolerance 1e-6:
        # ellipses.csv stores the unit vectors to 7 decimals, so u, n are unit to ~1e-7)
        np.testing.assert_allclose(d @ e["normal"], 0.0, atol=1e-6)
        np.testing.assert_allclose(
            (along_u / e["a"]) ** 2 + (along_v / e["b"]) ** 2, 1.0, atol=1e-6
        )
        # and the ring reaches a_m along the major axis, b_m across it
        assert along_u.max() == pytest.approx(e["a"], rel=1e-6)
        assert along_v.max() == pytest.approx(e["b"], rel=2e-3)  # sampled every 5 degrees
        ax = np.asarray(scene.axes[j][1].points)
        assert np.linalg.norm(ax[1] - ax[0]) == pytest.approx(2 * e["a"], rel=1e-6)


def test_set_frame_moves_actors_without_rebuilding(scene):
    def props():
        c = scene.renderer.GetViewProps()
        return [c.GetItemAsObject(i) for i in range(c.GetNumberOfItems())]

    actors_before = props()
    ring_before = scene.rings["elbow"][1]
    scene.set_frame(3)
    first = scene.ring_geometry("wrist").copy()
    scene.set_frame(10)
    assert props() == actors_before
    assert scene.rings["elbow"][1] is ring_before
    assert not np.allclose(first, scene.ring_geometry("wrist"))


def test_gap_frame_hides_missing_parts_and_says_why(scene):
    scene.set_frame(4)
    vis = scene.visible()
    assert not vis["bone_radius"] and not vis["bone_ulna"]
    assert not vis["ring_wrist"] and not vis["axis_wrist"] and not vis["centre_wrist"]
    assert vis["bone_humerus"] and vis["ring_elbow"] and vis["ring_shoulder"]
    msg = scene.gap_message()
    assert "wrist" in msg and "radius" in msg and "ulna" in msg and "GAP frame 4" in msg
    # a red marker where the wrist was last seen (frame 3 or 5: equally near), labelled
    marker, label = scene.gap_markers["wrist"]
    assert marker.GetVisibility() and label.GetVisibility()
    seen = scene.nearest_seen("wrist", 4)
    assert seen in (3, 5)
    np.testing.assert_allclose(actor_matrix(marker)[:3, 3], scene.data.centres["wrist"][seen])
    assert "wrist: not estimated" in label.GetInput()
    assert not scene.gap_markers["elbow"][0].GetVisibility()
    scene.set_frame(5)
    assert all(scene.visible().values()) and scene.gap_message() == ""
    assert not marker.GetVisibility() and not label.GetVisibility()


def test_gap_reason_none_when_complete(tmp_path):
    data = synthetic_data(tmp_path, gap_rows=())
    assert gap_reason(data.frame(3)) is None


def test_ghosts_follow_neighbouring_frames(scene):
    scene.set_frame(7)
    data = scene.data
    for off, act, line in scene.ghosts:
        assert act.GetVisibility()
        np.testing.assert_allclose(line.points[2], data.centres["wrist"][7 + off])
    scene.set_frame(6)  # frame 4 has no wrist: that ghost hides
    assert [bool(a.GetVisibility()) for off, a, _ in scene.ghosts] == [False, True]
    scene.set_frame(0)  # frame -2 does not exist: that ghost hides
    assert [bool(a.GetVisibility()) for off, a, _ in scene.ghosts] == [False, True]
    scene.set_layers(ghosts=False)
    assert not any(a.GetVisibility() for _, a, _ in scene.ghosts)
    scene.set_frame(7)  # stays off while switched off
    assert not any(a.GetVisibility() for _, a, _ in scene.ghosts)
    scene.set_layers(ghosts=True)
    assert all(a.GetVisibility() for _, a, _ in scene.ghosts)


def test_truth_drawn_and_screenshot_not_blank(tmp_path):
    data = synthetic_data(tmp_path)
    rows = [
        frame_result(k, k / 15.0, e, "right") for k, e in enumerate(synthetic_ellipses(12, (), 1))
    ]
    write_ground_truth(tmp_path / "ground_truth.csv", rows)
    truth = ReviewData.from_ground_truth(tmp_path / "ground_truth.csv")
    with ReviewScene(data, truth=truth, window_size=SIZE, style=SceneStyle(fast=True)) as s:
        s.set_frame(2)
        act, seg = s.truth_bones["radius"]
        assert act.GetVisibility()
        np.testing.assert_allclose(seg.points[1], truth.ends["radius_distal"][2])
        s.set_layers(truth=False)
        assert not act.GetVisibility()
        s.set_layers(truth=True)
        assert act.GetVisibility()
        img = s.screenshot()
    assert img.shape == (SIZE[1], SIZE[0], 3) and img.dtype == np.uint8
    # bone colour present: the bones were drawn, not just the background
    bone_like = np.all(np.abs(img.astype(int) - [220, 205, 175]) < 45, axis=-1)
    assert bone_like.sum() > 20


def test_bone_mesh_normals_point_outwards():
    """The analytic normals of the surface of revolution: unit length, away from the axis."""
    from limbscope.viz.scene import bone_mesh

    mesh = bone_mesh(BONE_SHAPES["humerus"], n_axial=30, n_around=12)
    pts = vtk_to_numpy(mesh.GetPoints().GetData())
    nrm = vtk_to_numpy(mesh.GetPointData().GetNormals())
    np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1.0, atol=1e-6)
    radial = pts.copy()
    radial[:, 2] = 0.0
    side = np.linalg.norm(radial, axis=1) > 1e-9  # not the two poles
    assert np.all(np.sum(nrm[side, :2] * radial[side, :2], axis=1) > 0)
    # the poles point along the axis, away from the bone
    assert nrm[pts[:, 2].argmin(), 2] == pytest.approx(-1.0)
    assert nrm[pts[:, 2].argmax(), 2] == pytest.approx(1.0)
    # against a finite-difference normal of the surface at a mid-shaft point
    i = len(pts) // 2
    j = i + 12  # the next ring, same angle
    along = pts[j] - pts[i]
    assert abs(np.dot(nrm[i], along / np.linalg.norm(along))) < 0.05


def test_ring_points_formula():
    pts = ring_points(np.zeros(3), np.array([0, 0, 1.0]), np.array([1.0, 0, 0]), 2.0, 1.0, n=4)
    np.testing.assert_allclose(pts, [[2, 0, 0], [0, 1, 0], [-2, 0, 0], [0, -1, 0]], atol=1e-12)


def test_results_read_into_review_data(tmp_path):
    res = synthetic_results(tmp_path / "r")
    data = ReviewData.from_results(res)
    assert len(data) == 12 and data.side == "right"
    g = data.frame(4)
    assert g.ellipses["wrist"] is None and np.isnan(g.ends["radius_distal"]).all()
    assert np.isnan(g.angles["elbow_angle_deg"])
    g = data.frame(7)
    np.testing.assert_allclose(
        g.ends["radius_proximal"], res.ellipses["elbow"].centre[7], atol=1e-6
    )
    assert g.lengths["radius"] == pytest.approx(
        np.linalg.norm(g.ends["radius_distal"] - g.ends["radius_proximal"]), abs=1e-5
    )


def test_report_snapshot_function(tmp_path):
    """``viz.screenshot.screenshot``: the reports' 3D snapshot, BGR, closed after use."""
    from limbscope.viz.screenshot import screenshot

    img = screenshot(synthetic_data(tmp_path), 7, size=SIZE, fast=True)
    assert img.shape == (SIZE[1], SIZE[0], 3) and img.dtype == np.uint8
    # BGR: the ivory bones (RGB 237, 224, 194) appear with blue lowest
    bone_like = np.all(np.abs(img.astype(int) - [194, 224, 237]) < 40, axis=-1)
    assert bone_like.sum() > 20


def test_gap_marker_not_placed_far_from_the_frame(tmp_path):
    style = SceneStyle(fast=True, gap_marker_frames=0)  # the wrist was seen 1 frame away
    with ReviewScene(synthetic_data(tmp_path), window_size=SIZE, style=style) as s:
        s.set_frame(4)
        assert not s.gap_markers["wrist"][0].GetVisibility()
        assert "wrist" in s.gap_message()  # the text still says why


def test_cameras_drawn_as_frusta_and_whole_rig_view(tmp_path):
    from limbscope.core.camera import Camera, Rig

    def cam(name, c):
        c = np.asarray(c, float)
        z = (np.array([0.2, 0.1, 1.2]) - c) / np.linalg.norm(np.array([0.2, 0.1, 1.2]) - c)
        x = np.cross(z, [0, 0, 1.0])
        x /= np.linalg.norm(x)
        R = np.vstack([x, np.cross(z, x), z])
        K = np.array([[300.0, 0, 160], [0, 300, 120], [0, 0, 1]])
        return Camera(name, (320, 240), K, np.zeros(5), R, -R @ c)

    rig = Rig((cam("cam0", [2.0, 2.5, 1.6]), cam("cam1", [-1.5, 2.5, 1.5])), "cam0")
    with ReviewScene(
        synthetic_data(tmp_path), rig, window_size=SIZE, style=SceneStyle(fast=True)
    ) as s:
        act, frustum = s.camera_actors[0]
        pts = vtk_to_numpy(act.GetMapper().GetInput().GetPoints().GetData())  # what VTK draws
        np.testing.assert_allclose(pts[0], rig["cam0"].centre, atol=1e-12)  # apex at the centre
        # the far rectangle's corners project to the image corners
        np.testing.assert_allclose(
            rig["cam0"].project(pts[1:]), [[0, 0], [320, 0], [320, 240], [0, 240]], atol=1e-6
        )
        s.view_whole_rig()
        ren = s.renderer
        for c in rig:
            ren.SetWorldPoint(*c.centre, 1.0)
            ren.WorldToDisplay()
            x, y, _ = ren.GetDisplayPoint()
            assert 0 <= x <= SIZE[0] and 0 <= y <= SIZE[1]


def test_percentile_matches_numpy():
    from limbscope.viz.review_data import percentile

    rng = np.random.default_rng(3)
    for n in (1, 2, 3, 10, 251):
        a = rng.normal(size=(n, 3))
        for q in (0, 5, 50, 95, 100):
            np.testing.assert_allclose(
                percentile(a, q), np.percentile(a, q, axis=0), rtol=0, atol=1e-12
            )
        np.testing.assert_allclose(percentile(a[:, 0], 50), np.median(a[:, 0]), atol=1e-12)
