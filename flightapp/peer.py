"""``python -m flightapp.peer``: a stand-alone swarm member for tests, benchmarks and link checks.

It joins a swarm with a real Zenoh session, publishes a synthetic state at ``--hz`` and reads
its neighbours at the same rate, like the flight app's control loop would, then writes a JSON
report: what it accepted and rejected, publish-to-table latencies and the ages of the
neighbour states it read. Example, two peers on loopback::

    python -m flightapp.peer --id 1 --members 1,2 --listens 2 --listen-port 7501 --duration 5
    python -m flightapp.peer --id 2 --members 1,2 --listens 1 --listen-port 7502 \\
        --connect 7501 --duration 5 --report /tmp/p2.json

With ``--protocol tls --zenoh-config swarm.json5`` (a filled-in copy of
``deploy/zenoh/swarm-tls.json5``) the peer uses mutual TLS and access control; ``peers`` in
the report is the most Zenoh sessions it was linked to at once, so a peer that could not
authenticate shows 0.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import signal
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from comms.link import NeighbourLink
from comms.payloads import NeighbourState, Status
from comms.session import LOOPBACK_CONFIG, ZenohConfigError, loopback, open_session
from comms.table import LinkLimits, NeighbourTable


def _ids(text: str) -> list[int]:
    try:
        return [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected comma-separated integers") from None


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m flightapp.peer", description=__doc__.splitlines()[0]
    )
    p.add_argument("--swarm", default="test")
    p.add_argument("--id", type=int, required=True)
    p.add_argument("--members", type=_ids, required=True, help="all drone ids of the graph")
    p.add_argument("--listens", type=_ids, default=[], help="ids this drone listens to")
    p.add_argument("--listen-port", type=int, required=True)
    p.add_argument("--connect", type=_ids, default=[], help="ports of peers to connect to")
    p.add_argument("--hz", type=float, default=100.0)
    p.add_argument("--duration", type=float, default=5.0, help="seconds; 0 = until SIGTERM")
    p.add_argument("--stale-after", type=float, default=0.2)
    p.add_argument("--zenoh-config", type=Path, default=LOOPBACK_CONFIG)
    p.add_argument(
        "--protocol", choices=("tcp", "tls"), default="tcp", help="link protocol of the endpoints"
    )
    p.add_argument("--report", type=Path, default=None)
    return p.parse_args(argv)


def synthetic_state(drone: int, t_s: float) -> NeighbourState:
    phase = 0.4 * np.pi * t_s + drone
    eta = np.array([np.cos(phase), np.sin(phase), 1.0 + 0.1 * drone])
    eta_dot = 0.4 * np.pi * np.array([-np.sin(phase), np.cos(phase), 0.0])
    return NeighbourState(eta, eta_dot, -0.4 * np.pi * eta_dot, np.zeros(3), Status.FLYING, t_s)


def _percentiles_ms(samples: list[float]) -> dict[str, float]:
    if not samples:
        return {}
    arr = np.asarray(samples) * 1e3
    return {f"p{q}": float(np.percentile(arr, q)) for q in (50, 90, 99)} | {
        "max": float(arr.max()),
        "n": float(arr.size),
    }


async def run(args: argparse.Namespace) -> dict[str, Any]:
    endpoints = loopback(args.listen_port, args.connect, args.protocol)
    session = open_session(endpoints, args.zenoh_config)
    table = NeighbourTable(
        args.id, frozenset(args.members), frozenset(args.listens), LinkLimits(args.stale_after)
    )
    link = NeighbourLink(session, args.swarm, table)
    link.latencies_s = []
    await link.start()
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    ages: list[float] = []
    period = 1.0 / args.hz
    t_end = time.monotonic() + args.duration if args.duration > 0 else float("inf")
    next_tick = time.monotonic()
    peers = 0
    try:
        while not stop.is_set() and time.monotonic() < t_end:
            peers = max(peers, len(list(session.info.peers_zid())))  # ≈ 1 µs
            now = time.time()
            link.publish(synthetic_state(args.id, now))
            ages.extend(e.age_s(now) for e in link.neighbours().values())
            next_tick += period
            delay = next_tick - time.monotonic()
            if delay > 0:
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(stop.wait(), timeout=delay)
    finally:
        await link.stop()
        session.close()  # type: ignore[no-untyped-call]
    return {
        "id": args.id,
        "accepted": table.counters["accepted"],
        "rejections": link.rejections,
        "published": link.counters["published"],
        "departures": link.counters["departures"],
        "peers": peers,
        "latency_ms": _percentiles_ms(link.latencies_s),
        "neighbour_age_ms": _percentiles_ms(ages),
    }


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        report = asyncio.run(run(args))
    except ZenohConfigError as exc:
        print(f"flightapp.peer: {exc}", file=sys.stderr)
        return 2
    text = json.dumps(report, indent=2)
    if args.report is not None:
        args.report.write_text(text)
    else:
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
