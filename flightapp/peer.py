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
import signal
import sys
import time
from typing import Any

import numpy as np

from comms.link import NeighbourLink
from comms.payloads import NeighbourState, Status
from comms.session import LOOPBACK_CONFIG, ZenohConfigError, loopback, open_session
from comms.table import LinkLimits, NeighbourTable
from flightapp.config import args as args_

PROG = "python -m flightapp.peer"


def build_parser() -> argparse.ArgumentParser:
    p = args_.Parser(prog=PROG, description=__doc__.splitlines()[0])
    p.add_argument("--swarm", type=args_.swarm_name, default="test")
    p.add_argument("--id", type=args_.drone_id, required=True)
    p.add_argument(
        "--members", type=args_.drone_ids, required=True, help="all drone ids of the graph"
    )
    p.add_argument(
        "--listens",
        type=args_.optional_list(args_.drone_ids),
        default=[],
        help="ids this drone listens to",
    )
    p.add_argument("--listen-port", type=args_.port(), required=True)
    p.add_argument(
        "--connect",
        type=args_.optional_list(args_.port_list),
        default=[],
        help="ports of peers to connect to",
    )
    p.add_argument("--hz", type=args_.rate_hz(1000.0), default=100.0, help="0 < Hz <= 1000")
    p.add_argument(
        "--duration",
        type=args_.duration(allow_zero=True),
        default=5.0,
        help="seconds; 0 = until SIGTERM",
    )
    p.add_argument("--stale-after", type=args_.duration(3600.0), default=0.2)
    p.add_argument("--zenoh-config", type=args_.path, default=LOOPBACK_CONFIG)
    p.add_argument(
        "--protocol", choices=("tcp", "tls"), default="tcp", help="link protocol of the endpoints"
    )
    p.add_argument("--report", type=args_.output_file, default=None)
    return p


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    """The command line, checked: :class:`~flightapp.config.args.UsageError` if it is bad."""
    args = build_parser().parse_args(argv)
    if args.id not in args.members:
        raise args_.UsageError(f"argument --members: {args.members} does not hold --id {args.id}")
    strangers = sorted(set(args.listens) - set(args.members))
    if strangers:
        raise args_.UsageError(f"argument --listens: {strangers} are not --members")
    return args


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
    try:
        args = parse_args(argv)
        report = asyncio.run(run(args))
    except (args_.UsageError, ZenohConfigError) as exc:
        return args_.fail(PROG, exc)
    text = args_.dumps(report, indent=2)
    if args.report is None:
        print(text)
        return 0
    try:
        args.report.parent.mkdir(parents=True, exist_ok=True)
        args.report.write_text(text)
    except OSError as exc:
        return args_.fail(PROG, f"argument --report: cannot write {args.report} ({exc.strerror})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
