"""Mocap + IMU Kalman filter against simulated truth (acceptance criteria of issue 5).

Truth comes from the project's plant (``flightapp.model.dynamics.rk4_step`` at 1 kHz) flown by the
PX4-style PID baseline along seeded sine references, so the drone moves tens of cm with real
accelerations and tilt. The IMU's specific force is the plant's own: ``f = Rᵀ (a − g_vec)``
with ``a`` the plant derivative at the sample. The 60 s covariance run uses a closed-form
trajectory instead (exact and vectorised; positive definiteness does not depend on flight
physics), with the same sensor models. Every draw is seeded.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
from filterpy.common import Q_continuous_white_noise
from filterpy.kalman import KalmanFilter
from numpy.typing import NDArray

from estimation import (
    FilterNotInitialisedError,
    ImuSample,
    KalmanConfig,
    KalmanConfigError,
    MeasurementShapeError,
    MocapImuFilter,
    MocapPose,
    Verdict,
    model,
)
from estimation.history import StateHistory
from estimation.kalman import largest_eigenvalue_sym3
from estimation.measurements import yaw_of_quat_wxyz
from flightapp.control.mapping import MappingLimits, attitude_thrust_from_accel
from flightapp.control.pid import AttitudePid, AttitudePidGains, PositionPid, PositionPidGains
from flightapp.model import dynamics, frames
from flightapp.model.frames import wrap_angle

Array = NDArray[np.float64]
Index = NDArray[np.intp]

G_VEC = np.array([0.0, 0.0, -9.8])
IDENTITY_QUAT = np.array([1.0, 0.0, 0.0, 0.0])
TRUTH_RATE_HZ = 1000
CONTROL_DIVIDER = 4  # PID at 250 Hz
SETTLE_S = 2.0  # errors are scored after this


# ---------------------------------------------------------------- truth


@dataclass(frozen=True)
class Truth:
    """Truth at ``TRUTH_RATE_HZ``: time (T,), position/velocity/acceleration (T, 3) world,
    Euler ZYX ``rho`` (T, 3) and body rates ``omega`` (T, 3)."""

    t_s: Array
    pos: Array
    vel: Array
    acc: Array
    rho: Array
    omega: Array

    @property
    def rot(self) -> Array:
        return frames.euler_to_matrix(self.rho)


def sine_reference(t_s: float, amp: Array, freq: Array, phase: Array) -> tuple[Array, ...]:
    """Position, velocity, acceleration of ``Σ amp sin(2π f t + φ)`` per axis (rows 0-2)."""
    w = 2.0 * np.pi * freq
    arg = w * t_s + phase
    return amp * np.sin(arg), amp * w * np.cos(arg), -amp * w * w * np.sin(arg)


@functools.cache
def plant_flight(duration_s: float, seed: int) -> Truth:
    """Closed-loop flight of the plant along seeded sines (±0.3 m, 0.3-0.6 Hz; yaw ±0.5 rad)."""
    rng = np.random.default_rng(seed)
    params = dynamics.VehicleParams()
    amp = np.array([0.3, 0.3, 0.15])
    freq = rng.uniform(0.3, 0.6, 3)
    phase = rng.uniform(0.0, 2.0 * np.pi, 3)
    pos_pid, att_pid = PositionPid(PositionPidGains(), 1), AttitudePid(AttitudePidGains(), 1)
    n = round(duration_s * TRUTH_RATE_HZ)
    dt = 1.0 / TRUTH_RATE_HZ
    x = dynamics.hover_state(sine_reference(0.0, amp, freq, phase)[0][None, :])
    x[0, 3:6] = sine_reference(0.0, amp, freq, phase)[1]
    states = np.empty((n, dynamics.STATE_SIZE))
    thrust, torque = np.empty(n), np.empty((n, 3))
    zeros = np.zeros((1, 3))
    for k in range(n):
        t = k * dt
        if k % CONTROL_DIVIDER == 0:
            p_r, v_r, a_r = sine_reference(t, amp, freq, phase)
            acc = pos_pid.step(x[:, :3], x[:, 3:6], p_r[None], v_r[None], a_r[None], 4 * dt)
            yaw = np.array([0.5 * math.sin(2.0 * math.pi * 0.2 * t)])
            rho_d, u_f = attitude_thrust_from_accel(
                acc, yaw, params.mass_kg, params.gravity_m_s2, MappingLimits()
            )
            tau = att_pid.step(x[:, 6:9], x[:, 9:12], rho_d, zeros, params.inertia, 4 * dt)
            inputs = dynamics.PlantInputs(u_f, tau, zeros, zeros, np.zeros(1))
        states[k] = x[0]
        thrust[k], torque[k] = inputs.thrust_n[0], inputs.torque_n_m[0]
        x = dynamics.rk4_step(params, x, inputs, dt)
    held = dynamics.PlantInputs(thrust, torque, np.zeros((n, 3)), np.zeros((n, 3)), np.zeros(n))
    # The plant is vectorised over drones: one call gives ẋ at every sample (inputs held).
    acc_world = dynamics.derivative(params, states, held)[:, 3:6]
    return Truth(
        np.arange(n, dtype=np.float64) * dt,
        states[:, :3],
        states[:, 3:6],
        acc_world,
        states[:, 6:9],
        states[:, 9:],
    )


@functools.cache
def closed_form_flight(duration_s: float, seed: int) -> Truth:
    """Sines in position and attitude, exact derivatives; ``ω = W(ρ)⁻¹ ρ̇``; yaw about π."""
    rng = np.random.default_rng(seed)
    t = np.arange(round(duration_s * TRUTH_RATE_HZ)) / TRUTH_RATE_HZ
    w = 2.0 * np.pi * rng.uniform(0.2, 0.8, (2, 3))
    ph = rng.uniform(0.0, 2.0 * np.pi, (2, 3))
    amp_p, amp_r = np.array([0.4, 0.4, 0.2]), np.array([0.15, 0.15, 1.0])
    arg_p, arg_r = t[:, None] * w[0] + ph[0], t[:, None] * w[1] + ph[1]
    # Yaw swings ±1 rad about π, so it crosses the ±π seam both ways.
    rho, rho_dot = amp_r * np.sin(arg_r) + [0.0, 0.0, np.pi], amp_r * w[1] * np.cos(arg_r)
    return Truth(
        t,
        amp_p * np.sin(arg_p),
        amp_p * w[0] * np.cos(arg_p),
        -amp_p * w[0] ** 2 * np.sin(arg_p),
        rho,
        dynamics.body_rates(dynamics.EulerTrig.of(rho), rho_dot),
    )


# ---------------------------------------------------------------- sensors


@dataclass(frozen=True)
class Sensors:
    """IMU: per-sample σ at its rate (0.1 m/s² at 1 kHz = 0.05 at 250 Hz, one density), a
    constant bias; mocap at 200 Hz, σ 1 mm / 2 mrad, latency uniform in ``latency_s``."""

    imu_rate_hz: int = 1000
    accel_density: float = 0.1 / math.sqrt(1000.0)
    gyro_density: float = 0.005 / math.sqrt(1000.0)
    accel_bias: tuple[float, float, float] = (0.15, -0.1, 0.2)
    gyro_bias_z: float = 0.01
    mocap_rate_hz: int = 200
    mocap_sigma_m: float = 0.001
    mocap_yaw_sigma_rad: float = 0.002
    latency_s: tuple[float, float] = (0.005, 0.010)


def imu_stream(
    truth: Truth, sensors: Sensors, seed: int, bias_step: Callable[[Array], Array] | None = None
) -> tuple[Index, list[ImuSample]]:
    """Truth indices and samples; ``bias_step(t)`` (T, 3) is added to the constant bias."""
    rng = np.random.default_rng(seed)
    idx = np.arange(0, truth.t_s.size, TRUTH_RATE_HZ // sensors.imu_rate_hz)
    rot = truth.rot[idx]
    bias = np.asarray(sensors.accel_bias) + (
        0.0 if bias_step is None else bias_step(truth.t_s[idx])
    )
    f_body = np.einsum("nji,nj->ni", rot, truth.acc[idx] - G_VEC) + bias
    root_rate = math.sqrt(sensors.imu_rate_hz)
    f_body += rng.normal(0.0, sensors.accel_density * root_rate, f_body.shape)
    gyro = truth.omega[idx] + rng.normal(0.0, sensors.gyro_density * root_rate, (idx.size, 3))
    gyro[:, 2] += sensors.gyro_bias_z
    samples = [ImuSample(truth.t_s[i], f_body[k], gyro[k], rot[k]) for k, i in enumerate(idx)]
    return idx, samples


def mocap_stream(truth: Truth, sensors: Sensors, seed: int) -> tuple[Index, list[MocapPose]]:
    """Truth indices of the captures and the poses (capture order)."""
    rng = np.random.default_rng(seed)
    idx = np.arange(0, truth.t_s.size, TRUTH_RATE_HZ // sensors.mocap_rate_hz)
    pos = truth.pos[idx] + rng.normal(0.0, sensors.mocap_sigma_m, (idx.size, 3))
    rho = truth.rho[idx].copy()
    rho[:, 2] += rng.normal(0.0, sensors.mocap_yaw_sigma_rad, idx.size)
    quat = frames.matrix_to_quat_wxyz(frames.euler_to_matrix(rho))
    latency = rng.uniform(*sensors.latency_s, idx.size)
    t_c = truth.t_s[idx]
    poses = [MocapPose(t_c[k], t_c[k] + latency[k], pos[k], quat[k]) for k in range(idx.size)]
    return idx, poses


# ---------------------------------------------------------------- running


@dataclass(frozen=True)
class Run:
    """The filter's real-time estimate after each IMU sample, against truth at that sample."""

    kf: MocapImuFilter
    t_s: Array
    pos_err: Array
    vel_err: Array
    yaw_err: Array
    verdicts: dict[int, Verdict]  # pose index → verdict

    def rms(self, err: Array, t0: float = SETTLE_S, t1: float = math.inf) -> float:
        sel = (self.t_s >= t0) & (self.t_s < t1)
        return float(np.sqrt(np.mean(np.sum(err[sel] ** 2, axis=1))))

    def max_norm(self, err: Array, t0: float, t1: float) -> float:
        sel = (self.t_s >= t0) & (self.t_s < t1)
        return float(np.linalg.norm(err[sel], axis=1).max())


def events(imu: Sequence[ImuSample], poses: Sequence[MocapPose]) -> Iterator[tuple[int, int]]:
    """(kind, index) in arrival order: kind 0 is IMU (arrives at t_s), 1 a pose; IMU first
    on ties."""
    keyed = [(s.t_s, 0, k) for k, s in enumerate(imu)]
    keyed += [(p.t_arrival_s, 1, k) for k, p in enumerate(poses)]
    for _, kind, k in sorted(keyed):
        yield kind, k


def run_filter(
    truth: Truth,
    imu: tuple[Index, list[ImuSample]],
    poses: Sequence[MocapPose],
    config: KalmanConfig | None = None,
    on_step: Callable[[MocapImuFilter], None] | None = None,
) -> Run:
    kf = MocapImuFilter(config)
    idx, samples = imu
    ts, pos_err, vel_err, yaw_err, verdicts = [], [], [], [], {}
    for kind, k in events(samples, poses):
        if kind == 1:
            verdicts[k] = kf.update(poses[k])
            continue
        if kf.predict(samples[k]) is not Verdict.APPLIED:
            continue
        est = kf.estimate()
        ts.append(est.t_s)
        pos_err.append(est.position_m - truth.pos[idx[k]])
        vel_err.append(est.velocity_m_s - truth.vel[idx[k]])
        yaw_err.append(wrap_angle(np.array([est.yaw_rad - truth.rho[idx[k], 2]])))
        if on_step is not None:
            on_step(kf)
    t_arr, p_arr, v_arr, y_arr = (np.array(a) for a in (ts, pos_err, vel_err, yaw_err))
    return Run(kf, t_arr, p_arr, v_arr, y_arr, verdicts)


FLIGHT_S = 10.0


def flight() -> Truth:
    return plant_flight(FLIGHT_S, seed=1)


@functools.cache
def streams(
    imu_rate_hz: int, **kw: Any
) -> tuple[tuple[Index, list[ImuSample]], Index, list[MocapPose]]:
    """IMU and mocap of :func:`flight` with :class:`Sensors` overridden by ``kw`` (cached:
    callers must not edit the lists)."""
    sensors = dataclasses.replace(Sensors(imu_rate_hz=imu_rate_hz), **kw)
    imu = imu_stream(flight(), sensors, seed=2)
    idx, poses = mocap_stream(flight(), sensors, seed=3)
    return imu, idx, poses


@functools.cache
def default_run(imu_rate_hz: int) -> Run:
    imu, _, poses = streams(imu_rate_hz)
    return run_filter(flight(), imu, poses)


def finite_difference_velocity_rms(truth: Truth, idx: Index, poses: Sequence[MocapPose]) -> float:
    """RMS error of the mocap velocity by differences, against truth at the interval midpoint
    (the fairest time for a difference), after ``SETTLE_S``."""
    pos = np.array([p.position_m for p in poses])
    t_c = np.array([p.t_capture_s for p in poses])
    v = np.diff(pos, axis=0) / np.diff(t_c)[:, None]
    mid = 0.5 * (truth.vel[idx[1:]] + truth.vel[idx[:-1]])
    err = (v - mid)[t_c[1:] >= SETTLE_S]
    return float(np.sqrt(np.mean(np.sum(err**2, axis=1))))


def replace_poses(
    poses: Sequence[MocapPose], change: Callable[[MocapPose], MocapPose | None]
) -> list[MocapPose]:
    """``change(pose)`` for each pose; ``None`` drops it."""
    out = (change(p) for p in poses)
    return [p for p in out if p is not None]


def during(t0: float, t1: float) -> Callable[[MocapPose], bool]:
    return lambda p: t0 <= p.t_capture_s < t1


# ---------------------------------------------------------------- acceptance criteria


@pytest.mark.parametrize("imu_rate_hz", [250, 1000])
def test_accuracy_against_the_plant(imu_rate_hz: int) -> None:
    """Criteria 1 and 2, plus bias convergence and yaw, at two IMU rates."""
    run = default_run(imu_rate_hz)
    _, idx, poses = streams(imu_rate_hz)
    fd_rms = finite_difference_velocity_rms(flight(), idx, poses)
    vel_rms = run.rms(run.vel_err)
    assert vel_rms <= 0.5 * fd_rms, (vel_rms, fd_rms)
    assert vel_rms <= 0.05, vel_rms
    assert run.rms(run.pos_err) <= 0.005, run.rms(run.pos_err)
    assert run.rms(run.yaw_err) <= 0.003, run.rms(run.yaw_err)
    est = run.kf.estimate()
    np.testing.assert_allclose(est.accel_bias_body_m_s2, Sensors().accel_bias, atol=0.01)
    assert abs(est.gyro_bias_z_rad_s - Sensors().gyro_bias_z) < 0.002
    health = run.kf.health(est.t_s)
    assert health.ok, health.reasons
    assert 1.5 < health.nis_mean < 6.0  # consistent: the mean of χ²(3) is 3
    counts = health.counts
    assert counts.mocap_accepted >= 0.99 * len(poses)
    assert counts.imu_applied + counts.imu_ignored_uninitialised == len(streams(imu_rate_hz)[0][1])


def test_bias_estimate_converges_from_zero() -> None:
    """The bias error falls from its initial 0.27 m/s² (norm) to under 0.01 within 3 s."""
    imu, _, poses = streams(250)
    bias = np.asarray(Sensors().accel_bias)
    errors: list[tuple[float, float]] = []

    def record(kf: MocapImuFilter) -> None:
        est = kf.estimate()
        errors.append((est.t_s, float(np.linalg.norm(est.accel_bias_body_m_s2 - bias))))

    run_filter(flight(), imu, poses, on_step=record)
    t, err = np.array(errors).T
    assert err[0] > 0.25
    assert err[(t > 3.0)].max() < 0.01, err[(t > 3.0)].max()


def test_half_second_dropout_coasts_within_10_cm_and_reports_it() -> None:
    """Criterion 3: no pose for 0.5 s; the filter coasts on the IMU with growing covariance."""
    imu, _, poses = streams(250)
    t0, t1 = 6.0, 6.5
    kept = replace_poses(poses, lambda p: None if during(t0, t1)(p) else p)
    sigma: dict[str, float] = {}

    def record(kf: MocapImuFilter) -> None:
        t = kf.estimate().t_s
        if t0 - 0.004 < t <= t0:
            sigma["before"] = kf.health(t).position_sigma_m
        if t1 - 0.004 < t <= t1:
            sigma["after"] = kf.health(t).position_sigma_m
            assert not kf.health(t).ok
            assert "no accepted mocap" in kf.health(t).reasons[0]

    run = run_filter(flight(), imu, kept, on_step=record)
    assert run.max_norm(run.pos_err, t0, t1) < 0.1
    assert run.max_norm(run.pos_err, t0, t1) < 0.01  # in fact a few mm
    assert sigma["after"] > 3.0 * sigma["before"], sigma
    assert run.rms(run.pos_err, t1 + 0.05, t1 + 1.0) < 0.005
    assert run.kf.health(run.t_s[-1]).ok


def test_half_metre_jump_is_gated_and_leaves_the_state_untouched() -> None:
    """Criterion 4: three consecutive poses 0.5 m off are rejected; the run equals one where
    those poses never arrived, bit for bit."""
    imu, _, poses = streams(250)
    bad = during(8.0, 8.015)
    offset = np.array([0.5, 0.0, 0.0])
    jumped = replace_poses(
        poses, lambda p: dataclasses.replace(p, position_m=p.position_m + offset) if bad(p) else p
    )
    jump_run = run_filter(flight(), imu, jumped)
    missing_run = run_filter(flight(), imu, replace_poses(poses, lambda p: None if bad(p) else p))
    rejected = [k for k, p in enumerate(jumped) if bad(p)]
    assert len(rejected) == 3
    assert all(jump_run.verdicts[k] is Verdict.REJECTED_GATE for k in rejected)
    assert jump_run.kf.counts.mocap_rejected_gate == missing_run.kf.counts.mocap_rejected_gate + 3
    np.testing.assert_array_equal(jump_run.pos_err, missing_run.pos_err)
    np.testing.assert_array_equal(
        jump_run.kf.estimate().covariance, missing_run.kf.estimate().covariance
    )
    assert jump_run.max_norm(jump_run.pos_err, 8.0, 8.5) < 0.005


def test_covariance_growth_widens_the_gate_so_the_filter_reacquires() -> None:
    """After a 3 s dropout the drift exceeds what the gate allows in normal operation, yet the
    first pose after it is accepted because P has grown; then the error is back to mm."""
    imu, _, poses = streams(250)
    t0, t1 = 5.0, 8.0
    kept = replace_poses(poses, lambda p: None if during(t0, t1)(p) else p)
    gate_radius: dict[str, float] = {}
    chi2, r_var = KalmanConfig().gate_chi2_position, Sensors().mocap_sigma_m ** 2

    def record(kf: MocapImuFilter) -> None:
        t = kf.estimate().t_s
        if t0 - 0.004 < t <= t0:
            gate_radius["normal"] = math.sqrt(chi2 * (kf.health(t).position_sigma_m ** 2 + r_var))

    def report(kf: MocapImuFilter) -> None:
        record(kf)
        t = kf.estimate().t_s
        if t1 - 0.004 < t <= t1:
            reasons = kf.health(t).reasons
            assert [r.split(" ")[0] for r in reasons] == ["no", "position"], reasons

    config = KalmanConfig(health_max_position_sigma_m=0.01)
    run = run_filter(flight(), imu, kept, config, on_step=report)
    drift = float(np.linalg.norm(run.pos_err[np.searchsorted(run.t_s, t1)]))
    assert drift > 2.0 * gate_radius["normal"], (drift, gate_radius)
    first_after = next(k for k, p in enumerate(kept) if p.t_capture_s >= t1)
    assert run.verdicts[first_after] is Verdict.APPLIED
    assert run.rms(run.pos_err, t1 + 0.1, t1 + 1.5) < 0.005


def bias_step_after(t0: float, step: float) -> Callable[[Array], Array]:
    return lambda t: np.outer(t >= t0, [step, 0.0, 0.0])


@pytest.mark.parametrize("reset_after", [None, 10])
def test_persistent_inconsistency_is_reported_and_reset_only_when_configured(
    reset_after: int | None,
) -> None:
    """An accelerometer bias step of 0.3 m/s² during a 3 s dropout (beyond the bias walk the
    model allows) leaves the filter ~1 m off: every later pose is gated. Health says so;
    with ``reset_after_rejections`` the position is re-initialised and the filter recovers."""
    t0, t1 = 5.0, 8.0
    truth = flight()
    imu = imu_stream(truth, Sensors(imu_rate_hz=250), seed=2, bias_step=bias_step_after(t0, 0.3))
    _, poses = mocap_stream(truth, Sensors(), seed=3)
    kept = replace_poses(poses, lambda p: None if during(t0, t1)(p) else p)
    run = run_filter(truth, imu, kept, KalmanConfig(reset_after_rejections=reset_after))
    health = run.kf.health(run.t_s[-1])
    if reset_after is None:
        assert not health.ok
        assert any("consecutive gated poses" in r for r in health.reasons), health.reasons
        assert health.counts.resets == 0
        assert health.counts.mocap_rejected_gate > 300
        assert run.max_norm(run.pos_err, t1, FLIGHT_S) > 0.5
    else:
        assert health.ok, health.reasons
        assert health.counts.resets == 1
        assert run.rms(run.pos_err, t1 + 1.0, FLIGHT_S) < 0.005
        est = run.kf.estimate()
        np.testing.assert_allclose(
            est.accel_bias_body_m_s2,
            np.asarray(Sensors().accel_bias) + np.array([0.3, 0.0, 0.0]),
            atol=0.02,
        )


def test_latency_compensation_beats_fusing_at_arrival() -> None:
    """10 ms latency in real motion: fusing at the capture time (history) against a filter that
    takes the arrival time as the capture time. Both ungated, so only latency differs."""
    imu, _, poses = streams(250, latency_s=(0.010, 0.010))
    naive = [dataclasses.replace(p, t_capture_s=p.t_arrival_s) for p in poses]
    open_gate = KalmanConfig(gate_chi2_position=1e12, gate_chi2_yaw=1e12)
    compensated = run_filter(flight(), imu, poses, open_gate)
    at_arrival = run_filter(flight(), imu, naive, open_gate)
    assert compensated.rms(compensated.pos_err) < 0.001
    assert at_arrival.rms(at_arrival.pos_err) > 5.0 * compensated.rms(compensated.pos_err)
    assert at_arrival.rms(at_arrival.vel_err) > 5.0 * compensated.rms(compensated.vel_err)


def test_covariance_stays_symmetric_positive_definite_over_60_s() -> None:
    """Criterion 5: 60 s (closed-form flight, 250 Hz IMU) with random dropouts and outliers."""
    truth = closed_form_flight(60.0, seed=11)
    sensors = Sensors(imu_rate_hz=250)
    rng = np.random.default_rng(12)
    _, poses = mocap_stream(truth, sensors, seed=13)
    gaps = [(t, t + rng.uniform(0.2, 2.0)) for t in rng.uniform(2.0, 58.0, 8)]
    outlier = rng.random(len(poses)) < 0.01

    def change(k_pose: tuple[int, MocapPose]) -> MocapPose | None:
        k, p = k_pose
        if any(during(a, b)(p) for a, b in gaps):
            return None
        return dataclasses.replace(p, position_m=p.position_m + 0.3) if outlier[k] else p

    kept = [q for q in map(change, enumerate(poses)) if q is not None]
    worst = {"asym": 0.0, "min_eig": math.inf}

    def check(kf: MocapImuFilter) -> None:
        if kf.counts.imu_applied % 25:
            return
        p = kf.estimate().covariance
        worst["asym"] = max(worst["asym"], float(np.abs(p - p.T).max() / np.abs(p).max()))
        np.linalg.cholesky(p)  # raises unless positive definite
        worst["min_eig"] = min(worst["min_eig"], float(np.linalg.eigvalsh(p).min()))

    run = run_filter(truth, imu_stream(truth, sensors, seed=14), kept, on_step=check)
    assert worst["asym"] < 1e-12, worst
    assert worst["min_eig"] > 0.0, worst
    assert run.kf.counts.mocap_rejected_gate >= outlier.sum() * 0.5
    assert run.rms(run.pos_err) < 0.005
    assert run.rms(run.yaw_err) < 0.003
    assert run.kf.counts.yaw_rejected_gate < 0.005 * len(kept)


# ---------------------------------------------------------------- rejections and counts


def feed(
    kf: MocapImuFilter, samples: Sequence[ImuSample], poses: Sequence[MocapPose], until_s: float
) -> None:
    """Everything that arrives before ``until_s``, in arrival order."""
    for kind, k in events(samples, poses):
        if kind == 0 and samples[k].t_s < until_s:
            kf.predict(samples[k])
        elif kind == 1 and poses[k].t_arrival_s < until_s:
            kf.update(poses[k])


def started_filter(
    config: KalmanConfig | None = None,
) -> tuple[MocapImuFilter, list[ImuSample], list[MocapPose]]:
    """A filter fed the first second of the flight (250 Hz IMU), plus the rest of the streams."""
    (_, samples), _, poses = streams(250)
    kf = MocapImuFilter(config)
    feed(kf, samples, poses, 1.0)
    t_now = kf.estimate().t_s
    return kf, [s for s in samples if s.t_s > t_now], [p for p in poses if p.t_arrival_s >= 1.0]


def assert_same_state(kf: MocapImuFilter, before: object) -> None:
    after = kf.estimate()
    assert isinstance(before, type(after))
    for f in dataclasses.fields(after):
        np.testing.assert_array_equal(getattr(after, f.name), getattr(before, f.name))


def test_stale_and_out_of_order_measurements_are_rejected_and_counted() -> None:
    kf, samples, poses = started_filter()
    t_now = kf.estimate().t_s
    last, before = kf.estimate(), kf.counts
    template = poses[0]

    def pose_at(t_c: float) -> MocapPose:
        return dataclasses.replace(template, t_capture_s=t_c, t_arrival_s=t_now)

    history_s = KalmanConfig().history_len / 250
    assert kf.update(pose_at(t_now - history_s - 0.01)) is Verdict.REJECTED_TOO_OLD
    assert kf.update(pose_at(t_now - 0.02)) is Verdict.REJECTED_OUT_OF_ORDER  # before last accepted
    assert kf.update(pose_at(t_now + 0.1)) is Verdict.REJECTED_OUT_OF_ORDER  # far ahead of the IMU
    assert kf.predict(dataclasses.replace(samples[0], t_s=t_now)) is Verdict.REJECTED_OUT_OF_ORDER
    assert_same_state(kf, last)
    counts = kf.counts
    assert counts.mocap_rejected_too_old == before.mocap_rejected_too_old + 1
    assert counts.mocap_rejected_out_of_order == before.mocap_rejected_out_of_order + 2
    assert counts.imu_rejected_out_of_order == before.imu_rejected_out_of_order + 1
    # A capture just ahead of the newest IMU sample is fused at that sample's time.
    assert kf.update(pose_at(t_now + 0.002)) is Verdict.APPLIED


def test_a_yaw_outlier_is_dropped_while_its_position_is_fused() -> None:
    kf, samples, poses = started_filter()
    for sample in samples[:2]:
        kf.predict(sample)
    prior = kf.estimate()
    pose = poses[0]
    q = frames.matrix_to_quat_wxyz(frames.quat_wxyz_to_matrix(pose.quat_wxyz) @ rot_z(0.3))
    assert kf.update(dataclasses.replace(pose, quat_wxyz=q)) is Verdict.APPLIED
    post = kf.estimate()
    assert kf.counts.yaw_rejected_gate == 1
    assert post.yaw_rad == prior.yaw_rad
    assert not np.array_equal(post.position_m, prior.position_m)


def rot_z(angle: float) -> Array:
    return frames.euler_to_matrix(np.array([0.0, 0.0, angle]))


def test_an_overconfident_mocap_noise_shows_as_a_high_mean_nis() -> None:
    """The filter told σ = 0.3 mm while the mocap has 1 mm: health flags the inconsistency."""
    imu, _, poses = streams(250)
    cut = [p for p in poses if p.t_capture_s < 4.0]
    run = run_filter(flight(), imu, cut, KalmanConfig(mocap_position_sigma_m=0.0003))
    health = run.kf.health(run.t_s[np.searchsorted(run.t_s, 4.0)])
    assert health.nis_mean > KalmanConfig().health_max_nis_mean
    assert any("mean NIS" in r for r in health.reasons), health.reasons


def test_a_pose_older_than_the_history_is_rejected_even_when_in_order() -> None:
    """With a short history, a 10 ms latency reaches past it at 1 kHz: every pose is too old."""
    imu, _, poses = streams(1000, latency_s=(0.010, 0.010))
    run = run_filter(flight(), imu, poses[:200], KalmanConfig(history_len=8))
    counts = run.kf.counts
    assert counts.mocap_accepted == 1  # the initialising pose
    assert counts.mocap_rejected_too_old == 199


@pytest.mark.parametrize(
    "bad",
    [
        {"accel_body_m_s2": np.array([np.nan, 0.0, 9.8])},
        {"gyro_body_rad_s": np.array([0.0, np.inf, 0.0])},
        {"r_world_body": np.full((3, 3), np.nan)},
        {"t_s": math.nan},
    ],
)
def test_non_finite_imu_is_rejected_and_counted(bad: dict[str, Any]) -> None:
    kf, samples, _ = started_filter()
    last = kf.estimate()
    assert kf.predict(dataclasses.replace(samples[0], **bad)) is Verdict.REJECTED_INVALID
    assert_same_state(kf, last)
    assert kf.counts.imu_rejected_invalid == 1
    assert kf.predict(samples[1]) is Verdict.APPLIED  # skipping it, the next one applies


@pytest.mark.parametrize(
    "bad",
    [
        {"position_m": np.array([0.0, np.nan, 0.0])},
        {"quat_wxyz": np.array([np.nan, 0.0, 0.0, 1.0])},
        {"quat_wxyz": np.zeros(4)},
        {"t_capture_s": math.inf},
    ],
)
def test_invalid_pose_is_rejected_and_counted(bad: dict[str, Any]) -> None:
    kf, _, poses = started_filter()
    last = kf.estimate()
    assert kf.update(dataclasses.replace(poses[0], **bad)) is Verdict.REJECTED_INVALID
    assert_same_state(kf, last)
    assert kf.counts.mocap_rejected_invalid == 1
    fresh = MocapImuFilter()
    assert fresh.update(dataclasses.replace(poses[0], **bad)) is Verdict.REJECTED_INVALID
    assert not fresh.initialised


def test_before_the_first_pose_predict_is_ignored_and_estimate_refuses() -> None:
    (_, samples), _, poses = streams(250)
    kf = MocapImuFilter()
    assert kf.predict(samples[0]) is Verdict.IGNORED_UNINITIALISED
    with pytest.raises(FilterNotInitialisedError):
        kf.estimate()
    health = kf.health(0.0)
    assert not health.ok and not health.initialised
    assert health.reasons == ("not initialised",)
    assert kf.update(poses[0]) is Verdict.INITIALISED
    est = kf.estimate()
    np.testing.assert_array_equal(est.position_m, poses[0].position_m)
    np.testing.assert_array_equal(est.velocity_m_s, np.zeros(3))
    np.testing.assert_array_equal(est.accel_bias_body_m_s2, np.zeros(3))
    assert est.yaw_rad == pytest.approx(poses[0].yaw_rad)
    assert kf.counts.imu_ignored_uninitialised == 1


# ---------------------------------------------------------------- parameters and inputs


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("mocap_position_sigma_m", 0.0),
        ("accel_noise_m_s2_per_rthz", -0.01),
        ("accel_bias_walk_m_s3_per_rthz", math.nan),
        ("gyro_noise_rad_s_per_rthz", math.inf),
        ("gate_chi2_position", 0.0),
        ("gravity_m_s2", True),
        ("history_len", 1),
        ("history_len", 64.0),
        ("nis_window", 0),
        ("reset_after_rejections", 0),
        ("max_capture_lead_s", -0.001),
        ("predict_backend", "torch"),
    ],
)
def test_bad_config_values_raise_value_error_naming_the_field(name: str, value: object) -> None:
    with pytest.raises(ValueError, match=name) as err:
        KalmanConfig(**{name: value})  # type: ignore[arg-type]
    assert isinstance(err.value, KalmanConfigError)


def test_measurement_shapes_are_checked() -> None:
    r = np.eye(3)
    with pytest.raises(MeasurementShapeError, match="accel_body_m_s2"):
        ImuSample(0.0, np.zeros(2), np.zeros(3), r)
    with pytest.raises(MeasurementShapeError, match="r_world_body"):
        ImuSample(0.0, np.zeros(3), np.zeros(3), np.zeros(3))
    with pytest.raises(MeasurementShapeError, match="quat_wxyz"):
        MocapPose(0.0, 0.005, np.zeros(3), np.array([1.0, 0.0, 0.0]))
    pose = MocapPose(1.0, 1.007, np.array([0.0, 1.0, 2.0]), IDENTITY_QUAT)
    assert pose.latency_s == pytest.approx(0.007)
    sample = ImuSample.from_quat_wxyz(0.0, [0, 0, 9.8], [0, 0, 0], frames.matrix_to_quat_wxyz(r))
    np.testing.assert_allclose(sample.r_world_body, r)


# ---------------------------------------------------------------- numerics and equivalences


def test_history_keeps_the_newest_entries_in_order_across_compactions() -> None:
    hist = StateHistory(length=8, dim_x=2)
    hist.reset(0.0, np.zeros(2), np.eye(2))
    for k in range(1, 100):  # 100 entries through a buffer of 32: three compactions
        hist.push(float(k), np.full(2, float(k)), np.eye(2) * k, np.eye(2))
    assert len(hist) == 8
    live = slice(hist.lo, hist.newest + 1)
    np.testing.assert_array_equal(hist.x[live, 0], np.arange(92.0, 100.0))
    np.testing.assert_array_equal(hist.p[live, 1, 1], np.arange(92.0, 100.0))
    assert [hist.time_of(i) for i in range(hist.lo, hist.newest + 1)] == list(range(92, 100))
    assert hist.first_at_or_after(91.5) is None  # older than the history
    assert hist.first_at_or_after(92.0) == hist.lo
    assert hist.first_at_or_after(94.5) == hist.lo + 3
    assert hist.first_at_or_after(120.0) == hist.newest


def test_yaw_of_quaternion_matches_the_frames_module() -> None:
    rng = np.random.default_rng(21)
    rho = rng.uniform([-1.2, -1.2, -3.1], [1.2, 1.2, 3.1], (200, 3))
    q = frames.matrix_to_quat_wxyz(frames.euler_to_matrix(rho)) * rng.uniform(0.2, 5.0, (200, 1))
    yaw = np.array([yaw_of_quat_wxyz(qi) for qi in q])
    np.testing.assert_allclose(yaw, rho[:, 2], atol=1e-12)


def random_step_inputs(rng: np.random.Generator) -> Array:
    rot = frames.euler_to_matrix(rng.uniform(-0.5, 0.5, 3))
    terms = model.sample_terms(
        rot, rng.normal(0, 1, 3) + np.array([0.0, 0.0, 9.8]), rng.normal(0, 1, 3)
    )
    assert terms is not None
    return terms + model.gravity_terms(9.8)


def test_process_noise_is_filterpys_continuous_white_noise() -> None:
    cfg = KalmanConfig()
    basis = model.process_noise_basis(0.01, 0.002, 3e-4, 1e-4)
    dt = 0.004
    _, _, q = model.discretise(dt, random_step_inputs(np.random.default_rng(22)), basis)
    expected = Q_continuous_white_noise(2, dt, 0.01**2, block_size=3, order_by_dim=False)
    np.testing.assert_allclose(q[:6, :6], expected, rtol=1e-12, atol=0.0)
    np.testing.assert_allclose(np.diag(q)[6:], [0.002**2 * dt] * 3 + [3e-4**2 * dt, 1e-4**2 * dt])
    assert cfg.accel_noise_m_s2_per_rthz > 0.0


def test_model_step_is_exact_for_constant_inputs_and_inverts_in_closed_form() -> None:
    """Two part steps equal one whole step with the same inputs (so a sample inserted at a
    capture time, as the replay reference below does, leaves the trajectory unchanged) and
    :func:`model.transition_inverse` inverts any product of transitions exactly."""
    rng = np.random.default_rng(23)
    basis = model.process_noise_basis(0.01, 0.002, 3e-4, 1e-4)
    inputs = random_step_inputs(rng)
    x = rng.normal(size=model.STATE_SIZE)
    f1, u1, _ = model.discretise(0.003, inputs, basis)
    f2, u2, _ = model.discretise(0.001, inputs, basis)
    f, u, _ = model.discretise(0.004, inputs, basis)
    np.testing.assert_allclose(f1 @ (f2 @ x + u2) + u1, f @ x + u, atol=1e-14)
    phi = np.eye(model.STATE_SIZE)
    for _ in range(50):
        phi = model.discretise(rng.uniform(0.001, 0.01), random_step_inputs(rng), basis)[0] @ phi
    np.testing.assert_allclose(model.transition_inverse(phi), np.linalg.inv(phi), atol=1e-12)
    np.testing.assert_allclose(model.transition_inverse(phi) @ phi, np.eye(11), atol=1e-12)


def test_predict_integrates_the_trapezoid_of_two_samples() -> None:
    """Over one interval the acceleration is the mean of its two bounding samples."""
    kf = MocapImuFilter()
    level, still = np.eye(3), np.zeros(3)
    assert (
        kf.predict(ImuSample(0.0, np.array([0.0, 0.0, 9.8]), still, level))
        is Verdict.IGNORED_UNINITIALISED
    )
    assert kf.update(MocapPose(0.0, 0.005, np.zeros(3), IDENTITY_QUAT)) is Verdict.INITIALISED
    assert kf.predict(ImuSample(0.01, np.array([1.0, 0.0, 11.8]), still, level)) is Verdict.APPLIED
    est = kf.estimate()
    np.testing.assert_allclose(est.velocity_m_s, [0.005, 0.0, 0.01], atol=1e-15)
    np.testing.assert_allclose(est.position_m, 0.5 * 0.01 * est.velocity_m_s, atol=1e-15)


def test_numpy_predict_matches_filterpys_predict() -> None:
    """The fixed-structure predict (default) against ``KalmanFilter.predict`` over 2 s."""
    truth = closed_form_flight(2.0, seed=31)
    sensors = Sensors(imu_rate_hz=1000)
    imu = imu_stream(truth, sensors, seed=32)
    _, poses = mocap_stream(truth, sensors, seed=33)
    runs = [
        run_filter(truth, imu, poses, KalmanConfig(predict_backend=b))
        for b in ("numpy", "filterpy")
    ]
    a, b = (r.kf.estimate() for r in runs)
    np.testing.assert_allclose(a.position_m, b.position_m, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.covariance, b.covariance, rtol=1e-9, atol=1e-18)
    # The yaw pair never couples to the translational block.
    assert not a.covariance[:9, 9:].any()


def test_zero_latency_update_is_filterpys_update() -> None:
    kf, samples, _ = started_filter()
    for s in samples[:3]:
        kf.predict(s)
    prior = kf.estimate()
    # Captured at the newest sample, 0.5 mm and 1 mrad from the estimate (inside the gate).
    yaw = prior.yaw_rad + 0.001
    quat = np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])
    pose = MocapPose(prior.t_s, prior.t_s + 0.007, prior.position_m + 0.0005, quat)
    ref = KalmanFilter(dim_x=11, dim_z=4)
    state = [prior.position_m, prior.velocity_m_s, prior.accel_bias_body_m_s2]
    ref.x = np.concatenate([*state, [prior.yaw_rad, prior.gyro_bias_z_rad_s]])[:, None]
    ref.P = prior.covariance.copy()
    ref.H = np.eye(11)[model.MEAS_ROWS]
    ref.R = np.diag([0.001**2] * 3 + [0.005**2])
    ref.update(np.append(pose.position_m, yaw)[:, None])
    assert kf.update(pose) is Verdict.APPLIED
    post = kf.estimate()
    assert abs(post.position_m - prior.position_m).min() > 1e-5  # it moved
    np.testing.assert_allclose(post.position_m, ref.x[:3, 0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(post.velocity_m_s, ref.x[3:6, 0], rtol=0, atol=1e-10)
    np.testing.assert_allclose(post.yaw_rad, ref.x[9, 0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(post.covariance, ref.P, rtol=1e-9, atol=1e-15)


def test_delayed_updates_equal_replaying_the_imu_in_capture_order() -> None:
    """Two poses captured 12 and 7 ms before the newest IMU sample, fused through the history,
    give the same state as fusing each at its capture time and re-running the IMU after it
    (what re-propagation would do): the closed-form correction is exact."""
    truth = closed_form_flight(1.0, seed=41)
    sensors = Sensors(imu_rate_hz=1000)
    _, samples = imu_stream(truth, sensors, seed=42)
    _, poses = mocap_stream(truth, sensors, seed=43)
    first, second = poses[60], poses[61]  # captured at 0.300 and 0.305 s (IMU sample times)
    t_end = 0.312
    delayed, replayed = MocapImuFilter(), MocapImuFilter()
    for kf in (delayed, replayed):
        feed(kf, samples, poses[:60], 0.3)
    for s in samples:
        if not 0.3 <= s.t_s <= t_end:
            continue
        for pose in (first, second):
            if replayed.estimate().t_s == pose.t_capture_s:
                assert replayed.update(pose) is Verdict.APPLIED
        delayed.predict(s)
        replayed.predict(s)
    assert delayed.update(first) is Verdict.APPLIED
    assert delayed.update(second) is Verdict.APPLIED
    a, b = delayed.estimate(), replayed.estimate()
    assert a.t_s == b.t_s == pytest.approx(t_end)
    for f in ("position_m", "velocity_m_s", "accel_bias_body_m_s2"):
        np.testing.assert_allclose(getattr(a, f), getattr(b, f), rtol=0, atol=1e-10)
    np.testing.assert_allclose(a.covariance, b.covariance, rtol=1e-8, atol=1e-16)
    assert replayed.counts.mocap_accepted == delayed.counts.mocap_accepted


def test_a_capture_between_imu_samples_matches_a_replay_with_a_sample_at_it() -> None:
    """With constant IMU inputs a sample can be inserted at the capture time without changing
    the trajectory, so fusing the pose there is the exact reference for fusing it from the
    next stored state, δ = 2.5 ms later, through the shifted measurement model. After a 0.8 s
    dropout (σ_v ≈ 0.12 m/s, so δ σ_v is comparable to the mocap noise) they agree to what the
    left-out O(δ²) terms allow; without the shift they differ by 0.1 mm."""

    def sample(t_s: float) -> ImuSample:
        return ImuSample(t_s, np.array([0.1, -0.05, 9.9]), np.array([0.0, 0.0, 0.02]), np.eye(3))

    def pose(t_s: float, x_m: float) -> MocapPose:
        return MocapPose(t_s, t_s + 0.007, np.array([x_m, 0.0, 0.0]), IDENTITY_QUAT)

    delayed, replayed = MocapImuFilter(), MocapImuFilter()
    for kf in (delayed, replayed):
        kf.predict(sample(0.0))
        kf.update(pose(0.0, 0.0))
        for k in range(1, 201):
            kf.predict(sample(0.004 * k))
    t_c = 0.8015
    replayed.predict(sample(t_c))
    assert replayed.update(pose(t_c, 0.003)) is Verdict.APPLIED
    for t in (0.804, 0.808, 0.812):
        delayed.predict(sample(t))
        replayed.predict(sample(t))
    assert delayed.update(pose(t_c, 0.003)) is Verdict.APPLIED
    a, b = delayed.estimate(), replayed.estimate()
    assert b.velocity_std_m_s[0] > 0.1
    np.testing.assert_allclose(a.position_m, b.position_m, rtol=0, atol=1e-6)
    np.testing.assert_allclose(a.velocity_m_s, b.velocity_m_s, rtol=0, atol=1e-6)
    assert np.abs(a.covariance - b.covariance).max() < 2e-4 * np.abs(b.covariance).max()


def test_largest_eigenvalue_in_closed_form_matches_lapack() -> None:
    rng = np.random.default_rng(7)
    cases = [np.diag([3e-6, 1e-6, 2e-6]), np.eye(3) * 4e-6, np.eye(3) * 4e-6 + 1e-13,
             np.outer([1.0, 2.0, -0.5], [1.0, 2.0, -0.5]) * 1e-5]  # fmt: skip
    for _ in range(500):
        a = rng.normal(size=(3, 3)) * 10.0 ** rng.uniform(-5, 1)
        cases.append(a @ a.T)
        cases.append(a + a.T)  # indefinite as well
    for m in cases:
        exact = np.linalg.eigvalsh(m)
        spread = max(exact.max() - exact.min(), abs(exact).max())
        got = largest_eigenvalue_sym3(m)
        assert abs(got - exact.max()) <= 1e-12 * spread + 1e-300, (m, got, exact)


def test_predict_on_floats_is_predict_on_a_sample() -> None:
    """The flight app's float entry (``predict_floats``, row-major R and 3-tuples) runs the
    filter exactly as :class:`ImuSample` does, verdicts and rejections included."""
    rng = np.random.default_rng(31)
    a, b = MocapImuFilter(), MocapImuFilter()
    pose = MocapPose(0.0, 0.001, np.array([1.0, 2.0, 1.0]), np.array([1.0, 0.0, 0.0, 0.0]))
    for kf in (a, b):
        kf.update(pose)
    for k in range(1, 400):
        rot = frames.euler_to_matrix(rng.uniform(-0.5, 0.5, 3))
        accel = rng.normal(0.0, 1.0, 3) + np.array([0.0, 0.0, 9.8])
        gyro = rng.normal(0.0, 1.0, 3)
        if k % 50 == 0:
            accel[1] = math.nan  # rejected, counted, the same in both
        t = 0.005 * k - 0.0075 * (k % 97 == 0)  # now and then out of order
        va = a.predict(ImuSample(t, accel, gyro, rot))
        vb = b.predict_floats(t, rot.ravel().tolist(), tuple(accel.tolist()), tuple(gyro))
        assert va is vb
    np.testing.assert_array_equal(a.estimate().covariance, b.estimate().covariance)
    np.testing.assert_array_equal(a.estimate().position_m, b.estimate().position_m)
    assert a.counts == b.counts
    assert a.counts.imu_rejected_invalid == 7 and a.counts.imu_rejected_out_of_order > 0
    terms = model.sample_terms_floats(rot.ravel().tolist(), accel.tolist(), gyro.tolist())
    assert terms is not None
    np.testing.assert_array_equal(terms, model.sample_terms(rot, accel, gyro))


class _GeneralCorrection(MocapImuFilter):
    """The correction as it was for every pose: the batched Φ products, also when the pose
    corrects the current state alone."""

    def _correct(self, j: int, w: Array, e: Array) -> None:
        hist = self._history
        sl = slice(j, hist.newest + 1)
        phi = hist.phi[sl] @ model.transition_inverse(hist.phi[j])
        hist.x[sl] += phi @ (w @ e)
        g = phi @ w
        hist.p[sl] -= g @ g.transpose(0, 2, 1)
        hist.phi[sl] = phi
        p_now = hist.p[hist.newest]
        self._kf.x = hist.x[hist.newest][:, None].copy()
        self._kf.P = 0.5 * (p_now + p_now.T)


@pytest.mark.parametrize("seed", range(3))
def test_correcting_the_current_state_alone_is_the_general_correction(seed: int) -> None:
    """A pose fused at the newest state takes a short path (Φ = I): the same filter as the
    batched products to 1e-12, over seeded poses captured at, between and before the newest
    IMU samples (both paths taken)."""
    rng = np.random.default_rng(seed)
    cfg = KalmanConfig(accel_noise_m_s2_per_rthz=0.3)  # the flight app's
    fast, general = MocapImuFilter(cfg), _GeneralCorrection(cfg)
    level = np.eye(3)
    t, newest_hits = 0.0, 0
    for k in range(600):
        t += 0.005
        accel = np.array([0.0, 0.0, 9.81]) + rng.normal(0.0, 0.05, 3)
        gyro = rng.normal(0.0, 0.05, 3)
        for kf in (fast, general):
            kf.predict(ImuSample(t, accel, gyro, level))
        if k % 2 == 0:
            lag = rng.choice([0.0, 0.002, 0.004, 0.007, 0.013])
            pos = np.array([0.0, 0.0, 1.0]) + rng.normal(0.0, 0.002, 3)
            pose = MocapPose(t - lag, t, pos, np.array([1.0, 0.0, 0.0, 0.0]))
            if fast.initialised:
                hist = fast._history
                newest_hits += hist.first_at_or_after(t - lag) == hist.newest
            assert fast.update(pose) is general.update(pose)
    a, b = fast.estimate(), general.estimate()
    np.testing.assert_allclose(a.position_m, b.position_m, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.velocity_m_s, b.velocity_m_s, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.accel_bias_body_m_s2, b.accel_bias_body_m_s2, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.covariance, b.covariance, rtol=0, atol=1e-12)
    np.testing.assert_allclose(fast._history.x, general._history.x, rtol=0, atol=1e-12)
    assert a.yaw_rad == pytest.approx(b.yaw_rad, abs=1e-12)
    assert fast.counts == general.counts and fast.counts.mocap_accepted > 200
    assert 50 < newest_hits < 250  # both paths taken


def _discretise_as_it_was(dt_s: float, inputs: Array, q_basis: Array) -> tuple[Array, ...]:
    """``model.discretise`` before it took floats: slices of the inputs' array."""
    r_bar = inputs[model.IN_ROT].reshape(3, 3)
    half_dt2 = 0.5 * dt_s * dt_s
    f = np.eye(model.STATE_SIZE)
    f[0, 3] = f[1, 4] = f[2, 5] = dt_s
    f[model.POS, model.ACC_BIAS] = -half_dt2 * r_bar
    f[model.VEL, model.ACC_BIAS] = -dt_s * r_bar
    ax, ay, az, rate, gain = inputs[model.IN_ACC.start :].tolist()
    f[model.YAW, model.GYRO_BIAS] = -dt_s * gain
    h, d = half_dt2, dt_s
    u = np.array([h * ax, h * ay, h * az, d * ax, d * ay, d * az, 0.0, 0.0, 0.0, d * rate, 0.0])
    coeffs = np.array([dt_s * half_dt2 * (2.0 / 3.0), half_dt2, dt_s])
    return f, u, (coeffs @ q_basis).reshape(model.STATE_SIZE, model.STATE_SIZE)


def test_discretise_on_floats_is_the_array_slicing_it_replaced() -> None:
    rng = np.random.default_rng(32)
    basis = model.process_noise_basis(0.3, 0.002, 3e-4, 1e-4)
    for _ in range(300):
        inputs = random_step_inputs(rng)
        dt = float(rng.uniform(1e-4, 0.02))
        want = _discretise_as_it_was(dt, inputs, basis)
        from_floats = model.discretise(dt, inputs.tolist(), basis)
        for got in (model.discretise(dt, inputs, basis), from_floats):
            for g, w in zip(got, want, strict=True):
                np.testing.assert_allclose(g, w, rtol=1e-12, atol=0.0)


# ---------------------------------------------------------------- once a period (the app's way)


def floats(s: ImuSample) -> tuple[float, list[float], list[float], list[float]]:
    r = s.r_world_body.ravel().tolist()
    return s.t_s, r, s.accel_body_m_s2.tolist(), s.gyro_body_rad_s.tolist()


def run_periods(
    truth: Truth,
    imu: tuple[Index, list[ImuSample]],
    poses: Sequence[MocapPose],
    period_s: float = 0.01,
) -> tuple[MocapImuFilter, float]:
    """The flight app's way: the inputs that arrived in a period wait for its end, then one
    :meth:`predict_span` and one :meth:`update_mean` of the poses the IMU has passed (the
    others wait). Returns the filter and the position RMS at the periods' ends after
    ``SETTLE_S``."""
    kf = MocapImuFilter()
    idx, samples = imu
    waiting_imu: list[ImuSample] = []
    waiting_poses: list[MocapPose] = []
    errors = []
    top = period_s
    for kind, k in [*events(samples, poses), (2, 0)]:
        at = math.inf if kind == 2 else samples[k].t_s if kind == 0 else poses[k].t_arrival_s
        while at >= top:  # the period ends before this input: the filter's work on it
            kf.predict_span([floats(s) for s in waiting_imu])
            t_imu = waiting_imu[-1].t_s if waiting_imu else -math.inf
            ready = [p for p in waiting_poses if p.t_capture_s <= t_imu]
            waiting_poses = waiting_poses[len(ready) :]
            kf.update_mean(ready)
            if waiting_imu and kf.initialised and top >= SETTLE_S:
                i = idx[samples.index(waiting_imu[-1])]
                errors.append(kf.estimate().position_m - truth.pos[i])
            waiting_imu = []
            top += period_s
            if kind == 2:
                break
        if kind == 0:
            waiting_imu.append(samples[k])
        elif kind == 1:
            waiting_poses.append(poses[k])
    return kf, float(np.sqrt(np.mean(np.sum(np.square(errors), axis=1))))


def test_a_period_s_samples_as_one_predict_are_their_predicts_one_by_one() -> None:
    """The trapezoid intervals of four samples composed into one step give the state four
    predicts give, to rounding; the covariance differs only by the bias walks' couplings into
    position, velocity and yaw, which the model leaves out of every step anyway."""
    (_, samples), _, poses = streams(250)
    one, span = MocapImuFilter(), MocapImuFilter()
    for kf in (one, span):
        kf.predict(samples[0])
        kf.update(poses[0])
    chunk = samples[1:5]
    for s in chunk:
        assert one.predict(s) is Verdict.APPLIED
    assert span.predict_span([floats(s) for s in chunk]) == [Verdict.APPLIED] * 4
    a, b = one.estimate(), span.estimate()
    assert a.t_s == b.t_s
    np.testing.assert_allclose(b.position_m, a.position_m, rtol=0, atol=1e-12)
    np.testing.assert_allclose(b.velocity_m_s, a.velocity_m_s, rtol=0, atol=1e-12)
    assert b.yaw_rad == pytest.approx(a.yaw_rad, abs=1e-12)
    np.testing.assert_allclose(b.covariance, a.covariance, rtol=1e-6, atol=1e-12)
    assert span.counts.imu_applied == one.counts.imu_applied == 4


def test_a_period_s_bad_sample_is_refused_alone() -> None:
    (_, samples), _, poses = streams(250)
    kf = MocapImuFilter()
    kf.predict(samples[0])
    kf.update(poses[0])
    bad = floats(samples[2])
    bad = (bad[0], bad[1], [math.nan, 0.0, 0.0], bad[3])
    got = kf.predict_span([floats(samples[1]), bad, floats(samples[1]), floats(samples[3])])
    assert got == [Verdict.APPLIED, Verdict.REJECTED_INVALID, Verdict.REJECTED_OUT_OF_ORDER,
                   Verdict.APPLIED]  # fmt: skip
    assert kf.estimate().t_s == samples[3].t_s


def test_fused_once_a_period_the_filter_is_as_accurate_as_per_sample() -> None:
    """The plant's flight, 200 Hz IMU and mocap as the app gets them: fused once a 10 ms
    period (one predict, the poses' mean), the position error is that of a predict per sample
    and an update per pose, within a few percent, and no more poses are gated."""
    imu, _, poses = streams(200)
    per_sample = run_filter(flight(), imu, poses)
    kf, rms = run_periods(flight(), imu, poses)
    want = per_sample.rms(per_sample.pos_err)
    assert rms < 1.05 * want, (rms, want)
    assert kf.counts.mocap_rejected_gate <= per_sample.kf.counts.mocap_rejected_gate
    assert kf.counts.mocap_accepted >= per_sample.kf.counts.mocap_accepted - 1


def twins_a_period_on(
    config: KalmanConfig | None = None, copies: int = 2
) -> tuple[tuple[MocapImuFilter, ...], list[MocapPose]]:
    """``copies`` filters fed the same first second and four IMU samples more, and the poses
    captured since the last one they fused, up to their newest sample (a period's worth)."""
    filters = []
    for _ in range(copies):
        kf, samples, poses = started_filter(config)
        for s in samples[:4]:
            kf.predict(s)
        filters.append(kf)
    t_now, last = kf.estimate().t_s, kf._last_accepted_capture_s
    return tuple(filters), [p for p in poses if last < p.t_capture_s < t_now]


def test_a_period_s_outlier_is_gated_alone_and_the_rest_fused() -> None:
    """Two poses in a period, the second 0.5 m off: it is gated on its own innovation with
    one pose's covariance, and the first is fused exactly as if it had come alone."""
    (kf, alone), waiting = twins_a_period_on()
    good, bad = waiting[:2]
    jumped = dataclasses.replace(bad, position_m=bad.position_m + np.array([0.5, 0.0, 0.0]))
    assert kf.update_mean([good, jumped]) == [Verdict.APPLIED, Verdict.REJECTED_GATE]
    assert alone.update(good) is Verdict.APPLIED
    assert_same_state(kf, alone.estimate())
    assert kf.counts.mocap_rejected_gate == 1


def test_a_systematic_offset_one_pose_passes_passes_in_a_pair() -> None:
    """The gate of a period's poses is one pose's: an offset a single pose's gate accepts is
    not refused because two poses' mean has half the noise."""
    (kf, single), waiting = twins_a_period_on()
    pair = waiting[:2]
    sigma = math.sqrt(kf.estimate().covariance[0, 0] + KalmanConfig().mocap_position_sigma_m**2)
    offset = np.array([0.9 * math.sqrt(KalmanConfig().gate_chi2_position) * sigma, 0.0, 0.0])
    moved = [dataclasses.replace(p, position_m=p.position_m + offset) for p in pair]
    assert single.update(moved[0]) is Verdict.APPLIED
    assert kf.update_mean(moved) == [Verdict.APPLIED, Verdict.APPLIED]


def test_a_reset_inside_a_period_checks_the_later_poses_again() -> None:
    """``reset_after_rejections`` reached at a period's third jumped pose: it resets the
    position, as it would alone, and the fourth, captured before the reset, is too old."""
    (kf,), waiting = twins_a_period_on(KalmanConfig(reset_after_rejections=3), copies=1)
    four = waiting[:4]
    assert len(four) == 4
    jumped = [dataclasses.replace(p, position_m=p.position_m + np.array([1.0, 0.0, 0.0]))
              for p in four]  # fmt: skip
    got = kf.update_mean(jumped)
    assert got == [Verdict.REJECTED_GATE, Verdict.REJECTED_GATE, Verdict.INITIALISED,
                   Verdict.REJECTED_TOO_OLD], got  # fmt: skip
    assert kf.counts.resets == 1
    assert kf.counts.mocap_rejected_gate == 2
