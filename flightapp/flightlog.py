"""One MCAP file per drone per flight, openable in Foxglove Studio.

Every topic of :data:`TOPICS` is registered up front with a JSON Schema (schema encoding
``jsonschema``) and carries JSON messages (message encoding ``json``); a record's wall-clock
time ``t_s`` becomes the message's ``log_time`` and ``publish_time`` in ns. Times are in
seconds, vectors are lists of floats, frames are ENU world / FLU body unless a field says
otherwise (``_frd``, ``_wxyz``).

Writing is built for the 100 Hz control loop (≈ 6 records per period, measured by
``bench/bench_flightlog.py``): a record is encoded with one C JSON encoder built once (not
one per record, as ``json.JSONEncoder.encode`` does) and appended to an in-memory chunk; the
chunk is LZ4-compressed and written out, with the file flushed, once per ``flush_interval_s``
of record time (and whenever it passes ``chunk_size``). The flight app hands the writer
plain floats and lists: a numpy array is written too, but through the encoder's ``default``
hook, a Python call per array.

Encoding rules, fixed here once:

- numpy arrays become lists, numpy scalars Python numbers, tuples lists;
- the ``flight`` metadata values are written as ``str(value)``;
- a non-finite float (NaN, ±inf) is written as ``null`` (JSON has no NaN) and counted in
  ``counters["nonfinite_as_null"]``; :func:`read_flight` gives it back as ``None``;
- ``"t"`` is reserved for the reader (the record's time), so a record may not use it;
- anything else that cannot be written is dropped and counted in
  ``counters["dropped_<reason>"]`` (reasons: ``unknown_topic``, ``bad_time``, ``not_a_dict``,
  ``reserved_key``, ``unencodable``, ``closed``, ``io_error``, and ``error`` for anything
  unforeseen); :meth:`FlightLog.write` never raises. The first drop of each reason is logged
  as a warning.

Records are not checked against their schema at write time (too slow for the loop);
``tests/test_flightlog.py`` holds one record of every topic with exactly its schema's fields.

A file whose writer was killed (no :meth:`FlightLog.close`) has no summary or footer, but it
is still a valid MCAP prefix: :func:`read_flight` reads it as far as the last chunk that
reached the disk (at most ``flush_interval_s`` of records are lost) and returns it with
``complete=False``. For other tools, ``mcap recover`` (the MCAP CLI) rewrites such a file
with its index; that is not tested here.
"""

from __future__ import annotations

import collections
import json
import logging
import math
import struct
import zlib
from _json import encode_basestring, make_encoder
from collections.abc import Collection
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import lz4.frame
import numpy as np
from mcap.data_stream import RecordBuilder
from mcap.exceptions import InvalidMagic, RecordLengthLimitExceeded
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Message,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.stream_reader import StreamReader

__all__ = ["TOPICS", "Flight", "FlightLog", "FlightLogError", "read_flight"]

log = logging.getLogger(__name__)

LIBRARY = "flightapp.flightlog"
METADATA_NAME = "flight"
_MAX_T_S = 1.0e10  # year 2286; beyond it (or NaN, or negative) a time is not a wall clock

# --- schemas -------------------------------------------------------------------------------


def _num(description: str) -> dict[str, Any]:
    return {"type": ["number", "null"], "description": description}


def _vec(n: int, description: str) -> dict[str, Any]:
    return {
        "type": "array",
        "items": {"type": ["number", "null"]},
        "minItems": n,
        "maxItems": n,
        "description": description,
    }


def _list(item: dict[str, Any]) -> dict[str, Any]:
    """A list of ``item`` (a period's samples, one entry each)."""
    return {"type": "array", "items": item, "description": item["description"]}


def _str(description: str) -> dict[str, Any]:
    return {"type": "string", "description": description}


def _schema(title: str, description: str, properties: dict[str, Any]) -> dict[str, Any]:
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "description": description,
        "type": "object",
        "properties": properties,
        "required": list(properties),
    }


TOPICS: dict[str, dict[str, Any]] = {
    "/config": _schema(
        "flightapp.Config",
        "Written once at start: the inputs of this flight.",
        {
            "drone_id": {"type": "integer", "description": "this drone's id"},
            "argv": _str("command line"),
            "graph": _str("text of the graph file"),
            "scenario": _str("text of the scenario file"),
            "geofence": _str("text of the geofence file"),
            "policy": {"type": "object", "description": "gain policy: path, sha256, version"},
            "gains": {
                "type": "object",
                "description": "CMA-ES gain file whose k1, k2, k4 fly: path, sha256 (null path: "
                "the scenario's or the policy's)",
            },
        },
    ),
    "/lifecycle": _schema(
        "flightapp.Lifecycle",
        "Phase changes of the flight.",
        {
            "phase": _str(
                "connect, health, barrier, arm, takeoff, goto_start, wait_start, formation, "
                "land, done or abort"
            ),
            "detail": _str("why"),
        },
    ),
    "/affinity": _schema(
        "flightapp.Affinity",
        "Where the event loop runs (flightapp --loop-cpu): written each time it is pinned, once "
        "PX4's and Zenoh's threads are up and again as the formation starts.",
        {
            "loop_cpu": {"type": "integer", "description": "the CPU of the loop's thread"},
            "other_cpus": {
                "type": "array",
                "items": {"type": "integer"},
                "description": "the CPUs of every other thread",
            },
            "threads_moved": {"type": "integer", "description": "other threads set then"},
            "phase": _str("the app's phase then"),
        },
    ),
    "/estimate": _schema(
        "flightapp.Estimate",
        "Output of the position filter, ENU world frame.",
        {
            "pos": _vec(3, "position, m"),
            "vel": _vec(3, "velocity, m/s"),
            "accel_bias": _vec(3, "accelerometer bias (body FLU, as the filter keeps it), m/s²"),
            "yaw": _num("yaw, rad"),
            "pos_sigma": _num("position standard deviation, m"),
            "ok": {"type": "boolean", "description": "the estimate is healthy"},
        },
    ),
    "/mocap": _schema(
        "flightapp.Mocap",
        "The motion-capture poses received in one control period, as received, ENU world "
        "frame: one list entry per pose, in arrival order.",
        {
            "t_capture": _list(_num("capture time, wall s")),
            "t_arrival": _list(_num("arrival time, the app's clock, s")),
            "pos": _list(_vec(3, "position, m")),
            "quat_wxyz": _list(_vec(4, "attitude quaternion, w x y z (FLU body to ENU world)")),
            "verdict": _list(_str("what the filter did with it (pending: fused later)")),
        },
    ),
    "/imu": _schema(
        "flightapp.Imu",
        "The IMU samples received in one control period, FRD body frame: one list entry "
        "per sample, in arrival order.",
        {
            "stamp": _list(_num("the autopilot's sample time, s")),
            "accel_frd": _list(_vec(3, "specific force, m/s²")),
            "gyro_frd": _list(_vec(3, "angular rate, rad/s")),
        },
    ),
    "/setpoint": _schema(
        "flightapp.Setpoint",
        "What the control loop sent to the autopilot.",
        {
            "t_mission": _num("mission time, s"),
            "action": _str("fly, brake, hold or land"),
            "u": _vec(3, "virtual acceleration flown, m/s²"),
            "rho_d": _vec(3, "desired attitude, Euler ZYX rad"),
            "thrust_n": _num("thrust, N"),
            "thrust_frac": _num("thrust as a fraction of the maximum"),
            "target": _vec(3, "formation slot η_d + v_i, m"),
        },
    ),
    "/control": _schema(
        "flightapp.Control",
        "Internals of the consensus controller.",
        {
            "t_mission": _num("mission time, s"),
            "e": _vec(3, "consensus error, m"),
            "e_dot": _vec(3, "its rate, m/s"),
            "z3": _vec(3, "FTDO disturbance estimate, m/s²"),
            "gains": _vec(9, "k1 x,y,z, k2 x,y,z, k4 x,y,z"),
            "gain_fallback": {
                "type": ["string", "null"],
                "description": "why fixed gains replaced the policy's, or null",
            },
        },
    ),
    "/neighbours": _schema(
        "flightapp.Neighbours",
        "Freshness of the neighbours' shared states.",
        {
            "ages": {
                "type": "object",
                "additionalProperties": {"type": ["number", "null"]},
                "description": "drone id -> age of its last state, s",
            },
            "missing": {
                "type": "array",
                "items": {"type": "integer"},
                "description": "ids of neighbours whose state is too old",
            },
            "holds": {
                "type": "array",
                "items": {"type": "integer"},
                "description": "origins of the swarm holds in force (flightapp.app.holds)",
            },
        },
    ),
    "/safety": _schema(
        "flightapp.Safety",
        "One safety event.",
        {
            "kind": _str("what was detected"),
            "detail": _str("numbers behind it"),
            "action": _str("what the monitor did"),
        },
    ),
    "/timing": _schema(
        "flightapp.Timing",
        "One control period.",
        {
            "period_s": _num("time since the previous period, s"),
            "compute_s": _num("time spent computing on the app's clock, s"),
            "cpu_s": _num("this thread's CPU time for the cycle, s"),
            "compute_wall_s": _num("wall time spent computing, s"),
            "wall_s": _num("wall clock at the record, s (lockstep: beside simulated time)"),
            "late_s": _num("start delay against the schedule, s"),
            "deadline_miss": {"type": "boolean", "description": "late or compute > period"},
        },
    ),
    "/counters": _schema(
        "flightapp.Counters",
        "Written once at the end: every counted event of the flight, by part.",
        {
            part: {
                "type": "object",
                "additionalProperties": {"type": "integer"},
                "description": what,
            }
            for part, what in (
                ("app", "rejected inputs, commands, watchdog, deadline misses, callback errors"),
                ("sensing", "filter verdicts for mocap and IMU, IMU gaps, pending poses"),
                ("gains", "policy steps and constant-gain fallbacks by reason"),
                ("link", "published states, departures"),
                ("table", "neighbour states accepted and rejected by reason"),
            )
        },
    ),
    "/truth": _schema(
        "flightapp.Truth",
        "Ground truth of the mock autopilot, ENU world frame.",
        {
            "pos": _vec(3, "position, m"),
            "vel": _vec(3, "velocity, m/s"),
            "rho": _vec(3, "attitude, Euler ZYX rad"),
        },
    ),
}

# --- encoding -------------------------------------------------------------------------------


def _default(obj: object) -> object:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"cannot encode {type(obj).__name__}")


def json_ready(obj: object) -> object:
    """``obj`` as strict JSON can carry it: NaN / inf as None, numpy values as Python ones."""
    return _sanitize(obj, [0])


def _sanitize(obj: object, seen: list[int]) -> object:
    """The slow path: a JSON-ready copy with non-finite floats as None (counted in ``seen``)
    and numpy values and non-string keys converted."""
    if isinstance(obj, np.ndarray | np.generic):
        obj = obj.tolist()
    if isinstance(obj, float):
        if math.isfinite(obj):
            return obj
        seen[0] += 1
        return None
    if isinstance(obj, dict):
        return {_key(k): _sanitize(v, seen) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_sanitize(v, seen) for v in obj]
    return obj


def _key(key: object) -> object:
    if isinstance(key, np.generic):
        key = key.item()
    return key if isinstance(key, str | int | float | bool) or key is None else str(key)


# --- MCAP out -------------------------------------------------------------------------------

_MAGIC = b"\x89MCAP0\r\n"
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")  # opcode, record length, channel, sequence, 2 times
_MESSAGE_FIELDS = 22  # the bytes of a message record's fields before its data


def _taken(records: RecordBuilder) -> bytes:
    """What ``records`` holds, emptying it."""
    data: bytes = records.end()  # type: ignore[no-untyped-call]
    return data


class _McapOut:
    """The MCAP writing a flight log needs: chunked, LZ4, with message indexes, chunk
    indexes, statistics and summary offsets, as ``mcap.writer.Writer`` writes them (and with
    its CRCs), for any MCAP reader.

    Written here because ``Writer.add_message`` builds a record object and makes some twenty
    Python calls per message, as much as encoding the record's JSON; here a message is one
    ``struct.pack`` into the chunk in progress and one index entry (the log writes some
    1 300 a second). The rarer records (header, schemas, channels, metadata, chunks, indexes
    and the summary) are written with mcap's own record classes. Schemas and channels go
    into the data section ahead of the first chunk, which MCAP allows.
    """

    def __init__(self, stream: IO[bytes], chunk_size: int) -> None:
        self._out = stream
        self._chunk_size = chunk_size
        self._records = RecordBuilder()
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._chunk_indexes: list[ChunkIndex] = []
        self._chunk = bytearray()  # the uncompressed records of the chunk in progress
        self._index: dict[int, list[tuple[int, int]]] = {}  # channel -> (log time, offset)
        self._counts: collections.Counter[int] = collections.Counter()  # messages by channel
        self._start_ns: int | None = None
        self._end_ns = 0
        self._pack = _MESSAGE_HEAD.pack

    def _put(self, record: Schema | Channel | Header | Metadata | DataEnd | Footer) -> int:
        """Write one record straight to the file; its offset."""
        offset = self._out.tell()
        record.write(self._records)
        self._out.write(_taken(self._records))
        return offset

    def start(self, library: str) -> None:
        self._out.write(_MAGIC)
        self._put(Header(profile="", library=library))

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema = Schema(id=len(self._schemas) + 1, data=data, encoding=encoding, name=name)
        self._schemas.append(schema)
        self._put(schema)
        return schema.id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int) -> int:
        channel = Channel(
            id=len(self._channels) + 1,
            topic=topic,
            metadata={},
            message_encoding=message_encoding,
            schema_id=schema_id,
        )
        self._channels.append(channel)
        self._put(channel)
        return channel.id

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        offset = self._put(Metadata(name=name, metadata=data))
        length = self._out.tell() - offset
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=length, name=name))

    def add_message(
        self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int
    ) -> None:
        chunk = self._chunk
        entries = self._index.get(channel_id)
        if entries is None:
            entries = self._index[channel_id] = []
        entries.append((log_time, len(chunk)))
        chunk += self._pack(
            0x05, _MESSAGE_FIELDS + len(data), channel_id, sequence, log_time, publish_time
        )
        chunk += data
        if len(chunk) > self._chunk_size:
            self._finish_chunk()

    def _finish_chunk(self) -> None:
        """Compress the chunk in progress and write it, then its message indexes."""
        if not self._index:
            return
        data, index = bytes(self._chunk), self._index
        self._chunk, self._index = bytearray(), {}
        times = [t for entries in index.values() for t, _ in entries]
        start_ns, end_ns = min(times), max(times)
        self._start_ns = start_ns if self._start_ns is None else min(self._start_ns, start_ns)
        self._end_ns = max(self._end_ns, end_ns)
        compressed = lz4.frame.compress(data)
        chunk = Chunk(
            compression="lz4",
            data=compressed,
            message_start_time=start_ns,
            message_end_time=end_ns,
            uncompressed_crc=zlib.crc32(data),
            uncompressed_size=len(data),
        )
        chunk_offset = self._out.tell()
        chunk.write(self._records)
        chunk_length = self._records.count
        self._out.write(_taken(self._records))
        index_offset = self._out.tell()
        offsets: dict[int, int] = {}
        for channel_id, entries in index.items():
            offsets[channel_id] = index_offset + self._records.count
            MessageIndex(channel_id=channel_id, records=entries).write(self._records)
            self._counts[channel_id] += len(entries)
        index_length = self._records.count
        self._out.write(_taken(self._records))
        self._chunk_indexes.append(
            ChunkIndex(
                message_start_time=start_ns,
                message_end_time=end_ns,
                chunk_start_offset=chunk_offset,
                chunk_length=chunk_length,
                message_index_offsets=offsets,
                message_index_length=index_length,
                compression="lz4",
                compressed_size=len(compressed),
                uncompressed_size=len(data),
            )
        )

    def flush(self) -> None:
        """Write the chunk in progress (if it has messages) and flush the file."""
        self._finish_chunk()
        self._out.flush()

    def finish(self) -> None:
        """The last chunk, the data section's end, the summary and the footer."""
        self._finish_chunk()
        self._put(DataEnd(data_section_crc=0))
        summary_start = self._out.tell()
        summary = RecordBuilder()
        groups: list[SummaryOffset] = []
        statistics = Statistics(
            message_count=sum(self._counts.values()),
            schema_count=len(self._schemas),
            channel_count=len(self._channels),
            attachment_count=0,
            metadata_count=len(self._metadata_indexes),
            chunk_count=len(self._chunk_indexes),
            message_start_time=self._start_ns or 0,
            message_end_time=self._end_ns,
            channel_message_counts=dict(self._counts),
        )
        for opcode, records in (
            (Opcode.SCHEMA, self._schemas),
            (Opcode.CHANNEL, self._channels),
            (Opcode.STATISTICS, [statistics]),
            (Opcode.CHUNK_INDEX, self._chunk_indexes),
            (Opcode.ATTACHMENT_INDEX, []),
            (Opcode.METADATA_INDEX, self._metadata_indexes),
        ):
            group_start = summary.count
            for record in records:
                record.write(summary)
            groups.append(
                SummaryOffset(
                    group_opcode=opcode,
                    group_start=summary_start + group_start,
                    group_length=summary.count - group_start,
                )
            )
        offsets_start = summary_start + summary.count
        for group in groups:
            group.write(summary)
        data = _taken(summary)
        footer_head = struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, offsets_start)
        crc = zlib.crc32(footer_head, zlib.crc32(data))
        self._out.write(data)
        self._put(
            Footer(summary_start=summary_start, summary_offset_start=offsets_start, summary_crc=crc)
        )
        self._out.write(_MAGIC)


# --- writer ---------------------------------------------------------------------------------


class _Topic:
    __slots__ = ("channel_id", "sequence")

    def __init__(self, channel_id: int) -> None:
        self.channel_id = channel_id
        self.sequence = 0


class FlightLog:
    """Writer of one flight's MCAP file; see the module docstring for the encoding rules.

    Opens (creating parent folders) and writes the header and the ``flight`` metadata record
    at once, so even a process killed right after this leaves a readable file; raises
    ``OSError`` if the file cannot be created. Not thread-safe: call it from one thread (the
    flight app's event loop).
    """

    def __init__(
        self,
        path: Path,
        metadata: dict[str, str],
        *,
        flush_interval_s: float = 1.0,
        chunk_size: int = 1 << 20,
    ) -> None:
        self.path = Path(path)
        self.counters: collections.Counter[str] = collections.Counter()
        self._flush_interval_s = flush_interval_s
        # What json.JSONEncoder(default=_default, allow_nan=False, separators=(",", ":"),
        # ensure_ascii=False).encode builds on every call, built once: the same C encoder
        # and the same bytes, without its per-record set-up (half of a small record's cost).
        # No circular-reference bookkeeping (markers None): a cyclic record ends in a
        # RecursionError, which the slow path drops as unencodable.
        self._encoder = make_encoder(
            None, _default, encode_basestring, None, ":", ",", False, False, False
        )
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: IO[bytes] = self.path.open("wb")
        try:
            self._writer: _McapOut | None = self._start(metadata, chunk_size)
        except BaseException:
            self._file.close()
            raise
        self._flushed_t_s: float | None = None

    def _start(self, metadata: dict[str, str], chunk_size: int) -> _McapOut:
        writer = _McapOut(self._file, chunk_size)
        writer.start(library=LIBRARY)
        writer.add_metadata(METADATA_NAME, {str(k): str(v) for k, v in metadata.items()})
        self._topics: dict[str, _Topic] = {}
        for topic, schema in TOPICS.items():
            data = json.dumps(schema).encode()
            schema_id = writer.register_schema(schema["title"], "jsonschema", data)
            self._topics[topic] = _Topic(writer.register_channel(topic, "json", schema_id))
        self._file.flush()
        return writer

    def __enter__(self) -> FlightLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        return self._writer is None

    def write(self, topic: str, t_s: float, record: dict[str, Any]) -> None:
        """Append ``record`` on ``topic`` at wall time ``t_s`` (s); never raises."""
        try:
            self._write(topic, t_s, record)
        except Exception as exc:  # the control loop must not die for its log
            self._drop("io_error" if isinstance(exc, OSError) else "error", exc)

    def _write(self, topic: str, t_s: float, record: dict[str, Any]) -> None:
        writer = self._writer
        if writer is None:
            self._drop("closed", topic)
            return
        channel = self._topics.get(topic)
        if channel is None:
            self._drop("unknown_topic", topic)
            return
        if not 0.0 <= t_s < _MAX_T_S:
            self._drop("bad_time", f"{topic} at t={t_s!r}")
            return
        if not isinstance(record, dict):
            self._drop("not_a_dict", f"{topic}: {type(record).__name__}")
            return
        if "t" in record:
            self._drop("reserved_key", f"{topic}: field 't' is the record time")
            return
        data = self._encode(topic, record)
        if data is None:
            return
        t_ns = int(t_s * 1e9)
        writer.add_message(channel.channel_id, t_ns, data, t_ns, channel.sequence)
        channel.sequence = (channel.sequence + 1) & 0xFFFFFFFF  # MCAP's uint32
        self.counters["written"] += 1
        last = self._flushed_t_s
        if last is None or abs(t_s - last) >= self._flush_interval_s:
            if last is not None:
                writer.flush()
            self._flushed_t_s = t_s

    def _encode(self, topic: str, record: dict[str, Any]) -> bytes | None:
        encoder = self._encoder
        try:
            return "".join(encoder(record, 0)).encode()
        except (TypeError, ValueError, RecursionError):
            pass
        seen = [0]
        try:
            data = "".join(encoder(_sanitize(record, seen), 0)).encode()
        except (TypeError, ValueError, RecursionError) as exc:
            self._drop("unencodable", f"{topic}: {exc}")
            return None
        if seen[0]:
            self.counters["nonfinite_as_null"] += 1
        return data

    def _drop(self, reason: str, what: object) -> None:
        key = f"dropped_{reason}"
        if not self.counters[key]:
            log.warning("%s: dropped a record (%s): %s", self.path, reason, what)
        self.counters[key] += 1

    def flush(self) -> None:
        """Write the chunk in progress and flush the file (the loop does it every
        ``flush_interval_s`` on its own); never raises."""
        if self._writer is None:
            return
        try:
            self._writer.flush()
        except OSError as exc:
            self._drop("io_error", exc)

    def close(self) -> None:
        """Write the summary and footer and close the file; idempotent, never raises (a
        failure is logged as an error and counted in ``counters["close_failed"]``)."""
        writer, self._writer = self._writer, None
        if writer is None:
            return
        try:
            writer.finish()
        except Exception as exc:
            self.counters["close_failed"] += 1
            log.error("%s: could not finish the log: %s", self.path, exc)
        finally:
            try:
                self._file.close()
            except OSError as exc:
                self.counters["close_failed"] += 1
                log.error("%s: could not close the log: %s", self.path, exc)


# --- reader ---------------------------------------------------------------------------------


class FlightLogError(Exception):
    """A flight log is missing or is not a readable MCAP file; the message is one line."""


@dataclass(frozen=True)
class Flight:
    """A flight log as read back: ``topics`` maps every channel that was read to its records
    in file (write) order, each record ``{"t": wall s, **fields}``; ``counts`` holds the
    number of records of every channel of the file, read or not; ``complete`` is False for
    a file that was not closed (read as far as it got)."""

    path: Path
    metadata: dict[str, str]
    topics: dict[str, list[dict[str, Any]]]
    complete: bool = field(default=True)
    counts: dict[str, int] = field(default_factory=dict)


def read_flight(path: Path, topics: Collection[str] | None = None) -> Flight:
    """Read a flight log: every channel, or only those named in ``topics`` (the others are
    counted, not decoded: a flight's 200 Hz ``/imu`` and ``/mocap`` are two thirds of its
    records, and the report reads neither). Raises :class:`FlightLogError` if the file is
    missing or corrupt."""
    path = Path(path)
    try:
        size = path.stat().st_size
        fh = path.open("rb")
    except OSError as exc:
        raise FlightLogError(f"{path}: cannot open ({exc.strerror})") from None
    if size == 0:
        fh.close()
        raise FlightLogError(f"{path}: empty file, not an MCAP flight log")
    with fh:
        return _read(path, fh, size, None if topics is None else frozenset(topics))


def _read(path: Path, fh: IO[bytes], size: int, wanted: frozenset[str] | None) -> Flight:
    metadata: dict[str, str] = {}
    channels: dict[int, str] = {}
    topics: dict[str, list[dict[str, Any]]] = {}
    counts: dict[str, int] = {}
    reader = StreamReader(fh, validate_crcs=True, record_size_limit=size)
    complete = True
    try:
        for record in reader.records:
            if isinstance(record, Message):
                topic = channels.get(record.channel_id)
                if topic is None:
                    raise FlightLogError(f"{path}: message on unknown channel {record.channel_id}")
                counts[topic] += 1
                records = topics.get(topic)
                if records is not None:  # a channel that was asked for
                    records.append(_decode(path, record))
            elif isinstance(record, Channel):
                channels[record.id] = record.topic
                counts.setdefault(record.topic, 0)
                if wanted is None or record.topic in wanted:
                    topics.setdefault(record.topic, [])
            elif isinstance(record, Metadata) and record.name == METADATA_NAME:
                metadata = dict(record.metadata)
    except InvalidMagic:
        raise FlightLogError(f"{path}: not an MCAP file (bad magic)") from None
    except FlightLogError:
        raise
    except Exception as exc:  # whatever the parser met: a cut tail, or corruption
        # A file cut short (writer killed) fails in its last record: the reader has hit the
        # end of the file, or the record claims more bytes than the file has.
        if not (isinstance(exc, RecordLengthLimitExceeded) or fh.tell() >= size):
            raise FlightLogError(
                f"{path}: corrupt at byte {fh.tell()}: {_one_line(exc) or type(exc).__name__}"
            ) from None
        complete = False
    if not channels and not metadata:
        raise FlightLogError(f"{path}: not an MCAP flight log (no metadata, no channels)")
    return Flight(path, metadata, topics, complete, counts)


def _decode(path: Path, message: Message) -> dict[str, Any]:
    try:
        fields = json.loads(message.data)
    except ValueError as exc:
        raise FlightLogError(f"{path}: message that is not JSON ({exc})") from None
    if not isinstance(fields, dict):
        raise FlightLogError(f"{path}: message that is not a JSON object")
    return {"t": message.log_time / 1e9, **fields}


def _one_line(exc: BaseException) -> str:
    return str(exc).replace("\r", " ").replace("\n", " ")
