"""Does one flight app fly on a Pi-class core? Real time on an emulated slow core (not a test).

    .venv/bin/python bench/bench_pi_core.py [--target-ns 300] [--seconds 30] [--core 1]

A companion computer of the Raspberry Pi class runs this project's Python about three times
slower than the reference machine (``py_loop_ns`` ≈ 300 against 100). This bench makes one core
of this machine that slow for one flight app and flies it in real time:

- A *slowing* process (``bench/slow_core.py``) pinned to ``--core`` busies the core for a
  share of every millisecond and sleeps the rest; the app's every thread (its main thread,
  MAVSDK's, Zenoh's) is moved to that core at the lowest priority (``SCHED_IDLE``), so it runs
  only in the gaps. Its work stretches by 1 / (1 − share), in slices far shorter than its 10 ms
  period, as on a slower CPU. The share follows the machine's own speed as it moves (the
  slowing process times its busy work, the speed probe's loop) and is corrected once, so that
  the speed probe run *on that core, at that priority* reads ``--target-ns``; the probe is
  taken that way before and after the flight, and what the slowing process tracked (the
  machine's ns an iteration, its share: min, median, max) is reported.
- The rest of the rehearsal (the world, the other drone's app, the rehearsal itself) is pinned
  to the other cores.
- ``--loop-alone`` puts only the app's main thread (its asyncio loop: the filter, the laws,
  the fence, the log) on the slow core and leaves its MAVSDK and Zenoh threads on the other
  core, at full speed: a companion whose loop has a Pi-class core of its own
  (``flightapp --loop-cpu``), the libraries' threads on the others.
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
from timing import as_json, spread  # noqa: E402

from flightapp.flightlog import read_flight  # noqa: E402

# The app's threads on the slow core, and the probe there, run as SCHED_IDLE: at nice 19 a
# thread that wakes may still preempt the slowing process (CFS favours a sleeper), and the app
# wakes some 1 700 times a second.
IDLE = os.SCHED_IDLE

ON_CORE_PROBE = """
import os, sys, json
os.sched_setaffinity(0, {%d})
os.sched_setscheduler(0, %d, os.sched_param(0))
sys.path.insert(0, %r)
from speed import probe
print(json.dumps(probe()))
"""


def slow_core(
    core: int, target_ns: float, machine_ns: float, correction: float
) -> subprocess.Popen[str]:
    """``bench/slow_core.py``: ``core`` kept as slow as ``target_ns`` while the machine's own
    speed moves."""
    argv = [sys.executable, str(ROOT / "bench" / "slow_core.py"), "--core", str(core),
            "--target-ns", str(target_ns), "--machine-ns", str(machine_ns),
            "--correction", str(correction)]  # fmt: skip
    return subprocess.Popen(argv, stdout=subprocess.PIPE, text=True)


def stop_slowing(proc: subprocess.Popen[str]) -> dict[str, dict[str, float]]:
    """Ends a slowing process; what it tracked (its once-a-second lines): the spread of the
    machine's ns an iteration, of the busy share it set and of the CPU share it got."""
    proc.kill()
    out, _ = proc.communicate()
    rows = [tuple(map(float, line.split())) for line in out.splitlines() if line.strip()]
    names = ("machine_ns", "share", "busy_cpu")
    return {name: spread([r[i] for r in rows]) for i, name in enumerate(names)}


def probe_on(core: int) -> dict[str, float]:
    """The speed probe as the app runs: on ``core``, at the app's priority."""
    code = ON_CORE_PROBE % (core, IDLE, str(ROOT / "bench"))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return dict(json.loads(out.stdout))


def emulate(core: int, target_ns: float) -> tuple[subprocess.Popen[str], dict[str, float], float]:
    """Start the slowing process so that the probe on ``core`` reads ``target_ns``: its share
    follows the machine's speed, and one correction (``seen / target``) takes up what that
    formula leaves out (the switches, the gaps' cold caches). Returns the process, the probe
    on the core and the correction."""
    machine = probe()["py_loop_ns"]
    proc = slow_core(core, target_ns, machine, 1.0)
    seen = probe_on(core)
    correction = seen["py_loop_ns"] / target_ns
    if abs(correction - 1.0) > 0.02:
        stop_slowing(proc)
        proc = slow_core(core, target_ns, machine, correction)
        seen = probe_on(core)
    else:
        correction = 1.0
    return proc, seen, correction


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
    (MAVSDK and Zenoh start theirs after the app starts), and samples its CPU. With
    ``libs_core`` only the main thread goes to ``core``; the others go to ``libs_core``."""

    def __init__(self, drone: int, core: int, libs_core: int | None = None) -> None:
        super().__init__()
        self.drone, self.core, self.libs_core = drone, core, libs_core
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
            core = self.core if tid == pid or self.libs_core is None else self.libs_core
            try:
                os.sched_setaffinity(tid, {core})
                if core == self.core:
                    os.sched_setscheduler(tid, IDLE, os.sched_param(0))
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
    p.add_argument("--logs", type=Path, help="keep the rehearsal's files here (default: none)")
    p.add_argument(
        "--loop-alone", action="store_true",
        help="only the app's main thread on the slow core; its libraries' threads on another",
    )  # fmt: skip
    args = p.parse_args()
    others = set(os.sched_getaffinity(0)) - {args.core}
    if args.core not in os.sched_getaffinity(0) or not others:
        sys.exit(f"bench_pi_core: needs core {args.core} and another core")
    out: dict[str, Any] = {"speed_probe_before": probe(), "imu_hz": args.imu_hz,
                           "loop_alone": args.loop_alone}  # fmt: skip
    slower, seen, correction = emulate(args.core, args.target_ns)
    out["slow_core"] = {"core": args.core, "correction": round(correction, 3),
                        "probe_on_it_before": seen}  # fmt: skip
    mover = Mover(args.drone, args.core, min(others) if args.loop_alone else None)
    try:
        os.sched_setaffinity(0, others)  # the rehearsal and its children stay off the core
        mover.start()
        with tempfile.TemporaryDirectory() as tmp_name:
            tmp = Path(tmp_name) if args.logs is None else args.logs
            tmp.mkdir(parents=True, exist_ok=True)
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
        out["slow_core"]["tracked"] = stop_slowing(slower)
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
    # What the app and its loop took of the time the slowing process left (its median CPU
    # share over the run): the direct reading, where the figures above assume that the
    # machine held still between its two probes.
    busy = out["slow_core"]["tracked"]["busy_cpu"]
    if busy:
        out["app"]["process_cpu_share_of_gaps"] = share_here / (1.0 - busy["median"])
        out["app"]["main_thread_cpu_share_of_gaps"] = main_here / (1.0 - busy["median"])
    print(as_json(out))


if __name__ == "__main__":
    main()
