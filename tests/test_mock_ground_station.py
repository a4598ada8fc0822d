"""The mock as a ground station sees it (pymavlink), its failsafes on the wire, several
mocks at once, and a fuzz of bad frames that must never stop it."""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import AsyncIterator
from pathlib import Path

import numpy as np
import pytest

from flightapp.config import load_scenario
from mock_px4.endpoint import MockPx4, mavlink
from mock_px4.vehicle import MockVehicle, MockVehicleConfig, attitude_law
from tests.mavlink_gcs import Gcs, feed_vision
from tests.support import free_udp_port, run_simulated, wait_until

pytestmark = pytest.mark.slow  # simulated flights, seconds of CPU each: not in make check

ROOT = Path(__file__).resolve().parents[1]
M = mavlink
MAIN_AUTO, SUB_TAKEOFF, SUB_LOITER, SUB_LAND = 4, 2, 3, 6


@contextlib.asynccontextmanager
async def mock_and_gcs(
    system_id: int = 3, vision: bool = True, lockstep: bool = False
) -> AsyncIterator[tuple[MockPx4, Gcs]]:
    """A mock and a ground station on loopback; ``lockstep``: the mock's physics stands
    still (no step is granted), for tests of the link alone, whatever the machine's load."""
    scenario = load_scenario(ROOT / "deploy" / "scenarios" / "p1.yaml")
    vehicle = MockVehicle(scenario.vehicle, attitude_law(scenario, "fntsmc"), MockVehicleConfig())
    gcs_port, mock_port = free_udp_port(), free_udp_port()
    mock = MockPx4(
        system_id, vehicle, local_port=mock_port, remote_port=gcs_port,
        clock=asyncio.get_running_loop().time, lockstep=lockstep,
    )  # fmt: skip
    gcs = Gcs(gcs_port, mock_port)
    await gcs.start()
    await mock.start()
    stop = asyncio.Event()
    feeder = asyncio.create_task(feed_vision(gcs, mock, stop)) if vision else None
    try:
        yield mock, gcs
    finally:
        stop.set()
        if feeder is not None:
            await feeder
        await mock.stop()
        gcs.close()


_until = wait_until


async def _take_off(mock: MockPx4, gcs: Gcs, alt: float = 1.5) -> None:
    sid = mock.system_id
    await _until(lambda: mock.logic.position_valid(mock.now), 3.0, "vision")
    assert await gcs.command(sid, M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == M.MAV_RESULT_ACCEPTED
    assert (
        await gcs.command(sid, M.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 6), alt)
        == M.MAV_RESULT_ACCEPTED
    )
    await _until(
        lambda: abs(mock.vehicle.pos[2] - alt) < 0.1 and mock.logic.mode.name == "AUTO_LOITER",
        15.0,
        "hold",
    )


def test_ground_station_view() -> None:
    async def run() -> None:
        async with mock_and_gcs(vision=False) as (mock, gcs):
            sid = mock.system_id
            hb = await gcs.wait_for("HEARTBEAT")
            assert hb.get_srcSystem() == sid and hb.autopilot == M.MAV_AUTOPILOT_PX4
            assert (
                hb.type == M.MAV_TYPE_QUADROTOR and not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
            )
            # Without mocap PX4 has no local position: arming is denied.
            assert (
                await gcs.command(sid, M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == M.MAV_RESULT_DENIED
            )
            status = await gcs.wait_for("SYS_STATUS")
            assert (
                not status.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_VISION_POSITION
            )
            # Parameters: list, read, set (valid and out of range).
            gcs.mav.param_request_list_send(sid, 1)
            values = [await gcs.wait_for("PARAM_VALUE") for _ in range(len(mock.logic.params))]
            assert {v.param_id for v in values} == set(mock.logic.params)
            gcs.mav.param_set_send(sid, 1, b"COM_OF_LOSS_T", 2.5, M.MAV_PARAM_TYPE_REAL32)
            echo = await gcs.wait_for("PARAM_VALUE", where=lambda m: m.param_id == "COM_OF_LOSS_T")
            assert (
                echo.param_value == pytest.approx(2.5) and mock.logic.params["COM_OF_LOSS_T"] == 2.5
            )
            gcs.mav.param_set_send(sid, 1, b"COM_OF_LOSS_T", -4.0, M.MAV_PARAM_TYPE_REAL32)
            echo = await gcs.wait_for("PARAM_VALUE", where=lambda m: m.param_id == "COM_OF_LOSS_T")
            assert echo.param_value == pytest.approx(2.5)  # rejected: the value in force comes back
            gcs.mav.param_request_read_send(sid, 1, b"GF_ACTION", -1)
            assert (
                await gcs.wait_for("PARAM_VALUE", where=lambda m: m.param_id == "GF_ACTION")
            ).param_value == 1.0
        async with mock_and_gcs() as (mock, gcs):
            sid = mock.system_id
            await _take_off(mock, gcs)
            loiter = (MAIN_AUTO << 16) | (SUB_LOITER << 24)
            hb = await gcs.wait_for("HEARTBEAT", where=lambda m: m.custom_mode == loiter)
            assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
            assert (
                await gcs.command(sid, M.MAV_CMD_DO_SET_MODE, 129, 6, 0) == M.MAV_RESULT_DENIED
            )  # no setpoints
            assert (
                await gcs.command(sid, M.MAV_CMD_DO_SET_MODE, 129, 9, 0) == M.MAV_RESULT_UNSUPPORTED
            )
            assert await gcs.command(sid, 31999) == M.MAV_RESULT_UNSUPPORTED
            assert await gcs.command(sid, M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED
            await _until(lambda: not mock.logic.armed, 20.0, "land and auto-disarm")
            assert mock.vehicle.pos[2] == 0.0

    run_simulated(run(), 60.0)


def test_vision_loss_in_flight_lands() -> None:
    async def run() -> None:
        async with mock_and_gcs() as (mock, gcs):
            await _take_off(mock, gcs)
            mock.link_down_until = mock.now + 100.0  # the mocap stream (and link) go silent
            await _until(
                lambda: mock.logic.mode.name == "AUTO_LAND", 3.0, "the vision-loss failsafe"
            )
            await _until(lambda: mock.vehicle.pos[2] == 0.0, 15.0, "touchdown without position")

    run_simulated(run(), 60.0)


def test_geofence_breach_applies_gf_action() -> None:
    async def run(action: float, expect_mode: str) -> None:
        async with mock_and_gcs() as (mock, gcs):
            sid = mock.system_id
            for name, value in (("GF_MAX_VER_DIST", 2.0), ("GF_ACTION", action)):
                gcs.mav.param_set_send(sid, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32)
                await gcs.wait_for("PARAM_VALUE", where=lambda m, n=name: m.param_id == n)
            await _until(lambda: mock.logic.position_valid(mock.now), 3.0, "vision")
            await gcs.command(sid, M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
            await gcs.command(sid, M.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 6), 2.5)
            await _until(lambda: mock.logic.fence_breached, 15.0, "the 2 m ceiling breach")
            await _until(lambda: mock.logic.mode.name == expect_mode, 2.0, expect_mode)
            if expect_mode == "AUTO_LOITER":
                await asyncio.sleep(2.0)
                assert mock.vehicle.pos[2] < 2.3  # held near the ceiling, not at 2.5 m
            else:
                await _until(lambda: mock.vehicle.pos[2] == 0.0, 15.0, "touchdown")

    run_simulated(run(2.0, "AUTO_LOITER"), 60.0)
    run_simulated(run(5.0, "AUTO_LAND"), 60.0)


def test_offboard_loss_applies_com_obl_rc_act() -> None:
    async def run() -> None:
        async with mock_and_gcs() as (mock, gcs):
            sid = mock.system_id
            mock.logic.set_param("COM_OBL_RC_ACT", 4.0)  # land
            await _take_off(mock, gcs)
            q_north_level = [math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5)]  # ENU yaw 0 in NED
            hover = 0.722 * 9.8 / mock.vehicle.params.thrust_max_n
            for _ in range(10):
                gcs.mav.set_attitude_target_send(0, sid, 1, 7, q_north_level, 0, 0, 0, hover)
                await asyncio.sleep(0.05)
            assert await gcs.command(sid, M.MAV_CMD_DO_SET_MODE, 129, 6, 0) == M.MAV_RESULT_ACCEPTED
            assert mock.logic.mode.name == "OFFBOARD"
            assert mock.logic.setpoint is not None
            t_last = mock.logic.setpoint.time_s  # the companion died after its last setpoint
            await _until(lambda: mock.logic.mode.name == "AUTO_LAND", 3.0, "offboard-loss failsafe")
            assert mock.now - t_last >= 0.9  # COM_OF_LOSS_T = 1 s, from the last setpoint taken
            await _until(lambda: mock.vehicle.pos[2] == 0.0, 20.0, "touchdown")

    run_simulated(run(), 60.0)


def test_four_mocks_at_once_each_reachable() -> None:
    async def run() -> None:
        async with contextlib.AsyncExitStack() as stack:
            pairs = [  # no physics: this is about the links, on any machine
                await stack.enter_async_context(
                    mock_and_gcs(system_id=i, vision=False, lockstep=True)
                )
                for i in (1, 2, 3, 4)
            ]
            for mock, gcs in pairs:
                hb = await gcs.wait_for("HEARTBEAT")
                assert hb.get_srcSystem() == mock.system_id
                # A command for another system is ignored; one for this system is acked.
                gcs.mav.command_long_send(
                    99, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0
                )
                assert (
                    await gcs.command(mock.system_id, M.MAV_CMD_REQUEST_MESSAGE, 148.0)
                    == M.MAV_RESULT_ACCEPTED
                )
                await gcs.wait_for("AUTOPILOT_VERSION")
                assert mock.counters["not_for_me"] >= 1

    run_simulated(run(), 60.0)


def _valid_frames(gcs: Gcs, sid: int) -> list[bytes]:
    """Frames the mutations start from. No vision: a second, conflicting mocap source
    would fool PX4's estimator too, and is not what this test is about."""
    m = gcs.mav
    return [
        m.command_long_encode(sid, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(
            m
        ),
        m.command_long_encode(sid, 1, M.MAV_CMD_DO_SET_MODE, 0, 129, 4, 3, 0, 0, 0, 0).pack(m),
        m.set_attitude_target_encode(0, sid, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.4).pack(m),
        m.param_set_encode(sid, 1, b"GF_ACTION", 2.0, M.MAV_PARAM_TYPE_REAL32).pack(m),
        m.heartbeat_encode(6, 8, 0, 0, 0).pack(m),
    ]


def test_fuzz_never_stops_the_mock() -> None:
    """≥ 10 000 random and mutated frames while flying: the mock keeps flying, acks or
    rejects what parses, and counts what it drops.

    On simulated time the run is the same every time. On the wall clock it failed now and
    then under load (the mock climbed to 11–62 m, cause not found: a starved vision feed is
    the suspect); issue 13 takes that up."""

    async def run() -> None:
        async with mock_and_gcs() as (mock, gcs):
            sid = mock.system_id
            await _take_off(mock, gcs)
            rng = np.random.default_rng(1234)
            m = gcs.mav
            nan = float("nan")
            base = _valid_frames(gcs, sid)
            c0 = dict(mock.counters)

            def fuzz_received() -> int:  # datagrams since the fuzz began, the vision feed aside
                c, vision = mock.counters, "rx_VISION_POSITION_ESTIMATE"
                return (c["rx_datagrams"] - c0.get("rx_datagrams", 0)) - (
                    c[vision] - c0.get(vision, 0)
                )

            for i in range(10_000):
                kind = i % 6
                if kind == 0:  # random bytes
                    frame = rng.integers(
                        0, 256, int(rng.integers(1, 300)), dtype=np.uint8
                    ).tobytes()
                elif kind == 1:  # a valid frame with flipped bytes (bad CRC or bad fields)
                    raw = bytearray(base[int(rng.integers(len(base)))])
                    for _ in range(int(rng.integers(1, 4))):
                        raw[int(rng.integers(len(raw)))] ^= int(rng.integers(1, 256))
                    frame = bytes(raw)
                elif kind == 2:  # truncated or padded
                    raw = base[int(rng.integers(len(base)))]
                    frame = (
                        raw[: int(rng.integers(1, len(raw)))]
                        if rng.random() < 0.5
                        else raw + bytes(5)
                    )
                elif kind == 3:  # NaN / out-of-range fields in commands for this vehicle
                    frame = m.command_long_encode(
                        sid,
                        1,
                        int(rng.choice([400, 176, 22, 511, 512])),
                        0,
                        nan,
                        float(rng.normal() * 1e9),
                        nan,
                        0,
                        0,
                        0,
                        nan,
                    ).pack(m)
                elif kind == 4:  # commands for other systems and unknown command ids
                    frame = m.command_long_encode(
                        int(rng.integers(100, 250)), 1, 400, 0, 0, 0, 0, 0, 0, 0, 0
                    ).pack(m)
                else:  # setpoints with NaN, zero quaternions, thrust out of range
                    q = [nan, 0.0, 0.0, 0.0] if rng.random() < 0.5 else [0.0, 0.0, 0.0, 0.0]
                    frame = m.set_attitude_target_encode(
                        0, sid, 1, 7, q, 0, 0, 0, float(rng.normal() * 5)
                    ).pack(m)
                gcs.send_raw(frame)
                if i % 50 == 49:  # let the mock take each burst (however slow this machine)
                    await _until(lambda n=i + 1: fuzz_received() >= n, 10.0, "the fuzz")
            await asyncio.sleep(0.5)
            c = mock.counters
            # Every datagram reached the mock, each parsed on its own (no vision datagram
            # is lost to a truncated frame before it: tests/test_mock_bad_input.py).
            assert fuzz_received() >= 10_000
            assert c["rejected_datagram"] > 1000, dict(c)
            assert c["not_for_me"] >= 1000 and c["rejected_setpoint"] >= 1000, dict(c)
            arrived = c["rejected_datagram"] + sum(
                v for k, v in c.items() if k.startswith("rx_") and k != "rx_datagrams"
            )
            assert arrived >= 9000, dict(c)  # loopback UDP may drop a little; nothing else may
            # Still flying where it was, still answering with the right results.
            # Still flying (valid takeoff commands among the fuzz may have sent it to
            # MIS_TAKEOFF_ALT = 2.5 m, as PX4 would) and still answering correctly.
            assert mock.logic.armed and np.all(np.isfinite(mock.vehicle.x))
            where = (mock.logic.mode, mock.est_pos, mock.vehicle.pos, dict(c))
            assert 0.5 < mock.vehicle.pos[2] < 3.0, where
            assert (
                await gcs.command(sid, M.MAV_CMD_COMPONENT_ARM_DISARM, nan) == M.MAV_RESULT_DENIED
            )
            assert await gcs.command(sid, 12345) == M.MAV_RESULT_UNSUPPORTED
            assert await gcs.command(sid, M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED

    run_simulated(run(), 90.0)


def test_odometry_is_accepted_as_vision() -> None:
    nan_cov = [float("nan")] + [0.0] * 20

    def odometry(gcs: Gcs, frame: int) -> None:
        gcs.mav.odometry_send(
            0,
            frame,
            M.MAV_FRAME_BODY_FRD,
            0.0,
            0.0,
            0.0,
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            nan_cov,
            nan_cov,
        )

    async def run() -> None:
        async with mock_and_gcs(vision=False) as (mock, gcs):
            for _ in range(10):
                odometry(gcs, M.MAV_FRAME_LOCAL_FRD)
                await asyncio.sleep(0.02)
            assert mock.logic.position_valid(mock.now)
            odometry(gcs, M.MAV_FRAME_BODY_FRD)  # not a world frame: rejected and counted
            await asyncio.sleep(0.1)
            assert mock.counters["rejected_odometry_frame"] == 1

    run_simulated(run(), 20.0)
