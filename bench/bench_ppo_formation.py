"""Throughput of PPO training on the batched formation environment (not a test; prints JSON).

    .venv/bin/python bench/bench_ppo_formation.py [--episodes 4 16] [--iterations 4]
        [--single-envs 16] [--rollout-steps 1000] [--minibatch-size 250]

For each K of ``--episodes``: :func:`flightapp.train.ppo.train` on
``FormationEnv(s1, FormationEnvConfig(episodes=K))``, what ``flightapp-train --loop position
--env formation --envs K`` trains (slots of 3, 4, …, 8 drones in turn, every flight-like
option on), with the PPO settings ``flightapp-train`` uses by default (the paper's Table 2:
1000 rollout steps per row, 10 epochs, minibatches of 250, 64-64-32 networks, one torch
thread) and its default warm start (the actor starts at the scenario's constant gains),
stopped after ``--iterations`` iterations. ``--single-envs N`` adds today's
single-drone trainer (``PositionLoopEnv`` with N rows, the CLI's default 16) in the same run,
as the baseline on the same machine at the same moment.

Each iteration's wall time is the time between two iteration rows of the whole training loop
(rollout with the policy's forward passes, GAE, the PPO epochs, the CSV row and the
checkpoint); the first iteration (env built and reset, stage begun) is left out of the
median. ``env_steps_per_s``: drone-steps (buffer rows × rollout steps) per wall second of the
median iteration (``env_steps_per_cpu_s``: per second of this process's CPU time, which the
other processes of a shared machine do not inflate); ``env_steps_per_s_reference``: the
wall figure on the reference machine (× the speed probe's ``scale_to_reference``, taken
before and after). ``env_step_share`` and ``ppo_update_share``: the parts of those
iterations spent in ``env.step`` and in the PPO epochs (the rest: the policy's and critic's
forward passes in the rollout, GAE, the CSV row and the checkpoint).

``full_schedule_wall_s_extrapolated``: the median iteration × the iterations the whole
schedule takes (stages × ⌈episodes per stage / episodes finished per measured iteration⌉): an
extrapolation from the measured iterations, not a full run. Early episodes that end before
their time limit shorten it; ``full_schedule_wall_s_full_episodes`` is the same if every
episode ran to its time limit (the schedule's longest, as a policy that stays in bounds runs
it).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import math
import os
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from flightapp.config import Scenario, load_scenario, smc_gains
from flightapp.control.gain_contract import gains_vector
from flightapp.train import ppo
from flightapp.train.cli import env_config
from flightapp.train.env_api import BatchedEnv, StepResult
from flightapp.train.envs import EnvConfig, PositionLoopEnv
from flightapp.train.formation_env import FormationEnv, FormationEnvConfig
from flightapp.train.ppo import PPOConfig, train

sys.path.insert(0, str(Path(__file__).resolve().parent))
from speed import probe

ROOT = Path(__file__).resolve().parents[1]
S1 = ROOT / "deploy" / "scenarios" / "s1.yaml"


class TimedUpdate:
    """:func:`ppo.ppo_update` with its wall time summed (the module's name is rebound for
    the bench's run, so :func:`ppo.run_iteration` calls this one)."""

    def __init__(self) -> None:
        self.seconds = 0.0
        self.inner = ppo.ppo_update

    def __call__(self, *args: Any, **kwargs: Any) -> dict[str, float]:
        start = time.perf_counter()
        out = self.inner(*args, **kwargs)
        self.seconds += time.perf_counter() - start
        return out


class TimedEnv:
    """The env, with the wall time spent in ``step`` summed (its state methods passed on, so
    the checkpoint holds what it holds in a real run)."""

    def __init__(self, env: Any) -> None:
        self.env = env
        self.num_envs, self.obs_dim, self.act_dim = env.num_envs, env.obs_dim, env.act_dim
        self.step_s = 0.0
        if hasattr(env, "state_dict"):
            self.state_dict = env.state_dict
            self.load_state_dict = env.load_state_dict

    @property
    def episodes_started(self) -> int:
        return int(self.env.episodes_started)

    def reset(self, seed: int) -> np.ndarray:
        return np.asarray(self.env.reset(seed))

    def step(self, action: np.ndarray) -> StepResult:
        start = time.perf_counter()
        result: StepResult = self.env.step(action)
        self.step_s += time.perf_counter() - start
        return result


def bench_training(
    label: str,
    make_env: Callable[[], Any],
    config: PPOConfig,
    iterations: int,
    warm_start: Sequence[float],
) -> dict[str, Any]:
    timed: list[TimedEnv] = []

    def factory() -> BatchedEnv:
        timed.append(TimedEnv(make_env()))
        return timed[-1]

    stamps: list[float] = []
    cpu: list[float] = []
    env_s: list[float] = []
    update_s: list[float] = []
    update = TimedUpdate()

    def log(row: Mapping[str, float]) -> None:
        stamps.append(time.perf_counter())
        cpu.append(time.process_time())
        env_s.append(timed[-1].step_s)
        update_s.append(update.seconds)

    run = dataclasses.replace(config, stop_after_iterations=iterations, progress_bar=False)
    ppo.ppo_update = update
    try:
        with tempfile.TemporaryDirectory() as out:
            started, cpu_started = time.perf_counter(), time.process_time()
            result = train(factory, run, out, log=log, actor_init_bias=warm_start)
    finally:
        ppo.ppo_update = update.inner
    rows = timed[-1].num_envs
    walls = np.diff([started, *stamps])
    cpus = np.diff([cpu_started, *cpu])
    env_walls = np.diff([0.0, *env_s])
    update_walls = np.diff([0.0, *update_s])
    steady = walls[1:] if len(walls) > 1 else walls
    median = statistics.median(steady)
    per_iteration = rows * config.rollout_steps
    finished = statistics.mean(r["episodes_finished"] for r in result.history)
    # Episodes finished per iteration when each runs to its time limit: the fewest there
    # are on average (an episode that ends early only adds to them).
    full_length = rows * config.rollout_steps / timed[-1].env.max_steps
    longest = config.stages * math.ceil(config.episodes_per_stage / full_length)
    per_stage = config.episodes_per_stage / max(finished, full_length)
    full_iterations = config.stages * math.ceil(per_stage)
    return {
        "trainer": label,
        "drones": rows,
        "buffer_steps": per_iteration,
        "iterations": len(walls),
        "iteration_wall_s": [round(float(w), 2) for w in walls],
        "iteration_env_step_s": [round(float(w), 2) for w in env_walls],
        "median_iteration_s": round(median, 3),
        "env_steps_per_s": round(per_iteration / median),
        "iteration_cpu_s": [round(float(c), 2) for c in cpus],
        "env_steps_per_cpu_s": round(
            per_iteration / statistics.median(cpus[1:] if len(cpus) > 1 else cpus)
        ),
        "iteration_ppo_update_s": [round(float(w), 2) for w in update_walls],
        "env_step_share": _share(env_walls, walls),
        "ppo_update_share": _share(update_walls, walls),
        "progress_steps_per_s_median": round(
            statistics.median(r["steps_per_s"] for r in result.history)
        ),
        "episodes_finished_per_iteration": round(finished, 1),
        "full_schedule_iterations": full_iterations,
        "full_schedule_env_steps": full_iterations * per_iteration,
        "full_schedule_wall_s_extrapolated": round(full_iterations * median),
        "full_schedule_wall_s_full_episodes": round(longest * median),
    }


def _share(part: np.ndarray, whole: np.ndarray) -> float:
    """``part``'s share of ``whole`` over the iterations after the first."""
    i = slice(1, None) if len(whole) > 1 else slice(None)
    return round(float(np.sum(part[i]) / np.sum(whole[i])), 3)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, nargs="+", default=[4, 16])
    parser.add_argument("--iterations", type=int, default=4)
    parser.add_argument("--single-envs", type=int, default=16, help="0: no single-drone run")
    parser.add_argument("--rollout-steps", type=int, default=PPOConfig.rollout_steps)
    parser.add_argument("--minibatch-size", type=int, default=PPOConfig.minibatch_size)
    args = parser.parse_args()
    scenario: Scenario = load_scenario(S1)
    config = PPOConfig(rollout_steps=args.rollout_steps, minibatch_size=args.minibatch_size)
    tuned = gains_vector(smc_gains(scenario.spec.control.translational))

    before = probe()
    results = []
    for k in args.episodes:
        cfg = env_config("position", k, "formation")
        assert isinstance(cfg, FormationEnvConfig)
        row = bench_training(
            f"formation K={k}",
            functools.partial(FormationEnv, scenario, cfg),
            config,
            args.iterations,
            list(tuned - cfg.gain_floor_eps),
        )
        results.append({"episodes": k, **row})
    if args.single_envs:
        single = env_config("position", args.single_envs)
        assert isinstance(single, EnvConfig)
        row = bench_training(
            f"single-drone --envs {args.single_envs}",
            functools.partial(PositionLoopEnv, scenario, single),
            config,
            args.iterations,
            list(tuned - single.gain_floor_eps),
        )
        results.append({"episodes": args.single_envs, **row})
    after = probe()
    scale = round(statistics.mean([before["scale_to_reference"], after["scale_to_reference"]]), 3)
    for row in results:
        row["env_steps_per_s_reference"] = round(row["env_steps_per_s"] * scale)
        for key in ("extrapolated", "full_episodes"):
            row[f"full_schedule_wall_min_reference_{key}"] = round(
                row[f"full_schedule_wall_s_{key}"] / scale / 60.0, 1
            )
    out = {
        "benchmark": "ppo_formation",
        "probe_before": before,
        "probe_after": after,
        "scale_to_reference": scale,
        "cpu_count": os.cpu_count(),
        "torch_threads": config.num_threads,
        "ppo": {
            k: getattr(config, k)
            for k in (
                "total_episodes",
                "stages",
                "rollout_steps",
                "update_epochs",
                "minibatch_size",
                "hidden_sizes",
            )
        },
        "results": results,
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
