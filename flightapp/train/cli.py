"""``flightapp-train --loop position|attitude``: train, log and export one gain policy.

    .venv/bin/flightapp-train --loop position            # full schedule (Table 2), ~minutes
    .venv/bin/flightapp-train --loop position --resume   # continue from runs/position
    .venv/bin/flightapp-train --loop attitude --total-episodes 400 --stages 2  # a short run

Every PPO setting is a flag (``--help`` lists them with their meaning). The run folder
holds ``progress.csv`` (one row per iteration), ``checkpoint.pt`` and ``reward_curve.png``;
the exported policy (``<export>.json`` + ``.npz``) is what ``flightapp-sim`` and the flight
app load. Bad input prints one line and exits with status 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import shlex
import shutil
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from flightapp.config import ConfigError, load_scenario, smc_gains
from flightapp.train import ppo
from flightapp.train.envs import AttitudeLoopEnv, EnvConfig, PositionLoopEnv, attitude_env_config
from flightapp.train.export import export_actor

ROOT = Path(__file__).resolve().parents[2]
EXIT_USAGE = 2


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        raise ValueError(message)


def build_parser() -> argparse.ArgumentParser:
    base = ppo.build_arg_parser()
    p = _Parser(
        prog="flightapp-train",
        description=__doc__.splitlines()[0],
        parents=[base],
        add_help=True,
        conflict_handler="resolve",
    )
    p.add_argument("--loop", choices=("position", "attitude"), required=True)
    p.add_argument(
        "--scenario",
        type=Path,
        default=ROOT / "deploy/scenarios/s1.yaml",
        help="vehicle, constant gains, observers and limits come from this scenario",
    )
    p.add_argument("--envs", type=int, default=16, help="episodes stepped together (K)")
    p.add_argument("--out", type=Path, help="run folder (default runs/<loop>)")
    p.add_argument("--export", type=Path, help="policy stem (default deploy/policies/<loop>)")
    p.add_argument("--resume", action="store_true", help="continue from <out>/checkpoint.pt")
    p.add_argument(
        "--warm-start",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="start the actor at the scenario's hand-tuned gains instead of near 0",
    )
    return p


def env_config(loop: str, envs: int) -> EnvConfig:
    return EnvConfig(num_envs=envs) if loop == "position" else attitude_env_config(num_envs=envs)


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = build_parser().parse_args(argv)
        fields = {f.name for f in dataclasses.fields(ppo.PPOConfig)}
        values = {k: v for k, v in vars(args).items() if k in fields}
        if isinstance(values.get("hidden_sizes"), list):
            values["hidden_sizes"] = tuple(values["hidden_sizes"])
        config = ppo.PPOConfig(**values)
        if args.envs < 1:
            raise ValueError("argument --envs: must be >= 1")
        scenario = load_scenario(args.scenario)
    except (ValueError, ConfigError) as exc:
        print(f"flightapp-train: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    out = args.out or ROOT / "runs" / args.loop
    export = args.export or ROOT / "deploy" / "policies" / args.loop
    checkpoint = out / ppo.CHECKPOINT_NAME
    if args.resume and not checkpoint.is_file():
        print(f"flightapp-train: error: --resume: no checkpoint at {checkpoint}", file=sys.stderr)
        return EXIT_USAGE
    cfg = env_config(args.loop, args.envs)
    env_cls = PositionLoopEnv if args.loop == "position" else AttitudeLoopEnv
    control = scenario.spec.control
    base = smc_gains(control.translational if args.loop == "position" else control.attitude)
    tuned = np.concatenate([base.k1, base.k2, base.k4])

    started = time.perf_counter()
    result = ppo.train(
        lambda: env_cls(scenario, cfg),
        config,
        out,
        resume_from=checkpoint if args.resume else None,
        actor_init_bias=list(tuned - cfg.gain_floor_eps) if args.warm_start else None,
    )
    wall = time.perf_counter() - started
    curve = ppo.plot_curve(result.progress_csv, out / "reward_curve.png")
    command = "flightapp-train " + " ".join(shlex.quote(a) for a in argv)
    steps = sum(float(r.get("env_steps", 0.0)) for r in result.history[-1:])
    export_actor(
        result.actor,
        result.normalizer.mean,
        result.normalizer.var,
        export,
        loop=args.loop,
        eps=cfg.gain_floor_eps,
        fallback_gains=tuned,
        clip_obs=config.obs_clip,
        training_info={
            "command": command,
            "ppo": {k: v for k, v in dataclasses.asdict(config).items()},
            "env": dataclasses.asdict(cfg),
            "scenario": str(args.scenario),
            "warm_start": bool(args.warm_start),
            "episodes": result.history[-1]["episodes"] if result.history else 0,
            "finished": result.finished,
            "wall_s_this_call": wall,
            "env_steps": steps,
        },
    )
    # Ship the training log and curve beside the policy.
    shutil.copyfile(result.progress_csv, export.with_name(export.name + "_progress.csv"))
    shutil.copyfile(curve, export.with_name(export.name + "_reward_curve.png"))
    state = "finished" if result.finished else "stopped"
    print(f"exported {export}.json/.npz after {wall:.0f} s ({state})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
