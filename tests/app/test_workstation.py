"""The review workstation: model, ``limbscope view --screenshot`` and the Qt window under Xvfb.

The session here is a small synthetic one (a flexing stick arm drawn into
MJPG videos of three calibrated cameras, results written with
``ResultsWriter``, exact ground truth) so the tests do not depend on the
phantom renderer and stay fast.
"""

from __future__ import annotations

import gc
import os
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from limbscope.core.anatomy import JointEllipse
from limbscope.core.calibration import write_calibration
from limbscope.core.camera import Camera, Rig
from limbscope.core.errors import LimbscopeError
from limbscope.core.results import ResultsWriter, frame_result, write_ground_truth

N_FRAMES = 12
GAP_FRAME = 5
CAM_SIZE = (320, 240)


# ------------------------------------------------------------------ synthetic session
def look_at_camera(name: str, centre, target, size=CAM_SIZE, f=320.0) -> Camera:
    """A pinhole camera at ``centre`` looking at ``target`` with z up."""
    c, t = np.asarray(centre, float), np.asarray(target, float)
    z = (t - c) / np.linalg.norm(t - c)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    R = np.vstack([x, np.cross(z, x), z])
    K = np.array([[f, 0, size[0] / 2], [0, f, size[1] / 2], [0, 0, 1]])
    return Camera(name, size, K, np.zeros(5), R, -R @ c)


def arm_ellipses(k: int, n: int) -> dict[str, JointEllipse]:
    """A right arm reaching forward with the elbow bending 0 -> 110 deg over ``n`` frames."""
    bend = np.radians(110.0) * k / max(1, n - 1)
    S = np.array([0.2, 0.0, 1.4])
    hum = np.array([0.0, 0.5, -0.866])
    E = S + 0.29 * hum
    side = np.array([1.0, 0.0, 0.0])
    up = np.cross(side, hum)
    fore = np.cos(bend) * hum + np.sin(bend) * up
    W = E + 0.25 * fore
    elbow_n = (hum + fore) / np.linalg.norm(hum + fore)
    return {
        "shoulder": JointEllipse(S, hum, side, 0.06, 0.05),
        "elbow": JointEllipse(E, elbow_n, side, 0.045, 0.035),
        "wrist": JointEllipse(W, fore, side, 0.03, 0.02),
    }


def make_session(root: Path, n: int = N_FRAMES, gap: int | None = GAP_FRAME) -> Path:
    """Write a session folder with videos, calibration, results and ground truth."""
    root.mkdir(parents=True)
    target = [0.2, 0.2, 1.2]
    rig = Rig(
        (
            look_at_camera("cam0", [1.6, 2.2, 1.5], target),
            look_at_camera("cam1", [-1.4, 2.0, 1.6], target),
            look_at_camera("cam2", [0.3, 2.8, 2.2], target),
        ),
        "cam0",
    )
    write_calibration(rig, root / "calibration.toml")
    frames = [arm_ellipses(k, n) for k in range(n)]
    rows = [frame_result(k, k / 15.0, e, "right") for k, e in enumerate(frames)]
    for cam in rig:
        vw = cv2.VideoWriter(
            str(root / f"{cam.name}.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 15.0, CAM_SIZE
        )
        for r in rows:
            img = np.full((CAM_SIZE[1], CAM_SIZE[0], 3), 70, np.uint8)
            pts = cam.project(
                np.vstack(
                    [r.ends["humerus_proximal"], r.ends["radius_proximal"], r.ends["radius_distal"]]
                )
            )
            cv2.polylines(img, [np.round(pts).astype(np.int32)], False, (150, 180, 225), 12)
            vw.write(img)
        vw.release()
    cams = "\n".join(f'[[camera]]\nname = "{c.name}"\nsource = "{c.name}.avi"\n' for c in rig)
    (root / "session.toml").write_text(
        'format = "limbscope-session/1"\ncalibration = "calibration.toml"\n\n'
        '[subject]\nid = "P0042"\nside = "right"\n\n'
        "[acquisition]\nfps = 15.0\nbackground_frames = 0\nskip_frames = 0\n"
        'protocol = "synthetic elbow"\n\n' + cams
    )
    with ResultsWriter(
        root / "results", session_name=root.name, subject={"id": "P0042", "side": "right"}
    ) as w:
        for k, e in enumerate(frames):
            ells = dict(e)
            if k == gap:
                ells["wrist"] = None
            w.add(frame_result(k, k / 15.0, ells, "right"))
    write_ground_truth(root / "ground_truth.csv", rows)
    return root


@pytest.fixture(scope="module")
def session(tmp_path_factory) -> Path:
    return make_session(tmp_path_factory.mktemp("ws") / "visit-synthetic")


@pytest.fixture(autouse=True)
def no_leaked_scenes():
    from limbscope.viz.scene import ReviewScene

    def count() -> int:
        gc.collect()
        return ReviewScene.open_scenes()

    before = count()
    yield
    assert count() == before, "a test left an open ReviewScene behind"


# ---------------------------------------------------------------------------- model
def test_model_opens_session_and_steps(session):
    from limbscope.app.review_model import open_review

    model = open_review(session)
    assert model.n_rows == N_FRAMES and model.truth is not None
    assert model.rig.names == ("cam0", "cam1", "cam2")
    seen = []
    model.connect(seen.append)
    assert model.step(3) == 3 and model.step(-10) == 0 and model.step(100) == N_FRAMES - 1
    assert model.advance() == 0  # playback wraps
    model.jump_to_frame(GAP_FRAME)
    assert seen == [3, 0, N_FRAMES - 1, 0, GAP_FRAME]
    with pytest.raises(LimbscopeError, match="frame 99"):
        model.jump_to_frame(99)


def test_model_without_results_says_what_to_do(tmp_path, session):
    from limbscope.app.review_model import open_review

    with pytest.raises(LimbscopeError, match="limbscope process"):
        open_review(session, tmp_path / "nothing")


# ---------------------------------------------------------------------- screenshot
def _run_cli(*argv: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, VTK_DEFAULT_OPENGL_WINDOW="vtkEGLRenderWindow")
    env.pop("DISPLAY", None)  # the screenshot needs no display and no Qt
    return subprocess.run(
        [sys.executable, "-m", "limbscope.app.cli", "view", *argv],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )


def _panels(img: np.ndarray, size: tuple[int, int]):
    from limbscope.viz.screenshot import WindowLayout

    lay = WindowLayout(size)
    cut = {}
    for name in ("scene", "cameras", "plots", "readout"):
        x, y, w, h = getattr(lay, name)
        cut[name] = img[y : y + h, x : x + w]
    return cut


def test_view_screenshot_cli(tmp_path, session):
    out = tmp_path / "shot.png"
    res = _run_cli(str(session), "--frame", "8", "--screenshot", str(out), "--size", "800x450")
    assert res.returncode == 0, res.stderr
    img = cv2.imread(str(out))
    assert img.shape == (450, 800, 3)
    p = _panels(img, (800, 450))
    # 3D panel: more than a flat background (bones and rings drawn)
    assert p["scene"].std() > 10
    bone = np.all(np.abs(p["scene"].astype(int) - [194, 224, 237]) < 40, axis=-1)
    assert bone.sum() > 30
    # camera panel: the video frames (grey 70) with the skin-coloured arm and overlays
    cams = p["cameras"].astype(int)
    assert (np.abs(cams - 70).max(axis=-1) < 12).mean() > 0.2
    arm = np.all(np.abs(cams - [150, 180, 225]) < 40, axis=-1)
    assert arm.sum() > 50
    assert p["plots"].std() > 5 and p["readout"].std() > 5


def test_view_cli_bad_input(tmp_path, session, capsys):
    from limbscope.app.cli import main

    cases = [
        ([str(session), "--frame", "500", "--screenshot", str(tmp_path / "x.png")], "--frame 500"),
        ([str(session), "--screenshot", str(tmp_path / "x.jpg")], ".png"),
        ([str(tmp_path / "nowhere"), "--screenshot", str(tmp_path / "x.png")], "nowhere"),
        (
            [
                str(session),
                "--results",
                str(tmp_path / "nores"),
                "--screenshot",
                str(tmp_path / "x.png"),
            ],
            "limbscope process",
        ),
    ]
    for argv, words in cases:
        assert main(["view", *argv]) == 2
        err = capsys.readouterr().err
        assert words in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "x.png").exists()


def test_window_screenshot_reprojection_on_the_arm(session):
    """In the composed camera panel the reprojected wrist sits on the drawn arm's wrist."""
    from limbscope.app.review_model import open_review
    from limbscope.viz.frame_source import full_resolution

    model = open_review(session)
    model.set_row(8)
    images = full_resolution(model.session, 8)
    cam = model.rig["cam0"]
    truth_px = cam.project(model.truth.ends["radius_distal"][8])[0]
    est_px = cam.project(model.data.centres["wrist"][8])[0]
    # the wrist centre and the drawn line's end (distal radius) are a few px apart in this view
    assert np.linalg.norm(est_px - truth_px) < 6
    img = images["cam0"]
    u, v = np.round(est_px).astype(int)
    skin = np.all(np.abs(img[v - 3 : v + 4, u - 3 : u + 4].astype(int) - [150, 180, 225]) < 40, -1)
    assert skin.any()  # the reprojected wrist centre lies on the arm in the image


# --------------------------------------------------------------------------- Qt GUI
def _gui_available() -> str | None:
    """None when a real Qt window can be opened here, else the reason."""
    try:
        import PySide6  # noqa: F401
        import pytestqt  # noqa: F401
        import vtkmodules.qt  # noqa: F401
    except ImportError as exc:
        return f"GUI extra missing ({exc.name}): pip install 'limbscope[gui]'"
    if not os.environ.get("DISPLAY") and shutil.which("Xvfb") is None:
        return "no display and no Xvfb"
    return None


GUI_SKIP = _gui_available()


@pytest.mark.gui
@pytest.mark.skipif(GUI_SKIP is not None, reason=GUI_SKIP or "")
def test_workstation_window_under_xvfb(qtbot, session, tmp_path, monkeypatch):
    from limbscope.app.review_model import open_review
    from limbscope.app.workstation import Workstation
    from PySide6 import QtCore, QtWidgets

    model = open_review(session)
    win = Workstation(model)
    qtbot.addWidget(win)
    win.resize(1000, 640)
    win.show()
    qtbot.waitExposed(win)
    try:
        qtbot.waitUntil(lambda: win.frames_shown >= 1 and win.views_shown >= 1, timeout=10000)
        assert win.model.row == 0
        qtbot.keyClick(win, QtCore.Qt.Key.Key_Right)
        qtbot.keyClick(win, QtCore.Qt.Key.Key_Right)
        assert model.row == 2 and win.slider.value() == 2
        qtbot.keyClick(win, QtCore.Qt.Key.Key_Left)
        assert model.row == 1
        win.jump_box.setValue(GAP_FRAME)
        win.jump_box.editingFinished.emit()
        assert model.row == GAP_FRAME
        assert "wrist" in win.scene.gap_message()
        assert not win.scene.visible()["bone_radius"]
        assert "gap" in win.readout.text()
        # the camera views of the new frame are drawn (from the cache or the decode thread)
        views = win.views_shown
        qtbot.waitUntil(
            lambda: win.views_shown > views or win.frames.cached(GAP_FRAME), timeout=10000
        )
        # the 3D view rotates on a left-button drag (VTK's trackball camera), and VTK's
        # one-letter keys (q: exit, w: wireframe) do nothing
        from PySide6 import QtGui

        cam = win.scene.renderer.GetActiveCamera()
        before = np.array(cam.GetPosition())
        view = win.view3d
        c = QtCore.QPointF(view.width() / 2, view.height() / 2)

        def mouse(kind, pos, buttons):
            ev = QtGui.QMouseEvent(
                kind,
                pos,
                view.mapToGlobal(pos),
                QtCore.Qt.MouseButton.LeftButton,
                buttons,
                QtCore.Qt.KeyboardModifier.NoModifier,
            )
            QtWidgets.QApplication.sendEvent(view, ev)

        left = QtCore.Qt.MouseButton.LeftButton
        mouse(QtCore.QEvent.Type.MouseButtonPress, c, left)
        previews, renders = view.previews, view.renders
        for dx in range(10, 110, 10):
            mouse(QtCore.QEvent.Type.MouseMove, c + QtCore.QPointF(dx, 0), left)
        # while the button is held each move shows a reduced-size render ...
        assert view.previews >= previews + 10 and view.preview_shown
        mouse(
            QtCore.QEvent.Type.MouseButtonRelease,
            c + QtCore.QPointF(100, 0),
            QtCore.Qt.MouseButton.NoButton,
        )
        assert np.linalg.norm(np.array(cam.GetPosition()) - before) > 1e-3
        # ... and the release the full image
        assert view.renders > renders and not view.preview_shown
        for key in (QtCore.Qt.Key.Key_W, QtCore.Qt.Key.Key_Q):  # (E is the engine-2D shortcut)
            qtbot.keyClick(view, key)
        assert win.isVisible() and win.scene.bones["humerus"].GetProperty().GetRepresentation() == 2
        win.play_button.click()
        qtbot.waitUntil(lambda: model.row != GAP_FRAME, timeout=5000)
        win.play_button.click()
        assert not model.playing
        # File > Open: another session replaces this one (scene and views rebuilt)
        shown = win.frames_shown
        assert win.open_session(session)
        qtbot.waitUntil(lambda: win.frames_shown > shown, timeout=10000)
        assert win.model is not model and win.model.row == 0 and win.slider.value() == 0
        warnings = []
        monkeypatch.setattr(QtWidgets.QMessageBox, "warning", lambda *a: warnings.append(a[2]))
        assert not win.open_session(tmp_path / "not-a-session")
        assert warnings and "not-a-session" in warnings[0]
        shot = tmp_path / "window.png"
        win.save_screenshot(shot)
        img = cv2.imread(str(shot))
        assert img is not None and img.shape[0] > 300 and img.shape[1] > 600
        assert img.std() > 10
    finally:
        win.close()


def test_frame_source_random_access_matches_stream(session):
    from limbscope.core.session import load_session
    from limbscope.viz.frame_source import FrameSource, full_resolution

    s = load_session(session)
    src = FrameSource(s, max_width=160)
    later, earlier = src.images(9), src.images(2)  # forward, then backwards (restarts)
    for k, got in ((9, later), (2, earlier)):
        ref = full_resolution(s, k)
        for name in s.camera_names:
            assert got[name].shape == (120, 160, 3)
            small = cv2.resize(ref[name], (160, 120), interpolation=cv2.INTER_AREA)
            assert np.abs(small.astype(int) - got[name].astype(int)).max() <= 1
    src.prefetch()
    assert all(src.cached(k) for k in range(len(src)))
    with pytest.raises(IndexError):
        src.image("cam0", len(src))


def test_engine_2d_overlay_on_phantom(phantom_session, tmp_path):
    """``--engine-2d``: the 2D stage re-run on one frame adds its contour to the camera views."""
    from limbscope.app.review_model import open_review
    from limbscope.app.snapshot import engine_observations, window_screenshot
    from limbscope.core.phantom import Anthropometry, arm_geometry, protocol_poses
    from limbscope.core.session import load_session, sync_plan

    root = phantom_session()
    times = sync_plan(load_session(root)).times
    anthro = Anthropometry()
    with ResultsWriter(
        tmp_path / "res", session_name=root.name, subject={"id": "PH0000", "side": "right"}
    ) as w:
        for k, pose in enumerate(protocol_poses("motion", len(times), 0)):
            g = arm_geometry(anthro, pose)
            w.add(frame_result(k, float(times[k]), g.ellipses, "right", thumb_dir=g.radial))
    model = open_review(root, tmp_path / "res")
    model.set_row(4)
    obs = engine_observations(model)
    assert set(obs) == set(model.rig.names)
    assert all(o.frame == 4 for o in obs.values())
    assert any(len(o.contour) > 10 for o in obs.values())  # the silhouette was found somewhere
    size = (640, 360)
    plain = window_screenshot(model, size=size, fast=True)
    with_2d = window_screenshot(
        model, size=size, fast=True, observe=lambda k, _imgs: engine_observations(model, k)
    )
    cams_plain, cams_2d = _panels(plain, size)["cameras"], _panels(with_2d, size)["cameras"]
    assert (cams_plain != cams_2d).any()


def test_view_without_display_says_so(session, monkeypatch, capsys):
    from limbscope.app.cli import main

    for var in ("DISPLAY", "WAYLAND_DISPLAY", "QT_QPA_PLATFORM"):
        monkeypatch.delenv(var, raising=False)
    assert main(["view", str(session)]) == 2
    err = capsys.readouterr().err
    assert "no display" in err and "--screenshot" in err


def test_view_without_gui_extra_names_the_install(session, monkeypatch, capsys):
    from limbscope.app.cli import main

    monkeypatch.delitem(sys.modules, "limbscope.app.workstation", raising=False)
    monkeypatch.setitem(sys.modules, "PySide6", None)  # import PySide6 -> ImportError
    assert main(["view", str(session)]) == 2
    assert "pip install 'limbscope[gui]'" in capsys.readouterr().err


def _shown_window(qtbot, session):
    """(QApplication, review model, workstation) on ``session``, shown at the screen's top left."""
    from limbscope.app.review_model import open_review
    from limbscope.app.workstation import Workstation
    from PySide6 import QtWidgets

    model = open_review(session, warm_videos=True)
    win = Workstation(model, prefetch=False)
    qtbot.addWidget(win)
    win.resize(760, 540)  # inside the Xvfb screen (pytest-xvfb: 800 x 600)
    win.move(0, 0)
    win.show()
    qtbot.waitExposed(win)
    return QtWidgets.QApplication.instance(), model, win


def _screen_pixels(app, widget) -> np.ndarray:
    """What the X server shows of ``widget`` (RGB), not a fresh paint of it like ``grab``."""
    from PySide6 import QtGui

    img = app.primaryScreen().grabWindow(0).toImage()
    img = img.convertToFormat(QtGui.QImage.Format.Format_RGB888)
    rows = np.frombuffer(img.constBits(), np.uint8).reshape(img.height(), img.bytesPerLine())
    screen = rows[:, : 3 * img.width()].reshape(img.height(), img.width(), 3)
    p = widget.mapToGlobal(widget.rect().topLeft())
    return screen[p.y() : p.y() + widget.height(), p.x() : p.x() + widget.width()].copy()


@pytest.mark.gui
@pytest.mark.skipif(GUI_SKIP is not None, reason=GUI_SKIP or "")
def test_workstation_partial_repaints_leave_no_trails(qtbot, session):
    """Plots repaint only around the cursor: after many steps the screen equals a full paint."""
    app, model, win = _shown_window(qtbot, session)
    try:
        qtbot.waitUntil(lambda: win.views_shown >= 1, timeout=10000)
        for row in [*range(1, N_FRAMES), 3, N_FRAMES - 1, 0, 7]:
            model.set_row(row)
            qtbot.wait(5)
        qtbot.waitUntil(lambda: win.frames.cached(model.frame), timeout=10000)
        qtbot.wait(100)
        lab = win.plots_label
        shown = _screen_pixels(app, lab)
        expected = win._plots.image(model.row)[..., ::-1]  # the plots of the current row
        assert shown.shape == expected.shape
        # equal up to the screen's colour depth (pytest-xvfb: 16 bits, 5-6 bits a channel); a
        # cursor line left behind, or values of another frame, differ by far more
        assert np.abs(shown.astype(int) - expected).max() <= 8
        # the camera views show the current frame's image, fitted and centred in the view
        cam = win.camera_labels["cam0"]
        img = cam._img[..., ::-1]
        oy, ox = (cam.height() - img.shape[0]) // 2, (cam.width() - img.shape[1]) // 2
        view = _screen_pixels(app, cam)[oy : oy + img.shape[0], ox : ox + img.shape[1]]
        assert np.abs(view.astype(int) - img).max() <= 8
        # the views are drawn on a worker thread while the 3D view renders: the same pixels as
        # drawing the current frame's overlays here
        from limbscope.app.workstation import _fit
        from limbscope.viz.overlays import OverlayStyle, draw_overlays

        g = win.scene.data.frame(model.row)
        gt = model.truth.frame(model.truth.row_of(g.frame))
        direct = draw_overlays(
            _fit(win.frames.image("cam0", model.frame), (cam.width(), cam.height())),
            model.rig["cam0"],
            g,
            truth=gt,
            style=OverlayStyle(thickness=2),
        )
        np.testing.assert_array_equal(cam._img, direct)
        # the readout shows this frame's values
        v = g.angles["elbow_flexion_deg"]
        assert f"{v:.1f}\N{DEGREE SIGN}" in win.readout.text()
        # a click on a plot jumps to the time under it (image pixels = widget pixels here)
        from PySide6 import QtCore

        x0, y0, x1, y1 = next(iter(win._plots._boxes.values()))
        x = int(round(float(win._plots.x_of_time(model.data.time_s[3], (x0, y0, x1, y1)))))
        ox, oy = (lab.width() - expected.shape[1]) // 2, (lab.height() - expected.shape[0]) // 2
        qtbot.mouseClick(
            lab, QtCore.Qt.MouseButton.LeftButton, pos=QtCore.QPoint(x + ox, (y0 + y1) // 2 + oy)
        )
        assert model.row == 3
        assert win.jump_box.value() == model.frame == 3
    finally:
        win.close()


def test_workstation_imports_neither_pyvista_nor_matplotlib():
    """Launch time: ``pyvista.plotting`` imports matplotlib.pyplot (~2 s); the window needs none."""
    code = (
        "import sys, limbscope.app.workstation\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('pyvista', 'pyvistaqt', "
        "'matplotlib'))\n"
        "print(' '.join(bad))"
    )
    res = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False
    )
    if res.returncode != 0 and "GUI extra" in res.stderr:
        pytest.skip("GUI extra missing")
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "", f"imported: {res.stdout.strip()}"


@pytest.mark.gui
@pytest.mark.skipif(GUI_SKIP is not None, reason=GUI_SKIP or "")
def test_3d_view_previews_while_frames_change_then_shows_full_image(qtbot, session):
    """Stepping shows a reduced-size 3D render at once; when it stops, the full render follows."""
    app, model, win = _shown_window(qtbot, session)
    view = win.view3d
    try:
        qtbot.waitUntil(lambda: win.frames_shown >= 1, timeout=10000)
        assert not view.preview_shown  # a session's first frame is drawn in full
        renders, previews = view.renders, view.previews
        for row in (1, 2, 3):
            model.set_row(row)
        assert view.previews == previews + 3 and view.renders == renders
        assert view.preview_shown
        preview = view.image()
        qtbot.waitUntil(lambda: not view.preview_shown, timeout=5000)
        assert view.renders == renders + 1
        full = view.image()
        h, w = full.shape[:2]
        assert (w, h) == tuple(win.render_window.GetSize()) and preview.shape == full.shape
        assert full.std() > 10  # the scene, not a blank background
        # the full image is the scene rendered at full size, as a plain render gives it
        win.render_window.Render()
        np.testing.assert_array_equal(view.image(), full)
        # the preview is the same view at half the resolution: equal once both are shrunk
        # to a quarter (edges and text differ by a few grey levels on average, not the framing)
        small = [cv2.resize(im, (w // 4, h // 4), interpolation=cv2.INTER_AREA).astype(int)
                 for im in (preview, full)]
        assert np.abs(small[0] - small[1]).mean() < 2.5  # 1.4 measured
        # and the drawn parts lie where they are in the full image (centroid within 2 px)
        bg = np.round(np.array(win.scene.renderer.GetBackground()) * 255)
        cen = [np.argwhere(np.abs(im - bg).sum(-1) > 60).mean(axis=0) for im in small]
        assert np.linalg.norm(cen[0] - cen[1]) < 2
        # and the screen shows it (up to the 16-bit colour depth of pytest-xvfb's screen)
        qtbot.wait(50)
        shown = _screen_pixels(app, view)
        assert shown.shape == full.shape
        assert np.abs(shown.astype(int) - full).max() <= 8
    finally:
        win.close()
