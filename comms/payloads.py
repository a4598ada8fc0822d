"""Every payload on the swarm's Zenoh keys: versioned, compact, little-endian binary.

Each message is an 18-byte header followed by a body of fixed size for its kind::

    header   magic u16 = 0x5346 ("FS"), version u8, kind u8, sender u16, seq u32, t_send_s f64
    STATE    η, η̇, u, z3 (4 × 3 f32), status u8, t_state_s f64,
             hold_origin u16, hold_beat u32                                → 81 bytes in all
    MOCAP    body u16, t_capture_s f64, position (3 f32), quaternion wxyz (4 f32) → 56 bytes
    COMMAND  code u8, target u16 (0 = all), time_s f64 (START: mission t = 0)  → 29 bytes
    STEP     t_us u64, index u32, n u8, n × (drone u16, flags u8, setpoint mark,
             vision_count u32, state_t_s f64)                                → 31 + 36 n bytes
    DONE     role u8, drone u16, t_us u64, imu_us u64, mocap_t_s f64, setpoint mark,
             vision_count u32, state_t_s f64, status u8, px4 flags u8         → 80 bytes
             (setpoint mark: count u32, kind u8, 4 f32)

STEP and DONE are the swarm clock's (:mod:`comms.lockstep`, ``docs/lockstep.md``): in a
lockstep rehearsal the simulation grants each step with STEP, and every participant
answers DONE once it has finished it.

``seq`` counts per sender and kind from 0 and wraps at 2³²; receivers use it to drop replays.
Floats on the wire are float32 for vectors (0.1 µm at 10 m) and float64 for times.
Time is the sender's wall clock (``time.time()``), so drones must share a synchronised clock
(chrony/PTP) for the age checks; :mod:`comms.link` bounds how far in the future a timestamp
may be.

Decoding never raises anything but :class:`PayloadError`: a message is either a valid typed
value or one error naming why it was refused, which the link counts.
"""

from __future__ import annotations

import enum
import functools
import math
import struct
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

MOCAP_SENDER = 0  # the sender id of a motion-capture system (drones are 1..65535)
MAGIC = 0x5346
VERSION = 2  # 2: STATE carries the swarm hold (hold_origin, hold_beat)
# magic, version, kind, sender, seq, t_send_s
HEADER = struct.Struct("<HBBHId")


class Kind(enum.IntEnum):
    STATE = 1
    MOCAP = 2
    COMMAND = 3
    STEP = 4
    DONE = 5


class Status(enum.IntEnum):
    """What a neighbour is doing, as its consensus partners need to know."""

    LANDED = 0
    FLYING = 1
    HOLDING = 2  # stopped by its own cause (fence, operator): neighbours stop too
    FAILSAFE = 3
    WAITING = 4  # stopped for a neighbour: not a cause itself, see ``hold_origin``


class CommandCode(enum.IntEnum):
    START = 1  # begin the formation mission
    HOLD = 2
    LAND = 3
    RESUME = 4


class PayloadError(ValueError):
    """A message that is not a valid payload; ``reason`` is a short counter name."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


@dataclass(frozen=True)
class Header:
    kind: Kind
    sender: int
    seq: int
    t_send_s: float


@dataclass(frozen=True)
class NeighbourState:
    """What the consensus law (docs/equations.md §4) needs from drone j, in the world ENU frame.

    ``eta_m`` η_j, ``eta_dot_m_s`` η̇_j, ``u_m_s2`` its translational control u_j,
    ``z3`` its disturbance estimate, ``t_state_s`` when the state was estimated.
    ``hold_origin`` / ``hold_beat``: the swarm hold this drone takes part in, as the id of
    the drone that called it (0: none) and that drone's beat counter, which only the origin
    advances, once a period while its cause lasts (:mod:`flightapp.app.holds`).
    """

    eta_m: Array
    eta_dot_m_s: Array
    u_m_s2: Array
    z3: Array
    status: Status
    t_state_s: float
    hold_origin: int = 0
    hold_beat: int = 0


@dataclass(frozen=True)
class MocapPose:
    """One rigid body seen by motion capture: ENU position, ENU←FLU quaternion [w,x,y,z]."""

    body: int
    t_capture_s: float
    position_m: Array
    quat_wxyz: Array


@dataclass(frozen=True)
class Command:
    code: CommandCode
    target: int  # 0 = every drone
    time_s: float = 0.0  # START: the wall-clock instant of mission time 0


class SetpointKind(enum.IntEnum):
    NONE = 0
    ATTITUDE = 1  # values: roll, pitch, yaw (deg, NED/FRD), thrust (0..1)
    POSITION = 2  # values: north, east, down (m), yaw (deg)


@dataclass(frozen=True)
class SetpointMark:
    """What a flight app has sent PX4 as offboard setpoints: how many so far, and the last.

    The mock compares it with what reached it over MAVLink, so that MAVSDK's own 20 Hz
    re-sends of the last setpoint are never counted as new ones."""

    count: int = 0
    kind: SetpointKind = SetpointKind.NONE
    values: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)


class Px4Flags(enum.IntFlag):
    """What a flight app's MAVSDK reports of its PX4, as far as the app decides on it. A
    lockstep world reports these as of the last HEARTBEAT it sent (MAVSDK hands health,
    armed and mode to the app on a HEARTBEAT), and the app waits until it sees the same."""

    NONE = 0
    ARMED = 1
    OFFBOARD = 2
    LOCAL_POSITION = 4  # MAVSDK's health.is_local_position_ok
    ARMABLE = 8  # MAVSDK's health.is_armable
    ON_GROUND = 16  # landed state ON_GROUND (EXTENDED_SYS_STATE)


class Role(enum.IntEnum):
    WORLD = 1  # a vehicle's physics, sensors and autopilot (mock-px4)
    APP = 2  # a flight app


@dataclass(frozen=True)
class StepDrone:
    """One drone's part of a STEP: who is gone, and what the members of the last step sent
    that the others must have received before they run this one."""

    drone: int
    app_gone: bool = False
    world_gone: bool = False
    setpoint: SetpointMark = SetpointMark()
    vision_count: int = 0  # VISION_POSITION_ESTIMATEs the app has sent to its PX4
    state_t_s: float = -1.0  # send time of the app's last neighbour state (-1: none)


@dataclass(frozen=True)
class Step:
    """The swarm clock's grant: every participant may advance to ``t_us`` (simulated µs)."""

    t_us: int
    index: int
    drones: tuple[StepDrone, ...] = ()

    def drone(self, drone_id: int) -> StepDrone | None:
        return self._by_drone.get(drone_id)

    @functools.cached_property
    def _by_drone(self) -> dict[int, StepDrone]:  # asked several times per member and step
        return {d.drone: d for d in reversed(self.drones)}  # the first of a repeated id


@dataclass(frozen=True)
class StepDone:
    """A participant has finished the step that ends at ``t_us``.

    A world reports what it sent its app in that step (``imu_us``: the stamp of the last
    HIGHRES_IMU, 0 if none yet; ``mocap_t_s``: the capture time of the last pose, -1 if none;
    ``px4_flags``: what its telemetry tells the app's MAVSDK); an app what it sent
    (setpoints, vision, its own state)."""

    role: Role
    drone: int
    t_us: int
    imu_us: int = 0
    mocap_t_s: float = -1.0
    setpoint: SetpointMark = SetpointMark()
    vision_count: int = 0
    state_t_s: float = -1.0
    status: Status = Status.LANDED  # an app's own status at the end of the step
    px4_flags: Px4Flags = Px4Flags.NONE  # a world's


Body = NeighbourState | MocapPose | Command | Step | StepDone

_STATE = struct.Struct("<12fBdHI")
_STATE_VECTORS = struct.Struct("<12f")  # η, η̇, u, z3: the head of a STATE body
_MOCAP = struct.Struct("<Hd7f")
_COMMAND = struct.Struct("<BHd")
_MARK = "IB4f"
_STEP = struct.Struct("<QIB")
_STEP_DRONE = struct.Struct(f"<HB{_MARK}Id")
_DONE = struct.Struct(f"<BHQQd{_MARK}IdBB")
_BODY = {
    Kind.STATE: _STATE,
    Kind.MOCAP: _MOCAP,
    Kind.COMMAND: _COMMAND,
    Kind.STEP: _STEP,
    Kind.DONE: _DONE,
}
_KIND_OF = {
    NeighbourState: Kind.STATE,
    MocapPose: Kind.MOCAP,
    Command: Kind.COMMAND,
    Step: Kind.STEP,
    StepDone: Kind.DONE,
}
QUAT_NORM_TOL = 1e-3
_ALL_FLAGS = Px4Flags(sum(Px4Flags))
# Decoding looks members up by value: calling an enum class costs microseconds, and a
# lockstep member decodes several messages per step.
_KIND = {int(m): m for m in Kind}
_STATUS = {int(m): m for m in Status}
_ROLE = {int(m): m for m in Role}
_SETPOINT_KIND = {int(m): m for m in SetpointKind}
_FLAG_SETS = {v: Px4Flags(v) for v in range(int(_ALL_FLAGS) + 1)}


def px4_flags_of(bits: int) -> Px4Flags:
    """The :class:`Px4Flags` of ``bits`` (unknown bits dropped), without an enum call."""
    return _FLAG_SETS[bits & int(_ALL_FLAGS)]


MAX_STEP_DRONES = 255


def encode(body: Body, sender: int, seq: int, t_send_s: float) -> bytes:
    """The wire form of ``body``; :class:`PayloadError` for a value that cannot be sent."""
    try:
        return _encode(body, sender, seq, t_send_s)
    except (struct.error, OverflowError) as exc:
        raise PayloadError("encode", str(exc)) from None


def _encode(body: Body, sender: int, seq: int, t_send_s: float) -> bytes:
    kind = _KIND_OF[type(body)]
    head = HEADER.pack(MAGIC, VERSION, kind, sender, seq & 0xFFFFFFFF, t_send_s)
    # Each vector's floats by tolist(), not one concatenated array: a state goes out every
    # period, and np.concatenate costs more than the four lists.
    if isinstance(body, NeighbourState):
        return head + _STATE.pack(
            *body.eta_m.tolist(), *body.eta_dot_m_s.tolist(), *body.u_m_s2.tolist(),
            *body.z3.tolist(), int(body.status), body.t_state_s, body.hold_origin,
            body.hold_beat,
        )  # fmt: skip
    if isinstance(body, MocapPose):
        return head + _MOCAP.pack(
            body.body, body.t_capture_s, *body.position_m.tolist(), *body.quat_wxyz.tolist()
        )
    if isinstance(body, Step):
        if len(body.drones) > MAX_STEP_DRONES:
            raise struct.error(f"{len(body.drones)} drones in a step, at most {MAX_STEP_DRONES}")
        parts = [_STEP.pack(body.t_us, body.index, len(body.drones))]
        for d in body.drones:
            flags = int(d.app_gone) | int(d.world_gone) << 1
            parts.append(
                _STEP_DRONE.pack(d.drone, flags, *_mark(d.setpoint), d.vision_count, d.state_t_s)
            )
        return head + b"".join(parts)
    if isinstance(body, StepDone):
        return head + _DONE.pack(
            int(body.role), body.drone, body.t_us, body.imu_us, body.mocap_t_s,
            *_mark(body.setpoint), body.vision_count, body.state_t_s, int(body.status),
            int(body.px4_flags),
        )  # fmt: skip
    return head + _COMMAND.pack(int(body.code), body.target, body.time_s)


def _mark(m: SetpointMark) -> tuple[int | float, ...]:
    return (m.count, int(m.kind), *m.values)


def decode(data: bytes) -> tuple[Header, Body]:
    """The header and typed body of ``data``, or :class:`PayloadError`."""
    if len(data) < HEADER.size:
        raise PayloadError("short", f"{len(data)} bytes, header needs {HEADER.size}")
    magic, version, kind_raw, sender, seq, t_send = HEADER.unpack_from(data)
    if magic != MAGIC:
        raise PayloadError("magic", f"0x{magic:04x}")
    if version != VERSION:
        raise PayloadError("version", f"version {version}, this build speaks {VERSION}")
    kind = _KIND.get(kind_raw)
    if kind is None:
        raise PayloadError("kind", f"unknown kind {kind_raw}")
    body_struct = _BODY[kind]
    size = HEADER.size + body_struct.size
    if kind is Kind.STEP and len(data) >= size:
        size += _STEP_DRONE.size * data[size - 1]  # n u8 ends the fixed part
    if len(data) != size:
        raise PayloadError("length", f"{len(data)} bytes for {kind.name}")
    if not math.isfinite(t_send):
        raise PayloadError("nonfinite", "send time")
    fields = body_struct.unpack_from(data, HEADER.size)
    header = Header(kind, sender, seq, t_send)
    if kind is Kind.STATE:
        return header, _state(fields)
    if kind is Kind.MOCAP:
        return header, _mocap(fields)
    if kind is Kind.STEP:
        return header, _step(fields, data[HEADER.size + _STEP.size :])
    if kind is Kind.DONE:
        return header, _done(fields)
    return header, _command(fields)


def state_floats(data: bytes) -> tuple[float, ...]:
    """η, η̇, u and z3 of a STATE message that :func:`decode` accepted, as 12 plain floats
    (the neighbour table checks them on every state; four ``tolist()`` calls cost more)."""
    return _STATE_VECTORS.unpack_from(data, HEADER.size)


def _finite(values: tuple[float, ...], what: str) -> Array:
    """``values`` as an array, or :class:`PayloadError` if any is not finite (checked on the
    floats: every neighbour state and pose is checked, and numpy's three calls on a dozen
    numbers cost more than the check)."""
    if not all(map(math.isfinite, values)):
        raise PayloadError("nonfinite", what)
    return np.array(values, dtype=np.float64)


def _state(fields: tuple[float | int, ...]) -> NeighbourState:
    vec = _finite(tuple(float(v) for v in fields[:12]), "state vector")
    t_state = float(fields[13])
    if not math.isfinite(t_state):
        raise PayloadError("nonfinite", "state time")
    status = _STATUS.get(int(fields[12]))
    if status is None:
        raise PayloadError("status", f"unknown status {fields[12]}")
    origin, beat = int(fields[14]), int(fields[15])
    return NeighbourState(vec[0:3], vec[3:6], vec[6:9], vec[9:12], status, t_state, origin, beat)


def _mocap(fields: tuple[float | int, ...]) -> MocapPose:
    # The struct's "d" and "f" fields unpack as Python floats: checked as they are, and each
    # vector one array (the app decodes 200 poses a second).
    body, t_capture = int(fields[0]), float(fields[1])
    if not all(map(math.isfinite, fields[1:9])):
        raise PayloadError("nonfinite", "pose")
    w, x, y, z = fields[5:9]
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    if abs(norm - 1.0) > QUAT_NORM_TOL:
        raise PayloadError("quaternion", f"norm {norm:.4f}, expected 1")
    return MocapPose(body, t_capture, np.array(fields[2:5]), np.array(fields[5:9]))


def _command(fields: tuple[float | int, ...]) -> Command:
    try:
        code = CommandCode(int(fields[0]))
    except ValueError:
        raise PayloadError("command", f"unknown command {fields[0]}") from None
    if not math.isfinite(float(fields[2])):
        raise PayloadError("nonfinite", "command time")
    return Command(code, int(fields[1]), float(fields[2]))


def _setpoint_mark(fields: tuple[float | int, ...]) -> SetpointMark:
    kind = _SETPOINT_KIND.get(int(fields[1]))
    if kind is None:
        raise PayloadError("setpoint", f"unknown setpoint kind {fields[1]}")
    # Plain floats (every STEP carries one per drone, every DONE one): numpy's checks on
    # four numbers cost more than the rest of the decode.
    v = (float(fields[2]), float(fields[3]), float(fields[4]), float(fields[5]))
    if not all(map(math.isfinite, v)):
        raise PayloadError("nonfinite", "setpoint")
    return SetpointMark(int(fields[0]), kind, v)


def _time(value: float | int, what: str) -> float:
    t = float(value)
    if not math.isfinite(t):
        raise PayloadError("nonfinite", what)
    return t


def _step(fields: tuple[float | int, ...], rest: bytes) -> Step:
    drones = []
    for drone, flags, *entry in _STEP_DRONE.iter_unpack(rest):
        drones.append(
            StepDrone(
                int(drone),
                bool(flags & 1),
                bool(flags & 2),
                _setpoint_mark(tuple(entry[0:6])),
                int(entry[6]),
                _time(entry[7], "state time"),
            )
        )
    return Step(int(fields[0]), int(fields[1]), tuple(drones))


def _done(fields: tuple[float | int, ...]) -> StepDone:
    role, status = _ROLE.get(int(fields[0])), _STATUS.get(int(fields[13]))
    if role is None or status is None:
        raise PayloadError("role", f"unknown role {fields[0]} or status {fields[13]}")
    return StepDone(
        role,
        int(fields[1]),
        int(fields[2]),
        int(fields[3]),
        _time(fields[4], "mocap time"),
        _setpoint_mark(fields[5:11]),
        int(fields[11]),
        _time(fields[12], "state time"),
        status,
        px4_flags_of(int(fields[14])),
    )
