"""The mock firmware as PX4 SITL on the simulator's wire (``mock-px4 --sim tcp://``).

The whole chain with the protocol on the wire, as separate processes: a world
(``mock-px4 --hil-sitl``) ↔ HIL MAVLink over TCP ↔ the mock firmwares
(``mock-px4 --sim tcp://``) ↔ MAVLink over UDP ↔ a pymavlink ground station per vehicle,
which arms and takes off each vehicle on its own; the altitude is checked on the firmware's
LOCAL_POSITION_NED and on the world's truth log. A world that goes quiet or is killed is
said so in one line by the firmware. In process (no socket): the truth's units come back
exactly, what the firmware answers to each HIL_SENSOR, and bad frames from the world are
counted and never acted on, nothing else changing.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import signal
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from flightapp.flightlog import read_flight
from mock_px4 import cli
from mock_px4.endpoint import mavlink
from mock_px4.hil import HilSensor
from mock_px4.hil_firmware import SimLink, truth_state
from mock_px4.hil_link import FrameReader, HilEncoder
from tests.mavlink_gcs import Gcs
from tests.support import free_tcp_port, free_udp_port, run_main

M = mavlink
HOME_ALT_M = 488.0


def free_ports(n: int) -> int:
    """The first of ``n`` consecutive free TCP ports."""
    while True:
        port = free_tcp_port()
        if all(free_tcp_port() == port + k for k in range(1, n)):
            return port


# --- in process: the codec back and the firmware's answers --------------------------------


def test_truth_comes_back_in_the_worlds_units() -> None:
    rng = np.random.default_rng(7)
    enc, reader = HilEncoder(1), FrameReader()
    for _ in range(50):
        x = np.concatenate(
            [rng.uniform(-30, 30, 2), rng.uniform(0, 10, 1), rng.uniform(-3, 3, 3),
             rng.uniform(-0.5, 0.5, 2), rng.uniform(-3, 3, 1), rng.uniform(-2, 2, 3)]
        )  # fmt: skip
        accel = rng.uniform(-5, 5, 3)
        (msg,) = reader.feed(enc.truth(4000, x, accel, HOME_ALT_M))
        truth = truth_state(msg, HOME_ALT_M)
        assert not isinstance(truth, str)
        np.testing.assert_allclose(truth.x[0:3], x[0:3], atol=0.012)  # degE7, mm
        np.testing.assert_allclose(truth.x[3:6], x[3:6], atol=0.006)  # cm/s
        np.testing.assert_allclose(truth.x[6:12], x[6:12], atol=1e-5)  # float32
        np.testing.assert_allclose(truth.accel, accel, atol=6e-4)  # mm/s²
    (floor,) = reader.feed(enc.truth(4000, np.zeros(12), np.zeros(3), HOME_ALT_M))
    resting = truth_state(floor, HOME_ALT_M)
    assert not isinstance(resting, str) and resting.x[2] == 0.0  # on the floor exactly


class FakeTransport(asyncio.Transport):
    def __init__(self) -> None:
        super().__init__()
        self.out = bytearray()

    def write(self, data: bytes | bytearray | memoryview) -> None:
        self.out += bytes(data)

    def get_write_buffer_size(self) -> int:
        return 0

    def is_closing(self) -> bool:
        return False

    def close(self) -> None:
        pass


def sample(t_us: int, acc_z: float = -9.81) -> HilSensor:
    return HilSensor(t_us, (0.0, 0.0, acc_z), (0.0, 0.0, 0.0), (0.2, 0.0, 0.4), 955.0, 488.0, 15.0)


def linked_firmware() -> tuple[SimLink, FakeTransport, HilEncoder]:
    args = cli.build_parser().parse_args(
        ["--id", "1", "--sim", "tcp://127.0.0.1:4560", "--internal-mocap-hz", "50"]
    )
    (link,) = cli.build_sim(args)
    transport = FakeTransport()
    link.connection_made(transport)
    return link, transport, HilEncoder(1)


def frames_of(out: bytearray) -> list[Any]:
    return FrameReader().feed(bytes(out))


def step(link: SimLink, enc: HilEncoder, t_us: int, x: np.ndarray | None = None) -> bytes:
    """The world's step: HIL_SENSOR then the truth, in one write."""
    state = np.zeros(12) if x is None else x
    return enc.sensor(sample(t_us)) + enc.truth(t_us, state, np.zeros(3), HOME_ALT_M)


def test_the_firmware_connects_as_px4_and_answers_each_sensor_once() -> None:
    link, transport, enc = linked_firmware()
    hello = frames_of(transport.out)
    assert [m.get_type() for m in hello] == ["HEARTBEAT", "COMMAND_LONG"]
    assert hello[0].autopilot == M.MAV_AUTOPILOT_PX4
    assert (hello[1].command, hello[1].param1, hello[1].param2) == (
        M.MAV_CMD_SET_MESSAGE_INTERVAL, 115.0, 4000.0,
    )  # fmt: skip
    transport.out.clear()
    x = np.zeros(12)
    x[0:3] = (1.0, 2.0, 0.0)
    for t in (4000, 8000, 12000):
        link.data_received(step(link, enc, t, x))
    answers = frames_of(transport.out)
    assert [m.get_type() for m in answers] == ["HIL_ACTUATOR_CONTROLS"] * 3
    assert [m.time_usec for m in answers] == [4000, 8000, 12000]
    for m in answers:  # disarmed: PX4 sends zeros, CUSTOM_MODE only, the lockstep flag
        assert (m.mode, m.flags) == (1, 1) and list(m.controls) == [0.0] * 16
    assert link.mock.now == pytest.approx(0.012)  # the firmware's clock is the sensor's
    np.testing.assert_allclose(link.mock.vehicle.pos, [1.0, 2.0, 0.0], atol=0.012)
    assert link.counters["truth_late"] == 0  # each tick flew its own step's truth


def test_a_backlog_in_one_read_is_one_tick_on_the_newest_sensor() -> None:
    """A simulator that freewheels faster than the firmware runs: the sensors queued in one
    read are one tick at the newest (as PX4's modules run on the latest time), counted."""
    link, transport, enc = linked_firmware()
    transport.out.clear()
    link.data_received(b"".join(step(link, enc, 4000 * k) for k in (1, 2, 3)))
    (m,) = frames_of(transport.out)
    assert m.time_usec == 12000 and link.mock.now == pytest.approx(0.012)
    assert link.counters["sensor_skipped"] == 2 and link.counters["sensor"] == 3


def test_an_armed_firmware_sends_its_mixer_in_px4_order() -> None:
    link, transport, enc = linked_firmware()
    for k in range(1, 60):  # internal vision: a position estimate
        link.data_received(step(link, enc, 4000 * k))
    assert link.mock.logic.command_arm(link.mock.now, True).name == "ACCEPTED"
    transport.out.clear()
    link.data_received(step(link, enc, 4000 * 60))
    (m,) = frames_of(transport.out)
    assert m.mode == 1 | 128 and m.flags == 1
    np.testing.assert_allclose(m.controls[:4], link.world.commands[0], atol=1e-6)
    assert all(c == 0.0 for c in m.controls[4:])


BAD = [
    (b"\x00\x01garbage", "rejected_garbage"),
    (None, "rejected_crc"),  # a sensor frame with its checksum broken
    ("old", "rejected_sensor_time"),
    ("nan", "rejected_sensor_nan"),
    ("quat", "rejected_truth_quaternion"),
]


@pytest.mark.parametrize(("bad", "reason"), BAD)
def test_a_bad_frame_from_the_world_is_counted_and_never_acted_on(bad: Any, reason: str) -> None:
    link, transport, enc = linked_firmware()
    x = np.zeros(12)
    x[0:3] = (1.0, 0.0, 0.0)
    link.data_received(step(link, enc, 4000, x))
    transport.out.clear()
    before_x, before_t = link.world.x.copy(), link.mock.now
    counted = Counter(link.counters)
    if bad is None:
        frame = bytearray(enc.sensor(sample(8000)))
        frame[-1] ^= 0xFF
        data = bytes(frame)
    elif bad == "old":
        data = enc.sensor(sample(4000))
    elif bad == "nan":
        data = enc.sensor(sample(8000, acc_z=math.nan))
    elif bad == "quat":
        enc.mav.hil_state_quaternion_send(8000, [2.0, 0.0, 0.0, 0.0], *([0] * 14))
        data = enc._out.data  # the frame just encoded
    else:
        data = bad
    link.data_received(data)
    assert link.counters[reason] == counted[reason] + 1
    assert transport.out == b""  # no answer to it
    np.testing.assert_array_equal(link.world.x, before_x)
    assert link.mock.now == before_t
    # The next good step is answered as usual.
    link.data_received(step(link, enc, 8000, x))
    (m,) = frames_of(transport.out)
    assert m.time_usec == 8000


def test_fuzz_garbage_from_the_world_loses_no_step() -> None:
    rng = np.random.default_rng(14)
    link, transport, enc = linked_firmware()
    transport.out.clear()
    times = []
    for k in range(1, 201):
        data = bytearray(step(link, enc, 4000 * k))
        if rng.random() < 0.5:  # junk before the step, sometimes with a stray marker
            junk = rng.integers(0, 256, int(rng.integers(1, 40)), dtype=np.uint8).tobytes()
            data = bytearray(junk.replace(b"\xfd", b"\x00")) + data
        cut = int(rng.integers(1, len(data)))  # split anywhere across two reads
        link.data_received(bytes(data[:cut]))
        link.data_received(bytes(data[cut:]))
        times.append(4000 * k)
    answers = [m.time_usec for m in frames_of(transport.out)]
    assert answers == times  # each step answered once, in order, nothing made up
    assert link.counters["rejected_garbage"] > 0


# --- the command line -----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["--sim", "udp://127.0.0.1:4560"], ["--sim"]),
        (["--sim", "tcp://127.0.0.1:0"], ["--sim"]),
        (["--sim", "tcp://nowhere:4560"], ["--sim"]),
        (["--sim", "tcp://127.0.0.1:4560", "--hil-sitl"], ["--sim", "--hil-sitl"]),
        (["--sim", "tcp://127.0.0.1:4560", "--duration", "5"], ["--duration", "--sim"]),
        (["--sim", "tcp://127.0.0.1:4560", "--attitude-hz", "100"], ["--attitude-hz"]),
        (["--sim", "tcp://127.0.0.1:65535", "--ids", "1-2"], ["--sim", "65535"]),
        (["--sim", "tcp://127.0.0.1:4560", "--sim-connect-timeout", "0"], ["--sim-connect"]),
        (["--hil-sitl", "--hil-speed", "-1"], ["--hil-speed"]),
        (["--hil-sitl", "--hil-speed", "nan"], ["--hil-speed"]),
    ],
)
def test_bad_sim_options_are_one_line_and_exit_2(argv: list[str], words: list[str]) -> None:
    ids = [] if "--ids" in argv else ["--id", "1"]
    proc = run_main(cli.main, *ids, *argv)
    assert proc.returncode == 2 and proc.stdout == "", proc
    (line,) = proc.stderr.splitlines()
    assert line.startswith("mock-px4: error: ")
    assert all(w in line for w in words), line


def test_no_simulator_is_one_line_and_exit_2() -> None:
    port = free_tcp_port()  # nobody listens
    udp = [str(free_udp_port()), str(free_udp_port())]
    proc = run_main(
        cli.main, "--id", "1", "--sim", f"tcp://127.0.0.1:{port}", "--sim-connect-timeout",
        "0.3", "--local-port", udp[0], "--remote-port", udp[1],
    )  # fmt: skip
    assert proc.returncode == 2, proc
    errors = [ln for ln in proc.stderr.splitlines() if ln.startswith("mock-px4: error:")]
    assert errors == [
        f"mock-px4: error: sim: vehicle 1 could not connect to tcp://127.0.0.1:{port} "
        "within 0.3 s (Connection refused)"
    ]
    assert "Traceback" not in proc.stderr


# --- the whole chain, as processes ---------------------------------------------------------


class Proc:
    def __init__(self, cmd: list[str], err: Path) -> None:
        self.err = err
        with err.open("w", encoding="utf-8") as f:
            self.proc = subprocess.Popen(
                cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=f
            )

    def lines(self) -> list[str]:
        return self.err.read_text(encoding="utf-8").splitlines()

    def wait_line(self, text: str, timeout_s: float) -> None:
        end = time.monotonic() + timeout_s
        while not any(text in ln for ln in self.lines()):
            if time.monotonic() > end or self.proc.poll() is not None:
                raise AssertionError(f"no line with {text!r}: {self.lines()}")
            time.sleep(0.05)

    def end(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(10.0)


def mock_px4(*argv: str) -> list[str]:
    return [sys.executable, "-m", "mock_px4.cli", *argv]


@contextlib.contextmanager
def chain(
    tmp: Path, n: int, *world_extra: str
) -> Iterator[tuple[Proc, Proc, list[int], list[int]]]:
    """A world of ``n`` vehicles and ``n`` mock firmwares on its wire; the ground stations'
    and the endpoints' UDP ports."""
    port = free_ports(n)
    gcs = [free_udp_port() for _ in range(n)]
    endpoints = [free_udp_port() for _ in range(n)]
    ids = f"1-{n}"
    world = Proc(
        mock_px4("--ids", ids, "--hil-sitl", "--hil-port", str(port), *world_extra),
        tmp / "world.stderr",
    )
    procs = [world]
    try:
        world.wait_line(f"waits for PX4 on tcp://127.0.0.1:{port + n - 1}", 30.0)
        firmware = Proc(
            mock_px4(
                "--ids", ids, "--sim", f"tcp://127.0.0.1:{port}",
                "--local-port", ",".join(map(str, endpoints)),
                "--remote-port", ",".join(map(str, gcs)), "--internal-mocap-hz", "50",
            ),
            tmp / "firmware.stderr",
        )  # fmt: skip
        procs.append(firmware)
        yield world, firmware, gcs, endpoints
    finally:
        for p in procs:
            p.end()


def up_m(gcs: Gcs) -> float:
    """The firmware's latest height estimate (LOCAL_POSITION_NED, −z); NaN before the
    next one arrives (``Gcs.wait_for`` takes the message it returns out of the inbox)."""
    seen = gcs.inbox["LOCAL_POSITION_NED"]
    return -float(seen[-1].z) if seen else math.nan


def east_m(gcs: Gcs) -> float:
    seen = gcs.inbox["LOCAL_POSITION_NED"]
    return float(seen[-1].y) if seen else math.nan


def north_m(gcs: Gcs) -> float:
    seen = gcs.inbox["LOCAL_POSITION_NED"]
    return float(seen[-1].x) if seen else math.nan


def boot_s(gcs: Gcs) -> float:
    """The firmware's clock (LOCAL_POSITION_NED's ``time_boot_ms``), in seconds: on the HIL
    wire it runs on the world's simulated time, however slowly the machine lets it."""
    seen = gcs.inbox["LOCAL_POSITION_NED"]
    return float(seen[-1].time_boot_ms) / 1000.0 if seen else math.nan


async def until(predicate: Any, timeout_s: float, what: str) -> None:
    end = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > end:
            raise AssertionError(f"timed out waiting for {what}")
        await asyncio.sleep(0.05)


async def take_off(gcs: Gcs, sid: int, alt: float) -> None:
    assert await gcs.command(sid, M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == M.MAV_RESULT_ACCEPTED
    up = await gcs.command(sid, M.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 6), alt)
    assert up == M.MAV_RESULT_ACCEPTED


@pytest.mark.slow
def test_the_chain_flies_two_vehicles_each_on_its_own(tmp_path: Path) -> None:
    truth = tmp_path / "truth{id}.mcap"
    with chain(
        tmp_path, 2, "--duration", "300", "--truth-log", str(truth),
        "--start", "0,0,0", "--start", "3,0,0",
    ) as (world, firmware, gcs_ports, endpoints):  # fmt: skip

        async def fly() -> None:
            one, two = (Gcs(g, e) for g, e in zip(gcs_ports, endpoints, strict=True))
            for g in (one, two):
                await g.start()
            try:
                for g in (one, two):  # a position estimate from the internal mocap
                    await g.wait_for("LOCAL_POSITION_NED", 30.0)
                await take_off(one, 1, 1.5)
                await until(lambda: abs(up_m(one) - 1.5) < 0.1, 30.0, "vehicle 1 at 1.5 m")
                assert abs(up_m(two)) < 0.05  # vehicle 2 still on the floor
                await take_off(two, 2, 2.5)
                await until(lambda: abs(up_m(two) - 2.5) < 0.1, 30.0, "vehicle 2 at 2.5 m")
                # Both hold, vehicle 2 where the world put it (3 m east). Waited for, not
                # slept on: the world paces to the wall clock only while the machine keeps
                # up, so a loaded machine gives a wall-clock hold less simulated time.
                await until(
                    lambda: abs(up_m(one) - 1.5) < 0.15
                    and abs(up_m(two) - 2.5) < 0.15
                    and abs(east_m(two) - 3.0) < 0.2
                    and abs(north_m(two)) < 0.2,
                    30.0,
                    "both vehicles holding, vehicle 2 at 3 m east",
                )
                # Hold 3 s of the firmware's (simulated) time for the truth log's last 2 s
                # below: a wall-clock hold on a loaded machine left vehicle 2's climb in them.
                held_from = boot_s(one)
                await until(lambda: boot_s(one) - held_from >= 3.0, 90.0, "a 3 s hold")
                assert abs(up_m(one) - 1.5) < 0.15 and abs(up_m(two) - 2.5) < 0.15
            finally:
                one.close()
                two.close()

        asyncio.run(asyncio.wait_for(fly(), 240.0))
        world.proc.send_signal(signal.SIGTERM)
        assert world.proc.wait(15.0) == 0
        assert firmware.proc.wait(15.0) == 0  # every stream gone: the firmware ends
        fw_lines = firmware.lines()
        for k in (1, 2):
            closed = [ln for ln in fw_lines if f"vehicle {k}: the simulator closed" in ln]
            assert len(closed) == 1, fw_lines
        assert not [ln for ln in fw_lines if "error" in ln], fw_lines
        assert any("lockstep from" in ln for ln in world.lines())
        assert not [ln for ln in world.lines() if "sent no HIL_ACTUATOR_CONTROLS" in ln]
    heights = {}
    for k in (1, 2):
        flight = read_flight(Path(str(truth).replace("{id}", str(k))), ["/truth"])
        records = flight.topics["/truth"]
        last = [r for r in records if r["t"] >= records[-1]["t"] - 2.0]  # the last 2 s held
        heights[k] = [float(r["pos"][2]) for r in last]
        assert min(heights[k]) > 0.5
    assert max(abs(h - 1.5) for h in heights[1]) < 0.15
    assert max(abs(h - 2.5) for h in heights[2]) < 0.15


@pytest.mark.slow
def test_a_world_that_stops_then_dies_is_one_line_each(tmp_path: Path) -> None:
    with chain(tmp_path, 1, "--duration", "120") as (world, firmware, _, _):
        world.wait_line("lockstep from", 30.0)
        firmware.wait_line("vehicle 1 connected", 30.0)
        world.proc.send_signal(signal.SIGSTOP)  # the stream goes quiet, the socket stays
        try:
            firmware.wait_line("no HIL_SENSOR", 30.0)
            time.sleep(1.5)  # it says so once while it lasts
        finally:
            world.proc.kill()  # the stream ends
        assert firmware.proc.wait(15.0) == 0
        lines = firmware.lines()
        assert len([ln for ln in lines if "no HIL_SENSOR" in ln]) == 1, lines
        assert len([ln for ln in lines if "the simulator closed" in ln]) == 1, lines
        assert all(ln.startswith("mock-px4: ") for ln in lines), lines
        assert not [ln for ln in lines if "Traceback" in ln], lines
