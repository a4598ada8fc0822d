"""The airframe between four motor commands and the plant's thrust and torques (pure).

The plant of :mod:`flightapp.model.dynamics` takes a collective thrust and three body
torques. A flight controller commands motors instead, and PX4's simulator interface
(HIL_ACTUATOR_CONTROLS) carries one normalised command in [0, 1] per motor. This module is
that seam, for PX4's quad-X airframe (motors 1..4: front-right, rear-left, front-left,
rear-right; 1 and 2 spin counter-clockwise seen from above):

* the firmware's mixer, :meth:`QuadX.commands`: thrust and torques to motor commands;
* the world's motor model, :meth:`QuadX.thrust_of` and :meth:`QuadX.wrench`: motor
  commands to rotor thrusts through PX4's thrust curve (``THR_MDL_FAC``), and rotor
  thrusts to thrust and torques through the geometry.

Body frame FLU, as the plant's. Every array has one row per vehicle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from flightapp.model.dynamics import VehicleParams, clamp

Array = NDArray[np.float64]

MOTORS = 4
# Motor positions (x forward, y left, in arm lengths / sqrt 2) and spin (+1: clockwise seen
# from above, whose drag torque turns the body counter-clockwise, +z).
_XY = np.array([[1.0, -1.0], [-1.0, 1.0], [1.0, 1.0], [-1.0, -1.0]])
_SPIN = np.array([-1.0, -1.0, 1.0, 1.0])


@dataclass(frozen=True)
class QuadX:
    """PX4's quad-X geometry with its rotors' thrust curve."""

    arm_length_m: float  # centre to motor
    yaw_moment_per_thrust_m: float  # rotor drag torque over rotor thrust
    rotor_thrust_max_n: float  # one rotor at command 1
    thrust_curve: float  # PX4 THR_MDL_FAC: thrust / max = (1 - k) u + k u²

    @staticmethod
    def of(params: VehicleParams) -> QuadX:
        return QuadX(
            params.arm_length_m,
            params.yaw_moment_per_thrust_m,
            params.thrust_max_n / MOTORS,
            params.thrust_curve,
        )

    @cached_property
    def mix(self) -> Array:
        """``[T, τx, τy, τz] = M f`` for rotor thrusts ``f`` of motors 1..4, shape (4, 4)."""
        a = self.arm_length_m / math.sqrt(2.0)
        xy = a * _XY
        yaw = self.yaw_moment_per_thrust_m * _SPIN
        return np.vstack([np.ones(MOTORS), xy[:, 1], -xy[:, 0], yaw])

    @cached_property
    def _mix_t(self) -> Array:
        out: Array = self.mix.T.copy()
        return out

    @cached_property
    def _unmix_t(self) -> Array:
        out: Array = np.asarray(np.linalg.inv(self.mix).T, dtype=np.float64)
        return out

    def wrench(self, rotor_thrust_n: Array) -> tuple[Array, Array]:
        """Collective thrust (N,) and body torques (N, 3) of rotor thrusts (N, 4)."""
        out = _rows_times(rotor_thrust_n, self._mix_t)
        return out[:, 0], out[:, 1:]

    def thrust_of(self, commands: Array) -> Array:
        """Rotor thrusts (N, 4) of motor commands in [0, 1] (N, 4)."""
        k = self.thrust_curve
        return self.rotor_thrust_max_n * ((1.0 - k) * commands + k * commands * commands)

    def commands(self, thrust_n: Array, torque_n_m: Array) -> Array:
        """The mixer: motor commands (N, 4) in [0, 1] for thrust (N,) and torques (N, 3).

        What the rotors cannot give is given up as PX4's multirotor mixer (air mode off)
        gives it up, axis by axis and never by clipping a single motor, which would turn
        the body about an axis nobody asked for: first the collective thrust comes down
        to make room at the top for roll and pitch, then roll and pitch are scaled
        together (their direction kept), and yaw gets what room is left."""
        unmix = self._unmix_t  # rows: the rotor thrusts per unit of thrust, τx, τy, τz
        top = self.rotor_thrust_max_n
        base = clamp(thrust_n, 0.0, MOTORS * top)[:, None] * unmix[0]
        roll_pitch = _rows_times(torque_n_m[:, :2], unmix[1:3])
        wanted = base + roll_pitch
        excess = np.maximum(wanted.max(axis=1, keepdims=True) - top, 0.0)
        spare = np.maximum(wanted.min(axis=1, keepdims=True), 0.0)
        base = base - np.minimum(excess, spare) * unmix[0]
        rotor = base + _room(base, roll_pitch, top) * roll_pitch
        yaw = torque_n_m[:, 2:3] * unmix[3]
        rotor = rotor + _room(rotor, yaw, top) * yaw
        share: Array = clamp(rotor / top, 0.0, 1.0)  # rounding only
        k = self.thrust_curve
        if k == 0.0:
            return share
        # Invert (1 - k) u + k u² = share for u in [0, 1].
        out: Array = (-(1.0 - k) + np.sqrt((1.0 - k) ** 2 + 4.0 * k * share)) / (2.0 * k)
        return out

    def hover_command(self, params: VehicleParams) -> float:
        """The motor command at which the four rotors carry the vehicle's weight."""
        return float(self.commands(np.array([params.hover_thrust_n]), np.zeros((1, 3)))[0, 0])


def _room(base: Array, delta: Array, top: float) -> Array:
    """The largest ``s`` in [0, 1] per row with ``base + s * delta`` in [0, top] for every
    motor, shape (N, 1) (0 where ``base`` itself is out of range)."""
    bound = np.where(delta > 0.0, top - base, -base)
    with np.errstate(divide="ignore", invalid="ignore"):
        limits = np.where(delta != 0.0, bound / delta, np.inf)
    out: Array = clamp(limits.min(axis=1, keepdims=True), 0.0, 1.0)
    return out


def _rows_times(a: Array, m: Array) -> Array:
    """``a @ m`` for (N, k) and (k, j), summed in a fixed order per row. A BLAS product may
    add in another order for another N, and the attitude law's switching terms grow a
    last-bit difference into millimetres: with this, a vehicle's row gives the same bits
    in a world of one as in a world of many."""
    out: Array = a[:, :1] * m[0]
    for i in range(1, m.shape[0]):
        out = out + a[:, i : i + 1] * m[i]
    return out
