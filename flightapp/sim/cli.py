"""``flightapp-sim``: run one scenario or compare every controller over seeds.

Bad input (missing or invalid config, unknown controller, bad seed list) prints one line
``flightapp-sim: error: …`` on stderr and exits with status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Sequence
from pathlib import Path

from flightapp.config import ConfigError, Scenario, load_scenario
from flightapp.control.policy import PolicyFormatError
from flightapp.sim import controllers
from flightapp.sim.compare import SeedListError, compare_table, parse_seeds, run_many
from flightapp.sim.metrics import summarize
from flightapp.sim.runner import simulate

EXIT_USAGE = 2
log = logging.getLogger("flightapp.sim")


class UsageError(Exception):
    """A command-line value is wrong; the message is the one line shown to the user."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        raise UsageError(message)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="flightapp-sim", description="Offline formation simulator (paper Algorithm 2)."
    )
    sub = p.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run one scenario with one controller")
    run.add_argument("scenario", type=Path, help="scenario file, e.g. deploy/scenarios/s1.yaml")
    run.add_argument(
        "--controller", default="fntsmc-ftdo", help=f"one of: {', '.join(controllers.REGISTRY)}"
    )
    run.add_argument("--seed", type=int, default=0, help="seed of the disturbance draws")
    run.add_argument("--json", action="store_true", help="print the scores as one JSON object")
    run.add_argument(
        "--plots", type=Path, help="write Fig. 6/7/8 counterparts as PNG into this folder"
    )
    cmp_ = sub.add_parser(
        "compare", help="every controller on the same seeded draws, Table 3/4 style"
    )
    cmp_.add_argument("scenario", type=Path)
    cmp_.add_argument("--seeds", default="0-9", help="seeds, e.g. 0-9 or 0,3,5")
    cmp_.add_argument(
        "--controllers",
        default=None,
        help="comma-separated controller names (default: every controller available)",
    )
    cmp_.add_argument("--out", type=Path, help="also write the Markdown table to this file")
    cmp_.add_argument(
        "--plots", type=Path, help="write plots of the first seed for every controller"
    )
    cmp_.add_argument("--jobs", type=int, default=1, help="worker processes")
    return p


def _check_controllers(names: Sequence[str]) -> None:
    if not names:
        raise UsageError("argument --controllers: must name at least one controller")
    for name in names:
        controllers.get(name)


def _check_seed(seed: int) -> None:
    if seed < 0:
        raise UsageError(f"argument --seed: must be a non-negative integer, not {seed}")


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
    _check_seed(args.seed)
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
        print(json.dumps(scores))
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
    seeds = parse_seeds(args.seeds)
    if args.jobs < 1:
        raise UsageError("argument --jobs: must be >= 1")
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
        one_line = str(exc).replace("\r", "\\r").replace("\n", "\\n")
        print(f"flightapp-sim: error: {one_line}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("flightapp-sim: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
