"""The mock's MAVLink input under garbage (issue 13; not a test).

    .venv/bin/python bench/bench_mock_input.py [--seconds 5] [--endpoint-file PATH]

(a) Per-datagram parsing: thread CPU time of :func:`mock_px4.endpoint.parse_datagram` on
one valid frame and on garbage (one byte, a lone ``0xFD``, a truncated frame, 300 random
bytes), and of a whole :meth:`MockPx4.datagram_received` of one garbage byte; the median
per call over 31 batches, in µs and normalised to the reference machine.

(b) Telemetry under a flood: a mock in its own process (real time, 500 Hz physics, its
streams at their default rates: ATTITUDE 50 Hz, HIGHRES_IMU 200 Hz) on loopback; a ground
station that joined by its 1 Hz HEARTBEAT counts what it receives for ``--seconds``
without a flood, then while another process sends one garbage byte from each of 1 000
source ports, every port once a second. Also the configured remote's (the flight app's)
rates and the longest gap between two ATTITUDE messages at the ground station.

``--endpoint-file``: run (b) against another ``endpoint.py`` (``git show
<rev>:mock_px4/endpoint.py``), for the figure before a change, on the same machine.
Prints JSON with the speed probe taken before and after.
"""

from __future__ import annotations

import argparse
import asyncio
import importlib.util
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from bench.speed import probe  # noqa: E402
from bench.timing import as_json  # noqa: E402
from mock_px4 import endpoint  # noqa: E402

FLOOD_PORTS = 1000
SYSTEM_ID = 9


def _vehicle() -> Any:
    from flightapp.config import load_scenario
    from mock_px4.vehicle import MockVehicle, MockVehicleConfig, attitude_law

    scenario = load_scenario(ROOT / "deploy" / "scenarios" / "p1.yaml")
    return MockVehicle(scenario.vehicle, attitude_law(scenario, "fntsmc"), MockVehicleConfig())


def _per_call_us(call: Callable[[], object], batch: int = 2000, batches: int = 31) -> float:
    """Median thread CPU time of one call, µs."""
    times = []
    for _ in range(batches):
        t = time.thread_time_ns()
        for _ in range(batch):
            call()
        times.append((time.thread_time_ns() - t) / batch / 1e3)
    return statistics.median(times)


class _Discard:
    def sendto(self, data: bytes, addr: object) -> None:
        pass


def parse_costs(scale: float) -> dict[str, float]:
    mav = endpoint.mavlink
    tx = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    rx = mav.MAVLink(None)
    command = bytes(tx.command_long_encode(SYSTEM_ID, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0).pack(tx))
    heartbeat = bytes(tx.heartbeat_encode(6, 8, 0, 0, 0).pack(tx))
    rng = np.random.default_rng(1)
    cases = {
        "valid_command_long": command,
        "valid_heartbeat": heartbeat,
        "garbage_one_byte": b"\x00",
        "garbage_lone_fd": b"\xfd",
        "garbage_truncated_frame": command[:20],
        "garbage_300_random_bytes": rng.integers(0, 256, 300, dtype=np.uint8).tobytes(),
    }
    out: dict[str, float] = {}
    for name, data in cases.items():
        us = _per_call_us(lambda d=data: endpoint.parse_datagram(rx, d))
        out[f"parse_{name}_us"] = round(us, 2)
        out[f"parse_{name}_us_reference"] = round(us / scale, 2)
    mock = endpoint.MockPx4(SYSTEM_ID, _vehicle(), lockstep=True)
    mock.sink.transport = _Discard()  # type: ignore[assignment]
    addr = ("127.0.0.1", 20_000)
    us = _per_call_us(lambda: mock.datagram_received(b"\x00", addr))
    out["datagram_received_one_garbage_byte_us"] = round(us, 2)
    out["datagram_received_one_garbage_byte_us_reference"] = round(us / scale, 2)
    return out


# --- (b): the mock in a process of its own -------------------------------------------


def _load_endpoint(path: str | None) -> ModuleType:
    if not path:
        return endpoint
    spec = importlib.util.spec_from_file_location("mock_px4._endpoint_under_test", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


async def serve(local_port: int, remote_port: int, endpoint_file: str | None) -> None:
    """The mock until SIGTERM; then its counters and peer count as JSON on stdout."""
    ep = _load_endpoint(endpoint_file)
    mock = ep.MockPx4(SYSTEM_ID, _vehicle(), local_port=local_port, remote_port=remote_port)
    stop = asyncio.Event()
    asyncio.get_running_loop().add_signal_handler(signal.SIGTERM, stop.set)
    await mock.start()
    await stop.wait()
    await mock.stop()
    print(json.dumps({"peers": len(mock.sink.peers), "counters": dict(mock.counters)}))


def flood(mock_port: int, seconds: float) -> None:
    """One garbage byte from each of 1 000 source ports, every port once a second, paced
    (10 every 10 ms) so that the mock's socket buffer does not drop them."""
    sockets = []
    for _ in range(FLOOD_PORTS):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        sockets.append(s)
    target = ("127.0.0.1", mock_port)
    start = time.monotonic()
    sent = 0
    while time.monotonic() < start + seconds:
        for s in sockets[sent % FLOOD_PORTS : sent % FLOOD_PORTS + 10]:
            s.sendto(b"\x00", target)
        sent += 10
        time.sleep(max(0.0, start + sent / FLOOD_PORTS - time.monotonic()))


class _Counter(asyncio.DatagramProtocol):
    def __init__(self) -> None:
        self.rx = endpoint.mavlink.MAVLink(None)
        self.counts: dict[str, int] = {}
        self.attitude_at: list[float] = []

    def datagram_received(self, data: bytes, addr: object) -> None:
        for msg in endpoint.parse_datagram(self.rx, data)[0]:
            kind = msg.get_type()
            self.counts[kind] = self.counts.get(kind, 0) + 1
            if kind == "ATTITUDE":
                self.attitude_at.append(time.monotonic())

    def reset(self) -> None:
        self.counts, self.attitude_at = {}, []


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _rates(counter: _Counter, seconds: float, who: str) -> dict[str, float]:
    gaps = np.diff(counter.attitude_at) if len(counter.attitude_at) > 1 else np.array([0.0])
    return {
        f"{who}_attitude_hz": round(counter.counts.get("ATTITUDE", 0) / seconds, 1),
        f"{who}_highres_imu_hz": round(counter.counts.get("HIGHRES_IMU", 0) / seconds, 1),
        f"{who}_attitude_max_gap_s": round(float(gaps.max()), 3),
    }


async def telemetry(seconds: float, endpoint_file: str | None) -> dict[str, Any]:
    loop = asyncio.get_running_loop()
    mock_port, remote_port = _free_port(), _free_port()
    gcs, app = _Counter(), _Counter()
    gcs_transport, _ = await loop.create_datagram_endpoint(lambda: gcs, local_addr=("127.0.0.1", 0))
    app_transport, _ = await loop.create_datagram_endpoint(
        lambda: app, local_addr=("127.0.0.1", remote_port)
    )
    me = [sys.executable, str(Path(__file__).resolve())]
    extra = ["--endpoint-file", endpoint_file] if endpoint_file else []
    server = subprocess.Popen(
        [*me, "--serve", str(mock_port), str(remote_port), *extra],
        cwd=ROOT,
        stdout=subprocess.PIPE,
    )
    tx = endpoint.mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    heartbeat = bytes(tx.heartbeat_encode(6, 8, 0, 0, 0).pack(tx))
    stop = asyncio.Event()

    async def beat() -> None:  # a ground station's 1 Hz HEARTBEAT: it joins as a peer
        while not stop.is_set():
            gcs_transport.sendto(heartbeat, ("127.0.0.1", mock_port))
            await asyncio.sleep(1.0)

    beating = asyncio.create_task(beat())
    flooder: subprocess.Popen[bytes] | None = None
    try:
        deadline = time.monotonic() + 30.0
        while gcs.counts.get("ATTITUDE", 0) < 50:  # started, and the station is a peer
            if time.monotonic() > deadline or server.poll() is not None:
                raise RuntimeError("the mock did not start streaming")
            await asyncio.sleep(0.2)
        await asyncio.sleep(1.0)
        out: dict[str, Any] = {}
        for label in ("quiet", "flood"):
            if label == "flood":
                flooder = subprocess.Popen(
                    [*me, "--flood", str(mock_port), str(seconds + 2.0)], cwd=ROOT
                )
                await asyncio.sleep(1.5)  # the first 1 000 datagrams are in
            gcs.reset()
            app.reset()
            await asyncio.sleep(seconds)
            out[label] = {**_rates(gcs, seconds, "gcs"), **_rates(app, seconds, "app")}
        server.terminate()
        mock_side = json.loads(server.communicate(timeout=10)[0].decode().splitlines()[-1])
        c = mock_side["counters"]
        out["mock"] = {
            "peers_at_the_end": mock_side["peers"],
            "datagrams_received": c.get("rx_datagrams", 0),
            "garbage_datagrams": c.get("rejected_datagram", c.get("bad_data", 0)),
        }
        return out
    finally:
        stop.set()
        beating.cancel()
        for proc in (flooder, server):
            if proc is not None and proc.poll() is None:
                proc.terminate()
                proc.wait(timeout=10)
        gcs_transport.close()
        app_transport.close()


def main() -> None:
    p = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    p.add_argument("--seconds", type=float, default=5.0)
    p.add_argument("--endpoint-file", default=None)
    p.add_argument("--serve", nargs=2, type=int, help=argparse.SUPPRESS)
    p.add_argument("--flood", nargs=2, type=float, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.serve:
        asyncio.run(serve(*args.serve, args.endpoint_file))
        return
    if args.flood:
        flood(int(args.flood[0]), args.flood[1])
        return
    before = probe()
    costs = parse_costs(before["scale_to_reference"])
    rates = asyncio.run(telemetry(args.seconds, args.endpoint_file))
    report = {
        "endpoint": args.endpoint_file or "mock_px4/endpoint.py",
        "cpu_count": os.cpu_count(),
        "goal": {"attitude_hz": 50.0, "highres_imu_hz": 200.0},
        "parse": costs,
        "telemetry": rates,
        "probe_before": before,
        "probe_after": probe(),
    }
    print(as_json(report))


if __name__ == "__main__":
    main()
