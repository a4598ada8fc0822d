"""comms/: key expressions, payload codec, the neighbour table and the thread bridge."""

from __future__ import annotations

import asyncio
import itertools
import math
import socket
import struct
import threading

import numpy as np
import pytest

from comms import keys, payloads, ports
from comms.bridge import Inbox, ThreadBridge
from comms.link import NeighbourLink
from comms.payloads import (
    Command,
    CommandCode,
    MocapPose,
    NeighbourState,
    PayloadError,
    Status,
)
from comms.ports import free_port
from comms.table import LinkLimits, NeighbourTable


def state(x: float = 1.0, status: Status = Status.FLYING) -> NeighbourState:
    return NeighbourState(
        np.array([x, 2.0, 3.0]),
        np.array([0.1, 0.2, 0.3]),
        np.array([-1.0, 0.5, 0.0]),
        np.array([0.01, -0.02, 0.03]),
        status,
        12.5,
        hold_origin=3,
        hold_beat=2**32 - 1,
    )


# --- keys ---------------------------------------------------------------------------


def test_keys_layout_and_parsing() -> None:
    assert keys.state_key("lab", 3) == "swarm/lab/drone/3/state"
    assert keys.mocap_key("lab", 3) == "swarm/lab/drone/3/mocap"
    assert keys.command_key("lab", 3) == "swarm/lab/drone/3/command"
    assert keys.broadcast_command_key("lab") == "swarm/lab/command"
    assert keys.alive_key("lab", 3) == "swarm/lab/drone/3/alive"
    assert keys.drone_of("swarm/lab/drone/42/state") == 42
    assert keys.drone_of("swarm/lab/command") is None
    assert keys.drone_of("other/lab/drone/4/state") is None


@pytest.mark.parametrize("swarm", ["", "Lab", "a/b", "a*", "-x", "x" * 33])
def test_bad_swarm_names(swarm: str) -> None:
    with pytest.raises(keys.KeyExprError, match="swarm name"):
        keys.state_key(swarm, 1)


@pytest.mark.parametrize("drone", [0, -1, 65536, True, 1.5])
def test_bad_drone_ids(drone: object) -> None:
    with pytest.raises(keys.KeyExprError, match="drone id"):
        keys.state_key("lab", drone)  # type: ignore[arg-type]


# --- payloads -----------------------------------------------------------------------


def test_state_round_trip_is_float32_exact() -> None:
    data = payloads.encode(state(), sender=2, seq=7, t_send_s=1234.5)
    assert len(data) == 81
    header, body = payloads.decode(data)
    assert (header.kind, header.sender, header.seq, header.t_send_s) == (
        payloads.Kind.STATE,
        2,
        7,
        1234.5,
    )
    assert isinstance(body, NeighbourState)
    np.testing.assert_allclose(body.eta_m, [1.0, 2.0, 3.0], rtol=1e-7)
    np.testing.assert_allclose(body.z3, [0.01, -0.02, 0.03], rtol=1e-6)
    assert body.status is Status.FLYING and body.t_state_s == 12.5
    assert (body.hold_origin, body.hold_beat) == (3, 2**32 - 1)


def test_mocap_and_command_round_trip() -> None:
    pose = MocapPose(3, 99.25, np.array([0.5, -1.0, 1.5]), np.array([0.0, 0.0, 0.0, 1.0]))
    header, body = payloads.decode(payloads.encode(pose, 0, 1, 99.3))
    assert header.kind is payloads.Kind.MOCAP and isinstance(body, MocapPose)
    assert body.body == 3 and body.t_capture_s == 99.25
    np.testing.assert_allclose(body.position_m, [0.5, -1.0, 1.5])
    header, cmd = payloads.decode(payloads.encode(Command(CommandCode.LAND, 0), 9, 0, 1.0))
    assert cmd == Command(CommandCode.LAND, 0) and header.sender == 9


def _corrupt(data: bytes, offset: int, fmt: str, value: object) -> bytes:
    buf = bytearray(data)
    struct.pack_into(fmt, buf, offset, value)
    return bytes(buf)


GOOD = payloads.encode(state(), 2, 1, 10.0)


@pytest.mark.parametrize(
    ("data", "reason"),
    [
        (b"", "short"),
        (GOOD[:10], "short"),
        (_corrupt(GOOD, 0, "<H", 0x1234), "magic"),
        (_corrupt(GOOD, 2, "<B", 1), "version"),
        (_corrupt(GOOD, 3, "<B", 77), "kind"),
        (GOOD + b"\0", "length"),
        (GOOD[:-1], "length"),
        (_corrupt(GOOD, 10, "<d", float("nan")), "nonfinite"),
        (_corrupt(GOOD, 18, "<f", float("inf")), "nonfinite"),
        (_corrupt(GOOD, 66, "<B", 9), "status"),
        (_corrupt(GOOD, 67, "<d", float("nan")), "nonfinite"),
    ],
)
def test_decode_rejects_with_a_reason(data: bytes, reason: str) -> None:
    with pytest.raises(PayloadError) as info:
        payloads.decode(data)
    assert info.value.reason == reason


def test_decode_rejects_bad_quaternion_and_command() -> None:
    pose = MocapPose(1, 1.0, np.zeros(3), np.array([0.5, 0.0, 0.0, 0.0]))
    with pytest.raises(PayloadError, match="quaternion"):
        payloads.decode(payloads.encode(pose, 0, 0, 1.0))
    bad_cmd = _corrupt(payloads.encode(Command(CommandCode.HOLD, 0), 0, 0, 1.0), 18, "<B", 200)
    with pytest.raises(PayloadError, match="command"):
        payloads.decode(bad_cmd)


def test_decode_raises_only_payload_errors_on_random_bytes() -> None:
    rng = np.random.default_rng(5)
    reasons: set[str] = set()
    for _ in range(2000):
        data = bytes(rng.integers(0, 256, size=int(rng.integers(0, 90)), dtype=np.uint8))
        if rng.random() < 0.5 and len(data) >= 4:  # keep a plausible header more often
            data = GOOD[:4] + data[4:]
        try:
            payloads.decode(data)
        except PayloadError as exc:  # anything else fails the test
            reasons.add(exc.reason)
    assert {"short", "magic", "length"} <= reasons


def test_encode_refuses_unrepresentable_values() -> None:
    with pytest.raises(PayloadError, match="encode"):
        payloads.encode(state(x=1e40), 2, 0, 1.0)


# --- table --------------------------------------------------------------------------


def table(**limits: float) -> NeighbourTable:
    # Drone 1 of a 4-drone graph listens to 2 and 3; 4 is in the graph but not a neighbour.
    return NeighbourTable(1, frozenset({1, 2, 3, 4}), frozenset({2, 3}), LinkLimits(**limits))


def msg(sender: int, seq: int, t_send: float) -> bytes:
    return payloads.encode(state(), sender, seq, t_send)


def test_table_accepts_and_ages() -> None:
    t = table(stale_after_s=0.2)
    assert t.offer(msg(2, 0, 100.0), 2, 100.001)
    assert t.offer(msg(3, 0, 100.0), 3, 100.001)
    assert sorted(t.fresh(100.1)) == [2, 3] and t.stale(100.1) == []
    assert t.entries[2].age_s(100.05) == pytest.approx(0.05)
    assert t.stale(100.25) == [2, 3]
    assert t.counters["accepted"] == 2


@pytest.mark.parametrize(
    ("data", "key_drone", "reason"),
    [
        (b"garbage", 2, "short"),
        (payloads.encode(Command(CommandCode.LAND, 0), 2, 0, 100.0), 2, "kind"),
        (msg(9, 0, 100.0), 2, "unknown_sender"),
        (msg(4, 0, 100.0), 4, "not_neighbour"),
        (msg(1, 0, 100.0), 2, "not_neighbour"),  # its own id echoed back
        (msg(3, 0, 100.0), 2, "key_mismatch"),
        (msg(2, 0, 100.5), 2, "future"),
    ],
)
def test_table_rejections_are_counted_and_harmless(
    data: bytes, key_drone: int, reason: str
) -> None:
    t = table(future_tolerance_s=0.05)
    assert not t.offer(data, key_drone, 100.0)
    assert t.counters[f"rejected_{reason}"] == 1
    assert t.entries == {}


def test_replays_are_rejected_but_a_restart_is_accepted() -> None:
    t = table()
    assert t.offer(msg(2, 5, 100.0), 2, 100.0)
    assert not t.offer(msg(2, 5, 100.0), 2, 100.01)  # duplicate
    assert not t.offer(msg(2, 3, 99.9), 2, 100.01)  # old message replayed
    assert t.counters["rejected_replay"] == 2
    assert t.entries[2].header.seq == 5
    assert t.offer(msg(2, 0, 101.0), 2, 101.0)  # process restarted: seq 0, newer time
    assert t.counters["sequence_restart"] == 1


def test_sequence_numbers_wrap() -> None:
    t = table()
    assert t.offer(msg(2, 0xFFFFFFFF, 100.0), 2, 100.0)
    assert t.offer(msg(2, 0, 100.01), 2, 100.01)
    assert t.entries[2].header.seq == 0


def test_table_rejects_neighbours_outside_the_graph() -> None:
    with pytest.raises(ValueError, match="not in the graph"):
        NeighbourTable(1, frozenset({1, 2}), frozenset({2, 5}))
    with pytest.raises(ValueError, match="stale_after_s"):
        LinkLimits(stale_after_s=0.0)


# --- bridge -------------------------------------------------------------------------


def test_bridge_delivers_in_order_from_another_thread() -> None:
    async def main() -> tuple[list[bytes], ThreadBridge]:
        got: list[bytes] = []
        bridge = ThreadBridge(
            asyncio.get_running_loop(), lambda d, k, t: got.append(d), float, maxlen=1000
        )
        done = threading.Event()

        def producer() -> None:
            for i in range(500):
                bridge.push((i.to_bytes(2, "little"), "k", 0.0))
            done.set()

        threading.Thread(target=producer).start()
        while not done.is_set() or len(got) < 500:
            await asyncio.sleep(0.001)
        return got, bridge

    got, bridge = asyncio.run(asyncio.wait_for(main(), 10))
    assert [int.from_bytes(d, "little") for d in got] == list(range(500))
    assert bridge.counters["overflow"] == 0


def test_bridge_bounds_its_queue_when_the_loop_stalls() -> None:
    async def main() -> tuple[list[bytes], ThreadBridge]:
        got: list[bytes] = []
        bridge = ThreadBridge(
            asyncio.get_running_loop(), lambda d, k, t: got.append(d), float, maxlen=10
        )
        for i in range(25):  # the loop cannot drain while this runs
            bridge.push((bytes([i]), "k", 0.0))
        await asyncio.sleep(0.01)
        return got, bridge

    got, bridge = asyncio.run(main())
    assert bridge.counters["overflow"] == 15
    assert got == [bytes([i]) for i in range(15, 25)]  # the newest ten survive


def test_bridge_counts_samples_after_the_loop_closed() -> None:
    loop = asyncio.new_event_loop()
    bridge = ThreadBridge(loop, lambda d, k, t: None, float)
    loop.close()
    bridge.push((b"x", "k", 0.0))
    assert bridge.counters["loop_closed"] == 1


def test_bridges_with_an_inbox_never_wake_the_loop_and_drain_in_arrival_order() -> None:
    """Two streams from two threads into one inbox: nothing runs until the loop drains it,
    then every sample runs once, in the order it arrived across both streams."""

    async def main() -> tuple[list[tuple[str, int]], int, Inbox]:
        loop = asyncio.get_running_loop()
        inbox = Inbox()
        got: list[tuple[str, int]] = []
        imu = ThreadBridge(loop, lambda d, k, t: got.append((k, d[0])), float, inbox=inbox)
        mocap = ThreadBridge(loop, lambda d, k, t: got.append((k, d[0])), float, inbox=inbox)
        order: list[tuple[str, int]] = []
        lock = threading.Lock()

        def producer(bridge: ThreadBridge, key: str) -> None:
            for i in range(200):
                with lock:  # the arrival order, as the inbox sees it
                    bridge.push((bytes([i]), key, 0.0))
                    order.append((key, i))

        threads = [
            threading.Thread(target=producer, args=(b, k))
            for b, k in ((imu, "imu"), (mocap, "mocap"))
        ]
        for th in threads:
            th.start()
        for th in threads:
            th.join()
        for _ in range(5):
            await asyncio.sleep(0)  # the loop runs, and no sample with it
        assert got == [] and len(inbox) == 400
        drained = inbox.drain()
        assert got == order and len(inbox) == 0 and inbox.drain() == 0
        return got, drained, inbox

    got, drained, inbox = asyncio.run(asyncio.wait_for(main(), 10))
    assert len(got) == 400
    assert drained == 400 and inbox.counters["overflow"] == 0


def test_a_full_inbox_drops_the_oldest_and_counts_it() -> None:
    inbox = Inbox(maxlen=10)
    got: list[int] = []
    for i in range(25):
        inbox.put(got.append, i)
    assert inbox.counters["overflow"] == 15
    assert inbox.drain() == 10 and got == list(range(15, 25))


def test_endpoints_from_the_command_line() -> None:
    from comms.session import endpoint

    assert endpoint(" 7401") == "tcp/127.0.0.1:7401"
    assert endpoint("10.0.0.2:7447") == "tcp/10.0.0.2:7447"
    assert endpoint("tls/10.0.0.2:7447") == "tls/10.0.0.2:7447"  # flightapp-command too


def test_ports_are_free_distinct_and_outside_the_kernels_ephemeral_range() -> None:
    """An outgoing connection can never take a port the rehearsal chose for a listener."""
    chosen = [free_port(socket.SOCK_STREAM) for _ in range(40)]
    assert len(set(chosen)) == 40
    assert all(ports.LOW <= p <= ports.HIGH < 32_768 for p in chosen)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", ports._next))  # the very next candidate is taken
        taken = busy.getsockname()[1]
        assert free_port(socket.SOCK_DGRAM) != taken


def test_a_held_link_hands_states_in_only_at_the_step_after_they_were_sent() -> None:
    """Lockstep: whether a neighbour's state of this step won the race to this app or not,
    the cycle sees the one of the step before."""
    link = NeighbourLink(None, "s", table(), clock=lambda: 0.02, held=True)  # type: ignore[arg-type]
    key = keys.state_key("s", 2)
    link._on_state(msg(2, 0, 0.01), key, 0.01)  # the step before
    link._on_state(msg(2, 1, 0.02), key, 0.02)  # this step's, early
    assert link.heard_s(2) == 0.02 and not link.table.entries  # heard, not yet taken
    link.take_held(0.02)
    assert link.table.entries[2].header.t_send_s == 0.01
    link.take_held(0.03)
    assert link.table.entries[2].header.t_send_s == 0.02 and not link.held
    link._on_state(msg(2, 2, 0.03), key, 0.03)
    link.take_held(0.03, fresh_from=frozenset({2}))  # a lower-numbered neighbour's: this step's
    assert link.table.entries[2].header.t_send_s == 0.03 and not link.held


def test_mocap_decode_gives_the_wire_floats_and_rejects_any_non_finite_field() -> None:
    """A pose decodes to the float32 values on the wire (as float64 arrays, the vectors as
    they were sliced from one array before), and a NaN or infinity in the capture time or in
    any of the seven vector fields is refused under ``nonfinite``."""
    rng = np.random.default_rng(51)
    for _ in range(200):
        q = rng.normal(size=4)
        pose = MocapPose(7, float(rng.uniform(0, 1e4)), rng.normal(size=3), q / np.linalg.norm(q))
        _, body = payloads.decode(payloads.encode(pose, 0, 1, 1.0))
        assert isinstance(body, MocapPose) and body.body == 7
        assert body.t_capture_s == pose.t_capture_s
        for got, sent in ((body.position_m, pose.position_m), (body.quat_wxyz, pose.quat_wxyz)):
            assert got.dtype == np.float64 and got.shape == sent.shape
            np.testing.assert_array_equal(got, sent.astype(np.float32).astype(np.float64))
    good = payloads.encode(MocapPose(1, 5.0, np.zeros(3), np.array([1.0, 0, 0, 0])), 0, 0, 5.0)
    head = payloads.HEADER.size  # then body u16, t_capture f64, 7 × f32
    offsets = [head + 2] + [head + 10 + 4 * k for k in range(7)]
    for offset, bad in itertools.product(offsets, (math.nan, math.inf, -math.inf)):
        fmt = "<d" if offset == head + 2 else "<f"
        with pytest.raises(PayloadError) as info:
            payloads.decode(_corrupt(good, offset, fmt, bad))
        assert info.value.reason == "nonfinite"


def test_state_and_pose_encode_to_the_bytes_of_the_concatenated_vectors() -> None:
    """The encoder packs each vector's floats: the bytes of the one-array form it replaced."""
    rng = np.random.default_rng(52)
    head = payloads.HEADER.pack(payloads.MAGIC, payloads.VERSION, 0, 4, 9, 1.5)
    for _ in range(200):
        v = rng.normal(scale=10.0, size=(6, 3))
        st = NeighbourState(v[0], v[1], v[2], v[3], Status.WAITING, 12.5, 3, 9)
        old = payloads._STATE.pack(*np.concatenate(v[:4]).tolist(), int(st.status), 12.5, 3, 9)
        data = payloads.encode(st, 4, 9, 1.5)
        assert data[len(head) :] == old and data[3] == payloads.Kind.STATE
        pose = MocapPose(2, 7.25, v[4], np.append(v[5], 1.0))
        old = payloads._MOCAP.pack(2, 7.25, *np.concatenate([v[4], np.append(v[5], 1.0)]).tolist())
        assert payloads.encode(pose, 0, 9, 1.5)[len(head) :] == old
