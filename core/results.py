"""Results files (FORMATS.md section 3) and phantom ground truth (section 4).

:class:`ResultsWriter` streams one row per frame set into temporary files in
the output folder (memory stays flat however long the session) and, only when
its ``with`` block ends cleanly, writes ``summary.json`` and moves the four
files into place with ``os.replace``.  On an exception the temporaries are
removed and any earlier results in the folder are left untouched.

Numbers are written with fixed precision: metres and seconds with 6 decimals
(1 micrometre, 1 microsecond), angles with 4 decimals, unit vectors with 7.
A gap is an empty cell, never 0.  The summary is computed from the values
exactly as written, so a reader recomputing it from the CSV gets the same
figures.
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
import os
import tempfile
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from limbscope.core.anatomy import (
    BONE_END_NAMES,
    BONES,
    JOINTS,
    JointEllipse,
    bone_ends,
    bone_lengths,
)
from limbscope.core.atomic import atomic_open
from limbscope.core.errors import ResultsError
from limbscope.core.kinematics import ANGLE_COLUMNS, joint_angles
from limbscope.core.version import limbscope_version
from numpy.typing import NDArray

RESULTS_FORMAT = "limbscope-results/1"

POSITION_COLUMNS: tuple[str, ...] = tuple(f"{j}_{c}" for j in JOINTS for c in "xyz")
LENGTH_COLUMNS: tuple[str, ...] = tuple(f"{b}_len_m" for b in BONES)
KINEMATICS_COLUMNS: tuple[str, ...] = (
    "frame", "time_s", *POSITION_COLUMNS, *ANGLE_COLUMNS, *LENGTH_COLUMNS,
)
ELLIPSE_COLUMNS: tuple[str, ...] = (
    "frame", "joint", "cx", "cy", "cz", "nx", "ny", "nz", "ux", "uy", "uz", "a_m", "b_m",
)
BONE_END_COLUMNS: tuple[str, ...] = (
    "frame", *(f"{name}_{c}" for name in BONE_END_NAMES for c in "xyz"),
)
GROUND_TRUTH_COLUMNS: tuple[str, ...] = KINEMATICS_COLUMNS + BONE_END_COLUMNS[1:]

KINEMATICS_FILE = "kinematics.csv"
ELLIPSES_FILE = "ellipses.csv"
BONE_ENDS_FILE = "bone_ends.csv"
SUMMARY_FILE = "summary.json"
RESULT_FILES = (KINEMATICS_FILE, ELLIPSES_FILE, BONE_ENDS_FILE, SUMMARY_FILE)

_SUMMARY_KEYS = ("format", "session", "subject", "frames", "coverage", "rom", "bone_length_m")
_DECIMALS = {"m": 6, "deg": 4, "s": 6, "unit": 7}


def _fmt(value: float, decimals: int) -> str:
    """Fixed-point text, empty for NaN / missing (a gap is never 0)."""
    if value is None or not math.isfinite(value):
        return ""
    text = f"{value:.{decimals}f}"
    return "0." + "0" * decimals if text == "-0." + "0" * decimals else text


def _decimals(column: str) -> int:
    if column.endswith("_deg"):
        return _DECIMALS["deg"]
    return _DECIMALS["s"] if column == "time_s" else _DECIMALS["m"]


@dataclass
class FrameResult:
    """Everything measured in one frame set.

    Attributes
    ----------
    frame : int
        Frame-set index (FORMATS.md section 1).
    time_s : float
        Common-clock time of the frame set.
    ellipses : dict of str to JointEllipse or None
        Per joint in ``JOINTS``; None where not estimated.
    ends : dict of str to (3,) array
        Bone ends (``BONE_END_NAMES``), NaN where not estimated.
    angles : dict of str to float
        ``ANGLE_COLUMNS`` in degrees, NaN where undefined.
    lengths : dict of str to float
        ``humerus``, ``radius``, ``ulna`` in metres, NaN where not estimated.
    """

    frame: int
    time_s: float
    ellipses: dict[str, JointEllipse | None]
    ends: dict[str, NDArray[np.float64]] = field(default_factory=dict)
    angles: dict[str, float] = field(default_factory=dict)
    lengths: dict[str, float] = field(default_factory=dict)

    def centre(self, joint: str) -> NDArray[np.float64]:
        """(3,) centre of ``joint``'s ellipse, NaN when missing."""
        ell = self.ellipses.get(joint)
        return np.full(3, np.nan) if ell is None else np.asarray(ell.centre, dtype=np.float64)

    def kinematics_values(self) -> dict[str, float]:
        """The ``kinematics.csv`` row as numbers (NaN = gap), keyed by column."""
        row: dict[str, float] = {"frame": float(self.frame), "time_s": float(self.time_s)}
        for joint in JOINTS:
            for c, v in zip("xyz", self.centre(joint), strict=True):
                row[f"{joint}_{c}"] = float(v)
        for col in ANGLE_COLUMNS:
            row[col] = float(self.angles.get(col, math.nan))
        for bone in BONES:
            row[f"{bone}_len_m"] = float(self.lengths.get(bone, math.nan))
        return row

    def bone_end_values(self) -> dict[str, float]:
        """The ``bone_ends.csv`` columns after ``frame`` as numbers (NaN = gap)."""
        out: dict[str, float] = {}
        for name in BONE_END_NAMES:
            point = np.asarray(self.ends.get(name, (math.nan,) * 3), dtype=np.float64)
            for c, v in zip("xyz", point, strict=True):
                out[f"{name}_{c}"] = float(v)
        return out


def frame_result(
    frame: int,
    time_s: float,
    ellipses: Mapping[str, JointEllipse | None],
    side: str,
    thumb_dir: NDArray[np.float64] | None = None,
) -> FrameResult:
    """Compute bone ends, angles and lengths of one frame set from its ellipses.

    Parameters
    ----------
    frame : int
    time_s : float
    ellipses : mapping of str to JointEllipse or None
        Missing keys count as not estimated.
    side : {"right", "left"}
    thumb_dir : (3,) array, optional
        Passed to :func:`limbscope.core.anatomy.bone_ends`.

    Returns
    -------
    FrameResult
    """
    unknown = set(ellipses) - set(JOINTS)
    if unknown:
        raise ValueError(f"ellipses has unknown joints {sorted(unknown)}; allowed: {JOINTS}.")
    ells = {j: ellipses.get(j) for j in JOINTS}
    ends = bone_ends(ells["shoulder"], ells["elbow"], ells["wrist"], thumb_dir=thumb_dir)
    nan3 = np.full(3, np.nan)

    def vec(joint: str, attr: str) -> NDArray[np.float64]:
        ell = ells[joint]
        return nan3 if ell is None else getattr(ell, attr)

    angles = joint_angles(vec("shoulder", "centre"), vec("elbow", "centre"), vec("wrist", "centre"),
                          vec("elbow", "major"), vec("wrist", "major"), side)
    return FrameResult(
        frame=int(frame), time_s=float(time_s), ellipses=ells, ends=ends,
        angles={k: float(v[0]) for k, v in angles.items()}, lengths=bone_lengths(ends),
    )


class _Running:
    """Streaming min / max / mean / variance (Welford) of the finite values seen.

    Also the largest and smallest value next to a gap (a non-finite value, in
    the order added), for the ROM's gap margins.
    """

    def __init__(self) -> None:
        self.n = 0
        self.mean = 0.0
        self.m2 = 0.0
        self.min = math.inf
        self.max = -math.inf
        self._last: float | None = None  # previous value; None before the first
        self.gap_hi = -math.inf
        self.gap_lo = math.inf

    def _at_gap(self, value: float) -> None:
        self.gap_hi = max(self.gap_hi, value)
        self.gap_lo = min(self.gap_lo, value)

    def add(self, value: float) -> None:
        last, self._last = self._last, value
        if not math.isfinite(value):
            if last is not None and math.isfinite(last):
                self._at_gap(last)
            return
        if last is not None and not math.isfinite(last):
            self._at_gap(value)
        self.n += 1
        delta = value - self.mean
        self.mean += delta / self.n
        self.m2 += delta * (value - self.mean)
        self.min = min(self.min, value)
        self.max = max(self.max, value)

    def rom(self) -> dict[str, float | int | None]:
        if self.n == 0:
            return {"min": None, "max": None, "range": None, "n": 0}
        d = _DECIMALS["deg"]
        out: dict[str, float | int | None] = {
            "min": round(self.min, d), "max": round(self.max, d),
            "range": round(self.max - self.min, d), "n": self.n,
        }
        if math.isfinite(self.gap_hi):
            out["gap_margin_max"] = round(self.max - self.gap_hi, d)
            out["gap_margin_min"] = round(self.gap_lo - self.min, d)
        return out

    def moments(self) -> dict[str, float | int | None]:
        if self.n == 0:
            return {"mean": None, "var": None, "n": 0}
        return {"mean": self.mean, "var": self.m2 / self.n, "n": self.n}


def _subject_dict(subject: Any) -> dict[str, str]:
    if isinstance(subject, Mapping):
        sid, side = subject.get("id"), subject.get("side")
    else:
        sid, side = getattr(subject, "id", None), getattr(subject, "side", None)
    if not isinstance(sid, str) or not sid or side not in ("right", "left"):
        raise ValueError(f"subject must give an id and a side 'right'|'left', got {subject!r}.")
    return {"id": sid, "side": side}


class ResultsWriter:
    """Write ``kinematics.csv``, ``ellipses.csv``, ``bone_ends.csv`` and ``summary.json``.

    Use as a context manager; call :meth:`add` once per frame set in
    increasing frame order.  Rows stream to temporary files in ``out_dir``;
    the four files replace any previous ones only when the block exits
    cleanly (``summary.json`` last, so a complete summary marks complete
    results).  ``summary.json`` holds the subject id and is created 0600.

    Parameters
    ----------
    out_dir : path-like
        Output folder, created if needed (and removed again on failure if it
        was created here and is still empty).
    session_name : str
        Recorded as ``summary["session"]``.
    subject : Subject or mapping
        Anything with ``id`` and ``side`` (attributes or keys).
    extra_summary : mapping, optional
        Additive summary keys (e.g. ``method``, ``parameters``, ``cameras``);
        may not override the FORMATS.md keys.

    Notes
    -----
    Besides the FORMATS.md keys: ``limbscope_version``; ``rom[col]["n"]``
    (valid frames); ``rom[col]["gap_margin_max"]`` / ``["gap_margin_min"]``
    (degrees, only when the column has a gap: how far the largest / smallest
    value next to a gap lies from the maximum / minimum; 0 means the extreme
    itself borders a gap, so the true extreme may lie in it);
    ``bone_length_m[bone]["var"]`` is the population variance
    (numpy ``ddof=0``) of the per-frame lengths; ``frames_all_joints``
    (frame sets with all three joints); ``time_s`` ``{"start", "end"}``.
    """

    def __init__(self, out_dir: str | os.PathLike[str], *, session_name: str, subject: Any,
                 extra_summary: Mapping[str, Any] | None = None) -> None:
        self.out_dir = Path(out_dir)
        self.session_name = str(session_name)
        self.subject = _subject_dict(subject)
        extra = dict(extra_summary or {})
        clash = set(extra) & set(_SUMMARY_KEYS)
        if clash:
            raise ValueError(f"extra_summary may not override summary keys {sorted(clash)}.")
        json.dumps(extra)  # fail now, not at the end of a long session
        self.extra = extra
        self._files: dict[str, tuple[Any, Path]] = {}
        self._writers: dict[str, Any] = {}
        self._created_dir = False
        self._last_frame: int | None = None
        self._first_time: float | None = None
        self._last_time: float | None = None
        self._frames = 0
        self._all_joints = 0
        self._joint_counts = dict.fromkeys(JOINTS, 0)
        self._rom = {col: _Running() for col in ANGLE_COLUMNS}
        self._bones = {bone: _Running() for bone in BONES}

    # -- context management -------------------------------------------------
    def __enter__(self) -> ResultsWriter:
        if not self.out_dir.exists():
            self.out_dir.mkdir(parents=True)
            self._created_dir = True
        elif not self.out_dir.is_dir():
            raise ResultsError("output path exists and is not a folder", self.out_dir)
        try:
            for name, header in ((KINEMATICS_FILE, KINEMATICS_COLUMNS),
                                 (ELLIPSES_FILE, ELLIPSE_COLUMNS),
                                 (BONE_ENDS_FILE, BONE_END_COLUMNS)):
                fd, tmp = tempfile.mkstemp(prefix=f".{name}.", suffix=".tmp", dir=self.out_dir)
                fh = os.fdopen(fd, "w", encoding="utf-8", newline="")
                self._files[name] = (fh, Path(tmp))
                self._writers[name] = csv.writer(fh, lineterminator="\n")
                self._writers[name].writerow(header)
        except BaseException:
            self._abort()
            raise
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> bool:
        if exc_type is None:
            try:
                self._commit()
            except BaseException:
                self._abort()
                raise
        else:
            self._abort()
        return False

    # -- rows -----------------------------------------------------------------
    def add(self, result: FrameResult) -> None:
        """Append one frame set (frames strictly increasing)."""
        if not self._writers:
            raise RuntimeError("ResultsWriter.add() called outside its 'with' block.")
        if self._last_frame is not None and result.frame <= self._last_frame:
            raise ValueError(
                f"frames must increase: frame {result.frame} after {self._last_frame}.")
        self._last_frame = int(result.frame)
        kin = [_fmt(v, _decimals(k)) if k != "frame" else str(int(v))
               for k, v in result.kinematics_values().items()]
        self._writers[KINEMATICS_FILE].writerow(kin)
        for joint in JOINTS:
            ell = result.ellipses.get(joint)
            if ell is not None:
                self._writers[ELLIPSES_FILE].writerow(_ellipse_row(result.frame, joint, ell))
        ends = [_fmt(v, _DECIMALS["m"]) for v in result.bone_end_values().values()]
        self._writers[BONE_ENDS_FILE].writerow([str(result.frame), *ends])
        self._account(result, dict(zip(KINEMATICS_COLUMNS, kin, strict=True)))

    def _account(self, result: FrameResult, written: dict[str, str]) -> None:
        self._frames += 1
        if self._first_time is None:
            self._first_time = float(written["time_s"] or "nan")
        self._last_time = float(written["time_s"] or "nan")
        present = [result.ellipses.get(j) is not None for j in JOINTS]
        self._all_joints += all(present)
        for joint, ok in zip(JOINTS, present, strict=True):
            self._joint_counts[joint] += ok
        for col in ANGLE_COLUMNS:
            self._rom[col].add(float(written[col] or "nan"))
        for bone in BONES:
            self._bones[bone].add(float(written[f"{bone}_len_m"] or "nan"))

    # -- finishing ------------------------------------------------------------
    def summary(self) -> dict[str, Any]:
        """The summary of the rows added so far (what ``summary.json`` will hold)."""
        frames = self._frames
        out: dict[str, Any] = {
            "format": RESULTS_FORMAT,
            "session": self.session_name,
            "subject": dict(self.subject),
            "frames": frames,
            "coverage": {j: (self._joint_counts[j] / frames if frames else 0.0) for j in JOINTS},
            "rom": {col: acc.rom() for col, acc in self._rom.items()},
            "bone_length_m": {bone: acc.moments() for bone, acc in self._bones.items()},
            "frames_all_joints": self._all_joints,
            "time_s": {"start": self._first_time, "end": self._last_time},
            "limbscope_version": limbscope_version(),
        }
        out.update(self.extra)
        return out

    def _commit(self) -> None:
        for fh, _ in self._files.values():
            fh.flush()
            os.fsync(fh.fileno())
            fh.close()
        text = json.dumps(self.summary(), indent=2, allow_nan=False) + "\n"
        with atomic_open(self.out_dir / f".{SUMMARY_FILE}.staged", "w", private=True) as fh:
            fh.write(text)
        staged = {name: tmp for name, (_, tmp) in self._files.items()}
        staged[SUMMARY_FILE] = self.out_dir / f".{SUMMARY_FILE}.staged"
        mode = 0o644 & ~_umask()
        for name in (KINEMATICS_FILE, ELLIPSES_FILE, BONE_ENDS_FILE):
            os.chmod(staged[name], mode)
        for name in RESULT_FILES:
            os.replace(staged[name], self.out_dir / name)
        self._files.clear()
        self._writers.clear()

    def _abort(self) -> None:
        for fh, tmp in self._files.values():
            with contextlib.suppress(OSError):
                fh.close()
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
        with contextlib.suppress(FileNotFoundError):
            (self.out_dir / f".{SUMMARY_FILE}.staged").unlink()
        self._files.clear()
        self._writers.clear()
        if self._created_dir:
            with contextlib.suppress(OSError):
                self.out_dir.rmdir()  # only succeeds when empty


def _umask() -> int:
    current = os.umask(0)
    os.umask(current)
    return current


def _ellipse_row(frame: int, joint: str, ell: JointEllipse) -> list[str]:
    m, u = _DECIMALS["m"], _DECIMALS["unit"]
    return [str(frame), joint, *(_fmt(v, m) for v in ell.centre), *(_fmt(v, u) for v in ell.normal),
            *(_fmt(v, u) for v in ell.major), _fmt(ell.a, m), _fmt(ell.b, m)]


# ---------------------------------------------------------------------------------------------
# Reading


@dataclass(frozen=True)
class EllipseTrack:
    """One joint's ellipses over the frames of a results folder.

    Attributes
    ----------
    present : (N,) bool
    centre, normal, major : (N, 3) array, NaN where absent
    a, b : (N,) array, NaN where absent
    """

    present: NDArray[np.bool_]
    centre: NDArray[np.float64]
    normal: NDArray[np.float64]
    major: NDArray[np.float64]
    a: NDArray[np.float64]
    b: NDArray[np.float64]

    def at(self, i: int) -> JointEllipse | None:
        """The ellipse at row ``i`` (not frame number), None where absent."""
        if not self.present[i]:
            return None
        return JointEllipse(self.centre[i], self.normal[i], self.major[i],
                            float(self.a[i]), float(self.b[i]))


@dataclass(frozen=True)
class Results:
    """A results folder read back (FORMATS.md section 3).

    Attributes
    ----------
    frames : (N,) int array
    time_s : (N,) array
    columns : dict of str to (N,) array
        Every ``kinematics.csv`` column (NaN = gap), extra columns included.
    ellipses : dict of str to EllipseTrack
        Per joint, rows aligned with ``frames``.
    bone_ends : dict of str to (N, 3) array
        Per ``BONE_END_NAMES``, NaN = gap.
    summary : dict
        ``summary.json``.
    path : Path
        The folder.
    """

    frames: NDArray[np.int64]
    time_s: NDArray[np.float64]
    columns: dict[str, NDArray[np.float64]]
    ellipses: dict[str, EllipseTrack]
    bone_ends: dict[str, NDArray[np.float64]]
    summary: dict[str, Any]
    path: Path

    def point(self, joint: str) -> NDArray[np.float64]:
        """(N, 3) centre of ``joint`` per frame, NaN = gap."""
        return np.stack([self.columns[f"{joint}_{c}"] for c in "xyz"], axis=1)

    def ellipse(self, joint: str, i: int) -> JointEllipse | None:
        """``joint``'s ellipse in row ``i``, None where absent."""
        return self.ellipses[joint].at(i)

    @property
    def side(self) -> str:
        """The subject's side from the summary."""
        return str(self.summary["subject"]["side"])


@dataclass(frozen=True)
class GroundTruth:
    """A phantom ``ground_truth.csv`` (FORMATS.md section 4).

    Attributes
    ----------
    frames : (N,) int array
    time_s : (N,) array
    columns : dict of str to (N,) array
        The kinematics columns (and any extra ones).
    bone_ends : dict of str to (N, 3) array
    """

    frames: NDArray[np.int64]
    time_s: NDArray[np.float64]
    columns: dict[str, NDArray[np.float64]]
    bone_ends: dict[str, NDArray[np.float64]]


def _read_csv(path: Path, expected: tuple[str, ...]) -> tuple[list[str], list[list[str]]]:
    if not path.is_file():
        raise ResultsError("missing results file", path)
    try:
        with open(path, encoding="utf-8", newline="") as fh:
            rows = list(csv.reader(fh))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise ResultsError(f"cannot read: {exc}", path) from exc
    if not rows:
        raise ResultsError("empty file (no header)", path)
    header = rows[0]
    if tuple(header[: len(expected)]) != expected:
        i = next(k for k, name in enumerate(expected) if k >= len(header) or header[k] != name)
        got = repr(header[i]) if i < len(header) else "the end of the header"
        raise ResultsError(f"header columns: column {i + 1} must be {expected[i]!r}, got {got} "
                           f"(FORMATS.md section 3)", path)
    for lineno, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise ResultsError(f"line {lineno}: {len(row)} cells, header has {len(header)}", path)
    return header, rows[1:]


def _floats(path: Path, rows: list[list[str]], col: int, name: str) -> NDArray[np.float64]:
    out = np.full(len(rows), np.nan)
    for i, row in enumerate(rows):
        cell = row[col].strip()
        if cell:
            try:
                out[i] = float(cell)
            except ValueError:
                raise ResultsError(f"line {i + 2}: column {name}: not a number: {cell!r}",
                                   path) from None
            if not math.isfinite(out[i]):
                raise ResultsError(f"line {i + 2}: column {name}: {cell!r} (gaps are empty cells)",
                                   path)
    return out


def _frames(path: Path, rows: list[list[str]], *, increasing: bool) -> NDArray[np.int64]:
    frames = np.empty(len(rows), dtype=np.int64)
    for i, row in enumerate(rows):
        try:
            frames[i] = int(row[0])
        except ValueError:
            raise ResultsError(f"line {i + 2}: frame {row[0]!r} is not an integer", path) from None
    if increasing and len(frames) > 1 and np.any(np.diff(frames) <= 0):
        bad = int(np.argmax(np.diff(frames) <= 0)) + 3
        raise ResultsError(f"line {bad}: frames must strictly increase", path)
    return frames


def _table(path: Path, expected: tuple[str, ...]) -> tuple[NDArray[np.int64], dict[str, Any]]:
    header, rows = _read_csv(path, expected)
    frames = _frames(path, rows, increasing=True)
    cols: dict[str, Any] = {}
    for j, name in enumerate(header):
        if j == 0:
            continue
        if name in expected:
            cols[name] = _floats(path, rows, j, name)
        else:  # additive column: numbers where it holds numbers, text otherwise
            try:
                cols[name] = _floats(path, rows, j, name)
            except ResultsError:
                cols[name] = np.array([row[j] for row in rows])
    cols["frame"] = frames
    return frames, cols


def _bone_end_arrays(cols: Mapping[str, Any]) -> dict[str, NDArray[np.float64]]:
    return {n: np.stack([cols[f"{n}_{c}"] for c in "xyz"], axis=1) for n in BONE_END_NAMES}


def _read_ellipses(path: Path, frames: NDArray[np.int64]) -> dict[str, EllipseTrack]:
    _, rows = _read_csv(path, ELLIPSE_COLUMNS)
    index = {int(f): i for i, f in enumerate(frames)}
    n = len(frames)
    data = {j: {"present": np.zeros(n, bool), "centre": np.full((n, 3), np.nan),
                "normal": np.full((n, 3), np.nan), "major": np.full((n, 3), np.nan),
                "a": np.full(n, np.nan), "b": np.full(n, np.nan)} for j in JOINTS}
    row_frames = _frames(path, rows, increasing=False)
    values = np.stack([_floats(path, rows, k, ELLIPSE_COLUMNS[k]) for k in range(2, 13)], axis=1) \
        if rows else np.empty((0, 11))
    for line, (frame, row, v) in enumerate(zip(row_frames, rows, values, strict=True), start=2):
        joint = row[1]
        if joint not in data:
            raise ResultsError(f"line {line}: unknown joint {joint!r}", path)
        if int(frame) not in index:
            raise ResultsError(f"line {line}: frame {frame} is not in {KINEMATICS_FILE}", path)
        i = index[int(frame)]
        d = data[joint]
        if d["present"][i]:
            raise ResultsError(f"line {line}: second {joint} ellipse for frame {frame}", path)
        if np.any(np.isnan(v)):
            raise ResultsError(f"line {line}: empty cell in an ellipse row", path)
        try:
            JointEllipse(v[0:3], v[3:6], v[6:9], v[9], v[10])
        except ValueError as exc:
            raise ResultsError(f"line {line}: invalid ellipse: {exc}", path) from None
        d["present"][i] = True
        d["centre"][i], d["normal"][i], d["major"][i] = v[0:3], v[3:6], v[6:9]
        d["a"][i], d["b"][i] = v[9], v[10]
    return {j: EllipseTrack(**d) for j, d in data.items()}


def _read_summary(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise ResultsError("missing results file", path)
    try:
        summary = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ResultsError(f"not valid JSON: {exc}", path) from exc
    if not isinstance(summary, dict):
        raise ResultsError("summary must be a JSON object", path)
    if summary.get("format") != RESULTS_FORMAT:
        raise ResultsError(f"format must be {RESULTS_FORMAT!r}, got {summary.get('format')!r}",
                           path)
    missing = [k for k in _SUMMARY_KEYS if k not in summary]
    if missing:
        raise ResultsError(f"missing keys {missing}", path)
    subject = summary["subject"]
    if not isinstance(subject, dict) or subject.get("side") not in ("right", "left") \
            or not isinstance(subject.get("id"), str):
        raise ResultsError("subject must hold an id and side 'right'|'left'", path)
    return summary


def read_results(directory: str | os.PathLike[str]) -> Results:
    """Read and validate a results folder (FORMATS.md section 3).

    Parameters
    ----------
    directory : path-like
        Folder holding the four results files.

    Returns
    -------
    Results

    Raises
    ------
    ResultsError
        Naming the file: missing file, wrong columns or format, bad cells,
        frames not increasing, rows for unknown frames, summary frame count
        not matching ``kinematics.csv``.
    """
    root = Path(directory)
    if not root.is_dir():
        raise ResultsError("results folder not found", root)
    summary = _read_summary(root / SUMMARY_FILE)
    kin_path = root / KINEMATICS_FILE
    frames, cols = _table(kin_path, KINEMATICS_COLUMNS)
    if summary["frames"] != len(frames):
        raise ResultsError(f"summary says {summary['frames']} frames, {KINEMATICS_FILE} has "
                           f"{len(frames)}", root / SUMMARY_FILE)
    ends_path = root / BONE_ENDS_FILE
    end_frames, end_cols = _table(ends_path, BONE_END_COLUMNS)
    if not np.array_equal(end_frames, frames):
        raise ResultsError(f"frames differ from {KINEMATICS_FILE}", ends_path)
    ellipses = _read_ellipses(root / ELLIPSES_FILE, frames)
    return Results(frames=frames, time_s=cols["time_s"], columns=cols, ellipses=ellipses,
                   bone_ends=_bone_end_arrays(end_cols), summary=summary, path=root)


def write_ground_truth(path: str | os.PathLike[str], rows: Iterable[FrameResult]) -> None:
    """Write a phantom ``ground_truth.csv`` atomically (FORMATS.md section 4).

    Parameters
    ----------
    path : path-like
    rows : iterable of FrameResult
        In increasing frame order; columns are ``GROUND_TRUTH_COLUMNS``.
    """
    with atomic_open(path, "w", newline="") as fh:
        writer = csv.writer(fh, lineterminator="\n")
        writer.writerow(GROUND_TRUTH_COLUMNS)
        last = None
        for r in rows:
            if last is not None and r.frame <= last:
                raise ValueError(f"frames must increase: frame {r.frame} after {last}.")
            last = r.frame
            kin = [_fmt(v, _decimals(k)) if k != "frame" else str(int(v))
                   for k, v in r.kinematics_values().items()]
            writer.writerow(kin + [_fmt(v, _DECIMALS["m"]) for v in r.bone_end_values().values()])


def read_ground_truth(path: str | os.PathLike[str]) -> GroundTruth:
    """Read a ``ground_truth.csv`` (FORMATS.md section 4); ResultsError naming it on problems."""
    path = Path(path)
    frames, cols = _table(path, GROUND_TRUTH_COLUMNS)
    ends = _bone_end_arrays(cols)
    kin = {k: v for k, v in cols.items() if k not in BONE_END_COLUMNS[1:]}
    return GroundTruth(frames=frames, time_s=cols["time_s"], columns=kin, bone_ends=ends)
