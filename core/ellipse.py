"""Planar ellipse utilities for the 3D stage (thesis section 4.8).

* parametric form (thesis eq. 4.3) <-> general conic ``x^T C x = 0``;
* the direct least-squares ellipse fit to points (Fitzgibbon, Pilu & Fisher
  1999, in the numerically stable form of Halir & Flusser 1998): exact for
  five or more exact points;
* residuals in the data's own units: an approximate geometric (Sampson)
  distance for points on the ellipse, and for tangent lines the gap between
  the line and the parallel tangent (zero exactly when ``l^T C* l = 0``, the
  dual conic ``C*`` being the adjugate of ``C``);
* the *perspective ellipse* (thesis Fig. 4.22): the ellipse through the two
  contour points of the reference view and tangent to the epipolar lines of
  the other views' contour points, by non-linear least squares;
* an ellipse from tangent lines alone, used by the multi-view method: a
  closed-form dual-conic fit (:func:`fit_ellipse_dual`) refined by a small
  Levenberg-Marquardt solver with an optional soft-L1 loss.

A failure to fit is data: fits return an :class:`EllipseFit` whose
``ellipse`` is None and whose ``reason`` says why.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from limbscope.core.vec import norm as vnorm
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares

__all__ = [
    "Ellipse2D",
    "EllipseFit",
    "conic_from_ellipse",
    "ellipse_from_conic",
    "fit_ellipse",
    "fit_ellipse_constraints",
    "fit_ellipse_dual",
    "fit_ellipse_to_tangents",
    "fit_perspective_ellipse",
    "point_residuals",
    "tangent_residuals",
]


@dataclass(frozen=True)
class Ellipse2D:
    """An ellipse in parametric form (thesis eq. 4.3).

    Parameters
    ----------
    centre : (2,) array
        ``(X_c, Y_c)``.
    a, b : float
        Semi-major and semi-minor axes, ``a >= b > 0``.
    phi : float
        Angle from the x axis to the major axis, radians, in ``(-pi/2, pi/2]``.
    """

    centre: NDArray
    a: float
    b: float
    phi: float

    def __post_init__(self) -> None:
        c = np.array(self.centre, dtype=np.float64).reshape(2)
        a, b, phi = float(self.a), float(self.b), float(self.phi)
        c0, c1 = c.tolist()
        if not (math.isfinite(c0) and math.isfinite(c1) and math.isfinite(phi)
                and math.isfinite(a) and a > 0 and b > 0):
            raise ValueError(f"invalid ellipse: centre={c}, a={a}, b={b}, phi={phi}")
        if b > a:  # keep a >= b: the major axis turns by 90 degrees
            a, b, phi = b, a, phi + np.pi / 2
        phi = _wrap_half_turn(phi)
        c.setflags(write=False)
        object.__setattr__(self, "centre", c)
        object.__setattr__(self, "a", a)
        object.__setattr__(self, "b", b)
        object.__setattr__(self, "phi", phi)

    @property
    def axes(self) -> NDArray:
        """(2, 2) unit major (row 0) and minor (row 1) axis directions."""
        c, s = np.cos(self.phi), np.sin(self.phi)
        return np.array([[c, s], [-s, c]])

    @property
    def shape_matrix(self) -> NDArray:
        """(2, 2) ``M = a^2 u u^T + b^2 v v^T``: the ellipse is ``(x-c)^T M^-1 (x-c) = 1``."""
        u, v = self.axes
        return self.a**2 * np.outer(u, u) + self.b**2 * np.outer(v, v)

    def points(self, t: ArrayLike | int = 8) -> NDArray:
        """Points ``(N, 2)`` at parameters ``t`` (thesis eq. 4.3); an int ``N`` spaces N evenly."""
        if isinstance(t, int | np.integer):
            t = 2 * np.pi * np.arange(int(t)) / int(t)
        t = np.asarray(t, dtype=np.float64)
        cphi, sphi = np.cos(self.phi), np.sin(self.phi)
        ct, st = np.cos(t), np.sin(t)
        x = self.centre[0] + self.a * ct * cphi - self.b * st * sphi  # thesis eq. 4.3
        y = self.centre[1] + self.a * ct * sphi + self.b * st * cphi
        return np.column_stack([x, y])


def _wrap_half_turn(phi: float) -> float:
    """Wrap an axis angle to ``(-pi/2, pi/2]``."""
    # Python's float % is numpy's float mod (fmod, then the divisor's sign), without the ufunc
    phi = (float(phi) + math.pi / 2) % math.pi - math.pi / 2
    return math.pi / 2 if phi == -math.pi / 2 else phi


@dataclass(frozen=True)
class EllipseFit:
    """Outcome of a fit.

    Attributes
    ----------
    ellipse : Ellipse2D or None
        None when the fit failed.
    reason : str
        Empty on success, else why the fit failed.
    rms : float
        RMS of the residuals in the data's units (NaN on failure).
    """

    ellipse: Ellipse2D | None
    reason: str = ""
    rms: float = float("nan")


# --------------------------------------------------------------------- conics
def conic_from_ellipse(e: Ellipse2D) -> NDArray:
    """Symmetric ``(3, 3)`` conic ``C`` with ``x^T C x = 0`` on the ellipse, unit Frobenius norm."""
    Minv = np.linalg.inv(e.shape_matrix)
    c = e.centre
    C = np.empty((3, 3))
    C[:2, :2] = Minv
    C[:2, 2] = C[2, :2] = -Minv @ c
    C[2, 2] = c @ Minv @ c - 1.0
    return C / np.linalg.norm(C)


def ellipse_from_conic(C: ArrayLike) -> Ellipse2D | None:
    """Parametric form of a conic matrix, or None when it is not a real ellipse.

    Parameters
    ----------
    C : (3, 3) array or (6,) array
        Symmetric conic matrix, or coefficients ``(A, B, C, D, E, F)`` of
        ``A x^2 + B xy + C y^2 + D x + E y + F = 0``.
    """
    C = np.asarray(C, dtype=np.float64)
    if C.shape == (6,):
        A, B, Cc, D, E, F = C
        C = np.array([[A, B / 2, D / 2], [B / 2, Cc, E / 2], [D / 2, E / 2, F]])
    if C.shape != (3, 3) or not np.all(np.isfinite(C)):
        return None
    C = (C + C.T) / 2
    Q = C[:2, :2]
    if np.linalg.det(Q) <= 1e-14 * np.sum(Q * Q):
        return None  # parabola, hyperbola or degenerate
    centre = np.linalg.solve(Q, -C[:2, 2])
    k = -(C[2, 2] + C[:2, 2] @ centre)  # (x-c)^T Q (x-c) = k
    lam, vec = np.linalg.eigh(Q / k if k != 0 else Q * np.nan)
    if not np.all(np.isfinite(lam)) or lam[0] <= 0:
        return None  # imaginary ellipse or a point
    a, b = 1 / np.sqrt(lam[0]), 1 / np.sqrt(lam[1])
    return Ellipse2D(centre, a, b, float(np.arctan2(vec[1, 0], vec[0, 0])))


# ------------------------------------------------------------------ residuals
def point_residuals(e: Ellipse2D, x: ArrayLike) -> NDArray:
    """Signed approximate distance ``(N,)`` of points to the ellipse (positive outside).

    The Sampson distance of ``f(x) = (x-c)^T M^-1 (x-c) - 1``, i.e. ``f / |grad f|``,
    which equals the Euclidean distance to first order near the curve.
    """
    x = np.asarray(x, dtype=np.float64).reshape(-1, 2)
    u = (x - e.centre) @ e.axes.T  # coordinates along the major and minor axes
    g = u / np.array([e.a**2, e.b**2])
    f = np.sum(u * g, axis=1) - 1.0
    return f / (2.0 * np.maximum(np.linalg.norm(g, axis=1), 1e-300))


def tangent_residuals(e: Ellipse2D, lines: ArrayLike) -> NDArray:
    """Tangency residual ``(L,)`` of lines ``(a, b, c)``, ``a^2 + b^2 = 1``.

    ``|n . centre + c| - sqrt(n^T M n)``: the signed gap between the line and the
    parallel tangent of the ellipse (``sqrt(n^T M n)`` is the ellipse's support
    function).  Zero exactly when the line is tangent, i.e. ``l^T C* l = 0``;
    positive when the line misses the ellipse, negative when it cuts it.
    """
    lines = np.asarray(lines, dtype=np.float64).reshape(-1, 3)
    n = lines[:, :2]
    d = n @ e.centre + lines[:, 2]
    h = np.sqrt(np.einsum("ni,ij,nj->n", n, e.shape_matrix, n))
    return np.abs(d) - h


# -------------------------------------------------------------- direct fits
def _normaliser(x: NDArray) -> tuple[NDArray, float]:
    centre = np.mean(x, axis=0)
    scale = float(np.sqrt(np.mean(np.sum((x - centre) ** 2, axis=1))))
    return centre, scale if scale > 0 else 1.0


def fit_ellipse(points: ArrayLike) -> EllipseFit:
    """Direct least-squares ellipse fit to points (Fitzgibbon et al. / Halir & Flusser).

    Always returns an ellipse when one fits (the constraint ``4AC - B^2 = 1``
    excludes hyperbolae) and recovers it exactly from five or more exact
    points.  Points are centred and scaled first for conditioning.

    Parameters
    ----------
    points : (N, 2) array
        N >= 5 finite points (NaN rows are ignored).

    Returns
    -------
    EllipseFit
        ``rms`` is the RMS of :func:`point_residuals`.
    """
    x = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    x = x[np.all(np.isfinite(x), axis=1)]
    if len(x) < 5:
        return EllipseFit(None, f"need >= 5 points for an ellipse, got {len(x)}")
    mu, s = _normaliser(x)
    u = (x - mu) / s
    D1 = np.column_stack([u[:, 0] ** 2, u[:, 0] * u[:, 1], u[:, 1] ** 2])
    D2 = np.column_stack([u, np.ones(len(u))])
    S1, S2, S3 = D1.T @ D1, D1.T @ D2, D2.T @ D2
    if np.linalg.cond(S3) > 1e12:
        return EllipseFit(None, "points are collinear")
    T = -np.linalg.solve(S3, S2.T)
    M = S1 + S2 @ T
    M = np.array([M[2] / 2, -M[1], M[0] / 2])  # C1^-1 M with C1 the 4AC - B^2 constraint
    _, vec = np.linalg.eig(M)
    vec = np.real(vec)
    cond = 4 * vec[0] * vec[2] - vec[1] ** 2
    ok = np.flatnonzero(cond > 0)
    if ok.size == 0:
        return EllipseFit(None, "no ellipse fits the points")
    a1 = vec[:, ok[np.argmax(cond[ok])]] if ok.size > 1 else vec[:, ok[0]]
    coef = np.concatenate([a1, T @ a1])
    e = _denormalise(ellipse_from_conic(coef), mu, s)
    if e is None:
        return EllipseFit(None, "the fitted conic is not a real ellipse")
    return EllipseFit(e, "", float(np.sqrt(np.mean(point_residuals(e, x) ** 2))))


def _denormalise(e: Ellipse2D | None, mu: NDArray, s: float) -> Ellipse2D | None:
    if e is None:
        return None
    return Ellipse2D(e.centre * s + mu, e.a * s, e.b * s, e.phi)


def _line_normaliser(lines: NDArray) -> tuple[NDArray, float]:
    """Centre and scale for tangent lines: the point nearest all lines, their RMS distance.

    For the tangents of an ellipse that point lies near its centre and the
    distance is of the order of its axes (the feet of the lines nearest the
    origin would spread with the distance from the origin instead).
    """
    n, c = lines[:, :2], lines[:, 2]
    nn = n.T @ n
    mid = np.linalg.solve(nn + 1e-12 * max(float(np.trace(nn)), 1e-300) * np.eye(2), -(n.T @ c))
    scale = float(np.sqrt(np.mean((n @ mid + c) ** 2)))
    if not np.isfinite(scale) or scale <= 1e-9 * max(vnorm(mid), 1.0):
        scale = 1.0  # all lines through one point: nothing to scale (the fit will say so)
    return mid, scale


def _lines_normalised(lines: NDArray, mu: NDArray, s: float) -> NDArray:
    """Express unit-normal lines in coordinates ``u = (x - mu) / s`` (still unit normal)."""
    return np.column_stack([lines[:, :2], (lines[:, :2] @ mu + lines[:, 2]) / s])


def fit_ellipse_to_tangents(lines: ArrayLike, *, init: Ellipse2D | None = None,
                            weights: ArrayLike | None = None, loss: str = "linear",
                            f_scale: float = 1.0) -> EllipseFit:
    """Ellipse tangent to five or more lines: linear dual-conic fit, then least squares.

    Parameters
    ----------
    lines : (L, 3) array
        Lines ``(a, b, c)`` with ``a^2 + b^2 = 1`` (NaN rows ignored), L >= 5.
    init : Ellipse2D, optional
        Extra starting point for the non-linear refinement.
    weights, loss, f_scale
        As :func:`fit_ellipse_constraints` (``weights`` per line).
    """
    return fit_ellipse_constraints(np.empty((0, 2)), lines, init=init, line_weights=weights,
                                   loss=loss, f_scale=f_scale)


def fit_ellipse_dual(lines: ArrayLike) -> EllipseFit:
    """Closed-form ellipse tangent to five or more lines (the linear dual-conic fit).

    Every tangent line ``l = (a, b, c)`` of a conic ``C`` satisfies
    ``l^T C* l = 0`` with the dual conic ``C* ~ C^-1``: one linear equation in
    the six entries of the symmetric ``C*``.  The lines are first expressed
    in coordinates centred on the point nearest all of them and scaled by
    their RMS distance from it (Hartley's normalisation for lines, which keeps
    the design well conditioned at any image or metric scale and position);
    the null vector of the
    ``L x 6`` design (SVD) is ``C*``, and ``C = adj(C*)``.  Exact for exact
    lines; with noise the algebraic least-squares solution, the start of
    :func:`fit_ellipse_to_tangents`.

    Parameters
    ----------
    lines : (L, 3) array
        Lines ``(a, b, c)`` with ``a^2 + b^2 = 1``; NaN rows are ignored.

    Returns
    -------
    EllipseFit
        ``rms`` is the RMS of :func:`tangent_residuals`; None with a reason
        for fewer than five lines, lines that do not determine a conic (all
        through one point, or fewer than five distinct ones) and a dual conic
        that is degenerate or not a real ellipse.
    """
    ln = np.asarray(lines, dtype=np.float64).reshape(-1, 3)
    ln = ln[np.all(np.isfinite(ln), axis=1)]
    if len(ln) < 5:
        return EllipseFit(None, f"need >= 5 tangent lines for an ellipse, got {len(ln)}")
    mu, s = _line_normaliser(ln)
    e, why = _dual_fit(_lines_normalised(ln, mu, s))
    e = _denormalise(e, mu, s)
    if e is None:
        return EllipseFit(None, why)
    return EllipseFit(e, "", float(np.sqrt(np.mean(tangent_residuals(e, ln) ** 2))))


def _dual_fit(lines: NDArray) -> tuple[Ellipse2D | None, str]:
    """Linear least squares on ``l^T C* l = 0`` for lines in normalised coordinates.

    Returns the ellipse, or None and why not.
    """
    a, b, c = lines.T
    A = np.column_stack([a * a, 2 * a * b, b * b, 2 * a * c, 2 * b * c, c * c])
    _, sv, vt = np.linalg.svd(A, full_matrices=len(A) < 6)  # vt 6 x 6: last row = null space
    if sv[4] <= 1e-10 * sv[0]:  # a second null vector: a family of conics fits
        return None, ("the tangent lines do not determine a conic (fewer than 5 distinct "
                      "lines, or all through one point)")
    p = vt[-1]
    Cs = np.array([[p[0], p[1], p[3]], [p[1], p[2], p[4]], [p[3], p[4], p[5]]])
    # C = adj(C*) (C* is defined up to scale, so the adjugate serves as its inverse)
    (m00, m01, m02), (_, m11, m12), (_, _, m22) = Cs.tolist()
    C = np.array([[m11 * m22 - m12 * m12, m02 * m12 - m01 * m22, m01 * m12 - m02 * m11],
                  [m02 * m12 - m01 * m22, m00 * m22 - m02 * m02, m01 * m02 - m00 * m12],
                  [m01 * m12 - m02 * m11, m01 * m02 - m00 * m12, m00 * m11 - m01 * m01]])
    lam = np.abs(np.linalg.eigvalsh(Cs))
    if lam.min() <= 1e-12 * lam.max():
        return None, "the dual conic is degenerate (the lines pass through one or two points)"
    e = ellipse_from_conic(C)
    if e is None:
        return None, "the tangent lines fit a hyperbola or parabola, not an ellipse"
    return e, ""


# ---------------------------------------------------------- general LSQ fit
def _unpack(p: NDArray) -> Ellipse2D:
    # axes bounded to e^+-30 of the normalised data spread: the optimiser cannot overflow
    return Ellipse2D(p[:2], np.exp(np.clip(p[2], -30, 30)), np.exp(np.clip(p[3], -30, 30)), p[4])


def _pack(e: Ellipse2D) -> NDArray:
    return np.array([e.centre[0], e.centre[1], np.log(e.a), np.log(e.b), e.phi])


def _residuals_jacobian(p: NDArray, points: NDArray, lines: NDArray) -> tuple[NDArray, NDArray]:
    """Residuals ``(P + L,)`` and their analytic Jacobian ``(P + L, 5)``.

    Parameters ``p = (X_c, Y_c, log a, log b, phi)``; residuals as
    :func:`point_residuals` (Sampson ``f / (2 |g|)`` with
    ``f = u1^2/a^2 + u2^2/b^2 - 1``, ``g = (u1/a^2, u2/b^2)``) and
    :func:`tangent_residuals` (``|d| - h``, ``h^2 = a^2 (n.u)^2 + b^2 (n.v)^2``);
    one row of :func:`_residuals_jacobian_batch`.
    """
    r, J = _residuals_jacobian_batch(np.asarray(p, dtype=np.float64)[None, :], points, lines)
    return r[0], J[0]


def _residuals_jacobian_batch(P: NDArray, points: NDArray,
                              lines: NDArray) -> tuple[NDArray, NDArray]:
    """:func:`_residuals_jacobian` of K parameter rows ``(K, 5)``: ``(K, N)`` and ``(K, N, 5)``."""
    cx, cy = P[:, :1], P[:, 1:2]
    a2 = np.exp(2 * np.clip(P[:, 2:3], -30.0, 30.0))
    b2 = np.exp(2 * np.clip(P[:, 3:4], -30.0, 30.0))
    c, s = np.cos(P[:, 4:5]), np.sin(P[:, 4:5])
    n_p = len(points)
    r = np.empty((len(P), n_p + len(lines)))
    J = np.empty((len(P), n_p + len(lines), 5))
    if n_p:
        wx, wy = points[None, :, 0] - cx, points[None, :, 1] - cy
        u1, u2 = wx * c + wy * s, -wx * s + wy * c
        g1, g2 = u1 / a2, u2 / b2
        f = u1 * g1 + u2 * g2 - 1.0
        G = np.maximum(np.sqrt(g1 * g1 + g2 * g2), 1e-300)
        q = f / (2 * G)
        r[:, :n_p] = q
        h1, h2 = u1 / (a2 * a2), u2 / (b2 * b2)
        k = 1.0 / (2 * G)
        J[:, :n_p, 0] = k * (-2 * (g1 * c - g2 * s) + q * 2 * (h1 * c - h2 * s) / G)
        J[:, :n_p, 1] = k * (-2 * (g1 * s + g2 * c) + q * 2 * (h1 * s + h2 * c) / G)
        J[:, :n_p, 2] = k * (-2 * u1 * g1 + q * 4 * u1 * h1 / G)
        J[:, :n_p, 3] = k * (-2 * u2 * g2 + q * 4 * u2 * h2 / G)
        uu = 2 * u1 * u2
        J[:, :n_p, 4] = k * (uu * (1 / a2 - 1 / b2) - q * uu * (1 / a2**2 - 1 / b2**2) / G)
    if len(lines):
        nx, ny = lines[None, :, 0], lines[None, :, 1]
        d = nx * cx + ny * cy + lines[None, :, 2]
        nu, nv = nx * c + ny * s, -nx * s + ny * c
        h = np.maximum(np.sqrt(a2 * nu * nu + b2 * nv * nv), 1e-300)
        r[:, n_p:] = np.abs(d) - h
        sd = np.where(d >= 0, 1.0, -1.0)
        J[:, n_p:, 0] = sd * nx
        J[:, n_p:, 1] = sd * ny
        J[:, n_p:, 2] = -a2 * nu * nu / h
        J[:, n_p:, 3] = -b2 * nv * nv / h
        J[:, n_p:, 4] = -(a2 - b2) * nu * nv / h
    return r, J


def _batch_cost(params: NDArray, points: NDArray, lines: NDArray) -> NDArray:
    """Sum of squared point and tangent residuals for K candidate parameter rows ``(K, 5)``."""
    c, a, b, phi = params[:, :2], np.exp(params[:, 2]), np.exp(params[:, 3]), params[:, 4]
    cs, sn = np.cos(phi), np.sin(phi)
    cost = np.zeros(len(params))
    if len(points):
        d = points[None, :, :] - c[:, None, :]                       # (K, P, 2)
        u1 = d[..., 0] * cs[:, None] + d[..., 1] * sn[:, None]
        u2 = -d[..., 0] * sn[:, None] + d[..., 1] * cs[:, None]
        g1, g2 = u1 / a[:, None] ** 2, u2 / b[:, None] ** 2
        f = u1 * g1 + u2 * g2 - 1.0
        cost += np.sum((f / (2 * np.hypot(g1, g2) + 1e-300)) ** 2, axis=1)
    if len(lines):
        n1, n2 = lines[None, :, 0], lines[None, :, 1]
        dist = np.abs(n1 * c[:, :1] + n2 * c[:, 1:] + lines[None, :, 2])
        along = n1 * cs[:, None] + n2 * sn[:, None]                     # n . major
        across = -n1 * sn[:, None] + n2 * cs[:, None]                   # n . minor
        h = np.sqrt((a[:, None] * along) ** 2 + (b[:, None] * across) ** 2)
        cost += np.sum((dist - h) ** 2, axis=1)
    return cost


def _initial_guesses(points: NDArray, lines: NDArray, init: Ellipse2D | None,
                     grid: bool = False) -> list[Ellipse2D]:
    """Starting ellipses in normalised coordinates (data spread ~ 1).

    The caller's start and the linear dual-conic fit (five or more lines) come
    first (for tangent lines alone the dual fit is enough, unless ``grid``);
    then a grid of candidates around the data (centres, sizes,
    elongations, twelve orientations) is screened by cost in one vectorised
    evaluation, keeping the best candidate of each orientation: competing
    local minima of the point-and-tangent cost differ mostly in orientation.
    """
    guesses = [] if init is None else [init]
    if len(lines) >= 5:
        dual = _dual_fit(lines)[0]
        if dual is not None and dual.a < 1e3:
            guesses.append(dual)
            if len(points) == 0 and not grid:
                # tangents only: the linear fit is exact for exact lines and starts in the
                # basin of the least-squares optimum otherwise; no grid unless it fails
                return [dual]
    if len(points) >= 2:  # the two contour points lie roughly across the ellipse
        p, q = points[0], points[1]
        mid, half = (p + q) / 2, max(np.linalg.norm(q - p) / 2, 1e-3)
        along = float(np.arctan2(q[1] - p[1], q[0] - p[0]))
    else:
        n, c = lines[:, :2], lines[:, 2]
        mid = np.linalg.lstsq(n.T @ n + 1e-9 * np.eye(2), -(n.T @ c), rcond=None)[0]
        half = float(np.mean(np.abs(n @ mid + c))) or 0.5
        along = 0.0
    perp = np.array([-np.sin(along), np.cos(along)])
    rots = np.linspace(0, np.pi, 12, endpoint=False)
    rot, off, size, ratio = (g.ravel() for g in np.meshgrid(
        rots, [-0.6, -0.3, 0.0, 0.3, 0.6], [0.7, 1.0, 1.5, 2.5, 4.0], [1.0, 0.6, 0.35, 0.15],
        indexing="ij"))
    grid = np.column_stack([mid[0] + off * half * perp[0], mid[1] + off * half * perp[1],
                            np.log(size * half), np.log(size * half * ratio), along + rot])
    cost = _batch_cost(grid, points, lines).reshape(len(rots), -1)
    best = [k * cost.shape[1] + int(np.argmin(cost[k])) for k in np.argsort(cost.min(axis=1))]
    return guesses + [_unpack(g) for g in grid[best]]


class _Solution:
    """What :func:`_levenberg_marquardt` returns: parameters ``x`` and ``cost`` (as scipy)."""

    __slots__ = ("x", "cost")

    def __init__(self, x: NDArray, cost: float) -> None:
        self.x, self.cost = x, cost


_MAX_LOG_AXIS = 30.0  # axes within e^+-30 of the normalised data spread (~1)
_MAX_LOG_RATIO = math.log(1e4)  # b/a >= 1e-4


def _proper(p: NDArray) -> bool:
    """Parameters of a proper ellipse: finite, bounded axes, not flat."""
    cx, cy, la, lb, phi = p.tolist()
    return (math.isfinite(cx + cy + phi) and abs(la) < _MAX_LOG_AXIS
            and abs(lb) < _MAX_LOG_AXIS and abs(la - lb) < _MAX_LOG_RATIO)


def _proper_rows(P: NDArray) -> NDArray:
    """:func:`_proper` of each row of ``(K, 5)`` parameters."""
    return (np.all(np.isfinite(P), axis=1) & (np.abs(P[:, 2]) < _MAX_LOG_AXIS)
            & (np.abs(P[:, 3]) < _MAX_LOG_AXIS) & (np.abs(P[:, 2] - P[:, 3]) < _MAX_LOG_RATIO))


def _robust_cost(r: NDArray, f_scale: float | None) -> float:
    """``least_squares``' cost: ``0.5 sum r^2``, or its soft-L1 form with scale ``f_scale``."""
    if f_scale is None:
        return 0.5 * float(r @ r)
    z = (r / f_scale) ** 2
    return f_scale * f_scale * float(np.sum(np.sqrt(1.0 + z) - 1.0))


def _levenberg_marquardt(evaluate, p0: NDArray, f_scale: float | None, max_nfev: int,
                         tol: float) -> _Solution | None:
    """Levenberg-Marquardt on the five ellipse parameters (the fits' inner loop).

    Minimises the cost of ``scipy.optimize.least_squares`` with
    ``loss="linear"`` (``f_scale`` None) or ``loss="soft_l1"``: for the soft-L1
    loss ``rho(z) = 2 (sqrt(1 + z) - 1)``, ``z = (r / f_scale)^2``, the gradient
    is weighted by ``rho'(z)`` and the Gauss-Newton Hessian by
    ``rho'(z) + 2 z rho''(z)`` (Triggs et al. 2000, as ``least_squares`` scales
    its Jacobian).  Normal equations 5 x 5 with Marquardt's diagonal damping;
    a step is taken only when it lowers the cost.  Stops when the step, the
    relative cost decrease or the scaled gradient falls below ``tol``, when
    ``max_nfev`` evaluations are spent, or when the parameters leave the
    proper ellipses (:func:`_proper`; the caller rejects such an optimum).
    About 40 array operations an iteration: scipy's general trust-region
    machinery took several times longer and dominated the 3D stage.

    Parameters
    ----------
    evaluate : callable(p) -> (r, J)
        Residuals and Jacobian.

    Returns
    -------
    _Solution or None
        None when the residuals are not finite at the start.
    """
    p = np.array(p0, dtype=np.float64)
    r, J = evaluate(p)
    nfev = 1
    if not (np.all(np.isfinite(r)) and np.all(np.isfinite(J))):
        return None
    cost = _robust_cost(r, f_scale)
    lam = 1e-3
    while nfev < max_nfev:
        if f_scale is None:
            H, g = J.T @ J, J.T @ r
        else:
            w = 1.0 / (1.0 + (r / f_scale) ** 2)  # rho' + 2 z rho'' = rho'^3, rho' = sqrt(w)
            wg = np.sqrt(w)
            H, g = (J * (w * wg)[:, None]).T @ J, J.T @ (wg * r)
        d = H.diagonal().copy()
        np.maximum(d, 1e-12 * max(float(d.max()), 1e-300), out=d)
        if float(np.max(np.abs(g) / np.sqrt(d))) <= tol * max(math.sqrt(2 * cost), 1e-300):
            break  # the gradient vanishes relative to the residuals
        while True:
            try:
                step = np.linalg.solve(H + np.diag(lam * d), -g)
            except np.linalg.LinAlgError:
                step = None
            if step is not None and np.all(np.isfinite(step)):
                p_new = p + step
                r_new, J_new = evaluate(p_new)
                nfev += 1
                cost_new = _robust_cost(r_new, f_scale)  # NaN when a residual is
                if cost_new <= cost:  # not finite: never accepted
                    break
                if nfev >= max_nfev:
                    return _Solution(p, cost)
            lam *= 10.0
            if lam > 1e16:
                return _Solution(p, cost)  # no step lowers the cost: a minimum
        small_step = float(np.linalg.norm(step)) <= tol * (float(np.linalg.norm(p)) + tol)
        small_gain = cost - cost_new <= tol * cost
        p, r, J, cost = p_new, r_new, J_new, cost_new
        lam = max(lam / 10.0, 1e-12)
        if small_step or small_gain or cost == 0.0 or not _proper(p):
            break  # converged, exact, or degenerating
    return _Solution(p, cost)


def _tangent_rows(lines: NDArray, w: NDArray | None) -> list[tuple[float, float, float, float]]:
    """Lines ``(L, 3)`` and their weights as Python floats for :func:`_lm_tangents`."""
    ws = [1.0] * len(lines) if w is None else w.tolist()
    return [(nx, ny, c, wi) for (nx, ny, c), wi in zip(lines.tolist(), ws, strict=True)]


def _tangent_eval(p: list[float], rows: list[tuple[float, float, float, float]]):
    """Weighted tangent residuals and Jacobian rows (one row of :func:`_residuals_jacobian_batch`
    for lines only), in Python floats; None where they are not finite.

    Small problems (a few to a few dozen lines, five parameters): the arithmetic of
    the array version with no per-operation array overhead, about ten times faster.
    """
    cx, cy, la, lb, phi = p
    if not math.isfinite(cx + cy + la + lb + phi):
        return None
    a2 = math.exp(2 * min(max(la, -30.0), 30.0))
    b2 = math.exp(2 * min(max(lb, -30.0), 30.0))
    c, s = math.cos(phi), math.sin(phi)
    ab = a2 - b2
    r, J = [], []
    for nx, ny, cc, wi in rows:
        d = nx * cx + ny * cy + cc
        nu, nv = nx * c + ny * s, -nx * s + ny * c
        h = math.sqrt(a2 * nu * nu + b2 * nv * nv)
        if not h >= 1e-300:
            h = 1e-300
        sd = wi if d >= 0 else -wi
        r.append(wi * (abs(d) - h))
        k = -wi / h
        J.append((sd * nx, sd * ny, k * a2 * nu * nu, k * b2 * nv * nv, k * ab * nu * nv))
    if not all(map(math.isfinite, r)):
        return None
    return r, J


def _cholesky_solve(A: list[list[float]], b: list[float]) -> list[float] | None:
    """Solve ``A x = b`` for a small symmetric positive definite ``A`` (None if it is not)."""
    n = len(b)
    L = [[0.0] * n for _ in range(n)]
    for i in range(n):
        Li = L[i]
        for j in range(i + 1):
            Lj = L[j]
            acc = A[i][j]
            for k in range(j):
                acc -= Li[k] * Lj[k]
            if i == j:
                if not acc > 0.0 or not math.isfinite(acc):
                    return None
                Li[i] = math.sqrt(acc)
            else:
                Li[j] = acc / Lj[j]
    y = [0.0] * n
    for i in range(n):
        acc = b[i]
        Li = L[i]
        for k in range(i):
            acc -= Li[k] * y[k]
        y[i] = acc / Li[i]
    x = [0.0] * n
    for i in range(n - 1, -1, -1):
        acc = y[i]
        for k in range(i + 1, n):
            acc -= L[k][i] * x[k]
        x[i] = acc / L[i][i]
    return x


def _lm_tangents(rows: list[tuple[float, float, float, float]], p0: NDArray,
                 f_scale: float | None, max_nfev: int, tol: float) -> _Solution | None:
    """:func:`_levenberg_marquardt` for tangent lines alone, in Python floats.

    The same cost, steps, damping and stopping rules; the residuals and
    Jacobian of :func:`_tangent_eval` and a 5 x 5 elimination instead of array
    operations, which dominate on problems this small (rounding differs from
    the array version in the last bits only).
    """
    p = [float(v) for v in p0]
    ev = _tangent_eval(p, rows)
    if ev is None or not all(math.isfinite(v) for row in ev[1] for v in row):
        return None
    r, J = ev

    def cost_of(r: list[float]) -> float:
        if f_scale is None:
            return 0.5 * sum(v * v for v in r)
        f2 = f_scale * f_scale
        return f2 * sum(math.sqrt(1.0 + v * v / f2) - 1.0 for v in r)

    cost = cost_of(r)
    nfev = 1
    lam = 1e-3
    rng = range(5)
    while nfev < max_nfev:
        if f_scale is None:
            wh, wr = [1.0] * len(r), r
        else:
            ws = [1.0 / (1.0 + (v / f_scale) ** 2) for v in r]
            wgs = [math.sqrt(v) for v in ws]
            wh = [a * b for a, b in zip(ws, wgs, strict=True)]
            wr = [a * b for a, b in zip(wgs, r, strict=True)]
        h00 = h01 = h02 = h03 = h04 = h11 = h12 = h13 = h14 = 0.0
        h22 = h23 = h24 = h33 = h34 = h44 = g0 = g1 = g2 = g3 = g4 = 0.0
        for (j0, j1, j2, j3, j4), hn, rn in zip(J, wh, wr, strict=True):
            g0 += j0 * rn
            g1 += j1 * rn
            g2 += j2 * rn
            g3 += j3 * rn
            g4 += j4 * rn
            k0, k1, k2, k3 = j0 * hn, j1 * hn, j2 * hn, j3 * hn
            h00 += k0 * j0
            h01 += k0 * j1
            h02 += k0 * j2
            h03 += k0 * j3
            h04 += k0 * j4
            h11 += k1 * j1
            h12 += k1 * j2
            h13 += k1 * j3
            h14 += k1 * j4
            h22 += k2 * j2
            h23 += k2 * j3
            h24 += k2 * j4
            h33 += k3 * j3
            h34 += k3 * j4
            h44 += j4 * hn * j4
        H = [[h00, h01, h02, h03, h04], [h01, h11, h12, h13, h14], [h02, h12, h22, h23, h24],
             [h03, h13, h23, h33, h34], [h04, h14, h24, h34, h44]]
        g = [g0, g1, g2, g3, g4]
        d = [H[i][i] for i in rng]
        floor = 1e-12 * max(max(d), 1e-300)
        d = [v if v > floor else floor for v in d]
        if max(abs(g[i]) / math.sqrt(d[i]) for i in rng) <= tol * max(math.sqrt(2 * cost), 1e-300):
            break  # the gradient vanishes relative to the residuals
        while True:
            A = [row[:] for row in H]
            for i in rng:
                A[i][i] += lam * d[i]
            step = _cholesky_solve(A, [-v for v in g])
            if step is not None and all(math.isfinite(v) for v in step):
                p_new = [a + b for a, b in zip(p, step, strict=True)]
                ev = _tangent_eval(p_new, rows)
                nfev += 1
                cost_new = cost_of(ev[0]) if ev is not None else math.nan
                if cost_new <= cost:
                    break
                if nfev >= max_nfev:
                    return _Solution(np.array(p), cost)
            lam *= 10.0
            if lam > 1e16:
                return _Solution(np.array(p), cost)  # no step lowers the cost: a minimum
        small_step = math.sqrt(sum(v * v for v in step)) <= tol * (
            math.sqrt(sum(v * v for v in p)) + tol)
        small_gain = cost - cost_new <= tol * cost
        p, (r, J), cost = p_new, ev, cost_new
        lam = max(lam / 10.0, 1e-12)
        if small_step or small_gain or cost == 0.0 or not _proper(np.array(p)):
            break  # converged, exact, or degenerating
    return _Solution(np.array(p), cost)


def _coarse_batch(evaluate_batch, P0: NDArray, f_scale: float | None, max_nfev: int,
                  tol: float) -> tuple[NDArray, NDArray]:
    """A few Levenberg-Marquardt iterations from K starts at once (the multi-start screen).

    The same cost and steps as :func:`_levenberg_marquardt`, one trial step per
    start and iteration (``max_nfev`` evaluations each), all K 5 x 5 systems
    solved together.  Returns the parameters ``(K, 5)`` and costs ``(K,)``
    (inf where the residuals were not finite).
    """
    P = np.array(P0, dtype=np.float64)
    r, J = evaluate_batch(P)

    def costs(r: NDArray) -> NDArray:
        if f_scale is None:
            c = 0.5 * np.sum(r * r, axis=1)
        else:
            c = f_scale * f_scale * np.sum(np.sqrt(1.0 + (r / f_scale) ** 2) - 1.0, axis=1)
        return np.where(np.isfinite(c), c, np.inf)

    cost = costs(r)
    lam = np.full(len(P), 1e-3)
    live = np.isfinite(cost)
    for _ in range(max_nfev - 1):
        k = np.flatnonzero(live)
        if k.size == 0:
            break
        rk, Jk = r[k], J[k]
        if f_scale is None:
            H = np.einsum("knp,knq->kpq", Jk, Jk)
            g = np.einsum("knp,kn->kp", Jk, rk)
        else:
            w = 1.0 / (1.0 + (rk / f_scale) ** 2)
            wg = np.sqrt(w)
            H = np.einsum("knp,kn,knq->kpq", Jk, w * wg, Jk)
            g = np.einsum("knp,kn->kp", Jk, wg * rk)
        d = np.diagonal(H, axis1=1, axis2=2).copy()
        np.maximum(d, 1e-12 * np.maximum(d.max(axis=1, keepdims=True), 1e-300), out=d)
        A = H.copy()
        A[:, range(5), range(5)] += lam[k, None] * d
        try:
            step = np.linalg.solve(A, -g[..., None])[..., 0]
        except np.linalg.LinAlgError:
            step = np.stack([np.linalg.lstsq(Ai, -gi, rcond=None)[0]
                             for Ai, gi in zip(A, g, strict=True)])
        Pn = P[k] + step
        rn, Jn = evaluate_batch(Pn)
        cn = costs(rn)
        ok = cn <= cost[k]
        gain = cost[k] - cn
        acc = k[ok]
        P[acc], r[acc], J[acc] = Pn[ok], rn[ok], Jn[ok]
        done = ok & ((gain <= tol * cost[k]) | (cn == 0.0))
        cost[acc] = cn[ok]
        lam[acc] = np.maximum(lam[acc] / 10.0, 1e-12)
        lam[k[~ok]] *= 10.0
        live[k[done]] = False
        live[k] &= lam[k] <= 1e16
        live[acc] &= _proper_rows(P[acc])
    return P, cost


#: A least-squares cost (normalised units, data spread ~1) below which a fit is exact.
_EXACT_COST = 1e-24


def _multistart(solve, starts: list[Ellipse2D], coarse=None):
    """A coarse solve from every start (stopping at an exact fit), the two best refined.

    ``coarse(P0) -> (P, cost)``, when given, screens all starts at once
    (:func:`_coarse_batch`) instead of one ``solve`` per start.  Exact fits
    (cost below :data:`_EXACT_COST`) tie: of several (a minimal problem has up
    to four), the earliest start's wins -- the caller's ``init`` when given --
    rather than whichever rounding happened to make smallest.
    """
    if len(starts) == 1:
        return solve(_pack(starts[0]), 200, 1e-10)
    if coarse is not None:
        P, cost = coarse(np.array([_pack(g) for g in starts]))
        good = np.isfinite(cost) & _proper_rows(P)
        order = [i for i in np.argsort(np.where(cost < _EXACT_COST, 0.0, cost), kind="stable")
                 if good[i]]
        seeds = [P[i] for i in order[:2]]
    else:
        found = []
        for g in starts:
            sol = solve(_pack(g), 15, 1e-8)
            if sol is not None:
                found.append(sol)
                if sol.cost < _EXACT_COST:  # exact: no other start can do better
                    break
        found.sort(key=lambda sol: 0.0 if sol.cost < _EXACT_COST else sol.cost)
        seeds = [sol.x for sol in found[:2]]
    best = None
    for x in seeds:
        sol = solve(x, 200, 1e-14)
        if sol is not None and (
            best is None or (sol.cost < best.cost and best.cost >= _EXACT_COST)
        ):
            best = sol
    return best


def fit_ellipse_constraints(
    points: ArrayLike,
    lines: ArrayLike,
    *,
    init: Ellipse2D | None = None,
    loss: str = "linear",
    f_scale: float = 1.0,
    line_weights: ArrayLike | None = None,
) -> EllipseFit:
    """Least-squares ellipse through points and tangent to lines.

    Minimises the sum of squared :func:`point_residuals` and
    :func:`tangent_residuals` (both in the data's units) over
    ``(X_c, Y_c, log a, log b, phi)`` from several starting ellipses (a conic
    through 2 points and tangent to 3 lines is one of up to four), keeping the
    lowest cost.  For tangent lines alone the closed-form dual-conic fit
    (:func:`fit_ellipse_dual`) is the one start, and a grid of starts is
    searched only when it fails.  The ``"linear"`` and ``"soft_l1"`` losses
    are minimised by this module's Levenberg-Marquardt (the same cost as
    ``scipy.optimize.least_squares``, several times faster on these 5-parameter
    problems), any other loss by ``least_squares``.

    Parameters
    ----------
    points : (P, 2) array
        Points on the ellipse.
    lines : (L, 3) array
        Tangent lines ``(a, b, c)``, ``a^2 + b^2 = 1``.
    init : Ellipse2D, optional
        Caller's starting ellipse (tried first).
    loss, f_scale
        Robust loss for ``least_squares``; ``f_scale`` in data units, or in
        weighted units when ``line_weights`` are given.
    line_weights : (L,) array, optional
        Multipliers of the tangent residuals, e.g. pixels per metre of the
        view each line comes from, so that residuals are image pixels.

    Returns
    -------
    EllipseFit
        None with a reason when fewer than five constraints are given or no
        start converges to an ellipse.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    ln = np.asarray(lines, dtype=np.float64).reshape(-1, 3)
    w = np.ones(len(ln)) if line_weights is None else np.asarray(line_weights, dtype=np.float64)
    if w.shape != (len(ln),):
        raise ValueError(f"line_weights must have shape ({len(ln)},), got {w.shape}")
    keep = np.all(np.isfinite(ln), axis=1) & np.isfinite(w)
    ln, w = ln[keep], w[keep]
    if line_weights is None:
        w = None
    if len(pts) + len(ln) < 5:
        return EllipseFit(
            None,
            f"under-determined: {len(pts)} points and {len(ln)} tangent lines "
            "give fewer than the 5 constraints an ellipse needs",
        )
    # normalise: centre and scale on the points, or on the point nearest the lines
    mu, s = _normaliser(pts) if len(pts) >= 2 else _line_normaliser(ln)
    u, lu = (pts - mu) / s, _lines_normalised(ln, mu, s)
    guess0 = (
        None
        if init is None
        else Ellipse2D((init.centre - mu) / s, init.a / s, init.b / s, init.phi)
    )

    memo: dict[bytes, tuple[NDArray, NDArray]] = {}

    def evaluate(p: NDArray) -> tuple[NDArray, NDArray]:
        r, J = _residuals_jacobian(p, u, lu)
        if w is not None:
            r[len(u):] *= w
            J[len(u):] *= w[:, None]
        return r, J

    def evaluate_once(p: NDArray) -> tuple[NDArray, NDArray]:
        key = p.tobytes()  # least_squares asks for f and J at the same point: compute once
        if key not in memo:
            memo.clear()
            memo[key] = evaluate(p)
        return memo[key]

    def resid(p: NDArray) -> NDArray:
        return evaluate_once(p)[0]

    def jac(p: NDArray) -> NDArray:
        return evaluate_once(p)[1]

    method = "lm" if loss == "linear" else "trf"
    rows = _tangent_rows(lu, w) if len(u) == 0 else None

    def solve(p0: NDArray, nfev: int, tol: float):
        if loss in ("linear", "soft_l1") and rows is not None:  # tangent lines alone
            sol = _lm_tangents(rows, p0, None if loss == "linear" else f_scale / s, nfev, tol)
            if sol is None:
                return None
        elif loss in ("linear", "soft_l1"):  # the fits' own small solver (same cost)
            sol = _levenberg_marquardt(evaluate, p0, None if loss == "linear" else f_scale / s,
                                       nfev, tol)
            if sol is None:
                return None
        else:  # any other robust loss of least_squares
            try:
                sol = least_squares(resid, p0, jac=jac, method=method, loss=loss,
                                    f_scale=f_scale / s, x_scale="jac", xtol=tol, ftol=tol,
                                    gtol=tol, max_nfev=nfev)
            except ValueError:
                return None
        # an optimum with b/a < 1e-4 or axes beyond e^+-30 (data spread ~ 1) is degenerate
        return sol if _proper(sol.x) else None

    def evaluate_batch(P: NDArray) -> tuple[NDArray, NDArray]:
        r, J = _residuals_jacobian_batch(P, u, lu)
        if w is not None:
            r[:, len(u):] *= w
            J[:, len(u):] *= w[:, None]
        return r, J

    def coarse(P0: NDArray) -> tuple[NDArray, NDArray]:
        return _coarse_batch(evaluate_batch, P0, None if loss == "linear" else f_scale / s,
                             15, 1e-8)

    batch = coarse if loss in ("linear", "soft_l1") else None
    starts = _initial_guesses(u, lu, guess0)
    best = _multistart(solve, starts, batch)
    if best is None and len(pts) == 0 and len(starts) == 1:
        # the dual-conic start alone failed: search the grid (once; a failed grid is final)
        best = _multistart(solve, _initial_guesses(u, lu, guess0, grid=True), batch)
    if best is None:
        return EllipseFit(None, "no proper ellipse fits: the least-squares optimum "
                                "degenerates to a flat or unbounded conic")
    e = _denormalise(_unpack(best.x), mu, s)
    r = np.concatenate([point_residuals(e, pts), tangent_residuals(e, ln)])
    return EllipseFit(e, "", float(np.sqrt(np.mean(r**2))))


def fit_perspective_ellipse(
    contour_points: ArrayLike, lines: ArrayLike, *, init: Ellipse2D | None = None
) -> EllipseFit:
    """The perspective ellipse (PE) of a joint in the reference view (thesis Fig. 4.22).

    The ellipse passing through the reference view's two contour points
    ``P0, P0'`` and tangent to the epipolar lines ``L1, L1', L2, ...`` of the
    other views' contour points, in the least-squares sense of thesis 4.8
    (squared distances to the points plus squared tangency gaps of the lines,
    both in pixels).

    Parameters
    ----------
    contour_points : (2, 2) array
        ``P0, P0'`` in undistorted pixels of the reference view.
    lines : (L, 3) array
        Epipolar lines in the reference view, ``a^2 + b^2 = 1``.
    init : Ellipse2D, optional
        Starting ellipse, e.g. centred on the projected 3D joint centre.

    Returns
    -------
    EllipseFit
        None with a reason when under-determined: the two points give two
        constraints, so at least three tangent lines are needed.
    """
    pts = np.asarray(contour_points, dtype=np.float64).reshape(-1, 2)
    ln = np.asarray(lines, dtype=np.float64).reshape(-1, 3)
    n_pts = int(np.sum(np.all(np.isfinite(pts), axis=1)))
    n_ln = int(np.sum(np.all(np.isfinite(ln), axis=1)))
    if n_pts != 2:
        return EllipseFit(None, f"need the 2 contour points of the reference view, got {n_pts}")
    if n_ln < 3:
        return EllipseFit(
            None,
            f"under-determined: {n_ln} epipolar tangent lines, need >= 3 "
            "(2 points + 3 lines = 5 constraints)",
        )
    return fit_ellipse_constraints(pts, ln, init=init)
