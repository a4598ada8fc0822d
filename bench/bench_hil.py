"""The world as PX4's simulator over TCP loopback (``mock-px4 --hil-sitl``): the lockstep
round trip and speed (not a test).

    .venv/bin/python bench/bench_hil.py [--sizes 1,4,8] [--seconds 10] [--firmware]

For each N: the world of ``mock-px4 --ids 1-N --hil-sitl`` (built by its own CLI code, 500
Hz physics, scenario p1's disturbances) in this process, and N minimal PX4 clients, each
its own process: a blocking TCP socket with TCP_NODELAY that answers every HIL_SENSOR at
once with HIL_ACTUATOR_CONTROLS (armed, every motor at the vehicle's hover command), as
PX4 SITL in lockstep does, minus PX4's own work. Measured over ``--seconds`` of simulated
time from the moment the world is in lockstep:

- ``round_trip_us``: from the world's write of a vehicle's HIL_SENSOR to its acceptance of
  that vehicle's answer (p50, p99): loopback TCP both ways, the client's decode and encode,
  the world's parse and checks;
- ``speed``: simulated seconds per wall second in lockstep;
- ``world_alone_speed``: the same world's steps (physics, sensing, HIL_SENSOR encoding)
  with nobody on the wire, the in-process ceiling.

With ``--firmware`` the clients are the mock firmware instead, one process
``mock-px4 --ids 1-N --sim tcp://...`` (its internal mocap at 50 Hz, its MAVLink endpoints
on free UDP ports): a ground station here arms each vehicle and takes it off to 1.5 m at
real time (``--hil-speed 1``), and from 10 s of simulated time, hovering, the world runs
at ``--hil-speed 0`` and is measured as above (``hover_m``: each vehicle's height at the
end). Compare ``speed`` with ``bench/bench_world.py`` (the same firmware in process).

Prints JSON with the machine's speed probe before and after; ``*_ref`` figures are divided
by ``scale_to_reference``.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))
import numpy as np  # noqa: E402
from speed import probe  # noqa: E402

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from comms.ports import free_port  # noqa: E402
from mock_px4 import cli  # noqa: E402
from mock_px4.hil_link import FrameReader  # noqa: E402
from mock_px4.hil_server import HilLink, HilWorld, serve_hil  # noqa: E402


def client(port: int, system_id: int, hover: float) -> None:
    """A minimal PX4 SITL: connect (retrying), HEARTBEAT, SET_MESSAGE_INTERVAL(115), then
    answer each HIL_SENSOR until the world closes the connection."""
    mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=1)
    for _ in range(30_000):
        try:
            sock = socket.create_connection(("127.0.0.1", port))
            break
        except OSError:
            time.sleep(0.001)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    sock.sendall(mav.heartbeat_encode(0, 12, 0, 0, 0).pack(mav))
    sock.sendall(mav.command_long_encode(1, 51, 511, 0, 115, 5000, 0, 0, 0, 0, 0).pack(mav))
    reader = FrameReader()
    controls = [hover] * 4 + [0.0] * 12
    while data := sock.recv(65536):
        out = b""
        for m in reader.feed(data):
            if m.get_msgId() == mavlink.MAVLINK_MSG_ID_HIL_SENSOR:
                out = mav.hil_actuator_controls_encode(m.time_usec, controls, 129, 1).pack(mav)
        if out:  # the latest sensor's answer (in lockstep there is one)
            sock.sendall(out)
    sock.close()


def _consecutive_ports(n: int) -> int:
    while True:
        base = free_port()
        if all(free_port() == base + k for k in range(1, n)):
            return base


def _instrument(world: HilWorld, links: list[HilLink], from_us: int = 0) -> dict[str, Any]:
    """Wrap each link's send and answer to time the round trip, and note when lockstep
    starts (``from_us``: not before that simulated time, from which the world runs at
    ``--hil-speed 0``)."""
    marks: dict[str, Any] = {"sent": {}, "rtt": [], "lockstep_at": None}

    for link in links:
        send, answered = link.send_step, link.on_answer

        def timed_send(t_usec: int, link: HilLink = link, send: Any = send) -> None:
            send(t_usec)
            marks["sent"][link.row] = time.perf_counter()

        def timed_answer(lk: HilLink, answered: Any = answered) -> None:
            if world.lockstep and marks["lockstep_at"] is None and world.time_usec >= from_us:
                world.speed = 0.0  # from now on as fast as the firmware answers
                marks["lockstep_at"] = (time.perf_counter(), world.steps)
            if marks["lockstep_at"] is not None and lk.row in marks["sent"]:
                marks["rtt"].append(time.perf_counter() - marks["sent"].pop(lk.row))
            answered(lk)

        link.send_step = timed_send  # type: ignore[method-assign]
        link.on_answer = timed_answer
    return marks


async def _ground_station(world: HilWorld, endpoints: list[int], gcs: list[int]) -> None:
    """Arm each mock firmware and take it off to 1.5 m (twice, for a lost datagram)."""
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    socks = []
    for port in gcs:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", port))
        sock.setblocking(False)
        socks.append(sock)
    try:
        for at_us in (1_500_000, 2_500_000):
            while world.time_usec < at_us:
                await asyncio.sleep(0.05)
            for sid, (sock, port) in enumerate(zip(socks, endpoints, strict=True), start=1):
                arm = mav.command_long_encode(sid, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
                up = mav.command_long_encode(sid, 1, 22, 0, *([float("nan")] * 6), 1.5)
                for msg in (arm, up):
                    sock.sendto(msg.pack(mav), ("127.0.0.1", port))
        await asyncio.Event().wait()  # the sockets stay bound (telemetry) until cancelled
    finally:
        for sock in socks:
            sock.close()


async def on_the_wire(n: int, seconds: float, firmware: bool = False) -> dict[str, Any]:
    port = _consecutive_ports(n)
    args = cli.build_parser().parse_args(
        [
            "--ids",
            f"1-{n}",
            "--hil-sitl",
            "--hil-port",
            str(port),
            "--hil-wait",
            "5",
            "--hil-speed",
            "1" if firmware else "0",  # the firmware takes off at real time, then speed 0
            *[f"--start={2.0 * (i % 4)},{2.0 * (i // 4)},0" for i in range(n)],
        ]
    )
    world, links = cli.build_hil(args)
    hover = world.physics.world.airframe.hover_command(world.physics.world.params)
    boot_s = 10.0 if firmware else 2.0  # simulated seconds before the measurement
    gcs_task = None
    if firmware:
        endpoints = [free_port(socket.SOCK_DGRAM) for _ in range(n)]
        gcs = [free_port(socket.SOCK_DGRAM) for _ in range(n)]
        cmd = [
            sys.executable, "-m", "mock_px4.cli", "--ids", f"1-{n}",
            "--sim", f"tcp://127.0.0.1:{port}", "--internal-mocap-hz", "50",
            "--local-port", ",".join(map(str, endpoints)),
            "--remote-port", ",".join(map(str, gcs)),
        ]  # fmt: skip
        quiet = not os.environ.get("BENCH_HIL_DEBUG")  # set: the firmware's lines on stderr
        clients = [subprocess.Popen(cmd, stderr=subprocess.DEVNULL if quiet else None)]
        gcs_task = asyncio.create_task(_ground_station(world, endpoints, gcs))
    else:
        clients = [
            subprocess.Popen(
                [sys.executable, __file__, "--client", str(port + k), str(k + 1), str(hover)]
            )
            for k in range(n)
        ]
    marks = _instrument(world, links, round(boot_s * 1e6) if firmware else 0)
    try:
        await serve_hil(world, boot_s + seconds, 60.0)
    finally:
        if gcs_task is not None:
            gcs_task.cancel()
        for c in clients:
            await asyncio.to_thread(c.wait, 30)
    end = time.perf_counter()
    t0, steps0 = marks["lockstep_at"]
    rtt = np.array(marks["rtt"]) * 1e6
    lockstep_s = (world.steps - steps0) * 0.004
    return {
        "vehicles": n,
        "round_trip_us": {
            "p50": round(float(np.percentile(rtt, 50)), 1),
            "p99": round(float(np.percentile(rtt, 99)), 1),
            "samples": len(rtt),
        },
        "speed": round(lockstep_s / (end - t0), 2),
        "simulated_s": round(lockstep_s, 3),
        "silent": sum(link.counters["silent"] for link in links),
        **({"hover_m": [round(float(z), 3) for z in world.physics.world.x[:, 2]]}
           if firmware else {}),
    }  # fmt: skip


def world_alone(n: int, seconds: float) -> float:
    """Simulated s per wall s of the world's steps with every link on a sink transport."""

    class Sink(asyncio.Transport):
        def write(self, data: bytes | bytearray | memoryview) -> None:
            pass

        def get_write_buffer_size(self) -> int:
            return 0

    args = cli.build_parser().parse_args(["--ids", f"1-{n}", "--hil-sitl"])
    world, links = cli.build_hil(args)
    for link in links:
        link.connection_made(Sink())
    steps = round(seconds / 0.004)
    t = time.perf_counter()
    for _ in range(steps):
        world.step()
    return round(seconds / (time.perf_counter() - t), 2)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", default="1,4,8")
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--firmware", action="store_true", help="the mock firmware as the clients")
    p.add_argument("--client", nargs=3, help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.client:
        client(int(a.client[0]), int(a.client[1]), float(a.client[2]))
        return
    before = probe()
    results = []
    for n in (int(s) for s in a.sizes.split(",")):
        r = asyncio.run(on_the_wire(n, a.seconds, a.firmware))
        r["world_alone_speed"] = world_alone(n, min(a.seconds, 4.0))
        results.append(r)
    after = probe()
    scale = (before["scale_to_reference"] + after["scale_to_reference"]) / 2
    for r in results:
        r["round_trip_us_ref"] = {
            k: round(r["round_trip_us"][k] / scale, 1) for k in ("p50", "p99")
        }
        r["speed_ref"] = round(r["speed"] * scale, 2)
        r["world_alone_speed_ref"] = round(r["world_alone_speed"] * scale, 2)
    print(json.dumps({"probe_before": before, "probe_after": after, "results": results}, indent=2))


if __name__ == "__main__":
    main()
