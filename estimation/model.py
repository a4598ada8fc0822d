"""State layout and discrete motion model of the mocap + IMU filter.

State ``x`` (11,)::

    0:3   position_m            world ENU
    3:6   velocity_m_s          world ENU
    6:9   accel_bias_m_s2       body FLU: the accelerometer reads f + b_a
    9     yaw_rad               Euler ZYX ψ, kept continuous (never wrapped)
    10    gyro_bias_z_rad_s     bias of the body-z gyro

Over one IMU interval of length ``dt`` the filter holds the interval's *step inputs*: the
trapezoid means of the two bounding samples' rotation ``R̄``, world specific force ``R f``,
Euler yaw rate ``r`` and yaw-rate gain ``c`` (see :func:`sample_terms`), with gravity added::

    a  = mean(R f) + g_vec                      (measured acceleration, bias not removed)
    p' = p + dt v + dt²/2 (a − R̄ b_a)
    v' = v + dt (a − R̄ b_a)
    ψ' = ψ + dt (r − c b_g)      r = (R₂₁ ω_y + R₂₂ ω_z)/(1 − R₂₀²),  c = R₂₂/(1 − R₂₀²)

which is linear in ``x``: ``x' = F x + u`` with ``F`` unit upper block triangular. The yaw pair
never couples to the translational block (``F``, ``Q`` and the mocap ``H``, ``R`` are block
diagonal), so it is exactly a separate 2-state yaw/gyro-bias filter that shares the
translational filter's clock, history and latency handling.

Process noise is the continuous white-noise model: accelerometer noise density ``σ_a``
(world, isotropic, so ``R̄`` drops out) drives velocity, giving the familiar
``σ_a² [[dt³/3, dt²/2], [dt²/2, dt]]`` position/velocity blocks
(``filterpy.common.Q_continuous_white_noise``); the biases random-walk with densities
``σ_ba``, ``σ_bg``; gyro noise density drives ψ (small-tilt: its ``1/cos θ`` gain is left
out). Couplings of the bias walks into p, v, ψ are O(σ_b² dt²) and are left out.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

POS = slice(0, 3)
VEL = slice(3, 6)
ACC_BIAS = slice(6, 9)
YAW = 9
GYRO_BIAS = 10
STATE_SIZE = 11

# Mocap measurement: position (world) and yaw, in this order, so a position-only update is
# the leading 3×3 block of every measurement-space matrix.
MEAS_ROWS = np.array([0, 1, 2, YAW])
MEAS_SIZE = 4
POSITION_DOF = 3

# Step inputs (14,): R̄ row-major, mean world acceleration a, yaw rate r, yaw-rate gain c.
IN_ROT = slice(0, 9)
IN_ACC = slice(9, 12)
IN_YAW_RATE = 12
IN_YAW_GAIN = 13
INPUT_SIZE = 14

_EYE = np.eye(STATE_SIZE)
_EYE.setflags(write=False)


def sample_terms(
    r_world_body: Array, accel_body_m_s2: Array, gyro_body_rad_s: Array
) -> Array | None:
    """One sample's share of the step inputs: ``[R (9), R f (3), r, c]`` (gravity not added),
    or ``None`` if any input is not finite or the pitch is ±90° (``1 − R₂₀² = 0``)."""
    terms = sample_terms_floats(
        r_world_body.ravel().tolist(), accel_body_m_s2.tolist(), gyro_body_rad_s.tolist()
    )
    return None if terms is None else np.array(terms)


def sample_terms_floats(
    r_world_body: Sequence[float],
    accel_body_m_s2: Sequence[float],
    gyro_body_rad_s: Sequence[float],
) -> list[float] | None:
    """:func:`sample_terms` of a sample given as plain floats (``R`` row-major, 9 numbers):
    on 3-vectors they are cheaper than numpy calls (this runs per IMU sample)."""
    r = list(r_world_body)
    r0, r1, r2, r3, r4, r5, r6, r7, r8 = r
    fx, fy, fz = accel_body_m_s2
    wx, wy, wz = gyro_body_rad_s
    cos2_pitch = 1.0 - r6 * r6
    if not (math.isfinite(sum(r) + fx + fy + fz + wx + wy + wz) and cos2_pitch > 0.0):
        return None
    r += (
        r0 * fx + r1 * fy + r2 * fz,
        r3 * fx + r4 * fy + r5 * fz,
        r6 * fx + r7 * fy + r8 * fz,
        (r7 * wy + r8 * wz) / cos2_pitch,
        r8 / cos2_pitch,
    )
    return r


def gravity_terms(gravity_m_s2: float) -> Array:
    """What to add to the mean of two samples' terms: ``g_vec = (0, 0, −g)`` on ``a``."""
    out = np.zeros(INPUT_SIZE)
    out[IN_ACC.stop - 1] = -gravity_m_s2
    return out


def process_noise_basis(
    accel_noise: float, accel_bias_walk: float, gyro_noise: float, gyro_bias_walk: float
) -> Array:
    """(3, 121): ``Q(dt) = ([dt³/3, dt²/2, dt] @ basis).reshape(11, 11)`` (densities per √Hz)."""
    basis = np.zeros((3, STATE_SIZE, STATE_SIZE))
    qa = accel_noise**2
    for i in range(3):
        p, v, b = POS.start + i, VEL.start + i, ACC_BIAS.start + i
        basis[0, p, p] = qa
        basis[1, p, v] = basis[1, v, p] = qa
        basis[2, v, v] = qa
        basis[2, b, b] = accel_bias_walk**2
    basis[2, YAW, YAW] = gyro_noise**2
    basis[2, GYRO_BIAS, GYRO_BIAS] = gyro_bias_walk**2
    return basis.reshape(3, STATE_SIZE * STATE_SIZE)


def discretise(
    dt_s: float, inputs: Array | Sequence[float], q_basis: Array
) -> tuple[Array, Array, Array]:
    """``(F, u, Q)`` of one step of ``dt_s`` with the step inputs ``inputs`` (14: an array or
    plain floats). The matrices are built from the inputs' floats in a few array calls,
    where slicing the inputs' array took a dozen (8.2 → 6.5 µs a call here)."""
    values = inputs.tolist() if isinstance(inputs, np.ndarray) else inputs
    h = 0.5 * dt_s * dt_s
    return _assemble(dt_s, [h * v for v in values], [dt_s * v for v in values], q_basis)


def span_sums(
    intervals: Sequence[tuple[float, Sequence[float]]],
) -> tuple[float, list[float], list[float]]:
    """Several IMU intervals ``(dt_k, inputs_k)``, in time order, as the sums one step over
    them needs: ``(T, Σ w_k in_k, Σ dt_k in_k)`` with ``T = Σ dt_k`` and
    ``w_k = dt_k²/2 + dt_k (T − t_k)``, ``t_k`` the end of interval ``k`` counted from the
    start (how long its acceleration still moves the position).

    The model is linear with inputs held constant over each interval, so the product of the
    intervals' ``F`` is ``I + N`` with ``N``'s blocks ``T`` (p ← v), ``−Σ w_k R̄_k`` (p ← b_a),
    ``−Σ dt_k R̄_k`` (v ← b_a) and ``−Σ dt_k c_k`` (ψ ← b_g), and their composed ``u`` is
    ``(Σ w_k a_k, Σ dt_k a_k, Σ dt_k r_k)``: :func:`discretise_span` of these sums is the
    intervals' composition, exactly (to rounding)."""
    total = 0.0
    for dt, _ in intervals:
        total += dt
    h_sums = [0.0] * INPUT_SIZE
    d_sums = [0.0] * INPUT_SIZE
    end = 0.0
    for dt, values in intervals:
        end += dt
        w = 0.5 * dt * dt + dt * (total - end)
        for i, v in enumerate(values):
            h_sums[i] += w * v
            d_sums[i] += dt * v
    return total, h_sums, d_sums


def discretise_span(
    dt_s: float, h_sums: Sequence[float], d_sums: Sequence[float], q_basis: Array
) -> tuple[Array, Array, Array]:
    """``(F, u, Q)`` of one step of ``dt_s`` over several IMU intervals (see
    :func:`span_sums`). ``Q`` is the continuous white-noise model's over ``dt_s``, which is
    the intervals' composition for the position and velocity blocks (the noise model is
    time-invariant); what differs are the bias walks' couplings into p, v and ψ, which the
    model leaves out anyway."""
    return _assemble(dt_s, h_sums, d_sums, q_basis)


def _assemble(
    dt_s: float, hv: Sequence[float], dv: Sequence[float], q_basis: Array
) -> tuple[Array, Array, Array]:
    """``(F, u, Q)`` from the inputs weighted for the position rows (``hv``) and for the
    velocity and yaw rows (``dv``)."""
    h0, h1, h2, h3, h4, h5, h6, h7, h8, hx, hy, hz, _, _ = hv
    d0, d1, d2, d3, d4, d5, d6, d7, d8, dx, dy, dz, d_rate, d_gain = dv
    f = _EYE.copy()
    f[0, 3] = f[1, 4] = f[2, 5] = dt_s
    # −Σ w R̄ and −Σ dt R̄: the position and velocity rows' coupling to the accel bias
    f[POS.start : VEL.stop, ACC_BIAS] = np.array([
        -h0, -h1, -h2, -h3, -h4, -h5, -h6, -h7, -h8,
        -d0, -d1, -d2, -d3, -d4, -d5, -d6, -d7, -d8,
    ]).reshape(6, 3)  # fmt: skip
    f[YAW, GYRO_BIAS] = -d_gain
    u = np.array([hx, hy, hz, dx, dy, dz, 0.0, 0.0, 0.0, d_rate, 0.0])
    h = 0.5 * dt_s * dt_s
    q = np.dot((dt_s * h * (2.0 / 3.0), h, dt_s), q_basis).reshape(STATE_SIZE, STATE_SIZE)
    return f, u, q


def transition_inverse(phi: Array) -> Array:
    """Inverse of a product of transition matrices ``F`` (or of one).

    Every such product is ``I + N`` with ``N`` strictly upper block triangular over the chains
    (p ← v ← b_a) and (ψ ← b_g), so ``N³ = 0`` and ``(I + N)⁻¹ = I − N + N²`` exactly; two
    small products instead of a general inverse on the update path.
    """
    n = phi - _EYE
    out: Array = _EYE - n + n @ n
    return out


def initial_state(position_m: Array, yaw_rad: float) -> Array:
    """At rest, unbiased, at the given position and yaw."""
    x = np.zeros(STATE_SIZE)
    x[POS] = position_m
    x[YAW] = yaw_rad
    return x


def wrap_angle(a: float) -> float:
    """Wrap to [−π, π)."""
    return (a + np.pi) % (2.0 * np.pi) - np.pi


__all__ = [
    "ACC_BIAS",
    "GYRO_BIAS",
    "INPUT_SIZE",
    "MEAS_ROWS",
    "MEAS_SIZE",
    "POS",
    "POSITION_DOF",
    "STATE_SIZE",
    "VEL",
    "YAW",
    "discretise",
    "discretise_span",
    "gravity_terms",
    "initial_state",
    "process_noise_basis",
    "sample_terms",
    "sample_terms_floats",
    "span_sums",
    "transition_inverse",
    "wrap_angle",
]
