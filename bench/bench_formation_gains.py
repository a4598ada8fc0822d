"""Gain sources on the formation environment's holdout draws (not a test; prints JSON).

    .venv/bin/python bench/bench_formation_gains.py [--seeds 0 777]
        [--cmaes deploy/policies/position_cmaes_formation_p1.json]
        [--policies deploy/policies/formation deploy/policies/formation-firmware]

For each seed: a fresh ``FormationEnv`` of 16 formations (the default configuration, p1's
scenario) reset with it, flown for one episode per slot with the scenario's constant gains,
each CMA-ES file's constants and each policy folder's position policy (its gains of every
drone's observation, every period, as the app computes them). ``mean_return``: per drone, the
first episode's return (as ``flightapp.train.cmaes`` scores a candidate; seed 0 is its
holdout draw), ``formations_failed`` of the 16. Returns and counts, not timings.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from flightapp.config import load_scenario, load_tuned_gains, smc_gains
from flightapp.config.paths import shown
from flightapp.config.policy_file import load_policy
from flightapp.control.gain_contract import action_for_gains, constant_action
from flightapp.control.policy import GainPolicy
from flightapp.train.formation_env import FormationEnv, FormationEnvConfig

sys.path.insert(0, str(Path(__file__).resolve().parent))
from speed import probe

ROOT = Path(__file__).resolve().parents[1]
P1 = ROOT / "deploy" / "scenarios" / "p1.yaml"


def fly(source: np.ndarray | GainPolicy, seed: int) -> dict[str, Any]:
    cfg = FormationEnvConfig(episodes=16)
    env = FormationEnv(load_scenario(P1), cfg)
    obs = env.reset(seed)
    total = np.zeros(env.num_envs)
    done = np.zeros(env.num_envs, dtype=bool)
    failed = np.zeros(len(env.blocks), dtype=bool)
    for _ in range(env.max_steps):
        if isinstance(source, GainPolicy):
            action = action_for_gains(source.gains(obs), cfg.gain_floor_eps)
        else:
            action = np.tile(source, (env.num_envs, 1))
        r = env.step(action)
        obs = r.obs
        total += np.where(done, 0.0, r.reward)
        failed[np.unique(env.slot_of[r.terminated & ~done])] = True
        done |= r.terminated | r.truncated
        if done.all():
            break
    return {"mean_return": round(float(total.mean()), 1), "formations_failed": int(failed.sum())}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 777])
    parser.add_argument("--cmaes", type=Path, nargs="*", default=[])
    parser.add_argument("--policies", type=Path, nargs="*", default=[])
    args = parser.parse_args()
    eps = FormationEnvConfig().gain_floor_eps
    scenario = load_scenario(P1)
    sources: dict[str, np.ndarray | GainPolicy] = {
        "constants": constant_action(smc_gains(scenario.spec.control.translational), eps)
    }
    for f in args.cmaes:
        sources[shown(f)] = constant_action(load_tuned_gains(f), eps)
    for folder in args.policies:
        sources[shown(folder)] = load_policy(folder / "position", loop="position")
    before = probe()
    results = {name: {str(s): fly(src, s) for s in args.seeds} for name, src in sources.items()}
    out = {
        "benchmark": "formation_gains",
        "probe_before": before,
        "probe_after": probe(),
        "scenario": shown(P1),
        "results": results,
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
