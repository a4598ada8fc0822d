"""HIGHRES_IMU on the wire: sample spacing from its own timestamps, SET_MESSAGE_INTERVAL,
and content that is the vehicle's specific force (FRD) with bias and noise."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from mock_px4.endpoint import mavlink
from tests.support import run_simulated
from tests.test_mock_ground_station import mock_and_gcs

pytestmark = pytest.mark.slow  # simulated flights, seconds of CPU each: not in make check

M = mavlink
IMU = M.MAVLINK_MSG_ID_HIGHRES_IMU


def spacing_us(messages: list) -> np.ndarray:
    stamps = np.array(sorted(m.time_usec for m in messages), dtype=np.int64)
    return np.diff(stamps)


def test_imu_rate_follows_set_message_interval() -> None:
    async def run() -> None:
        async with mock_and_gcs(vision=False) as (mock, gcs):
            sid = mock.system_id
            await gcs.wait_for("HIGHRES_IMU")
            gcs.inbox["HIGHRES_IMU"].clear()
            await asyncio.sleep(0.5)
            gaps = spacing_us(gcs.inbox["HIGHRES_IMU"])
            # Default 200 Hz, sampled on the 2 ms physics grid: 4 or 6 ms, 5 on average.
            assert set(np.unique(gaps)) <= {4000, 6000} and abs(gaps.mean() - 5000) < 300
            ok = M.MAV_RESULT_ACCEPTED
            assert await gcs.command(sid, M.MAV_CMD_SET_MESSAGE_INTERVAL, IMU, 10000.0) == ok
            await asyncio.sleep(0.1)
            gcs.inbox["HIGHRES_IMU"].clear()
            await asyncio.sleep(0.5)
            assert abs(np.median(spacing_us(gcs.inbox["HIGHRES_IMU"])) - 10000) <= 2000
            assert await gcs.command(sid, M.MAV_CMD_SET_MESSAGE_INTERVAL, IMU, -1.0) == ok
            await asyncio.sleep(0.1)
            gcs.inbox["HIGHRES_IMU"].clear()
            await asyncio.sleep(0.3)
            assert gcs.inbox["HIGHRES_IMU"] == []

    run_simulated(run(), 30.0)


def test_imu_reads_gravity_plus_its_bias_at_rest() -> None:
    async def run() -> None:
        async with mock_and_gcs(vision=False) as (mock, gcs):
            await gcs.wait_for("HIGHRES_IMU")
            gcs.inbox["HIGHRES_IMU"].clear()
            await asyncio.sleep(1.0)
            msgs = gcs.inbox["HIGHRES_IMU"]
            accel = np.array([[m.xacc, m.yacc, m.zacc] for m in msgs])
            gyro = np.array([[m.xgyro, m.ygyro, m.zgyro] for m in msgs])
            imu = mock.sensors.imu
            bias_frd = imu.accel_bias * np.array([1.0, -1.0, -1.0])
            expected = np.array([0.0, 0.0, -9.8]) + bias_frd  # FRD: gravity reads "up" = −z
            np.testing.assert_allclose(accel.mean(0), expected, atol=0.02)
            assert 0.02 < accel[:, 0].std() < 0.1  # noisy, not constant
            gyro_bias_frd = imu.gyro_bias * np.array([1.0, -1.0, -1.0])
            np.testing.assert_allclose(gyro.mean(0), gyro_bias_frd, atol=0.001)
            # The rest of HIL_SENSOR: level and facing east (yaw 0 in ENU), the body's FRD
            # axes are east, south, down, where the Earth's field (north, east, down) is
            # (0.215, 0.010, 0.430) gauss; at the floor, 488 m above the sea, the ISA reads
            # 955.98 hPa and 11.83 °C.
            mag = np.array([[m.xmag, m.ymag, m.zmag] for m in msgs])
            np.testing.assert_allclose(mag.mean(0), [0.01021, -0.21506, 0.42974], atol=0.002)
            assert 0.002 < mag[:, 0].std() < 0.01
            np.testing.assert_allclose([m.abs_pressure for m in msgs], 955.98, atol=0.1)
            np.testing.assert_allclose([m.pressure_alt for m in msgs], 488.0, atol=1.0)
            np.testing.assert_allclose([m.temperature for m in msgs], 11.83, atol=0.01)
            assert {m.fields_updated for m in msgs} == {0x1BFF}  # no differential pressure

    run_simulated(run(), 30.0)
