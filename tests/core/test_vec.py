"""core.vec: the fast small-vector helpers equal the numpy calls they replace, bit for bit."""

import math

import numpy as np
from limbscope.core.ellipse import _wrap_half_turn
from limbscope.core.vec import finite, norm, row_norms


def test_norm_bitwise_equal_to_numpy():
    rng = np.random.default_rng(1)
    for n in (1, 2, 3, 4, 7):
        for scale in (1e-9, 1.0, 1e6):
            for _ in range(300):
                v = rng.normal(size=n) * scale
                assert norm(v) == float(np.linalg.norm(v))
    assert norm(np.zeros(3)) == 0.0
    assert math.isnan(norm(np.array([np.nan, 1.0, 0.0])))
    assert norm(np.array([np.inf, 1.0, 0.0])) == math.inf


def test_row_norms_bitwise_equal_to_numpy():
    rng = np.random.default_rng(2)
    for shape, axis in (((50, 2), 1), ((40, 3), 1), ((6, 4, 2, 4), -1), ((9, 3), 0)):
        x = rng.normal(size=shape) * 10.0 ** rng.integers(-6, 6)
        assert np.array_equal(row_norms(x, axis=axis), np.linalg.norm(x, axis=axis))
        assert np.array_equal(row_norms(x, axis=axis, keepdims=True),
                              np.linalg.norm(x, axis=axis, keepdims=True))


def test_finite():
    assert finite(np.array([1.0, 2.0]))
    assert not finite(np.array([1.0, np.nan]))
    assert not finite(np.array([[1.0, 2.0], [np.inf, 0.0]]))
    assert finite(np.zeros((0, 2)))


def test_wrap_half_turn_equals_numpy_mod():
    rng = np.random.default_rng(3)
    phis = np.concatenate([rng.uniform(-20, 20, 20000), np.arange(-8, 9) * np.pi / 2,
                           np.arange(-8, 9) * np.pi / 2 + 1e-16, [0.0, -0.0, 1e-300]])
    for phi in phis.tolist():
        ref = float(np.mod(phi + np.pi / 2, np.pi) - np.pi / 2)
        ref = np.pi / 2 if ref == -np.pi / 2 else ref
        got = _wrap_half_turn(phi)
        assert got == ref and math.copysign(1.0, got) == math.copysign(1.0, ref), phi


def test_unpack_equals_the_np_clip_form():
    from limbscope.core.ellipse import Ellipse2D, _unpack

    rng = np.random.default_rng(4)
    P = rng.normal(size=(3000, 5)) * np.array([1.0, 1.0, 20.0, 20.0, 3.0])
    P[:5, 2] = [-30.0, 30.0, -31.0, 31.0, 0.0]
    for p in P:
        ref = Ellipse2D(p[:2], np.exp(np.clip(p[2], -30, 30)), np.exp(np.clip(p[3], -30, 30)),
                        p[4])
        got = _unpack(p)
        assert (got.a, got.b, got.phi) == (ref.a, ref.b, ref.phi)
        assert np.array_equal(got.centre, ref.centre)


def test_cholesky_solve5_equals_the_loop_form():
    from limbscope.core.ellipse import _cholesky_solve, _cholesky_solve5

    rng = np.random.default_rng(5)
    cases = 0
    for trial in range(6000):
        M = rng.normal(size=(5, 5)) * 10.0 ** rng.integers(-8, 8)
        kind = trial % 5
        if kind == 0:
            A = M @ M.T  # positive definite
        elif kind == 1:
            A = M @ M.T + np.diag(rng.uniform(0, 1e-3, 5))
        elif kind == 2:
            A = (M + M.T) / 2  # usually indefinite
        elif kind == 3:
            A = M[:, :3] @ M[:, :3].T  # singular
        else:
            A = M @ M.T
            A[rng.integers(5), rng.integers(5)] = rng.choice([np.nan, np.inf, -np.inf, 0.0])
        b = (rng.normal(size=5) * 10.0 ** rng.integers(-8, 8)).tolist()
        A = A.tolist()
        ref, got = _cholesky_solve(A, b), _cholesky_solve5(A, b)
        assert (ref is None) == (got is None)
        if ref is not None:
            cases += 1
            assert all(r == g or (r != r and g != g) for r, g in zip(ref, got, strict=True))
    assert cases > 1500
