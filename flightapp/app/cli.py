"""``flightapp --id N --graph deploy/graphs/p1.yaml``: fly drone N of a formation.

Everything else has a default: PX4 at ``udpin://127.0.0.1:14540+N-1`` (PX4 SITL's vehicle N),
mocap over Zenoh (``swarm/<swarm>/drone/N/mocap``), ``deploy/geofence.yaml``, the control
gains and airframe of ``deploy/scenarios/<graph>.yaml`` (on p1's scenario with the
translational k1, k2, k4 of the formation CMA-ES constants,
``deploy/policies/position_cmaes_formation_p1.json``, first in the end-to-end ranking of
``docs/results.md``; ``--gains FILE`` flies a CMA-ES file, ``--scenario-gains`` the
scenario's own, ``--policies DIR`` a gain policy such as ``deploy/policies/formation``) and a
flight log under ``logs/``. Every config
is validated before anything connects; a bad one (or an ``--id`` the graph does not have) is
one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import hashlib
import logging
import signal
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from comms.ports import sitl_udp_ports
from comms.session import LOOPBACK_CONFIG, Endpoints, ZenohConfigError, endpoint, make_config
from flightapp.app import simloop
from flightapp.app.affinity import LoopPin
from flightapp.app.flight import AppConfig, FlightApp
from flightapp.app.simloop import SimTimeLoop
from flightapp.config import (
    ConfigError,
    load_formation,
    load_geofence,
    load_scenario,
    smc_gains,
    with_tuned_gains,
)
from flightapp.config import args as args_
from flightapp.config.args import UsageError
from flightapp.config.paths import APP_GAINS, APP_POLICIES, DEFAULT_POLICIES, shown
from flightapp.config.policy_file import PolicyFormatError, load_policy, policy_paths
from flightapp.control.policy import PolicyGainSource

ROOT = Path(__file__).resolve().parents[2]
log = logging.getLogger("flightapp")
PROG = "flightapp"


def build_parser() -> argparse.ArgumentParser:
    p = args_.Parser(prog="flightapp", description=__doc__.splitlines()[0])
    p.add_argument("--id", type=args_.drone_id, required=True, help="this drone's id in the graph")
    p.add_argument("--graph", type=args_.path, required=True, help="graph + formation file")
    p.add_argument(
        "--scenario", type=args_.path, help="gains and airframe (default: by graph name)"
    )
    p.add_argument("--geofence", type=args_.path, default=ROOT / "deploy" / "geofence.yaml")
    gains = p.add_mutually_exclusive_group()
    gains.add_argument(
        "--gains", type=args_.path,
        help="fly this CMA-ES gain file's translational k1, k2, k4 (default: "
             + ", ".join(f"{shown(f)} on {name}" for name, f in APP_GAINS.items())
             + "; the scenario's own on any other)",
    )  # fmt: skip
    gains.add_argument(
        "--scenario-gains", action="store_true", help="fly the scenario's own constant gains"
    )
    gains.add_argument(
        "--policies", type=args_.path,
        help="fly the position policy in this folder (position.json/.npz), e.g. "
             f"{shown(DEFAULT_POLICIES)}; its constant gains are the scenario's",
    )  # fmt: skip
    p.add_argument("--no-policy", action="store_true", help="fly no gain policy (the default)")
    p.add_argument(
        "--px4",
        type=args_.px4_url,
        help="MAVSDK URL (default udpin://127.0.0.1:14539+id, PX4 SITL's)",
    )
    p.add_argument(
        "--connect-timeout", type=args_.duration(3600.0), default=5.0, help="s per try for PX4"
    )
    p.add_argument(
        "--connect-attempts", type=args_.integer(1, 1000), default=3, help="tries before giving up"
    )
    p.add_argument("--swarm", type=args_.swarm_name, default="lab")
    p.add_argument("--zenoh-listen", type=args_.port(), help="TCP port (default 7400+id)")
    p.add_argument(
        "--zenoh-connect",
        type=args_.endpoint_list,
        default=[],
        help="host:port,... of peers (or ports)",
    )
    p.add_argument("--zenoh-config", type=args_.path, default=LOOPBACK_CONFIG)
    p.add_argument(
        "--log-dir", type=args_.output_dir, help="flight log folder (default logs/<time>/)"
    )
    p.add_argument(
        "--duration", type=args_.duration(), help="formation seconds (default: scenario's)"
    )
    p.add_argument(
        "--imu-hz", type=args_.number(50.0, 1000.0, unit="Hz"), default=200.0,
        help="PX4 IMU rate to ask for and fuse (a slow companion computer: 100)",
    )  # fmt: skip
    p.add_argument(
        "--loop-cpu", type=args_.integer(0, 4095),
        help="run the control loop's thread on this CPU and every other thread (MAVSDK's, "
             "Zenoh's) on the others: a companion computer's loop on a core of its own",
    )  # fmt: skip
    p.add_argument("--barrier-timeout", type=args_.duration(), default=60.0)
    p.add_argument("--start-timeout", type=args_.duration(), default=120.0)
    p.add_argument(
        "--sim-time",
        action="store_true",
        help="rehearsal only: run on the swarm clock's simulated time (lockstep, over Zenoh "
        "swarm/<swarm>/clock/step); in flight the app keeps the wall clock",
    )
    p.add_argument(
        "--profile", type=args_.output_file, help="write cProfile statistics here at exit"
    )
    p.add_argument("-v", "--verbose", action="store_true")
    return p


def _log_dir(args: argparse.Namespace) -> Path:
    """``--log-dir``, or ``logs/<time>/`` checked writable as ``--log-dir`` would be."""
    if args.log_dir is not None:
        return Path(args.log_dir)
    try:
        return args_.output_dir(str(ROOT / "logs" / time.strftime("%Y%m%d-%H%M%S")))
    except argparse.ArgumentTypeError as exc:
        raise UsageError(f"argument --log-dir: {exc}") from None


def _gains(args: argparse.Namespace, scenario: str) -> tuple[Path | None, Path | None]:
    """The CMA-ES gain file and the policy folder the app flies (at most one of them): what
    the command line names, else the defaults (:data:`APP_GAINS` for the ``scenario``,
    :data:`APP_POLICIES`)."""
    if args.gains is not None:
        return args.gains, None
    if args.scenario_gains:
        return None, None
    if args.no_policy and args.policies is not None:
        raise UsageError("argument --no-policy: not allowed with argument --policies")
    policies = None if args.no_policy else (args.policies or APP_POLICIES)
    return (APP_GAINS.get(scenario) if policies is None else None), policies


def _policy(folder: Path | None, base: Any) -> tuple[PolicyGainSource | None, dict[str, Any]]:
    if folder is None:
        return None, {"path": None}
    stem = folder / "position"
    policy = load_policy(stem, loop="position")  # PolicyFormatError if missing or bad
    digest = hashlib.sha256(policy_paths(stem)[1].read_bytes()).hexdigest()
    info = {"path": str(stem), "sha256": digest, "header": dict(policy.header)}
    return PolicyGainSource(policy, base), info


def build_config(args: argparse.Namespace) -> AppConfig:
    formation = load_formation(args.graph)
    if args.id not in formation.drone_ids:
        raise UsageError(
            f"argument --id: drone {args.id} is not in {args.graph} "
            f"(ids {', '.join(map(str, formation.drone_ids))})"
        )
    scenario_path = args.scenario or ROOT / "deploy" / "scenarios" / f"{formation.name}.yaml"
    scenario = load_scenario(scenario_path)
    tuned, policies = _gains(args, scenario.name)
    if tuned is not None:
        scenario = with_tuned_gains(scenario, tuned)  # ConfigError if the file is bad
    safety = load_geofence(args.geofence)
    start = formation.place(args.id, 0.0)
    if not safety.fence.inside(start):
        raise UsageError(
            f"drone {args.id} would start at {[round(float(v), 2) for v in start]}, "
            f"not {safety.fence.margin_m} m inside the fence of {args.geofence}"
        )
    policy, policy_info = _policy(policies, smc_gains(scenario.spec.control.translational))
    listen = args.zenoh_listen or 7400 + args.id
    connect = tuple(endpoint(t) for t in args.zenoh_connect)
    zenoh = Endpoints(listen=(f"tcp/127.0.0.1:{listen}",), connect=connect)
    make_config(zenoh, args.zenoh_config)  # ZenohConfigError if the file is bad
    duration = args.duration if args.duration is not None else scenario.spec.duration_s
    loop_cpu = None
    if args.loop_cpu is not None:
        try:
            loop_cpu = LoopPin(args.loop_cpu)
        except ValueError as exc:
            raise UsageError(f"argument --loop-cpu: {exc}") from None
    log_dir = _log_dir(args)
    texts = {
        "argv": " ".join(sys.argv),
        "graph": formation.path.read_text(),  # the file the name resolved to
        "scenario": scenario.path.read_text(),
        "geofence": safety.path.read_text(),
        "policy": policy_info,
        "gains": {"path": None} if tuned is None else {
            "path": str(tuned), "sha256": hashlib.sha256(tuned.read_bytes()).hexdigest()
        },
    }
    return AppConfig(
        drone_id=args.id,
        swarm=args.swarm,
        formation=formation,
        scenario=scenario,
        safety=safety,
        policy=policy,
        px4_url=args.px4 or f"udpin://127.0.0.1:{sitl_udp_ports(args.id)[1]}",
        zenoh=zenoh,
        zenoh_config=args.zenoh_config,
        log_path=log_dir / f"drone{args.id}.mcap",
        config_texts=texts,
        duration_s=duration,
        barrier_timeout_s=args.barrier_timeout,
        start_timeout_s=args.start_timeout,
        connect_timeout_s=args.connect_timeout,
        connect_attempts=args.connect_attempts,
        sim_time=args.sim_time,
        imu_hz=args.imu_hz,
        loop_cpu=loop_cpu,
    )


async def serve(app: FlightApp) -> int:
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError):
            loop.add_signal_handler(sig, app.stop.set)
    return await app.run()


def main(argv: Sequence[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        logging.basicConfig(
            level=logging.DEBUG if args.verbose else logging.INFO,
            format="%(asctime)s %(name)s: %(message)s",
        )
        cfg = build_config(args)
    except (UsageError, ConfigError, PolicyFormatError, ZenohConfigError, OSError) as exc:
        return args_.fail(PROG, exc)
    try:
        if args.profile is None:
            return _run(cfg)
        import cProfile

        # The main thread's CPU time, not the wall clock: in a rehearsal a dozen processes
        # share the cores, and a function's wall time would count its waits for one.
        with cProfile.Profile(time.thread_time) as profiler:
            code = _run(cfg)
        profiler.dump_stats(args.profile)
        return code
    except (ZenohConfigError, UsageError) as exc:  # e.g. its listen port taken since
        return args_.fail(PROG, exc)


def _run(cfg: AppConfig) -> int:
    """The app on the wall clock, or (``sim_time``) on the swarm clock's simulated time."""
    if not cfg.sim_time:
        return asyncio.run(serve(_app(cfg)))
    loop = SimTimeLoop()
    code: int = simloop.run(serve(_app(cfg, loop.time)), loop)
    return code


def _app(cfg: AppConfig, clock: Callable[[], float] | None = None) -> FlightApp:
    """The app, its flight log opened: a folder that the parse-time check let through but
    that cannot be written after all (``/proc``, a full disk, a race) is one line too."""
    try:
        return FlightApp(cfg) if clock is None else FlightApp(cfg, clock=clock)
    except OSError as exc:
        why = exc.strerror or str(exc)
        raise UsageError(
            f"argument --log-dir: cannot write the flight log {cfg.log_path}: {why}"
        ) from None


if __name__ == "__main__":
    sys.exit(main())
