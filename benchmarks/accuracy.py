"""Accuracy of the engine against phantom ground truth, beside the thesis' tables.

Renders phantom sessions for every protocol (thesis Tables 5.3-5.9 static
series and the section 5.1 motion), processes each with ``--method thesis``
and the default method, and prints:

* per table: real value, the thesis' published estimate, our estimates and
  our errors;
* MAE and max absolute error per degree of freedom (static series and the
  whole motion sequence);
* bone lengths (mean, variance, inches, % error) against thesis Table 5.10
  and the phantom's truth;
* coverage (fraction of frame sets with an estimate) per joint on ``motion``.

``--smooth`` also runs the default method with its optional temporal filter
(``limbscope process --smooth``) on ``motion`` and prints it as
``default+smooth``.

Run it for several phantom variants (anthropometry, skin tone, camera
layout)::

    .venv/bin/python benchmarks/accuracy.py --variants default,dark-ring3,tall-lab4 --cache /tmp/acc

The thesis' numbers are quoted from its chapter 5 tables for comparison only;
every "ours" number is computed here.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from limbscope.core.kinematics import angle_error
from limbscope.core.phantom import Anthropometry
from limbscope.core.pipeline import ProcessOptions, process_session
from limbscope.core.results import read_ground_truth, read_results
from limbscope.viz.phantom_render import make_phantom_session

INCH = 0.0254

# Thesis chapter 5: (real, estimated) per table; Tables 5.6-5.8 are the elbow series.
THESIS = {
    "yaw": (
        "shoulder_yaw_deg",
        "Table 5.3",
        [
            (0, 1.863),
            (10, 13.238),
            (20, 20.547),
            (30, 32.899),
            (40, 42.024),
            (50, 53.642),
            (60, 62.309),
        ],
    ),
    "pitch": (
        "shoulder_pitch_deg",
        "Table 5.4",
        [
            (-30, -32.816),
            (-20, -20.254),
            (-10, -11.039),
            (0, -1.667),
            (10, 9.52),
            (20, 18.907),
            (30, 31.051),
        ],
    ),
    "roll": (
        "shoulder_roll_deg",
        "Table 5.5",
        [
            (-10, -12.545),
            (0, 3.897),
            (10, 11.621),
            (20, 18.432),
            (30, 28.026),
            (40, 40.388),
            (50, 52.422),
            (60, 63.001),
            (70, 72.989),
            (80, 85.222),
            (90, 94.31),
        ],
    ),
    "elbow": (
        "elbow_angle_deg",
        "Tables 5.6-5.8",
        [
            (80, 74.639),
            (90, 86.942),
            (100, 104.589),
            (110, 113.869),
            (120, 124.365),
            (130, 134.951),
            (140, 145.325),
            (80, 82.828),
            (90, 92.067),
            (100, 104.762),
            (110, 113.727),
            (120, 124.894),
            (130, 134.551),
            (140, 145.437),
            (80, 76.84),
            (90, 91.648),
            (100, 101.01),
            (110, 110.683),
            (120, 123.191),
            (130, 132.371),
            (140, 144.332),
        ],
    ),
    "wrist": (
        "wrist_roll_deg",
        "Table 5.9",
        [(-30, -28.51), (0, 5.87), (30, 25.44), (60, 53.5), (90, 81.66)],
    ),
}
THESIS_BONES_IN = {"ulna": (11.039, 0.362), "radius": (10.736, 0.210), "humerus": (11.192, 0.1515)}
TARGET_MAX = {
    "shoulder_yaw_deg": 2.0,
    "shoulder_pitch_deg": 2.0,
    "shoulder_roll_deg": 2.5,
    "elbow_angle_deg": 2.5,
    "wrist_roll_deg": 4.0,
}
DOFS = (
    "shoulder_yaw_deg",
    "shoulder_pitch_deg",
    "shoulder_roll_deg",
    "elbow_angle_deg",
    "wrist_roll_deg",
)

VARIANTS = {
    # name: (anthropometry overrides, skin tone, layout)
    "default": ({}, 0.3, "thesis"),
    "dark-ring3": (
        {"humerus": 12.4 * INCH, "radius": 11.0 * INCH, "ulna": 11.9 * INCH, "height": 1.88},
        0.95,
        "ring3",
    ),
    "light-lab4": (
        {
            "humerus": 10.6 * INCH,
            "radius": 9.4 * INCH,
            "ulna": 10.1 * INCH,
            "height": 1.60,
            "shoulder_width": 0.33,
        },
        0.05,
        "lab4",
    ),
}


def _anthro(overrides: dict, tone: float) -> Anthropometry:
    return replace(Anthropometry(), skin_tone=tone, **overrides)


def _session(cache: Path, variant: str, protocol: str, frames: int | None) -> Path:
    overrides, tone, layout = VARIANTS[variant]
    folder = cache / f"{variant}-{protocol}-{frames or 'all'}"
    if not (folder / "session.toml").exists():
        t0 = time.perf_counter()
        make_phantom_session(
            folder,
            protocol=protocol,
            frames=frames,
            seed=1,
            anthro=_anthro(overrides, tone),
            layout=layout,
            overwrite=True,
        )
        print(f"  rendered {folder.name} in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return folder


def _process(session: Path, method: str, workers: int, smooth: bool = False) -> Path:
    out = session.parent / f"{session.name}.results-{method}{'-smooth' if smooth else ''}"
    process_session(session, out, ProcessOptions(method=method, workers=workers,
                                                  smooth_angles=smooth))
    return out


def _fmt(v: float, w: int = 8) -> str:
    return f"{'—':>{w}}" if not math.isfinite(v) else f"{v:{w}.2f}"


def _per_row(values: np.ndarray, hold: int, col: str) -> np.ndarray:
    """Each table row's value over its ``hold`` frames (NaN where none was estimated).

    The median; for wrist roll, known only modulo 180 degrees (its estimates at
    90 split between +90 and -89), the circular mean of the doubled angles.
    """
    rows = values.reshape(-1, hold)
    out = np.full(rows.shape[0], math.nan)
    for i, r in enumerate(rows):
        ok = r[np.isfinite(r)]
        if not ok.size:
            continue
        if col == "wrist_roll_deg":
            t = np.radians(2.0 * ok)
            m = math.degrees(math.atan2(np.sin(t).mean(), np.cos(t).mean())) / 2.0
            out[i] = m if m > -90.0 else m + 180.0
        else:
            out[i] = float(np.median(ok))
    return out


def static_table(
    cache: Path, variant: str, protocol: str, workers: int, summary: dict, hold: int = 1
) -> None:
    col, name, rows = THESIS[protocol]
    session = _session(cache, variant, protocol, None if hold == 1 else hold)
    truth = read_ground_truth(session / "ground_truth.csv")
    real = truth.columns[col][::hold]
    res = {
        m: _per_row(read_results(_process(session, m, workers)).columns[col], hold, col)
        for m in ("thesis", "default")
    }
    if hold > 1:
        print(f"\n(each row: the median of {hold} frames of the held pose)")
    print(f"\n{name} — {col} [{variant}]")
    print(f"{'real':>8} {'thesis':>8} {'ours-T':>8} {'err-T':>8} {'ours':>8} {'err':>8}")
    for i, r in enumerate(real):
        published = rows[i][1] if i < len(rows) else math.nan
        eT = angle_error(col, res["thesis"][i : i + 1], real[i : i + 1])[0]
        eD = angle_error(col, res["default"][i : i + 1], real[i : i + 1])[0]
        print(
            f"{_fmt(r)} {_fmt(published)} {_fmt(res['thesis'][i])} {_fmt(eT)} "
            f"{_fmt(res['default'][i])} {_fmt(eD)}"
        )
    for m in ("thesis", "default"):
        e = np.abs(angle_error(col, res[m], real))
        summary.setdefault((variant, m), {})[col] = e


def motion_report(
    cache: Path, variant: str, frames: int | None, workers: int, summary: dict,
    smooth: bool = False,
) -> None:
    session = _session(cache, variant, "motion", frames)
    truth = read_ground_truth(session / "ground_truth.csv")
    print(f"\nmotion (thesis 5.1) [{variant}], {len(truth.frames)} frame sets")
    runs = [("thesis", False), ("default", False)] + ([("default", True)] if smooth else [])
    for method, smoothed in runs:
        m = "default+smooth" if smoothed else method
        r = read_results(_process(session, method, workers, smoothed))
        cov = r.summary["coverage"]
        print(f"  {m:14s} coverage " + "  ".join(f"{j} {100 * cov[j]:5.1f}%" for j in cov))
        for col in DOFS:
            e = np.abs(angle_error(col, r.columns[col], truth.columns[col]))
            ok = np.isfinite(e)
            n_def = np.isfinite(truth.columns[col]).sum()
            print(
                f"    {col:20s} MAE {_fmt(np.nanmean(e) if ok.any() else math.nan)}  "
                f"max {_fmt(np.nanmax(e) if ok.any() else math.nan)}  "
                f"estimated {ok.sum()}/{n_def} defined frames"
            )
        print(
            f"    {'bone':8s} {'mean in':>8} {'var in²':>8} {'truth in':>8} {'% err':>7} "
            f"{'thesis in':>9}"
        )
        for bone in ("humerus", "radius", "ulna"):
            est = r.columns[f"{bone}_len_m"] / INCH
            tru = truth.columns[f"{bone}_len_m"] / INCH
            ok = np.isfinite(est) & np.isfinite(tru)
            mean = float(np.mean(est[ok])) if ok.any() else math.nan
            var = float(np.var(est[ok])) if ok.any() else math.nan
            tmean = float(np.mean(tru[ok])) if ok.any() else math.nan
            pct = 100 * abs(mean - tmean) / tmean if ok.any() else math.nan
            print(
                f"    {bone:8s} {_fmt(mean)} {_fmt(var)} {_fmt(tmean)} {_fmt(pct, 7)} "
                f"{THESIS_BONES_IN[bone][0]:9.3f}"
            )
            summary.setdefault((variant, m), {})[f"{bone}_mean_err_in"] = abs(mean - tmean)
        summary.setdefault((variant, m), {})["coverage"] = cov


def print_summary(summary: dict) -> None:
    print("\nSummary: max |error| per DoF on the static series (target in brackets)")
    header = f"{'variant':12s} {'method':14s} " + " ".join(
        f"{c.split('_deg')[0]:>15s}" for c in DOFS
    )
    print(header)
    for (variant, m), d in summary.items():
        cells = []
        for c in DOFS:
            e = d.get(c)
            cells.append(
                f"{_fmt(np.nanmax(e) if e is not None and np.isfinite(e).any() else math.nan, 7)}"
                f" [{TARGET_MAX[c]:.1f}]"
            )
        print(f"{variant:12s} {m:14s} " + " ".join(f"{x:>15s}" for x in cells))
    print("\nMAE per DoF on the static series")
    for (variant, m), d in summary.items():
        cells = [
            _fmt(np.nanmean(d[c]) if c in d and np.isfinite(d[c]).any() else math.nan, 7)
            for c in DOFS
        ]
        print(f"{variant:12s} {m:14s} " + " ".join(f"{x:>15s}" for x in cells))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cache", type=Path, default=Path("/tmp/limbscope-accuracy"))
    ap.add_argument("--variants", default="default", help=f"comma list of {', '.join(VARIANTS)}")
    ap.add_argument("--protocols", default="yaw,pitch,roll,elbow,wrist,motion")
    ap.add_argument("--motion-frames", type=int, default=None, help="motion length (default 250)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--smooth", action="store_true",
                    help="also run the default method with --smooth on motion")
    ap.add_argument(
        "--hold", type=int, default=1,
        help="frames per static table row (a held pose; each row reports their median); "
        "1 = one frame per row, as the thesis' photographs",
    )
    args = ap.parse_args(argv)
    if args.hold < 1:
        ap.error(f"--hold must be >= 1, got {args.hold}")
    args.cache.mkdir(parents=True, exist_ok=True)
    summary: dict = {}
    for variant in args.variants.split(","):
        for protocol in args.protocols.split(","):
            if protocol == "motion":
                motion_report(args.cache, variant, args.motion_frames, args.workers, summary,
                              args.smooth)
            else:
                static_table(args.cache, variant, protocol, args.workers, summary, args.hold)
    print_summary(summary)
    return 0


if __name__ == "__main__":
    sys.exit(main())
