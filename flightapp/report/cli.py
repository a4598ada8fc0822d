"""``flightapp-report LOGDIR``: scores, health summary and figures of one swarm flight.

Writes ``metrics.json``, ``report.md`` and the figures ``fig15_…`` to ``fig18_…`` into
``LOGDIR/report/`` (or ``--out``) and prints the metrics JSON. Bad input (no such folder, no
``drone<N>.mcap`` in it, a corrupt log, an unwritable output folder) prints one line
``flightapp-report: error: …`` on stderr and exits with status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, cast

from flightapp.flightlog import FlightLogError, json_ready
from flightapp.report.logs import ReportError, load_logdir
from flightapp.report.markdown import render
from flightapp.report.metrics import swarm_metrics

EXIT_USAGE = 2
PROG = "flightapp-report"
log = logging.getLogger("flightapp.report")


class UsageError(Exception):
    """A command-line value is wrong; the message is the one line shown to the user."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        raise UsageError(message)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog=PROG, description="Report on one swarm flight's MCAP logs.")
    p.add_argument("logdir", type=Path, help="folder with drone<N>.mcap (and truth<N>.mcap)")
    p.add_argument("--out", type=Path, help="output folder (default: LOGDIR/report)")
    p.add_argument(
        "--threshold",
        type=float,
        default=0.1,
        help="convergence threshold on every ‖e_i‖, m (default 0.1)",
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
        (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n", "utf-8")
        (out / "report.md").write_text(render(metrics, logdir, figures), "utf-8")
    except OSError as exc:
        where = exc.filename or out
        raise UsageError(f"cannot write {where} ({exc.strerror})") from None
    return metrics


def main(argv: Sequence[str] | None = None) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(name)s: %(message)s")
    try:
        args = build_parser().parse_args(argv)
        if not args.threshold > 0:
            raise UsageError(f"argument --threshold: must be > 0, not {args.threshold}")
        out = args.out or args.logdir / "report"
        metrics = report(args.logdir, out, args.threshold, figures=not args.no_figures)
    except (UsageError, ReportError, FlightLogError) as exc:
        one_line = str(exc).replace("\r", "\\r").replace("\n", "\\n")
        print(f"{PROG}: error: {one_line}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130
    for warning in metrics["warnings"]:
        log.warning("%s", warning)
    print(json.dumps(metrics, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
