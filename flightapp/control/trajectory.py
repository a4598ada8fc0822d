"""Sums of sines with analytic derivatives: leader path, formation offsets, disturbances.

Each of M signals has three axes; axis a of signal m is
``offset[m, a] + Σ_k amp[m, a, k] sin(omega[m, a, k] t + phase[m, a, k])``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


@dataclass(frozen=True)
class SineSignals:
    """M three-axis signals, K sine terms each (unused terms have zero amplitude)."""

    offset: Array  # (M, 3)
    amp: Array  # (M, 3, K)
    omega_rad_s: Array  # (M, 3, K)
    phase_rad: Array  # (M, 3, K)

    @property
    def count(self) -> int:
        return int(self.offset.shape[0])

    def position(self, t_s: float) -> Array:
        """Value at ``t_s``, shape (M, 3)."""
        arg = self.omega_rad_s * t_s + self.phase_rad
        out: Array = self.offset + np.add.reduce(self.amp * np.sin(arg), axis=2)
        return out

    def evaluate(self, t_s: float) -> tuple[Array, Array, Array]:
        """Value, first and second derivative at ``t_s``, each of shape (M, 3)."""
        aw = self.amp * self.omega_rad_s
        return _evaluate(self, aw, aw * self.omega_rad_s, t_s)

    def prepared(self) -> PreparedSines:
        """These signals for evaluating every period: see :class:`PreparedSines`."""
        aw = self.amp * self.omega_rad_s
        return PreparedSines(self, aw, aw * self.omega_rad_s)

    @staticmethod
    def zeros(count: int) -> SineSignals:
        z = np.zeros((count, 3, 1))
        return SineSignals(np.zeros((count, 3)), z, z.copy(), z.copy())

    @staticmethod
    def stack(parts: list[SineSignals]) -> SineSignals:
        """Concatenate signals along M, padding K with zero-amplitude terms."""
        k = max(p.amp.shape[2] for p in parts)

        def pad(a: Array) -> Array:
            return np.pad(a, ((0, 0), (0, 0), (0, k - a.shape[2])))

        return SineSignals(
            offset=np.concatenate([p.offset for p in parts]),
            amp=np.concatenate([pad(p.amp) for p in parts]),
            omega_rad_s=np.concatenate([pad(p.omega_rad_s) for p in parts]),
            phase_rad=np.concatenate([pad(p.phase_rad) for p in parts]),
        )


class PreparedSines:
    """:meth:`SineSignals.evaluate` with the products ``amp·ω`` and ``amp·ω²`` taken once
    (the same numbers): for a fixed signal evaluated every period. The products are a
    snapshot; signals whose arrays are changed in place are evaluated with
    :meth:`SineSignals.evaluate`."""

    __slots__ = ("_aw", "_aw2", "signals")

    def __init__(self, signals: SineSignals, aw: Array, aw2: Array) -> None:
        self.signals = signals
        self._aw, self._aw2 = aw, aw2

    def evaluate(self, t_s: float) -> tuple[Array, Array, Array]:
        """Value, first and second derivative at ``t_s``, each of shape (M, 3)."""
        return _evaluate(self.signals, self._aw, self._aw2, t_s)


def _evaluate(sig: SineSignals, aw: Array, aw2: Array, t_s: float) -> tuple[Array, Array, Array]:
    """The sums of sines and their derivatives, given ``aw = amp·ω`` and ``aw2 = aw·ω``."""
    arg = sig.omega_rad_s * t_s + sig.phase_rad
    s, c = np.sin(arg), np.cos(arg)
    add = np.add.reduce  # np.sum's own reduction, without its wrappers
    pos = sig.offset + add(sig.amp * s, axis=2)
    vel = add(aw * c, axis=2)
    acc = -add(aw2 * s, axis=2)
    return pos, vel, acc


def start_blend(t_s: float, ramp_s: float) -> tuple[float, float, float, float, float, float]:
    """``(φ, φ̇, φ̈, ψ, ψ̇, ψ̈)`` at ``t_s``: the two shapes that fade a start error out
    over ``ramp_s`` (docs/equations.md §4, the start). With ``τ = t / ramp_s``,
    ``φ = 1 − 10τ³ + 15τ⁴ − 6τ⁵`` starts at 1 and ``ψ = t (1 − τ)³ (1 + 3τ)`` at 0 with
    slope 1; both reach 0 at ``ramp_s`` with zero slope and curvature, and stay 0 after.
    So ``c₀ φ + c₁ ψ`` starts at ``c₀`` with rate ``c₁`` and blends into nothing without
    a jerk."""
    if ramp_s <= 0.0 or t_s >= ramp_s:
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    tau = max(t_s, 0.0) / ramp_s
    r = 1.0 - tau
    phi = 1.0 - tau**3 * (10.0 - 15.0 * tau + 6.0 * tau * tau)
    phi_dot = -30.0 * tau * tau * r * r / ramp_s
    phi_ddot = -60.0 * tau * r * (1.0 - 2.0 * tau) / (ramp_s * ramp_s)
    # ψ = T g(τ) with g = τ − 6τ³ + 8τ⁴ − 3τ⁵: ψ̇ = g'(τ), ψ̈ = g''(τ) / T
    t2 = tau * tau
    psi = ramp_s * tau * (1.0 - t2 * (6.0 - 8.0 * tau + 3.0 * t2))
    psi_dot = 1.0 - t2 * (18.0 - 32.0 * tau + 15.0 * t2)
    psi_ddot = -tau * (36.0 - 96.0 * tau + 60.0 * t2) / ramp_s
    return phi, phi_dot, phi_ddot, psi, psi_dot, psi_ddot
