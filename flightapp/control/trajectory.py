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
        out: Array = self.offset + np.sum(self.amp * np.sin(arg), axis=2)
        return out

    def evaluate(self, t_s: float) -> tuple[Array, Array, Array]:
        """Value, first and second derivative at ``t_s``, each of shape (M, 3)."""
        arg = self.omega_rad_s * t_s + self.phase_rad
        s, c = np.sin(arg), np.cos(arg)
        aw = self.amp * self.omega_rad_s
        pos = self.offset + np.sum(self.amp * s, axis=2)
        vel = np.sum(aw * c, axis=2)
        acc = -np.sum(aw * self.omega_rad_s * s, axis=2)
        return pos, vel, acc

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
