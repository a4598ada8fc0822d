"""``mock-px4 --ids``: several vehicles in one world, each its own MAVLink endpoint. Eight
at once, each reached by its own ground station; a failure injected into one acts on that
one alone; a physics failure stops every endpoint with one line."""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from typing import Any

import numpy as np
import pytest

from mock_px4.cli import (
    PhysicsError,
    WorldError,
    build,
    build_parser,
    main,
    open_zenoh,
    parse_ids,
    serve,
)
from mock_px4.endpoint import mavlink
from mock_px4.swarm import LAG_REPORT_S, MAX_CATCH_UP_TICKS, WAKE_PERIOD_S
from tests.mavlink_gcs import Gcs
from tests.support import (
    assert_usage_error,
    free_tcp_port,
    free_udp_port,
    run_main,
    run_simulated,
)

pytestmark = pytest.mark.slow  # simulated flights of eight vehicles: not in make check

N = 8
M = mavlink


def _args(n: int = N) -> tuple[list[int], list[int], list[str]]:
    gcs, mock = [free_udp_port() for _ in range(n)], [free_udp_port() for _ in range(n)]
    argv = [
        "--ids", f"1-{n}", "--local-port", ",".join(map(str, mock)),
        "--remote-port", ",".join(map(str, gcs)), "--internal-mocap-hz", "50",
        *[f"--start={2.0 * i},0,0" for i in range(n)],
    ]  # fmt: skip
    return gcs, mock, argv


def test_eight_vehicles_in_one_world_each_reached_and_one_failure_for_one() -> None:
    gcs_ports, mock_ports, argv = _args()

    async def run() -> None:
        physics, mocks = build(build_parser().parse_args(argv), asyncio.get_running_loop().time)
        stations = [Gcs(g, m) for g, m in zip(gcs_ports, mock_ports, strict=True)]
        for gcs in stations:
            await gcs.start()
        serving = asyncio.create_task(serve(physics, mocks, 0.0))
        try:
            beats = await asyncio.gather(*(g.wait_for("HEARTBEAT", 5.0) for g in stations))
            assert [hb.get_srcSystem() for hb in beats] == list(range(1, N + 1))
            await asyncio.sleep(1.0)  # internal mocap: every vehicle has a position
            for sid, gcs in enumerate(stations, start=1):
                ok = await gcs.command(sid, M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
                assert ok == M.MAV_RESULT_ACCEPTED, sid
                up = await gcs.command(sid, M.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 6), 1.5)
                assert up == M.MAV_RESULT_ACCEPTED, sid
            await asyncio.sleep(6.0)
            x = physics.world.x
            np.testing.assert_allclose(x[:, 2], 1.5, atol=0.25)  # the seeded sines push
            np.testing.assert_allclose(x[:, 0], 2.0 * np.arange(N), atol=0.25)
            # Motor 1 of vehicle 3 at 30 % for 2 s: only vehicle 3 feels it.
            three = stations[2]
            three.mav.param_set_send(3, 1, b"SYS_FAILURE_EN", 1.0, M.MAV_PARAM_TYPE_INT32)
            await three.wait_for("PARAM_VALUE", where=lambda m: m.param_id == "SYS_FAILURE_EN")
            weak = [M.FAILURE_UNIT_SYSTEM_MOTOR, M.FAILURE_TYPE_WRONG, 1, 2.0, 0.7]
            assert await three.command(3, M.MAV_CMD_INJECT_FAILURE, *weak) == M.MAV_RESULT_ACCEPTED
            others = [i for i in range(N) if i != 2]
            tilt = np.zeros(N)
            for _ in range(20):
                await asyncio.sleep(0.05)
                np.testing.assert_allclose(physics.world.motor_efficiency[2], [0.3, 1, 1, 1])
                np.testing.assert_allclose(physics.world.motor_efficiency[others], 1.0)
                tilt = np.maximum(tilt, np.abs(physics.world.x[:, 6:8]).max(axis=1))
            assert tilt[2] > 3 * tilt[others].max(), tilt
            np.testing.assert_allclose(physics.world.x[others, 2], 1.5, atol=0.25)
        finally:
            serving.cancel()
            await asyncio.gather(serving, return_exceptions=True)
            for gcs in stations:
                gcs.close()

    run_simulated(run(), 60.0)


def test_eight_vehicles_each_reached_at_once_by_mavsdk_and_a_ground_station() -> None:
    """In real time, as a lab's companions and ground station meet it: each vehicle of one
    world streams to its own MAVSDK (the flight app's connection, ``udpin`` on the
    vehicle's remote port) while a pymavlink ground station that spoke first gets the same
    telemetry; each MAVSDK reads its own vehicle's position (the vehicles stand 2 m apart)."""
    mavsdk = pytest.importorskip("mavsdk.asyncio")
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    sdk_ports, mock_ports, argv = _args()
    gcs_ports = [free_udp_port() for _ in range(N)]

    async def reach(sdk: Any, port: int) -> tuple[Any, Any]:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await sdk.first_autopilot(timeout_s=20.0)
        assert system is not None, f"MAVSDK on {port} found no autopilot"
        return system, TelemetryAsync(system)

    async def east_m(telemetry: Any, want: float) -> float:
        """The vehicle's local position east (MAVSDK's NED) once it reads near ``want``:
        MAVSDK's first samples may predate the vehicle's vision fix."""
        east = math.nan
        for _ in range(50):
            east = (await telemetry.position_velocity_ned()).position.east_m
            if abs(east - want) < 0.3:
                break
            await asyncio.sleep(0.1)
        return float(east)

    async def run() -> None:
        physics, mocks = build(build_parser().parse_args(argv), time.monotonic)
        serving = asyncio.create_task(serve(physics, mocks, 0.0))
        stations = [Gcs(g, m) for g, m in zip(gcs_ports, mock_ports, strict=True)]
        cfg = mavsdk.Configuration.create_with_component_type(
            mavsdk.ComponentType.COMPANION_COMPUTER
        )
        sdks = [mavsdk.Mavsdk(cfg) for _ in range(N)]
        try:
            for gcs in stations:
                await gcs.start()
                gcs.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            for sdk in sdks:
                await sdk.__aenter__()
            pairs = zip(sdks, sdk_ports, strict=True)
            reached = await asyncio.gather(*(reach(sdk, port) for sdk, port in pairs))
            beats = await asyncio.gather(*(g.wait_for("HEARTBEAT", 10.0) for g in stations))
            assert [hb.get_srcSystem() for hb in beats] == list(range(1, N + 1))
            easts = await asyncio.gather(
                *(east_m(tel, 2.0 * i) for i, (_, tel) in enumerate(reached))
            )
            np.testing.assert_allclose(easts, 2.0 * np.arange(N), atol=0.3)
        finally:
            for sdk in sdks:
                with contextlib.suppress(Exception):
                    await sdk.__aexit__(None, None, None)
            for gcs in stations:
                gcs.close()
            serving.cancel()
            await asyncio.gather(serving, return_exceptions=True)

    asyncio.run(asyncio.wait_for(run(), 120.0))


def test_a_physics_failure_stops_every_endpoint_in_one_line() -> None:
    _, _, argv = _args(3)

    async def run() -> str:
        physics, mocks = build(build_parser().parse_args(argv), asyncio.get_running_loop().time)
        ticks = 0

        def step() -> None:
            nonlocal ticks
            ticks += 1
            if ticks == 100:
                raise FloatingPointError("the plant diverged")

        physics.world.step = step  # type: ignore[method-assign]
        with pytest.raises(PhysicsError) as failed:
            await serve(physics, mocks, 10.0)
        assert all(m.sink.transport is None for m in mocks)  # every endpoint closed
        return str(failed.value)

    line = run_simulated(run(), 30.0)
    assert "\n" not in line and "FloatingPointError: the plant diverged" in line
    assert line.startswith("the physics failed at t = 0.2") and "every vehicle" in line


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--ids", "1-3,2"], ["twice"]),
        (["--ids", "0-2"], ["1..250"]),
        (["--ids", "a-b"], ["1-4"]),
        (["--ids", "1-2", "--local-port", "20001"], ["1 values for 2 vehicles"]),
        (["--ids", "1-2", "--seed", "1,2,3"], ["3 seeds for 2 vehicles"]),
        (["--ids", "1-2", "--start", "0,0,0"], ["1 given for 2 vehicles"]),
        (["--ids", "1-2", "--truth-log", "/tmp/t.mcap"], ["{id}"]),
        (["--id", "1", "--ids", "1-2"], ["not allowed"]),
    ],
)
def test_bad_ids_and_lists_are_one_line_and_exit_2(args: list[str], words: list[str]) -> None:
    assert_usage_error(run_main(main, *args), "mock-px4", *words)


def test_ids_lists_and_ranges() -> None:
    assert parse_ids("1-3,7") == [1, 2, 3, 7] and parse_ids("5") == [5]


def test_a_failed_endpoint_task_stops_the_world_in_one_line() -> None:
    """In lockstep each endpoint runs its own HEARTBEAT task: if one raises, the world
    stops with one line naming it, instead of flying on with a vehicle MAVSDK will lose."""
    _, _, argv = _args(2)
    args = build_parser().parse_args([*argv, "--sim-time", "--zenoh-listen", str(free_tcp_port())])

    async def run() -> str:
        physics, mocks = build(args)
        session = open_zenoh(mocks, args)

        async def broken() -> None:
            await asyncio.sleep(0.2)
            raise OSError("the socket went away")

        mocks[1]._run_heartbeat = broken  # type: ignore[method-assign]
        with pytest.raises(WorldError) as failed:
            await asyncio.wait_for(serve(physics, mocks, 0.0, session, "t"), 30.0)
        assert all(m.sink.transport is None for m in mocks)
        return str(failed.value)

    line = asyncio.run(run())
    assert "\n" not in line and line.startswith("mock2-broken failed (OSError: the socket")
    assert "every vehicle" in line


def test_a_world_behind_real_time_says_so(caplog: pytest.LogCaptureFixture) -> None:
    """Real time on a machine too slow for the world: every tick costs 4 ms of wall time
    here (the clock runs on), so only half the ticks fit; the world skips the rest and
    says how much of real time it ran, every 5 s."""
    _, _, argv = _args(1)
    # Behind, each wake-up runs its most ticks and the clock moves on by their cost: two
    # reports and a margin take this many wake-ups (a longer run only costs the suite CPU).
    per_wake_s = MAX_CATCH_UP_TICKS * 0.004
    serve_s = 2.5 * LAG_REPORT_S / per_wake_s * WAKE_PERIOD_S

    async def run() -> None:
        loop = asyncio.get_running_loop()
        cost = [0.0]
        physics, mocks = build(build_parser().parse_args(argv), lambda: loop.time() + cost[0])
        step = physics.world.step

        def slow_step() -> None:
            cost[0] += 0.004
            step()

        physics.world.step = slow_step  # type: ignore[method-assign]
        await serve(physics, mocks, serve_s)

    with caplog.at_level("WARNING", logger="mock_px4.swarm"):
        run_simulated(run(), 30.0)
    shares = [float(r.getMessage().split()[4]) for r in caplog.records]
    assert len(shares) >= 2 and all(30.0 < s < 70.0 for s in shares), caplog.text
    assert caplog.records[0].getMessage().startswith("the physics ran at")
