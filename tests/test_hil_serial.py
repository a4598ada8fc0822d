"""The world as PX4's simulator for a flight controller in HITL over its serial link
(``mock-px4 --hil-serial``), checked against a stand-in written from PX4's documented HITL
behaviour (``tests/px4_hitl_standin.py``) on a pseudo-terminal pair standing in for the
board's USB port.

Fast tier: the device spec, the options, a device that cannot be opened, raw mode, and the
link's handling of frames fed to it directly (motors, refusals, the router both ways, a
seeded fuzz, the queue bound, the bounded wait on a stepped clock). Slow tier (real
processes, real time): one flight of the world against the stand-in, read for the heartbeat
gate, the pacing, the group bits, no ground truth, and the router to and from two UDP
peers (pymavlink sockets standing in for QGroundControl and the flight app); a board that
never answers; a board that goes away.

The pacing check reads the stand-in's arrival stamps against the world's ``time_usec``: the
world must keep to its own clock (``time_usec`` steps by 4000 µs, a late wake-up skipping
whole steps, never a burst), and never run ahead of the wall clock. The tolerance is on
the stand-in's side, not the world's speed: it takes, in a window of 1 s at the start and
one at the end, the smallest offset between arrival and ``time_usec``; a world sending at
k × 250 Hz drifts ahead by (k − 1) × the span (over 3 s, 3 s at 2×), while a reader
delayed by anything shorter than the window cannot move a window's minimum. 50 ms covers
the timer granularity of both sides. A slow world passes (the board only sees gaps).
"""

from __future__ import annotations

import contextlib
import itertools
import math
import os
import random
import signal
import subprocess
import sys
import termios
import time
import tty
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from mock_px4 import cli
from mock_px4.hil_serial import (
    BACKLOG_MAX,
    HITL_COMPONENT,
    HitlLink,
    HitlWorld,
    SerialDevice,
    SerialLine,
    UdpRoute,
    open_serial,
    parse_device,
)
from tests.px4_hitl_standin import (
    MODE_ARMED,
    MODE_HIL,
    MOTOR_MASK,
    STATUS_TEXT,
    HitlRecord,
    Px4HitlStandin,
    find_heartbeat,
)
from tests.support import free_udp_port, run_main
from tests.test_hil_conformance import calm_scenario

ROOT = Path(__file__).resolve().parents[1]
VEHICLE = ROOT / "deploy" / "vehicles" / "exp_0p722kg.yaml"
BOARD = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
GCS = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
HITL_ARMED = 1 | 16 | MODE_HIL | MODE_ARMED
FULL_MASK = 0x1BFF
WAIT_S = 30.0  # bound on any one wait (a process start included)


def frame(msg: Any, mav: Any = BOARD) -> bytes:
    return bytes(msg.pack(mav))


def controls(time_usec: int, motors: list[float], mode: int = HITL_ARMED) -> bytes:
    values = motors + [0.0] * (16 - len(motors))
    return frame(BOARD.hil_actuator_controls_encode(time_usec, values, mode, MOTOR_MASK))


@contextlib.contextmanager
def pty_pair() -> Iterator[tuple[int, int, str]]:
    """A pseudo-terminal: (master fd, slave fd, slave path); the slave raw (no echo)."""
    master, slave = os.openpty()
    tty.setraw(slave)
    try:
        yield master, slave, os.ttyname(slave)
    finally:
        for fd in (master, slave):
            with contextlib.suppress(OSError):
                os.close(fd)


def read_all(fd: int) -> bytes:
    os.set_blocking(fd, False)
    out = b""
    with contextlib.suppress(BlockingIOError):
        while chunk := os.read(fd, 65536):
            out += chunk
    return out


class FakeUdp:
    """A route's transport: what it sent."""

    def __init__(self) -> None:
        self.sent: list[tuple[bytes, Any]] = []

    def sendto(self, data: bytes, addr: Any) -> None:
        self.sent.append((data, addr))

    def close(self) -> None:
        pass


@dataclass
class Bench:
    link: HitlLink
    world: HitlWorld
    master: int
    routes: list[UdpRoute]
    udp: list[FakeUdp]


@contextlib.contextmanager
def link_on_pty(*argv: str, wall: Any = None) -> Iterator[Bench]:
    """The CLI's HITL world on a pty, its line opened without an event loop (writes go
    straight to the pty), its routes on fake transports."""
    with pty_pair() as (master, _slave, path):
        args = cli.build_parser().parse_args(["--id", "1", "--hil-serial", path, *argv])
        world = cli.build_hitl(args)
        link = world.link
        if wall is not None:
            link.wall = wall
        link.line.fd = open_serial(link.device)
        udp = [FakeUdp() for _ in link.routes]
        for route, transport in zip(link.routes, udp, strict=True):
            route.transport = transport  # type: ignore[assignment]
        try:
            yield Bench(link, world, master, link.routes, udp)
        finally:
            link.line.close()


# --- the device and the options (fast) ---------------------------------------------------


@pytest.mark.parametrize(
    ("text", "path", "baud"),
    [
        ("/dev/ttyACM0:921600", "/dev/ttyACM0", 921600),
        ("serial:///dev/ttyACM0:921600", "/dev/ttyACM0", 921600),
        ("/dev/ttyACM0", "/dev/ttyACM0", 921600),
        ("/dev/ttyUSB1:57600", "/dev/ttyUSB1", 57600),
        ("/dev/serial/by-id/usb-PX4_FMU:1-if00", "/dev/serial/by-id/usb-PX4_FMU:1-if00", 921600),
    ],
)
def test_a_device_spec_names_the_device_and_the_baud(text: str, path: str, baud: int) -> None:
    assert parse_device(text) == SerialDevice(path, baud)


@pytest.mark.parametrize("text", ["", ":921600", "/dev/ttyACM0:12345", "serial://"])
def test_a_bad_device_spec_is_refused(text: str) -> None:
    with pytest.raises(ValueError):
        parse_device(text)


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["--hil-serial", "/dev/ttyACM0:12345"], ["--hil-serial", "12345"]),
        (["--hil-serial", ":9600"], ["--hil-serial"]),
        (["--ids", "1-2", "--hil-serial", "/dev/ttyACM0"], ["--hil-serial", "one vehicle"]),
        (["--id", "1", "--hil-serial", "/dev/x", "--hil-sitl"], ["--hil-sitl"]),
        (["--id", "1", "--hil-serial", "/dev/x", "--local-port", "15000"], ["--local-port"]),
        (["--id", "1", "--hil-serial", "/dev/x", "--sim-time", "--zenoh-listen", "7000"],
         ["--sim-time"]),
        (["--id", "1", "--hil-serial", "/dev/x", "--hil-route-gcs", "80"], ["--hil-route-gcs"]),
        (["--id", "1", "--hil-serial", "/dev/x", "--hil-route-sdk", "bad.host:14540"],
         ["--hil-route-sdk"]),
        (["--id", "1", "--hil-serial", "/dev/x", "--physics-hz", "400", "--attitude-hz", "200"],
         ["--physics-hz"]),
    ],
)
def test_bad_hitl_options_are_one_line_and_exit_2(argv: list[str], words: list[str]) -> None:
    ids = [] if any(a in argv for a in ("--id", "--ids")) else ["--id", "1"]
    proc = run_main(cli.main, *ids, *argv)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    (line,) = proc.stderr.splitlines()
    assert line.startswith("mock-px4: error: ")
    for word in words:
        assert word in line, line


def test_the_routes_default_to_the_ground_station_and_the_flight_apps_port() -> None:
    args = cli.build_parser().parse_args(["--id", "3", "--hil-serial", "/dev/ttyACM0"])
    link = cli.build_hitl(args).link
    assert [(r.name, r.host, r.port) for r in link.routes] == [
        ("ground station", "127.0.0.1", 14550),
        ("flight app", "127.0.0.1", 14542),  # where flightapp --id 3 listens
    ]
    assert link.device == SerialDevice("/dev/ttyACM0", 921600) and link.system_id == 3
    args = cli.build_parser().parse_args(
        ["--id", "1", "--hil-serial", "/dev/ttyACM0", "--hil-route-gcs", "0",
         "--hil-route-sdk", "10.0.0.5:15000"]
    )
    assert [(r.host, r.port) for r in cli.build_hitl(args).link.routes] == [("10.0.0.5", 15000)]


@pytest.mark.parametrize(
    ("device", "why"),
    [("/nonexistent/ttyACM9", "cannot open /nonexistent/ttyACM9 (No such file or directory)"),
     ("/dev/null", "/dev/null is not a serial device")],
)
def test_a_device_that_cannot_be_opened_is_one_line_and_exit_2(device: str, why: str) -> None:
    proc = run_main(cli.main, "--id", "1", "--hil-serial", device, "--hil-connect-timeout", "1")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    (line,) = proc.stderr.splitlines()
    assert line.startswith(f"mock-px4: error: hitl: {why}"), line


def test_the_line_is_raw_8n1_at_the_baud_given() -> None:
    with pty_pair() as (_master, _slave, path):
        fd = open_serial(SerialDevice(path, 57600))
        try:
            iflag, oflag, cflag, lflag, ispeed, ospeed, _ = termios.tcgetattr(fd)
            assert not lflag & (termios.ICANON | termios.ECHO | termios.ISIG)
            assert not oflag & termios.OPOST and not iflag & (termios.ICRNL | termios.IXON)
            assert cflag & termios.CSIZE == termios.CS8 and not cflag & termios.PARENB
            assert ispeed == ospeed == termios.B57600
            assert not os.get_blocking(fd)
        finally:
            os.close(fd)


def test_the_stand_ins_scan_finds_a_heartbeat_as_px4s_autostart_does() -> None:
    v2 = frame(GCS.heartbeat_encode(0, 8, 0, 0, 0))
    assert v2[0] == 0xFD and find_heartbeat(b"\x00garbage" + v2)
    v1 = bytes([0xFE, 9, 0, 1, 200, 0]) + bytes(11)
    assert find_heartbeat(v1)
    assert not find_heartbeat(frame(GCS.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)))
    assert not find_heartbeat(v2[:9])  # a header cut before its message id


# --- the link, frames fed to it directly (fast) ---------------------------------------------


def test_the_boards_controls_are_the_motors_and_bad_ones_are_counted_never_acted_on() -> None:
    with link_on_pty() as b:
        link, commands = b.link, b.link.world.commands
        link._from_board(controls(1000, [0.2, 0.3, 0.4, 0.5]))
        assert commands[0].tolist() == pytest.approx([0.2, 0.3, 0.4, 0.5])
        good = commands.copy()
        bad = [
            controls(1000, [0.9] * 4),  # not newer than the last taken
            controls(900, [0.9] * 4),
            controls(2000, [math.nan, 0.9, 0.9, 0.9]),
            controls(2000, [0.9, 1.5, 0.9, 0.9]),
            controls(2000, [0.9, 0.9, -0.1, 0.9]),
            controls(2000, [0.9, 0.9, 0.9, math.inf]),
        ]
        for data in bad:
            link._from_board(data)
        assert (commands == good).all()
        assert link.counters == Counter(controls=1, rejected_stale=2, rejected_nan=1,
                                        rejected_out_of_range=3)  # fmt: skip
        link._from_board(controls(3000, [0.9] * 4, mode=1 | 16 | MODE_HIL))  # disarmed
        assert commands[0].tolist() == [0.0] * 4 and link.counters["controls_disarmed"] == 1
        # flags = 1 (SITL's lockstep bit) changes nothing in HITL: not read
        msg = BOARD.hil_actuator_controls_encode(4000, [0.6] * 4 + [0.0] * 12, HITL_ARMED, 1)
        link._from_board(frame(msg))
        assert commands[0].tolist() == pytest.approx([0.6] * 4)
        assert sum(t.sent != [] for t in b.udp) == 0  # the simulator's traffic is not routed


def test_the_boards_other_frames_go_whole_to_every_udp_peer() -> None:
    with link_on_pty() as b:
        frames = [
            frame(BOARD.heartbeat_encode(2, 12, MODE_HIL, 0, 3)),
            frame(BOARD.statustext_encode(6, STATUS_TEXT.ljust(50, b"\x00"))),
            frame(BOARD.attitude_encode(1, 0.1, 0.2, 0.3, 0, 0, 0)),
        ]
        b.link._from_board(b"".join(frames[:2]) + b"\x01\x02junk" + frames[2])
        for udp, route in zip(b.udp, b.routes, strict=True):
            assert [data for data, _ in udp.sent] == frames
            assert {addr for _, addr in udp.sent} == {(route.host, route.port)}
        assert b.link.answered  # the HEARTBEAT opened the gate
        assert b.link.counters == Counter(routed_from_board=3, rejected_garbage=1)


def test_udp_peers_frames_reach_the_board_but_never_the_simulators_messages() -> None:
    with link_on_pty() as b:
        gcs, sdk = b.routes
        command = frame(GCS.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
        beat = frame(GCS.heartbeat_encode(6, 8, 0, 0, 4))
        gcs.datagram_received(beat, ("127.0.0.1", 14550))
        sdk.datagram_received(command, ("127.0.0.1", 14540))
        assert read_all(b.master) == beat + command
        sensor = frame(GCS.hil_sensor_encode(4000, *[0.0] * 12, 0x1BFF, 0))
        truth = frame(GCS.hil_state_quaternion_encode(4000, [1, 0, 0, 0], *[0] * 14))
        sdk.datagram_received(sensor + truth + b"\xfd\x09garbage", ("127.0.0.1", 14540))
        assert read_all(b.master) == b""
        assert sdk.counters["refused_simulator_msg"] == 2 and sdk.counters["from_peer"] == 1
        assert gcs.counters["from_peer"] == 1 and b.link.counters["routed_to_board"] == 2


def test_fuzz_garbage_from_the_board_loses_no_frame_and_moves_no_motor() -> None:
    rng = random.Random(14)
    for _ in range(20):
        with link_on_pty() as b:
            sent, t_usec, last = [], 0, [0.0] * 4
            stream = b""
            for _ in range(30):
                if rng.random() < 0.5:
                    t_usec += 5000
                    last = [round(rng.random(), 3) for _ in range(4)]
                    stream += controls(t_usec, last)
                else:
                    f = frame(BOARD.attitude_encode(rng.randrange(1 << 30), 0, 0, 0, 0, 0, 0))
                    sent.append(f)
                    stream += f
                junk = bytes(rng.randrange(256) for _ in range(rng.randrange(8)))
                stream += junk.replace(b"\xfd", b"\x00")  # no stray marker eats a frame
            cut = sorted(rng.sample(range(1, len(stream)), 5))
            for a, z in zip([0, *cut], [*cut, len(stream)], strict=True):
                b.link._from_board(stream[a:z])
            assert [data for data, _ in b.udp[0].sent] == sent
            assert b.link.world.commands[0].tolist() == pytest.approx(last, abs=1e-6)
            refused = {k for k in b.link.counters if k.startswith("rejected_")}
            assert refused <= {"rejected_garbage"}


def test_a_line_that_does_not_drain_queues_at_most_its_bound_then_drops_and_counts() -> None:
    import asyncio

    async def run() -> None:
        with pty_pair() as (_master, _slave, path):  # nobody reads the master
            counters: Counter[str] = Counter()
            line = SerialLine(SerialDevice(path), counters, lambda data: None, lambda why: None)
            line.open(asyncio.get_running_loop())
            f = bytes(73)
            kept = sum(line.write(f, "sensor") for _ in range(5000))
            assert counters["dropped_sensor"] == 5000 - kept > 0
            assert len(line._pending) <= BACKLOG_MAX
            line.close()

    asyncio.run(run())


def test_a_board_that_stops_its_controls_is_one_line_and_motors_off_until_they_come_again(
    caplog: pytest.LogCaptureFixture,
) -> None:
    now = [100.0]
    with link_on_pty("--hil-wait", "0.5", wall=lambda: now[0]) as b, caplog.at_level("INFO"):
        link, commands = b.link, b.link.world.commands
        link.watch(now[0] + 10)  # nothing came yet: not silent (the board still boots)
        link._from_board(controls(1000, [0.5] * 4))
        now[0] += 0.4
        link.watch(now[0])
        assert not link.silent and commands[0].tolist() == [0.5] * 4
        for _ in range(3):
            now[0] += 0.2
            link.watch(now[0])
        b.world.step()
        assert link.silent and commands[0].tolist() == [0.0] * 4
        said = [r for r in caplog.records if "no HIL_ACTUATOR_CONTROLS" in r.getMessage()]
        assert len(said) == 1 and link.counters["silent"] == 1
        link._from_board(controls(2000, [0.25] * 4))
        assert not link.silent and commands[0].tolist() == [0.25] * 4
        assert any("again" in r.getMessage() for r in caplog.records)


def test_a_step_sends_one_sensor_frame_and_never_the_truth() -> None:
    with link_on_pty() as b:
        b.world.step()
        b.world.step(3)  # a late wake-up: the skipped steps are not sent
        parser = mavlink.MAVLink(None)
        msgs = parser.parse_buffer(read_all(b.master)) or []
        assert [m.get_type() for m in msgs] == ["HIL_SENSOR", "HIL_SENSOR"]
        assert [m.time_usec for m in msgs] == [4000, 16000]
        assert {m.fields_updated for m in msgs} == {FULL_MASK}
        assert {m.get_srcComponent() for m in msgs} == {HITL_COMPONENT}


# --- one flight against the stand-in (slow: a real process, real time) ---------------------


@dataclass
class Flight:
    record: HitlRecord
    rejections: Counter[str]
    gcs: list[Any]
    sdk: list[Any]
    returncode: int
    stderr: list[str]
    started: float


def udp_peer(port: int) -> Any:
    url = f"udpin:127.0.0.1:{port}"
    return mavutil.mavlink_connection(url, source_system=255, dialect="common")


def world_cmd(path: str, tmp: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "mock_px4.cli", "--id", "1", "--hil-serial", f"{path}:921600",
            "--scenario", str(calm_scenario(tmp)), "--vehicle", str(VEHICLE), *extra]  # fmt: skip


def drain(peer: Any, into: list[Any]) -> None:
    while (m := peer.recv_match(blocking=False)) is not None:
        into.append(m)


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> Flight:
    tmp = tmp_path_factory.mktemp("hitl")
    gcs_port, sdk_port = free_udp_port(), free_udp_port()
    gcs, sdk = udp_peer(gcs_port), udp_peer(sdk_port)
    got_gcs: list[Any] = []
    got_sdk: list[Any] = []
    with pty_pair() as (master, _slave, path):
        board = Px4HitlStandin(master, answer_after_s=0.2)
        board.start()
        started = time.monotonic()
        err = tmp / "world.stderr"
        cmd = world_cmd(path, tmp, "--duration", "4", "--hil-route-gcs", str(gcs_port),
                        "--hil-route-sdk", str(sdk_port))  # fmt: skip
        with err.open("w") as f:
            proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                    stderr=f)  # fmt: skip
        try:
            board.wait(lambda: len(board.record.samples) > 250, WAIT_S, "a second of samples")
            deadline = time.monotonic() + WAIT_S
            while not (any(m.get_type() == "STATUSTEXT" for m in got_sdk)
                       and any(m.get_type() == "HEARTBEAT" for m in got_gcs)):  # fmt: skip
                assert time.monotonic() < deadline, "the board's frames never reached UDP"
                drain(gcs, got_gcs)
                drain(sdk, got_sdk)
                time.sleep(0.01)
            # The flight app's side speaks to the board: to the address it heard from.
            sdk.mav.command_long_send(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0,
                                      0, 0, 0)  # fmt: skip
            gcs.mav.heartbeat_send(6, 8, 0, 0, 4)
            code = proc.wait(WAIT_S)
            drain(gcs, got_gcs)
            drain(sdk, got_sdk)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(10)
            board.stop()
            gcs.close()
            sdk.close()
    return Flight(board.record, board.rejections, got_gcs, got_sdk, code,
                  err.read_text().splitlines(), started)  # fmt: skip


@pytest.mark.slow
def test_the_world_heartbeats_until_the_board_answers_and_sends_nothing_else_before(
    flight: Flight,
) -> None:
    rec = flight.record
    assert rec.gate_open_at is not None and flight.returncode == 0, flight.stderr
    beats = [(t, m) for t, m in rec.heartbeats if m.get_srcSystem() != 255]  # not QGC's
    before = [m for t, m in beats if t < rec.gate_open_at + 0.2]  # before it answered
    assert len(before) >= 2  # every step while the board is silent, not once
    assert all((m.type, m.autopilot) == (0, 8) for _, m in beats)  # generic, no autopilot
    assert {(m.get_srcSystem(), m.get_srcComponent()) for _, m in beats} == {(1, HITL_COMPONENT)}
    first_sample = rec.samples[0][0]
    assert first_sample >= rec.gate_open_at + 0.2  # no sensor before the board answered
    after = [t for t, _ in beats if t > first_sample]
    # then 1 Hz: about one per second of the flight (4 s), never a heartbeat per step
    assert 2 <= len(after) <= 6, len(after)


@pytest.mark.slow
def test_the_world_keeps_its_own_clock_and_never_runs_ahead_of_the_wall(flight: Flight) -> None:
    samples = flight.record.samples
    times = [s.time_usec for _, s in samples]
    steps = [b - a for a, b in itertools.pairwise(times)]
    assert times[0] > 0 and all(d > 0 and d % 4000 == 0 for d in steps)
    assert Counter(steps).most_common(1)[0][0] == 4000
    assert flight.rejections["time_not_increasing"] == 0
    offsets = [(a, a - s.time_usec * 1e-6) for a, s in samples]
    t_first, t_last = offsets[0][0], offsets[-1][0]
    start = min(o for a, o in offsets if a <= t_first + 1.0)
    end = min(o for a, o in offsets if a >= t_last - 1.0)
    assert end >= start - 0.05, (start, end)  # see the module docstring
    assert t_last - t_first > 2.5  # the flight's 4 s: two windows of 1 s apart
    # never a burst: no two samples of one step, and the count bounded by the world's time
    assert len(samples) - 1 <= (times[-1] - times[0]) // 4000


@pytest.mark.slow
def test_every_sample_has_every_group_and_reads_rest(flight: Flight) -> None:
    samples = [s for _, s in flight.record.samples]
    assert {s.fields_updated for s in samples} == {FULL_MASK}
    assert not {k for k in flight.rejections if k.startswith(("partial_", "mavlink1"))}
    assert flight.rejections["bad_frame"] == 0
    acc = [s.accel for s in samples if s.accel is not None]
    assert len(acc) == len(samples)
    mean = [sum(a[i] for a in acc) / len(acc) for i in range(3)]
    assert mean == pytest.approx([0.0, 0.0, -9.81], abs=0.15)  # level, at rest, FRD


@pytest.mark.slow
def test_no_ground_truth_goes_to_the_board(flight: Flight) -> None:
    assert flight.record.truth == 0 and flight.record.samples


@pytest.mark.slow
def test_the_boards_frames_reach_both_udp_peers_and_theirs_reach_the_board(
    flight: Flight,
) -> None:
    for got in (flight.gcs, flight.sdk):
        beats = [m for m in got if m.get_type() == "HEARTBEAT"]
        assert beats and all(m.autopilot == 12 and m.get_srcSystem() == 1 for m in beats)
        texts = [m.text for m in got if m.get_type() == "STATUSTEXT"]
        assert texts == [STATUS_TEXT.decode()]
        # the simulator's own traffic stays on the line
        assert not {m.get_type() for m in got} & {"HIL_ACTUATOR_CONTROLS", "HIL_SENSOR"}
    commands = [m for m in flight.record.messages if m.get_type() == "COMMAND_LONG"]
    assert [(c.command, c.param1, c.get_srcSystem()) for c in commands] == [
        (mavlink.MAV_CMD_REQUEST_MESSAGE, 148.0, 255)
    ]
    gcs_beats = [m for _, m in flight.record.heartbeats if m.get_srcSystem() == 255]
    assert [(m.type, m.autopilot) for m in gcs_beats] == [(6, 8)]  # QGC's heartbeat


@pytest.mark.slow
def test_the_world_took_the_boards_controls_and_says_what_it_counted(flight: Flight) -> None:
    counted = [line for line in flight.stderr if "the line counted" in line]
    assert len(counted) == 1 and "controls_disarmed" in counted[0], flight.stderr
    assert "rejected_" not in counted[0]
    assert not [line for line in flight.stderr if "error" in line]


@pytest.mark.slow
def test_a_board_that_never_answers_is_one_line_and_exit_2_within_the_bound(
    tmp_path: Path,
) -> None:
    with pty_pair() as (master, _slave, path):
        board = Px4HitlStandin(master, answer=False)
        board.start()
        try:
            proc = subprocess.run(world_cmd(path, tmp_path, "--hil-connect-timeout", "0.5"),
                                  capture_output=True, text=True, timeout=WAIT_S)  # fmt: skip
        finally:
            board.stop()
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    errors = [line for line in proc.stderr.splitlines() if "error" in line]
    assert errors == [
        f"mock-px4: error: hitl: the board on {path} sent no HEARTBEAT within 0.5 s "
        "(is it PX4 with SYS_HITL 1, and nothing else on the port?)"
    ]
    assert board.record.gate_open_at is not None  # it was sent heartbeats
    assert not board.record.samples


@pytest.mark.slow
def test_a_device_that_cannot_be_opened_stops_the_process_in_one_line(tmp_path: Path) -> None:
    proc = subprocess.run(world_cmd("/nonexistent/ttyACM9", tmp_path), capture_output=True,
                          text=True, timeout=WAIT_S)  # fmt: skip
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == [
        "mock-px4: error: hitl: cannot open /nonexistent/ttyACM9 (No such file or directory)"
    ]


@pytest.mark.slow
def test_a_board_that_goes_away_stops_the_world_in_one_line(tmp_path: Path) -> None:
    master, slave = os.openpty()
    tty.setraw(slave)
    path = os.ttyname(slave)
    board = Px4HitlStandin(master)
    board.start()
    proc = subprocess.Popen(world_cmd(path, tmp_path, "--hil-route-gcs", "0", "--hil-route-sdk",
                                      "0"), stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        board.wait(lambda: len(board.record.samples) > 25, WAIT_S, "samples")
        board.stop()
        os.close(slave)
        os.close(master)  # unplugged
        _, err = proc.communicate(timeout=WAIT_S)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
            proc.wait(10)
    assert proc.returncode == 1 and "Traceback" not in err
    errors = [line for line in err.splitlines() if "error" in line]
    assert len(errors) == 1 and f"lost the board on {path}" in errors[0], err
