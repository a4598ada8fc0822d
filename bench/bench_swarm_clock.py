"""The swarm clock (lockstep) on this machine (not a test).

    .venv/bin/python bench/bench_swarm_clock.py [--members 8] [--steps 2000]
        [--seconds 20] [--sizes 8] [--skip-rehearsals] [--skip-contract] [--logs DIR]
        [--autopilot mock|px4-sitl]

1. **The step contract alone**: a clock and ``--members`` members, each its own process on
   loopback Zenoh, answering every step at once. CPU per step of a member and of the
   clock (user + system, this process), wall time per step. A member's CPU per step is
   what the contract adds to one 10 ms control cycle.
2. **Lockstep rehearsals**: p1 (4 drones), the eight-drone mission (p1's star twice, hubs
   linked: ``bench_rehearsal.two_star_graph``) and a star of each size in ``--sizes``
   (drones 1..N, p1's circle shared evenly; ``bench_rehearsal.star_graph``), ``--seconds``
   of formation each: simulated-over-wall speed, formation RMS over the last 10 s on the
   truth, wall time, steps, and the wall time per step (p50, p99).

Prints JSON with the machine's speed probe (``bench/speed.py``) before and after; the
figures go to ``docs/performance.md`` with the command that made them.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))
from bench_rehearsal import rehearse as run_rehearsal  # noqa: E402
from bench_rehearsal import star_graph, two_star_graph  # noqa: E402
from speed import probe  # noqa: E402

from comms.lockstep import ClockServer, Member, StepMember, SwarmClock  # noqa: E402
from comms.payloads import Role, Step, StepDone  # noqa: E402
from comms.session import loopback, open_session  # noqa: E402
from tests.support import free_tcp_port  # noqa: E402

DEPLOY = ROOT / "deploy"


def member_main(drone: int, role: str, listen: int, connect: int, steps: int) -> None:
    """One member process: answer every STEP at once; print CPU per step at the end."""

    async def run() -> None:
        session = open_session(loopback(listen, [connect]))
        member = Member(Role[role], drone)
        got: asyncio.Queue[Step] = asyncio.Queue()
        link = StepMember(session, "bench", member, got.put_nowait)
        link.start(asyncio.get_running_loop())
        first = await got.get()
        link.done(StepDone(member.role, drone, first.t_us))
        cpu0 = time.process_time()
        for _ in range(steps - 1):
            step = await got.get()
            link.done(StepDone(member.role, drone, step.t_us))
        cpu = (time.process_time() - cpu0) / (steps - 1)
        print(json.dumps({"member": member.name, "cpu_us_per_step": cpu * 1e6}), flush=True)
        await asyncio.sleep(1.0)
        link.stop()
        session.close()  # type: ignore[no-untyped-call]

    asyncio.run(run())


async def contract(members: int, steps: int) -> dict[str, Any]:
    port = free_tcp_port()
    session = open_session(loopback(port))
    drones = list(range(1, members // 2 + 1))
    clock = SwarmClock(drones)
    server = ClockServer(session, "bench", clock, speed_factor=0.0)
    await server.start()
    procs = [
        subprocess.Popen(
            [
                sys.executable,
                __file__,
                "--member",
                f"{d},{role},{free_tcp_port()},{port}",
                "--steps",
                str(steps),
            ],
            stdout=subprocess.PIPE,
            text=True,
        )
        for d in drones
        for role in ("WORLD", "APP")
    ]
    try:
        missing = await server.wait_for_members(60.0)
        assert not missing, missing
        await server.run_step()
        cpu0, wall0 = time.process_time(), time.monotonic()
        for _ in range(steps - 1):
            await server.run_step()
        cpu, wall = time.process_time() - cpu0, time.monotonic() - wall0
    finally:
        server.stop()
    reports = [json.loads(p.communicate(timeout=60)[0].strip().splitlines()[-1]) for p in procs]
    session.close()  # type: ignore[no-untyped-call]
    per_member = sorted(r["cpu_us_per_step"] for r in reports)
    return {
        "members": members,
        "steps": steps,
        "member_cpu_us_per_step_median": per_member[len(per_member) // 2],
        "member_cpu_us_per_step_max": per_member[-1],
        "member_share_of_10ms_cycle": per_member[len(per_member) // 2] / 10_000.0,
        "clock_cpu_us_per_step": cpu / (steps - 1) * 1e6,
        "wall_us_per_step": wall / (steps - 1) * 1e6,
        "dropped": {m.name: why for m, why in clock.gone.items()},
    }


def rehearse(tmp: Path, seconds: float, graph: Path | None, autopilot: str) -> dict[str, Any]:
    """One lockstep rehearsal, as fast as the machine goes (bench_rehearsal's runner), every
    drone on ``autopilot`` (``px4-sitl``: the HIL wire, a mock firmware process per drone)."""
    wall0 = time.monotonic()
    extra = f"time: lockstep\nspeed_factor: 0\nautopilot: {autopilot}\n"
    result, _ = run_rehearsal(tmp, seconds, graph, extra=extra)
    return {
        "exit_codes": result["exit_codes"],
        "simulated_s": result["sim_s"],
        "wall_s": time.monotonic() - wall0,
        "speed_sim_over_wall": result["speed"],
        "formation_rms_last10s_m": result["report"]["total"]["tracking"]["rms_last10s_m"],
        "step_wall_ms": result["clock"]["step_wall_ms"],
        "dropped": result["clock"]["gone"],
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--members", type=int, default=8)
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--sizes", default="", help="also stars of these sizes, e.g. 8")
    p.add_argument("--skip-rehearsals", action="store_true")
    p.add_argument("--autopilot", default="mock", choices=("mock", "px4-sitl"),
                   help="the rehearsals' autopilot (px4-sitl: on the HIL wire)")  # fmt: skip
    p.add_argument("--skip-contract", action="store_true")
    p.add_argument("--logs", type=Path, help="keep the rehearsals' logs here (default: dropped)")
    p.add_argument("--member", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.member:
        drone, role, listen, connect = args.member.split(",")
        member_main(int(drone), role, int(listen), int(connect), args.steps)
        return
    out: dict[str, Any] = {"speed_probe_before": probe(), "cpus": os.cpu_count()}
    out["autopilot"] = args.autopilot
    if not args.skip_contract:
        out["contract"] = asyncio.run(contract(args.members, args.steps))
    if not args.skip_rehearsals:
        with tempfile.TemporaryDirectory() as tmp_name:
            tmp = args.logs or Path(tmp_name)
            tmp.mkdir(parents=True, exist_ok=True)
            out["p1"] = rehearse(tmp, args.seconds, None, args.autopilot)
            eight = two_star_graph(tmp / "two_stars8.yaml")
            out["two_stars8"] = rehearse(tmp, args.seconds, eight, args.autopilot)
            for n in (int(v) for v in args.sizes.split(",") if v.strip()):
                star = star_graph(n, tmp / f"star{n}.yaml")
                out[f"star{n}"] = rehearse(tmp, args.seconds, star, args.autopilot)
    out["speed_probe_after"] = probe()
    scale = (out["speed_probe_before"]["scale_to_reference"]
             + out["speed_probe_after"]["scale_to_reference"]) / 2  # fmt: skip
    if "contract" in out:
        c = out["contract"]
        c["member_cpu_us_per_step_reference"] = c["member_cpu_us_per_step_median"] / scale
        c["clock_cpu_us_per_step_reference"] = c["clock_cpu_us_per_step"] / scale
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
