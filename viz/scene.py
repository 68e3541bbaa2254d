"""The 3D review scene: bones, joint cross-sections, cameras and floor for one frame.

``ReviewScene`` builds every actor once and ``set_frame`` only moves them
(bone actors get a new user matrix, ring and axis polylines get new points
in place), so stepping through a session costs one render.  It draws into a
VTK render window: an off-screen one it owns (screenshots, reports, tests)
or the workstation's Qt one (``render_window``), to which it adds its own
renderer.

The scene is built from ``vtkmodules`` classes directly, not pyvista:
``pyvista.plotting`` imports matplotlib (``pyplot`` included) at import
time, about 2 s of the workstation's launch for nothing the scene uses.

Bones follow FORMATS.md "Bone ends" (thesis 4.9): the humerus from the
humeral head to the olecranon point, the radius from the elbow centre to the
thumb-side wrist focus, the ulna from the olecranon point to the other focus.
Joint cross-sections are the estimated ellipses (thesis 4.8) drawn as rings
with their major axes.
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

# the OpenGL and FreeType modules register the render window and text implementations
import vtkmodules.vtkRenderingFreeType  # noqa: F401
import vtkmodules.vtkRenderingOpenGL2  # noqa: F401
from limbscope.viz.review_data import (
    BONE_COLOUR,
    BONES,
    CAMERA_COLOUR,
    GAP_COLOUR,
    GHOST_COLOUR,
    JOINT_COLOURS,
    JOINTS,
    TRUTH_COLOUR,
    FrameGeometry,
    ReviewData,
    gap_reason,
    percentile,
)
from numpy.typing import NDArray
from vtkmodules.util.numpy_support import numpy_to_vtk, numpy_to_vtkIdTypeArray, vtk_to_numpy
from vtkmodules.vtkCommonCore import vtkPoints
from vtkmodules.vtkCommonDataModel import vtkCellArray, vtkPolyData
from vtkmodules.vtkCommonMath import vtkMatrix4x4
from vtkmodules.vtkFiltersSources import vtkArrowSource, vtkSphereSource
from vtkmodules.vtkRenderingCore import (
    vtkActor,
    vtkBillboardTextActor3D,
    vtkLightKit,
    vtkPolyDataMapper,
    vtkRenderer,
    vtkRenderWindow,
    vtkTextActor,
    vtkWindowToImageFilter,
)

__all__ = [
    "SceneStyle",
    "ReviewScene",
    "PolyLine",
    "PlacedLine",
    "ring_matrix",
    "actor_matrix",
    "bone_mesh",
    "ring_points",
    "frustum_lines",
]

RING_POINTS = 72
# Bone shape in units of the bone's length (a long bone's shaft is about a
# tenth of its length across, its ends about a sixth): (shaft radius at the
# proximal and distal end, knob radius at the proximal and distal end).
BONE_SHAPES = {
    "humerus": (0.050, 0.040, 0.085, 0.070),
    "radius": (0.035, 0.045, 0.050, 0.075),
    "ulna": (0.040, 0.030, 0.075, 0.045),
}
# CSS colours the scene used by name under pyvista (``pyvista.Color``)
_RED, _GREEN, _BLUE = (1.0, 0.0, 0.0), (0.0, 128 / 255, 0.0), (0.0, 0.0, 1.0)
_BACKGROUND = (0xEF / 255, 0xF2 / 255, 0xF6 / 255)  # the middle of the former white-#dfe6ee
_SPECULAR_POWER = 100.0  # pyvista's default, kept so the bones look as before


@dataclass(frozen=True)
class SceneStyle:
    """Rendering options of a ``ReviewScene``.

    Attributes
    ----------
    ghosts : sequence of int
        Frame offsets drawn as faint skeletons (e.g. ``(-5, 5)``); empty for none.
    show_cameras, show_floor : bool
    fast : bool
        No anti-aliasing, coarse meshes: for tests and thumbnails.
    gap_marker_frames : int
        A joint missing in this frame is marked where it was last seen, if that
        is at most this many frames away (further away it would mislead).
    """

    ghosts: Sequence[int] = ()
    show_cameras: bool = True
    show_floor: bool = True
    fast: bool = False
    gap_marker_frames: int = 15


# ------------------------------------------------------------ VTK plumbing
def _polydata(
    points: NDArray,
    *,
    lines: NDArray | None = None,
    polys: NDArray | None = None,
    normals: NDArray | None = None,
) -> tuple[vtkPolyData, NDArray]:
    """A ``vtkPolyData`` whose points are a float64 numpy array shared with VTK.

    ``lines`` / ``polys`` are VTK's legacy cell lists (``[n, i0, ..., n, ...]``).
    Returns the polydata and the (N, 3) array; writing into the array and
    calling ``Modified`` on the points moves them without new VTK objects.
    """
    arr = np.array(points, dtype=np.float64, copy=True).reshape(-1, 3)
    pts = vtkPoints()
    pts.SetData(numpy_to_vtk(arr, deep=False))  # keeps a reference to ``arr``
    poly = vtkPolyData()
    poly.SetPoints(pts)
    for cells, setter in ((lines, poly.SetLines), (polys, poly.SetPolys)):
        if cells is None:
            continue
        cells = np.asarray(cells, dtype=np.int64)
        ca = vtkCellArray()
        ca.ImportLegacyFormat(numpy_to_vtkIdTypeArray(cells, deep=True))
        setter(ca)
    if normals is not None:
        nv = numpy_to_vtk(np.ascontiguousarray(normals, dtype=np.float32), deep=True)
        nv.SetName("Normals")
        poly.GetPointData().SetNormals(nv)
    return poly, arr


class PolyLine:
    """Line geometry whose points move in place (rings, axes, ghosts, truth bones).

    Attributes
    ----------
    polydata : vtkPolyData
    points : (N, 3) float array
        The points VTK draws; assigning a same-shaped array moves them.
    """

    def __init__(self, points: NDArray, lines: NDArray) -> None:
        self.polydata, self._arr = _polydata(points, lines=lines)

    @property
    def points(self) -> NDArray:
        return self._arr

    @points.setter
    def points(self, value: NDArray) -> None:
        self._arr[:] = np.asarray(value, dtype=np.float64).reshape(self._arr.shape)
        self.polydata.GetPoints().Modified()


class PlacedLine:
    """Fixed line geometry placed in the world by its actor's matrix (rings, axes, truth bones).

    Moving it sets a 4x4 matrix: VTK keeps the uploaded points, where
    assigning new points to a ``PolyLine`` makes every mapper re-upload them.

    Attributes
    ----------
    polydata : vtkPolyData
        The canonical points (``canonical``), never changed.
    matrix : vtkMatrix4x4
        Canonical -> world; the actors drawing this line use it as user matrix.
    """

    def __init__(
        self, canonical: NDArray, lines: NDArray, *, placed_with: PlacedLine | None = None
    ) -> None:
        self.polydata, self.canonical = _polydata(canonical, lines=lines)
        self._owner = placed_with._owner if placed_with is not None else self
        self.matrix = self._owner.matrix if placed_with is not None else vtkMatrix4x4()
        self._m = np.eye(4)

    def place(self, m: NDArray) -> None:
        """Put the line (and those placed with it) where the 4x4 transform ``m`` takes it."""
        self._owner._m = np.array(m, dtype=np.float64)
        self.matrix.DeepCopy(tuple(self._owner._m.ravel()))

    @property
    def points(self) -> NDArray:
        """(N, 3) world points as drawn."""
        m = self._owner._m
        return self.canonical @ m[:3, :3].T + m[:3, 3]


def _unit_ring(n: int = RING_POINTS) -> PlacedLine:
    """The unit circle in the canonical xy-plane; ``ring_matrix`` makes it an ellipse."""
    t = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    pts = np.column_stack([np.cos(t), np.sin(t), np.zeros(n)])
    return PlacedLine(pts, np.concatenate([[n + 1], np.arange(n), [0]]))


def _unit_segment(
    p: Sequence[float], q: Sequence[float], placed_with: PlacedLine | None = None
) -> PlacedLine:
    return PlacedLine(
        np.array([p, q], dtype=np.float64), np.array([2, 0, 1]), placed_with=placed_with
    )


def ring_matrix(centre: NDArray, normal: NDArray, major: NDArray, a: float, b: float) -> NDArray:
    """4x4 transform taking the canonical unit circle (xy-plane) onto an ellipse.

    ``(cos t, sin t, 0)`` goes to ``centre + a cos t u + b sin t (n x u)``, as
    ``ring_points``; ``(+-1, 0, 0)`` go to the ends of the major axis.
    """
    u = np.asarray(major, dtype=np.float64)
    n = np.asarray(normal, dtype=np.float64)
    v = _cross(n, u)
    v /= math.sqrt(float(v @ v))
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = a * u, b * v, n, centre
    return m


def _closed_polyline(points: NDArray) -> PolyLine:
    n = len(points)
    return PolyLine(points, np.concatenate([[n + 1], np.arange(n), [0]]))


def _segment(p: NDArray, q: NDArray) -> PolyLine:
    return PolyLine(np.vstack([p, q]), np.array([2, 0, 1]))


def actor_matrix(actor: vtkActor) -> NDArray:
    """An actor's user matrix as a (4, 4) array (identity when it has none)."""
    m = actor.GetUserMatrix()
    if m is None:
        return np.eye(4)
    return np.array([[m.GetElement(i, j) for j in range(4)] for i in range(4)])


def _set_matrix(actor: vtkActor, m: NDArray) -> None:
    """Give ``actor`` the user matrix ``m`` (its own ``vtkMatrix4x4``, reused)."""
    mat = actor.GetUserMatrix()
    if mat is None:
        mat = vtkMatrix4x4()
        actor.SetUserMatrix(mat)
    mat.DeepCopy(tuple(np.asarray(m, dtype=np.float64).ravel()))
    actor.Modified()


# ----------------------------------------------------------------- geometry
def bone_mesh(
    shape: tuple[float, float, float, float], *, n_axial: int = 60, n_around: int = 24
) -> vtkPolyData:
    """A bone-like surface of revolution along ``z`` with its ends at z = 0 and z = 1.

    Parameters
    ----------
    shape : (4,) tuple
        Shaft radius at the proximal and distal end, knob radius at the
        proximal and distal end, in units of the bone length.
    n_axial, n_around : int
        Samples along and around the axis.

    Returns
    -------
    vtkPolyData
        Closed quad surface with outward point normals (smooth shading); the
        knobs are centred on the two ends and extend beyond them by their radius.
    """
    s0, s1, k0, k1 = shape
    z = np.linspace(-k0, 1.0 + k1, n_axial)
    shaft = s0 + (s1 - s0) * np.clip(z, 0.0, 1.0)
    knob0 = np.sqrt(np.clip(k0**2 - z**2, 0.0, None))
    knob1 = np.sqrt(np.clip(k1**2 - (z - 1.0) ** 2, 0.0, None))
    p = 6.0  # smooth maximum: knobs blend into the shaft without a crease
    shaft = np.where((z < 0) | (z > 1), 0.0, shaft)
    r = (shaft**p + knob0**p + knob1**p) ** (1.0 / p)
    r[0] = r[-1] = 0.0
    th = np.linspace(0.0, 2 * np.pi, n_around, endpoint=False)
    cos, sin = np.cos(th), np.sin(th)
    pts = np.stack(
        [np.outer(r, cos), np.outer(r, sin), np.repeat(z[:, None], n_around, axis=1)], axis=-1
    ).reshape(-1, 3)
    # outward normal of (r(z) cos t, r(z) sin t, z): (cos t, sin t, -dr/dz), normalised;
    # the two poles (r = 0) point along the axis
    dr = np.gradient(r, z)
    nrm = np.stack(
        [
            np.outer(np.ones_like(r), cos),
            np.outer(np.ones_like(r), sin),
            np.repeat(-dr[:, None], n_around, axis=1),
        ],
        axis=-1,
    )
    nrm[0] = (0.0, 0.0, -1.0)
    nrm[-1] = (0.0, 0.0, 1.0)
    nrm = nrm.reshape(-1, 3)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    i = np.arange(n_axial - 1)[:, None]
    j = np.arange(n_around)[None, :]
    a = i * n_around + j
    b = i * n_around + (j + 1) % n_around
    quads = np.stack([np.full_like(a, 4), a, b, b + n_around, a + n_around], axis=-1)
    return _polydata(pts, polys=quads.ravel(), normals=nrm)[0]


def _frame_axes(direction: NDArray) -> NDArray:
    """(3, 3) rotation whose third column is the unit ``direction``."""
    zc = np.asarray(direction, dtype=np.float64)
    zc = zc / math.sqrt(float(zc @ zc))
    helper = (0.0, 0.0, 1.0) if abs(zc[2]) < 0.9 else (1.0, 0.0, 0.0)
    xc = _cross(helper, zc)
    xc /= math.sqrt(float(xc @ xc))
    return np.column_stack([xc, _cross(zc, xc), zc])


def _cross(a: Sequence[float], b: Sequence[float]) -> NDArray:
    """``np.cross`` of two 3-vectors without its overhead (it runs a few times per frame)."""
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


def bone_matrix(start: NDArray, end: NDArray) -> NDArray:
    """4x4 transform taking the canonical bone (z from 0 to 1) onto ``start -> end``.

    A uniform scale by the bone length keeps the knobs round.
    """
    v = np.asarray(end, float) - np.asarray(start, float)
    length = float(np.linalg.norm(v))
    m = np.eye(4)
    if length > 0:
        m[:3, :3] = _frame_axes(v) * length
    m[:3, 3] = start
    return m


def ring_points(
    centre: NDArray, normal: NDArray, major: NDArray, a: float, b: float, n: int = RING_POINTS
) -> NDArray:
    """(n, 3) points of the ellipse ``centre + a cos t u + b sin t (n x u)``."""
    u = np.asarray(major, float)
    v = np.cross(np.asarray(normal, float), u)
    v /= np.linalg.norm(v)
    t = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    return centre + a * np.cos(t)[:, None] * u + b * np.sin(t)[:, None] * v


def frustum_lines(camera: Any, depth: float) -> PolyLine:
    """A camera's viewing pyramid: centre to the four image corners at ``depth`` metres.

    Parameters
    ----------
    camera : limbscope.core.camera.Camera
        With extrinsics.
    depth : float
        Distance of the far rectangle along the optical axis.

    Returns
    -------
    PolyLine
        Five points (the centre, then the corners in image order) and eight segments.
    """
    w, h = camera.image_size
    corners = np.array([[0, 0, 1], [w, 0, 1], [w, h, 1], [0, h, 1]], dtype=float)
    rays = corners @ np.asarray(camera.K_inv).T * depth  # camera frame, z = depth
    world = (rays - camera.t) @ camera.R  # R^T (x - t)
    pts = np.vstack([camera.centre, world])
    lines = [2, 0, 1, 2, 0, 2, 2, 0, 3, 2, 0, 4, 5, 1, 2, 3, 4, 1]
    return PolyLine(pts, np.asarray(lines))


def _sphere(radius: float, res: int) -> vtkPolyData:
    src = vtkSphereSource()
    src.SetRadius(radius)
    src.SetThetaResolution(res)
    src.SetPhiResolution(res)
    src.Update()
    return src.GetOutput()


def _arrow() -> vtkPolyData:
    """Unit arrow along +x (pyvista's ``Arrow`` proportions as used before)."""
    src = vtkArrowSource()
    src.SetTipLength(0.2)
    src.SetTipRadius(0.06)
    src.SetShaftRadius(0.02)
    src.SetTipResolution(20)
    src.SetShaftResolution(20)
    src.Update()
    return src.GetOutput()


def _floor_grid(x0: float, x1: float, y0: float, y1: float, step: float) -> PolyLine:
    """Lines of a floor grid at z = 0 every ``step`` metres."""
    xs = np.linspace(x0, x1, round((x1 - x0) / step) + 1)
    ys = np.linspace(y0, y1, round((y1 - y0) / step) + 1)
    pts = [(x, y, 0.0) for x in xs for y in (y0, y1)] + [(x, y, 0.0) for y in ys for x in (x0, x1)]
    lines = np.array([[2, 2 * i, 2 * i + 1] for i in range(len(pts) // 2)]).ravel()
    return PolyLine(np.asarray(pts), lines)


# -------------------------------------------------------------------- scene
class ReviewScene:
    """Actors for one session's results, moved frame by frame.

    Parameters
    ----------
    data : ReviewData
        The estimates to show.
    rig : limbscope.core.camera.Rig or None
        Cameras drawn as frusta.
    truth : ReviewData or None
        Phantom ground truth drawn as green bone axes and joint centres.
    render_window : vtkRenderWindow or None
        Draw into this window (e.g. the workstation's Qt one), in a renderer
        of the scene's own that ``close()`` removes again; by default an
        off-screen window of ``window_size`` is created and owned.
    window_size : (2,) int
        Size of an owned window.
    style : SceneStyle

    Attributes
    ----------
    renderer : vtkRenderer
    render_window : vtkRenderWindow

    Examples
    --------
    >>> scene = ReviewScene(data, rig, window_size=(320, 240))   # doctest: +SKIP
    >>> scene.set_frame(10); img = scene.screenshot(); scene.close()  # doctest: +SKIP
    """

    _open: weakref.WeakSet[ReviewScene] = weakref.WeakSet()

    def __init__(
        self,
        data: ReviewData,
        rig: Any = None,
        *,
        truth: ReviewData | None = None,
        render_window: vtkRenderWindow | None = None,
        window_size: tuple[int, int] = (640, 480),
        style: SceneStyle | None = None,
    ) -> None:
        if len(data) == 0:
            raise ValueError("data has no frames to show")
        self.data, self.rig, self.truth = data, rig, truth
        self.style = style or SceneStyle()
        self._owns = render_window is None
        if render_window is None:
            render_window = vtkRenderWindow()
            render_window.SetOffScreenRendering(1)
            render_window.SetSize(int(window_size[0]), int(window_size[1]))
            # 8x MSAA off screen (what pyvista gave the screenshots); none when fast
            render_window.SetMultiSamples(0 if self.style.fast else 8)
        self.render_window = render_window
        self.renderer = vtkRenderer()
        # A flat background and plain alpha blending of the translucent ghosts: VTK's gradient
        # background and its order-independent translucency each add a full-window pass, which
        # in software GL (Mesa llvmpipe) cost 15-25 ms a frame at 873 x 587 px, as much again
        # as the whole scene; two translucent polylines need no depth sorting.
        self.renderer.SetBackground(*_BACKGROUND)
        self.renderer.SetUseOIT(False)
        self.renderer.AutomaticLightCreationOff()
        vtkLightKit().AddLightsToRenderer(self.renderer)
        render_window.AddRenderer(self.renderer)
        ReviewScene._open.add(self)
        self.row: int = -1
        self.show_ghosts = True
        self.show_truth = True
        self.bones: dict[str, vtkActor] = {}
        self.rings: dict[str, tuple[vtkActor, PlacedLine]] = {}
        self.axes: dict[str, tuple[vtkActor, PlacedLine]] = {}
        self.centres: dict[str, vtkActor] = {}
        self.gap_markers: dict[str, tuple[vtkActor, vtkBillboardTextActor3D]] = {}
        self._valid_rows = {
            j: np.flatnonzero(np.all(np.isfinite(c), axis=1)) for j, c in data.centres.items()
        }
        self.ghosts: list[tuple[int, vtkActor, PolyLine]] = []
        self.truth_bones: dict[str, tuple[vtkActor, PlacedLine]] = {}
        self.camera_actors: list[tuple[vtkActor, PolyLine]] = []
        self._build()
        self.set_frame(0)
        self.reset_view()

    @classmethod
    def open_scenes(cls) -> int:
        """How many scenes are alive and not closed (tests check none leak)."""
        return sum(1 for s in list(cls._open) if s.renderer is not None)

    # -------------------------------------------------------------- building
    def _actor(
        self,
        poly: vtkPolyData,
        colour: Sequence[float],
        *,
        line_width: float | None = None,
        opacity: float = 1.0,
        wireframe: bool = False,
        specular: float = 0.0,
    ) -> vtkActor:
        mapper = vtkPolyDataMapper()
        mapper.SetInputData(poly)
        mapper.ScalarVisibilityOff()
        act = vtkActor()
        act.SetMapper(mapper)
        prop = act.GetProperty()
        prop.SetColor(*colour)
        if line_width is not None:
            prop.SetLineWidth(line_width)
        if opacity < 1.0:
            prop.SetOpacity(opacity)
        if wireframe:
            prop.SetRepresentationToWireframe()
        if specular:
            prop.SetSpecular(specular)
            prop.SetSpecularPower(_SPECULAR_POWER)
        self.renderer.AddActor(act)
        return act

    def _build(self) -> None:
        fast = self.style.fast
        for bone in BONES:
            mesh = bone_mesh(
                BONE_SHAPES[bone], n_axial=30 if fast else 44, n_around=12 if fast else 22
            )
            self.bones[bone] = self._actor(mesh, BONE_COLOUR, specular=0.3)
        sphere = _sphere(0.012, 10 if fast else 20)
        marker_sphere = _sphere(0.03, 8)
        for j in JOINTS:
            col = JOINT_COLOURS[j]
            # the ring and its major axis move together: one matrix (ring_matrix) for both
            ring = _unit_ring()
            self.rings[j] = (self._actor(ring.polydata, col, line_width=3), ring)
            ax = _unit_segment((-1.0, 0.0, 0.0), (1.0, 0.0, 0.0), placed_with=ring)
            self.axes[j] = (self._actor(ax.polydata, col, line_width=2), ax)
            for act in (self.rings[j][0], self.axes[j][0]):
                act.SetUserMatrix(ring.matrix)
            self.centres[j] = self._actor(sphere, col)
            # gap marker: where the joint was last seen, in red, with a label saying why
            marker = self._actor(marker_sphere, GAP_COLOUR, line_width=1, wireframe=True)
            label = self._label(np.zeros(3), "", size=13, colour=GAP_COLOUR)
            label.GetTextProperty().SetJustificationToCentered()
            label.GetTextProperty().SetVerticalJustificationToBottom()
            self.gap_markers[j] = (marker, label)
        for off in self.style.ghosts:
            line = PolyLine(np.zeros((3, 3)), np.array([3, 0, 1, 2]))
            act = self._actor(line.polydata, GHOST_COLOUR, line_width=2, opacity=0.5)
            self.ghosts.append((int(off), act, line))
        if self.truth is not None:
            for bone in BONES:
                seg = _unit_segment((0.0, 0.0, 0.0), (0.0, 0.0, 1.0))  # placed by bone_matrix
                act = self._actor(seg.polydata, TRUTH_COLOUR, line_width=3)
                act.SetUserMatrix(seg.matrix)
                self.truth_bones[bone] = (act, seg)
        if self.style.show_floor:
            self._add_floor()
        if self.style.show_cameras and self.rig is not None:
            self._add_cameras()
        # plain text actors: a vtkCornerAnnotation re-fits its text every render (slow)
        self.info_text = self._text_actor((0.01, 0.015), 14, (0.1, 0.1, 0.1), top=False)
        self.gap_text = self._text_actor((0.01, 0.985), 15, GAP_COLOUR, top=True)
        legend = "bones, rings: estimate"
        if self.truth is not None:
            legend += "   green: ground truth"
        if self.style.ghosts:
            legend += f"   grey: frames {', '.join(f'{o:+d}' for o in self.style.ghosts)}"
        self.legend_text = self._text_actor((0.99, 0.015), 12, (0.3, 0.3, 0.3), top=False)
        self.legend_text.GetTextProperty().SetJustificationToRight()
        self.legend_text.SetInput(legend)

    def _text_actor(
        self, pos: tuple[float, float], size: int, colour: tuple[float, ...], *, top: bool
    ) -> vtkTextActor:
        act = vtkTextActor()
        act.GetPositionCoordinate().SetCoordinateSystemToNormalizedViewport()
        act.SetPosition(*pos)
        prop = act.GetTextProperty()
        prop.SetFontSize(size)
        prop.SetColor(*colour)
        prop.SetVerticalJustificationToTop() if top else prop.SetVerticalJustificationToBottom()
        self.renderer.AddViewProp(act)
        return act

    def _label(
        self,
        point: NDArray,
        text: str,
        size: int = 14,
        colour: tuple[float, ...] = (0.15, 0.15, 0.2),
    ) -> vtkBillboardTextActor3D:
        """A camera-facing text label at a world point (cheap, unlike point-label mappers)."""
        act = vtkBillboardTextActor3D()
        act.SetPosition(*np.asarray(point, dtype=float))
        act.SetInput(text)
        act.GetTextProperty().SetFontSize(size)
        act.GetTextProperty().SetColor(*colour)
        self.renderer.AddActor(act)
        return act

    def _extent(self) -> tuple[NDArray, NDArray]:
        """Lower and upper corners of everything worth seeing (data and cameras)."""
        pts = [v for v in self.data.centres.values()]
        pts = [np.vstack(pts)]
        if self.rig is not None and self.style.show_cameras:
            pts.append(np.array([c.centre for c in self.rig if c.has_extrinsics]).reshape(-1, 3))
        allp = np.vstack(pts)
        allp = allp[np.all(np.isfinite(allp), axis=1)]
        if len(allp) == 0:
            return np.array([-1.0, -1.0, 0.0]), np.array([1.0, 1.0, 2.0])
        return allp.min(axis=0), allp.max(axis=0)

    def _add_floor(self) -> None:
        lo, hi = self._extent()
        step = 0.5
        x0, x1 = math.floor(lo[0] / step - 1) * step, math.ceil(hi[0] / step + 1) * step
        y0, y1 = math.floor(lo[1] / step - 1) * step, math.ceil(hi[1] / step + 1) * step
        self.floor = _floor_grid(x0, x1, y0, y1, step)
        self._actor(self.floor.polydata, (0.6, 0.62, 0.66), line_width=1)
        arrow = _arrow()
        for i, col in enumerate((_RED, _GREEN, _BLUE)):
            act = self._actor(arrow, col)
            m = np.eye(4)
            m[:3, :3] = np.roll(np.eye(3), i, axis=0) * 0.3  # +x of the arrow onto axis i
            _set_matrix(act, m)
        for i, axis in enumerate("xyz"):
            self._label(np.eye(3)[i] * 0.36, axis)

    def _add_cameras(self) -> None:
        cams = [c for c in self.rig if c.has_extrinsics]
        lo, hi = self._extent()
        depth = 0.08 * float(np.linalg.norm(hi - lo)) or 0.2
        for cam in cams:
            lines = frustum_lines(cam, depth)
            self.camera_actors.append(
                (self._actor(lines.polydata, CAMERA_COLOUR, line_width=2), lines)
            )
        for cam in cams:
            self._label(cam.centre, cam.name, size=13)

    # -------------------------------------------------------------- updating
    def set_frame(self, row: int, *, render: bool = False) -> FrameGeometry:
        """Move every actor to row ``row`` of the data (no actor is created or removed).

        Parameters
        ----------
        row : int
            Row index into ``data`` (``data.row_of(frame)`` converts a frame number).
        render : bool
            Render the window afterwards.

        Returns
        -------
        FrameGeometry
            What is shown.
        """
        g = self.data.frame(row)
        self.row = row
        for bone, act in self.bones.items():
            p, d, _ = BONES[bone]
            ok = g.bone_ok(bone) and np.linalg.norm(g.ends[d] - g.ends[p]) > 0
            act.SetVisibility(bool(ok))
            if ok:
                _set_matrix(act, bone_matrix(g.ends[p], g.ends[d]))
        for j in JOINTS:
            e = g.ellipses[j]
            ring_act, ring = self.rings[j]
            ax_act, ax = self.axes[j]
            ring_act.SetVisibility(e is not None)
            ax_act.SetVisibility(e is not None)
            if e is not None:
                ring.place(ring_matrix(e["centre"], e["normal"], e["major"], e["a"], e["b"]))
            c = g.centres[j]
            ok = bool(np.all(np.isfinite(c)))
            self.centres[j].SetVisibility(bool(ok))
            if ok:
                m = np.eye(4)
                m[:3, 3] = c
                _set_matrix(self.centres[j], m)
        self._update_gap_markers(g)
        self._update_ghosts(row)
        self._update_truth(g)
        self._update_text(g)
        if render:
            self.render()
        return g

    def nearest_seen(self, joint: str, row: int) -> int | None:
        """Row nearest to ``row`` where ``joint``'s centre is known (None if never)."""
        rows = self._valid_rows[joint]
        if rows.size == 0:
            return None
        i = int(np.searchsorted(rows, row))
        cands = [rows[c] for c in (i - 1, i) if 0 <= c < rows.size]
        return int(min(cands, key=lambda r: abs(r - row)))

    def _update_gap_markers(self, g: FrameGeometry) -> None:
        for j, (marker, label) in self.gap_markers.items():
            missing = not np.all(np.isfinite(g.centres[j]))
            seen = self.nearest_seen(j, g.row) if missing else None
            if seen is not None and abs(seen - g.row) > self.style.gap_marker_frames:
                seen = None
            marker.SetVisibility(seen is not None)
            label.SetVisibility(seen is not None)
            if seen is not None:
                where = self.data.centres[j][seen]
                m = np.eye(4)
                m[:3, 3] = where
                _set_matrix(marker, m)
                label.SetPosition(*(where + [0.0, 0.0, 0.04]))  # above the marker
                label.SetInput(
                    f"{j}: not estimated (last seen frame {int(self.data.frames[seen])})"
                )

    def _update_ghosts(self, row: int) -> None:
        for off, act, line in self.ghosts:
            r = row + off
            ok = 0 <= r < len(self.data)
            if ok:
                pts = np.vstack([self.data.centres[j][r] for j in JOINTS])
                ok = bool(np.all(np.isfinite(pts)))
                if ok:
                    line.points = pts
            act.SetVisibility(bool(ok and self.show_ghosts))

    def _update_truth(self, g: FrameGeometry) -> None:
        if self.truth is None:
            return
        try:
            tr = self.truth.frame(self.truth.row_of(g.frame))
        except ValueError:
            tr = None
        for bone, (act, seg) in self.truth_bones.items():
            ok = tr is not None and tr.bone_ok(bone)
            act.SetVisibility(bool(ok and self.show_truth))
            if ok:
                p, d, _ = BONES[bone]
                seg.place(bone_matrix(tr.ends[p], tr.ends[d]))

    def _update_text(self, g: FrameGeometry) -> None:
        self.info_text.SetInput(f"frame {g.frame}   t = {g.time_s:.2f} s")
        reason = gap_reason(g)
        self.gap_text.SetInput(reason or "")

    def set_layers(self, *, ghosts: bool | None = None, truth: bool | None = None) -> None:
        """Show or hide the neighbouring-frame ghosts and the ground truth (then re-place them)."""
        if ghosts is not None:
            self.show_ghosts = bool(ghosts)
        if truth is not None:
            self.show_truth = bool(truth)
        if self.row >= 0:
            self._update_ghosts(self.row)
            self._update_truth(self.data.frame(self.row))

    def view_whole_rig(self) -> None:
        """Zoom out to show the cameras' frusta, the floor and the arm together."""
        self.reset_view()
        self.renderer.ResetCamera()

    def reset_view(self) -> None:
        """Look at the arm from the front and its lateral side, slightly from above.

        The lateral side (+x for a right arm, -x for a left one) shows elbow
        flexion and shoulder pitch in profile; the distance frames the whole
        range of motion of the session.
        """
        pts = np.vstack(list(self.data.centres.values()))
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        # robust statistics: a few wrong joint estimates must not shrink the arm to a speck
        focus = percentile(pts, 50) if len(pts) else np.array([0.0, 0.0, 1.2])
        span = (
            float(np.max(percentile(pts, 95) - percentile(pts, 5)))
            if len(pts) > 1
            else 0.5
        )
        dist = max(0.8, 2.2 * span)
        lateral = -1.0 if self.data.side == "left" else 1.0
        direction = np.array([lateral * 1.0, 0.9, 0.45])
        direction /= np.linalg.norm(direction)
        cam = self.renderer.GetActiveCamera()
        cam.SetFocalPoint(*focus)
        cam.SetPosition(*(focus + dist * direction))
        cam.SetViewUp(0.0, 0.0, 1.0)
        self.renderer.ResetCameraClippingRange()

    # ------------------------------------------------------------- inspection
    def bone_endpoints(self, bone: str) -> tuple[NDArray, NDArray]:
        """Where the bone actor's proximal and distal ends are now (world, from its matrix)."""
        m = actor_matrix(self.bones[bone])
        return m[:3, :3] @ np.zeros(3) + m[:3, 3], m[:3, :3] @ np.array([0, 0, 1.0]) + m[:3, 3]

    def ring_geometry(self, joint: str) -> NDArray:
        """(RING_POINTS, 3) points of the joint's ring actor."""
        return np.asarray(self.rings[joint][1].points)

    def visible(self) -> dict[str, bool]:
        """Visibility of the per-frame actors by name (``bone_humerus``, ``ring_wrist`` ...)."""
        out = {f"bone_{b}": bool(a.GetVisibility()) for b, a in self.bones.items()}
        for j in JOINTS:
            out[f"ring_{j}"] = bool(self.rings[j][0].GetVisibility())
            out[f"axis_{j}"] = bool(self.axes[j][0].GetVisibility())
            out[f"centre_{j}"] = bool(self.centres[j].GetVisibility())
        return out

    def gap_message(self) -> str:
        """The gap marker's text for the current frame ('' when nothing is missing)."""
        return self.gap_text.GetInput() or ""

    # ---------------------------------------------------------------- output
    def render(self) -> None:
        """Render the window (the scene's renderer and any others in it)."""
        self.render_window.Render()

    def screenshot(self, path: str | Path | None = None) -> NDArray:
        """Render and return the view as an RGB ``(H, W, 3)`` uint8 array (optionally save it)."""
        self.render()
        grab = vtkWindowToImageFilter()
        grab.SetInput(self.render_window)
        grab.SetInputBufferTypeToRGB()
        grab.ReadFrontBufferOff()  # the frame just rendered
        grab.Update()
        out = grab.GetOutput()
        w, h, _ = out.GetDimensions()
        rgb = vtk_to_numpy(out.GetPointData().GetScalars()).reshape(h, w, -1)[::-1, :, :3]
        img = np.ascontiguousarray(rgb, dtype=np.uint8)
        if path is not None:
            import cv2

            cv2.imwrite(str(path), img[..., ::-1])
        return img

    def close(self) -> None:
        """Release the scene: an owned window is finalised, a given one loses its renderer."""
        if self.renderer is None:
            return
        if self._owns:
            self.render_window.RemoveRenderer(self.renderer)
            self.render_window.Finalize()
        else:
            self.render_window.RemoveRenderer(self.renderer)
        self.renderer.RemoveAllViewProps()
        self.renderer = None  # type: ignore[assignment]
        self.render_window = None  # type: ignore[assignment]

    def __enter__(self) -> ReviewScene:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
