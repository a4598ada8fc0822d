"""Fly a rehearsal: one ``mock-px4`` for the whole swarm (every vehicle in one world, each
with its own MAVLink endpoint and mocap stream) and one ``flightapp`` per drone, each its
own OS process on loopback, then collect the logs and write the report.

Ports are all free ones picked at start (MAVLink UDP per drone, a Zenoh TCP listener per
process); multicast scouting is off, every process connects explicitly. The rehearsal
sends START once every drone reports WAITING at its start point, injects the file's faults
at their mission times, and waits for every app to land and exit.

Two clocks (``time:`` in the file):

* **lockstep** (default): this process is the swarm clock (:mod:`comms.lockstep`). The
  world (one member per vehicle) and every app run on its simulated time, and the next
  10 ms step is granted only when all have finished the last, so the result does not
  depend on the machine's speed or load. START, faults and timeouts happen between
  steps, at exact simulated times.
* **realtime**: everyone on the wall clock, as in flight (and as hardware in the loop
  needs). A machine without spare CPU shows here; the rehearsal then says so in one line.
"""

from __future__ import annotations

import asyncio
import logging
import math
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
from comms.lockstep import ClockServer, Member, SwarmClock
from comms.payloads import Command, CommandCode, NeighbourState, Role, Status
from comms.ports import free_block, free_port, sitl_udp_ports
from comms.session import loopback, open_session
from flightapp.app.command import send
from flightapp.config.paths import DEFAULT_POLICIES
from flightapp.rehearse.config import FaultSpec, Rehearsal
from flightapp.rehearse.progress import Progress, diagnose

log = logging.getLogger(__name__)
FAILURE = {"mocap_blackout": (6, 1), "link_outage": (105, 1)}  # FAILURE_UNIT, FAILURE_TYPE OFF
# START sets mission t = 0 this far ahead: every app hears it in time, and the drones, which
# count as at their start point within 0.3 m, settle there first (a shorter lead gave
# start transients of 0.3-0.5 m in lockstep rehearsals).
START_LEAD_S = 2.0
JOIN_TIMEOUT_S = 120.0  # wall seconds for every process to start and join the clock
PX4_SITL_HIL_PORT = 4560  # PX4 SITL instance i connects to its simulator on 4560 + i
PX4_SITL_HIL_HZ = 250  # the HIL_SENSOR rate PX4's simulators give it
# The mock firmware's FNTSMC attitude loop runs once per HIL_SENSOR and was tuned at the
# in-process mock's 500 Hz: at 250 Hz it chatters (p1's formation, the app's own controller,
# bench/bench_inner_rate.py: 2.9 cm RMS at 500 Hz, 58 cm at 250 Hz).
MOCK_FIRMWARE_HIL_HZ = 500
HIL_WAIT_MAX_S = 60.0  # mock-px4's bound on --hil-wait


@dataclass
class DronePorts:
    mock_udp: int = field(default_factory=lambda: free_port(socket.SOCK_DGRAM))
    app_udp: int = field(default_factory=lambda: free_port(socket.SOCK_DGRAM))
    app_zenoh: int = field(default_factory=lambda: free_port(socket.SOCK_STREAM))
    firmware_zenoh: int = field(default_factory=lambda: free_port(socket.SOCK_STREAM))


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

    def exited(self) -> list[str]:
        """``name (exit code): last line of its log`` for each process that has ended."""
        lines = []
        for name, proc in self.procs.items():
            if proc.poll() is not None:
                log_lines = (self.logdir / f"{name}.log").read_text(errors="replace").splitlines()
                last = log_lines[-1].strip() if log_lines else "no output"
                lines.append(f"{name} (exit {proc.returncode}): {last}")
        return lines

    def apps(self) -> dict[str, subprocess.Popen[bytes]]:
        return {n: p for n, p in self.procs.items() if n.startswith("app")}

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


def world_argv(
    r: Rehearsal,
    ports: dict[int, DronePorts],
    world_zenoh: int,
    swarm: str,
    logdir: Path,
    clock_port: int | None,
    drones: list[int] | None = None,
) -> list[str]:
    """One ``mock-px4`` for ``drones`` (default: all), the drones whose autopilot is the
    mock: every vehicle in one world, each with its own MAVLink ports, start point, draws
    and mocap stream, reaching every app over Zenoh."""
    drones = list(ports) if drones is None else drones
    argv = [
        *_world_common(r, drones, ports, world_zenoh, swarm, logdir, clock_port),
        "--attitude-law", r.spec.attitude_law,
        "--local-port", ",".join(str(ports[d].mock_udp) for d in drones),
        "--remote-port", ",".join(str(ports[d].app_udp) for d in drones),
    ]  # fmt: skip
    if clock_port is not None:
        argv.append("--sim-time")
    if os.environ.get("FLIGHTAPP_PROFILE"):  # developer aid: cProfile the world
        argv += ["--profile", str(logdir / "world.prof")]
    return argv


def _world_common(
    r: Rehearsal,
    drones: list[int],
    ports: dict[int, DronePorts],
    world_zenoh: int,
    swarm: str,
    logdir: Path,
    clock_port: int | None,
) -> list[str]:
    """What every world of a rehearsal is given: its vehicles ``drones``, the scenario, their
    draws and start points, the mocap streams (its Zenoh connects to every app of ``ports``
    and the clock), the truth logs."""
    m = r.spec.mocap
    connect = [p.app_zenoh for p in ports.values()] + ([clock_port] if clock_port else [])
    argv = [
        _bin("mock-px4"), "--ids", ",".join(map(str, drones)), "--scenario", str(r.scenario_path),
        "--seed", ",".join(str(r.spec.seed + d) for d in drones),
        "--mocap-zenoh", "--swarm", swarm, "--zenoh-listen", str(world_zenoh),
        "--zenoh-connect", ",".join(map(str, connect)), "--mocap-hz", str(m.rate_hz),
        "--mocap-noise-mm", str(m.noise_mm), "--mocap-latency-ms", str(m.latency_ms),
        "--mocap-jitter-ms", str(m.jitter_ms), "--mocap-dropout", str(m.dropout),
        "--truth-log", str(logdir / "truth{id}.mcap"),
    ]  # fmt: skip
    for d in drones:
        start = r.formation.place(d, 0.0)
        argv.append(f"--start={start[0]:.4f},{start[1]:.4f},0")
    return argv


def hil_world_argv(
    r: Rehearsal,
    drones: list[int],
    ports: dict[int, DronePorts],
    hil_port: int,
    swarm: str,
    logdir: Path,
    clock_port: int | None,
) -> list[str]:
    """The world as PX4's simulator for the ``px4-sitl`` drones: vehicle d on TCP
    ``hil_port + d − 1``. On the swarm clock its time is the clock's, through the mock
    firmwares (``--sim-time``), and it waits for an answer as long as the clock waits for a
    member; in real time it paces PX4's lockstep to the wall clock."""
    world_zenoh = free_port(socket.SOCK_STREAM)
    argv = [
        *_world_common(r, drones, ports, world_zenoh, swarm, logdir, clock_port),
        "--hil-sitl", "--hil-port", str(hil_port), "--hil-hz", str(hil_hz(r, drones)),
    ]  # fmt: skip
    if clock_port is not None:
        wait_s = min(r.spec.member_timeout_s + 5.0, HIL_WAIT_MAX_S)
        argv += ["--sim-time", "--hil-speed", "0", "--hil-wait", f"{wait_s:g}",
                 "--hil-connect-timeout", f"{JOIN_TIMEOUT_S:g}"]  # fmt: skip
    else:  # PX4 SITL is started by hand: half the time the drones have to reach their start
        argv += ["--hil-connect-timeout", f"{r.spec.start_timeout_s / 2:g}"]
    return argv


def hil_hz(r: Rehearsal, drones: list[int]) -> int:
    """The wire world's HIL_SENSOR rate: PX4's 250 Hz if PX4 SITL flies any of its drones,
    else the mock firmware's :data:`MOCK_FIRMWARE_HIL_HZ`."""
    if any(r.spec.autopilot_of(d).firmware == "px4" for d in drones):
        return PX4_SITL_HIL_HZ
    return MOCK_FIRMWARE_HIL_HZ


def firmware_argv(
    r: Rehearsal,
    drone: int,
    ports: dict[int, DronePorts],
    hil_port: int,
    swarm: str,
    clock_port: int | None,
    rate_hz: int = MOCK_FIRMWARE_HIL_HZ,
) -> list[str]:
    """The mock firmware of one ``px4-sitl`` drone, as PX4 SITL instance ``drone − 1``: it
    connects to the world's TCP port (HIL_SENSOR at ``rate_hz``, the world's) and serves the
    app on its own MAVLink UDP port; on the swarm clock it is the drone's world member."""
    mine = ports[drone]
    argv = [
        _bin("mock-px4"), "--id", str(drone), "--sim", f"tcp://127.0.0.1:{hil_port}",
        "--scenario", str(r.scenario_path), "--attitude-law", r.spec.attitude_law,
        "--seed", str(r.spec.seed + drone), "--local-port", str(mine.mock_udp),
        "--remote-port", str(mine.app_udp), "--sim-connect-timeout", f"{JOIN_TIMEOUT_S:g}",
        "--hil-hz", str(rate_hz),
    ]  # fmt: skip
    if clock_port is not None:
        connect = [p.app_zenoh for p in ports.values()] + [clock_port]
        argv += ["--sim-time", "--swarm", swarm, "--zenoh-listen", str(mine.firmware_zenoh),
                 "--zenoh-connect", ",".join(map(str, connect))]  # fmt: skip
    return argv


def hitl_world_argv(
    r: Rehearsal, drone: int, device: str, ports: dict[int, DronePorts], swarm: str, logdir: Path
) -> list[str]:
    """The world for one board in HITL on ``device``, its MAVLink relayed to the app."""
    world_zenoh = free_port(socket.SOCK_STREAM)
    return [
        *_world_common(r, [drone], ports, world_zenoh, swarm, logdir, None),
        "--hil-serial", device, "--hil-route-sdk", f"127.0.0.1:{ports[drone].app_udp}",
        "--hil-connect-timeout", f"{r.spec.start_timeout_s / 2:g}",
    ]  # fmt: skip


def world_processes(
    r: Rehearsal, ports: dict[int, DronePorts], swarm: str, logdir: Path, clock_port: int | None
) -> dict[str, list[str]]:
    """Every process of the rehearsal's world, by name, in the order to start them: the
    mock world of the ``mock`` drones (``world``), the world of the ``px4-sitl`` drones
    (``hil-world``) with a mock firmware per drone that has one (``firmware<d>``), and a
    world per ``hitl`` board (``hitl<d>``)."""
    kinds = {d: r.spec.autopilot_of(d) for d in ports}
    procs: dict[str, list[str]] = {}
    mock = [d for d in ports if kinds[d].kind == "mock"]
    if mock:
        world_zenoh = free_port(socket.SOCK_STREAM)
        procs["world"] = world_argv(r, ports, world_zenoh, swarm, logdir, clock_port, mock)
    sitl = [d for d in ports if kinds[d].kind == "px4-sitl"]
    if sitl:
        own_firmware = any(kinds[d].firmware == "px4" for d in sitl)
        hil_port = PX4_SITL_HIL_PORT if own_firmware else free_block(max(sitl))
        procs["hil-world"] = hil_world_argv(r, sitl, ports, hil_port, swarm, logdir, clock_port)
        for d in sitl:
            if kinds[d].firmware == "mock":
                procs[f"firmware{d}"] = firmware_argv(
                    r, d, ports, hil_port, swarm, clock_port, hil_hz(r, sitl)
                )
    for d in ports:
        serial = kinds[d].serial
        if kinds[d].kind == "hitl" and serial is not None:
            procs[f"hitl{d}"] = hitl_world_argv(r, d, serial, ports, swarm, logdir)
    return procs


def px4_url(r: Rehearsal, drone: int, ports: dict[int, DronePorts]) -> str:
    """Where drone ``drone``'s app finds its autopilot: its own UDP port, or for PX4 SITL's
    own firmware the port PX4 instance ``drone − 1`` sends to (14540 + drone − 1)."""
    spec = r.spec.autopilot_of(drone)
    if spec.kind == "px4-sitl" and spec.firmware == "px4":
        return f"udpin://127.0.0.1:{sitl_udp_ports(drone)[1]}"
    return f"udpin://127.0.0.1:{ports[drone].app_udp}"


CONNECT_TRY_S = 5.0  # the app's wait for a PX4 heartbeat per try, started by hand or a board


def app_argv(
    r: Rehearsal,
    drone: int,
    ports: dict[int, DronePorts],
    swarm: str,
    logdir: Path,
    clock_port: int | None,
) -> list[str]:
    mine = ports[drone]
    others = [str(q.app_zenoh) for d, q in ports.items() if d < drone]
    if clock_port is not None:
        others.append(str(clock_port))
    argv = [
        _bin("flightapp"), "--id", str(drone), "--graph", str(r.graph_path),
        "--scenario", str(r.scenario_path), "--geofence", str(r.geofence_path),
        "--px4", px4_url(r, drone, ports), "--swarm", swarm,
        "--zenoh-listen", str(mine.app_zenoh), "--zenoh-connect", ",".join(others),
        "--log-dir", str(logdir), "--duration", str(r.spec.duration_s),
        "--start-timeout", str(r.spec.start_timeout_s), "--imu-hz", str(r.spec.imu_hz),
    ]  # fmt: skip
    if clock_port is not None:
        argv.append("--sim-time")
    autopilot = r.spec.autopilot_of(drone)
    if autopilot.kind == "hitl" or autopilot.firmware == "px4":
        # PX4 started by hand, or a board: its world waits half of start_timeout_s for it to
        # connect, so the app waits for its heartbeat the whole of it (not 3 x 5 s), and a
        # PX4 that never comes is the world's one line, not the app's.
        tries = math.ceil(r.spec.start_timeout_s / CONNECT_TRY_S)
        argv += ["--connect-timeout", f"{CONNECT_TRY_S:g}", "--connect-attempts", str(tries)]
    if os.environ.get("FLIGHTAPP_PROFILE"):  # developer aid: cProfile every app
        argv += ["--profile", str(logdir / f"app{drone}.prof")]
    if r.spec.policy:
        return [*argv, "--policies", str(r.policies_path or DEFAULT_POLICIES)]
    if r.gains_path is not None:
        return [*argv, "--gains", str(r.gains_path)]
    return [*argv, "--scenario-gains" if r.spec.gains == "scenario" else "--no-policy"]


class Watcher:
    """The rehearsal's own swarm view (real time): every drone's latest status."""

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
def _session(own: int, ports: dict[int, DronePorts]) -> Iterator[Any]:
    session = open_session(loopback(own, [p.app_zenoh for p in ports.values()]))
    try:
        yield session
    finally:
        session.close()  # type: ignore[no-untyped-call]


def inject(fault: FaultSpec, ports: DronePorts, swarm_procs: Swarm) -> bool:
    """Apply one fault; for a MAVLink one, True once the mock has acknowledged it."""
    if fault.kind in ("kill_app", "interrupt_app", "pause_app"):
        proc = swarm_procs.procs.get(f"app{fault.drone}")
        if proc is None or proc.poll() is not None:
            return False
        if fault.kind == "kill_app":
            proc.send_signal(signal.SIGKILL)
            proc.wait()
        elif fault.kind == "interrupt_app":
            proc.send_signal(signal.SIGINT)
        else:
            proc.send_signal(signal.SIGSTOP)
            loop = asyncio.get_running_loop()
            loop.call_later(fault.duration_s, _resume, proc)
        return True
    from pymavlink import mavutil  # the rehearsal acts as a ground station here

    link = mavutil.mavlink_connection(f"udpout:127.0.0.1:{ports.mock_udp}", source_system=250)
    try:
        unit, kind = FAILURE[fault.kind]
        link.mav.param_set_send(fault.drone, 1, b"SYS_FAILURE_EN", 1.0, 6)
        link.recv_match(type="PARAM_VALUE", blocking=True, timeout=2.0)
        link.mav.command_long_send(
            fault.drone, 1, 420, 0, unit, kind, 0, fault.duration_s, float("nan"), 0, 0
        )
        ack = link.recv_match(type="COMMAND_ACK", blocking=True, timeout=2.0)
        return ack is not None and ack.result == 0
    finally:
        link.close()


def _resume(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGCONT)


async def fly(r: Rehearsal, logdir: Path, show_progress: bool = True) -> dict[str, Any]:
    """Run the rehearsal; exit codes of the apps and what the rehearsal saw."""
    logdir.mkdir(parents=True, exist_ok=True)
    swarm_name = r.spec.swarm
    drones = r.formation.drone_ids
    ports = {d: DronePorts() for d in drones}
    lockstep = r.spec.time == "lockstep"
    own = free_port(socket.SOCK_STREAM)
    procs = Swarm(logdir)
    seen: dict[str, Any] = {"time": r.spec.time, "start_sent": False, "faults": []}
    started = time.monotonic()
    progress = Progress(r.spec.duration_s, enabled=show_progress)
    try:
        with _session(own, ports) as session:
            if lockstep:
                await _fly_lockstep(r, session, own, ports, procs, logdir, seen, progress)
            else:
                for d in drones:
                    procs.start(f"app{d}", app_argv(r, d, ports, swarm_name, logdir, None))
                for name, argv in world_processes(r, ports, swarm_name, logdir, None).items():
                    procs.start(name, argv)
                await _fly_realtime(r, session, ports, procs, seen, started, progress)
    finally:
        progress.close()
        procs.stop_all()
    seen["exit_codes"] = {name: proc.returncode for name, proc in procs.apps().items()}
    seen["wall_s"] = time.monotonic() - started
    if not lockstep:
        seen["diagnosis"] = diagnose(logdir, drones, r.spec.duration_s)
    return seen


# --- real time --------------------------------------------------------------------------


async def _fly_realtime(
    r: Rehearsal,
    session: Any,
    ports: dict[int, DronePorts],
    procs: Swarm,
    seen: dict[str, Any],
    started: float,
    progress: Progress,
) -> None:
    watcher = Watcher(session, r.spec.swarm, r.formation.drone_ids)
    try:
        t0 = await _start_when_ready(r, session, watcher, procs, seen, progress)
        if t0 is not None:
            await _run_faults(r, t0, ports, procs, seen)
            await _wait_apps(r, procs, started, progress, t0)
    finally:
        watcher.close()


async def _start_when_ready(
    r: Rehearsal,
    session: Any,
    watcher: Watcher,
    procs: Swarm,
    seen: dict[str, Any],
    progress: Progress,
) -> float | None:
    deadline = time.monotonic() + r.spec.start_timeout_s
    drones = r.formation.drone_ids
    while time.monotonic() < deadline:
        if all(watcher.status.get(d) is Status.WAITING for d in drones):
            t0 = time.time() + START_LEAD_S
            send(session, r.spec.swarm, Command(CommandCode.START, 0, t0), 5, 0.05)
            seen["start_sent"] = True
            log.info("all %d drones at their start points: START at %.3f", len(drones), t0)
            return t0
        if any(p.poll() is not None for p in procs.procs.values()):  # an app or a world
            log.error("%s: exited before START", "; ".join(procs.exited()))
            return None
        progress.show("setup", None, None)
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


async def _wait_apps(
    r: Rehearsal, procs: Swarm, started: float, progress: Progress, t0: float
) -> None:
    apps = list(procs.apps().values())
    while any(p.poll() is None for p in apps):
        if time.monotonic() - started > r.spec.total_timeout_s:
            log.error("rehearsal exceeded %.0f s; stopping", r.spec.total_timeout_s)
            return
        progress.show("formation", time.time() - t0, None)
        await asyncio.sleep(0.2)


# --- lockstep ---------------------------------------------------------------------------


async def _fly_lockstep(
    r: Rehearsal,
    session: Any,
    own_port: int,
    ports: dict[int, DronePorts],
    procs: Swarm,
    logdir: Path,
    seen: dict[str, Any],
    progress: Progress,
) -> None:
    drones = r.formation.drone_ids
    swarm = r.spec.swarm
    clock = SwarmClock(drones, member_timeout_s=r.spec.member_timeout_s)
    server = ClockServer(session, swarm, clock, r.spec.speed_factor)
    await server.start()
    try:
        for d in drones:
            procs.start(f"app{d}", app_argv(r, d, ports, swarm, logdir, own_port))
        for name, argv in world_processes(r, ports, swarm, logdir, own_port).items():
            procs.start(name, argv)
        why = await _join(server, procs, logdir)
        if why is not None:
            log.error("rehearse: %s", why)
            return
        await _steps(r, server, session, ports, procs, seen, progress)
        await _apps_exit(procs, 15.0)
    finally:
        seen["sim_s"] = clock.t_s
        walls = sorted(server.step_wall_s)
        seen["clock"] = {
            "steps": clock.index,
            "step_wall_ms": {
                q: 1e3 * walls[int(f * (len(walls) - 1))] for q, f in (("p50", 0.5), ("p99", 0.99))
            }
            if walls
            else {},
            "gone": {m.name: why for m, why in clock.gone.items()},
            **dict(clock.counters),
            **dict(server.counters),
        }
        server.stop()


async def _join(server: ClockServer, procs: Swarm, logdir: Path) -> str | None:
    """Wait for every member to join the clock; why not, in one line, if one never will."""
    deadline = time.monotonic() + JOIN_TIMEOUT_S
    while missing := await server.wait_for_members(0.5):
        if exited := procs.exited():
            return f"{'; '.join(exited)}: exited before joining the swarm clock (see {logdir})"
        if time.monotonic() > deadline:
            names = ", ".join(m.name for m in missing)
            return (
                f"{names} did not join the swarm clock within {JOIN_TIMEOUT_S:.0f} s (see {logdir})"
            )
    return None


async def _steps(
    r: Rehearsal,
    server: ClockServer,
    session: Any,
    ports: dict[int, DronePorts],
    procs: Swarm,
    seen: dict[str, Any],
    progress: Progress,
) -> None:
    """Step the swarm until every app has exited; START and faults between steps."""
    clock = server.clock
    drones = r.formation.drone_ids
    apps = {d: Member(Role.APP, d) for d in drones}
    faults = sorted(r.spec.faults, key=lambda f: f.at_s)
    t0: float | None = None
    while any(m not in clock.gone for m in apps.values()):
        await server.run_step()
        now = clock.t_s
        for d, proc in procs.apps().items():  # an exited app is gone for the clock too
            if proc.poll() is not None:
                server.drop(apps[int(d[3:])], f"exited with {proc.returncode}")
        if t0 is None:
            if left := [d for d, m in apps.items() if m in clock.gone]:
                # START needs every drone at its start point: one that left never will be.
                names = "; ".join(f"drone {d}'s flight app {clock.gone[apps[d]]}" for d in left)
                log.error("%s before START: the mission cannot start (see %s)", names,
                          procs.logdir)  # fmt: skip
                return
            if all(clock.status(d) is Status.WAITING for d in drones):
                t0 = now + START_LEAD_S
                start = Command(CommandCode.START, 0, t0)
                send(session, r.spec.swarm, start, 1, 0.0, t_send_s=now)
                seen["start_sent"] = True
                log.info("all %d drones at their start points at t = %.2f s: START, mission "
                         "t = 0 at %.2f s", len(drones), now, t0)  # fmt: skip
            elif now > r.spec.start_timeout_s:
                log.error("not every drone reached its start point within %.0f s (simulated)",
                          r.spec.start_timeout_s)  # fmt: skip
                return
        while t0 is not None and faults and now >= t0 + faults[0].at_s - 1e-9:
            fault = faults.pop(0)
            acked = inject(fault, ports[fault.drone], procs)
            if fault.kind == "kill_app":
                server.drop(apps[fault.drone], "killed by the rehearsal")
            seen["faults"].append({"kind": fault.kind, "drone": fault.drone, "t": now,
                                   "acknowledged": acked})  # fmt: skip
            log.info("fault %s on drone %d at t = %.2f s", fault.kind, fault.drone, now)
        if now > r.spec.total_timeout_s:
            log.error("rehearsal exceeded %.0f s (simulated); stopping", r.spec.total_timeout_s)
            return
        mission = None if t0 is None else now - t0
        progress.show("setup" if mission is None else "formation", mission, now)


async def _apps_exit(procs: Swarm, timeout_s: float) -> None:
    """Give the apps that left the clock the time to close their logs and exit."""
    deadline = time.monotonic() + timeout_s
    while any(p.poll() is None for p in procs.apps().values()) and time.monotonic() < deadline:
        await asyncio.sleep(0.1)
