"""What MAVSDK costs a companion computer per MAVLink message it receives (not a test).

    .venv/bin/python bench/bench_mavsdk_rx.py [--rates 0,200,600] [--seconds 10]

The flight app connects to PX4 through MAVSDK (``flightapp.app.px4.Px4.connect``), whose
threads parse every message the autopilot streams, whether the app reads it or not. Here a
pymavlink sender in this process streams HEARTBEAT at 1 Hz and ATTITUDE at each rate in
``--rates`` to such a connection over loopback, with no subscription (what discovery sets up
only). The process's CPU is read over ``--seconds`` (``getrusage``) and the sender thread's
own (``/proc``) taken off, so what is left is MAVSDK's receiving. The slope over the rates is
MAVSDK's CPU per received message; a PX4 onboard link streams several hundred messages a
second that the app never reads (``docs/hardware.md``). Prints JSON with the speed probe.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import resource
import socket
import sys
import threading
import time
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

sys.path.insert(0, str(Path(__file__).resolve().parent))
from speed import probe
from timing import as_json

from flightapp.app.px4 import Px4


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Sender(threading.Thread):
    """HEARTBEAT at 1 Hz and ATTITUDE at ``rate_hz`` to ``port`` on loopback."""

    def __init__(self, port: int, rate_hz: float) -> None:
        super().__init__(daemon=True)
        self.port, self.rate_hz = port, rate_hz
        self.stop = threading.Event()
        self.sent = 0

    def run(self) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        address = ("127.0.0.1", self.port)

        class Out:
            def write(self, data: bytes) -> None:
                sock.sendto(data, address)

        mav = mavlink.MAVLink(Out(), srcSystem=1, srcComponent=1)
        start, next_heartbeat = time.monotonic(), 0.0
        while not self.stop.is_set():
            now = time.monotonic() - start
            if now >= next_heartbeat:
                mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0)
                next_heartbeat += 1.0
            if self.rate_hz > 0 and now * self.rate_hz >= self.sent:
                mav.attitude_send(int(now * 1e3), 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)
                self.sent += 1
                continue
            time.sleep(0.0005)
        sock.close()


def thread_cpu_s(tid: int) -> float:
    fields = Path(f"/proc/self/task/{tid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def process_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


async def one_rate(rate_hz: float, seconds: float) -> dict[str, float]:
    port = free_port()
    sender = Sender(port, rate_hz)
    sender.start()
    try:
        async with Px4.connect(f"udpin://127.0.0.1:{port}", 5.0, 2):
            await asyncio.sleep(2.0)  # discovery's own traffic settles
            assert sender.native_id is not None
            c0, s0, t0 = process_cpu_s(), thread_cpu_s(sender.native_id), time.monotonic()
            await asyncio.sleep(seconds)
            c1, s1, t1 = process_cpu_s(), thread_cpu_s(sender.native_id), time.monotonic()
    finally:
        sender.stop.set()
        sender.join()
    wall = t1 - t0
    return {"rate_hz": rate_hz, "mavsdk_cpu_share": ((c1 - c0) - (s1 - s0)) / wall}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rates", default="0,200,600", help="ATTITUDE messages a second, per run")
    p.add_argument("--seconds", type=float, default=10.0)
    args = p.parse_args()
    rates = [float(r) for r in args.rates.split(",")]
    out: dict[str, object] = {"speed_probe_before": probe()}
    runs = [asyncio.run(one_rate(r, args.seconds)) for r in rates]
    out["speed_probe_after"] = probe()
    out["runs"] = runs
    if len(runs) > 1:
        slope = float(np.polyfit(rates, [r["mavsdk_cpu_share"] for r in runs], 1)[0])
        machine = (
            out["speed_probe_before"]["py_loop_ns"] + out["speed_probe_after"]["py_loop_ns"]  # type: ignore[index]
        ) / 2
        out["us_per_message_here"] = slope * 1e6
        out["us_per_message_at_reference"] = slope * 1e6 / (machine / 100.0)
    print(as_json(out))


if __name__ == "__main__":
    main()
