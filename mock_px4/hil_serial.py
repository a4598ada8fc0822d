"""The world as PX4's simulator for a flight controller in HITL, over its USB serial link.

``mock-px4 --id 1 --hil-serial /dev/ttyACM0:921600`` flies the same world as ``--hil-sitl``
(the :class:`~mock_px4.swarm.Physics` of a world, its environment and the vehicle's
:class:`~mock_px4.sensing.Sensing`), but its firmware is PX4 on the board, in HITL
(``SYS_HITL`` 1), at the other end of a serial line (``docs/hil.md`` §2):

- **The line.** The device is opened with ``O_RDWR | O_NOCTTY | O_NONBLOCK``, set raw (8N1,
  no flow control, no echo) at the baud given (USB CDC ignores it; a real UART needs it),
  and read and written from the event loop. No pyserial.
- **The heartbeat gate.** PX4 starts MAVLink on USB only once it has seen a HEARTBEAT
  there, so the world sends one (MAV_TYPE_GENERIC, MAV_AUTOPILOT_INVALID, component
  :data:`HITL_COMPONENT`, Gazebo's) every 4 ms until a HEARTBEAT comes back, then at 1 Hz.
  A board that never answers within the connect timeout is one line (:class:`HilError`).
- **Real time, never lockstep.** PX4 in HITL stamps every HIL_SENSOR on arrival with its
  own clock and ignores ``time_usec``, so the world sends one HIL_SENSOR every 4 ms of its
  own wall clock (``time_usec`` still set: 4000, 8000, ... on that clock). A wake-up late
  by less than a step sends at once; one late by whole steps skips them (the physics
  catches up, ``time_usec`` jumps by their 4000 µs, the skips are counted and said once per
  :data:`LATE_REPORT_S`), so the board never gets a burst.
- **Motors.** HIL_ACTUATOR_CONTROLS as the board's stream sends it (200 Hz, ``mode`` with
  HIL_ENABLED 32 and SAFETY_ARMED 128 when armed). ``flags`` is a motor bitmask in HITL
  (0x0F), not the lockstep flag, and is not read. A frame is checked as
  :func:`~mock_px4.hil_link.motor_commands` checks it (NaN, out of [0, 1]) and must be
  newer than the last one taken (``stale``: the board's own clock); a refused frame is
  counted and never acted on. No controls for ``wait_s`` of wall time after some came: one
  line, motors off until they come again.
- **No ground truth to the board.** In HITL PX4 puts a received HIL_STATE_QUATERNION on its
  live attitude and position topics (state-level HIL, overriding EKF2), so the world never
  sends one; state-level HIL is not built.
- **The router.** Every frame of the board other than HIL_ACTUATOR_CONTROLS goes, whole, to
  each UDP peer (:class:`UdpRoute`: a ground station on 14550, the flight app or MAVSDK on
  14540 + id − 1); every frame a peer sends comes to the board, except the simulator's own
  messages (:data:`SIMULATOR_MESSAGES`: only the world feeds the board its sensors). That
  is how QGroundControl and the flight app reach the board in HITL, as jMAVSim and Gazebo
  route. Frames are MAVLink 2 (PX4 answers the world's MAVLink 2 heartbeat in kind);
  whatever is not a whole good frame is counted (``rejected_<reason>``) and dropped, and so
  is a frame that would overflow the line's queue (``dropped_<what>``).
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import os
import signal
import termios
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from mock_px4.hil_link import STEP_US, FrameReader, HilEncoder, Motors, motor_commands
from mock_px4.hil_server import (
    HEARTBEAT_PERIOD_S,
    HilError,
    HilWorldError,
    WireVehicle,
    advance,
)
from mock_px4.sensing import Sensing
from mock_px4.swarm import Physics

log = logging.getLogger("mock-px4")  # its lines read "mock-px4: hitl: ..." (the CLI's format)

STEP_S = STEP_US * 1e-6
HITL_COMPONENT = 200  # Gazebo Classic's component id on the HITL link
DEFAULT_BAUD = 921_600
RATES = (9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 576000, 921600, 1000000)
BAUDS = {rate: getattr(termios, f"B{rate}") for rate in RATES if hasattr(termios, f"B{rate}")}
BACKLOG_MAX = 64 * 1024  # bytes queued for a line that does not drain (0.7 s at 921 600)
READ_MAX = 65536
LATE_REPORT_S = 10.0
GCS_PORT = 14550  # QGroundControl listens here (jMAVSim's -qgc, Gazebo's qgc_udp_port)
CONTROLS = mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS
HEARTBEAT = mavlink.MAVLINK_MSG_ID_HEARTBEAT
# The simulator's messages: the world alone sends them to the board (a peer's would feed it
# a second set of sensors, or override EKF2 with HIL_STATE_QUATERNION).
SIMULATOR_MESSAGES = frozenset(
    {
        mavlink.MAVLINK_MSG_ID_HIL_STATE,
        mavlink.MAVLINK_MSG_ID_HIL_CONTROLS,
        mavlink.MAVLINK_MSG_ID_HIL_RC_INPUTS_RAW,
        mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS,
        mavlink.MAVLINK_MSG_ID_HIL_SENSOR,
        mavlink.MAVLINK_MSG_ID_HIL_GPS,
        mavlink.MAVLINK_MSG_ID_HIL_OPTICAL_FLOW,
        mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION,
    }
)


@dataclass(frozen=True)
class SerialDevice:
    """A serial device and the baud to set on it."""

    path: str
    baud: int = DEFAULT_BAUD

    @property
    def url(self) -> str:
        return f"serial://{self.path}:{self.baud}"


def parse_device(text: str) -> SerialDevice:
    """``DEVICE[:BAUD]`` (``serial://`` in front allowed): ``/dev/ttyACM0:921600``; the
    baud one termios knows (:data:`BAUDS`), 921 600 when not given. ValueError otherwise."""
    spec = text.strip().removeprefix("serial://")
    path, baud = spec, DEFAULT_BAUD
    head, sep, tail = spec.rpartition(":")
    if sep and tail.isdigit():
        path, baud = head, int(tail)
    if not path:
        raise ValueError(f"'{text}' names no device (DEVICE[:BAUD], e.g. /dev/ttyACM0:921600)")
    if baud not in BAUDS:
        raise ValueError(f"baud {baud} is not one of {', '.join(map(str, BAUDS))}")
    return SerialDevice(path, baud)


def open_serial(device: SerialDevice) -> int:
    """The device's file descriptor, non-blocking and raw at its baud (a device that cannot
    be opened, or is not a terminal: :class:`HilError`)."""
    try:
        fd = os.open(device.path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    except OSError as exc:
        why = os.strerror(exc.errno) if exc.errno else str(exc)
        raise HilError(f"hitl: cannot open {device.path} ({why})") from None
    try:
        iflag, oflag, cflag, lflag, _, _, cc = termios.tcgetattr(fd)
        iflag &= ~(termios.IGNBRK | termios.BRKINT | termios.PARMRK | termios.ISTRIP
                   | termios.INLCR | termios.IGNCR | termios.ICRNL | termios.IXON
                   | termios.IXOFF | termios.IXANY | termios.INPCK)  # fmt: skip
        oflag &= ~termios.OPOST
        lflag &= ~(termios.ECHO | termios.ECHONL | termios.ICANON | termios.ISIG
                   | termios.IEXTEN)  # fmt: skip
        cflag &= ~(termios.CSIZE | termios.PARENB | termios.CSTOPB | termios.CRTSCTS)
        cflag |= termios.CS8 | termios.CREAD | termios.CLOCAL
        cc[termios.VMIN], cc[termios.VTIME] = 1, 0
        speed = BAUDS[device.baud]
        termios.tcsetattr(fd, termios.TCSANOW, [iflag, oflag, cflag, lflag, speed, speed, cc])
        termios.tcflush(fd, termios.TCIOFLUSH)  # what the board sent before we listened
    except termios.error as exc:
        os.close(fd)
        why = exc.args[1] if len(exc.args) > 1 else str(exc)
        raise HilError(f"hitl: {device.path} is not a serial device ({why})") from None
    return fd


class SerialLine:
    """The bytes of one open serial device: what arrives goes to ``on_bytes``; writes are
    whole frames, queued while the line is busy up to :data:`BACKLOG_MAX` bytes (beyond: the
    frame is dropped and counted under ``dropped_<what>``). A read or write error, or the
    far end closing, calls ``on_lost`` once with the reason."""

    def __init__(
        self, device: SerialDevice, counters: Counter[str], on_bytes: Callable[[bytes], None],
        on_lost: Callable[[str], None],
    ) -> None:  # fmt: skip
        self.device = device
        self.counters = counters
        self.on_bytes = on_bytes
        self.on_lost = on_lost
        self.fd: int | None = None
        self.rx_bytes = 0  # board -> world
        self.tx_bytes = 0  # world -> board, queued
        self._pending = bytearray()
        self._loop: asyncio.AbstractEventLoop | None = None

    def open(self, loop: asyncio.AbstractEventLoop) -> None:
        self.fd = open_serial(self.device)
        self._loop = loop
        loop.add_reader(self.fd, self._readable)

    def _readable(self) -> None:
        assert self.fd is not None
        try:
            data = os.read(self.fd, READ_MAX)
        except BlockingIOError:
            return
        except OSError as exc:
            self._lose(os.strerror(exc.errno) if exc.errno else str(exc))
            return
        if not data:
            self._lose("the device closed")
            return
        self.rx_bytes += len(data)
        self.on_bytes(data)

    def write(self, frame: bytes, what: str) -> bool:
        """Queue one whole frame; False if it was dropped (line gone, or full)."""
        if self.fd is None:
            return False
        if len(self._pending) + len(frame) > BACKLOG_MAX:
            self.counters[f"dropped_{what}"] += 1
            return False
        self.tx_bytes += len(frame)
        if self._pending:
            self._pending += frame
            return True
        try:
            n = os.write(self.fd, frame)
        except BlockingIOError:
            n = 0
        except OSError as exc:
            self._lose(os.strerror(exc.errno) if exc.errno else str(exc))
            return False
        if n < len(frame):
            self._pending += frame[n:]
            assert self._loop is not None
            self._loop.add_writer(self.fd, self._writable)
        return True

    def _writable(self) -> None:
        assert self.fd is not None and self._loop is not None
        try:
            n = os.write(self.fd, self._pending)
        except BlockingIOError:
            return
        except OSError as exc:
            self._lose(os.strerror(exc.errno) if exc.errno else str(exc))
            return
        del self._pending[:n]
        if not self._pending:
            self._loop.remove_writer(self.fd)

    def _lose(self, why: str) -> None:
        self.close()
        self.on_lost(why)

    def close(self) -> None:
        fd, self.fd = self.fd, None
        if fd is None:
            return
        if self._loop is not None:
            self._loop.remove_reader(fd)
            self._loop.remove_writer(fd)
        self._pending.clear()
        os.close(fd)


class UdpRoute(asyncio.DatagramProtocol):
    """One UDP peer of the router (a ground station, the flight app): the board's frames go
    to ``host:port`` from a socket of the world's own; the frames that come back to that
    socket go to the board (``to_board``), except :data:`SIMULATOR_MESSAGES` (counted as
    ``refused_simulator_msg``). Counted in :attr:`counters`: ``to_peer``, ``from_peer``,
    what is not a frame (``rejected_<reason>``), send errors (``dropped_send``)."""

    def __init__(self, name: str, host: str, port: int) -> None:
        self.name = name
        self.host, self.port = host, port
        self.counters: Counter[str] = Counter()
        self.reader = FrameReader(self.counters)
        self.to_board: Callable[[bytes], None] = lambda frame: None
        self.transport: asyncio.DatagramTransport | None = None

    async def open(self, loop: asyncio.AbstractEventLoop) -> None:
        local = "127.0.0.1" if self.host in ("127.0.0.1", "localhost") else "0.0.0.0"
        try:
            transport, _ = await loop.create_datagram_endpoint(lambda: self, local_addr=(local, 0))
        except OSError as exc:
            raise HilError(f"hitl: cannot open UDP for the {self.name} ({exc})") from None
        self.transport = transport

    def send(self, frame: bytes) -> None:
        if self.transport is None:
            return
        self.transport.sendto(frame, (self.host, self.port))
        self.counters["to_peer"] += 1

    def datagram_received(self, data: bytes, addr: Any) -> None:
        for msg in self.reader.feed(data):
            if msg.get_msgId() in SIMULATOR_MESSAGES:
                self.counters["refused_simulator_msg"] += 1
                continue
            self.counters["from_peer"] += 1
            self.to_board(bytes(msg.get_msgbuf()))

    def error_received(self, exc: Exception) -> None:
        self.counters["dropped_send"] += 1

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()
            self.transport = None


class HitlLink(WireVehicle):
    """The vehicle's link to its board: the serial line, the heartbeat gate, the board's
    motor commands, and the routes. A vehicle of a :class:`~mock_px4.swarm.Physics` (its
    hooks do nothing: its firmware is on the board)."""

    def __init__(
        self, system_id: int, row: int, device: SerialDevice, physics: Physics,
        sensing: Sensing, routes: list[UdpRoute], wait_s: float,
        wall: Callable[[], float] = time.monotonic,
    ) -> None:  # fmt: skip
        self.system_id = system_id
        self.row = row
        self.device = device
        self.physics = physics
        self.world = physics.world
        self.sensing = sensing
        self.routes = routes
        self.wait_s = wait_s
        self.wall = wall  # the world's clock (the event loop's: monotonic)
        self.counters: Counter[str] = Counter()
        self.reader = FrameReader(self.counters)
        self.encoder = HilEncoder(system_id)
        self.encoder.mav.srcComponent = HITL_COMPONENT
        self.line = SerialLine(device, self.counters, self._from_board, self._lost)
        self.answered = False  # a HEARTBEAT came back: PX4 runs MAVLink on the line
        self.lost: str | None = None  # why the line is gone
        self.last_board_usec = -1  # time_usec of the last controls taken (board's clock)
        self.last_controls_wall: float | None = None
        self.silent = False
        for route in routes:
            route.to_board = self._to_board

    # --- the line -------------------------------------------------------------------------

    async def open(self, loop: asyncio.AbstractEventLoop) -> None:
        self.line.open(loop)
        for route in self.routes:
            await route.open(loop)

    def close(self) -> None:
        self.line.close()
        for route in self.routes:
            route.close()

    def _lost(self, why: str) -> None:
        if self.lost is None:
            self.lost = why
            self.world.commands[self.row] = 0.0

    def _to_board(self, frame: bytes) -> None:
        if self.line.write(frame, "to_board"):
            self.counters["routed_to_board"] += 1

    # --- in -------------------------------------------------------------------------------

    def _from_board(self, data: bytes) -> None:
        for msg in self.reader.feed(data):
            msg_id = msg.get_msgId()
            if msg_id == CONTROLS:
                self._on_controls(msg)
                continue
            if msg_id == HEARTBEAT and not self.answered:
                self.answered = True
                log.info("hitl: vehicle %d: the board answered on %s (system %d, autopilot %d)",
                         self.system_id, self.device.url, msg.get_srcSystem(),
                         msg.autopilot)  # fmt: skip
            frame = bytes(msg.get_msgbuf())
            self.counters["routed_from_board"] += 1
            for route in self.routes:
                route.send(frame)

    def _on_controls(self, msg: Any) -> None:
        if msg.time_usec <= self.last_board_usec:
            self.counters["rejected_stale"] += 1
            return
        motors = motor_commands(msg, msg.time_usec)  # HITL: the board's own clock
        if not isinstance(motors, Motors):
            self.counters[f"rejected_{motors}"] += 1
            return  # never acted on: the previous command stays
        self.counters["controls" if motors.armed else "controls_disarmed"] += 1
        self.last_board_usec = msg.time_usec
        self.last_controls_wall = self.wall()
        self.world.commands[self.row] = motors.commands
        if self.silent:
            self.silent = False
            log.info("hitl: vehicle %d: the board sends HIL_ACTUATOR_CONTROLS again",
                     self.system_id)  # fmt: skip

    def watch(self, wall_s: float) -> None:
        """The bounded wait: no controls for ``wait_s`` after some came, motors off (one
        line) until they come again."""
        last = self.last_controls_wall
        if self.silent or last is None or wall_s - last <= self.wait_s:
            return
        self.silent = True
        self.counters["silent"] += 1
        log.warning("hitl: vehicle %d: the board sent no HIL_ACTUATOR_CONTROLS for %g s; its "
                    "motors are off until it sends again", self.system_id,
                    self.wait_s)  # fmt: skip

    # --- out ------------------------------------------------------------------------------

    def heartbeat(self) -> None:
        self.line.write(self.encoder.heartbeat(), "heartbeat")

    def send_step(self, time_usec: int) -> None:
        """HIL_SENSOR of the step that ended at ``time_usec``; never the ground truth."""
        if self.silent or self.lost is not None:
            self.world.commands[self.row] = 0.0
        sample = self.sensing.read(self.world, time_usec * 1e-6)
        self.line.write(self.encoder.sensor(dataclasses.replace(sample, time_usec=time_usec)),
                        "sensor")  # fmt: skip


class HitlWorld:
    """The real-time scheduler of a world whose firmware is a board in HITL (module doc)."""

    def __init__(self, physics: Physics, link: HitlLink) -> None:
        self.physics = physics
        self.link = link
        self.steps = 0
        self.skipped = 0  # steps skipped by late wake-ups (never sent as a burst)
        self._stopping = False

    def wall(self) -> float:
        """The world's clock: the link's (monotonic, the event loop's own)."""
        return self.link.wall()

    @property
    def time_usec(self) -> int:
        return self.steps * STEP_US

    def stop(self) -> None:
        self._stopping = True

    async def connect(self, timeout_s: float) -> None:
        """HEARTBEAT every step until the board answers; :class:`HilError` after
        ``timeout_s`` (wall) without an answer, or if the line goes."""
        link = self.link
        log.info("hitl: vehicle %d waits for the board on %s (heartbeats until it answers)",
                 link.system_id, link.device.url)  # fmt: skip
        end = self.wall() + timeout_s
        while not link.answered and not self._stopping:
            if link.lost is not None:
                raise HilError(f"hitl: lost {link.device.path} ({link.lost}) before the board "
                               "answered")  # fmt: skip
            if self.wall() >= end:
                raise HilError(
                    f"hitl: the board on {link.device.path} sent no HEARTBEAT within "
                    f"{timeout_s:g} s (is it PX4 with SYS_HITL 1, and nothing else on the port?)"
                )
            link.heartbeat()
            await asyncio.sleep(STEP_S)

    async def run(self, duration_s: float, connect_timeout_s: float) -> None:
        """Wait for the board, then step in real time until ``duration_s`` (0: until
        :meth:`stop`)."""
        await self.connect(connect_timeout_s)
        link = self.link
        start = self.wall()
        next_beat = start + HEARTBEAT_PERIOD_S
        report_at, skipped_reported = start + LATE_REPORT_S, 0
        end_usec = round(duration_s * 1e6)
        while not self._stopping:
            target = start + (self.steps + 1) * STEP_S
            delay = target - self.wall()
            if delay > 0:
                await asyncio.sleep(delay)
            now = self.wall()
            late = int((now - target) / STEP_S)  # whole steps late: skip them, no burst
            if late > 0:
                self.skipped += late
                link.counters["skipped_steps"] += late
            self.step(1 + late)
            link.watch(now)
            if link.lost is not None:
                t_s = self.time_usec * 1e-6
                raise HilWorldError(f"lost the board on {link.device.path} ({link.lost}) at "
                                    f"t = {t_s:.3f} s; the world stops")  # fmt: skip
            if now >= next_beat:
                link.heartbeat()
                next_beat = max(next_beat + HEARTBEAT_PERIOD_S, now)
            if now >= report_at:
                if self.skipped > skipped_reported:
                    log.warning("hitl: the world was late and skipped %d steps of 4 ms in "
                                "%g s", self.skipped - skipped_reported, LATE_REPORT_S)  # fmt: skip
                report_at, skipped_reported = now + LATE_REPORT_S, self.skipped
            if end_usec > 0 and self.time_usec >= end_usec:
                break

    def step(self, steps: int = 1) -> None:
        """``steps`` steps of 4 ms of physics, then one HIL_SENSOR of the last's end."""
        self.steps += steps
        t_usec = self.time_usec
        advance(self.physics, t_usec, "the world stops")
        self.link.send_step(t_usec)

    def close(self) -> None:
        link = self.link
        link.close()
        for name, counters in [("the line", link.counters)] + [
            (f"the {r.name} route", r.counters) for r in link.routes
        ]:
            if counters:
                log.info("hitl: vehicle %d: %s counted %s", link.system_id, name,
                         ", ".join(f"{k} {v}" for k, v in sorted(counters.items())))  # fmt: skip


async def serve_hitl(world: HitlWorld, duration_s: float, connect_timeout_s: float) -> None:
    """Open the line and the routes, wait for the board, then run the world until
    ``duration_s``, a signal (SIGINT/SIGTERM: the line closed) or a failure."""
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, world.stop)
    try:
        await world.link.open(loop)
        await world.run(duration_s, connect_timeout_s)
    except (HilError, HilWorldError):
        raise
    except Exception as exc:  # a bug: still one line, naming it
        raise HilWorldError(f"the world failed ({type(exc).__name__}: {exc})") from exc
    finally:
        world.close()
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.remove_signal_handler(sig)
