"""Does one flight app fly on a Pi-class core? Real time on an emulated slow core (not a test).

    .venv/bin/python bench/bench_pi_core.py [--target-ns 300] [--seconds 30] [--core 1]

A companion computer of the Raspberry Pi class runs this project's Python about three times
slower than the reference machine (``py_loop_ns`` ≈ 300 against 100). This bench makes one core
of this machine that slow for one flight app and flies it in real time:

- A *slowing* process pinned to ``--core`` busies the core for a fixed share of every
  millisecond and sleeps the rest; the app's every thread (its main thread, MAVSDK's, Zenoh's)
  is moved to that core at the lowest priority (nice 19), so it runs only in the gaps. Its
  work stretches by 1 / (1 − share), in slices far shorter than its 10 ms period, as on a slower
  CPU. The share is set from the machine's speed probe and corrected once, so that the speed
  probe run *on that core, at that priority* reads ``--target-ns``; the probe is taken that way
  before and after the flight and reported.
- The rest of the rehearsal (the world, the other drone's app, the rehearsal itself) is pinned
  to the other cores.
- The flight: the two-drone star (drone 1 on the leader, drone 2 on drone 1: one neighbour
  each; ``--drones 1`` flies drone 1 alone), ``time: realtime``, ``--seconds`` of formation;
  drone ``--drone`` is the one on the slow core; ``--imu-hz`` the IMU rate the apps fuse.

Reports the app's deadline misses, period jitter, its cycle's wall and CPU time, the neighbour
age, and the app's whole-process CPU over the middle of the formation (``/proc``, every thread)
as a share of this machine's core, of the reference core and of the emulated core. It needs a
machine that is otherwise quiet: anything else scheduled on the slow core at normal priority
takes the app's gaps too. Prints JSON with the machine's probe before and after.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))
from bench_rehearsal import rehearse, star_graph, timing  # noqa: E402
from speed import probe  # noqa: E402
from timing import as_json  # noqa: E402

from flightapp.flightlog import read_flight  # noqa: E402

PERIOD_S = 0.001  # the slowing process's cycle: busy, then asleep
LOWEST = 19  # nice of the app's threads on the slow core

SLOWER = """
import os, sys, time
os.sched_setaffinity(0, {%d})
period, busy = %r, %r
clock, nap = time.perf_counter, time.sleep
t = clock()
while True:
    end = t + busy
    while clock() < end:
        pass
    t += period
    rest = t - clock()
    if rest > 0:
        nap(rest)
    else:
        t = clock()
"""

ON_CORE_PROBE = """
import os, sys, json
os.sched_setaffinity(0, {%d})
os.setpriority(os.PRIO_PROCESS, 0, %d)
sys.path.insert(0, %r)
from speed import probe
print(json.dumps(probe()))
"""


def slow_core(core: int, share: float) -> subprocess.Popen[bytes]:
    """A process that keeps ``core`` busy for ``share`` of every millisecond."""
    code = SLOWER % (core, PERIOD_S, PERIOD_S * share)
    return subprocess.Popen([sys.executable, "-c", code])


def probe_on(core: int) -> dict[str, float]:
    """The speed probe as the app runs: on ``core``, at the app's priority."""
    code = ON_CORE_PROBE % (core, LOWEST, str(ROOT / "bench"))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return dict(json.loads(out.stdout))


def emulate(core: int, target_ns: float) -> tuple[subprocess.Popen[bytes], dict[str, float], float]:
    """Start the slowing process with the share that makes the probe on ``core`` read
    ``target_ns``: a first guess from the machine's probe, then one correction."""
    machine = probe()["py_loop_ns"]
    share = min(max(1.0 - machine / target_ns, 0.0), 0.95)
    proc = slow_core(core, share)
    seen = probe_on(core)
    free = (1.0 - share) * seen["py_loop_ns"] / target_ns  # the gaps' share that gives target
    corrected = min(max(1.0 - free, 0.0), 0.95)
    if abs(corrected - share) > 0.02:
        proc.kill()
        proc.wait()
        share = corrected
        proc = slow_core(core, share)
        seen = probe_on(core)
    return proc, seen, share


def tasks(pid: int) -> list[int]:
    try:
        return [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    except FileNotFoundError:
        return []


def find_flightapp(matches: Callable[[list[bytes]], bool]) -> int | None:
    """The pid of a running ``flightapp`` whose argv ``matches``, if there is one."""
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            argv = Path(f"/proc/{entry}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        names = [os.path.basename(a.decode(errors="replace")) for a in argv[:2]]
        if "flightapp" in names and matches(argv):
            return int(entry)
    return None


def find_app(drone: int) -> int | None:
    """The pid of ``flightapp --id <drone>``, if it runs."""
    wanted = str(drone).encode()

    def is_it(argv: list[bytes]) -> bool:
        i = argv.index(b"--id") if b"--id" in argv else len(argv)
        return i + 1 < len(argv) and argv[i + 1] == wanted

    return find_flightapp(is_it)


def process_cpu_s(pid: int, tid: int | None = None) -> float | None:
    """User + system CPU of every thread of ``pid`` so far (``/proc/PID/stat``), or of its
    thread ``tid`` alone."""
    stat = f"/proc/{pid}/stat" if tid is None else f"/proc/{pid}/task/{tid}/stat"
    try:
        fields = Path(stat).read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class AppWatcher(threading.Thread):
    """Finds a flight app's process (:meth:`find`), then calls :meth:`watch` on it every
    50 ms until :attr:`done` is set or :meth:`watch` says the app is gone; its threads' CPU
    goes into :attr:`threads`."""

    def __init__(self) -> None:
        super().__init__(daemon=True)
        self.pid: int | None = None
        self.threads = ThreadSamples()
        self.done = threading.Event()

    def find(self) -> int | None:
        raise NotImplementedError

    def watch(self, pid: int) -> bool:
        """One look at the running app; False once it has exited."""
        raise NotImplementedError

    def run(self) -> None:
        while not self.done.wait(0.05):
            if self.pid is None:
                self.pid = self.find()
            elif not self.watch(self.pid):
                return


class Mover(AppWatcher):
    """Moves the app's threads onto the slow core at the lowest priority as they appear
    (MAVSDK and Zenoh start theirs after the app starts), and samples its CPU."""

    def __init__(self, drone: int, core: int) -> None:
        super().__init__()
        self.drone, self.core = drone, core
        self.moved: set[int] = set()
        self.samples: list[tuple[float, float]] = []  # (wall time, process CPU s)
        self.main_samples: list[tuple[float, float]] = []  # (wall time, main thread CPU s)

    def find(self) -> int | None:
        return find_app(self.drone)

    def watch(self, pid: int) -> bool:
        threads = tasks(pid)
        if not threads:
            if len(self.samples) > 1:  # this run's app has exited: its samples stay
                return False
            # an earlier run's app, exiting: look again
            self.pid, self.samples, self.main_samples = None, [], []
            return True
        for tid in threads:
            if tid in self.moved:
                continue
            try:
                os.sched_setaffinity(tid, {self.core})
                os.setpriority(os.PRIO_PROCESS, tid, LOWEST)
                self.moved.add(tid)
            except (ProcessLookupError, PermissionError):
                pass
        cpu, main = process_cpu_s(pid), process_cpu_s(pid, pid)
        if cpu is not None and main is not None:
            now = time.time()
            self.samples.append((now, cpu))
            self.main_samples.append((now, main))
            for tid in threads:
                self.threads.sample(pid, tid, now)
        return True


class ThreadSamples:
    """Each thread's name (``/proc/PID/task/TID/comm``; the main thread as ``main``) and its
    (wall time, CPU s) samples."""

    def __init__(self) -> None:
        self.threads: dict[int, tuple[str, list[tuple[float, float]]]] = {}

    def sample(self, pid: int, tid: int, now: float) -> None:
        if tid not in self.threads:
            try:
                name = Path(f"/proc/{pid}/task/{tid}/comm").read_text().strip()
            except OSError:
                return
            self.threads[tid] = ("main" if tid == pid else name, [])
        cpu = process_cpu_s(pid, tid)
        if cpu is not None:
            self.threads[tid][1].append((now, cpu))

    def shares(
        self, start: float, end: float, group: Callable[[str], str] = str
    ) -> dict[str, float]:
        """CPU seconds per wall second between two instants, summed over the threads of each
        ``group(name)``, largest first."""
        shares: dict[str, float] = {}
        for name, samples in self.threads.values():
            share = cpu_share(samples, start, end)
            if share == share:  # not NaN: the thread lived through the window
                key = group(name)
                shares[key] = shares.get(key, 0.0) + share
        return dict(sorted(shares.items(), key=lambda kv: -kv[1]))


def cpu_share(samples: list[tuple[float, float]], start: float, end: float) -> float:
    """The process's CPU seconds per wall second between two instants (the samples nearest)."""
    inside = [(t, c) for t, c in samples if start <= t <= end]
    if len(inside) < 2:
        return float("nan")
    (t0, c0), (t1, c1) = inside[0], inside[-1]
    return (c1 - c0) / (t1 - t0)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--target-ns", type=float, default=300.0, help="py_loop_ns of the slow core")
    p.add_argument("--seconds", type=float, default=30.0, help="formation flight")
    p.add_argument("--core", type=int, default=1, help="the core made slow")
    p.add_argument("--drones", type=int, default=2, choices=(1, 2), help="the star's size")
    p.add_argument("--drone", type=int, default=1, choices=(1, 2), help="the app on it")
    p.add_argument("--imu-hz", type=float, default=200.0, help="the apps' IMU rate (imu_hz)")
    args = p.parse_args()
    others = set(os.sched_getaffinity(0)) - {args.core}
    if args.core not in os.sched_getaffinity(0) or not others:
        sys.exit(f"bench_pi_core: needs core {args.core} and another core")
    out: dict[str, Any] = {"speed_probe_before": probe(), "imu_hz": args.imu_hz}
    slower, seen, share = emulate(args.core, args.target_ns)
    out["slow_core"] = {"core": args.core, "busy_share": round(share, 3),
                        "probe_on_it_before": seen}  # fmt: skip
    mover = Mover(args.drone, args.core)
    try:
        os.sched_setaffinity(0, others)  # the rehearsal and its children stay off the core
        mover.start()
        with tempfile.TemporaryDirectory() as tmp_name:
            tmp = Path(tmp_name)
            graph = star_graph(args.drones, tmp / "star.yaml")
            extra = f"time: realtime\nimu_hz: {args.imu_hz}\n"
            result, logs = rehearse(tmp, args.seconds, graph, extra)
            mover.done.set()
            mover.join()
            out["exit_codes"] = result["exit_codes"]
            out["diagnosis"] = result.get("diagnosis", [])
            out["app"] = timing(logs, [args.drone])
            walls = [r["wall_s"] for r in read_flight(logs / f"drone{args.drone}.mcap")
                     .topics.get("/timing", [])]  # fmt: skip
        out["app"]["threads_moved"] = len(mover.moved)
        if walls:
            a, b = walls[0], walls[-1]
            middle = (a + (b - a) / 4, b - (b - a) / 4)
            out["app"]["process_cpu_share_here"] = cpu_share(mover.samples, *middle)
            out["app"]["main_thread_cpu_share_here"] = cpu_share(mover.main_samples, *middle)
            out["app"]["threads_cpu_share_here"] = mover.threads.shares(*middle)
        out["slow_core"]["probe_on_it_after"] = probe_on(args.core)  # still slowed
    finally:
        slower.kill()
        slower.wait()
    out["speed_probe_after"] = probe()
    machine = (out["speed_probe_before"]["py_loop_ns"] + out["speed_probe_after"]["py_loop_ns"]) / 2
    slow = (seen["py_loop_ns"] + out["slow_core"]["probe_on_it_after"]["py_loop_ns"]) / 2
    share_here = out["app"].get("process_cpu_share_here", float("nan"))
    # CPU time scales with py_loop_ns: divide by this machine's scale_to_reference to state
    # it on the reference machine, multiply by the slow core's own to state it there.
    out["app"]["process_cpu_share_of_reference_core"] = share_here / (machine / 100.0)
    main_here = out["app"].get("main_thread_cpu_share_here", float("nan"))
    out["app"]["main_thread_cpu_share_of_reference_core"] = main_here / (machine / 100.0)
    out["app"]["process_cpu_share_of_slow_core"] = share_here * slow / machine
    out["app"]["process_cpu_share_of_300ns_core"] = share_here * 300.0 / machine
    print(as_json(out))


if __name__ == "__main__":
    main()
