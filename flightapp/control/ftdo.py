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
    """

    def __init__(self, params: FtdoParams, n_drones: int) -> None:
        self.params = params
        self.z1: Array = np.zeros((n_drones, 3))
        self.z2: Array = np.zeros((n_drones, 3))
        self.z3: Array = np.zeros((n_drones, 3))

    def reset(self, y: Array, y_dot: Array | None = None) -> None:
        self.z1 = np.array(y, dtype=np.float64)
        self.z2 = np.zeros_like(self.z1) if y_dot is None else np.array(y_dot, dtype=np.float64)
        self.z3 = np.zeros_like(self.z1)

    def reset_rows(self, rows: NDArray[np.bool_], y: Array) -> None:
        """:meth:`reset` (at rest) of the drones in ``rows`` alone, the others' state kept."""
        self.z1[rows] = y[rows]
        self.z2[rows] = 0.0
        self.z3[rows] = 0.0

    def update(self, y: Array, f: Array, dt_s: float) -> Array:
        """Advance one period; returns the new ``z3`` (shape (N, 3))."""
        m1, m2, m3 = self.params.coefficients
        err = y - self.z1
        # Per drone: 0 near (‖ē‖ ≤ e*), 1 far; exponents move by +1/2, +1, +3/2 when far.
        far = (np.sqrt((err * err).sum(axis=1, keepdims=True)) > self.params.switch_threshold) * 1.0
        a1, a2, a3 = (
            lo + far * (hi - lo) for lo, hi in zip(NEAR_EXPONENTS, FAR_EXPONENTS, strict=True)
        )
        abs_err, sign_err = np.abs(err), np.sign(err)
        dz1: Array = m1 * sign_err * abs_err**a1 + self.z2
        dz2: Array = m2 * sign_err * abs_err**a2 + self.z3 + f
        dz3: Array = m3 * sign_err * abs_err**a3
        self.z1 = self.z1 + dt_s * dz1
        self.z2 = self.z2 + dt_s * dz2
        self.z3 = self.z3 + dt_s * dz3
        return self.z3


__all__ = ["FAR_EXPONENTS", "NEAR_EXPONENTS", "FixedTimeObserver", "FtdoParams", "sig"]
