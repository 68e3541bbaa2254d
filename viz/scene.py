"""The 3D review scene: bones, joint cross-sections, cameras and floor for one frame.

``ReviewScene`` builds every actor once and ``set_frame`` only moves them
(bone actors get a new ``user_matrix``, ring and axis polylines get new
points in place), so stepping through a session costs one render.  It drives
any pyvista ``Plotter``: an off-screen one (screenshots, reports, tests) or
the Qt ``QtInteractor`` of the workstation, which is a ``Plotter`` subclass.

Bones follow FORMATS.md "Bone ends" (thesis 4.9): the humerus from the
humeral head to the olecranon point, the radius from the elbow centre to the
thumb-side wrist focus, the ulna from the olecranon point to the other focus.
Joint cross-sections are the estimated ellipses (thesis 4.8) drawn as rings
with their major axes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyvista as pv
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
)
from numpy.typing import NDArray

# The two VTK classes used here, from their module: ``import vtk`` (what ``viz._vtk`` does)
# loads every VTK module, about 0.4 s more at the workstation's launch.
from vtkmodules.vtkRenderingCore import vtkBillboardTextActor3D, vtkTextActor

__all__ = ["SceneStyle", "ReviewScene", "bone_mesh", "ring_points", "frustum_lines"]

RING_POINTS = 72
# Bone shape in units of the bone's length (a long bone's shaft is about a
# tenth of its length across, its ends about a sixth): (shaft radius at the
# proximal and distal end, knob radius at the proximal and distal end).
BONE_SHAPES = {
    "humerus": (0.050, 0.040, 0.085, 0.070),
    "radius": (0.035, 0.045, 0.050, 0.075),
    "ulna": (0.040, 0.030, 0.075, 0.045),
}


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


# ----------------------------------------------------------------- geometry
def bone_mesh(
    shape: tuple[float, float, float, float], *, n_axial: int = 60, n_around: int = 24
) -> pv.PolyData:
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
    pyvista.PolyData
        Closed, shaded surface; the knobs are centred on the two ends and
        extend beyond them by their radius.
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
    pts = np.stack(
        [np.outer(r, np.cos(th)), np.outer(r, np.sin(th)), np.repeat(z[:, None], n_around, axis=1)],
        axis=-1,
    ).reshape(-1, 3)
    faces = []
    for i in range(n_axial - 1):
        for j in range(n_around):
            a, b = i * n_around + j, i * n_around + (j + 1) % n_around
            faces.append((4, a, b, b + n_around, a + n_around))
    mesh = pv.PolyData(pts, np.asarray(faces, dtype=np.int64).ravel()).clean()
    return mesh.compute_normals(auto_orient_normals=True)


def _frame_axes(direction: NDArray) -> NDArray:
    """(3, 3) rotation whose third column is the unit ``direction``."""
    zc = direction / np.linalg.norm(direction)
    helper = np.array([0.0, 0.0, 1.0]) if abs(zc[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    xc = np.cross(helper, zc)
    xc /= np.linalg.norm(xc)
    return np.column_stack([xc, np.cross(zc, xc), zc])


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


def _closed_polyline(points: NDArray) -> pv.PolyData:
    n = len(points)
    lines = np.concatenate([[n + 1], np.arange(n), [0]])
    return pv.PolyData(points.astype(np.float64), lines=lines)


def _segment(p: NDArray, q: NDArray) -> pv.PolyData:
    return pv.PolyData(np.vstack([p, q]).astype(np.float64), lines=np.array([2, 0, 1]))


def frustum_lines(camera: Any, depth: float) -> pv.PolyData:
    """A camera's viewing pyramid: centre to the four image corners at ``depth`` metres.

    Parameters
    ----------
    camera : limbscope.core.camera.Camera
        With extrinsics.
    depth : float
        Distance of the far rectangle along the optical axis.
    """
    w, h = camera.image_size
    corners = np.array([[0, 0, 1], [w, 0, 1], [w, h, 1], [0, h, 1]], dtype=float)
    rays = corners @ np.asarray(camera.K_inv).T * depth  # camera frame, z = depth
    world = (rays - camera.t) @ camera.R  # R^T (x - t)
    pts = np.vstack([camera.centre, world])
    lines = [2, 0, 1, 2, 0, 2, 2, 0, 3, 2, 0, 4, 5, 1, 2, 3, 4, 1]
    return pv.PolyData(pts, lines=np.asarray(lines))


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
    plotter : pyvista.Plotter or None
        Drive this plotter (e.g. a ``pyvistaqt.QtInteractor``); by default an
        off-screen one of ``window_size`` is created and owned (``close()``).
    window_size : (2,) int
        Size of an owned plotter.
    style : SceneStyle

    Examples
    --------
    >>> scene = ReviewScene(data, rig, window_size=(320, 240))   # doctest: +SKIP
    >>> scene.set_frame(10); img = scene.screenshot(); scene.close()  # doctest: +SKIP
    """

    def __init__(
        self,
        data: ReviewData,
        rig: Any = None,
        *,
        truth: ReviewData | None = None,
        plotter: pv.Plotter | None = None,
        window_size: tuple[int, int] = (640, 480),
        style: SceneStyle | None = None,
    ) -> None:
        if len(data) == 0:
            raise ValueError("data has no frames to show")
        self.data, self.rig, self.truth = data, rig, truth
        self.style = style or SceneStyle()
        self._owns = plotter is None
        self.plotter = (
            plotter
            if plotter is not None
            else pv.Plotter(off_screen=True, window_size=list(window_size))
        )
        if self.style.fast:
            self.plotter.disable_anti_aliasing()
        self.plotter.set_background("white", top="#dfe6ee")
        self.row: int = -1
        self.show_ghosts = True
        self.show_truth = True
        self.bones: dict[str, pv.Actor] = {}
        self.rings: dict[str, tuple[pv.Actor, pv.PolyData]] = {}
        self.axes: dict[str, tuple[pv.Actor, pv.PolyData]] = {}
        self.centres: dict[str, pv.Actor] = {}
        self.gap_markers: dict[str, tuple[pv.Actor, Any]] = {}
        self._valid_rows = {
            j: np.flatnonzero(np.all(np.isfinite(c), axis=1)) for j, c in data.centres.items()
        }
        self.ghosts: list[tuple[int, pv.Actor, pv.PolyData]] = []
        self.truth_bones: dict[str, tuple[pv.Actor, pv.PolyData]] = {}
        self.camera_actors: list[pv.Actor] = []
        self._build()
        self.set_frame(0)
        self.reset_view()

    # -------------------------------------------------------------- building
    def _build(self) -> None:
        fast = self.style.fast
        p = self.plotter
        for bone in BONES:
            mesh = bone_mesh(
                BONE_SHAPES[bone], n_axial=30 if fast else 44, n_around=12 if fast else 22
            )
            self.bones[bone] = p.add_mesh(
                mesh, color=BONE_COLOUR, smooth_shading=True, specular=0.3, name=f"bone_{bone}"
            )
        sphere = pv.Sphere(
            radius=0.012, theta_resolution=10 if fast else 20, phi_resolution=10 if fast else 20
        )
        for j in JOINTS:
            col = JOINT_COLOURS[j]
            ring = _closed_polyline(np.zeros((RING_POINTS, 3)))
            self.rings[j] = (p.add_mesh(ring, color=col, line_width=3, name=f"ring_{j}"), ring)
            ax = _segment(np.zeros(3), np.zeros(3))
            self.axes[j] = (p.add_mesh(ax, color=col, line_width=2, name=f"axis_{j}"), ax)
            self.centres[j] = p.add_mesh(sphere, color=col, name=f"centre_{j}")
            # gap marker: where the joint was last seen, in red, with a label saying why
            marker = p.add_mesh(
                pv.Sphere(radius=0.03, theta_resolution=8, phi_resolution=8),
                color=GAP_COLOUR,
                style="wireframe",
                line_width=1,
                name=f"gap_marker_{j}",
            )
            label = self._label(np.zeros(3), "", f"gap_label_{j}", size=13, colour=GAP_COLOUR)
            label.GetTextProperty().SetJustificationToCentered()
            label.GetTextProperty().SetVerticalJustificationToBottom()
            self.gap_markers[j] = (marker, label)
        for off in self.style.ghosts:
            line = pv.PolyData(np.zeros((3, 3)), lines=np.array([3, 0, 1, 2]))
            act = p.add_mesh(
                line, color=GHOST_COLOUR, line_width=2, opacity=0.5, name=f"ghost_{off}"
            )
            self.ghosts.append((int(off), act, line))
        if self.truth is not None:
            for bone in BONES:
                seg = _segment(np.zeros(3), np.zeros(3))
                self.truth_bones[bone] = (
                    p.add_mesh(seg, color=TRUTH_COLOUR, line_width=3, name=f"truth_{bone}"),
                    seg,
                )
        if self.style.show_floor:
            self._add_floor()
        if self.style.show_cameras and self.rig is not None:
            self._add_cameras()
        # plain text actors: a vtkCornerAnnotation re-fits its text every render (slow)
        self.info_text = self._text_actor((0.01, 0.015), 14, (0.1, 0.1, 0.1), "info", top=False)
        self.gap_text = self._text_actor((0.01, 0.985), 15, GAP_COLOUR, "gap", top=True)
        legend = "bones, rings: estimate"
        if self.truth is not None:
            legend += "   green: ground truth"
        if self.style.ghosts:
            legend += f"   grey: frames {', '.join(f'{o:+d}' for o in self.style.ghosts)}"
        self.legend_text = self._text_actor((0.99, 0.015), 12, (0.3, 0.3, 0.3), "legend", top=False)
        self.legend_text.GetTextProperty().SetJustificationToRight()
        self.legend_text.SetInput(legend)

    def _text_actor(
        self,
        pos: tuple[float, float],
        size: int,
        colour: tuple[float, ...],
        name: str,
        *,
        top: bool,
    ) -> vtkTextActor:
        act = vtkTextActor()
        act.GetPositionCoordinate().SetCoordinateSystemToNormalizedViewport()
        act.SetPosition(*pos)
        prop = act.GetTextProperty()
        prop.SetFontSize(size)
        prop.SetColor(*colour)
        prop.SetVerticalJustificationToTop() if top else prop.SetVerticalJustificationToBottom()
        self.plotter.add_actor(act, name=name)
        return act

    def _label(
        self,
        point: NDArray,
        text: str,
        name: str,
        size: int = 14,
        colour: tuple[float, ...] = (0.15, 0.15, 0.2),
    ) -> vtkBillboardTextActor3D:
        """A camera-facing text label at a world point (cheap, unlike point-label mappers)."""
        act = vtkBillboardTextActor3D()
        act.SetPosition(*np.asarray(point, dtype=float))
        act.SetInput(text)
        act.GetTextProperty().SetFontSize(size)
        act.GetTextProperty().SetColor(*colour)
        self.plotter.add_actor(act, name=name)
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
        plane = pv.Plane(
            center=((x0 + x1) / 2, (y0 + y1) / 2, 0.0),
            direction=(0, 0, 1),
            i_size=x1 - x0,
            j_size=y1 - y0,
            i_resolution=round((x1 - x0) / step),
            j_resolution=round((y1 - y0) / step),
        )
        self.plotter.add_mesh(
            plane, style="wireframe", color=(0.6, 0.62, 0.66), line_width=1, name="floor"
        )
        for i, (vec, col) in enumerate(zip(np.eye(3), ("red", "green", "blue"), strict=True)):
            arrow = pv.Arrow(
                start=(0, 0, 0),
                direction=vec,
                scale=0.3,
                tip_length=0.2,
                tip_radius=0.06,
                shaft_radius=0.02,
            )
            self.plotter.add_mesh(arrow, color=col, name=f"lab_axis_{i}")
        for i, axis in enumerate("xyz"):
            self._label(np.eye(3)[i] * 0.36, axis, f"lab_axis_label_{axis}")

    def _add_cameras(self) -> None:
        cams = [c for c in self.rig if c.has_extrinsics]
        lo, hi = self._extent()
        depth = 0.08 * float(np.linalg.norm(hi - lo)) or 0.2
        for cam in cams:
            self.camera_actors.append(
                self.plotter.add_mesh(
                    frustum_lines(cam, depth),
                    color=CAMERA_COLOUR,
                    line_width=2,
                    name=f"camera_{cam.name}",
                )
            )
        for cam in cams:
            self._label(cam.centre, cam.name, f"camera_label_{cam.name}", size=13)

    # -------------------------------------------------------------- updating
    def set_frame(self, row: int, *, render: bool = False) -> FrameGeometry:
        """Move every actor to row ``row`` of the data (no actor is created or removed).

        Parameters
        ----------
        row : int
            Row index into ``data`` (``data.row_of(frame)`` converts a frame number).
        render : bool
            Render the plotter afterwards.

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
            act.visibility = bool(ok)
            if ok:
                act.user_matrix = bone_matrix(g.ends[p], g.ends[d])
        for j in JOINTS:
            e = g.ellipses[j]
            ring_act, ring = self.rings[j]
            ax_act, ax = self.axes[j]
            ring_act.visibility = ax_act.visibility = e is not None
            if e is not None:
                ring.points = ring_points(e["centre"], e["normal"], e["major"], e["a"], e["b"])
                ax.points = np.vstack(
                    [e["centre"] - e["a"] * e["major"], e["centre"] + e["a"] * e["major"]]
                )
            c = g.centres[j]
            ok = bool(np.all(np.isfinite(c)))
            self.centres[j].visibility = ok
            if ok:
                m = np.eye(4)
                m[:3, 3] = c
                self.centres[j].user_matrix = m
        self._update_gap_markers(g)
        self._update_ghosts(row)
        self._update_truth(g)
        self._update_text(g)
        if render:
            self.plotter.render()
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
            marker.visibility = seen is not None
            label.SetVisibility(seen is not None)
            if seen is not None:
                where = self.data.centres[j][seen]
                m = np.eye(4)
                m[:3, 3] = where
                marker.user_matrix = m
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
            act.visibility = ok and self.show_ghosts

    def _update_truth(self, g: FrameGeometry) -> None:
        if self.truth is None:
            return
        try:
            tr = self.truth.frame(self.truth.row_of(g.frame))
        except ValueError:
            tr = None
        for bone, (act, seg) in self.truth_bones.items():
            ok = tr is not None and tr.bone_ok(bone)
            act.visibility = ok and self.show_truth
            if ok:
                p, d, _ = BONES[bone]
                seg.points = np.vstack([tr.ends[p], tr.ends[d]])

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
        self.plotter.reset_camera()

    def reset_view(self) -> None:
        """Look at the arm from the front and its lateral side, slightly from above.

        The lateral side (+x for a right arm, -x for a left one) shows elbow
        flexion and shoulder pitch in profile; the distance frames the whole
        range of motion of the session.
        """
        pts = np.vstack(list(self.data.centres.values()))
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        # robust statistics: a few wrong joint estimates must not shrink the arm to a speck
        focus = np.median(pts, axis=0) if len(pts) else np.array([0.0, 0.0, 1.2])
        span = (float(np.max(np.percentile(pts, 95, axis=0) - np.percentile(pts, 5, axis=0)))
                if len(pts) > 1 else 0.5)
        dist = max(0.8, 2.2 * span)
        lateral = -1.0 if self.data.side == "left" else 1.0
        direction = np.array([lateral * 1.0, 0.9, 0.45])
        direction /= np.linalg.norm(direction)
        self.plotter.camera_position = [tuple(focus + dist * direction), tuple(focus), (0, 0, 1)]

    # ------------------------------------------------------------- inspection
    def bone_endpoints(self, bone: str) -> tuple[NDArray, NDArray]:
        """Where the bone actor's proximal and distal ends are now (world, from its matrix)."""
        m = np.asarray(self.bones[bone].user_matrix)
        return m[:3, :3] @ np.zeros(3) + m[:3, 3], m[:3, :3] @ np.array([0, 0, 1.0]) + m[:3, 3]

    def ring_geometry(self, joint: str) -> NDArray:
        """(RING_POINTS, 3) points of the joint's ring actor."""
        return np.asarray(self.rings[joint][1].points)

    def visible(self) -> dict[str, bool]:
        """Visibility of the per-frame actors by name (``bone_humerus``, ``ring_wrist`` ...)."""
        out = {f"bone_{b}": bool(a.visibility) for b, a in self.bones.items()}
        for j in JOINTS:
            out[f"ring_{j}"] = bool(self.rings[j][0].visibility)
            out[f"axis_{j}"] = bool(self.axes[j][0].visibility)
            out[f"centre_{j}"] = bool(self.centres[j].visibility)
        return out

    def gap_message(self) -> str:
        """The gap marker's text for the current frame ('' when nothing is missing)."""
        return self.gap_text.GetInput() or ""

    # ---------------------------------------------------------------- output
    def screenshot(self, path: str | Path | None = None) -> NDArray:
        """Render and return the view as an RGB ``(H, W, 3)`` uint8 array (optionally save it)."""
        self.plotter.render()
        img = self.plotter.screenshot(filename=None, return_img=True)
        img = np.ascontiguousarray(img[..., :3])
        if path is not None:
            import cv2

            cv2.imwrite(str(path), img[..., ::-1])
        return img

    def close(self) -> None:
        """Close an owned plotter (release its VTK objects); a given plotter is left open."""
        if self._owns and self.plotter is not None:
            self.plotter.close()
            self.plotter.deep_clean()
        self.plotter = None  # type: ignore[assignment]

    def __enter__(self) -> ReviewScene:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
