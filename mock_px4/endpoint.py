"""The mock autopilot on the wire: one PX4-like MAVLink 2 endpoint per vehicle (asyncio).

Wiring (``docs/mock.md``): the vehicle's :class:`~mock_px4.firmware.Firmware` (commander,
outer loops, estimate) flies it, the world senses it (:class:`~mock_px4.sensing.Sensing`) and
applies its faults, and this module speaks MAVLink (pymavlink) over UDP on loopback for it by
the PX4 SITL convention (vehicle N, PX4's instance N − 1, sends from ``14580 + N − 1`` to
``14540 + N − 1``): commands,
parameters, setpoints and vision in; telemetry and the world's sensor samples (HIGHRES_IMU)
out. It converts frames only here (ENU/FLU
inside, NED/FRD on the wire; :mod:`flightapp.model.frames`).

What MAVSDK and a ground station rely on (facts checked against MAVSDK 4.1.0):

* HEARTBEAT at 1 Hz, and at once on every change of mode, armed or of the health MAVSDK
  derives; MAVSDK reports "connected" from it, and hands health, armed and flight mode to
  its subscribers only when one arrives (``Announced``).
* LOCAL_POSITION_NED only while the vision-based estimate is valid: MAVSDK calls any
  LOCAL_POSITION_NED "local position ok".
* Every COMMAND_LONG gets a COMMAND_ACK addressed to its sender.
* MAVSDK re-sends the last offboard setpoint at 20 Hz on its own, so ``COM_OF_LOSS_T``
  only fires when the companion process dies or the link drops.

Bad input never stops it, and is never carried over (``docs/mock.md``, "Bad input"):

* Each UDP datagram is parsed on its own (:func:`parse_datagram`), as PX4 reads one
  datagram at a time: a truncated frame or a stray ``0xFD`` cannot swallow the frame of the
  next datagram. What is dropped is counted in :attr:`MockPx4.counters` under its reason
  (``rejected_bad_prefix``, ``rejected_bad_frame``, ``rejected_crc``,
  ``rejected_unknown_msg``; ``rejected_datagram`` for a datagram without one valid frame).
* A sender becomes a telemetry peer only once it has sent a valid frame for this system
  (its ``target_system`` ours or 0, or a message with no target, such as HEARTBEAT). Besides
  the configured remote (always served) at most :data:`PEERS_MAX` peers are served; a new
  one beyond that evicts the least recently heard (``peer_evicted``).
* Every number a command or setpoint carries is range-checked: PX4's own rules where PX4
  has them (SET_MESSAGE_INTERVAL, INJECT_FAILURE's unit, type and instance, parameter
  ranges), otherwise a bound documented here or in :mod:`mock_px4.failure`; a refused
  command is acked ``DENIED`` (``FAILED`` where PX4 says so, ``UNSUPPORTED`` for a command
  the mock does not know) and changes nothing.

Two clocks. In real time the physics catches up with the wall clock every few ms. In
**lockstep** (``lockstep=True``) the swarm clock drives it: :meth:`MockPx4.world_step`
runs one granted step — it first waits (bounded) until the setpoints and vision its flight
app reported sending have arrived, then steps the physics to the step's end and sends that
step's telemetry, IMU samples and mocap frames; every rate, latency and failsafe timer then
counts simulated time. Only the HEARTBEAT keeps wall-clock rate, so that MAVSDK's link
timeout holds whatever the simulation's speed. An offboard setpoint counts as new only when
the app's step report says it sent one: MAVSDK re-sends the last setpoint at 20 Hz of wall
time on its own, and those datagrams are never taken for new setpoints; their effect (the
offboard stream stays alive while the app's process lives) is modelled at 20 Hz of
simulated time instead, so ``COM_OF_LOSS_T`` means the same at any speed.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import math
import os
import struct
import time
from collections import Counter, OrderedDict
from collections.abc import Callable, Coroutine, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

from comms.lockstep import us_to_s
from comms.payloads import Px4Flags, Role, SetpointKind, SetpointMark, Step, StepDone
from comms.ports import sitl_udp_ports
from flightapp.config.schema import Fault
from flightapp.model import frames
from mock_px4 import failure
from mock_px4.autopilot import (
    SETPOINT_STREAM_MIN,
    FlightLogic,
    GuidanceKind,
    LandedState,
    MavResult,
    Mode,
    OffboardSetpoint,
)
from mock_px4.faults import FaultSchedule
from mock_px4.firmware import Firmware
from mock_px4.hil import HilSensor
from mock_px4.sensing import Sensing
from mock_px4.sensors import Imu, ImuModel, MagBaroModel, MocapEmulator, SensorSuite
from mock_px4.swarm import Physics
from mock_px4.vehicle import MockVehicle

log = logging.getLogger(__name__)

SENSOR_BITS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
)
VISION_BIT = mavlink.MAV_SYS_STATUS_SENSOR_VISION_POSITION
PREARM_BIT = mavlink.MAV_SYS_STATUS_PREARM_CHECK
LANDED = {
    1: mavlink.MAV_LANDED_STATE_ON_GROUND,
    2: mavlink.MAV_LANDED_STATE_IN_AIR,
    3: mavlink.MAV_LANDED_STATE_TAKEOFF,
    4: mavlink.MAV_LANDED_STATE_LANDING,
}


SETPOINT_MATCH_TOL = 1e-4  # rad / metres / thrust: float32 on the wire
STEP_INPUT_WAIT_S = 1.0  # wall seconds a step waits for its app's setpoints and vision
MAVSDK_RESEND_S = 0.05  # MAVSDK re-sends the last offboard setpoint at 20 Hz
_QUAT_F32 = struct.Struct("<4f")  # a MAVLink quaternion, as the wire carries it


@dataclass(frozen=True)
class Announced:
    """What a HEARTBEAT tells MAVSDK, with the health it derived from the messages before it
    (MAVSDK 4.x: SYS_STATUS's vision bit and any LOCAL_POSITION_NED make local position ok,
    its pre-arm bit makes the vehicle armable; health reaches subscribers on a HEARTBEAT)."""

    custom_mode: int
    armed: bool
    local_position_ok: bool
    armable: bool

    def flags(self, offboard_mode: int) -> Px4Flags:
        f = Px4Flags.NONE
        f |= Px4Flags.ARMED if self.armed else Px4Flags.NONE
        f |= Px4Flags.OFFBOARD if self.custom_mode == offboard_mode else Px4Flags.NONE
        f |= Px4Flags.LOCAL_POSITION if self.local_position_ok else Px4Flags.NONE
        return f | (Px4Flags.ARMABLE if self.armable else Px4Flags.NONE)


@dataclass
class StreamRates:
    """Telemetry rates in Hz (SET_MESSAGE_INTERVAL changes them at run time)."""

    rates: dict[int, float] = field(
        default_factory=lambda: {
            mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
            mavlink.MAVLINK_MSG_ID_SYS_STATUS: 2.0,
            mavlink.MAVLINK_MSG_ID_ATTITUDE: 50.0,
            mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
            mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 50.0,
            mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
            mavlink.MAVLINK_MSG_ID_HIGHRES_IMU: 200.0,
            mavlink.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
        }
    )


DATAGRAM_MAX = 1200  # bytes of MAVLink packed into one UDP datagram (under any MTU)
PEERS_MAX = 8  # telemetry peers served besides the configured remote (least recently heard go)

# Bounds of what a command or setpoint may ask (a value outside is refused, nothing changes).
INTERVAL_MAX_US = 60e6  # SET_MESSAGE_INTERVAL: at least one message a minute
RATE_MAX_HZ = 1000.0  # a faster interval is served at this rate (PX4: what its link allows)
TAKEOFF_ALT_MAX_M = 100.0  # MAV_CMD_NAV_TAKEOFF param7, as MIS_TAKEOFF_ALT's range
POSITION_MAX_M = 10_000.0  # setpoints and vision, per axis (GF_MAX_HOR_DIST's range)
VELOCITY_MAX_M_S = 20.0  # velocity setpoints, per axis (PX4's MPC_XY_VEL_MAX maximum)
QUAT_NORM_TOL = 0.5  # an attitude quaternion's norm within 1 ± this


def parse_datagram(mav: mavlink.MAVLink, data: bytes) -> tuple[list[Any], list[str]]:
    """The valid MAVLink frames of one UDP datagram, and the reason for each piece that was
    not one: ``bad_prefix`` (bytes before any frame marker, or between frames),
    ``bad_frame`` (a marker whose frame is cut short or malformed), ``crc`` (a whole frame
    with a wrong checksum), ``unknown_msg`` (a message id this dialect does not know).

    Nothing is kept from one datagram to the next (pymavlink's stream parser would keep a
    truncated frame's bytes and take the next datagram's frame for their tail). After a
    piece that is not a frame the scan goes on at the byte after its marker, so a valid frame
    behind a stray marker is still found. ``mav`` only decodes (:meth:`MAVLink.decode` is
    stateless without signing)."""
    messages: list[Any] = []
    rejected: list[str] = []
    n, i, clean = len(data), 0, True
    while i < n:
        j2, j1 = data.find(V2, i), data.find(V1, i)
        j = min(j2, j1) if j2 >= 0 and j1 >= 0 else max(j2, j1)
        if j < 0:
            if clean:
                rejected.append("bad_prefix")
            break
        if j > i and clean:
            rejected.append("bad_prefix")
        v2 = data[j] == mavlink.PROTOCOL_MARKER_V2
        header = mavlink.HEADER_LEN_V2 if v2 else mavlink.HEADER_LEN_V1
        length = header + 2
        if j + 2 < n:
            length += data[j + 1]
            flags = data[j + 2] if v2 else 0
            if flags & mavlink.MAVLINK_IFLAG_SIGNED:
                length += mavlink.MAVLINK_SIGNATURE_BLOCK_LEN
        if j + length > n or (v2 and j + 2 < n and data[j + 2] & ~mavlink.MAVLINK_IFLAG_SIGNED):
            rejected.append("bad_frame")
            i, clean = j + 1, False
            continue
        try:
            msg = mav.decode(bytearray(data[j : j + length]))
        except mavlink.MAVError as exc:
            rejected.append("crc" if "CRC" in exc.message else "bad_frame")
            i, clean = j + 1, False
            continue
        if isinstance(msg, mavlink.MAVLink_unknown):
            rejected.append("unknown_msg")
            i, clean = j + 1, False
            continue
        messages.append(msg)
        i, clean = j + length, True
    return messages, rejected


V1, V2 = bytes([mavlink.PROTOCOL_MARKER_V1]), bytes([mavlink.PROTOCOL_MARKER_V2])


class _Sink:
    """File-like target of pymavlink's ``*_send`` helpers: datagrams to every peer.

    Within :meth:`packed`, messages are gathered and go out together, several to a
    datagram, as PX4's MAVLink module sends over UDP: one datagram a peer per stream pass
    instead of one a message (a step's telemetry of one vehicle, six to ten messages, is
    then one send here and one wake-up of MAVSDK's receiving thread)."""

    def __init__(self) -> None:
        self.transport: asyncio.DatagramTransport | None = None
        self.peers: set[tuple[str, int]] = set()
        self._held: list[bytes] | None = None
        self._held_len = 0

    def write(self, data: bytes) -> None:
        if self.transport is None:
            return
        if self._held is None:
            self._send(data)
            return
        if self._held_len + len(data) > DATAGRAM_MAX:
            self._flush()
        self._held.append(data)
        self._held_len += len(data)

    @contextlib.contextmanager
    def packed(self) -> Iterator[None]:
        self._held, self._held_len = [], 0
        try:
            yield
        finally:
            self._flush()
            self._held = None

    def _flush(self) -> None:
        if self._held:
            self._send(b"".join(self._held))
        self._held, self._held_len = [], 0

    def _send(self, data: bytes) -> None:
        if self.transport is None:
            return
        for peer in self.peers:
            self.transport.sendto(data, peer)


class MockPx4(asyncio.DatagramProtocol):
    """One vehicle's endpoint: ``await start()``, then it runs until ``await stop()``.

    Alone (no ``physics``), it flies a world of its own and runs that world's physics. In a
    world of several vehicles, one :class:`~mock_px4.swarm.Physics` ticks them all and
    each endpoint only takes part in its ticks (``mock-px4 --ids``)."""

    def __init__(
        self,
        system_id: int,
        vehicle: MockVehicle,
        logic: FlightLogic | None = None,
        local_port: int | None = None,
        remote_port: int | None = None,
        clock: Callable[[], float] = time.monotonic,
        rng: np.random.Generator | None = None,
        lockstep: bool = False,
        physics: Physics | None = None,
        faults: Sequence[Fault] = (),
        internal_mocap_hz: float = 0.0,
        mocap: MocapEmulator | None = None,
        mag_baro: MagBaroModel | None = None,
    ) -> None:
        """``faults``: this vehicle's scheduled faults (mock time; MAV_CMD_INJECT_FAILURE
        adds and clears more). ``internal_mocap_hz`` > 0: the vehicle's truth plus noise
        feeds its own estimate at that rate (no mocap needed to arm). ``mocap``: the lab's
        motion capture, fed from truth; its frames go to the world's sensing's ``mocap_sink``
        once one is connected (a Zenoh publisher). ``mag_baro``: the magnetometer's and
        barometer's model (the vehicle file's field and home altitude)."""
        default_local, default_remote = sitl_udp_ports(system_id)
        self.system_id = system_id
        self.vehicle = vehicle
        self.local = ("127.0.0.1", local_port or default_local)
        self.remote = ("127.0.0.1", remote_port or default_remote)
        self.lockstep = lockstep
        self.owns_physics = physics is None
        self.physics = physics if physics is not None else Physics(vehicle.inner, lockstep, clock)
        if self.physics.world is not vehicle.world or self.physics.lockstep != lockstep:
            raise ValueError("the vehicle flies another world, or on another clock")
        self.clock = self.physics.clock
        rng = rng or np.random.default_rng(system_id)
        self.sink = _Sink()
        self.sink.peers.add(self.remote)
        # Ground stations heard from (a valid frame for this system), least recent first.
        self._heard: OrderedDict[tuple[str, int], None] = OrderedDict()
        self.tx = mavlink.MAVLink(self.sink, srcSystem=system_id, srcComponent=1)
        self.rx = mavlink.MAVLink(None)  # decodes one frame at a time: parse_datagram
        self.rates = StreamRates()
        self.counters: Counter[str] = Counter()
        self.fault_schedule = FaultSchedule(lambda: self.now, faults)  # the vehicle's, the world's
        self.firmware = Firmware(
            vehicle, logic or FlightLogic(), rng, lambda: self.now, self.fault_schedule,
            self.counters, internal_mocap_hz,
        )  # fmt: skip
        self.logic = self.firmware.logic
        # The world senses the vehicle (its IMU, magnetometer and barometer as HIL_SENSOR,
        # at the rate PX4 streams HIGHRES_IMU, the magnetometer and barometer on a stream of
        # their own so that the IMU's is as it was) and hands each sample to this endpoint.
        imu = Imu(ImuModel(), rng, vehicle.params.gravity_m_s2)
        suite = SensorSuite(imu, rng.spawn(1)[0], mag_baro or MagBaroModel())
        self.sensing = Sensing(
            vehicle.index, suite, self.fault_schedule,
            lambda: self.rates.rates.get(mavlink.MAVLINK_MSG_ID_HIGHRES_IMU, 0.0),
            self._on_sample, mocap,
        )  # fmt: skip
        self.physics.attach(self, self.sensing)  # last: a failed construction joins no world
        self._next_due: dict[int, float] = {}
        self._tasks: list[asyncio.Task[None]] = []
        self._announced: Announced | None = None  # the last HEARTBEAT's
        self._mavsdk_health = (False, False)  # local position ok, armable: as MAVSDK derives
        self._mavsdk_on_ground = True  # the landed state of the last EXTENDED_SYS_STATE
        self.link_down_until = -math.inf  # fault injection: drop all traffic until then
        self._imu_queue: list[HilSensor] = []
        # Lockstep: what reached us from the app, against what it said it sent.
        self.last_imu_us = 0  # stamp of the last HIGHRES_IMU sent
        self.vision_received = 0
        self._setpoints_taken = 0
        self._last_setpoint_s = -math.inf
        self._latest_setpoint: tuple[OffboardSetpoint, SetpointMark] | None = None
        self._taken: OffboardSetpoint | None = None  # the app's setpoint in force (lockstep)
        self._inputs = asyncio.Event()
        self._late_logged = False

    # --- life cycle -----------------------------------------------------------------------

    async def start(self, group: asyncio.TaskGroup | None = None) -> None:
        """Open the socket and start this endpoint's task (the lockstep heartbeat, or alone
        the physics), in ``group`` when a world's TaskGroup owns its tasks. A failure of the
        task comes out of it as :class:`EndpointTaskError`, naming the task."""
        loop = asyncio.get_running_loop()
        transport, _ = await loop.create_datagram_endpoint(lambda: self, local_addr=self.local)
        self.sink.transport = transport
        if self.lockstep:
            run = self._run_heartbeat
        elif self.owns_physics:
            self.physics.start()
            run = self.physics.run
        else:
            return  # real time in a world of several: its Physics runs the ticks
        name = f"mock{self.system_id}-{run.__name__}"
        spawn = group.create_task if group is not None else asyncio.create_task
        self._tasks = [spawn(_reported(name, run()), name=name)]

    @property
    def tasks(self) -> list[asyncio.Task[None]]:
        """This endpoint's own tasks (its physics alone, or the lockstep heartbeat)."""
        return list(self._tasks)

    async def stop(self) -> None:
        """Cancel the tasks and close the socket; then raise what a task had raised."""
        for task in self._tasks:
            task.cancel()
        ended = await asyncio.gather(*self._tasks, return_exceptions=True)
        if self.sink.transport is not None:
            self.sink.transport.close()
            self.sink.transport = None
        await asyncio.sleep(0)
        for result in ended:
            if isinstance(result, Exception):  # a cancellation is not an Exception
                raise result

    @property
    def now(self) -> float:
        return self.physics.now

    def wall_of(self, t_mock_s: float) -> float:
        """The swarm-clock instant of mock time ``t_mock_s`` (lockstep: the same)."""
        return t_mock_s if self.lockstep else time.time() - (self.now - t_mock_s)

    @property
    def faults(self) -> list[Fault]:
        """The vehicle's scheduled faults (mock time); assign to replace them."""
        return self.fault_schedule.faults

    @faults.setter
    def faults(self, faults: list[Fault]) -> None:
        self.fault_schedule.faults = list(faults)

    @property
    def sensors(self) -> SensorSuite:
        return self.sensing.suite

    @property
    def mocap(self) -> MocapEmulator | None:
        return self.sensing.mocap

    @property
    def est_pos(self) -> np.ndarray:
        return self.firmware.estimator.pos

    @property
    def est_vel(self) -> np.ndarray:
        return self.firmware.estimator.vel

    def link_up(self) -> bool:
        if self.link_down_until == -math.inf and not self.faults:
            return True
        outage = self.fault_schedule.first("link_outage")
        return self.now >= self.link_down_until and outage is None

    # --- receiving --------------------------------------------------------------------

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.counters["rx_datagrams"] += 1
        if not self.link_up():
            self.counters["dropped_link_down"] += 1
            return
        messages, rejected = parse_datagram(self.rx, data)
        for reason in rejected:
            self.counters[f"rejected_{reason}"] += 1
        if not messages:
            self.counters["rejected_datagram"] += 1
            return
        for msg in messages:
            if getattr(msg, "target_system", 0) in (0, self.system_id):
                self._heard_from(addr)  # before the handler: its answer goes there too
            try:
                self._handle(msg)
            except Exception:
                self.counters["handler_error"] += 1
                log.debug("dropped %s", msg.get_type(), exc_info=True)

    @property
    def peers(self) -> list[tuple[str, int]]:
        """Where telemetry goes: the configured remote, then the ground stations heard
        from, least recently heard first (at most :data:`PEERS_MAX` of them)."""
        return [self.remote, *self._heard]

    def _heard_from(self, addr: tuple[str, int]) -> None:
        """A valid frame for this system came from ``addr``: a peer from now on, the most
        recently heard; beyond :data:`PEERS_MAX` the least recently heard one leaves."""
        if addr == self.remote:
            return
        if addr in self._heard:
            self._heard.move_to_end(addr)
            return
        if len(self._heard) >= PEERS_MAX:
            gone, _ = self._heard.popitem(last=False)
            self.counters["peer_evicted"] += 1
            log.info("mock %d: %s:%d no longer gets telemetry (%d peers at most)",
                     self.system_id, *gone, PEERS_MAX)  # fmt: skip
        self._heard[addr] = None
        self.counters["peer_added"] += 1
        self.sink.peers = {self.remote, *self._heard}

    def _handle(self, msg: Any) -> None:
        kind = msg.get_type()
        self.counters[f"rx_{kind}"] += 1
        handler = getattr(self, f"_on_{kind.lower()}", None)
        if handler is not None:
            handler(msg)

    def _for_me(self, msg: Any) -> bool:
        target = getattr(msg, "target_system", 0)
        if target not in (0, self.system_id):
            self.counters["not_for_me"] += 1
            return False
        return True

    def _on_command_long(self, msg: Any) -> None:
        if not self._for_me(msg):
            return
        p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
        self._answer(msg, p)

    def _on_command_int(self, msg: Any) -> None:
        """COMMAND_INT as PX4 reads it: ``x`` and ``y`` are param5 and param6 × 10⁷."""
        if not self._for_me(msg):
            return
        p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.x / 1e7, msg.y / 1e7, msg.z]
        self._answer(msg, p)

    def _answer(self, msg: Any, p: list[float]) -> None:
        result = self._command(int(msg.command), [float(v) for v in p])
        if result is not MavResult.ACCEPTED:
            self.counters[f"command_{result.name.lower()}"] += 1
        self._heartbeat_if_changed()  # before the ack: MAVSDK has the news when the call returns
        self.tx.command_ack_send(
            msg.command, int(result), 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        )

    def _command(self, command: int, p: list[float]) -> MavResult:
        """The MAV_RESULT of one command (7 float params); a refused one changes nothing.
        Only the params a command reads are checked (PX4 ignores the others)."""
        handler = COMMANDS.get(command)
        return MavResult.UNSUPPORTED if handler is None else handler(self, p)

    def _cmd_arm(self, p: list[float]) -> MavResult:
        if p[0] not in (0.0, 1.0):  # NaN, inf and every other number included
            return MavResult.DENIED
        return self.logic.command_arm(self.now, p[0] == 1.0, force=p[1] == 21196.0)

    def _cmd_set_mode(self, p: list[float]) -> MavResult:
        numbers = [failure.px4_int(v, 0, 255) for v in p[:3]]  # uint8 each, as on the wire
        if None in numbers:
            return MavResult.DENIED
        _, main, sub = numbers
        assert main is not None and sub is not None
        mode = Mode.from_numbers(main, sub)
        return self.logic.command_set_mode(self.now, mode, self.firmware.pos_or_zero())

    def _cmd_takeoff(self, p: list[float]) -> MavResult:
        alt = p[6]
        if not (math.isnan(alt) or 0.0 <= alt <= TAKEOFF_ALT_MAX_M):
            return MavResult.DENIED
        pos = self.firmware.pos_or_zero()
        return self.logic.command_takeoff(self.now, pos, None if math.isnan(alt) else alt)

    def _cmd_land(self, p: list[float]) -> MavResult:
        return self.logic.command_land(self.now, self.firmware.pos_or_zero())

    def _cmd_set_message_interval(self, p: list[float]) -> MavResult:
        """As PX4's: param1 the message id, param2 the interval in µs, < 0 stops the
        stream, 0 restores its default rate; HEARTBEAT and a message the mock does not
        stream fail (PX4: FAILED, its heartbeat is not the ground station's to change). An
        id that is not a whole number, a non-finite interval or one longer than
        :data:`INTERVAL_MAX_US` is denied (PX4 keeps an interval in µs as an int)."""
        msg_id, interval_us = failure.px4_int(p[0], 0, 0xFFFFFF), p[1]
        if msg_id is None or not -INTERVAL_MAX_US <= interval_us <= INTERVAL_MAX_US:
            return MavResult.DENIED  # NaN fails the comparison too
        if msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT or msg_id not in SENDERS:
            return MavResult.FAILED
        if interval_us < 0:
            self.rates.rates[msg_id] = 0.0
        elif interval_us == 0:
            self.rates.rates[msg_id] = StreamRates().rates.get(msg_id, 0.0)
        else:
            self.rates.rates[msg_id] = min(1e6 / interval_us, RATE_MAX_HZ)
        return MavResult.ACCEPTED

    def _cmd_request_message(self, p: list[float]) -> MavResult:
        msg_id = failure.px4_int(p[0], 0, 0xFFFFFF)
        if msg_id is None:
            return MavResult.DENIED
        return MavResult.ACCEPTED if self._send_once(msg_id) else MavResult.UNSUPPORTED

    def _cmd_inject_failure(self, p: list[float]) -> MavResult:
        if self.logic.params["SYS_FAILURE_EN"] != 1.0:
            return MavResult.DENIED
        injection = failure.interpret(self.system_id, self.now, p)
        if injection.clear:
            self.fault_schedule.clear(injection.clear)
        if injection.add is not None:
            self.fault_schedule.add(injection.add)
            log.warning("mock %d: injected %s", self.system_id, injection.add)
        return injection.result

    def _on_set_attitude_target(self, msg: Any) -> None:
        if not self._for_me(msg):
            return
        w, x, y, z = (float(v) for v in msg.q)
        norm = math.sqrt(w * w + x * x + y * y + z * z)  # nan if any is
        if not (abs(norm - 1.0) < QUAT_NORM_TOL and 0.0 <= msg.thrust <= 1.0):
            self.counters["rejected_setpoint"] += 1
            return
        ned = frames.quat_wxyz_to_euler(w, x, y, z)  # rad, NED/FRD
        rho = np.array(frames.euler_ned_frd_to_enu_flu(*ned))
        sp = OffboardSetpoint(self.now, GuidanceKind.ATTITUDE, rho, float(msg.thrust))
        if self.lockstep:  # taken at the next step, if the app's report says it is new
            roll, pitch, yaw = (math.degrees(a) for a in ned)
            values = (roll, pitch, yaw, float(msg.thrust))
            mark = SetpointMark(0, SetpointKind.ATTITUDE, values)
            self._latest_setpoint = (sp, mark)
            self._inputs.set()
            return
        self.logic.offboard_setpoint(sp)

    def _on_set_position_target_local_ned(self, msg: Any) -> None:
        if not self._for_me(msg):
            return
        ned_pos = np.array([msg.x, msg.y, msg.z], dtype=np.float64)
        ned_vel = np.array([msg.vx, msg.vy, msg.vz], dtype=np.float64)
        ned_vel[np.isnan(ned_vel)] = 0.0  # NaN: no feed-forward (MAVSDK's unused fields)
        if not (
            np.all(np.abs(ned_pos) <= POSITION_MAX_M)  # NaN fails the comparison too
            and np.all(np.abs(ned_vel) <= VELOCITY_MAX_M_S)
        ):
            self.counters["rejected_setpoint"] += 1
            return
        pos, vel = frames.ned_to_enu(ned_pos), frames.ned_to_enu(ned_vel)
        sp = OffboardSetpoint(self.now, GuidanceKind.POSITION, pos=pos, vel=vel)
        if self.lockstep:
            ned = (float(msg.x), float(msg.y), float(msg.z), math.degrees(msg.yaw))
            self._latest_setpoint = (sp, SetpointMark(0, SetpointKind.POSITION, ned))
            self._inputs.set()
            return
        self.logic.offboard_setpoint(sp)

    def _on_vision_position_estimate(self, msg: Any) -> None:
        """Vision into the estimate, gated like EKF2 (:mod:`mock_px4.estimator`)."""
        self.vision_received += 1
        self._inputs.set()
        self._vision(msg.x, msg.y, msg.z)

    def _on_odometry(self, msg: Any) -> None:
        """ODOMETRY from a mocap bridge: position in a local NED or FRD world frame."""
        if msg.frame_id not in (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_FRD):
            self.counters["rejected_odometry_frame"] += 1
            return
        self._vision(msg.x, msg.y, msg.z)

    def _vision(self, north: float, east: float, down: float) -> None:
        """A vision position (NED) into the estimate, if it is within :data:`POSITION_MAX_M`
        per axis (EKF2 would take 10³⁰ m for a reset); NaN is the estimator's to reject."""
        ned = np.array([north, east, down], dtype=np.float64)
        if np.any(np.abs(ned) > POSITION_MAX_M):
            self.counters["rejected_vision_range"] += 1
            return
        self.firmware.vision(frames.ned_to_enu(ned))

    def _on_param_request_list(self, msg: Any) -> None:
        if self._for_me(msg):
            for i, name in enumerate(sorted(self.logic.params)):
                self._param_value(name, i)

    def _on_param_request_read(self, msg: Any) -> None:
        if not self._for_me(msg):
            return
        names = sorted(self.logic.params)
        name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else ""
        if msg.param_index >= 0:
            name = names[msg.param_index] if msg.param_index < len(names) else ""
        if name in self.logic.params:
            self._param_value(name, names.index(name))
        else:
            self.counters["unknown_param"] += 1

    def _on_param_set(self, msg: Any) -> None:
        if not self._for_me(msg):
            return
        name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else ""
        if name not in self.logic.params:
            self.counters["unknown_param"] += 1
            return
        if not self.logic.set_param(name, float(msg.param_value)):
            self.counters["rejected_param"] += 1
        self._param_value(name, sorted(self.logic.params).index(name))  # echo the value in force

    def _param_value(self, name: str, index: int) -> None:
        self.tx.param_value_send(
            name.encode(),
            self.logic.params[name],
            mavlink.MAV_PARAM_TYPE_REAL32,
            len(self.logic.params),
            index,
        )

    # --- flying and streaming ---------------------------------------------------------

    async def world_step(self, step: Step) -> StepDone:
        """One granted lockstep step of a vehicle alone in its world: the app's inputs, then
        physics and streams to its end."""
        if not self.owns_physics:
            raise RuntimeError("in a world of several vehicles, the world steps them all")
        await self.take_step_inputs(step)
        self.physics.advance_to(us_to_s(step.t_us))
        return self.step_done(step)

    async def take_step_inputs(self, step: Step) -> None:
        """Lockstep: what this vehicle's app sent before the step, in force for the step."""
        mine = step.drone(self.system_id)
        if mine is not None and not mine.app_gone:
            await self._take_app_inputs(mine.setpoint, mine.vision_count)

    def step_done(self, step: Step) -> StepDone:
        """This vehicle's report of a step its physics has run."""
        return StepDone(
            Role.WORLD, self.system_id, step.t_us, self.last_imu_us, self.sensing.last_capture_s,
            px4_flags=self.px4_flags,
        )  # fmt: skip

    @property
    def px4_flags(self) -> Px4Flags:
        """What the app's MAVSDK reports of this PX4 once everything sent so far is in."""
        if self._announced is None:
            return Px4Flags.NONE
        flags = self._announced.flags(Mode.OFFBOARD.custom_mode)
        return flags | (Px4Flags.ON_GROUND if self._mavsdk_on_ground else Px4Flags.NONE)

    async def _take_app_inputs(self, sent: SetpointMark, visions: int) -> None:
        """Wait until what the app sent in the last step is here (bounded), then take its
        new setpoints, stamped with this instant."""
        if not self.link_up():  # a cut link lost them all, MAVSDK's re-sends included
            self.vision_received = max(self.vision_received, visions)
            self._setpoints_taken = max(self._setpoints_taken, sent.count)
            return
        deadline = time.monotonic() + STEP_INPUT_WAIT_S
        while not (self._has_setpoint(sent) and self.vision_received >= visions):
            if not self.link_up():
                break
            if time.monotonic() > deadline:
                self.counters["step_inputs_late"] += 1
                if not self._late_logged:
                    log.warning("mock %d: the app's setpoint %d / vision %d did not arrive "
                                "within %.1f s", self.system_id, sent.count, visions,
                                STEP_INPUT_WAIT_S)  # fmt: skip
                    self._late_logged = True
                break
            self._inputs.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._inputs.wait(), 0.05)
        self.vision_received = max(self.vision_received, visions)
        new = sent.count - self._setpoints_taken
        if new > 0 and self._latest_setpoint is not None:
            # What the app reported sending, as the wire carries it, once it is here: the
            # latest datagram may be an earlier setpoint within the match tolerance.
            arrived = self._has_setpoint(sent)
            self._taken = _from_mark(sent) if arrived else self._latest_setpoint[0]
        if self._taken is not None and (new > 0 or self._resend_due()):
            sp = dataclasses.replace(self._taken, time_s=self.now)
            for _ in range(min(max(new, 1), SETPOINT_STREAM_MIN)):  # enough for the stream check
                self.logic.offboard_setpoint(sp)
            self._last_setpoint_s = self.now
        self._setpoints_taken = max(self._setpoints_taken, sent.count)

    def _resend_due(self) -> bool:
        """MAVSDK re-sends the last setpoint at 20 Hz for as long as its process lives; in
        lockstep that is modelled on simulated time (while the app is a live member), since
        the real re-sends come at 20 Hz of wall time, whatever the simulation's speed."""
        return self._setpoints_taken > 0 and self.now - self._last_setpoint_s >= MAVSDK_RESEND_S

    def _has_setpoint(self, sent: SetpointMark) -> bool:
        if sent.count <= self._setpoints_taken:
            return True
        if self._latest_setpoint is None:
            return False
        got = self._latest_setpoint[1]
        if got.kind is not sent.kind:
            return False
        if sent.kind is SetpointKind.ATTITUDE:  # angles in degrees, yaw may wrap
            turns = (
                frames.wrap_angle(math.radians(g - w))
                for g, w in zip(got.values[:3], sent.values[:3], strict=True)
            )
            return (
                max(abs(a) for a in turns) < SETPOINT_MATCH_TOL
                and abs(got.values[3] - sent.values[3]) < SETPOINT_MATCH_TOL
            )
        return (
            max(abs(g - w) for g, w in zip(got.values[:3], sent.values[:3], strict=True))
            < SETPOINT_MATCH_TOL
        )

    def after_physics(self, t_state: float) -> None:
        """What follows the physics at each wake-up (after the world's mocap frames and truth
        record): the firmware's own vision if it has one, then the telemetry due."""
        self.firmware.internal_vision()
        if self.link_up():
            with self.sink.packed():
                self._stream()

    async def _run_heartbeat(self) -> None:
        """Lockstep: HEARTBEAT at its wall-clock rate, so MAVSDK's link timeout holds. It
        goes on through a link-outage fault: the outage lasts simulated seconds, which may
        be many more wall seconds than MAVSDK's 3 s link timeout; only the simulated
        traffic (telemetry, IMU, setpoints, vision) is cut."""
        while True:
            hz = self.rates.rates.get(mavlink.MAVLINK_MSG_ID_HEARTBEAT, 1.0)
            if hz > 0:  # what the last step announced: news goes out with the step only
                self._announce(self._announced or self._to_announce())
            await asyncio.sleep(1.0 / hz if hz > 0 else 1.0)

    def before_tick(self, t: float) -> None:
        """The physics tick at mock time ``t``, before the world moves: the firmware's."""
        self.firmware.before_tick(t)

    def after_tick(self, t_next: float) -> None:
        """The tick's end at mock time ``t_next``: the firmware's estimate (the world then
        senses the vehicle, :meth:`_on_sample`)."""
        self.firmware.after_tick(t_next)

    def _on_sample(self, sample: HilSensor) -> None:
        """A HIL_SENSOR sample from the world, streamed as HIGHRES_IMU with the step's
        telemetry; a cut link loses it (no burst when it returns)."""
        if self.link_up():
            self._imu_queue.append(sample)
            del self._imu_queue[:-64]

    def _stream(self) -> None:
        now = self.now
        wall_rate = mavlink.MAVLINK_MSG_ID_HEARTBEAT if self.lockstep else None
        for msg_id, hz in self.rates.rates.items():
            if hz <= 0 or msg_id in (mavlink.MAVLINK_MSG_ID_HIGHRES_IMU, wall_rate):
                continue
            due = self._next_due.get(msg_id, 0.0)
            if now >= due:
                period = 1.0 / hz
                # Keep the phase (no drift from late wake-ups) but never burst to catch up.
                self._next_due[msg_id] = due + period if now - due < period else now + period
                self._send_once(msg_id)
        for sample in self._imu_queue:
            self._send_highres_imu(sample)
        self._imu_queue.clear()
        self._heartbeat_if_changed()

    def _heartbeat_if_changed(self) -> None:
        """A HEARTBEAT now if it would tell MAVSDK something new (mode, armed, health), so
        that the app hears of it in the step it happened, not at the next 1 Hz beat."""
        state = self._to_announce()
        if state != self._announced:
            self._announce(state)

    def _to_announce(self) -> Announced:
        return Announced(self.logic.mode.custom_mode, self.logic.armed, *self._mavsdk_health)

    def _send_once(self, msg_id: int) -> bool:
        sender = SENDERS.get(msg_id)
        if sender is None:
            return False
        if msg_id == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED and not self.logic.position_valid(
            self.now
        ):
            return True  # PX4 has no local position to report
        sender(self)
        return True

    def _send_heartbeat(self) -> None:
        self._announce(self._to_announce())

    def _announce(self, state: Announced) -> None:
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if state.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        status = mavlink.MAV_STATE_ACTIVE if state.armed else mavlink.MAV_STATE_STANDBY
        self.tx.heartbeat_send(
            mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base, state.custom_mode, status
        )
        self._announced = state

    def _send_sys_status(self) -> None:
        present = SENSOR_BITS | VISION_BIT | PREARM_BIT
        healthy = SENSOR_BITS
        if self.logic.position_valid(self.now):
            healthy |= VISION_BIT
        if self.logic.can_arm(self.now):
            healthy |= PREARM_BIT
        self.tx.sys_status_send(present, present, healthy, 200, 16000, -1, -1, 0, 0, 0, 0, 0, 0)
        self._mavsdk_health = (bool(healthy & VISION_BIT), bool(healthy & PREARM_BIT))

    def _send_attitude(self) -> None:
        roll, pitch, yaw, p, q, r = self.vehicle.x[0, 6:12].tolist()
        rho_ned = frames.euler_enu_flu_to_ned_frd(roll, pitch, yaw)
        self.tx.attitude_send(self._boot_ms(), *rho_ned, p, -q, -r)  # rates FLU -> FRD

    def _send_attitude_quaternion(self) -> None:
        roll, pitch, yaw, p, q, r = self.vehicle.x[0, 6:12].tolist()
        quat = frames.euler_to_quat_wxyz(*frames.euler_enu_flu_to_ned_frd(roll, pitch, yaw))
        self.tx.attitude_quaternion_send(self._boot_ms(), *quat, p, -q, -r)  # FLU -> FRD

    def _send_local_position_ned(self) -> None:
        p, v = frames.enu_to_ned(self.firmware.pos_or_zero()), frames.enu_to_ned(self.est_vel)
        self.tx.local_position_ned_send(self._boot_ms(), *map(float, p), *map(float, v))
        self._mavsdk_health = (True, self._mavsdk_health[1])  # MAVSDK: "local position ok"

    def _send_extended_sys_state(self) -> None:
        self.tx.extended_sys_state_send(
            mavlink.MAV_VTOL_STATE_UNDEFINED, LANDED[int(self.logic.landed)]
        )
        self._mavsdk_on_ground = self.logic.landed == LandedState.ON_GROUND

    def _send_home_position(self) -> None:
        self.tx.home_position_send(0, 0, 0, 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0)

    def _send_autopilot_version(self) -> None:
        caps = (
            mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
            | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
            | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
            | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
        )
        self.tx.autopilot_version_send(
            caps, 0x010F0000, 0, 0, 0, b"\0" * 8, b"\0" * 8, b"\0" * 8, 0, 0, self.system_id
        )

    def _send_highres_imu(self, sample: HilSensor | None = None) -> None:
        """HIGHRES_IMU: the HIL_SENSOR's fields as they are (the same units, frames and
        update bits), as PX4 streams its sensors."""
        if sample is None:  # on request (MAV_CMD_REQUEST_MESSAGE)
            sample = self.sensing.read(self.physics.world, self.now)
        self.last_imu_us = max(self.last_imu_us, sample.time_usec)
        self.tx.highres_imu_send(
            sample.time_usec,
            *sample.acc_frd_m_s2,
            *sample.gyro_frd_rad_s,
            *sample.mag_frd_gauss,
            sample.abs_pressure_hpa,
            0.0,  # differential pressure: no airspeed sensor
            sample.pressure_alt_m,
            sample.temperature_c,
            sample.fields_updated,
        )

    def _boot_ms(self) -> int:
        return int(self.now * 1000) & 0xFFFFFFFF


class EndpointTaskError(Exception):
    """An endpoint's task raised: the message names the task and what it raised."""


async def _reported(name: str, running: Coroutine[Any, Any, None]) -> None:
    try:
        await running
    except Exception as exc:
        raise EndpointTaskError(f"{name} failed ({type(exc).__name__}: {exc})") from exc


def _from_mark(mark: SetpointMark) -> OffboardSetpoint:
    """The setpoint an app reported (NED/FRD degrees, float32 on the swarm's wire), in the
    mock's terms: the same values whatever datagram happened to arrive last. On floats, as
    :meth:`MockPx4._on_set_attitude_target` reads the datagram (every step of every vehicle
    in formation)."""
    v = mark.values
    if mark.kind is SetpointKind.ATTITUDE:
        q = frames.euler_to_quat_wxyz(*(math.radians(a) for a in v[:3]))
        wire = _QUAT_F32.unpack(_QUAT_F32.pack(*q))  # as SET_ATTITUDE_TARGET carries it
        ned = frames.quat_wxyz_to_euler(*wire)
        rho = np.array(frames.euler_ned_frd_to_enu_flu(*ned))
        return OffboardSetpoint(0.0, GuidanceKind.ATTITUDE, rho, float(v[3]))
    pos = frames.ned_to_enu(np.array(v[:3], dtype=np.float64))
    return OffboardSetpoint(0.0, GuidanceKind.POSITION, pos=pos, vel=np.zeros(3))


SENDERS: dict[int, Callable[[MockPx4], None]] = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: MockPx4._send_heartbeat,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: MockPx4._send_sys_status,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: MockPx4._send_attitude,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: MockPx4._send_attitude_quaternion,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: MockPx4._send_local_position_ned,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: MockPx4._send_extended_sys_state,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: MockPx4._send_home_position,
    mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: MockPx4._send_autopilot_version,
    mavlink.MAVLINK_MSG_ID_HIGHRES_IMU: MockPx4._send_highres_imu,
}


COMMANDS: dict[int, Callable[[MockPx4, list[float]], MavResult]] = {
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM: MockPx4._cmd_arm,
    mavlink.MAV_CMD_DO_SET_MODE: MockPx4._cmd_set_mode,
    mavlink.MAV_CMD_NAV_TAKEOFF: MockPx4._cmd_takeoff,
    mavlink.MAV_CMD_NAV_LAND: MockPx4._cmd_land,
    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: MockPx4._cmd_set_message_interval,
    mavlink.MAV_CMD_INJECT_FAILURE: MockPx4._cmd_inject_failure,
    mavlink.MAV_CMD_REQUEST_MESSAGE: MockPx4._cmd_request_message,
}
