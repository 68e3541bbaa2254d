"""``limbscope view SESSION [--results DIR] [--frame N] [--screenshot PNG]`` (FORMATS.md 5).

Opens the review workstation (Qt, the optional ``gui`` extra).  With
``--screenshot`` it renders that frame's whole window off screen into a PNG
and exits, needing neither Qt nor a display.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from limbscope.core.errors import LimbscopeError

NAME = "view"
HELP = "open the review workstation; --screenshot renders one frame's window to a PNG and exits"

log = logging.getLogger(__name__)


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, got {text!r}") from None
    if not (320 <= w <= 8000 and 240 <= h <= 8000):
        raise argparse.ArgumentTypeError(f"size {w}x{h} outside 320x240 .. 8000x8000")
    return w, h


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``view`` options."""
    parser.add_argument("session", type=Path, metavar="SESSION", help="session folder")
    parser.add_argument(
        "--results", type=Path, metavar="DIR", help="results folder (default SESSION/results)"
    )
    parser.add_argument(
        "--calibration",
        type=Path,
        metavar="FILE",
        help="calibration to use instead of the session's",
    )
    parser.add_argument(
        "--frame",
        type=int,
        metavar="N",
        default=None,
        help="frame-set index to show first (default: the first)",
    )
    parser.add_argument(
        "--screenshot",
        type=Path,
        metavar="PNG",
        help="render the window for --frame off screen into PNG and exit",
    )
    parser.add_argument(
        "--size",
        type=_size,
        default=(1600, 900),
        metavar="WxH",
        help="screenshot size in pixels (default 1600x900)",
    )
    parser.add_argument(
        "--engine-2d",
        action="store_true",
        help="with --screenshot: overlay the engine's 2D stage (silhouette contour, medial line, "
        "contour points) re-run on that frame",
    )


def run(args: argparse.Namespace) -> int:
    """Open the window, or write the screenshot."""
    from limbscope.app.review_model import open_review

    if args.screenshot is not None and args.screenshot.suffix.lower() != ".png":
        raise LimbscopeError("--screenshot must name a .png file", args.screenshot)
    if args.screenshot is not None and not args.screenshot.parent.is_dir():
        raise LimbscopeError("--screenshot folder does not exist", args.screenshot.parent)
    # the window needs every video's frame count: counting starts now, beside the Qt imports
    model = open_review(
        args.session, args.results, args.calibration, warm_videos=args.screenshot is None
    )
    if args.frame is not None:
        try:
            model.jump_to_frame(args.frame)
        except LimbscopeError:
            lo, hi = int(model.data.frames[0]), int(model.data.frames[-1])
            raise LimbscopeError(
                f"--frame {args.frame} is not in the results (frames {lo}..{hi})", model.results_dir
            ) from None
    if args.screenshot is not None:
        from limbscope.app.snapshot import engine_observations, window_screenshot
        from limbscope.viz.screenshot import write_png

        observe = (lambda k, _images: engine_observations(model, k)) if args.engine_2d else None
        image = window_screenshot(model, size=args.size, observe=observe)
        write_png(args.screenshot, image)
        print(f"wrote {args.screenshot} ({image.shape[1]}x{image.shape[0]}, frame {model.frame})")
        return 0
    from limbscope.app.workstation import run_workstation

    return run_workstation(model)
