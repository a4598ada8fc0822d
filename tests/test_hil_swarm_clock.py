"""The HIL wire on the swarm clock: ``mock-px4 --hil-sitl --sim-time`` and
``mock-px4 --sim tcp:// --sim-time`` as separate processes, the clock driven from here.

The mock firmware is its drone's world member of the swarm clock: it ticks on the
world's HIL_SENSORs up to each granted step and holds its answer to the next one until the
clock grants the step after, so the world, which waits for every answer (no freewheeling on
the swarm clock), keeps the swarm's time however long the clock takes. The world's mocap
poses (on Zenoh, stamped with the world's time) show where the world's time is.
"""

from __future__ import annotations

import asyncio
import time
from pathlib import Path

import pytest

from comms import keys, payloads
from comms.lockstep import ClockServer, SwarmClock
from comms.payloads import Role
from comms.session import loopback, open_session
from tests.support import free_tcp_port, free_udp_port
from tests.test_hil_firmware import Proc, mock_px4

SWARM = "hilclock"
PAUSE_S = 1.5  # wall seconds the clock holds between two steps


@pytest.mark.slow
def test_the_world_keeps_the_swarm_clocks_time_through_its_firmware(tmp_path: Path) -> None:
    clock_port, world_zenoh, fw_zenoh, hil_port = (free_tcp_port() for _ in range(4))
    world = Proc(
        mock_px4(
            "--id", "1", "--hil-sitl", "--sim-time", "--hil-speed", "0", "--hil-port",
            str(hil_port), "--hil-connect-timeout", "60", "--hil-wait", "10", "--mocap-zenoh",
            "--swarm", SWARM, "--zenoh-listen", str(world_zenoh), "--zenoh-connect",
            str(clock_port), "--mocap-latency-ms", "6", "--mocap-jitter-ms", "1",
        ),
        tmp_path / "world.stderr",
    )  # fmt: skip
    firmware: Proc | None = None
    captures: list[float] = []
    ahead: list[tuple[float, float]] = []  # (capture time, clock time) of poses from the future
    try:
        world.wait_line(f"waits for PX4 on tcp://127.0.0.1:{hil_port}", 30.0)
        firmware = Proc(
            mock_px4(
                "--id", "1", "--sim", f"tcp://127.0.0.1:{hil_port}", "--sim-time",
                "--swarm", SWARM, "--zenoh-listen", str(fw_zenoh), "--zenoh-connect",
                str(clock_port), "--local-port", str(free_udp_port()), "--remote-port",
                str(free_udp_port()), "--sim-connect-timeout", "30",
            ),
            tmp_path / "firmware.stderr",
        )  # fmt: skip

        async def drive() -> tuple[dict[object, str], list[int]]:
            session = open_session(loopback(clock_port))
            clock = SwarmClock([1], roles=[Role.WORLD], member_timeout_s=30.0)
            server = ClockServer(session, SWARM, clock, speed_factor=0.0)

            def on_pose(sample: object) -> None:
                _, pose = payloads.decode(sample.payload.to_bytes())  # type: ignore[attr-defined]
                captures.append(pose.t_capture_s)
                if pose.t_capture_s > clock.t_s + 1e-9:
                    ahead.append((pose.t_capture_s, clock.t_s))

            sub = session.declare_subscriber(keys.mocap_key(SWARM, 1), on_pose)
            await server.start()
            done_us = []
            try:
                assert await server.wait_for_members(60.0) == []
                for k in range(200):  # 2 s of simulated time
                    await asyncio.wait_for(server.run_step(), 30.0)
                    done_us.append(clock.last[min(clock.last)].t_us)
                    if k == 99:
                        await asyncio.sleep(PAUSE_S)  # the swarm waits: so must the world
                await asyncio.sleep(0.5)  # the last poses in flight
                return dict(clock.gone), done_us
            finally:
                server.stop()
                sub.undeclare()
                session.close()

        started = time.monotonic()
        gone, done_us = asyncio.run(asyncio.wait_for(drive(), 120.0))
        assert time.monotonic() - started >= PAUSE_S
    finally:
        for p in (firmware, world):
            if p is not None:
                p.end()
    assert not gone
    assert done_us == [10_000 * (k + 1) for k in range(200)]  # each step answered, in order
    # The world never ran ahead of the clock: no pose captured after the clock's time ...
    assert not ahead, ahead[:5]
    # ... and it kept up: poses every 5 ms of the 2 s, but the last ones still in latency.
    assert len(captures) >= 390, len(captures)
    assert max(captures) >= 2.0 - 0.012
    world_lines = world.lines()
    assert any("lockstep from t = 0" in ln for ln in world_lines), world_lines
    assert not [ln for ln in world_lines if "sent no HIL_ACTUATOR_CONTROLS" in ln], world_lines
    assert firmware is not None
    fw_lines = firmware.lines()
    assert not [ln for ln in fw_lines if "no HIL_SENSOR" in ln or "error" in ln], fw_lines
