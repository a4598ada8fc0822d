"""How much dearer the app's code runs cold on this machine than in a tight loop (not a test).

    .venv/bin/python bench/bench_cold.py [--seconds 10] [--rounds 3] [--core 0]

A flight app works about a third of each 10 ms period and sleeps the rest, and between two
runs of its filter it runs the rest of its period (the control law, the log, MAVSDK's and
Zenoh's bindings). So the filter rarely finds its code and data still in the caches, and a
core that went idle may come back slowly (a virtual machine's vCPU leaves for the host when
it halts; a companion's clock may have dropped). A benchmark that calls the same code back
to back sees none of that. This replays a seeded flight's IMU and mocap (``bench_inputs``)
through the app's :class:`~flightapp.app.sensing.Sensing` on one core and times the filter's
once-a-period work (:meth:`Sensing.fuse`, this thread's CPU) four ways:

- ``warm``: period after period back to back, as a microbenchmark runs it;
- ``idle``: the thread sleeps 2 ms after each period, as the app's loop does;
- ``idle_busy_core``: the same, with a spinning process at the lowest priority on the same
  core, so the core never idles (it takes almost no time from the replay, and some cache);
- ``evicted``: no sleep, but 8 MB of memory written between periods (what a period's other
  work does to the caches, at its worst).

The rounds alternate the ways, so the machine's drift hits them alike; the figure is the
median over rounds of the mean µs per period, with each way's ratio to ``warm``. Prints JSON
with the speed probe before and after.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_inputs import PERIOD_S, Input, inputs
from speed import probe
from timing import as_json

from flightapp.app.sensing import Sensing

IDLE_S = 0.002  # the sleep after each period
SWEEP_BYTES = 8_000_000  # larger than this machine's L2 and most of its L3
SPINNER = "import os; os.nice(19)\nwhile True: pass"


def fuse_per_period_us(events: list[Input], between: Callable[[], None]) -> float:
    """The replay, ``between()`` after each period: mean CPU µs of one period's ``fuse``."""
    sensing = Sensing(stamps_on_clock=True)
    top, i, spent, periods = PERIOD_S, 0, 0.0, 0
    while i < len(events):
        while i < len(events) and events[i][0] < top:
            t, kind, data = events[i]
            if kind == 0:
                sensing.on_imu(data[0], data[1], data[2], t)
            else:
                sensing.on_mocap(data, t)
            i += 1
        started = time.thread_time()
        sensing.fuse()
        spent += time.thread_time() - started
        periods += 1
        sensing.state(top)
        between()
        top += PERIOD_S
    return 1e6 * spent / periods


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=10.0, help="replayed flight")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--core", type=int, default=0, help="the core the replay runs on")
    args = p.parse_args()
    os.sched_setaffinity(0, {args.core})
    events = inputs(args.seconds)
    sweep = bytearray(SWEEP_BYTES)
    ones = b"\x01" * len(sweep[::64])

    def evict() -> None:
        sweep[::64] = ones  # one byte of every cache line

    def nothing() -> None:
        pass

    def idle() -> None:
        time.sleep(IDLE_S)

    out: dict[str, object] = {"speed_probe_before": probe()}
    ways: dict[str, list[float]] = {"warm": [], "idle": [], "idle_busy_core": [], "evicted": []}
    for _ in range(args.rounds):
        ways["warm"].append(fuse_per_period_us(events, nothing))
        ways["idle"].append(fuse_per_period_us(events, idle))
        spinner = subprocess.Popen([sys.executable, "-c", SPINNER])
        try:
            os.sched_setaffinity(spinner.pid, {args.core})
            ways["idle_busy_core"].append(fuse_per_period_us(events, idle))
        finally:
            spinner.kill()
            spinner.wait()
        ways["evicted"].append(fuse_per_period_us(events, evict))
    warm = statistics.median(ways["warm"])
    out["fuse_us_per_period"] = {
        way: {"median": statistics.median(v), "rounds": v, "to_warm": statistics.median(v) / warm}
        for way, v in ways.items()
    }
    out["speed_probe_after"] = probe()
    print(as_json(out))


if __name__ == "__main__":
    main()
