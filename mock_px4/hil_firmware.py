"""The mock firmware as PX4 SITL on the simulator's wire: ``mock-px4 --ids 1-N --sim tcp://``.

The firmware half of the in-process mock (commander, outer loops, attitude loop and mixer,
EKF2-like estimate: :class:`~mock_px4.firmware.Firmware` inside its
:class:`~mock_px4.endpoint.MockPx4`, the same MAVLink UDP endpoint on the same SITL ports)
with no physics of its own: its world is a simulator across a TCP stream speaking PX4's
simulator MAVLink API (``mock-px4 --hil-sitl``, or jMAVSim, or Gazebo Classic), and it
connects as PX4 SITL does (``docs/mock.md``, "The mock firmware on the same wire"):

- vehicle k is a TCP client of ``host:(port + k − 1)`` (PX4 instance k − 1's
  ``4560 + instance``), retrying until it is accepted or ``connect_timeout_s`` (wall) has
  passed; TCP_NODELAY; then one HEARTBEAT (autopilot PX4, 12) and
  SET_MESSAGE_INTERVAL(HIL_STATE_QUATERNION, 4000 µs), so that the truth comes every step;
- each HIL_SENSOR of id 0 is one firmware tick, its ``time_usec`` the firmware's clock: the
  vehicle's state is the latest HIL_STATE_QUATERNION, the sample goes to the endpoint,
  which streams it as HIGHRES_IMU; the estimate predicts over the last step, the commander,
  the outer loops (at the attitude rate) and the inner loops and mixer run, and the four
  motor commands go back as HIL_ACTUATOR_CONTROLS (``time_usec`` of that HIL_SENSOR,
  ``controls[0:4]`` in PX4's quad-X order, zeros while disarmed, mode 1 | 128 if armed,
  flags 1: lockstep), then the telemetry due;
- it never reconnects: the simulator closing the stream is one line, that vehicle's
  firmware disarms (motors off), and the process ends when every vehicle's stream is
  gone; a stream that goes quiet (no HIL_SENSOR for :data:`SENSOR_TIMEOUT_S`, PX4's
  "poll timeout") is one line while it lasts;
- several HIL_SENSORs in one read (a simulator that freewheels faster than this firmware
  runs) are one tick on the newest, the older ones counted (``sensor_skipped``);
- what is not a frame, or a frame that cannot be acted on (a sensor time that does not
  move forward, a non-finite sample, a quaternion that is not one), is counted under its
  reason (:attr:`SimLink.counters`) and never acted on.

The state comes from the truth, a documented simplification kept from the in-process mock:
its EKF2-like estimate takes vision and the acceleration, and its attitude loop reads the
true attitude and rates, as a converged EKF2 would give them. The firmware of each vehicle
flies a shadow world of one vehicle (:class:`~mock_px4.world.World`) that is never stepped:
its row is overwritten with the truth on every sample, so the firmware's code runs as it is
in process (its inner loops write the shadow's motor commands, which go on the wire).
Units come back from PX4's (NED/FRD, degE7, mm, cm/s, mm/s²) to the world's ENU/FLU
arrays here (:func:`truth_state`); the position is then as fine as HIL_STATE_QUATERNION's
degE7 (about 1.1 cm north, 0.75 cm east at PX4's home) and the velocity as 1 cm/s.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import os
import signal
import socket
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

from comms.lockstep import Member, StepMember
from comms.payloads import Role, Step, StepDone
from flightapp.model import frames
from flightapp.model.dynamics import STATE_SIZE
from mock_px4.endpoint import MockPx4
from mock_px4.hil import HilSensor
from mock_px4.hil_link import EARTH_RADIUS_M, HOME_LAT_DEG, HOME_LON_DEG, MOTORS, FrameReader
from mock_px4.sensing import DUE_TOL_S, next_due
from mock_px4.swarm import Physics, SteppedClock
from mock_px4.vehicle import InnerLoops

Array = NDArray[np.float64]
log = logging.getLogger("mock-px4")  # its lines read "mock-px4: sim: ..." (the CLI's format)

TRUTH_INTERVAL_US = 4000  # asked of the simulator: the truth with every 4 ms HIL_SENSOR
SENSOR_TIMEOUT_S = 1.0  # PX4's simulator module: "poll timeout" after 1 s without data
CONNECT_RETRY_S = 0.01  # between connection attempts (PX4: 500 µs)
BACKLOG_MAX = 1 << 20  # bytes queued for a simulator that does not read
QUAT_NORM_TOL = 0.1  # a truth quaternion's norm within 1 ± this
CUSTOM_MODE = int(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)  # 1
SAFETY_ARMED = int(mavlink.MAV_MODE_FLAG_SAFETY_ARMED)  # 128
LOCKSTEP_FLAG = int(mavlink.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP)  # 1
SENSOR_MSG = mavlink.MAVLINK_MSG_ID_HIL_SENSOR


class SimError(Exception):
    """The simulator could not be reached (no connection in time): one line, exit 2."""


@dataclass(frozen=True)
class Truth:
    """One HIL_STATE_QUATERNION in the world's terms: the (12,) state row (ENU position and
    velocity from home, ENU/FLU Euler angles, FLU rates) and the ENU acceleration."""

    time_usec: int
    x: Array
    accel: Array


def truth_state(msg: Any, home_alt_amsl_m: float) -> Truth | str:
    """A HIL_STATE_QUATERNION back into the world's arrays (the inverse of
    :func:`mock_px4.hil_link.truth_fields`), or the reason it is refused: ``truth_nan`` (a
    field that is not finite), ``truth_quaternion`` (norm not within 1 ± 0.1)."""
    q = [float(v) for v in msg.attitude_quaternion]
    rates = (float(msg.rollspeed), float(msg.pitchspeed), float(msg.yawspeed))
    if not all(math.isfinite(v) for v in (*q, *rates)):
        return "truth_nan"
    if abs(math.sqrt(sum(v * v for v in q)) - 1.0) > QUAT_NORM_TOL:
        return "truth_quaternion"
    roll, pitch, yaw = frames.euler_ned_frd_to_enu_flu(*frames.quat_wxyz_to_euler(*q))
    lat = msg.lat * 1e-7
    north = math.radians(lat - HOME_LAT_DEG) * EARTH_RADIUS_M
    east = (
        math.radians(msg.lon * 1e-7 - HOME_LON_DEG) * EARTH_RADIUS_M * math.cos(math.radians(lat))
    )
    up = (msg.alt - round(home_alt_amsl_m * 1e3)) * 1e-3  # mm AMSL; exactly 0 on the floor
    x = np.array(
        [
            east, north, up,
            msg.vy * 0.01, msg.vx * 0.01, -msg.vz * 0.01,  # cm/s NED -> m/s ENU
            roll, pitch, yaw,
            rates[0], -rates[1], -rates[2],  # FRD -> FLU
        ],
        dtype=np.float64,
    )  # fmt: skip
    accel = np.array([msg.yacc, msg.xacc, -msg.zacc], dtype=np.float64) * 1e-3  # mm/s² NED
    return Truth(int(msg.time_usec), x, accel)


def sensor_sample(msg: Any) -> HilSensor | str:
    """A HIL_SENSOR as the endpoint's sample (its units are PX4's already), or the reason it
    is refused: ``sensor_nan`` (a field that is not finite)."""
    values = (
        msg.xacc, msg.yacc, msg.zacc, msg.xgyro, msg.ygyro, msg.zgyro, msg.xmag, msg.ymag,
        msg.zmag, msg.abs_pressure, msg.pressure_alt, msg.temperature,
    )  # fmt: skip
    if not all(math.isfinite(v) for v in values):
        return "sensor_nan"
    f = [float(v) for v in values]
    return HilSensor(
        int(msg.time_usec), (f[0], f[1], f[2]), (f[3], f[4], f[5]), (f[6], f[7], f[8]),
        f[9], f[10], f[11], int(msg.fields_updated),
    )  # fmt: skip


class _Bytes:
    def __init__(self) -> None:
        self.data = b""

    def write(self, data: bytes) -> None:
        self.data = data


class SimLink(asyncio.Protocol):
    """One vehicle's firmware and endpoint on its simulator's TCP stream (the module doc).
    ``mock``: its endpoint, on the :func:`shadow_physics` of ``inner``'s world of one."""

    def __init__(
        self, mock: MockPx4, inner: InnerLoops, host: str, port: int,
        truth_interval_us: int = TRUTH_INTERVAL_US,
    ) -> None:  # fmt: skip
        """``truth_interval_us``: asked of the simulator for HIL_STATE_QUATERNION, its step."""
        clock = mock.physics.clock
        if (
            mock.owns_physics or inner.world is not mock.physics.world
            or not isinstance(clock, SteppedClock)
        ):  # fmt: skip
            raise ValueError("the endpoint must fly the shadow world on the simulator's clock")
        self.clock = clock
        self.mock = mock
        self.inner = inner
        self.world = inner.world
        self.system_id = mock.system_id
        self.host, self.port = host, port
        self.url = f"tcp://{host}:{port}"
        self.truth_interval_us = truth_interval_us
        self.home_alt_m = mock.sensing.suite.model.home_alt_amsl_m
        self.counters: Counter[str] = Counter()
        self.reader = FrameReader(self.counters)
        self._out = _Bytes()
        self.tx = mavlink.MAVLink(self._out, srcSystem=mock.system_id, srcComponent=1)
        self.transport: asyncio.Transport | None = None
        self.gone = asyncio.Event()
        self.time_usec = 0  # the firmware's clock: the last HIL_SENSOR's time
        self.truth: Truth | None = None
        self.last_sensor_wall: float | None = None  # time.monotonic() of the last HIL_SENSOR
        self.quiet = False  # said that no HIL_SENSOR came for SENSOR_TIMEOUT_S
        self._next_imu_s = 0.0
        self._ticked = False
        self._pending: HilSensor | None = None  # a HIL_SENSOR whose truth may follow
        # On the swarm clock (mock.lockstep): ticks only up to the step granted last; the
        # first HIL_SENSOR beyond it waits in ``held`` (the simulator waits for its answer)
        # and tells ``on_held``: the step is done for this vehicle.
        self.granted_usec: int | None = 0 if mock.lockstep else None
        self.held: HilSensor | None = None
        self._sensed = False  # the held sample's sensing half has run (it ended the step)
        self.on_held: Callable[[SimLink], None] = lambda link: None

    @property
    def time_s(self) -> float:
        return self.time_usec * 1e-6

    # --- the connection -------------------------------------------------------------------

    async def connect(self, timeout_s: float) -> None:
        """Connect as PX4 does: try until accepted; after ``timeout_s`` (wall) a
        :class:`SimError` naming the vehicle, the address and why."""
        loop = asyncio.get_running_loop()
        end = loop.time() + timeout_s
        while True:
            try:
                await loop.create_connection(lambda: self, self.host, self.port)
                return
            except OSError as exc:
                why = os.strerror(exc.errno) if exc.errno else str(exc)
                if loop.time() >= end:
                    raise SimError(
                        f"sim: vehicle {self.system_id} could not connect to {self.url} "
                        f"within {timeout_s:g} s ({why})"
                    ) from None
            await asyncio.sleep(CONNECT_RETRY_S)

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        assert isinstance(transport, asyncio.Transport)
        self.transport = transport
        sock = transport.get_extra_info("socket")
        if sock is not None:
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        log.info("sim: vehicle %d connected to %s", self.system_id, self.url)
        # PX4: one HEARTBEAT "to initiate the SITL simulator", then the truth's interval.
        self.tx.heartbeat_send(mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0)
        data = self._out.data
        self.tx.command_long_send(
            0, 0, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
            float(mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION), float(self.truth_interval_us),
            0, 0, 0, 0, 0,
        )  # fmt: skip
        self._write(data + self._out.data)

    def connection_lost(self, exc: Exception | None) -> None:
        if self.gone.is_set():
            return
        self.transport = None
        log.warning("sim: vehicle %d: the simulator closed %s at t = %.3f s; its firmware "
                    "disarms, motors off (PX4 never reconnects)", self.system_id, self.url,
                    self.time_s)  # fmt: skip
        self._motors_off()
        self.gone.set()
        self.on_held(self)  # on the swarm clock: no simulator, nothing left of the step

    def close(self) -> None:
        """Close the stream (the end of the process): no line, the firmware disarms."""
        if self.gone.is_set():
            return
        self.gone.set()
        self._motors_off()
        if self.transport is not None:
            self.transport.close()
            self.transport = None

    def _motors_off(self) -> None:
        logic = self.mock.logic
        if logic.armed:
            logic.command_arm(self.mock.now, False, force=True)
        self.inner.off(0)
        self.world.commands[:] = 0.0
        with contextlib.suppress(Exception):  # the ground station hears it disarm
            self.mock.after_physics(self.time_s)

    def _write(self, data: bytes) -> None:
        if self.transport is None or self.gone.is_set() or self.transport.is_closing():
            return
        if self.transport.get_write_buffer_size() > BACKLOG_MAX:
            self.counters["dropped_backlog"] += 1
            return
        self.transport.write(data)

    # --- in -------------------------------------------------------------------------------

    def data_received(self, data: bytes) -> None:
        if self.gone.is_set():
            return
        messages = self.reader.feed(data)
        sensors = [i for i, m in enumerate(messages) if m.get_msgId() == SENSOR_MSG and m.id == 0]
        newest = sensors[-1] if sensors else -1
        for i, msg in enumerate(messages):
            msg_id = msg.get_msgId()
            if msg_id == mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION:
                self._on_truth(msg)
            elif msg_id == SENSOR_MSG:
                self._on_sensor(msg, tick=i == newest)
            else:  # HEARTBEAT, COMMAND_ACK, ...: PX4's simulator module ignores them too
                self.counters[f"rx_{msg.get_type().lower()}"] += 1
            if self.gone.is_set():
                return
        # A sensor whose step's truth did not come in the same read: tick on the last one.
        if self._pending is not None:
            self.counters["truth_late"] += 1
            self._tick()

    def _on_truth(self, msg: Any) -> None:
        truth = truth_state(msg, self.home_alt_m)
        if isinstance(truth, str):
            self.counters[f"rejected_{truth}"] += 1
            return
        self.counters["truth"] += 1
        self.truth = truth
        self.world.x[0, :STATE_SIZE] = truth.x  # the state the firmware flies
        self.world.accel[0] = truth.accel
        pending = self._pending
        if pending is not None and truth.time_usec == pending.time_usec:
            self._tick()  # the truth of the sensor's step: the world sends it right after

    def _on_sensor(self, msg: Any, tick: bool) -> None:
        """A HIL_SENSOR; ``tick``: the newest of its read. Older ones of the same read (a
        simulator that freewheels faster than this firmware runs) are skipped, counted: the
        tick is on the newest, as PX4's modules run on the latest time it sets."""
        if msg.id != 0:  # PX4: other ids are further sensors, not the clock
            self.counters["sensor_other_id"] += 1
            return
        if msg.time_usec <= self.time_usec:
            self.counters["rejected_sensor_time"] += 1
            return
        sample = sensor_sample(msg)
        if isinstance(sample, str):
            self.counters[f"rejected_{sample}"] += 1
            return
        self.counters["sensor"] += 1
        if not tick:
            self.counters["sensor_skipped"] += 1
            return
        self.last_sensor_wall = time.monotonic()
        if self.quiet:
            self.quiet = False
            log.info("sim: vehicle %d: HIL_SENSOR again at t = %.3f s", self.system_id,
                     sample.t_s)  # fmt: skip
        if self._pending is not None:  # the last one's truth never came: tick on the last
            self.counters["truth_late"] += 1
            self._tick()
        self.time_usec = sample.time_usec
        self.clock.t_s = sample.t_s
        # The truth of this step follows the sensor in the same write: the tick waits for it
        # within this read (a whole write in one read, the usual case on loopback).
        self._pending = sample

    # --- one firmware tick ----------------------------------------------------------------

    def _tick(self) -> None:
        """The pending HIL_SENSOR: the firmware's tick at its time, its motors back on the
        wire; on the swarm clock, held instead if it lies beyond the step granted."""
        sample, self._pending = self._pending, None
        assert sample is not None
        granted = self.granted_usec
        if granted is not None and sample.time_usec >= granted:
            if self.held is not None:  # the simulator gave up waiting and went on
                self.counters["sensor_skipped"] += 1
            # At the step's end (as the in-process mock's physics does) what the firmware
            # senses and streams goes out now and the step is done; what it commands waits
            # for the app's next setpoint. A sample beyond the step's end waits whole.
            self.held, self._sensed = sample, sample.time_usec == granted
            if self._sensed:
                self._sense(sample)
            self.on_held(self)
            return
        self._sense(sample)
        self._control(sample)

    def grant(self, t_usec: int) -> None:
        """The swarm clock's step to ``t_usec`` (its inputs taken): the held sample's tick
        (its commands only, if it was sensed at the last step's end); the first sample at
        or beyond the new step's end is held again and ends the step."""
        self.granted_usec = t_usec
        sample = self.held
        if sample is None or self.gone.is_set():
            return
        self.last_sensor_wall = time.monotonic()  # the wait was the clock's, not the stream's
        if self._sensed or sample.time_usec < t_usec:
            self.held = None
            if not self._sensed:
                self._sense(sample)
            self._control(sample)
        elif sample.time_usec == t_usec:
            self._sensed = True
            self._sense(sample)
            self.on_held(self)
        else:
            self.on_held(self)

    def _sense(self, sample: HilSensor) -> None:
        """The first half of a tick: the estimate moved on, HIGHRES_IMU, the telemetry due."""
        mock, t = self.mock, sample.t_s
        if self._ticked:
            mock.after_tick(t)  # the estimate predicts over the step that just ended
        self._ticked = True
        hz = mock.sensing.rate_hz()
        if hz > 0 and t >= self._next_imu_s - DUE_TOL_S:  # at the rate HIGHRES_IMU streams
            self._next_imu_s = next_due(self._next_imu_s, t, 1.0 / hz)
            mock.sensing.deliver(sample)
        mock.after_physics(t)  # its own vision if it has one, then the telemetry due

    def _control(self, sample: HilSensor) -> None:
        """The second half: the commander, the loops and the mixer, the motors on the wire."""
        self.mock.before_tick(sample.t_s)  # the commander and the outer loops
        self.inner.run()  # the attitude loop and the mixer: the shadow's motor commands
        self._answer(sample.time_usec)

    def _answer(self, time_usec: int) -> None:
        armed = self.mock.logic.armed
        controls = [0.0] * 16
        if armed:
            commands = np.nan_to_num(self.world.commands[0], nan=0.0)
            controls[:MOTORS] = np.clip(commands, 0.0, 1.0).tolist()
        mode = CUSTOM_MODE | (SAFETY_ARMED if armed else 0)
        self.tx.hil_actuator_controls_send(time_usec, controls, mode, LOCKSTEP_FLAG)
        self.counters["controls"] += 1
        self._write(self._out.data)

    # --- the stream going quiet -----------------------------------------------------------

    def check_quiet(self, now: float) -> None:
        """One line when no HIL_SENSOR has come for :data:`SENSOR_TIMEOUT_S` (wall)."""
        last = self.last_sensor_wall
        if self.gone.is_set() or self.quiet or last is None or now - last < SENSOR_TIMEOUT_S:
            return
        if self.held is not None:  # the simulator waits for this firmware, which waits for
            return  # the swarm clock: nothing is wrong with the stream
        self.quiet = True
        self.counters["sensor_timeouts"] += 1
        log.warning("sim: vehicle %d: no HIL_SENSOR from %s for %g s after t = %.3f s; its "
                    "firmware waits for the simulator", self.system_id, self.url,
                    SENSOR_TIMEOUT_S, self.time_s)  # fmt: skip


def shadow_physics(inner: InnerLoops, lockstep: bool = False) -> Physics:
    """The :class:`Physics` an endpoint of :class:`SimLink` needs: the shadow world of
    ``inner`` on a clock that the link sets to each HIL_SENSOR's time (never ticked);
    ``lockstep``: for an endpoint on the swarm clock."""
    return Physics(inner, lockstep=lockstep, clock=SteppedClock())


async def serve_sim(
    links: list[SimLink], connect_timeout_s: float, session: Any = None, swarm: str = "lab"
) -> None:
    """Open every endpoint, connect every vehicle to its simulator (:class:`SimError` if one
    cannot within ``connect_timeout_s``), then serve until every stream is gone, a signal
    (SIGINT/SIGTERM) or, on the swarm clock (``session``), the clock's end."""
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, stop.set)
    started: list[MockPx4] = []
    try:
        for link in links:
            await link.mock.start()
            started.append(link.mock)
            log.info("sim: vehicle %d: MAVLink %s -> %s, its simulator on %s", link.system_id,
                     link.mock.local, link.mock.remote, link.url)  # fmt: skip
        await asyncio.gather(*(link.connect(connect_timeout_s) for link in links))
        everyone_gone = asyncio.ensure_future(_all_gone(links))
        stopping = asyncio.ensure_future(stop.wait())
        ends = {everyone_gone, stopping}
        if session is not None:
            ends.add(asyncio.ensure_future(_serve_steps(links, session, swarm)))
        checked = time.monotonic()
        try:
            while not any(end.done() for end in ends):
                await asyncio.wait(ends, timeout=0.25, return_when=asyncio.FIRST_COMPLETED)
                now = time.monotonic()
                for link in links:
                    busy = now - checked > SENSOR_TIMEOUT_S / 2  # this loop, not the stream
                    if busy and link.last_sensor_wall is not None:
                        link.last_sensor_wall = now
                    link.check_quiet(now)
                checked = now
            for end in ends:
                if end.done() and not end.cancelled() and end.exception() is not None:
                    raise SimError(f"sim: the swarm clock's steps failed ({end.exception()})")
        finally:
            for end in ends:
                end.cancel()
            await asyncio.gather(*ends, return_exceptions=True)
    finally:
        for link in links:
            link.close()
        for mock in started:
            with contextlib.suppress(Exception):
                await mock.stop()
        _log_counters(links)
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.remove_signal_handler(sig)


async def _serve_steps(links: list[SimLink], session: Any, swarm: str) -> None:
    """On the swarm clock (``mock-px4 --sim ... --sim-time``): each vehicle is the world
    member of its drone (``docs/lockstep.md``). For each step granted, the app's inputs of the
    step before (its setpoint, its vision) are taken as in the in-process mock, then the
    firmware ticks on every HIL_SENSOR up to the step's end. The one at the end is sensed
    and streamed, and the vehicle's DONE goes out (what it streamed up to the step's end);
    its commands wait for the next step's inputs, as the in-process mock's physics orders
    them, and the simulator waits for that answer, so the world stays on the swarm's time.
    Returns when the clock is gone or has gone on without one of these vehicles."""
    loop = asyncio.get_running_loop()
    steps: asyncio.Queue[Step | None] = asyncio.Queue()
    names = ", ".join(str(link.system_id) for link in links)

    def clock_lost() -> None:
        log.error("sim: vehicle %s: the swarm clock is gone; stopping", names)
        steps.put_nowait(None)

    members = tuple(Member(Role.WORLD, link.system_id) for link in links)
    member = StepMember(session, swarm, members, steps.put_nowait, on_clock_lost=clock_lost)
    current: list[Step] = []  # the step in progress (none before the first)
    reported: dict[int, StepDone] = {}

    def held(link: SimLink) -> None:
        if current and link.system_id not in reported:
            reported[link.system_id] = done = link.mock.step_done(current[0])
            member.done(done)

    for link in links:
        link.on_held = held
    member.start(loop)
    try:
        while (step := await steps.get()) is not None:
            gone = [s.system_id for s in links if (d := step.drone(s.system_id)) and d.world_gone]
            if gone:
                log.error("sim: the swarm clock went on without vehicle %d (it was late); "
                          "stopping", gone[0])  # fmt: skip
                return
            if current and step.t_us <= current[0].t_us:
                if step.t_us == current[0].t_us:  # the clock asked again: it lost our answers
                    for done in reported.values():
                        member.done(done)
                continue
            await asyncio.gather(*(link.mock.take_step_inputs(step) for link in links))
            current[:] = [step]
            reported.clear()
            for link in links:
                if link.gone.is_set():
                    held(link)  # no simulator: nothing to wait for
                else:
                    link.grant(step.t_us)
    finally:
        member.stop()


async def _all_gone(links: list[SimLink]) -> None:
    for link in links:
        await link.gone.wait()


def _log_counters(links: list[SimLink]) -> None:
    for link in links:
        refused = {k: v for k, v in sorted(link.counters.items()) if k.startswith(
            ("rejected_", "sensor_", "dropped_"))}  # fmt: skip
        if refused:
            log.info("sim: vehicle %d counted %s", link.system_id,
                     ", ".join(f"{k} {v}" for k, v in refused.items()))  # fmt: skip
