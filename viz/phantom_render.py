"""Render phantom sessions: a person with a bare arm in a room, seen by a calibrated rig.

The scene is built once (VTK, off screen); per frame only the studied arm's
surface points, the hand's transform and the wand move.  Each camera is
rendered exactly: the VTK camera takes the calibration's R and t and an
explicit projection matrix from K (principal point and fx != fy included,
image rows top-down, OpenCV pixel centres at integers), the undistorted
render is then warped with the camera's lens distortion (``cv2.remap`` with
the inverse map from the camera model), blurred slightly and given seeded
sensor noise, and streamed into one MJPG AVI per camera.

:func:`make_phantom_session` writes a complete session (FORMATS.md section 1):
videos, ``calibration.toml``, ``session.toml``, ``ground_truth.csv``
(section 4, computed with ``core.results`` from the exact geometry) and
``phantom.json`` (the generating parameters and poses).
"""

from __future__ import annotations

import json
import logging
import math
import os
import shutil
import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import cv2
import numpy as np
from limbscope.core.calibration import write_calibration
from limbscope.core.camera import Camera, Rig
from limbscope.core.errors import SessionError, VideoError
from limbscope.core.phantom import (
    PROTOCOLS,
    Anthropometry,
    ArmGeometry,
    ArmPose,
    arm_geometry,
    arm_surface,
    hanging_arm_geometry,
    protocol_poses,
    rig_layouts,
    scaled_rig,
    wand_trajectory,
)
from limbscope.viz._vtk import numpy_to_vtk, numpy_to_vtkIdTypeArray, pv, vtk, vtk_to_numpy
from numpy.typing import NDArray

log = logging.getLogger(__name__)

__all__ = ["LABELS", "PhantomScene", "make_phantom_session", "prepare_camera", "prepare_rig"]

#: Flat-colour ID pass labels (:meth:`PhantomScene.render_labels`).
LABELS = {"background": 0, "arm": 1, "hand": 2, "shoulder": 3, "skin": 4, "clothes": 5,
          "room": 6, "wand": 7, "led": 8}

FPS = 15.0
NEAR, FAR = 0.05, 30.0
TOP_RGB = (0.16, 0.33, 0.55)  # sleeveless top: blue fabric
TROUSERS_RGB = (0.18, 0.18, 0.22)
HAIR_RGB = (0.12, 0.09, 0.07)


# ------------------------------------------------------------------ meshes
def _grid_faces(rows: int, cols: int, closed: bool = True) -> NDArray:
    """VTK triangle cell array for a (rows, cols) ring grid, columns wrapping."""
    r, c = np.meshgrid(np.arange(rows - 1), np.arange(cols if closed else cols - 1), indexing="ij")
    i0 = r * cols + c
    i1 = r * cols + (c + 1) % cols
    i2 = i0 + cols
    i3 = i1 + cols
    tri = np.concatenate(
        [np.stack([i0, i1, i3], -1).reshape(-1, 3), np.stack([i0, i3, i2], -1).reshape(-1, 3)]
    )
    return np.hstack([np.full((len(tri), 1), 3), tri]).astype(np.int64).ravel()


def _grid_normals(P: NDArray) -> NDArray:
    """(R, K, 3) outward unit normals of a ring grid (rings around their centroid)."""
    dt = np.roll(P, -1, axis=1) - np.roll(P, 1, axis=1)
    ds = np.empty_like(P)
    ds[1:-1] = P[2:] - P[:-2]
    ds[0], ds[-1] = P[1] - P[0], P[-1] - P[-2]
    n = np.cross(dt, ds)
    n /= np.maximum(np.linalg.norm(n, axis=2, keepdims=True), 1e-12)
    out = P - P.mean(axis=1, keepdims=True)
    n *= np.where(np.sum(n * out, axis=2, keepdims=True) < 0, -1.0, 1.0)
    return n


class _Grid:
    """A ring-grid polydata whose points and normals are updated in place.

    With ``tcoords`` the first column is repeated at the end (a texture seam),
    so that the texture runs once round the ring without a backward jump.
    """

    def __init__(self, P: NDArray, tcoords: bool = False, repeat: tuple[int, int] = (3, 3)) -> None:
        R, K, _ = P.shape
        self.seam = tcoords
        cols = K + 1 if tcoords else K
        self.poly = vtk.vtkPolyData()
        pts = vtk.vtkPoints()
        pts.SetData(numpy_to_vtk(self._close(P).reshape(-1, 3).astype(np.float64), deep=True))
        self.poly.SetPoints(pts)
        cells = vtk.vtkCellArray()
        faces = _grid_faces(R, cols, closed=not tcoords)
        cells.ImportLegacyFormat(numpy_to_vtkIdTypeArray(faces, deep=True))
        self.poly.SetPolys(cells)
        nrm = numpy_to_vtk(self._close(_grid_normals(P)).reshape(-1, 3), deep=True)
        nrm.SetName("Normals")
        self.poly.GetPointData().SetNormals(nrm)
        if tcoords:
            u, v = np.meshgrid(np.linspace(0, 1, R), np.linspace(0, 1, cols), indexing="ij")
            uv = np.stack([v.ravel() * repeat[0], u.ravel() * repeat[1]], 1)
            self.poly.GetPointData().SetTCoords(numpy_to_vtk(uv, deep=True))
        self._pts = vtk_to_numpy(pts.GetData())
        self._nrm = vtk_to_numpy(nrm)

    def _close(self, A: NDArray) -> NDArray:
        return np.concatenate([A, A[:, :1]], axis=1) if self.seam else A

    def update(self, P: NDArray) -> None:
        """Replace the grid points ``(R, K, 3)`` (same shape) and recompute the normals."""
        self._pts[:] = self._close(P).reshape(-1, 3)
        self._nrm[:] = self._close(_grid_normals(P)).reshape(-1, 3)
        self.poly.GetPoints().Modified()
        self.poly.GetPointData().GetNormals().Modified()
        self.poly.Modified()


def _loft(
    levels: Sequence[tuple[float, float, float, float]],
    cx: float = 0.0,
    k: int = 48,
    sx: float = 1.0,
    sz: float = 1.0,
) -> NDArray:
    """(R, K, 3) horizontal elliptical rings ``(z, ax, ay, y0)`` about x = cx."""
    t = np.linspace(0, 2 * np.pi, k, endpoint=False)
    rings = [
        np.stack([cx + sx * ax * np.cos(t), y0 + ay * np.sin(t), np.full(k, z * sz)], 1)
        for z, ax, ay, y0 in levels
    ]
    return np.array(rings)


def _hand_mesh(anthro: Anthropometry, mirrored: bool = False) -> pv.PolyData:
    """Hand in its local frame: x radial (thumb side), y dorsal (back of the hand), z along
    the forearm; ``mirrored`` flips x (a left hand in a right-handed frame)."""
    s = anthro.hand_length / 0.19
    w = anthro.hand_width / 0.085
    parts = [
        pv.ParametricEllipsoid(0.040 * w, 0.016 * s, 0.058 * s, u_res=24, v_res=16).translate(
            (0.0, 0.0, 0.050 * s)
        )
    ]
    # fingers: index (radial, +x) to little; proximal segment straight, distal curled to the palm
    for x, length in ((0.027, 0.080), (0.009, 0.088), (-0.009, 0.082), (-0.027, 0.066)):
        base = np.array([x * w, -0.002, 0.098 * s])
        l1, l2 = 0.55 * length * s, 0.45 * length * s
        mid = base + np.array([0.0, 0.0, l1])
        d2 = np.array([0.0, -0.45, 0.89])
        tip = mid + l2 * d2
        r = 0.0085 * w
        parts += [
            pv.Cylinder(
                center=(base + mid) / 2, direction=(0, 0, 1), radius=r, height=l1, resolution=14
            ),
            pv.Cylinder(
                center=(mid + tip) / 2, direction=d2, radius=r * 0.92, height=l2, resolution=14
            ),
            pv.Sphere(radius=r, center=mid, theta_resolution=12, phi_resolution=8),
            pv.Sphere(radius=r * 0.92, center=tip, theta_resolution=12, phi_resolution=8),
        ]
    # thumb on the radial side, pointing out and forward, slightly to the palm
    tb = np.array([0.030 * w, -0.008, 0.030 * s])
    td = np.array([0.55, -0.30, 0.78])
    td /= np.linalg.norm(td)
    tl = 0.062 * s
    parts += [
        pv.Cylinder(
            center=tb + td * tl / 2, direction=td, radius=0.0105 * w, height=tl, resolution=14
        ),
        pv.Sphere(radius=0.0105 * w, center=tb + td * tl, theta_resolution=12, phi_resolution=8),
        pv.Sphere(radius=0.013 * w, center=tb, theta_resolution=12, phi_resolution=8),
    ]
    hand = pv.merge(
        [
            p.triangulate().compute_normals(consistent_normals=False, split_vertices=False)
            for p in parts
        ]
    )
    if mirrored:
        hand.points[:, 0] *= -1
        hand.point_data["Normals"][:, 0] *= -1
    return hand


def _quad(o: NDArray, du: NDArray, dv: NDArray, res: int = 8, tile: float = 1.2) -> pv.PolyData:
    """Subdivided rectangle ``o + s du + t dv``, texture repeating every ``tile`` metres."""
    s, t = np.meshgrid(np.linspace(0, 1, res + 1), np.linspace(0, 1, res + 1), indexing="ij")
    pts = o + s.reshape(-1, 1) * du + t.reshape(-1, 1) * dv
    i0 = (np.arange(res)[:, None] * (res + 1) + np.arange(res)[None, :]).ravel()
    faces = np.stack([np.full_like(i0, 4), i0, i0 + res + 1, i0 + res + 2, i0 + 1], 1).ravel()
    quad = pv.PolyData(pts, faces)
    quad.active_texture_coordinates = np.stack(
        [s.ravel() * np.linalg.norm(du) / tile, t.ravel() * np.linalg.norm(dv) / tile], 1
    )
    n = np.cross(du, dv)
    quad.point_data["Normals"] = np.repeat((n / np.linalg.norm(n))[None], len(pts), axis=0)
    quad.point_data.active_normals_name = "Normals"
    return quad


def _texture(kind: str, seed: int, size: int = 256,
             fabric_rgb: Sequence[float] = TOP_RGB) -> vtk.vtkTexture:
    """Procedural textures (uint8 RGB): floor tiles, painted wall, knit fabric."""
    rng = np.random.default_rng(seed)
    # periodic (tileable) smooth noise: random spectrum with a Gaussian fall-off
    fy, fx = np.meshgrid(np.fft.fftfreq(size), np.fft.rfftfreq(size), indexing="ij")
    spec = rng.normal(size=fy.shape) + 1j * rng.normal(size=fy.shape)
    noise = np.fft.irfft2(
        spec * np.exp(-(fx**2 + fy**2) * (2 * np.pi * 2.0) ** 2 / 2), (size, size)
    )
    noise /= max(float(np.abs(noise).max()), 1e-6)
    if kind == "floor":
        base = np.array([0.42, 0.45, 0.47])
        img = base[None, None] * (1 + 0.10 * noise[..., None])
        g = np.zeros((size, size), bool)
        g[:: size // 4, :] = True
        g[:, :: size // 4] = True
        img[g] *= 0.7
    elif kind == "wall":
        img = np.array([0.70, 0.75, 0.80])[None, None] * (1 + 0.05 * noise[..., None])
    elif kind == "skin":   # subtle mottling of bare skin
        img = np.array(fabric_rgb)[None, None] * (1 + 0.045 * noise[..., None])
    else:  # fabric
        yy, xx = np.mgrid[0:size, 0:size]
        rib = 0.06 * np.sin(xx * 2 * np.pi / 6)
        img = np.array(fabric_rgb)[None, None] * (1 + rib[..., None] + 0.08 * noise[..., None])
    img = np.clip(img * 255, 0, 255).astype(np.uint8)
    tex = vtk.vtkTexture()
    tex.SetInputData(_image_data(img))
    tex.InterpolateOn()
    tex.RepeatOn()
    return tex


def _image_data(img: NDArray) -> vtk.vtkImageData:
    h, w, _ = img.shape
    data = vtk.vtkImageData()
    data.SetDimensions(w, h, 1)
    arr = numpy_to_vtk(img[::-1].reshape(-1, 3).copy(), deep=True, array_type=vtk.VTK_UNSIGNED_CHAR)
    data.GetPointData().SetScalars(arr)
    return data


# ------------------------------------------------------------------- scene
@dataclass
class _CamSetup:
    """One calibrated camera prepared for rendering (canvas with distortion margins)."""

    camera: Camera
    vtk_camera: vtk.vtkCamera
    canvas: tuple[int, int]
    maps: tuple[NDArray, NDArray] | None  # fixed-point remap maps, None = no distortion
    maps_nearest: tuple[NDArray, NDArray] | None


def _projection(K: NDArray, w: int, h: int) -> NDArray:
    """OpenGL projection from K: OpenCV pixel centre u maps to GL window x = u + 0.5,
    image row v to GL y = h - (v + 0.5) (GL rows count from the bottom)."""
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    n, f = NEAR, FAR
    return np.array(
        [
            [2 * fx / w, 0, 1 - 2 * (cx + 0.5) / w, 0],
            [0, 2 * fy / h, 2 * (cy + 0.5) / h - 1, 0],
            [0, 0, -(f + n) / (f - n), -2 * f * n / (f - n)],
            [0, 0, -1, 0],
        ]
    )


def _undistort_grid(cam: Camera) -> tuple[NDArray, tuple[int, int]]:
    """Undistorted positions ``(H, W, 2)`` of every output pixel and the margins they need."""
    w, h = cam.image_size
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    und = cam.undistort_pixels(np.stack([u.ravel(), v.ravel()], 1)).reshape(h, w, 2)
    mx = int(math.ceil(max(0.0, -und[..., 0].min(), und[..., 0].max() - (w - 1)))) + 2
    my = int(math.ceil(max(0.0, -und[..., 1].min(), und[..., 1].max() - (h - 1)))) + 2
    return und, (mx, my)


def prepare_rig(rig: Rig | Sequence[Camera]) -> list[_CamSetup]:
    """:func:`prepare_camera` for every camera, all on one common canvas size.

    One render window serves all cameras; keeping its size fixed avoids
    re-allocating the off-screen framebuffer between cameras (with Mesa's
    llvmpipe, shading after such a resize was seen to differ by a few DN).
    """
    need = []
    for cam in rig:
        mx, my = _undistort_grid(cam)[1] if cam.has_distortion else (0, 0)
        need.append((cam.image_size[0] + 2 * mx, cam.image_size[1] + 2 * my))
    canvas = (max(n[0] for n in need), max(n[1] for n in need))
    return [prepare_camera(cam, canvas) for cam in rig]


def prepare_camera(cam: Camera, canvas: tuple[int, int] | None = None) -> _CamSetup:
    """VTK camera and distortion maps reproducing ``cam`` exactly.

    The undistorted image is rendered on a canvas enlarged by the margins the
    inverse distortion needs; output pixel ``p`` takes the canvas value at
    ``cam.undistort_pixels(p)`` (+ offset), so that a world point lands where
    ``cam.project`` (= ``cv2.projectPoints``) puts it.

    Parameters
    ----------
    cam : Camera
    canvas : (2,) int, optional
        Render size ``(width, height)``; default the smallest that works.
    """
    w, h = cam.image_size
    und, (mx, my) = _undistort_grid(cam) if cam.has_distortion else (None, (0, 0))
    cw, ch = canvas if canvas is not None else (w + 2 * mx, h + 2 * my)
    ox, oy = (cw - w) // 2, (ch - h) // 2
    if ox < mx or oy < my:
        raise ValueError(f"canvas {cw}x{ch} is too small for camera {cam.name!r}")
    maps = maps_n = None
    if und is not None:
        fx_ = (und[..., 0] + ox).astype(np.float32)
        fy_ = (und[..., 1] + oy).astype(np.float32)
        maps = cv2.convertMaps(fx_, fy_, cv2.CV_16SC2)
        maps_n = (fx_, fy_)
    elif (cw, ch) != (w, h):
        u, v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
        maps_n = (u + ox, v + oy)
        maps = cv2.convertMaps(*maps_n, cv2.CV_16SC2)
    K = cam.K.copy()
    K[0, 2] += ox
    K[1, 2] += oy
    R, t = cam.R, cam.t
    C = -R.T @ t
    vc = vtk.vtkCamera()
    vc.SetPosition(*C)
    vc.SetFocalPoint(*(C + R[2]))
    vc.SetViewUp(*(-R[1]))
    m = vtk.vtkMatrix4x4()
    P = _projection(K, cw, ch)
    for i in range(4):
        for j in range(4):
            m.SetElement(i, j, float(P[i, j]))
    vc.SetExplicitProjectionTransformMatrix(m)
    vc.SetUseExplicitProjectionTransformMatrix(True)
    vc.SetClippingRange(NEAR, FAR)
    return _CamSetup(cam, vc, (cw, ch), maps, maps_n)


class PhantomScene:
    """The phantom's VTK scene, built once; :meth:`set_pose` moves the arm.

    Parameters
    ----------
    anthro : Anthropometry
    wand_length : float or None
        Add an LED wand of this length (hidden until :meth:`set_wand`).
    seed : int
        Seeds the procedural textures.
    light_scale : float
        Scales every light (the wand protocol dims the room).
    structure : bool
        Add the thesis rig's 2.5 m cube camera structure (section 4.4).
    top_rgb : (3,) float
        Colour of the sleeveless top (sRGB in [0, 1]).
    """

    def __init__(
        self,
        anthro: Anthropometry,
        *,
        wand_length: float | None = None,
        seed: int = 0,
        light_scale: float = 1.0,
        structure: bool = True,
        top_rgb: Sequence[float] = TOP_RGB,
    ) -> None:
        self.anthro = anthro
        self._top_rgb = tuple(float(v) for v in top_rgb)
        self.window = vtk.vtkRenderWindow()
        self.window.SetOffScreenRendering(1)
        self.window.SetMultiSamples(0)
        self.window.SetSize(64, 48)
        self.renderer = vtk.vtkRenderer()
        self.renderer.SetBackground(0.05, 0.05, 0.05)
        self.renderer.SetTwoSidedLighting(False)
        self.renderer.SetAutomaticLightCreation(False)
        self.window.AddRenderer(self.renderer)
        self._parts: list[tuple[vtk.vtkActor, str, str]] = []  # actor, label, group
        self._saved: dict[int, tuple] = {}
        self._pixels = vtk.vtkUnsignedCharArray()
        skin = tuple(anthro.skin_color)
        self._build_room(seed, structure)
        self._build_lights(light_scale)
        self._build_person(skin, seed)
        self._build_wand(wand_length)
        self.set_pose(None)
        self.set_wand(None)

    # ------------------------------------------------------------ building
    def _add(
        self,
        poly: vtk.vtkPolyData,
        rgb: Sequence[float],
        label: str,
        group: str,
        *,
        texture: vtk.vtkTexture | None = None,
        specular: float = 0.0,
        ambient: float = 0.22,
        lit: bool = True,
    ) -> vtk.vtkActor:
        mapper = vtk.vtkPolyDataMapper()
        mapper.SetInputData(poly)
        mapper.ScalarVisibilityOff()
        actor = vtk.vtkActor()
        actor.SetMapper(mapper)
        p = actor.GetProperty()
        p.SetColor(*rgb)
        p.SetAmbient(ambient)
        p.SetDiffuse(0.8)
        p.SetSpecular(specular)
        p.SetSpecularPower(14)
        p.SetInterpolationToGouraud()
        if not lit:
            p.LightingOff()
        if texture is not None:
            actor.SetTexture(texture)
        self.renderer.AddActor(actor)
        self._parts.append((actor, label, group))
        return actor

    def _build_room(self, seed: int, structure: bool) -> None:
        floor_t, wall_t = _texture("floor", seed), _texture("wall", seed + 1)
        x0, x1, y0, y1, top = -2.4, 2.4, -1.8, 3.0, 2.8
        X, Y, Z = x1 - x0, y1 - y0, top
        planes = [  # origin, edge u, edge v (u x v points into the room), texture, colour
            ((x0, y0, 0), (X, 0, 0), (0, Y, 0), floor_t, (1, 1, 1)),
            ((x0, y0, top), (0, Y, 0), (X, 0, 0), None, (0.86, 0.87, 0.88)),
            ((x0, y0, 0), (0, 0, Z), (0, Y, 0), wall_t, (1, 1, 1)),
            ((x1, y0, 0), (0, Y, 0), (0, 0, Z), wall_t, (0.95, 1, 1)),
            ((x0, y0, 0), (X, 0, 0), (0, 0, Z), wall_t, (1, 0.97, 1)),
            ((x0, y1, 0), (0, 0, Z), (X, 0, 0), wall_t, (1, 1, 0.96)),
        ]
        for o, du, dv, tex, rgb in planes:
            self._add(
                _quad(np.array(o, float), np.array(du, float), np.array(dv, float)),
                rgb,
                "room",
                "room",
                texture=tex,
            )
        # door, poster, skirting: a few non-skin shapes for realism
        self._add(pv.Box((x1 - 0.02, x1, 1.2, 2.1, 0, 2.05)), (0.30, 0.36, 0.42), "room", "room")
        self._add(pv.Box((-0.8, 0.3, y1 - 0.02, y1, 1.1, 1.9)), (0.22, 0.45, 0.35), "room", "room")
        self._add(pv.Box((x0, x0 + 0.02, -1.2, 0.4, 1.0, 1.6)), (0.55, 0.60, 0.72), "room", "room")
        if structure:
            self._build_structure()
        self._build_lamps()

    def _build_structure(self) -> None:
        """The reconfigurable camera structure of a 2.5 m cube (thesis 4.4)."""
        bars = []
        X, Y0, Y1, Z = 1.3, -0.75, 1.75, 2.5
        for x in (-X, X):
            for y in (Y0, Y1):
                bars.append(((x, y, 0), (x, y, Z)))
            bars.append(((x, Y0, Z), (x, Y1, Z)))
        for y in (Y0, Y1):
            bars.append(((-X, y, Z), (X, y, Z)))
        bars.append(((-X, 0.9, Z), (X, 0.9, Z)))
        for a, b in bars:
            a, b = np.array(a, float), np.array(b, float)
            bar = pv.Cylinder(center=(a + b) / 2, direction=b - a, radius=0.022,
                              height=float(np.linalg.norm(b - a)), resolution=12)
            self._add(bar, (0.55, 0.57, 0.6), "room", "room", specular=0.4)

    def _build_lamps(self) -> None:
        """Two stand lamps in the room's corners (thesis 5.1: stand lamps)."""
        for x, y in ((-2.05, -1.45), (2.05, 2.65)):
            pole = pv.Cylinder(center=(x, y, 0.85), direction=(0, 0, 1), radius=0.015, height=1.7,
                               resolution=16)
            self._add(pole, (0.2, 0.2, 0.2), "room", "room")
            shade = pv.Cone(center=(x, y, 1.78), direction=(0, 0, -1), height=0.25, radius=0.2,
                            resolution=24)
            self._add(shade, (0.95, 0.93, 0.85), "room", "room", lit=False)

    def _build_lights(self, scale: float) -> None:
        specs = [((0.0, 0.6, 2.7), (1.0, 1.0, 1.0), 0.55),          # ceiling
                 ((-2.05, -1.45, 1.75), (1.0, 0.93, 0.82), 0.45),   # the two stand lamps
                 ((2.05, 2.65, 1.75), (1.0, 0.95, 0.88), 0.40)]
        for pos, rgb, inten in specs:
            light = vtk.vtkLight()
            light.SetLightTypeToSceneLight()
            light.SetPositional(True)
            light.SetConeAngle(179.0)
            light.SetPosition(*pos)
            light.SetFocalPoint(0.1, 0.3, 1.2)
            light.SetColor(*rgb)
            light.SetIntensity(inten * scale)
            self.renderer.AddLight(light)

    def _build_person(self, skin: tuple, seed: int) -> None:
        """Torso in a sleeveless top, head, neck, legs, both shoulders, the hanging arm and
        the studied arm and hand (the only parts that move)."""
        a = self.anthro
        sx, sz = a.shoulder_width / 0.37, a.height / 1.75
        torso = _loft([(0.90, 0.165, 0.115, 0), (1.00, 0.155, 0.11, 0), (1.08, 0.14, 0.105, 0.005),
                       (1.20, 0.15, 0.115, 0.01), (1.30, 0.162, 0.12, 0.012),
                       (1.37, 0.168, 0.112, 0), (1.42, 0.158, 0.097, -0.005),
                       (1.46, 0.13, 0.078, -0.01), (1.485, 0.085, 0.06, -0.01)], sx=sx, sz=sz)
        self._add(_Grid(torso, tcoords=True).poly, (1, 1, 1), "clothes", "person",
                  texture=_texture("fabric", seed + 2, fabric_rgb=self._top_rgb))
        yoke = _loft([(1.45, 0.115, 0.07, 0.0), (1.485, 0.09, 0.06, 0.0),
                      (1.52, 0.056, 0.052, 0.0)], sx=sx, sz=sz)
        self._add(_Grid(yoke).poly, skin, "skin", "person", specular=0.12)
        self._build_head(skin, sz)
        hips = _loft([(0.93, 0.166, 0.116, 0), (0.86, 0.17, 0.115, 0), (0.80, 0.16, 0.1, 0)],
                     sx=sx, sz=sz)
        self._add(_Grid(hips).poly, TROUSERS_RGB, "clothes", "person")
        for x in (-0.09, 0.09):
            leg = pv.Cylinder(center=(x * sx, 0, 0.44 * sz), direction=(0, 0, 1), radius=0.072,
                              height=0.8 * sz, resolution=24)
            self._add(leg, TROUSERS_RGB, "clothes", "person")
            shoe = pv.Box((x * sx - 0.05, x * sx + 0.05, -0.06, 0.2, 0, 0.07))
            self._add(shoe, (0.1, 0.1, 0.1), "clothes", "person")
        r = 1.04 * max(a.shoulder_a, a.shoulder_b)  # deltoid cap around the humeral head
        for sgn in (1.0, -1.0):
            c = a.shoulder_centre * np.array([sgn, 1.0, 1.0]) + np.array([sgn * 0.002, 0, 0.004])
            cap = pv.Sphere(radius=r, center=c, theta_resolution=32, phi_resolution=24)
            self._add(cap, skin, "shoulder", "arm", specular=0.12)
        other = hanging_arm_geometry(a)
        skin_tex = _texture("skin", seed + 3, fabric_rgb=(1.0, 1.0, 1.0))
        self._add(_Grid(arm_surface(a, other), tcoords=True, repeat=(1, 4)).poly, skin, "skin",
                  "person", specular=0.12, texture=skin_tex)
        hand2 = self._add(_hand_mesh(a, a.side == "left"), skin, "skin", "person", specular=0.1)
        hand2.SetUserMatrix(_frame_matrix(other))
        # the studied arm: updated every frame
        self._arm = _Grid(arm_surface(a, arm_geometry(a, ArmPose())), tcoords=True, repeat=(1, 4))
        self._arm_actor = self._add(self._arm.poly, skin, "arm", "arm", specular=0.12,
                                    texture=skin_tex)
        self._hand_actor = self._add(_hand_mesh(a, a.side == "left"), skin, "hand", "arm",
                                     specular=0.1)

    def _build_head(self, skin: tuple, sz: float) -> None:
        """Neck, head with hair, nose, eyes, ears and mouth."""
        H = self.anthro.height
        head_c = np.array([0, 0.01, H - 0.115 * sz])

        def ell(ax: float, ay: float, az: float, at: NDArray, res: tuple[int, int] = (12, 8)):
            return pv.ParametricEllipsoid(ax, ay, az, u_res=res[0], v_res=res[1]).translate(at)

        parts = [
            (pv.Cylinder(center=(0, -0.005, H * 0.875), direction=(0, 0, 1), radius=0.052,
                         height=0.13 * sz, resolution=32), skin, "skin"),
            (ell(0.077, 0.095, 0.115 * sz, head_c, (40, 28)), skin, "skin"),
            (ell(0.015, 0.02, 0.028, head_c + [0, 0.095, -0.02]), skin, "skin"),
            (ell(0.081, 0.099, 0.095 * sz, head_c + [0, -0.014, 0.035], (40, 28)), HAIR_RGB,
             "clothes"),
            (ell(0.02, 0.005, 0.005, head_c + [0, 0.092, -0.05]), (0.45, 0.22, 0.22), "clothes"),
        ]
        for sgn in (1.0, -1.0):  # eyes, ears
            parts.append((ell(0.011, 0.006, 0.007, head_c + [sgn * 0.029, 0.088, 0.018]),
                          HAIR_RGB, "clothes"))
            parts.append((ell(0.012, 0.018, 0.03, head_c + [sgn * 0.074, -0.005, 0.0]), skin,
                          "skin"))
        for poly, rgb, label in parts:
            self._add(poly, rgb, label, "person", specular=0.1)

    def _build_wand(self, length: float | None) -> None:
        self._wand: list[vtk.vtkActor] = []
        self._wand_length = length
        if length is None:
            return
        stick = pv.Cylinder(
            center=(0, 0, 0), direction=(0, 0, 1), radius=0.008, height=length, resolution=16
        )
        self._wand.append(self._add(stick, (0.45, 0.32, 0.2), "wand", "wand"))
        for z in (-length / 2, length / 2):
            # a real LED ball's outline is a circle; a coarse mesh's is a polygon pointed
            # along the wand (16 x 12 facets biased the marker centres outward by
            # 0.06-0.12 px, a 1.5-2.4 mm scale error at 2-3 m: docs/calibration-notes.md)
            led = pv.Sphere(radius=0.012, center=(0, 0, z), theta_resolution=64, phi_resolution=48)
            self._wand.append(self._add(led, (1.0, 1.0, 1.0), "led", "wand", lit=False))

    # ------------------------------------------------------------- state
    def set_pose(self, pose: ArmPose | None) -> ArmGeometry | None:
        """Move the studied arm to ``pose``; ``None`` hides the person (empty room)."""
        visible = pose is not None
        for actor, _, group in self._parts:
            if group in ("person", "arm"):
                actor.SetVisibility(visible)
        if pose is None:
            return None
        g = arm_geometry(self.anthro, pose)
        self._arm.update(arm_surface(self.anthro, g))
        self._hand_actor.SetUserMatrix(_frame_matrix(g))
        return g

    def set_wand(self, markers: NDArray | None) -> None:
        """Place the wand between the two ``markers`` (2, 3); ``None`` hides it."""
        for actor in self._wand:
            actor.SetVisibility(markers is not None)
        if markers is None or not self._wand:
            return
        a, b = np.asarray(markers[0], float), np.asarray(markers[1], float)
        z = (b - a) / np.linalg.norm(b - a)
        x = np.cross(z, [0.0, 0.0, 1.0] if abs(z[2]) < 0.9 else [1.0, 0.0, 0.0])
        x /= np.linalg.norm(x)
        m = _matrix4(np.column_stack([x, np.cross(z, x), z]), (a + b) / 2)
        for actor in self._wand:
            actor.SetUserMatrix(m)

    # ------------------------------------------------------------ render
    def render(self, setup: _CamSetup) -> NDArray:
        """Render the current state into ``setup``'s camera: BGR uint8 ``(H, W, 3)``,
        lens distortion applied, no noise."""
        canvas = self._render_canvas(setup)
        if setup.maps is None:
            return canvas
        return cv2.remap(
            canvas, setup.maps[0], setup.maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
        )

    def _render_canvas(self, setup: _CamSetup) -> NDArray:
        w, h = setup.canvas
        # VTK uploads the lights' view-space positions only when the camera's MTime is newer
        # than the last upload; switching to an older camera object would reuse the previous
        # camera's light positions, so mark the camera modified on every switch.
        setup.vtk_camera.Modified()
        self.renderer.SetActiveCamera(setup.vtk_camera)
        if tuple(self.window.GetSize()) != (w, h):
            self.window.SetSize(w, h)
        self.window.Render()
        self.window.GetPixelData(0, 0, w - 1, h - 1, 0, self._pixels, 0)
        img = vtk_to_numpy(self._pixels).reshape(h, w, 3)
        return cv2.cvtColor(img[::-1], cv2.COLOR_RGB2BGR)

    def render_labels(self, setup: _CamSetup, *, only: Sequence[str] | None = None) -> NDArray:
        """Flat-colour ID pass: ``(H, W)`` uint8 of :data:`LABELS` values, distortion
        applied with nearest-neighbour lookup.  ``only`` keeps just those labels."""
        saved = []
        for actor, label, _ in self._parts:
            prop = vtk.vtkProperty()
            prop.LightingOff()
            v = LABELS[label] / 255.0
            prop.SetColor(v, v, v)
            saved.append((actor, actor.GetProperty(), actor.GetTexture(), actor.GetVisibility()))
            actor.SetProperty(prop)
            actor.SetTexture(None)
            if only is not None and label not in only:
                actor.SetVisibility(False)
        bg = self.renderer.GetBackground()
        self.renderer.SetBackground(0, 0, 0)
        try:
            canvas = self._render_canvas(setup)[..., 0]
        finally:
            self.renderer.SetBackground(*bg)
            for actor, prop, tex, vis in saved:
                actor.SetProperty(prop)
                actor.SetTexture(tex)
                actor.SetVisibility(vis)
        if setup.maps_nearest is None:
            return canvas
        return cv2.remap(canvas, *setup.maps_nearest, cv2.INTER_NEAREST)

    def close(self) -> None:
        """Release the render window."""
        self.window.Finalize()


def _matrix4(R: NDArray, t: NDArray) -> vtk.vtkMatrix4x4:
    m = vtk.vtkMatrix4x4()
    for i in range(3):
        for j in range(3):
            m.SetElement(i, j, float(R[i, j]))
        m.SetElement(i, 3, float(t[i]))
    return m


def _frame_matrix(g: ArmGeometry) -> vtk.vtkMatrix4x4:
    """Hand frame (a rotation): columns radial, dorsal (= -palm normal), forearm axis, origin at
    the wrist centre; for a left arm the radial column is negated (the mesh is mirrored)."""
    sgn = 1.0 if g.side == "right" else -1.0
    R = np.column_stack([sgn * g.radial, -g.palm_normal, g.forearm_dir])
    return _matrix4(R, g.W)


# ----------------------------------------------------------------- session
class _Sensor:
    """Sensor model: slight optical blur, then Gaussian read noise (DN, saturating).

    The noise comes from OpenCV's RNG (``cv2.randn``, three times faster than
    numpy here), seeded once per session by :func:`_render_videos`; frames are
    rendered in a fixed order, so a session is reproducible from its seed.
    """

    def __init__(self, sigma: float = 2.2, blur: float = 0.6) -> None:
        self.sigma, self.blur = sigma, blur
        self._noise: NDArray | None = None

    def __call__(self, img: NDArray) -> NDArray:
        if self._noise is None or self._noise.shape != img.shape:
            self._noise = np.empty(img.shape, np.int16)
        cv2.randn(self._noise, 0.0, self.sigma)
        return cv2.add(cv2.GaussianBlur(img, (3, 3), self.blur), self._noise, dtype=cv2.CV_8U)


def _session_toml(
    names: Sequence[str], side: str, protocol: str, background: int, seed: int
) -> str:
    lines = [
        'format = "limbscope-session/1"',
        'calibration = "calibration.toml"',
        "",
        "[subject]",
        f'id = "PH{seed % 10000:04d}"',
        f'side = "{side}"',
        "",
        "[acquisition]",
        "recorded_at = 2026-01-05T10:00:00",
        f"fps = {FPS}",
        f"background_frames = {background}",
        "skip_frames = 0",
        f'protocol = "phantom {protocol}"',
    ]
    for n in names:
        lines += ["", "[[camera]]", f'name = "{n}"', f'source = "{n}.avi"']
    return "\n".join(lines) + "\n"


def _prepare_out(out_dir: Path, overwrite: bool) -> None:
    if out_dir.exists() and not out_dir.is_dir():
        raise SessionError("exists and is not a folder", out_dir)
    if out_dir.is_dir() and any(out_dir.iterdir()) and not overwrite:
        raise SessionError(
            "folder is not empty (pass overwrite=True / --overwrite to replace it)", out_dir
        )
    if not out_dir.parent.is_dir():
        raise SessionError("parent folder does not exist", out_dir.parent)


def _finish(tmp: Path, out_dir: Path) -> None:
    """Move the finished temp folder into place (replacing an old one only now)."""
    old = None
    if out_dir.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.old-", dir=out_dir.parent))
        os.rename(out_dir, old / "x")
    os.rename(tmp, out_dir)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def make_phantom_session(
    out_dir: str | os.PathLike[str],
    protocol: str = "motion",
    frames: int | None = None,
    seed: int = 0,
    anthro: Anthropometry | None = None,
    layout: str = "thesis",
    *,
    noise: bool = True,
    scale: float = 1.0,
    background_frames: int | None = None,
    wand_length: float = 0.5,
    overwrite: bool = False,
    skin_tone: float | None = None,
    side: str | None = None,
    labels: bool = False,
    light_scale: float = 1.0,
    top_rgb: Sequence[float] = TOP_RGB,
) -> Path:
    """Render a phantom session folder (FORMATS.md sections 1, 2 and 4).

    Parameters
    ----------
    out_dir : path-like
        New (or empty) folder; written atomically (rendered into a temporary
        sibling, renamed at the end).
    protocol : {"motion", "yaw", "pitch", "roll", "elbow", "wrist", "wand"}
    frames : int, optional
        ``motion``: number of frames (default 250); static series: frames per
        table row (default 1); ``wand``: number of frames (default 200).
    seed : int
        Seeds the motion drift, the wand path, textures and sensor noise.
    anthro : Anthropometry, optional
        Default: the thesis subject (right arm).
    layout : str
        A key of ``core.phantom.rig_layouts`` (``thesis``, ``ring3``, ``lab4``).
    noise : bool
        Sensor blur and noise (off: exact renders, for self-consistency tests).
    scale : float
        Image size factor (small renders for tests).
    background_frames : int, optional
        Leading empty-room frames (default 10, thesis 5.1; 0 for ``wand``).
    wand_length : float
        LED separation for ``wand``, metres.
    overwrite : bool
        Replace a non-empty ``out_dir``.
    skin_tone, side : optional
        Shortcuts overriding ``anthro.skin_tone`` and ``anthro.side``.
    labels : bool
        Also write the flat ID pass of every frame set as
        ``labels/<camera>/<frame:06d>.png`` (uint8 :data:`LABELS` values, lens
        distortion applied, no noise): exact segmentation ground truth, with
        occlusion.  Not part of FORMATS.md; the engine never reads it.
    light_scale : float
        Brightness of all room lights (1 = normal; the wand protocol uses 0.6 of it).
    top_rgb : (3,) float
        Colour of the sleeveless top.

    Returns
    -------
    Path
        The session folder.
    """
    if protocol not in PROTOCOLS:
        raise ValueError(
            f"Invalid value for the 'protocol' parameter. Allowed values are "
            f"{', '.join(repr(p) for p in PROTOCOLS)}, but got {protocol!r} instead."
        )
    if layout not in rig_layouts:
        raise ValueError(
            f"Invalid value for the 'layout' parameter. Allowed values are "
            f"{', '.join(repr(k) for k in rig_layouts)}, but got {layout!r} instead."
        )
    anthro = anthro or Anthropometry()
    if skin_tone is not None:
        anthro = replace(anthro, skin_tone=float(skin_tone))
    if side is not None:
        anthro = replace(anthro, side=side)
    out_dir = Path(out_dir).absolute()
    _prepare_out(out_dir, overwrite)
    rig = scaled_rig(rig_layouts[layout](anthro.side), scale)
    wand = protocol == "wand"
    poses = [] if wand else protocol_poses(protocol, frames, seed)
    markers = (
        wand_trajectory(200 if frames is None else int(frames), seed, wand_length) if wand else None
    )
    n = len(markers) if wand else len(poses)
    bg = (0 if wand else 10) if background_frames is None else int(background_frames)
    if bg < 0:
        raise ValueError(f"background_frames must be >= 0, got {bg}")
    if not (math.isfinite(light_scale) and light_scale > 0):
        raise ValueError(f"light_scale must be > 0, got {light_scale!r}")
    if len(top_rgb) != 3 or not all(0.0 <= float(v) <= 1.0 for v in top_rgb):
        raise ValueError(f"top_rgb must be three values in [0, 1], got {top_rgb!r}")
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.tmp-", dir=out_dir.parent))
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o777 & ~umask)
    try:
        look = {"light_scale": light_scale * (0.6 if wand else 1.0),
                "structure": layout == "thesis", "top_rgb": top_rgb}
        geoms = _render_videos(tmp, rig, anthro, poses, markers, bg, seed, noise, wand_length,
                               look, labels)
        write_calibration(rig, tmp / "calibration.toml")
        (tmp / "session.toml").write_text(
            _session_toml(rig.names, anthro.side, protocol, bg, seed), encoding="utf-8"
        )
        times = (bg + np.arange(n)) / FPS
        if wand:
            _write_wand_truth(tmp / "ground_truth.csv", markers, times)
        else:
            _write_truth(tmp / "ground_truth.csv", geoms, times, anthro.side)
        _write_manifest(
            tmp / "phantom.json",
            protocol,
            seed,
            layout,
            scale,
            noise,
            anthro,
            poses,
            wand_length if wand else None,
            bg,
        )
        _finish(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out_dir


def _frames_state(
    poses: Sequence[ArmPose], markers: NDArray | None, bg: int
) -> Iterator[tuple[ArmPose | None, NDArray | None]]:
    for _ in range(bg):
        yield None, None
    if markers is not None:
        for m in markers:
            yield None, m
    else:
        for p in poses:
            yield p, None


def _render_videos(folder: Path, rig: Rig, anthro: Anthropometry, poses: Sequence[ArmPose],
                   markers: NDArray | None, bg: int, seed: int, noise: bool, wand_length: float,
                   look: dict, labels: bool) -> list[ArmGeometry]:
    """Render every frame into every camera's AVI; optionally the ID pass as PNGs."""
    wand = markers is not None
    scene = PhantomScene(anthro, wand_length=wand_length if wand else None, seed=seed, **look)
    setups = prepare_rig(rig)
    cv2.setRNGSeed(int(seed) * 7919 + 17)
    sensor = _Sensor()
    writers = []
    geoms: list[ArmGeometry] = []
    try:
        for c in rig:
            path = folder / f"{c.name}.avi"
            wr = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), FPS, c.image_size)
            if not wr.isOpened():
                raise VideoError("cannot open an MJPG video writer", path)
            writers.append(wr)
            if labels:
                (folder / "labels" / c.name).mkdir(parents=True)
        for i, (pose, m) in enumerate(_frames_state(poses, markers, bg)):
            g = scene.set_pose(pose)
            scene.set_wand(m)
            if g is not None:
                geoms.append(g)
            for setup, wr in zip(setups, writers, strict=True):
                img = scene.render(setup)
                wr.write(sensor(img) if noise else img)
                if labels and i >= bg:
                    png = folder / "labels" / setup.camera.name / f"{i - bg:06d}.png"
                    if not cv2.imwrite(str(png), scene.render_labels(setup)):
                        raise VideoError("cannot write the label image", png)
    finally:
        for wr in writers:
            wr.release()
        scene.close()
    return geoms


def _write_truth(path: Path, geoms: Sequence[ArmGeometry], times: NDArray, side: str) -> None:
    from limbscope.core.results import frame_result, write_ground_truth

    rows = [
        frame_result(k, float(times[k]), g.ellipses, side, thumb_dir=g.radial)
        for k, g in enumerate(geoms)
    ]
    write_ground_truth(path, rows)


def _write_wand_truth(path: Path, markers: NDArray, times: NDArray) -> None:
    cols = ["frame", "time_s"] + [f"led{i}_{c}" for i in (0, 1) for c in "xyz"]
    lines = [",".join(cols)]
    for k, (m, t) in enumerate(zip(markers, times, strict=True)):
        lines.append(",".join([str(k), f"{t:.6f}"] + [f"{v:.6f}" for v in m.ravel()]))
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def _write_manifest(
    path: Path,
    protocol: str,
    seed: int,
    layout: str,
    scale: float,
    noise: bool,
    anthro: Anthropometry,
    poses: Sequence[ArmPose],
    wand: float | None,
    bg: int,
) -> None:
    lh, lf, b = anthro.solved if wand is None else (math.nan,) * 3
    doc = {
        "format": "limbscope-phantom/1",
        "protocol": protocol,
        "seed": seed,
        "layout": layout,
        "scale": scale,
        "noise": noise,
        "background_frames": bg,
        "anthropometry": asdict(anthro),
        "solved": {
            "humerus_centre_distance_m": lh,
            "forearm_centre_distance_m": lf,
            "elbow_b_m": b,
        },
        "wand_length_m": wand,
        "labels": LABELS,
        "poses": [asdict(p) for p in poses],
    }
    path.write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")


def contact_sheet(
    session: str | os.PathLike[str],
    frames: Sequence[int],
    out_png: str | os.PathLike[str],
    tile_width: int = 320,
) -> Path:
    """Save a cameras x frames grid of a session's video frames as a PNG.

    Parameters
    ----------
    session : path-like
        A session folder with ``session.toml`` and ``camN.avi`` streams.
    frames : sequence of int
        Frame-set indices (after the background frames), one column each.
    out_png : path-like
    tile_width : int
        Width of one tile in pixels.

    Returns
    -------
    Path
    """
    from limbscope.core.session import load_session

    s = load_session(session)
    bg = s.acquisition.background_frames + s.acquisition.skip_frames
    rows = []
    for stream in s.streams:
        cap = cv2.VideoCapture(str(stream.source))
        tiles = []
        for k in frames:
            cap.set(cv2.CAP_PROP_POS_FRAMES, bg + k)
            ok, img = cap.read()
            if not ok:
                raise VideoError(f"cannot read frame {bg + k}", stream.source)
            h = int(round(img.shape[0] * tile_width / img.shape[1]))
            tile = cv2.resize(img, (tile_width, h), interpolation=cv2.INTER_AREA)
            cv2.putText(
                tile,
                f"{stream.name} frame {k + 1}",
                (6, 18),
                cv2.FONT_HERSHEY_SIMPLEX,
                0.5,
                (255, 255, 255),
                1,
                cv2.LINE_AA,
            )
            tiles.append(tile)
        cap.release()
        rows.append(np.hstack(tiles))
    out = Path(out_png)
    if not cv2.imwrite(str(out), np.vstack(rows)):
        raise VideoError("cannot write the contact sheet", out)
    return out
