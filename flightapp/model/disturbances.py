"""Lab disturbances of the paper's experiments, as force terms on one vehicle (pure).

* :class:`FanField`: high-speed fans blowing horizontally. Each fan pushes along its
  axis with a Gaussian cross-section of width ``width_m`` that decays as
  ``1 / (1 + s / reach_m)`` with the distance ``s`` in front of it, and not at all
  behind. A seeded gust factor ``1 + turbulence · sin(…)`` per fan makes it unsteady.
* :class:`SuspendedMass`: a weight hung on an elastic rope and released at ``start_s``.
  The rope is a spring-damper (natural frequency ``stiffness_hz``, damping ratio
  ``damping``), so the vertical pull rises from 0, overshoots, and settles at ``m g``.

Both return forces in newtons, in the plant's world frame (ENU, z up).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Fan:
    position_m: tuple[float, float, float]
    direction: tuple[float, float]  # horizontal blowing direction (normalised here)
    force_n: float  # push on a drone on the axis, at the fan
    width_m: float = 0.5
    reach_m: float = 3.0


@dataclass(frozen=True)
class FanField:
    fans: tuple[Fan, ...]
    turbulence: float = 0.2
    seed: int = 0

    def force(self, pos_m: Array, t_s: float) -> Array:
        """Total fan force (3,) on a drone at ``pos_m`` (3,) at time ``t_s``."""
        total = np.zeros(3)
        rng = np.random.default_rng(self.seed)
        for fan in self.fans:
            d = np.array([fan.direction[0], fan.direction[1], 0.0])
            norm = float(np.linalg.norm(d))
            if norm == 0.0:
                continue
            d /= norm
            rel = np.asarray(pos_m, dtype=np.float64) - np.asarray(fan.position_m)
            along = float(rel @ d)
            if along <= 0.0:
                continue  # behind the fan
            across2 = float(rel @ rel) - along**2
            shape = math.exp(-across2 / (2.0 * fan.width_m**2)) / (1.0 + along / fan.reach_m)
            freq, phase = rng.uniform(0.3, 1.5), rng.uniform(0.0, 2.0 * math.pi)
            gust = 1.0 + self.turbulence * math.sin(2.0 * math.pi * freq * t_s + phase)
            total += fan.force_n * shape * gust * d
        return total


@dataclass(frozen=True)
class SuspendedMass:
    mass_kg: float
    start_s: float
    stiffness_hz: float = 2.0
    damping: float = 0.2
    gravity_m_s2: float = 9.8

    def force(self, t_s: float) -> Array:
        """Vertical pull (3,) of the weight: the step response of the rope's spring-damper."""
        tau = t_s - self.start_s
        if tau < 0.0:
            return np.zeros(3)
        wn = 2.0 * math.pi * self.stiffness_hz
        z = self.damping
        wd = wn * math.sqrt(max(1.0 - z * z, 1e-9))
        response = 1.0 - math.exp(-z * wn * tau) * (
            math.cos(wd * tau) + z * wn / wd * math.sin(wd * tau)
        )
        return np.array([0.0, 0.0, -self.mass_kg * self.gravity_m_s2 * response])
