"""The world: every vehicle's physics as one batched state (pure, no clock, no I/O).

One :class:`World` holds the true state of N vehicles as one (N, 12) array and advances
them all with one RK4 step per physics tick (:func:`flightapp.model.dynamics.rk4_step`,
the offline simulator's plant). What flows in is what PX4's simulator interface carries
from a flight controller: one normalised command in [0, 1] per motor
(HIL_ACTUATOR_CONTROLS-like, :attr:`World.commands`). The world turns the commands into
rotor thrusts through the motor model (thrust curve, first-order lag, and a weak motor's
efficiency when a fault says so) and into thrust and torques through PX4's quad-X geometry
(:mod:`flightapp.model.airframe`), adds the disturbances its caller set for the tick, and
keeps the vehicles on the floor at z = 0.

Rows are independent: a world of N vehicles gives each row what N worlds of one give
(``tests/test_mock_world.py``), so one process can fly a whole swarm for the price of one
integration per tick.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from flightapp.model.airframe import MOTORS, QuadX
from flightapp.model.dynamics import (
    OMEGA,
    STATE_SIZE,
    VEL,
    PlantInputs,
    VehicleParams,
    clamp,
    rk4_step,
    saturate_inputs,
)

Array = NDArray[np.float64]


class World:
    """N vehicles of one airframe, stepped together at ``physics_hz``."""

    def __init__(
        self,
        params: VehicleParams,
        n: int,
        physics_hz: int = 500,
        motor_time_constant_s: float | None = None,
        ground_friction: float = 0.9,
    ) -> None:
        if n < 1:
            raise ValueError("a world needs at least one vehicle")
        self.params = params
        self.n = n
        self.h = 1.0 / physics_hz
        tau = (
            params.motor_time_constant_s if motor_time_constant_s is None else motor_time_constant_s
        )
        if tau < 0:
            raise ValueError("motor_time_constant_s must be >= 0")
        # the lag's step per tick: one for all rows, or (N, 1) with each row's own
        self.motor_alpha: float | Array = 1.0 if tau == 0.0 else min(1.0, self.h / tau)
        self.ground_friction = ground_friction  # fraction of horizontal speed lost per tick
        self.airframe = QuadX.of(params)
        self.x = np.zeros((n, STATE_SIZE))  # the truth; updated in place
        self.commands = np.zeros((n, MOTORS))  # motor commands in [0, 1], from the firmware
        self.motor_efficiency = np.ones((n, MOTORS))  # < 1: a weak motor (fault injection)
        self.rotor_thrust_n = np.zeros((n, MOTORS))  # after the motor lag
        self.force_dist_n = np.zeros((n, 3))  # δ_η of this tick, world frame
        self.torque_dist_n_m = np.zeros((n, 3))  # δ_ρ of this tick, body frame
        self.mass_delta_kg = np.zeros(n)  # Δm of this tick
        self.accel = np.zeros((n, 3))  # mean true acceleration over the last tick
        self.thrust_n = np.zeros(n)  # what the plant got in the last tick
        self.torque_n_m = np.zeros((n, 3))

    def step(self) -> None:
        """One physics tick under the motor commands and disturbances set for it."""
        target = self.airframe.thrust_of(clamp(self.commands, 0.0, 1.0))
        target *= self.motor_efficiency
        self.rotor_thrust_n += self.motor_alpha * (target - self.rotor_thrust_n)
        thrust, torque = self.airframe.wrench(self.rotor_thrust_n)
        self.integrate(thrust, torque)

    def integrate(self, thrust_n: Array, torque_n_m: Array) -> None:
        """The plant alone for one tick: thrust (N,) and torques (N, 3) held, saturated as
        the simulator saturates them; then the floor."""
        self.thrust_n, self.torque_n_m = saturate_inputs(self.params, thrust_n, torque_n_m)
        inputs = PlantInputs(
            self.thrust_n, self.torque_n_m, self.force_dist_n, self.torque_dist_n_m,
            self.mass_delta_kg,
        )  # fmt: skip
        vel_before = self.x[:, VEL].copy()
        self.x[:] = rk4_step(self.params, self.x, inputs, self.h)
        self._ground_contact()
        self.accel = (self.x[:, VEL] - vel_before) / self.h

    def _ground_contact(self) -> None:
        """The floor at z = 0 pushes back: no sinking, friction, and a vehicle pressed onto
        it (less thrust than weight) sits level and still."""
        x = self.x
        low = x[:, 2] <= 0.0
        if not low.any():
            return
        x[low, 2] = 0.0
        x[low & (x[:, 5] < 0.0), 5] = 0.0
        weight = (self.params.mass_kg + self.mass_delta_kg) * self.params.gravity_m_s2
        pressed = low & (self.thrust_n < weight)
        if pressed.any():
            x[pressed, 3:6] *= 1.0 - self.ground_friction
            x[pressed, 5] = 0.0
            x[pressed, 6:8] = 0.0
            x[pressed, OMEGA] = 0.0
