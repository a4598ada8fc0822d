"""Run several controllers on the same seeded draws and tabulate them like Tables 3/4."""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from flightapp.config import Scenario, load_scenario
from flightapp.config.args import seed_list
from flightapp.sim import controllers
from flightapp.sim.metrics import summarize
from flightapp.sim.runner import simulate_seeds


class SeedListError(ValueError):
    pass


def parse_seeds(text: str) -> list[int]:
    """``"0-9"`` → 0..9; ``"0,3,5"``; ``"0-2,7"``: the command line's seed list
    (:data:`flightapp.config.args.seed_list`: non-negative, at most
    :data:`~flightapp.config.args.MAX_LIST_COUNT`, counted before a range is expanded)."""
    try:
        seeds: list[int] = seed_list(text)
    except argparse.ArgumentTypeError as exc:
        raise SeedListError(f"argument --seeds: {exc}") from None
    return seeds


def _batch(job: tuple[Path, str, list[int]]) -> list[dict[str, Any]]:
    path, name, seeds = job
    scenario = load_scenario(path)
    threshold = scenario.spec.metrics.settle_threshold_m
    return [summarize(r, threshold) for r in simulate_seeds(scenario, name, seeds)]


def run_many(
    path: Path, names: Sequence[str], seeds: Sequence[int], jobs: int = 1
) -> list[dict[str, Any]]:
    """Scores of every (controller, seed) pair, controller by controller; each controller
    sees the same draws. A controller flies its seeds in one batched run
    (:func:`simulate_seeds`), split in as many parts as it takes to keep ``jobs``
    processes busy."""
    parts = max(1, min(len(seeds), -(-jobs // len(names))))
    chunks = [list(seeds[i::parts]) for i in range(parts)]
    work = [(path, name, chunk) for name in names for chunk in chunks]
    if jobs <= 1:
        batches = [_batch(w) for w in work]
    else:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            batches = list(pool.map(_batch, work))
    order = {seed: i for i, seed in enumerate(seeds)}
    rows = [row for batch in batches for row in batch]
    return sorted(rows, key=lambda r: (names.index(r["controller"]), order[r["seed"]]))


COLUMNS = (
    ("l2", "L2", "{:.3f}"),
    ("l1", "L1", "{:.3f}"),
    ("mse", "MSE", "{:.4f}"),
    ("ev", "EV", "{:.4f}"),
    ("settle_time_s", "settle (s)", "{:.2f}"),
    ("formation_rms_m", "form. RMS (m)", "{:.4f}"),
    ("formation_rms_last10s_m", "form. RMS last 10 s (m)", "{:.4f}"),
)


def _cell(values: list[Any], fmt: str) -> str:
    finite = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    missing = len(values) - len(finite)
    if not finite:
        return "—"
    mean, std = float(np.mean(finite)), float(np.std(finite))
    text = f"{fmt.format(mean)} ± {fmt.format(std)}"
    return text + (f" ({missing} n/a)" if missing else "")


def compare_table(scenario: Scenario, rows: list[dict[str, Any]], seeds: Sequence[int]) -> str:
    """Markdown table, mean ± std over seeds; n/a counts runs that never settled/diverged."""
    names = list(dict.fromkeys(r["controller"] for r in rows))
    threshold = scenario.spec.metrics.settle_threshold_m
    seed_text = (
        f"{seeds[0]}–{seeds[-1]}"
        if list(seeds) == list(range(seeds[0], seeds[-1] + 1))
        else ",".join(map(str, seeds))
    )
    lines = [
        f"Scenario `{scenario.name}` ({scenario.formation.graph.size} drones, "
        f"{scenario.spec.duration_s:g} s, dt {scenario.spec.dt_s:g} s), seeds {seed_text}; "
        "consensus error integrals (docs/equations.md §12, s·m), "
        f"settle = all ‖e_i‖ < {threshold:g} m; "
        "mean ± std over seeds.",
        "",
        "| controller | " + " | ".join(title for _, title, _ in COLUMNS) + " | diverged |",
        "|---|" + "---|" * (len(COLUMNS) + 1),
    ]
    for name in names:
        mine = [r for r in rows if r["controller"] == name]
        cells = [_cell([r[key] for r in mine], fmt) for key, _, fmt in COLUMNS]
        diverged = sum(bool(r["diverged"]) for r in mine)
        label = f"`{name}`"
        lines.append(f"| {label} | " + " | ".join(cells) + f" | {diverged}/{len(mine)} |")
    lines.append("")
    lines.append(
        "Controllers: " + "; ".join(f"`{n}`: {controllers.get(n).description}" for n in names) + "."
    )
    return "\n".join(lines)


__all__ = ["SeedListError", "compare_table", "load_scenario", "parse_seeds", "run_many"]
