"""What a sample costs the event loop's thread just to arrive from another thread (not a test).

    .venv/bin/python bench/bench_wakeups.py [--rate 200] [--seconds 5]

A thread hands the loop ``--rate`` samples a second, as MAVSDK's and Zenoh's threads hand the
flight app its IMU and mocap, and the handler does nothing; the figure is the loop thread's CPU
time per sample (``time.thread_time``), three ways:

- ``async_queue``: MAVSDK's asyncio subscription (``call_soon_threadsafe(queue.put_nowait)``,
  a task awaiting the queue), as ``TelemetryAsync.subscribe_imu`` does;
- ``bridge``: :class:`comms.bridge.ThreadBridge` (one ``call_soon_threadsafe`` per sample that
  finds no drain pending);
- ``inbox``: the bridge with an :class:`comms.bridge.Inbox`, drained once per 10 ms period by
  a timer the loop has anyway (the flight app's real-time path): the drain's own cost.

Prints JSON with the machine's speed probe before and after and each figure normalised to the
reference machine.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import threading
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))
from speed import probe  # noqa: E402
from timing import as_json  # noqa: E402

from comms.bridge import Inbox, ThreadBridge  # noqa: E402

PERIOD_S = 0.01


async def measure(mode: str, rate_hz: float, seconds: float) -> dict[str, float]:
    loop = asyncio.get_running_loop()
    count = [0]

    def handler(*_: Any) -> None:
        count[0] += 1

    inbox = Inbox() if mode == "inbox" else None
    bridge = ThreadBridge(loop, handler, time.monotonic, inbox=inbox)
    queue: asyncio.Queue[int] = asyncio.Queue()
    stop = threading.Event()

    def feed() -> None:
        t = time.perf_counter()
        while not stop.is_set():
            t += 1.0 / rate_hz
            time.sleep(max(0.0, t - time.perf_counter()))
            if mode == "async_queue":
                loop.call_soon_threadsafe(queue.put_nowait, 1)
            elif mode != "none":
                bridge.push((b"x", "k", 0.0))

    async def consume() -> None:
        while True:
            await queue.get()
            count[0] += 1

    async def period() -> None:  # the control loop's tick: there in every mode
        while True:
            if inbox is not None:
                inbox.drain()
            await asyncio.sleep(PERIOD_S)

    tasks = [asyncio.create_task(consume()), asyncio.create_task(period())]
    feeder = threading.Thread(target=feed, daemon=True)
    feeder.start()
    await asyncio.sleep(0.5)
    cpu0, n0 = time.thread_time(), count[0]
    await asyncio.sleep(seconds)
    cpu, n = time.thread_time() - cpu0, count[0] - n0
    stop.set()
    feeder.join()
    for task in tasks:
        task.cancel()
    return {"samples": float(n), "loop_cpu_s": cpu}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rate", type=float, default=200.0)
    p.add_argument("--seconds", type=float, default=5.0)
    args = p.parse_args()
    out: dict[str, Any] = {"rate_hz": args.rate, "speed_probe_before": probe()}
    idle = asyncio.run(measure("none", args.rate, args.seconds))  # the tick alone
    out["tick_alone_loop_cpu_s"] = idle["loop_cpu_s"]
    for mode in ("async_queue", "bridge", "inbox"):
        r = asyncio.run(measure(mode, args.rate, args.seconds))
        extra = max(r["loop_cpu_s"] - idle["loop_cpu_s"], 0.0)
        out[mode] = {**r, "us_per_sample_here": 1e6 * extra / max(r["samples"], 1.0)}
    out["speed_probe_after"] = probe()
    scale = (out["speed_probe_before"]["scale_to_reference"]
             + out["speed_probe_after"]["scale_to_reference"]) / 2  # fmt: skip
    for mode in ("async_queue", "bridge", "inbox"):
        out[mode]["us_per_sample_reference"] = out[mode]["us_per_sample_here"] / scale
    print(as_json(out))


if __name__ == "__main__":
    main()
