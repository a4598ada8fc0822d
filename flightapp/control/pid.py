"""PX4-style cascaded PID, the comparison baseline of the paper's experiments.

Structure follows PX4's multicopter controllers: position P → velocity PID (output an
acceleration setpoint, with trajectory feed-forward) → the same thrust/attitude mapping
as the sliding-mode loop → attitude P → body-rate PID. Default position/velocity gains are
PX4's ``MPC_*`` defaults; attitude/rate gains are PX4's structure with values for this
plant (PX4's rate gains are normalised to its mixer, ours are angular accelerations).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from flightapp.model.dynamics import EulerTrig, body_rates, cross
from flightapp.model.frames import wrap_angle

Array = NDArray[np.float64]


@dataclass(frozen=True)
class PositionPidGains:
    """Horizontal/vertical gains (PX4 ``MPC_XY_P``, ``MPC_Z_P``, ``MPC_*_VEL_{P,I,D}_ACC``)."""

    pos_p: tuple[float, float, float] = (0.95, 0.95, 1.0)
    vel_p: tuple[float, float, float] = (1.8, 1.8, 4.0)
    vel_i: tuple[float, float, float] = (0.4, 0.4, 2.0)
    vel_d: tuple[float, float, float] = (0.2, 0.2, 0.0)
    speed_max_m_s: float = 3.0
    integrator_max_m_s2: float = 3.0


@dataclass(frozen=True)
class AttitudePidGains:
    """Attitude P (PX4 ``MC_*_P``) and body-rate PID on angular acceleration."""

    att_p: tuple[float, float, float] = (6.5, 6.5, 2.8)
    rate_p: tuple[float, float, float] = (20.0, 20.0, 10.0)
    rate_i: tuple[float, float, float] = (5.0, 5.0, 2.0)
    rate_d: tuple[float, float, float] = (0.2, 0.2, 0.0)
    rate_max_rad_s: float = 4.0
    integrator_max_rad_s2: float = 20.0


class PositionPid:
    """Velocity PID with position P outer loop, for N drones."""

    def __init__(self, gains: PositionPidGains, n_drones: int) -> None:
        self.gains = gains
        self.integral: Array = np.zeros((n_drones, 3))
        self.prev_err: Array | None = None

    def step(
        self, pos: Array, vel: Array, pos_ref: Array, vel_ref: Array, acc_ref: Array, dt_s: float
    ) -> Array:
        """Acceleration setpoint (N, 3) = feed-forward + PID on the velocity error."""
        g = self.gains
        vel_sp = vel_ref + np.asarray(g.pos_p) * (pos_ref - pos)
        speed = np.linalg.norm(vel_sp, axis=1, keepdims=True)
        vel_sp = vel_sp * np.minimum(1.0, g.speed_max_m_s / np.maximum(speed, 1e-9))
        err = vel_sp - vel
        self.integral = np.clip(
            self.integral + np.asarray(g.vel_i) * err * dt_s,
            -g.integrator_max_m_s2,
            g.integrator_max_m_s2,
        )
        err_dot = np.zeros_like(err) if self.prev_err is None else (err - self.prev_err) / dt_s
        self.prev_err = err.copy()
        # D acts on the velocity-error rate. PX4 differentiates the measured velocity
        # instead, which with acceleration feed-forward removes k_d of the commanded
        # acceleration and leaves a steady lag on curved paths; we give the baseline the
        # better form.
        acc: Array = (
            acc_ref + np.asarray(g.vel_p) * err + self.integral + np.asarray(g.vel_d) * err_dot
        )
        return acc


class AttitudePid:
    """Attitude P → body-rate PID → torque ``τ = J α + ω × Jω``, for N drones."""

    def __init__(self, gains: AttitudePidGains, n_drones: int) -> None:
        self.gains = gains
        self.integral: Array = np.zeros((n_drones, 3))
        self.prev_omega: Array | None = None

    def step(
        self,
        rho: Array,
        omega: Array,
        rho_d: Array,
        rho_d_dot: Array,
        inertia: Array,
        dt_s: float,
    ) -> Array:
        """Torque (N, 3). ``rho_d_dot`` is fed forward into the rate setpoint."""
        g = self.gains
        euler_rate_sp = np.asarray(g.att_p) * wrap_angle(rho_d - rho) + rho_d_dot
        rate_sp = np.clip(
            body_rates(EulerTrig.of(rho), euler_rate_sp), -g.rate_max_rad_s, g.rate_max_rad_s
        )
        err = rate_sp - omega
        self.integral = np.clip(
            self.integral + np.asarray(g.rate_i) * err * dt_s,
            -g.integrator_max_rad_s2,
            g.integrator_max_rad_s2,
        )
        omega_dot = (
            np.zeros_like(omega) if self.prev_omega is None else (omega - self.prev_omega) / dt_s
        )
        self.prev_omega = omega.copy()
        alpha = np.asarray(g.rate_p) * err + self.integral - np.asarray(g.rate_d) * omega_dot
        torque: Array = inertia * alpha + cross(omega, inertia * omega)
        return torque
