"""Engine throughput and memory on the 250-frame four-camera ``motion`` session.

Prints frame sets per second, peak memory (the parent process and the
largest worker, from ``getrusage``) and CPU time per frame set (the parent,
which runs the 3D stage, and all workers, which run the 2D stage: on a
shared machine the CPU times say more than the wall time) for
``limbscope process`` with the given workers and the load average, and
— with ``--long`` — the same for a 2500-frame session made by repeating
the 250-frame videos ten times, so that memory flatness in session
length is measured rather than assumed.  Targets: >= 30 frame sets/s on this
2-core machine, <= 1 GB peak, the same memory for 2500 frames.

    .venv/bin/python benchmarks/speed.py --cache /tmp/limbscope-speed [--long] [--reps N]

Each measurement runs ``process`` in a fresh subprocess so peak memory
belongs to that run alone.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import cv2

CHILD = r"""
import json, resource, sys, time
from limbscope.core.pipeline import ProcessOptions, process_session
from limbscope.core.session import load_session
session = load_session(sys.argv[1])
def cpu(who):
    u = resource.getrusage(who)
    return u.ru_utime + u.ru_stime
c0, k0 = cpu(resource.RUSAGE_SELF), cpu(resource.RUSAGE_CHILDREN)
t0 = time.perf_counter()
process_session(session, sys.argv[2], ProcessOptions(workers=int(sys.argv[3]), method=sys.argv[4]))
wall = time.perf_counter() - t0
me = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
print(json.dumps({"wall_s": wall, "parent_mb": me, "worker_mb": kids,
                  "parent_cpu_s": cpu(resource.RUSAGE_SELF) - c0,
                  "worker_cpu_s": cpu(resource.RUSAGE_CHILDREN) - k0}))
"""


def _motion(cache: Path, frames: int) -> Path:
    from limbscope.viz.phantom_render import make_phantom_session

    folder = cache / f"motion-{frames}"
    if not (folder / "session.toml").exists():
        t0 = time.perf_counter()
        make_phantom_session(folder, protocol="motion", frames=frames, seed=2, overwrite=True)
        print(f"rendered {folder} in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return folder


def _repeat(session: Path, times: int) -> Path:
    """A copy of ``session`` whose videos repeat their subject frames ``times`` times."""
    manifest = tomllib.loads((session / "session.toml").read_text())
    out = session.parent / f"{session.name}-x{times}"
    if (out / "session.toml").exists():
        return out
    out.mkdir(exist_ok=True)
    bg = int(manifest["acquisition"].get("background_frames", 0))
    text = (session / "session.toml").read_text()
    for cam in manifest["camera"]:
        src = session / cam["source"]
        cap = cv2.VideoCapture(str(src))
        frames = []
        while True:
            ok, img = cap.read()
            if not ok:
                break
            frames.append(cv2.imencode(".jpg", img)[1])
        cap.release()
        h, w = cv2.imdecode(frames[0], cv2.IMREAD_COLOR).shape[:2]
        writer = cv2.VideoWriter(
            str(out / cam["source"]),
            cv2.VideoWriter_fourcc(*"MJPG"),
            float(manifest["acquisition"]["fps"]),
            (w, h),
        )
        sequence = frames[:bg] + frames[bg:] * times
        for buf in sequence:
            writer.write(cv2.imdecode(buf, cv2.IMREAD_COLOR))
        writer.release()
    (out / "calibration.toml").write_text((session / "calibration.toml").read_text())
    (out / "session.toml").write_text(text)
    return out


def measure(session: Path, workers: int, method: str) -> dict:
    out = session.parent / f"{session.name}.speed-results-{method}"
    result = subprocess.run(
        [sys.executable, "-c", CHILD, str(session), str(out), str(workers), method],
        capture_output=True,
        text=True,
        check=True,
    )
    stats = json.loads(result.stdout.strip().splitlines()[-1])
    stats["frame_sets"] = json.loads((out / "summary.json").read_text())["frames"]
    return stats


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cache", type=Path, default=Path("/tmp/limbscope-speed"))
    ap.add_argument("--frames", type=int, default=250)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--method", default="default", choices=("default", "thesis"))
    ap.add_argument("--long", action="store_true", help="also a 10x longer session (memory)")
    ap.add_argument("--reps", type=int, default=1,
                    help="runs per session; with more than one, also the least CPU time per "
                         "set of each stage (on a shared machine the least is the least disturbed)")
    args = ap.parse_args(argv)
    args.cache.mkdir(parents=True, exist_ok=True)
    sessions = [_motion(args.cache, args.frames)]
    if args.long:
        sessions.append(_repeat(sessions[0], 10))
    print(
        f"{'session':24s} {'frame sets':>10s} {'wall s':>8s} {'sets/s':>8s} "
        f"{'parent MB':>10s} {'worker MB':>10s} {'parent ms/set':>14s} {'workers ms/set':>15s}"
    )
    for s in sessions:
        runs = []
        for _ in range(max(1, args.reps)):
            load = os.getloadavg()[0]
            m = measure(s, args.workers, args.method)
            n = m["frame_sets"]
            runs.append(m)
            print(
                f"{s.name:24s} {n:10d} {m['wall_s']:8.1f} "
                f"{n / m['wall_s']:8.1f} {m['parent_mb']:10.0f} {m['worker_mb']:10.0f} "
                f"{1000 * m['parent_cpu_s'] / n:14.1f} {1000 * m['worker_cpu_s'] / n:15.1f}"
                f"   (load {load:.1f} -> {os.getloadavg()[0]:.1f})"
            )
        if len(runs) > 1:
            n = runs[0]["frame_sets"]
            wall = min(m["wall_s"] for m in runs)
            print(
                f"{'  least of ' + str(len(runs)):24s} {n:10d} {wall:8.1f} {n / wall:8.1f} "
                f"{max(m['parent_mb'] for m in runs):10.0f} "
                f"{max(m['worker_mb'] for m in runs):10.0f} "
                f"{1000 * min(m['parent_cpu_s'] for m in runs) / n:14.1f} "
                f"{1000 * min(m['worker_cpu_s'] for m in runs) / n:15.1f}"
                f"   (memory: the most)"
            )
    print(f"(workers={args.workers}, method={args.method}; targets: >= 30 sets/s, <= 1024 MB; "
          f"CPU ms per frame set: the parent runs the 3D stage, the workers the 2D stage; "
          f"{os.cpu_count()} cores)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
