"""Two flight apps' CPU side by side: which of two variants costs less (not a test).

    .venv/bin/python bench/bench_app_pair.py [--a-tree DIR] [--b-tree DIR]
        [--a-extra 'imu_hz: 200'] [--b-extra 'imu_hz: 100'] [--seconds 30] [--rounds 3]

This machine's speed drifts by a factor of two within minutes, so the CPU of two variants
measured one after the other mostly measures the drift. Here the two fly *at the same time*:
each round starts two one-drone rehearsals in real time (a world, an app, the rehearsal
process each), variant A and variant B, and samples each app's CPU by thread from ``/proc``
over the middle half of its formation. Whatever the machine does in that minute, it does to
both, so the ratio B / A of their CPU holds where the absolute figures do not. The order of
the two starts alternates between rounds.

A variant is a source tree (``--a-tree``, ``--b-tree``: a checkout of the project, put first
on the apps' ``PYTHONPATH``; this checkout by default) and lines added to the rehearsal file
(``--a-extra``, ``--b-extra``, e.g. ``imu_hz: 100``) and environment variables of its
processes (``--a-env``, ``--b-env``, ``KEY=VALUE``). The two need a core each at most: four
processes that sleep most of a period, on a two-core machine. Prints JSON: the speed probe
before and after, each round's shares, and the ratios' median and range.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))
from bench_pi_core import AppWatcher, find_flightapp, tasks  # noqa: E402
from bench_rehearsal import rehearsal_file, star_graph, timing  # noqa: E402
from speed import probe  # noqa: E402
from timing import as_json, spread  # noqa: E402

from flightapp.flightlog import read_flight  # noqa: E402


def find_app(logdir: Path) -> int | None:
    """The pid of the flight app writing its log under ``logdir``, if it runs."""
    needle = str(logdir).encode()
    return find_flightapp(
        lambda argv: b"--log-dir" in argv and any(a.startswith(needle) for a in argv)
    )


class Sampler(AppWatcher):
    """Samples one app's CPU by thread every 50 ms, from its start to its exit."""

    def __init__(self, logdir: Path) -> None:
        super().__init__()
        self.logdir = logdir

    def find(self) -> int | None:
        return find_app(self.logdir)

    def watch(self, pid: int) -> bool:
        threads, now = tasks(pid), time.time()
        for tid in threads:
            self.threads.sample(pid, tid, now)
        return bool(threads)

    def shares(self, start: float, end: float) -> dict[str, float]:
        """CPU s per wall s between two instants, by :func:`thread_group`, and ``process``."""
        by = self.threads.shares(start, end, thread_group)
        by["process"] = sum(by.values())
        return by


ZENOH_THREADS = ("tx-", "rx-", "acc-", "app-", "net-")


def thread_group(name: str) -> str:
    """``main``; ``zenoh`` (its runtime's threads name themselves ``tx-0``, ``rx-1``, …);
    ``unnamed`` for the threads that keep the process's name (``flightapp``): MAVSDK's C++
    threads, which run its MAVLink receiving and the IMU callback into Python, and any
    thread of Python's or OpenBLAS's; else the thread's own name."""
    if name == "main":
        return "main"
    if name.startswith(ZENOH_THREADS):
        return "zenoh"
    return "unnamed" if name == "flightapp" else name


def b_over_a(rounds: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """Per thread group, the ratio of B's CPU to A's in each round: median, range, count
    (rounds where either app did not fly its formation are left out)."""
    ratios: dict[str, list[float]] = {}
    for r in rounds:
        a, b = r["a"]["cpu_share_here"], r["b"]["cpu_share_here"]
        if a and b:
            for key in sorted(a.keys() & b.keys()):
                if a[key] > 0:
                    ratios.setdefault(key, []).append(b[key] / a[key])
    return {key: {**spread(v), "rounds": len(v)} for key, v in sorted(ratios.items())}


def launch(
    tree: Path, extra: str, tmp: Path, seconds: float, env_extra: dict[str, str]
) -> tuple[subprocess.Popen[str], Path]:
    """One one-drone real-time rehearsal of ``tree``'s code, started (not awaited)."""
    lines = "time: realtime\n" + extra.replace("\\n", "\n") + "\n"
    graph = star_graph(1, tmp / "star.yaml")
    spec = rehearsal_file(tmp / "rehearsal.yaml", seconds, graph, lines, tree / "deploy")
    out = tmp / "out"
    path = f"{tree}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"
    env = {**os.environ, **env_extra, "PYTHONPATH": path}
    proc = subprocess.Popen(
        [sys.executable, "-m", "flightapp.rehearse.cli", str(spec), "--out", str(out), "-q"],
        cwd=tree, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    return proc, out


def middle_of_formation(out: Path) -> tuple[float, float] | None:
    walls = [r["wall_s"] for r in read_flight(out / "drone1.mcap").topics.get("/timing", [])]
    if len(walls) < 100:
        return None
    a, b = walls[0], walls[-1]
    return a + (b - a) / 4, b - (b - a) / 4


def env_of(pairs: list[str]) -> dict[str, str]:
    """``KEY=VALUE`` arguments as a dict."""
    return dict(p.split("=", 1) for p in pairs)


def one_round(args: argparse.Namespace, b_first: bool) -> dict[str, Any]:
    variants = {
        "a": (args.a_tree, args.a_extra, env_of(args.a_env)),
        "b": (args.b_tree, args.b_extra, env_of(args.b_env)),
    }
    order = ["b", "a"] if b_first else ["a", "b"]
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        runs: dict[str, tuple[subprocess.Popen[str], Path, Sampler]] = {}
        for key in order:
            (tmp / key).mkdir()
            tree, extra, env = variants[key]
            proc, out = launch(Path(tree), extra, tmp / key, args.seconds, env)
            sampler = Sampler(out)
            sampler.start()
            runs[key] = (proc, out, sampler)
        result: dict[str, Any] = {"b_started_first": b_first}
        for key, (proc, out, sampler) in runs.items():
            stdout, stderr = proc.communicate(timeout=args.seconds * 30 + 300)
            sampler.done.set()
            sampler.join()
            window = middle_of_formation(out)
            report = json.loads(stdout) if stdout.strip() else {"error": stderr[-500:]}
            result[key] = {
                "exit_codes": report.get("exit_codes"),
                "timing": timing(out, [1]) if window else None,
                "cpu_share_here": sampler.shares(*window) if window else None,
            }
        return result


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--a-tree", default=str(ROOT), help="variant A's source tree")
    p.add_argument("--b-tree", default=str(ROOT), help="variant B's source tree")
    p.add_argument("--a-extra", default="", help="lines added to A's rehearsal file")
    p.add_argument("--b-extra", default="", help="lines added to B's rehearsal file")
    p.add_argument("--a-env", action="append", default=[], help="KEY=VALUE for A's processes")
    p.add_argument("--b-env", action="append", default=[], help="KEY=VALUE for B's processes")
    p.add_argument("--seconds", type=float, default=30.0, help="formation flight")
    p.add_argument("--rounds", type=int, default=3)
    args = p.parse_args()
    out: dict[str, Any] = {
        "speed_probe_before": probe(),
        "a": {"tree": args.a_tree, "extra": args.a_extra},
        "b": {"tree": args.b_tree, "extra": args.b_extra},
        "rounds": [],
    }
    for k in range(args.rounds):
        out["rounds"].append(one_round(args, b_first=k % 2 == 1))
    out["speed_probe_after"] = probe()
    out["b_over_a"] = b_over_a(out["rounds"])
    machine = (out["speed_probe_before"]["py_loop_ns"] + out["speed_probe_after"]["py_loop_ns"]) / 2
    # CPU time scales with py_loop_ns: this machine's share over its scale to the reference
    # states it on the reference machine (± the drift between the two probes).
    out["process_share_of_reference_core"] = {
        key: [r[key]["cpu_share_here"]["process"] / (machine / 100.0)
              for r in out["rounds"] if r[key]["cpu_share_here"]]
        for key in ("a", "b")
    }  # fmt: skip
    print(as_json(out))


if __name__ == "__main__":
    main()
