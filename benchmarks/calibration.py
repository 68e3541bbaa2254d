"""Calibration benchmark: prints the figures of issue 4 (no thresholds; tests check those).

    .venv/bin/python benchmarks/calibration.py [--no-phantom] [--wand-frames N]
        [--seeds S ...] [--session-dir DIR]

1. intrinsics on real data: OpenCV's ``left*.jpg`` against its published
   ``left_intrinsics.yml``; the Pose2Sim lab's four cameras against the lab's
   Qualisys calibration;
2. board-based extrinsics on Caliscope's real 4-camera recording: median
   reprojection of the triangulated corners, camera positions against
   Caliscope's ``camera_array.toml`` after a similarity alignment;
3. LED-wand extrinsics with known cameras: synthetic projections (0.3 px noise)
   and rendered phantom wand sessions (VTK, sensor noise, MJPG) for 3 and 4
   cameras: rotation and camera-centre errors, reprojection RMS, wand length.
"""

from __future__ import annotations

import argparse
import re
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = (ROOT / ".." / "shared" / "data").resolve()


def intrinsics() -> None:
    from limbscope.calib.boards import parse_board
    from limbscope.calib.intrinsics import (
        IntrinsicsOptions,
        calibrate_intrinsics,
        calibrate_views,
        detect_views,
    )

    print("== intrinsics, OpenCV left*.jpg (published fx = fy 535.916, cx 342.283, cy 235.571, "
          "RMS 0.393)")
    board = parse_board("chessboard:9x6:0.025")
    for label, opts, win in [
        ("OpenCV sample settings (11 px window, all views)",
         IntrinsicsOptions(flags=("fix_aspect_ratio",), outlier_floor_px=1e9), 11),
        ("limbscope default (adaptive window, view selection)",
         IntrinsicsOptions(flags=("fix_aspect_ratio",)), None)]:
        t = time.perf_counter()
        r = calibrate_intrinsics("left", board, images=DATA / "opencv-chessboard", options=opts,
                                 subpix_window=win)
        K = r.camera.K
        sd = r.std_px or {}
        worst = max(r.per_view_rms.items(), key=lambda kv: kv[1])
        print(f"  {label}: fx {K[0, 0]:.3f} ({K[0, 0] - 535.916:+.3f}, sd {sd.get('fx', 0):.2f})  "
              f"cx {K[0, 2]:.3f} ({K[0, 2] - 342.283:+.3f}, sd {sd.get('cx', 0):.2f})  "
              f"cy {K[1, 2]:.3f} ({K[1, 2] - 235.571:+.3f}, sd {sd.get('cy', 0):.2f})  "
              f"RMS {r.rms_px:.3f} px  views {len(r.per_view_rms)}  worst view {worst[0]} "
              f"{worst[1]:.2f} px  {time.perf_counter() - t:.1f} s")
    views, total, size = detect_views(board, DATA / "opencv-chessboard", subpix_window=11)
    for drop in [("left02.jpg",), ("left02.jpg", "left13.jpg")]:
        r = calibrate_views("left", [v for v in views if v.source not in drop], size, total,
                            IntrinsicsOptions(flags=("fix_aspect_ratio",), outlier_floor_px=1e9))
        K = r.camera.K
        print(f"  11 px window without {' and '.join(drop)} (the tilted views that window "
              f"corrupts): fx {K[0, 0]:.3f} ({K[0, 0] - 535.916:+.3f}, sd {r.std_px['fx']:.2f})"
              f"  cx {K[0, 2]:.3f}  cy {K[1, 2]:.3f}  RMS {r.rms_px:.3f} px")
    print("== intrinsics, Pose2Sim lab (4x7 corners, 60 mm) vs Qualisys Calib.qca.txt")
    text = (DATA / "pose2sim-lab" / "Calib.qca.txt").read_text()
    qtm = {m[1]: float(m[2]) / 64 for m in re.finditer(
        r'<camera [^>]*serial="(cam\d+)".*?focalLengthU="([\d.]+)"', text, re.S)}
    board = parse_board("chessboard:4x7:0.06")
    for cam in sorted(qtm):
        r = calibrate_intrinsics(cam, board, images=DATA / "pose2sim-lab" / "intrinsics"
                                 / f"int_{cam}_img", options=IntrinsicsOptions(min_views=4))
        fx = r.camera.K[0, 0]
        print(f"  {cam}: fx {fx:.1f} vs Qualisys {qtm[cam]:.1f} ({(fx / qtm[cam] - 1) * 100:+.2f} "
              f"%)  RMS {r.rms_px:.3f} px  views {len(r.per_view_rms)}/"
              f"{r.found} found of {r.total}")


def caliscope() -> None:
    from limbscope.calib.board_extrinsics import (
        calibrate_board,
        triangulated_board_errors,
        views_to_array,
    )
    from limbscope.calib.boards import detect_board, iter_images, parse_board
    from limbscope.calib.extrinsics import similarity
    from limbscope.core.calibration_formats import read_caliscope
    from limbscope.core.camera import Camera

    root = DATA / "caliscope-4cam"
    print("== board extrinsics, Caliscope 4-camera recording (48 frames, ChArUco 4x5, 54 mm)")
    published = read_caliscope(root / "camera_array.toml")
    board = parse_board("charuco:4x5:0.054:0.0405:DICT_4X4_1000")
    t = time.perf_counter()
    views = [[detect_board(board, img) for _, img in
              iter_images(video=root / f"calibration/extrinsic/cam_{c}.mp4")] for c in range(4)]
    found = [sum(v is not None for v in row) for row in views]
    cams = [Camera(c.name, c.image_size, c.K, c.dist) for c in published]
    res = calibrate_board(cams, published.reference, board, views)
    print(f"  board found per camera {found} (cams 1, 2 see it mirrored); "
          f"{time.perf_counter() - t:.1f} s")
    x = views_to_array([[v if v is not None and len(v.ids) >= 4 else None for v in row]
                        for row in views], board.n_corners)
    ours = np.nanmedian(triangulated_board_errors(res.rig, x))
    theirs = np.nanmedian(triangulated_board_errors(published, x))
    print(f"  triangulated corners reproject: median {ours:.3f} px (Caliscope's cameras on the "
          f"same detections: {theirs:.3f} px)")
    print("  per-camera BA RMS: " + ", ".join(f"{k} {v:.3f}" for k, v in
                                              res.bundle.rms_per_camera.items()))
    A = np.array([c.centre for c in res.rig])
    B = np.array([c.centre for c in published])
    s, R, t3 = similarity(A, B)
    d = np.linalg.norm(s * A @ R.T + t3 - B, axis=1) * 1000
    _, R1, t1 = similarity(A, B, scale=False)
    d1 = np.linalg.norm(A @ R1.T + t1 - B, axis=1) * 1000
    base = np.linalg.norm(B - B[1], axis=1)
    print(f"  camera centres vs camera_array.toml: similarity scale {s:.4f}, residuals "
          f"{np.array2string(d, precision=1)} mm; rigid (no scale) "
          f"{np.array2string(d1, precision=1)} mm; distances to cam_1 "
          f"{np.array2string(base, precision=2)} m")


def _wand_figures(label: str, est, truth, res, seconds: float) -> None:
    from limbscope.calib.extrinsics import similarity
    from limbscope.calib.synthetic import pose_errors, relative_to

    err = pose_errors(est, truth)
    rot = max(v[0] for v in err.values())
    ctr = max(v[1] for v in err.values()) * 1000
    # gauge-free: all centres rigidly aligned (the reference camera's own error shared out)
    A = np.array([c.centre for c in est])
    B = np.array([-R.T @ t for R, t in relative_to(truth, truth.reference)])
    _, Ra, ta = similarity(A, B, scale=False)
    aligned = np.linalg.norm(A @ Ra.T + ta - B, axis=1).max() * 1000
    dist = max(np.linalg.norm(c.centre - truth[truth.reference].centre) for c in truth)
    rms = res.bundle.rms_per_camera
    le = (res.wand_lengths - res.wand_length) * 1000
    print(f"  {label}: max rotation error {rot:.4f} deg, max centre error {ctr:.2f} mm in the "
          f"reference camera's frame, {aligned:.2f} mm after rigid alignment (baselines up to "
          f"{dist:.2f} m), reprojection RMS "
          f"{' '.join(f'{v:.3f}' for v in rms.values())} px, wand length "
          f"{np.mean(res.wand_lengths) * 1000:.2f} mm (RMS error {np.sqrt(np.mean(le ** 2)):.2f}"
          f" mm), {len(res.frames_used)} frame sets, {seconds:.1f} s")


def wand_synthetic() -> None:
    from limbscope.calib.synthetic import ring_rig, wand_observations
    from limbscope.calib.wand import calibrate_wand
    from limbscope.core.camera import Camera

    print("== wand extrinsics, synthetic projections (0.3 px noise, ends shuffled, 250 frames)")
    for n in (3, 4):
        rig = ring_rig(n, seed=n)
        data = wand_observations(rig, frames=250, noise_px=0.3, seed=7)
        t = time.perf_counter()
        res = calibrate_wand([Camera(c.name, c.image_size, c.K, c.dist) for c in rig], "cam0",
                             data.ends, 0.5)
        _wand_figures(f"{n} cameras", res.rig, rig, res, time.perf_counter() - t)


def wand_phantom(frames: int, seeds: list[int], keep: Path | None) -> None:
    from limbscope.calib.wand import calibrate_wand
    from limbscope.calib.workflow import open_session, wand_from_session
    from limbscope.core.calibration import load_calibration
    from limbscope.core.camera import Camera
    from limbscope.viz.phantom_render import make_phantom_session

    print(f"== wand extrinsics, rendered phantom wand sessions ({frames} frames, 640x480, "
          f"noise, MJPG)")
    with tempfile.TemporaryDirectory() as tmp:
        for seed, layout in [(sd, lay) for sd in seeds for lay in ("ring3", "thesis")]:
            t = time.perf_counter()
            session = (keep or Path(tmp)) / f"{layout}-{frames}-s{seed}"
            if not (session / "session.toml").is_file():  # --session-dir: render once
                make_phantom_session(session, "wand", frames, seed=seed, layout=layout)
            render = time.perf_counter() - t
            truth = load_calibration(session / "calibration.toml")
            intr = [Camera(c.name, c.image_size, c.K, c.dist) for c in truth]
            t = time.perf_counter()
            s, rig = open_session(session, truth)
            ends = wand_from_session(s)
            res = calibrate_wand(intr, truth.reference, ends, 0.5)
            _wand_figures(f"{layout} seed {seed} ({len(truth)} cameras, render {render:.0f} s)",
                          res.rig, truth, res, time.perf_counter() - t)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--no-phantom", action="store_true", help="skip the rendered sessions")
    parser.add_argument("--wand-frames", type=int, default=200,
                        help="frames per rendered wand session (default 200)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[1],
                        help="phantom seeds (wand path, noise), one session per seed and layout")
    parser.add_argument("--session-dir", type=Path, default=None,
                        help="keep the rendered sessions here and reuse them on later runs "
                             "(default: a temporary folder, rendered every run)")
    args = parser.parse_args(argv)
    if not DATA.is_dir():
        print(f"shared data folder not found: {DATA}", file=sys.stderr)
        return 2
    intrinsics()
    caliscope()
    wand_synthetic()
    if not args.no_phantom:
        wand_phantom(args.wand_frames, args.seeds, args.session_dir)
    return 0


if __name__ == "__main__":
    sys.exit(main())
