"""``flightapp-rehearse deploy/rehearsals/p1.yaml``: fly a whole swarm mission on this
machine (mocks, mocap emulator and flight apps as separate processes), collect the logs,
print the metrics as JSON and write the report.

    flightapp-rehearse deploy/rehearsals/p1.yaml --out results/rehearsal-p1

Bad input is one line on stderr and exit status 2; exit status 1 if any flight app did not
complete its mission (the JSON says which and why, and the logs are kept).
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from flightapp.config import ConfigError
from flightapp.config import args as args_
from flightapp.config.args import UsageError
from flightapp.flightlog import FlightLogError
from flightapp.rehearse.config import load_rehearsal
from flightapp.rehearse.progress import stopped_early
from flightapp.rehearse.run import fly
from flightapp.report.cli import report as make_report
from flightapp.report.logs import ReportError

ROOT = Path(__file__).resolve().parents[2]
PROG = "flightapp-rehearse"


def _default_out(name: str) -> Path:
    """``logs/<name>``, checked writable as ``--out`` would be."""
    try:
        return args_.output_dir(str(ROOT / "logs" / name))
    except argparse.ArgumentTypeError as exc:
        raise UsageError(f"argument --out: {exc}") from None


def report(logdir: Path, figures: bool) -> dict[str, Any]:
    """The flight report's metrics (and its figures, if asked, under ``logdir/report``)."""
    try:
        return make_report(logdir, logdir / "report", threshold_m=0.1, figures=figures)
    except (UsageError, ReportError, FlightLogError) as exc:
        return {"error": f"no report: {exc}"}


def main(argv: Sequence[str] | None = None) -> int:
    p = args_.Parser(prog=PROG, description=__doc__.splitlines()[0])
    p.add_argument("rehearsal", type=args_.path)
    p.add_argument(
        "--out", type=args_.output_dir, help="log folder (default logs/rehearsal-<name>-<time>)"
    )
    p.add_argument("-v", "--verbose", action="store_true")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress line")
    p.add_argument("--no-figures", action="store_true",
                   help="metrics and report.md only, no Fig. 15-18 (soak runs, tests)")  # fmt: skip
    try:
        args = p.parse_args(argv)
    except UsageError as exc:
        return args_.fail(PROG, exc)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s rehearse: %(message)s",
        stream=sys.stderr,
    )
    try:
        rehearsal = load_rehearsal(args.rehearsal)
        stamp = time.strftime("%Y%m%d-%H%M%S")
        logdir = args.out or _default_out(f"rehearsal-{rehearsal.spec.name}-{stamp}")
    except (ConfigError, UsageError) as exc:
        return args_.fail(PROG, exc)
    seen = asyncio.run(fly(rehearsal, logdir, show_progress=not args.quiet))
    out = {"rehearsal": rehearsal.spec.name, "logdir": str(logdir), **seen}
    if "sim_s" in seen and seen["wall_s"] > 0:
        out["speed"] = seen["sim_s"] / seen["wall_s"]  # simulated over wall seconds
    out["report"] = report(logdir, figures=not args.no_figures)
    out["stopped_early"] = stopped_early(out["report"])
    print(args_.dumps(out, indent=2))  # strict JSON: no NaN
    for line in [*seen.get("diagnosis", []), *out["stopped_early"]]:
        print(f"flightapp-rehearse: {line}", file=sys.stderr)
    ok = seen["start_sent"] and all(code == 0 for code in seen["exit_codes"].values())
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
