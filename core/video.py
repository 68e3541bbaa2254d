"""Streaming frame readers: video files and folders of numbered images (FORMATS.md section 1).

A camera stream is either a video file OpenCV reads or a folder of numbered
PNG/JPEG images.  Readers never hold a whole recording in memory: frames are
decoded one at a time, in order, and handed out by iterators.

Frame indices
-------------
Frames are numbered ``0 .. frame_count - 1`` in stream order.  In an image
folder the index is ``number - first_number``, where ``number`` is the last run
of digits in the file name; a number missing from the sequence is a *gap*: that
index exists (so later frames keep their place in time) but has no image, and
readers yield ``None`` for it rather than shifting the next image into its place.

Frame count
-----------
``cv2.CAP_PROP_FRAME_COUNT`` is an estimate from the container header and is
wrong for some files (variable frame rate MP4, streams cut without
re-muxing).  :func:`count_video_frames` therefore counts by grabbing through
the file once (``grab()`` without ``retrieve()``: no colour conversion, no
copies), and caches the answer per file identity (path, size, mtime).

Decoded size versus calibrated size (the size rule)
---------------------------------------------------
The calibration's ``image_size = [width, height]`` (FORMATS.md section 2) is the
size of the images the intrinsics were computed on.  :func:`check_image_size`
compares it with the size of the decoded frames:

* equal: accepted;
* the decoded frame is *smaller* than the calibrated size by fewer than
  ``CODEC_CROP_TOLERANCE_PX`` (16) pixels in each dimension, and not larger in
  either: accepted as a crop anchored at the top-left corner, with a note.
  Pixel coordinates are kept as they are (decoded pixel ``(u, v)`` is
  calibrated pixel ``(u, v)``; the missing columns/rows are taken to be at the
  right/bottom edge) and ``K`` is not changed.  Why: sizes that differ by less
  than one 16-pixel macroblock come from codecs.  H.264/HEVC code pictures in
  16-pixel macroblocks and deliver other sizes through a cropping window that
  encoders place at the right and bottom (a 1080-wide picture is coded 1088
  wide), so when one tool reports the coded size and another the cropped one,
  top-left anchoring is exact.  When some tool instead cut the picture
  centred, or rescaled it, the error this rule makes in pixel coordinates is
  bounded by the size difference (under 16 px; 8 px, 0.7 % of the width, for
  the pose2sim lab), which is why the mismatch is always reported
  (``limbscope validate`` prints it).  The pose2sim lab videos are such a
  case: ``cam01``/``cam02`` decode at the calibrated 1088 x 1920 with image
  content up to the last column, ``cam03``/``cam04`` decode at 1080 x 1920, so
  those two were cut from 1088-wide pictures; the data do not show which
  columns were cut (reprojecting the lab's OpenPose keypoints through the
  QTM calibration leaves residuals of 7-14 px, too coarse to tell a 0, 4 or
  8 px shift apart).  Set ``CODEC_CROP_TOLERANCE_PX = 0`` to refuse every
  mismatch;
* anything else (larger decoded frame, a difference of 16 px or more, a
  different aspect, a scaled image): refused with a :class:`VideoError` naming
  the file, the decoded size and the calibrated size.  Recalibrate on images
  of the recorded size, or fix ``image_size`` and ``K`` explicitly.
"""

from __future__ import annotations

import functools
import logging
import os
import re
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from limbscope.core.errors import VideoError
from numpy.typing import NDArray

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
CODEC_CROP_TOLERANCE_PX = 16
_NUMBERED = re.compile(r"^(?P<prefix>.*?)(?P<number>\d+)(?P<tail>\D*)$")


@dataclass(frozen=True)
class StreamInfo:
    """What a camera stream holds, as found by opening it.

    Attributes
    ----------
    path : Path
        The video file or image folder.
    kind : {"video", "images"}
        Stream type.
    size : tuple of int
        ``(width, height)`` of the first decoded frame.
    frame_count : int
        Number of frame indices (an image folder counts its gaps).
    missing : tuple of int
        Frame indices without an image (gaps of an image folder; empty for video).
    reported_fps : float or None
        The frame rate the container claims (video only; informational).
    """

    path: Path
    kind: str
    size: tuple[int, int]
    frame_count: int
    missing: tuple[int, ...] = ()
    reported_fps: float | None = None


# --------------------------------------------------------------------------- video files


def _open_capture(path: Path) -> cv2.VideoCapture:
    """Open ``path`` with OpenCV or raise a :class:`VideoError` saying why not."""
    if not path.exists():
        raise VideoError("video file not found", path)
    if not path.is_file():
        raise VideoError("is not a video file", path)
    if path.stat().st_size == 0:
        raise VideoError("video file is empty (0 bytes)", path)
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        cap.release()
        raise VideoError("cannot be opened as a video (corrupt, or a format OpenCV cannot read)",
                         path)
    return cap


def _first_frame(path: Path) -> tuple[NDArray, float | None]:
    """Decode the first frame of a video, raising on empty or corrupt files."""
    cap = _open_capture(path)
    try:
        reported = cap.get(cv2.CAP_PROP_FRAME_COUNT)
        fps = cap.get(cv2.CAP_PROP_FPS)
        ok, image = cap.read()
    finally:
        cap.release()
    if not ok or image is None:
        if reported > 0:
            raise VideoError(f"first frame cannot be decoded (corrupt video; header claims "
                             f"{int(reported)} frames)", path)
        raise VideoError("video contains no frames", path)
    return as_bgr(image, path), (float(fps) if fps and np.isfinite(fps) and fps > 0 else None)


@functools.lru_cache(maxsize=256)
def _count_cached(path: str, size: int, mtime_ns: int) -> int:
    cap = _open_capture(Path(path))
    n = 0
    try:
        # raw packets (no decoding) where the backend offers it: 0.005 s instead of
        # 0.5 s CPU for a 260-frame 640x480 MJPG AVI, the same count (MJPG AVI, H.264 MP4)
        cap.set(cv2.CAP_PROP_FORMAT, -1)
        while cap.grab():
            n += 1
    finally:
        cap.release()
    return n


def count_video_frames(path: str | os.PathLike) -> int:
    """Count the frames of a video by grabbing through it once (cached per file identity).

    Parameters
    ----------
    path : path-like
        Video file.

    Returns
    -------
    int
        Number of frames in the stream, read packet by packet without decoding
        where the backend allows it (not the container's estimate).  A frame
        whose data cannot be decoded is reported when it is read
        (:class:`VideoError` naming the frame).
    """
    p = Path(path).resolve()
    st = _stat(p)
    return _count_cached(str(p), st.st_size, st.st_mtime_ns)


def _stat(p: Path) -> os.stat_result:
    try:
        return p.stat()
    except FileNotFoundError:
        raise VideoError("video file not found", p) from None


def as_bgr(image: NDArray, path: Path) -> NDArray:
    """Return a BGR ``uint8 (H, W, 3)`` image (grey and BGRA are converted)."""
    if image.dtype != np.uint8:
        if image.dtype == np.uint16:
            image = (image >> 8).astype(np.uint8)
        else:
            raise VideoError(f"unsupported pixel type {image.dtype}", path)
    if image.ndim == 2:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    if image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    return image


def _video_frames(path: Path, indices: Sequence[int]) -> Iterator[NDArray | None]:
    """Decode a video once, in order, yielding the frames at non-decreasing ``indices``."""
    cap = _open_capture(path)
    try:
        pos, last, last_index = 0, None, -1
        for i in indices:
            if i < 0:
                yield None
                continue
            if i == last_index:
                yield last.copy()  # a duplicated frame: never hand out the same buffer twice
                continue
            if i < last_index:
                raise ValueError(f"frame indices must be non-decreasing, got {i} after "
                                 f"{last_index}")
            while pos < i:
                if not cap.grab():
                    raise VideoError(f"video ended at frame {pos}, frame {i} was requested", path)
                pos += 1
            ok, image = cap.read()
            if not ok or image is None:
                raise VideoError(f"frame {i} cannot be decoded (video ended early or is corrupt)",
                                 path)
            pos += 1
            last, last_index = as_bgr(image, path), i
            yield last
    finally:
        cap.release()


# --------------------------------------------------------------------------- image folders


@dataclass(frozen=True)
class ImageFolder:
    """A folder of numbered images, indexed from its lowest number.

    Attributes
    ----------
    path : Path
        The folder.
    files : tuple of (Path or None)
        ``files[i]`` is frame ``i``'s image, ``None`` for a gap in the numbering.
    first_number : int
        The number in the name of frame 0.
    """

    path: Path
    files: tuple[Path | None, ...]
    first_number: int

    @property
    def missing(self) -> tuple[int, ...]:
        """Frame indices without an image (gaps in the numbering)."""
        return tuple(i for i, f in enumerate(self.files) if f is None)


@functools.lru_cache(maxsize=64)
def _scan_cached(path: str, mtime_ns: int) -> ImageFolder:
    folder = Path(path)
    numbered: dict[int, Path] = {}
    patterns: set[tuple[str, str]] = set()
    for entry in sorted(folder.iterdir()):
        if entry.name.startswith(".") or entry.suffix.lower() not in IMAGE_SUFFIXES:
            continue
        if not entry.is_file():
            continue
        m = _NUMBERED.match(entry.stem)
        if m is None:
            raise VideoError(f"image {entry.name!r} has no frame number in its name", folder)
        number = int(m["number"])
        if number in numbered:
            raise VideoError(f"images {numbered[number].name!r} and {entry.name!r} have the same "
                             f"frame number {number}", folder)
        numbered[number] = entry
        patterns.add((m["prefix"], m["tail"]))
    if not numbered:
        raise VideoError("image folder contains no numbered PNG/JPEG images", folder)
    if len(patterns) > 1:
        names = ", ".join(sorted(f"{p}<n>{t}" for p, t in patterns))
        raise VideoError(f"image folder mixes file name patterns ({names}); one camera per "
                         f"folder", folder)
    first, last = min(numbered), max(numbered)
    files = tuple(numbered.get(n) for n in range(first, last + 1))
    return ImageFolder(folder, files, first)


def scan_image_folder(path: str | os.PathLike) -> ImageFolder:
    """List a folder of numbered images, ordered by the number in each name.

    Parameters
    ----------
    path : path-like
        Folder holding ``*.png`` / ``*.jpg`` / ``*.jpeg`` files whose names end in a
        frame number (``frame_000123.png``, ``cam0-7.jpg``); other files are ignored.

    Returns
    -------
    ImageFolder
        Frames indexed from the lowest number; gaps in the numbering are ``None``.

    Raises
    ------
    VideoError
        Missing or empty folder, an image without a number, two images with the
        same number, or mixed name patterns.
    """
    p = Path(path).resolve()
    if not p.is_dir():
        raise VideoError("image folder not found", p)
    return _scan_cached(str(p), p.stat().st_mtime_ns)


def _read_image(path: Path, folder: Path) -> NDArray:
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise VideoError(f"image {path.name!r} cannot be decoded (corrupt or not an image)", folder)
    return as_bgr(image, path)


def _image_frames(folder: ImageFolder, indices: Iterable[int],
                  size: tuple[int, int] | None) -> Iterator[NDArray | None]:
    for i in indices:
        if i >= len(folder.files):
            raise VideoError(f"frame {i} requested, the folder has {len(folder.files)} frames",
                             folder.path)
        f = folder.files[i] if i >= 0 else None
        if f is None:
            yield None
            continue
        image = _read_image(f, folder.path)
        if size is not None and (image.shape[1], image.shape[0]) != size:
            raise VideoError(f"image {f.name!r} is {image.shape[1]}x{image.shape[0]}, the folder's "
                             f"first image is {size[0]}x{size[1]}", folder.path)
        yield image


# --------------------------------------------------------------------------- either kind


def probe_stream(path: str | os.PathLike, *, count: bool = True) -> StreamInfo:
    """Open a stream, decode its first frame and (optionally) count its frames.

    Parameters
    ----------
    path : path-like
        Video file or image folder.
    count : bool
        Count video frames reliably (one grab pass, cached); when ``False``,
        ``frame_count`` of a video is the container's estimate (``-1`` if unknown).

    Returns
    -------
    StreamInfo

    Raises
    ------
    VideoError
        Missing, empty or corrupt stream.
    """
    p = Path(path)
    if p.is_dir():
        folder = scan_image_folder(p)
        first = next(f for f in folder.files if f is not None)
        image = _read_image(first, folder.path)
        return StreamInfo(p, "images", (image.shape[1], image.shape[0]), len(folder.files),
                          folder.missing)
    image, fps = _first_frame(p)
    if count:
        n = count_video_frames(p)
    else:
        cap = _open_capture(p)
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or -1)
        cap.release()
    return StreamInfo(p, "video", (image.shape[1], image.shape[0]), n, (), fps)


def read_frames(path: str | os.PathLike, indices: Sequence[int]) -> Iterator[NDArray | None]:
    """Stream the frames at ``indices`` of a video or image folder, in order.

    Parameters
    ----------
    path : path-like
        Video file or image folder.
    indices : sequence of int
        Non-decreasing stream frame indices; ``-1`` yields ``None`` (a hole).  A
        repeated index yields a copy of the same frame.

    Yields
    ------
    (H, W, 3) uint8 array or None
        BGR image, or ``None`` for ``-1`` and for gaps of an image folder.

    Notes
    -----
    A video is decoded once from its start (skipped frames are grabbed, not
    retrieved); seeking is avoided because it is frame-inexact for many codecs.
    Only one frame is held at a time.
    """
    p = Path(path)
    if p.is_dir():
        folder = scan_image_folder(p)
        first = next(f for f in folder.files if f is not None)
        ref = _read_image(first, folder.path)
        yield from _image_frames(folder, indices, (ref.shape[1], ref.shape[0]))
    else:
        yield from _video_frames(p, indices)


def check_image_size(path: str | os.PathLike, decoded: tuple[int, int],
                     calibrated: tuple[int, int], camera: str) -> str | None:
    """Apply the size rule (module docstring) to a stream's decoded frame size.

    Parameters
    ----------
    path : path-like
        The stream, for the message.
    decoded, calibrated : tuple of int
        ``(width, height)`` of the decoded frames and the calibration's ``image_size``.
    camera : str
        Camera name, for the message.

    Returns
    -------
    str or None
        ``None`` when the sizes are equal; a one-line note when the decoded frame
        is accepted as a codec crop of the calibrated size.

    Raises
    ------
    VideoError
        Any other mismatch, naming the file, both sizes and the camera.
    """
    dw, dh = (int(v) for v in decoded)
    cw, ch = (int(v) for v in calibrated)
    if (dw, dh) == (cw, ch):
        return None
    tol = CODEC_CROP_TOLERANCE_PX
    crop = 0 <= cw - dw < tol and 0 <= ch - dh < tol
    what = f"decodes {dw}x{dh} but camera {camera!r} is calibrated for {cw}x{ch}"
    if not crop:
        raise VideoError(f"{what} (only a decoded frame smaller by under {tol} px, a codec "
                         f"crop, is accepted; recalibrate at the recorded size)", path)
    note = (f"{Path(path).name}: {what}; accepted as a codec crop at the right/bottom "
            f"(pixel coordinates kept, K unchanged; error at most {cw - dw} px across, "
            f"{ch - dh} px down if the picture was cut otherwise)")
    log.info(note)
    return note
