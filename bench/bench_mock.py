"""CPU share of one ``mock-px4`` process at 500 Hz physics with its streams (not a test).

    .venv/bin/python bench/bench_mock.py [--seconds 10]

Starts ``mock-px4`` as its own process with its internal 200 Hz mocap (and with
``--zenoh-mocap`` its 200 Hz mocap emulator publishing on Zenoh too), arms it and takes
off to 1.5 m over MAVLink (pymavlink as the ground station), then measures the process's
CPU time (user + system, from /proc) over ``--seconds`` of hover and reports it as a
share of one core. Prints JSON.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from mock_px4.endpoint import mavlink  # noqa: E402
from tests.mavlink_gcs import Gcs  # noqa: E402
from tests.support import free_tcp_port, free_udp_port  # noqa: E402


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


async def run(seconds: float, zenoh_mocap: bool) -> dict[str, float]:
    gcs_port, mock_port = free_udp_port(), free_udp_port()
    extra = ["--mocap-zenoh", "--zenoh-listen", str(free_tcp_port())] if zenoh_mocap else []
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "mock_px4.cli",
            "--id",
            "9",
            "--local-port",
            str(mock_port),
            "--remote-port",
            str(gcs_port),
            "--internal-mocap-hz",
            "200",
            *extra,
        ],
        cwd=ROOT,
        stderr=subprocess.DEVNULL,
    )
    gcs = Gcs(gcs_port, mock_port)
    await gcs.start()
    try:
        await gcs.wait_for("HEARTBEAT", 10.0)
        await asyncio.sleep(1.0)
        assert (
            await gcs.command(9, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
            == mavlink.MAV_RESULT_ACCEPTED
        )
        assert (
            await gcs.command(9, mavlink.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 6), 1.5)
            == mavlink.MAV_RESULT_ACCEPTED
        )
        await asyncio.sleep(5.0)
        c0, t0 = cpu_seconds(proc.pid), time.monotonic()
        gcs.inbox.clear()
        await asyncio.sleep(seconds)
        c1, t1 = cpu_seconds(proc.pid), time.monotonic()
        received = {k: len(v) / (t1 - t0) for k, v in gcs.inbox.items()}
        pos = gcs.inbox["LOCAL_POSITION_NED"][-1]
        return {
            "cpu_share_of_one_core": (c1 - c0) / (t1 - t0),
            "goal_max": 0.15,
            "hover_altitude_m": -float(pos.z),
            "highres_imu_hz": received.get("HIGHRES_IMU", 0.0),
            "attitude_quaternion_hz": received.get("ATTITUDE_QUATERNION", 0.0),
            "local_position_ned_hz": received.get("LOCAL_POSITION_NED", 0.0),
            "heartbeat_hz": received.get("HEARTBEAT", 0.0),
        }
    finally:
        gcs.close()
        proc.terminate()
        proc.wait(timeout=10)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument(
        "--zenoh-mocap", action="store_true", help="also publish 200 Hz mocap poses on Zenoh"
    )
    args = p.parse_args()
    print(json.dumps(asyncio.run(run(args.seconds, args.zenoh_mocap)), indent=2))


if __name__ == "__main__":
    main()
