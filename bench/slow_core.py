"""One core of this machine made as slow as a slower machine, and kept so (not a test).

    python bench/slow_core.py --core 1 --target-ns 300 [--machine-ns 70] [--correction 1.0]

Run by ``bench/bench_pi_core.py``. The process pins itself to ``--core`` and, every
millisecond, keeps it busy for a share and sleeps the rest; work at the lowest priority on that
core runs only in the gaps, so it runs ``1 / (1 − share)`` times slower. A fixed share would
track this machine's own speed, and this machine moves by 1.5× within a minute (the speed
probe read 54 and 81 ns in one run): the emulated core went from 193 to 379 ns while its
share stayed put. So the busy work is the speed probe's own loop (``s += i * i``), timed
while it runs, and the share follows it: the gaps are ``correction × machine_ns / target_ns``
of each period, ``machine_ns`` the loop's ns an iteration over the last ~0.1 s of busy time,
``correction`` the factor that made the speed probe on the slow core read the target when
:func:`bench_pi_core.emulate` checked it. Once a second it prints ``machine_ns share busy``
on a line of its own, for the bench's JSON: ``busy`` is the CPU it got over that second, less
than ``share`` where what runs in the gaps took some of its time.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

PERIOD_S = 0.001  # busy, then asleep, every millisecond
CHUNK = 100  # loop iterations between looks at the clock
MAX_SHARE = 0.95
SMOOTHING = 0.01  # per period: a time constant of about 100 periods of busy time


def busy_share(machine_ns: float, target_ns: float, correction: float = 1.0) -> float:
    """The share of each period to keep the core busy so that what runs in the gaps runs at
    ``target_ns`` while the machine runs at ``machine_ns`` (0 if the machine is slower)."""
    free = correction * machine_ns / target_ns
    return min(max(1.0 - free, 0.0), MAX_SHARE)


class SpeedTracker:
    """This machine's speed in ns a loop iteration, smoothed over the busy phases it sees."""

    def __init__(self, seed_ns: float, smoothing: float = SMOOTHING) -> None:
        self.ns = seed_ns
        self.smoothing = smoothing

    def add(self, iterations: int, elapsed_s: float) -> float:
        if iterations > 0 and elapsed_s > 0.0:
            seen = elapsed_s / iterations * 1e9
            self.ns += self.smoothing * (seen - self.ns)
        return self.ns


def run(core: int, target_ns: float, machine_ns: float, correction: float) -> None:
    os.sched_setaffinity(0, {core})
    clock, nap = time.perf_counter, time.sleep
    tracker = SpeedTracker(machine_ns)
    share = busy_share(tracker.ns, target_ns, correction)
    t = clock()
    next_report, reported, cpu_reported = t + 1.0, t, time.process_time()
    while True:
        end = t + PERIOD_S * share
        n, s = 0, 0
        started = clock()
        while True:  # one chunk at least: with a share of 0 the speed must still be read
            for i in range(CHUNK):
                s += i * i
            n += CHUNK
            now = clock()
            if now >= end:
                break
        share = busy_share(tracker.add(n, now - started), target_ns, correction)
        if now >= next_report:
            cpu = time.process_time()
            busy = (cpu - cpu_reported) / (now - reported)  # the share it got, not the one it set
            print(f"{tracker.ns:.2f} {share:.4f} {busy:.4f}", flush=True)
            next_report, reported, cpu_reported = next_report + 1.0, now, cpu
        t += PERIOD_S
        rest = t - clock()
        if rest > 0:
            nap(rest)
        else:
            t = clock()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--core", type=int, required=True)
    p.add_argument("--target-ns", type=float, required=True)
    p.add_argument("--machine-ns", type=float, default=70.0, help="first guess (the probe's)")
    p.add_argument("--correction", type=float, default=1.0)
    args = p.parse_args()
    try:
        run(args.core, args.target_ns, args.machine_ns, args.correction)
    except KeyboardInterrupt:
        sys.exit(0)


if __name__ == "__main__":
    main()
