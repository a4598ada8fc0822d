"""Run-time fault injection with PX4's MAV_CMD_INJECT_FAILURE, over the wire."""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest

from mock_px4.autopilot import MavResult
from mock_px4.endpoint import mavlink
from mock_px4.failure import UNTIL_CLEARED_S, interpret
from tests.support import run_simulated
from tests.test_mock_ground_station import _take_off, _until, mock_and_gcs

pytestmark = pytest.mark.slow  # simulated flights, seconds of CPU each: not in make check

NAN = math.nan
M = mavlink


def cmd(unit: int, kind: int, instance: float = 0, duration: float = NAN, mag: float = NAN):
    return [float(unit), float(kind), float(instance), duration, mag, NAN, NAN]


@pytest.mark.parametrize(
    ("params", "kind", "magnitude", "duration"),
    [
        (cmd(M.FAILURE_UNIT_SENSOR_GYRO, M.FAILURE_TYPE_STUCK), "imu_freeze", 1.0, UNTIL_CLEARED_S),
        (cmd(M.FAILURE_UNIT_SENSOR_ACCEL, M.FAILURE_TYPE_GARBAGE, 0, 2.0), "imu_noise", 20.0, 2.0),
        (cmd(M.FAILURE_UNIT_SENSOR_VIO, M.FAILURE_TYPE_OFF, 0, 1.0), "mocap_dropout", 1.0, 1.0),
        (
            cmd(M.FAILURE_UNIT_SYSTEM_MOTOR, M.FAILURE_TYPE_OFF, 3),
            "thrust_loss",
            1.0,
            UNTIL_CLEARED_S,
        ),
        (
            cmd(M.FAILURE_UNIT_SYSTEM_MOTOR, M.FAILURE_TYPE_WRONG, 2, 5.0, 0.3),
            "thrust_loss",
            0.3,
            5.0,
        ),
        (
            cmd(M.FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL, M.FAILURE_TYPE_OFF, 0, 3.0),
            "link_outage",
            1.0,
            3.0,
        ),
    ],
)
def test_failure_commands_map_to_faults(
    params: list[float], kind: str, magnitude: float, duration: float
) -> None:
    injection = interpret(4, 12.0, params)
    assert injection.result is MavResult.ACCEPTED and injection.add is not None
    fault = injection.add
    assert (fault.kind, fault.drone, fault.start_s) == (kind, 4, 12.0)
    assert fault.magnitude == magnitude and fault.duration_s == duration
    if kind == "thrust_loss":
        assert fault.motor == max(int(params[2]), 1)


@pytest.mark.parametrize(
    ("params", "result"),
    [
        (cmd(M.FAILURE_UNIT_SENSOR_BARO, M.FAILURE_TYPE_OFF), MavResult.UNSUPPORTED),
        (cmd(M.FAILURE_UNIT_SENSOR_VIO, M.FAILURE_TYPE_SLOW), MavResult.UNSUPPORTED),
        (cmd(M.FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL, M.FAILURE_TYPE_OFF), MavResult.DENIED),
        (cmd(M.FAILURE_UNIT_SYSTEM_MOTOR, M.FAILURE_TYPE_OFF, 7), MavResult.DENIED),
        ([NAN] * 7, MavResult.DENIED),
    ],
)
def test_failure_commands_refused(params: list[float], result: MavResult) -> None:
    injection = interpret(4, 0.0, params)
    assert injection.result is result and injection.add is None


def test_ok_clears_the_unit() -> None:
    injection = interpret(1, 0.0, cmd(M.FAILURE_UNIT_SENSOR_ACCEL, M.FAILURE_TYPE_OK))
    assert injection.result is MavResult.ACCEPTED
    assert set(injection.clear) == {"imu_freeze", "imu_noise"}


def test_injection_over_mavlink_needs_sys_failure_en_and_acts() -> None:
    async def run() -> None:
        async with mock_and_gcs() as (mock, gcs):
            sid = mock.system_id
            inject = M.MAV_CMD_INJECT_FAILURE
            vio_off = cmd(M.FAILURE_UNIT_SENSOR_VIO, M.FAILURE_TYPE_OFF)
            assert await gcs.command(sid, inject, *vio_off) == M.MAV_RESULT_DENIED  # as PX4
            gcs.mav.param_set_send(sid, 1, b"SYS_FAILURE_EN", 1.0, M.MAV_PARAM_TYPE_INT32)
            await gcs.wait_for("PARAM_VALUE", where=lambda m: m.param_id == "SYS_FAILURE_EN")
            await _take_off(mock, gcs)
            # Mocap lost for this body: vision is dropped, PX4's failsafe lands.
            assert await gcs.command(sid, inject, *vio_off) == M.MAV_RESULT_ACCEPTED
            await _until(lambda: mock.counters["dropped_mocap_dropout"] > 10, 2.0, "dropout")
            await _until(lambda: mock.logic.mode.name == "AUTO_LAND", 3.0, "vision-loss land")
            ok = cmd(M.FAILURE_UNIT_SENSOR_VIO, M.FAILURE_TYPE_OK)
            assert await gcs.command(sid, inject, *ok) == M.MAV_RESULT_ACCEPTED
            dropped = mock.counters["dropped_mocap_dropout"]
            await asyncio.sleep(0.3)
            assert mock.counters["dropped_mocap_dropout"] == dropped
            assert mock.logic.position_valid(mock.now)
            # A weak motor (2 at 60 %) for 1 s, then the link cut for 1 s.
            weak = cmd(M.FAILURE_UNIT_SYSTEM_MOTOR, M.FAILURE_TYPE_WRONG, 2, 1.0, 0.4)
            assert await gcs.command(sid, inject, *weak) == M.MAV_RESULT_ACCEPTED
            await asyncio.sleep(0.1)
            np.testing.assert_allclose(mock.vehicle.motor_efficiency, [1, 0.6, 1, 1])
            weaker = cmd(M.FAILURE_UNIT_SYSTEM_MOTOR, M.FAILURE_TYPE_WRONG, 2, 0.5, 0.5)
            assert await gcs.command(sid, inject, *weaker) == M.MAV_RESULT_ACCEPTED
            await asyncio.sleep(0.1)  # two faults on motor 2 at once: both act
            np.testing.assert_allclose(mock.vehicle.motor_efficiency, [1, 0.3, 1, 1])
            cut = cmd(M.FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL, M.FAILURE_TYPE_OFF, 0, 1.0)
            assert await gcs.command(sid, inject, *cut) == M.MAV_RESULT_ACCEPTED
            await asyncio.sleep(0.1)
            gcs.inbox.clear()
            await asyncio.sleep(0.6)
            assert sum(len(v) for v in gcs.inbox.values()) == 0  # silence
            assert mock._imu_queue == []  # what the cut link lost is not sent later
            await gcs.wait_for("HEARTBEAT", timeout_s=2.0)  # and back after the outage

    run_simulated(run(), 60.0)
