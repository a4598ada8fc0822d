"""The mock's IMU and motion-capture models, and the quad-X motor mix behind thrust loss."""

from __future__ import annotations

import numpy as np
import pytest

from mock_px4 import hil
from mock_px4.sensors import (
    EARTH_FIELD_NED_GAUSS,
    HOME_ALT_AMSL_M,
    Imu,
    ImuModel,
    MagBaroModel,
    MocapEmulator,
    MocapModel,
    SensorSuite,
    isa_pressure_pa,
)

G = 9.8
QUIET = ImuModel(0.0, 0.0, 0.0, 0.0)


def test_accelerometer_reads_specific_force() -> None:
    imu = Imu(QUIET, np.random.default_rng(0), G)
    level = np.zeros(3)
    # At rest it reads +g up; in free fall nothing; accelerating up at 2 m/s² reads g + 2.
    np.testing.assert_allclose(imu.specific_force(level, np.zeros(3)), [0, 0, G])
    np.testing.assert_allclose(imu.specific_force(level, [0, 0, -G]), 0.0, atol=1e-12)
    np.testing.assert_allclose(imu.specific_force(level, [0, 0, 2.0]), [0, 0, G + 2.0])
    # Rolled 30° right-side up (φ > 0 lifts the left side) hovering: gravity seen tilted.
    phi = np.deg2rad(30)
    f = imu.specific_force(np.array([phi, 0, 0]), np.zeros(3))
    np.testing.assert_allclose(f, [0.0, G * np.sin(phi), G * np.cos(phi)], atol=1e-12)


def test_imu_bias_is_constant_and_noise_has_its_sigma() -> None:
    model = ImuModel(accel_noise_m_s2=0.05, gyro_noise_rad_s=0.002, accel_bias_sigma_m_s2=0.1)
    imu = Imu(model, np.random.default_rng(4), G)
    samples = [
        imu.sample(i * 0.005, np.zeros(3), np.zeros(3), np.zeros(3), 1.0) for i in range(4000)
    ]
    accel = np.array([s.accel_flu_m_s2 for s in samples])
    gyro = np.array([s.gyro_flu_rad_s for s in samples])
    np.testing.assert_allclose(accel.mean(0), imu.accel_bias + np.array([0, 0, G]), atol=0.005)
    np.testing.assert_allclose(accel.std(0), 0.05, rtol=0.1)
    np.testing.assert_allclose(gyro.std(0), 0.002, rtol=0.1)
    assert np.abs(imu.accel_bias).max() > 0.01  # a bias was drawn
    again = Imu(model, np.random.default_rng(4), G)
    np.testing.assert_array_equal(again.accel_bias, imu.accel_bias)  # seeded
    noisy = imu.sample(0.0, np.zeros(3), np.zeros(3), np.zeros(3), 20.0)
    assert np.abs(noisy.accel_flu_m_s2 - imu.accel_bias - [0, 0, G]).max() > 0.1


def run_mocap(model: MocapModel, seconds: float = 2.0, blackout: tuple[float, float] = (9, 9)):
    mocap = MocapEmulator(model, np.random.default_rng(1))
    frames = []
    h = 0.002
    for k in range(int(seconds / h)):
        t = k * h
        pos = np.array([np.sin(t), 0.0, 1.0])
        if mocap.capture_due(t):
            mocap.capture(t, pos, np.zeros(3), blacked_out=blackout[0] <= t < blackout[1])
        frames += mocap.released(t)
    return mocap, frames


def test_mocap_rate_latency_and_noise() -> None:
    model = MocapModel(rate_hz=200, position_noise_m=0.001, latency_s=0.008, latency_jitter_s=0.002)
    _, frames = run_mocap(model)
    assert 395 <= len(frames) <= 401  # 200 Hz over 2 s, less the last latency
    latency = np.array([f.t_release_s - f.t_capture_s for f in frames])
    assert latency.min() >= 0.006 - 1e-12 and latency.max() <= 0.010 + 1e-12
    captures = np.array([f.t_capture_s for f in frames])
    gaps = np.diff(np.sort(captures))  # on the 2 ms physics grid: 4 or 6 ms, 5 on average
    assert gaps.min() >= 0.004 - 1e-9 and gaps.mean() == pytest.approx(0.005, rel=0.01)
    err = np.array([f.position_m - [np.sin(f.t_capture_s), 0, 1] for f in frames])
    np.testing.assert_allclose(err.std(0), 0.001, rtol=0.2)
    q = np.array([f.quat_wxyz for f in frames])
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)


def test_mocap_dropouts_random_and_scheduled() -> None:
    mocap, _ = run_mocap(MocapModel(dropout_probability=0.3), seconds=4.0)
    assert mocap.dropped / (mocap.dropped + mocap.captured) == pytest.approx(0.3, abs=0.05)
    mocap, frames = run_mocap(MocapModel(), seconds=2.0, blackout=(0.5, 1.0))
    gap = [f for f in frames if 0.5 <= f.t_capture_s < 1.0]
    assert gap == [] and mocap.dropped == 100


@pytest.mark.parametrize(
    ("kwargs", "word"),
    [
        ({"rate_hz": 0.0}, "rate_hz"),
        ({"position_noise_m": -1.0}, "position_noise_m"),
        ({"latency_s": 0.001, "latency_jitter_s": 0.002}, "jitter"),
        ({"dropout_probability": 1.0}, "dropout"),
    ],
)
def test_mocap_model_rejects_bad_values(kwargs: dict[str, float], word: str) -> None:
    with pytest.raises(ValueError, match=word):
        MocapModel(**kwargs)


def _suite(mag_noise: float = 0.0, pressure_noise: float = 0.0) -> SensorSuite:
    quiet = ImuModel(0.0, 0.0, 0.0, 0.0)
    imu = Imu(quiet, np.random.default_rng(0), 9.8)
    return SensorSuite(imu, np.random.default_rng(1), MagBaroModel(mag_noise, pressure_noise))


def test_a_hil_sensor_sample_is_in_px4s_frames_and_units() -> None:
    """Yawed 90° left (facing north in ENU) and climbing at 2 m/s², 10 m up: FRD specific
    force, the field along the body's axes, the barometer 10 m above the home altitude."""
    x = np.zeros(12)
    x[2], x[8] = 10.0, np.pi / 2
    suite = _suite()
    suite.sample(0.0, x, np.zeros(3))
    x[5] = 0.02  # Δv over the next 10 ms: 2 m/s² up
    s = suite.sample(0.01, x, np.zeros(3))
    assert s.time_usec == 10_000 and s.fields_updated == hil.EVERY_SENSOR
    np.testing.assert_allclose(s.acc_frd_m_s2, [0.0, 0.0, -(9.8 + 2.0)], atol=1e-9)
    north, east, down = EARTH_FIELD_NED_GAUSS  # facing north: FRD = north, east, down
    np.testing.assert_allclose(s.mag_frd_gauss, [north, east, down], atol=1e-12)
    alt = HOME_ALT_AMSL_M + 10.0
    assert s.abs_pressure_hpa == pytest.approx(isa_pressure_pa(alt) / 100.0, abs=1e-9)
    assert s.pressure_alt_m == pytest.approx(alt, abs=1e-6)
    assert s.abs_pressure_hpa < isa_pressure_pa(HOME_ALT_AMSL_M) / 100.0 - 1.0  # 10 m: −1.1 hPa
    assert s.temperature_c == pytest.approx(288.15 - 0.0065 * alt - 273.15)


def test_the_magnetometer_and_barometer_leave_the_imu_stream_as_it_was() -> None:
    """Their noise comes from a generator of their own: the IMU's samples with them equal
    an IMU's alone, draw for draw."""
    x = np.zeros(12)
    alone = Imu(ImuModel(), np.random.default_rng(7), 9.8)
    suite = SensorSuite(Imu(ImuModel(), np.random.default_rng(7), 9.8), np.random.default_rng(8),
                        MagBaroModel(0.005, 1.0))  # fmt: skip
    for k in range(5):
        t = 0.005 * k
        s = suite.sample(t, x, np.zeros(3))
        a = alone.sample(t, x[6:9], x[9:12], np.zeros(3), 1.0)
        flu = np.array(s.acc_frd_m_s2) * [1.0, -1.0, -1.0]
        np.testing.assert_array_equal(flu, a.accel_flu_m_s2)
        np.testing.assert_array_equal(np.array(s.gyro_frd_rad_s) * [1.0, -1.0, -1.0],
                                      a.gyro_flu_rad_s)  # fmt: skip


def test_the_firmwares_estimate_gates_vision_and_resets_on_a_persistent_jump() -> None:
    from mock_px4.estimator import VISION_RESET_AFTER, Fused, VisionEstimator

    est = VisionEstimator()
    assert not est.valid and est.pos_or_zero().tolist() == [0.0, 0.0, 0.0]
    assert est.fuse(np.array([1.0, 2.0, 1.5]), 0.0, fresh=False) is Fused.RESET
    est.predict(np.array([0.0, 0.0, 1.0]), 0.1)  # 0.1 s at 1 m/s² up
    np.testing.assert_allclose(est.vel, [0.0, 0.0, 0.1])
    np.testing.assert_allclose(est.pos, [1.0, 2.0, 1.51])
    assert est.fuse(np.array([1.0, 2.0, 1.52]), 0.1, fresh=True) is Fused.CORRECTED
    np.testing.assert_allclose(est.pos[2], 1.51 + 0.3 * 0.01)
    assert est.fuse(np.array([np.nan, 2.0, 1.5]), 0.12, fresh=True) is Fused.NOT_FINITE
    jumped = np.array([3.0, 2.0, 1.5])  # 2 m away: an outlier, until it persists
    for k in range(VISION_RESET_AFTER):
        assert est.fuse(jumped, 0.13 + 0.01 * k, fresh=True) is Fused.OUTLIER
    assert est.fuse(jumped, 0.5, fresh=True) is Fused.RESET
    assert est.pos.tolist() == jumped.tolist() and est.vel.tolist() == [0.0, 0.0, 0.0]
