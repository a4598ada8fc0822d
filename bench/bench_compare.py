"""``flightapp-sim compare`` throughput: simulated drone-seconds per wall second (not a test).

    .venv/bin/python bench/bench_compare.py [--seeds 0-9] [--controllers fntsmc-ftdo,proposed]

One process (``jobs=1``) runs the table's batched path (:func:`flightapp.sim.compare.run_many`:
every seed of a controller in one array run) on s1 (6 drones, 40 s) for each controller in
turn. Reports each controller's wall time and drone-seconds per wall second, and the whole
table's, with the speed probe before and after.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))
from speed import probe  # noqa: E402
from timing import as_json  # noqa: E402

from flightapp.config import args as args_  # noqa: E402
from flightapp.config import load_scenario  # noqa: E402
from flightapp.sim.compare import run_many  # noqa: E402

S1 = ROOT / "deploy" / "scenarios" / "s1.yaml"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=args_.seed_list, default="0-9")
    p.add_argument("--controllers", default="fntsmc-ftdo,proposed")
    args = p.parse_args()
    scenario = load_scenario(S1)
    drone_s = len(scenario.formation.drone_ids) * scenario.spec.duration_s * len(args.seeds)
    out: dict[str, Any] = {"speed_probe_before": probe(), "seeds": len(args.seeds),
                           "drone_seconds_per_controller": drone_s}  # fmt: skip
    total = 0.0
    out["controllers"] = {}
    for name in args.controllers.split(","):
        started = time.perf_counter()
        run_many(S1, [name], args.seeds, jobs=1)
        wall = time.perf_counter() - started
        total += wall
        out["controllers"][name] = {"wall_s": wall, "drone_seconds_per_wall_s": drone_s / wall}
    out["speed_probe_after"] = probe()
    scale = (out["speed_probe_before"]["scale_to_reference"]
             + out["speed_probe_after"]["scale_to_reference"]) / 2  # fmt: skip
    n = len(out["controllers"])
    out["table_drone_seconds_per_wall_s_here"] = n * drone_s / total
    out["table_drone_seconds_per_wall_s_reference"] = n * drone_s / total * scale
    print(as_json(out))


if __name__ == "__main__":
    main()
