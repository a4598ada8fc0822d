"""``mock-px4 --id N``: one PX4-like vehicle on loopback, in wall-clock real time.

    mock-px4 --id 2                                  # sends 14582 -> 14542 (PX4 SITL)
    mock-px4 --id 2 --scenario deploy/scenarios/p1.yaml --seed 3 --attitude-law pid

The scenario supplies the attitude-loop gains and the seeded disturbance; the vehicle file
(default: the scenario's) the airframe. Several run side by side on distinct ids or ports.
Bad input prints one line and exits with status 2.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import signal
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from flightapp.config import ConfigError, load_scenario, load_vehicle
from flightapp.sim.disturbance import Disturbance
from mock_px4.disturbances import Fan, FanField, SuspendedMass
from mock_px4.endpoint import MockPx4, sitl_ports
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
    p.add_argument(
        "--duration",
        type=float,
        default=0.0,
        help="stop after this many s (0: run until signalled)",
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
    mock.suspended = [
        SuspendedMass(w.mass_kg, w.start_s, w.stiffness_hz, w.damping, params.gravity_m_s2)
        for w in spec.suspended_masses
        if w.drone == args.id
    ]
    if not 0.0 <= args.internal_mocap_hz <= 1000.0:
        raise ValueError("argument --internal-mocap-hz: must be 0..1000")
    mock.internal_mocap_hz = args.internal_mocap_hz
    return mock


async def serve(mock: MockPx4, duration_s: float) -> None:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError):
            loop.add_signal_handler(sig, stop.set)
    await mock.start()
    log.info("mock-px4 %d: %s -> %s", mock.system_id, mock.local, mock.remote)
    try:
        if duration_s > 0:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), duration_s)
        else:
            await stop.wait()
    finally:
        await mock.stop()


def main(argv: Sequence[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    try:
        args = build_parser().parse_args(argv)
        mock = build(args)
    except (ValueError, ConfigError) as exc:
        print(f"mock-px4: error: {exc}", file=sys.stderr)
        return 2
    try:
        asyncio.run(serve(mock, args.duration))
    except OSError as exc:
        print(
            f"mock-px4: error: cannot open UDP {mock.local[0]}:{mock.local[1]} ({exc.strerror})",
            file=sys.stderr,
        )
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
