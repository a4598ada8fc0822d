"""``mock-px4 --id N``: one PX4-like vehicle on loopback, in wall-clock real time.

    mock-px4 --id 2                                  # sends 14582 -> 14542 (PX4 SITL)
    mock-px4 --id 2 --scenario deploy/scenarios/p1.yaml --seed 3 --attitude-law pid
    mock-px4 --id 2 --mocap-zenoh --zenoh-listen 7502   # + mocap poses on Zenoh at 200 Hz
    mock-px4 --id 2 --sim-time --zenoh-listen 7502 --zenoh-connect 7400   # on the swarm clock

The scenario supplies the attitude-loop gains and the seeded disturbance; the vehicle file
(default: the scenario's) the airframe. Several run side by side on distinct ids or ports.
Bad input prints one line and exits with status 2.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import math
import signal
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from comms.lockstep import Member, StepMember
from comms.payloads import Role, Step, StepDone
from comms.session import LOOPBACK_CONFIG, ZenohConfigError, loopback, open_session
from flightapp.config import ConfigError, load_scenario, load_vehicle
from flightapp.flightlog import FlightLog
from flightapp.model.disturbances import Fan, FanField, SuspendedMass
from flightapp.sim.disturbance import Disturbance, MassSchedule
from mock_px4.endpoint import MockPx4, sitl_ports
from mock_px4.mocap_out import MocapPublisher
from mock_px4.sensors import MocapEmulator, MocapModel
from mock_px4.vehicle import MockVehicle, MockVehicleConfig, attitude_law

ROOT = Path(__file__).resolve().parents[1]
log = logging.getLogger("mock_px4")


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        raise ValueError(message)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="mock-px4", description=__doc__.splitlines()[0])
    p.add_argument("--id", type=int, required=True, help="MAVLink system id (1..250)")
    p.add_argument("--scenario", type=Path, default=ROOT / "deploy/scenarios/p1.yaml")
    p.add_argument("--vehicle", type=Path, help="vehicle file (default: the scenario's)")
    p.add_argument("--attitude-law", choices=("fntsmc", "pid"), default="fntsmc")
    p.add_argument("--physics-hz", type=int, default=500)
    p.add_argument("--attitude-hz", type=int, default=250)
    p.add_argument("--local-port", type=int, help="UDP port to send from (default 14580+id)")
    p.add_argument("--remote-port", type=int, help="UDP port to send to (default 14540+id)")
    p.add_argument("--start", default="0,0,0", help="start position x,y,z in m (ENU, from home)")
    p.add_argument("--seed", type=int, default=0, help="seed of the disturbance draw")
    p.add_argument(
        "--internal-mocap-hz",
        type=float,
        default=0.0,
        help="feed the vehicle's own truth (1 mm noise) as vision at this rate; "
        "0: vision only from MAVLink (VISION_POSITION_ESTIMATE)",
    )
    mocap = p.add_argument_group("motion capture on Zenoh (what the flight app reads)")
    mocap.add_argument("--mocap-zenoh", action="store_true", help="publish this body's pose")
    mocap.add_argument("--swarm", default="lab", help="swarm name in the key expressions")
    mocap.add_argument("--zenoh-listen", type=int, help="TCP port on 127.0.0.1 to listen on")
    mocap.add_argument(
        "--zenoh-connect", default="", help="comma-separated TCP ports of peers to connect to"
    )
    mocap.add_argument("--zenoh-config", type=Path, default=LOOPBACK_CONFIG)
    mocap.add_argument("--mocap-hz", type=float, default=200.0)
    mocap.add_argument("--mocap-noise-mm", type=float, default=1.0)
    mocap.add_argument("--mocap-latency-ms", type=float, default=6.0)
    mocap.add_argument("--mocap-jitter-ms", type=float, default=2.0)
    mocap.add_argument(
        "--mocap-dropout", type=float, default=0.0, help="probability of losing each frame"
    )
    p.add_argument("--truth-log", type=Path, help="record the true state (50 Hz) to this MCAP file")
    p.add_argument(
        "--duration",
        type=float,
        default=0.0,
        help="stop after this many s (0: run until signalled)",
    )
    p.add_argument(
        "--sim-time",
        action="store_true",
        help="lockstep: advance only on the swarm clock's steps (swarm/<swarm>/clock/step, "
        "needs --zenoh-listen); --duration then counts simulated seconds",
    )
    return p


def _start(text: str) -> np.ndarray:
    try:
        values = np.array([float(v) for v in text.split(",")])
    except ValueError:
        raise ValueError(f"argument --start: '{text}' is not x,y,z") from None
    if values.shape != (3,) or not np.all(np.isfinite(values)) or values[2] < 0:
        raise ValueError(f"argument --start: '{text}' must be three finite numbers with z >= 0")
    return values


def build(args: argparse.Namespace) -> MockPx4:
    if not 1 <= args.id <= 250:
        raise ValueError("argument --id: must be 1..250")
    for name in ("local_port", "remote_port"):
        port = getattr(args, name)
        if port is not None and not 1024 <= port <= 65535:
            raise ValueError(f"argument --{name.replace('_', '-')}: must be 1024..65535")
    scenario = load_scenario(args.scenario)
    params = load_vehicle(args.vehicle) if args.vehicle else scenario.vehicle
    config = MockVehicleConfig(
        physics_hz=args.physics_hz,
        attitude_hz=args.attitude_hz,
        attitude_law=args.attitude_law,
        motor_time_constant_s=params.motor_time_constant_s,
    )
    vehicle = MockVehicle(params, attitude_law(scenario, args.attitude_law), config)
    vehicle.x[0, 0:3] = _start(args.start)
    local, remote = sitl_ports(args.id)
    mock = MockPx4(
        args.id,
        vehicle,
        local_port=args.local_port or local,
        remote_port=args.remote_port or remote,
        rng=np.random.default_rng(args.seed),
        lockstep=args.sim_time,
    )
    mock.disturbance = Disturbance.draw(scenario.spec.disturbances, 1, args.seed)
    mock.faults = [f for f in scenario.spec.faults if f.drone == args.id]
    spec = scenario.spec
    if spec.fans:
        mock.fans = FanField(
            tuple(
                Fan(f.position_m, f.direction, f.force_n, f.width_m, f.reach_m) for f in spec.fans
            ),
            turbulence=spec.fan_turbulence,
            seed=args.seed,
        )
    drone_ids = scenario.formation.drone_ids
    if spec.mass_changes and args.id in drone_ids:
        schedule = MassSchedule.build(spec.mass_changes, drone_ids)
        column = drone_ids.index(args.id)
        mock.mass_schedule = lambda t: float(schedule.at(t)[column])
    mock.suspended = [
        SuspendedMass(w.mass_kg, w.start_s, w.stiffness_hz, w.damping, params.gravity_m_s2)
        for w in spec.suspended_masses
        if w.drone == args.id
    ]
    if not 0.0 <= args.internal_mocap_hz <= 1000.0:
        raise ValueError("argument --internal-mocap-hz: must be 0..1000")
    mock.internal_mocap_hz = args.internal_mocap_hz
    if args.mocap_zenoh:
        mock.mocap = MocapEmulator(_mocap_model(args), np.random.default_rng([args.seed, args.id]))
    if args.sim_time and args.zenoh_listen is None:
        raise ValueError("argument --sim-time: needs --zenoh-listen PORT")
    if not (math.isfinite(args.duration) and args.duration >= 0):
        raise ValueError("argument --duration: must be a finite number >= 0")
    return mock


def _mocap_model(args: argparse.Namespace) -> MocapModel:
    if args.zenoh_listen is None:
        raise ValueError("argument --mocap-zenoh: needs --zenoh-listen PORT")
    return MocapModel(
        rate_hz=args.mocap_hz,
        position_noise_m=args.mocap_noise_mm * 1e-3,
        latency_s=args.mocap_latency_ms * 1e-3,
        latency_jitter_s=args.mocap_jitter_ms * 1e-3,
        dropout_probability=args.mocap_dropout,
    )


def _ports(text: str) -> list[int]:
    try:
        return [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ValueError(f"argument --zenoh-connect: '{text}' is not a list of ports") from None


def open_zenoh(mock: MockPx4, args: argparse.Namespace) -> Any:
    """The Zenoh session of the mocap output and the swarm clock (None if neither)."""
    if mock.mocap is None and not mock.lockstep:
        return None
    endpoints = loopback(args.zenoh_listen, _ports(args.zenoh_connect))
    session = open_session(endpoints, args.zenoh_config)
    if mock.mocap is not None:
        wall = mock.clock if mock.lockstep else time.time
        mock.mocap_sink = MocapPublisher(
            session, args.swarm, mock.system_id, lambda: mock.now, wall
        )
    return session


def open_truth_log(mock: MockPx4, path: Path | None) -> FlightLog | None:
    """The true state as ``/truth`` records (wall-clock stamped) for ``flightapp-report``."""
    if path is None:
        return None
    truth = FlightLog(path, {"source": "mock-px4", "drone_id": str(mock.system_id)})

    def write(x: np.ndarray, t_state: float) -> None:
        # Stamped when the state held (the last physics tick), as the mocap frames are.
        record = {"pos": x[0:3], "vel": x[3:6], "rho": x[6:9]}
        truth.write("/truth", mock.wall_of(t_state), record)

    mock.truth_sink = write
    return truth


async def serve(mock: MockPx4, duration_s: float, session: Any = None, swarm: str = "lab") -> None:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError):
            loop.add_signal_handler(sig, stop.set)
    await mock.start()
    log.info("mock-px4 %d: %s -> %s%s", mock.system_id, mock.local, mock.remote,
             " (lockstep)" if mock.lockstep else "")  # fmt: skip
    try:
        if mock.lockstep:
            await _serve_steps(mock, session, swarm, duration_s, stop)
        elif duration_s > 0:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), duration_s)
        else:
            await stop.wait()
    finally:
        await mock.stop()
        if session is not None:
            session.close()


async def _serve_steps(
    mock: MockPx4, session: Any, swarm: str, duration_s: float, stop: asyncio.Event
) -> None:
    """Lockstep: run each step the swarm clock grants, in order, and report it done."""
    steps: asyncio.Queue[Step] = asyncio.Queue()

    def clock_lost() -> None:
        log.error("mock-px4 %d: the swarm clock is gone; stopping", mock.system_id)
        stop.set()

    member = StepMember(
        session, swarm, Member(Role.WORLD, mock.system_id), steps.put_nowait,
        on_clock_lost=clock_lost,
    )  # fmt: skip
    member.start(asyncio.get_running_loop())
    last: StepDone | None = None
    stopping = asyncio.ensure_future(stop.wait())
    try:
        while not stop.is_set():
            getter = asyncio.ensure_future(steps.get())
            await asyncio.wait({getter, stopping}, return_when=asyncio.FIRST_COMPLETED)
            if not getter.done():
                getter.cancel()
                break
            step = getter.result()
            mine = step.drone(mock.system_id)
            if mine is not None and mine.world_gone:
                log.error("mock-px4 %d: the swarm clock went on without this vehicle (it was "
                          "late); stopping", mock.system_id)  # fmt: skip
                break
            if last is not None and step.t_us <= last.t_us:
                if step.t_us == last.t_us:  # the clock asked again: it lost our answer
                    member.done(last)
                continue
            last = await mock.world_step(step)
            member.done(last)
            if duration_s > 0 and mock.now >= duration_s:
                break
    finally:
        stopping.cancel()
        member.stop()


def main(argv: Sequence[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    try:
        args = build_parser().parse_args(argv)
        mock = build(args)
        session = open_zenoh(mock, args)
        truth = open_truth_log(mock, args.truth_log)
    except (ValueError, ConfigError, ZenohConfigError, OSError) as exc:
        print(f"mock-px4: error: {exc}", file=sys.stderr)
        return 2
    try:
        asyncio.run(serve(mock, args.duration, session, args.swarm))
    except OSError as exc:
        print(
            f"mock-px4: error: cannot open UDP {mock.local[0]}:{mock.local[1]} ({exc.strerror})",
            file=sys.stderr,
        )
        return 2
    finally:
        if truth is not None:
            truth.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
