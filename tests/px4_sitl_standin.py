"""A stand-in for PX4 SITL's simulator link, scripted with pymavlink, for the conformance
suite of the world's SITL server (``mock-px4 --hil-sitl``).

It is written from what PX4's ``simulator_mavlink`` module does, not from this project's
firmware, so that it can catch the world's mistakes:

* **Link.** PX4 is the TCP *client*: it calls ``connect()`` to 127.0.0.1:(4560 + instance)
  in a retry loop (here every 1 ms, up to a bound), with ``TCP_NODELAY``, and never
  reconnects. On connecting it sends one HEARTBEAT (autopilot 12 = PX4, type 0,
  base_mode 0, sysid = instance + 1, compid 1) and a COMMAND_LONG
  ``MAV_CMD_SET_MESSAGE_INTERVAL`` asking for HIL_STATE_QUATERNION (#115) every 5000 µs.
* **Start-up gate.** PX4's start-up script is blocked until the first HIL_SENSOR with
  ``id`` 0, so nothing else is sent before it; then the firmware "boots" for some ticks and
  sends no actuator controls, so the simulator's switch from free-running to lockstep is
  exercised.
* **Clock.** PX4's clock is ``time_usec`` of the id-0 HIL_SENSOR (lockstep: no wall clock).
  PX4 does not check it; the stand-in counts a time that does not increase, is not
  positive or does not step by the simulator's step.
* **Decoding, as strict as PX4's.** A sensor group is used only when *every* bit of it is
  set in ``fields_updated`` (accel 0x7, gyro 0x38, mag 0x1C0, baro 0x1A00 = pressure,
  pressure altitude and temperature, differential pressure 0x400); the stand-in counts a
  partial group, which PX4 would silently never use. ``id`` is a MAVLink 2 extension, so a
  MAVLink 1 frame is counted (its id would read 0). Ids above 2 (accel, gyro) or 1 (mag,
  baro) are refused as PX4 refuses them. The id-0 path clips at ±16 g and ±2000 °/s, so a
  value beyond is counted. Pressures arrive in hPa and are kept in Pa (PX4 × 100).
* **Lockstep contract.** After boot exactly one HIL_ACTUATOR_CONTROLS per id-0 tick, with
  ``time_usec`` = that tick's time, ``flags`` = 1 (lockstep), ``mode`` = 1 (custom mode)
  | 128 when armed (PX4 SITL never sets HIL_ENABLED, 32), and every control 0 while
  disarmed.
* **Poll timeout.** PX4 logs "poll timeout" when nothing arrives from the simulator for
  1 s; the stand-in counts each such second.

Every frame it saw, every reply it sent and every rejection (a counter per reason) are
kept for the tests. Faults for the bounded-wait checks: drop or delay single replies,
stop answering, and (on purpose against PX4's contract) send non-zero controls while
disarmed, to check the simulator's arming gate.
"""

from __future__ import annotations

import collections
import math
import select
import socket
import time
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mav

ACCEL = 0x7
GYRO = 0x38
MAG = 0x1C0
BARO = 0x1A00  # abs_pressure 0x200 + pressure_alt 0x800 + temperature 0x1000
DIFF_PRESS = 0x400
RESET = 1 << 31
GROUPS = {"accel": ACCEL, "gyro": GYRO, "mag": MAG, "baro": BARO, "diff_press": DIFF_PRESS}
ID_LIMIT = {"accel": 2, "gyro": 2, "mag": 1, "baro": 1, "diff_press": 0}  # highest id PX4 takes

G0 = 9.80665
ACCEL_LIMIT_M_S2 = 16.0 * G0  # the id-0 FIFO path's range (scale g/2048 on int16)
GYRO_LIMIT_RAD_S = math.radians(2000.0)

STEP_US = 4000  # 250 Hz: PX4's IMU_INTEG_RATE for the simulator
POLL_TIMEOUT_S = 1.0  # PX4's simulator receive timeout ("poll timeout")
STATE_INTERVAL_US = 5000  # what PX4 asks for HIL_STATE_QUATERNION

MAV_AUTOPILOT_PX4 = 12
MODE_CUSTOM = 1  # MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
MODE_ARMED = 128  # MAV_MODE_FLAG_SAFETY_ARMED
FLAG_LOCKSTEP = 1  # HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP
MAVLINK2_MAGIC = 0xFD


class StandinError(AssertionError):
    """The stand-in (or the test driving it) broke PX4's side of the contract, or the
    link ended when PX4 would not expect it."""


class WorldClosed(StandinError):  # noqa: N818 (an outcome, not a fault)
    """The simulator closed the TCP connection (PX4 never reconnects)."""


@dataclass(frozen=True)
class Sensor:
    """One HIL_SENSOR as PX4 would take it: ``None`` for a group it would not use."""

    time_usec: int
    id: int
    fields_updated: int
    accel: tuple[float, float, float] | None  # m/s², specific force, body FRD
    gyro: tuple[float, float, float] | None  # rad/s, body FRD
    mag: tuple[float, float, float] | None  # gauss, body FRD
    pressure_pa: float | None
    pressure_alt_m: float | None
    temperature_c: float | None
    diff_pressure_pa: float | None


@dataclass(frozen=True)
class Truth:
    """One HIL_STATE_QUATERNION (ground truth), in SI units; ``after_tick``: the index of
    the id-0 tick it followed (-1: before any)."""

    time_usec: int
    after_tick: int
    q: tuple[float, float, float, float]  # w, x, y, z: body FRD -> NED
    rates: tuple[float, float, float]  # rad/s, body FRD
    lat_deg: float
    lon_deg: float
    alt_m: float  # AMSL
    vel_ned_m_s: tuple[float, float, float]
    accel_m_s2: tuple[float, float, float]  # PX4 reads mm/s² (/ 1000)


@dataclass(frozen=True)
class Gps:
    """One HIL_GPS, as PX4's simulator module reads it (SI units); ``problems``: what PX4
    would misread (a time that is not UNIX µs, no 3-D fix, a course outside 0..35999 that
    is not 65535 = unknown)."""

    time_utc_usec: int
    after_tick: int
    lat_deg: float
    lon_deg: float
    alt_m: float  # AMSL
    eph_m: float  # PX4: eph * 1e-2, an accuracy in m
    epv_m: float
    vel_m_s: float
    vel_ned_m_s: tuple[float, float, float]
    cog_deg: float | None  # None: unknown (65535)
    satellites: int
    problems: tuple[str, ...]


def decode_gps(msg: Any, after_tick: int) -> Gps:
    """A HIL_GPS into :class:`Gps`, strictly: every field PX4 reads, and what is wrong."""
    problems = []
    if msg.time_usec < 10**15:  # before 2001-09-09: not UNIX µs
        problems.append("time_usec")
    if msg.fix_type != 3:
        problems.append("fix_type")
    if not (0 <= msg.cog <= 35999 or msg.cog == 65535):
        problems.append("cog")
    if msg.id != 0:
        problems.append("id")
    return Gps(
        msg.time_usec, after_tick, msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3,
        msg.eph * 1e-2, msg.epv * 1e-2, msg.vel * 1e-2,
        (msg.vn * 1e-2, msg.ve * 1e-2, msg.vd * 1e-2),
        None if msg.cog == 65535 else msg.cog * 1e-2, msg.satellites_visible, tuple(problems),
    )  # fmt: skip


@dataclass(frozen=True)
class Reply:
    """One HIL_ACTUATOR_CONTROLS the stand-in sent."""

    tick: int
    time_usec: int
    controls: tuple[float, ...]
    mode: int
    flags: int


@dataclass
class Record:
    """Everything the stand-in saw and sent."""

    ticks: list[Sensor] = field(default_factory=list)  # id-0 HIL_SENSORs, in order
    other_sensors: list[Sensor] = field(default_factory=list)  # ids 1..
    truth: list[Truth] = field(default_factory=list)
    gps: list[Gps] = field(default_factory=list)  # HIL_GPS (also counted in others)
    replies: list[Reply] = field(default_factory=list)
    heartbeats: list[Any] = field(default_factory=list)
    acks: list[Any] = field(default_factory=list)
    others: collections.Counter[str] = field(default_factory=collections.Counter)
    rejections: collections.Counter[str] = field(default_factory=collections.Counter)
    poll_timeouts: int = 0
    # A HIL_SENSOR arrived while the stand-in held back its reply to the previous tick:
    # the world stepped without waiting (not lockstep).
    stepped_without_reply: int = 0
    boot_ticks: int = 0  # ticks seen before the first reply


def _finite(values: tuple[float, ...]) -> bool:
    return all(math.isfinite(v) for v in values)


class SensorDecoder:
    """PX4's reading of HIL_SENSOR (and the id-0 clock), with every rule it breaks counted
    under its reason in ``rejections``. :meth:`frame` takes one parsed message with its
    raw bytes; it returns the :class:`Sensor` PX4 would use, or ``None``."""

    def __init__(self, step_us: int = STEP_US) -> None:
        self.step_us = step_us
        self.rejections: collections.Counter[str] = collections.Counter()
        self.last_time_usec: int | None = None

    def framing(self, msg: Any) -> bool:
        """MAVLink 2 framing, a good CRC (False and counted otherwise)."""
        if msg.get_type() == "BAD_DATA":
            self.rejections["bad_frame"] += 1
            return False
        if msg.get_msgbuf()[0] != MAVLINK2_MAGIC:
            self.rejections["mavlink1"] += 1
            return False
        return True

    def sensor(self, msg: Any) -> Sensor | None:
        mask = int(msg.fields_updated)
        sid = int(msg.id)
        groups = {name: (mask & bits) == bits for name, bits in GROUPS.items()}
        for name, bits in GROUPS.items():
            if 0 < (mask & bits) != bits:
                self.rejections[f"partial_{name}"] += 1  # PX4 would never use it
        for name, ok in groups.items():
            if ok and sid > ID_LIMIT[name]:
                self.rejections["id_out_of_range"] += 1
                return None  # PX4: PX4_ERR, the rest of the message dropped
        accel = gyro = mag = None
        if groups["accel"]:
            accel = (float(msg.xacc), float(msg.yacc), float(msg.zacc))
            if not _finite(accel):
                self.rejections["not_finite"] += 1
                return None
            if max(abs(a) for a in accel) > ACCEL_LIMIT_M_S2:
                self.rejections["accel_range"] += 1
                return None
        if groups["gyro"]:
            gyro = (float(msg.xgyro), float(msg.ygyro), float(msg.zgyro))
            if not _finite(gyro):
                self.rejections["not_finite"] += 1
                return None
            if max(abs(w) for w in gyro) > GYRO_LIMIT_RAD_S:
                self.rejections["gyro_range"] += 1
                return None
        if groups["mag"]:
            mag = (float(msg.xmag), float(msg.ymag), float(msg.zmag))
        baro: tuple[float | None, float | None, float | None] = (None, None, None)
        if groups["baro"]:
            baro = (
                100.0 * float(msg.abs_pressure),
                float(msg.pressure_alt),
                float(msg.temperature),
            )
        diff = 100.0 * float(msg.diff_pressure) if groups["diff_press"] else None
        if not _finite(tuple(v for v in (*(mag or ()), *baro, diff) if v is not None)):
            self.rejections["not_finite"] += 1
            return None
        t = int(msg.time_usec)
        if sid == 0:
            if t <= 0:
                self.rejections["time_not_positive"] += 1
                return None
            if self.last_time_usec is not None:
                if t <= self.last_time_usec:
                    self.rejections["time_not_increasing"] += 1
                    return None
                if t - self.last_time_usec != self.step_us:
                    self.rejections["time_step"] += 1  # taken (PX4 would), but counted
            self.last_time_usec = t
        return Sensor(t, sid, mask, accel, gyro, mag, *baro, diff)


class Px4SitlStandin:
    """PX4 SITL's end of one vehicle's simulator link (see the module docstring).

    ``sysid``: PX4's MAV_SYS_ID (instance + 1). ``boot_ticks``: id-0 ticks read before the
    first reply. ``state_interval_us``: the HIL_STATE_QUATERNION interval asked on
    connecting (``None``: ask nothing). ``drop``: tick indices whose reply is not sent;
    ``delay_s``: tick index -> seconds the reply is held back (and the link watched
    meanwhile). ``controls_when_disarmed``: send the controls given even while disarmed
    (against PX4's contract, for the simulator's arming gate)."""

    def __init__(
        self,
        sysid: int = 1,
        *,
        boot_ticks: int = 50,
        state_interval_us: int | None = STATE_INTERVAL_US,
        step_us: int = STEP_US,
        drop: set[int] | frozenset[int] = frozenset(),
        delay_s: dict[int, float] | None = None,
        controls_when_disarmed: bool = False,
    ) -> None:
        self.sysid = sysid
        self.boot_ticks = boot_ticks
        self.state_interval_us = state_interval_us
        self.drop = set(drop)
        self.delay_s = dict(delay_s or {})
        self.controls_when_disarmed = controls_when_disarmed
        self.mav = mav.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.mav.robust_parsing = True
        self.decoder = SensorDecoder(step_us)
        self.record = Record(rejections=self.decoder.rejections)
        self.sock: socket.socket | None = None
        self.silent = False  # stop_answering()
        self.eof = False
        self._queue: collections.deque[Any] = collections.deque()
        self._answered: int | None = None  # tick index answered last

    # -- link -------------------------------------------------------------------------

    def connect(self, host: str, port: int, timeout_s: float) -> None:
        """PX4's connect loop: retry every 1 ms until the simulator accepts (``timeout_s``
        bounds it), then the HEARTBEAT and the request for ground truth."""
        deadline = time.monotonic() + timeout_s
        while True:
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            try:
                s.connect((host, port))
                break
            except OSError as exc:
                s.close()
                if time.monotonic() > deadline:
                    where = f"tcp://{host}:{port}"
                    raise StandinError(f"no simulator accepted {where} in {timeout_s} s") from exc
                time.sleep(0.001)
        self.sock = s
        self._send(self.mav.heartbeat_encode(0, MAV_AUTOPILOT_PX4, 0, 0, 0))
        if self.state_interval_us is not None:
            self.request_state(self.state_interval_us)

    def request_state(self, interval_us: int) -> None:
        """COMMAND_LONG SET_MESSAGE_INTERVAL for HIL_STATE_QUATERNION (PX4 sends it with
        target 0/0)."""
        self._send(
            self.mav.command_long_encode(
                0,
                0,
                mav.MAV_CMD_SET_MESSAGE_INTERVAL,
                0,
                float(mav.MAVLINK_MSG_ID_HIL_STATE_QUATERNION),
                float(interval_us),
                0,
                0,
                0,
                0,
                0,
            )
        )

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None

    def _send(self, msg: Any) -> None:
        assert self.sock is not None, "not connected"
        self.sock.sendall(msg.pack(self.mav))

    # -- receiving --------------------------------------------------------------------

    def _read(self, wait_s: float) -> bool:
        """Parse what arrives within ``wait_s`` into the queue; False when nothing came.
        Counts PX4's poll timeouts (1 s without a byte)."""
        assert self.sock is not None, "not connected"
        if self.eof:
            raise WorldClosed("the simulator closed the connection")
        ready, _, _ = select.select([self.sock], [], [], wait_s)
        if not ready:
            return False
        data = self.sock.recv(65536)
        if not data:
            self.eof = True
            raise WorldClosed("the simulator closed the connection")
        msgs = self.mav.parse_buffer(data) or []
        self._queue.extend(msgs)
        return True

    def _take(self, msg: Any) -> Sensor | None:
        """Record one message; the id-0 Sensor when it is a tick PX4 would take."""
        rec = self.record
        if not self.decoder.framing(msg):
            return None
        kind = msg.get_type()
        if kind == "HIL_SENSOR":
            s = self.decoder.sensor(msg)
            if s is None:
                return None
            if s.id == 0:
                rec.ticks.append(s)
                return s
            rec.other_sensors.append(s)
        elif kind == "HIL_STATE_QUATERNION":
            q = tuple(float(v) for v in msg.attitude_quaternion)
            if abs(math.sqrt(sum(v * v for v in q)) - 1.0) > 1e-5 or not _finite(q):
                rec.rejections["quaternion_not_unit"] += 1
                return None
            rec.truth.append(
                Truth(
                    int(msg.time_usec),
                    len(rec.ticks) - 1,
                    (q[0], q[1], q[2], q[3]),
                    (float(msg.rollspeed), float(msg.pitchspeed), float(msg.yawspeed)),
                    msg.lat * 1e-7,
                    msg.lon * 1e-7,
                    msg.alt * 1e-3,
                    (msg.vx * 1e-2, msg.vy * 1e-2, msg.vz * 1e-2),
                    (msg.xacc * 1e-3, msg.yacc * 1e-3, msg.zacc * 1e-3),
                )
            )
        elif kind == "HEARTBEAT":
            rec.heartbeats.append(msg)
        elif kind == "COMMAND_ACK":
            rec.acks.append(msg)
        else:
            if kind == "HIL_GPS":
                rec.gps.append(decode_gps(msg, len(rec.ticks) - 1))
            rec.others[kind] += 1
        return None

    def next_tick(self, timeout_s: float = 10.0) -> Sensor:
        """Read until the next id-0 HIL_SENSOR PX4 would take, recording all before it.
        Fails if a reply is owed for the previous tick (after boot), or after ``timeout_s``
        (wall) without one; each silent second counts as a PX4 poll timeout."""
        ticks = self.record.ticks
        if ticks and self._owes_reply(len(ticks) - 1):
            raise StandinError(f"tick {len(ticks) - 1} was not answered")
        deadline = time.monotonic() + timeout_s
        silent_since = time.monotonic()
        while True:
            while self._queue:
                s = self._take(self._queue.popleft())
                if s is not None:
                    return s
            now = time.monotonic()
            if now > deadline:
                raise StandinError(f"no HIL_SENSOR within {timeout_s} s")
            wait = max(min(POLL_TIMEOUT_S - (now - silent_since), deadline - now, 0.1), 0.0)
            if self._read(wait):
                silent_since = time.monotonic()
            elif time.monotonic() - silent_since >= POLL_TIMEOUT_S:
                self.record.poll_timeouts += 1
                silent_since = time.monotonic()

    def _owes_reply(self, tick: int) -> bool:
        booted = tick >= self.boot_ticks
        return booted and not self.silent and tick not in self.drop and self._answered != tick

    def boot(self, timeout_s: float = 30.0) -> Sensor:
        """The start-up gate and boot: read ``boot_ticks`` ticks without answering; return
        the first tick to answer."""
        deadline = time.monotonic() + timeout_s
        while True:
            s = self.next_tick(max(deadline - time.monotonic(), 0.001))
            if len(self.record.ticks) > self.boot_ticks:
                self.record.boot_ticks = self.boot_ticks
                return s

    # -- replying ---------------------------------------------------------------------

    def fly(
        self,
        ticks: int,
        controls: tuple[float, ...] | list[float],
        armed: bool,
        timeout_s: float = 10.0,
    ) -> None:
        """``ticks`` ticks of lockstep: answer the last tick with ``controls``, read the next."""
        for _ in range(ticks):
            self.answer(controls, armed)
            self.next_tick(timeout_s)

    def answer(self, controls: tuple[float, ...] | list[float], armed: bool) -> None:
        """HIL_ACTUATOR_CONTROLS for the last tick (motors 1..4 first, each in [0, 1])."""
        ticks = self.record.ticks
        tick = len(ticks) - 1
        if tick < self.boot_ticks:
            raise StandinError("PX4 sends no actuator controls before the first tick and boot")
        if self._answered == tick:
            raise StandinError(f"tick {tick} answered twice")
        self._answered = tick
        if self.silent or tick in self.drop:
            return
        hold = self.delay_s.get(tick)
        if hold is not None:
            self._watch(hold)
        values = [float(c) for c in controls] + [0.0] * (16 - len(controls))
        if not armed and not self.controls_when_disarmed:
            values = [0.0] * 16
        mode = MODE_CUSTOM | (MODE_ARMED if armed else 0)
        t = ticks[-1].time_usec
        self._send(self.mav.hil_actuator_controls_encode(t, values, mode, FLAG_LOCKSTEP))
        self.record.replies.append(Reply(tick, t, tuple(values), mode, FLAG_LOCKSTEP))

    def _watch(self, hold_s: float) -> None:
        """Hold the reply back for ``hold_s`` while reading the link: a HIL_SENSOR in that
        time means the world stepped without waiting for this reply."""
        end = time.monotonic() + hold_s
        while (left := end - time.monotonic()) > 0:
            self._read(left)
        if any(m.get_type() == "HIL_SENSOR" for m in self._queue):
            self.record.stepped_without_reply += 1

    def send_frame(self, frame: bytes) -> None:
        """Send raw bytes on the link (a malformed or out-of-range frame, for the
        simulator's counted rejections); it does not count as the tick's reply."""
        assert self.sock is not None, "not connected"
        self.sock.sendall(frame)

    def stop_answering(self) -> None:
        """From now on read sensors but send no actuator controls (a stalled firmware)."""
        self.silent = True
