"""The tangent-line fits' Python-float Levenberg-Marquardt against the array version."""

from __future__ import annotations

import numpy as np
import pytest
from limbscope.core import ellipse as E


def _tangents(e: E.Ellipse2D, angles: np.ndarray, noise: float, rng) -> np.ndarray:
    n = np.column_stack([np.cos(angles), np.sin(angles)])
    u, v = e.axes
    h = np.sqrt(e.a**2 * (n @ u) ** 2 + e.b**2 * (n @ v) ** 2)
    c = -(n @ e.centre) - h + noise * rng.normal(size=len(angles))
    return np.column_stack([n, c])


@pytest.mark.parametrize("loss", [None, 0.05])
@pytest.mark.parametrize("seed", range(6))
def test_python_lm_reaches_the_array_solvers_optimum(seed, loss):
    rng = np.random.default_rng(seed)
    e = E.Ellipse2D(rng.normal(size=2), 1.0 + rng.random(), 0.3 + 0.5 * rng.random(),
                    rng.uniform(-1.5, 1.5))
    lines = _tangents(e, np.sort(rng.uniform(0, 2 * np.pi, 6 + seed)), 0.02, rng)
    w = 1.0 + rng.random(len(lines))
    p0 = E._pack(E.Ellipse2D(e.centre + 0.1, e.a * 1.2, e.b * 0.9, e.phi + 0.2))

    def evaluate(p):
        r, J = E._residuals_jacobian(p, np.empty((0, 2)), lines)
        return r * w, J * w[:, None]

    ref = E._levenberg_marquardt(evaluate, p0, loss, 200, 1e-14)
    got = E._lm_tangents(E._tangent_rows(lines, w), p0, loss, 200, 1e-14)
    np.testing.assert_allclose(got.x, ref.x, rtol=0, atol=1e-7)
    assert got.cost == pytest.approx(ref.cost, rel=1e-9, abs=1e-15)
    r, J = evaluate(got.x)
    r2, J2 = E._tangent_eval(list(got.x), E._tangent_rows(lines, w))
    np.testing.assert_allclose(r2, r, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(J2, J, rtol=1e-12, atol=1e-14)


def test_python_lm_refuses_non_finite_starts_and_singular_systems():
    lines = np.array([[1.0, 0.0, -1.0], [0.0, 1.0, -1.0], [-1.0, 0.0, -1.0], [0.0, -1.0, -1.0],
                      [np.sqrt(0.5), np.sqrt(0.5), -1.2]])
    assert E._lm_tangents(E._tangent_rows(lines, None), np.array([np.nan, 0, 0, 0, 0]),
                          None, 50, 1e-12) is None
    assert E._cholesky_solve([[1.0, 2.0], [2.0, 4.0]], [1.0, 1.0]) is None
    assert E._cholesky_solve([[4.0, 2.0], [2.0, 3.0]], [2.0, 1.0]) == pytest.approx([0.5, 0.0])


def test_tangent_fit_uses_the_python_solver_and_recovers_an_exact_ellipse(monkeypatch):
    used = []
    lm = E._lm_tangents
    monkeypatch.setattr(E, "_lm_tangents", lambda *a: used.append(1) or lm(*a))
    rng = np.random.default_rng(3)
    e = E.Ellipse2D([0.3, -0.2], 0.05, 0.03, 0.4)
    lines = _tangents(e, np.linspace(0, 2 * np.pi, 8, endpoint=False), 0.0, rng)
    fit = E.fit_ellipse_to_tangents(lines, loss="soft_l1", f_scale=1e-3,
                                    weights=np.full(8, 500.0))
    assert fit.reason == "" and used
    np.testing.assert_allclose(fit.ellipse.centre, e.centre, atol=1e-9)
    assert fit.ellipse.a == pytest.approx(e.a, abs=1e-9)
    assert fit.ellipse.b == pytest.approx(e.b, abs=1e-9)
