"""Regenerate ``docs/results.md``: every controller on s1 and s2 over seeds 0–9.

.venv/bin/python -m flightapp.sim.results [--seeds 0-9] [--jobs 2] [--out docs/results.md]
"""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np

from flightapp.config import load_scenario
from flightapp.sim import controllers
from flightapp.sim.compare import compare_table, parse_seeds, run_many

ROOT = Path(__file__).resolve().parents[2]
SCENARIOS = ("s1", "s2")


def _ratios(rows: list[dict[str, Any]], reference: str) -> str:
    """Mean L2 of each controller divided by the reference controller's mean L2."""
    names = list(dict.fromkeys(r["controller"] for r in rows))
    means = {n: float(np.nanmean([r["l2"] for r in rows if r["controller"] == n])) for n in names}
    parts = [f"`{n}` {means[n] / means[reference]:.2f}" for n in names]
    return f"Mean L2 relative to `{reference}`: " + ", ".join(parts) + "."


def build(seeds: list[int], jobs: int) -> str:
    names = list(controllers.REGISTRY)
    started = time.perf_counter()
    sections = [
        "# Simulation results",
        "",
        "Regenerate with `.venv/bin/python -m flightapp.sim.results` (or `make results`).",
        "Every controller runs on the same seeded disturbance draws (one sine per drone and",
        "axis: force amplitude U(0, 1) N, torque U(0, 0.01) N·m, period U(2, 4) s, random",
        "phase) and the same mass-change schedule (SPEC §11). Gains are those recorded in",
        "`deploy/scenarios/*.yaml`; `deploy/README.md` says how they were chosen. The",
        "neighbour command `u_j` in Λ_i0 is the one sent one period earlier, as on the vehicle.",
        "Integrals are over the consensus error, in s·m (compare ratios with the paper, whose",
        "L1/L2 columns are scaled sums over samples).",
        "",
    ]
    for name in SCENARIOS:
        path = ROOT / "deploy" / "scenarios" / f"{name}.yaml"
        scenario = load_scenario(path)
        rows = run_many(path, names, seeds, jobs=jobs)
        sections += [f"## {name}", "", compare_table(scenario, rows, seeds), ""]
        sections += [_ratios(rows, "fntsmc-ftdo"), ""]
    elapsed = time.perf_counter() - started
    sections += [
        f"_Generated in {elapsed:.0f} s on {platform.machine()}, "
        f"Python {platform.python_version()}._",
        "",
    ]
    return "\n".join(sections)


def main() -> None:
    parser = argparse.ArgumentParser(description="Regenerate docs/results.md")
    parser.add_argument("--seeds", default="0-9")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "results.md")
    args = parser.parse_args()
    text = build(parse_seeds(args.seeds), args.jobs)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text, encoding="utf-8")


if __name__ == "__main__":
    main()
