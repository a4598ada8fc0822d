"""Fixed-time disturbance observer, paper eqs. (14), (17), (29) (docs/equations.md §5).

For a signal ``y`` with model ``ÿ = f + Δ`` (known ``f``, unknown ``Δ``) the third-order
observer tracks ``z1 → y``, ``z2 → ẏ``, ``z3 → Δ``. Exponents switch on the per-drone
norm of the observation error: ``(3/4, 2/4, 1/4)`` near, ``(5/4, 6/4, 7/4)`` far.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from flightapp.control.sig import sig

Array = NDArray[np.float64]

NEAR_EXPONENTS = (3.0 / 4.0, 2.0 / 4.0, 1.0 / 4.0)
FAR_EXPONENTS = (5.0 / 4.0, 6.0 / 4.0, 7.0 / 4.0)


@dataclass(frozen=True)
class FtdoParams:
    """Observer poles ``−ω1, −ω2, −ω3`` and the exponent switch threshold ``e*``."""

    omega: tuple[float, float, float] = (4.0, 4.0, 4.0)
    switch_threshold: float = 0.5

    def __post_init__(self) -> None:
        if len(self.omega) != 3 or min(self.omega) <= 0.0:
            raise ValueError(f"FTDO needs three positive ω, got {self.omega}")
        if self.switch_threshold <= 0.0:
            raise ValueError("FTDO switch threshold e* must be > 0")

    @property
    def coefficients(self) -> tuple[float, float, float]:
        """``(m1, m2, m3)``: characteristic polynomial ``λ³ + m1 λ² + m2 λ + m3`` (erratum (15))."""
        w1, w2, w3 = self.omega
        return (w1 + w2 + w3, w1 * w2 + w2 * w3 + w1 * w3, w1 * w2 * w3)


class FixedTimeObserver:
    """FTDO for N drones × 3 axes, explicit-Euler discretised.

    Use: :meth:`reset` with the initial signal, then every period call :meth:`update`
    with the measured ``y`` and the known model term ``f`` for that period (computed
    with the input actually applied). ``z3`` is the disturbance estimate.

    ``z1``, ``z2``, ``z3`` (N, 3) are the three planes of one (3, N, 3) block, so that a
    period is a few calls on the block instead of the same calls on each; every update
    makes a new block (an estimate handed out earlier keeps its value), and the planes may
    be written in place or replaced.
    """

    z1: Array
    z2: Array
    z3: Array

    def __init__(self, params: FtdoParams, n_drones: int) -> None:
        self.params = params
        self._gains_of: FtdoParams | None = None
        self._gains = np.zeros((3, 1, 1))
        self._set(np.zeros((3, n_drones, 3)))

    def _plane_gains(self) -> Array:
        """``(m1, m2, m3)`` as (3, 1, 1), computed again only when ``params`` changes."""
        if self.params is not self._gains_of:
            self._gains = np.array(self.params.coefficients).reshape(3, 1, 1)
            self._gains_of = self.params
        return self._gains

    def _set(self, block: Array) -> None:
        self._block = block
        self._planes: tuple[Array, Array, Array] = (block[0], block[1], block[2])
        self.z1, self.z2, self.z3 = self._planes

    def _current(self) -> Array:
        """The block under ``z1, z2, z3``, built anew if one of them was replaced (or the
        observer copied, which unties views from their block)."""
        b, (p1, p2, p3) = self._block, self._planes
        if not (
            self.z1 is p1
            and self.z2 is p2
            and self.z3 is p3
            and p1.base is b
            and p2.base is b
            and p3.base is b
        ):
            self._set(np.stack((self.z1, self.z2, self.z3)).astype(np.float64))
        return self._block

    def reset(self, y: Array, y_dot: Array | None = None) -> None:
        z1 = np.asarray(y, dtype=np.float64)
        block = np.zeros((3, *z1.shape))
        block[0] = z1
        if y_dot is not None:
            block[1] = np.asarray(y_dot, dtype=np.float64)
        self._set(block)

    def reset_rows(self, rows: NDArray[np.bool_], y: Array) -> None:
        """:meth:`reset` (at rest) of the drones in ``rows`` alone, the others' state kept."""
        self.z1[rows] = y[rows]
        self.z2[rows] = 0.0
        self.z3[rows] = 0.0

    def update(self, y: Array, f: Array, dt_s: float) -> Array:
        """Advance one period; returns the new ``z3`` (shape (N, 3))."""
        block = self._current()
        err = y - self.z1
        # Per drone: 0 near (‖ē‖ ≤ e*), 1 far; exponents move by +1/2, +1, +3/2 when far.
        norm = np.sqrt(np.add.reduce(err * err, axis=1, keepdims=True))
        far = (norm > self.params.switch_threshold) * 1.0
        # The three exponents (3, N, 1) and gains (3, 1, 1) of z1, z2, z3, one plane each.
        a = _NEAR + far * _SPAN
        dz: Array = (self._plane_gains() * np.sign(err)) * np.abs(err)[None] ** a
        dz1, dz2 = dz[0], dz[1]
        np.add(dz1, self.z2, out=dz1)
        np.add(dz2, self.z3, out=dz2)
        np.add(dz2, f, out=dz2)
        self._set(block + dt_s * dz)
        return self.z3


_NEAR = np.array(NEAR_EXPONENTS).reshape(3, 1, 1)
_SPAN = np.array([hi - lo for lo, hi in zip(NEAR_EXPONENTS, FAR_EXPONENTS, strict=True)]).reshape(
    3, 1, 1
)


__all__ = ["FAR_EXPONENTS", "NEAR_EXPONENTS", "FixedTimeObserver", "FtdoParams", "sig"]
