"""``limbscope calibrate``: intrinsics, extrinsics (LED wand or board) and checks (FORMATS.md 5)."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from limbscope.core.errors import CalibrationError

NAME = "calibrate"
HELP = "calibrate cameras: intrinsics from a board, extrinsics from an LED wand or a board, checks"

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``intrinsics``, ``extrinsics`` and ``check`` sub-commands."""
    sub = parser.add_subparsers(dest="calibrate_command", metavar="STEP")
    sub.required = True

    p = sub.add_parser("intrinsics", help="K and dist of one camera from board images or a video",
                       description="Adds or replaces one camera's K and dist in FILE "
                                   "(an intrinsics-only calibration file, FORMATS.md section 2).")
    p.add_argument("--camera", required=True, help="camera name, e.g. cam0")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--images", type=Path, help="folder of board images")
    src.add_argument("--video", type=Path, help="video of the board")
    p.add_argument("--board", required=True,
                   help="chessboard:COLSxROWS:SQUARE_M (inner corners) or "
                        "charuco:COLSxROWS:SQUARE_M:MARKER_M:DICT (squares)")
    p.add_argument("--out", required=True, type=Path, help="calibration file to create or update")
    p.add_argument("--every", type=int, default=1, help="use every N-th image or frame")
    p.add_argument("--fix-aspect-ratio", action="store_true",
                   help="fx = fy (CALIB_FIX_ASPECT_RATIO)")
    p.add_argument("--zero-tangent", action="store_true", help="p1 = p2 = 0")
    p.add_argument("--fix-k3", action="store_true", help="k3 = 0 (few views, or mild lenses)")
    p.add_argument("--subpix-window", type=int, default=None,
                   help="cornerSubPix half-window in px (default adapts to the square size)")
    p.add_argument("--min-views", type=int, default=5, help="fewest usable views (default 5)")
    p.set_defaults(_step=_intrinsics)

    p = sub.add_parser("extrinsics", help="camera poses from an LED-wand or board session",
                       description="WAND_SESSION is a session folder (FORMATS.md section 1) "
                                   "recording the wand (or a board, with --board); its own "
                                   "calibration, if any, is ignored.")
    p.add_argument("session", type=Path, metavar="WAND_SESSION")
    p.add_argument("--intrinsics", required=True, type=Path, help="file with each camera's K, dist")
    how = p.add_mutually_exclusive_group(required=True)
    how.add_argument("--wand-length", type=float, help="distance between the wand's LEDs, metres")
    how.add_argument("--board", help="board spec (as for intrinsics): board-based extrinsics")
    p.add_argument("--out", required=True, type=Path, help="complete calibration to write")
    p.add_argument("--reference",
                   help="reference camera, placed at the origin (default: the intrinsics "
                        "file's reference_camera, else the session's first camera)")
    p.add_argument("--refine-intrinsics", action="store_true",
                   help="let the bundle adjustment refine focal lengths and principal points")
    p.add_argument("--floor-points", type=Path,
                   help="lab frame from floor points: a TOML file of [[point]] tables "
                        "'camera = [x, y]' (origin, a point ahead, a third floor point)")
    p.add_argument("--floor-wand-frames", default=None,
                   help="lab frame from the wand laid on the floor: FRAME_A,FRAME_B (two "
                        "frame sets with the wand on the floor, the second along +y)")
    p.add_argument("--floor-board-frame", type=int, default=None,
                   help="with --board: lab frame from the board lying flat on the floor, printed "
                        "side up, in this frame set (corner 0 = origin, its columns = +y)")
    p.add_argument("--every", type=int, default=1, help="use every N-th frame set")
    p.set_defaults(_step=_extrinsics)

    p = sub.add_parser("check", help="draw and measure how well a calibration fits a session")
    p.add_argument("calibration", type=Path, metavar="CALIBRATION")
    p.add_argument("--session", required=True, type=Path, help="wand or board session folder")
    p.add_argument("--board", help="board spec, when the session shows a board instead of a wand")
    p.add_argument("--out", type=Path, default=None,
                   help="folder for the PNGs (default: ./calib-check)")
    p.add_argument("--max-rms-px", type=float, default=1.0, help="flag cameras worse than this")
    p.add_argument("--every", type=int, default=1, help="use every N-th frame set")
    p.add_argument("--strict", action="store_true",
                   help="treat a flagged camera as bad input: exit with status 2 and a "
                        "one-line error naming the calibration file and the flagged cameras "
                        "(for scripts; without it a flag is a warning and the status is 0)")
    p.set_defaults(_step=_check)


def run(args: argparse.Namespace) -> int:
    """Dispatch to the chosen step."""
    return int(args._step(args))


# ----------------------------------------------------------------------------- intrinsics
def _intrinsics(args: argparse.Namespace) -> int:
    from limbscope.calib.boards import parse_board
    from limbscope.calib.intrinsics import IntrinsicsOptions, calibrate_intrinsics
    from limbscope.calib.io import merge_intrinsics

    board = parse_board(args.board)
    flags = tuple(name for name, on in (("fix_aspect_ratio", args.fix_aspect_ratio),
                                        ("zero_tangent", args.zero_tangent),
                                        ("fix_k3", args.fix_k3)) if on)
    if args.every < 1:
        raise CalibrationError(f"--every must be >= 1, got {args.every}")
    _check_out_folder(args.out)
    options = IntrinsicsOptions(flags=flags, min_views=args.min_views)
    result = calibrate_intrinsics(args.camera, board, images=args.images, video=args.video,
                                  options=options, every=args.every,
                                  subpix_window=args.subpix_window)
    replaced = merge_intrinsics(args.out, result.camera)
    print(result.summary())
    print(f"{'replaced' if replaced else 'added'} camera {args.camera} in {args.out}")
    return 0


# ----------------------------------------------------------------------------- extrinsics
def _extrinsics(args: argparse.Namespace) -> int:
    from limbscope.calib.boards import parse_board
    from limbscope.calib.workflow import extrinsics_from_session
    from limbscope.core.calibration import write_calibration

    if args.every < 1:
        raise CalibrationError(f"--every must be >= 1, got {args.every}")
    _check_out_folder(args.out)
    floor_wand = None
    if args.floor_wand_frames is not None:
        try:
            a, b = (int(v) for v in args.floor_wand_frames.split(","))
        except ValueError:
            raise CalibrationError(f"--floor-wand-frames must be A,B (two frame-set numbers), "
                                   f"got {args.floor_wand_frames!r}") from None
        floor_wand = (a, b)
    run = extrinsics_from_session(
        args.session, args.intrinsics, wand_length=args.wand_length,
        board=None if args.board is None else parse_board(args.board),
        reference=args.reference, refine_intrinsics=args.refine_intrinsics, every=args.every,
        floor_points=args.floor_points, floor_wand_frames=floor_wand,
        floor_board_frame=args.floor_board_frame)
    write_calibration(run.rig, args.out)
    print(run.report)
    lab = args.floor_points or floor_wand or args.floor_board_frame is not None
    frame = "lab frame" if lab else \
        f"reference camera {run.rig.reference} at the origin"
    print(f"wrote {args.out} ({len(run.rig)} cameras, {frame})")
    return 0


def _check_out_folder(path: Path) -> None:
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise CalibrationError("folder of --out does not exist", parent)


# ----------------------------------------------------------------------------- check
def _check(args: argparse.Namespace) -> int:
    import sys

    from limbscope.calib.boards import parse_board
    from limbscope.calib.workflow import check_session

    report = check_session(args.calibration, args.session,
                           board=None if args.board is None else parse_board(args.board),
                           out_dir=args.out or Path("calib-check"), max_rms_px=args.max_rms_px,
                           every=args.every)
    print(report.text())
    if not report.ok:
        bad = ", ".join(f"{c.name} ({c.rms_px:.2f} px)" for c in report.cameras if c.flagged)
        if args.strict:  # FORMATS.md section 5: bad input -> exit 2, one line naming the file
            raise CalibrationError(f"fails the {args.max_rms_px:g} px check: {bad} reproject "
                                   f"worse; recalibrate", args.calibration)
        print(f"limbscope calibrate check: WARNING: {args.calibration}: fails the "
              f"{args.max_rms_px:g} px check: {bad}", file=sys.stderr)
    return 0
