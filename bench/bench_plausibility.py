"""Cost of the neighbour table's plausibility checks per state (not a test; JSON).

    .venv/bin/python bench/bench_plausibility.py [--blocks 400] [--block 250]

Offers the same seeded, plausible STATE messages (one neighbour, sequence and send time
rising) to two :class:`comms.table.NeighbourTable`: one without limits, one with the lab's
(``deploy/geofence.yaml``, built by the flight app's ``neighbour_plausibility``), so every
check runs to its end, the accepted path's worst case. Times blocks of ``--block`` offers on
the thread's CPU clock (``time.thread_time_ns``), the two tables' blocks interleaved so that
both see the same machine; reports the median per message of each, their difference (what
the checks cost a state), the checks alone (``_implausible`` on a decoded state and its 12
floats), and a refused state (outside the fence: counted, logged only the first time). The
speed probe (``bench/speed.py``) is taken before and after; divide by
``scale_to_reference`` for the reference machine.
"""

from __future__ import annotations

import argparse
import logging
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))
from speed import probe  # noqa: E402
from timing import as_json  # noqa: E402

from comms import payloads  # noqa: E402
from comms.payloads import NeighbourState, Status  # noqa: E402
from comms.table import LinkLimits, NeighbourTable, Plausibility  # noqa: E402
from flightapp.app.flight import neighbour_plausibility  # noqa: E402
from flightapp.config import load_geofence  # noqa: E402

T0 = 1.8e9  # a wall-clock send time
PERIOD_S = 0.01


def messages(n: int, seed: int = 0) -> list[bytes]:
    """``n`` plausible states of neighbour 2 at 100 Hz, inside the lab's fence."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        t = T0 + k * PERIOD_S
        s = NeighbourState(
            rng.uniform([-3.5, -3.5, 0.5], [3.5, 3.5, 3.0]),
            rng.uniform(-1.5, 1.5, 3),
            rng.uniform(-5.0, 5.0, 3),
            rng.uniform(-1.0, 1.0, 3),
            Status.FLYING,
            t - 0.002,
        )
        out.append(payloads.encode(s, 2, k, t))
    return out


def table(plausibility: Plausibility | None) -> NeighbourTable:
    return NeighbourTable(1, frozenset({1, 2, 3}), frozenset({2, 3}), LinkLimits(0.3), plausibility)


def per_call_us(run: Callable[[], int], blocks: list[float]) -> None:
    """Append one block's CPU time per call (µs) to ``blocks``."""
    start = time.thread_time_ns()
    calls = run()
    blocks.append((time.thread_time_ns() - start) / calls / 1e3)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--blocks", type=int, default=400)
    p.add_argument("--block", type=int, default=250, help="offers per timed block")
    args = p.parse_args()
    logging.disable(logging.WARNING)  # the refused state's one line
    before = probe()
    lab = neighbour_plausibility(load_geofence(ROOT / "deploy" / "geofence.yaml"))
    data = messages(args.blocks * args.block)
    plain, checked = table(None), table(lab)
    refused = table(lab)
    far = payloads.decode(data[0])[1]
    assert isinstance(far, NeighbourState)
    outside = [
        payloads.encode(
            NeighbourState(np.array([40.0, 0.0, 1.0]), far.eta_dot_m_s, far.u_m_s2, far.z3,
                           far.status, T0 + k * PERIOD_S), 2, k, T0 + k * PERIOD_S)
        for k in range(args.block)
    ]  # fmt: skip
    states = [payloads.decode(d)[1] for d in data[: args.block]]
    vectors = [payloads.state_floats(d) for d in data[: args.block]]
    t_sends = [T0 + k * PERIOD_S for k in range(args.block)]
    times: dict[str, list[float]] = {"plain": [], "checked": [], "checks": [], "refused": []}

    def offer_block(t: NeighbourTable, block: list[bytes]) -> Callable[[], int]:
        def run() -> int:
            for d in block:
                t.offer(d, 2, T0 + 1e6)  # received long after: never "future"
            return len(block)

        return run

    def checks_only() -> int:
        check = checked._implausible
        for v, s, t_send in zip(vectors, states, t_sends, strict=True):
            check(v, s, t_send, lab)  # type: ignore[arg-type]
        return len(states)

    for b in range(args.blocks):
        block = data[b * args.block : (b + 1) * args.block]
        per_call_us(offer_block(plain, block), times["plain"])
        per_call_us(offer_block(checked, block), times["checked"])
        per_call_us(checks_only, times["checks"])
        per_call_us(offer_block(refused, outside), times["refused"])
    assert plain.counters["accepted"] == checked.counters["accepted"] == len(data)
    assert refused.counters["rejected_outside_fence"] == args.blocks * args.block
    after = probe()
    med = {k: statistics.median(v) for k, v in times.items()}
    scale = statistics.mean([before["scale_to_reference"], after["scale_to_reference"]])
    out = {
        "offer_without_checks_us_median": round(med["plain"], 3),
        "offer_with_checks_us_median": round(med["checked"], 3),
        "checks_cost_us_median": round(med["checked"] - med["plain"], 3),
        "checks_alone_us_median": round(med["checks"], 3),
        "offer_refused_outside_fence_us_median": round(med["refused"], 3),
        "checks_cost_us_at_reference": round((med["checked"] - med["plain"]) / scale, 3),
        "checks_alone_us_at_reference": round(med["checks"] / scale, 3),
        "offer_with_checks_us_at_reference": round(med["checked"] / scale, 3),
        "offer_without_checks_us_at_reference": round(med["plain"] / scale, 3),
        "messages_per_table": len(data),
        "block": args.block,
        "speed_probe_before": before,
        "speed_probe_after": after,
    }
    print(as_json(out))


if __name__ == "__main__":
    main()
