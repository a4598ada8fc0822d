"""Bad MAVLink input against the mock (issue 13): each datagram parsed on its own, peers
only after a valid frame for this system (a bounded set), every commanded number
range-checked; and a seeded fuzz of datagrams asserting that promise.

Most tests hand datagrams to :meth:`MockPx4.datagram_received` of an endpoint whose
transport is a recorder (the same code path as the socket, synchronous, no clock); the
physics stands still (lockstep, no step granted). One test goes over real loopback UDP."""

from __future__ import annotations

import asyncio
import copy
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from flightapp.config import load_scenario
from mock_px4 import failure
from mock_px4.autopilot import Mode
from mock_px4.endpoint import (
    INTERVAL_MAX_US,
    PEERS_MAX,
    POSITION_MAX_M,
    TAKEOFF_ALT_MAX_M,
    MockPx4,
    mavlink,
    parse_datagram,
)
from mock_px4.vehicle import MockVehicle, MockVehicleConfig, attitude_law
from tests.mavlink_gcs import Gcs
from tests.support import free_udp_port, run_simulated

ROOT = Path(__file__).resolve().parents[1]
M = mavlink
SID = 3
GCS = ("127.0.0.1", 40_001)  # a ground station's address (nothing is sent on a socket)
REMOTE_PORT = 40_000
NAN, INF = math.nan, math.inf
ARM, TAKEOFF, LAND = M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_LAND
SET_MODE, INTERVAL = M.MAV_CMD_DO_SET_MODE, M.MAV_CMD_SET_MESSAGE_INTERVAL
INJECT, REQUEST = M.MAV_CMD_INJECT_FAILURE, M.MAV_CMD_REQUEST_MESSAGE
HB, ATT, IMU = M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_HIGHRES_IMU
POSCTL = (129.0, 3.0, 0.0)


class _Recorder:
    """Stands in for the endpoint's UDP transport: what it sent, and to whom."""

    def __init__(self) -> None:
        self.sent: list[tuple[bytes, tuple[str, int]]] = []

    def sendto(self, data: bytes, addr: tuple[str, int]) -> None:
        self.sent.append((data, addr))

    def close(self) -> None:
        pass

    def messages(self, addr: tuple[str, int] = GCS) -> list[Any]:
        rx = mavlink.MAVLink(None)
        return [m for d, a in self.sent if a == addr for m in parse_datagram(rx, d)[0]]


_VEHICLE: list[MockVehicle] = []


def _vehicle() -> MockVehicle:
    if not _VEHICLE:  # the scenario's loading is the slow part: once per session
        scenario = load_scenario(ROOT / "deploy" / "scenarios" / "p1.yaml")
        _VEHICLE.append(
            MockVehicle(scenario.vehicle, attitude_law(scenario, "fntsmc"), MockVehicleConfig())
        )
    return copy.deepcopy(_VEHICLE[0])


def _mock(armable: bool = True, failure_en: bool = True) -> tuple[MockPx4, _Recorder]:
    """A lockstep endpoint on a recorder; ``armable``: PX4 has a local position (the clock
    stands still, so it stays fresh); ``failure_en``: SYS_FAILURE_EN = 1, so that an
    injection is refused for its numbers, not for the parameter."""
    mock = MockPx4(SID, _vehicle(), remote_port=REMOTE_PORT, lockstep=True)
    recorder = _Recorder()
    mock.sink.transport = recorder  # type: ignore[assignment]
    if armable:
        mock.logic.vision_received(mock.now)
    if failure_en:
        assert mock.logic.set_param("SYS_FAILURE_EN", 1.0)
    return mock, recorder


_TX = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)


def long_frame(command: int, *params: float, target: int = SID) -> bytes:
    p = [*params, *([0.0] * (7 - len(params)))]
    return bytes(_TX.command_long_encode(target, 1, command, 0, *p).pack(_TX))


def command(
    mock: MockPx4, rec: _Recorder, cmd: int, *params: float, addr: tuple[str, int] = GCS
) -> int:
    """One COMMAND_LONG from ``addr``; its one COMMAND_ACK's result."""
    rec.sent.clear()
    mock.datagram_received(long_frame(cmd, *params), addr)
    acks = [m for m in rec.messages(addr) if m.get_type() == "COMMAND_ACK"]
    assert len(acks) == 1 and acks[0].command == cmd, acks
    return int(acks[0].result)


def state(mock: MockPx4) -> dict[str, Any]:
    """Everything a bad input must leave as it was."""
    logic = mock.logic
    return {
        "armed": logic.armed,
        "mode": logic.mode,
        "landed": logic.landed,
        "setpoint": logic.setpoint,
        "params": dict(logic.params),
        "rates": dict(mock.rates.rates),
        "faults": list(mock.faults),
        "link_up": mock.link_up(),
        "x": mock.vehicle.x.tolist(),
        "estimate": (mock.firmware.estimator.valid, repr(mock.est_pos.tolist())),  # NaN
        "peers": mock.peers,
    }


def frame_of(kind: str) -> bytes:
    """One valid frame of each kind the garbage below is made from."""
    frames = {
        "disarm": long_frame(ARM, 0.0),
        "arm": long_frame(ARM, 1.0),
        "land": long_frame(LAND),
        "heartbeat": bytes(_TX.heartbeat_encode(6, 8, 0, 0, 0).pack(_TX)),
        "param": bytes(
            _TX.param_set_encode(SID, 1, b"GF_ACTION", 2.0, M.MAV_PARAM_TYPE_REAL32).pack(_TX)
        ),
    }
    return frames[kind]


# --- class 2: each datagram on its own -------------------------------------------------


def _garbage_cases() -> Iterator[tuple[str, bytes, str]]:
    arm = frame_of("arm")
    yield "lone 0xFD", b"\xfd", "bad_frame"
    yield "lone 0xFE (MAVLink 1)", b"\xfe", "bad_frame"
    yield "0xFD and a length", b"\xfd\x21", "bad_frame"
    for cut in (3, 10, len(arm) - 1):
        yield f"ARM cut to {cut} bytes", arm[:cut], "bad_frame"
    yield "ARM with a wrong checksum", arm[:-1] + bytes([arm[-1] ^ 0x5A]), "crc"
    yield "ARM with a flipped payload byte", arm[:12] + bytes([arm[12] ^ 1]) + arm[13:], "crc"
    yield "unknown incompat flags", arm[:2] + b"\x80" + arm[3:], "bad_frame"
    yield "a header claiming 255 bytes", b"\xfd\xff\x00\x00\x00\xff\x01\x4c\x01\x00", "bad_frame"
    yield "one garbage byte", b"\x00", "bad_prefix"
    yield "text", b"hello, autopilot", "bad_prefix"
    unknown = bytearray(arm)
    unknown[7:10] = (0xFFFFFF).to_bytes(3, "little")  # a message id no dialect has
    yield "an unknown message id", bytes(unknown), "unknown_msg"


@pytest.mark.parametrize(("data", "reason"), [c[1:] for c in _garbage_cases()],
                         ids=[c[0] for c in _garbage_cases()])  # fmt: skip
def test_garbage_is_counted_per_datagram_and_the_next_request_is_answered(
    data: bytes, reason: str
) -> None:
    mock, rec = _mock()
    before = state(mock)
    mock.datagram_received(data, GCS)
    c = mock.counters
    assert c[f"rejected_{reason}"] >= 1 and c["rejected_datagram"] == 1, dict(c)
    assert rec.sent == [] and state(mock) == before  # no answer, no peer, nothing changed
    # The very next datagram is a DISARM then a LAND of an armed vehicle: both act.
    assert command(mock, rec, ARM, 1.0) == M.MAV_RESULT_ACCEPTED and mock.logic.armed
    mock.datagram_received(data, GCS)
    assert command(mock, rec, LAND) == M.MAV_RESULT_ACCEPTED
    assert mock.logic.mode is Mode.AUTO_LAND
    mock.datagram_received(data, GCS)
    assert command(mock, rec, ARM, 0.0) == M.MAV_RESULT_ACCEPTED and not mock.logic.armed
    assert mock.counters["rejected_datagram"] == 3


@pytest.mark.parametrize(
    "prefix",
    [b"\xfd", b"\xfe", b"\x00\x01\x02", frame_of("arm")[:7], frame_of("heartbeat")[:-2]],
    ids=["0xFD", "0xFE", "junk", "a truncated ARM", "a heartbeat without its CRC"],
)
def test_a_valid_frame_behind_garbage_in_the_same_datagram_is_found(prefix: bytes) -> None:
    mock, rec = _mock()
    assert command(mock, rec, ARM, 1.0) == M.MAV_RESULT_ACCEPTED
    rec.sent.clear()
    mock.datagram_received(prefix + frame_of("disarm") + b"\x00\x00", GCS)
    acks = [m for m in rec.messages() if m.get_type() == "COMMAND_ACK"]
    assert [a.result for a in acks] == [M.MAV_RESULT_ACCEPTED] and not mock.logic.armed
    assert mock.counters["rejected_datagram"] == 0


def test_frames_of_one_datagram_all_count_and_nothing_is_carried_over() -> None:
    mav = mavlink.MAVLink(None)
    two = frame_of("heartbeat") + frame_of("param")
    assert [m.get_type() for m in parse_datagram(mav, two)[0]] == ["HEARTBEAT", "PARAM_SET"]
    # pymavlink's stream parser, fed the same two datagrams, loses the second's frame:
    stream = mavlink.MAVLink(None)
    stream.robust_parsing = True
    assert stream.parse_buffer(frame_of("arm")[:10]) is None
    lost = stream.parse_buffer(frame_of("disarm")) or []
    assert not any(m.get_type() == "COMMAND_LONG" for m in lost)
    assert parse_datagram(mav, frame_of("arm")[:10]) == ([], ["bad_frame"])
    assert [m.get_type() for m in parse_datagram(mav, frame_of("disarm"))[0]] == ["COMMAND_LONG"]


def test_after_garbage_bursts_disarm_and_land_are_acked_and_acted_on_over_udp() -> None:
    """Over real loopback UDP, 20 times: a burst of garbage datagrams (truncated frames,
    lone 0xFD, random bytes), then LAND, another burst, then DISARM; each is acked ACCEPTED
    and acted on, every time. And a refused SET_MESSAGE_INTERVAL(HEARTBEAT, 10³⁰ µs)
    leaves the heartbeat beating."""

    async def run() -> None:
        gcs_port, mock_port = free_udp_port(), free_udp_port()
        mock = MockPx4(SID, _vehicle(), local_port=mock_port, remote_port=gcs_port,
                       clock=asyncio.get_running_loop().time, lockstep=True)  # fmt: skip
        gcs = Gcs(gcs_port, mock_port)
        await gcs.start()
        await mock.start()
        rng = np.random.default_rng(20)
        arm, land = frame_of("arm"), frame_of("land")
        try:
            mock.logic.vision_received(mock.now)  # the clock stands still: it stays fresh

            def burst() -> None:
                for _ in range(10):
                    pick = int(rng.integers(3))
                    if pick == 0:
                        raw = (arm, land)[int(rng.integers(2))]
                        gcs.send_raw(raw[: int(rng.integers(1, len(raw)))])
                    elif pick == 1:
                        gcs.send_raw(b"\xfd")
                    else:
                        n = int(rng.integers(1, 100))
                        gcs.send_raw(rng.integers(0, 256, n, dtype=np.uint8).tobytes())

            acted = 0
            for _ in range(20):
                assert await gcs.command(SID, SET_MODE, *POSCTL) == M.MAV_RESULT_ACCEPTED
                assert await gcs.command(SID, ARM, 1.0) == M.MAV_RESULT_ACCEPTED
                burst()
                assert await gcs.command(SID, LAND) == M.MAV_RESULT_ACCEPTED
                landing = mock.logic.mode is Mode.AUTO_LAND
                burst()
                assert await gcs.command(SID, ARM, 0.0) == M.MAV_RESULT_ACCEPTED
                acted += landing and not mock.logic.armed
            assert acted == 20
            assert mock.counters["rejected_datagram"] == 400, dict(mock.counters)
            result = await gcs.command(SID, INTERVAL, HB, 1e30)
            assert result == M.MAV_RESULT_DENIED
            gcs.inbox.clear()
            await gcs.wait_for("HEARTBEAT", timeout_s=2.5)  # PX4 keeps its heartbeat
        finally:
            await mock.stop()
            gcs.close()

    run_simulated(run(), 120.0)


# --- class 3: peers ---------------------------------------------------------------------


def _telemetry_destinations(mock: MockPx4, rec: _Recorder) -> set[tuple[str, int]]:
    rec.sent.clear()
    with mock.sink.packed():
        mock._send_once(ATT)
        mock._send_once(HB)
    return {addr for _, addr in rec.sent}


def test_garbage_from_1000_ports_makes_no_peer() -> None:
    mock, rec = _mock()
    before = state(mock)
    kinds = [b"\x00", b"\xfd", frame_of("arm")[:9], frame_of("heartbeat")[:-1] + b"\x00"]
    for port in range(1000):
        mock.datagram_received(kinds[port % 4], ("127.0.0.1", 20_000 + port))
    assert mock.counters["rejected_datagram"] == 1000 and mock.counters["peer_added"] == 0
    assert state(mock) == before and rec.sent == []
    remote = ("127.0.0.1", REMOTE_PORT)
    assert mock.peers == [remote] and _telemetry_destinations(mock, rec) == {remote}


@pytest.mark.parametrize(
    ("frame", "peer"),
    [
        (long_frame(REQUEST, 148, target=99), False),  # for another system
        (frame_of("heartbeat"), True),  # no target
        (long_frame(REQUEST, 148, target=SID), True),
        (long_frame(REQUEST, 148, target=0), True),  # broadcast
        (bytes(_TX.param_request_list_encode(7, 1).pack(_TX)), False),
    ],
    ids=["other system", "heartbeat", "this system", "broadcast", "param list for 7"],
)
def test_a_sender_is_a_peer_only_after_a_valid_frame_for_this_system(
    frame: bytes, peer: bool
) -> None:
    mock, rec = _mock()
    station = ("127.0.0.1", 41_000)
    mock.datagram_received(frame, station)
    assert (station in mock.peers) is peer and mock.counters["peer_added"] == int(peer)
    assert (station in _telemetry_destinations(mock, rec)) is peer


def test_the_peer_set_is_bounded_and_the_least_recently_heard_leaves() -> None:
    mock, rec = _mock()
    stations = [("127.0.0.1", 42_000 + k) for k in range(PEERS_MAX + 5)]
    for k, station in enumerate(stations):
        mock.datagram_received(frame_of("heartbeat"), station)
        if k >= 1:  # the first keeps talking: always the most recently heard but one
            mock.datagram_received(frame_of("heartbeat"), stations[0])
    remote = ("127.0.0.1", REMOTE_PORT)
    assert len(mock.peers) == PEERS_MAX + 1 and mock.peers[0] == remote
    assert mock.counters["peer_evicted"] == 5 and mock.counters["peer_added"] == PEERS_MAX + 5
    kept = set(mock.peers)
    assert stations[0] in kept and stations[-1] in kept
    assert not kept & set(stations[1:6])  # the five heard least recently
    assert _telemetry_destinations(mock, rec) == kept


# --- class 4: every number range-checked --------------------------------------------------

LINK, GYRO, ACCEL = (
    M.FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL,
    M.FAILURE_UNIT_SENSOR_GYRO,
    M.FAILURE_UNIT_SENSOR_ACCEL,
)
MOTOR, OFF, GARBAGE = M.FAILURE_UNIT_SYSTEM_MOTOR, M.FAILURE_TYPE_OFF, M.FAILURE_TYPE_GARBAGE
WRONG, STUCK = M.FAILURE_TYPE_WRONG, M.FAILURE_TYPE_STUCK
DENIED, FAILED = M.MAV_RESULT_DENIED, M.MAV_RESULT_FAILED
REFUSED: list[tuple[str, int, tuple[float, ...], int]] = [
    # MAV_CMD_INJECT_FAILURE: durations, magnitudes, units, instances
    ("link cut for 1e30 s", INJECT, (LINK, OFF, 0, 1e30), DENIED),
    ("link cut beyond its maximum", INJECT, (LINK, OFF, 0, failure.LINK_OUTAGE_MAX_S + 1), DENIED),
    ("link cut for inf s", INJECT, (LINK, OFF, 0, INF), DENIED),
    ("link cut for -1 s", INJECT, (LINK, OFF, 0, -1.0), DENIED),
    ("link cut until cleared", INJECT, (LINK, OFF, 0, NAN), DENIED),
    ("IMU noise x 1e30", INJECT, (ACCEL, GARBAGE, 0, 5.0, 1e30), DENIED),
    ("IMU noise x inf", INJECT, (GYRO, GARBAGE, 0, 5.0, INF), DENIED),
    ("IMU noise x -3", INJECT, (GYRO, GARBAGE, 0, 5.0, -3.0), DENIED),
    ("IMU noise above its maximum", INJECT,
     (GYRO, GARBAGE, 0, 5.0, failure.IMU_NOISE_GAIN_MAX * 2), DENIED),
    ("IMU frozen for 1e30 s", INJECT, (GYRO, STUCK, 0, 1e30), DENIED),
    ("IMU frozen for an hour and a second", INJECT,
     (GYRO, STUCK, 0, failure.DURATION_MAX_S + 1), DENIED),
    ("a motor losing 150 %", INJECT, (MOTOR, WRONG, 2, 5.0, 1.5), DENIED),
    ("motor 5 of 4", INJECT, (MOTOR, OFF, 5), DENIED),
    ("motor 2.5", INJECT, (MOTOR, OFF, 2.5), DENIED),
    ("unit NaN", INJECT, (NAN, OFF), DENIED),
    ("unit 1e30", INJECT, (1e30, OFF), DENIED),
    ("type -1", INJECT, (GYRO, -1.0), DENIED),
    ("an unknown unit", INJECT, (M.FAILURE_UNIT_SENSOR_BARO, OFF), M.MAV_RESULT_UNSUPPORTED),
    # SET_MESSAGE_INTERVAL
    ("HEARTBEAT every 1e30 us", INTERVAL, (HB, 1e30), DENIED),
    ("HEARTBEAT every 2 s (PX4: never)", INTERVAL, (HB, 2e6), FAILED),
    ("HEARTBEAT off (PX4: never)", INTERVAL, (HB, -1.0), FAILED),
    ("ATTITUDE every 1e30 us", INTERVAL, (ATT, 1e30), DENIED),
    ("ATTITUDE beyond the longest interval", INTERVAL, (ATT, INTERVAL_MAX_US * 2), DENIED),
    ("ATTITUDE every -inf us", INTERVAL, (ATT, -INF), DENIED),
    ("ATTITUDE every NaN us", INTERVAL, (ATT, NAN), DENIED),
    ("message id 1e30", INTERVAL, (1e30, 1000.0), DENIED),
    ("message id -5", INTERVAL, (-5.0, 1000.0), DENIED),
    ("message id 30.5", INTERVAL, (30.5, 1000.0), DENIED),
    ("a message the mock does not stream", INTERVAL, (12_345, 1000.0), FAILED),
    # arming, modes, takeoff, requests
    ("ARM 1e30", ARM, (1e30,), DENIED),
    ("ARM NaN", ARM, (NAN,), DENIED),
    ("ARM 0.5", ARM, (0.5,), DENIED),
    ("ARM -inf", ARM, (-INF,), DENIED),
    ("mode 1e30", SET_MODE, (129.0, 1e30, 0.0), DENIED),
    ("mode -1", SET_MODE, (129.0, -1.0, 0.0), DENIED),
    ("mode 6.5", SET_MODE, (129.0, 6.5, 0.0), DENIED),
    ("base mode inf", SET_MODE, (INF, 3.0, 0.0), DENIED),
    ("an unknown mode", SET_MODE, (129.0, 9.0, 0.0), M.MAV_RESULT_UNSUPPORTED),
    ("take off to 1e30 m", TAKEOFF, (NAN,) * 6 + (1e30,), DENIED),
    ("take off to -1 m", TAKEOFF, (NAN,) * 6 + (-1.0,), DENIED),
    ("take off to inf m", TAKEOFF, (NAN,) * 6 + (INF,), DENIED),
    ("take off above the maximum", TAKEOFF, (NAN,) * 6 + (TAKEOFF_ALT_MAX_M + 1,), DENIED),
    ("request message NaN", REQUEST, (NAN,), DENIED),
    ("request message -1", REQUEST, (-1.0,), DENIED),
    ("request message 1e30", REQUEST, (1e30,), DENIED),
    ("an unknown command with inf", 31_999, (INF, NAN, 1e30), M.MAV_RESULT_UNSUPPORTED),
]  # fmt: skip


@pytest.mark.parametrize(("cmd", "params", "result"), [r[1:] for r in REFUSED],
                         ids=[r[0] for r in REFUSED])  # fmt: skip
def test_out_of_range_commands_are_refused_and_change_nothing(
    cmd: int, params: tuple[float, ...], result: int
) -> None:
    """Each refused with its MAV_RESULT and counted; the vehicle (armed, so that a takeoff
    is refused for its altitude alone), parameters, streams and faults as they were."""
    mock, rec = _mock()
    assert command(mock, rec, ARM, 1.0) == M.MAV_RESULT_ACCEPTED
    before = state(mock)
    assert command(mock, rec, cmd, *params) == result
    name = {DENIED: "denied", FAILED: "failed", M.MAV_RESULT_UNSUPPORTED: "unsupported"}[result]
    assert mock.counters[f"command_{name}"] == 1
    assert state(mock) == before
    assert command(mock, rec, REQUEST, 148.0) == M.MAV_RESULT_ACCEPTED  # still answering


@pytest.mark.parametrize(
    ("cmd", "params", "check"),
    [
        (INJECT, (LINK, OFF, 0, failure.LINK_OUTAGE_MAX_S),
         lambda m: m.faults[0].duration_s == failure.LINK_OUTAGE_MAX_S),
        (INJECT, (GYRO, GARBAGE, 0, 5.0, failure.IMU_NOISE_GAIN_MAX),
         lambda m: m.faults[0].magnitude == failure.IMU_NOISE_GAIN_MAX),
        (INJECT, (MOTOR, WRONG, 4, 5.0, 1.0), lambda m: m.faults[0].magnitude == 1.0),
        (INTERVAL, (ATT, INTERVAL_MAX_US), lambda m: m.rates.rates[ATT] == 1e6 / INTERVAL_MAX_US),
        (INTERVAL, (ATT, -5.0), lambda m: m.rates.rates[ATT] == 0.0),  # PX4: any negative stops
        (INTERVAL, (IMU, 100.0), lambda m: m.rates.rates[IMU] == 1000.0),  # served at most 1 kHz
        (TAKEOFF, (NAN,) * 6 + (TAKEOFF_ALT_MAX_M,),
         lambda m: m.logic.takeoff_target[2] == TAKEOFF_ALT_MAX_M),
    ],
    ids=["link 60 s", "noise x 100", "motor 4 off", "one a minute", "stop", "1 kHz", "100 m"],
)  # fmt: skip
def test_the_bounds_themselves_are_accepted(cmd: int, params: tuple[float, ...], check) -> None:
    mock, rec = _mock()
    assert command(mock, rec, ARM, 1.0) == M.MAV_RESULT_ACCEPTED
    assert command(mock, rec, cmd, *params) == M.MAV_RESULT_ACCEPTED
    assert check(mock)


def test_set_message_interval_zero_restores_the_default_rate() -> None:
    mock, rec = _mock()
    assert command(mock, rec, INTERVAL, ATT, 1e6) == M.MAV_RESULT_ACCEPTED
    assert mock.rates.rates[ATT] == 1.0
    assert command(mock, rec, INTERVAL, ATT, 0.0) == M.MAV_RESULT_ACCEPTED
    assert mock.rates.rates[ATT] == 50.0


def test_command_int_is_answered_and_checked_alike() -> None:
    mock, rec = _mock()

    def command_int(cmd: int, p1: float) -> int:
        rec.sent.clear()
        frame = _TX.command_int_encode(SID, 1, 0, cmd, 0, 0, p1, 0, 0, 0, 0, 0, 0).pack(_TX)
        mock.datagram_received(bytes(frame), GCS)
        (ack,) = [m for m in rec.messages() if m.get_type() == "COMMAND_ACK"]
        return int(ack.result)

    assert command_int(ARM, 1e30) == DENIED and not mock.logic.armed
    assert command_int(ARM, 1.0) == M.MAV_RESULT_ACCEPTED and mock.logic.armed


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("COM_OF_LOSS_T", 1e30), ("COM_OF_LOSS_T", -1.0), ("COM_OF_LOSS_T", NAN),
        ("COM_OF_LOSS_T", INF), ("GF_ACTION", 2.5), ("GF_ACTION", 6.0),
        ("SYS_FAILURE_EN", 0.5), ("MIS_TAKEOFF_ALT", 1e30), ("GF_MAX_HOR_DIST", -INF),
        ("EKF2_EV_CTRL", 16.0),
    ],
)  # fmt: skip
def test_out_of_range_parameters_are_refused_and_the_value_in_force_echoed(
    name: str, value: float
) -> None:
    mock, rec = _mock()
    before = state(mock)
    frame = _TX.param_set_encode(SID, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32)
    mock.datagram_received(bytes(frame.pack(_TX)), GCS)
    (echo,) = [m for m in rec.messages() if m.get_type() == "PARAM_VALUE"]
    assert echo.param_id == name and echo.param_value == pytest.approx(before["params"][name])
    assert mock.counters["rejected_param"] == 1
    before["peers"] = mock.peers  # a valid PARAM_SET for this system: its sender is a peer
    assert state(mock) == before


def _position_target(pos: tuple[float, ...], vel: tuple[float, ...] = (NAN,) * 3) -> bytes:
    frame = _TX.set_position_target_local_ned_encode(0, SID, 1, 1, 0, *pos, *vel, 0, 0, 0, 0, 0)
    return bytes(frame.pack(_TX))


def _attitude_target(q: list[float], thrust: float) -> bytes:
    return bytes(_TX.set_attitude_target_encode(0, SID, 1, 7, q, 0, 0, 0, thrust).pack(_TX))


def _vision_at(*ned: float) -> bytes:
    return bytes(_TX.vision_position_estimate_encode(0, *ned, 0, 0, 0).pack(_TX))


def _setpoints_and_vision() -> Iterator[tuple[str, bytes, str]]:
    yield "position 1e30 m", _position_target((1e30, 0, -1)), "rejected_setpoint"
    far = (0, POSITION_MAX_M * 2, -1)
    yield "position beyond the bound", _position_target(far), "rejected_setpoint"
    yield "position NaN", _position_target((0, NAN, -1)), "rejected_setpoint"
    yield "velocity 1e30 m/s", _position_target((0, 0, -1), (1e30, 0, 0)), "rejected_setpoint"
    yield "velocity -inf", _position_target((0, 0, -1), (0, -INF, 0)), "rejected_setpoint"
    yield "quaternion of norm 1e30", _attitude_target([1e30, 0, 0, 0], 0.5), "rejected_setpoint"
    yield "a zero quaternion", _attitude_target([0, 0, 0, 0], 0.5), "rejected_setpoint"
    yield "thrust 1e30", _attitude_target([1, 0, 0, 0], 1e30), "rejected_setpoint"
    yield "vision at 1e30 m", _vision_at(1e30, 0, 0), "rejected_vision_range"
    yield "vision at -inf", _vision_at(0, -INF, 0), "rejected_vision_range"
    yield "vision at NaN", _vision_at(0, 0, NAN), "rejected_vision"  # the estimator's check


@pytest.mark.parametrize(("frame", "counter"), [c[1:] for c in _setpoints_and_vision()],
                         ids=[c[0] for c in _setpoints_and_vision()])  # fmt: skip
def test_out_of_range_setpoints_and_vision_are_counted_and_change_nothing(
    frame: bytes, counter: str
) -> None:
    mock, _ = _mock()
    before = state(mock)
    mock.datagram_received(frame, GCS)
    assert mock.counters[counter] == 1, dict(mock.counters)
    before["peers"] = mock.peers
    assert state(mock) == before and mock._latest_setpoint is None


# --- the fuzz -----------------------------------------------------------------------------

HOSTILE = (NAN, INF, -INF, 1e30, -1e30, 3.4e38, -3.4e38, 1e9, -1e9, -12345.5)
ACTING = {  # messages the mock acts on: the fuzz sends them with hostile numbers only
    "COMMAND_LONG", "COMMAND_INT", "SET_ATTITUDE_TARGET", "SET_POSITION_TARGET_LOCAL_NED",
    "VISION_POSITION_ESTIMATE", "ODOMETRY", "PARAM_SET",
}  # fmt: skip
INT_RANGES = {
    "uint8_t": (0, 255), "int8_t": (-128, 127), "uint16_t": (0, 65535),
    "int16_t": (-32768, 32767), "uint32_t": (0, 2**32 - 1), "int32_t": (-(2**31), 2**31 - 1),
    "uint64_t": (0, 2**63 - 1), "int64_t": (-(2**62), 2**62),
}  # fmt: skip
MESSAGE_TYPES = sorted(
    (cls for cls in mavlink.mavlink_map.values() if cls.msgname != "BAD_DATA"),
    key=lambda cls: cls.id,
)


def _random_message(rng: np.random.Generator, mock: MockPx4) -> Any:
    """A valid message of a random type with random field values (hostile numbers for the
    messages the mock acts on; commands among those it handles; a random target)."""
    cls = MESSAGE_TYPES[int(rng.integers(len(MESSAGE_TYPES)))]
    hostile = cls.msgname in ACTING
    values: list[Any] = []
    for k, (name, kind) in enumerate(zip(cls.fieldnames, cls.fieldtypes, strict=True)):
        length = cls.array_lengths[cls.orders[k]]

        def one(kind: str = kind) -> Any:
            if kind in ("float", "double"):
                if hostile or rng.random() < 0.5:
                    return float(HOSTILE[int(rng.integers(len(HOSTILE)))])
                return float(rng.normal() * 10.0 ** int(rng.integers(-3, 6)))
            lo, hi = INT_RANGES[kind]
            return int(rng.integers(lo, hi, endpoint=True))

        if kind == "char":
            names = sorted(mock.logic.params)
            text = (
                names[int(rng.integers(len(names)))]
                if hostile
                else "x" * int(rng.integers(0, length + 1))
            )
            values.append(text.encode()[:length])
        elif length:
            values.append([one() for _ in range(length)])
        elif name == "target_system":
            values.append(int(rng.choice([SID, 0, int(rng.integers(1, 256))])))
        elif name == "command":
            commands = [ARM, SET_MODE, TAKEOFF, LAND, INTERVAL, INJECT, REQUEST, 31_999]
            values.append(commands[int(rng.integers(len(commands)))])
        else:
            values.append(one())
    return cls(*values)


def test_fuzz_of_datagrams_keeps_the_promise() -> None:
    """Seeded: 4 000 datagrams (random bytes; valid frames truncated, bit-flipped or
    behind junk; valid frames of random types with random numbers) from 500 source ports,
    each garbage datagram followed by a valid request from the ground station. The mock,
    armable and with failure injection on, never arms, changes mode, takes a setpoint,
    a fault, a parameter or a stream rate; every request after garbage is answered; the
    peers stay bounded and are senders of valid frames; the counters account for every
    garbage datagram."""
    mock, rec = _mock()
    rng = np.random.default_rng(13)
    gcs_requests = [long_frame(ARM, 0.0), long_frame(REQUEST, 148.0)]
    base = [frame_of(k) for k in ("arm", "land", "heartbeat", "param")] + [
        long_frame(TAKEOFF, *([NAN] * 6), 2.0), long_frame(INTERVAL, HB, 1e30),
        long_frame(INJECT, LINK, OFF, 0, 5.0),
    ]  # fmt: skip
    before = state(mock)
    valid_senders: set[tuple[str, int]] = {GCS}
    garbage = valid = 0
    for i in range(4000):
        addr = ("127.0.0.1", 30_000 + int(rng.integers(500)))
        kind = i % 5
        if kind == 0:
            data = rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8).tobytes()
        elif kind == 1:
            raw = base[int(rng.integers(len(base)))]
            data = raw[: int(rng.integers(1, len(raw)))]
        elif kind == 2:
            raw = bytearray(base[int(rng.integers(len(base)))])
            for _ in range(int(rng.integers(1, 4))):
                raw[int(rng.integers(1, len(raw)))] ^= int(rng.integers(1, 256))
            data = bytes(raw)
        elif kind == 3:
            raw = base[int(rng.integers(len(base)))]
            junk = bytes([0xFD]) if rng.random() < 0.5 else raw[: int(rng.integers(1, 12))]
            data = junk + raw[: int(rng.integers(1, len(raw)))]  # no whole frame in it
        else:
            msg = _random_message(rng, mock)
            data = bytes(msg.pack(_TX))
            valid += 1
            if getattr(msg, "target_system", 0) in (0, SID):
                valid_senders.add(addr)
        mock.datagram_received(data, addr)
        assert not mock.logic.armed and mock.logic.mode is Mode.POSCTL, (i, data.hex())
        if kind == 4:
            continue
        garbage += 1
        request = gcs_requests[i % 2]
        rec.sent.clear()
        mock.datagram_received(request, GCS)
        acks = [m for m in rec.messages() if m.get_type() == "COMMAND_ACK"]
        assert [a.result for a in acks] == [M.MAV_RESULT_ACCEPTED], (i, data.hex())
    c = mock.counters
    after = state(mock)
    for key in ("armed", "mode", "landed", "setpoint", "params", "rates", "faults", "x"):
        assert after[key] == before[key], (key, dict(c))
    assert after["link_up"] and not mock.firmware.estimator.valid
    assert len(mock.peers) <= PEERS_MAX + 1 and set(mock.peers) <= valid_senders | {
        ("127.0.0.1", REMOTE_PORT)
    }
    assert c["rejected_datagram"] == garbage, dict(c)
    assert c["handler_error"] == 0, dict(c)
    handled = sum(v for k, v in c.items() if k.startswith("rx_") and k != "rx_datagrams")
    assert handled == valid + garbage, dict(c)  # one message per valid datagram, none lost
    rejected = sum(c[f"rejected_{r}"] for r in ("bad_prefix", "bad_frame", "crc", "unknown_msg"))
    assert rejected >= garbage
