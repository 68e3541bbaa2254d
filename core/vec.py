"""Small-vector helpers for the 3D stage's hot paths.

``np.linalg.norm`` and ``np.all(np.isfinite(...))`` spend several microseconds
in Python dispatch on the three-vectors and short point lists the fusion
handles hundreds of times a frame set.  These compute the very same values
(``numpy.linalg.norm`` itself takes ``sqrt(x.dot(x))`` for a real vector and
``sqrt(add.reduce(x * x, axis))`` along one axis) without that overhead.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

__all__ = ["finite", "norm", "row_norms"]


def norm(v: NDArray) -> float:
    """``float(np.linalg.norm(v))`` of a real float vector ``v`` (1-D), bit for bit."""
    return math.sqrt(float(v.dot(v)))


def row_norms(x: NDArray, axis: int = -1, keepdims: bool = False) -> NDArray:
    """``np.linalg.norm(x, axis=axis, keepdims=keepdims)`` of a real float array, bit for bit."""
    return np.sqrt(np.add.reduce(x * x, axis=axis, keepdims=keepdims))


def finite(x: NDArray) -> bool:
    """``bool(np.all(np.isfinite(x)))`` of an array."""
    return bool(np.isfinite(x).all())
