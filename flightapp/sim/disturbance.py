"""Seeded disturbances and mass-change schedules of a scenario."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from flightapp.config import schema
from flightapp.control.trajectory import SineSignals

Array = NDArray[np.float64]


def draw_sines(
    rng: np.random.Generator, spec: schema.SineDisturbance, n_drones: int
) -> SineSignals:
    """Per drone and axis: ``sines_per_axis`` sines, amplitude U(0, amp_max), period
    U(period_min_s, period_max_s), phase U(0, 2π). Always draws the same number of values
    for a given shape, so changing an amplitude never shifts later draws."""
    shape = (n_drones, 3, spec.sines_per_axis)
    amp = rng.uniform(0.0, 1.0, shape) * spec.amp_max
    period = rng.uniform(spec.period_min_s, spec.period_max_s, shape)
    phase = rng.uniform(0.0, 2.0 * np.pi, shape)
    return SineSignals(np.zeros((n_drones, 3)), amp, 2.0 * np.pi / period, phase)


@dataclass(frozen=True)
class Disturbance:
    """Force δ_η (N) and torque δ_ρ (N·m) acting on every drone, both sums of sines."""

    force_n: SineSignals
    torque_n_m: SineSignals

    @staticmethod
    def draw(spec: schema.Disturbances, n_drones: int, seed: int) -> Disturbance:
        rng = np.random.default_rng(seed)
        return Disturbance(
            force_n=draw_sines(rng, spec.force_n, n_drones),
            torque_n_m=draw_sines(rng, spec.torque_n_m, n_drones),
        )

    @staticmethod
    def stack(parts: list[Disturbance]) -> Disturbance:
        """The drones of every part, one after the other (a batch of formations)."""
        return Disturbance(
            SineSignals.stack([p.force_n for p in parts]),
            SineSignals.stack([p.torque_n_m for p in parts]),
        )


@dataclass(frozen=True)
class MassSchedule:
    """Piecewise-constant Δm(t): each change is active for ``start_s < t ≤ end_s``."""

    masks: Array  # (C, N) 0/1
    start_s: Array  # (C,)
    end_s: Array  # (C,)
    delta_kg: Array  # (C,)

    @staticmethod
    def build(changes: list[schema.MassChange], drone_ids: tuple[int, ...]) -> MassSchedule:
        masks = np.zeros((len(changes), len(drone_ids)))
        for c, change in enumerate(changes):
            for d in change.drones:
                masks[c, drone_ids.index(d)] = 1.0
        return MassSchedule(
            masks=masks,
            start_s=np.array([c.start_s for c in changes]),
            end_s=np.array([c.end_s for c in changes]),
            delta_kg=np.array([c.delta_kg for c in changes]),
        )

    def at(self, t_s: float) -> Array:
        active = (self.start_s < t_s) & (t_s <= self.end_s)
        return np.asarray((active * self.delta_kg) @ self.masks, dtype=np.float64)
