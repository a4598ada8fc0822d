"""CPU of one ``mock-px4`` world per hovering vehicle, N = 1, 4, 8, 16 (not a test).

    .venv/bin/python bench/bench_world.py [--sizes 1,4,8,16] [--seconds 10] [--cadence lockstep]

For each N: the world of ``mock-px4 --ids 1-N`` (built by its own CLI code: 500 Hz physics,
250 Hz FNTSMC + FTDO attitude loop, each vehicle with its 200 Hz internal mocap, its own
MAVLink endpoint on loopback UDP streaming PX4's default telemetry and 200 Hz HIGHRES_IMU),
run on a fake clock as fast as this process goes: every vehicle armed and taken off to
1.5 m through its commander, then ``--seconds`` of hover measured. The physics scheduler
wakes every 4 ms of simulated time as in real time. Reports the CPU (this process, user +
system) per simulated second per vehicle, i.e. the share of one core a vehicle needs in
real time, on this machine and scaled to the reference machine (``py_loop_ns`` = 100),
and the altitudes held. ``--cadence lockstep`` measures the formation as lockstep flies it
instead: OFFBOARD attitude setpoints (level, an altitude hold's thrust), 10 ms steps of five
ticks, the telemetry once a step.
A fake clock makes the figure independent of whether this
machine could keep up in real time. Prints JSON with the machine's speed probe before
and after.
"""

from __future__ import annotations

import argparse
import asyncio
import cProfile
import json
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))
import numpy as np  # noqa: E402
from speed import probe  # noqa: E402

from mock_px4.autopilot import GuidanceKind, Mode, OffboardSetpoint  # noqa: E402
from mock_px4.cli import build, build_parser  # noqa: E402
from mock_px4.swarm import WAKE_PERIOD_S  # noqa: E402
from tests.support import free_udp_port  # noqa: E402


class FakeClock:
    def __init__(self) -> None:
        self.t_s = 0.0

    def __call__(self) -> float:
        return self.t_s


async def world(
    n: int, seconds: float, cadence: str = "realtime", profile: cProfile.Profile | None = None
) -> dict[str, Any]:
    argv = [
        "--ids", f"1-{n}",
        "--local-port", ",".join(str(free_udp_port()) for _ in range(n)),
        "--remote-port", ",".join(str(free_udp_port()) for _ in range(n)),  # nobody listens
        "--internal-mocap-hz", "200",
        *[f"--start={2.0 * (i % 4)},{2.0 * (i // 4)},0" for i in range(n)],
    ]  # fmt: skip
    clock = FakeClock()
    physics, mocks = build(build_parser().parse_args(argv), clock)
    for mock in mocks:
        await mock.start()
    h, wake = physics.world.h, round(WAKE_PERIOD_S / physics.world.h)

    async def run_for(sim_s: float) -> None:
        for k in range(round(sim_s / h)):
            clock.t_s += h
            physics.tick()
            if k % wake == wake - 1:
                physics.after_physics()
                await asyncio.sleep(0)  # let the transports flush

    async def steps_for(sim_s: float) -> None:
        """Lockstep's cadence: 10 ms steps, each the flight app's new attitude setpoint in
        OFFBOARD (level, the thrust of an altitude hold at 1.5 m on the truth), the step's
        ticks, then what is due once."""
        physics.stepped.t_s = clock.t_s
        physics.clock = physics.stepped
        for _ in range(round(sim_s / 0.01)):
            for m in mocks:
                hover = m.logic.params["MPC_THR_HOVER"]
                z, vz = m.vehicle.x[0, 2], m.vehicle.x[0, 5]
                thrust = float(np.clip(hover * (1.0 + 0.5 * (1.5 - z) - 0.3 * vz), 0.0, 1.0))
                sp = OffboardSetpoint(m.now, GuidanceKind.ATTITUDE, np.zeros(3), thrust)
                m.logic.offboard_setpoint(sp)
            physics.advance_to(physics.now + 0.01)
            await asyncio.sleep(0)

    try:
        await run_for(1.0)  # vision in, estimate valid
        for m in mocks:
            assert m.logic.command_arm(m.now, True).name == "ACCEPTED", m.system_id
            assert m.logic.command_takeoff(m.now, m.est_pos, 1.5).name == "ACCEPTED"
        await run_for(6.0)
        if cadence == "lockstep":  # as in formation: OFFBOARD attitude, stepped
            await steps_for(0.1)
            for m in mocks:
                assert m.logic.command_set_mode(m.now, Mode.OFFBOARD, m.est_pos).name == "ACCEPTED"
        c0 = time.process_time()
        if profile is not None:
            profile.enable()
        await (steps_for(seconds) if cadence == "lockstep" else run_for(seconds))
        if profile is not None:
            profile.disable()
        cpu = time.process_time() - c0
        z = physics.world.x[:, 2]
        return {
            "vehicles": n,
            "cadence": cadence,
            "cpu_s_per_sim_s": cpu / seconds,
            "cpu_share_per_vehicle": cpu / seconds / n,
            "altitude_m_min": float(z.min()),
            "altitude_m_max": float(z.max()),
        }
    finally:
        for mock in mocks:
            await mock.stop()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", default="1,4,8,16")
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--cadence", choices=("realtime", "lockstep"), default="realtime",
                   help="realtime: AUTO hover, woken every 4 ms; lockstep: OFFBOARD attitude "
                   "setpoints in 10 ms steps, as a lockstep formation flies")  # fmt: skip
    p.add_argument("--profile", metavar="FILE.prof",
                   help="cProfile (CPU time) the measured seconds of the last size into FILE")
    args = p.parse_args()
    sizes = [int(n) for n in args.sizes.split(",")]
    before = probe()
    runs = []
    for n in sizes:
        profile = cProfile.Profile(time.process_time) if args.profile and n == sizes[-1] else None
        runs.append(asyncio.run(world(n, args.seconds, args.cadence, profile)))
        if profile is not None:
            profile.dump_stats(args.profile)
    after = probe()
    scale = 100.0 / (0.5 * (before["py_loop_ns"] + after["py_loop_ns"]))
    for run in runs:
        run["cpu_share_per_vehicle_reference"] = run["cpu_share_per_vehicle"] * scale
    out = {"speed_probe_before": before, "speed_probe_after": after, "worlds": runs}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
