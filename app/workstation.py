"""The review workstation window (PySide6 + VTK; the optional ``gui`` extra).

Layout, as in ``viz.screenshot.WindowLayout``: the interactive 3D scene top
left, the camera views with overlays top right, the six angle plots
(click to jump) and the readout of angles and bone lengths along the bottom,
and a timeline bar (play/pause, step, slider, jump-to-frame) under it all.
The 3D scene renders off screen into an image the window paints
(``_SceneView``): at half size while frames change or the mouse turns the
view, in full as soon as they stop.

Keys: Left/Right step one frame (with Shift ten), Space plays/pauses,
Home/End go to the first/last frame, Ctrl+O opens a session, Ctrl+S saves a
screenshot.  Application state lives in a ``ReviewModel``; the window only
listens to it.
"""

from __future__ import annotations

import logging
import os
import sys
import threading
import time
from concurrent.futures import CancelledError, Future, ThreadPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeout
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from limbscope.core.errors import LimbscopeError
from numpy.typing import NDArray

try:
    from PySide6 import QtCore, QtGui, QtWidgets
except ImportError as exc:  # the optional extra is missing
    raise LimbscopeError(
        f"the workstation needs the GUI extra ({exc.name} is not installed): "
        "pip install 'limbscope[gui]'"
    ) from None
from limbscope.app.review_model import ReviewModel, open_review
from limbscope.viz.frame_source import FrameSource
from limbscope.viz.overlays import OverlayStyle, blank_view, draw_overlays
from limbscope.viz.plots import READOUT_LABELS, AnglePlots, readout_footer, readout_values
from limbscope.viz.scene import ReviewScene, SceneStyle

# plain VTK (viz.scene), not pyvistaqt: pyvistaqt imports pyvista.plotting and with it
# matplotlib, about 2 s of launch
from vtkmodules.util.numpy_support import vtk_to_numpy
from vtkmodules.vtkCommonCore import vtkUnsignedCharArray
from vtkmodules.vtkInteractionStyle import vtkInteractorStyleTrackballCamera
from vtkmodules.vtkRenderingCore import vtkRenderWindow
from vtkmodules.vtkRenderingUI import vtkGenericRenderWindowInteractor

__all__ = ["Workstation", "run_workstation"]

log = logging.getLogger(__name__)

_KEYS_HELP = (
    "Left / Right: previous / next frame (with Shift: 10 frames)\n"
    "Space: play / pause\nHome / End: first / last frame\n"
    "E: engine 2D stage for this frame\nCtrl+O: open a session\nCtrl+S: save a screenshot\n\n"
    "3D view: left drag rotates, right drag or wheel zooms, middle drag pans.\n"
    "Angle plots: click to jump to that time."
)
_STEP_KEYS = {QtCore.Qt.Key.Key_Right: 1, QtCore.Qt.Key.Key_Left: -1}


def _fit_size(box: tuple[int, int], w: int, h: int) -> tuple[int, int]:
    """Size a ``w x h`` image is shown at in a ``box = (width, height)`` (aspect kept)."""
    sc = min(box[0] / w, box[1] / h)
    return max(1, round(w * sc)), max(1, round(h * sc))


def _fit(img: NDArray | None, box: tuple[int, int]) -> NDArray | None:
    """``img`` resized to fit ``box = (width, height)`` (aspect kept); ``None`` stays ``None``."""
    if img is None:
        return None
    h, w = img.shape[:2]
    size = _fit_size(box, w, h)
    if abs(size[0] - w) <= 1 and abs(size[1] - h) <= 1:
        return img
    # bilinear down to half size (area averaging at non-integer ratios costs ~5x more)
    interp = cv2.INTER_AREA if size[0] < w / 2 else cv2.INTER_LINEAR
    return cv2.resize(img, size, interpolation=interp)


class _ImageView(QtWidgets.QWidget):
    """Shows a numpy BGR image centred and fitted (aspect kept); reports clicks in image pixels.

    Unlike a ``QLabel`` pixmap, a new image repaints only this widget (no
    layout pass, no pixmap conversion) and, when the caller says which
    rectangles changed, only those.  ``fit`` resizes an image to the widget
    with OpenCV; a widget resized since shows its image scaled by Qt until
    the next one comes.
    """

    clicked = QtCore.Signal(float, float)
    BACKGROUND = QtGui.QColor(40, 40, 40)

    def __init__(self, parent: QtWidgets.QWidget | None = None) -> None:
        super().__init__(parent)
        self.setMinimumSize(80, 60)
        self.setSizePolicy(
            QtWidgets.QSizePolicy.Policy.Ignored, QtWidgets.QSizePolicy.Policy.Ignored
        )
        self.setAttribute(QtCore.Qt.WidgetAttribute.WA_OpaquePaintEvent)
        self._shape: tuple[int, int] = (1, 1)  # (h, w) of the image clicks are reported in
        self._img: NDArray | None = None  # what is shown (BGR)
        self._buf: NDArray | None = None  # the same as BGRA: the QImage reads this buffer
        self._qimg: QtGui.QImage | None = None
        self._note = ""

    # ------------------------------------------------------------ images
    def fit_size(self, w: int, h: int) -> tuple[int, int]:
        """Size an image of ``w x h`` is shown at (aspect kept)."""
        return _fit_size((self.width(), self.height()), w, h)

    def fit(self, img: NDArray | None) -> NDArray | None:
        """``img`` resized to fit the widget (aspect kept); ``None`` stays ``None``."""
        return _fit(img, (self.width(), self.height()))

    def show_image(
        self,
        img: NDArray,
        *,
        source_shape: tuple[int, int] | None = None,
        dirty: list[tuple[int, int, int, int]] | None = None,
    ) -> None:
        """Show BGR ``img`` (fitted with ``fit`` first unless it fits already).

        Parameters
        ----------
        source_shape : (h, w), optional
            The image clicks are reported in (default ``img``'s own shape).
        dirty : list of (x0, y0, x1, y1), optional
            The only pixels that differ from the image shown before (same
            size): just these are repainted.
        """
        src = img.shape[:2]
        img = np.ascontiguousarray(self.fit(img))
        h, w = img.shape[:2]
        same = self._img is not None and self._img.shape == img.shape and src == (h, w)
        self._img = img
        # 32-bit pixels, the window's own format (B, G, R, 255 in memory = Format_RGB32 on the
        # little-endian machines Qt runs on): Qt paints them without converting each repaint
        self._buf = cv2.cvtColor(img, cv2.COLOR_BGR2BGRA)
        self._qimg = QtGui.QImage(self._buf.data, w, h, 4 * w, QtGui.QImage.Format.Format_RGB32)
        self._shape = source_shape or src
        self._note = ""
        if dirty is not None and same:  # dirty boxes are in the (unscaled) image's pixels
            ox, oy = self._origin()
            for x0, y0, x1, y1 in dirty:
                self.update(ox + x0, oy + y0, x1 - x0 + 1, y1 - y0 + 1)
        else:
            self.update()

    def has_image(self) -> bool:
        """True once an image was shown."""
        return self._img is not None

    def set_note(self, text: str) -> None:
        """Write ``text`` in a corner over the image shown (e.g. 'decoding frame 12')."""
        if text != self._note:
            self._note = text
            self.update()

    def _origin(self) -> tuple[int, int]:
        h, w = self._img.shape[:2]
        return (self.width() - w) // 2, (self.height() - h) // 2

    def _target(self) -> QtCore.QRect:
        h, w = self._img.shape[:2]
        if w <= self.width() and h <= self.height():
            ox, oy = self._origin()
            return QtCore.QRect(ox, oy, w, h)
        fw, fh = self.fit_size(w, h)
        return QtCore.QRect((self.width() - fw) // 2, (self.height() - fh) // 2, fw, fh)

    def paintEvent(self, ev: QtGui.QPaintEvent) -> None:  # noqa: N802 (Qt API)
        p = QtGui.QPainter(self)
        if self._qimg is None:
            p.fillRect(self.rect(), self.BACKGROUND)
            return
        target = self._target()
        outside = QtGui.QRegion(self.rect()).subtracted(QtGui.QRegion(target))
        for r in outside.intersected(ev.region()):
            p.fillRect(r, self.BACKGROUND)
        if target.size() == self._qimg.size():
            r = ev.rect().intersected(target)  # only what needs repainting
            p.drawImage(r.topLeft(), self._qimg, r.translated(-target.topLeft()))
        else:
            p.setRenderHint(QtGui.QPainter.RenderHint.SmoothPixmapTransform)
            p.drawImage(target, self._qimg)
        if self._note:
            fm = p.fontMetrics()
            box = fm.boundingRect(self._note).adjusted(-4, -3, 4, 3)
            box.moveTopLeft(target.topLeft() + QtCore.QPoint(6, 6))
            p.fillRect(box, QtGui.QColor(30, 30, 30, 220))
            p.setPen(QtGui.QColor(235, 235, 235))
            p.drawText(box, QtCore.Qt.AlignmentFlag.AlignCenter, self._note)

    def mousePressEvent(self, ev: QtGui.QMouseEvent) -> None:  # noqa: N802 (Qt API)
        if self._img is None:
            return
        t = self._target()
        pos = ev.position()
        h, w = self._shape
        self.clicked.emit((pos.x() - t.x()) * w / t.width(), (pos.y() - t.y()) * h / t.height())


class _SceneView(QtWidgets.QWidget):
    """The interactive 3D view: VTK renders off screen and the widget paints the image.

    VTK's own Qt widget renders into a native GL window, and in software GL
    (Mesa llvmpipe, what a machine without a GPU driver has) every frame then
    pays for full-window copies (VTK's framebuffer to the window's, its depth
    with a shader pass, the buffer swap to the X server): about as much again
    as drawing the scene.  Off screen, a frame is drawn into VTK's framebuffer
    and read back once; Qt paints it like any image.

    ``render(preview=True)`` (frame changes while stepping or playing) draws
    the scene at ``PREVIEW_SCALE`` of the size (fonts scaled alike) and
    shows it enlarged; when no other frame follows within ``IDLE_MS`` the
    view is rendered again at full size, so what stays on screen is the full
    image.  Mouse buttons and the wheel drive a VTK interactor (trackball
    camera by default, ``interactor.SetInteractorStyle``), previewed the same
    way while a button is held or the wheel turns; keys are left to the
    window.
    """

    PREVIEW_SCALE = 0.5
    IDLE_MS = 120

    def __init__(self, parent: QtWidgets.QWidget | None = None) -> None:
        super().__init__(parent)
        self.setAttribute(QtCore.Qt.WidgetAttribute.WA_OpaquePaintEvent)
        self.setFocusPolicy(QtCore.Qt.FocusPolicy.WheelFocus)
        self.setSizePolicy(
            QtWidgets.QSizePolicy.Policy.Expanding, QtWidgets.QSizePolicy.Policy.Expanding
        )
        self.setMinimumSize(120, 90)
        rw = vtkRenderWindow()
        rw.SetOffScreenRendering(1)
        rw.SetMultiSamples(0)  # no anti-aliasing: MSAA multiplies a software-GL render
        # the image is read from VTK's render framebuffer: no copy to a display buffer
        rw.SetSwapBuffers(0)
        self.render_window = rw
        self.interactor = vtkGenericRenderWindowInteractor()
        self.interactor.SetRenderWindow(rw)
        self.interactor.SetInteractorStyle(vtkInteractorStyleTrackballCamera())
        self.interactor.Enable()  # (Initialize would also render an empty window)
        # the interactor's renders (camera moved by the mouse) come here: previews while a
        # button is held or the wheel turns, the full image when the button is released
        self.interactor.EnableRenderOff()
        self.interactor.AddObserver("RenderEvent", self._on_interactor_render)
        self._pixels = vtkUnsignedCharArray()
        self._buf: NDArray | None = None  # BGRA, what ``_qimg`` shows
        self._qimg: QtGui.QImage | None = None
        self._region: tuple[int, int] | None = None  # (w, h) of a preview being rendered
        self._dpi = rw.GetDPI()
        self.renders = 0  # full-size renders shown
        self.previews = 0  # preview renders shown
        self.preview_shown = False  # the image shown is a preview (a full render is due)
        self._idle = QtCore.QTimer(self)
        self._idle.setSingleShot(True)
        self._idle.setInterval(self.IDLE_MS)
        self._idle.timeout.connect(self.render)
        rw.AddObserver("EndEvent", self._on_rendered)
        self._button = QtCore.Qt.MouseButton.NoButton
        self._wheel = 0
        self._dirty = False  # resized since the last render
        self._wheeling = False  # a wheel event is being handled

    # ---------------------------------------------------------------- render
    def _pixel_ratio(self) -> float:
        return float(self.devicePixelRatioF())

    def render(self, *, preview: bool = False) -> None:
        """Render the scene now (a reduced-size preview with ``preview``) and repaint."""
        rw = self.render_window
        self._dirty = False
        w, h = rw.GetSize()
        s = self.PREVIEW_SCALE
        if not preview or s >= 1 or w < 64 or h < 64:
            self._idle.stop()
            rw.Render()
            return
        pw, ph = max(1, round(w * s)), max(1, round(h * s))
        rens = rw.GetRenderers()
        rens = [rens.GetItemAsObject(i) for i in range(rens.GetNumberOfItems())]
        viewports = [r.GetViewport() for r in rens]
        # the renderers draw into the lower-left (pw x ph) corner of the framebuffer, at
        # fonts scaled alike; the rest of the framebuffer is neither cleared nor read
        for r, (x0, y0, x1, y1) in zip(rens, viewports, strict=True):
            r.SetViewport(x0 * pw / w, y0 * ph / h, x1 * pw / w, y1 * ph / h)
        rw.SetDPI(max(1, round(self._dpi * s)))
        self._region = (pw, ph)
        try:
            rw.Render()
        finally:
            self._region = None
            for r, vp in zip(rens, viewports, strict=True):
                r.SetViewport(*vp)
            rw.SetDPI(self._dpi)
        self._idle.start()  # the full image once the frames stop changing

    def _on_interactor_render(self, *_: object) -> None:
        self.render(preview=self._button != QtCore.Qt.MouseButton.NoButton or self._wheeling)

    def _on_rendered(self, *_: object) -> None:
        """After every VTK render (ours or the interactor's): read the image and repaint."""
        rw = self.render_window
        w, h = rw.GetSize()
        pw, ph = self._region or (w, h)
        if w < 1 or h < 1:
            return
        rw.GetRGBACharPixelData(0, 0, pw - 1, ph - 1, 0, self._pixels)
        rgba = vtk_to_numpy(self._pixels).reshape(ph, pw, 4)
        # bottom-up RGBA -> top-down B, G, R, 255 (Format_RGB32: Qt paints it unconverted)
        bgra = cv2.flip(cv2.cvtColor(rgba, cv2.COLOR_RGBA2BGRA), 0)
        if self._region is not None:
            bgra = cv2.resize(bgra, (w, h), interpolation=cv2.INTER_LINEAR)
            self.previews += 1
        else:
            self.renders += 1
        self.preview_shown = self._region is not None
        self._buf = bgra
        self._qimg = QtGui.QImage(self._buf.data, w, h, 4 * w, QtGui.QImage.Format.Format_RGB32)
        self._qimg.setDevicePixelRatio(self._pixel_ratio())
        self.update()

    def image(self) -> NDArray | None:
        """The image shown, RGB (tests)."""
        return None if self._buf is None else self._buf[..., 2::-1].copy()

    def paintEvent(self, ev: QtGui.QPaintEvent) -> None:  # noqa: N802 (Qt API)
        p = QtGui.QPainter(self)
        if self._qimg is None:
            p.fillRect(self.rect(), _ImageView.BACKGROUND)
            return
        p.drawImage(QtCore.QPointF(0, 0), self._qimg)
        size = self._qimg.deviceIndependentSize()
        if size.width() < self.width() or size.height() < self.height():  # resized, not yet drawn
            outside = QtGui.QRegion(self.rect()).subtracted(
                QtGui.QRegion(0, 0, int(size.width()), int(size.height()))
            )
            for r in outside:
                p.fillRect(r, _ImageView.BACKGROUND)

    def resizeEvent(self, ev: QtGui.QResizeEvent) -> None:  # noqa: N802 (Qt API)
        r = self._pixel_ratio()
        w, h = max(1, round(r * self.width())), max(1, round(r * self.height()))
        self._dpi = max(1, round(72 * r))
        self.render_window.SetDPI(self._dpi)
        self.interactor.UpdateSize(w, h)  # the render window's size too
        self.interactor.ConfigureEvent()
        # render once the events in the queue are done (a frame change there renders anyway)
        self._dirty = True
        QtCore.QTimer.singleShot(0, self._render_if_resized)

    def _render_if_resized(self) -> None:
        if self._dirty and self.render_window.GetRenderers().GetNumberOfItems():
            self.render()

    # ----------------------------------------------------------------- mouse
    def _event_info(self, ev: QtGui.QMouseEvent | QtGui.QWheelEvent, repeat: int = 0) -> None:
        mods = ev.modifiers()
        ctrl = bool(mods & QtCore.Qt.KeyboardModifier.ControlModifier)
        shift = bool(mods & QtCore.Qt.KeyboardModifier.ShiftModifier)
        pos, r = ev.position(), self._pixel_ratio()
        x = round(pos.x() * r)
        y = round((self.height() - pos.y() - 1) * r)  # VTK counts rows from the bottom
        self.interactor.SetEventInformation(x, y, int(ctrl), int(shift), "\0", repeat, None)

    _PRESS = {
        QtCore.Qt.MouseButton.LeftButton: ("LeftButtonPressEvent", "LeftButtonReleaseEvent"),
        QtCore.Qt.MouseButton.RightButton: ("RightButtonPressEvent", "RightButtonReleaseEvent"),
        QtCore.Qt.MouseButton.MiddleButton: (
            "MiddleButtonPressEvent",
            "MiddleButtonReleaseEvent",
        ),
    }

    def mousePressEvent(self, ev: QtGui.QMouseEvent) -> None:  # noqa: N802 (Qt API)
        names = self._PRESS.get(ev.button())
        if names is None:
            return
        self.setFocus(QtCore.Qt.FocusReason.MouseFocusReason)
        self._event_info(ev, int(ev.type() == QtCore.QEvent.Type.MouseButtonDblClick))
        self._button = ev.button()
        getattr(self.interactor, names[0])()

    def mouseReleaseEvent(self, ev: QtGui.QMouseEvent) -> None:  # noqa: N802 (Qt API)
        names = self._PRESS.get(self._button)
        if names is None:
            return
        self._event_info(ev)
        self._button = QtCore.Qt.MouseButton.NoButton
        getattr(self.interactor, names[1])()
        if self.preview_shown:  # the camera moved: the last image in full
            self.render()

    def mouseMoveEvent(self, ev: QtGui.QMouseEvent) -> None:  # noqa: N802 (Qt API)
        self._event_info(ev)
        self.interactor.MouseMoveEvent()

    def wheelEvent(self, ev: QtGui.QWheelEvent) -> None:  # noqa: N802 (Qt API)
        self._wheel += ev.angleDelta().y()
        self._event_info(ev)
        self._wheeling = True  # previews; the full image once the wheel rests (idle timer)
        try:
            while abs(self._wheel) >= 120:  # one VTK wheel step per notch
                if self._wheel > 0:
                    self.interactor.MouseWheelForwardEvent()
                    self._wheel -= 120
                else:
                    self.interactor.MouseWheelBackwardEvent()
                    self._wheel += 120
        finally:
            self._wheeling = False

    def close_view(self) -> None:
        """Release the render window (the window is closing)."""
        self._idle.stop()
        self.render_window.RemoveAllObservers()
        self.render_window.Finalize()


class _Readout(QtWidgets.QWidget):
    """The current frame's angles and bone lengths, one plain-text label per value.

    A rich-text label re-lays out its whole HTML table on every frame (about
    8 ms); here a frame change sets only the labels whose text changed, and
    their fixed column keeps the layout still.
    """

    GAP = QtGui.QColor(204, 51, 51)

    def __init__(self, parent: QtWidgets.QWidget | None = None) -> None:
        super().__init__(parent)
        self.setMinimumWidth(180)
        self.setSizePolicy(
            QtWidgets.QSizePolicy.Policy.Ignored, QtWidgets.QSizePolicy.Policy.Ignored
        )
        grid = QtWidgets.QGridLayout(self)
        grid.setContentsMargins(6, 4, 6, 4)
        grid.setVerticalSpacing(1)
        self._title = QtWidgets.QLabel(self)
        bold = self._title.font()
        bold.setBold(True)
        self._title.setFont(bold)
        self._when = QtWidgets.QLabel(self)
        grid.addWidget(self._title, 0, 0, 1, 2)
        grid.addWidget(self._when, 1, 0, 1, 2)
        self._values: dict[str, QtWidgets.QLabel] = {}
        names = READOUT_LABELS
        width = self.fontMetrics().horizontalAdvance("-888.8\N{DEGREE SIGN}") + 6
        for r, (key, text) in enumerate(names, start=2):
            grid.addWidget(QtWidgets.QLabel(text, self), r, 0)
            val = QtWidgets.QLabel(self)
            val.setAlignment(QtCore.Qt.AlignmentFlag.AlignRight)
            val.setFixedWidth(width)  # a value of another width must not re-lay out the grid
            grid.addWidget(val, r, 1)
            self._values[key] = val
        self._missing = QtWidgets.QLabel(self)
        self._missing.setWordWrap(True)
        grid.addWidget(self._missing, len(names) + 2, 0, 1, 2)
        grid.setRowStretch(len(names) + 3, 1)
        grid.setColumnStretch(0, 1)
        for lab in (self._missing, *self._values.values()):
            lab.setSizePolicy(
                QtWidgets.QSizePolicy.Policy.Ignored, lab.sizePolicy().verticalPolicy()
            )
        self._set_colour(self._missing, True)

    @staticmethod
    def _set(lab: QtWidgets.QLabel, text: str) -> None:
        if lab.text() != text:
            lab.setText(text)

    def _set_colour(self, lab: QtWidgets.QLabel, gap: bool) -> None:
        if lab.property("gap") == gap:
            return
        lab.setProperty("gap", gap)
        pal = lab.palette()
        colour = self.GAP if gap else self.palette().color(QtGui.QPalette.ColorRole.WindowText)
        pal.setColor(QtGui.QPalette.ColorRole.WindowText, colour)
        lab.setPalette(pal)

    def show_frame(self, g: Any, title: str) -> None:
        """Show frame geometry ``g``'s angles and lengths ('gap' in red where undefined)."""
        self._set(self._title, title)
        self._set(self._when, f"frame {g.frame}   t = {g.time_s:.2f} s")
        for key, _, text in readout_values(g, "\N{DEGREE SIGN}"):
            self._set(self._values[key], text or "gap")
            self._set_colour(self._values[key], text is None)
        self._set(self._missing, "\n".join(readout_footer(g)))

    def text(self) -> str:
        """Everything shown, one label a line (tests)."""
        labs = self.findChildren(QtWidgets.QLabel)
        return "\n".join(lab.text() for lab in labs)


class Workstation(QtWidgets.QMainWindow):
    """The review window for one ``ReviewModel``.

    Camera frames not yet in memory are decoded on a worker thread; their
    views say "decoding" until then, so the window never blocks on video.

    Parameters
    ----------
    model : ReviewModel
    prefetch : bool
        Decode every camera frame into memory in a background thread.

    Attributes
    ----------
    frames_shown : int
        Completed frame updates (the benchmark and tests wait on it).
    views_shown : int
        Frame updates whose camera views were drawn from decoded images.
    """

    _images_ready = QtCore.Signal(int, int)  # generation, frame
    _frames_opened = QtCore.Signal(int, object)  # generation, FrameSource
    _decode_failed = QtCore.Signal(int, str)

    def __init__(self, model: ReviewModel, *, prefetch: bool = True) -> None:
        super().__init__()
        self.frames_shown = 0
        self.views_shown = 0
        self._pending: set[int] = set()
        self._generation = 0  # bumped per model: late results of an old one are dropped
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="limbscope-decode")
        self._draw_pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="limbscope-draw")
        self._images_ready.connect(self._on_images_ready)
        self._frames_opened.connect(self._on_frames_opened)
        self._decode_failed.connect(self._on_decode_failed)
        self.last_update_s = 0.0
        self._first_row = True  # the next frame shown is its session's first (drawn in full)
        self._width_ready: Future = Future()
        self._prefetch = prefetch
        self._thread: threading.Thread | None = None
        self._prefetched = threading.Event()
        self.model: ReviewModel | None = None
        self.scene: ReviewScene | None = None
        self.frames: FrameSource | None = None
        self._plots: AnglePlots | None = None
        self._plots_row: int | None = None
        self._observations: dict[str, Any] = {}
        self._observations_frame: int | None = None
        self._timer = QtCore.QTimer(self)
        self._timer.timeout.connect(self._tick)
        self._relayout = QtCore.QTimer(self)  # redraw the 2D panels once a resize settles
        self._relayout.setSingleShot(True)
        self._relayout.setInterval(150)
        self._relayout.timeout.connect(self._on_resized)
        self._build_ui()
        self.set_model(model)

    # ------------------------------------------------------------------ layout
    def _build_ui(self) -> None:
        self.setWindowTitle("limbscope review")
        # The 3D view renders off screen into an image Qt paints (_SceneView): no GL window
        # in the widget tree (a QOpenGLWidget makes Qt compose the WHOLE window with OpenGL
        # on every repaint), no per-frame window copies in software GL, and a reduced-size
        # preview while frames change.  The scene renders when the frame or the view changes.
        # VTK's one-letter keys (e quits, w wireframe ...) never reach it: keys are the window's.
        self.view3d = _SceneView(self)
        self.render_window = self.view3d.render_window
        self.view3d.installEventFilter(self)
        self.camera_grid = QtWidgets.QWidget(self)
        self.camera_layout = QtWidgets.QGridLayout(self.camera_grid)
        self.camera_layout.setContentsMargins(0, 0, 0, 0)
        self.camera_layout.setSpacing(2)
        self.camera_labels: dict[str, _ImageView] = {}
        self.plots_label = _ImageView(self)
        self.plots_label.clicked.connect(self._plot_clicked)
        self.readout = _Readout(self)
        top = QtWidgets.QSplitter(QtCore.Qt.Orientation.Horizontal)
        top.addWidget(self.view3d)
        top.addWidget(self.camera_grid)
        top.setSizes([550, 450])
        bottom = QtWidgets.QSplitter(QtCore.Qt.Orientation.Horizontal)
        bottom.addWidget(self.plots_label)
        bottom.addWidget(self.readout)
        bottom.setSizes([750, 250])
        split = QtWidgets.QSplitter(QtCore.Qt.Orientation.Vertical)
        split.addWidget(top)
        split.addWidget(bottom)
        split.setSizes([660, 340])
        central = QtWidgets.QWidget(self)
        lay = QtWidgets.QVBoxLayout(central)
        lay.setContentsMargins(4, 4, 4, 4)
        lay.addWidget(split, 1)
        lay.addLayout(self._timeline())
        self.setCentralWidget(central)
        self._menus()

    def _timeline(self) -> QtWidgets.QHBoxLayout:
        bar = QtWidgets.QHBoxLayout()
        self.play_button = QtWidgets.QPushButton("Play")
        self.play_button.setCheckable(True)
        self.play_button.toggled.connect(self.set_playing)
        back = QtWidgets.QPushButton("<")
        back.clicked.connect(lambda: self._step(-1))
        fwd = QtWidgets.QPushButton(">")
        fwd.clicked.connect(lambda: self._step(1))
        for b in (self.play_button, back, fwd):
            b.setFocusPolicy(QtCore.Qt.FocusPolicy.NoFocus)
        self.slider = QtWidgets.QSlider(QtCore.Qt.Orientation.Horizontal)
        self.slider.valueChanged.connect(self._slider_moved)
        self.jump_box = QtWidgets.QSpinBox()
        self.jump_box.setPrefix("frame ")
        self.jump_box.setKeyboardTracking(False)
        self.jump_box.editingFinished.connect(self._jump)
        self.time_label = QtWidgets.QLabel("")
        self.time_label.setFixedWidth(  # a changing width would re-lay out the bar per frame
            self.time_label.fontMetrics().horizontalAdvance("t = 00000.00 s") + 8
        )
        for w in (self.play_button, back, fwd):
            bar.addWidget(w)
        bar.addWidget(self.slider, 1)
        bar.addWidget(self.jump_box)
        bar.addWidget(self.time_label)
        return bar

    def _menus(self) -> None:
        file_menu = self.menuBar().addMenu("&File")
        act = file_menu.addAction("&Open session...")
        act.setShortcut(QtGui.QKeySequence.StandardKey.Open)
        act.triggered.connect(self._open_dialog)
        act = file_menu.addAction("&Save screenshot...")
        act.setShortcut(QtGui.QKeySequence.StandardKey.Save)
        act.triggered.connect(self._screenshot_dialog)
        file_menu.addSeparator()
        act = file_menu.addAction("&Quit")
        act.setShortcut(QtGui.QKeySequence.StandardKey.Quit)
        act.triggered.connect(self.close)
        view_menu = self.menuBar().addMenu("&View")
        act = view_menu.addAction("Show the whole &rig")
        act.triggered.connect(lambda: (self.scene.view_whole_rig(), self.view3d.render()))
        self.ghosts_action = view_menu.addAction("&Ghosts of frames -5, +5")
        self.truth_action = view_menu.addAction("Phantom ground &truth")
        for a, key in ((self.ghosts_action, "ghosts"), (self.truth_action, "truth")):
            a.setCheckable(True)
            a.setChecked(True)
            a.toggled.connect(lambda on, key=key: self._set_layer(key, on))
        act = view_menu.addAction("&Engine 2D stage for this frame")
        act.setShortcut(QtGui.QKeySequence("E"))
        act.triggered.connect(self.show_engine_2d)
        act = view_menu.addAction("&Reset 3D view")
        act.triggered.connect(lambda: (self.scene.reset_view(), self.view3d.render()))

        help_menu = self.menuBar().addMenu("&Help")
        help_menu.addAction("&Keys and mouse").triggered.connect(self._show_keys)

    # ------------------------------------------------------------------ model
    def set_model(self, model: ReviewModel) -> None:
        """Show ``model`` (rebuilds the scene and camera grid; used by File > Open).

        The 3D view, plots and readout come first; the camera videos are
        opened on a worker thread (``sync_plan`` counts every stream's frames
        by decoding it, the cameras in parallel) and their views are drawn
        when that is done.
        """
        if self.model is not None:
            self.model.disconnect(self._on_row)
            self.set_playing(False)
        self._stop_prefetch()
        if self.frames is not None:
            self.frames.close()  # the old session's videos
        self._generation += 1
        self._pending.clear()
        self._observations, self._observations_frame = {}, None
        self.model = model
        if self.scene is not None:
            self.scene.close()  # removes the old session's renderer from the window
        self.scene = ReviewScene(
            model.data,
            model.rig,
            truth=model.truth,
            render_window=self.render_window,
            style=SceneStyle(ghosts=(-5, 5)),
        )
        self.frames = None
        self._prefetched.clear()
        self._width_ready.cancel()  # (an old session's opener stops waiting)
        self._width_ready = Future()  # the camera views' width, once the window is laid out
        self._pool.submit(self._open_frames, self._generation, model, self._width_ready)
        for lab in self.camera_labels.values():
            lab.deleteLater()
        self.camera_labels = {}
        names = list(model.rig.names)
        cols = 1 if len(names) == 1 else 2
        for i, name in enumerate(names):
            lab = _ImageView(self.camera_grid)
            self.camera_layout.addWidget(lab, i // cols, i % cols)
            self.camera_labels[name] = lab
        self._plots, self._plots_row = None, None
        self._first_row = True
        self.slider.blockSignals(True)
        self.slider.setRange(0, model.n_rows - 1)
        self.slider.blockSignals(False)
        self.jump_box.setRange(int(model.data.frames.min()), int(model.data.frames.max()))
        self.setWindowTitle(f"limbscope review - {model.title}")
        model.connect(self._on_row)
        fps = float(model.session.acquisition.fps) or 15.0
        self._timer.setInterval(max(10, int(1000 / fps)))
        QtCore.QTimer.singleShot(0, lambda: self._on_row(model.row))

    def _open_frames(self, generation: int, model: ReviewModel, width_ready: Future) -> None:
        """Worker thread: open the session's videos (sync plan, readers) for ``set_model``.

        Then, once the window says how wide its camera views are (``_on_row``
        sets ``width_ready`` before the first 3D render), it decodes the frame
        shown first, while the GUI thread renders the 3D view: at launch the
        two no longer wait for each other.
        """
        try:
            model.warm_videos()  # counts the streams in parallel, unless open_review began it
            model.wait_videos()
            frames = FrameSource(model.session)
        except Exception as exc:  # reported in the window, not lost in the thread
            log.error("opening the camera videos failed: %s", exc)
            self._decode_failed.emit(-1, f"cannot open the camera videos: {exc}")
            return
        try:
            width = width_ready.result(timeout=10)
        except (CancelledError, FutureTimeout):  # closed or another session: views decode later
            width = False
        if width is not False and generation == self._generation:
            frames.set_max_width(width)
            k = model.frame
            try:
                frames.load(k)
            except Exception as exc:  # _decode tries again and reports it in the window
                log.error("decoding frame %d failed: %s", k, exc)
        self._frames_opened.emit(generation, frames)

    def _on_frames_opened(self, generation: int, frames: FrameSource) -> None:
        if generation != self._generation:
            frames.close()  # a session opened since
            return
        frames.set_max_width(self._view_width())
        self.frames = frames
        if self._prefetch:
            self._thread = threading.Thread(
                target=self._run_prefetch,
                args=(frames, self.model.row),
                name="limbscope-prefetch",
                daemon=True,
            )
        self._update_cameras(self.model.row, self.scene.data.frame(self.model.row))

    def _view_width(self) -> int | None:
        """Width to cache camera frames at: what the views show (None: full resolution)."""
        widths = [
            lab.fit_size(*self.model.rig[n].image_size)[0] for n, lab in self.camera_labels.items()
        ]
        full = max(self.model.rig[n].image_size[0] for n in self.camera_labels)
        w = max(widths, default=full)
        return None if w >= full else max(64, w)

    def _run_prefetch(self, frames: FrameSource, start: int) -> None:
        try:
            frames.prefetch(start)
        except Exception as exc:  # the views decode on demand instead
            log.error("prefetching camera frames failed: %s", exc)
        finally:
            self._prefetched.set()

    def wait_prefetched(self, timeout: float | None = None) -> bool:
        """Block until the background prefetch of camera frames has finished (benchmarks)."""
        return self._prefetched.wait(timeout)

    def _on_row(self, row: int) -> None:
        t0 = time.perf_counter()
        m = self.model
        if not self._width_ready.done():  # laid out by now: the video opener may decode
            self._width_ready.set_result(self._view_width())
        g = self.scene.set_frame(row)
        views = self._start_views(row, g)  # drawn while the 3D view renders
        # a preview while frames change (the full-size image follows when they stop); a
        # session's first frame is drawn in full
        self.view3d.render(preview=not self._first_row)
        self._first_row = False
        for w, v in ((self.slider, row), (self.jump_box, g.frame)):
            w.blockSignals(True)
            w.setValue(v)
            w.blockSignals(False)
        self.time_label.setText(f"t = {g.time_s:.2f} s")
        self._update_cameras(row, g, views)
        self._update_plots(row)
        self.readout.show_frame(g, m.title)
        self.last_update_s = time.perf_counter() - t0
        self.frames_shown += 1
        if m.playing and self.frames is not None:
            nxt = [r for r in (row + 1, row + 2) if r < m.n_rows]
            ks = [int(m.data.frames[r]) for r in nxt]
            ks = [k for k in ks if not self.frames.cached(k) and k not in self._pending]
            if ks:  # read ahead while playing: the next frames are decoded by the time they come
                self._pending.update(ks)
                self._pool.submit(self._read_ahead, self._generation, self.frames, ks)

    def _start_views(self, row: int, g: Any) -> Future | None:
        """Draw row ``row``'s camera views with overlays on a worker thread (None: not decoded).

        ``_on_row`` starts this before the 3D render and collects it after: the
        OpenCV drawing runs while VTK renders (both release the GIL).
        """
        m = self.model
        k = int(m.data.frames[row])
        if self.frames is None or not self.frames.cached(k):
            return None
        gt = None
        if m.truth is not None:
            try:
                gt = m.truth.frame(m.truth.row_of(g.frame))
            except ValueError:
                gt = None
        obs = self._observations if self._observations_frame == k else {}
        work = [
            (name, m.rig[name], (lab.width(), lab.height()), obs.get(name))
            for name, lab in self.camera_labels.items()
        ]
        frames, style = self.frames, OverlayStyle(thickness=2)

        def draw() -> dict[str, NDArray]:
            # at display size: crisp, cheap
            return {
                name: draw_overlays(
                    _fit(frames.image(name, k), box), cam, g, truth=gt, observation=ob, style=style
                )
                for name, cam, box, ob in work
            }

        return self._draw_pool.submit(draw)

    def _update_cameras(self, row: int, g: Any, views: Future | None = None) -> None:
        """Show row ``row``'s camera views: ``views`` from ``_start_views``, else drawn now."""
        m = self.model
        k = int(m.data.frames[row])
        if views is None:
            views = self._start_views(row, g)
        if views is None:
            # not decoded yet: say so now, decode off the GUI thread, redraw when ready
            what = "opening videos" if self.frames is None else f"decoding frame {k}"
            for name, lab in self.camera_labels.items():
                if lab.has_image():
                    lab.set_note(f"{name}: {what}...")  # the last frame stays until then
                else:
                    w, h = lab.fit_size(*m.rig[name].image_size)
                    lab.show_image(blank_view((h, w), f"{name}: {what}..."))
            if self.frames is not None and k not in self._pending:
                self._pending.add(k)
                self._pool.submit(self._decode, self._generation, self.frames, k)
            return
        for name, img in views.result().items():
            self.camera_labels[name].show_image(img)
        self.views_shown += 1
        if self._thread is not None and self._thread.ident is None:
            self._thread.start()  # after the first views: not competing with the launch

    def _decode(self, generation: int, frames: FrameSource, k: int) -> None:
        """Worker thread: decode frame set ``k`` unless the user has moved on.

        The cameras are read in parallel (OpenCV releases the GIL while decoding).
        """
        try:
            if generation == self._generation and self.model.frame == k:
                frames.load(k)
        except Exception as exc:  # reported in the window, not lost in the thread
            if generation == self._generation:
                log.error("decoding frame %d failed: %s", k, exc)
                self._decode_failed.emit(k, str(exc))
        finally:
            self._images_ready.emit(generation, k)

    def _read_ahead(self, generation: int, frames: FrameSource, ks: list[int]) -> None:
        """Worker thread: decode the frame sets playback shows next."""
        try:
            if generation == self._generation:
                for k in ks:
                    frames.load(k)
        except Exception as exc:  # reported in the window, not lost in the thread
            if generation == self._generation:
                log.error("reading ahead frames %s failed: %s", ks, exc)
                self._decode_failed.emit(ks[0], str(exc))
        finally:
            for k in ks:
                self._images_ready.emit(generation, k)

    def _on_images_ready(self, generation: int, k: int) -> None:
        if generation != self._generation:
            return
        self._pending.discard(k)
        if self.model.frame == k and self.frames is not None and self.frames.cached(k):
            self._update_cameras(self.model.row, self.scene.data.frame(self.model.row))

    def _on_decode_failed(self, k: int, message: str) -> None:
        where = "" if k < 0 else f"frame {k}: "
        self.statusBar().showMessage(f"{where}{message}", 10000)

    def _update_plots(self, row: int) -> None:
        lab = self.plots_label
        size = (max(200, lab.width()), max(120, lab.height()))
        old = self._plots_row
        if self._plots is None or self._plots.size != size:
            self._plots, old = AnglePlots(self.model.data, size), None
        # the curves stay: repaint only where the cursor and the values were and are now
        dirty = None
        if old is not None:
            dirty = self._plots.cursor_boxes(old) + self._plots.cursor_boxes(row)
        lab.show_image(self._plots.image(row), dirty=dirty)
        self._plots_row = row

    def resizeEvent(self, ev: QtGui.QResizeEvent) -> None:  # noqa: N802 (Qt API)
        super().resizeEvent(ev)
        self._relayout.start()

    def _on_resized(self) -> None:
        """The window was resized: redraw the 2D panels at their new size."""
        if self.model is None:
            return
        if self.frames is not None:
            w = self._view_width()
            cur = self.frames.max_width
            if (w is None) != (cur is None) or (w and cur and not 0.8 * cur <= w <= cur):
                # the views got bigger (blurry) or much smaller (memory): cache at the new size
                self._stop_prefetch()
                self.frames.set_max_width(w)
                self._prefetched.clear()
                if self._prefetch:
                    self._thread = threading.Thread(
                        target=self._run_prefetch,
                        args=(self.frames, self.model.row),
                        name="limbscope-prefetch",
                        daemon=True,
                    )
                    self._thread.start()
        g = self.scene.data.frame(self.model.row)
        self._update_cameras(self.model.row, g)
        self._update_plots(self.model.row)

    def _show_keys(self) -> None:
        QtWidgets.QMessageBox.information(self, "Keys", _KEYS_HELP)

    def _set_layer(self, key: str, on: bool) -> None:
        self.scene.set_layers(**{key: on})
        self.view3d.render()

    def show_engine_2d(self) -> None:
        """Re-run the engine's 2D stage on the current frame and overlay it (until it changes)."""
        from limbscope.app.snapshot import engine_observations

        QtWidgets.QApplication.setOverrideCursor(QtCore.Qt.CursorShape.WaitCursor)
        try:
            self._observations = engine_observations(self.model)
            self._observations_frame = self.model.frame
        except (LimbscopeError, ImportError) as exc:
            self.statusBar().showMessage(f"engine 2D stage unavailable: {exc}", 8000)
            return
        finally:
            QtWidgets.QApplication.restoreOverrideCursor()
        self._update_cameras(self.model.row, self.scene.data.frame(self.model.row))
        self.statusBar().showMessage(f"engine 2D stage of frame {self.model.frame}", 5000)

    # --------------------------------------------------------------- controls
    def _step(self, delta: int) -> None:
        self.model.step(delta)

    def _slider_moved(self, value: int) -> None:
        self.model.set_row(value)

    def _jump(self) -> None:
        try:
            self.model.jump_to_frame(self.jump_box.value())
        except LimbscopeError as exc:
            self.statusBar().showMessage(str(exc), 5000)

    def _plot_clicked(self, x: float, y: float) -> None:
        if self._plots is not None:
            row = self._plots.row_at(x, y)
            if row is not None:
                self.model.set_row(row)

    def set_playing(self, playing: bool) -> None:
        """Start or stop playback at the session's frame rate."""
        if self.model is None:
            return
        self.model.playing = bool(playing)
        if playing:
            self._timer.start()
        else:
            self._timer.stop()
        self.play_button.blockSignals(True)
        self.play_button.setChecked(bool(playing))
        self.play_button.setText("Pause" if playing else "Play")
        self.play_button.blockSignals(False)

    def _tick(self) -> None:
        self.model.advance()

    def _handle_key(self, ev: QtGui.QKeyEvent) -> bool:
        key = ev.key()
        shift = bool(ev.modifiers() & QtCore.Qt.KeyboardModifier.ShiftModifier)
        if key in _STEP_KEYS:
            self._step(_STEP_KEYS[key] * (10 if shift else 1))
        elif key == QtCore.Qt.Key.Key_Space:
            self.set_playing(not self.model.playing)
        elif key == QtCore.Qt.Key.Key_Home:
            self.model.set_row(0)
        elif key == QtCore.Qt.Key.Key_End:
            self.model.set_row(self.model.n_rows - 1)
        else:
            return False
        return True

    def keyPressEvent(self, ev: QtGui.QKeyEvent) -> None:  # noqa: N802 (Qt API)
        if not self._handle_key(ev):
            super().keyPressEvent(ev)

    def eventFilter(self, obj: QtCore.QObject, ev: QtCore.QEvent) -> bool:  # noqa: N802
        """Frame keys pressed over the 3D view step frames instead of reaching VTK."""
        if ev.type() == QtCore.QEvent.Type.KeyPress and self._handle_key(ev):
            return True
        return super().eventFilter(obj, ev)

    # ------------------------------------------------------------ open / save
    def _open_dialog(self) -> None:
        path = QtWidgets.QFileDialog.getExistingDirectory(self, "Open session folder")
        if path:
            self.open_session(path)

    def open_session(self, path: str | Path, results: str | Path | None = None) -> bool:
        """Load another session (errors go to a message box); True on success."""
        try:
            model = open_review(path, results, warm_videos=True)
        except LimbscopeError as exc:
            QtWidgets.QMessageBox.warning(self, "Cannot open session", str(exc))
            return False
        self.set_model(model)
        return True

    def _screenshot_dialog(self) -> None:
        default = f"{self.model.session.subject.id}_frame{self.model.frame}.png"
        path, _ = QtWidgets.QFileDialog.getSaveFileName(
            self, "Save screenshot", default, "PNG images (*.png)"
        )
        if path:
            self.save_screenshot(path)

    def save_screenshot(self, path: str | Path) -> Path:
        """Save the window as shown (3D view included) to a PNG."""
        from limbscope.viz.screenshot import write_png

        self.view3d.render()  # full size, whatever was shown
        img = self.grab().toImage().convertToFormat(QtGui.QImage.Format.Format_RGB888)
        w, h = img.width(), img.height()
        arr = np.frombuffer(img.constBits(), np.uint8).reshape(h, img.bytesPerLine())[:, : 3 * w]
        out = write_png(path, np.ascontiguousarray(arr.reshape(h, w, 3)[..., ::-1]))
        self.statusBar().showMessage(f"saved {out}", 5000)
        return out

    # ----------------------------------------------------------------- close
    def _stop_prefetch(self) -> None:
        if self.frames is not None:
            self.frames.stop()
        if self._thread is not None:
            if self._thread.is_alive():
                self._thread.join(timeout=5)
            self._thread = None
        if self.frames is not None:
            self.frames.resume()

    def closeEvent(self, ev: QtGui.QCloseEvent) -> None:  # noqa: N802 (Qt API)
        self._timer.stop()
        self._relayout.stop()
        self._generation += 1
        self._width_ready.cancel()
        self._pool.shutdown(wait=True, cancel_futures=True)
        self._draw_pool.shutdown(wait=True)
        self._stop_prefetch()
        if self.frames is not None:
            self.frames.close()
        if self.model is not None:
            self.model.disconnect(self._on_row)
        if self.scene is not None:
            self.scene.close()
        self.view3d.close_view()
        super().closeEvent(ev)


def _check_display() -> None:
    """Refuse clearly (instead of Qt aborting the process) when there is no display."""
    if sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY")
        or os.environ.get("WAYLAND_DISPLAY")
        or os.environ.get("QT_QPA_PLATFORM")
    ):
        raise LimbscopeError(
            "no display to open the workstation on (DISPLAY is not set); "
            "use --screenshot PNG, or run it under xvfb-run"
        )


def run_workstation(model: ReviewModel, argv: list[str] | None = None) -> int:
    """Open the window on ``model`` and run the Qt event loop; returns its exit code.

    Raises
    ------
    LimbscopeError
        When there is no display to show it on.
    """
    _check_display()
    app = QtWidgets.QApplication.instance() or QtWidgets.QApplication(argv or ["limbscope"])
    win = Workstation(model)
    win.resize(1600, 950)
    win.show()
    return int(app.exec())
