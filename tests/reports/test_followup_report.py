"""Follow-up report: a 3-visit patient through the registry, changes and MDC flags read back."""

from __future__ import annotations

import datetime as dt

import pytest
from limbscope.app.cli import main
from limbscope.core.registry import Registry
from limbscope.reports.clinical import change, measure
from pypdf import PdfReader

# Visits are registered out of date order on purpose.
VISITS = [
    # name, date, elbow flexion range, wrist roll range, (humerus, forearm) lengths
    ("visit-b", "2026-04-01T09:00:00", (10.0, 115.0), (-50.0, 55.0), (0.29, 0.26)),
    ("visit-a", "2026-01-01T09:00:00", (15.0, 100.0), (-40.0, 40.0), (0.29, 0.26)),
    ("visit-c", "2026-07-01T09:00:00", (5.0, 130.0), (-60.0, 35.0), (0.31, 0.26)),
]


def pdf_text(path):
    return " ".join(" ".join(p.extract_text().split()) for p in PdfReader(path).pages)


@pytest.fixture
def registry(tmp_path, processed_session, monkeypatch):
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "1797000000")
    db = tmp_path / "reg.sqlite"
    sessions = []
    for name, when, flex, wrist, lengths in VISITS:
        s = processed_session(tmp_path / name, patient="P0007", when=when, protocol="elbow",
                              frames=60, ranges={"flex": flex, "wrist": wrist}, lengths=lengths)
        assert main(["registry", "add", str(s), "--registry", str(db)]) == 0
        sessions.append(s)
    return db, sessions


def block(text, label, next_label):
    """The text of one measure's block (from its title to the next one's)."""
    start = text.index(f"{label} (")
    return text[start:text.index(f"{next_label} (", start)]


def test_three_visit_followup_changes_and_flags(registry, tmp_path):
    db, _ = registry
    out = tmp_path / "followup.pdf"
    assert main(["report", "--patient", "P0007", "--registry", str(db), "--out", str(out)]) == 0
    text = pdf_text(out)
    assert "Patient P0007 Side right Visits 3" in text
    # date order, whatever the registration order
    assert text.index("V1 2026-01-01 09:00 visit-a") < text.index("V2 2026-04-01 09:00 visit-b")
    assert "V3 2026-07-01 09:00 visit-c" in text
    # elbow flexion 100 -> 115 -> 130, MDC 10: every change is beyond it
    flex = block(text, "Elbow flexion", "Elbow extension deficit")
    assert "minimal detectable change 10 deg [armstrong1998]" in flex
    assert "V1 2026-01-01 100.0 baseline -" in flex
    assert "V2 2026-04-01 115.0 +15.0 IMPROVED +15.0 IMPROVED" in flex
    assert "V3 2026-07-01 130.0 +30.0 IMPROVED +15.0 IMPROVED" in flex
    # extension deficit 15 -> 10 -> 5: changes of 5 and 10 are not beyond MDC 10
    ext = block(text, "Elbow extension deficit", "Forearm supination")
    assert "V2 2026-04-01 10.0 -5.0 -5.0" in ext and "V3 2026-07-01 5.0 -10.0 -5.0" in ext
    assert "IMPROVED" not in ext.split("deg [armstrong1998]")[1]
    # supination 40 -> 55 -> 35, MDC 11: +15 improved, then -20 from the previous visit worse
    sup = block(text, "Forearm supination", "Forearm pronation")
    assert "V2 2026-04-01 55.0 +15.0 IMPROVED +15.0 IMPROVED" in sup
    assert "V3 2026-07-01 35.0 -5.0 -20.0 WORSE" in sup
    # pronation 40 -> 50 -> 60, MDC 10: only the +20 from baseline counts
    pro = block(text, "Forearm pronation", "Shoulder flexion")
    assert "V2 2026-04-01 50.0 +10.0 +10.0" in pro
    assert "V3 2026-07-01 60.0 +20.0 IMPROVED +10.0" in pro
    # bone lengths: the humerus of visit c is 2 cm longer -> CHECK; radius unchanged
    bones = text[text.index("Bone lengths across visits"):]
    assert "CHECK" in bones.split("Mean")[0]
    assert bones.count("CHECK") == 2  # one cell (humerus V3) + the note
    # the DoF table holds what the registry holds
    with Registry(db) as reg:
        for i, v in enumerate(reg.visits("P0007")):
            rows = {r[1]: r for r in reg.summary_rows(v.visit_id, v.version) if r[0] == "rom"}
            cells = " ".join(f"{rows[c][2]:.1f} / {rows[c][3]:.1f}".replace("-0.0", "0.0")
                             for c in ("shoulder_yaw_deg", "shoulder_pitch_deg",
                                       "shoulder_roll_deg", "elbow_angle_deg",
                                       "elbow_flexion_deg", "wrist_roll_deg"))
            assert f"V{i + 1} {cells}" in text


def test_mdc_override_and_sessions_on_the_command_line(registry, tmp_path):
    db, sessions = registry
    out = tmp_path / "f.pdf"
    assert main(["report", *map(str, sessions), "--out", str(out),
                 "--mdc", "elbow_flexion=20"]) == 0
    flex = block(pdf_text(out), "Elbow flexion", "Elbow extension deficit")
    assert "minimal detectable change 20 deg" in flex
    assert "V2 2026-04-01 115.0 +15.0 +15.0" in flex  # no longer beyond the MDC
    assert "V3 2026-07-01 130.0 +30.0 IMPROVED +15.0" in flex
    reg_out = tmp_path / "g.pdf"
    assert main(["report", "--patient", "P0007", "--registry", str(db), "--out", str(reg_out),
                 "--mdc", "elbow_flexion=20"]) == 0
    a, b = pdf_text(out), pdf_text(reg_out)
    assert a[a.index("Range of motion by visit"):] == b[b.index("Range of motion by visit"):]


def test_followup_refusals(registry, tmp_path, processed_session, capsys):
    db, sessions = registry
    other = processed_session(tmp_path / "other", patient="P0008", frames=10)
    assert main(["report", str(sessions[0]), str(other), "--out", str(tmp_path / "x.pdf")]) == 2
    assert "one patient" in capsys.readouterr().err
    assert main(["report", "--patient", "P0404", "--registry", str(db),
                 "--out", str(tmp_path / "x.pdf")]) == 2
    assert "no patient 'P0404'" in capsys.readouterr().err
    assert main(["report", "--patient", "P0007", "--registry", str(tmp_path / "none.sqlite"),
                 "--out", str(tmp_path / "x.pdf")]) == 2
    assert "registry not found" in capsys.readouterr().err
    assert not (tmp_path / "none.sqlite").exists() and not (tmp_path / "x.pdf").exists()


def test_ten_visit_followup_lays_out(tmp_path, synthetic_results):
    from limbscope.core.results import read_results
    from limbscope.reports.followup import render_followup_report
    from limbscope.reports.model import FollowupVisit, VisitInfo

    visits = []
    for i in range(10):
        res = read_results(synthetic_results(tmp_path / f"v{i}" / "results", frames=20,
                                             ranges={"flex": (10.0, 90.0 + 5 * i)}))
        info = VisitInfo("P1", "right", f"v{i}", dt.datetime(2026, 1 + i, 3), "elbow")
        visits.append(FollowupVisit(info, res.summary))
    pdf = render_followup_report(visits, generated_at=dt.datetime(2026, 12, 1, tzinfo=dt.UTC))
    path = tmp_path / "f.pdf"
    path.write_bytes(pdf)
    text = pdf_text(path)
    assert "V10 2026-10-03 135.0 +45.0 IMPROVED +5.0" in text


@pytest.mark.parametrize(
    ("key", "new", "old", "new_gap", "old_gap", "flag"),
    [
        ("elbow_flexion", 100.0, 130.0, False, False, "WORSE"),
        ("elbow_flexion", 100.0, 130.0, True, False, "GAP"),  # the new maximum may be larger
        ("elbow_flexion", 100.0, 130.0, False, True, "WORSE"),  # the old one only larger still
        ("elbow_flexion", 130.0, 100.0, False, True, "GAP"),  # the old maximum may be larger
        ("elbow_flexion", 130.0, 100.0, True, False, "IMPROVED"),
        ("elbow_extension", 5.0, 20.0, False, True, "GAP"),  # lower is better: old min may be lower
        ("elbow_extension", 20.0, 5.0, True, False, "GAP"),
        ("elbow_flexion", 125.0, 130.0, True, True, ""),  # within the MDC: never flagged
    ],
)
def test_change_flags_respect_gaps(key, new, old, new_gap, old_gap, flag):
    ch = change(measure(key), new, old, 10.0, new_at_gap=new_gap, old_at_gap=old_gap)
    assert ch.flag == flag and ch.delta == pytest.approx(new - old)
