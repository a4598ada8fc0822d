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
import json
import logging
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from flightapp.config import ConfigError
from flightapp.flightlog import FlightLogError
from flightapp.rehearse.config import load_rehearsal
from flightapp.rehearse.run import fly
from flightapp.report.cli import UsageError
from flightapp.report.cli import report as make_report
from flightapp.report.logs import ReportError

ROOT = Path(__file__).resolve().parents[2]


def report(logdir: Path, figures: bool) -> dict[str, Any]:
    """The flight report's metrics (and its figures, if asked, under ``logdir/report``)."""
    try:
        return make_report(logdir, logdir / "report", threshold_m=0.1, figures=figures)
    except (UsageError, ReportError, FlightLogError) as exc:
        return {"error": f"no report: {exc}"}


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="flightapp-rehearse", description=__doc__.splitlines()[0])
    p.add_argument("rehearsal", type=Path)
    p.add_argument("--out", type=Path, help="log folder (default logs/rehearsal-<name>-<time>)")
    p.add_argument("-v", "--verbose", action="store_true")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress line")
    p.add_argument("--no-figures", action="store_true",
                   help="metrics and report.md only, no Fig. 15-18 (soak runs, tests)")  # fmt: skip
    args = p.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s rehearse: %(message)s",
        stream=sys.stderr,
    )
    try:
        rehearsal = load_rehearsal(args.rehearsal)
    except ConfigError as exc:
        print(f"flightapp-rehearse: error: {exc}", file=sys.stderr)
        return 2
    stamp = time.strftime("%Y%m%d-%H%M%S")
    logdir = args.out or ROOT / "logs" / f"rehearsal-{rehearsal.spec.name}-{stamp}"
    seen = asyncio.run(fly(rehearsal, logdir, show_progress=not args.quiet))
    out = {"rehearsal": rehearsal.spec.name, "logdir": str(logdir), **seen}
    if "sim_s" in seen and seen["wall_s"] > 0:
        out["speed"] = seen["sim_s"] / seen["wall_s"]  # simulated over wall seconds
    out["report"] = report(logdir, figures=not args.no_figures)
    print(json.dumps(out, indent=2, default=str))
    for line in seen.get("diagnosis", []):
        print(f"flightapp-rehearse: {line}", file=sys.stderr)
    ok = seen["start_sent"] and all(code == 0 for code in seen["exit_codes"].values())
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
