"""``flightapp-train --loop position|attitude``: train, log and export one gain policy.

    .venv/bin/flightapp-train --loop position            # full schedule (Table 2), ~minutes
    .venv/bin/flightapp-train --loop position --resume   # continue from runs/position
    .venv/bin/flightapp-train --loop attitude --total-episodes 400 --stages 2  # a short run
    .venv/bin/flightapp-train --loop position --env formation  # on whole formations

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

from flightapp.config import ConfigError, Scenario, load_scenario, smc_gains
from flightapp.config import args as args_
from flightapp.control.gain_contract import gains_vector
from flightapp.train import ppo
from flightapp.train.env_api import BatchedEnv
from flightapp.train.envs import AttitudeLoopEnv, EnvConfig, PositionLoopEnv, attitude_env_config
from flightapp.train.export import export_actor
from flightapp.train.formation_env import FormationEnv, FormationEnvConfig

ROOT = Path(__file__).resolve().parents[2]
EXIT_USAGE = args_.EXIT_USAGE
PROG = "flightapp-train"
MAX_BUFFER_STEPS = 10_000_000
"""Most transitions one rollout buffer holds (``--envs`` × ``--rollout-steps``): checked
before anything is allocated."""
MAX_LAYERS, MAX_WIDTH = 16, 4096
MAX_FORMATION = 8
"""Most drones of one formation episode (``--env formation``: one buffer row per drone)."""
"""Most hidden layers and widest layer of ``--hidden-sizes``."""


def build_parser() -> argparse.ArgumentParser:
    base = ppo.build_arg_parser()
    p = args_.Parser(
        prog=PROG,
        description=__doc__.splitlines()[0],
        parents=[base],
        add_help=True,
        conflict_handler="resolve",
    )
    p.add_argument("--loop", choices=("position", "attitude"), required=True)
    p.add_argument(
        "--scenario",
        type=args_.path,
        default=ROOT / "deploy/scenarios/s1.yaml",
        help="vehicle, constant gains, observers and limits come from this scenario",
    )
    p.add_argument(
        "--envs", type=args_.integer(1, 4096), default=16, help="episodes stepped together (K)"
    )
    p.add_argument(
        "--env",
        choices=("single", "formation"),
        default="single",
        help="single-drone episodes, or whole formations (position loop; one row per drone, "
        "--envs formations of 3 to 8 drones: flightapp.train.formation_env)",
    )
    p.add_argument("--out", type=args_.output_dir, help="run folder (default runs/<loop>)")
    p.add_argument(
        "--export", type=args_.output_file, help="policy stem (default deploy/policies/<loop>)"
    )
    p.add_argument("--resume", action="store_true", help="continue from <out>/checkpoint.pt")
    p.add_argument(
        "--warm-start",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="start the actor at the scenario's hand-tuned gains instead of near 0",
    )
    return p


def _ppo_config(args: argparse.Namespace) -> ppo.PPOConfig:
    """The PPO settings of the command line; a field's broken rule names its option."""
    fields = {f.name for f in dataclasses.fields(ppo.PPOConfig)}
    values = {k: v for k, v in vars(args).items() if k in fields}
    if isinstance(values.get("hidden_sizes"), list):
        values["hidden_sizes"] = tuple(values["hidden_sizes"])
    widths = values.get("hidden_sizes", ())
    if len(widths) > MAX_LAYERS or any(w > MAX_WIDTH for w in widths):
        raise args_.UsageError(
            f"argument --hidden-sizes: at most {MAX_LAYERS} layers of at most {MAX_WIDTH}"
        )
    try:
        return ppo.PPOConfig(**values)
    except ValueError as exc:  # "PPOConfig.<field>: <rule>, got <value>"
        field, _, rule = str(exc).removeprefix("PPOConfig.").partition(": ")
        raise args_.UsageError(f"argument --{field.replace('_', '-')}: {rule}") from None


def env_config(loop: str, envs: int, env: str = "single") -> EnvConfig | FormationEnvConfig:
    if env == "formation":
        return FormationEnvConfig(episodes=envs)
    return EnvConfig(num_envs=envs) if loop == "position" else attitude_env_config(num_envs=envs)


def _env_factory(loop: str, scenario: Scenario, cfg: EnvConfig | FormationEnvConfig) -> BatchedEnv:
    if isinstance(cfg, FormationEnvConfig):
        return FormationEnv(scenario, cfg)
    return PositionLoopEnv(scenario, cfg) if loop == "position" else AttitudeLoopEnv(scenario, cfg)


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = build_parser().parse_args(argv)
        config = _ppo_config(args)
        if args.env == "formation" and args.loop != "position":
            raise args_.UsageError("argument --env: formation trains the position loop only")
        rows = args.envs * (MAX_FORMATION if args.env == "formation" else 1)
        if rows * config.rollout_steps > MAX_BUFFER_STEPS:
            raise args_.UsageError(
                f"argument --rollout-steps: {config.rollout_steps} x --envs {args.envs} "
                f"({rows} rows) transitions in one buffer; at most {MAX_BUFFER_STEPS}"
            )
        scenario = load_scenario(args.scenario)
        out = args.out or ROOT / "runs" / args.loop
        export = args.export or ROOT / "deploy" / "policies" / args.loop
        checkpoint = out / ppo.CHECKPOINT_NAME
        if args.resume and not checkpoint.is_file():
            raise args_.UsageError(f"argument --resume: no checkpoint at {checkpoint}")
    except (args_.UsageError, ConfigError) as exc:
        return args_.fail(PROG, exc)
    cfg = env_config(args.loop, args.envs, args.env)
    control = scenario.spec.control
    base = smc_gains(control.translational if args.loop == "position" else control.attitude)
    tuned = gains_vector(base)

    started = time.perf_counter()
    try:
        result = ppo.train(
            lambda: _env_factory(args.loop, scenario, cfg),
            config,
            out,
            resume_from=checkpoint if args.resume else None,
            actor_init_bias=list(tuned - cfg.gain_floor_eps) if args.warm_start else None,
        )
    except ppo.CheckpointError as exc:  # --resume on a checkpoint of another run
        return args_.fail(PROG, f"argument --resume: {exc}")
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
