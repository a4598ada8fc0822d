"""NeighbourLink over real Zenoh sessions, each peer its own OS process, on loopback.

The peers are ``python -m flightapp.peer`` processes; the test process is one more swarm member
(or a raw Zenoh session acting as an injector). Multicast scouting is off; every process
listens on its own free port and connects explicitly.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import signal
import subprocess
import sys
import time
from collections.abc import AsyncIterator, Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
import zenoh

from comms import keys, payloads
from comms.link import NeighbourLink
from comms.payloads import Command, CommandCode, NeighbourState, Status
from comms.session import loopback, make_config, open_session
from comms.table import LinkLimits, NeighbourTable
from tests.support import free_tcp_port, wait_until

pytestmark = pytest.mark.slow  # real processes or real time, or minutes: not in make check

SWARM = "test"


@contextmanager
def peer(*args: str, report: Path | None = None) -> Iterator[subprocess.Popen[str]]:
    cmd = [sys.executable, "-m", "flightapp.peer", "--swarm", SWARM, *args]
    if report is not None:
        cmd += ["--report", str(report)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate(timeout=10)


@contextlib.asynccontextmanager
async def member_one(port: int, stale_after_s: float = 0.2) -> AsyncIterator[NeighbourLink]:
    """Drone 1 of a two-drone swarm in this process, started, with drone 2 already seen."""
    session = open_session(loopback(port))
    table = NeighbourTable(1, frozenset({1, 2}), frozenset({2}), LinkLimits(stale_after_s))
    link = NeighbourLink(session, SWARM, table)
    await link.start()
    try:
        assert await link.wait_for_neighbours(timeout_s=10.0) == []
        yield link
    finally:
        await link.stop()
        session.close()


def own_state(t: float) -> NeighbourState:
    z = np.zeros(3)
    return NeighbourState(np.array([0.0, 0.0, 1.0]), z, z, z, Status.FLYING, t)


async def fly_link(link: NeighbourLink, seconds: float) -> int:
    """Publish this drone's state at about 100 Hz for ``seconds``; how many were sent."""
    end = time.monotonic() + seconds
    sent = 0
    while time.monotonic() < end:
        link.publish(own_state(time.time()))
        sent += 1
        await asyncio.sleep(0.01)
    return sent


def test_states_flow_both_ways_between_processes(tmp_path: Path) -> None:
    mine, theirs = free_tcp_port(), free_tcp_port()
    report = tmp_path / "peer2.json"
    args = ["--id", "2", "--members", "1,2", "--listens", "1", "--listen-port", str(theirs)]
    with peer(*args, "--connect", str(mine), "--duration", "3", report=report) as proc:

        async def main() -> tuple[NeighbourLink, int]:
            session = open_session(loopback(mine))
            table = NeighbourTable(1, frozenset({1, 2}), frozenset({2}))
            link = NeighbourLink(session, SWARM, table)
            await link.start()
            try:
                assert await link.wait_for_neighbours(timeout_s=10.0) == []
                sent = await fly_link(link, 1.0)
            finally:
                await link.stop()
                session.close()
            return link, sent

        link, sent = asyncio.run(asyncio.wait_for(main(), 20))
        proc.wait(timeout=10)
    got = json.loads(report.read_text())
    # States flow both ways, every one accepted; how many a loaded machine sends in 1 s of
    # 10 ms sleeps is its business (78 beside a verdict), so no rate is asserted.
    assert link.table.counters["accepted"] >= 10
    assert link.rejections == {}
    assert 10 <= got["accepted"] <= sent and got["rejections"] == {}
    entry = link.table.entries[2]
    assert entry.state.status is Status.FLYING and entry.header.sender == 2


def test_a_killed_neighbour_is_detected_within_half_a_second() -> None:
    mine, theirs = free_tcp_port(), free_tcp_port()
    args = ["--id", "2", "--members", "1,2", "--listens", "1", "--listen-port", str(theirs)]
    with peer(*args, "--connect", str(mine), "--duration", "0") as proc:

        async def main() -> tuple[float, NeighbourLink]:
            async with member_one(mine, stale_after_s=1.0) as link:
                killed_at = time.monotonic()
                proc.kill()
                await wait_until(lambda: link.missing() == [2], 5.0, "drone 2 missing")
                return time.monotonic() - killed_at, link

        detected_after_s, link = asyncio.run(asyncio.wait_for(main(), 20))
    # The staleness limit is 1 s here, so only the liveliness token can explain this.
    assert detected_after_s < 0.5, detected_after_s
    assert link.counters["departures"] == 1 and 2 not in link.table.entries


def test_every_bad_message_over_the_wire_is_counted(tmp_path: Path) -> None:
    injector_port, victim_port = free_tcp_port(), free_tcp_port()
    report = tmp_path / "victim.json"
    args = ["--id", "1", "--members", "1,2,3,4", "--listens", "2,3", "--listen-port"]
    t = time.time()
    good = payloads.encode(own_state(t), 2, 5, t)
    bad = {
        "rejected_short": b"\x01\x02",
        "rejected_version": good[:2] + b"\x09" + good[3:],
        "rejected_kind": payloads.encode(Command(CommandCode.LAND, 0), 2, 0, t),
        "rejected_unknown_sender": payloads.encode(own_state(t), 77, 0, t),
        "rejected_not_neighbour": payloads.encode(own_state(t), 4, 0, t),
        "rejected_key_mismatch": payloads.encode(own_state(t), 3, 0, t),
        "rejected_future": payloads.encode(own_state(t), 2, 9, t + 60.0),
        "rejected_replay": good,  # the second copy of it
    }
    with peer(*args, str(victim_port), "--duration", "4", report=report) as proc:
        config = make_config(loopback(injector_port, [victim_port]))
        session = zenoh.open(config)
        try:
            alive: list[str] = []
            sub = session.liveliness().declare_subscriber(
                keys.alive_key(SWARM, 1), lambda s: alive.append(str(s.key_expr)), history=True
            )
            deadline = time.monotonic() + 10
            while not alive and time.monotonic() < deadline:
                time.sleep(0.02)
            assert alive, "victim never appeared"
            time.sleep(0.3)  # let its subscriptions propagate
            pub = session.declare_publisher(keys.state_key(SWARM, 2))
            pub.put(good)
            for data in bad.values():
                pub.put(data)
                time.sleep(0.005)
            time.sleep(0.2)
            pub.undeclare()
            sub.undeclare()
        finally:
            session.close()
        proc.wait(timeout=10)
    got = json.loads(report.read_text())
    assert got["accepted"] == 1
    assert got["rejections"] == {reason: 1 for reason in bad}


def test_a_frozen_neighbour_goes_stale_by_age_and_comes_back() -> None:
    """SIGSTOP freezes the peer whole, Zenoh threads included: its liveliness token stays
    (the link lease is 10 s), so only the table's age watchdog can notice."""
    mine, theirs = free_tcp_port(), free_tcp_port()
    args = ["--id", "2", "--members", "1,2", "--listens", "1", "--listen-port", str(theirs)]
    with peer(*args, "--connect", str(mine), "--duration", "0") as proc:

        async def main() -> tuple[float, bool]:
            async with member_one(mine, stale_after_s=0.2) as link:
                frozen_at = time.monotonic()
                proc.send_signal(signal.SIGSTOP)
                await wait_until(lambda: link.missing() == [2], 3.0, "drone 2 stale")
                stale_after = time.monotonic() - frozen_at
                still_present = 2 in link.present
                proc.send_signal(signal.SIGCONT)
                assert await link.wait_for_neighbours(timeout_s=5.0) == []
                return stale_after, still_present

        stale_after_s, still_present = asyncio.run(asyncio.wait_for(main(), 30))
    assert still_present  # liveliness could not have told
    assert 0.15 <= stale_after_s < 1.0, stale_after_s
