"""``limbscope record``: video files stand in as cameras; the session it writes is checked
with the engine's own reader (``load_session``, ``sync_plan``)."""

from __future__ import annotations

import contextlib
import io
import stat
import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest
from limbscope.app.cli import main
from limbscope.app.devices import UsbDevice
from limbscope.app.record import (
    PHASE_GAP_PERIODS,
    RecordError,
    count_dropped,
    load_rig_sources,
)
from limbscope.core.calibration import write_calibration
from limbscope.core.camera import Camera, Rig
from limbscope.core.session import load_session, read_timestamps, sync_plan
from limbscope.core.video import count_video_frames

W, H = 64, 48
FPS = 20.0
SECONDS = 1.0
BACKGROUND = 0.5
#: Source frame i is grey 8 * (i % 32) on the left, 8 * (i // 32) on the right: a recorded
#: frame tells which source frame it was (re-encoding shifts a level by ~2, under LEVEL / 2).
LEVEL = 8
LONG, SHORT = 60, 22


def _video(path: Path, frames: int) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), FPS, (W, H))
    assert writer.isOpened()
    for i in range(frames):
        image = np.empty((H, W, 3), np.uint8)
        image[:, : W // 2], image[:, W // 2 :] = LEVEL * (i % 32), LEVEL * (i // 32)
        writer.write(image)
    writer.release()
    return path


def _calibration(path: Path, names: list[str]) -> Path:
    K = np.array([[80.0, 0.0, W / 2], [0.0, 80.0, H / 2], [0.0, 0.0, 1.0]])
    cams = tuple(Camera(n, (W, H), K, np.zeros(5), np.eye(3), np.array([0.1 * i, 0.0, 2.5]))
                 for i, n in enumerate(names))
    write_calibration(Rig(cams, names[0]), path)
    return path


def _rig(folder: Path, sources: dict[str, str], calibration: str | None = "calibration.toml"
         ) -> Path:
    lines = ['format = "limbscope-rig/1"']
    if calibration:
        lines.append(f'calibration = "{calibration}"')
    for name, src in sources.items():
        lines += ["", "[[camera]]", f'name = "{name}"', f'source = "{src}"']
    path = folder / "rig.toml"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def _args(rig: Path, out: Path, *extra: str) -> list[str]:
    return ["record", "--rig", str(rig), "--out", str(out), "--yes", "--seconds", str(SECONDS),
            "--background-seconds", str(BACKGROUND), "--fps", str(FPS), "--subject", "P0001",
            "--side", "right", *extra]


def _run(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    """One recording of three file cameras; cam2's video runs out during the subject phase."""
    root = tmp_path_factory.mktemp("record")
    _video(root / "src0.avi", LONG)
    _video(root / "src1.avi", LONG)
    _video(root / "src2.avi", SHORT)
    _calibration(root / "calibration.toml", ["cam0", "cam1", "cam2"])
    rig = _rig(root, {"cam0": "src0.avi", "cam1": "src1.avi", "cam2": "src2.avi"})
    out = root / "visits" / "P0001-2026-12-14"
    rc, stdout, stderr = _run(_args(rig, out, "--protocol", 'free "text"'))
    assert rc == 0, stderr
    return out, stdout


def test_session_is_accepted_by_the_engine(recorded: tuple[Path, str]) -> None:
    out, _ = recorded
    session = load_session(out)
    assert session.camera_names == ("cam0", "cam1", "cam2")
    assert session.acquisition.fps == FPS
    assert session.acquisition.protocol == 'free "text"'
    assert session.subject.id == "P0001" and session.subject.side == "right"
    assert session.calibration_path == (out / "calibration.toml").resolve()  # self-contained
    plan = sync_plan(session)
    # the common span ends with cam2's last frame: at least a few subject frame sets
    assert len(plan) >= 3
    cams = tomllib.loads((out / "session.toml").read_text(encoding="utf-8"))["camera"]
    dropped = {c["name"]: c["dropped_frames"] for c in cams}
    for name in session.camera_names:
        # no set uses a frame > T/2 away, except where the recorder itself reports drops (a
        # loaded machine can miss a frame period: record counts it, it is not lost silently)
        assert plan.holes[name].size <= dropped[name], (plan.notes, dropped)
        # frame set 0 is a subject frame of every camera, never a background one
        first = plan.frame_of[name][0]
        t = read_timestamps(session.stream(name).timestamps)
        assert t[first] >= BACKGROUND
    assert stat.S_IMODE((out / "session.toml").stat().st_mode) == 0o600
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".")]  # no temp left


def test_timestamps_one_clock_and_frame_counts(recorded: tuple[Path, str]) -> None:
    out, _ = recorded
    session = load_session(out)
    nb = session.acquisition.background_frames
    gap_end = BACKGROUND + PHASE_GAP_PERIODS / FPS
    firsts = []
    for s in session.streams:
        t = np.array(read_timestamps(s.timestamps))  # also checks strictly increasing rows
        assert np.all(np.diff(t) > 0)
        assert count_video_frames(s.source) == t.size
        background, subject = t[t < BACKGROUND], t[t >= BACKGROUND]
        assert background.size >= nb > 0
        assert np.all(background >= 0.0)
        assert np.all(subject >= gap_end - 1e-9)  # the phase gap: no frame in between
        assert np.all(subject < gap_end + SECONDS + 0.5)
        firsts.append(subject[0])
    # one clock: the streams' first subject frames lie within a few frame periods
    # (each paced thread takes its first frame within one period, plus scheduling delay)
    assert max(firsts) - min(firsts) < 5.0 / FPS
    assert nb == min(int(np.sum(np.array(read_timestamps(s.timestamps)) < BACKGROUND))
                     for s in session.streams)


def _levels(path: Path) -> np.ndarray:
    """(N, 2) mean grey of the left and right halves (inner parts) of every frame."""
    cap = cv2.VideoCapture(str(path))
    out = []
    while True:
        ok, image = cap.read()
        if not ok:
            break
        out.append([image[8:40, 4:28].mean(), image[8:40, 36:60].mean()])
    cap.release()
    return np.array(out)


def test_frames_are_the_sources_in_order(recorded: tuple[Path, str]) -> None:
    out, _ = recorded
    for name, src in (("cam0", "src0.avi"), ("cam2", "src2.avi")):
        source, rec = _levels(out.parent.parent / src), _levels(out / f"{name}.avi")
        dist = np.abs(rec[:, None, :] - source[None, :, :]).max(axis=2)
        index = dist.argmin(axis=1)
        assert np.all(dist.min(axis=1) < LEVEL / 2)  # each is clearly one source frame
        assert index[0] >= 1  # source frame 0 was read when the camera was checked
        assert np.all(np.diff(index) >= 1)  # never a frame twice, never out of order


def test_dropped_frames_are_counted_and_reported(recorded: tuple[Path, str]) -> None:
    out, stdout = recorded
    manifest = tomllib.loads((out / "session.toml").read_text(encoding="utf-8"))
    dropped = {c["name"]: c["dropped_frames"] for c in manifest["camera"]}
    lines = {ln.split(":")[0].strip(): ln for ln in stdout.splitlines()[1:]}
    for name in ("cam0", "cam1", "cam2"):
        t = np.array(read_timestamps(out / f"{name}.timestamps.csv"))
        kept = int(np.sum(t >= BACKGROUND)) + int(np.sum(t < BACKGROUND))
        expected = round((SECONDS + BACKGROUND) * FPS)
        # kept + dropped accounts for every frame period of both windows (+-1 per window edge)
        assert abs(kept + dropped[name] - expected) <= 2, (name, kept, dropped[name])
        assert f"dropped {dropped[name]}" in lines[name]
    # cam2's source has SHORT frames: 1 read at the check, the rest before it ran out
    t2 = read_timestamps(out / "cam2.timestamps.csv")
    assert len(t2) <= SHORT - 1
    assert dropped["cam2"] >= round((SECONDS + BACKGROUND) * FPS) - (SHORT - 1) - 2
    assert "stream ended" in lines["cam2"]


def test_count_dropped() -> None:
    fps = 10.0
    regular = [0.05 + 0.1 * i for i in range(10)]
    assert count_dropped(regular, fps, 0.0, 1.0).missing == 0
    holed = regular[:3] + regular[6:]  # 3 frames lost: one interval of 4 periods
    d = count_dropped(holed, fps, 0.0, 1.0)
    assert (d.missing, d.gaps) == (3, 1)
    ended = regular[:4]  # the stream stopped after 4 frames
    assert count_dropped(ended, fps, 0.0, 1.0).missing == 6
    late = regular[2:]  # started 2 frames late
    assert count_dropped(late, fps, 0.0, 1.0).missing == 2
    assert count_dropped([], fps, 0.0, 1.0).missing == 10
    jitter = [0.05 + 0.1 * i + (0.02 if i % 2 else -0.02) for i in range(10)]
    assert count_dropped(jitter, fps, 0.0, 1.0).missing == 0  # 1.4 periods is no gap
    phase = [0.0999 + 0.1 * i for i in range(9)]  # the camera's phase: 9 frames in 1 s
    assert count_dropped(phase, fps, 0.0, 1.0).missing == 0
    assert count_dropped(regular[:3] + regular[4:], fps, 0.0, 1.0).missing == 1


@pytest.fixture
def files(tmp_path: Path) -> Path:
    _video(tmp_path / "src0.avi", 30)
    _video(tmp_path / "src1.avi", 30)
    _calibration(tmp_path / "calibration.toml", ["cam0", "cam1"])
    return tmp_path


def _refused(argv: list[str], out: Path, *words: str) -> None:
    rc, _, stderr = _run(argv)
    assert rc == 2
    assert len(stderr.strip().splitlines()) == 1, stderr
    for w in words:
        assert w in stderr
    assert not out.exists() or not any(out.iterdir())
    assert not [p for p in out.parent.iterdir() if ".recording-" in p.name]


def test_missing_rig_file(files: Path) -> None:
    _refused(_args(files / "nope.toml", files / "s"), files / "s", "nope.toml", "not found")


def test_camera_that_cannot_be_opened(files: Path) -> None:
    (files / "junk.avi").write_bytes(b"this is not a video" * 100)
    rig = _rig(files, {"cam0": "src0.avi", "cam1": "junk.avi"})
    _refused(_args(rig, files / "s"), files / "s", "'cam1'")


def test_missing_source_file(files: Path) -> None:
    rig = _rig(files, {"cam0": "src0.avi", "cam1": "gone.avi"})
    _refused(_args(rig, files / "s"), files / "s", "cam1", "gone.avi")


def test_camera_missing_from_calibration(files: Path) -> None:
    rig = _rig(files, {"cam0": "src0.avi", "cam9": "src1.avi"})
    _refused(_args(rig, files / "s"), files / "s", "'cam9'", "calibration.toml")


def test_no_calibration(files: Path) -> None:
    rig = _rig(files, {"cam0": "src0.avi"}, calibration=None)
    _refused(_args(rig, files / "s"), files / "s", "--calibration")


def test_refuses_non_empty_out(files: Path) -> None:
    rig = _rig(files, {"cam0": "src0.avi", "cam1": "src1.avi"})
    out = files / "s"
    out.mkdir()
    (out / "keep.txt").write_text("old", encoding="utf-8")
    rc, _, stderr = _run(_args(rig, out))
    assert rc == 2 and "refusing to overwrite" in stderr
    assert [p.name for p in out.iterdir()] == ["keep.txt"]


def test_interrupt_leaves_nothing_at_out(files: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Ctrl-C at the subject prompt: no session; the background part is kept and named."""
    rig = _rig(files, {"cam0": "src0.avi", "cam1": "src1.avi"})
    out = files / "s"
    answers = iter(["", KeyboardInterrupt()])

    def fake_input(prompt: str) -> str:
        a = next(answers)
        if isinstance(a, BaseException):
            raise a
        assert "empty room" in prompt
        return a

    monkeypatch.setattr("builtins.input", fake_input)
    argv = [a for a in _args(rig, out) if a != "--yes"]
    rc, _, stderr = _run(argv)
    assert rc == 130
    assert not out.exists()
    kept = [p for p in files.iterdir() if p.name.startswith(".s.recording-")]
    assert len(kept) == 1 and str(kept[0]) in stderr
    assert not (kept[0] / "session.toml").exists()
    assert len(read_timestamps(kept[0] / "cam0.timestamps.csv")) > 0


def _usb(serial: str, nodes: tuple[str, ...]) -> UsbDevice:
    return UsbDevice("camera", 0x046D, 0x085B, serial, None, "C920", 1, "1-2", 3, nodes)


def test_serial_binding_resolves_to_video_node(tmp_path: Path) -> None:
    rig = tmp_path / "rig.toml"
    rig.write_text('format = "limbscope-rig/1"\n[[camera]]\nname = "cam0"\nserial = "AB12"\n'
                   "vendor_id = 0x046d\n", encoding="utf-8")
    got = load_rig_sources(rig, devices=lambda: [_usb("ZZ", ("/dev/video0",)),
                                                 _usb("AB12", ("/dev/video2", "/dev/video3"))])
    assert got.cameras[0].source == "/dev/video2" and not got.cameras[0].paced
    with pytest.raises(RecordError, match="no connected USB camera has serial 'AB12'"):
        load_rig_sources(rig, devices=lambda: [_usb("ZZ", ("/dev/video0",))])
    with pytest.raises(RecordError, match="no /dev/video node"):
        load_rig_sources(rig, devices=lambda: [_usb("AB12", ())])


def test_closed_stdin_without_yes(files: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """No operator to press Enter: a one-line error, no session, no temporary folder."""
    rig = _rig(files, {"cam0": "src0.avi", "cam1": "src1.avi"})

    def closed(prompt: str) -> str:
        raise EOFError

    monkeypatch.setattr("builtins.input", closed)
    _refused([a for a in _args(rig, files / "s") if a != "--yes"], files / "s", "--yes")
