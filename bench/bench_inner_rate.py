"""The mock's inner loop at the rate it runs on PX4's simulator wire (not a test).

    .venv/bin/python bench/bench_inner_rate.py [--rates 500 250] [--laws fntsmc pid]

p1's four drones with the flight app's own controller (every 10 ms, neighbours one period
old) and the mock's attitude loop, motor lag and plant stepped at each rate, p1's seeded
disturbances, no network and no processes: the formation RMS over the last 10 s of 20 s and
the largest tilt, per rate and inner-loop law. On the wire the mock firmware runs its
attitude loop once per HIL_SENSOR, so the HIL_SENSOR rate is this rate (``mock-px4
--hil-hz``). Prints JSON with the speed probe.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))
from bench_lockstep import swarm  # noqa: E402
from speed import probe  # noqa: E402

from comms.payloads import NeighbourState, Status  # noqa: E402
from flightapp.config import load_scenario  # noqa: E402
from mock_px4.autopilot import Guidance, GuidanceKind  # noqa: E402
from mock_px4.vehicle import MockVehicleConfig  # noqa: E402

PERIOD_S = 0.01


def fly(rate_hz: int, law: str, seconds: float = 20.0) -> tuple[float, float]:
    """Formation RMS over the last 10 s (m) and the largest tilt (rad)."""
    sc = load_scenario(ROOT / "deploy" / "scenarios" / "p1.yaml")
    attitude_hz = 250 if rate_hz % 250 == 0 else rate_hz
    cfg = MockVehicleConfig(physics_hz=rate_hz, attitude_hz=attitude_hz,
                            motor_time_constant_s=sc.vehicle.motor_time_constant_s)  # fmt: skip
    ids, vehicles, apps, dist = swarm(sc, cfg, law)
    published: dict[int, NeighbourState] = {}
    errors: list[float] = []
    flown: list[tuple[np.ndarray, float]] = []
    tilt, h, t_max = 0.0, 1.0 / rate_hz, sc.vehicle.thrust_max_n
    next_cycle, tick = 0.0, 0
    while tick * h < seconds:
        t = tick * h
        if t >= next_cycle - 1e-9:  # the app's 100 Hz cycle falls on this tick
            commands, states = [], {}
            for app, v, d in zip(apps, vehicles, ids, strict=True):
                nb = {j: s for j, s in published.items() if j != d}
                out = app.step(next_cycle, v.pos, v.vel, nb, next_cycle, PERIOD_S)
                commands.append(app.attitude_thrust(out.u_m_s2))
                states[d] = NeighbourState(v.pos, v.vel, out.u_m_s2, out.z3, Status.FLYING,
                                           next_cycle)  # fmt: skip
                if next_cycle > seconds - 10.0:
                    errors.append(float(np.linalg.norm(v.pos - out.target_m)))
            published, flown, next_cycle = states, commands, next_cycle + PERIOD_S
        for i, v in enumerate(vehicles):
            v.force_dist_n = dist.force_n.position(t)[i].reshape(1, 3)
            rho, thrust = flown[i]
            g = Guidance(GuidanceKind.ATTITUDE, attitude_rho=rho, thrust_frac=thrust / t_max)
            v.step(g, v.pos, v.vel)
            tilt = max(tilt, float(np.max(np.abs(v.x[0, 6:8]))))
        tick += 1
    return float(np.sqrt(np.mean(np.square(errors)))), tilt


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rates", type=int, nargs="+", default=[500, 250])
    p.add_argument("--laws", nargs="+", default=["fntsmc", "pid"])
    args = p.parse_args()
    out: dict[str, object] = {"speed_probe_before": probe()}
    for rate in args.rates:
        for law in args.laws:
            rms, tilt = fly(rate, law)
            out[f"{law}_{rate}hz"] = {"formation_rms_last10s_m": rms, "max_tilt_rad": tilt}
    out["speed_probe_after"] = probe()
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
