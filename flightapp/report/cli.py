"""``flightapp-report LOGDIR``: scores, health summary and figures of one swarm flight.

Writes ``metrics.json``, ``report.md`` and the figures ``fig15_…`` to ``fig18_…`` into
``LOGDIR/report/`` (or ``--out``) and prints the metrics JSON. Bad input (no such folder, no
``drone<N>.mcap`` in it, a corrupt log, an unwritable output folder) prints one line
``flightapp-report: error: …`` on stderr and exits with status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, cast

from flightapp.config import args as args_
from flightapp.config.args import UsageError
from flightapp.flightlog import FlightLogError, json_ready
from flightapp.report.logs import ReportError, load_logdir
from flightapp.report.markdown import render
from flightapp.report.metrics import swarm_metrics

EXIT_USAGE = args_.EXIT_USAGE
PROG = "flightapp-report"
log = logging.getLogger("flightapp.report")


def build_parser() -> argparse.ArgumentParser:
    p = args_.Parser(prog=PROG, description="Report on one swarm flight's MCAP logs.")
    p.add_argument("logdir", type=args_.path, help="folder with drone<N>.mcap (and truth<N>.mcap)")
    p.add_argument("--out", type=args_.output_dir, help="output folder (default: LOGDIR/report)")
    p.add_argument(
        "--threshold",
        type=args_.positive(100.0, "m"),
        default=0.1,
        help="convergence threshold on every ‖e_i‖, m (default 0.1; at most 100)",
    )
    p.add_argument("--no-figures", action="store_true", help="metrics and report.md only")
    return p


def report(logdir: Path, out: Path, threshold_m: float, figures: bool = True) -> dict[str, Any]:
    """Read, score, draw (unless not ``figures``) and write; returns the metrics object."""
    drones = load_logdir(logdir)
    metrics = cast(dict[str, Any], json_ready(swarm_metrics(drones, threshold_m)))
    try:
        out.mkdir(parents=True, exist_ok=True)
        if figures:
            from flightapp.report.figures import write_figures

            total = metrics["total"]["consensus"]
            write_figures(drones, threshold_m, total and total["convergence_time_s"], out)
        (out / "metrics.json").write_text(args_.dumps(metrics, indent=2) + "\n", "utf-8")
        (out / "report.md").write_text(render(metrics, logdir, figures), "utf-8")
    except OSError as exc:
        where = exc.filename or out
        raise UsageError(f"cannot write {where} ({exc.strerror})") from None
    return metrics


def main(argv: Sequence[str] | None = None) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(name)s: %(message)s")
    try:
        args = build_parser().parse_args(argv)
        out = args.out or args.logdir / "report"
        metrics = report(args.logdir, out, args.threshold, figures=not args.no_figures)
    except (UsageError, ReportError, FlightLogError) as exc:
        return args_.fail(PROG, exc)
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130
    for warning in metrics["warnings"]:
        log.warning("%s", warning)
    print(args_.dumps(metrics, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
