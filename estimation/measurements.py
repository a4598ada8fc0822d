"""Typed, timestamped inputs of the mocap + IMU filter.

Conventions are those of :mod:`flightapp.model.frames`: world ENU-like with z up, body FLU,
quaternions ``[w, x, y, z]`` rotating body → world. Every time is in seconds on the caller's
clock, one clock for IMU and mocap; nothing here reads a clock.

Array fields take anything ``np.asarray`` turns into float64 (without copying: do not edit
an array after handing it over). Constructors check shapes only: a wrongly shaped array is
a wiring bug and raises
:class:`MeasurementShapeError`. Values are data: a NaN, an infinity or a zero quaternion is
accepted here and then rejected and counted by the filter, so one bad sample from a sensor
never raises inside the flight loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from flightapp.model.frames import quat_wxyz_to_matrix

Array = NDArray[np.float64]


class MeasurementShapeError(ValueError):
    """A measurement field does not have the shape its type documents."""


def _array(owner: str, name: str, value: ArrayLike, shape: tuple[int, ...]) -> Array:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != shape:
        raise MeasurementShapeError(f"{owner}.{name} must have shape {shape}, got {arr.shape}")
    return arr


@dataclass(frozen=True, slots=True)
class ImuSample:
    """One IMU reading and the attitude that rotates it into the world.

    ``accel_body_m_s2`` is the specific force in body FLU, what an accelerometer reads
    (``[0, 0, +9.8]`` at rest and level), including its bias. ``gyro_body_rad_s`` are the body
    rates. ``r_world_body`` (3×3) is the rotation world ← body at ``t_s``, i.e. the autopilot's
    attitude estimate (or the mocap attitude); the filter takes it as exact and does not
    estimate roll or pitch. Use :meth:`from_quat_wxyz` when the attitude is a quaternion.
    """

    t_s: float
    accel_body_m_s2: Array
    gyro_body_rad_s: Array
    r_world_body: Array

    def __post_init__(self) -> None:
        object.__setattr__(self, "t_s", float(self.t_s))
        for name, shape in (("accel_body_m_s2", (3,)), ("gyro_body_rad_s", (3,))):
            object.__setattr__(self, name, _array("ImuSample", name, getattr(self, name), shape))
        r = _array("ImuSample", "r_world_body", self.r_world_body, (3, 3))
        object.__setattr__(self, "r_world_body", r)

    @classmethod
    def from_quat_wxyz(
        cls, t_s: float, accel_body_m_s2: ArrayLike, gyro_body_rad_s: ArrayLike, q: ArrayLike
    ) -> ImuSample:
        """A sample whose attitude is the quaternion ``q`` = ``[w, x, y, z]`` (body → world)."""
        q_arr = _array("ImuSample", "quat_wxyz", q, (4,))
        return cls(
            t_s,
            np.asarray(accel_body_m_s2, dtype=np.float64),
            np.asarray(gyro_body_rad_s, dtype=np.float64),
            quat_wxyz_to_matrix(q_arr),
        )


@dataclass(frozen=True, slots=True)
class MocapPose:
    """One motion-capture pose of the drone's rigid body in the world ENU frame.

    ``t_capture_s`` is when the cameras saw the markers; ``t_arrival_s`` when the pose reached
    the flight app. The filter fuses the pose at ``t_capture_s``; ``latency_s`` is reported in
    the filter's health. ``quat_wxyz`` need not be normalised (it must not be zero).
    """

    t_capture_s: float
    t_arrival_s: float
    position_m: Array
    quat_wxyz: Array

    def __post_init__(self) -> None:
        object.__setattr__(self, "t_capture_s", float(self.t_capture_s))
        object.__setattr__(self, "t_arrival_s", float(self.t_arrival_s))
        object.__setattr__(
            self, "position_m", _array("MocapPose", "position_m", self.position_m, (3,))
        )
        object.__setattr__(
            self, "quat_wxyz", _array("MocapPose", "quat_wxyz", self.quat_wxyz, (4,))
        )

    @property
    def latency_s(self) -> float:
        return self.t_arrival_s - self.t_capture_s

    @property
    def yaw_rad(self) -> float:
        return yaw_of_quat_wxyz(self.quat_wxyz)


def yaw_of_quat_wxyz(q: Array) -> float:
    """Euler ZYX yaw ψ = atan2(R₁₀, R₀₀) of the rotation of ``q`` (any non-zero scale).

    The same angle as ``flightapp.model.frames.matrix_to_euler(quat_wxyz_to_matrix(q))[2]``, in
    plain floats because it runs once per mocap pose.
    """
    w, x, y, z = q.tolist()
    return math.atan2(2.0 * (w * z + x * y), w * w + x * x - y * y - z * z)


__all__ = ["ImuSample", "MeasurementShapeError", "MocapPose", "yaw_of_quat_wxyz"]
