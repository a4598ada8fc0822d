"""Finiteness checks that cost little on the flight app's few numbers.

On a handful of floats, numpy's ``isfinite(a).all()`` is two array calls and a reduction,
each dearer than the arithmetic it guards; these look at such small arrays as Python floats
and at larger ones (the simulator's and the trainer's rows) with numpy. Both give the same
answer for every array.
"""

from __future__ import annotations

import math
from typing import Final

import numpy as np
from numpy.typing import ArrayLike

SMALL: Final = 64
"""Arrays of at most this many elements are checked as Python floats."""


def all_finite(*arrays: ArrayLike) -> bool:
    """Every element of every array finite (no NaN, no ±inf)."""
    few: list[float] = []
    for a in arrays:
        flat = a.ravel() if isinstance(a, np.ndarray) else np.ravel(a)
        if flat.size > SMALL:
            if not np.isfinite(flat).all():
                return False
        else:
            few += flat.tolist()
    return all(map(math.isfinite, few))


def any_nan(a: ArrayLike) -> bool:
    """Some element of ``a`` is NaN."""
    flat = a.ravel() if isinstance(a, np.ndarray) else np.ravel(a)
    if flat.size <= SMALL:
        return any(map(math.isnan, flat.tolist()))
    return bool(np.isnan(flat).any())
