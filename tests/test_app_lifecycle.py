"""The flight app's whole life cycle in-process, on simulated time, against a fake PX4.

Each case runs ``FlightApp.run`` on a :class:`~flightapp.app.simloop.SimTimeLoop`
(``autojump``: minutes of waiting pass in milliseconds) against
:class:`tests.fake_px4.FakePx4` (the mock's flight logic and vehicle, stepped on the
loop's clock), with the motion capture fed by the fake and the operator's commands handed
to the app's handler. It ends with the drone landed and disarmed (or never armed), an exit
status, and the flight log to read the life cycle from. These replace the real-process,
real-time life-cycle tests the project had; the real CLI's own signal wiring is flown end to
end by the lockstep rehearsal in ``tests/test_rehearsal_faults.py`` (SIGINT in the air).

The drone flies alone in its graph (drone 1 of p1, its start point lowered to 0.8 m to keep
every flight a few simulated seconds), except where a second drone is needed that never
comes. Every run is bounded by the app's own timeouts and, as a backstop, by
:data:`SIM_LIMIT_S` simulated and :data:`WALL_LIMIT_S` wall seconds.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import threading
import time
from collections.abc import Callable, Coroutine
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from mavsdk.asyncio.plugins.telemetry import LandedState

from comms import keys, payloads
from comms.payloads import Command, CommandCode
from flightapp.app import simloop
from flightapp.app.cli import build_config, build_parser
from flightapp.app.flight import PX4_SILENT_S, AppConfig, FlightApp
from flightapp.app.px4 import Connect
from flightapp.app.simloop import SimTimeLoop
from flightapp.config import load_formation
from flightapp.flightlog import Flight, read_flight
from mock_px4.autopilot import FlightLogic, MavResult, Mode
from mock_px4.autopilot import LandedState as MockLanded
from tests import fake_px4
from tests.fake_px4 import FakePx4
from tests.support import free_tcp_port

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "deploy" / "scenarios" / "p1.yaml"
T0_S = 1000.0  # the simulated clock at the start: a wall-like time, never 0
PAD = (1.3, 0.2, 0.0)  # drone 1's pad, under its formation start point
START_Z_M = 0.8
# Quicker than PX4's defaults (1.5 m/s up, 0.7 m/s down, 2 s to disarm): fewer seconds.
QUICK = {"MPC_TKO_SPEED": 3.0, "MPC_LAND_SPEED": 2.0, "COM_DISARM_LAND": 0.3}
SIM_LIMIT_S = 120.0
WALL_LIMIT_S = 60.0
TO_TAKEOFF = ["health", "barrier", "arm", "takeoff"]
TO_START = [*TO_TAKEOFF, "goto_start"]  # the phases up to the start point
MISSION = [*TO_START, "wait_start", "formation", "land", "done"]

Script = Callable[[FlightApp, "FakePx4 | None"], Coroutine[Any, Any, None]]


# --- set-up -----------------------------------------------------------------------------------


def graph(tmp_path: Path, n: int = 1) -> Path:
    """Drone 1 alone (n = 1), or with drone 2 as its neighbour (n = 2); drone 1 starts
    1.3 m east of the leader's point, at 0.8 m, and circles it."""
    circle = {
        "x": {"sines": [{"amp": 1.3, "freq_hz": 0.2, "phase_deg": 90}]},
        "y": {"sines": [{"amp": 1.3, "freq_hz": 0.2, "phase_deg": 0}]},
        "z": 0.0,
    }
    opposite = {
        "x": {"sines": [{"amp": -1.3, "freq_hz": 0.2, "phase_deg": 90}]},
        "y": {"sines": [{"amp": -1.3, "freq_hz": 0.2, "phase_deg": 0}]},
        "z": 0.0,
    }
    doc = {
        "name": f"solo{n}",
        "drone_ids": list(range(1, n + 1)),
        "adjacency": [[0]] if n == 1 else [[0, 1], [1, 0]],
        "leader_links": [1] + [0] * (n - 1),
        "formation": {
            "leader": {"x": 0.0, "y": 0.2, "z": START_Z_M},
            "offsets": [circle, opposite][:n],
        },
    }
    path = tmp_path / f"solo{n}.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def config(tmp_path: Path, n: int = 1, duration_s: float = 1.0, **changes: Any) -> AppConfig:
    """Drone 1's config from the real command line; ``changes``: AppConfig timeouts."""
    argv = ["--id", "1", "--graph", str(graph(tmp_path, n)), "--scenario", str(SCENARIO),
            "--swarm", "solo", "--zenoh-listen", str(free_tcp_port()), "--log-dir",
            str(tmp_path), "--no-policy", "--duration", str(duration_s)]  # fmt: skip
    return dataclasses.replace(build_config(build_parser().parse_args(argv)), **changes)


def fake(cfg: AppConfig, **params: float) -> FakePx4:
    return FakePx4(cfg.scenario, cfg.drone_id, PAD, cfg.swarm, params=QUICK | params)


@dataclass
class Outcome:
    code: int
    app: FlightApp
    fake: FakePx4 | None
    log: Flight
    sim_s: float  # simulated seconds the run took
    wall_s: float

    @property
    def lifecycle(self) -> list[dict[str, Any]]:
        return self.log.topics.get("/lifecycle", [])

    @property
    def phases(self) -> list[str]:
        return [r["phase"] for r in self.lifecycle]

    def detail(self, phase: str) -> str:
        details = [r["detail"] for r in self.lifecycle if r["phase"] == phase]
        assert len(details) == 1, self.lifecycle
        return str(details[0])

    def safety(self, kind: str) -> list[dict[str, Any]]:
        return [r for r in self.log.topics.get("/safety", []) if r["kind"] == kind]


def fly(
    cfg: AppConfig,
    px4: FakePx4 | None,
    script: Script | None = None,
    connect: Connect | None = None,
    limit_s: float = SIM_LIMIT_S,
) -> Outcome:
    """Run the app to its end on simulated time; ``script`` runs beside it (the operator,
    the signals, the faults). An app still running after ``limit_s`` simulated or
    :data:`WALL_LIMIT_S` wall seconds fails the test."""
    loop = SimTimeLoop(start_s=T0_S, autojump=True)
    holder: list[FlightApp] = []

    if connect is None:
        assert px4 is not None, "a fake PX4 or a connect"
        connect = fake_px4.connect(px4)

    async def main() -> int:
        app = FlightApp(cfg, clock=loop.time, connect=connect)
        holder.append(app)
        if px4 is not None:  # late-bound: a test may replace the app's handler
            px4.on_mocap = lambda data, key, t: app._on_mocap(data, key, t)
        return await _guarded(app, px4, script, limit_s)

    wall = time.perf_counter()
    code = simloop.run(main(), loop)
    wall = time.perf_counter() - wall
    app = holder[0]
    return Outcome(code, app, px4, read_flight(cfg.log_path), loop.time() - T0_S, wall)


async def _guarded(
    app: FlightApp, px4: FakePx4 | None, script: Script | None, limit_s: float
) -> int:
    loop = asyncio.get_running_loop()
    run = loop.create_task(app.run(), name="app")
    helper = loop.create_task(script(app, px4), name="script") if script else None
    # The wall guard is a thread: it must work even if the loop spins without advancing.
    wall = threading.Timer(WALL_LIMIT_S, loop.call_soon_threadsafe, (run.cancel,))
    wall.daemon = True
    wall.start()
    deadline = loop.time() + limit_s
    try:
        waiting: set[asyncio.Task[Any]] = {run} if helper is None else {run, helper}
        while not run.done():
            left = deadline - loop.time()
            done, _ = await asyncio.wait(waiting, timeout=left, return_when="FIRST_COMPLETED")
            if helper in done:
                waiting.discard(helper)
                if helper.exception() is not None:  # the script's own assertion
                    run.cancel()
                    raise helper.exception()  # type: ignore[misc]
            if not done:
                run.cancel()
                raise AssertionError(f"still running after {limit_s:.0f} s: {app.mission.phase}")
        if run.cancelled():
            raise AssertionError(f"still running after {WALL_LIMIT_S:.0f} s of wall time")
        return run.result()
    finally:
        wall.cancel()
        if helper is not None:
            helper.cancel()


# --- what the operator, the signals and the faults do -----------------------------------------


async def phase(app: FlightApp, name: str, after_s: float = 0.0) -> None:
    """Until the app is in phase ``name``, then ``after_s`` more simulated seconds."""
    while app.mission.phase != name:
        await asyncio.sleep(0.01)
    await asyncio.sleep(after_s)


def command(app: FlightApp, code: CommandCode, time_s: float = 0.0) -> None:
    """An operator command, as ``flightapp-command`` broadcasts it."""
    now = app.clock()
    data = payloads.encode(Command(code, 0, time_s), 0, 0, now)
    app._on_command(data, keys.broadcast_command_key(app.cfg.swarm), now)


async def start(app: FlightApp, _: FakePx4 | None = None) -> None:
    """The operator's START once the drone waits for it, mission time 0 in 0.1 s."""
    await phase(app, "wait_start")
    command(app, CommandCode.START, app.clock() + 0.1)


def stop_in(name: str, after_s: float) -> Script:
    """SIGINT/SIGTERM ``after_s`` into phase ``name`` (the formation: after START)."""

    async def script(app: FlightApp, px4: FakePx4 | None) -> None:
        if name == "formation":
            await start(app)
        await phase(app, name, after_s)
        app.stop.set()

    return script


def in_formation(after_s: float, act: Callable[[FlightApp, FakePx4], None]) -> Script:
    """START, then ``act`` ``after_s`` into the formation."""

    async def script(app: FlightApp, px4: FakePx4 | None) -> None:
        assert px4 is not None
        await start(app)
        await phase(app, "formation", after_s)
        act(app, px4)

    return script


def assert_safe_on_the_ground(out: Outcome) -> None:
    """Disarmed, on the floor, and PX4 says so."""
    assert out.fake is not None
    logic = out.fake.logic
    assert not logic.armed, logic.events
    assert logic.landed == MockLanded.ON_GROUND
    assert out.fake.vehicle.pos[2] == 0.0


def touchdown_s(px4: FakePx4) -> float:
    """When PX4 detected the landing (mock time)."""
    return max(e.time_s for e in px4.logic.events if e.text == "landing detected")


def assert_never_armed(out: Outcome) -> None:
    assert out.fake is not None
    assert "arm" not in out.fake.sent_commands(), out.fake.commands
    assert not out.fake.logic.armed
    assert out.fake.max_z_m == 0.0


# --- a whole flight ---------------------------------------------------------------------------


def test_a_whole_mission_flies_every_phase_and_lands_disarmed(tmp_path: Path) -> None:
    cfg = config(tmp_path)
    out = fly(cfg, fake(cfg), start)
    assert out.code == 0
    assert out.phases == MISSION, out.lifecycle
    assert out.detail("done") == "landed and disarmed"
    px4 = out.fake
    assert px4 is not None
    assert px4.sent_commands() == ["arm", "takeoff altitude", "takeoff", "offboard start", "land"]
    setpoints = out.log.topics["/setpoint"]
    assert 90 <= len(setpoints) <= 101  # 1 s of formation at 100 Hz
    assert all(r["action"] == "fly" for r in setpoints)
    assert px4.sent.setpoint.count >= len(setpoints) + 6  # 6 position setpoints first
    assert px4.sent.visions > 50
    assert abs(px4.max_z_m - START_Z_M) < 0.3
    assert_safe_on_the_ground(out)
    assert "auto-disarm after landing" in [e.text for e in px4.logic.events]
    assert out.log.topics.get("/safety", []) == []
    assert out.sim_s < 10.0


def test_the_log_holds_every_input_a_record_a_period(tmp_path: Path) -> None:
    """The filter runs once a period and so does the inputs' logging: each ``/imu`` and
    ``/mocap`` record holds that period's samples as lists of one length, the samples'
    stamps never repeat or go back from one record to the next, and every sample and pose
    the app took is in the log (those the filter got are counted in ``/counters``)."""
    from estimation import Verdict

    cfg = config(tmp_path)
    out = fly(cfg, fake(cfg), start)
    assert out.code == 0
    imu, mocap = out.log.topics["/imu"], out.log.topics["/mocap"]
    stamps = [t for r in imu for t in r["stamp"]]
    for r in imu:
        assert 1 <= len(r["stamp"]) == len(r["accel_frd"]) == len(r["gyro_frd"]) <= 16
    assert stamps == sorted(set(stamps))
    for r in mocap:
        n = len(r["t_capture"])
        assert n >= 1
        assert all(len(r[k]) == n for k in ("t_arrival", "pos", "quat_wxyz", "verdict"))
        assert set(r["verdict"]) <= {v.value for v in Verdict} | {"pending"}
    sensing = out.log.topics["/counters"][-1]["sensing"]
    to_filter = sum(v for k, v in sensing.items() if k.startswith("imu_") and k != "imu_gap_reset")
    assert 0 <= len(stamps) - to_filter <= 16  # at most the last period's, never fused
    poses = sum(len(r["t_capture"]) for r in mocap)
    fused = sum(v for k, v in sensing.items() if k.startswith("mocap_") and "overflow" not in k)
    assert 0 <= poses - fused <= 8, (poses, sensing)
    assert len(imu) > 100 and poses > 200


def test_an_operator_land_in_formation_lands_and_exits_cleanly(tmp_path: Path) -> None:
    cfg = config(tmp_path, duration_s=30.0)
    out = fly(cfg, fake(cfg), in_formation(0.3, lambda app, _: command(app, CommandCode.LAND)))
    assert out.code == 0
    assert out.phases[-4:] == ["formation", "stopping", "land", "done"], out.lifecycle
    assert_safe_on_the_ground(out)


# --- a stop request (SIGINT/SIGTERM) in every phase -------------------------------------------


def test_a_stop_while_connecting_exits_0_at_once(tmp_path: Path) -> None:
    """PX4 absent, 300 s per try: the stop ends the search, long before a try would."""

    async def script(app: FlightApp, _: FakePx4 | None) -> None:
        await asyncio.sleep(3.0)
        app.stop.set()

    cfg = config(tmp_path)
    out = fly(cfg, None, script, connect=fake_px4.unreachable(timeout_s=300.0, attempts=3))
    assert out.code == 0
    assert out.phases == ["done"]
    assert out.detail("done") == "stopped while connecting to PX4"
    assert out.sim_s == pytest.approx(3.0, abs=0.01)


def test_a_stop_while_waiting_for_px4_without_a_deadline_exits_0(tmp_path: Path) -> None:
    async def script(app: FlightApp, _: FakePx4 | None) -> None:
        await asyncio.sleep(1.0)
        app.stop.set()

    out = fly(config(tmp_path), None, script, connect=fake_px4.connect_until_stopped())
    assert (out.code, out.phases) == (0, ["done"])


def test_a_stop_while_waiting_for_health_exits_0_unarmed(tmp_path: Path) -> None:
    cfg = config(tmp_path)
    out = fly(cfg, fake(cfg, EKF2_EV_CTRL=0), stop_in("health", 1.0))  # PX4 fuses no vision
    assert out.code == 0
    assert out.phases == ["health", "stopping", "done"], out.lifecycle
    assert_never_armed(out)


def test_a_stop_at_the_barrier_exits_0_unarmed(tmp_path: Path) -> None:
    cfg = config(tmp_path, n=2)
    out = fly(cfg, fake(cfg), stop_in("barrier", 1.0))
    assert out.code == 0
    assert out.phases == ["health", "barrier", "stopping", "done"], out.lifecycle
    assert out.detail("barrier") == "waiting for neighbours [2]"
    assert_never_armed(out)


def test_a_stop_armed_on_the_ground_disarms(tmp_path: Path) -> None:
    """The takeoff is acknowledged but never happens: armed on the pad when the stop comes."""
    cfg = config(tmp_path)
    px4 = fake(cfg)
    px4.ignore = {"takeoff"}
    out = fly(cfg, px4, stop_in("takeoff", 1.0))
    assert out.code == 0
    assert out.phases == [*TO_TAKEOFF, "stopping", "disarm", "done"], out.lifecycle
    assert out.detail("disarm") == "armed on the ground"
    assert px4.sent_commands()[-1] == "disarm"
    assert px4.max_z_m == 0.0
    assert_safe_on_the_ground(out)


@pytest.mark.xfail(
    strict=True,
    reason="a stop that comes while the arm command is in flight is not looked at before "
    "the takeoff: _before_takeoff returns after `await px4.arm()` and _takeoff sends "
    "px4.takeoff() at once; only the wait for altitude sees the stop",
)
def test_a_stop_while_arming_does_not_take_off(tmp_path: Path) -> None:
    async def script(app: FlightApp, px4: FakePx4 | None) -> None:
        assert px4 is not None  # SIGTERM as the arm command goes out
        px4.on_command = lambda what: app.stop.set() if what == "arm" else None

    cfg = config(tmp_path, land_timeout_s=2.0)
    px4 = fake(cfg)
    out = fly(cfg, px4, script)
    assert "takeoff" not in px4.sent_commands(), out.lifecycle


@pytest.mark.xfail(
    strict=True,
    reason="_mission reports a stop as done and exits 0 even when _make_safe could not land "
    "and disarm (it logs 'could not make the drone safe' and returns)",
)
def test_a_stop_whose_landing_never_ends_does_not_exit_0(tmp_path: Path) -> None:
    """PX4 never disarms (COM_DISARM_LAND = -1): after the stop the drone sits on the
    floor armed, and the app says ``done``, ``stopped on request``, exit 0."""
    cfg = config(tmp_path, land_timeout_s=2.0)
    out = fly(cfg, fake(cfg, COM_DISARM_LAND=-1), stop_in("wait_start", 0.3))
    assert out.fake is not None
    assert out.code != 0 or not out.fake.logic.armed, out.lifecycle


@pytest.mark.parametrize(
    ("name", "after_s"),
    [("takeoff", 0.3), ("goto_start", 0.1), ("wait_start", 0.3), ("formation", 0.3)],
)
def test_a_stop_in_flight_lands_disarms_and_exits_0(
    tmp_path: Path, name: str, after_s: float
) -> None:
    cfg = config(tmp_path, duration_s=30.0)
    out = fly(cfg, fake(cfg), stop_in(name, after_s))
    assert out.code == 0
    assert out.phases[-4:] == [name, "stopping", "land", "done"], out.lifecycle
    assert out.detail("done") == "stopped on request"
    px4 = out.fake
    assert px4 is not None and px4.max_z_m > 0.3
    assert px4.sent_commands()[-1] == "land"
    assert px4.logic.last_vision_s > touchdown_s(px4) - 0.1  # PX4 had vision all the way
    assert_safe_on_the_ground(out)
    if name == "formation":
        assert len(out.log.topics["/setpoint"]) >= 25  # it did fly the formation


# --- an exception anywhere lands the drone ----------------------------------------------------


def _cycle_raises(app: FlightApp, _: FakePx4) -> None:
    def step(*args: Any, **kwargs: Any) -> Any:
        raise FloatingPointError("injected: control cycle")

    app.cycle.step = step  # type: ignore[method-assign]


def _vision_raises(_: FlightApp, px4: FakePx4) -> None:
    px4.vision_error = ConnectionError("injected: vision task")


def _mocap_handler_raises(app: FlightApp, _: FakePx4) -> None:
    def on_mocap(data: bytes, key: str, t_recv: float) -> None:
        raise KeyError("injected: mocap handler")

    app._on_mocap = on_mocap  # type: ignore[method-assign]


def _imu_raises(_: FlightApp, px4: FakePx4) -> None:
    px4.imu_error = ConnectionResetError("injected: IMU stream")


@pytest.mark.parametrize(
    ("fault", "error"),
    [
        (_cycle_raises, "FloatingPointError: injected: control cycle"),
        (_vision_raises, "ConnectionError: injected: vision task"),
        (_mocap_handler_raises, "callback failed: KeyError: 'injected: mocap handler'"),
        (_imu_raises, "ConnectionResetError: injected: IMU stream"),
    ],
    ids=["control_cycle", "vision_task", "mocap_callback", "imu_stream"],
)
def test_an_exception_in_any_task_or_callback_lands_the_drone(
    tmp_path: Path,
    caplog: pytest.LogCaptureFixture,
    fault: Callable[[FlightApp, FakePx4], None],
    error: str,
) -> None:
    """Not a silent death: the task group cancels the others, the app logs why and lands."""
    cfg = config(tmp_path, duration_s=30.0)
    out = fly(cfg, fake(cfg), in_formation(0.3, fault))
    assert out.code == 1
    assert out.phases[-3:] == ["formation", "abort", "land"], out.lifecycle
    assert out.detail("abort") == error
    assert f"drone 1: abort {error}" in [r.getMessage() for r in caplog.records]
    assert out.fake is not None and out.fake.sent_commands()[-1] == "land"
    assert_safe_on_the_ground(out)


# --- every timeout: exit 1 with one clear line ------------------------------------------------


def test_health_that_never_comes_times_out(tmp_path: Path) -> None:
    cfg = config(tmp_path, health_timeout_s=2.0)
    out = fly(cfg, fake(cfg, EKF2_EV_CTRL=0))
    assert out.code == 1
    assert out.phases == ["health", "abort"], out.lifecycle
    assert out.detail("abort") == "timed out after 2 s waiting for a healthy filter and PX4"
    assert out.sim_s == pytest.approx(2.0, abs=0.5)
    assert_never_armed(out)


def test_a_neighbour_that_never_comes_stops_the_app_at_the_barrier(tmp_path: Path) -> None:
    cfg = config(tmp_path, n=2, barrier_timeout_s=2.0)
    out = fly(cfg, fake(cfg))
    assert out.code == 1
    assert out.phases == ["health", "barrier", "abort"], out.lifecycle
    assert out.detail("abort") == "neighbours [2] not seen within 2 s"
    assert_never_armed(out)


def test_a_takeoff_that_never_climbs_times_out_and_disarms(tmp_path: Path) -> None:
    cfg = config(tmp_path, takeoff_timeout_s=3.0)
    px4 = fake(cfg)
    px4.ignore = {"takeoff"}
    out = fly(cfg, px4)
    assert out.code == 1
    assert out.phases == [*TO_TAKEOFF, "abort", "disarm"], out.lifecycle
    assert out.detail("abort") == "timed out after 3 s waiting for takeoff to 0.80 m"
    assert px4.max_z_m == 0.0
    assert_safe_on_the_ground(out)


def test_a_start_that_never_comes_times_out_and_lands(tmp_path: Path) -> None:
    cfg = config(tmp_path, start_timeout_s=1.0)
    out = fly(cfg, fake(cfg))
    assert out.code == 1
    assert out.phases == [*TO_START, "wait_start", "abort", "land"], out.lifecycle
    assert out.detail("abort") == "timed out after 1 s waiting for START"
    assert_safe_on_the_ground(out)


def test_a_landing_that_never_disarms_times_out(tmp_path: Path) -> None:
    """PX4 never disarms on its own (COM_DISARM_LAND = -1): the app gives up waiting,
    and disarms the drone it finds on the ground."""
    cfg = config(tmp_path, land_timeout_s=2.0)
    out = fly(cfg, fake(cfg, COM_DISARM_LAND=-1), start)
    assert out.code == 1
    assert out.phases[-4:] == ["formation", "land", "abort", "disarm"], out.lifecycle
    assert out.detail("abort") == "timed out after 2 s waiting for touchdown and disarm"
    assert_safe_on_the_ground(out)


# --- refused and unanswered commands ----------------------------------------------------------


def test_a_refused_arm_exits_1_naming_the_command(tmp_path: Path) -> None:
    cfg = config(tmp_path)
    px4 = fake(cfg)
    px4.refuse = {"arm": MavResult.DENIED}
    out = fly(cfg, px4)
    assert out.code == 1
    assert out.phases == ["health", "barrier", "arm", "abort"], out.lifecycle
    assert out.detail("abort") == "arm: DENIED"
    assert not px4.logic.armed and px4.max_z_m == 0.0


def test_a_refused_offboard_lands_the_drone(tmp_path: Path) -> None:
    cfg = config(tmp_path)
    px4 = fake(cfg)
    px4.refuse = {"offboard start": MavResult.TEMPORARILY_REJECTED}
    out = fly(cfg, px4)
    assert out.code == 1
    assert out.phases == [*TO_START, "abort", "land"], out.lifecycle
    assert out.detail("abort") == "offboard start: TEMPORARILY_REJECTED"
    assert_safe_on_the_ground(out)


def test_an_arm_px4_never_answers_times_out_as_px4_does(tmp_path: Path) -> None:
    """``Px4.command`` gives up after 5 s: the mission aborts naming the command."""
    cfg = config(tmp_path)
    px4 = fake(cfg)
    px4.silent, px4.command_timeout_s = {"arm"}, 5.0
    out = fly(cfg, px4)
    assert out.code == 1
    assert out.detail("abort") == "arm: no answer from PX4 within 5 s"


@pytest.mark.xfail(
    strict=True,
    raises=AssertionError,
    reason="FlightApp puts no deadline on a PX4 command and cannot be stopped during one: "
    "`await px4.arm()` in _before_takeoff (likewise takeoff, start_offboard, hold, land) "
    "relies on the Autopilot implementation to time out",
)
def test_a_command_px4_never_answers_does_not_hang_the_app(tmp_path: Path) -> None:
    async def script(app: FlightApp, _: FakePx4 | None) -> None:
        await phase(app, "arm", 1.0)
        app.stop.set()

    cfg = config(tmp_path)
    px4 = fake(cfg)
    px4.silent = {"arm"}  # and no timeout of its own: it awaits forever
    out = fly(cfg, px4, script, limit_s=5.0)
    assert out.code == 0


# --- PX4's link, PX4 taking over, the motion capture ------------------------------------------


def test_a_px4_link_outage_in_formation_is_logged_and_flown_through(tmp_path: Path) -> None:
    """0.8 s without MAVLink either way (less than PX4's COM_OF_LOSS_T): the app logs the
    outage and its end, its filter restarts after the IMU gap, and the flight goes on."""

    async def script(app: FlightApp, px4: FakePx4 | None) -> None:
        assert px4 is not None
        await start(app)
        await phase(app, "formation", 0.3)
        px4.link_down = True
        await asyncio.sleep(0.8)
        px4.link_down = False

    cfg = config(tmp_path, duration_s=1.5)
    out = fly(cfg, fake(cfg), script)
    assert out.code == 0
    assert out.phases == MISSION, out.lifecycle
    [lost] = out.safety("px4_link_lost")
    assert (lost["detail"], lost["action"]) == ("no IMU for > 0.3 s", "log")
    [back] = out.safety("px4_link_back")
    assert back["t"] - lost["t"] == pytest.approx(0.8 - PX4_SILENT_S, abs=0.06)
    assert out.app.sensing.counters["imu_gap_reset"] == 1
    assert_safe_on_the_ground(out)


@pytest.mark.xfail(
    strict=True,
    reason="an IMU stream that stops while the rest of the link works leaves the formation "
    "flying on a frozen estimate: Sensing.state() returns the last filter state (moved on "
    "50 ms at most) however old, the poses wait in Sensing.pending for an IMU that never "
    "comes, and px4_link_lost is only logged",
)
def test_an_imu_that_stops_in_formation_does_not_fly_a_frozen_estimate(tmp_path: Path) -> None:
    """The app should stop flying the formation soon after it sees the IMU gone (with 2 s
    of formation left the drone climbed to 8 m and 7 m out, through the 3.5 m ceiling)."""

    def imu_stops(_: FlightApp, px4: FakePx4) -> None:
        px4.imu_stopped = True

    cfg = config(tmp_path, duration_s=1.5)
    out = fly(cfg, fake(cfg), in_formation(0.2, imu_stops))
    [lost] = out.safety("px4_link_lost")
    late = [r for r in out.log.topics["/setpoint"] if r["t"] > lost["t"] + 0.5]
    assert out.fake is not None
    assert all(r["action"] != "fly" for r in late), f"climbed to {out.fake.max_z_m:.1f} m"


@pytest.mark.xfail(
    strict=True,
    reason="after an abort PX4 gets no vision: the task group that forwarded it is gone and "
    "_make_safe runs only telemetry, so PX4 loses its local position 0.5 s into the landing",
)
def test_after_an_abort_px4_has_vision_until_touchdown(tmp_path: Path) -> None:
    cfg = config(tmp_path, duration_s=30.0)
    out = fly(cfg, fake(cfg), in_formation(0.3, _cycle_raises))
    assert out.code == 1 and out.fake is not None
    last, down = out.fake.logic.last_vision_s, touchdown_s(out.fake)
    assert last > down - 0.1, f"last vision at {last:.2f} s, touchdown at {down:.2f} s"


def test_px4_taking_over_in_formation_lands_the_drone(tmp_path: Path) -> None:
    """A pilot (or PX4's failsafe) switches to HOLD: the app stops flying and lands."""

    def hold(_: FlightApp, px4: FakePx4) -> None:
        px4.logic.command_set_mode(px4.now, Mode.AUTO_LOITER, px4.est_pos)

    cfg = config(tmp_path, duration_s=30.0)
    out = fly(cfg, fake(cfg), in_formation(0.3, hold))
    [record] = out.safety("px4_left_offboard")
    assert record["action"] == "land" and record["detail"].startswith("PX4 in HOLD for ")
    assert out.phases[-3:] == ["formation", "land", "done"], out.lifecycle
    assert out.code == 0
    assert_safe_on_the_ground(out)


def test_motion_capture_lost_in_formation_lands_the_drone(tmp_path: Path) -> None:
    """0.7 s of mocap blackout (over the fence file's mocap_timeout_s of 0.5 s): the app
    stops the formation and lands."""

    async def script(app: FlightApp, px4: FakePx4 | None) -> None:
        assert px4 is not None
        await start(app)
        await phase(app, "formation", 0.3)
        px4.mocap_on = False
        await asyncio.sleep(0.7)
        px4.mocap_on = True

    cfg = config(tmp_path, duration_s=30.0)
    out = fly(cfg, fake(cfg), script)
    assert out.code == 0
    assert out.phases[-3:] == ["formation", "land", "done"], out.lifecycle
    assert out.log.topics["/setpoint"][-1]["action"] == "land"
    assert_safe_on_the_ground(out)


def test_motion_capture_that_the_filter_gates_lands_the_drone(tmp_path: Path) -> None:
    """Poses keep coming but jump 0.5 m for 0.8 s (a rigid body re-assigned, a calibration
    lost): the filter gates every one of them and flies on the IMU alone, so for the fence
    file's 0.5 s mocap timeout it is a blackout: the app lands, saying no pose was
    accepted (and stays landing when the poses are right again)."""

    async def script(app: FlightApp, px4: FakePx4 | None) -> None:
        assert px4 is not None
        await start(app)
        await phase(app, "formation", 0.3)
        px4.mocap_offset_m = np.array([0.0, 0.0, 0.5])
        await asyncio.sleep(0.8)  # over the 0.5 s timeout; then PX4's vision is right again,
        px4.mocap_offset_m = np.zeros(3)  # so that its land detector sees the floor

    cfg = config(tmp_path, duration_s=30.0)
    out = fly(cfg, fake(cfg), script)
    assert out.code == 0
    [record] = out.safety("mocap_lost")
    assert record["action"] == "land" and record["detail"].startswith("no accepted mocap for")
    assert out.phases[-3:] == ["formation", "land", "done"], out.lifecycle
    gated = out.log.topics["/counters"][-1]["sensing"]["mocap_rejected_gate"]
    assert gated >= 0.5 * 50  # the mocap timeout's worth of poses, every one refused
    assert_safe_on_the_ground(out)


# --- no PX4 -----------------------------------------------------------------------------------


def test_no_px4_exits_1_with_one_line(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    url = "udpin://127.0.0.1:14541"
    out = fly(config(tmp_path), None, connect=fake_px4.unreachable(url, 1.0, 2))
    assert out.code == 1
    assert out.phases == ["abort"]
    assert out.detail("abort") == f"no PX4 heartbeat on {url} after 2 × 1 s"
    assert out.sim_s == pytest.approx(2.0, abs=0.01)
    errors = [r for r in caplog.records if r.name.startswith("flightapp")]
    assert [r.getMessage() for r in errors] == [f"drone 1: abort {out.detail('abort')}"]
    assert errors[0].exc_info is None  # one line, no traceback


# --- the test set-up itself -------------------------------------------------------------------


def test_the_test_graphs_load(tmp_path: Path) -> None:
    one, two = load_formation(graph(tmp_path, 1)), load_formation(graph(tmp_path, 2))
    assert (one.drone_ids, two.drone_ids) == ((1,), (1, 2))
    assert np.allclose(one.place(1, 0.0), [*PAD[:2], START_Z_M])


def test_the_fake_px4_at_rest_sends_gravity_and_its_pose(tmp_path: Path) -> None:
    """On the pad, disarmed: the IMU reads 1 g up (FRD: −z), mocap the pad, no local
    position without vision."""
    cfg = config(tmp_path)
    px4 = fake(cfg)
    poses: list[tuple[bytes, str, float]] = []
    px4.on_mocap = lambda *pose: poses.append(pose)

    async def main() -> list[Any]:
        px4.start()
        samples = []
        async for reading in px4.imu_samples(200.0):
            samples.append(reading)
            if len(samples) == 40:
                break
        px4.refresh_state()
        await px4.stop()
        return samples

    samples = simloop.run(main(), SimTimeLoop(start_s=T0_S, autojump=True))
    stamps = np.diff([s.timestamp_us for s in samples])
    assert np.all(stamps == 5000)  # 200 Hz
    accel = np.mean([s.accel_frd_m_s2 for s in samples], axis=0)
    assert np.allclose(accel, [0.0, 0.0, -cfg.scenario.vehicle.gravity_m_s2], atol=0.15)
    assert 18 <= len(poses) <= 22  # 100 Hz for 0.2 s
    _, body = payloads.decode(poses[-1][0])
    assert isinstance(body, payloads.MocapPose)
    assert np.allclose(body.position_m, PAD, atol=0.01)
    assert poses[-1][1] == keys.mocap_key("solo", 1)
    assert not px4.state.local_position_ok and not px4.state.armable
    assert px4.state.landed == LandedState.ON_GROUND and not px4.state.armed


@pytest.mark.xfail(
    strict=True,
    reason="mock_px4 FlightLogic._detect_landing only lands from IN_AIR or LANDING: a land "
    "command while still in TAKEOFF (below 0.2 m) never ends, the drone stays armed",
)
def test_the_mock_lands_a_drone_told_to_land_right_after_takeoff() -> None:
    logic = FlightLogic()
    logic.vision_received(0.0)
    assert logic.command_arm(0.0, True) is MavResult.ACCEPTED
    assert logic.command_takeoff(0.01, np.zeros(3), 1.0) is MavResult.ACCEPTED
    logic.update(0.02, np.array([0.0, 0.0, 0.1]), np.array([0.0, 0.0, 0.5]))  # 10 cm up
    assert logic.command_land(0.03, np.array([0.0, 0.0, 0.1])) is MavResult.ACCEPTED
    for k in range(4, 500):  # 5 s on the floor, with vision
        logic.vision_received(k * 0.01)
        logic.update(k * 0.01, np.zeros(3), np.zeros(3))
    assert logic.landed == MockLanded.ON_GROUND and not logic.armed, logic.events


# --- the simulated loop: what Loop works around -----------------------------------------------


def test_simtimeloop_survives_a_rebuilt_timer_heap() -> None:
    """Over 100 timers, more than half cancelled: asyncio rebuilds its heap as a new list,
    and SimTimeLoop's ``next_timer`` goes on reading the old one (``sleep(5)`` ends at a
    stale timer's time instead)."""

    async def main() -> float:
        loop = asyncio.get_running_loop()
        handles = [loop.call_later(1000.0 + i, lambda: None) for i in range(300)]
        for handle in handles[:250]:
            handle.cancel()
        await asyncio.sleep(0)
        await asyncio.sleep(5.0)
        return loop.time()

    assert simloop.run(main(), SimTimeLoop(autojump=True)) == 5.0


def test_simtimeloop_reaches_a_deadline_a_resolution_away() -> None:
    """``wait_for`` to a deadline closer than the clock's resolution: asyncio runs such a
    timer at once; the loop moves its clock there, so the wait ends (bounded by a count)."""

    async def main() -> int:
        loop, event = asyncio.get_running_loop(), asyncio.Event()
        deadline = loop.time() + 2.0
        spins = 0
        while (left := deadline - loop.time()) > 0 and spins < 1000:
            spins += 1
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(event.wait(), min(left, 0.05))
        return spins

    # 40 waits of 50 ms, and at most one more for what float rounding leaves: no spinning.
    assert simloop.run(main(), SimTimeLoop(start_s=T0_S, autojump=True)) in (40, 41)
