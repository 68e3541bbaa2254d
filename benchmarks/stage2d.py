"""Per-stage time of the per-camera 2D stage (``ViewTracker.process``) on one camera stream.

Decodes one camera's frames of a phantom session into memory first (video
decoding is not part of the 2D stage), then runs a fresh
:class:`limbscope.core.joints2d.ViewTracker` over them ``--repeat`` times and
prints, for the fastest repeat, the mean milliseconds per image of each stage
and the images per second of the whole stage:

* foreground -- :meth:`BackgroundModel.foreground`
* person box -- the rest of ``segment_view`` (bounding box of the opened foreground)
* skin       -- :func:`segment.skin_mask`
* clean-up   -- :func:`segment.clean_mask`
* head       -- :func:`segment.remove_head`
* isolation  -- :func:`segment.isolate_arm`
* medial     -- :func:`medial.medial_line`
* contour    -- :func:`medial.contour_of`
* joints     -- everything else of ``process`` (joint location, state update)

The stages are timed by wrapping the module functions (a few microseconds of
overhead per call) with the process's CPU clock (``time.process_time``: all of
its threads, OpenCV's included; less disturbed than wall time by other work on a
shared machine); the ms/image and images/s lines come from a separate,
unwrapped pass, in CPU and wall time.
Target context: >= 30 frame sets/s of 4 cameras on 2 cores is 120 images/s,
60 per core, i.e. at most 16.7 ms per image per core if nothing else ran; video
decoding and the 3D stage share those cores, so the 2D stage needs far less.

    .venv/bin/python benchmarks/stage2d.py [--session FOLDER] [--camera cam0]
        [--frames 60] [--repeat 3] [--threads N]

Without ``--session`` a 60-frame phantom ``motion`` session is rendered once
into ``--cache`` (needs VTK).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections import defaultdict
from pathlib import Path

import cv2

STAGES = (
    "foreground",
    "person box",
    "skin",
    "clean-up",
    "head",
    "isolation",
    "medial",
    "contour",
    "joints",
)


def _session(args: argparse.Namespace) -> Path:
    if args.session is not None:
        return args.session
    folder = args.cache / f"motion-{args.frames}"
    if not (folder / "session.toml").exists():
        args.cache.mkdir(parents=True, exist_ok=True)
        os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
        from limbscope.viz.phantom_render import make_phantom_session

        make_phantom_session(folder, protocol="motion", frames=args.frames, seed=2, overwrite=True)
    return folder


def _wrap(owner: object, name: str, key: str, acc: dict[str, float]) -> None:
    fn = getattr(owner, name)

    def timed(*a, **kw):
        t0 = time.process_time()
        try:
            return fn(*a, **kw)
        finally:
            acc[key] += time.process_time() - t0

    setattr(owner, name, timed)


def _instrument(acc: dict[str, float]) -> None:
    from limbscope.core import joints2d, segment

    _wrap(segment.BackgroundModel, "foreground", "foreground", acc)
    _wrap(segment, "skin_mask", "skin", acc)
    _wrap(segment, "clean_mask", "clean-up", acc)
    _wrap(segment, "remove_head", "head", acc)
    _wrap(segment, "isolate_arm", "isolation", acc)
    _wrap(joints2d, "segment_view", "segment", acc)
    _wrap(joints2d, "medial_line", "medial", acc)
    _wrap(joints2d, "contour_of", "contour", acc)


def _run(session, camera, background, frames) -> tuple[float, float]:
    """(CPU seconds, wall seconds) of one fresh tracker over ``frames``."""
    from limbscope.core.joints2d import ViewTracker
    from limbscope.core.params import EngineParams

    tracker = ViewTracker(
        camera, EngineParams(), side=session.subject.side, camera_model=session.rig[camera]
    )
    tracker.learn_background(background)
    c0, t0 = time.process_time(), time.perf_counter()
    for k, image in frames:
        tracker.process(k, image)
    return time.process_time() - c0, time.perf_counter() - t0


def main() -> None:
    """Run the benchmark and print its figures."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--session", type=Path, default=None)
    ap.add_argument("--cache", type=Path, default=Path("/tmp/limbscope-stage2d"))
    ap.add_argument("--frames", type=int, default=60, help="frames to render without --session")
    ap.add_argument("--camera", default=None, help="camera name (default: the first)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--threads", type=int, default=None, help="cv2.setNumThreads before the run")
    args = ap.parse_args()
    if args.threads is not None:
        cv2.setNumThreads(args.threads)
    from limbscope.core.session import (
        iter_background_frames,
        iter_camera_frames,
        load_session,
        sync_plan,
    )

    session = load_session(_session(args))
    plan = sync_plan(session)
    camera = args.camera or session.rig.names[0]
    background = list(iter_background_frames(session, camera, plan))
    frames = [(k, im) for k, im in iter_camera_frames(session, camera, plan) if im is not None]
    if not frames:
        sys.exit(f"{camera}: no images")
    n = len(frames)
    runs = [_run(session, camera, background, frames) for _ in range(args.repeat)]
    cpu, wall = min(r[0] for r in runs), min(r[1] for r in runs)
    acc: dict[str, float] = defaultdict(float)
    _instrument(acc)
    best: dict[str, float] | None = None
    for _ in range(args.repeat):
        acc.clear()
        total = _run(session, camera, background, frames)[0]
        stages = dict(acc)
        stages["person box"] = stages.get("segment", 0.0) - sum(
            stages.get(s, 0.0) for s in ("foreground", "skin", "clean-up", "head", "isolation")
        )
        stages["joints"] = total - stages.get("segment", 0.0) - stages["medial"] - stages["contour"]
        stages["total"] = total
        if best is None or total < best["total"]:
            best = stages
    h, w = frames[0][1].shape[:2]
    print(
        f"2D stage, camera {camera} of {session.root}: {n} images {w}x{h}, "
        f"best of {args.repeat}, cv2 threads {cv2.getNumThreads()}"
    )
    for s in STAGES:
        print(f"  {s:<11} {1000 * best.get(s, 0.0) / n:6.2f} ms/image")
    print(f"  {'total':<11} {1000 * best['total'] / n:6.2f} ms/image (instrumented, CPU)")
    print(
        f"unwrapped: {1000 * cpu / n:.2f} ms/image CPU ({n / cpu:.1f} images/s per core), "
        f"{1000 * wall / n:.2f} ms/image wall ({n / wall:.1f} images/s)"
    )


if __name__ == "__main__":
    main()
