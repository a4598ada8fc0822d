"""The flight app's formation loop against four mock vehicles in lockstep (not a test).

    .venv/bin/python bench/bench_lockstep.py [--boundary 0.07 0.3] [--delay 0 1 2]

No network and no processes: each 10 ms the four app controllers (one row each, fed the
neighbours' previous-period states) compute their commands, which reach the vehicles
``--delay`` periods later; the vehicles fly them at 500 Hz with the mock's inner loop,
motor lag (``--motor-lag``) and p1's seeded disturbances. It isolates what latency does to
the control law from everything else a rehearsal adds. Prints the formation RMS over the
last 10 s of 30 s for each translational ``sign_boundary`` × delay, as JSON.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from comms.payloads import NeighbourState, Status  # noqa: E402
from flightapp.app.controller import FormationController  # noqa: E402
from flightapp.config import load_scenario  # noqa: E402
from flightapp.config.build import Scenario  # noqa: E402
from flightapp.sim.disturbance import Disturbance  # noqa: E402
from mock_px4.autopilot import Guidance, GuidanceKind  # noqa: E402
from mock_px4.vehicle import MockVehicle, MockVehicleConfig, attitude_law  # noqa: E402


def with_boundary(sc: Scenario, boundary: float) -> Scenario:
    c = sc.spec.control
    t = dataclasses.replace(c.translational, sign_boundary=boundary)
    spec = dataclasses.replace(sc.spec, control=dataclasses.replace(c, translational=t))
    return dataclasses.replace(sc, spec=spec)


def swarm(
    sc: Scenario, cfg: MockVehicleConfig, law: str = "fntsmc"
) -> tuple[tuple[int, ...], list[MockVehicle], list[FormationController], Disturbance]:
    """The scenario's drones: a mock vehicle each (inner loop ``law`` at ``cfg``'s rates) at
    its formation place, the app's controller each (no policy), the seeded disturbance."""
    f, ids = sc.formation, sc.formation.drone_ids
    vehicles = [MockVehicle(sc.vehicle, attitude_law(sc, law), cfg) for _ in ids]
    apps = [FormationController(f, d, sc.spec.control, sc.vehicle, None, start_ramp_s=0.0)
            for d in ids]  # fmt: skip
    dist = Disturbance.draw(sc.spec.disturbances, len(ids), 1)
    for app, v in zip(apps, vehicles, strict=True):
        v.x[0, 0:3] = app.target(0.0)
        app.reset(v.pos, v.vel)
    return ids, vehicles, apps, dist


def fly(sc: Scenario, delay: int, motor_lag_s: float, seconds: float = 30.0) -> float:
    cfg = MockVehicleConfig(physics_hz=500, attitude_hz=250, motor_time_constant_s=motor_lag_s)
    ids, vehicles, apps, dist = swarm(sc, cfg)
    published: dict[int, NeighbourState] = {}
    pipeline: list[list[tuple[np.ndarray, float]]] = []
    errors: list[float] = []
    t_max = sc.vehicle.thrust_max_n
    for k in range(round(seconds / 0.01)):
        t = k * 0.01
        commands, states = [], {}
        for app, v, d in zip(apps, vehicles, ids, strict=True):
            nb = {j: s for j, s in published.items() if j != d}  # last period's, as on Zenoh
            out = app.step(t, v.pos, v.vel, nb, t, 0.01)
            commands.append(app.attitude_thrust(out.u_m_s2))
            states[d] = NeighbourState(v.pos, v.vel, out.u_m_s2, out.z3, Status.FLYING, t)
            if t > seconds - 10.0:
                errors.append(float(np.linalg.norm(v.pos - out.target_m)))
        published = states
        pipeline.append(commands)
        flown = pipeline.pop(0) if len(pipeline) > delay else None
        for sub in range(5):
            for i, v in enumerate(vehicles):
                v.force_dist_n = dist.force_n.position(t + 0.002 * sub)[i].reshape(1, 3)
                if flown is not None:
                    rho, thrust = flown[i]
                    g = Guidance(
                        GuidanceKind.ATTITUDE, attitude_rho=rho, thrust_frac=thrust / t_max
                    )
                    v.step(g, v.pos, v.vel)
    return float(np.sqrt(np.mean(np.square(errors))))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--boundary", type=float, nargs="+", default=[0.07, 0.3])
    p.add_argument("--delay", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--motor-lag", type=float, default=0.02)
    args = p.parse_args()
    base = load_scenario(ROOT / "deploy" / "scenarios" / "p1.yaml")
    out = {
        f"boundary_{b}_delay_{d}_rms_m": fly(with_boundary(base, b), d, args.motor_lag)
        for b in args.boundary
        for d in args.delay
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
