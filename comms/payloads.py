"""Every payload on the swarm's Zenoh keys: versioned, compact, little-endian binary.

Each message is an 18-byte header followed by a body of fixed size for its kind::

    header   magic u16 = 0x5346 ("FS"), version u8, kind u8, sender u16, seq u32, t_send_s f64
    STATE    η, η̇, u, z3 (4 × 3 f32), status u8, t_state_s f64,
             hold_origin u16, hold_beat u32                                → 81 bytes in all
    MOCAP    body u16, t_capture_s f64, position (3 f32), quaternion wxyz (4 f32) → 56 bytes
    COMMAND  code u8, target u16 (0 = all), time_s f64 (START: mission t = 0)  → 29 bytes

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
    """What SPEC §4 needs from drone j, in the world ENU frame.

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


Body = NeighbourState | MocapPose | Command

_STATE = struct.Struct("<12fBdHI")
_MOCAP = struct.Struct("<Hd7f")
_COMMAND = struct.Struct("<BHd")
_BODY = {Kind.STATE: _STATE, Kind.MOCAP: _MOCAP, Kind.COMMAND: _COMMAND}
_KIND_OF = {NeighbourState: Kind.STATE, MocapPose: Kind.MOCAP, Command: Kind.COMMAND}
QUAT_NORM_TOL = 1e-3


def encode(body: Body, sender: int, seq: int, t_send_s: float) -> bytes:
    """The wire form of ``body``; :class:`PayloadError` for a value that cannot be sent."""
    try:
        return _encode(body, sender, seq, t_send_s)
    except (struct.error, OverflowError) as exc:
        raise PayloadError("encode", str(exc)) from None


def _encode(body: Body, sender: int, seq: int, t_send_s: float) -> bytes:
    kind = _KIND_OF[type(body)]
    head = HEADER.pack(MAGIC, VERSION, kind, sender, seq & 0xFFFFFFFF, t_send_s)
    if isinstance(body, NeighbourState):
        vec = np.concatenate([body.eta_m, body.eta_dot_m_s, body.u_m_s2, body.z3])
        return head + _STATE.pack(
            *vec.tolist(), int(body.status), body.t_state_s, body.hold_origin, body.hold_beat
        )
    if isinstance(body, MocapPose):
        vec = np.concatenate([body.position_m, body.quat_wxyz])
        return head + _MOCAP.pack(body.body, body.t_capture_s, *vec.tolist())
    return head + _COMMAND.pack(int(body.code), body.target, body.time_s)


def decode(data: bytes) -> tuple[Header, Body]:
    """The header and typed body of ``data``, or :class:`PayloadError`."""
    if len(data) < HEADER.size:
        raise PayloadError("short", f"{len(data)} bytes, header needs {HEADER.size}")
    magic, version, kind_raw, sender, seq, t_send = HEADER.unpack_from(data)
    if magic != MAGIC:
        raise PayloadError("magic", f"0x{magic:04x}")
    if version != VERSION:
        raise PayloadError("version", f"version {version}, this build speaks {VERSION}")
    try:
        kind = Kind(kind_raw)
    except ValueError:
        raise PayloadError("kind", f"unknown kind {kind_raw}") from None
    body_struct = _BODY[kind]
    if len(data) != HEADER.size + body_struct.size:
        raise PayloadError("length", f"{len(data)} bytes for {kind.name}")
    if not math.isfinite(t_send):
        raise PayloadError("nonfinite", "send time")
    fields = body_struct.unpack_from(data, HEADER.size)
    header = Header(kind, sender, seq, t_send)
    if kind is Kind.STATE:
        return header, _state(fields)
    if kind is Kind.MOCAP:
        return header, _mocap(fields)
    return header, _command(fields)


def _finite(values: tuple[float, ...], what: str) -> Array:
    arr = np.asarray(values, dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        raise PayloadError("nonfinite", what)
    return arr


def _state(fields: tuple[float | int, ...]) -> NeighbourState:
    vec = _finite(tuple(float(v) for v in fields[:12]), "state vector")
    t_state = float(fields[13])
    if not math.isfinite(t_state):
        raise PayloadError("nonfinite", "state time")
    try:
        status = Status(int(fields[12]))
    except ValueError:
        raise PayloadError("status", f"unknown status {fields[12]}") from None
    origin, beat = int(fields[14]), int(fields[15])
    return NeighbourState(vec[0:3], vec[3:6], vec[6:9], vec[9:12], status, t_state, origin, beat)


def _mocap(fields: tuple[float | int, ...]) -> MocapPose:
    body, t_capture = int(fields[0]), float(fields[1])
    vec = _finite((t_capture, *(float(v) for v in fields[2:])), "pose")
    quat = vec[4:8]
    if abs(float(np.linalg.norm(quat)) - 1.0) > QUAT_NORM_TOL:
        raise PayloadError("quaternion", f"norm {np.linalg.norm(quat):.4f}, expected 1")
    return MocapPose(body, t_capture, vec[1:4], quat)


def _command(fields: tuple[float | int, ...]) -> Command:
    try:
        code = CommandCode(int(fields[0]))
    except ValueError:
        raise PayloadError("command", f"unknown command {fields[0]}") from None
    if not math.isfinite(float(fields[2])):
        raise PayloadError("nonfinite", "command time")
    return Command(code, int(fields[1]), float(fields[2]))
