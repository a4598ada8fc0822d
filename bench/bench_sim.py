"""Benchmarks of the control core and the simulator (not a test; prints JSON).

    .venv/bin/python bench/bench_sim.py [--repeats 3] [--iterations 20000]

* ``realtime_factor``: simulated seconds per wall second of ``flightapp-sim run`` on s1
  (6 drones, 40 s, dt 0.01, ``fntsmc-ftdo``), median of the repeats. One process; numpy
  on arrays this small runs single-threaded.
* ``translational_step_us``: one drone's translational control step as the flight app
  runs it (its own graph row: consensus error + FTDO + FNTSMC + ‖u‖ limit + eq. 6
  mapping), p50 / p99 / max over many calls, after a warm-up.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from flightapp.config import ftdo_params, load_scenario, smc_gains
from flightapp.control.consensus import ConsensusRows
from flightapp.control.fntsmc import SmcExponents
from flightapp.control.ftdo import FixedTimeObserver
from flightapp.control.loops import ConsensusSmcLoop, ConstantGains, NeighbourStates
from flightapp.control.mapping import MappingLimits, attitude_thrust_from_accel
from flightapp.sim.runner import reference_at, simulate

sys.path.insert(0, str(Path(__file__).resolve().parent))
from timing import summary_us

ROOT = Path(__file__).resolve().parents[1]
S1 = ROOT / "deploy" / "scenarios" / "s1.yaml"


def bench_realtime(repeats: int) -> dict[str, float]:
    scenario = load_scenario(S1)
    factors: list[float] = []
    for seed in range(repeats):
        r = simulate(scenario, "fntsmc-ftdo", seed)
        factors.append(r.duration_s / r.wall_s)
    return {
        "realtime_factor_median": statistics.median(factors),
        "realtime_factor_min": min(factors),
        "step_us_median": 1e6 * scenario.spec.dt_s / statistics.median(factors),
    }


def bench_translational_step(iterations: int) -> dict[str, float]:
    scenario = load_scenario(S1)
    graph = scenario.formation.graph
    c = scenario.spec.control
    v = scenario.vehicle
    drone = 1  # zero-based: drone 2, a leaf of the star
    loop = ConsensusSmcLoop(
        rows=ConsensusRows.of(graph, [drone]),
        gains=ConstantGains(smc_gains(c.translational)),
        exponents=SmcExponents(),
        observer=FixedTimeObserver(ftdo_params(c.translational_ftdo), 1),
        drag_over_mass=v.drag_trans_n_s_m / v.mass_kg,
        accel_limit_m_s2=c.accel_limit_m_s2,
    )
    limits = MappingLimits(thrust_max_n=v.thrust_max_n)
    rng = np.random.default_rng(0)
    full = reference_at(scenario, 0.0)
    pos_all = full.leader_pos + full.offset_pos + 0.05 * rng.normal(size=(graph.size, 3))
    vel_all = 0.1 * rng.normal(size=(graph.size, 3))
    loop.reset(pos_all[[drone]], vel_all[[drone]])
    yaw = np.zeros(1)
    samples = np.empty(iterations)
    for k in range(iterations + 1000):
        t = 0.01 * k
        full = reference_at(scenario, t)
        own = type(full)(
            full.leader_pos,
            full.leader_vel,
            full.leader_acc,
            full.offset_pos[[drone]],
            full.offset_vel[[drone]],
            full.offset_acc[[drone]],
        )
        nb = NeighbourStates(
            pos_all,
            vel_all,
            np.zeros_like(pos_all),
            np.zeros_like(pos_all),
            full.offset_pos,
            full.offset_vel,
            full.offset_acc,
        )
        start = time.perf_counter_ns()
        out = loop.step(pos_all[[drone]], vel_all[[drone]], nb, own, 0.01)
        attitude_thrust_from_accel(out.u, yaw, v.mass_kg, v.gravity_m_s2, limits)
        elapsed = time.perf_counter_ns() - start
        if k >= 1000:
            samples[k - 1000] = elapsed / 1e3
    return summary_us("translational_step", samples) | {"iterations": float(iterations)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--iterations", type=int, default=20000)
    args = parser.parse_args()
    report: dict[str, object] = {
        "machine": {"cpu_count": os.cpu_count(), "numpy": np.__version__},
        "goals": {"realtime_factor_min": 100, "translational_step_us_p99_max": 150},
    }
    report |= bench_translational_step(args.iterations)
    report |= bench_realtime(args.repeats)
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
