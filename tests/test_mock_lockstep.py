"""The mock autopilot on the swarm clock (``MockPx4(lockstep=True)``): it moves only when a
step is granted, exactly to the step's end; its streams and stamps are simulated time; an
offboard setpoint counts as new only when the app's step report says it sent one, and
MAVSDK's re-sends are modelled on simulated time while the app lives."""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import AsyncIterator
from pathlib import Path

import numpy as np
import pytest

from comms.payloads import Px4Flags, Role, SetpointKind, SetpointMark, Step, StepDrone
from flightapp.config import load_scenario
from flightapp.model import frames
from mock_px4.autopilot import Mode
from mock_px4.endpoint import MockPx4
from mock_px4.vehicle import MockVehicle, MockVehicleConfig, attitude_law
from tests.mavlink_gcs import Gcs, mavlink
from tests.support import free_udp_port

pytestmark = pytest.mark.slow  # real processes or real time, or minutes: not in make check

ROOT = Path(__file__).resolve().parents[1]
STEP_US = 10_000


@contextlib.asynccontextmanager
async def lockstep_mock(system_id: int = 2) -> AsyncIterator[tuple[MockPx4, Gcs]]:
    scenario = load_scenario(ROOT / "deploy" / "scenarios" / "p1.yaml")
    vehicle = MockVehicle(scenario.vehicle, attitude_law(scenario, "fntsmc"), MockVehicleConfig())
    gcs_port, mock_port = free_udp_port(), free_udp_port()
    mock = MockPx4(
        system_id, vehicle, local_port=mock_port, remote_port=gcs_port, lockstep=True,
        internal_mocap_hz=50.0,  # a position estimate, so it can arm
    )  # fmt: skip
    gcs = Gcs(gcs_port, mock_port)
    await gcs.start()
    await mock.start()
    try:
        yield mock, gcs
    finally:
        await mock.stop()
        gcs.close()


class Stepper:
    """Grants steps to one mock as the swarm clock would, with its app's report."""

    def __init__(self, mock: MockPx4) -> None:
        self.mock = mock
        self.t_us = 0
        self.sent = SetpointMark()
        self.app_gone = False

    async def steps(self, n: int) -> None:
        for _ in range(n):
            self.t_us += STEP_US
            me = StepDrone(self.mock.system_id, self.app_gone, False, self.sent)
            done = await asyncio.wait_for(self.mock.world_step(Step(self.t_us, 0, (me,))), 5.0)
            assert done.role is Role.WORLD and done.t_us == self.t_us


def attitude_mark(count: int, rho_enu: np.ndarray, thrust: float) -> SetpointMark:
    r_ned = frames.attitude_enu_flu_to_ned_frd(frames.euler_to_matrix(rho_enu))
    roll, pitch, yaw = np.degrees(frames.matrix_to_euler(r_ned))
    return SetpointMark(count, SetpointKind.ATTITUDE, (roll, pitch, yaw, thrust))


def send_attitude(gcs: Gcs, system_id: int, rho_enu: np.ndarray, thrust: float) -> None:
    q = frames.euler_enu_to_quat_ned(rho_enu)
    gcs.mav.set_attitude_target_send(0, system_id, 1, 7, [float(v) for v in q], 0, 0, 0, thrust)


def test_time_moves_only_with_the_steps_and_stamps_are_simulated() -> None:
    async def main() -> None:
        async with lockstep_mock() as (mock, gcs):
            await asyncio.sleep(0.3)  # wall time passes: the mock does not move
            assert mock.now == 0.0 and mock.physics.ticks == 0
            await Stepper(mock).steps(50)
            assert mock.now == pytest.approx(0.5) and mock.physics.ticks == 250  # 500 Hz
            await asyncio.sleep(0.05)
            imu = gcs.inbox["HIGHRES_IMU"]
            stamps = np.array([m.time_usec for m in imu])
            assert len(imu) == 100 and stamps[-1] == mock.last_imu_us <= 500_000
            # 200 Hz of simulated time, each sample at a physics instant (500 Hz).
            assert np.all(stamps % 2_000 == 0) and np.diff(stamps).max() <= 6_000
            assert np.diff(stamps).mean() == pytest.approx(5_000, rel=0.02)
            assert len(gcs.inbox["ATTITUDE"]) == 25  # 50 Hz of simulated time

    asyncio.run(main())


def test_heartbeats_keep_wall_clock_rate_while_the_simulation_waits() -> None:
    async def main() -> None:
        async with lockstep_mock() as (_, gcs):
            await asyncio.sleep(2.2)
            assert len(gcs.inbox["HEARTBEAT"]) >= 2  # 1 Hz of wall time, no step granted

    asyncio.run(main())


def test_what_mavsdk_will_report_is_announced_with_the_step_that_changed_it() -> None:
    """MAVSDK hands health, armed and mode to the app only on a HEARTBEAT: the mock sends one
    right after the message that changed MAVSDK's view, reports that view in its DONE, and
    its wall-clock heartbeats between steps repeat it."""

    def beat(msg: object) -> tuple[bool, int]:
        armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)  # type: ignore[attr-defined]
        return armed, int(msg.custom_mode)  # type: ignore[attr-defined]

    async def main() -> None:
        async with lockstep_mock() as (mock, gcs):
            stepper = Stepper(mock)
            assert mock.px4_flags & Px4Flags.LOCAL_POSITION == 0
            for _ in range(200):
                await stepper.steps(1)
                if mock.px4_flags & Px4Flags.ARMABLE:
                    break
            await asyncio.sleep(0.05)
            flags = mock.px4_flags
            assert flags & (Px4Flags.LOCAL_POSITION | Px4Flags.ARMABLE | Px4Flags.ON_GROUND)
            assert not flags & (Px4Flags.ARMED | Px4Flags.OFFBOARD)
            kinds = [m.get_type() for m in gcs.arrivals]
            healthy = next(
                i for i, m in enumerate(gcs.arrivals)
                if m.get_type() == "SYS_STATUS"
                and m.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK
            )  # fmt: skip
            assert "HEARTBEAT" in kinds[healthy + 1 :]  # the news, announced in its step
            assert await gcs.command(mock.system_id, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == 0
            ack = next(i for i, m in enumerate(gcs.arrivals) if m.get_type() == "COMMAND_ACK")
            assert beat(gcs.arrivals[ack - 1])[0]  # armed: announced before the ack
            assert mock.px4_flags & Px4Flags.ARMED
            mock.logic.armed = False  # a change no step has announced yet
            gcs.inbox["HEARTBEAT"].clear()
            await gcs.wait_for("HEARTBEAT", 2.5)  # a wall-clock beat between steps
            between = [beat(m) for m in gcs.arrivals[ack:] if m.get_type() == "HEARTBEAT"]
            assert all(armed for armed, _ in between)  # repeats what was announced
            await stepper.steps(1)
            assert not mock.px4_flags & Px4Flags.ARMED  # the step announces it

    asyncio.run(main())


async def _offboard(mock: MockPx4, gcs: Gcs, stepper: Stepper) -> np.ndarray:
    """Arm and enter OFFBOARD attitude; the level attitude setpoint it flies."""
    await stepper.steps(10)  # vision arrives
    sid = mock.system_id
    assert await gcs.command(sid, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == 0
    rho = np.zeros(3)
    for k in (1, 2):
        send_attitude(gcs, sid, rho, 0.1)
        stepper.sent = attitude_mark(k, rho, 0.1)
        await stepper.steps(1)
    assert await gcs.command(sid, mavlink.MAV_CMD_DO_SET_MODE, 129, 6, 0) == 0
    assert mock.logic.mode is Mode.OFFBOARD
    return rho


def test_a_new_setpoint_is_waited_for_and_taken_at_the_step() -> None:
    async def main() -> None:
        async with lockstep_mock() as (mock, gcs):
            stepper = Stepper(mock)
            rho = await _offboard(mock, gcs, stepper)
            sp = mock.logic.setpoint
            assert sp is not None and sp.thrust_frac == pytest.approx(0.1)
            # The app reports a third setpoint before it has reached the mock: the step waits.
            stepper.sent = attitude_mark(3, rho, 0.4)
            step = asyncio.ensure_future(stepper.steps(1))
            await asyncio.sleep(0.1)
            assert not step.done() and mock.now == pytest.approx(0.12)
            send_attitude(gcs, mock.system_id, rho, 0.4)
            await step
            sp = mock.logic.setpoint
            assert sp is not None and sp.thrust_frac == pytest.approx(0.4, abs=1e-6)
            assert sp.time_s == pytest.approx(0.12)  # the instant the step began

    asyncio.run(main())


def test_resends_are_not_new_setpoints_and_mavsdks_resend_is_modelled() -> None:
    async def main() -> None:
        async with lockstep_mock() as (mock, gcs):
            stepper = Stepper(mock)
            rho = await _offboard(mock, gcs, stepper)
            for _ in range(5):  # MAVSDK's own re-sends of the last setpoint (wall time)
                send_attitude(gcs, mock.system_id, rho, 0.1)
            await asyncio.sleep(0.05)
            taken = mock._setpoints_taken
            await stepper.steps(200)  # 2 s: the app lives, sends nothing new
            assert mock._setpoints_taken == taken
            sp = mock.logic.setpoint  # kept alive at 20 Hz of simulated time, as MAVSDK would
            assert sp is not None and mock.now - sp.time_s <= 0.05 + 1e-9
            stepper.app_gone = True  # its process died: nothing re-sends any more
            await stepper.steps(150)
            sp = mock.logic.setpoint  # older than COM_OF_LOSS_T: in the air, the failsafe
            assert sp is not None and mock.now - sp.time_s > mock.logic.params["COM_OF_LOSS_T"]

    asyncio.run(main())


def test_a_setpoint_that_never_comes_is_given_up_after_its_bound() -> None:
    async def main() -> None:
        async with lockstep_mock() as (mock, gcs):
            stepper = Stepper(mock)
            await _offboard(mock, gcs, stepper)
            stepper.sent = attitude_mark(9, np.array([0.1, 0.0, 0.0]), 0.3)
            await stepper.steps(1)  # waits up to STEP_INPUT_WAIT_S, then goes on
            assert mock.counters["step_inputs_late"] == 1
            assert mock.now == pytest.approx(0.13) and not math.isnan(mock.now)

    asyncio.run(main())
