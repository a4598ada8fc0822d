"""Flight-log write cost, per record and per control period (not a test; JSON).

    .venv/bin/python bench/bench_flightlog.py [--periods 30000] [--out /tmp/bench_flightlog.mcap]
        [--arrays]

Writes what the flight app writes in one 10 ms period, with vectors as plain lists as the
app passes them (``--arrays``: as numpy arrays, which the writer encodes through a Python
hook): ``/estimate``, ``/setpoint``, ``/control``, ``/neighbours``, ``/timing`` and one
``/imu`` record (6 records), with record times advancing 10 ms per period, so the writer
compresses and flushes a chunk once per second of flight as in the air. Times each
:meth:`FlightLog.write` with ``perf_counter_ns`` after 100 warm-up periods (``write``), the
sum of a period's writes (``period``), the one write per second that also compresses and
flushes a chunk (``flush_write``: median over seconds of each second's slowest write) and
:meth:`FlightLog.close`; reports the file's bytes per record, with the speed probe before
and after.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from flightapp.flightlog import FlightLog

sys.path.insert(0, str(Path(__file__).resolve().parent))
from speed import probe
from timing import summary_us

WARMUP_PERIODS = 100
DT_S = 0.01


def period_records(
    k: int, rng: np.random.Generator, arrays: bool = False
) -> list[tuple[str, dict[str, Any]]]:
    """The six records of period ``k``, shaped like the app's (vectors as lists, or arrays)."""
    v3: Any = rng.normal(size=(8, 3))
    gains: Any = rng.uniform(0.1, 2.0, size=9)
    if not arrays:
        v3, gains = [list(v) for v in v3.tolist()], gains.tolist()
    zeros: Any = np.zeros(3) if arrays else [0.0, 0.0, 0.0]
    t_mission = k * DT_S
    return [
        ("/estimate", {
            "pos": v3[0], "vel": v3[1], "accel_bias": zeros, "yaw": float(v3[2][0]),
            "pos_sigma": 0.004, "ok": True,
        }),
        ("/setpoint", {
            "t_mission": t_mission, "action": "fly", "u": v3[3], "rho_d": v3[4],
            "thrust_n": 14.7, "thrust_frac": 0.5, "target": v3[5],
        }),
        ("/control", {
            "t_mission": t_mission, "e": v3[6], "e_dot": v3[7], "z3": v3[2],
            "gains": gains, "gain_fallback": None,
        }),
        ("/neighbours", {"ages": {"2": 0.012, "3": 0.008, "4": 0.015}, "missing": []}),
        ("/timing", {
            "period_s": DT_S, "compute_s": 0.0011, "late_s": 0.0002, "deadline_miss": False,
        }),
        ("/imu", {"accel_frd": v3[0], "gyro_frd": v3[1]}),
    ]  # fmt: skip


def run(periods: int, path: Path, arrays: bool = False) -> dict[str, Any]:
    rng = np.random.default_rng(0)
    batches = [period_records(k, rng, arrays) for k in range(periods + WARMUP_PERIODS)]
    t0_s = time.time()
    per_write: list[float] = []
    per_period: list[float] = []
    with FlightLog(path, {"bench": "bench_flightlog"}) as flog:
        for k, batch in enumerate(batches):
            t_s = t0_s + k * DT_S
            period_ns = 0
            for topic, record in batch:
                start = time.perf_counter_ns()
                flog.write(topic, t_s, record)
                elapsed = time.perf_counter_ns() - start
                period_ns += elapsed
                if k >= WARMUP_PERIODS:
                    per_write.append(elapsed / 1e3)
            if k >= WARMUP_PERIODS:
                per_period.append(period_ns / 1e3)
        start = time.perf_counter_ns()
    close_us = (time.perf_counter_ns() - start) / 1e3
    writes = np.array(per_write)
    records = flog.counters["written"]
    per_second = writes[: writes.size - writes.size % 600].reshape(-1, 600)
    slowest = per_second.max(axis=1) if per_second.size else writes
    return {
        "periods": periods,
        "records_per_period": len(batches[0]),
        "goal_write_p99_us": 100,
        **summary_us("write", writes),
        **summary_us("period", np.array(per_period)),
        "flush_write_us_median": float(np.median(slowest)),  # slowest write of each second
        "close_us": close_us,
        "bytes_per_record": path.stat().st_size / records,
        "file_mb_per_hour": path.stat().st_size / (periods * DT_S) * 3600 / 1e6,
        "dropped": sum(v for c, v in flog.counters.items() if c.startswith("dropped_")),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--periods", type=int, default=30000, help="10 ms periods to write")
    parser.add_argument("--out", type=Path, default=Path("/tmp") / "bench_flightlog.mcap")
    parser.add_argument("--arrays", action="store_true", help="vectors as numpy arrays")
    args = parser.parse_args()
    report: dict[str, Any] = {"file": str(args.out), "arrays": args.arrays}
    report["speed_probe_before"] = probe()
    report |= run(args.periods, args.out, args.arrays)
    report["speed_probe_after"] = probe()
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
