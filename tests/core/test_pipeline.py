"""End to end: a phantom session through ``process_session`` against its ground truth.

The session is the thesis motion sequence compressed into 40 frame sets
(large jumps between frames, so temporal tracking helps less than on real
15 fps video) at the thesis' 640 x 480, four-camera rig.  Tolerances come from
``benchmarks/accuracy.py`` and this very session: on it the default method
measured shoulder yaw / pitch and elbow-angle MAE 1.7-1.9 degrees, coverage
60-88 % per joint.  The bounds below are about twice that (and inside a
goniometer's 5-10 degrees), so they catch a real regression but not the
frame-to-frame jitter of a changed 2D threshold.
"""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from limbscope.app.cli import main
from limbscope.core.kinematics import angle_error
from limbscope.core.pipeline import ProcessOptions, process_session
from limbscope.core.results import KINEMATICS_COLUMNS, read_ground_truth, read_results

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def motion(phantom_session):
    return phantom_session("motion", frames=40, scale=1.0, background_frames=3)


@pytest.fixture(scope="module")
def processed(motion, tmp_path_factory):
    out = tmp_path_factory.mktemp("results") / "default"
    process_session(motion, out, ProcessOptions(workers=2))
    return out


def _mae(est: np.ndarray, truth: np.ndarray) -> tuple[float, int]:
    err = np.abs(est - truth)
    ok = np.isfinite(err)
    return (float(np.mean(err[ok])) if ok.any() else np.inf), int(ok.sum())


def test_results_follow_the_format(processed, motion):
    res = read_results(processed)
    truth = read_ground_truth(motion / "ground_truth.csv")
    assert list(res.frames) == list(truth.frames)
    with open(processed / "kinematics.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    assert tuple(rows[0][: len(KINEMATICS_COLUMNS)]) == KINEMATICS_COLUMNS
    cells = [c for r in rows[1:] for c in r]
    assert not any(c.lower() in ("nan", "inf", "-inf") for c in cells)  # gaps are empty cells
    summary = json.loads((processed / "summary.json").read_text())
    assert summary["format"] == "limbscope-results/1"
    assert summary["method"] == "default"
    assert set(summary["coverage"]) == {"shoulder", "elbow", "wrist"}


def test_default_method_accuracy_on_the_phantom(processed, motion):
    res = read_results(processed)
    truth = read_ground_truth(motion / "ground_truth.csv")
    for joint, cov in res.summary["coverage"].items():
        assert cov >= 0.5, f"{joint} coverage {cov:.2f}"
    for col in ("shoulder_yaw_deg", "shoulder_pitch_deg", "elbow_angle_deg"):
        mae, n = _mae(res.columns[col], truth.columns[col])
        assert n >= 15, f"{col}: only {n} frames estimated"
        assert mae <= 4.0, f"{col}: MAE {mae:.2f} deg"
    # the estimated joint centres lie on the arm: median within 5 cm of the truth
    # (measured 9-25 mm; the shoulder and elbow sit along the limb by a few cm)
    for joint in ("shoulder", "elbow", "wrist"):
        est = np.column_stack([res.columns[f"{joint}_{a}"] for a in "xyz"])
        tru = np.column_stack([truth.columns[f"{joint}_{a}"] for a in "xyz"])
        d = np.linalg.norm(est - tru, axis=1)
        assert np.nanmedian(d) <= 0.05, f"{joint} median centre error {np.nanmedian(d):.3f} m"
    roll = res.columns["wrist_roll_deg"]
    # wrist roll with the palm's breadth axis (core.hand): MAE measured 12.8 deg over 22
    # frames here (10.2 on the 250-frame benchmark); the wrist section's own axis gave 19.5
    err = np.abs(angle_error("wrist_roll_deg", roll, truth.columns["wrist_roll_deg"]))
    assert np.isfinite(err).sum() >= 15 and np.nanmean(err) <= 16.0, np.nanmean(err)
    assert np.all((roll[np.isfinite(roll)] > -90) & (roll[np.isfinite(roll)] <= 90))


def test_worker_layout_does_not_change_results(motion, processed, tmp_path):
    serial = process_session(motion, tmp_path / "serial", ProcessOptions(workers=1))
    for name in ("kinematics.csv", "ellipses.csv", "bone_ends.csv"):
        assert (serial / name).read_bytes() == (processed / name).read_bytes(), name


def test_thesis_method_runs_and_is_labelled(motion, tmp_path):
    out = process_session(motion, tmp_path / "thesis", ProcessOptions(method="thesis", workers=2,
                                                                      stop=10))
    res = read_results(out)
    assert res.summary["method"] == "thesis"
    assert len(res.frames) == 10


def test_process_cli_bad_input(tmp_path, capsys):
    assert main(["process", str(tmp_path / "missing"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "missing" in err


def test_process_cli_writes_results(motion, tmp_path, capsys):
    out = tmp_path / "cli"
    assert main(["process", str(motion), "--out", str(out), "--quiet", "--stop", "5",
                 "--workers", "1"]) == 0
    assert (out / "summary.json").exists()
    assert "coverage" in capsys.readouterr().out
