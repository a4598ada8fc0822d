"""Virtual acceleration → attitude and thrust, paper eq. (6) (docs/equations.md §8)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


@dataclass(frozen=True)
class MappingLimits:
    """Limits applied by the mapping: tilt (each of φ_d, θ_d), thrust, and the smallest
    vertical specific force ``u_z + g`` allowed (keeps θ_d finite and thrust upward)."""

    tilt_max_rad: float = float(np.pi / 3.0)
    thrust_max_n: float = 20.0
    min_vertical_accel_m_s2: float = 0.5


def attitude_thrust_from_accel(
    u: Array, yaw_rad: Array, mass_kg: float, gravity_m_s2: float, limits: MappingLimits
) -> tuple[Array, Array]:
    """Eq. (6): ``u_f = m‖u + g‖``, ``φ_d = asin(m(u_x sψ − u_y cψ)/u_f)``,
    ``θ_d = atan((u_x cψ + u_y sψ)/(u_z + g))``.

    Returns ``(rho_d, thrust_n)`` with ``rho_d = [φ_d, θ_d, ψ]`` (N, 3) clipped to the tilt
    limit and ``thrust_n`` (N,) clipped to ``[0, T_max]``. ``yaw_rad`` is the yaw setpoint.
    """
    ux, uy = u[:, 0], u[:, 1]
    uz_g = np.maximum(u[:, 2] + gravity_m_s2, limits.min_vertical_accel_m_s2)
    cpsi, spsi = np.cos(yaw_rad), np.sin(yaw_rad)
    thrust = mass_kg * np.sqrt(ux * ux + uy * uy + uz_g * uz_g)  # x**2 is numpy's x * x
    tilt = limits.tilt_max_rad
    rho_d = np.empty((u.shape[0], 3))
    # |m (u_x sψ − u_y cψ)| ≤ u_f in exact arithmetic; clip the rounding so arcsin stays real.
    sin_phi = mass_kg * (ux * spsi - uy * cpsi) / thrust
    rho_d[:, 0] = np.arcsin(np.minimum(np.maximum(sin_phi, -1.0), 1.0))
    rho_d[:, 1] = np.arctan((ux * cpsi + uy * spsi) / uz_g)
    np.minimum(np.maximum(rho_d[:, :2], -tilt, out=rho_d[:, :2]), tilt, out=rho_d[:, :2])
    rho_d[:, 2] = yaw_rad
    return rho_d, np.minimum(thrust, limits.thrust_max_n)
