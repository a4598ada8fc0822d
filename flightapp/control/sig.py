"""Signed powers and the smoothed sign used by the sliding-mode laws."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def sig(x: Array, a: float) -> Array:
    """``sig^a(x) = |x|^a * sign(x)``, element-wise.

    Defined for every real ``x`` and every ``a > 0``: ``sig(0, a) == 0`` and the result
    keeps the sign of ``x``. For ``a < 1`` the slope is unbounded at 0 but the value is
    finite, which is what the terminal sliding-mode laws rely on.
    """
    if a <= 0.0:
        raise ValueError(f"sig exponent must be > 0, got {a}")
    return np.sign(x) * np.abs(x) ** a


def abs_pow(x: Array, a: float) -> Array:
    """``|x|^a`` for ``a >= 0``; ``abs_pow(0, 0) == 1``."""
    if a < 0.0:
        raise ValueError(f"abs_pow exponent must be >= 0, got {a}")
    return np.abs(x) ** a


def smooth_sign(x: Array, boundary: float) -> Array:
    """``tanh(x / boundary)``, or the exact ``sign(x)`` when ``boundary == 0``.

    The boundary layer limits chattering of the discontinuous reaching term; the
    authors' code uses ``tanh(5 x)``, i.e. ``boundary = 0.2``.
    """
    if boundary < 0.0:
        raise ValueError(f"sign boundary must be >= 0, got {boundary}")
    if boundary == 0.0:
        return np.sign(x)
    return np.tanh(x / boundary)


def clip_norm(v: Array, max_norm: float) -> Array:
    """Scale each row of ``v`` (shape (N, 3)) down so that its 2-norm is at most ``max_norm``."""
    norm = np.sqrt(np.add.reduce(v * v, axis=-1, keepdims=True))
    scale = np.minimum(1.0, max_norm / np.maximum(norm, 1e-12))
    out: Array = v * scale
    return out
