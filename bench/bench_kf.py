"""Mocap + IMU Kalman filter step cost, per call (not a test; JSON).

    .venv/bin/python bench/bench_kf.py [--imu-rate-hz 1000] [--duration-s 55]

Feeds :class:`estimation.MocapImuFilter` a seeded flight (sines in position and attitude):
IMU at ``--imu-rate-hz``, mocap at 200 Hz with a latency uniform in 5–10 ms, in arrival order,
and times with ``perf_counter_ns``, after a 1 s warm-up:

* ``predict``: one IMU sample (validation, trapezoid inputs, F/u/Q, P, history push);
* ``update``: one pose (validation, history search, step to the capture time, gate, gain,
  closed-form correction of the current and stored states; at 1 kHz with 5–10 ms latency
  that is 5–10 stored states);
* ``predict_plus_update``: a whole IMU tick on which one pose arrived (the usual worst
  tick); ticks on which two poses arrived (latency jitter) are reported apart.

Both predict backends are timed: ``numpy`` (the default) and ``filterpy``
(``KalmanFilter.predict``). Samples are built before timing; their construction is timed
separately (``imu_sample_new``, ``mocap_pose_new``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from estimation import ImuSample, KalmanConfig, MocapImuFilter, MocapPose, Verdict
from estimation.config import PredictBackend
from flightapp.model import dynamics, frames

sys.path.insert(0, str(Path(__file__).resolve().parent))
from timing import summary_us

Array = NDArray[np.float64]
MOCAP_RATE_HZ = 200
WARMUP_S = 1.0


def flight(duration_s: float, imu_rate_hz: int) -> tuple[list[ImuSample], list[MocapPose]]:
    """Seeded sensor streams of a sine flight: ±0.4 m, ±0.15 rad tilt, yaw ±1 rad. Mocap
    capture times are offset from the IMU grid by 0.37 ms (independent clocks), so every
    pose needs the partial step to its capture time."""
    rng = np.random.default_rng(0)
    w, ph = 2.0 * np.pi * rng.uniform(0.2, 0.8, (2, 3)), rng.uniform(0, 2 * np.pi, (2, 3))
    amp_p, amp_r = np.array([0.4, 0.4, 0.2]), np.array([0.15, 0.15, 1.0])

    def truth(t: Array) -> tuple[Array, Array, Array, Array]:
        arg_p, arg_r = t[:, None] * w[0] + ph[0], t[:, None] * w[1] + ph[1]
        acc = -amp_p * w[0] ** 2 * np.sin(arg_p)
        return amp_p * np.sin(arg_p), acc, amp_r * np.sin(arg_r), amp_r * w[1] * np.cos(arg_r)

    t = np.arange(round(duration_s * imu_rate_hz)) / imu_rate_hz
    _, acc, rho, rho_dot = truth(t)
    rot = frames.euler_to_matrix(rho)
    gravity, bias = np.array([0.0, 0.0, -9.8]), np.array([0.15, -0.1, 0.2])
    f_body = np.einsum("nji,nj->ni", rot, acc - gravity) + bias
    f_body += rng.normal(0.0, 0.1, f_body.shape)
    gyro = dynamics.body_rates(dynamics.EulerTrig.of(rho), rho_dot)
    gyro += rng.normal(0.0, 0.005, gyro.shape)
    imu = [ImuSample(t[k], f_body[k], gyro[k], rot[k]) for k in range(t.size)]
    t_c = np.arange(0.00037, duration_s - 0.02, 1.0 / MOCAP_RATE_HZ)
    pos_c, _, rho_c, _ = truth(t_c)
    quat = frames.matrix_to_quat_wxyz(frames.euler_to_matrix(rho_c))
    noisy = pos_c + rng.normal(0.0, 0.001, pos_c.shape)
    t_a = t_c + rng.uniform(0.005, 0.010, t_c.size)
    poses = [MocapPose(t_c[k], t_a[k], noisy[k], quat[k]) for k in range(t_c.size)]
    return imu, poses


def ticks(imu: list[ImuSample], poses: list[MocapPose]) -> list[tuple[ImuSample, list[MocapPose]]]:
    """Each IMU sample with the poses that arrived since the previous sample."""
    out: list[tuple[ImuSample, list[MocapPose]]] = []
    k = 0
    for sample in imu:
        arrived = []
        while k < len(poses) and poses[k].t_arrival_s <= sample.t_s:
            arrived.append(poses[k])
            k += 1
        out.append((sample, arrived))
    return out


def time_backend(
    backend: PredictBackend, schedule: list[tuple[ImuSample, list[MocapPose]]]
) -> dict[str, float]:
    kf = MocapImuFilter(KalmanConfig(predict_backend=backend))
    clock = time.perf_counter_ns
    predict_us: list[float] = []
    update_us: list[float] = []
    tick_us: list[float] = []
    busy_tick_us: list[float] = []
    not_applied = 0
    for sample, arrived in schedule:
        start = clock()
        kf.predict(sample)
        tick = [clock() - start]
        for pose in arrived:
            start = clock()
            verdict = kf.update(pose)
            tick.append(clock() - start)
            not_applied += verdict is not Verdict.APPLIED and sample.t_s >= WARMUP_S
        if sample.t_s < WARMUP_S:
            continue
        predict_us.append(tick[0] / 1e3)
        update_us += [t / 1e3 for t in tick[1:]]
        if arrived:
            (tick_us if len(arrived) == 1 else busy_tick_us).append(sum(tick) / 1e3)
    report = {f"{backend}_predict_calls": float(len(predict_us))}
    report |= {f"{backend}_update_calls": float(len(update_us))}
    report |= summary_us(f"{backend}_predict", np.array(predict_us))
    report |= summary_us(f"{backend}_update", np.array(update_us))
    report |= summary_us(f"{backend}_predict_plus_update", np.array(tick_us))
    report[f"{backend}_ticks_with_two_poses"] = float(len(busy_tick_us))
    if busy_tick_us:
        report |= summary_us(f"{backend}_predict_plus_two_updates", np.array(busy_tick_us))
    report[f"{backend}_poses_not_applied"] = float(not_applied)
    report[f"{backend}_health_ok"] = float(kf.health(kf.estimate().t_s).ok)
    return report


def time_construction(imu: list[ImuSample], poses: list[MocapPose]) -> dict[str, float]:
    n = 10000
    clock = time.perf_counter_ns
    s, p = imu[0], poses[0]
    samples = np.empty(n)
    for k in range(n):
        start = clock()
        ImuSample(s.t_s, s.accel_body_m_s2, s.gyro_body_rad_s, s.r_world_body)
        samples[k] = (clock() - start) / 1e3
    report = summary_us("imu_sample_new", samples)
    for k in range(n):
        start = clock()
        MocapPose(p.t_capture_s, p.t_arrival_s, p.position_m, p.quat_wxyz)
        samples[k] = (clock() - start) / 1e3
    return report | summary_us("mocap_pose_new", samples)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--imu-rate-hz", type=int, default=1000, choices=[250, 500, 1000])
    parser.add_argument("--duration-s", type=float, default=55.0)
    args = parser.parse_args()
    imu, poses = flight(args.duration_s, args.imu_rate_hz)
    schedule = ticks(imu, poses)
    report: dict[str, object] = {
        "imu_rate_hz": args.imu_rate_hz,
        "mocap_rate_hz": MOCAP_RATE_HZ,
        "mocap_latency_s": [0.005, 0.010],
        "goal_predict_plus_update_p99_us": 100,
    }
    for backend in ("numpy", "filterpy"):
        report |= time_backend(backend, schedule)
    report |= time_construction(imu, poses)
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
