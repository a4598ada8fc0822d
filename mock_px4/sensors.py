"""The mock's sensors, sampled from the plant's truth: an IMU, a magnetometer, a barometer
(together :class:`SensorSuite`, whose samples are PX4's HIL_SENSOR, :mod:`mock_px4.hil`) and
a motion-capture system.

Pure numpy with the time and the random generator passed in; :mod:`mock_px4.endpoint`
schedules them and puts their output on the wire (HIGHRES_IMU over MAVLink, poses over
Zenoh with :mod:`comms.payloads`).

IMU: specific force ``f = Rᵀ (a − g)`` in the body frame (FLU here, FRD on the wire) plus a
constant per-vehicle bias and white noise; gyro = body rates + bias + noise.
Magnetometer: the Earth's field at home (by default PX4's default home, Zurich, with
jMAVSim's 0.215, 0.010, 0.430 gauss north, east, down) in the body frame, plus noise.
Barometer: the ISA static pressure and temperature at the home altitude (by default 488 m,
PX4's) plus the height, with noise.
Mocap: position and attitude + noise, stamped with the capture time and released after a
latency (with jitter), with random and scheduled dropouts.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from flightapp.model import frames
from mock_px4.hil import HilSensor

Array = NDArray[np.float64]

EARTH_FIELD_NED_GAUSS = (0.21506, 0.01021, 0.42974)  # jMAVSim's, PX4's default home
HOME_ALT_AMSL_M = 488.0  # PX4's default home altitude (PX4_HOME_ALT)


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


@dataclass(frozen=True)
class MagBaroModel:
    """White noise of the magnetometer (gauss, jMAVSim's) and of the barometer (Pa,
    Gazebo's), the home altitude the barometer reads above, and the Earth's field there
    (gauss, north, east, down; a vehicle file's ``sensors`` section sets the last two)."""

    mag_noise_gauss: float = 0.005
    pressure_noise_pa: float = 1.0
    home_alt_amsl_m: float = HOME_ALT_AMSL_M
    earth_field_ned_gauss: tuple[float, float, float] = EARTH_FIELD_NED_GAUSS

    def __post_init__(self) -> None:
        if not (self.mag_noise_gauss >= 0.0 and self.pressure_noise_pa >= 0.0):
            raise ValueError("magnetometer and barometer noise must be >= 0")


def isa_pressure_pa(alt_amsl_m: float) -> float:
    """The International Standard Atmosphere's static pressure below 11 km (Gazebo's form)."""
    return 101325.0 * math.pow((288.15 - 0.0065 * alt_amsl_m) / 288.15, 5.256)


def isa_altitude_m(pressure_pa: float) -> float:
    """The inverse of :func:`isa_pressure_pa`: what a barometer's pressure altitude reads."""
    return (288.15 / 0.0065) * (1.0 - math.pow(pressure_pa / 101325.0, 1.0 / 5.256))


class SensorSuite:
    """One vehicle's IMU, magnetometer and barometer, sampled together as a HIL_SENSOR.

    The IMU draws from its own generator (the vehicle's, as before there was a magnetometer
    and a barometer), the other two from ``rng_mag_baro``, so adding them moved no IMU
    sample. The accelerometer reads the mean acceleration since the previous
    sample (Δv / Δt), as a real IMU's anti-aliasing filter does, not the last physics
    tick's (which aliases the inner loop)."""

    def __init__(
        self,
        imu: Imu,
        rng_mag_baro: np.random.Generator,
        model: MagBaroModel = MagBaroModel(),
    ) -> None:
        self.imu = imu
        self.rng = rng_mag_baro
        self.model = model
        self._prev: tuple[float, Array] = (-1.0, np.zeros(3))  # time, velocity

    def sample(self, t_s: float, x: Array, tick_accel: Array, noise_gain: float = 1.0) -> HilSensor:
        """The sensors at mock time ``t_s`` from the true state row ``x`` (12,);
        ``tick_accel``: the last tick's mean acceleration, used when no sample came within
        0.1 s; ``noise_gain`` scales the IMU's noise (a fault)."""
        dt = t_s - self._prev[0]
        accel = (x[3:6] - self._prev[1]) / dt if 0.0 < dt < 0.1 else tick_accel
        self._prev = (t_s, x[3:6].copy())
        imu = self.imu.sample(t_s, x[6:9], x[9:12], accel, noise_gain)
        ax, ay, az = imu.accel_flu_m_s2.tolist()
        gx, gy, gz = imu.gyro_flu_rad_s.tolist()
        m = self.model
        roll, pitch, yaw = x[6:9].tolist()
        north, east, down = m.earth_field_ned_gauss
        bx, by, bz = frames.world_to_body(roll, pitch, yaw, (east, north, -down))  # ENU -> FLU
        nx, ny, nz, n_p = self.rng.standard_normal(4).tolist()  # one draw for both sensors
        g = m.mag_noise_gauss
        nx, ny, nz = g * nx, g * ny, g * nz
        alt = m.home_alt_amsl_m + float(x[2])
        pressure = isa_pressure_pa(alt) + m.pressure_noise_pa * n_p
        return HilSensor(
            time_usec=int(t_s * 1e6),
            acc_frd_m_s2=(ax, -ay, -az),
            gyro_frd_rad_s=(gx, -gy, -gz),
            mag_frd_gauss=(bx + nx, -by + ny, -bz + nz),  # FLU -> FRD
            abs_pressure_hpa=pressure / 100.0,
            pressure_alt_m=isa_altitude_m(pressure),
            temperature_c=288.15 - 0.0065 * alt - 273.15,
        )
