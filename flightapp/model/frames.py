"""The one place that knows frames and quaternion order (docs/equations.md §1).

* Controller / plant / mocap world: ENU-like, z up (``x`` east, ``y`` north by the
  convention of this module); body FLU (forward, left, up). Attitude as Euler ZYX
  ``ρ = [φ, θ, ψ]`` with ``R = Rz(ψ) Ry(θ) Rx(φ)`` body → world.
* PX4 / MAVLink: world NED, body FRD, quaternions ``[w, x, y, z]``.

Convert only at the MAVLink boundary, with these functions; every one is round-trip tested.
"""

from __future__ import annotations

import math
from typing import overload

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

# World ENU → NED swaps x/y and flips z; body FLU → FRD flips y and z. Both are their
# own inverses.
ENU_TO_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
FLU_TO_FRD = np.diag([1.0, -1.0, -1.0])


def enu_to_ned(v: Array) -> Array:
    """A world vector (…, 3) from ENU to NED (and back: the map is an involution)."""
    out: Array = np.asarray(v, dtype=np.float64) @ ENU_TO_NED.T
    return out


ned_to_enu = enu_to_ned


def flu_to_frd(v: Array) -> Array:
    """A body vector (…, 3), e.g. angular rate or specific force, from FLU to FRD (and back)."""
    out: Array = np.asarray(v, dtype=np.float64) @ FLU_TO_FRD.T
    return out


frd_to_flu = flu_to_frd


def euler_to_matrix(rho: Array) -> Array:
    """``R = Rz(ψ) Ry(θ) Rx(φ)`` (…, 3, 3) for Euler ZYX angles (…, 3)."""
    rho = np.asarray(rho, dtype=np.float64)
    c, s = np.cos(rho), np.sin(rho)
    cf, ct, cp = c[..., 0], c[..., 1], c[..., 2]
    sf, st, sp = s[..., 0], s[..., 1], s[..., 2]
    r = np.empty((*rho.shape[:-1], 3, 3))
    r[..., 0, 0] = cp * ct
    r[..., 0, 1] = cp * st * sf - sp * cf
    r[..., 0, 2] = cp * st * cf + sp * sf
    r[..., 1, 0] = sp * ct
    r[..., 1, 1] = sp * st * sf + cp * cf
    r[..., 1, 2] = sp * st * cf - cp * sf
    r[..., 2, 0] = -st
    r[..., 2, 1] = ct * sf
    r[..., 2, 2] = ct * cf
    return r


def matrix_to_euler(r: Array) -> Array:
    """Euler ZYX angles (…, 3) of rotation matrices (…, 3, 3); pitch in [−π/2, π/2]."""
    r = np.asarray(r, dtype=np.float64)
    roll = np.arctan2(r[..., 2, 1], r[..., 2, 2])
    pitch = np.arcsin(np.clip(-r[..., 2, 0], -1.0, 1.0))
    yaw = np.arctan2(r[..., 1, 0], r[..., 0, 0])
    return np.stack([roll, pitch, yaw], axis=-1)


def _matrix_to_quat_one(r: Array) -> Array:
    """Shepperd's method for one matrix in plain floats (the telemetry hot path)."""
    m = r.tolist()
    tr = m[0][0] + m[1][1] + m[2][2]
    cand = [1.0 + tr, 1.0 + 2 * m[0][0] - tr, 1.0 + 2 * m[1][1] - tr, 1.0 + 2 * m[2][2] - tr]
    k = max(range(4), key=cand.__getitem__)
    s = math.sqrt(max(cand[k], 1e-300))
    a, b = 0.5 * s, 0.5 / s
    if k == 0:
        q = [a, (m[2][1] - m[1][2]) * b, (m[0][2] - m[2][0]) * b, (m[1][0] - m[0][1]) * b]
    elif k == 1:
        q = [(m[2][1] - m[1][2]) * b, a, (m[0][1] + m[1][0]) * b, (m[0][2] + m[2][0]) * b]
    elif k == 2:
        q = [(m[0][2] - m[2][0]) * b, (m[0][1] + m[1][0]) * b, a, (m[1][2] + m[2][1]) * b]
    else:
        q = [(m[1][0] - m[0][1]) * b, (m[0][2] + m[2][0]) * b, (m[1][2] + m[2][1]) * b, a]
    out = np.array(q)
    out *= -1.0 if out[0] < 0.0 else 1.0
    norm_q: Array = out / math.sqrt(float(out @ out))
    return norm_q


def matrix_to_quat_wxyz(r: Array) -> Array:
    """Unit quaternions ``[w, x, y, z]`` (…, 4) with ``w >= 0`` of rotation matrices."""
    r = np.asarray(r, dtype=np.float64)
    if r.shape == (3, 3):
        return _matrix_to_quat_one(r)
    tr = r[..., 0, 0] + r[..., 1, 1] + r[..., 2, 2]
    q = np.empty((*r.shape[:-2], 4))
    # Shepperd's method, vectorised: pick the largest of w, x, y, z for stability.
    cand = np.stack(
        [
            1.0 + tr,
            1.0 + 2 * r[..., 0, 0] - tr,
            1.0 + 2 * r[..., 1, 1] - tr,
            1.0 + 2 * r[..., 2, 2] - tr,
        ],
        axis=-1,
    )
    k = np.argmax(cand, axis=-1)
    s = np.sqrt(np.maximum(np.take_along_axis(cand, k[..., None], -1)[..., 0], 1e-300))
    w = np.select(
        [k == 0, k == 1, k == 2, k == 3],
        [
            0.5 * s,
            (r[..., 2, 1] - r[..., 1, 2]) / (2 * s),
            (r[..., 0, 2] - r[..., 2, 0]) / (2 * s),
            (r[..., 1, 0] - r[..., 0, 1]) / (2 * s),
        ],
    )
    x = np.select(
        [k == 0, k == 1, k == 2, k == 3],
        [
            (r[..., 2, 1] - r[..., 1, 2]) / (2 * s),
            0.5 * s,
            (r[..., 0, 1] + r[..., 1, 0]) / (2 * s),
            (r[..., 0, 2] + r[..., 2, 0]) / (2 * s),
        ],
    )
    y = np.select(
        [k == 0, k == 1, k == 2, k == 3],
        [
            (r[..., 0, 2] - r[..., 2, 0]) / (2 * s),
            (r[..., 0, 1] + r[..., 1, 0]) / (2 * s),
            0.5 * s,
            (r[..., 1, 2] + r[..., 2, 1]) / (2 * s),
        ],
    )
    z = np.select(
        [k == 0, k == 1, k == 2, k == 3],
        [
            (r[..., 1, 0] - r[..., 0, 1]) / (2 * s),
            (r[..., 0, 2] + r[..., 2, 0]) / (2 * s),
            (r[..., 1, 2] + r[..., 2, 1]) / (2 * s),
            0.5 * s,
        ],
    )
    q[..., 0], q[..., 1], q[..., 2], q[..., 3] = w, x, y, z
    q *= np.where(q[..., :1] < 0.0, -1.0, 1.0)
    out: Array = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return out


def quat_wxyz_to_matrix(q: Array) -> Array:
    """Rotation matrices (…, 3, 3) of quaternions ``[w, x, y, z]`` (normalised here). One
    quaternion (4,) is done on plain floats: the flight app turns every mocap pose into a
    matrix, and forty numpy calls on four numbers cost twenty times their arithmetic."""
    q = np.asarray(q, dtype=np.float64)
    if q.shape == (4,):
        rows = quat_wxyz_to_rows(*q.tolist())
        if rows is None:  # zero or NaN: the array path's NaN matrix (data, not an exception)
            nan_matrix: Array = quat_wxyz_to_matrix(q[None])[0]
            return nan_matrix
        return np.array(rows).reshape(3, 3)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    r = np.empty((*q.shape[:-1], 3, 3))
    r[..., 0, 0] = 1 - 2 * (y * y + z * z)
    r[..., 0, 1] = 2 * (x * y - w * z)
    r[..., 0, 2] = 2 * (x * z + w * y)
    r[..., 1, 0] = 2 * (x * y + w * z)
    r[..., 1, 1] = 1 - 2 * (x * x + z * z)
    r[..., 1, 2] = 2 * (y * z - w * x)
    r[..., 2, 0] = 2 * (x * z - w * y)
    r[..., 2, 1] = 2 * (y * z + w * x)
    r[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return r


Rows9 = tuple[float, float, float, float, float, float, float, float, float]


def quat_wxyz_to_rows(w: float, x: float, y: float, z: float) -> Rows9 | None:
    """The rotation matrix of one quaternion ``[w, x, y, z]`` (normalised here) as nine
    floats, row-major; None for a zero or NaN one. The float form of
    :func:`quat_wxyz_to_matrix`, for the flight app's mocap path (200 Hz)."""
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not n > 0.0:
        return None
    w, x, y, z = w / n, x / n, y / n, z / n
    return (
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    )  # fmt: skip


def attitude_enu_flu_to_ned_frd(r_enu_flu: Array) -> Array:
    """Body-to-world rotation from (world ENU, body FLU) to (world NED, body FRD)."""
    out: Array = ENU_TO_NED @ np.asarray(r_enu_flu, dtype=np.float64) @ FLU_TO_FRD
    return out


attitude_ned_frd_to_enu_flu = attitude_enu_flu_to_ned_frd  # both factors are involutions


def euler_enu_to_quat_ned(rho_enu: Array) -> Array:
    """Plant/controller Euler ZYX (ENU/FLU) → MAVLink quaternion ``[w, x, y, z]`` (NED/FRD)."""
    return matrix_to_quat_wxyz(attitude_enu_flu_to_ned_frd(euler_to_matrix(rho_enu)))


def quat_ned_to_euler_enu(q_ned_wxyz: Array) -> Array:
    """MAVLink quaternion ``[w, x, y, z]`` (NED/FRD) → Euler ZYX in the plant's ENU/FLU."""
    return matrix_to_euler(attitude_ned_frd_to_enu_flu(quat_wxyz_to_matrix(q_ned_wxyz)))


# --- one attitude as plain floats (the mock's per-message path) ----------------------------


def quat_wxyz_to_euler(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """Euler ZYX ``(roll, pitch, yaw)`` in rad of one quaternion (normalised here), in the
    quaternion's own frames; pitch in [−π/2, π/2]. The float form of
    ``matrix_to_euler(quat_wxyz_to_matrix(q))``."""
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    roll = math.atan2(2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, -2.0 * (x * z - w * y))))
    yaw = math.atan2(2.0 * (x * y + w * z), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def euler_ned_frd_to_enu_flu(roll: float, pitch: float, yaw: float) -> tuple[float, float, float]:
    """Euler ZYX of one attitude (world NED, body FRD) → (world ENU, body FLU): roll kept,
    pitch negated, heading measured from east counter-clockwise (yaw in (−π, π])."""
    return roll, -pitch, wrap_angle(0.5 * math.pi - yaw)


@overload
def wrap_angle(a: float) -> float: ...


@overload
def wrap_angle(a: Array) -> Array: ...


def wrap_angle(a: float | Array) -> float | Array:
    """``a`` in (−π, π], a plain float or every entry of an array (the control laws')."""
    return math.pi - (math.pi - a) % (2.0 * math.pi)


euler_enu_flu_to_ned_frd = euler_ned_frd_to_enu_flu  # the same map: it is an involution


def _ned_frd_euler(
    r00: float, r10: float, r20: float, r21: float, r22: float
) -> tuple[float, float, float]:
    """:func:`matrix_to_euler` of ``attitude_enu_flu_to_ned_frd(R)``, from the five entries of
    the ENU/FLU matrix ``R`` it reads: the frame change swaps rows x and y and negates row z
    (world), negates columns y and z (body), so the NED/FRD matrix's ``(2, 1)``, ``(2, 2)``,
    ``(2, 0)``, ``(1, 0)`` and ``(0, 0)`` are ``R₂₁``, ``R₂₂``, ``−R₂₀``, ``R₀₀`` and ``R₁₀``."""
    roll = math.atan2(r21, r22)
    pitch = math.asin(min(max(r20, -1.0), 1.0))
    yaw = math.atan2(r00, r10)
    return roll, pitch, yaw


def euler_to_ned_frd_euler(roll: float, pitch: float, yaw: float) -> tuple[float, float, float]:
    """``matrix_to_euler(attitude_enu_flu_to_ned_frd(euler_to_matrix(ρ)))`` for one attitude,
    on floats and for any angles (those outside the canonical ranges come back in them, as
    from the matrix path; a non-finite one takes the matrix path). The flight app sends one
    attitude setpoint a period, where the matrix path costs ten times as much (numpy calls on
    one 3×3); :func:`euler_enu_flu_to_ned_frd` is the short form for canonical angles."""
    if not (math.isfinite(roll) and math.isfinite(pitch) and math.isfinite(yaw)):
        r_enu = euler_to_matrix(np.array([roll, pitch, yaw]))
        r, p, y = matrix_to_euler(attitude_enu_flu_to_ned_frd(r_enu)).tolist()
        return r, p, y
    sf, st, sp = math.sin(roll), math.sin(pitch), math.sin(yaw)
    cf, ct, cp = math.cos(roll), math.cos(pitch), math.cos(yaw)
    # the entries of euler_to_matrix's R that the NED/FRD angles read
    return _ned_frd_euler(cp * ct, sp * ct, -st, ct * sf, ct * cf)


def quat_wxyz_to_ned_frd_euler(
    w: float, x: float, y: float, z: float
) -> tuple[float, float, float]:
    """``matrix_to_euler(attitude_enu_flu_to_ned_frd(quat_wxyz_to_matrix(q)))`` for one
    quaternion (FLU body → ENU world, normalised here), on floats: the Euler ZYX angles of the
    same attitude as FRD body → NED world (the flight app's vision message, 50 Hz). NaN for a
    zero quaternion, as the matrix path."""
    rows = quat_wxyz_to_rows(w, x, y, z)
    if rows is None:
        return math.nan, math.nan, math.nan
    r00, _, _, r10, _, _, r20, r21, r22 = rows
    return _ned_frd_euler(r00, r10, r20, r21, r22)


def world_to_body(
    roll: float, pitch: float, yaw: float, v: tuple[float, float, float]
) -> tuple[float, float, float]:
    """``Rᵀ v`` for ``R`` of :func:`euler_to_matrix`: a world vector in the body frame, on
    plain floats (the mock's IMU does this for every vehicle at 200 Hz, where the matrix's
    numpy calls cost ten times its arithmetic)."""
    sf, st, sp = math.sin(roll), math.sin(pitch), math.sin(yaw)
    cf, ct, cp = math.cos(roll), math.cos(pitch), math.cos(yaw)
    x, y, z = v
    return (
        cp * ct * x + sp * ct * y - st * z,
        (cp * st * sf - sp * cf) * x + (sp * st * sf + cp * cf) * y + ct * sf * z,
        (cp * st * cf + sp * sf) * x + (sp * st * cf - cp * sf) * y + ct * cf * z,
    )


def euler_to_quat_wxyz(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """The quaternion ``[w, x, y, z]`` (w ≥ 0) of Euler ZYX angles, in their own frames: the
    float form of ``matrix_to_quat_wxyz(euler_to_matrix(rho))``."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    w = cr * cp * cy + sr * sp * sy
    x = sr * cp * cy - cr * sp * sy
    y = cr * sp * cy + sr * cp * sy
    z = cr * cp * sy - sr * sp * cy
    if w < 0.0:
        return -w, -x, -y, -z
    return w, x, y, z
