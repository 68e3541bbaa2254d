"""Viewer benchmark: launch to first frame shown, and time per frame change (issue 5).

Targets: first frame <= 3 s for the 250-frame phantom session; a frame
change <= 50 ms.  Prints the figures; asserts nothing.

Usage::

    .venv/bin/python benchmarks/viewer.py [--session DIR] [--frames 250] [--changes 60]
                                          [--exact-results]

Without ``--session`` a 250-frame phantom session is rendered once into
``~/.cache/limbscope-bench/`` (``viz.phantom_render``) and given results:
the engine's (``core.pipeline.process_session``) when that exists, else the
phantom's exact geometry written with ``ResultsWriter`` (the viewer's speed
does not depend on where the numbers came from; which one is printed).

The window needs a display: without ``DISPLAY`` the script re-runs itself
under ``xvfb-run``.  Launch time is measured in a fresh child process from
its start (Python start-up and imports included) to the first frame painted.
A frame change is timed until the window has painted it; while frames change
the 3D view is a half-size preview (``_SceneView``), so the time until its
full-size image follows the last change is printed as well.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

T_START = time.perf_counter()

CACHE = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "limbscope-bench"


def _ensure_session(frames: int, exact: bool) -> tuple[Path, str]:
    root = CACHE / f"phantom-motion-{frames}"
    source_file = root / ".bench-results-source"
    if source_file.is_file() and exact != json.loads(source_file.read_text()).startswith("phantom"):
        source_file.unlink()  # results of the other kind: redo
    if (root / "results" / "summary.json").is_file() and source_file.is_file():
        return root, json.loads(source_file.read_text())
    if not (root / "session.toml").is_file():
        os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
        from limbscope.viz.phantom_render import make_phantom_session

        CACHE.mkdir(parents=True, exist_ok=True)
        t = time.perf_counter()
        make_phantom_session(root, "motion", frames=frames, seed=0, overwrite=True)
        print(f"rendered phantom session {root} in {time.perf_counter() - t:.1f} s")
    shutil.rmtree(root / "results", ignore_errors=True)
    try:
        if exact:
            raise ImportError("exact results asked for")
        from limbscope.core.pipeline import ProcessOptions, process_session

        process_session(root, root / "results", ProcessOptions(workers=2))
        source = "engine (core.pipeline.process_session)"
    except ImportError as exc:
        _exact_results(root, frames)
        source = f"phantom exact geometry via ResultsWriter ({exc})"
    source_file.write_text(json.dumps(source))
    return root, source


def _exact_results(root: Path, frames: int) -> None:
    from limbscope.core.phantom import Anthropometry, arm_geometry, protocol_poses
    from limbscope.core.results import ResultsWriter, frame_result
    from limbscope.core.session import load_session, sync_plan

    session = load_session(root)
    times = sync_plan(session).times
    anthro = Anthropometry()
    with ResultsWriter(root / "results", session_name=root.name, subject=session.subject) as w:
        for k, pose in enumerate(protocol_poses("motion", frames, 0)):
            g = arm_geometry(anthro, pose)
            w.add(frame_result(k, float(times[k]), g.ellipses, anthro.side, thumb_dir=g.radial))


def _child(session: Path, changes: int) -> None:
    """Runs in a fresh process: open the window, time the first frame and frame changes.

    In the order of ``limbscope view`` (``app.commands.view.run``): the session
    and results are loaded first, then the window's libraries are imported.
    """
    import numpy as np
    from limbscope.app.review_model import open_review

    model = open_review(session, warm_videos=True)
    t_open, cpu_open = time.perf_counter() - T_START, time.thread_time()
    from limbscope.app.workstation import Workstation
    from PySide6 import QtWidgets

    t_imports, cpu_imports = time.perf_counter() - T_START, time.thread_time()
    app = QtWidgets.QApplication(["limbscope-bench"])
    win = Workstation(model)
    win.resize(1600, 950)
    win.show()
    t_scene = time.perf_counter() - T_START
    t_videos = None
    while win.frames_shown < 1 or win.views_shown < 1:  # 3D, plots and camera images
        app.processEvents()
        if t_videos is None and win.frames is not None:
            t_videos = time.perf_counter() - T_START  # videos counted and opened
    app.processEvents()  # paint it
    t_first = time.perf_counter() - T_START
    cpu_first = time.process_time()  # CPU seconds of this process from its start
    cpu_main_first = time.thread_time()  # ... of its main (GUI) thread alone
    rng = np.random.default_rng(0)

    def change(row: int, *, views: bool = False) -> tuple[float, float]:
        """Seconds until the frame is shown, and until its camera images are (``views``)."""
        t = time.perf_counter()
        shown, drawn = win.frames_shown, win.views_shown
        model.set_row(row)
        while win.frames_shown == shown:
            app.processEvents()
        app.processEvents()
        t_frame = time.perf_counter() - t
        while views and win.views_shown == drawn:
            app.processEvents()
        return t_frame, time.perf_counter() - t

    n = model.n_rows
    cold = [change(int(r), views=True) for r in rng.integers(0, n, size=min(10, changes))]
    win.wait_prefetched()  # prefetch done: the camera frames are in memory
    c0 = time.process_time()
    steps = [change((model.row + 1) % n)[0] for _ in range(changes)]
    jumps = [change(int(r))[0] for r in rng.integers(0, n, size=changes)]
    cpu_per_change = (time.process_time() - c0) / (2 * changes)
    # while frames change the 3D view shows a reduced-size preview; once they stop it is drawn
    # in full: time from a last change until that full image is shown
    settle = []
    view = win.view3d
    for r in rng.integers(0, n, size=min(10, changes)):
        t0 = time.perf_counter()
        change(int(r))
        full = view.renders
        while view.renders == full:
            app.processEvents()
        app.processEvents()  # paint it
        settle.append(time.perf_counter() - t0)
    out = {
        "imports": t_imports,
        "open": t_open,
        "first": t_first,
        "cold": [c[0] for c in cold],
        "cold_views": [c[1] for c in cold],
        "steps": steps,
        "jumps": jumps,
        "cpu_per_change": cpu_per_change,
        "settle": settle,
        "idle_ms": view.IDLE_MS,
        "preview_scale": view.PREVIEW_SCALE,
        "cpu_first": cpu_first,
        "cpu_main_first": cpu_main_first,
        "cpu_open": cpu_open,
        "cpu_imports": cpu_imports,
        "scene": t_scene,
        "videos": t_videos if t_videos is not None else t_first,
        "rows": n,
        "cameras": len(model.rig),
    }
    print("BENCH " + json.dumps(out), flush=True)
    win.close()


def _ms(xs: list[float]) -> str:
    xs = sorted(xs)
    p95 = xs[min(len(xs) - 1, int(0.95 * len(xs)))]
    return (
        f"median {1000 * statistics.median(xs):6.1f} ms   p95 {1000 * p95:6.1f} ms   "
        f"max {1000 * xs[-1]:6.1f} ms"
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--session", type=Path)
    ap.add_argument("--frames", type=int, default=250)
    ap.add_argument("--changes", type=int, default=60)
    ap.add_argument(
        "--exact-results",
        action="store_true",
        help="results from the phantom's exact geometry instead of the engine "
        "(every joint present: the most to draw)",
    )
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        _child(args.session, args.changes)
        return 0
    if not os.environ.get("DISPLAY"):
        xvfb = shutil.which("xvfb-run")
        if xvfb is None:
            print("no DISPLAY and no xvfb-run: cannot open the window", file=sys.stderr)
            return 2
        return subprocess.call(
            [xvfb, "-a", "-s", "-screen 0 1920x1080x24", sys.executable, *sys.argv]
        )
    if args.session is None:
        session, source = _ensure_session(args.frames, args.exact_results)
    else:
        session, source = args.session, "given"
    env = {k: v for k, v in os.environ.items() if k != "VTK_DEFAULT_OPENGL_WINDOW"}
    t = time.perf_counter()
    res = subprocess.run(
        [
            sys.executable,
            __file__,
            "--child",
            "--session",
            str(session),
            "--changes",
            str(args.changes),
        ],
        capture_output=True,
        text=True,
        env=env,
        check=False,
    )
    wall = time.perf_counter() - t
    line = next((ln for ln in res.stdout.splitlines() if ln.startswith("BENCH ")), None)
    if res.returncode != 0 or line is None:
        print(res.stdout, res.stderr, file=sys.stderr)
        return 1
    r = json.loads(line[6:])
    load = os.getloadavg()[0]
    print(
        f"machine: {os.cpu_count()} CPUs, load average {load:.1f} during the run "
        f"(timings grow with load: other work shares the cores)"
    )
    print(f"session: {session}  ({r['rows']} frames, {r['cameras']} cameras; results: {source})")
    print(
        f"launch -> first frame shown : {r['first']:.2f} s   (target <= 3 s; "
        f"session+results loaded at {r['open']:.2f} s, window imports done at "
        f"{r['imports']:.2f} s; "
        f"child wall incl. exit {wall:.2f} s)"
    )
    print(f"jump before prefetch, shown : {_ms(r['cold'])}   (camera views say 'decoding')")
    print(f"  ... its camera images     : {_ms(r['cold_views'])}   (decoded on a worker thread)")
    print(f"frame step (playback)       : {_ms(r['steps'])}   (target <= 50 ms)")
    print(f"random jump                 : {_ms(r['jumps'])}   (target <= 50 ms)")
    print(
        f"  ... 3D view while frames change: a {r['preview_scale']:.2g}-size preview; in full "
        f"after the last change: {_ms(r['settle'])}   (of it {r['idle_ms']} ms waiting for "
        "more changes)"
    )
    print(
        f"  ... window and 3D scene built at {r['scene']:.2f} s, videos counted and opened and "
        f"the first frame decoded at {r['videos']:.2f} s (worker threads, from {r['open']:.2f} s)"
    )
    print(
        f"CPU time to first frame     : {r['cpu_first']:.2f} s of this process, "
        f"{r['cpu_main_first']:.2f} s of it on the GUI thread (session+results "
        f"{r['cpu_open']:.2f} s, window imports {r['cpu_imports'] - r['cpu_open']:.2f} s; "
        "the rest counts and decodes videos on other threads)"
    )
    print(
        f"CPU time per frame change   : {1000 * r['cpu_per_change']:.1f} ms of this process "
        "(all its threads; load-independent, Xvfb's share not counted)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
