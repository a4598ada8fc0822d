"""The app's attitude propagation between mocap poses (``flightapp.app.sensing``)."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest

from comms.payloads import MocapPose as WirePose
from estimation import ImuSample, Verdict
from flightapp.app.sensing import AttitudeTracker, Sensing, _rotation
from flightapp.model import frames


def skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def expm_series(a: np.ndarray, terms: int = 30) -> np.ndarray:
    out, term = np.eye(3), np.eye(3)
    for k in range(1, terms):
        term = term @ a / k
        out = out + term
    return out


@pytest.mark.parametrize("seed", range(5))
def test_rotation_is_the_exponential_of_the_rate(seed: int) -> None:
    rng = np.random.default_rng(seed)
    omega = rng.normal(scale=3.0, size=3)  # rad/s, a hard turn
    for dt in (0.0025, 0.005, 0.1):
        r = _rotation(omega, dt)
        np.testing.assert_allclose(r, expm_series(skew(omega) * dt), atol=1e-14)
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-14)
    assert np.array_equal(_rotation(np.zeros(3), 0.005), np.eye(3))


def test_the_tracker_replays_the_gyro_since_the_capture() -> None:
    """A pose captured 10 ms ago, while the body turned at 2 rad/s about z, is carried
    forward by the gyro samples that came after its capture time."""
    tracker = AttitudeTracker()
    rate = np.array([0.0, 0.0, 2.0])
    for t in (0.005, 0.010, 0.015, 0.020):
        tracker.on_gyro(t, rate)
    tracker.on_pose(0.010, np.eye(3))  # captured at 10 ms, arrives at 20 ms
    np.testing.assert_allclose(tracker.r, _rotation(rate, 0.010), atol=1e-15)


def _old_tracker_step(r: np.ndarray, omega: np.ndarray, dt: float) -> np.ndarray:
    """The tracker's step as it was, on numpy: ``r @ exp([ω]× dt)``."""
    return r @ _rotation(omega, dt)


@pytest.mark.parametrize("seed", range(3))
def test_the_tracker_on_floats_is_the_matrix_product(seed: int) -> None:
    """Poses every 5 ms, each captured 2–12 ms before it arrives, gyro samples every 5 ms at
    a few rad/s: the tracker's float products give the numpy path's attitude to 1e-12."""
    rng = np.random.default_rng(seed)
    tracker = AttitudeTracker()
    r_old: np.ndarray | None = None
    t_old = 0.0
    gyro: list[tuple[float, np.ndarray]] = []
    for k in range(1, 400):
        t = 0.005 * k + rng.uniform(-1e-4, 1e-4)
        omega = rng.normal(scale=2.0, size=3)
        got = tracker.on_gyro(t, tuple(omega.tolist()))
        gyro.append((t, omega))
        if r_old is not None and t > t_old:
            r_old, t_old = _old_tracker_step(r_old, omega, t - t_old), t
        if got is not None:
            assert r_old is not None
            np.testing.assert_allclose(np.reshape(got, (3, 3)), r_old, rtol=0, atol=1e-12)
        if k % 2 == 0:  # a pose, captured a little earlier, replayed over the gyro since
            t_c = t - rng.uniform(0.002, 0.012)
            q = rng.normal(size=4)
            r_pose = frames.quat_wxyz_to_matrix(q)
            tracker.on_pose(t_c, r_pose if k % 4 else tuple(r_pose.ravel().tolist()))
            r_old, t_old = r_pose, t_c
            for t_k, w in gyro[-64:]:
                if t_k > t_old:
                    r_old, t_old = _old_tracker_step(r_old, w, t_k - t_old), t_k
            assert tracker.r is not None
            np.testing.assert_allclose(tracker.r, r_old, rtol=0, atol=1e-12)


class OldTracker:
    """The attitude tracker as it was, on numpy matrices."""

    def __init__(self) -> None:
        self.r: np.ndarray | None = None
        self._t: float | None = None
        self._gyro: deque[tuple[float, np.ndarray]] = deque(maxlen=64)

    def on_pose(self, t: float, r_world_body: object) -> None:
        r = np.reshape(np.asarray(r_world_body, dtype=np.float64), (3, 3))
        for t_k, omega in [g for g in self._gyro if g[0] > t]:
            if t_k > t:
                r, t = r @ _rotation(omega, t_k - t), t_k
        self.r, self._t = r, t

    def on_gyro(self, t_s: float, omega_flu: np.ndarray) -> np.ndarray | None:
        self._gyro.append((t_s, omega_flu))
        if self.r is None or self._t is None:
            return None
        if t_s > self._t:
            self.r, self._t = self.r @ _rotation(omega_flu, t_s - self._t), t_s
        return self.r


class PerSampleSensing(Sensing):
    """:class:`Sensing` as it was before the filter ran once a period: a predict per IMU
    sample (numpy 3-vectors, an :class:`ImuSample`, a numpy tracker) and an update per pose
    as soon as the IMU has passed its capture."""

    def __init__(self) -> None:
        super().__init__()
        self.attitude = OldTracker()  # type: ignore[assignment]

    def on_imu(self, stamp_s: float, accel_frd: object, gyro_frd: object,
               t_arrival_s: float) -> None:  # fmt: skip
        frd_to_flu = np.array([1.0, -1.0, -1.0])
        t = self.clock.wall(stamp_s, t_arrival_s)
        gyro = np.asarray(gyro_frd) * frd_to_flu
        r_world_body = self.attitude.on_gyro(t, gyro)
        if r_world_body is None:
            self.counters["imu_before_mocap"] += 1
            return
        verdict = self.filter.predict(
            ImuSample(t, np.asarray(accel_frd) * frd_to_flu, gyro, r_world_body)
        )
        self.counters[f"imu_{verdict.value}"] += 1
        self._t_imu = max(self._t_imu, t)
        while self.pending and self.pending[0].t_capture_s <= self._t_imu:
            verdict = self.filter.update(self.pending.popleft())
            self.counters[f"mocap_{verdict.value}"] += 1

    def fuse(self) -> list[tuple[float, Verdict]]:
        return []


def test_imu_samples_as_floats_or_arrays_feed_the_same_filter() -> None:
    """The real PX4 path hands :meth:`Sensing.on_imu` tuples, a test's fake numpy arrays: the
    filter runs the same either way. Fused once a period, it tracks what a predict per sample
    and an update per pose gave to a fraction of the mocap's noise."""
    rng = np.random.default_rng(5)
    a, b, old = Sensing(), Sensing(), PerSampleSensing()
    gaps = []
    for k in range(600):
        t = 100.0 + 0.005 * k
        accel = rng.normal([0.0, 0.0, -9.81], 0.2)
        gyro = rng.normal(scale=0.3, size=3)
        if k % 2 == 0:
            pos = np.array([1.0, 2.0, 1.5]) + rng.normal(scale=1e-3, size=3)
            quat = np.array([0.99, 0.01, -0.02, 0.1]) + rng.normal(scale=1e-3, size=4)
            pose = WirePose(1, t - 0.003 + 0.006 * (k % 4 == 0), pos, quat / np.linalg.norm(quat))
            for sensing in (a, b, old):
                sensing.on_mocap(pose, t)
        a.on_imu(t, tuple(accel.tolist()), tuple(gyro.tolist()), t + 0.001)
        b.on_imu(t, accel, gyro, t + 0.001)
        old.on_imu(t, accel, gyro, t + 0.001)
        if k % 2 == 1:  # the top of a 10 ms period
            assert a.fuse() == b.fuse()
            if a.filter.initialised and old.filter.initialised:
                gaps.append(a.filter.estimate().position_m - old.filter.estimate().position_m)
    ea, eb = a.filter.estimate(), b.filter.estimate()
    np.testing.assert_array_equal(ea.position_m, eb.position_m)
    np.testing.assert_array_equal(ea.covariance, eb.covariance)
    assert a.counters == b.counters
    gap = np.linalg.norm(gaps[20:], axis=1)  # after the first 0.1 s
    assert gap.max() < 0.5e-3, gap.max()  # the mocap's noise is 1 mm a pose
    # Only the start differs: the first pose initialises the filter at the period's top, so
    # that period's IMU sample is before it, where a predict per sample had applied it.
    assert a.counters["imu_applied"] == old.counters["imu_applied"] - 1
    assert a.counters["mocap_applied"] == old.counters["mocap_applied"] > 250
    assert a.counters["imu_applied"] > 500 and a.counters["mocap_applied"] > 250
