"""Control-loop timing of a swarm rehearsed in real time on this machine (not a test).

    .venv/bin/python bench/bench_rehearsal.py [--seconds 60] [--sweep 1,2,3]

1. The p1 rehearsal (one mock-px4 world of four vehicles with the mocap emulator and four
   flightapp, each its own process) flying the formation for ``--seconds``: deadline
   misses, period jitter p99 (|period − 10 ms|), compute per cycle p99 (wall time of the
   cycle's own work, what the deadline sees, and this thread's CPU time), neighbour-state
   age p99, formation RMS.
2. The same for star swarms of each size in ``--sweep`` (drones 1..N of p1's formation,
   beyond four p1's circle shared evenly; ``--seconds`` of formation too, as the goal's
   "no deadline miss over 60 s" asks): the largest with no deadline miss, p1 included as
   the four-drone star.

Both run with ``time: realtime`` (every process on the wall clock, as in flight and in
hardware-in-the-loop), which is what needs spare CPU; the lockstep figures are
``bench/bench_swarm_clock.py``'s. Prints JSON with the machine's speed probe before and
after; the figures go to docs/performance.md with the command that made them.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))
from speed import probe  # noqa: E402
from timing import as_json  # noqa: E402

from flightapp.flightlog import read_flight  # noqa: E402

DEPLOY = ROOT / "deploy"


def ring_offsets(n: int) -> list[dict[str, Any]]:
    """p1's pattern for n drones: evenly spaced on its 1.3 m circle turning at 0.2 Hz,
    alternately 0.5 m above and below the leader."""
    return [
        {"x": {"sines": [{"amp": 1.3, "freq_hz": 0.2, "phase_deg": 90 + 360 * k / n}]},
         "y": {"sines": [{"amp": 1.3, "freq_hz": 0.2, "phase_deg": 360 * k / n}]},
         "z": 0.5 if k % 2 == 0 else -0.5}
        for k in range(n)
    ]  # fmt: skip


def star_graph(n: int, path: Path) -> Path:
    """Drones 1..n of p1 (n ≤ 4; beyond, :func:`ring_offsets`): drone 1 pinned to the
    leader, the others listen to it."""
    p1 = yaml.safe_load((DEPLOY / "graphs" / "p1.yaml").read_text())
    offsets = p1["formation"]["offsets"][:n] if n <= 4 else ring_offsets(n)
    adj = [[0] * n for _ in range(n)]
    for j in range(1, n):
        adj[0][j] = adj[j][0] = 1
    graph = {
        "name": f"star{n}",
        "drone_ids": list(range(1, n + 1)),
        "adjacency": adj,
        "leader_links": [1] + [0] * (n - 1),
        "formation": {"leader": p1["formation"]["leader"], "offsets": offsets},
    }  # fmt: skip
    path.write_text(yaml.safe_dump(graph))
    return path


def two_star_graph(path: Path) -> Path:
    """The eight-drone mission: p1's star twice, hubs 1 and 5 (each pinned to the leader
    and linked to the other), leaves 2-4 and 6-8, on p1's circle shared evenly. (One star
    of eight loads its hub with a consensus gain of 8: its start transient put a leaf
    through the ceiling margin.)"""
    n = 8
    adj = [[0] * n for _ in range(n)]
    for hub, leaves in ((0, (1, 2, 3)), (4, (5, 6, 7))):
        for j in leaves:
            adj[hub][j] = adj[j][hub] = 1
    adj[0][4] = adj[4][0] = 1
    p1 = yaml.safe_load((DEPLOY / "graphs" / "p1.yaml").read_text())
    graph = {
        "name": "two_stars8",
        "drone_ids": list(range(1, n + 1)),
        "adjacency": adj,
        "leader_links": [1, 0, 0, 0, 1, 0, 0, 0],
        "formation": {"leader": p1["formation"]["leader"], "offsets": ring_offsets(n)},
    }  # fmt: skip
    path.write_text(yaml.safe_dump(graph))
    return path


def rehearsal_file(
    path: Path, seconds: float, graph: Path | None, extra: str, deploy: Path = DEPLOY
) -> Path:
    """``deploy``'s p1 rehearsal for ``seconds`` of formation (on ``graph`` if given), its
    references made absolute, with ``extra`` lines appended, written to ``path``."""
    text = (deploy / "rehearsals" / "p1.yaml").read_text().replace("../", f"{deploy}/")
    text = text.replace("duration_s: 40.0", f"duration_s: {seconds}")
    if graph is not None:
        text = text.replace(f"graph: {deploy}/graphs/p1.yaml", f"graph: {graph}")
    path.write_text(text + extra)
    return path


def rehearse(
    tmp: Path, seconds: float, graph: Path | None, extra: str = "time: realtime\n"
) -> tuple[dict[str, Any], Path]:
    """One rehearsal of p1 (or ``graph``) for ``seconds`` of formation; ``extra`` is appended
    to the rehearsal file (real time by default: this benchmark's subject)."""
    spec = rehearsal_file(tmp / f"rehearsal_{graph.stem if graph else 'p1'}.yaml", seconds,
                          graph, extra)  # fmt: skip
    out = tmp / spec.stem
    proc = subprocess.run(
        [sys.executable, "-m", "flightapp.rehearse.cli", str(spec), "--out", str(out), "-q"],
        cwd=ROOT, capture_output=True, text=True, timeout=seconds * 30 + 300,
    )  # fmt: skip
    return json.loads(proc.stdout), out


def timing(out: Path, drones: list[int]) -> dict[str, float]:
    period, compute, cpu, ages, misses = [], [], [], [], 0
    for d in drones:
        log = read_flight(out / f"drone{d}.mcap")
        t = log.topics["/timing"]
        period += [r["period_s"] for r in t[1:]]
        compute += [r["compute_s"] for r in t]
        cpu += [r.get("cpu_s", float("nan")) for r in t]
        misses += sum(bool(r["deadline_miss"]) for r in t)
        ages += [a for r in log.topics["/neighbours"] for a in r["ages"].values()]
    if not period:  # the formation never flew (the rehearsal's diagnosis says why)
        return {"cycles": float(len(compute)), "deadline_misses": float(misses)}
    jitter = np.abs(np.asarray(period) - 0.01)
    return {
        "cycles": float(len(compute)),
        "deadline_misses": float(misses),
        "period_jitter_ms_p99": float(np.percentile(jitter, 99) * 1e3),
        "compute_wall_ms_p50": float(np.percentile(compute, 50) * 1e3),
        "compute_wall_ms_p99": float(np.percentile(compute, 99) * 1e3),
        "compute_cpu_ms_p50": float(np.nanpercentile(cpu, 50) * 1e3),
        "compute_cpu_ms_p99": float(np.nanpercentile(cpu, 99) * 1e3),
        "neighbour_age_ms_p99": float(np.percentile(ages, 99) * 1e3) if ages else float("nan"),
    }


def _rms(result: dict[str, Any]) -> float:
    try:
        return float(result["report"]["total"]["tracking"]["rms_last10s_m"])
    except (KeyError, TypeError):  # no report: the swarm never flew its formation
        return float("nan")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--sweep", default="1,2,3")
    p.add_argument("--no-p1", action="store_true", help="only the sweep")
    args = p.parse_args()
    goals = {"deadline_misses": 0, "period_jitter_ms_p99": 2.0, "compute_ms_p99": 0.5}
    out: dict[str, Any] = {"goals": {**goals, "neighbour_age_ms_p99": 20.0}}
    out["speed_probe_before"] = probe()
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        sweep = {}
        if not args.no_p1:
            result, logs = rehearse(tmp, args.seconds, None)
            out["p1"] = {
                "exit_codes": result["exit_codes"],
                "diagnosis": result.get("diagnosis", []),
                "stopped_early": result.get("stopped_early", []),
                "formation_rms_last10s_m": _rms(result),
                **timing(logs, [1, 2, 3, 4]),
            }
            sweep[4] = out["p1"]  # p1 is the four-drone star
        for n in (int(v) for v in args.sweep.split(",") if v.strip()):
            result, logs = rehearse(tmp, args.seconds, star_graph(n, tmp / f"star{n}.yaml"))
            sweep[n] = {
                "exit_codes": result["exit_codes"],
                "diagnosis": result.get("diagnosis", []),
                "stopped_early": result.get("stopped_early", []),
                **timing(logs, list(range(1, n + 1))),
            }
        out["sweep"] = {n: v for n, v in sweep.items() if v is not out.get("p1")}
        # without a miss, over the whole formation: a safety monitor that held a drone early
        # ends its cycles, and fewer cycles miss fewer deadlines
        clean = [
            n
            for n, s in sweep.items()
            if s["cycles"] > 0 and s["deadline_misses"] == 0 and not s["stopped_early"]
        ]
        out["largest_swarm_without_deadline_miss"] = max(clean) if clean else 0
    out["speed_probe_after"] = probe()
    print(as_json(out))


if __name__ == "__main__":
    main()
