"""Quadrotor plant of paper eq. (1) (docs/equations.md §2), vectorised over N drones.

World frame z up (ENU-like), gravity ``[0, 0, g]``, Euler ZYX ``ρ = [φ, θ, ψ]``.
The state of the formation is one array of shape (N, 12):
``[pos_m (3), vel_m_s (3), rho_rad (3), omega_rad_s (3)]``.
Effects (drag, disturbance, mass change) enter as terms of one derivative; the
integrator is classical RK4 with inputs held over the step.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

POS = slice(0, 3)
VEL = slice(3, 6)
RHO = slice(6, 9)
OMEGA = slice(9, 12)
STATE_SIZE = 12


@dataclass(frozen=True)
class VehicleParams:
    """Physical parameters of one airframe (every drone of a formation shares them)."""

    mass_kg: float = 0.8
    inertia_kg_m2: tuple[float, float, float] = (4.212e-3, 4.212e-3, 8.255e-3)
    drag_trans_n_s_m: float = 1e-3  # k_t
    drag_rot_n_m_s: float = 1e-3  # k_r
    gravity_m_s2: float = 9.8
    thrust_max_n: float = 20.0
    torque_max_n_m: tuple[float, float, float] = (0.5, 0.5, 0.1)
    motor_time_constant_s: float = 0.0  # first-order motor lag; the mock applies it
    # The quad-X airframe of :mod:`flightapp.model.airframe` (the mock's motor model).
    arm_length_m: float = 0.15  # centre to motor
    yaw_moment_per_thrust_m: float = 0.016  # rotor drag torque over rotor thrust
    thrust_curve: float = 0.0  # PX4 THR_MDL_FAC: rotor thrust / max = (1 - k) u + k u²

    @property
    def inertia(self) -> Array:
        return np.asarray(self.inertia_kg_m2, dtype=np.float64)

    @property
    def torque_max(self) -> Array:
        return np.asarray(self.torque_max_n_m, dtype=np.float64)

    @property
    def hover_thrust_n(self) -> float:
        return self.mass_kg * self.gravity_m_s2


@dataclass
class PlantInputs:
    """Everything held constant over one integration step, per drone.

    ``thrust_n`` (N,), ``torque_n_m`` (N, 3), ``force_dist_n`` (N, 3) = δ_η,
    ``torque_dist_n_m`` (N, 3) = δ_ρ, ``mass_delta_kg`` (N,) = Δm.
    """

    thrust_n: Array
    torque_n_m: Array
    force_dist_n: Array
    torque_dist_n_m: Array
    mass_delta_kg: Array


def thrust_direction(rho: Array) -> Array:
    """``A(ρ)``: the third column of ``R = Rz Ry Rx`` for every drone, shape (N, 3)."""
    cphi, sphi = np.cos(rho[:, 0]), np.sin(rho[:, 0])
    cth, sth = np.cos(rho[:, 1]), np.sin(rho[:, 1])
    cpsi, spsi = np.cos(rho[:, 2]), np.sin(rho[:, 2])
    out = np.empty_like(rho)
    out[:, 0] = cphi * cpsi * sth + sphi * spsi
    out[:, 1] = cphi * spsi * sth - sphi * cpsi
    out[:, 2] = cth * cphi
    return out


def euler_rate_matrix(rho: Array) -> Array:
    """``W(ρ)`` with ``ρ̇ = W ω``, shape (N, 3, 3). Singular at θ = ±π/2."""
    cphi, sphi = np.cos(rho[:, 0]), np.sin(rho[:, 0])
    cth, tth = np.cos(rho[:, 1]), np.tan(rho[:, 1])
    w = np.zeros((rho.shape[0], 3, 3))
    w[:, 0, 0] = 1.0
    w[:, 0, 1] = sphi * tth
    w[:, 0, 2] = cphi * tth
    w[:, 1, 1] = cphi
    w[:, 1, 2] = -sphi
    w[:, 2, 1] = sphi / cth
    w[:, 2, 2] = cphi / cth
    return w


def euler_rate_matrix_inv(rho: Array) -> Array:
    """``W(ρ)⁻¹`` in closed form, shape (N, 3, 3)."""
    cphi, sphi = np.cos(rho[:, 0]), np.sin(rho[:, 0])
    cth, sth = np.cos(rho[:, 1]), np.sin(rho[:, 1])
    w = np.zeros((rho.shape[0], 3, 3))
    w[:, 0, 0] = 1.0
    w[:, 0, 2] = -sth
    w[:, 1, 1] = cphi
    w[:, 1, 2] = sphi * cth
    w[:, 2, 1] = -sphi
    w[:, 2, 2] = cphi * cth
    return w


def euler_rate_matrix_dot(rho: Array, rho_dot: Array) -> Array:
    """``Ẇ(ρ, ρ̇)``, shape (N, 3, 3). Row 3 carries the ``/cθ²`` the paper drops
    (docs/equations.md §6)."""
    cphi, sphi = np.cos(rho[:, 0]), np.sin(rho[:, 0])
    cth, sth, tth = np.cos(rho[:, 1]), np.sin(rho[:, 1]), np.tan(rho[:, 1])
    dphi, dth = rho_dot[:, 0], rho_dot[:, 1]
    sec2 = 1.0 / cth**2
    w = np.zeros((rho.shape[0], 3, 3))
    w[:, 0, 1] = dphi * cphi * tth + dth * sphi * sec2
    w[:, 0, 2] = -dphi * sphi * tth + dth * cphi * sec2
    w[:, 1, 1] = -dphi * sphi
    w[:, 1, 2] = -dphi * cphi
    w[:, 2, 1] = (dphi * cphi * cth + dth * sphi * sth) * sec2
    w[:, 2, 2] = (-dphi * sphi * cth + dth * cphi * sth) * sec2
    return w


@dataclass(frozen=True)
class EulerTrig:
    """Sines and cosines of roll and pitch, computed once and shared by the Euler-rate
    maps below (the component-wise forms of ``W``, ``W⁻¹`` and ``Ẇ``)."""

    sphi: Array
    cphi: Array
    sth: Array
    cth: Array

    @staticmethod
    def of(rho: Array) -> EulerTrig:
        s, c = np.sin(rho[:, :2]), np.cos(rho[:, :2])
        return EulerTrig(s[:, 0], c[:, 0], s[:, 1], c[:, 1])


def euler_rates(tr: EulerTrig, omega: Array) -> Array:
    """``W(ρ) ω`` component-wise, shape (N, 3)."""
    a = tr.sphi * omega[:, 1] + tr.cphi * omega[:, 2]
    out = np.empty_like(omega)
    out[:, 0] = omega[:, 0] + (tr.sth / tr.cth) * a
    out[:, 1] = tr.cphi * omega[:, 1] - tr.sphi * omega[:, 2]
    out[:, 2] = a / tr.cth
    return out


def body_rates(tr: EulerTrig, rho_dot: Array) -> Array:
    """``W(ρ)⁻¹ ρ̇`` component-wise, shape (N, 3)."""
    out = np.empty_like(rho_dot)
    out[:, 0] = rho_dot[:, 0] - tr.sth * rho_dot[:, 2]
    out[:, 1] = tr.cphi * rho_dot[:, 1] + tr.sphi * tr.cth * rho_dot[:, 2]
    out[:, 2] = -tr.sphi * rho_dot[:, 1] + tr.cphi * tr.cth * rho_dot[:, 2]
    return out


def euler_rate_dot_times(tr: EulerTrig, rho_dot: Array, omega: Array) -> Array:
    """``Ẇ(ρ, ρ̇) ω`` component-wise (row 3 with the ``/cθ²`` of docs/equations.md §6),
    shape (N, 3)."""
    a = tr.sphi * omega[:, 1] + tr.cphi * omega[:, 2]
    b = tr.cphi * omega[:, 1] - tr.sphi * omega[:, 2]
    dphi, dth = rho_dot[:, 0], rho_dot[:, 1]
    out = np.empty_like(omega)
    out[:, 0] = dphi * (tr.sth / tr.cth) * b + dth * a / tr.cth**2
    out[:, 1] = -dphi * a
    out[:, 2] = dphi * b / tr.cth + dth * tr.sth * a / tr.cth**2
    return out


def cross(a: Array, b: Array) -> Array:
    """Row-wise cross product of two (N, 3) arrays (faster than ``np.cross`` for small N)."""
    out = np.empty_like(a)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


def matvec(m: Array, v: Array) -> Array:
    """Batched ``m @ v`` for (N, 3, 3) and (N, 3)."""
    out: Array = np.einsum("nij,nj->ni", m, v)
    return out


@functools.lru_cache(maxsize=8)
def _rigid_body_terms(inertia_kg_m2: tuple[float, float, float]) -> tuple[Array, Array]:
    """``(J_z − J_y, J_x − J_z, J_y − J_x)`` and ``(J_x, J_y, J_z)``: Euler's equations for a
    diagonal inertia, ``J ω̇ = τ − ω × (J ω)``, per component."""
    jx, jy, jz = inertia_kg_m2
    return np.array([jz - jy, jx - jz, jy - jx]), np.array([jx, jy, jz])


_NEXT, _AFTER_NEXT = [1, 2, 0], [2, 0, 1]  # (y, z, x) and (z, x, y): ω × (J ω) by rows


def derivative(params: VehicleParams, x: Array, inputs: PlantInputs) -> Array:
    """``ẋ`` of paper eq. (1) for the packed state ``x`` of shape (N, 12).

    Written out component-wise (one ``sin``/``cos`` call for all angles, no 3×3 matrices,
    the three rigid-body rows as one array expression) because it is the hot path of every
    simulation and of the mock's world, where for a handful of drones each numpy call costs
    more than its arithmetic; ``tests`` check it against the matrix forms
    :func:`thrust_direction` and :func:`euler_rate_matrix`.
    """
    vel, omega = x[:, VEL], x[:, OMEGA]
    sphi, sth, spsi = np.sin(x[:, RHO]).T
    cphi, cth, cpsi = np.cos(x[:, RHO]).T
    inv_mass = 1.0 / (params.mass_kg + inputs.mass_delta_kg)
    thrust = inputs.thrust_n
    dx = np.empty_like(x)
    rows = dx.T  # rows[k] is component k of every drone
    dx[:, POS] = vel
    force = (inputs.force_dist_n - params.drag_trans_n_s_m * vel).T
    rows[3] = (thrust * (cphi * cpsi * sth + sphi * spsi) + force[0]) * inv_mass
    rows[4] = (thrust * (cphi * spsi * sth - sphi * cpsi) + force[1]) * inv_mass
    rows[5] = (thrust * (cth * cphi) + force[2]) * inv_mass - params.gravity_m_s2
    wx, wy, wz = omega.T
    a = sphi * wy + cphi * wz
    rows[6] = wx + (sth / cth) * a
    rows[7] = cphi * wy - sphi * wz
    rows[8] = a / cth
    coupling, j = _rigid_body_terms(params.inertia_kg_m2)
    ext = inputs.torque_dist_n_m + inputs.torque_n_m - params.drag_rot_n_m_s * omega
    dx[:, OMEGA] = (ext - coupling * omega[:, _NEXT] * omega[:, _AFTER_NEXT]) / j
    return dx


def rk4_step(params: VehicleParams, x: Array, inputs: PlantInputs, dt_s: float) -> Array:
    """One classical Runge–Kutta 4 step of :func:`derivative` with inputs held."""
    k1 = derivative(params, x, inputs)
    k2 = derivative(params, x + 0.5 * dt_s * k1, inputs)
    k3 = derivative(params, x + 0.5 * dt_s * k2, inputs)
    k4 = derivative(params, x + dt_s * k3, inputs)
    return x + (dt_s / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def clamp(a: Array, lo: Array | float, hi: Array | float) -> Array:
    """``np.clip(a, lo, hi)`` (NaN stays NaN) as two ufunc calls: on the few numbers per
    call of a swarm's hot paths, ``np.clip``'s own argument handling costs several times
    its arithmetic."""
    out: Array = np.minimum(np.maximum(a, lo), hi)
    return out


def saturate_inputs(
    params: VehicleParams, thrust_n: Array, torque_n_m: Array
) -> tuple[Array, Array]:
    """Clip thrust to ``[0, T_max]`` and each torque axis to ``±τ_max``."""
    thrust = clamp(thrust_n, 0.0, params.thrust_max_n)
    tmax = params.torque_max
    return thrust, clamp(torque_n_m, -tmax, tmax)


def hover_state(positions_m: Array) -> Array:
    """Packed state at rest, level, at the given positions (N, 3)."""
    x = np.zeros((positions_m.shape[0], STATE_SIZE))
    x[:, POS] = positions_m
    return x
