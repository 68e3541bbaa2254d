"""Camera images by frame-set index for the viewer: seeking where it is exact, cached small.

``core.session`` streams frames in order (seeking is frame-inexact for many
codecs, so the engine decodes from the start).  A viewer jumps around, so
``FrameSource`` reads each camera's stream by whichever route is exact:

* a video whose codec codes every frame on its own (intra-only: Motion-JPEG,
  as the phantom renderer and most lab capture software write, PNG,
  HuffYUV, FFV1, raw) is *seeked* (``cv2.CAP_PROP_POS_FRAMES``; FFmpeg seeks
  to the index entry and decodes forward from there, which for intra-only
  frames lands on exactly the requested frame: ``tests/viz/
  test_viewer_frame_source.py`` compares every frame with sequential
  decoding).  Short forward jumps grab instead of seeking, and a step to the
  next frame just reads on;
* a video of any other codec (H.264, HEVC, MPEG-4 ... with inter frames) is
  decoded sequentially and restarted from its start when asked for an
  earlier frame, as before;
* an image folder reads the one file.

Frames are downscaled to ``max_width`` (the views show them at a fraction of
the camera resolution) and kept in an LRU cache of ``max_bytes``.
``read_ahead`` fills the next frames of a playing session; ``prefetch`` the
whole session (the workstation runs it in a background thread).  No VTK here.
"""

from __future__ import annotations

import logging
import threading
from collections import OrderedDict
from collections.abc import Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from limbscope.core.errors import VideoError
from limbscope.core.session import iter_camera_frames, sync_plan
from limbscope.core.video import as_bgr, count_video_frames, read_frames
from numpy.typing import NDArray

__all__ = ["FrameSource", "INTRA_ONLY_FOURCCS", "full_resolution", "warm_frame_counts"]

log = logging.getLogger(__name__)

#: FourCCs (upper case) of codecs that code every frame independently, so that
#: seeking to a frame index decodes exactly that frame.
INTRA_ONLY_FOURCCS = frozenset(
    {
        "MJPG", "MJPA", "MJPB", "AVRN", "JPEG", "DMB1",  # Motion-JPEG variants
        "PNG ", "MPNG", "HFYU", "FFVH", "FFV1",  # lossless intra-only codecs
        "DIB ", "RGB ", "RAW ", "I420", "IYUV", "YV12", "Y800", "\0\0\0\0",  # raw
    }
)
#: A forward jump of at most this many frames grabs instead of seeking (an
#: FFmpeg seek itself decodes up to 16 frames forward from an earlier position).
GRAB_AHEAD = 8


def _fourcc(cap: cv2.VideoCapture) -> str:
    code = int(cap.get(cv2.CAP_PROP_FOURCC)) & 0xFFFFFFFF
    return code.to_bytes(4, "little").decode("latin-1").upper()


def warm_frame_counts(session: Any) -> None:
    """Count every video stream's frames in parallel (``sync_plan`` then finds them cached).

    ``core.session.sync_plan`` counts each stream by decoding it through once,
    one stream after the other; the decoder releases the GIL, so counting the
    cameras on threads takes the time of the longest one on enough cores.
    Errors are left for ``sync_plan`` to raise with its own message.
    """
    videos = [Path(s.source) for s in session.streams if not Path(s.source).is_dir()]
    if len(videos) < 2:
        return

    def count(p: Path) -> None:
        try:
            count_video_frames(p)
        except VideoError:
            pass  # sync_plan counts it again and reports the problem

    with ThreadPoolExecutor(max_workers=len(videos), thread_name_prefix="limbscope-count") as ex:
        list(ex.map(count, videos))


class _Reader:
    """One camera stream's random access (see the module docstring); not thread-safe."""

    def __init__(self, source: Path) -> None:
        self.source = source
        self.is_folder = source.is_dir()
        self.cap: cv2.VideoCapture | None = None
        self.pos = 0  # stream index the capture reads next
        self.seekable = False
        self.fourcc = ""
        self._seq: tuple[int, Iterator[NDArray | None]] | None = None  # (next index, frames)
        if not self.is_folder:
            cap = cv2.VideoCapture(str(source))
            if not cap.isOpened():
                cap.release()
                raise VideoError("cannot be opened as a video", source)
            self.fourcc = _fourcc(cap)
            self.seekable = self.fourcc in INTRA_ONLY_FOURCCS
            if self.seekable:
                self.cap = cap
            else:
                cap.release()
                log.info("%s: codec %r may code frames as differences: decoding in order",
                         source.name, self.fourcc)

    def read(self, i: int) -> NDArray | None:
        """Stream frame ``i`` (BGR, full resolution; ``None`` for a gap of an image folder)."""
        if self.is_folder:
            return next(iter(read_frames(self.source, [i])))
        if self.cap is not None:
            return self._read_seeking(i)
        return self._read_in_order(i)

    def _read_seeking(self, i: int) -> NDArray:
        cap = self.cap
        if not self.pos <= i <= self.pos + GRAB_AHEAD:
            cap.set(cv2.CAP_PROP_POS_FRAMES, i)
            self.pos = i
        while self.pos < i:
            if not cap.grab():
                raise VideoError(f"video ended at frame {self.pos}, frame {i} was requested",
                                 self.source)
            self.pos += 1
        ok, img = cap.read()
        if not ok or img is None:
            self.pos = -1 - GRAB_AHEAD  # unknown: seek next time
            raise VideoError(f"frame {i} cannot be decoded (video ended early or is corrupt)",
                             self.source)
        self.pos = i + 1
        return as_bgr(img, self.source)

    def _read_in_order(self, i: int) -> NDArray:
        if self._seq is None or self._seq[0] > i:
            self._seq = (i, read_frames(self.source, range(i, 1 << 62)))
        nxt, it = self._seq
        img = None
        for _ in range(nxt, i + 1):
            img = next(it, None)
            if img is None:
                self._seq = None
                raise VideoError(f"video ended before frame {i}", self.source)
        self._seq = (i + 1, it)
        return img

    def close(self) -> None:
        if self.cap is not None:
            self.cap.release()
            self.cap = None
        self._seq = None


class FrameSource:
    """Random access to a session's frame sets, cached at display size.

    Parameters
    ----------
    session : limbscope.core.session.Session
    max_width : int or None
        Frames wider than this are downscaled (aspect kept) before caching;
        ``None`` keeps full resolution.
    max_bytes : int
        Cache budget; least recently used frames are dropped beyond it.
    plan : SyncPlan, optional
        ``core.session.sync_plan(session)`` when already computed.

    Notes
    -----
    Thread-safe: one lock per camera serialises reading that stream.
    """

    def __init__(
        self,
        session: Any,
        *,
        max_width: int | None = 480,
        max_bytes: int = 512 * 1024 * 1024,
        plan: Any = None,
    ) -> None:
        self.session = session
        self.plan = plan if plan is not None else sync_plan(session)
        self.names: tuple[str, ...] = tuple(session.camera_names)
        self.max_width = max_width
        self.max_bytes = int(max_bytes)
        self._cache: OrderedDict[tuple[str, int], NDArray | None] = OrderedDict()
        self._bytes = 0
        self._readers: dict[str, _Reader] = {}
        self._locks = {n: threading.Lock() for n in self.names}
        self._cache_lock = threading.Lock()
        self._stop = threading.Event()
        self._pool: ThreadPoolExecutor | None = None

    def __len__(self) -> int:
        return len(self.plan.times)

    # ---------------------------------------------------------------- access
    def images(self, k: int) -> dict[str, NDArray | None]:
        """Every camera's image of frame set ``k`` (``None`` for a hole)."""
        return {n: self.image(n, k) for n in self.names}

    def image(self, name: str, k: int) -> NDArray | None:
        """Camera ``name``'s BGR image of frame set ``k`` at cache size, or ``None`` for a hole."""
        if not 0 <= k < len(self):
            raise IndexError(f"frame {k} out of range 0..{len(self) - 1}")
        key = (name, k)
        with self._cache_lock:
            if key in self._cache:
                self._cache.move_to_end(key)
                return self._cache[key]
        with self._locks[name]:
            with self._cache_lock:
                if key in self._cache:
                    return self._cache[key]
            i = int(self.plan.frame_of[name][k])
            img = None if i < 0 else self._shrink(self._reader(name).read(i))
            self._store(key, img)
            return img

    def load(self, k: int) -> dict[str, NDArray | None]:
        """Every camera's image of frame set ``k``, the cameras read in parallel.

        OpenCV releases the GIL while decoding, so a cold frame set costs
        about one camera's decode on enough cores.
        """
        if self._pool is None:
            self._pool = ThreadPoolExecutor(
                max_workers=len(self.names), thread_name_prefix="limbscope-read"
            )
        return dict(zip(self.names, self._pool.map(lambda n: self.image(n, k), self.names),
                        strict=True))

    def set_max_width(self, max_width: int | None) -> None:
        """Cache frames at another width from now on (drops the cached ones when it changes)."""
        if max_width == self.max_width:
            return
        with self._cache_lock:
            self.max_width = max_width
            self._cache.clear()
            self._bytes = 0

    def cached(self, k: int) -> bool:
        """True when every camera's frame ``k`` is in memory."""
        with self._cache_lock:
            return all((n, k) in self._cache for n in self.names)

    def seekable(self, name: str) -> bool:
        """True when camera ``name``'s frames are read by seeking (or from an image folder)."""
        with self._locks[name]:
            r = self._reader(name)
            return r.is_folder or r.seekable

    def _reader(self, name: str) -> _Reader:
        r = self._readers.get(name)
        if r is None:
            r = self._readers[name] = _Reader(Path(self.session.stream(name).source))
        return r

    # ------------------------------------------------------------- caching
    def _shrink(self, img: NDArray | None) -> NDArray | None:
        if img is None or self.max_width is None or img.shape[1] <= self.max_width:
            return img
        s = self.max_width / img.shape[1]
        return cv2.resize(
            img, (self.max_width, max(1, round(img.shape[0] * s))), interpolation=cv2.INTER_AREA
        )

    def _store(self, key: tuple[str, int], img: NDArray | None) -> None:
        with self._cache_lock:
            if key in self._cache:
                return
            self._cache[key] = img
            self._bytes += 0 if img is None else img.nbytes
            while self._bytes > self.max_bytes and len(self._cache) > 1:
                _, old = self._cache.popitem(last=False)
                self._bytes -= 0 if old is None else old.nbytes

    def read_ahead(self, frames: Iterable[int]) -> None:
        """Decode frame sets ``frames`` (those in range and not cached) into the cache.

        Each camera reads on in order, so the frames after a shown one cost one
        decode each (the workstation calls this while playing).
        """
        ks = [k for k in frames if 0 <= k < len(self)]
        for k in ks:
            if self._stop.is_set():
                return
            for name in self.names:
                self.image(name, k)

    def prefetch(self, start: int = 0) -> None:
        """Decode every frame set into the cache, from ``start`` to the end, then the rest.

        Uses its own sequential streams (never the readers ``image`` seeks
        with), so it neither disturbs nor waits for interactive reads; cameras
        advance together, frame by frame, so playback from ``start`` finds its
        frames early.  Stops early when the cache budget is full (it would
        only evict what it decoded first) or on ``stop``.
        """
        n = len(self)
        for lo, hi in ((start, n), (0, min(start, n))):
            streams = [
                iter_camera_frames(self.session, name, self.plan, start=lo, stop=hi)
                for name in self.names
            ]
            for frames in zip(*streams, strict=True):
                if self._stop.is_set():
                    return
                for name, (k, img) in zip(self.names, frames, strict=True):
                    self._store((name, k), self._shrink(img))
                if self._bytes > 0.95 * self.max_bytes:
                    log.debug("prefetch stopped at the cache budget (%d bytes)", self.max_bytes)
                    return
        log.debug("prefetched %d frame sets of %d cameras", n, len(self.names))

    def stop(self) -> None:
        """Ask a running ``prefetch`` or ``read_ahead`` to return."""
        self._stop.set()

    def resume(self) -> None:
        """Allow ``prefetch`` and ``read_ahead`` to run again after ``stop``."""
        self._stop.clear()

    def close(self) -> None:
        """Stop background work and release the open video files."""
        self.stop()
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        for name, r in list(self._readers.items()):
            with self._locks[name]:
                r.close()
        self._readers.clear()

    @staticmethod
    def scale_to(img: NDArray, camera: Any) -> tuple[float, float]:
        """Factors from camera pixels to ``img`` pixels (x, y)."""
        w, h = camera.image_size
        return img.shape[1] / w, img.shape[0] / h


def full_resolution(session: Any, k: int) -> dict[str, NDArray | None]:
    """Every camera's full-resolution image of frame set ``k`` (decodes from the start)."""
    plan = sync_plan(session)
    out: dict[str, NDArray | None] = {}
    for name in session.camera_names:
        for _, img in iter_camera_frames(session, name, plan, start=k, stop=k + 1):
            out[name] = None if img is None else np.ascontiguousarray(img)
    return out
