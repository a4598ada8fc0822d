"""Zenoh neighbour exchange between OS processes on loopback (not a test).

    .venv/bin/python bench/bench_comms.py [--seconds 10]

1. Two ``flightapp.peer`` processes exchanging states at 100 Hz: publish-to-table latency
   (send stamp → accepted into the receiver's table, in its event loop), p50 / p99.
2. Eight peers in a ring, each listening to its two ring neighbours, all at 100 Hz: the age
   of the neighbour states their 100 Hz loops read (now − send stamp of the latest
   accepted state), p50 / p99. The loops are not phase-locked, so up to one period (10 ms)
   of age comes from the reader's schedule alone.

Prints JSON. Multicast scouting is off; every peer has its own free port.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from tests.support import free_tcp_port  # noqa: E402


def run_peers(
    links: dict[int, list[int]], seconds: float, workdir: Path
) -> list[dict[str, object]]:
    """Start one peer per drone (drone i listens to ``links[i]``), wait, collect reports."""
    ids = sorted(links)
    ports = {i: free_tcp_port() for i in ids}
    procs = []
    for k, i in enumerate(ids):
        connect = [ports[j] for j in ids[:k]][-2:]  # join the ones already up
        cmd = [
            sys.executable, "-m", "flightapp.peer", "--swarm", "bench", "--id", str(i),
            "--members", ",".join(map(str, ids)), "--listens", ",".join(map(str, links[i])),
            "--listen-port", str(ports[i]), "--connect", ",".join(map(str, connect)),
            "--duration", str(seconds), "--report", str(workdir / f"peer{i}.json"),
        ]  # fmt: skip
        procs.append(subprocess.Popen(cmd, cwd=ROOT))
    for proc in procs:
        proc.wait(timeout=seconds + 30)
    return [json.loads((workdir / f"peer{i}.json").read_text()) for i in ids]


def pooled(reports: list[dict[str, object]], key: str, stat: str) -> float:
    """Worst peer's ``stat`` of ``key`` (each peer's percentile, then the max over peers)."""
    return float(max(r[key][stat] for r in reports))  # type: ignore[index]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=10.0)
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        pair = run_peers({1: [2], 2: [1]}, args.seconds, Path(tmp))
        ring_ids = list(range(1, 9))
        ring = {i: [ring_ids[(k - 1) % 8], ring_ids[(k + 1) % 8]] for k, i in enumerate(ring_ids)}
        ring8 = run_peers(ring, args.seconds, Path(tmp))
    out = {
        "pair_latency_ms_p50": pooled(pair, "latency_ms", "p50"),
        "pair_latency_ms_p99": pooled(pair, "latency_ms", "p99"),
        "pair_latency_goal_p99_ms": 2.0,
        "pair_rejections": sum(sum(r["rejections"].values()) for r in pair),  # type: ignore[attr-defined]
        "ring8_age_ms_p50": pooled(ring8, "neighbour_age_ms", "p50"),
        "ring8_age_ms_p99": pooled(ring8, "neighbour_age_ms", "p99"),
        "ring8_age_goal_p99_ms": 15.0,
        "ring8_latency_ms_p99": pooled(ring8, "latency_ms", "p99"),
        "ring8_accepted_min": float(np.min([r["accepted"] for r in ring8])),
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
