"""Intrinsic calibration on real data (OpenCV's chessboard set, the Pose2Sim lab) and bad input."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from limbscope.app.cli import main
from limbscope.calib.boards import detect_board, parse_board
from limbscope.calib.intrinsics import IntrinsicsOptions, calibrate_intrinsics
from limbscope.core.calibration import load_calibration
from limbscope.core.errors import CalibrationError, VideoError

# OpenCV's published calibration of left*.jpg (left_intrinsics.yml)
PUBLISHED = {"fx": 535.91573396163199, "cx": 342.28315473308373, "cy": 235.57082909788173}


@pytest.fixture(scope="module")
def chessboard_dir(shared_data: Path) -> Path:
    return shared_data / "opencv-chessboard"


def test_reproduces_opencv_published_calibration(chessboard_dir: Path) -> None:
    """With the settings OpenCV's sample used (11 px window, fixed aspect, all views kept)."""
    options = IntrinsicsOptions(flags=("fix_aspect_ratio",), outlier_floor_px=1e9)
    r = calibrate_intrinsics("left", parse_board("chessboard:9x6:0.025"),
                             images=chessboard_dir, options=options, subpix_window=11)
    K = r.camera.K
    assert len(r.per_view_rms) == 13
    assert abs(K[0, 0] - PUBLISHED["fx"]) < 1.0
    assert abs(K[1, 1] - PUBLISHED["fx"]) < 1.0
    assert abs(K[0, 2] - PUBLISHED["cx"]) < 1.0
    assert abs(K[1, 2] - PUBLISHED["cy"]) < 1.0
    assert r.rms_px < 0.45


def test_default_pipeline_on_opencv_set(chessboard_dir: Path) -> None:
    """Adaptive sub-pixel window: lower RMS; focal length within 1 % (about 3 sigma of OpenCV's
    own 0.9 px standard deviation) of the published value, principal point within 2 px."""
    r = calibrate_intrinsics("left", parse_board("chessboard:9x6:0.025"), images=chessboard_dir,
                             options=IntrinsicsOptions(flags=("fix_aspect_ratio",)))
    K = r.camera.K
    assert r.rms_px < 0.3
    assert abs(K[0, 0] / PUBLISHED["fx"] - 1) < 0.01
    assert abs(K[0, 2] - PUBLISHED["cx"]) < 2 and abs(K[1, 2] - PUBLISHED["cy"]) < 2
    assert set(r.per_view_rms) <= {p.name for p in chessboard_dir.glob("left*.jpg")}
    assert r.camera.rms_px == pytest.approx(r.rms_px)



def test_default_differs_from_published_because_the_11px_window_corrupts_tilted_views(
        chessboard_dir: Path) -> None:
    """Why the default's fx is ~3 px below OpenCV's published value, and which is right.

    OpenCV's 11 px half-window (a 23 px search box) reaches the neighbouring corners on
    the steeply tilted left02 (its per-view RMS is 1.18 px in the published file, 0.16-0.2
    px for every other view but left13); without left02 and left13 the 11 px calibration
    moves to within 1 px of the default, whose windows fit every view (all per-view
    RMS < 0.3 px) and whose fx is stable (leaving any one view out moves it < 0.5 px)."""
    from limbscope.calib.intrinsics import calibrate_views, detect_views

    board = parse_board("chessboard:9x6:0.025")
    keep_all = IntrinsicsOptions(flags=("fix_aspect_ratio",), outlier_floor_px=1e9)
    v11, total, size = detect_views(board, chessboard_dir, subpix_window=11)
    r11 = calibrate_views("left", v11, size, total, keep_all)
    assert r11.per_view_rms["left02.jpg"] > 1.0
    clean = calibrate_views("left", [v for v in v11 if v.source not in
                                     ("left02.jpg", "left13.jpg")], size, total, keep_all)
    default = calibrate_intrinsics("left", board, images=chessboard_dir,
                                   options=IntrinsicsOptions(flags=("fix_aspect_ratio",)))
    assert max(default.per_view_rms.values()) < 0.3
    assert abs(clean.camera.K[0, 0] - default.camera.K[0, 0]) < 1.0
    assert abs(clean.camera.K[1, 2] - default.camera.K[1, 2]) < 1.0
    # calibrateCameraExtended's standard deviations: the default pins fx down better
    assert 0 < default.std_px["fx"] < 0.6 < r11.std_px["fx"]
    assert "standard deviations: fx" in default.summary()

def _qualisys_focals(path: Path) -> dict[str, float]:
    """fx of each camera from Calib.qca.txt (sensor sub-pixels / 64)."""
    text = path.read_text()
    out = {}
    for m in re.finditer(r'<camera [^>]*serial="(cam\d+)".*?focalLengthU="([\d.]+)" '
                         r'focalLengthV="([\d.]+)"', text, re.S):
        out[m[1]] = (float(m[2]) / 64, float(m[3]) / 64)
    return out


@pytest.mark.parametrize("cam", ["cam01", "cam02", "cam03", "cam04"])
def test_pose2sim_lab_focal_length_matches_qualisys(shared_data: Path, cam: str) -> None:
    lab = shared_data / "pose2sim-lab"
    focals = _qualisys_focals(lab / "Calib.qca.txt")
    assert len(focals) == 4
    r = calibrate_intrinsics(cam, parse_board("chessboard:4x7:0.06"),
                             images=lab / "intrinsics" / f"int_{cam}_img",
                             options=IntrinsicsOptions(min_views=4))
    fu, fv = focals[cam]
    assert abs(r.camera.K[0, 0] / fu - 1) < 0.02
    assert abs(r.camera.K[1, 1] / fv - 1) < 0.02
    assert r.camera.image_size == (1088, 1920)
    assert r.rms_px < 0.5


def test_board_spec_parsing() -> None:
    b = parse_board("charuco:4x5:0.054:0.0405:4X4_1000")
    assert (b.kind, b.cols, b.rows, b.dictionary) == ("charuco", 4, 5, "DICT_4X4_1000")
    assert b.n_corners == 12 and b.object_points().shape == (12, 3)
    c = parse_board("chessboard:9x6:0.025")
    assert c.object_points()[1, 0] == pytest.approx(0.025)
    for bad in ["chessboard:9:0.025", "charuco:4x5:0.05:0.06:DICT_4X4_50", "ring:3x3:1",
                "charuco:4x5:0.05:0.03:DICT_NOPE", "chessboard:9x6:-1"]:
        with pytest.raises(CalibrationError):
            parse_board(bad)


def test_mirrored_and_inverted_boards_are_found(chessboard_dir: Path) -> None:
    img = cv2.imread(str(chessboard_dir / "left01.jpg"))
    board = parse_board("chessboard:9x6:0.025")
    ref = detect_board(board, img)
    assert ref is not None and ref.variant == "normal"
    # the mirrored image is found by the normal detector too (a chessboard has no handedness),
    # so compare the sets of corner positions after flipping back
    flipped = detect_board(board, cv2.flip(img, 1))
    assert flipped is not None
    back = flipped.image_points.copy()
    back[:, 0] = img.shape[1] - 1 - back[:, 0]
    d = np.linalg.norm(back[:, None] - ref.image_points[None], axis=2).min(axis=1)
    assert np.max(d) < 0.1


def test_charuco_mirrored_view(shared_data: Path) -> None:
    """Caliscope's camera 1 sees its (inverted) board mirrored: found, and mapped back."""
    board = parse_board("charuco:4x5:0.054:0.0405:DICT_4X4_1000")
    cap = cv2.VideoCapture(str(shared_data / "caliscope-4cam/calibration/extrinsic/cam_1.mp4"))
    ok, frame = cap.read()
    cap.release()
    assert ok
    v = detect_board(board, frame)
    assert v is not None and "mirrored" in v.variant and "inverted" in v.variant
    assert len(v.ids) == 12
    # caliscope's own detection of this frame (its first row: sync 416, corner 0)
    assert v.image_points[list(v.ids).index(0)] == pytest.approx([710.92, 507.43], abs=1.5)


def test_no_board_found_error_names_counts_and_board(tmp_path: Path, chessboard_dir: Path,
                                                      ) -> None:
    for name in ["left01.jpg", "left03.jpg"]:
        shutil.copy(chessboard_dir / name, tmp_path / name)
    with pytest.raises(CalibrationError) as e:
        calibrate_intrinsics("c", parse_board("chessboard:9x7:0.025"), images=tmp_path)
    msg = str(e.value)
    assert "found in 0 of 2" in msg and "9x7 inner corners" in msg and "check the --board" in msg
    assert str(tmp_path) in msg


def test_too_few_views(tmp_path: Path, chessboard_dir: Path) -> None:
    for name in ["left01.jpg", "left03.jpg", "left04.jpg"]:
        shutil.copy(chessboard_dir / name, tmp_path / name)
    with pytest.raises(CalibrationError, match="found in 3 of 3 .* need at least 5"):
        calibrate_intrinsics("c", parse_board("chessboard:9x6:0.025"), images=tmp_path)


def test_missing_and_corrupt_input(tmp_path: Path) -> None:
    board = parse_board("chessboard:9x6:0.025")
    with pytest.raises(VideoError, match="not found"):
        calibrate_intrinsics("c", board, images=tmp_path / "nope")
    (tmp_path / "x.jpg").write_bytes(b"not a jpeg")
    with pytest.raises(VideoError, match="x.jpg.*cannot read"):
        calibrate_intrinsics("c", board, images=tmp_path)
    with pytest.raises(VideoError, match="cannot open|no readable"):
        calibrate_intrinsics("c", board, video=tmp_path / "x.jpg")


def test_cli_intrinsics_merges_into_file(tmp_path: Path, chessboard_dir: Path,
                                         capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "intrinsics.toml"
    args = ["calibrate", "intrinsics", "--images", str(chessboard_dir), "--board",
            "chessboard:9x6:0.025", "--out", str(out), "--fix-aspect-ratio"]
    assert main([*args, "--camera", "cam0"]) == 0
    assert main([*args, "--camera", "cam1", "--every", "2"]) == 0
    assert main([*args, "--camera", "cam0", "--every", "2"]) == 0
    rig = load_calibration(out, require_extrinsics=False)
    assert rig.names == ("cam0", "cam1")
    assert not rig["cam0"].has_extrinsics
    assert np.allclose(rig["cam0"].K, rig["cam1"].K)  # both from the same 7 images
    assert "RMS" in capsys.readouterr().out


def test_cli_bad_board_exit_2(tmp_path: Path, chessboard_dir: Path,
                              capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "i.toml"
    rc = main(["calibrate", "intrinsics", "--camera", "cam0", "--images", str(chessboard_dir),
               "--board", "chessboard:7x7:0.025", "--out", str(out), "--every", "4"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "found in 0 of 4" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_charuco_video_intrinsics_cli(shared_data: Path, tmp_path: Path,
                                      capsys: pytest.CaptureFixture) -> None:
    """ChArUco from a video (Caliscope's mirrored camera 1): a board held in the middle of
    the image only (coverage ~10 %) still gives fx within 4 % of Caliscope's own intrinsic
    calibration, and the report warns about the coverage."""
    from limbscope.core.calibration_formats import read_caliscope

    root = shared_data / "caliscope-4cam"
    out = tmp_path / "i.toml"
    assert main(["calibrate", "intrinsics", "--camera", "cam_1", "--video",
                 str(root / "calibration/extrinsic/cam_1.mp4"), "--board",
                 "charuco:4x5:0.054:0.0405:DICT_4X4_1000", "--every", "2", "--out",
                 str(out)]) == 0
    assert "WARNING: the board covered little of the image" in capsys.readouterr().out
    fx = load_calibration(out, require_extrinsics=False)["cam_1"].K[0, 0]
    assert fx == pytest.approx(read_caliscope(root / "camera_array.toml")["cam_1"].K[0, 0],
                               rel=0.04)
