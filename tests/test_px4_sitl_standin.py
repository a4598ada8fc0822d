"""The PX4 SITL stand-in itself (``tests/px4_sitl_standin.py``), against hand-made frames
on a socket pair: that it decodes as strictly as PX4 does (and counts each rule broken
under its reason, taking nothing from the bad frame) and keeps PX4's side of lockstep.
Without this the conformance suite could pass against a world that PX4 would refuse."""

from __future__ import annotations

import socket
import threading
from collections.abc import Iterator
from typing import Any

import pytest
from pymavlink.dialects.v10 import common as mav1
from pymavlink.dialects.v20 import common as mav2

from tests.px4_sitl_standin import (
    MAVLINK2_MAGIC,
    Px4SitlStandin,
    StandinError,
    WorldClosed,
)

WORLD = mav2.MAVLink(None, srcSystem=1, srcComponent=51)
WORLD_V1 = mav1.MAVLink(None, srcSystem=1, srcComponent=51)
FULL = 0x1BFF


def sensor(t: int, mask: int = FULL, sid: int = 0, **kw: float) -> bytes:
    v: dict[str, float] = {
        "xacc": 0.0,
        "yacc": 0.0,
        "zacc": -9.81,
        "xgyro": 0.0,
        "ygyro": 0.0,
        "zgyro": 0.0,
        "xmag": 0.2,
        "ymag": 0.0,
        "zmag": 0.43,
        "abs_pressure": 955.0,
        "diff_pressure": 0.0,
        "pressure_alt": 488.0,
        "temperature": 11.8,
    }
    v.update(kw)
    msg = WORLD.hil_sensor_encode(t, *v.values(), mask, sid)
    out: bytes = msg.pack(WORLD)
    return out


def truth(t: int, q: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)) -> bytes:
    msg = WORLD.hil_state_quaternion_encode(
        t, q, 0.0, 0.0, 0.0, 473977420, 85455940, 488000, 0, 0, 0, 0, 0, 0, 0, 9810
    )
    out: bytes = msg.pack(WORLD)
    return out


class Pair:
    """The stand-in on one end of a socket pair, the test as the world on the other."""

    def __init__(self, **kw: Any) -> None:
        self.world, theirs = socket.socketpair()
        self.world.settimeout(5.0)
        self.standin = Px4SitlStandin(**kw)
        self.standin.sock = theirs
        self.parser = mav2.MAVLink(None)
        self.parser.robust_parsing = True

    def send(self, *frames: bytes) -> None:
        for f in frames:
            self.world.sendall(f)

    def received(self) -> list[Any]:
        """What the stand-in sent so far (frames)."""
        self.world.setblocking(False)
        data = b""
        try:
            while chunk := self.world.recv(65536):
                data += chunk
        except BlockingIOError:
            pass
        self.world.setblocking(True)
        return list(self.parser.parse_buffer(data) or [])

    def close(self) -> None:
        self.world.close()
        self.standin.close()


@pytest.fixture
def pair() -> Iterator[Pair]:
    p = Pair(boot_ticks=2)
    yield p
    p.close()


def test_a_full_frame_is_taken_with_pressures_in_pascal(pair: Pair) -> None:
    pair.send(sensor(4000, abs_pressure=954.6, diff_pressure=1.5))
    s = pair.standin.next_tick(2.0)
    assert s.time_usec == 4000 and s.accel == pytest.approx((0.0, 0.0, -9.81))
    assert s.pressure_pa == pytest.approx(95460.0, abs=0.01)
    assert s.pressure_alt_m == pytest.approx(488.0) and s.temperature_c == pytest.approx(11.8)
    assert s.diff_pressure_pa is None  # 0x400 not set: PX4 takes no airspeed
    assert not pair.standin.record.rejections


@pytest.mark.parametrize(
    ("mask", "reason", "missing"),
    [
        (0x1FF | 0x200, "partial_baro", "pressure_pa"),  # abs_pressure alone: never used
        (0x1FF | 0x200 | 0x800, "partial_baro", "pressure_pa"),  # without temperature
        (0x3 | 0x38 | 0x1C0 | 0x1A00, "partial_accel", "accel"),
        (0x7 | 0x18 | 0x1C0 | 0x1A00, "partial_gyro", "gyro"),
        (0x7 | 0x38 | 0x140 | 0x1A00, "partial_mag", "mag"),
    ],
)
def test_a_partial_group_is_counted_and_not_used(
    pair: Pair, mask: int, reason: str, missing: str
) -> None:
    pair.send(sensor(4000, mask))
    s = pair.standin.next_tick(2.0)
    assert getattr(s, missing) is None
    assert pair.standin.record.rejections == {reason: 1}


@pytest.mark.parametrize(
    ("frame", "reason"),
    [
        (sensor(8000, zacc=-17.0 * 9.80665), "accel_range"),
        (sensor(8000, xgyro=36.0), "gyro_range"),  # 2063 °/s
        (sensor(8000, ymag=float("nan")), "not_finite"),
        (sensor(4000), "time_not_increasing"),  # repeated time_usec
        (sensor(3000), "time_not_increasing"),
        (sensor(8000, sid=3), "id_out_of_range"),  # accel/gyro ids 0..2
        (sensor(8000, 0x1C0, sid=2), "id_out_of_range"),  # mag ids 0..1
        (
            WORLD_V1.hil_sensor_encode(
                8000, 0, 0, -9.81, 0, 0, 0, 0.2, 0, 0.4, 955, 0, 488, 12, FULL
            ).pack(WORLD_V1),
            "mavlink1",
        ),
        (truth(4000, (0.9, 0.0, 0.0, 0.0)), "quaternion_not_unit"),
    ],
)
def test_a_bad_frame_is_counted_and_takes_no_tick(pair: Pair, frame: bytes, reason: str) -> None:
    pair.send(sensor(4000))
    pair.standin.next_tick(2.0)
    pair.send(frame, sensor(8000))
    s = pair.standin.next_tick(2.0)
    rec = pair.standin.record
    assert s.time_usec == 8000 and len(rec.ticks) == 2
    assert rec.rejections == {reason: 1}
    assert not rec.truth and not rec.other_sensors


def test_a_bad_crc_is_counted(pair: Pair) -> None:
    frame = bytearray(sensor(8000))
    frame[-1] ^= 0xFF
    pair.send(sensor(4000), bytes(frame), sensor(12000))
    pair.standin.next_tick(2.0)
    assert pair.standin.next_tick(2.0).time_usec == 12000
    assert pair.standin.record.rejections["bad_frame"] == 1


def test_time_zero_and_a_wrong_step_are_counted(pair: Pair) -> None:
    pair.send(sensor(0), sensor(4000), sensor(12000))
    assert pair.standin.next_tick(2.0).time_usec == 4000
    assert pair.standin.next_tick(2.0).time_usec == 12000  # taken, as PX4 would
    assert pair.standin.record.rejections == {"time_not_positive": 1, "time_step": 1}


def test_secondary_ids_in_range_are_no_tick(pair: Pair) -> None:
    pair.send(sensor(4000, 0x3F, sid=2), sensor(4000, 0x1C0, sid=1), sensor(4000))
    assert pair.standin.next_tick(2.0).id == 0
    rec = pair.standin.record
    assert len(rec.other_sensors) == 2 and len(rec.ticks) == 1 and not rec.rejections


def test_frames_split_across_reads_are_decoded(pair: Pair) -> None:
    data = sensor(4000) + truth(4000) + sensor(8000)
    for i in range(0, len(data), 7):  # frames split across reads anywhere
        pair.world.sendall(data[i : i + 7])
    assert pair.standin.next_tick(2.0).time_usec == 4000
    assert pair.standin.next_tick(2.0).time_usec == 8000
    rec = pair.standin.record
    assert len(rec.truth) == 1 and rec.truth[0].after_tick == 0 and rec.truth[0].alt_m == 488.0


def test_lockstep_contract_of_the_replies(pair: Pair) -> None:
    st = pair.standin
    pair.send(sensor(4000), sensor(8000), sensor(12000))
    st.next_tick(2.0)
    with pytest.raises(StandinError, match="boot"):
        st.answer([0.5] * 4, armed=True)  # PX4 is still booting
    st.next_tick(2.0)
    st.next_tick(2.0)
    st.answer([0.5, 0.6, 0.7, 0.8], armed=True)
    with pytest.raises(StandinError, match="twice"):
        st.answer([0.5] * 4, armed=True)
    pair.send(sensor(16000))
    st.next_tick(2.0)
    st.answer([0.5] * 4, armed=False)
    pair.send(sensor(20000))
    st.next_tick(2.0)
    pair.send(sensor(24000))
    with pytest.raises(StandinError, match="not answered"):
        st.next_tick(2.0)  # the reply to 20000 is owed
    got = [m for m in pair.received() if m.get_type() == "HIL_ACTUATOR_CONTROLS"]
    assert [m.time_usec for m in got] == [12000, 16000]
    assert [m.flags for m in got] == [1, 1] and [m.mode for m in got] == [129, 1]
    assert list(got[0].controls[:4]) == pytest.approx([0.5, 0.6, 0.7, 0.8])
    assert list(got[1].controls) == [0.0] * 16  # disarmed: all zero, as PX4 sends
    assert all(m.get_msgbuf()[0] == MAVLINK2_MAGIC for m in got)


def test_drop_and_stop_send_nothing_and_owe_nothing() -> None:
    p = Pair(boot_ticks=0, drop={1})
    try:
        p.send(sensor(4000), sensor(8000), sensor(12000), sensor(16000))
        for _ in range(2):
            p.standin.next_tick(2.0)
            p.standin.answer([0.1] * 4, armed=True)
        p.standin.stop_answering()
        p.standin.next_tick(2.0)
        p.standin.answer([0.1] * 4, armed=True)
        p.standin.next_tick(2.0)
        got = [m.time_usec for m in p.received() if m.get_type() == "HIL_ACTUATOR_CONTROLS"]
        assert got == [4000]
    finally:
        p.close()


def test_a_held_reply_sees_a_world_that_did_not_wait() -> None:
    p = Pair(boot_ticks=0, delay_s={0: 0.01})
    try:
        p.send(sensor(4000))
        p.standin.next_tick(2.0)
        p.send(sensor(8000))  # the world steps before the reply
        p.standin.answer([0.1] * 4, armed=True)
        assert p.standin.record.stepped_without_reply == 1
        assert p.standin.next_tick(2.0).time_usec == 8000  # the early tick is still read
    finally:
        p.close()


def test_eof_is_reported(pair: Pair) -> None:
    pair.send(sensor(4000))
    pair.world.close()
    pair.standin.next_tick(2.0)
    with pytest.raises(WorldClosed):
        pair.standin.next_tick(2.0)


@pytest.mark.slow  # one real second: PX4's receive timeout
def test_a_silent_second_is_a_poll_timeout(pair: Pair) -> None:
    with pytest.raises(StandinError, match="no HIL_SENSOR"):
        pair.standin.next_tick(1.3)
    assert pair.standin.record.poll_timeouts == 1


def test_connect_sends_heartbeat_and_the_truth_request_then_waits() -> None:
    server = socket.create_server(("127.0.0.1", 0))
    port = server.getsockname()[1]
    got: list[bytes] = []

    def accept() -> None:
        conn, _ = server.accept()
        conn.settimeout(0.3)  # then silence: nothing more before the first HIL_SENSOR
        data = b""
        try:
            while chunk := conn.recv(4096):
                data += chunk
        except TimeoutError:
            pass
        finally:
            got.append(data)
            conn.close()

    thread = threading.Thread(target=accept, daemon=True)
    thread.start()
    st = Px4SitlStandin(sysid=3)
    try:
        st.connect("127.0.0.1", port, 5.0)
        nodelay = st.sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY)  # type: ignore[union-attr]
        thread.join(5.0)
    finally:
        st.close()
        server.close()
    assert nodelay
    parser = mav2.MAVLink(None)
    msgs = parser.parse_buffer(got[0]) or []
    assert [m.get_type() for m in msgs] == ["HEARTBEAT", "COMMAND_LONG"]
    hb, cmd = msgs
    assert (hb.autopilot, hb.type, hb.base_mode) == (12, 0, 0)
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (3, 1)
    assert cmd.command == mav2.MAV_CMD_SET_MESSAGE_INTERVAL
    assert (cmd.param1, cmd.param2) == (115.0, 5000.0)


def test_connect_gives_up_after_its_bound() -> None:
    server = socket.create_server(("127.0.0.1", 0))
    port = server.getsockname()[1]
    server.close()  # nobody listens
    st = Px4SitlStandin()
    with pytest.raises(StandinError, match="no simulator accepted"):
        st.connect("127.0.0.1", port, 0.05)
    assert st.sock is None
