"""Policy inference in the numpy runtime, one observation per call (not a test; JSON).

    .venv/bin/python bench/bench_policy.py [--policy deploy/policies/position] [--iterations 20000]

Times ``GainPolicy.gains`` on a single (1, 6) observation, as the flight app calls it
once per 10 ms control period, after a warm-up; reports p50 / p99 / max in µs. Without a
shipped policy it times a freshly initialised 6→64→64→32→9 network of the same shape.
Also reports the trainer's throughput read from the shipped training logs.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import sys
import time
from pathlib import Path

import numpy as np

from flightapp.config.policy_file import load_policy, policy_paths, save_policy
from flightapp.control.policy import GainPolicy

sys.path.insert(0, str(Path(__file__).resolve().parent))
from timing import summary_us

ROOT = Path(__file__).resolve().parents[1]


def random_policy(path: Path) -> Path:
    rng = np.random.default_rng(0)
    sizes = [6, 64, 64, 32, 9]
    weights = [rng.normal(0, 1 / np.sqrt(a), (b, a)) for a, b in itertools.pairwise(sizes)]
    biases = [np.zeros(b) for b in sizes[1:]]
    save_policy(
        path,
        weights,
        biases,
        ["tanh", "tanh", "tanh", "linear"],
        loop="position",
        obs_mean=np.zeros(6),
        obs_var=np.ones(6),
        clip_obs=10.0,
        gain_floor_eps=0.01,
        fallback_gains=np.ones(9),
    )
    return path


def time_policy(p: GainPolicy, iterations: int) -> dict[str, float]:
    rng = np.random.default_rng(1)
    obs = rng.normal(size=(iterations + 1000, 1, 6))
    samples = np.empty(iterations)
    for k in range(iterations + 1000):
        start = time.perf_counter_ns()
        p.gains(obs[k])
        elapsed = time.perf_counter_ns() - start
        if k >= 1000:
            samples[k - 1000] = elapsed / 1e3
    return summary_us("policy_gains", samples)


def training_throughput(loop: str) -> dict[str, float] | None:
    progress = ROOT / "deploy" / "policies" / f"{loop}_progress.csv"
    header = ROOT / "deploy" / "policies" / f"{loop}.json"
    if not progress.is_file() or not header.is_file():
        return None
    with progress.open(encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    steps = np.array([float(r["steps_per_s"]) for r in rows])
    info = json.loads(header.read_text(encoding="utf-8"))["training"]
    total_steps = float(rows[-1]["env_steps"])
    return {
        f"{loop}_episodes": float(rows[-1]["episodes"]),
        f"{loop}_env_steps": total_steps,
        f"{loop}_wall_s": float(info["wall_s_this_call"]),
        f"{loop}_env_steps_per_s_overall": total_steps / float(info["wall_s_this_call"]),
        f"{loop}_steps_per_s_median_iteration": float(np.median(steps)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", type=Path, default=ROOT / "deploy" / "policies" / "position")
    parser.add_argument("--iterations", type=int, default=20000)
    args = parser.parse_args()
    path = args.policy
    if not policy_paths(path)[0].is_file():
        path = random_policy(Path("/tmp") / "bench_policy")
    report: dict[str, object] = {"policy": str(path), "goal_p99_us": 50}
    report |= time_policy(load_policy(path), args.iterations)
    for loop in ("position", "attitude"):
        report |= training_throughput(loop) or {}
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
