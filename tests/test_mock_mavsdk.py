"""MAVSDK (native 4.x) flies one mock end to end; every step asserted on the mock's truth.

On the swarm clock, as a rehearsal flies it: the test is both the clock and the flight app.
The mock (``MockPx4(lockstep=True)``) moves only when the test grants a step, and a step
waits until the setpoints and vision MAVSDK was given have reached it, so the hover below
flies the same on an idle or a starved machine; only MAVSDK's link (heartbeats, command
acks) runs on the wall clock, with bounds far above what it needs.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import AsyncIterator, Callable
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

from comms.payloads import Px4Flags, SetpointKind, SetpointMark, Step, StepDrone  # noqa: E402
from flightapp.config import load_scenario  # noqa: E402
from flightapp.control.mapping import MappingLimits, attitude_thrust_from_accel  # noqa: E402
from flightapp.control.pid import PositionPid, PositionPidGains  # noqa: E402
from flightapp.model import frames  # noqa: E402
from mock_px4.endpoint import MockPx4  # noqa: E402
from mock_px4.vehicle import MockVehicle, MockVehicleConfig, attitude_law  # noqa: E402
from tests.support import free_udp_port  # noqa: E402

pytestmark = pytest.mark.slow  # MAVSDK's threads and a UDP link: not in make check

ROOT = Path(__file__).resolve().parents[1]


STEP_US = 10_000  # the swarm clock's step
HOVER_EVERY = 2  # the hover loop and the vision feed run at 50 Hz: every second step
WALL_BOUND_S = 10.0  # what MAVSDK's own link may take, in wall time (it needs < 1 s)


@contextlib.asynccontextmanager
async def lockstep_mock() -> AsyncIterator[tuple[MockPx4, int]]:
    scenario = load_scenario(ROOT / "deploy" / "scenarios" / "p1.yaml")
    vehicle = MockVehicle(scenario.vehicle, attitude_law(scenario, "fntsmc"), MockVehicleConfig())
    remote = free_udp_port()
    mock = MockPx4(2, vehicle, local_port=free_udp_port(), remote_port=remote, lockstep=True)
    await mock.start()
    try:
        yield mock, remote
    finally:
        await mock.stop()


class ClockAndApp:
    """The swarm clock and the flight app of one drone: what it gives MAVSDK is counted as
    the app counts it (a :class:`SetpointMark`, the vision count), and each step it grants
    the mock waits until those have arrived before it moves."""

    def __init__(self, mock: MockPx4, mocap: MocapAsync, offboard: OffboardAsync) -> None:
        self.mock, self.mocap, self.offboard = mock, mocap, offboard
        self.t_us = 0
        self.sent = SetpointMark()
        self.visions = 0
        self._cov = Covariance([float("nan")])

    @property
    def t_s(self) -> float:
        return self.t_us * 1e-6

    async def attitude(self, command: Attitude) -> None:
        await self.offboard.set_attitude(command)
        values = (command.roll_deg, command.pitch_deg, command.yaw_deg, command.thrust_value)
        self.sent = SetpointMark(self.sent.count + 1, SetpointKind.ATTITUDE, values)

    async def step(self) -> None:
        """Vision from the truth every second step (what the app forwards from mocap), then
        one step of the mock."""
        if self.t_us // STEP_US % HOVER_EVERY == 0:
            p = frames.enu_to_ned(self.mock.vehicle.pos)
            pose = PositionBody(*map(float, p))
            estimate = VisionPositionEstimate(0, pose, AngleBody(0.0, 0.0, 0.0), self._cov)
            await self.mocap.set_vision_position_estimate(estimate)
            self.visions += 1
        self.t_us += STEP_US
        me = StepDrone(self.mock.system_id, False, False, self.sent, self.visions)
        step = Step(self.t_us, self.t_us // STEP_US, (me,))
        await asyncio.wait_for(self.mock.world_step(step), WALL_BOUND_S)

    async def until(self, done: Callable[[], bool], limit_s: float, what: str) -> None:
        """Step until ``done()``; fail naming ``what`` after ``limit_s`` simulated seconds."""
        end_us = self.t_us + round(limit_s * 1e6)
        while not done():
            assert self.t_us < end_us, f"{what}: not within {limit_s} s (simulated)"
            await self.step()


def attitude_command(
    pid: PositionPid, mock: MockPx4, target: np.ndarray, t_max: float, dt_s: float
) -> Attitude:
    """A hover loop on the mock's truth: PX4-style PID → eq. (6) → NED Euler for MAVSDK,
    thrust as float32 (as the wire carries it, so the mock can match it)."""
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
    return Attitude(*map(float, rpy), float(np.float32(thrust[0] / t_max)))


async def mavsdk_health_ok(tel: TelemetryAsync) -> None:
    """MAVSDK hands health over on a HEARTBEAT, which keeps wall-clock rate (1 Hz)."""
    deadline = time.monotonic() + WALL_BOUND_S
    while True:
        health = await tel.health()
        if health.is_local_position_ok and health.is_armable:
            return
        assert time.monotonic() < deadline, "MAVSDK never reported local position + armable"
        await asyncio.sleep(0.1)


async def fly() -> None:
    async with lockstep_mock() as (mock, port):
        truth = mock.vehicle
        cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        async with Mavsdk(cfg) as sdk:
            await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
            system = await sdk.first_autopilot(timeout_s=WALL_BOUND_S)
            assert system is not None, "MAVSDK did not discover the mock"
            tel, action = TelemetryAsync(system), ActionAsync(system)
            app = ClockAndApp(mock, MocapAsync(system), OffboardAsync(system))

            ready = Px4Flags.LOCAL_POSITION | Px4Flags.ARMABLE  # as MAVSDK will see it
            await app.until(lambda: ready in mock.px4_flags, 5.0, "an estimate PX4 can arm on")
            await mavsdk_health_ok(tel)
            await action.set_takeoff_altitude(1.5)
            await action.arm()
            assert mock.logic.armed
            await action.takeoff()
            await app.until(lambda: abs(truth.pos[2] - 1.5) < 0.1, 15.0, "takeoff to 1.5 m")

            # PX4 switches to hold at the takeoff altitude; let it settle there.
            def settled() -> bool:
                loiter = mock.logic.mode.name == "AUTO_LOITER"
                return loiter and float(np.linalg.norm(truth.vel)) < 0.05

            await app.until(settled, 10.0, "a settled hold after takeoff")
            assert abs(truth.pos[2] - 1.5) < 0.1

            target = np.array([truth.pos[0], truth.pos[1], 1.5])
            pid = PositionPid(PositionPidGains(), 1)
            t_max = truth.params.thrust_max_n
            dt_s = HOVER_EVERY * STEP_US * 1e-6

            async def hover(periods: int) -> float:
                """The 50 Hz hover loop; the worst distance from the target on the truth."""
                worst = 0.0
                for _ in range(periods):
                    await app.attitude(attitude_command(pid, mock, target, t_max, dt_s))
                    for _ in range(HOVER_EVERY):
                        await app.step()
                    worst = max(worst, float(np.linalg.norm(truth.pos - target)))
                return worst

            # PX4 takes OFFBOARD only while a setpoint stream (> 2 Hz) is live: stream first,
            # as its offboard guide says, and send once more right before the request (a
            # HEARTBEAT between the two would make MAVSDK forget it, docs/mavsdk.md).
            await hover(10)
            await app.attitude(attitude_command(pid, mock, target, t_max, dt_s))
            await app.offboard.start()
            await app.step()
            assert (
                await tel.flight_mode() == FlightMode.OFFBOARD or mock.logic.mode.name == "OFFBOARD"
            )
            worst = await hover(250)  # 5 s at 50 Hz, simulated
            assert mock.logic.mode.name == "OFFBOARD"
            assert worst < 0.1, f"hover left the 0.1 m ball: {worst:.3f} m"

            await app.offboard.stop()
            await action.land()
            await app.until(lambda: truth.pos[2] == 0.0, 15.0, "touchdown")
            await app.until(lambda: not mock.logic.armed, 10.0, "auto-disarm after landing")
            assert truth.pos[2] == 0.0


def test_mavsdk_flies_the_mock_end_to_end() -> None:
    asyncio.run(asyncio.wait_for(fly(), timeout=120.0))
