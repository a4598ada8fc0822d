"""Throughput of the batched formation environment (not a test; prints JSON).

    .venv/bin/python bench/bench_formation_env.py [--episodes 8 32 128] [--periods 300]
        [--inner-loop firmware simulator]

For each inner loop and K: ``FormationEnv`` with K episodes of mixed graphs (the default
draw: s1, s2, p1, p2, stars and rings of 3–8 drones; slots of 3, 4, …, 8 drones in turn),
every flight-like option on (the default configuration: motor lag, each drone's rotors,
mocap noise and latency, the lab disturbances at their default odds; ``simulator`` without
the per-rotor spreads, which it has no rotors for), stepped ``--periods`` times on the constant
action plus noise after a warm-up. ``drone_steps_per_s``: drones × periods per wall second
(the trainer's environment steps per second with one row per drone), the median of the
repeats; ``drone_steps_per_s_reference``: the same on the reference machine (× the speed
probe's ``scale_to_reference``, taken before and after). One process, numpy on one thread.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from flightapp.config import load_scenario, smc_gains
from flightapp.control.gain_contract import constant_action
from flightapp.train.formation_env import FormationEnv, FormationEnvConfig

sys.path.insert(0, str(Path(__file__).resolve().parent))
from speed import probe

ROOT = Path(__file__).resolve().parents[1]
S1 = ROOT / "deploy" / "scenarios" / "s1.yaml"


def bench_episodes(k: int, inner: str, periods: int, repeats: int) -> dict[str, float | str]:
    scenario = load_scenario(S1)
    cfg = FormationEnvConfig(episodes=k)
    if inner == "simulator":
        cfg = dataclasses.replace(
            cfg, inner_loop="simulator", motor_spread_frac=0.0, motor_lag_spread_frac=0.0
        )
    env = FormationEnv(scenario, cfg)
    env.reset(seed=0)
    base = constant_action(smc_gains(scenario.spec.control.translational), 0.01)
    rng = np.random.default_rng(0)
    actions = base + rng.normal(0.0, 0.2, (periods, env.num_envs, base.size))
    for a in actions[:20]:  # warm-up
        env.step(a)
    rates = []
    for _ in range(repeats):
        started = time.perf_counter()
        for a in actions:
            env.step(a)
        wall = time.perf_counter() - started
        rates.append(env.num_envs * periods / wall)
    rate = statistics.median(rates)
    return {
        "inner_loop": inner,
        "episodes": k,
        "drones": env.num_envs,
        "periods": periods,
        "drone_steps_per_s": round(rate),
        "period_us": round(1e6 * env.num_envs / rate, 1),
        "drone_step_us": round(1e6 / rate, 3),
        "simulated_drone_s_per_wall_s": round(rate * env.dt, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, nargs="+", default=[8, 32, 128])
    parser.add_argument("--periods", type=int, default=300)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--inner-loop",
        nargs="+",
        default=["firmware", "simulator"],
        choices=["firmware", "simulator"],
    )
    args = parser.parse_args()
    before = probe()
    rows = [
        bench_episodes(k, inner, args.periods, args.repeats)
        for inner in args.inner_loop
        for k in args.episodes
    ]
    after = probe()
    scale = round(statistics.mean([before["scale_to_reference"], after["scale_to_reference"]]), 3)
    for row in rows:
        row["drone_steps_per_s_reference"] = round(float(row["drone_steps_per_s"]) * scale)
    out = {
        "benchmark": "formation_env",
        "probe_before": before,
        "probe_after": after,
        "scale_to_reference": scale,
        "cpu_count": os.cpu_count(),
        "results": rows,
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
