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
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from comms.payloads import MocapPose as WirePose
from estimation import FilterHealth, KalmanConfig, MocapImuFilter, MocapPose, Verdict
from estimation.kalman import ImuFloats
from flightapp.model import frames

Array = NDArray[np.float64]
MAX_EXTRAPOLATION_S = 0.05
MAX_PENDING = 8
# In flight the filter's accelerometer noise is PX4's EKF2 default (EKF2_ACC_NOISE, 0.35), not
# the sensor's datasheet density: the inner loop's chattering thrust vector and the IMU's
# sampling make the integrated acceleration far less exact than the noise alone. Replaying a
# rehearsal's logs, the datasheet value (0.005) gated 859 of 4700 poses and drifted 12 cm;
# 0.3 gated 2 (docs/performance.md).
FLIGHT_KALMAN = KalmanConfig(accel_noise_m_s2_per_rthz=0.3)
MAX_IMU_GAP_S = 0.2
MAX_WAITING_IMU = 16  # IMU samples taken before the filter runs, at most
_IMU_KEY = {v: f"imu_{v.value}" for v in Verdict}  # the counters' keys, built once
_MOCAP_KEY = {v: f"mocap_{v.value}" for v in Verdict}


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


Vec3 = tuple[float, float, float]
Rows9 = frames.Rows9  # a 3×3 matrix as nine floats, row-major
_EYE9: Rows9 = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
_NAN9: Rows9 = (math.nan,) * 9


def _rotation_rows(omega: Sequence[float], dt_s: float) -> Rows9:
    """``exp([ω]× dt)`` by Rodrigues' formula, ``I + sin θ K + (1 − cos θ) K²`` with
    ``K = [k]×``, written out on floats: it runs for every IMU sample and every replayed
    one (some 600 times a second), where a 3-vector's numpy calls cost 8× as much."""
    wx, wy, wz = omega
    rate = math.sqrt(wx * wx + wy * wy + wz * wz)
    angle = rate * dt_s
    if angle < 1e-12:
        return _EYE9
    kx, ky, kz = wx / rate, wy / rate, wz / rate
    s, c = math.sin(angle), 1.0 - math.cos(angle)
    return (
        1.0 - c * (ky * ky + kz * kz), c * kx * ky - s * kz, c * kx * kz + s * ky,
        c * kx * ky + s * kz, 1.0 - c * (kx * kx + kz * kz), c * ky * kz - s * kx,
        c * kx * kz - s * ky, c * ky * kz + s * kx, 1.0 - c * (kx * kx + ky * ky),
    )  # fmt: skip


def _rotation(omega: Array, dt_s: float) -> Array:
    """:func:`_rotation_rows` as a 3×3 array."""
    return np.array(_rotation_rows(omega.tolist(), dt_s)).reshape(3, 3)


def _times(a: Rows9, b: Rows9) -> Rows9:
    """The product ``a @ b`` of two 3×3 matrices on floats (a numpy matmul of two 3×3 costs
    more in call overhead than these 45 operations)."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = a
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = b
    return (
        a0 * b0 + a1 * b3 + a2 * b6, a0 * b1 + a1 * b4 + a2 * b7, a0 * b2 + a1 * b5 + a2 * b8,
        a3 * b0 + a4 * b3 + a5 * b6, a3 * b1 + a4 * b4 + a5 * b7, a3 * b2 + a4 * b5 + a5 * b8,
        a6 * b0 + a7 * b3 + a8 * b6, a6 * b1 + a7 * b4 + a8 * b7, a6 * b2 + a7 * b5 + a8 * b8,
    )  # fmt: skip


class AttitudeTracker:
    """World ← body at the IMU's instants: the newest mocap attitude, carried forward to
    each sample with the gyro. Mocap arrives 5–15 ms after capture while the drone may turn
    at several rad/s, so using the raw mocap attitude would tilt the specific force by
    tens of mrad and the filter would integrate that as acceleration.

    The attitude is kept as nine floats (:data:`Rows9`): it is multiplied by a small
    rotation at every IMU sample, and the filter takes it as floats."""

    def __init__(self, window: int = 64) -> None:
        self.rows: Rows9 | None = None
        self._t: float | None = None  # time of self.rows
        self._gyro: deque[tuple[float, Sequence[float]]] = deque(maxlen=window)

    @property
    def r(self) -> Array | None:
        """The attitude as a 3×3 array (None before the first pose)."""
        return None if self.rows is None else np.array(self.rows).reshape(3, 3)

    def on_pose(self, t_capture_s: float, r_world_body: Array | Sequence[float]) -> None:
        """A mocap attitude (3×3 array, or nine floats row-major) captured at ``t``."""
        if isinstance(r_world_body, np.ndarray):
            r_world_body = r_world_body.ravel().tolist()
        r0, r1, r2, r3, r4, r5, r6, r7, r8 = r_world_body
        r: Rows9 = (r0, r1, r2, r3, r4, r5, r6, r7, r8)
        t = t_capture_s
        gyro = self._gyro
        first = len(gyro)  # the samples after the capture are the newest few: scan back
        while first > 0 and gyro[first - 1][0] > t:
            first -= 1
        for k in range(first, len(gyro)):  # replay the rotation since the capture
            t_k, omega = gyro[k]
            if t_k > t:  # (a stamp mapped to the wall clock may step back a little)
                r = _times(r, _rotation_rows(omega, t_k - t))
                t = t_k
        self.rows, self._t = r, t

    def on_gyro(self, t_s: float, omega_flu: Sequence[float]) -> Rows9 | None:
        """The attitude at ``t_s`` (nine floats), after this body rate (FLU, rad/s)."""
        self._gyro.append((t_s, omega_flu))
        if self.rows is None or self._t is None:
            return None
        if t_s > self._t:
            self.rows = _times(self.rows, _rotation_rows(omega_flu, t_s - self._t))
            self._t = t_s
        return self.rows


@dataclass(frozen=True)
class OwnState:
    pos_m: Array
    vel_m_s: Array
    yaw_rad: float
    t_s: float
    accel_bias_m_s2: Array  # the filter's accelerometer bias (body FLU)


class Sensing:
    """The filter fed from both streams, once a period.

    The inputs are taken as they come (:meth:`on_imu`, :meth:`on_mocap`): the IMU's stamp is
    mapped to the app's clock and its rate carries the attitude forward at once, on floats,
    and both wait. :meth:`fuse`, which the app calls once a period after it took the
    period's inputs (and which :meth:`state` and :meth:`health` call first), does the
    filter's work: one predict over the waiting IMU samples
    (:meth:`~estimation.MocapImuFilter.predict_span`), then one update from the waiting poses
    the IMU has caught up with (:meth:`~estimation.MocapImuFilter.update_mean`). A pose
    captured after the newest IMU sample (the IMU reaches the app through the autopilot link,
    often a few ms behind the mocap) waits in :attr:`pending` until the IMU has caught up,
    instead of being refused."""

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
        self._imu: list[ImuFloats] = []  # taken since the last fuse, for the filter
        self._t_imu = -float("inf")  # the newest IMU sample taken

    def on_mocap(self, pose: WirePose, t_arrival_s: float) -> None:
        """Take one pose: its attitude rotates the IMU from now on; the filter fuses it at
        the next :meth:`fuse` once the IMU has passed its capture."""
        est_pose = MocapPose(pose.t_capture_s, t_arrival_s, pose.position_m, pose.quat_wxyz)
        # The attitude is its own measurement: it rotates the IMU whatever the position gate
        # decides, or one gated pose would leave the IMU rotated by a stale attitude.
        w, x, y, z = pose.quat_wxyz.tolist()
        if math.isfinite(w) and math.isfinite(x) and math.isfinite(y) and math.isfinite(z):
            rows = frames.quat_wxyz_to_rows(w, x, y, z)
            # (a zero quaternion: the NaN matrix of frames.quat_wxyz_to_matrix)
            self.attitude.on_pose(pose.t_capture_s, _NAN9 if rows is None else rows)
        self.last_pose = est_pose
        if self._t_imu == -float("inf"):  # no IMU yet: the filter would have nothing to run on
            self.counters["mocap_before_imu"] += 1
            return
        if len(self.pending) == self.pending.maxlen:
            self.counters["mocap_pending_overflow"] += 1
        self.pending.append(est_pose)

    def on_imu(
        self,
        stamp_s: float,
        accel_frd: Sequence[float],
        gyro_frd: Sequence[float],
        t_arrival_s: float,
    ) -> None:
        """Take one IMU sample (FRD body, three floats each: PX4's 200 Hz stream, kept off
        numpy, whose calls on a 3-vector cost more than the arithmetic)."""
        t = stamp_s if self.stamps_on_clock else self.clock.wall(stamp_s, t_arrival_s)
        ax, ay, az = accel_frd
        gx, gy, gz = gyro_frd
        gyro = (gx, -gy, -gz)  # FRD → FLU
        r_world_body = self.attitude.on_gyro(t, gyro)
        if r_world_body is None:
            self.counters["imu_before_mocap"] += 1
            return
        if self.filter.initialised and t - self._t_imu > MAX_IMU_GAP_S:
            # Nothing is known of what happened in the gap (link outage): start again from
            # the next pose rather than integrate one long, stale step.
            self.fuse()  # what came before the gap, as it would have been
            self.filter = MocapImuFilter(self.config)
            self.pending.clear()
            self.counters["imu_gap_reset"] += 1
        self._imu.append((t, r_world_body, (ax, -ay, -az), gyro))
        self._t_imu = max(self._t_imu, t)
        if len(self._imu) >= MAX_WAITING_IMU:  # nobody fused for a while: bound the wait
            self.fuse()

    def fuse(self) -> list[tuple[float, Verdict]]:
        """The filter's work on what was taken since the last call: one predict over the IMU
        samples, then one update from the poses it has caught up with. Returns each fused
        pose's capture time and verdict (the poses still pending are not in it)."""
        if self._imu:
            samples, self._imu = self._imu, []
            for verdict in self.filter.predict_span(samples):
                self.counters[_IMU_KEY[verdict]] += 1
        pending = self.pending
        if not pending or pending[0].t_capture_s > self._t_imu:
            return []
        ready: list[MocapPose] = []
        while pending and pending[0].t_capture_s <= self._t_imu:
            ready.append(pending.popleft())
        verdicts = self.filter.update_mean(ready)
        for verdict in verdicts:
            self.counters[_MOCAP_KEY[verdict]] += 1
        return [(pose.t_capture_s, v) for pose, v in zip(ready, verdicts, strict=True)]

    def health(self, now_s: float) -> FilterHealth:
        """The filter's health at ``now_s``, after it fused what is waiting."""
        self.fuse()
        return self.filter.health(now_s)

    def mocap_age_s(self, now_s: float) -> float:
        """Since the capture of the newest valid pose (whatever the filter made of it)."""
        return float("inf") if self.last_pose is None else now_s - self.last_pose.t_capture_s

    def state(self, now_s: float) -> OwnState | None:
        """The filter state moved forward to ``now_s`` (at most 50 ms), after it fused what is
        waiting; None before the first pose."""
        self.fuse()
        if not self.filter.initialised:
            return None
        est = self.filter.estimate()
        ahead = min(max(now_s - est.t_s, 0.0), MAX_EXTRAPOLATION_S)
        pos = est.position_m + est.velocity_m_s * ahead
        return OwnState(pos, est.velocity_m_s.copy(), est.yaw_rad, now_s, est.accel_bias_body_m_s2)
