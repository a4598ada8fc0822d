"""Cost of the simulator per drone-step as the swarm grows (not a test; prints JSON).

    .venv/bin/python bench/bench_sim_scale.py [--sizes 6,16,64,128,256] [--seconds 5] [--repeats 3]

Each size is a ring of N drones (drone i hears i ± 1, every eighth drone also hears the
leader) on a circle of 1 m spacing around s1's leader path, flown by ``flightapp-sim``'s own
loop (``flightapp.sim.runner.simulate``, ``fntsmc-ftdo``, s1's vehicle, gains and seeded
disturbances) for ``--seconds``. The sizes are interleaved over the repeats, so the machine's
drift falls on every size alike. Reports per size the median wall time, the microseconds per
drone-step (here and at reference), the simulated drone-seconds per wall second and the
real-time factor, with the speed probe before and after.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))
from speed import probe  # noqa: E402
from timing import as_json  # noqa: E402

from flightapp.config import Scenario, load_scenario  # noqa: E402
from flightapp.control.consensus import Graph  # noqa: E402
from flightapp.sim.runner import simulate  # noqa: E402
from flightapp.train.formation_env import circle_offsets  # noqa: E402

S1 = ROOT / "deploy" / "scenarios" / "s1.yaml"


def ring_scenario(base: Scenario, n: int, seconds: float) -> Scenario:
    adjacency = np.zeros((n, n))
    for i in range(n):
        adjacency[i, (i + 1) % n] = adjacency[(i + 1) % n, i] = 1.0
    leader = (np.arange(n) % 8 == 0).astype(float)
    formation = dataclasses.replace(
        base.formation,
        name=f"ring{n}",
        drone_ids=tuple(range(1, n + 1)),
        graph=Graph(adjacency, leader),
        offsets=circle_offsets(n, n / (2 * math.pi), 0.0, 0.0),
    )
    spec = dataclasses.replace(base.spec, duration_s=seconds, mass_changes=())
    return dataclasses.replace(base, formation=formation, spec=spec)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", default="6,16,64,128,256")
    p.add_argument("--seconds", type=float, default=5.0)
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args()
    sizes = [int(v) for v in args.sizes.split(",")]
    base = load_scenario(S1)
    scenarios = {n: ring_scenario(base, n, args.seconds) for n in sizes}
    out: dict[str, Any] = {"speed_probe_before": probe(), "seconds": args.seconds}
    walls: dict[int, list[float]] = {n: [] for n in sizes}
    steps = round(args.seconds / base.spec.dt_s)
    for _ in range(args.repeats):
        for n in sizes:
            started = time.perf_counter()
            result = simulate(scenarios[n], "fntsmc-ftdo", 0)
            walls[n].append(time.perf_counter() - started)
            assert np.isfinite(result.pos).all(), f"ring of {n} diverged"
    out["speed_probe_after"] = probe()
    scale = (out["speed_probe_before"]["scale_to_reference"]
             + out["speed_probe_after"]["scale_to_reference"]) / 2  # fmt: skip
    out["sizes"] = {}
    for n in sizes:
        wall = statistics.median(walls[n])
        per_step_us = 1e6 * wall / (n * steps)
        out["sizes"][n] = {
            "wall_s_median": wall,
            "us_per_drone_step_here": per_step_us,
            "us_per_drone_step_reference": per_step_us / scale,
            "drone_seconds_per_wall_s": n * args.seconds / wall,
            "realtime_factor": args.seconds / wall,
        }
    print(as_json(out))


if __name__ == "__main__":
    main()
