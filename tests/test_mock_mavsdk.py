"""MAVSDK (native 4.x) flies one mock end to end; every step asserted on the mock's truth."""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import AsyncIterator
from pathlib import Path

import numpy as np
import pytest

mavsdk = pytest.importorskip("mavsdk")
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.mocap import (  # noqa: E402
    AngleBody,
    Covariance,
    MocapAsync,
    PositionBody,
    VisionPositionEstimate,
)
from mavsdk.asyncio.plugins.offboard import Attitude, OffboardAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync  # noqa: E402

from flightapp.config import load_scenario  # noqa: E402
from flightapp.control.mapping import MappingLimits, attitude_thrust_from_accel  # noqa: E402
from flightapp.control.pid import PositionPid, PositionPidGains  # noqa: E402
from flightapp.model import frames  # noqa: E402
from mock_px4.endpoint import MockPx4  # noqa: E402
from mock_px4.vehicle import MockVehicle, MockVehicleConfig, attitude_law  # noqa: E402
from tests.support import free_udp_port, wait_until  # noqa: E402

# Real time: MAVSDK's threads and the test's 50 Hz hover loop on the wall clock, so a machine
# starved of CPU (a flight's burners beside it) can lose the hover; never beside a flight.
pytestmark = [pytest.mark.slow, pytest.mark.wall_clock]

ROOT = Path(__file__).resolve().parents[1]


@contextlib.asynccontextmanager
async def running_mock() -> AsyncIterator[tuple[MockPx4, int]]:
    scenario = load_scenario(ROOT / "deploy" / "scenarios" / "p1.yaml")
    vehicle = MockVehicle(scenario.vehicle, attitude_law(scenario, "fntsmc"), MockVehicleConfig())
    remote = free_udp_port()
    mock = MockPx4(2, vehicle, local_port=free_udp_port(), remote_port=remote)
    await mock.start()
    try:
        yield mock, remote
    finally:
        await mock.stop()


async def feed_mocap(mocap: MocapAsync, mock: MockPx4, stop: asyncio.Event) -> None:
    """What the flight app does: forward motion capture (here the mock's truth) to PX4."""
    cov = Covariance([float("nan")])
    while not stop.is_set():
        p = frames.enu_to_ned(mock.vehicle.pos)
        await mocap.set_vision_position_estimate(
            VisionPositionEstimate(0, PositionBody(*map(float, p)), AngleBody(0.0, 0.0, 0.0), cov)
        )
        await asyncio.sleep(0.02)


def attitude_command(
    pid: PositionPid, mock: MockPx4, target: np.ndarray, t_max: float, dt_s: float
) -> Attitude:
    """A hover loop on the mock's truth: PX4-style PID → eq. (6) → NED Euler for MAVSDK.
    ``dt_s`` is the time since the last command as this loop saw it: on a loaded machine
    the 50 Hz loop runs late, and a PID told 20 ms when 80 went by winds up wrong."""
    v = mock.vehicle
    accel = pid.step(
        v.pos[None], v.vel[None], target[None], np.zeros((1, 3)), np.zeros((1, 3)), dt_s
    )
    rho, thrust = attitude_thrust_from_accel(
        accel, np.zeros(1), v.params.mass_kg, 9.8, MappingLimits(0.5, t_max)
    )
    rpy = np.degrees(
        frames.matrix_to_euler(frames.attitude_enu_flu_to_ned_frd(frames.euler_to_matrix(rho[0])))
    )
    return Attitude(float(rpy[0]), float(rpy[1]), float(rpy[2]), float(thrust[0] / t_max))


async def fly() -> None:
    async with running_mock() as (mock, port):
        truth = mock.vehicle
        cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        async with Mavsdk(cfg) as sdk:
            await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
            system = await sdk.first_autopilot(timeout_s=5.0)
            assert system is not None, "MAVSDK did not discover the mock"
            tel, action = TelemetryAsync(system), ActionAsync(system)
            mocap, offboard = MocapAsync(system), OffboardAsync(system)
            stop = asyncio.Event()
            feeder = asyncio.create_task(feed_mocap(mocap, mock, stop))
            try:
                deadline = time.monotonic() + 10.0
                while True:
                    health = await tel.health()
                    if health.is_local_position_ok and health.is_armable:
                        break
                    assert time.monotonic() < deadline, (
                        "health never reported local position + armable"
                    )
                    await asyncio.sleep(0.1)

                await action.set_takeoff_altitude(1.5)
                await action.arm()
                assert mock.logic.armed
                await action.takeoff()
                await wait_until(lambda: abs(truth.pos[2] - 1.5) < 0.1, 15.0, "takeoff to 1.5 m")
                # PX4 switches to hold at the takeoff altitude; let it settle there.
                await wait_until(
                    lambda: (
                        mock.logic.mode.name == "AUTO_LOITER" and np.linalg.norm(truth.vel) < 0.05
                    ),
                    10.0,
                    "a settled hold after takeoff",
                )
                assert abs(truth.pos[2] - 1.5) < 0.1

                target = np.array([truth.pos[0], truth.pos[1], 1.5])
                pid = PositionPid(PositionPidGains(), 1)
                t_max = truth.params.thrust_max_n
                # PX4 takes OFFBOARD only while a setpoint stream (> 2 Hz) is live: stream
                # first, as its offboard guide says, rather than trust MAVSDK's resend to
                # have gone out before the mode command.
                last = time.monotonic()

                def command() -> Attitude:
                    nonlocal last
                    now = time.monotonic()
                    dt, last = min(max(now - last, 1e-3), 0.2), now
                    return attitude_command(pid, mock, target, t_max, dt)

                for _ in range(10):
                    await offboard.set_attitude(command())
                    await asyncio.sleep(0.02)
                await offboard.start()
                assert (
                    await tel.flight_mode() == FlightMode.OFFBOARD
                    or mock.logic.mode.name == "OFFBOARD"
                )
                worst = 0.0
                for _ in range(250):  # 5 s at 50 Hz
                    await offboard.set_attitude(command())
                    worst = max(worst, float(np.linalg.norm(truth.pos - target)))
                    await asyncio.sleep(0.02)
                assert mock.logic.mode.name == "OFFBOARD"
                assert worst < 0.1, f"hover left the 0.1 m ball: {worst:.3f} m"

                await offboard.stop()
                await action.land()
                await wait_until(lambda: truth.pos[2] == 0.0, 15.0, "touchdown")
                await wait_until(lambda: not mock.logic.armed, 10.0, "auto-disarm after landing")
                assert truth.pos[2] == 0.0
            finally:
                stop.set()
                await feeder


def test_mavsdk_flies_the_mock_end_to_end() -> None:
    asyncio.run(asyncio.wait_for(fly(), timeout=90.0))
