"""The flight log: every topic round-trips through a real MCAP file, bad records are counted
and never raised, the file is valid MCAP for other readers (Foxglove), and a writer killed
mid-flight leaves a file that reads back as far as its last flush."""

from __future__ import annotations

import json
import math
import os
import signal
import struct
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader

from flightapp.flightlog import TOPICS, FlightLog, FlightLogError, _default, read_flight

ROOT = Path(__file__).resolve().parents[1]
T0_S = 1_700_000_000.0
META = {"drone_id": "3", "scenario": "p1"}


def samples() -> dict[str, tuple[dict[str, Any], dict[str, Any]]]:
    """Per topic: (record as the app passes it, with numpy values; what reads back)."""
    v = np.array([0.5, -1.25, 2.0])
    lv = [0.5, -1.25, 2.0]
    return {
        "/config": (
            {"drone_id": np.int64(3), "argv": "flightapp --drone 3", "graph": "edges: []\n",
             "scenario": "name: p1\n", "geofence": "z_max_m: 3\n",
             "policy": {"path": "deploy/policies/position", "sha256": "ab" * 32, "version": 2},
             "gains": {"path": None}},
            {"drone_id": 3, "argv": "flightapp --drone 3", "graph": "edges: []\n",
             "scenario": "name: p1\n", "geofence": "z_max_m: 3\n",
             "policy": {"path": "deploy/policies/position", "sha256": "ab" * 32, "version": 2},
             "gains": {"path": None}},
        ),
        "/lifecycle": ({"phase": "formation", "detail": "t0 reached"},
                       {"phase": "formation", "detail": "t0 reached"}),
        "/affinity": ({"loop_cpu": 3, "other_cpus": (0, 1, 2), "threads_moved": 9,
                       "phase": "connect"},
                      {"loop_cpu": 3, "other_cpus": [0, 1, 2], "threads_moved": 9,
                       "phase": "connect"}),
        "/estimate": (
            {"pos": v, "vel": -v, "accel_bias": np.zeros(3), "yaw": np.float64(0.25),
             "pos_sigma": np.float32(0.5), "ok": np.bool_(True)},
            {"pos": lv, "vel": [-x for x in lv], "accel_bias": [0.0, 0.0, 0.0], "yaw": 0.25,
             "pos_sigma": 0.5, "ok": True},
        ),
        "/mocap": (  # a period's poses, a list entry each, as the app hands them over
            {"t_capture": [T0_S - 0.012, T0_S - 0.007], "t_arrival": [T0_S - 0.006, T0_S],
             "pos": [v, lv], "quat_wxyz": [np.array([1.0, 0, 0, 0]), [1.0, 0.0, 0.0, 0.0]],
             "verdict": ["applied", "pending"]},
            {"t_capture": [T0_S - 0.012, T0_S - 0.007], "t_arrival": [T0_S - 0.006, T0_S],
             "pos": [lv, lv], "quat_wxyz": [[1.0, 0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]],
             "verdict": ["applied", "pending"]},
        ),
        "/imu": ({"stamp": [12.005, 12.01], "accel_frd": [v, (0.5, -1.25, 2.0)],
                  "gyro_frd": [v.astype(np.float32), lv]},
                 {"stamp": [12.005, 12.01], "accel_frd": [lv, lv], "gyro_frd": [lv, lv]}),
        "/setpoint": (
            {"t_mission": 1.5, "action": "fly", "u": v, "rho_d": v / 10, "thrust_n": 14.5,
             "thrust_frac": np.float64(0.5), "target": (1.0, 2.0, 1.5)},
            {"t_mission": 1.5, "action": "fly", "u": lv, "rho_d": [x / 10 for x in lv],
             "thrust_n": 14.5, "thrust_frac": 0.5, "target": [1.0, 2.0, 1.5]},
        ),
        "/control": (
            {"t_mission": 1.5, "e": v, "e_dot": v, "z3": v, "gains": np.arange(9.0),
             "gain_fallback": None},
            {"t_mission": 1.5, "e": lv, "e_dot": lv, "z3": lv,
             "gains": [float(k) for k in range(9)], "gain_fallback": None},
        ),
        "/neighbours": ({"ages": {"1": 0.01, "2": np.float64(0.02)}, "missing": [np.int64(4)],
                         "holds": [1]},
                        {"ages": {"1": 0.01, "2": 0.02}, "missing": [4], "holds": [1]}),
        "/safety": ({"kind": "geofence", "detail": "z 3.1 m", "action": "brake"},
                    {"kind": "geofence", "detail": "z 3.1 m", "action": "brake"}),
        "/timing": (
            {"period_s": 0.01, "compute_s": 0.0012, "cpu_s": 0.0004, "compute_wall_s": 0.0013,
             "wall_s": 1.7e9, "late_s": 0.0, "deadline_miss": False},
            {"period_s": 0.01, "compute_s": 0.0012, "cpu_s": 0.0004, "compute_wall_s": 0.0013,
             "wall_s": 1.7e9, "late_s": 0.0, "deadline_miss": False},
        ),
        "/counters": ({"app": {"deadline_miss": 2}, "sensing": {"mocap_applied": 900},
                       "gains": {"policy": 400}, "link": {"published": 400},
                       "table": {"accepted": 1200}},
                      {"app": {"deadline_miss": 2}, "sensing": {"mocap_applied": 900},
                       "gains": {"policy": 400}, "link": {"published": 400},
                       "table": {"accepted": 1200}}),
        "/truth": ({"pos": v, "vel": v, "rho": np.zeros(3)},
                   {"pos": lv, "vel": lv, "rho": [0.0, 0.0, 0.0]}),
    }  # fmt: skip


def write_samples(path: Path) -> FlightLog:
    with FlightLog(path, META) as flog:
        for k, (topic, (record, _)) in enumerate(samples().items()):
            flog.write(topic, T0_S + 0.01 * k, record)
    return flog


def test_samples_cover_every_topic_and_field() -> None:
    s = samples()
    assert set(s) == set(TOPICS)
    for topic, (record, expected) in s.items():
        assert set(record) == set(TOPICS[topic]["properties"]) == set(expected), topic
        assert TOPICS[topic]["required"] == list(TOPICS[topic]["properties"]), topic


def test_every_topic_round_trips(tmp_path: Path) -> None:
    flog = write_samples(tmp_path / "logs" / "drone3.mcap")
    assert flog.counters == {"written": len(TOPICS)}
    flight = read_flight(tmp_path / "logs" / "drone3.mcap")
    assert flight.complete
    assert flight.metadata == META
    assert set(flight.topics) == set(TOPICS)
    for k, (topic, (_, expected)) in enumerate(samples().items()):
        (got,) = flight.topics[topic]
        assert got.pop("t") == pytest.approx(T0_S + 0.01 * k, abs=1e-6)
        assert got == expected, topic


def test_named_topics_are_read_and_every_topic_counted(tmp_path: Path) -> None:
    path = tmp_path / "a.mcap"
    with FlightLog(path, {}) as flog:
        for i in range(3):
            flog.write("/imu", T0_S + i, {"accel_frd": [0, 0, -9.8], "gyro_frd": [0, 0, 0],
                                          "stamp": float(i)})  # fmt: skip
        flog.write("/lifecycle", T0_S + 3, {"phase": "done", "detail": ""})
    every = read_flight(path)
    some = read_flight(path, ("/lifecycle", "/safety"))
    assert set(some.topics) == {"/lifecycle", "/safety"}
    assert some.topics["/lifecycle"] == every.topics["/lifecycle"]
    assert some.topics["/safety"] == []
    written = {"/imu": 3, "/lifecycle": 1}
    assert some.counts == every.counts == {t: written.get(t, 0) for t in TOPICS}


def test_records_keep_write_order_and_time(tmp_path: Path) -> None:
    path = tmp_path / "a.mcap"
    times = [T0_S + 2.0, T0_S + 1.0, T0_S + 3.5]  # a wall clock may step back
    with FlightLog(path, {}) as flog:
        for i, t in enumerate(times):
            flog.write("/lifecycle", t, {"phase": f"p{i}", "detail": ""})
    got = read_flight(path).topics["/lifecycle"]
    assert [r["phase"] for r in got] == ["p0", "p1", "p2"]
    assert [r["t"] for r in got] == pytest.approx(times, abs=1e-6)


def test_non_finite_floats_are_written_as_null(tmp_path: Path) -> None:
    path = tmp_path / "a.mcap"
    with FlightLog(path, {}) as flog:
        flog.write("/estimate", T0_S, {
            "pos": np.array([np.nan, 1.0, np.inf]), "vel": [0.0, -np.inf, 0.0],
            "accel_bias": np.zeros(3), "yaw": np.float64("nan"), "pos_sigma": 0.1, "ok": False,
        })  # fmt: skip
    assert flog.counters == {"written": 1, "nonfinite_as_null": 1}
    (rec,) = read_flight(path).topics["/estimate"]
    assert rec["pos"] == [None, 1.0, None]
    assert rec["vel"] == [0.0, None, 0.0]
    assert rec["yaw"] is None
    assert json.loads(json.dumps(rec, allow_nan=False)) == rec  # strict JSON for Foxglove


class _Opaque:
    pass


def test_bad_writes_are_counted_never_raised(tmp_path: Path, caplog: Any) -> None:
    path = tmp_path / "a.mcap"
    cyclic: dict[str, Any] = {}
    cyclic["self"] = cyclic
    with FlightLog(path, {}) as flog:
        flog.write("/no_such_topic", T0_S, {"x": 1})
        flog.write("/no_such_topic", T0_S, {"x": 2})
        flog.write("/imu", math.nan, {"accel_frd": [0, 0, 0]})
        flog.write("/imu", -1.0, {"accel_frd": [0, 0, 0]})
        flog.write("/imu", T0_S, [1, 2, 3])  # type: ignore[arg-type]
        flog.write("/imu", T0_S, {"t": 1.0})
        flog.write("/imu", T0_S, {"accel_frd": _Opaque()})
        flog.write("/imu", T0_S, {"gyro_frd": cyclic})
        flog.write("/imu", "now", {})  # type: ignore[arg-type]
        flog.write("/imu", T0_S + 1, {"accel_frd": [1.0, 2.0, 3.0], "gyro_frd": [0, 0, 0]})
    assert flog.counters == {
        "dropped_unknown_topic": 2,
        "dropped_bad_time": 2,
        "dropped_not_a_dict": 1,
        "dropped_reserved_key": 1,
        "dropped_unencodable": 2,
        "dropped_error": 1,
        "written": 1,
    }
    # one warning per reason, not per record
    assert sum("unknown_topic" in r.getMessage() for r in caplog.records) == 1
    (rec,) = read_flight(path).topics["/imu"]
    assert rec["accel_frd"] == [1.0, 2.0, 3.0]


def test_close_is_idempotent_and_later_writes_are_counted(tmp_path: Path) -> None:
    path = tmp_path / "a.mcap"
    flog = FlightLog(path, {})
    flog.write("/safety", T0_S, {"kind": "k", "detail": "", "action": "hold"})
    flog.close()
    size = path.stat().st_size
    flog.close()
    assert flog.closed
    flog.write("/safety", T0_S, {"kind": "k", "detail": "", "action": "hold"})
    flog.flush()
    assert flog.counters["dropped_closed"] == 1
    assert path.stat().st_size == size
    assert len(read_flight(path).topics["/safety"]) == 1


def test_context_manager_closes_on_error(tmp_path: Path) -> None:
    path = tmp_path / "a.mcap"
    with pytest.raises(RuntimeError), FlightLog(path, {"k": "v"}) as flog:
        flog.write("/lifecycle", T0_S, {"phase": "abort", "detail": "boom"})
        raise RuntimeError("boom")
    assert flog.closed
    flight = read_flight(path)
    assert flight.complete
    assert flight.topics["/lifecycle"][0]["phase"] == "abort"


def test_file_is_valid_mcap_for_other_readers(tmp_path: Path) -> None:
    path = tmp_path / "a.mcap"
    write_samples(path)
    with path.open("rb") as fh:
        reader = make_reader(fh, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None
        schemas = {s.id: s for s in summary.schemas.values()}
        channels = {c.topic: c for c in summary.channels.values()}
        assert set(channels) == set(TOPICS)
        for topic, channel in channels.items():
            assert channel.message_encoding == "json"
            schema = schemas[channel.schema_id]
            assert schema.encoding == "jsonschema"
            assert json.loads(schema.data) == TOPICS[topic]
        assert summary.statistics is not None
        assert summary.statistics.message_count == len(TOPICS)
        assert summary.chunk_indexes and all(c.compression == "lz4" for c in summary.chunk_indexes)
        messages = list(reader.iter_messages())
        assert [c.topic for _, c, _ in messages] == list(TOPICS)
        assert messages[0][2].log_time == int(T0_S * 1e9)
        assert messages[0][2].publish_time == messages[0][2].log_time
        (meta,) = list(reader.iter_metadata())
        assert meta.name == "flight"
        assert meta.metadata == META


KILLED_WRITER = textwrap.dedent("""
    import os, signal, sys
    import numpy as np
    from pathlib import Path
    from flightapp.flightlog import FlightLog
    flog = FlightLog(Path(sys.argv[1]), {"drone_id": "1"})
    for k in range(30):
        flog.write("/control", 1000.0 + 0.125 * k, {
            "t_mission": 0.125 * k, "e": np.full(3, float(k)), "e_dot": np.zeros(3),
            "z3": np.zeros(3), "gains": np.ones(9), "gain_fallback": None})
    os.kill(os.getpid(), signal.SIGKILL)
""")


def test_killed_writer_leaves_a_readable_file(tmp_path: Path) -> None:
    path = tmp_path / "drone1.mcap"
    proc = subprocess.run(
        [sys.executable, "-c", KILLED_WRITER, str(path)], cwd=ROOT, timeout=60, check=False
    )
    assert proc.returncode == -signal.SIGKILL
    flight = read_flight(path)
    assert not flight.complete
    assert flight.metadata == {"drone_id": "1"}
    # flushed once per second of record time: at k = 8, 16, 24 (each flush holds its record)
    got = flight.topics["/control"]
    assert [r["e"][0] for r in got] == [float(k) for k in range(25)]


def test_truncated_file_reads_as_far_as_it_got(tmp_path: Path) -> None:
    path = tmp_path / "a.mcap"
    with FlightLog(path, {"drone_id": "1"}, flush_interval_s=0.1) as flog:
        for k in range(200):
            rec = {"period_s": 0.01 * k, "compute_s": 0.0, "late_s": 0.0, "deadline_miss": False}
            flog.write("/timing", T0_S + 0.01 * k, rec)
    data = path.read_bytes()
    counts = []
    for cut in range(100, len(data), 97):
        cut_path = tmp_path / "cut.mcap"
        cut_path.write_bytes(data[:cut])
        flight = read_flight(cut_path)  # never raises for a cut tail
        assert not flight.complete
        assert flight.metadata == {"drone_id": "1"}
        got = [r["period_s"] for r in flight.topics.get("/timing", [])]
        assert got == pytest.approx([0.01 * k for k in range(len(got))])
        counts.append(len(got))
    assert counts == sorted(counts)
    # nothing before the first chunk; everything once the cut is in the summary section
    assert counts[0] == 0 and counts[-1] == 200 and len(set(counts)) > 10


def test_missing_empty_and_corrupt_files_raise_one_line(tmp_path: Path) -> None:
    good = tmp_path / "good.mcap"
    with FlightLog(good, {}, flush_interval_s=0.1) as flog:
        for k in range(100):
            flog.write("/imu", T0_S + 0.01 * k, {"accel_frd": [k, 0, 0], "gyro_frd": [0, 0, 0]})
    with good.open("rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None and len(summary.chunk_indexes) > 3
    first = summary.chunk_indexes[0]
    flipped = bytearray(good.read_bytes())
    flipped[first.chunk_start_offset + first.chunk_length - 8] ^= 0xFF
    cases = {
        "missing": tmp_path / "missing.mcap",
        "empty": tmp_path / "empty.mcap",
        "garbage": tmp_path / "garbage.mcap",
        "flipped": tmp_path / "flipped.mcap",
    }
    cases["empty"].write_bytes(b"")
    cases["garbage"].write_bytes(b"not an mcap file at all" * 10)
    cases["flipped"].write_bytes(bytes(flipped))
    for name, path in cases.items():
        with pytest.raises(FlightLogError) as err:
            read_flight(path)
        message = str(err.value)
        assert str(path) in message and "\n" not in message, (name, message)


def test_periodic_flush_puts_records_on_disk(tmp_path: Path) -> None:
    path = tmp_path / "a.mcap"
    flog = FlightLog(path, {})
    try:
        for k in range(150):  # 1.5 s of record time: one flush at 1.0 s
            flog.write("/imu", T0_S + 0.01 * k, {"accel_frd": [k, 0, 0], "gyro_frd": [0, 0, 0]})
        on_disk = read_flight(path)
        assert len(on_disk.topics["/imu"]) in (100, 101)  # 1.0 s may round either way
        flog.flush()
        assert len(read_flight(path).topics["/imu"]) == 150
    finally:
        flog.close()
    assert os.path.getsize(path) > 0


def test_the_reused_encoder_writes_what_json_would(tmp_path: Path) -> None:
    """The writer's C encoder, built once, gives the bytes of ``json.JSONEncoder`` with the
    same settings (and the same numpy conversions) on seeded random records."""
    reference = json.JSONEncoder(
        default=_default, allow_nan=False, separators=(",", ":"), ensure_ascii=False
    )
    rng = np.random.default_rng(41)
    with FlightLog(tmp_path / "a.mcap", {}) as flog:
        for _ in range(500):
            v = rng.normal(size=3) * 10.0 ** rng.integers(-30, 30)
            record = {
                "vec": v, "list": v.tolist(), "tuple": tuple(v.tolist()),
                "scalar": np.float64(v[0]), "int": np.int64(rng.integers(-5, 5)),
                "text": "é☃\"\\\n\t", "nested": {"2": float(v[1]), "3": None, "ok": True},
                "ids": [1, 2, 3], "f32": np.float32(v[2]),
            }  # fmt: skip
            assert flog._encode("/imu", record) == reference.encode(record).encode()


def test_the_lean_mcap_writer_writes_what_mcaps_writer_would(tmp_path: Path) -> None:
    """The log's own MCAP writing (a message is one ``struct.pack``) against
    ``mcap.writer.Writer`` on the same seeded messages, many chunks and flushes: the same
    messages, statistics, chunk time ranges and metadata for mcap's indexed reader, CRCs
    valid, and every message index entry pointing at its message in its chunk."""
    import lz4.frame
    from mcap.records import Chunk, MessageIndex
    from mcap.stream_reader import StreamReader
    from mcap.writer import CompressionType, Writer

    from flightapp.flightlog import _McapOut

    rng = np.random.default_rng(43)
    ours, theirs = tmp_path / "ours.mcap", tmp_path / "theirs.mcap"
    with ours.open("wb") as fa, theirs.open("wb") as fb:
        a = _McapOut(fa, chunk_size=3000)
        b = Writer(fb, chunk_size=3000, compression=CompressionType.LZ4)
        a.start(library="test")
        b.start(profile="", library="test")
        for w in (a, b):
            w.add_metadata("flight", {"drone_id": "3"})
            for k in range(3):
                sid = w.register_schema(f"s{k}", "jsonschema", b"{}")
                w.register_channel(f"/t{k}", "json", sid)
        t_ns = 1_700_000_000 * 10**9
        for seq in range(2000):
            t_ns += int(rng.integers(1, 10_000_000))
            channel = int(rng.integers(1, 4))
            data = json.dumps({"x": rng.normal(size=int(rng.integers(1, 20))).tolist()}).encode()
            a.add_message(channel, t_ns, data, t_ns, seq)
            b.add_message(channel, t_ns, data, t_ns, seq)
            if seq % 301 == 0:
                a.flush()
                b.flush()  # type: ignore[no-untyped-call]
        a.finish()
        b.finish()  # type: ignore[no-untyped-call]
    summaries, messages = [], []
    for path in (ours, theirs):
        with path.open("rb") as fh:
            reader = make_reader(fh, validate_crcs=True)
            summary = reader.get_summary()
            assert summary is not None and summary.statistics is not None
            summaries.append(summary)
            messages.append([(c.topic, m.log_time, m.publish_time, m.sequence, m.data)
                             for _, c, m in reader.iter_messages()])  # fmt: skip
            assert [m.metadata for m in reader.iter_metadata()] == [{"drone_id": "3"}]
    assert messages[0] == messages[1] and len(messages[0]) == 2000
    sa, sb = summaries[0].statistics, summaries[1].statistics
    assert (sa.message_count, sa.chunk_count, sa.channel_message_counts,
            sa.message_start_time, sa.message_end_time, sa.metadata_count) == (
            sb.message_count, sb.chunk_count, sb.channel_message_counts,
            sb.message_start_time, sb.message_end_time, sb.metadata_count)  # fmt: skip
    assert sa.chunk_count > 10
    ranges = [[(c.message_start_time, c.message_end_time) for c in s.chunk_indexes]
              for s in summaries]  # fmt: skip
    assert ranges[0] == ranges[1]
    with ours.open("rb") as fh:  # the message indexes, record by record
        chunk: bytes | None = None
        checked = 0
        for record in StreamReader(fh, emit_chunks=True, validate_crcs=True).records:
            if isinstance(record, Chunk):
                chunk = lz4.frame.decompress(record.data)
            elif isinstance(record, MessageIndex):
                assert chunk is not None
                for log_time, offset in record.records:
                    assert chunk[offset] == 0x05  # a message record
                    channel, _, t = struct.unpack_from("<HIQ", chunk, offset + 9)
                    assert (channel, t) == (record.channel_id, log_time)
                    checked += 1
    assert checked == 2000
