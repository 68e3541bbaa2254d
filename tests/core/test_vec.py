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

