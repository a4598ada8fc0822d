"""The world as PX4's simulator over TCP (``mock-px4 --hil-sitl``): the codec, the checks of
what PX4 sends, and the server's lockstep, bounded wait, EOF and refused connections.

The server runs in this process on the event loop's simulated clock (``run_simulated``: a
wait of 0.5 s costs nothing, and a loaded machine changes nothing), against a minimal
pymavlink client that connects and answers the way PX4 SITL does. The full PX4 stand-in and
its conformance suite are ``tests/px4_sitl_standin.py`` and ``tests/test_hil_conformance.py``.
"""

from __future__ import annotations

import asyncio
import logging
import math
import os
import socket
import subprocess
import sys
from collections import Counter
from collections.abc import Sequence
from typing import Any

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

from flightapp.model import frames
from mock_px4 import cli
from mock_px4.hil import EVERY_SENSOR, HilSensor
from mock_px4.hil_link import (
    HOME_ALT_AMSL_M,
    HOME_LAT_DEG,
    HOME_LON_DEG,
    FrameReader,
    HilEncoder,
    Motors,
    motor_commands,
)
from mock_px4.hil_server import BACKLOG_MAX, HilLink, HilWorld, HilWorldError, serve_hil
from tests.support import free_tcp_port, run_main, run_simulated

ARMED = 1 | 128  # PX4 SITL's mode: CUSTOM_MODE_ENABLED | SAFETY_ARMED
PX4 = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)


def controls_frame(time_usec: int, motors: Sequence[float], mode: int = ARMED) -> bytes:
    controls = list(motors) + [0.0] * (16 - len(motors))
    return bytes(PX4.hil_actuator_controls_encode(time_usec, controls, mode, 1).pack(PX4))


def world_of(*argv: str) -> tuple[HilWorld, list[HilLink]]:
    args = cli.build_parser().parse_args(["--hil-sitl", *argv])
    return cli.build_hil(args)


# --- the codec (pure) -------------------------------------------------------------------


def test_hil_sensor_round_trip_keeps_every_field_and_the_mask() -> None:
    rng = np.random.default_rng(1)
    encoder, reader = HilEncoder(3), FrameReader()
    for k in range(20):
        v = rng.normal(size=9).tolist()
        sample = HilSensor(
            4000 * (k + 1),
            (v[0], v[1], v[2] - 9.81),
            (v[3], v[4], v[5]),
            (v[6], v[7], v[8]),
            950.0 + k,
            500.0 - k,
            11.0 + k,
        )
        (msg,) = reader.feed(encoder.sensor(sample))
        assert msg.get_type() == "HIL_SENSOR" and msg.get_srcSystem() == 3
        assert msg.time_usec == sample.time_usec and msg.id == 0
        assert msg.fields_updated == EVERY_SENSOR == 0x1BFF
        got = [
            msg.xacc,
            msg.yacc,
            msg.zacc,
            msg.xgyro,
            msg.ygyro,
            msg.zgyro,
            msg.xmag,
            msg.ymag,
            msg.zmag,
            msg.abs_pressure,
            msg.pressure_alt,
            msg.temperature,
        ]
        want = [
            *sample.acc_frd_m_s2,
            *sample.gyro_frd_rad_s,
            *sample.mag_frd_gauss,
            sample.abs_pressure_hpa,
            sample.pressure_alt_m,
            sample.temperature_c,
        ]
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6)  # float32 on the wire
        assert msg.diff_pressure == 0.0
    assert not reader.counters


def test_ground_truth_is_in_px4s_units_and_frames() -> None:
    encoder, reader = HilEncoder(1), FrameReader()
    for east, north, up, roll, pitch, yaw in [
        (0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        (3.0, -2.0, 1.5, 0.1, -0.2, 0.7),
        (-10.0, 25.0, 4.0, -0.3, 0.25, -2.5),
    ]:
        x = np.array([east, north, up, 1.0, -2.0, 0.5, roll, pitch, yaw, 0.3, -0.1, 0.2])
        accel = np.array([0.5, -1.0, 2.0])
        (msg,) = reader.feed(encoder.truth(8000, x, accel))
        assert msg.get_type() == "HIL_STATE_QUATERNION" and msg.time_usec == 8000
        q_ned = frames.euler_enu_to_quat_ned(np.array([roll, pitch, yaw]))
        np.testing.assert_allclose(msg.attitude_quaternion, q_ned, atol=1e-6)
        assert (msg.rollspeed, msg.pitchspeed, msg.yawspeed) == pytest.approx((0.3, 0.1, -0.2))
        assert msg.lat == pytest.approx(
            (HOME_LAT_DEG + math.degrees(north / 6378137.0)) * 1e7, abs=1
        )
        assert (msg.lon > HOME_LON_DEG * 1e7) == (east > 0) or east == 0
        assert msg.alt == round((HOME_ALT_AMSL_M + up) * 1000)  # mm
        assert (msg.vx, msg.vy, msg.vz) == (-200, 100, -50)  # cm/s NED from ENU (1, -2, 0.5)
        assert (msg.xacc, msg.yacc, msg.zacc) == (-1000, 500, -2000)  # mm/s² NED


def test_a_tumbling_vehicles_truth_is_clipped_not_an_error() -> None:
    x = np.zeros(12)
    x[3:6] = [1e4, -1e4, np.nan]
    (msg,) = FrameReader().feed(HilEncoder(1).truth(4000, x, np.array([1e5, -1e5, 0.0])))
    assert (msg.vx, msg.vy, msg.vz) == (-32767, 32767, 0)
    assert (msg.xacc, msg.yacc) == (-32767, 32767)


@pytest.mark.parametrize(
    ("time_usec", "motors", "mode", "reason"),
    [
        (3996, [0.5] * 4, ARMED, "stale"),
        (0, [0.5] * 4, ARMED, "stale"),
        (12000, [0.5] * 4, ARMED, "stale"),
        (8000, [math.nan, 0.5, 0.5, 0.5], ARMED, "nan"),
        (8000, [0.5, 0.5, 0.5, math.nan], ARMED, "nan"),
        (8000, [0.5, 0.5, 0.5, math.nan], 1, "nan"),
        (8000, [1.01, 0.5, 0.5, 0.5], ARMED, "out_of_range"),
        (8000, [0.5, -0.01, 0.5, 0.5], ARMED, "out_of_range"),
        (8000, [0.5, 0.5, math.inf, 0.5], ARMED, "out_of_range"),
        (8000, [0.5, 0.5, 0.5, -math.inf], ARMED, "out_of_range"),
        (8000, [0.5, 0.5, 0.5, -1.0], 1, "out_of_range"),
    ],
)
def test_refused_controls_say_why(
    time_usec: int, motors: list[float], mode: int, reason: str
) -> None:
    (msg,) = FrameReader().feed(controls_frame(time_usec, motors, mode))
    assert motor_commands(msg, 8000) == reason


def test_controls_in_range_are_the_motors_and_disarmed_is_zeros() -> None:
    reader = FrameReader()
    (armed,) = reader.feed(controls_frame(8000, [0.0, 1.0, 0.25, 0.75, -1.0, 5.0]))
    assert motor_commands(armed, 8000) == Motors((0.0, 1.0, 0.25, 0.75), True)  # 5..16 ignored
    for mode in (0, 1, 32, 1 | 32):  # no SAFETY_ARMED; HIL_ENABLED is not armed
        (msg,) = reader.feed(controls_frame(8000, [0.9, 0.9, 0.9, 0.9], mode))
        assert motor_commands(msg, 8000) == Motors((0.0, 0.0, 0.0, 0.0), False)


def _frames() -> list[bytes]:
    encoder = HilEncoder(1)
    out = [controls_frame(4000 * k, [0.1 * (k % 10)] * 4) for k in range(1, 6)]
    out.append(encoder.heartbeat())
    out.append(encoder.ack(511, 0, 1, 1))
    return out


def test_frames_split_anywhere_are_read_whole() -> None:
    stream = b"".join(_frames())
    for cut in range(1, len(stream)):
        reader = FrameReader()
        got = reader.feed(stream[:cut]) + reader.feed(stream[cut:])
        assert [m.get_msgId() for m in got] == [93] * 5 + [0, 77]
        assert not reader.counters, cut
    reader = FrameReader()
    one_byte_at_a_time = [m for b in stream for m in reader.feed(bytes([b]))]
    assert len(one_byte_at_a_time) == 7 and not reader.counters


def test_bad_bytes_are_counted_under_their_reason_and_skipped() -> None:
    good = controls_frame(4000, [0.5] * 4)
    crc = bytearray(good)
    crc[-1] ^= 0xFF
    flags = bytearray(good)
    flags[2] = 0x80  # an incompatibility flag this dialect does not know
    unknown = bytearray(PX4.heartbeat_encode(0, 12, 0, 0, 0).pack(PX4))
    unknown[7:10] = (0x42, 0x42, 0x00)  # message id 16962: not in the dialect
    cases = {
        b"garbage with no marker": "rejected_garbage",
        bytes(crc): "rejected_crc",
        bytes(flags): "rejected_bad_frame",
        bytes(unknown): "rejected_unknown_msg",
        b"\xfd\xff\x00\x00": "rejected_bad_frame",  # a stray marker: the good frame behind
    }
    for bad, reason in cases.items():
        reader = FrameReader()
        got = reader.feed(bad + good)
        assert [m.time_usec for m in got] == [4000], reason
        assert reader.counters == Counter({reason: 1}), (reason, reader.counters)


def test_fuzz_garbage_between_frames_loses_no_good_frame() -> None:
    rng = np.random.default_rng(14)
    good = _frames()
    for trial in range(40):
        pieces, sent = [], []
        for k in range(30):
            if rng.random() < 0.5:
                junk = rng.integers(0, 256, size=int(rng.integers(1, 40)), dtype=np.uint8)
                if rng.random() < 0.3:
                    junk[0] = 0xFD  # a stray marker
                pieces.append(bytes(junk))
            frame = controls_frame(4000 * (k + 1), [0.5] * 4)
            pieces.append(frame)
            sent.append(4000 * (k + 1))
        pieces.append(good[0])  # a last good frame ends a stray marker's wait
        stream = b"".join(pieces)
        reader, got = FrameReader(), []
        cuts = np.sort(rng.integers(0, len(stream), size=12))
        for a, b in zip([0, *cuts], [*cuts, len(stream)], strict=True):
            got += reader.feed(stream[a:b])
        times = [m.time_usec for m in got if m.get_msgId() == 93]
        assert times[: len(sent)] == sent, trial
        assert all(m.get_msgId() == 93 for m in got), trial  # nothing made up from junk
        assert sum(reader.counters.values()) > 0 or len(stream) == sum(map(len, good[:1])), trial


# --- one link, no socket: what PX4's frames do to the world ------------------------------


class FakeTransport(asyncio.Transport):
    def __init__(self) -> None:
        super().__init__()
        self.out = bytearray()
        self.closed = False
        self.backlog = 0  # what the kernel could not take yet

    def write(self, data: bytes | bytearray | memoryview) -> None:
        self.out += bytes(data)

    def get_write_buffer_size(self) -> int:
        return self.backlog

    def close(self) -> None:
        self.closed = True

    def is_closing(self) -> bool:
        return self.closed


def linked(n: int = 1) -> tuple[HilWorld, list[HilLink], list[FakeTransport]]:
    world, links = world_of("--ids", f"1-{n}", "--scenario", "deploy/scenarios/s1.yaml")
    transports = [FakeTransport() for _ in links]
    for link, transport in zip(links, transports, strict=True):
        assert link.accept() is link
        link.connection_made(transport)
    return world, links, transports


def test_controls_that_answer_the_last_sensor_set_the_motors() -> None:
    world, (link,), (transport,) = linked()
    world.step()
    (sensor,) = [m for m in FrameReader().feed(bytes(transport.out)) if m.get_msgId() == 107]
    assert sensor.time_usec == 4000
    link.data_received(controls_frame(4000, [0.6, 0.61, 0.62, 0.63]))
    np.testing.assert_allclose(world.physics.world.commands[0], [0.6, 0.61, 0.62, 0.63], 1e-6)
    assert link.answered_usec == 4000 and link.joined
    link.data_received(controls_frame(4000, [0.4, 0.4, 0.4, 0.4], mode=1))  # disarmed
    np.testing.assert_array_equal(world.physics.world.commands[0], 0.0)
    assert link.counters["controls"] == 1 and link.counters["controls_disarmed"] == 1


@pytest.mark.parametrize(
    ("frame", "reason"),
    [
        (controls_frame(0, [0.9] * 4), "rejected_stale"),
        (controls_frame(3999, [0.9] * 4), "rejected_stale"),
        (controls_frame(8000, [0.9] * 4), "rejected_stale"),
        (controls_frame(4000, [0.9, math.nan, 0.9, 0.9]), "rejected_nan"),
        (controls_frame(4000, [0.9, 0.9, 0.9, math.nan], mode=1), "rejected_nan"),
        (controls_frame(4000, [0.9, 0.9, 1.5, 0.9]), "rejected_out_of_range"),
        (controls_frame(4000, [-0.5, 0.9, 0.9, 0.9]), "rejected_out_of_range"),
        (controls_frame(4000, [0.9] * 4)[:-1] + b"\x00", "rejected_crc"),
        (b"\x00\x01garbage", "rejected_garbage"),
    ],
)
def test_a_refused_frame_is_counted_and_the_previous_command_stays(
    frame: bytes, reason: str
) -> None:
    world, (link,), _ = linked()
    world.step()
    link.data_received(controls_frame(4000, [0.55] * 4))
    before = world.physics.world.commands.copy()
    counted = Counter(link.counters)
    link.data_received(frame)
    np.testing.assert_array_equal(world.physics.world.commands, before)
    counted[reason] += 1
    assert link.counters == counted
    assert link.answered_usec == 4000


def test_a_px4_that_stops_reading_costs_bounded_memory() -> None:
    world, (link,), (transport,) = linked()
    world.step()
    sent = len(transport.out)
    transport.backlog = BACKLOG_MAX + 1
    for _ in range(10):
        world.step()
    assert len(transport.out) == sent and link.counters["dropped_backlog"] == 10
    transport.backlog = 0
    world.step()
    sensors = [m for m in FrameReader().feed(bytes(transport.out)) if m.get_msgId() == 107]
    assert [m.time_usec for m in sensors] == [4000, 48000]  # time went on meanwhile


def test_set_message_interval_streams_the_truth_and_every_command_is_acked() -> None:
    world, (link,), (transport,) = linked()
    asks = [
        (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 115, math.nan, mavlink.MAV_RESULT_DENIED),
        (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 115, 1e9, mavlink.MAV_RESULT_DENIED),
        (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 33, 5000, mavlink.MAV_RESULT_UNSUPPORTED),
        (mavlink.MAV_CMD_REQUEST_MESSAGE, 115, 0, mavlink.MAV_RESULT_UNSUPPORTED),
    ]
    reader = FrameReader()
    for command, p1, p2, result in asks:
        link.data_received(
            bytes(PX4.command_long_encode(1, 51, command, 0, p1, p2, 0, 0, 0, 0, 0).pack(PX4))
        )
        acks = [m for m in reader.feed(bytes(transport.out)) if m.get_type() == "COMMAND_ACK"]
        transport.out.clear()
        assert [(a.command, a.result, a.target_system) for a in acks] == [(command, result, 1)]
    for _ in range(5):
        world.step()
    kinds = Counter(m.get_type() for m in reader.feed(bytes(transport.out)))
    assert kinds == Counter({"HIL_SENSOR": 5})  # no truth until PX4 asks for it
    transport.out.clear()
    link.data_received(
        bytes(PX4.command_long_encode(1, 51, 511, 0, 115, 5000, 0, 0, 0, 0, 0).pack(PX4))
    )
    for _ in range(50):
        world.step()
    got = [m for m in reader.feed(bytes(transport.out)) if m.get_type() != "COMMAND_ACK"]
    truth = [m.time_usec for m in got if m.get_type() == "HIL_STATE_QUATERNION"]
    assert len(truth) in (40, 41)  # 200 Hz over 200 ms of steps, each after its sensor
    for i, m in enumerate(got):
        if m.get_type() == "HIL_STATE_QUATERNION":
            assert got[i - 1].get_type() == "HIL_SENSOR" and got[i - 1].time_usec == m.time_usec


def test_at_rest_the_sensors_read_gravity_up_the_field_and_the_home_altitude() -> None:
    world, _, (transport,) = linked()
    for _ in range(25):
        world.step()
    sensors = [m for m in FrameReader().feed(bytes(transport.out)) if m.get_msgId() == 107]
    assert [m.time_usec for m in sensors] == [4000 * k for k in range(1, 26)]
    last = sensors[-1]
    assert last.zacc == pytest.approx(-9.81, abs=0.5) and abs(last.xacc) < 0.5
    assert math.hypot(last.xmag, last.ymag, last.zmag) == pytest.approx(0.48, abs=0.05)
    assert last.pressure_alt == pytest.approx(HOME_ALT_AMSL_M, abs=1.0)


# --- the server over TCP loopback (simulated clock) --------------------------------------


class MiniPx4:
    """PX4 SITL's side, as little as it takes: connect, HEARTBEAT and
    SET_MESSAGE_INTERVAL(115, 5000), then read; :meth:`answer` sends HIL_ACTUATOR_CONTROLS."""

    def __init__(self, port: int, system_id: int = 1) -> None:
        self.port = port
        self.mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=1)
        self.reader = FrameReader()
        self.sensors: asyncio.Queue[Any] = asyncio.Queue()
        self.kinds: Counter[str] = Counter()
        self.writer: asyncio.StreamWriter | None = None
        self.eof = asyncio.Event()
        self._task: asyncio.Task[None] | None = None

    async def connect(self) -> None:
        for _ in range(1000):
            try:
                r, self.writer = await asyncio.open_connection("127.0.0.1", self.port)
                break
            except OSError:
                await asyncio.sleep(0.001)
        assert self.writer is not None
        self.send(self.mav.heartbeat_encode(0, 12, 0, 0, 0).pack(self.mav))
        self.send(
            self.mav.command_long_encode(1, 51, 511, 0, 115, 5000, 0, 0, 0, 0, 0).pack(self.mav)
        )
        self._task = asyncio.create_task(self._read(r))

    async def _read(self, r: asyncio.StreamReader) -> None:
        try:
            while data := await r.read(65536):
                for m in self.reader.feed(data):
                    self.kinds[m.get_type()] += 1
                    if m.get_msgId() == 107:
                        self.sensors.put_nowait(m)
        except ConnectionError:  # closed by the world while we wrote
            pass
        finally:
            self.eof.set()

    def send(self, data: bytes) -> None:
        assert self.writer is not None
        self.writer.write(data)

    def answer(
        self, time_usec: int, motors: Sequence[float] = (0.5,) * 4, mode: int = ARMED
    ) -> None:
        self.send(controls_frame(time_usec, motors, mode))

    async def sensor(self) -> Any:
        return await self.sensors.get()

    async def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
        if self._task is not None:
            await asyncio.wait_for(self._task, 5)


async def started(*argv: str) -> tuple[HilWorld, list[HilLink], list[MiniPx4], asyncio.Task[None]]:
    """A world on free ports with one connected MiniPx4 per vehicle."""
    port = free_tcp_port()
    while any(free_tcp_port() != port + k for k in range(1, 4)):  # four consecutive ports
        port = free_tcp_port()
    world, links = world_of("--hil-port", str(port), *argv)
    server = asyncio.create_task(serve_hil(world, 0.0, 5.0))
    clients = [MiniPx4(port + k, k + 1) for k in range(len(links))]
    for c in clients:
        await c.connect()
    return world, links, clients, server


async def into_lockstep(world: HilWorld, clients: list[MiniPx4]) -> list[int]:
    """Every client answers each sensor until the world is in lockstep; the last times."""
    last = [0] * len(clients)
    while not world.lockstep:
        for i, c in enumerate(clients):
            while not c.sensors.empty():
                m = c.sensors.get_nowait()
                c.answer(m.time_usec)
                last[i] = m.time_usec
        await asyncio.sleep(0.001)
    return last


async def stop(world: HilWorld, server: asyncio.Task[None], clients: list[MiniPx4]) -> None:
    world.stop()
    await asyncio.wait_for(server, 10)
    for c in clients:
        await asyncio.wait_for(c.eof.wait(), 5)  # the world closed every connection
        await c.close()


def test_lockstep_steps_exactly_once_per_answer() -> None:
    async def run() -> None:
        world, links, (px4,), server = await started("--ids", "1", "--hil-wait", "5")
        first = await px4.sensor()
        assert first.time_usec == 4000  # positive, one step in
        times = [first.time_usec]
        while not world.lockstep:  # freewheel: steps go on without answers, at real time
            m = await px4.sensor()
            times.append(m.time_usec)
            if len(times) == 10:
                px4.answer(m.time_usec)
        assert times == [4000 * k for k in range(1, len(times) + 1)]
        while not px4.sensors.empty():
            times.append((await px4.sensor()).time_usec)
        for _ in range(100):
            steps = world.steps
            await asyncio.sleep(0.2)  # the world waits for the answer (up to 5 s)
            assert world.steps == steps and px4.sensors.empty()
            px4.answer(times[-1], (0.3, 0.4, 0.5, 0.6))
            m = await px4.sensor()
            assert m.time_usec == times[-1] + 4000 and world.steps == steps + 1
            np.testing.assert_allclose(
                world.physics.world.commands[0], (0.3, 0.4, 0.5, 0.6), rtol=1e-6
            )
            times.append(m.time_usec)
        assert px4.kinds["HIL_STATE_QUATERNION"] > 0 and px4.kinds["COMMAND_ACK"] == 1
        assert links[0].counters["silent"] == 0 and not px4.reader.counters
        await stop(world, server, [px4])

    run_simulated(run(), 60.0)


@pytest.mark.parametrize(("speed", "steps_per_s"), [("1", 250), ("2", 500), ("0.5", 125)])
def test_lockstep_is_paced_to_the_speed_on_the_wall_clock(speed: str, steps_per_s: int) -> None:
    """--hil-speed F: a PX4 that answers at once still gets F x 250 steps a second of the
    loop's clock (simulated here: exact, whatever the machine's load)."""

    async def run() -> None:
        world, _, (px4,), server = await started("--ids", "1", "--hil-speed", speed)
        loop = asyncio.get_running_loop()
        while not world.lockstep:
            px4.answer((await px4.sensor()).time_usec)
        start_s, start_steps = loop.time(), world.steps
        while loop.time() - start_s < 2.0:
            px4.answer((await px4.sensor()).time_usec)  # at once
        rate = (world.steps - start_steps) / (loop.time() - start_s)
        assert rate == pytest.approx(steps_per_s, rel=0.02)
        await stop(world, server, [px4])

    run_simulated(run(), 60.0)


def test_hil_speed_0_is_parsed_and_reaches_the_world() -> None:
    world, _ = world_of("--ids", "1", "--hil-speed", "0")
    assert world.speed == 0.0
    assert world_of("--ids", "1")[0].speed == 1.0  # the default: real time


def test_a_silent_px4_is_said_once_its_motors_off_and_the_others_go_on(
    caplog: pytest.LogCaptureFixture,
) -> None:
    async def run() -> None:
        world, links, (one, two), server = await started("--ids", "1-2", "--hil-wait", "0.5")
        last = await into_lockstep(world, [one, two])
        # Vehicle 2 answers no more; vehicle 1 answers 200 more steps in lockstep.
        t = max(last)
        while not two.sensors.empty():
            two.sensors.get_nowait()
        for _ in range(200):
            m = await one.sensor()
            while m.time_usec < t:
                m = await one.sensor()
            assert m.time_usec in (t, t + 4000)
            t = m.time_usec
            one.answer(t, (0.52, 0.52, 0.52, 0.52))
        assert links[1].silent and links[1].counters["silent"] == 1
        assert links[1].counters["silent_steps"] >= 190
        np.testing.assert_array_equal(world.physics.world.commands[1], 0.0)
        np.testing.assert_allclose(world.physics.world.commands[0], 0.52, rtol=1e-6)
        assert not links[0].silent and links[0].counters["silent"] == 0
        assert two.sensors.qsize() >= 190  # vehicle 2's sensors still go out
        await stop(world, server, [one, two])

    with caplog.at_level(logging.INFO, logger="mock-px4"):
        run_simulated(run(), 120.0)
    silent = [
        r.getMessage() for r in caplog.records if "sent no HIL_ACTUATOR_CONTROLS" in r.getMessage()
    ]
    assert len(silent) == 1 and "vehicle 2 " in silent[0], silent


def test_a_silent_px4_that_answers_again_flies_again() -> None:
    async def run() -> None:
        world, links, (px4,), server = await started("--ids", "1", "--hil-wait", "0.5")
        await into_lockstep(world, [px4])
        while not links[0].silent:
            await asyncio.sleep(0.1)
        m = await px4.sensor()  # with nobody to wait for, the world runs at real time
        while not px4.sensors.empty():
            m = px4.sensors.get_nowait()
        px4.answer(links[0].last_sent_usec, (0.7,) * 4)
        await asyncio.sleep(0)
        while links[0].silent:
            px4.answer(links[0].last_sent_usec, (0.7,) * 4)
            await asyncio.sleep(0.001)
        assert links[0].counters["controls"] >= 2 and m.time_usec > 0
        np.testing.assert_allclose(world.physics.world.commands[0], 0.7, rtol=1e-6)
        await stop(world, server, [px4])

    run_simulated(run(), 120.0)


def test_a_closed_connection_is_one_line_motors_off_and_the_others_go_on(
    caplog: pytest.LogCaptureFixture,
) -> None:
    async def run() -> None:
        world, links, (one, two), server = await started("--ids", "1-2", "--hil-wait", "5")
        await into_lockstep(world, [one, two])
        await two.close()
        while not links[1].gone:
            await asyncio.sleep(0.001)
        np.testing.assert_array_equal(world.physics.world.commands[1], 0.0)
        while not one.sensors.empty():
            m = one.sensors.get_nowait()
        t = links[0].last_sent_usec
        for _ in range(50):  # lockstep on vehicle 1 alone: no wait for the one that is gone
            one.answer(t)
            m = await one.sensor()
            while m.time_usec <= t:
                m = await one.sensor()
            assert m.time_usec == t + 4000
            t = m.time_usec
        assert world.lockstep and links[1].counters["silent"] == 0
        np.testing.assert_array_equal(world.physics.world.commands[1], 0.0)
        await stop(world, server, [one])

    with caplog.at_level(logging.INFO, logger="mock-px4"):
        run_simulated(run(), 120.0)
    closed = [r.getMessage() for r in caplog.records if "closed" in r.getMessage()]
    assert len(closed) == 1 and "vehicle 2:" in closed[0], closed


def test_a_second_connection_is_refused_and_counted(caplog: pytest.LogCaptureFixture) -> None:
    async def run() -> None:
        world, links, (px4,), server = await started("--ids", "1")
        await px4.sensor()
        for _ in range(3):
            intruder = MiniPx4(px4.port)
            await intruder.connect()
            await asyncio.wait_for(intruder.eof.wait(), 5)  # closed at once
            assert intruder.kinds == Counter()
            await intruder.close()
        assert links[0].counters["refused_connections"] == 3
        assert links[0].live and not links[0].gone
        await into_lockstep(world, [px4])
        await stop(world, server, [px4])

    with caplog.at_level(logging.INFO, logger="mock-px4"):
        run_simulated(run(), 60.0)
    refused = [r.getMessage() for r in caplog.records if "second connection" in r.getMessage()]
    assert len(refused) == 1 and "vehicle 1:" in refused[0]


def test_malformed_frames_on_the_wire_are_counted_and_never_acted_on() -> None:
    async def run() -> None:
        world, links, (px4,), server = await started("--ids", "1", "--hil-wait", "5")
        await into_lockstep(world, [px4])
        await asyncio.sleep(1.0)  # the world waits (up to 5 s) for its last HIL_SENSOR's answer
        t = links[0].last_sent_usec
        px4.answer(t, (0.45,) * 4)
        await asyncio.sleep(1.0)
        assert links[0].last_sent_usec == t + 4000
        t += 4000
        bad = controls_frame(t, [0.95] * 4)
        junk = [
            b"\x01\x02\x03",
            bad[:-2] + b"\x00\x00",
            b"\xfd\x05\x80" + bad[3:],
            controls_frame(t, [math.nan] * 4),
            controls_frame(t, [1.5] * 4),
            controls_frame(t - 4000, [0.95] * 4),
        ]
        steps = world.steps
        for data in junk:
            px4.send(data)
        await asyncio.sleep(1.0)
        assert world.steps == steps  # none of them was an answer
        np.testing.assert_allclose(world.physics.world.commands[0], 0.45, rtol=1e-6)
        c = links[0].counters
        assert c["rejected_crc"] == 1 and c["rejected_bad_frame"] == 1
        assert c["rejected_nan"] == 1 and c["rejected_out_of_range"] == 1
        assert c["rejected_stale"] == 1 and c["rejected_garbage"] >= 1
        px4.answer(t, (0.46,) * 4)
        await asyncio.sleep(1.0)
        assert links[0].last_sent_usec == t + 4000 and world.steps == steps + 1
        await stop(world, server, [px4])

    run_simulated(run(), 60.0)


def test_duration_counts_simulated_time_and_ends_the_world() -> None:
    async def run() -> None:
        port = free_tcp_port()
        world, _ = world_of("--ids", "1", "--hil-port", str(port), "--duration", "0.2")
        server = asyncio.create_task(serve_hil(world, 0.2, 5.0))
        px4 = MiniPx4(port)
        await px4.connect()
        await asyncio.wait_for(px4.eof.wait(), 30)
        await asyncio.wait_for(server, 5)
        assert world.steps == 50 and px4.kinds["HIL_SENSOR"] == 50
        await px4.close()

    run_simulated(run(), 60.0)


# --- the command line -------------------------------------------------------------------


def test_px4_not_connecting_in_time_is_one_line_and_exit_2(
    caplog: pytest.LogCaptureFixture,
) -> None:
    port = free_tcp_port()
    with caplog.at_level(logging.INFO, logger="mock-px4"):
        proc = run_main(
            cli.main,
            "--ids",
            "1-2",
            "--hil-sitl",
            "--hil-port",
            port,
            "--hil-connect-timeout",
            "0.2",
        )
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.splitlines() == [
        f"mock-px4: error: hil: PX4 for vehicle 1 did not connect to tcp://127.0.0.1:{port} "
        "within 0.2 s"
    ]
    waits = [r.getMessage() for r in caplog.records if "waits for PX4" in r.getMessage()]
    assert waits == [
        f"hil: vehicle {k} waits for PX4 on tcp://127.0.0.1:{port + k - 1}" for k in (1, 2)
    ]


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["--hil-wait", "0"], ["--hil-wait"]),
        (["--hil-wait", "nan"], ["--hil-wait"]),
        (["--hil-wait", "61"], ["--hil-wait"]),
        (["--hil-connect-timeout", "-1"], ["--hil-connect-timeout"]),
        (["--hil-connect-timeout", "inf"], ["--hil-connect-timeout"]),
        (["--hil-port", "80"], ["--hil-port"]),
        (["--hil-port", "65535", "--ids", "1-2"], ["--hil-port", "65535"]),
        (["--hil-host", "example.invalid"], ["--hil-host"]),
        (["--physics-hz", "400", "--attitude-hz", "200"], ["--physics-hz", "250"]),
        (["--hil-hz", "300"], ["--hil-hz", "whole number of µs"]),
        (["--hil-hz", "2000"], ["--hil-hz", "50 to 1000"]),
        (["--hil-hz", "fast"], ["--hil-hz"]),
        (["--physics-hz", "500", "--hil-hz", "200"], ["--physics-hz", "--hil-hz 200"]),
        (["--local-port", "15000"], ["--local-port"]),
        (["--internal-mocap-hz", "50"], ["--internal-mocap-hz"]),
        (["--start", "0,0,0"], ["--start"]),  # two vehicles, one start
    ],
)
def test_bad_hil_options_are_one_line_and_exit_2(argv: list[str], words: list[str]) -> None:
    ids = [] if "--ids" in argv else ["--ids", "1-2"]
    proc = run_main(cli.main, "--hil-sitl", *ids, *argv)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    (line,) = proc.stderr.splitlines()
    assert line.startswith("mock-px4: error: ")
    for word in words:
        assert word in line, line


def test_hil_options_are_parsed() -> None:
    args = cli.build_parser().parse_args(
        [
            "--id",
            "3",
            "--hil-sitl",
            "--hil-host",
            "::1",
            "--hil-port",
            "5000",
            "--hil-connect-timeout",
            "2.5",
            "--hil-wait",
            "0.01",
        ]
    )
    assert (args.hil_sitl, args.hil_host, args.hil_port) == (True, "::1", 5000)
    assert (args.hil_connect_timeout, args.hil_wait) == (2.5, 0.01)
    _, (link,) = cli.build_hil(args)
    assert link.url == "tcp://::1:5002" and link.system_id == 3


@pytest.mark.slow
def test_the_process_waits_then_says_px4_did_not_connect() -> None:
    port = free_tcp_port()
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "mock_px4.cli",
            "--id",
            "1",
            "--hil-sitl",
            "--hil-port",
            str(port),
            "--hil-connect-timeout",
            "0.5",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == [
        f"mock-px4: hil: vehicle 1 waits for PX4 on tcp://127.0.0.1:{port}",
        f"mock-px4: error: hil: PX4 for vehicle 1 did not connect to tcp://127.0.0.1:{port} "
        "within 0.5 s",
    ]


def test_a_port_in_use_is_one_line_and_exit_2() -> None:
    port = free_tcp_port()
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", port))
        taken.listen()
        proc = run_main(cli.main, "--id", "1", "--hil-sitl", "--hil-port", port)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.splitlines() == [
        f"mock-px4: error: hil: vehicle 1: cannot listen on tcp://127.0.0.1:{port} "
        "(Address already in use)"
    ]


def test_a_failing_physics_stops_the_world_in_one_line() -> None:
    async def run() -> None:
        world, links, (px4,), server = await started("--ids", "1")
        await px4.sensor()

        def broken(t_end: float, then: Any = None) -> None:
            raise FloatingPointError("the plant diverged")

        world.physics.advance_to = broken  # type: ignore[method-assign]
        with pytest.raises(HilWorldError, match=r"the physics failed at t = .* the plant diverged"):
            await asyncio.wait_for(server, 10)
        await asyncio.wait_for(px4.eof.wait(), 5)  # every connection closed
        assert links[0].gone
        await px4.close()

    run_simulated(run(), 60.0)
