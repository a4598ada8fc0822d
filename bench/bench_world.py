"""CPU of one ``mock-px4 --ids 1-N`` world per hovering vehicle, N = 1, 4, 8, 16 (not a test).

    .venv/bin/python bench/bench_world.py [--sizes 1,4,8,16] [--seconds 10]

For each N: starts one ``mock-px4`` process flying N vehicles in one world (500 Hz physics,
250 Hz attitude loop, each vehicle with its 200 Hz internal mocap and its own MAVLink
endpoint streaming PX4's default telemetry), arms every vehicle and takes it off to
1.5 m over MAVLink (pymavlink ground stations), then measures the process's CPU time
(user + system, from /proc) over ``--seconds`` of hover. Reports the share of one core
per vehicle, that share scaled to the reference machine (``py_loop_ns`` = 100), the
physics ticks reached over wall time (1.0: real time kept) and the altitudes held.
Prints JSON with the machine's speed probe before and after.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))
from bench_mock import cpu_seconds  # noqa: E402
from speed import probe  # noqa: E402

from mock_px4.endpoint import mavlink  # noqa: E402
from tests.mavlink_gcs import Gcs  # noqa: E402
from tests.support import free_udp_port  # noqa: E402


async def _take_off(gcs: Gcs, drone: int) -> None:
    await gcs.wait_for("HEARTBEAT", 30.0)
    for _ in range(20):  # until the internal mocap has given it a position
        ok = await gcs.command(drone, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        if ok == mavlink.MAV_RESULT_ACCEPTED:
            break
        await asyncio.sleep(0.5)
    result = await gcs.command(drone, mavlink.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 6), 1.5)
    assert result == mavlink.MAV_RESULT_ACCEPTED, f"vehicle {drone}: takeoff refused"


async def world(n: int, seconds: float) -> dict[str, Any]:
    ids = list(range(1, n + 1))
    gcs_ports = [free_udp_port() for _ in ids]
    mock_ports = [free_udp_port() for _ in ids]
    argv = [
        sys.executable, "-m", "mock_px4.cli", "--ids", f"1-{n}",
        "--local-port", ",".join(map(str, mock_ports)),
        "--remote-port", ",".join(map(str, gcs_ports)),
        "--internal-mocap-hz", "200",
        *[f"--start={2.0 * (i % 4)},{2.0 * (i // 4)},0" for i in range(n)],
    ]  # fmt: skip
    proc = subprocess.Popen(argv, cwd=ROOT, stderr=subprocess.DEVNULL)
    stations = [Gcs(g, m) for g, m in zip(gcs_ports, mock_ports, strict=True)]
    try:
        for gcs in stations:
            await gcs.start()
        await asyncio.gather(*(_take_off(g, d) for g, d in zip(stations, ids, strict=True)))
        await asyncio.sleep(6.0)
        for gcs in stations:
            gcs.inbox.clear()
        c0, t0 = cpu_seconds(proc.pid), time.monotonic()
        await asyncio.sleep(seconds)
        c1, t1 = cpu_seconds(proc.pid), time.monotonic()
        imu = [len(g.inbox["HIGHRES_IMU"]) / (t1 - t0) for g in stations]
        heights = [-float(g.inbox["LOCAL_POSITION_NED"][-1].z) for g in stations]
        share = (c1 - c0) / (t1 - t0)
        return {
            "vehicles": n,
            "cpu_share_of_one_core": share,
            "cpu_share_per_vehicle": share / n,
            "highres_imu_hz_min": min(imu),
            "altitude_m_min": min(heights),
            "altitude_m_max": max(heights),
        }
    finally:
        for gcs in stations:
            gcs.close()
        proc.terminate()
        proc.wait(timeout=20)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", default="1,4,8,16")
    p.add_argument("--seconds", type=float, default=10.0)
    args = p.parse_args()
    before = probe()
    runs = [asyncio.run(world(int(n), args.seconds)) for n in args.sizes.split(",")]
    after = probe()
    scale = 100.0 / (0.5 * (before["py_loop_ns"] + after["py_loop_ns"]))
    for run in runs:
        run["cpu_share_per_vehicle_reference"] = run["cpu_share_per_vehicle"] * scale
    out = {"speed_probe_before": before, "speed_probe_after": after, "worlds": runs}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
