"""Results files (FORMATS.md 3) and ground truth (section 4): round trip, gaps, atomicity."""

from __future__ import annotations

import json
import math
import os
import stat

import numpy as np
import pytest
from limbscope.core.anatomy import BONE_END_NAMES, JOINTS, JointEllipse
from limbscope.core.errors import ResultsError
from limbscope.core.kinematics import ANGLE_COLUMNS
from limbscope.core.results import (
    BONE_END_COLUMNS,
    ELLIPSE_COLUMNS,
    GROUND_TRUTH_COLUMNS,
    KINEMATICS_COLUMNS,
    RESULT_FILES,
    ResultsWriter,
    frame_result,
    read_ground_truth,
    read_results,
    write_ground_truth,
)

SUBJECT = {"id": "P0042", "side": "right"}


def rot(axis, deg):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    t = math.radians(deg)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(t) * k + (1 - math.cos(t)) * k @ k


def synthetic_frames(n=60, gaps=((10, "elbow"), (11, "elbow"), (25, "wrist"), (40, "shoulder"))):
    """Arm forward, elbow flexing 20..140 degrees about the vertical, forearm rolling."""
    out = []
    S = np.array([0.2, 0.0, 1.4])
    n_dir, lateral = np.array([0, 1.0, 0]), np.array([0, 0, 1.0])
    gap = {}
    for f, joint in gaps:
        gap.setdefault(f, set()).add(joint)
    for f in range(n):
        flex = 80 + 60 * math.sin(2 * math.pi * f / n)
        roll = 70 * math.sin(2 * math.pi * f / 25)
        a = rot(lateral, flex) @ n_dir
        E = S + 0.29 * n_dir
        W = E + 0.26 * a
        r = rot(a, roll - 90) @ lateral
        ells = {
            "shoulder": JointEllipse(S, n_dir, lateral, 0.06, 0.05),
            "elbow": JointEllipse(E, (n_dir + a) / np.linalg.norm(n_dir + a), lateral,
                                  0.045, 0.035),
            "wrist": JointEllipse(W, a, r, 0.03, 0.02),
        }
        for joint in gap.get(f, ()):
            ells[joint] = None
        out.append(frame_result(f, f / 15.0, ells, "right"))
    return out


def write(out_dir, frames, **kw):
    with ResultsWriter(out_dir, session_name="visit-2026-12-14", subject=SUBJECT, **kw) as w:
        for fr in frames:
            w.add(fr)
    return w


def test_column_lists_match_formats_md():
    assert KINEMATICS_COLUMNS[:5] == ("frame", "time_s", "shoulder_x", "shoulder_y", "shoulder_z")
    assert KINEMATICS_COLUMNS[11:17] == ANGLE_COLUMNS
    assert KINEMATICS_COLUMNS[-3:] == ("humerus_len_m", "radius_len_m", "ulna_len_m")
    assert len(KINEMATICS_COLUMNS) == 20
    assert ELLIPSE_COLUMNS == ("frame", "joint", "cx", "cy", "cz", "nx", "ny", "nz", "ux", "uy",
                               "uz", "a_m", "b_m")
    assert BONE_END_COLUMNS[1:4] == ("humerus_proximal_x", "humerus_proximal_y",
                                     "humerus_proximal_z")
    assert len(BONE_END_COLUMNS) == 19 and BONE_END_COLUMNS[-1] == "ulna_distal_z"


def test_round_trip_values_and_gaps(tmp_path):
    frames = synthetic_frames()
    write(tmp_path / "res", frames, extra_summary={"method": "synthetic", "parameters": {"k": 1}})
    res = read_results(tmp_path / "res")
    assert res.frames.tolist() == list(range(60))
    for i, fr in enumerate(frames):
        kin = fr.kinematics_values()
        for col in KINEMATICS_COLUMNS[1:]:
            tol = 5.1e-5 if col.endswith("_deg") else 5.1e-7  # half the last written decimal
            expected, got = kin[col], res.columns[col][i]
            if math.isnan(expected):
                assert math.isnan(got), (i, col)
            else:
                assert abs(got - expected) <= tol, (i, col, got, expected)
        for name in BONE_END_NAMES:
            np.testing.assert_allclose(res.bone_ends[name][i], fr.ends[name], atol=5.1e-7)
        for joint in JOINTS:
            ell, back = fr.ellipses[joint], res.ellipse(joint, i)
            assert (ell is None) == (back is None)
            if ell is not None:
                np.testing.assert_allclose(back.centre, ell.centre, atol=5.1e-7)
                np.testing.assert_allclose(back.major, ell.major, atol=1e-6)
                assert back.b == pytest.approx(ell.b, abs=5.1e-7)
    # gaps: elbow missing at 10 -> no elbow position, no flexion, no humerus length
    for col in ("elbow_x", "elbow_flexion_deg", "humerus_len_m", "radius_len_m"):
        assert math.isnan(res.columns[col][10])
    assert math.isnan(res.columns["wrist_roll_deg"][25]) and math.isnan(res.columns["wrist_x"][25])
    assert np.isfinite(res.columns["wrist_roll_deg"][40])  # no shoulder: wrist roll still known
    assert math.isnan(res.columns["shoulder_roll_deg"][40])
    assert res.summary["method"] == "synthetic" and res.summary["parameters"] == {"k": 1}
    assert res.side == "right" and res.point("elbow").shape == (60, 3)


def test_gaps_are_empty_cells_never_zero(tmp_path):
    write(tmp_path, synthetic_frames())
    lines = (tmp_path / "kinematics.csv").read_text().splitlines()
    header = lines[0].split(",")
    row10 = dict(zip(header, lines[1 + 10].split(","), strict=True))
    assert row10["elbow_x"] == "" and row10["elbow_flexion_deg"] == "" and row10["ulna_len_m"] == ""
    assert row10["shoulder_x"] == "0.200000" and row10["frame"] == "10"
    ell_rows = (tmp_path / "ellipses.csv").read_text().splitlines()
    assert not any(r.startswith("10,elbow,") for r in ell_rows)
    assert sum(r.startswith("12,") for r in ell_rows) == 3
    ends10 = (tmp_path / "bone_ends.csv").read_text().splitlines()[11].split(",")
    assert ends10[0] == "10" and ends10[4:7] == ["", "", ""]  # humerus_distal missing


def test_summary_equals_numpy_on_the_written_data(tmp_path):
    write(tmp_path, synthetic_frames())
    res = read_results(tmp_path)
    s = res.summary
    assert s["format"] == "limbscope-results/1" and s["session"] == "visit-2026-12-14"
    assert s["subject"] == SUBJECT and s["frames"] == 60
    assert s["coverage"] == {"shoulder": 59 / 60, "elbow": 58 / 60, "wrist": 59 / 60}
    assert s["frames_all_joints"] == 56
    for col in ANGLE_COLUMNS:
        v = res.columns[col]
        assert s["rom"][col]["min"] == pytest.approx(np.nanmin(v), abs=1e-9)
        assert s["rom"][col]["max"] == pytest.approx(np.nanmax(v), abs=1e-9)
        assert s["rom"][col]["range"] == pytest.approx(np.nanmax(v) - np.nanmin(v), abs=1e-9)
        assert s["rom"][col]["n"] == int(np.isfinite(v).sum())
        ok = np.isfinite(v)
        if ok.all():
            assert "gap_margin_max" not in s["rom"][col]
            continue
        border = np.zeros_like(ok)  # measured values next to a gap, from the written column
        border[:-1] |= ~ok[1:]
        border[1:] |= ~ok[:-1]
        near = v[border & ok]
        assert s["rom"][col]["gap_margin_max"] == pytest.approx(np.nanmax(v) - near.max(), abs=1e-4)
        assert s["rom"][col]["gap_margin_min"] == pytest.approx(near.min() - np.nanmin(v), abs=1e-4)
    assert s["rom"]["elbow_flexion_deg"]["min"] == pytest.approx(20.0, abs=0.2)
    assert s["rom"]["elbow_flexion_deg"]["max"] == pytest.approx(140.0, abs=0.2)
    for bone in ("humerus", "radius", "ulna"):
        v = res.columns[f"{bone}_len_m"]
        assert s["bone_length_m"][bone]["mean"] == pytest.approx(np.nanmean(v), abs=1e-12)
        assert s["bone_length_m"][bone]["var"] == pytest.approx(np.nanvar(v), abs=1e-12)
        assert s["bone_length_m"][bone]["n"] == int(np.isfinite(v).sum())
    # the radius runs elbow centre -> radial styloid and does not change with the bend
    assert s["bone_length_m"]["radius"]["var"] < 1e-12
    assert s["limbscope_version"]
    assert stat.S_IMODE(os.stat(tmp_path / "summary.json").st_mode) == 0o600


def test_failure_mid_way_leaves_previous_results_untouched(tmp_path):
    frames = synthetic_frames()
    write(tmp_path, frames[:20])
    before = {name: (tmp_path / name).read_bytes() for name in RESULT_FILES}
    with pytest.raises(RuntimeError, match="camera unplugged"):
        with ResultsWriter(tmp_path, session_name="s", subject=SUBJECT) as w:
            for fr in frames:
                w.add(fr)
                if fr.frame == 30:
                    raise RuntimeError("camera unplugged")
    assert {name: (tmp_path / name).read_bytes() for name in RESULT_FILES} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(RESULT_FILES)  # no temporaries
    assert read_results(tmp_path).summary["frames"] == 20


def test_failure_in_new_folder_leaves_nothing(tmp_path):
    out = tmp_path / "new" / "results"
    with pytest.raises(ValueError, match="frames must increase"):
        with ResultsWriter(out, session_name="s", subject=SUBJECT) as w:
            fr = synthetic_frames(3, gaps=())
            w.add(fr[1])
            w.add(fr[0])
    assert not out.exists()


def test_writer_argument_checks(tmp_path):
    with pytest.raises(ValueError, match="subject"):
        ResultsWriter(tmp_path, session_name="s", subject={"id": "P1", "side": "up"})
    with pytest.raises(ValueError, match="override"):
        ResultsWriter(tmp_path, session_name="s", subject=SUBJECT, extra_summary={"rom": {}})
    w = ResultsWriter(tmp_path, session_name="s", subject=SUBJECT)
    with pytest.raises(RuntimeError, match="outside"):
        w.add(synthetic_frames(1, gaps=())[0])


def test_empty_session_summary(tmp_path):
    write(tmp_path, [])
    res = read_results(tmp_path)
    assert res.frames.shape == (0,) and res.summary["frames"] == 0
    assert res.summary["rom"]["elbow_flexion_deg"] == {"min": None, "max": None, "range": None,
                                                       "n": 0}


@pytest.mark.parametrize(
    ("file", "mangle", "message"),
    [
        ("summary.json", lambda t: t.replace("limbscope-results/1", "limbscope-results/9"),
         "format"),
        ("summary.json", lambda t: t[:20], "not valid JSON"),
        ("summary.json", lambda t: t.replace('"frames": 5', '"frames": 6'), "5"),
        ("kinematics.csv", lambda t: t.replace("shoulder_x", "shoulder_q", 1), "columns"),
        ("kinematics.csv", lambda t: t.replace("0.200000", "abc", 1), "not a number"),
        ("kinematics.csv", lambda t: t.replace("0.200000", "nan", 1), "empty cells"),
        ("bone_ends.csv", lambda t: t[: t.rindex("\n4,")] + "\n", "frames differ"),
        ("ellipses.csv", lambda t: t.replace(",elbow,", ",knee,", 1), "unknown joint"),
        ("ellipses.csv", lambda t: t + t.splitlines()[1] + "\n", "second"),
    ],
)
def test_bad_results_name_the_file(tmp_path, file, mangle, message):
    write(tmp_path, synthetic_frames(5, gaps=()))
    path = tmp_path / file
    path.write_text(mangle(path.read_text()))
    with pytest.raises(ResultsError, match=message) as err:
        read_results(tmp_path)
    assert file in str(err.value) and "\n" not in str(err.value)


def test_missing_file(tmp_path):
    write(tmp_path, synthetic_frames(3, gaps=()))
    (tmp_path / "ellipses.csv").unlink()
    with pytest.raises(ResultsError, match="ellipses.csv: missing"):
        read_results(tmp_path)
    with pytest.raises(ResultsError, match="not found"):
        read_results(tmp_path / "nope")


def test_ground_truth_round_trip(tmp_path):
    frames = synthetic_frames(20)
    path = tmp_path / "ground_truth.csv"
    write_ground_truth(path, frames)
    header = path.read_text().splitlines()[0].split(",")
    assert tuple(header) == GROUND_TRUTH_COLUMNS
    gt = read_ground_truth(path)
    assert gt.frames.tolist() == list(range(20))
    for i, fr in enumerate(frames):
        assert gt.columns["elbow_flexion_deg"][i] == pytest.approx(
            fr.angles["elbow_flexion_deg"], abs=5.1e-5, nan_ok=True)
        np.testing.assert_allclose(gt.bone_ends["radius_distal"][i], fr.ends["radius_distal"],
                                   atol=5.1e-7)
    assert math.isnan(gt.columns["elbow_x"][10])
    (tmp_path / "bad.csv").write_text("frame,time_s\n0,0\n")
    with pytest.raises(ResultsError, match="bad.csv: header columns: column 3 must be 'sh"):
        read_ground_truth(tmp_path / "bad.csv")


def test_summary_json_is_strict_json(tmp_path):
    write(tmp_path, synthetic_frames(8))
    text = (tmp_path / "summary.json").read_text()
    assert "NaN" not in text and "Infinity" not in text
    json.loads(text)
