"""The flight app's life cycle on one drone, and the tasks that feed it.

``FlightApp.run`` connects to PX4, joins the swarm, and flies the mission:

    health → barrier (neighbours seen) → arm → takeoff → go to the formation start →
    wait for START → formation (100 Hz) → land → disarmed

One ``asyncio.TaskGroup`` owns every long-lived task (telemetry, IMU, vision forwarding,
idle publishing, the loop watchdog, the mission); a task that fails takes the group down,
and the app then lands the drone before it exits. A stop request (SIGINT/SIGTERM) lands
an airborne drone, disarms one on the ground, and exits cleanly.

Time: the app's clock and its event loop's are the same. In flight that is the wall
clock; in a lockstep rehearsal (``AppConfig.sim_time``) it is the swarm clock's simulated
time (:mod:`flightapp.app.lockstep` on a :class:`~flightapp.app.simloop.SimTimeLoop`), so
every period, wait and timeout here counts simulated seconds. PX4 comes in through
``connect`` (:class:`~flightapp.app.px4.Autopilot`; MAVSDK by default).
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import os
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState

from comms import keys, payloads
from comms.bridge import Inbox, ThreadBridge
from comms.link import NeighbourLink
from comms.payloads import Command, CommandCode, MocapPose, NeighbourState, Status
from comms.session import Endpoints, open_session
from comms.table import LinkLimits, NeighbourTable, Plausibility
from flightapp.app.affinity import LoopPin, cpu_list
from flightapp.app.aio import unless_stopped
from flightapp.app.controller import FormationController
from flightapp.app.cycle import ControlCycle, CycleResult
from flightapp.app.lockstep import AppLockstep, AppReport, StepInputs
from flightapp.app.px4 import Autopilot, Connect, ConnectStoppedError, ImuReading, Px4, Px4Error
from flightapp.app.sensing import MAX_WAITING_IMU, Sensing
from flightapp.app.simloop import SimTimeLoop
from flightapp.config.build import FormationConfig, Scenario
from flightapp.control.policy import PolicyGainSource
from flightapp.flightlog import FlightLog
from flightapp.safety.limits import SafetyConfig
from flightapp.safety.monitor import Action, SafetyMonitor

log = logging.getLogger(__name__)
ARRIVED_M = 0.3  # at the start point: PX4's position hold wanders under the lab's gusts
SETTLED_M_S = 0.5
WATCHDOG_S = 0.25  # control loop silent this long in formation: PX4 hold
OFFBOARD_PRIME = 6  # setpoints at 20 Hz before asking for OFFBOARD
PX4_SILENT_S = 0.3  # no IMU from PX4 for this long: the link is down
ESTIMATE_LOST_S = 0.2  # formation periods without a filter state before landing
LEFT_OFFBOARD_S = 0.5  # PX4 out of OFFBOARD this long in formation: its failsafe has it
# A period's inputs as one record each (flightlog's /imu and /mocap): a list per field
IMU_FIELDS = ("stamp", "accel_frd", "gyro_frd")
MOCAP_FIELDS = ("t_capture", "t_arrival", "pos", "quat_wxyz")


def _input_record(fields: tuple[str, ...]) -> dict[str, list[Any]]:
    return {name: [] for name in fields}


def neighbour_plausibility(safety: SafetyConfig) -> Plausibility:
    """What a neighbour's state must satisfy to be believed: this drone's own fence and
    envelope, which every drone of the swarm flies with (``comms/table.py`` for the margin
    and factors beyond them)."""
    fence = safety.fence
    return Plausibility(
        fence_xy=tuple((float(x), float(y)) for x, y in fence.polygon_xy.tolist()),
        floor_m=float(fence.floor_m),
        ceiling_m=float(fence.ceiling_m),
        speed_max_m_s=safety.speed_max_m_s,
        accel_max_m_s2=safety.accel_max_m_s2,
    )


class Sustained:
    """Whether a condition has held for at least ``limit_s`` without a break."""

    def __init__(self, limit_s: float) -> None:
        self.limit_s = limit_s
        self._since: float | None = None

    def lasted(self, active: bool, now_s: float) -> float | None:
        """Feed the condition now; how long it has held once that reaches ``limit_s``."""
        if not active:
            self._since = None
            return None
        if self._since is None:
            self._since = now_s
        held = now_s - self._since
        return held if held >= self.limit_s else None


class MissionAbortError(RuntimeError):
    """The mission cannot go on (a timeout, a refused command); the drone is made safe."""


class StopRequestedError(Exception):
    """SIGINT/SIGTERM while a phase was waiting."""


@dataclass(frozen=True)
class AppConfig:
    drone_id: int
    swarm: str
    formation: FormationConfig
    scenario: Scenario
    safety: SafetyConfig
    policy: PolicyGainSource | None
    px4_url: str
    zenoh: Endpoints
    zenoh_config: Path
    log_path: Path
    config_texts: dict[str, Any]
    duration_s: float = 40.0
    rate_hz: float = 100.0
    vision_hz: float = 50.0
    # PX4's HIGHRES_IMU rate the app asks for and fuses: every sample costs the filter's
    # predict, its log record and MAVSDK's parsing (docs/performance.md: 100 Hz takes about
    # 12 % off the app's CPU for a few percent of tracking).
    imu_hz: float = 200.0
    connect_timeout_s: float = 5.0
    connect_attempts: int = 3
    health_timeout_s: float = 30.0
    barrier_timeout_s: float = 60.0
    takeoff_timeout_s: float = 30.0
    start_timeout_s: float = 120.0
    land_timeout_s: float = 40.0
    sim_time: bool = False  # lockstep: the swarm clock's time (run on a SimTimeLoop)
    # The loop's thread on a CPU of its own, the others off it (flightapp --loop-cpu).
    loop_cpu: LoopPin | None = None


@dataclass
class Mission:
    """What the tasks share: the latest command, the loop's heartbeat, the own status."""

    phase: str = "connect"
    t0_s: float | None = None  # wall time of mission t = 0 (from START)
    hold_requested: bool = False
    land_requested: bool = False
    status: Status = Status.LANDED
    in_formation: bool = False
    loop_beat_s: float = 0.0
    last_imu_s: float = 0.0  # wall time of the newest IMU sample: the PX4 link's pulse
    link_lost: bool = False
    counters: Counter[str] = field(default_factory=Counter)


class FlightApp:
    def __init__(
        self,
        cfg: AppConfig,
        clock: Callable[[], float] = time.time,
        connect: Connect | None = None,
    ) -> None:
        self.cfg = cfg
        self.clock = clock
        self._connect: Connect = connect or (
            lambda stop: Px4.connect(cfg.px4_url, cfg.connect_timeout_s, cfg.connect_attempts, stop)
        )
        self.sensing = Sensing(stamps_on_clock=cfg.sim_time)
        self._imu_record = _input_record(IMU_FIELDS)  # the period's samples, for the log
        self._mocap_record = _input_record(MOCAP_FIELDS)
        self.mission = Mission()
        s = cfg.scenario
        self.controller = FormationController(
            cfg.formation,
            cfg.drone_id,
            s.spec.control,
            s.vehicle,
            cfg.policy,
            tilt_max_rad=cfg.safety.tilt_max_rad,
            # In lockstep the budget is watched (on the policy's own CPU time) but never
            # acts: an inference takes no simulated time, and the same seed must fly the
            # same flight on any machine (flightapp/app/gains.py).
            budget_clock=time.thread_time if cfg.sim_time else time.perf_counter,
            enforce_budget=not cfg.sim_time,
        )
        self.safety = SafetyMonitor(cfg.safety, dt_s=1.0 / cfg.rate_hz)
        self.cycle = ControlCycle(self.controller, self.safety, cfg.drone_id, 1.0 / cfg.rate_hz)
        self.flight_log = FlightLog(cfg.log_path, {"drone_id": str(cfg.drone_id)})
        self.stop = asyncio.Event()
        self._not_offboard = Sustained(LEFT_OFFBOARD_S)
        self._no_state = Sustained(ESTIMATE_LOST_S)
        self._callback_error: str | None = None  # an exception outside any task
        self._link: NeighbourLink | None = None
        self._lockstep: AppLockstep | None = None
        self._px4: Autopilot | None = None
        # In real time the inputs (IMU, mocap, commands, neighbours' states) wait here, in
        # arrival order, for the loop to take them once a period (comms/bridge.py); lockstep
        # takes each step's inputs at its start instead.
        self.inbox: Inbox | None = None if cfg.sim_time else Inbox()
        self._pump_inbox = asyncio.Event()  # set while no formation loop drains the inbox
        self._pump_inbox.set()

    # --- top level ------------------------------------------------------------------------

    async def run(self) -> int:
        """0 after a completed (or cleanly stopped) flight; 1 if it had to abort."""
        self._log("/config", {"drone_id": self.cfg.drone_id, **self.cfg.config_texts})
        asyncio.get_running_loop().set_exception_handler(self._on_loop_error)
        try:
            async with self._connect(self.stop) as px4:
                return await self._with_px4(px4)
        except ConnectStoppedError as exc:
            self._phase("done", str(exc))
            return 0
        except Px4Error as exc:
            self._phase("abort", str(exc))
            return 1
        finally:
            self._log("/counters", self._counters())
            self.flight_log.close()

    def _counters(self) -> dict[str, dict[str, int]]:
        parts = {
            "app": self.mission.counters,
            "sensing": self.sensing.counters,
            "gains": self.controller.gains.counters,
        }
        if self.inbox is not None:
            parts |= {"inbox": self.inbox.counters}
        if self._link is not None:
            parts |= {"link": self._link.counters, "table": self._link.table.counters}
        if self._lockstep is not None:
            parts |= {"lockstep": self._lockstep.counters}
        return {name: dict(c) for name, c in parts.items()}

    async def _with_px4(self, px4: Autopilot) -> int:
        session = open_session(self.cfg.zenoh, self.cfg.zenoh_config)
        members = frozenset(self.cfg.formation.drone_ids)
        table = NeighbourTable(
            self.cfg.drone_id,
            members,
            frozenset(self.controller.listens_to),
            LinkLimits(stale_after_s=self.cfg.safety.neighbour_stale_after_s),
            neighbour_plausibility(self.cfg.safety),
        )
        link = NeighbourLink(
            session, self.cfg.swarm, table, self.clock, held=self.cfg.sim_time, inbox=self.inbox
        )
        self._link, self._px4 = link, px4
        subscribers: list[Any] = []
        try:
            await link.start()
            subscribers = self._subscribe(session)
            self._pin_loop()  # PX4's and Zenoh's threads are all up now
            if self.cfg.sim_time:
                self._join_clock(session, link, px4)
            return await self._fly(px4, link)
        finally:
            if self._lockstep is not None:
                self._lockstep.stop()
            for sub in subscribers:
                sub.undeclare()
            await link.stop()
            session.close()  # type: ignore[no-untyped-call]

    def _join_clock(self, session: Any, link: NeighbourLink, px4: Autopilot) -> None:
        loop = asyncio.get_running_loop()
        if not isinstance(loop, SimTimeLoop):
            raise MissionAbortError("sim_time needs the app to run on a SimTimeLoop")

        def report() -> AppReport:
            return AppReport(px4.sent, link.last_published_s, self.mission.status)

        self._lockstep = AppLockstep(
            loop, session, self.cfg.swarm, self.cfg.drone_id,
            frozenset(self.controller.listens_to), link.heard_s, self._take_inputs, report,
            px4.state.flags,
            on_clock_lost=lambda: self._leave_simulation("the swarm clock is gone (the "
                                                         "rehearsal ended or died)"),
            on_dropped=lambda: self._leave_simulation("the swarm clock went on without this "
                                                      "app (it was late or gone)"),
        )  # fmt: skip
        self._lockstep.start()

    def _leave_simulation(self, why: str) -> None:
        """Lockstep: the simulation has gone on without this app (or is gone), so nothing it
        does reaches a vehicle and simulated time will not wait for it: keep the log and
        leave at once."""
        self._phase("abort", why)
        self._log("/counters", self._counters())
        self.flight_log.close()
        logging.shutdown()
        os._exit(1)

    def _subscribe(self, session: Any) -> list[Any]:
        loop = asyncio.get_running_loop()
        mocap = ThreadBridge(loop, self._on_mocap, self.clock, inbox=self.inbox)
        commands = ThreadBridge(loop, self._on_command, self.clock, inbox=self.inbox)
        swarm, me = self.cfg.swarm, self.cfg.drone_id
        return [
            session.declare_subscriber(keys.mocap_key(swarm, me), mocap),
            session.declare_subscriber(keys.command_key(swarm, me), commands),
            session.declare_subscriber(keys.broadcast_command_key(swarm), commands),
        ]

    async def _fly(self, px4: Autopilot, link: NeighbourLink) -> int:
        reasons: list[str] = []
        try:
            async with asyncio.TaskGroup() as tg:
                background = [
                    tg.create_task(px4.run_telemetry(), name="telemetry"),
                    tg.create_task(self._run_imu(px4), name="imu"),
                    tg.create_task(self._run_vision(px4), name="vision"),
                    tg.create_task(self._run_idle_publisher(link), name="publisher"),
                    tg.create_task(self._run_watchdog(px4), name="watchdog"),
                ]
                if self.inbox is not None:
                    background.append(tg.create_task(self._run_inbox(), name="inbox"))
                try:
                    code = await self._mission(px4, link)
                finally:
                    for task in background:
                        task.cancel()
            return code
        except* (MissionAbortError, Px4Error) as group:
            reasons += [str(e) for e in group.exceptions]
        except* Exception as group:  # may run after the clause above: both reasons kept
            reasons += [f"{type(e).__name__}: {e}" for e in group.exceptions]
            log.exception("task failed", exc_info=group)
        self._phase("abort", "; ".join(reasons))
        await self._make_safe(px4)
        return 1

    # --- the mission ---------------------------------------------------------------------

    async def _mission(self, px4: Autopilot, link: NeighbourLink) -> int:
        try:
            await self._before_takeoff(px4, link)
            await self._takeoff(px4)
            await self._goto_start(px4)
            await self._wait_start()
            await self._formation(px4, link)
        except StopRequestedError:
            self._phase("stopping", "stop requested")
            await self._make_safe(px4)
            self._phase("done", "stopped on request")
            return 0
        await self._land(px4)
        self._phase("done", "landed and disarmed")
        return 0

    async def _before_takeoff(self, px4: Autopilot, link: NeighbourLink) -> None:
        self._phase("health", "waiting for mocap, the filter and PX4's local position")

        def healthy() -> bool:
            h = self.sensing.health(self.clock())
            return h.ok and px4.state.local_position_ok and px4.state.armable

        await self._wait(healthy, self.cfg.health_timeout_s, "a healthy filter and PX4")
        self._phase("barrier", f"waiting for neighbours {sorted(self.controller.listens_to)}")
        missing = await unless_stopped(
            self.stop, link.wait_for_neighbours(self.cfg.barrier_timeout_s), StopRequestedError()
        )
        if missing:
            raise MissionAbortError(
                f"neighbours {missing} not seen within {self.cfg.barrier_timeout_s:.0f} s"
            )
        self._phase("arm", "")
        await px4.arm()

    async def _takeoff(self, px4: Autopilot) -> None:
        start = self.controller.target(0.0)
        self._phase("takeoff", f"to {start[2]:.2f} m")
        await px4.takeoff(float(start[2]))
        self.mission.status = Status.FLYING

        def up() -> bool:
            own = self.sensing.state(self.clock())
            return own is not None and abs(own.pos_m[2] - start[2]) < ARRIVED_M

        await self._wait(up, self.cfg.takeoff_timeout_s, f"takeoff to {start[2]:.2f} m")

    async def _goto_start(self, px4: Autopilot) -> None:
        start = self.controller.target(0.0)
        self._phase("goto_start", f"to {np.round(start, 2).tolist()}")
        for _ in range(OFFBOARD_PRIME):  # PX4 refuses OFFBOARD before a setpoint stream
            await px4.position(start)
            await asyncio.sleep(0.05)
        await px4.start_offboard()

        def there() -> bool:
            own = self.sensing.state(self.clock())
            return (
                own is not None
                and float(np.linalg.norm(own.pos_m - start)) < ARRIVED_M
                and float(np.linalg.norm(own.vel_m_s)) < SETTLED_M_S
            )

        await self._wait(there, self.cfg.takeoff_timeout_s, "the formation start point")

    async def _wait_start(self) -> None:
        self._phase("wait_start", "at the start point, waiting for START")
        self.mission.status = Status.WAITING  # ready: what the operator waits for
        await self._wait(lambda: self.mission.t0_s is not None, self.cfg.start_timeout_s, "START")
        t0 = self.mission.t0_s
        assert t0 is not None
        await self._wait(lambda: self.clock() >= t0, max(t0 - self.clock(), 0.0) + 5.0, "t0")

    async def _formation(self, px4: Autopilot, link: NeighbourLink) -> None:
        assert self.mission.t0_s is not None
        t0 = self.mission.t0_s
        self._phase("formation", f"t0 = {t0:.3f}, {self.cfg.duration_s:.0f} s")
        self._pin_loop()  # any thread started since, off the loop's CPU
        # The filter may be restarting after an IMU gap: give it what the loop would.
        await self._wait(
            lambda: self.sensing.state(self.clock()) is not None,
            ESTIMATE_LOST_S,
            "a state estimate",
        )
        own = self.sensing.state(self.clock())
        assert own is not None  # checked just above, in the same event-loop step
        self.controller.reset(own.pos_m, own.vel_m_s)
        period = 1.0 / self.cfg.rate_hz
        loop = asyncio.get_running_loop()
        next_tick = loop.time()
        last_start = next_tick
        self.mission.in_formation = True
        self._pump_inbox.clear()  # this loop takes the inputs now, at the top of each period
        try:
            while not self.stop.is_set() and not self.mission.land_requested:
                if self.inbox is not None:
                    self.inbox.drain()
                now = self.clock()
                self._settle(now)
                if now - t0 >= self.cfg.duration_s:
                    return
                started, cpu_started = loop.time(), time.thread_time()
                wall_started = time.perf_counter()
                late = started - next_tick
                result = self._cycle(now, now - t0, link)
                if result is None:  # no estimate this period (the filter is restarting)
                    if self._estimate_lost(now):
                        return
                    next_tick = loop.time() + period  # a skipped period, not a late one
                    await asyncio.sleep(period)
                    continue
                # The cycle's own work, state to setpoint: wall time (what the deadline
                # sees, preemption included) and this thread's CPU time (the work itself).
                compute = loop.time() - started
                cpu = time.thread_time() - cpu_started
                wall = time.perf_counter() - wall_started
                self._no_state.lasted(False, now)
                if result.action is Action.LAND:
                    self._write(result, now)
                    return
                if self._px4_took_over(px4, now):
                    self._write(result, now)
                    self.mission.status = Status.FAILSAFE
                    return
                # Then the I/O, the setpoint first: PX4, the neighbours, the flight log.
                await self._send(px4, result)
                published = result.publish
                if self.mission.link_lost:  # our commands reach nobody: neighbours must not follow
                    published = dataclasses.replace(published, status=Status.FAILSAFE)
                link.publish(published)
                self._write(result, now)
                self._timing(now, started - last_start, compute, cpu, wall, late, period)
                last_start = started
                self.mission.loop_beat_s = loop.time()
                next_tick += period
                if loop.time() > next_tick:  # overran: skip to the next slot, no burst
                    next_tick = loop.time()
                await asyncio.sleep(max(next_tick - loop.time(), 0.0))
        finally:
            self.mission.in_formation = False
            self._pump_inbox.set()
        if self.stop.is_set():
            raise StopRequestedError

    def _estimate_lost(self, now: float) -> bool:
        """No filter state (it restarts after an IMU gap and needs the next pose): skip the
        period, MAVSDK keeps the last setpoint; after ESTIMATE_LOST_S, land."""
        lasted = self._no_state.lasted(True, now)
        if lasted is None:
            return False
        detail = f"no state estimate for {lasted:.2f} s"
        self._log("/safety", {"kind": "estimate_lost", "detail": detail, "action": "land"})
        return True

    def _px4_took_over(self, px4: Autopilot, now: float) -> bool:
        """PX4 left OFFBOARD (its failsafe after a link outage, or a pilot): the app stops
        flying the formation rather than fight it, logs it, and lands."""
        lasted = self._not_offboard.lasted(px4.state.mode != FlightMode.OFFBOARD, now)
        if lasted is None:
            return False
        detail = f"PX4 in {px4.state.mode.name} for {lasted:.1f} s"
        self._log("/safety", {"kind": "px4_left_offboard", "detail": detail, "action": "land"})
        return True

    def _cycle(self, now: float, t_mission: float, link: NeighbourLink) -> CycleResult | None:
        own = self.sensing.state(now)
        if own is None:
            return None
        health = self.sensing.health(now)
        neighbours = {j: e.state for j, e in link.neighbours().items()}
        # While the filter gates pose after pose (it has diverged, or the mocap jumped), the
        # fence file's mocap timeout counts from the last pose it accepted: the estimate is
        # on the IMU alone, as in a blackout. Poses that wait for a late IMU (a PX4 link
        # outage) are not gated and do not count here: that is the link's failsafe.
        mocap_age = self.sensing.mocap_age_s(now)
        if health.consecutive_rejections:
            mocap_age = max(mocap_age, health.time_since_mocap_s)
        result = self.cycle.step(
            now,
            t_mission,
            own,
            neighbours,
            link.missing(),
            mocap_age,
            operator_hold=self.mission.hold_requested,
        )
        estimate = {  # lists, not arrays: cheaper for the flight log to encode
            "pos": own.pos_m.tolist(),
            "vel": own.vel_m_s.tolist(),
            "accel_bias": own.accel_bias_m_s2.tolist(),
            "yaw": own.yaw_rad,
            "pos_sigma": health.position_sigma_m,
            "ok": health.ok,
        }
        result.records.insert(0, ("/estimate", estimate))
        self.mission.status = result.publish.status
        return result

    def _write(self, result: CycleResult, now: float) -> None:
        """The cycle's records, stamped with the instant the cycle ran for."""
        for topic, record in result.records:
            self._log(topic, record, now)

    async def _send(self, px4: Autopilot, result: CycleResult) -> None:
        await px4.attitude(result.rho_d, result.thrust_frac)

    async def _land(self, px4: Autopilot) -> None:
        self._phase("land", "")
        self.mission.status = Status.LANDED
        await px4.land()

        def down() -> bool:
            return not px4.state.armed and px4.state.landed == LandedState.ON_GROUND

        await self._wait(down, self.cfg.land_timeout_s, "touchdown and disarm", stoppable=False)

    async def _make_safe(self, px4: Autopilot) -> None:
        """Land if airborne, disarm if armed on the ground; never raises. Runs its own
        telemetry, because the task group that had it may be gone."""
        telemetry = asyncio.create_task(px4.run_telemetry(), name="telemetry-safe")
        try:
            await asyncio.sleep(0.3)  # fresh armed / landed state
            if px4.state.armed and px4.state.landed == LandedState.ON_GROUND:
                self._phase("disarm", "armed on the ground")
                await px4.disarm()
            elif px4.state.armed:
                await self._land(px4)
        except (Px4Error, MissionAbortError) as exc:
            log.error("could not make the drone safe: %s", exc)
        finally:
            telemetry.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await telemetry

    # --- waiting -------------------------------------------------------------------------

    async def _wait(
        self, done: Callable[[], bool], timeout_s: float, what: str, stoppable: bool = True
    ) -> None:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while not done():
            if stoppable and self.stop.is_set():
                raise StopRequestedError
            if loop.time() > deadline:
                raise MissionAbortError(f"timed out after {timeout_s:.0f} s waiting for {what}")
            await asyncio.sleep(0.05)

    # --- background tasks ----------------------------------------------------------------

    async def _run_imu(self, px4: Autopilot) -> None:
        lockstep, inbox = self._lockstep, self.inbox
        if inbox is not None:  # real time: each sample, stamped on arrival, into the inbox
            put, take, clock = inbox.put, self._take_imu, self.clock
            await px4.stream_imu(self.cfg.imu_hz, lambda sample: put(take, sample, clock()))
            return
        try:
            if lockstep is not None:
                lockstep.inputs.imu_reading = True
            async for sample in px4.imu_samples(self.cfg.imu_hz):
                if lockstep is not None:  # taken at the start of the step it belongs to
                    lockstep.inputs.add_imu(sample)
                else:
                    self._take_imu(sample, self.clock())
        finally:
            if lockstep is not None:  # nobody reads the IMU now: the steps must not wait
                lockstep.inputs.imu_reading = False

    def _take_imu(self, s: ImuReading, now: float) -> None:
        stamp = s.timestamp_us * 1e-6
        self.sensing.on_imu(stamp, s.accel_frd_m_s2, s.gyro_frd_rad_s, now)
        self.mission.last_imu_s = now
        imu = self._imu_record
        imu["stamp"].append(stamp)
        imu["accel_frd"].append(s.accel_frd_m_s2)
        imu["gyro_frd"].append(s.gyro_frd_rad_s)
        if len(imu["stamp"]) >= MAX_WAITING_IMU:  # nobody settled for a while
            self._settle(now)

    def _settle(self, now: float) -> None:
        """Once a period, after its inputs were taken: the filter's work on them
        (:meth:`Sensing.fuse`), and one ``/imu`` and one ``/mocap`` record holding the
        period's samples (a record per sample was 400 records a second)."""
        fused = self.sensing.fuse()
        imu = self._imu_record
        if imu["stamp"]:
            self._log("/imu", imu, now)
            self._imu_record = _input_record(IMU_FIELDS)
        poses = self._mocap_record
        if poses["t_capture"]:
            verdicts = {t: v.value for t, v in fused}
            poses["verdict"] = [verdicts.get(t, "pending") for t in poses["t_capture"]]
            self._log("/mocap", poses, now)
            self._mocap_record = _input_record(MOCAP_FIELDS)

    def _take_inputs(self, inputs: StepInputs, now: float) -> None:
        """Lockstep: one step's inputs, at its start: the IMU, then mocap, each in arrival
        order, then the neighbours' states the step contract says this step sees."""
        for sample in inputs.imu:
            self._take_imu(sample, now)
        for pose in inputs.mocap:
            self._take_mocap(pose, now)
        self._settle(now)
        if self._link is not None:
            self._link.take_held(now, inputs.fresh_from)

    async def _run_inbox(self) -> None:
        """Real time outside the formation loop (which drains the inbox itself at the top of
        each period): take the inputs at the loop's rate."""
        assert self.inbox is not None
        period = 1.0 / self.cfg.rate_hz
        while True:
            await self._pump_inbox.wait()
            self.inbox.drain()
            self._settle(self.clock())
            await asyncio.sleep(period)

    async def _run_vision(self, px4: Autopilot) -> None:
        """Forward fresh mocap to PX4's estimator, so PX4 has local position (and loses it
        when mocap stops, as it would on a real indoor vehicle)."""
        period = 1.0 / self.cfg.vision_hz
        sent_for: float | None = None
        while True:
            pose = self.sensing.last_pose
            fresh = pose is not None and self.clock() - pose.t_capture_s < 0.2
            if pose is not None and fresh and pose.t_capture_s != sent_for:
                stamp_us = int(pose.t_capture_s * 1e6)
                await px4.send_vision(pose.position_m, pose.quat_wxyz, stamp_us)
                sent_for = pose.t_capture_s
            await asyncio.sleep(period)

    async def _run_idle_publisher(self, link: NeighbourLink) -> None:
        """Outside the formation the app still publishes its state (20 Hz), so neighbours see
        it for the start barrier and know what it is doing."""
        while True:
            # Every task due at this instant runs first (the formation loop among them), so
            # whether the loop has taken over publishing is decided by the mission, not by
            # which of two timers of the same instant the event loop happened to pop first
            # (in lockstep that order would change what a neighbour's cycle sees).
            await asyncio.sleep(0)
            if not self.mission.in_formation:
                own = self.sensing.state(self.clock())
                if own is not None:
                    z = np.zeros(3)
                    link.publish(
                        NeighbourState(
                            own.pos_m, own.vel_m_s, z, z, self.mission.status, self.clock()
                        )
                    )
            await asyncio.sleep(0.05)

    async def _run_watchdog(self, px4: Autopilot) -> None:
        """Three things nobody else notices. MAVSDK re-sends the last setpoint forever, so a
        stalled loop would keep flying it: if the formation loop misses its beat for
        WATCHDOG_S, put PX4 in hold. A silent PX4 link (no IMU for PX4_SILENT_S) is
        logged when it goes and when it comes back; PX4's own failsafe acts meanwhile.
        And an exception in a loop callback (a Zenoh input), which asyncio would only
        log, aborts the mission like one in a task: the drone lands."""
        loop = asyncio.get_running_loop()
        while True:
            await asyncio.sleep(0.05)
            if self._callback_error is not None:
                raise MissionAbortError(f"callback failed: {self._callback_error}")
            m = self.mission
            self._watch_link()
            if m.in_formation and m.loop_beat_s and loop.time() - m.loop_beat_s > WATCHDOG_S:
                m.counters["watchdog_hold"] += 1
                self._log(
                    "/safety",
                    {"kind": "watchdog", "detail": "control loop stalled", "action": "hold"},
                )
                await px4.hold()
                m.land_requested = True

    def _watch_link(self) -> None:
        m = self.mission
        if not m.last_imu_s:
            return
        silent = self.clock() - m.last_imu_s > PX4_SILENT_S
        if silent != m.link_lost:
            m.link_lost = silent
            kind = "px4_link_lost" if silent else "px4_link_back"
            m.counters[kind] += 1
            log.warning("drone %d: %s", self.cfg.drone_id, kind)
            self._log("/safety", {"kind": kind, "detail": f"no IMU for > {PX4_SILENT_S} s"
                                  if silent else "IMU flowing again", "action": "log"})  # fmt: skip

    def _on_loop_error(self, loop: asyncio.AbstractEventLoop, context: dict[str, Any]) -> None:
        """asyncio's handler for exceptions nobody awaits: have the watchdog abort the
        mission, log the first with its traceback, count the rest (a broken input handler
        fails on every message)."""
        self.mission.counters["callback_errors"] += 1
        if self._callback_error is not None:
            return
        exc = context.get("exception")
        self._callback_error = (
            f"{type(exc).__name__}: {exc}" if exc is not None else str(context["message"])
        )
        log.error("unhandled: %s", context["message"], exc_info=exc)

    # --- inputs from Zenoh ----------------------------------------------------------------

    def _on_mocap(self, data: bytes, key: str, t_recv: float) -> None:
        try:
            _, body = payloads.decode(data)
        except payloads.PayloadError as exc:
            self.mission.counters[f"mocap_rejected_{exc.reason}"] += 1
            return
        if not isinstance(body, MocapPose) or body.body != self.cfg.drone_id:
            self.mission.counters["mocap_rejected_body"] += 1
            return
        if self._lockstep is not None:
            self._lockstep.inputs.add_mocap(body)
        else:
            self._take_mocap(body, t_recv)

    def _take_mocap(self, body: MocapPose, t_recv: float) -> None:
        self.sensing.on_mocap(body, t_recv)
        poses = self._mocap_record
        poses["t_capture"].append(body.t_capture_s)
        poses["t_arrival"].append(t_recv)
        poses["pos"].append(body.position_m.tolist())
        poses["quat_wxyz"].append(body.quat_wxyz.tolist())

    def _on_command(self, data: bytes, key: str, t_recv: float) -> None:
        try:
            _, body = payloads.decode(data)
        except payloads.PayloadError as exc:
            self.mission.counters[f"command_rejected_{exc.reason}"] += 1
            return
        if not isinstance(body, Command) or body.target not in (0, self.cfg.drone_id):
            self.mission.counters["command_rejected_target"] += 1
            return
        self.mission.counters[f"command_{body.code.name.lower()}"] += 1
        if body.code is CommandCode.START and self.mission.t0_s is None:
            self.mission.t0_s = body.time_s
        elif body.code is CommandCode.HOLD:
            self.mission.hold_requested = True
        elif body.code is CommandCode.RESUME:
            self.mission.hold_requested = False
        elif body.code is CommandCode.LAND:
            self.mission.land_requested = True
            self.stop.set()

    # --- logging -------------------------------------------------------------------------

    def _pin_loop(self) -> None:
        pin = self.cfg.loop_cpu
        if pin is None:
            return
        moved = pin.apply()
        record = {"loop_cpu": pin.cpu, "other_cpus": sorted(pin.others),
                  "threads_moved": moved, "phase": self.mission.phase}  # fmt: skip
        log.info("drone %d: loop on CPU %d, %d other threads on CPUs %s", self.cfg.drone_id,
                 pin.cpu, moved, cpu_list(pin.others))  # fmt: skip
        self._log("/affinity", record)

    def _phase(self, phase: str, detail: str) -> None:
        self.mission.phase = phase
        level = logging.ERROR if phase == "abort" else logging.INFO
        log.log(level, "drone %d: %s %s", self.cfg.drone_id, phase, detail)
        self._log("/lifecycle", {"phase": phase, "detail": detail})

    def _timing(
        self,
        now: float,
        period: float,
        compute: float,
        cpu: float,
        wall: float,
        late: float,
        dt: float,
    ) -> None:
        """A deadline miss: the cycle started a whole period late, or ran longer than one
        (on the app's clock: simulated time in lockstep, where the cycle takes none).
        ``wall_s`` is the wall clock at the record (lockstep logs show pauses there)."""
        miss = late > dt or compute > dt
        if miss:
            self.mission.counters["deadline_miss"] += 1
        record = {"period_s": period, "compute_s": compute, "cpu_s": cpu, "late_s": late,
                  "compute_wall_s": wall, "wall_s": time.time(),
                  "deadline_miss": miss}  # fmt: skip
        self._log("/timing", record, now)

    def _log(self, topic: str, record: dict[str, Any], t_s: float | None = None) -> None:
        self.flight_log.write(topic, self.clock() if t_s is None else t_s, record)
