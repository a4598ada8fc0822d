"""Fly a rehearsal: one ``mock-px4`` (with its mocap emulator) and one ``flightapp`` per
drone, each its own OS process on loopback, then collect the logs and write the report.

Ports are all free ones picked at start (MAVLink UDP per drone, a Zenoh TCP listener per
process); multicast scouting is off, every process connects explicitly. The rehearsal
sends START once every drone reports WAITING at its start point, injects the file's faults
at their mission times, and waits for every app to land and exit.
"""

from __future__ import annotations

import asyncio
import logging
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from comms import keys, payloads
from comms.payloads import Command, CommandCode, NeighbourState, Status
from comms.session import loopback, open_session
from flightapp.app.command import send
from flightapp.rehearse.config import FaultSpec, Rehearsal

log = logging.getLogger(__name__)
FAILURE = {"mocap_blackout": (6, 1), "link_outage": (105, 1)}  # FAILURE_UNIT, FAILURE_TYPE OFF


def free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class DronePorts:
    mock_udp: int = field(default_factory=lambda: free_port(socket.SOCK_DGRAM))
    app_udp: int = field(default_factory=lambda: free_port(socket.SOCK_DGRAM))
    app_zenoh: int = field(default_factory=lambda: free_port(socket.SOCK_STREAM))
    mock_zenoh: int = field(default_factory=lambda: free_port(socket.SOCK_STREAM))


class Swarm:
    """The processes of one rehearsal, their output in ``logdir/<name>.log``."""

    def __init__(self, logdir: Path) -> None:
        self.logdir = logdir
        self.procs: dict[str, subprocess.Popen[bytes]] = {}

    def start(self, name: str, argv: list[str]) -> None:
        out = open(self.logdir / f"{name}.log", "wb")  # noqa: SIM115 (owned by the process)
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        self.procs[name] = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT, env=env)
        out.close()

    def stop_all(self, timeout_s: float = 10.0) -> None:
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + timeout_s
        for proc in self.procs.values():
            try:
                proc.wait(timeout=max(deadline - time.monotonic(), 0.1))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def _bin(name: str) -> str:
    return str(Path(sys.executable).with_name(name))


def mock_argv(r: Rehearsal, drone: int, p: DronePorts, swarm: str, logdir: Path) -> list[str]:
    start = r.formation.place(drone, 0.0)
    m = r.spec.mocap
    return [
        _bin("mock-px4"), "--id", str(drone), "--scenario", str(r.scenario_path),
        "--attitude-law", r.spec.attitude_law, "--seed", str(r.spec.seed + drone),
        f"--start={start[0]:.4f},{start[1]:.4f},0",
        "--local-port", str(p.mock_udp), "--remote-port", str(p.app_udp),
        "--mocap-zenoh", "--swarm", swarm, "--zenoh-listen", str(p.mock_zenoh),
        "--zenoh-connect", str(p.app_zenoh), "--mocap-hz", str(m.rate_hz),
        "--mocap-noise-mm", str(m.noise_mm), "--mocap-latency-ms", str(m.latency_ms),
        "--mocap-jitter-ms", str(m.jitter_ms), "--mocap-dropout", str(m.dropout),
        "--truth-log", str(logdir / f"truth{drone}.mcap"),
    ]  # fmt: skip


def app_argv(
    r: Rehearsal, drone: int, ports: dict[int, DronePorts], swarm: str, logdir: Path
) -> list[str]:
    mine = ports[drone]
    others = [str(q.app_zenoh) for d, q in ports.items() if d < drone]
    argv = [
        _bin("flightapp"), "--id", str(drone), "--graph", str(r.graph_path),
        "--scenario", str(r.scenario_path), "--geofence", str(r.geofence_path),
        "--px4", f"udpin://127.0.0.1:{mine.app_udp}", "--swarm", swarm,
        "--zenoh-listen", str(mine.app_zenoh), "--zenoh-connect", ",".join(others),
        "--log-dir", str(logdir), "--duration", str(r.spec.duration_s),
        "--start-timeout", str(r.spec.start_timeout_s),
    ]  # fmt: skip
    if os.environ.get("FLIGHTAPP_PROFILE"):  # developer aid: cProfile every app
        argv += ["--profile", str(logdir / f"app{drone}.prof")]
    return argv if r.spec.policy else [*argv, "--no-policy"]


class Watcher:
    """The rehearsal's own swarm view: every drone's latest status."""

    def __init__(self, session: Any, swarm: str, drones: tuple[int, ...]) -> None:
        self.status: dict[int, Status] = {}
        self._subs = [
            session.declare_subscriber(keys.state_key(swarm, d), self._on_state) for d in drones
        ]

    def _on_state(self, sample: Any) -> None:
        try:
            header, body = payloads.decode(sample.payload.to_bytes())
        except payloads.PayloadError:
            return
        if isinstance(body, NeighbourState):
            self.status[header.sender] = body.status

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()


@contextmanager
def _session(ports: dict[int, DronePorts]) -> Iterator[Any]:
    own = free_port(socket.SOCK_STREAM)
    session = open_session(loopback(own, [p.app_zenoh for p in ports.values()]))
    try:
        yield session
    finally:
        session.close()  # type: ignore[no-untyped-call]


def inject(fault: FaultSpec, ports: DronePorts, swarm_procs: Swarm) -> None:
    if fault.kind == "kill_app":
        proc = swarm_procs.procs.get(f"app{fault.drone}")
        if proc is not None and proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
        return
    from pymavlink import mavutil  # the rehearsal acts as a ground station here

    link = mavutil.mavlink_connection(f"udpout:127.0.0.1:{ports.mock_udp}", source_system=250)
    unit, kind = FAILURE[fault.kind]
    link.mav.param_set_send(fault.drone, 1, b"SYS_FAILURE_EN", 1.0, 6)
    time.sleep(0.05)
    link.mav.command_long_send(
        fault.drone, 1, 420, 0, unit, kind, 0, fault.duration_s, float("nan"), 0, 0
    )
    link.close()


async def fly(r: Rehearsal, logdir: Path) -> dict[str, Any]:
    """Run the rehearsal; exit codes of the apps and what the rehearsal saw."""
    logdir.mkdir(parents=True, exist_ok=True)
    swarm_name = r.spec.swarm
    drones = r.formation.drone_ids
    ports = {d: DronePorts() for d in drones}
    procs = Swarm(logdir)
    seen: dict[str, Any] = {"start_sent": False, "faults": []}
    started = time.monotonic()
    try:
        for d in drones:
            procs.start(f"app{d}", app_argv(r, d, ports, swarm_name, logdir))
        for d in drones:
            procs.start(f"mock{d}", mock_argv(r, d, ports[d], swarm_name, logdir))
        with _session(ports) as session:
            watcher = Watcher(session, swarm_name, drones)
            try:
                t0 = await _start_when_ready(r, session, watcher, procs, seen)
                if t0 is not None:
                    await _run_faults(r, t0, ports, procs, seen)
                    await _wait_apps(r, procs, started)
            finally:
                watcher.close()
    finally:
        procs.stop_all()
    seen["exit_codes"] = {
        name: proc.returncode for name, proc in procs.procs.items() if name.startswith("app")
    }
    seen["wall_s"] = time.monotonic() - started
    return seen


async def _start_when_ready(
    r: Rehearsal, session: Any, watcher: Watcher, procs: Swarm, seen: dict[str, Any]
) -> float | None:
    deadline = time.monotonic() + r.spec.start_timeout_s
    drones = r.formation.drone_ids
    while time.monotonic() < deadline:
        if all(watcher.status.get(d) is Status.WAITING for d in drones):
            t0 = time.time() + 2.0
            send(session, r.spec.swarm, Command(CommandCode.START, 0, t0), 5, 0.05)
            seen["start_sent"] = True
            log.info("all %d drones at their start points: START at %.3f", len(drones), t0)
            return t0
        if any(p.poll() is not None for n, p in procs.procs.items() if n.startswith("app")):
            log.error("a flight app exited before START")
            return None
        await asyncio.sleep(0.1)
    log.error("not every drone reached its start point within %.0f s", r.spec.start_timeout_s)
    return None


async def _run_faults(
    r: Rehearsal, t0: float, ports: dict[int, DronePorts], procs: Swarm, seen: dict[str, Any]
) -> None:
    for fault in sorted(r.spec.faults, key=lambda f: f.at_s):
        await asyncio.sleep(max(t0 + fault.at_s - time.time(), 0.0))
        inject(fault, ports[fault.drone], procs)
        seen["faults"].append({"kind": fault.kind, "drone": fault.drone, "t": time.time()})
        log.info("fault %s on drone %d at t = %.1f s", fault.kind, fault.drone, fault.at_s)


async def _wait_apps(r: Rehearsal, procs: Swarm, started: float) -> None:
    apps = [p for n, p in procs.procs.items() if n.startswith("app")]
    while any(p.poll() is None for p in apps):
        if time.monotonic() - started > r.spec.total_timeout_s:
            log.error("rehearsal exceeded %.0f s; stopping", r.spec.total_timeout_s)
            return
        await asyncio.sleep(0.2)
