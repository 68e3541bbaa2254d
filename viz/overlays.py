"""Camera views with the reconstruction drawn on top (OpenCV drawing, no VTK).

For each camera the frame image gets, when the engine's per-view
observations are given (``ViewObservation``, interfaces.md "Engine"): the
silhouette contour, the medial line and the two contour points found per
joint (the thesis' critical points, chapter 4); and always the 3D joint
ellipses, joint centres and bone axes reprojected with ``Camera.project``,
so a reviewer sees at a glance whether the reconstruction fits the image.

Colours match the 3D scene (``review_data`` colours); images are BGR uint8.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import cv2
import numpy as np
from limbscope.viz.review_data import (
    BONE_COLOUR,
    BONES,
    GAP_COLOUR,
    JOINT_COLOURS,
    JOINTS,
    TRUTH_COLOUR,
    FrameGeometry,
)
from numpy.typing import NDArray

__all__ = ["ObservationLike", "OverlayStyle", "draw_overlays", "tile_images", "blank_view"]

_SHIFT = 4  # fixed-point bits for sub-pixel drawing
_SCALE = 1 << _SHIFT
CONTOUR_BGR = (0, 230, 255)  # yellow: unlike any joint colour or the green ground truth
MEDIAL_BGR = (255, 255, 255)


class ObservationLike(Protocol):
    """What ``draw_overlays`` reads from a ``ViewObservation`` (all optional in practice)."""

    points: Mapping[str, Any]
    medial: Any
    contour: Any


@dataclass(frozen=True)
class OverlayStyle:
    """Overlay options.

    Attributes
    ----------
    thickness : int
        Line thickness in pixels at 640 px image width (scaled with the image).
    ring_samples : int
        Points per reprojected ellipse.
    label : bool
        Write the camera name and frame number in the corner.
    """

    thickness: int = 2
    ring_samples: int = 72
    label: bool = True


def _bgr(rgb: Sequence[float]) -> tuple[int, int, int]:
    return (int(round(rgb[2] * 255)), int(round(rgb[1] * 255)), int(round(rgb[0] * 255)))


def _fixed(x: NDArray) -> NDArray:
    return np.round(np.asarray(x, dtype=np.float64) * _SCALE).astype(np.int32)


def _polyline(
    img: NDArray,
    pts: NDArray,
    colour: tuple[int, int, int],
    thickness: int,
    *,
    closed: bool = False,
) -> None:
    """Draw ``pts`` (N, 2), broken where a point is NaN (behind the camera or missing)."""
    pts = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
    # fixed point must fit in int32 (a point far outside the image, e.g. just in front of the
    # camera, is treated like a missing one); one test covers NaN and inf as well
    ok = (np.abs(pts) < 1e6).all(axis=1)
    if ok.all() and len(pts) >= 2:  # the usual case: one OpenCV call
        cv2.polylines(img, [_fixed(pts)], closed and len(pts) > 2, colour, thickness,
                      cv2.LINE_AA, _SHIFT)
        return
    runs, start = [], None
    for i, good in enumerate(np.append(ok, False)):
        if good and start is None:
            start = i
        elif not good and start is not None:
            if i - start >= 2:
                runs.append(_fixed(pts[start:i]))
            start = None
    if runs:
        cv2.polylines(img, runs, False, colour, thickness, cv2.LINE_AA, _SHIFT)


def _polylines(
    img: NDArray, lines: Sequence[NDArray], colour: tuple[int, int, int], thickness: int
) -> None:
    """Draw open polylines of one colour: one OpenCV call when all their points are usable."""
    if not lines:
        return
    pts = [np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in lines]
    if min(len(p) for p in pts) >= 2 and (np.abs(np.vstack(pts)) < 1e6).all():
        cv2.polylines(img, [_fixed(p) for p in pts], False, colour, thickness, cv2.LINE_AA, _SHIFT)
        return
    for p in pts:  # some point missing or off the chart: each line broken where it is
        _polyline(img, p, colour, thickness)


def _marker(
    img: NDArray,
    p: NDArray,
    colour: tuple[int, int, int],
    size: int,
    thickness: int,
    kind: int = cv2.MARKER_CROSS,
) -> None:
    x, y = float(p[0]), float(p[1])
    if abs(x) < 1e6 and abs(y) < 1e6:  # False for NaN too
        cv2.drawMarker(img, (round(x), round(y)), colour, kind, size, thickness, cv2.LINE_AA)


@functools.lru_cache(maxsize=8)
def _unit_circle(n: int) -> NDArray:
    """(n, 2) cos, sin of n angles around the circle (shared, read-only)."""
    t = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    cs = np.column_stack([np.cos(t), np.sin(t)])
    cs.flags.writeable = False
    return cs


def _ring_world(e: Mapping[str, Any], n: int) -> NDArray:
    u = np.asarray(e["major"], dtype=np.float64)
    nrm = np.asarray(e["normal"], dtype=np.float64)
    v = np.array(  # n x u without np.cross's overhead (this runs per view and frame)
        [
            nrm[1] * u[2] - nrm[2] * u[1],
            nrm[2] * u[0] - nrm[0] * u[2],
            nrm[0] * u[1] - nrm[1] * u[0],
        ]
    )
    v /= math.sqrt(float(v @ v))
    return e["centre"] + _unit_circle(n) @ np.vstack([e["a"] * u, e["b"] * v])


def _draw_observation(img: NDArray, obs: Any, th: int, scale: NDArray) -> None:
    contour = getattr(obs, "contour", None)
    if contour is not None and len(contour) > 2:
        _polyline(img, np.asarray(contour) * scale, CONTOUR_BGR, max(1, th - 1), closed=True)
    medial = getattr(obs, "medial", None)
    if medial is not None and len(medial) > 1:
        _polyline(img, np.asarray(medial) * scale, (40, 40, 40), th + 1)
        _polyline(img, np.asarray(medial) * scale, MEDIAL_BGR, max(1, th - 1))
    reasons = dict(getattr(obs, "reason", {}) or {})
    line = 0
    for j, pts in dict(getattr(obs, "points", {}) or {}).items():
        if j not in JOINT_COLOURS:
            continue
        if pts is None:
            # the engine's own words for why this view did not find the joint
            why = reasons.get(j) or "not found"
            line += 1
            _label(
                img,
                f"{j}: {why}",
                (8, img.shape[0] - 8 - line * (_text_height(img) + 6)),
                _bgr(JOINT_COLOURS[j]),
            )
            continue
        pts = np.asarray(pts, dtype=np.float64).reshape(-1, 2) * scale
        col = _bgr(JOINT_COLOURS[j])
        for p in pts:
            _marker(img, p, col, 6 * th, th, cv2.MARKER_DIAMOND)
        if len(pts) == 2 and np.all(np.isfinite(pts)):
            _polyline(img, pts, col, 1)


def _project_all(proj: Any, parts: Mapping[str, NDArray]) -> dict[str, NDArray]:
    """Project every named point set with one ``proj`` call (one per set is slow)."""
    keys = list(parts)
    arrays = [np.asarray(parts[k], dtype=np.float64).reshape(-1, 3) for k in keys]
    if not arrays:
        return {}
    px = proj(np.vstack(arrays))
    out, i = {}, 0
    for k, a in zip(keys, arrays, strict=True):
        out[k] = px[i : i + len(a)]
        i += len(a)
    return out


# truth -> (geometry, n, parts) of the last frame drawn (see _world_parts)
_last_parts: dict[bool, tuple[Any, int, dict[str, NDArray]]] = {}


def _world_parts(g: FrameGeometry, n: int, truth: bool) -> dict[str, NDArray]:
    """The 3D points ``_draw_geometry`` reprojects: bone segments, rings, axes, centres.

    The same frame is drawn into every camera view in turn: the last frame's
    points are kept (one entry for the estimate and one for the truth, each
    replaced as a whole, so threads may share them).
    """
    last = _last_parts.get(truth)
    if last is not None and last[0] is g and last[1] == n:
        return last[2]
    parts: dict[str, NDArray] = {}
    for bone, (p, d, _) in BONES.items():
        if g.bone_ok(bone):
            parts[f"bone_{bone}"] = np.vstack([g.ends[p], g.ends[d]])
    for j in JOINTS:
        e = None if truth else g.ellipses[j]
        if e is not None:
            parts[f"ring_{j}"] = _ring_world(e, n)
            parts[f"axis_{j}"] = np.vstack(
                [e["centre"] - e["a"] * e["major"], e["centre"] + e["a"] * e["major"]]
            )
        parts[f"centre_{j}"] = g.centres[j]
    _last_parts[truth] = (g, n, parts)
    return parts


def _draw_geometry(
    img: NDArray, proj: Any, g: FrameGeometry, th: int, n: int, *, truth: bool = False
) -> NDArray | None:
    """Reproject bones, rings and centres of ``g``; returns the wrist centre's pixel."""
    px = _project_all(proj, _world_parts(g, n, truth))
    bones = [px[f"bone_{b}"] for b in BONES if f"bone_{b}" in px]
    if truth:
        _polylines(img, bones, _bgr(TRUTH_COLOUR), th)
        for j in JOINTS:
            _marker(img, px[f"centre_{j}"][0], _bgr(TRUTH_COLOUR), 5 * th, th,
                    cv2.MARKER_TILTED_CROSS)
        return None
    _polylines(img, bones, (40, 40, 40), th + 3)  # dark outline: reads on skin and walls
    _polylines(img, bones, _bgr(BONE_COLOUR), th + 1)
    for j in JOINTS:
        col = _bgr(JOINT_COLOURS[j])
        if f"ring_{j}" in px:
            _polyline(img, px[f"ring_{j}"], col, th, closed=True)
            _polyline(img, px[f"axis_{j}"], col, max(1, th - 1))
        _marker(img, px[f"centre_{j}"][0], col, 5 * th, th)
    return px["centre_wrist"][0]


def draw_overlays(
    image: NDArray,
    camera: Any,
    geometry: FrameGeometry | None,
    *,
    observation: Any | None = None,
    truth: FrameGeometry | None = None,
    style: OverlayStyle | None = None,
) -> NDArray:
    """One camera view with the reconstruction drawn on a copy of its frame.

    Parameters
    ----------
    image : (H, W, 3) uint8 array or None
        The camera's BGR frame, at its resolution or scaled down (camera
        pixels are scaled to the image); ``None`` (a hole in the frame set)
        gives a grey view.
    camera : limbscope.core.camera.Camera
        With extrinsics; ``Camera.project`` reprojects the 3D geometry.
    geometry : FrameGeometry or None
        The frame's estimates (``ReviewData.frame``); ``None`` draws none.
    observation : ViewObservation, optional
        The engine's per-view result for this camera and frame: ``contour``
        (C, 2), ``medial`` (M, 2) and ``points`` (joint -> (2, 2) or None).
    truth : FrameGeometry, optional
        Phantom ground truth, drawn in green.
    style : OverlayStyle, optional

    Returns
    -------
    (H, W, 3) uint8 array
        A new image; ``image`` is not modified.
    """
    style = style or OverlayStyle()
    if image is None:
        w, h = camera.image_size
        img = blank_view((h, w), "no frame from this camera")
    else:
        img = np.array(image, dtype=np.uint8, copy=True)
        if img.ndim != 3 or img.shape[2] != 3:
            raise ValueError(f"image must have shape (H, W, 3), got {img.shape}")
    th = max(1, int(round(style.thickness * img.shape[1] / 640)))
    # the image may be shown smaller than the camera's resolution: scale camera pixels
    scale = np.array([img.shape[1] / camera.image_size[0], img.shape[0] / camera.image_size[1]])

    def proj(X: NDArray) -> NDArray:
        return camera.project(X) * scale

    if observation is not None:
        _draw_observation(img, observation, th, scale)
    if truth is not None:
        _draw_geometry(img, proj, truth, th, style.ring_samples, truth=True)
    if geometry is not None:
        _draw_geometry(img, proj, geometry, th, style.ring_samples)
    if style.label:
        text = camera.name if geometry is None else f"{camera.name}  frame {geometry.frame}"
        _label(img, text, (8, 8), (255, 255, 255))
        if geometry is not None and any(e is None for e in geometry.ellipses.values()):
            miss = ", ".join(j for j in JOINTS if geometry.ellipses[j] is None)
            _label(img, f"not estimated: {miss}", (8, 8 + _text_height(img) + 6), _bgr(GAP_COLOUR))
    return img


def _text_scale(img: NDArray) -> float:
    return max(0.35, img.shape[1] / 1200)


def _text_height(img: NDArray) -> int:
    (_, h), base = cv2.getTextSize("Ag", cv2.FONT_HERSHEY_SIMPLEX, _text_scale(img), 1)
    return h + base


def _label(img: NDArray, text: str, org: tuple[int, int], colour: tuple[int, int, int]) -> None:
    """Text with a dark backing box so it reads on any image."""
    scale = _text_scale(img)
    thick = max(1, int(round(scale * 1.6)))
    (w, h), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, thick)
    x, y = org
    cv2.rectangle(img, (x - 3, y - 3), (x + w + 3, y + h + base + 3), (30, 30, 30), -1)
    cv2.putText(img, text, (x, y + h), cv2.FONT_HERSHEY_SIMPLEX, scale, colour, thick, cv2.LINE_AA)


def blank_view(shape: tuple[int, int], message: str) -> NDArray:
    """A grey ``(H, W, 3)`` image saying ``message`` (a camera with no frame)."""
    h, w = shape
    img = np.full((h, w, 3), 90, dtype=np.uint8)
    _label(img, message, (max(4, w // 2 - 8 * len(message) // 2), h // 2), (230, 230, 230))
    return img


def tile_images(
    images: Sequence[NDArray], cell: tuple[int, int], cols: int | None = None, background: int = 40
) -> NDArray:
    """Lay images out in a grid of ``cell = (w, h)`` cells, aspect kept, centred.

    Parameters
    ----------
    images : sequence of (H, W, 3) uint8 arrays
    cell : (2,) int
        Cell width and height in pixels.
    cols : int, optional
        Columns; default ``ceil(sqrt(len(images)))``.

    Returns
    -------
    (rows * h, cols * w, 3) uint8 array
    """
    if not images:
        raise ValueError("images must not be empty")
    cols = cols or math.ceil(math.sqrt(len(images)))
    rows = math.ceil(len(images) / cols)
    cw, ch = cell
    out = np.full((rows * ch, cols * cw, 3), background, dtype=np.uint8)
    for i, im in enumerate(images):
        r, c = divmod(i, cols)
        s = min(cw / im.shape[1], ch / im.shape[0])
        w, h = max(1, int(im.shape[1] * s)), max(1, int(im.shape[0] * s))
        small = cv2.resize(im, (w, h), interpolation=cv2.INTER_AREA)
        y0, x0 = r * ch + (ch - h) // 2, c * cw + (cw - w) // 2
        out[y0 : y0 + h, x0 : x0 + w] = small
    return out
