"""``flightapp-sim``: run one scenario or compare every controller over seeds.

Bad input (missing or invalid config, unknown controller, bad seed list) prints one line
``flightapp-sim: error: …`` on stderr and exits with status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence
from pathlib import Path

from flightapp.config import ConfigError, Scenario, load_scenario
from flightapp.config import args as args_
from flightapp.config.args import UsageError
from flightapp.config.policy_file import PolicyFormatError
from flightapp.sim import controllers
from flightapp.sim.compare import SeedListError, compare_table, run_many
from flightapp.sim.metrics import summarize
from flightapp.sim.runner import simulate

EXIT_USAGE = args_.EXIT_USAGE
PROG = "flightapp-sim"
log = logging.getLogger("flightapp.sim")


def build_parser() -> argparse.ArgumentParser:
    p = args_.Parser(prog=PROG, description="Offline formation simulator (paper Algorithm 2).")
    sub = p.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run one scenario with one controller")
    run.add_argument(
        "scenario", type=args_.path, help="scenario file, e.g. deploy/scenarios/s1.yaml"
    )
    run.add_argument(
        "--controller", default="fntsmc-ftdo", help=f"one of: {', '.join(controllers.REGISTRY)}"
    )
    run.add_argument("--seed", type=args_.seed, default=0, help="seed of the disturbance draws")
    run.add_argument("--json", action="store_true", help="print the scores as one JSON object")
    run.add_argument(
        "--plots",
        type=args_.output_dir,
        help="write Fig. 6/7/8 counterparts as PNG into this folder",
    )
    cmp_ = sub.add_parser(
        "compare", help="every controller on the same seeded draws, Table 3/4 style"
    )
    cmp_.add_argument("scenario", type=args_.path)
    cmp_.add_argument(
        "--seeds",
        type=args_.seed_list,
        default="0-9",
        help=f"seeds, e.g. 0-9 or 0,3,5 (at most {args_.MAX_LIST_COUNT})",
    )
    cmp_.add_argument(
        "--controllers",
        default=None,
        help="comma-separated controller names (default: every controller available)",
    )
    cmp_.add_argument(
        "--out", type=args_.output_file, help="also write the Markdown table to this file"
    )
    cmp_.add_argument(
        "--plots", type=args_.output_dir, help="write plots of the first seed for every controller"
    )
    cmp_.add_argument("--jobs", type=args_.integer(1, 256), default=1, help="worker processes")
    return p


def _check_controllers(names: Sequence[str]) -> None:
    if not names:
        raise UsageError("argument --controllers: must name at least one controller")
    for name in names:
        controllers.get(name)


def _output_dir(folder: Path, flag: str) -> None:
    """Create an output folder up front, so a bad path fails before the simulation runs."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(
            f"argument {flag}: cannot create folder {folder} ({exc.strerror})"
        ) from None


def _write_error(flag: str, exc: OSError) -> UsageError:
    return UsageError(f"argument {flag}: cannot write {exc.filename or ''} ({exc.strerror})")


def cmd_run(args: argparse.Namespace) -> int:
    _check_controllers([args.controller])
    scenario = load_scenario(args.scenario)
    _check_available(scenario, [args.controller])
    if args.plots:
        _output_dir(args.plots, "--plots")
    result = simulate(scenario, args.controller, args.seed)
    scores = summarize(result, scenario.spec.metrics.settle_threshold_m)
    if args.plots:
        from flightapp.sim.plots import write_run_plots

        try:
            write_run_plots(result, args.plots)
        except OSError as exc:
            raise _write_error("--plots", exc) from None
    if args.json:
        print(args_.dumps(scores))  # strict JSON: a diverged run's scores are null
    else:
        for key, value in scores.items():
            print(f"{key:>24}: {value}")
    return 0


def _check_available(scenario: Scenario, names: Sequence[str]) -> None:
    for name in names:
        reason = controllers.get(name).unavailable(scenario)
        if reason:
            raise UsageError(f"controller '{name}' {reason}")


def cmd_compare(args: argparse.Namespace) -> int:
    explicit = args.controllers is not None
    names = [n.strip() for n in (args.controllers or "").split(",") if n.strip()]
    if explicit:
        _check_controllers(names)
    seeds = args.seeds
    scenario = load_scenario(args.scenario)
    if explicit:
        _check_available(scenario, names)
    else:
        names = controllers.available(scenario)
    if args.out:
        _output_dir(args.out.parent, "--out")
    if args.plots:
        _output_dir(args.plots, "--plots")
    rows = run_many(args.scenario, names, seeds, jobs=args.jobs)
    table = compare_table(scenario, rows, seeds)
    print(table)
    if args.out:
        try:
            args.out.write_text(table + "\n", encoding="utf-8")
        except OSError as exc:
            raise _write_error("--out", exc) from None
    if args.plots:
        from flightapp.sim.plots import write_compare_plots

        try:
            write_compare_plots(scenario, names, seeds[0], args.plots)
        except OSError as exc:
            raise _write_error("--plots", exc) from None
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(name)s: %(message)s")
    try:
        args = build_parser().parse_args(argv)
        if args.command == "run":
            return cmd_run(args)
        return cmd_compare(args)
    except (
        ConfigError,
        UsageError,
        SeedListError,
        PolicyFormatError,
        controllers.UnknownControllerError,
    ) as exc:
        return args_.fail(PROG, exc)
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
