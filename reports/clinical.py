"""Clinical range-of-motion measures, normative ranges and minimal detectable changes.

Plain data and arithmetic, no layout: the session and follow-up reports both
read their numbers from here, computed only from a results summary's ``rom``
(``{column: {"min", "max", "range"}}``, FORMATS.md section 3), so what a report
prints can be checked against ``summary.json`` and the registry.

Mapping from the thesis' five DoF to clinical terms (FORMATS.md angles):

* elbow flexion = max ``elbow_flexion_deg``; extension deficit = its min
  (negative = hyperextension);
* forearm supination = max ``wrist_roll_deg``, pronation = -min (wrist roll is
  signed, + supination, 0 neutral);
* shoulder flexion (sagittal elevation) = max ``shoulder_pitch_deg`` + 90 and
  extension = -(min + 90): pitch is 0 with the humerus forward horizontal and
  -90 hanging; valid while the humerus moves near the sagittal plane;
* horizontal abduction / adduction from straight ahead = max / -min
  ``shoulder_yaw_deg``;
* shoulder rotation arc = range of ``shoulder_roll_deg`` (its zero depends on
  the arm position, its range does not), against external + internal rotation.

A measure is flagged *reduced* when it falls short of the normative value by
more than ``FLAG_TOLERANCE_DEG`` (10 degrees: the ROM error the thesis, section
5.3.5, reports as acceptable for musculoskeletal examination).  Flags only
mean something for movements the protocol asked for.

A gap in an angle series (frames the engine could not estimate) can hide the
movement's extreme: the measured maximum is then only a lower bound of the
true one (the minimum an upper bound).  :func:`extreme_at_gap` tells, from
the summary's gap margins, when a gap adjoins a measured value within the flag
tolerance of the extreme; a "reduced" verdict is then not conclusive (a
"within norm" verdict stays valid: the true extreme can only lie further out).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

FLAG_TOLERANCE_DEG = 10.0
#: Bone-length change between visits worth a second look: half an inch, the
#: accuracy the thesis' medical doctor asked for (thesis section 5.3.5).
BONE_CHANGE_CHECK_CM = 1.27
#: Within-session coefficient of variation above which a bone length is "variable".
BONE_CV_CHECK = 0.05

SOURCES: dict[str, str] = {
    "hall2005": "Hall CM, Brody LT. Therapeutic Exercise: Moving Toward Function. Lippincott "
                "Williams & Wilkins, 2005; as tabulated in the limbscope thesis, sections 3.1 "
                "and 3.3, Tables 3.1 and 3.2.",
    "armstrong1998": "Armstrong AD, MacDermid JC, Chinchalkar S, Stevens RS, King GJW. "
                     "Reliability of range-of-motion measurement in the elbow and forearm. "
                     "J Shoulder Elbow Surg 1998;7(6):573-580 (intertester, universal "
                     "goniometer: flexion 10, extension 10, pronation 10, supination 11 degrees).",
    "dewinter2004": "de Winter AF, Heemskerk MAMB, Terwee CB, et al. Inter-observer "
                    "reproducibility of measurements of range of motion in patients with "
                    "shoulder pain using a digital inclinometer. BMC Musculoskelet Disord "
                    "2004;5:18 (limits of agreement about +-20 degrees; used for every shoulder "
                    "measure).",
    "thesis": "Limbscope thesis, section 5.3.5: about 10 degrees of error is acceptable for "
              "range-of-motion assessment; bone lengths within half an inch (1.27 cm).",
}


@dataclass(frozen=True)
class Measure:
    """One clinical measure read from the ROM summary.

    ``value = sign * rom[column][endpoint] + offset``.
    """

    key: str
    label: str
    thesis_dof: str
    column: str
    endpoint: str  # "min" | "max" | "range"
    sign: float
    offset: float
    normal: float | None  # value compared against for the flag
    normal_text: str
    norm_source: str | None
    better: str  # "higher" | "lower"
    mdc_deg: float
    mdc_source: str

    def value(self, rom: Mapping[str, Any]) -> float | None:
        """The measure from a summary's ``rom`` dict, None when not measured."""
        raw = rom.get(self.column, {}).get(self.endpoint)
        if raw is None or not math.isfinite(raw):
            return None
        return self.sign * float(raw) + self.offset + 0.0

    def reduced(self, value: float | None) -> bool | None:
        """True when reduced beyond the tolerance; None without a norm or a value."""
        if value is None or self.normal is None:
            return None
        if self.better == "higher":
            return value < self.normal - FLAG_TOLERANCE_DEG
        return value > self.normal + FLAG_TOLERANCE_DEG


def extreme_at_gap(entry: Mapping[str, Any], endpoint: str,
                   tolerance: float = FLAG_TOLERANCE_DEG) -> bool:
    """Whether the ``endpoint`` ("min", "max" or "range") of a ROM entry may lie in a gap.

    ``entry`` is one column of a summary's ``rom``.  True when a measured
    value next to a gap of the series is within ``tolerance`` of the measured
    extreme (``gap_margin_max`` / ``gap_margin_min``, core.results): the
    movement was near its extreme when the estimate was lost, so the true
    extreme may lie beyond the measured one by more than the tolerance.
    False for a series without gaps, and for a summary written before the
    margins existed (nothing to go on).
    """
    hi = entry.get("gap_margin_max")
    lo = entry.get("gap_margin_min")
    near_max = hi is not None and hi <= tolerance
    near_min = lo is not None and lo <= tolerance
    if endpoint == "max":
        return near_max
    if endpoint == "min":
        return near_min
    if endpoint == "range":
        return near_max or near_min
    raise ValueError(f"Invalid endpoint {endpoint!r}. Allowed values are min, max, range.")


MEASURES: tuple[Measure, ...] = (
    Measure("elbow_flexion", "Elbow flexion", "elbow pitch: max elbow_flexion_deg",
            "elbow_flexion_deg", "max", 1, 0, 135.0, "0-150 passive, 0-135 active", "hall2005",
            "higher", 10.0, "armstrong1998"),
    Measure("elbow_extension", "Elbow extension deficit (- = hyperextension)",
            "elbow pitch: min elbow_flexion_deg", "elbow_flexion_deg", "min", 1, 0, 0.0,
            "0 (full extension)", "hall2005", "lower", 10.0, "armstrong1998"),
    Measure("forearm_supination", "Forearm supination", "wrist roll: max wrist_roll_deg",
            "wrist_roll_deg", "max", 1, 0, 80.0, "80", "hall2005", "higher", 11.0,
            "armstrong1998"),
    Measure("forearm_pronation", "Forearm pronation", "wrist roll: -min wrist_roll_deg",
            "wrist_roll_deg", "min", -1, 0, 80.0, "80", "hall2005", "higher", 10.0,
            "armstrong1998"),
    Measure("shoulder_flexion", "Shoulder flexion (sagittal elevation)",
            "shoulder pitch: max + 90", "shoulder_pitch_deg", "max", 1, 90.0, 165.0, "165-180",
            "hall2005", "higher", 20.0, "dewinter2004"),
    Measure("shoulder_extension", "Shoulder extension", "shoulder pitch: -(min + 90)",
            "shoulder_pitch_deg", "min", -1, -90.0, 35.0, "35-60", "hall2005", "higher", 20.0,
            "dewinter2004"),
    Measure("horizontal_abduction", "Horizontal abduction from straight ahead",
            "shoulder yaw: max", "shoulder_yaw_deg", "max", 1, 0, None, "none in source", None,
            "higher", 20.0, "dewinter2004"),
    Measure("horizontal_adduction", "Horizontal adduction from straight ahead",
            "shoulder yaw: -min", "shoulder_yaw_deg", "min", -1, 0, None, "none in source", None,
            "higher", 20.0, "dewinter2004"),
    Measure("shoulder_rotation_arc", "Shoulder rotation arc (external + internal)",
            "shoulder roll: range", "shoulder_roll_deg", "range", 1, 0, 160.0, "90 + 70 = 160",
            "hall2005", "higher", 20.0, "dewinter2004"),
)
MEASURE_KEYS = tuple(m.key for m in MEASURES)


def measure(key: str) -> Measure:
    """The measure called ``key``."""
    for m in MEASURES:
        if m.key == key:
            return m
    raise ValueError(f"Invalid measure {key!r}. Allowed values are {', '.join(MEASURE_KEYS)}.")


def mdc_table(overrides: Mapping[str, float] | None = None) -> dict[str, float]:
    """Minimal detectable change per measure (degrees), defaults with ``overrides`` applied."""
    table = {m.key: m.mdc_deg for m in MEASURES}
    for key, value in (overrides or {}).items():
        measure(key)  # validates the name
        if not (math.isfinite(value) and value >= 0):
            raise ValueError(f"minimal detectable change for {key} must be >= 0, got {value!r}.")
        table[key] = float(value)
    return table


@dataclass(frozen=True)
class Change:
    """A change of one measure between two visits."""

    delta: float | None
    flag: str  # "" | "IMPROVED" | "WORSE" | "GAP"


def change(m: Measure, new: float | None, old: float | None, mdc: float, *,
           new_at_gap: bool = False, old_at_gap: bool = False) -> Change:
    """``new - old`` and its flag: only a change larger than ``mdc`` is flagged.

    A value whose extreme may lie in a gap (:func:`extreme_at_gap`) is a
    worst case: the true value is as good or better (a maximum only grows, a
    minimum only falls, a range only widens).  So a WORSE change whose newer
    value is at a gap, or an IMPROVED one whose older value is, is flagged
    "GAP" instead: the data cannot tell.
    """
    if new is None or old is None:
        return Change(None, "")
    delta = new - old + 0.0
    if abs(delta) <= mdc:
        return Change(delta, "")
    better = delta > 0 if m.better == "higher" else delta < 0
    if (new_at_gap and not better) or (old_at_gap and better):
        return Change(delta, "GAP")
    return Change(delta, "IMPROVED" if better else "WORSE")


def bone_stats(summary: Mapping[str, Any]) -> dict[str, dict[str, float | int | None]]:
    """Per bone: mean and SD in cm, n, coefficient of variation (from ``bone_length_m``)."""
    out = {}
    for bone, m in summary.get("bone_length_m", {}).items():
        mean, var, n = m.get("mean"), m.get("var"), m.get("n", 0)
        if mean is None or var is None or not n:
            out[bone] = {"mean_cm": None, "sd_cm": None, "n": n or 0, "cv": None}
            continue
        sd = math.sqrt(max(var, 0.0))
        out[bone] = {"mean_cm": mean * 100.0, "sd_cm": sd * 100.0, "n": n,
                     "cv": sd / mean if mean > 0 else None}
    return out


def bone_checks(stats: Mapping[str, Mapping[str, Any]]) -> list[tuple[str, bool | None]]:
    """Consistency checks on one session's bone lengths: ``(description, passed)``."""
    checks: list[tuple[str, bool | None]] = []
    r, u = stats.get("radius", {}).get("mean_cm"), stats.get("ulna", {}).get("mean_cm")
    checks.append(("ulna longer than radius (anatomy)", None if r is None or u is None else u > r))
    for bone, s in stats.items():
        cv = s.get("cv")
        checks.append((f"{bone}: within-session variation below {BONE_CV_CHECK:.0%}",
                       None if cv is None else cv < BONE_CV_CHECK))
    return checks
