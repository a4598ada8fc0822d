"""What pushes on a world's vehicles besides their rotors (pure: no clock, no I/O).

One :class:`Surroundings` per vehicle: the scenario's seeded sine force and torque, the lab's
fans, weights released on elastic ropes, the scenario's mass changes, and a motor that a
fault has weakened (``thrust_loss``, ``World.motor_efficiency``). Before every
physics tick :meth:`Environment.apply` writes the tick's disturbances of every vehicle into
the world's rows (``World.force_dist_n``, ``torque_dist_n_m``, ``mass_delta_kg``), the
sines of the whole world evaluated at once. The firmware and the endpoint never see them,
as PX4 never sees the wind: they are the world's.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from flightapp.control.trajectory import SineSignals
from flightapp.model.disturbances import FanField, SuspendedMass
from flightapp.sim.disturbance import Disturbance
from mock_px4.faults import FaultSchedule
from mock_px4.world import World

Array = NDArray[np.float64]


@dataclass
class Surroundings:
    """One vehicle's disturbances; the default is still air."""

    sines: Disturbance | None = None  # seeded force (N, world) and torque (N·m, body)
    fans: FanField | None = None
    suspended: list[SuspendedMass] = field(default_factory=list)
    mass_delta_kg: Callable[[float], float] | None = None  # Δm(t)
    faults: FaultSchedule | None = None  # its weak motors (``thrust_loss``)


class Environment:
    """The surroundings of every vehicle of one world, rows in world order."""

    def __init__(self, rows: Sequence[Surroundings]) -> None:
        self.rows = list(rows)
        self._stacked: tuple[tuple[int, ...], Disturbance] | None = None
        self._losses: dict[int, tuple[object, ...]] = {}  # the thrust losses last applied

    @classmethod
    def still(cls, n: int) -> Environment:
        return cls([Surroundings() for _ in range(n)])

    def sines_at(self, t: float) -> tuple[Array, Array]:
        """Every vehicle's sine force and torque at mock time ``t`` (one evaluation for
        the whole world; a vehicle without sines gets zeros)."""
        drawn = tuple(id(row.sines) for row in self.rows)
        if self._stacked is None or self._stacked[0] != drawn:  # drawn anew, or changed
            quiet = Disturbance(SineSignals.zeros(1), SineSignals.zeros(1))
            self._stacked = (drawn, Disturbance.stack([r.sines or quiet for r in self.rows]))
        sines = self._stacked[1]
        return sines.force_n.position(t), sines.torque_n_m.position(t)

    def apply(self, world: World, t: float) -> None:
        """The disturbances of the tick at mock time ``t`` into ``world``'s rows."""
        if len(self.rows) != world.n:
            raise ValueError(f"{len(self.rows)} vehicles' surroundings for a world of {world.n}")
        force, torque = self.sines_at(t)
        world.torque_dist_n_m[:] = torque
        world.force_dist_n[:] = force
        for row, s in enumerate(self.rows):
            if s.fans is not None:
                world.force_dist_n[row] += s.fans.force(world.x[row, 0:3], t)
            for weight in s.suspended:
                world.force_dist_n[row] += weight.force(t)
            if s.mass_delta_kg is not None:
                world.mass_delta_kg[row] = s.mass_delta_kg(t)
            if s.faults is not None:
                losses = tuple(s.faults.active("thrust_loss"))
                if losses != self._losses.get(row, ()):  # only when one starts or ends
                    world.motor_efficiency[row] = s.faults.motor_efficiency()
                    self._losses[row] = losses
