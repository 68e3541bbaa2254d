"""End to end on a rendered wand session: `calibrate extrinsics`, lab frame, `calibrate check`."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from limbscope.app.cli import main
from limbscope.calib.synthetic import pose_errors, ring_rig, write_wand_session
from limbscope.core.calibration import load_calibration, write_calibration
from limbscope.core.camera import Camera, Rig


@pytest.fixture(scope="module")
def wand(tmp_path_factory: pytest.TempPathFactory) -> dict:
    root = tmp_path_factory.mktemp("wand")
    rig = ring_rig(4, seed=3)
    write_wand_session(root / "session", rig, frames=100, seed=2)
    intr = root / "intrinsics.toml"
    write_calibration(Rig(tuple(Camera(c.name, c.image_size, c.K, c.dist) for c in rig), "cam0"),
                      intr)
    out = root / "calibration.toml"
    rc = main(["calibrate", "extrinsics", str(root / "session"), "--intrinsics", str(intr),
               "--wand-length", "0.5", "--out", str(out)])
    return {"root": root, "rig": rig, "intr": intr, "out": out, "rc": rc}


def test_cli_extrinsics_recovers_cameras(wand: dict) -> None:
    assert wand["rc"] == 0
    est = load_calibration(wand["out"])  # a complete calibration (extrinsics required)
    assert est.reference == "cam0"
    for name, (rot_deg, centre_m) in pose_errors(est, wand["rig"]).items():
        assert rot_deg < 0.1, name
        assert centre_m < 0.002, name
    assert all(c.rms_px is not None and c.rms_px < 0.5 for c in est)


def test_cli_extrinsics_lab_frame_from_floor_points(wand: dict, tmp_path: Path) -> None:
    rig = wand["rig"]  # ring_rig is built in a lab frame: floor z = 0, z up
    floor = np.array([[0.0, 0.0, 0.0], [0.0, 0.8, 0.0], [0.6, -0.2, 0.0]])
    lines = []
    for p in floor:
        lines.append("[[point]]")
        for c in rig:
            u, v = c.project(p[None])[0]
            lines.append(f"{c.name} = [{float(u)!r}, {float(v)!r}]")
    pts = tmp_path / "floor.toml"
    pts.write_text("\n".join(lines) + "\n")
    out = tmp_path / "lab.toml"
    assert main(["calibrate", "extrinsics", str(wand["root"] / "session"), "--intrinsics",
                 str(wand["intr"]), "--wand-length", "0.5", "--out", str(out),
                 "--floor-points", str(pts)]) == 0
    lab = load_calibration(out)
    for cam in rig:
        assert lab[cam.name].centre == pytest.approx(cam.centre, abs=0.004)
        assert np.degrees(np.arccos(np.clip((np.trace(lab[cam.name].R @ cam.R.T) - 1) / 2,
                                            -1, 1))) < 0.2


def test_cli_check_good_calibration(wand: dict, tmp_path: Path,
                                    capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "check"
    assert main(["calibrate", "check", str(wand["out"]), "--session", str(wand["root"] / "session"),
                 "--out", str(out), "--every", "2"]) == 0
    text = capsys.readouterr().out
    assert "all cameras within 1 px" in text and "RMS mm" in text
    for name in wand["rig"].names:
        img = cv2.imread(str(out / f"check_{name}.png"))
        assert img.shape == (480, 640, 3)
        green = (img[:, :, 1] > 200) & (img[:, :, 0] < 80) & (img[:, :, 2] < 80)
        assert green.sum() > 200  # the detection circles are drawn


def test_cli_check_flags_a_bad_camera(wand: dict, tmp_path: Path,
                                      capsys: pytest.CaptureFixture) -> None:
    rig = load_calibration(wand["out"])
    cams = list(rig)
    a = np.radians(1.0)  # cam2 knocked by one degree
    turn = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    c = cams[2]
    cams[2] = Camera(c.name, c.image_size, c.K, c.dist, turn @ c.R, turn @ c.t)
    bad = tmp_path / "bad.toml"
    write_calibration(Rig(tuple(cams), rig.reference), bad)
    args = ["calibrate", "check", str(bad), "--session", str(wand["root"] / "session"),
            "--out", str(tmp_path / "c"), "--every", "2"]
    assert main(args) == 0
    captured = capsys.readouterr()
    assert "CALIBRATION FAILS THE CHECK" in captured.out and "cam2" in captured.out
    assert "WARNING" in captured.err
    assert main([*args, "--strict"]) == 2  # FORMATS.md section 5: 0, 1 or 2 only
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert str(bad) in err[0] and "cam2" in err[0] and "fails the 1 px check" in err[0]


def test_cli_extrinsics_camera_missing_from_intrinsics(wand: dict, tmp_path: Path,
                                                       capsys: pytest.CaptureFixture) -> None:
    rig = load_calibration(wand["intr"], require_extrinsics=False)
    partial = tmp_path / "partial.toml"
    write_calibration(Rig(tuple(c for c in rig if c.name != "cam3"), "cam0"), partial)
    out = tmp_path / "x.toml"
    assert main(["calibrate", "extrinsics", str(wand["root"] / "session"), "--intrinsics",
                 str(partial), "--wand-length", "0.5", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "cam3" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_cli_extrinsics_blind_camera(wand: dict, tmp_path: Path,
                                     capsys: pytest.CaptureFixture) -> None:
    session = tmp_path / "session"
    shutil.copytree(wand["root"] / "session", session)
    cap = cv2.VideoCapture(str(session / "cam1.avi"))
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    cap.release()
    writer = cv2.VideoWriter(str(session / "cam1.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 15.0,
                             (640, 480))
    for _ in range(n):
        writer.write(np.full((480, 640, 3), 15, np.uint8))
    writer.release()
    assert main(["calibrate", "extrinsics", str(session), "--intrinsics", str(wand["intr"]),
                 "--wand-length", "0.5", "--out", str(tmp_path / "y.toml")]) == 2
    assert "cam1 never sees both wand markers" in capsys.readouterr().err
