"""The mock's sensors, sampled from the plant's truth: an IMU and a motion-capture system.

Pure numpy with the time and the random generator passed in; :mod:`mock_px4.endpoint`
schedules them and puts their output on the wire (HIGHRES_IMU over MAVLink, poses over
Zenoh with :mod:`comms.payloads`).

IMU: specific force ``f = Rᵀ (a − g)`` in the body frame (FLU here, FRD on the wire) plus a
constant per-vehicle bias and white noise; gyro = body rates + bias + noise.
Mocap: position and attitude + noise, stamped with the capture time and released after a
latency (with jitter), with random and scheduled dropouts.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from flightapp.model import frames

Array = NDArray[np.float64]


@dataclass(frozen=True)
class ImuModel:
    """Per-sample white noise (σ) and the σ of the constant biases drawn once per vehicle."""

    accel_noise_m_s2: float = 0.05
    gyro_noise_rad_s: float = 0.002
    accel_bias_sigma_m_s2: float = 0.05
    gyro_bias_sigma_rad_s: float = 0.002

    def __post_init__(self) -> None:
        for name in (
            "accel_noise_m_s2",
            "gyro_noise_rad_s",
            "accel_bias_sigma_m_s2",
            "gyro_bias_sigma_rad_s",
        ):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"{name} {getattr(self, name)}: must be >= 0")


@dataclass(frozen=True)
class ImuSample:
    """One IMU reading in the body FLU frame at mock time ``t_s``."""

    t_s: float
    accel_flu_m_s2: Array
    gyro_flu_rad_s: Array


class Imu:
    def __init__(self, model: ImuModel, rng: np.random.Generator, gravity_m_s2: float) -> None:
        self.model = model
        self.rng = rng
        self.gravity = np.array([0.0, 0.0, gravity_m_s2])
        self.accel_bias = model.accel_bias_sigma_m_s2 * rng.standard_normal(3)
        self.gyro_bias = model.gyro_bias_sigma_rad_s * rng.standard_normal(3)

    def specific_force(self, rho: Array, accel_world_m_s2: Array) -> Array:
        """What a perfect accelerometer reads: ``Rᵀ (a + [0, 0, g])`` (z up)."""
        roll, pitch, yaw = rho.tolist()
        a = (accel_world_m_s2 + self.gravity).tolist()
        return np.array(frames.world_to_body(roll, pitch, yaw, (a[0], a[1], a[2])))

    def sample(
        self, t_s: float, rho: Array, omega: Array, accel_world_m_s2: Array, noise_gain: float
    ) -> ImuSample:
        m = self.model
        accel = self.specific_force(rho, accel_world_m_s2) + self.accel_bias
        gyro = omega + self.gyro_bias
        accel = accel + noise_gain * m.accel_noise_m_s2 * self.rng.standard_normal(3)
        gyro = gyro + noise_gain * m.gyro_noise_rad_s * self.rng.standard_normal(3)
        return ImuSample(t_s, accel, gyro)


@dataclass(frozen=True)
class MocapModel:
    """A motion-capture system as a flight app sees it (defaults: a good Vicon room)."""

    rate_hz: float = 200.0
    position_noise_m: float = 0.001
    attitude_noise_rad: float = 0.002
    latency_s: float = 0.006
    latency_jitter_s: float = 0.002  # uniform ± around latency_s
    dropout_probability: float = 0.0  # per frame, independent

    def __post_init__(self) -> None:
        if not 0.0 < self.rate_hz <= 1000.0:
            raise ValueError(f"mocap rate_hz {self.rate_hz}: must be in (0, 1000]")
        for name in ("position_noise_m", "attitude_noise_rad", "latency_s", "latency_jitter_s"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"mocap {name} {getattr(self, name)}: must be >= 0")
        if self.latency_jitter_s > self.latency_s:
            raise ValueError("mocap latency_jitter_s must not exceed latency_s")
        if not 0.0 <= self.dropout_probability < 1.0:
            raise ValueError("mocap dropout_probability must be in [0, 1)")


@dataclass(frozen=True, order=True)
class MocapFrame:
    """One captured pose: released at ``t_release_s``; ENU position, ENU←FLU quaternion."""

    t_release_s: float
    t_capture_s: float
    position_m: Array = field(compare=False)
    quat_wxyz: Array = field(compare=False)


class MocapEmulator:
    """Captures at ``rate_hz`` from the truth it is shown, releases frames after latency."""

    def __init__(self, model: MocapModel, rng: np.random.Generator) -> None:
        self.model = model
        self.rng = rng
        self._next_capture_s = 0.0
        self._pending: list[MocapFrame] = []
        self.captured = 0
        self.dropped = 0

    def capture_due(self, t_s: float) -> bool:
        return t_s >= self._next_capture_s

    def capture(self, t_s: float, pos: Array, rho: Array, blacked_out: bool = False) -> None:
        """Take one frame of the truth at ``t_s`` (call when :meth:`capture_due`)."""
        period = 1.0 / self.model.rate_hz
        self._next_capture_s = max(self._next_capture_s + period, t_s - period)
        m = self.model
        if blacked_out or (m.dropout_probability > 0 and self.rng.random() < m.dropout_probability):
            self.dropped += 1
            return
        noisy_pos = pos + m.position_noise_m * self.rng.standard_normal(3)
        noisy_rho = rho + m.attitude_noise_rad * self.rng.standard_normal(3)
        quat = np.array(frames.euler_to_quat_wxyz(*noisy_rho.tolist()))
        delay = m.latency_s + m.latency_jitter_s * (2.0 * self.rng.random() - 1.0)
        heapq.heappush(self._pending, MocapFrame(t_s + delay, t_s, noisy_pos, quat))
        self.captured += 1

    def released(self, t_s: float) -> list[MocapFrame]:
        """Frames whose latency has elapsed by ``t_s``, oldest first."""
        out: list[MocapFrame] = []
        while self._pending and self._pending[0].t_release_s <= t_s:
            out.append(heapq.heappop(self._pending))
        return out
