"""The world as PX4's simulator over TCP (SITL): one listening port per vehicle (asyncio).

``mock-px4 --ids 1-4 --hil-sitl`` flies the same world as the in-process mock (the
:class:`~mock_px4.swarm.Physics` of a :class:`~mock_px4.world.World`, its
:class:`~mock_px4.environment.Environment` and each vehicle's
:class:`~mock_px4.sensing.Sensing`), but each vehicle's firmware is PX4 SITL (or a stand-in),
a process of its own on the other end of a TCP stream (``docs/mock.md``, "PX4's simulator
interface on the wire"):

- vehicle k listens on ``host:(port + k − 1)`` and PX4 connects (PX4 calls ``connect()``
  until it succeeds, and never reconnects: a second connection is closed and counted);
- one step is 4 ms (:data:`~mock_px4.hil_link.STEP_US`, PX4's 250 Hz; ``step_us`` sets
  another, e.g. 2 ms for the mock firmware's inner loop): the world ticks its physics to the
  step's end, then sends every vehicle its HIL_SENSOR (its time the step's end, first
  4000 µs), its HIL_STATE_QUATERNION when PX4 asked for it (SET_MESSAGE_INTERVAL) and,
  only for a scenario with a ``hil_gps`` section, its HIL_GPS at that rate (on the step
  nearest each due time; indoors there is none: the mocap feeds PX4 vision instead);
- HIL_ACTUATOR_CONTROLS that answers the last HIL_SENSOR sets the vehicle's motor commands;
- the clock freewheels at real time until every connected vehicle has answered once, then
  runs in lockstep: a step only when every vehicle answered the last one, or after
  ``wait_s`` of wall time; a vehicle silent that long is said so in one line, counted and
  flown with its motors off until it answers the current step again, and the world no
  longer waits for it, so the others go on (with nobody to wait for, real time);
- on the swarm clock (``first_wait_s`` given: ``mock-px4 --hil-sitl --sim-time``) there is
  no freewheeling, since the world's time must stay the swarm's: lockstep from the first
  step, each vehicle's first answer waited for up to ``first_wait_s`` (its firmware holds
  it until the swarm clock grants the step, after every process of the rehearsal has
  started), every later one up to ``wait_s``;
- pacing (``speed``): at 1.0 a lockstep step also waits for its instant on the wall clock,
  so the world runs no faster than real time (as Gazebo and jMAVSim pace; the flight app,
  MAVSDK and QGroundControl count wall time), at F > 0 no faster than F times real time,
  at 0 as fast as PX4 answers; freewheeling and nobody to wait for go at F times real
  time (at 0: real time);
- a vehicle whose connection closes flies with its motors off from then on (one line).
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import math
import os
import signal
from collections import Counter
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from flightapp.config.schema import HilGps
from mock_px4.hil_link import STEP_US, FrameReader, HilEncoder, Motors, motor_commands
from mock_px4.sensing import Sensing, next_due
from mock_px4.swarm import Physics

log = logging.getLogger("mock-px4")  # its lines read "mock-px4: hil: ..." (the CLI's format)

HEARTBEAT_PERIOD_S = 1.0
INTERVAL_MAX_US = 60e6  # SET_MESSAGE_INTERVAL: at least once a minute
BACKLOG_MAX = 1 << 20  # bytes queued for a PX4 that does not read (about 40 s of frames)
TRUTH_MSG = mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION
ACCEPTED, DENIED = int(mavlink.MAV_RESULT_ACCEPTED), int(mavlink.MAV_RESULT_DENIED)
UNSUPPORTED = int(mavlink.MAV_RESULT_UNSUPPORTED)


class HilError(Exception):
    """PX4 could not reach the world (no connection in time, a port that will not open):
    one line, exit status 2."""


class HilWorldError(Exception):
    """The world's physics failed: one line, exit status 1."""


def advance(physics: Physics, t_usec: int, then: str) -> None:
    """The world's physics to ``t_usec``; a failure of it is :class:`HilWorldError`, one
    line that ends with what happens ``then``."""
    try:
        physics.advance_to(t_usec * 1e-6)
    except Exception as exc:
        raise HilWorldError(
            f"the physics failed at t = {t_usec * 1e-6:.3f} s ({type(exc).__name__}: "
            f"{exc}); {then}"
        ) from exc


class WireVehicle:
    """A vehicle of a :class:`~mock_px4.swarm.Physics` whose firmware is on the wire (PX4
    SITL or a board in HITL): the world's tick has nothing to ask of it, its motor commands
    arrive as HIL_ACTUATOR_CONTROLS between steps."""

    def before_tick(self, t: float) -> None:
        pass

    def after_tick(self, t_next: float) -> None:
        pass

    def after_physics(self, t_state: float) -> None:
        pass


class HilLink(WireVehicle, asyncio.Protocol):
    """One vehicle's link to its PX4: the listening port's one connection, what comes in
    (counted in :attr:`counters`), and the frames of each step out."""

    def __init__(
        self, system_id: int, row: int, host: str, port: int, physics: Physics, sensing: Sensing
    ) -> None:
        self.system_id = system_id
        self.row = row
        self.host, self.port = host, port
        self.url = f"tcp://{host}:{port}"
        self.physics = physics
        self.world = physics.world
        self.sensing = sensing
        self.counters: Counter[str] = Counter()
        self.reader = FrameReader(self.counters)
        self.encoder = HilEncoder(system_id)
        self.transport: asyncio.Transport | None = None
        self.gone = False  # its connection closed: motors off from then on
        self.last_sent_usec = 0  # the time of the last HIL_SENSOR sent
        self.answered_usec = -1  # the time of the last HIL_SENSOR answered
        self.joined = False  # answered once: the world's lockstep waits for it
        self.silent = False  # missed a lockstep step; motors off until it answers
        self.truth_period_us = 0  # HIL_STATE_QUATERNION's interval (0: not asked for)
        self._next_truth_us = 0.0
        self.step_us = STEP_US  # the world's step (its HilWorld sets it)
        self.gps: HilGps | None = None  # the scenario's hil_gps (None: no HIL_GPS, indoors)
        self._next_gps_us = 0.0  # the due time of the next HIL_GPS (0: one period in)
        self._taken = False  # the port's one connection has come
        self.on_answer: Callable[[HilLink], None] = lambda link: None
        self.on_gone: Callable[[HilLink], None] = lambda link: None

    @property
    def live(self) -> bool:
        return self.transport is not None and not self.gone

    # --- the connection -------------------------------------------------------------------

    def accept(self) -> asyncio.Protocol:
        """The protocol of a new connection on the port: this link the first time, after that
        one that closes it at once (PX4 never reconnects; counted)."""
        if not self._taken:
            self._taken = True
            return self
        return _Refused(self)

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        assert isinstance(transport, asyncio.Transport)
        self.transport = transport
        log.info("hil: vehicle %d: PX4 connected to %s", self.system_id, self.url)
        self._write(self.encoder.heartbeat())

    def connection_lost(self, exc: Exception | None) -> None:
        if self.gone:
            return
        self.gone = True
        self.world.commands[self.row] = 0.0
        if self.transport is not None:
            log.warning(
                "hil: vehicle %d: PX4 closed %s at t = %.3f s; its motors are off "
                "(PX4 never reconnects)", self.system_id, self.url, self.physics.now,
            )  # fmt: skip
        self.on_gone(self)

    def close(self) -> None:
        self.gone = True
        if self.transport is not None:
            self.transport.close()

    def _write(self, data: bytes) -> None:
        """To PX4, unless its connection is gone or PX4 has stopped reading (a backlog of
        :data:`BACKLOG_MAX` bytes: frames dropped and counted, memory bounded)."""
        if not self.live or self.transport is None or self.transport.is_closing():
            return  # (asyncio logs every write to a closing socket as an error)
        if self.transport.get_write_buffer_size() > BACKLOG_MAX:
            self.counters["dropped_backlog"] += 1
            return
        self.transport.write(data)

    # --- in -------------------------------------------------------------------------------

    def data_received(self, data: bytes) -> None:
        for msg in self.reader.feed(data):
            self._handle(msg)

    def _handle(self, msg: Any) -> None:
        msg_id = msg.get_msgId()
        if msg_id == mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS:
            self._on_controls(msg)
        elif msg_id == mavlink.MAVLINK_MSG_ID_COMMAND_LONG:
            self._on_command(msg)
        else:
            self.counters[f"rx_{msg.get_type().lower()}"] += 1

    def _on_controls(self, msg: Any) -> None:
        motors = motor_commands(msg, self.last_sent_usec)
        if not isinstance(motors, Motors):
            self.counters[f"rejected_{motors}"] += 1
            return  # never acted on: the previous command stays
        self.counters["controls" if motors.armed else "controls_disarmed"] += 1
        self.world.commands[self.row] = motors.commands
        self.answered_usec = msg.time_usec
        self.joined = True
        if self.silent:
            self.silent = False
            log.info("hil: vehicle %d answers again at t = %.3f s", self.system_id,
                     msg.time_usec * 1e-6)  # fmt: skip
        self.on_answer(self)

    def _on_command(self, msg: Any) -> None:
        """SET_MESSAGE_INTERVAL for HIL_STATE_QUATERNION (PX4 asks 5000 µs once connected);
        acked, as every COMMAND_LONG."""
        result = UNSUPPORTED
        if msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_interval(msg.param1, msg.param2)
        self.counters[f"command_{'accepted' if result == ACCEPTED else 'refused'}"] += 1
        self._write(self.encoder.ack(msg.command, result, msg.get_srcSystem(),
                                     msg.get_srcComponent()))  # fmt: skip

    def _set_interval(self, msg_id: float, interval_us: float) -> int:
        if msg_id != TRUTH_MSG:
            return UNSUPPORTED  # the only message it streams on request
        if interval_us == -1 or interval_us == 0:  # stop; the default is not to send it
            self.truth_period_us = 0
            return ACCEPTED
        if not 0 < interval_us <= INTERVAL_MAX_US:  # NaN fails too
            return DENIED
        self.truth_period_us = max(1, round(interval_us))
        self._next_truth_us = float(self.last_sent_usec)
        return ACCEPTED

    # --- out ------------------------------------------------------------------------------

    def send_step(self, time_usec: int) -> None:
        """The step that ended at ``time_usec``: HIL_SENSOR, then the truth if it is due,
        then HIL_GPS if the scenario asks for it and this step is the nearest to its due."""
        self.last_sent_usec = time_usec
        gps_due = self._gps_due(time_usec)
        if not self.live:
            return
        sample = self.sensing.read(self.world, time_usec * 1e-6)
        data = self.encoder.sensor(dataclasses.replace(sample, time_usec=time_usec))
        if self.truth_period_us and time_usec >= self._next_truth_us:
            self._next_truth_us = next_due(self._next_truth_us, time_usec, self.truth_period_us)
            x, accel = self.world.x[self.row], self.world.accel[self.row]
            data += self.encoder.truth(
                time_usec, x, accel, self.sensing.suite.model.home_alt_amsl_m
            )
        if gps_due and self.gps is not None:
            data += self.encoder.gps(
                time_usec, self.world.x[self.row], self.gps.eph_m, self.gps.epv_m,
                self.gps.satellites, self.sensing.suite.model.home_alt_amsl_m,
            )  # fmt: skip
        self._write(data)

    def _gps_due(self, time_usec: int) -> bool:
        """Whether the step ending at ``time_usec`` is the one nearest a HIL_GPS due time
        (every 1/rate s from the start, in phase: 5 Hz is every 50th step, 3 Hz the steps
        nearest 333.3 ms apart); due times passed meanwhile (a gap) are skipped, no burst."""
        if self.gps is None:
            return False
        period = 1e6 / self.gps.rate_hz
        if self._next_gps_us == 0.0:
            self._next_gps_us = period
        if time_usec < self._next_gps_us - self.step_us / 2:
            return False
        while self._next_gps_us - self.step_us / 2 <= time_usec:
            self._next_gps_us += period
        return True

    def heartbeat(self) -> None:
        self._write(self.encoder.heartbeat())


class _Refused(asyncio.Protocol):
    """A second connection on a vehicle's port: closed at once, counted, said once."""

    def __init__(self, link: HilLink) -> None:
        self.link = link

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        transport.close()
        link = self.link
        if not link.counters["refused_connections"]:
            log.warning("hil: vehicle %d: a second connection to %s refused (PX4 connects "
                        "once)", link.system_id, link.url)  # fmt: skip
        link.counters["refused_connections"] += 1


class HilWorld:
    """The scheduler of a world whose firmwares are PX4 on the wire (see the module doc)."""

    def __init__(
        self, physics: Physics, links: list[HilLink], wait_s: float,
        wall: Callable[[], float] | None = None, speed: float = 1.0,
        first_wait_s: float | None = None, step_us: int = STEP_US,
    ) -> None:  # fmt: skip
        if not (speed >= 0 and math.isfinite(speed)):
            raise ValueError("speed must be finite and >= 0")
        if step_us <= 0 or round(step_us * 1e-6 / physics.world.h, 9) % 1:
            raise ValueError(f"a step of {step_us} µs is not a whole number of physics ticks")
        self.step_us = step_us
        self.physics = physics
        self.links = links
        self.wait_s = wait_s
        self.first_wait_s = first_wait_s  # None: freewheel until every PX4 has answered
        self.speed = speed  # x real time at most; 0: as fast as PX4 answers
        step_s = step_us * 1e-6
        self.period_s = step_s / speed if speed > 0 else step_s  # a paced step's wall time
        self._wall = wall  # None: the event loop's clock (a test's simulated one)
        self.steps = 0
        self.lockstep = first_wait_s is not None
        self._servers: list[asyncio.Server] = []
        self._wake: asyncio.Future[None] | None = None
        self._waiting: list[HilLink] = []
        self._stopping = False
        self._deadline: float | None = None  # real time: the wall instant of the next step
        for link in links:
            link.on_answer = link.on_gone = self._check_answers
            link.step_us = step_us

    def wall(self) -> float:
        return self._wall() if self._wall is not None else asyncio.get_running_loop().time()

    @property
    def time_usec(self) -> int:
        return self.steps * self.step_us

    async def listen(self) -> None:
        """Open every vehicle's port (a port that will not open: :class:`HilError`)."""
        loop = asyncio.get_running_loop()
        for link in self.links:
            try:
                server = await loop.create_server(link.accept, link.host, link.port)
            except OSError as exc:
                why = os.strerror(exc.errno) if exc.errno else str(exc)
                raise HilError(
                    f"hil: vehicle {link.system_id}: cannot listen on {link.url} ({why})"
                ) from None
            self._servers.append(server)
            log.info("hil: vehicle %d waits for PX4 on %s", link.system_id, link.url)

    async def wait_connected(self, timeout_s: float) -> None:
        """Until every vehicle's PX4 has connected; after ``timeout_s`` (wall) a
        :class:`HilError` naming the first that has not."""
        end = self.wall() + timeout_s
        while not self._stopping:
            missing = [link for link in self.links if link.transport is None]
            if not missing:
                return
            if self.wall() >= end:
                link = missing[0]
                raise HilError(f"hil: PX4 for vehicle {link.system_id} did not connect to "
                               f"{link.url} within {timeout_s:g} s")  # fmt: skip
            await asyncio.sleep(0.01)

    def stop(self) -> None:
        """End :meth:`run` after the step in progress (a signal)."""
        self._stopping = True
        self._resolve()

    def close(self) -> None:
        for server in self._servers:
            server.close()
        for link in self.links:
            link.close()
        self._log_counters()

    async def run(self, duration_s: float, connect_timeout_s: float) -> None:
        """Wait for every PX4, then step until ``duration_s`` of simulated time (0: until
        :meth:`stop`)."""
        await self.wait_connected(connect_timeout_s)
        if self.lockstep:
            log.info("hil: lockstep from t = 0 (on the swarm clock, through its PX4s)")
        while not self._stopping:
            self.step()
            if duration_s > 0 and self.time_usec >= round(duration_s * 1e6):
                break
            if not self.lockstep:
                live = [link for link in self.links if link.live]
                if live and all(link.joined for link in live):
                    self.lockstep = True
                    log.info("hil: lockstep from t = %.3f s (every PX4 answered)",
                             self.time_usec * 1e-6)  # fmt: skip
            waiting = [link for link in self.links if link.live and not link.silent]
            if self.lockstep and waiting:
                await self._answers(waiting)
                if self.speed > 0:
                    await self._real_time()  # and no faster than the wall clock allows
                else:
                    self._deadline = None
            else:
                await self._real_time()

    def step(self) -> None:
        """One 4 ms step of every vehicle: silent or gone ones with their motors off; then
        each vehicle's HIL_SENSOR of the step's end."""
        for link in self.links:
            if link.gone or link.silent:
                self.physics.world.commands[link.row] = 0.0
            if link.silent and link.live:
                link.counters["silent_steps"] += 1
        self.steps += 1
        t_usec = self.time_usec
        advance(self.physics, t_usec, "every vehicle stops")
        for link in self.links:
            link.send_step(t_usec)

    async def _real_time(self) -> None:
        """Until the wall instant of the next step: :attr:`period_s` after the last one's."""
        now, period = self.wall(), self.period_s
        deadline = self._deadline + period if self._deadline is not None else now + period
        self._deadline = max(deadline, now - 10 * period)  # late: catch up, but no burst
        await asyncio.sleep(max(0.0, self._deadline - now))

    async def _answers(self, waiting: list[HilLink]) -> None:
        """Until every link of ``waiting`` has answered this step, or ``wait_s``; a link
        that has not is silent from now on (one line)."""
        self._waiting = waiting
        wait_s = self.wait_s
        if self.first_wait_s is not None and not all(link.joined for link in waiting):
            wait_s = max(wait_s, self.first_wait_s)
        if not self._all_answered():
            loop = asyncio.get_running_loop()
            self._wake = loop.create_future()
            timer = loop.call_later(wait_s, self._resolve)
            try:
                await self._wake
            finally:
                timer.cancel()
                self._wake = None
        t_usec = self.time_usec
        for link in waiting if not self._stopping else []:
            if link.live and link.answered_usec != t_usec:
                link.silent = True
                link.counters["silent"] += 1
                log.warning("hil: vehicle %d sent no HIL_ACTUATOR_CONTROLS for t = %.3f s "
                            "within %g s; its motors are off until it answers",
                            link.system_id, t_usec * 1e-6, wait_s)  # fmt: skip
        self._waiting = []

    def _all_answered(self) -> bool:
        t_usec = self.time_usec
        return all(link.answered_usec == t_usec for link in self._waiting if link.live)

    def _check_answers(self, link: HilLink) -> None:
        if self._wake is not None and self._all_answered():
            self._resolve()

    def _resolve(self) -> None:
        if self._wake is not None and not self._wake.done():
            self._wake.set_result(None)

    async def run_heartbeats(self) -> None:
        """HEARTBEAT at 1 Hz of wall time to every connected PX4."""
        while True:
            await asyncio.sleep(HEARTBEAT_PERIOD_S)
            for link in self.links:
                link.heartbeat()

    def _log_counters(self) -> None:
        for link in self.links:
            refused = {k: v for k, v in sorted(link.counters.items()) if k.startswith(
                ("rejected_", "refused_", "silent", "dropped_"))}  # fmt: skip
            if refused:
                log.info("hil: vehicle %d counted %s", link.system_id,
                         ", ".join(f"{k} {v}" for k, v in refused.items()))  # fmt: skip


async def serve_hil(world: HilWorld, duration_s: float, connect_timeout_s: float) -> None:
    """Listen, wait for every PX4, then run the world and its heartbeats in one TaskGroup
    until ``duration_s``, a signal (SIGINT/SIGTERM: every connection closed) or a failure."""
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, world.stop)
    try:
        await world.listen()
        async with asyncio.TaskGroup() as group:
            beats = group.create_task(world.run_heartbeats(), name="hil-heartbeat")
            group.create_task(_then_cancel(world.run(duration_s, connect_timeout_s), beats),
                              name="hil-world")  # fmt: skip
    except* (HilError, HilWorldError) as failed:
        raise failed.exceptions[0] from None
    except* Exception as failed:  # a bug: still one line, naming it
        exc = failed.exceptions[0]
        raise HilWorldError(f"the world failed ({type(exc).__name__}: {exc})") from exc
    finally:
        world.close()
        await asyncio.sleep(0)  # the transports' closes run
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.remove_signal_handler(sig)


async def _then_cancel(running: Any, task: asyncio.Task[None]) -> None:
    try:
        await running
    finally:
        task.cancel()
