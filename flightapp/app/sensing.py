"""Motion capture and IMU into the Kalman filter, on one clock (pure, no I/O).

Mocap poses carry wall-clock capture times (the mocap system's clock, synchronised with
the swarm). IMU samples carry the autopilot's boot-time stamps; :class:`ClockMap` maps
them to wall time with the smallest ``arrival − stamp`` seen over a sliding window (the
offset plus the least transport delay), so a burst of samples delivered late keeps the
spacing PX4 gave them. The attitude that rotates each IMU sample into the world is the
latest mocap attitude.
"""

from __future__ import annotations

import math
from collections import Counter, deque
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from comms.payloads import MocapPose as WirePose
from estimation import ImuSample, KalmanConfig, MocapImuFilter, MocapPose, Verdict
from flightapp.model import frames

Array = NDArray[np.float64]
FRD_TO_FLU = np.diag(frames.FLU_TO_FRD)  # element-wise: a NaN stays on its axis
MAX_EXTRAPOLATION_S = 0.05
MAX_PENDING = 8
# In flight the filter's accelerometer noise is PX4's EKF2 default (EKF2_ACC_NOISE, 0.35), not
# the sensor's datasheet density: the inner loop's chattering thrust vector and the IMU's
# sampling make the integrated acceleration far less exact than the noise alone. Replaying a
# rehearsal's logs, the datasheet value (0.005) gated 859 of 4700 poses and drifted 12 cm;
# 0.3 gated 2 (docs/performance.md).
FLIGHT_KALMAN = KalmanConfig(accel_noise_m_s2_per_rthz=0.3)
MAX_IMU_GAP_S = 0.2


class ClockMap:
    """``wall ≈ stamp + offset`` with ``offset = min(arrival − stamp)`` over ``window``."""

    def __init__(self, window: int = 400) -> None:
        self._offsets: deque[float] = deque(maxlen=window)
        self._min = float("inf")

    def wall(self, stamp_s: float, arrival_s: float) -> float:
        offset = arrival_s - stamp_s
        if len(self._offsets) == self._offsets.maxlen:
            dropped = self._offsets.popleft()
            self._offsets.append(offset)
            if dropped <= self._min:
                self._min = min(self._offsets)
        else:
            self._offsets.append(offset)
        self._min = min(self._min, offset)
        return stamp_s + self._min


def _rotation(omega: Array, dt_s: float) -> Array:
    """``exp([ω]× dt)`` by Rodrigues' formula, ``I + sin θ K + (1 − cos θ) K²`` with
    ``K = [k]×``, written out on floats: it runs for every IMU sample and every replayed
    one (some 600 times a second), where a 3-vector's numpy calls cost 8× as much."""
    wx, wy, wz = omega.tolist()
    rate = math.sqrt(wx * wx + wy * wy + wz * wz)
    angle = rate * dt_s
    if angle < 1e-12:
        return np.eye(3)
    kx, ky, kz = wx / rate, wy / rate, wz / rate
    s, c = math.sin(angle), 1.0 - math.cos(angle)
    return np.array(
        [
            [1.0 - c * (ky * ky + kz * kz), c * kx * ky - s * kz, c * kx * kz + s * ky],
            [c * kx * ky + s * kz, 1.0 - c * (kx * kx + kz * kz), c * ky * kz - s * kx],
            [c * kx * kz - s * ky, c * ky * kz + s * kx, 1.0 - c * (kx * kx + ky * ky)],
        ]
    )


class AttitudeTracker:
    """World ← body at the IMU's instants: the newest mocap attitude, carried forward to
    each sample with the gyro. Mocap arrives 5–15 ms after capture while the drone may turn
    at several rad/s, so using the raw mocap attitude would tilt the specific force by
    tens of mrad and the filter would integrate that as acceleration."""

    def __init__(self, window: int = 64) -> None:
        self.r: Array | None = None
        self._t: float | None = None  # time of self.r
        self._gyro: deque[tuple[float, Array]] = deque(maxlen=window)

    def on_pose(self, t_capture_s: float, r_world_body: Array) -> None:
        r = r_world_body
        t = t_capture_s
        gyro = self._gyro
        first = len(gyro)  # the samples after the capture are the newest few: scan back
        while first > 0 and gyro[first - 1][0] > t:
            first -= 1
        for k in range(first, len(gyro)):  # replay the rotation since the capture
            t_k, omega = gyro[k]
            if t_k > t:  # (a stamp mapped to the wall clock may step back a little)
                r = r @ _rotation(omega, t_k - t)
                t = t_k
        self.r, self._t = r, t

    def on_gyro(self, t_s: float, omega_flu: Array) -> Array | None:
        self._gyro.append((t_s, omega_flu))
        if self.r is None or self._t is None:
            return None
        if t_s > self._t:
            self.r = self.r @ _rotation(omega_flu, t_s - self._t)
            self._t = t_s
        return self.r


@dataclass(frozen=True)
class OwnState:
    pos_m: Array
    vel_m_s: Array
    yaw_rad: float
    t_s: float
    accel_bias_m_s2: Array  # the filter's accelerometer bias (body FLU)


class Sensing:
    """The filter fed from both streams. A pose captured after the newest IMU sample (the
    IMU reaches the app through the autopilot link, often a few ms behind the mocap) waits
    in :attr:`pending` until the IMU has caught up, instead of being refused."""

    def __init__(self, config: KalmanConfig = FLIGHT_KALMAN, stamps_on_clock: bool = False) -> None:
        """``stamps_on_clock``: the IMU's stamps already read the app's clock (lockstep, where
        PX4's boot time is the swarm's simulated time), so they are used as they are."""
        self.config = config
        self.stamps_on_clock = stamps_on_clock
        self.filter = MocapImuFilter(config)
        self.clock = ClockMap()
        self.attitude = AttitudeTracker()
        self.last_pose: MocapPose | None = None
        self.pending: deque[MocapPose] = deque(maxlen=MAX_PENDING)
        self.counters: Counter[str] = Counter()
        self._t_imu = -float("inf")

    def on_mocap(self, pose: WirePose, t_arrival_s: float) -> Verdict | None:
        """Fuse (or queue) one pose; its verdict, or None while it waits for the IMU."""
        est_pose = MocapPose(pose.t_capture_s, t_arrival_s, pose.position_m, pose.quat_wxyz)
        # The attitude is its own measurement: it rotates the IMU whatever the position gate
        # decides, or one gated pose would leave the IMU rotated by a stale attitude.
        if np.all(np.isfinite(pose.quat_wxyz)):
            self.attitude.on_pose(pose.t_capture_s, frames.quat_wxyz_to_matrix(pose.quat_wxyz))
        self.last_pose = est_pose
        if self._t_imu == -float("inf"):  # no IMU yet: the filter would have nothing to run on
            self.counters["mocap_before_imu"] += 1
            return None
        if self.filter.initialised and pose.t_capture_s > self._t_imu:
            if len(self.pending) == self.pending.maxlen:
                self.counters["mocap_pending_overflow"] += 1
            self.pending.append(est_pose)
            return None
        return self._fuse(est_pose)

    def _fuse(self, pose: MocapPose) -> Verdict:
        verdict = self.filter.update(pose)
        self.counters[f"mocap_{verdict.value}"] += 1
        return verdict

    def on_imu(
        self, stamp_s: float, accel_frd: Array, gyro_frd: Array, t_arrival_s: float
    ) -> Verdict:
        t = stamp_s if self.stamps_on_clock else self.clock.wall(stamp_s, t_arrival_s)
        gyro = gyro_frd * FRD_TO_FLU
        r_world_body = self.attitude.on_gyro(t, gyro)
        if r_world_body is None:
            self.counters["imu_before_mocap"] += 1
            return Verdict.IGNORED_UNINITIALISED
        if self.filter.initialised and t - self._t_imu > MAX_IMU_GAP_S:
            # Nothing is known of what happened in the gap (link outage): start again from
            # the next pose rather than integrate one long, stale step.
            self.filter = MocapImuFilter(self.config)
            self.pending.clear()
            self.counters["imu_gap_reset"] += 1
        sample = ImuSample(t, accel_frd * FRD_TO_FLU, gyro, r_world_body)
        verdict = self.filter.predict(sample)
        self.counters[f"imu_{verdict.value}"] += 1
        self._t_imu = max(self._t_imu, t)
        while self.pending and self.pending[0].t_capture_s <= self._t_imu:
            self._fuse(self.pending.popleft())
        return verdict

    def mocap_age_s(self, now_s: float) -> float:
        """Since the capture of the newest valid pose (whatever the filter made of it)."""
        return float("inf") if self.last_pose is None else now_s - self.last_pose.t_capture_s

    def state(self, now_s: float) -> OwnState | None:
        """The filter state moved forward to ``now_s`` (at most 50 ms), or None before the
        first pose."""
        if not self.filter.initialised:
            return None
        est = self.filter.estimate()
        ahead = min(max(now_s - est.t_s, 0.0), MAX_EXTRAPOLATION_S)
        pos = est.position_m + est.velocity_m_s * ahead
        return OwnState(pos, est.velocity_m_s.copy(), est.yaw_rad, now_s, est.accel_bias_body_m_s2)
