"""The mock autopilot's vehicle: the plant of docs/equations.md §2 with PX4-style inner
loops (pure).

One :class:`MockVehicle` integrates :func:`flightapp.model.dynamics.rk4_step` (the very plant
of the offline simulator) at ``physics_hz``, runs an inner attitude loop at
``attitude_hz`` (the rotational FNTSMC + FTDO of docs/equations.md §6, or a PX4-style
attitude/rate PID), and for the AUTO modes a PX4-style position/velocity PID on the
autopilot's own position estimate. Motor lag (first order), thrust and torque saturation and a floor
with ground contact sit between the commands and the plant.

It has no clock and no I/O: the caller steps it and passes what
:meth:`mock_px4.autopilot.FlightLogic.guidance` says to fly.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from flightapp.config import Scenario, ftdo_params, smc_gains
from flightapp.control.fntsmc import SmcExponents
from flightapp.control.ftdo import FixedTimeObserver
from flightapp.control.loops import AttitudeLaw, AttitudeSmcLoop, ConstantGains, PidAttitudeLoop
from flightapp.control.mapping import MappingLimits, attitude_thrust_from_accel
from flightapp.control.pid import AttitudePid, AttitudePidGains, PositionPid, PositionPidGains
from flightapp.model.dynamics import OMEGA, POS, RHO, VEL, PlantInputs, VehicleParams, rk4_step
from mock_px4.autopilot import Guidance, GuidanceKind

Array = NDArray[np.float64]


@dataclass(frozen=True)
class MockVehicleConfig:
    physics_hz: int = 500
    attitude_hz: int = 250
    attitude_law: Literal["fntsmc", "pid"] = "fntsmc"
    motor_time_constant_s: float = 0.02
    ground_friction: float = 0.9  # fraction of horizontal velocity lost per tick on the floor
    arm_length_m: float = 0.15  # quad-X, centre to motor
    yaw_moment_per_thrust_m: float = 0.016  # rotor drag torque / thrust

    def __post_init__(self) -> None:
        if self.physics_hz % self.attitude_hz != 0:
            raise ValueError("physics_hz must be a multiple of attitude_hz")
        if self.motor_time_constant_s < 0:
            raise ValueError("motor_time_constant_s must be >= 0")


def attitude_law(scenario: Scenario, kind: str) -> AttitudeLaw:
    """The inner attitude loop of the mock, from a scenario's gains (one drone)."""
    c, v = scenario.spec.control, scenario.vehicle
    if kind == "pid":
        a = c.pid.attitude
        gains = AttitudePidGains(att_p=a.att_p, rate_p=a.rate_p, rate_i=a.rate_i, rate_d=a.rate_d)
        return PidAttitudeLoop(AttitudePid(gains, 1), v.inertia, v.torque_max)
    return AttitudeSmcLoop(
        gains=ConstantGains(smc_gains(c.attitude)),
        exponents=SmcExponents(),
        observer=FixedTimeObserver(ftdo_params(c.attitude_ftdo), 1),
        inertia=v.inertia,
        drag_rot=v.drag_rot_n_m_s,
        torque_max=v.torque_max,
    )


def quad_x_mix(arm_length_m: float, yaw_moment_per_thrust_m: float) -> Array:
    """``[T, τx, τy, τz] = M f`` for PX4's quad-X motors 1..4 (front-right, rear-left,
    front-left, rear-right; 1 and 2 spin counter-clockwise), body FLU."""
    a = arm_length_m / np.sqrt(2.0)
    k = yaw_moment_per_thrust_m
    xy = np.array([[a, -a], [-a, a], [a, a], [-a, -a]])  # motor positions (x fwd, y left)
    spin = np.array([-1.0, -1.0, 1.0, 1.0])  # CCW props push the body clockwise (−z)
    return np.vstack([np.ones(4), xy[:, 1], -xy[:, 0], k * spin])


def with_motor_efficiency(
    mix: Array, efficiency: Array, thrust_n: Array, torque_n_m: Array
) -> tuple[Array, Array]:
    """What the airframe delivers when motor i gives ``efficiency[i]`` of its command."""
    wrench = np.concatenate([thrust_n, torque_n_m[0]])
    motors = np.linalg.solve(mix, wrench) * efficiency
    out = mix @ motors
    return out[:1], out[1:].reshape(1, 3)


class MockVehicle:
    """One simulated quadrotor stepped at ``physics_hz``."""

    def __init__(
        self,
        params: VehicleParams,
        attitude: AttitudeLaw,
        config: MockVehicleConfig,
        tilt_max_rad: float = float(np.pi / 4),
    ) -> None:
        self.params = params
        self.attitude = attitude
        self.config = config
        self.h = 1.0 / config.physics_hz
        self.ticks_per_attitude = config.physics_hz // config.attitude_hz
        self.position_pid = PositionPid(PositionPidGains(speed_max_m_s=3.0), 1)
        self.limits = MappingLimits(tilt_max_rad=tilt_max_rad, thrust_max_n=params.thrust_max_n)
        self.x = np.zeros((1, 12))
        self.thrust_n = np.zeros(1)  # after motor lag
        self.torque_n_m = np.zeros((1, 3))
        self.force_dist_n = np.zeros((1, 3))
        self.torque_dist_n_m = np.zeros((1, 3))
        self.mass_delta_kg = np.zeros(1)
        self.motor_efficiency = np.ones(4)  # < 1: a weak or failed motor (fault injection)
        self.mix = quad_x_mix(config.arm_length_m, config.yaw_moment_per_thrust_m)
        self._tick = 0
        self._cmd_thrust = np.zeros(1)
        self._cmd_torque = np.zeros((1, 3))
        self._rho_d_prev: Array | None = None
        self._rho_d_dot = np.zeros((1, 3))
        self._since_change_s = 0.0
        self._update_interval_s = 0.0
        self.attitude.reset(self.x[:, RHO], self.x[:, OMEGA], np.zeros((1, 3)))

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

    def step(self, g: Guidance, est_pos: Array, est_vel: Array) -> None:
        """Advance one physics tick under guidance ``g``; ``est_*`` is the autopilot's
        position estimate (from vision), used only by the AUTO-mode position loop."""
        if self._tick % self.ticks_per_attitude == 0:
            dt_att = 1.0 / self.config.attitude_hz
            if g.kind is GuidanceKind.MOTORS_OFF:
                self._cmd_thrust, self._cmd_torque = np.zeros(1), np.zeros((1, 3))
                self._rho_d_prev = None
            else:
                rho_d, thrust = self._outer(g, est_pos, est_vel)
                if self._rho_d_prev is None:
                    self.attitude.reset(self.x[:, RHO], self.x[:, OMEGA], rho_d)
                    self._rho_d_prev = rho_d
                    self._rho_d_dot = np.zeros_like(rho_d)
                    self._since_change_s, self._update_interval_s = 0.0, dt_att
                    rho_d_dot = self._rho_d_dot
                else:
                    rho_d_dot = self._setpoint_rate(rho_d, dt_att)
                self._cmd_torque = self.attitude.step(
                    self.x[:, RHO], self.x[:, OMEGA], rho_d, rho_d_dot, dt_att
                )
                self._cmd_thrust = thrust
        self._tick += 1
        self._integrate()

    def _setpoint_rate(self, rho_d: Array, dt_att: float) -> Array:
        """ρ̇_d for the attitude law. An offboard setpoint arrives at 100 Hz while the loop
        runs at 250 Hz: differencing per tick would give one spike and two zeros per
        update, so the rate is the change between updates over the time between them,
        held until the next one."""
        assert self._rho_d_prev is not None
        self._since_change_s += dt_att
        if np.array_equal(rho_d, self._rho_d_prev):
            # Unchanged for longer than the last update interval: the setpoint is steady.
            if self._since_change_s > self._update_interval_s + 0.5 * dt_att:
                self._rho_d_dot = np.zeros_like(rho_d)
            return self._rho_d_dot
        self._rho_d_dot = (rho_d - self._rho_d_prev) / self._since_change_s
        self._update_interval_s = self._since_change_s
        self._rho_d_prev, self._since_change_s = rho_d, 0.0
        return self._rho_d_dot

    def _integrate(self) -> None:
        p, h, tau = self.params, self.h, self.config.motor_time_constant_s
        target_thrust, target_torque = self._cmd_thrust, self._cmd_torque
        if np.any(self.motor_efficiency != 1.0):
            target_thrust, target_torque = with_motor_efficiency(
                self.mix, self.motor_efficiency, target_thrust, target_torque
            )
        if tau == 0.0:
            self.thrust_n, self.torque_n_m = target_thrust, target_torque
        else:
            alpha = min(1.0, h / tau)
            self.thrust_n = self.thrust_n + alpha * (target_thrust - self.thrust_n)
            self.torque_n_m = self.torque_n_m + alpha * (target_torque - self.torque_n_m)
        thrust = np.clip(self.thrust_n, 0.0, p.thrust_max_n)
        torque = np.clip(self.torque_n_m, -p.torque_max, p.torque_max)
        inputs = PlantInputs(
            thrust, torque, self.force_dist_n, self.torque_dist_n_m, self.mass_delta_kg
        )
        self.x = rk4_step(p, self.x, inputs, h)
        self._ground_contact()

    def _ground_contact(self) -> None:
        """The floor at z = 0 pushes back: no sinking, friction, and a drone pressed onto
        it sits level and still."""
        if self.x[0, 2] > 0.0:
            return
        self.x[0, 2] = 0.0
        if self.x[0, 5] < 0.0:
            self.x[0, 5] = 0.0
        weight = (self.params.mass_kg + self.mass_delta_kg[0]) * self.params.gravity_m_s2
        if self.thrust_n[0] < weight:
            self.x[0, VEL] *= 1.0 - self.config.ground_friction
            self.x[0, 5] = 0.0
            self.x[0, RHO.start : RHO.start + 2] = 0.0
            self.x[0, OMEGA] = 0.0

    @property
    def pos(self) -> Array:
        return self.x[0, POS].copy()

    @property
    def vel(self) -> Array:
        return self.x[0, VEL].copy()
