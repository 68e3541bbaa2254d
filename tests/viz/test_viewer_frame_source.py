"""``viz.frame_source``: seeking gives exactly the frames that decoding in order gives."""

from __future__ import annotations

import shutil

import cv2
import numpy as np
import pytest
from limbscope.core.session import iter_camera_frames, load_session, sync_plan
from limbscope.viz.frame_source import FrameSource, warm_frame_counts


def _sequential(session, name):
    """Every frame set's full-resolution image of camera ``name``, decoded in order (core)."""
    return [img for _, img in iter_camera_frames(session, name, sync_plan(session))]


def _visit_order(n: int) -> list[int]:
    """Backward jumps, repeats, short and long forward jumps, the last frame and the first."""
    rng = np.random.default_rng(3)
    order = [n - 1, 0, 1, 2, 2, n // 2, 3, n // 2 + 5, n // 2 + 1, 0]
    return [int(k) for k in order if 0 <= k < n] + [int(k) for k in rng.permutation(n)]


def test_seeking_returns_the_pixels_of_sequential_decoding(phantom_session):
    session = load_session(phantom_session())  # MJPG AVIs, as the phantom renderer writes
    src = FrameSource(session, max_width=None)
    n = len(src)
    for name in session.camera_names:
        assert src.seekable(name)  # Motion-JPEG: every frame coded on its own
        ref = _sequential(session, name)
        assert len(ref) == n
        for k in _visit_order(n):
            got = src.image(name, k)
            assert np.array_equal(got, ref[k]), f"{name} frame set {k} differs"
            # and not by chance: neighbouring frames of the moving arm differ
        assert any(not np.array_equal(ref[k], ref[k + 1]) for k in range(n - 1))
    src.close()


def test_inter_coded_video_is_decoded_in_order(phantom_session, tmp_path):
    """A codec with difference frames (MPEG-4 part 2 here) is never seeked, and stays exact."""
    root = tmp_path / "session"
    shutil.copytree(phantom_session(), root)
    name = "cam0"
    video = root / f"{name}.avi"
    cap = cv2.VideoCapture(str(video))
    fps = cap.get(cv2.CAP_PROP_FPS)
    frames = []
    while True:
        ok, img = cap.read()
        if not ok:
            break
        frames.append(img)
    cap.release()
    tmp = root / "recoded.avi"
    vw = cv2.VideoWriter(
        str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps, (frames[0].shape[1], frames[0].shape[0])
    )
    if not vw.isOpened():
        pytest.skip("this OpenCV build cannot write MPEG-4 part 2")
    for img in frames:
        vw.write(img)
    vw.release()
    tmp.replace(video)
    session = load_session(root)
    src = FrameSource(session, max_width=None)
    assert not src.seekable(name)
    ref = _sequential(session, name)
    for k in _visit_order(len(src))[:20]:
        assert np.array_equal(src.image(name, k), ref[k]), f"frame set {k} differs"
    src.close()


def test_image_folders_read_one_file(tiny_session, tmp_path):
    session = load_session(tiny_session(tmp_path / "s"))
    src = FrameSource(session)
    for name in session.camera_names:
        assert src.seekable(name)
        ref = _sequential(session, name)
        for k in (1, 0, 1):
            assert np.array_equal(src.image(name, k), ref[k])


def test_cache_budget_read_ahead_and_downscaling(phantom_session):
    session = load_session(phantom_session())
    warm_frame_counts(session)  # counts on threads; sync_plan then finds them cached
    one = 160 * 120 * 3
    src = FrameSource(session, max_width=160, max_bytes=3 * len(session.camera_names) * one)
    src.read_ahead(range(4, 9))
    assert [src.cached(k) for k in range(4, 9)] == [False, False, True, True, True]  # LRU
    ref = _sequential(session, "cam1")
    for k in (8, 2):
        small = cv2.resize(ref[k], (160, 120), interpolation=cv2.INTER_AREA)
        assert np.array_equal(src.image("cam1", k), small)
    assert src._bytes <= src.max_bytes
    with pytest.raises(IndexError):
        src.image("cam0", len(src))
    src.prefetch()  # stops at the budget instead of evicting what it decoded
    assert src._bytes <= src.max_bytes
    src.close()
