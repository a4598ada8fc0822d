"""CMA-ES over constant translational gains: the strongest non-adaptive baseline.

    .venv/bin/python -m flightapp.train.cmaes [--episodes 6000] [--batch 16] [--seed 0]

Searches the same nine numbers the DRL policy outputs (k1, k2, k4 per axis, mapped
``ReLU(a) + ε``; k3 fixed) on the same training distribution (:class:`PositionLoopEnv`),
with the same budget of simulated episodes as the PPO run. Every candidate of a
generation flies the same ``--batch`` episodes (common random numbers); generations draw
new ones. The result is written as ``deploy/policies/position_cmaes.json`` and flown by
``flightapp-sim`` as ``fntsmc-ftdo-tuned``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import cma
import numpy as np

from flightapp.config import ConfigError, Scenario, load_scenario, smc_gains
from flightapp.config import args as args_
from flightapp.control.gain_contract import (
    GAIN_SLICES,
    constant_action,
    gains_from_action,
    gains_vector,
)
from flightapp.train.envs import EnvConfig, PositionLoopEnv

ROOT = Path(__file__).resolve().parents[2]
DEFAULT_OUT = ROOT / "deploy" / "policies" / "position_cmaes.json"


def episode_return(scenario: Scenario, cfg: EnvConfig, action: np.ndarray, seed: int) -> float:
    """Mean return of ``cfg.num_envs`` episodes flown with one constant raw action."""
    env = PositionLoopEnv(scenario, cfg)
    env.reset(seed)
    actions = np.tile(action, (cfg.num_envs, 1))
    total = np.zeros(cfg.num_envs)
    done = np.zeros(cfg.num_envs, dtype=bool)
    for _ in range(env.max_steps):
        r = env.step(actions)
        total += np.where(done, 0.0, r.reward)
        done |= r.terminated | r.truncated
        if done.all():
            break
    return float(total.mean())


def search(
    scenario: Scenario, episodes: int, batch: int, seed: int, episode_s: float = 10.0
) -> dict[str, Any]:
    cfg = EnvConfig(num_envs=batch, episode_s=episode_s)
    base = smc_gains(scenario.spec.control.translational)
    x0 = constant_action(base, cfg.gain_floor_eps)
    es = cma.CMAEvolutionStrategy(
        x0, 0.3, {"seed": seed + 1, "verbose": -9, "bounds": [-cfg.gain_floor_eps, 20.0]}
    )
    used, generation, history = 0, 0, []
    started = time.perf_counter()
    while used + es.popsize * batch <= episodes:
        candidates = es.ask()
        costs = [
            -episode_return(scenario, cfg, np.asarray(c), seed * 100_003 + generation)
            for c in candidates
        ]
        es.tell(candidates, costs)
        used += len(candidates) * batch
        generation += 1
        history.append(
            {
                "generation": generation,
                "episodes": used,
                "best_return": -min(costs),
                "mean_return": -float(np.mean(costs)),
            }
        )
    best = np.asarray(es.result.xbest)
    gains = gains_from_action(best[None], cfg.gain_floor_eps, gains_vector(base))[0][0]
    return {
        "k1": gains[GAIN_SLICES["k1"]].tolist(),
        "k2": gains[GAIN_SLICES["k2"]].tolist(),
        "k3": base.k3.tolist(),
        "k4": gains[GAIN_SLICES["k4"]].tolist(),
        "sign_boundary": base.sign_boundary,
        "episodes": used,
        "generations": generation,
        "wall_s": time.perf_counter() - started,
        "start_return": episode_return(scenario, cfg, x0, 999),
        "best_return_holdout": episode_return(scenario, cfg, best, 999),
        "history": history,
    }


PROG = "python -m flightapp.train.cmaes"


def build_parser() -> argparse.ArgumentParser:
    p = args_.Parser(prog=PROG, description=__doc__.splitlines()[0])
    p.add_argument("--scenario", type=args_.path, default=ROOT / "deploy/scenarios/s1.yaml")
    p.add_argument(
        "--episodes",
        type=args_.integer(1, 10**8),
        default=6000,
        help="budget, as N_m of the PPO run",
    )
    p.add_argument(
        "--batch", type=args_.integer(1, 4096), default=16, help="episodes per candidate"
    )
    p.add_argument("--seed", type=args_.seed, default=0)
    p.add_argument(
        "--episode-s", type=args_.duration(3600.0), default=10.0,
        help="simulated seconds per episode (the PPO run's 10; shorter for a quick try)",
    )  # fmt: skip
    p.add_argument("--out", type=args_.output_file, default=DEFAULT_OUT)
    return p


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        scenario = load_scenario(args.scenario)
    except (args_.UsageError, ConfigError) as exc:
        return args_.fail(PROG, exc)
    result = search(scenario, args.episodes, args.batch, args.seed, args.episode_s)
    result["command"] = (
        f"python -m flightapp.train.cmaes --episodes {args.episodes} --batch {args.batch} "
        f"--seed {args.seed} --episode-s {args.episode_s:g}"
    )
    try:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(args_.dumps(result, indent=2) + "\n", encoding="utf-8")
    except OSError as exc:
        return args_.fail(PROG, f"argument --out: cannot write {args.out} ({exc.strerror})")
    print(args_.dumps({k: v for k, v in result.items() if k != "history"}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
