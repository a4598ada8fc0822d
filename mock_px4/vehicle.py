"""The mock autopilot's firmware for one vehicle: PX4-style inner loops and a quad-X
mixer, flying a row of a :class:`~mock_px4.world.World` (pure).

A :class:`MockVehicle` runs, at ``attitude_hz``, the outer part of a PX4-style firmware:
for the AUTO modes a position/velocity PID on the autopilot's own position estimate, and
the attitude and thrust setpoints of every mode. :class:`InnerLoops` then runs the inner
attitude loop (the rotational FNTSMC + FTDO of docs/equations.md §6, or a PX4-style
attitude/rate PID) and the quad-X mixer (:meth:`flightapp.model.airframe.QuadX.commands`)
of every vehicle of the world in one batched call, as the simulator runs its attitude
loops: the same per-vehicle arithmetic for a fraction of the cost. Four motor commands in
[0, 1] per vehicle are all the firmware hands the world, as PX4 hands its simulator
HIL_ACTUATOR_CONTROLS; the world's motor model, plant (the offline simulator's) and floor
do the rest.

It has no clock and no I/O: the caller passes what
:meth:`mock_px4.autopilot.FlightLogic.guidance` says to fly, then steps the world.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, overload

import numpy as np
from numpy.typing import NDArray

from flightapp.config import Scenario, ftdo_params, smc_gains
from flightapp.control.fntsmc import SmcExponents
from flightapp.control.ftdo import FixedTimeObserver
from flightapp.control.loops import (
    AttitudeSmcLoop,
    ConstantGains,
    PidAttitudeLoop,
    RowAttitudeLaw,
)
from flightapp.control.mapping import MappingLimits, attitude_thrust_from_accel
from flightapp.control.pid import AttitudePid, AttitudePidGains, PositionPid, PositionPidGains
from flightapp.model.airframe import QuadX
from flightapp.model.dynamics import OMEGA, POS, RHO, VEL, VehicleParams
from mock_px4.autopilot import Guidance, GuidanceKind
from mock_px4.world import World

Array = NDArray[np.float64]


@dataclass(frozen=True)
class MockVehicleConfig:
    physics_hz: int = 500
    attitude_hz: int = 250
    attitude_law: Literal["fntsmc", "pid"] = "fntsmc"
    motor_time_constant_s: float = 0.02
    ground_friction: float = 0.9  # fraction of horizontal velocity lost per tick on the floor

    def __post_init__(self) -> None:
        if self.physics_hz % self.attitude_hz != 0:
            raise ValueError("physics_hz must be a multiple of attitude_hz")
        if self.motor_time_constant_s < 0:
            raise ValueError("motor_time_constant_s must be >= 0")

    def world(self, params: VehicleParams, n: int) -> World:
        """A world of ``n`` vehicles with this physics rate, motor lag and floor."""
        return World(params, n, self.physics_hz, self.motor_time_constant_s, self.ground_friction)


def attitude_law(scenario: Scenario, kind: str, n: int = 1) -> RowAttitudeLaw:
    """The inner attitude loop of the mock for ``n`` vehicles, from a scenario's gains."""
    c, v = scenario.spec.control, scenario.vehicle
    if kind == "pid":
        a = c.pid.attitude
        gains = AttitudePidGains(att_p=a.att_p, rate_p=a.rate_p, rate_i=a.rate_i, rate_d=a.rate_d)
        return PidAttitudeLoop(AttitudePid(gains, n), v.inertia, v.torque_max)
    return AttitudeSmcLoop(
        gains=ConstantGains(smc_gains(c.attitude)),
        exponents=SmcExponents(),
        observer=FixedTimeObserver(ftdo_params(c.attitude_ftdo), n),
        inertia=v.inertia,
        drag_rot=v.drag_rot_n_m_s,
        torque_max=v.torque_max,
    )


class InnerLoops:
    """The attitude loops and mixers of every vehicle of one world, run together once per
    attitude period (:meth:`run`, just before the world steps). Each vehicle's firmware
    hands its row a setpoint (:meth:`fly`) or switches its motors off (:meth:`off`)."""

    def __init__(self, law: RowAttitudeLaw, world: World, config: MockVehicleConfig) -> None:
        n = world.n
        self.law = law
        self.world = world
        self.airframe = QuadX.of(world.params)
        self.ticks_per_attitude = config.physics_hz // config.attitude_hz
        self.dt_s = 1.0 / config.attitude_hz
        self.rho_d = np.zeros((n, 3))
        self.rate = SetpointRate(n)
        self.thrust_n = np.zeros(n)
        self.flying = np.zeros(n, dtype=bool)
        self.restart = np.zeros(n, dtype=bool)  # rows whose law starts afresh this period
        self.tick = 0  # physics ticks run

    @property
    def due(self) -> bool:
        """Whether the coming physics tick starts an attitude period."""
        return self.tick % self.ticks_per_attitude == 0

    def fly(self, row: int, rho_d: Array, thrust_n: Array, restart: bool) -> None:
        """Row ``row``'s setpoint for the coming attitude period: attitude ``rho_d`` (1, 3),
        thrust ``thrust_n`` (1,); its setpoint rate moves on (``restart``: the row starts
        afresh, its law and its rate)."""
        rows = np.zeros(self.world.n, dtype=bool)
        rows[row] = True
        self.fly_rows(rows, rho_d, thrust_n, rows if restart else ~rows)

    def fly_all(self, rho_d: Array, thrust_n: Array, restart: NDArray[np.bool_]) -> None:
        """:meth:`fly` for every row at once: ``rho_d`` (N, 3), ``thrust_n`` (N,), the rows
        in ``restart`` (N,) afresh."""
        self.fly_rows(np.ones(self.world.n, dtype=bool), rho_d, thrust_n, restart)

    def fly_rows(
        self, rows: NDArray[np.bool_], rho_d: Array, thrust_n: Array, restart: NDArray[np.bool_]
    ) -> None:
        self.rho_d[rows], self.thrust_n[rows] = rho_d, thrust_n
        fresh = rows & restart
        if fresh.any():  # every attitude period of every vehicle: skip the empty case
            self.rate.restart(fresh, self.rho_d, self.dt_s)
        self.rate.update(rows & ~fresh, self.rho_d, self.dt_s)
        self.flying[rows] = True
        self.restart[rows] = fresh[rows]

    def off(self, row: int) -> None:
        self.flying[row] = False

    def run(self) -> None:
        """The coming physics tick: on an attitude period, every row's torques and motor
        commands into the world (held in between)."""
        if self.due:
            x = self.world.x
            rho, omega = x[:, RHO], x[:, OMEGA]
            if self.restart.any():
                self.law.reset_rows(self.restart, rho, omega, self.rho_d)
                self.restart[:] = False
            torque = self.law.step(rho, omega, self.rho_d, self.rate.dot, self.dt_s)
            commands = self.airframe.commands(self.thrust_n, torque)
            commands[~self.flying] = 0.0
            self.world.commands[:] = commands
        self.tick += 1


class SetpointRate:
    """ρ̇_d for the attitude law of N rows, from setpoints that change at their sender's
    rate. An offboard setpoint arrives at 100 Hz while the loop runs at 250 Hz: differencing
    per attitude period would give one spike and two zeros per update, so a row's rate is
    the change between its updates over the time between them, held until the next one,
    and zero once the setpoint has stayed for longer than its last update interval."""

    def __init__(self, n: int) -> None:
        self.prev = np.zeros((n, 3))  # the setpoint at its last change
        self.dot = np.zeros((n, 3))  # the rate held
        self.since_s = np.zeros(n)  # time since the last change
        self.interval_s = np.zeros(n)  # the time between the last two changes

    def restart(self, rows: NDArray[np.bool_], rho_d: Array, dt_s: float) -> None:
        """Rows that start flying: their setpoint now, no rate."""
        self.prev[rows], self.dot[rows] = rho_d[rows], 0.0
        self.since_s[rows], self.interval_s[rows] = 0.0, dt_s

    def update(self, rows: NDArray[np.bool_], rho_d: Array, dt_s: float) -> Array:
        """One attitude period ``dt_s`` on for ``rows`` with setpoints ``rho_d`` (N, 3);
        returns every row's rate (a copy)."""
        if rows.any():
            self.since_s[rows] += dt_s
            changed = rows & (rho_d != self.prev).any(axis=1)
            steady = rows & ~changed & (self.since_s > self.interval_s + 0.5 * dt_s)
            self.dot[steady] = 0.0
            if changed.any():
                since = self.since_s[changed]
                self.dot[changed] = (rho_d[changed] - self.prev[changed]) / since[:, None]
                self.interval_s[changed] = since
                self.prev[changed], self.since_s[changed] = rho_d[changed], 0.0
        return self.dot.copy()


class _Row:
    """A vehicle's row of one of its world's arrays, as a view (writes go through): shape
    (1, …) like the batched control code takes, or ``flat``, the row alone."""

    def __init__(self, name: str, flat: bool = False) -> None:
        self.name, self.flat = name, flat

    @overload
    def __get__(self, vehicle: None, owner: type | None = None) -> _Row: ...

    @overload
    def __get__(self, vehicle: MockVehicle, owner: type | None = None) -> Array: ...

    def __get__(self, vehicle: MockVehicle | None, owner: type | None = None) -> Array | _Row:
        if vehicle is None:  # looked up on the class (help(), introspection)
            return self
        rows: Array = getattr(vehicle.world, self.name)
        out: Array = rows[vehicle.index] if self.flat else rows[vehicle.index : vehicle.index + 1]
        return out

    def __set__(self, vehicle: MockVehicle, value: Array) -> None:
        self.__get__(vehicle)[...] = value


class MockVehicle:
    """The firmware of one vehicle: ``index`` of ``inner``'s world, or given an attitude law,
    a vehicle alone in a world of its own."""

    def __init__(
        self,
        params: VehicleParams,
        inner: RowAttitudeLaw | InnerLoops,
        config: MockVehicleConfig,
        tilt_max_rad: float = float(np.pi / 4),
        index: int = 0,
    ) -> None:
        self.params = params
        self.config = config
        if not isinstance(inner, InnerLoops):
            inner = InnerLoops(inner, config.world(params, 1), config)
        self.inner = inner
        self.world = inner.world
        if self.world.h != 1.0 / config.physics_hz:
            raise ValueError("the world's physics rate is not this vehicle's")
        self.index = index
        self.h = self.world.h
        self.position_pid = PositionPid(PositionPidGains(speed_max_m_s=3.0), 1)
        self.limits = MappingLimits(tilt_max_rad=tilt_max_rad, thrust_max_n=params.thrust_max_n)
        self._started = False  # flown since the last MOTORS_OFF (its setpoint rate runs on)

    # --- this vehicle's row of the world (views: writes go through) ------------------

    x = _Row("x")  # the true state, (1, 12)
    thrust_n = _Row("thrust_n")  # what the plant got in the last tick, (1,)
    motor_efficiency = _Row("motor_efficiency", flat=True)  # (4,)
    force_dist_n = _Row("force_dist_n")  # (1, 3)
    torque_dist_n_m = _Row("torque_dist_n_m")  # (1, 3)
    mass_delta_kg = _Row("mass_delta_kg")  # (1,)
    accel = _Row("accel", flat=True)  # the true mean acceleration over the last tick, (3,)

    @property
    def on_ground(self) -> bool:
        return bool(self.x[0, 2] <= 0.0)

    def _outer(self, g: Guidance, est_pos: Array, est_vel: Array) -> tuple[Array, Array]:
        """Attitude and thrust setpoints ``(rho_d (1, 3), thrust_n (1,))`` for guidance ``g``."""
        p = self.params
        if g.kind is GuidanceKind.ATTITUDE and g.attitude_rho is not None:
            return g.attitude_rho.reshape(1, 3), np.array([g.thrust_frac * p.thrust_max_n])
        if g.kind is GuidanceKind.DESCEND:
            return np.zeros((1, 3)), np.array([g.thrust_frac * p.thrust_max_n])
        target = est_pos.copy() if g.target_pos is None else g.target_pos.astype(np.float64).copy()
        vel_ff = np.zeros(3) if g.target_vel is None else g.target_vel.astype(np.float64)
        if g.kind is GuidanceKind.TAKEOFF:
            # Climb at the takeoff speed, slowing in the last metre (as PX4's takeoff
            # ramp does) so the hold starts without overshoot.
            remaining = target[2] - est_pos[2]
            vel_ff = np.array([0.0, 0.0, float(np.clip(remaining, 0.0, g.climb_speed_m_s))])
            target[2] = est_pos[2] + min(remaining, 0.5)
        elif g.kind is GuidanceKind.LAND:
            target[2] = est_pos[2] - 0.5 * abs(g.climb_speed_m_s)
            vel_ff = np.array([0.0, 0.0, g.climb_speed_m_s])
        accel = self.position_pid.step(
            est_pos.reshape(1, 3),
            est_vel.reshape(1, 3),
            target.reshape(1, 3),
            vel_ff.reshape(1, 3),
            np.zeros((1, 3)),
            1.0 / self.config.attitude_hz,
        )
        return attitude_thrust_from_accel(
            accel, np.zeros(1), p.mass_kg, p.gravity_m_s2, self.limits
        )

    def command(self, g: Guidance, est_pos: Array, est_vel: Array) -> None:
        """This vehicle's setpoint for the inner loops under guidance ``g``, on the ticks
        that start an attitude period; ``est_*`` is the autopilot's position estimate
        (from vision), used only by the AUTO-mode position loop."""
        if not self.inner.due:
            return
        if g.kind is GuidanceKind.MOTORS_OFF:
            self._started = False
            self.inner.off(self.index)
            return
        rho_d, thrust = self._outer(g, est_pos, est_vel)
        self.inner.fly(self.index, rho_d, thrust, restart=not self._started)
        self._started = True

    def step(self, g: Guidance, est_pos: Array, est_vel: Array) -> None:
        """:meth:`command`, the inner loops, then one tick of a world that holds only this
        vehicle."""
        if self.world.n != 1:
            raise RuntimeError("step() flies a world of one; a Physics ticks a world of several")
        self.command(g, est_pos, est_vel)
        self.inner.run()
        self.world.step()

    @property
    def pos(self) -> Array:
        return self.x[0, POS].copy()

    @property
    def vel(self) -> Array:
        return self.x[0, VEL].copy()
