"""How often whole formations fail in the formation environment (not a test; prints JSON).

    .venv/bin/python bench/bench_formation_failures.py [--periods 2000] [--sigma 0 0.1 0.2 0.3 0.45]

Two tables, each on 16 formations of p1's scenario (its vehicle and constant gains), seed 0:

* ``variants``: the scenario's constant gains on the environment with its newer options one
  group at a time (the simulator's inner loop with none of them, the lab's disturbances, the
  firmware's inner loop, everything: the default);
* ``exploration``: the default environment on the constant action plus Gaussian noise of std
  σ on the raw action (PPO's exploration), the actions' noise seeded.

A formation fails when one drone's consensus error leaves the environment's bound (or its
state stops being finite); ``failed`` counts those among the ``formations_ended`` in
``--periods`` periods, ``mean_return`` is per drone episode. Counts, not timings: the speed
probe is in the JSON only as the record of the machine.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from flightapp.config import load_scenario, smc_gains
from flightapp.control.gain_contract import constant_action
from flightapp.train.formation_env import FormationEnv, FormationEnvConfig

sys.path.insert(0, str(Path(__file__).resolve().parent))
from speed import probe

ROOT = Path(__file__).resolve().parents[1]
P1 = ROOT / "deploy" / "scenarios" / "p1.yaml"
NO_LAB = {
    "fan_probability": 0.0,
    "rope_probability": 0.0,
    "gust_probability": 0.0,
    "cog_offset_max_m": 0.0,
}
NO_ROTORS = {"motor_spread_frac": 0.0, "motor_lag_spread_frac": 0.0}
VARIANTS: dict[str, dict[str, Any]] = {
    "simulator loop, none of the new options": {"inner_loop": "simulator", **NO_LAB, **NO_ROTORS},
    "simulator loop, lab disturbances": {"inner_loop": "simulator", **NO_ROTORS},
    "firmware, none of the new options": {**NO_LAB, **NO_ROTORS},
    "firmware, everything (default)": {},
}


def count(cfg: FormationEnvConfig, periods: int, sigma: float) -> dict[str, Any]:
    env = FormationEnv(load_scenario(P1), cfg)
    env.reset(seed=0)
    gains = smc_gains(env.scenario.spec.control.translational)
    base = np.tile(constant_action(gains, cfg.gain_floor_eps), (env.num_envs, 1))
    rng = np.random.default_rng(1)
    running = np.zeros(env.num_envs)
    returns: list[float] = []
    ended = failed = 0
    graphs: dict[str, int] = {}
    for _ in range(periods):
        names = [ep.name if ep else "" for ep in env.episodes]
        r = env.step(base + rng.normal(0.0, sigma, base.shape) if sigma > 0.0 else base)
        running += r.reward
        for slot in np.unique(env.slot_of[r.terminated | r.truncated]):
            rows = env.slot_of == slot
            ended += 1
            if r.terminated[rows].any():
                failed += 1
                graphs[names[slot]] = graphs.get(names[slot], 0) + 1
            returns.extend(running[rows].tolist())
            running[rows] = 0.0
    return {
        "formations_ended": ended,
        "failed": failed,
        "failed_graphs": dict(sorted(graphs.items())),
        "mean_return": round(float(np.mean(returns)), 1) if returns else None,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--periods", type=int, default=2000)
    parser.add_argument("--sigma", type=float, nargs="+", default=[0.0, 0.1, 0.2, 0.3, 0.45])
    args = parser.parse_args()
    before = probe()
    base = FormationEnvConfig(episodes=16)
    variants = {
        name: count(dataclasses.replace(base, **kw), args.periods, 0.0)
        for name, kw in VARIANTS.items()
    }
    exploration = {str(s): count(base, args.periods, s) for s in args.sigma}
    out = {
        "benchmark": "formation_failures",
        "probe_before": before,
        "probe_after": probe(),
        "periods": args.periods,
        "variants": variants,
        "exploration": exploration,
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
