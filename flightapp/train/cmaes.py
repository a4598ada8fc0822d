"""CMA-ES over constant translational gains: the strongest non-adaptive baseline.

    .venv/bin/python -m flightapp.train.cmaes [--env single|formation] [--episodes 6000]
        [--batch 16] [--seed 0] [--episode-s 10]

Searches the same nine numbers the DRL policy outputs (k1, k2, k4 per axis, mapped
``ReLU(a) + ε`` by :func:`gain_contract.gains_from_action`; k3 and the sign boundary stay the
scenario's) on the same training distribution as the PPO run, with the same episode budget.
One candidate is one constant raw action row, tiled over every row of the environment.

**Environments** (``--env``, as ``flightapp-train --env``):

* ``single`` (the default): :class:`PositionLoopEnv`, ``--batch`` single-drone episodes per
  candidate. Its result, ``deploy/policies/position_cmaes.json``, is what ``flightapp-sim``
  flies as ``fntsmc-ftdo-tuned``.
* ``formation``: :class:`FormationEnv` (:class:`FormationEnvConfig` defaults, ``--batch``
  formations K of 3–8 drones, one row per drone), the environment of ``flightapp-train
  --env formation``. Written to ``deploy/policies/position_cmaes_formation_<scenario>.json``
  by default (``_s1`` for s1), so the single-drone baseline is never overwritten.

The default is ``single`` because it is ``flightapp-train``'s default: the two programs'
defaults tune on the same environment, so the pair stays a fair comparison, and the commands
that regenerate the shipped files keep producing what they produced.

**Episodes, the budget's unit.** An episode is a *drone episode*: one row of the environment
flown from its reset to its first end (time limit, or termination with its penalty). That is
what PPO counts as ``episodes`` (``--total-episodes``, N_m; one finished row each) and what
``FormationEnv.episodes_started`` counts (a formation of N drones is N episodes). One
candidate costs ``rows`` drone episodes (``--batch`` for ``single``, the batch's drone count
for ``formation``: 84 for the default 16 formations); one generation ``popsize × rows``; the
search runs whole generations while their total stays within ``--episodes``, so "the same
episode budget" as a PPO run of ``--total-episodes N`` is ``--episodes N``. A budget below one
generation's cost is refused (one line, exit 2). On ``formation`` keep ``--batch`` equal to
the PPO run's ``--envs`` (16 by default: sizes 3–6 three times, 7 and 8 twice), so both see the
same mix of formations; a batch under 6 leaves the larger ones out. The default budget then
buys 7 generations (5 880 drone episodes).

**Return of a candidate.** The mean over the batch's rows (drones) of each row's undiscounted
return ``Σ_t r_t`` of its first episode, ``r_t = −(χᵀ Q χ + uᵀ R u)`` per step and the
termination penalty on the step a formation fails (as PPO's ``episodic_return``, the mean of
the finished rows' returns); later episodes of a row that ended early are not counted.

**Common random numbers.** Every candidate of a generation flies a fresh environment reset
with the generation's seed, so all of them fly the same drawn episodes (graphs, leader paths,
offsets, disturbances, masses) and, on ``formation``, the same mocap noise, up to the first
formation failure of that candidate (the failed formation's redraw takes noise from the one
stream, so that candidate's later noise differs; it has paid the penalty already). Generations
draw new episodes: ``formation`` uses seed ``s · 100003 + 1 + g`` for generation ``g`` (0, 1, …)
and holds out ``s · 100003``, which no generation of the run uses; ``single`` keeps its earlier
seeds (``s · 100003 + g``, holdout 999), so its results are unchanged. The best candidate and
the start point (the scenario's constant gains) are both evaluated on the holdout draw.

The result file holds the gains (``k1`` … ``k4``, ``sign_boundary``: what
:func:`flightapp.config.load_tuned_gains` reads), the best raw action, the holdout returns,
the budget used, the environment and its configuration, every generation's returns and the
command.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import shlex
import sys
import time
from pathlib import Path
from typing import Any

import cma
import numpy as np

from flightapp.config import ConfigError, Scenario, load_scenario, smc_gains
from flightapp.config import args as args_
from flightapp.config.paths import shown
from flightapp.control.gain_contract import (
    ACT_DIM,
    GAIN_SLICES,
    constant_action,
    gains_from_action,
    gains_vector,
)
from flightapp.train.envs import EnvConfig, PositionLoopEnv
from flightapp.train.formation_env import FormationEnv, FormationEnvConfig

ROOT = Path(__file__).resolve().parents[2]
ENVS = ("single", "formation")
DEFAULT_ENV = "single"
DEFAULT_OUT = {
    "single": ROOT / "deploy" / "policies" / "position_cmaes.json",
    "formation": ROOT / "deploy" / "policies" / "position_cmaes_formation_{scenario}.json",
}
"""Where a result goes without ``--out``; ``{scenario}`` is the scenario file's stem, so each
scenario's formation constants have their own file (the simulator's ``cmaes-formation``
flies the one of its scenario)."""

POPSIZE = 4 + int(3 * math.log(ACT_DIM))
"""Candidates per generation: CMA-ES's default for the 9 gains (10), set explicitly so the
budget check and the search agree."""
SIGMA0 = 0.3
GAIN_MAX = 20.0
"""Upper bound of a raw action (the lower is ``−ε``: a gain of ``ε``)."""
SEED_STRIDE = 100_003
SINGLE_HOLDOUT_SEED = 999
MAX_FORMATIONS = 1024
"""Most formations per candidate (``--env formation --batch``): about 5 600 drones, whose
block-diagonal adjacency the env holds densely (D² floats, 4 GB at 4096 formations)."""
MAX_SEED = 2**32 - 2
"""CMA-ES seeds numpy's legacy generator with ``seed + 1`` (0 would mean "from the clock"),
which takes at most 2³² − 1."""

Config = EnvConfig | FormationEnvConfig
Env = PositionLoopEnv | FormationEnv


def default_out(env: str, scenario: Path) -> Path:
    """The result file of ``env`` on ``scenario`` when ``--out`` is not given."""
    return Path(str(DEFAULT_OUT[env]).replace("{scenario}", scenario.stem))


def env_config(env: str, batch: int, episode_s: float) -> Config:
    """The environment's settings: ``batch`` episodes (``single``) or formations (``formation``)."""
    if env == "formation":
        return FormationEnvConfig(episodes=batch, episode_s=episode_s)
    if env == "single":
        return EnvConfig(num_envs=batch, episode_s=episode_s)
    raise ValueError(f"unknown env {env!r}: one of {', '.join(ENVS)}")


def make_env(scenario: Scenario, cfg: Config) -> Env:
    if isinstance(cfg, FormationEnvConfig):
        return FormationEnv(scenario, cfg)
    return PositionLoopEnv(scenario, cfg)


def rows_per_candidate(scenario: Scenario, cfg: Config) -> int:
    """Drone episodes one candidate flies: the environment's rows."""
    return int(make_env(scenario, cfg).num_envs)


def generation_seed(env: str, seed: int, generation: int) -> int:
    """The draw of generation ``generation`` (0, 1, …) of a run seeded ``seed``."""
    return seed * SEED_STRIDE + generation + (1 if env == "formation" else 0)


def holdout_seed(env: str, seed: int) -> int:
    """A draw no generation of the run flies (see the module docstring)."""
    return seed * SEED_STRIDE if env == "formation" else SINGLE_HOLDOUT_SEED


def episode_return(scenario: Scenario, cfg: Config, action: np.ndarray, seed: int) -> float:
    """Mean per row (drone) of the first episode's return of every row of a fresh env reset
    with ``seed``, flown with one constant raw action (9,) on every row."""
    env = make_env(scenario, cfg)
    env.reset(seed)
    actions = np.tile(np.asarray(action, dtype=np.float64), (env.num_envs, 1))
    total = np.zeros(env.num_envs)
    done = np.zeros(env.num_envs, dtype=bool)
    for _ in range(env.max_steps):
        r = env.step(actions)
        total += np.where(done, 0.0, r.reward)
        done |= r.terminated | r.truncated
        if done.all():
            break
    return float(total.mean())


def search(
    scenario: Scenario,
    episodes: int,
    batch: int,
    seed: int,
    episode_s: float = 10.0,
    env: str = DEFAULT_ENV,
) -> dict[str, Any]:
    """Whole generations of CMA-ES within ``episodes`` drone episodes; the result record."""
    cfg = env_config(env, batch, episode_s)
    rows = rows_per_candidate(scenario, cfg)
    base = smc_gains(scenario.spec.control.translational)
    x0 = constant_action(base, cfg.gain_floor_eps)
    es = cma.CMAEvolutionStrategy(
        x0,
        SIGMA0,
        {
            "seed": seed + 1,
            "verbose": -9,
            "bounds": [-cfg.gain_floor_eps, GAIN_MAX],
            "popsize": POPSIZE,
        },
    )
    used, generation, history = 0, 0, []
    started = time.perf_counter()
    while used + es.popsize * rows <= episodes:
        gen_started = time.perf_counter()
        draw = generation_seed(env, seed, generation)
        candidates = es.ask()
        costs = [-episode_return(scenario, cfg, np.asarray(c), draw) for c in candidates]
        es.tell(candidates, costs)
        used += len(candidates) * rows
        generation += 1
        history.append(
            {
                "generation": generation,
                "seed": draw,
                "episodes": used,
                "best_return": -min(costs),
                "mean_return": -float(np.mean(costs)),
                "wall_s": time.perf_counter() - gen_started,
            }
        )
    best = np.asarray(es.result.xbest) if generation else x0
    gains = gains_from_action(best[None], cfg.gain_floor_eps, gains_vector(base))[0][0]
    wall = time.perf_counter() - started
    holdout = holdout_seed(env, seed)
    return {
        "k1": gains[GAIN_SLICES["k1"]].tolist(),
        "k2": gains[GAIN_SLICES["k2"]].tolist(),
        "k3": base.k3.tolist(),
        "k4": gains[GAIN_SLICES["k4"]].tolist(),
        "sign_boundary": base.sign_boundary,
        "best_action": best.tolist(),
        "episodes": used,
        "episode_unit": "drone episodes (rows of the env, each flown from reset to its first end)",
        "episodes_per_candidate": rows,
        "popsize": POPSIZE,
        "generations": generation,
        "wall_s": wall,
        "holdout_seed": holdout,
        "start_return": episode_return(scenario, cfg, x0, holdout),
        "best_return_holdout": episode_return(scenario, cfg, best, holdout),
        "env": env,
        "env_config": dataclasses.asdict(cfg),
        "history": history,
    }


PROG = "python -m flightapp.train.cmaes"


def build_parser() -> argparse.ArgumentParser:
    p = args_.Parser(prog=PROG, description=__doc__.splitlines()[0])
    p.add_argument(
        "--env",
        choices=ENVS,
        default=DEFAULT_ENV,
        help="single-drone episodes (PositionLoopEnv) or whole formations (FormationEnv), "
        "as flightapp-train --env",
    )
    p.add_argument("--scenario", type=args_.path, default=ROOT / "deploy/scenarios/s1.yaml")
    p.add_argument(
        "--episodes",
        type=args_.integer(1, 10**8),
        default=6000,
        help="budget in drone episodes, as N_m (--total-episodes) of the PPO run",
    )
    p.add_argument(
        "--batch",
        type=args_.integer(1, 4096),
        default=16,
        help="per candidate: episodes (single) or formations of 3-8 drones (formation)",
    )
    p.add_argument("--seed", type=args_.integer(0, MAX_SEED), default=0)
    p.add_argument(
        "--episode-s", type=args_.duration(3600.0), default=10.0,
        help="simulated seconds per episode (the PPO run's 10; shorter for a quick try)",
    )  # fmt: skip
    p.add_argument(
        "--out",
        type=args_.output_file,
        help="result file (default deploy/policies/position_cmaes.json for single, "
        "position_cmaes_formation_<scenario>.json for formation)",
    )
    return p


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        scenario = load_scenario(args.scenario)
        if args.env == "formation" and args.batch > MAX_FORMATIONS:
            raise args_.UsageError(
                f"argument --batch: at most {MAX_FORMATIONS} formations with --env formation, "
                f"not {args.batch}"
            )
        cfg = env_config(args.env, args.batch, args.episode_s)
        rows = rows_per_candidate(scenario, cfg)
        cost = POPSIZE * rows
        if args.episodes < cost:
            raise args_.UsageError(
                f"argument --episodes: {args.episodes} is less than one generation "
                f"({POPSIZE} candidates x {rows} drone episodes = {cost})"
            )
    except (args_.UsageError, ConfigError) as exc:
        return args_.fail(PROG, exc)
    out = args.out or default_out(args.env, args.scenario)
    result = search(scenario, args.episodes, args.batch, args.seed, args.episode_s, args.env)
    result["command"] = " ".join(
        [
            PROG,
            f"--env {args.env}",
            f"--scenario {shlex.quote(shown(args.scenario))}",
            f"--episodes {args.episodes} --batch {args.batch} --seed {args.seed}",
            f"--episode-s {args.episode_s:g}",
        ]
    )
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(args_.dumps(result, indent=2) + "\n", encoding="utf-8")
    except OSError as exc:
        return args_.fail(PROG, f"argument --out: cannot write {out} ({exc.strerror})")
    print(args_.dumps({k: v for k, v in result.items() if k not in ("history", "env_config")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
