"""``mock-px4 --id N`` / ``--ids 1-8``: PX4-like vehicles on loopback, in one world.

    mock-px4 --id 2                                  # sends 14581 -> 14541 (PX4 SITL)
    mock-px4 --ids 1-8                               # eight vehicles, one world, SITL ports
    mock-px4 --id 2 --scenario deploy/scenarios/p1.yaml --seed 3 --attitude-law pid
    mock-px4 --id 2 --mocap-zenoh --zenoh-listen 7502   # + mocap poses on Zenoh at 200 Hz
    mock-px4 --id 2 --sim-time --zenoh-listen 7502 --zenoh-connect 7400   # on the swarm clock
    mock-px4 --ids 1-4 --hil-sitl                    # the world for 4 PX4 SITL, TCP 4560-4563
    mock-px4 --ids 1-4 --sim tcp://127.0.0.1:4560    # 4 mock firmwares as PX4 SITL, to it
    mock-px4 --id 1 --hil-serial /dev/ttyACM0:921600  # the world for a board in PX4 HITL

The scenario supplies the attitude-loop gains and the seeded disturbance; the vehicle file
(default: the scenario's) the airframe. With ``--ids`` one process flies every vehicle in
one :class:`~mock_px4.world.World` (one batched integration per tick), each with its own
MAVLink endpoint, mocap stream and draws: ``--local-port``, ``--remote-port`` and
``--seed`` then take one value per vehicle (comma-separated; a single seed S gives
vehicle k of the list S + k), ``--start`` is given once per vehicle, and ``--truth-log``
names a file per vehicle with ``{id}``. Processes run side by side on distinct ids or
ports. Bad input prints one line and exits with status 2; a failure of the physics or of
any endpoint's task stops every vehicle with one line and exit status 1.

With ``--hil-sitl`` the process is the world alone, as PX4's simulator (jMAVSim's and
Gazebo Classic's role; ``docs/mock.md``, "PX4's simulator interface on the wire"): no
firmware and no MAVLink endpoint of its own. Vehicle k listens on TCP ``--hil-host``
(127.0.0.1) port ``--hil-port`` + k − 1 (4560 + k − 1, PX4's ``4560 + instance``) and its
PX4 connects; the world sends HIL_SENSOR every 4 ms of simulated time (its
``time_usec`` 4000, 8000, ...: PX4's clock), HIL_STATE_QUATERNION at the interval PX4 asks
and a HEARTBEAT at 1 Hz, and flies the vehicle on PX4's HIL_ACTUATOR_CONTROLS (motors 1-4,
quad-X, while armed). It freewheels at real time until every PX4 has answered once, then
steps in lockstep, waiting at most ``--hil-wait`` s (0.5) of wall time for each answer: a
PX4 silent that long is said so in one line and its vehicle flies with its motors off
while the others go on. If a PX4 does not connect within ``--hil-connect-timeout`` s (10):
one line, exit status 2; one that closes its connection: one line, its motors off (PX4
never reconnects; a second connection is refused and counted). ``--duration`` counts
simulated seconds. The scenario, vehicle file, seeds, starts, ``--mocap-zenoh`` and
``--truth-log`` mean what they mean without it. ``--hil-speed`` paces the lockstep: 1 (the
default) no faster than real time, F times real time, 0 as fast as PX4 answers. With
``--sim-time`` the world's time is the swarm clock's, through its firmwares (mock
firmwares on the clock, ``--sim ... --sim-time``, hold each answer until the clock grants
its step): lockstep from the first step, no freewheeling, each first answer waited for up
to ``--hil-connect-timeout`` s; use ``--hil-speed 0``, the swarm clock paces.

With ``--hil-serial DEVICE[:BAUD]`` the process is the world alone for one flight controller
in PX4 HITL on that serial line (:mod:`mock_px4.hil_serial`): heartbeats until the board
answers (within ``--hil-connect-timeout`` s, else one line and exit status 2), then
HIL_SENSOR every 4 ms of wall time (HITL is never lockstep), the motors from the board's
HIL_ACTUATOR_CONTROLS (no ground truth is sent: in HITL it would override EKF2), and the
board's other MAVLink relayed to and from UDP ``--hil-route-gcs`` (14550) and
``--hil-route-sdk`` (14539 + id, where ``flightapp --id N`` listens). No controls for
``--hil-wait`` s: one line, motors off until they come again. ``--duration`` counts wall
seconds.

With ``--sim tcp://HOST:PORT`` the process is the other end: each vehicle's mock firmware
and MAVLink endpoint as without it, but no physics of its own; vehicle k connects to PORT
+ k − 1 as PX4 SITL instance k − 1 does (within ``--sim-connect-timeout`` s, else one line
and exit status 2), and each HIL_SENSOR is one tick of its firmware, on the truth its
simulator streams, answered with HIL_ACTUATOR_CONTROLS (:mod:`mock_px4.hil_firmware`). A
simulator that closes the stream is one line and that vehicle's motors off; the process
ends when every stream is gone. With ``--sim-time`` (and ``--zenoh-listen``) each vehicle
is its drone's world member of the swarm clock: it ticks up to each granted step, and the
answer to the HIL_SENSOR at the step's end waits until the clock grants the step after (so
a world run with ``--hil-sitl --sim-time`` keeps the swarm's time).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import ipaddress
import logging
import signal
import sys
import time
from collections.abc import Callable, Coroutine, Sequence
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from comms.lockstep import Member, StepMember, us_to_s
from comms.payloads import Role, Step, StepDone
from comms.ports import sitl_udp_ports
from comms.session import LOOPBACK_CONFIG, ZenohConfigError, loopback, open_session
from flightapp.config import ConfigError, Scenario, load_scenario
from flightapp.config import args as args_
from flightapp.config.args import UsageError
from flightapp.config.build import load_vehicle_with_sensors
from flightapp.flightlog import FlightLog
from flightapp.model.disturbances import Fan, FanField, SuspendedMass
from flightapp.model.dynamics import VehicleParams
from flightapp.sim.disturbance import Disturbance, MassSchedule
from mock_px4.endpoint import EndpointTaskError, MockPx4
from mock_px4.environment import Environment, Surroundings
from mock_px4.faults import FaultSchedule
from mock_px4.hil_firmware import SimError, SimLink, serve_sim, shadow_physics
from mock_px4.hil_serial import (
    GCS_PORT,
    HitlLink,
    HitlWorld,
    SerialDevice,
    UdpRoute,
    parse_device,
    serve_hitl,
)
from mock_px4.hil_server import HilError, HilLink, HilWorld, HilWorldError, serve_hil
from mock_px4.mocap_out import MocapPublisher
from mock_px4.sensing import Sensing
from mock_px4.sensors import Imu, ImuModel, MagBaroModel, MocapEmulator, MocapModel, SensorSuite
from mock_px4.swarm import Physics
from mock_px4.vehicle import InnerLoops, MockVehicle, MockVehicleConfig, attitude_law

ROOT = Path(__file__).resolve().parents[1]
L = TypeVar("L", HilLink, HitlLink)  # a vehicle's link to its firmware on the wire
log = logging.getLogger("mock_px4")
PROG = "mock-px4"
MAX_PHYSICS_HZ = 10_000
"""Highest physics or attitude-loop rate, Hz."""
MAX_START_M = 1000.0
"""Largest start coordinate, m (from home)."""
HIL_HZ = 250
"""PX4 SITL's sensor rate: one HIL_SENSOR per 4 ms (the physics rate is a multiple)."""
MAX_HIL_WAIT_S = 60.0
"""Longest --hil-wait, s."""
MAX_CONNECT_TIMEOUT_S = 3600.0
"""Longest --hil-connect-timeout and --sim-connect-timeout, s."""
MAX_HIL_SPEED = 1000.0
"""Fastest --hil-speed, times real time."""


def _start(text: str) -> np.ndarray:
    """``x,y,z`` in m (ENU, from home): three finite numbers, |each| <= 1000, z >= 0."""
    try:
        values = np.array([float(v) for v in text.split(",")])
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not x,y,z") from None
    if (
        values.shape != (3,)
        or not np.all(np.isfinite(values))
        or values[2] < 0
        or np.any(np.abs(values) > MAX_START_M)
    ):
        raise argparse.ArgumentTypeError(
            f"'{text}' must be three finite numbers within {MAX_START_M:g} m, with z >= 0"
        )
    return values


def _host(text: str) -> str:
    """An IP address or ``localhost`` to listen on."""
    if text == "localhost":
        return text
    try:
        return str(ipaddress.ip_address(text))
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not an IP address or localhost") from None


def _hil_hz(text: str) -> int:
    """A HIL_SENSOR rate: a whole number of µs per step, from 50 to 1000 Hz."""
    try:
        hz = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number of Hz") from None
    if not 50 <= hz <= 1000 or 1_000_000 % hz:
        raise argparse.ArgumentTypeError(f"{hz} Hz: 50 to 1000, a whole number of µs a step")
    return hz


def _sim_url(text: str) -> tuple[str, int]:
    """``tcp://HOST:PORT``: the simulator vehicle 1 connects to."""
    rest = text.removeprefix("tcp://")
    host, sep, port = rest.rpartition(":")
    if rest == text or not sep or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise argparse.ArgumentTypeError(f"'{text}' is not tcp://HOST:PORT (PORT 1..65535)")
    return _host(host), int(port)


def _serial_device(text: str) -> SerialDevice:
    try:
        return parse_device(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _route(text: str) -> tuple[str, int] | None:
    """``PORT`` or ``HOST:PORT`` of a UDP peer (loopback by default); 0: none."""
    host, sep, port = text.rpartition(":")
    number = args_.port(allow_zero=True)(port)
    if number == 0:
        return None
    return (_host(host) if sep else "127.0.0.1"), number


def build_parser() -> argparse.ArgumentParser:
    p = args_.Parser(prog=PROG, description=__doc__.splitlines()[0])
    ids = p.add_mutually_exclusive_group(required=True)
    ids.add_argument("--id", type=args_.drone_id, help="MAVLink system id (1..250)")
    ids.add_argument(
        "--ids", type=args_.drone_ids, help="several vehicles in one world: 1-8, 1,3,5 or 1-3,7"
    )
    p.add_argument("--scenario", type=args_.path, default=ROOT / "deploy/scenarios/p1.yaml")
    p.add_argument("--vehicle", type=args_.path, help="vehicle file (default: the scenario's)")
    p.add_argument("--attitude-law", choices=("fntsmc", "pid"), default="fntsmc")
    hz = args_.integer(1, MAX_PHYSICS_HZ)
    p.add_argument("--physics-hz", type=hz, default=500, help=f"1..{MAX_PHYSICS_HZ}")
    p.add_argument("--attitude-hz", type=hz, default=250, help="divides --physics-hz")
    p.add_argument(
        "--local-port",
        type=args_.port_list,
        help="UDP port(s) to send from (default 14579+id, PX4 SITL's)",
    )
    p.add_argument(
        "--remote-port",
        type=args_.port_list,
        help="UDP port(s) to send to (default 14539+id, PX4 SITL's)",
    )
    p.add_argument(
        "--start",
        action="append",
        type=_start,
        help="start position x,y,z in m (ENU, from home); once per vehicle (default 0,0,0)",
    )
    p.add_argument(
        "--seed",
        type=args_.int_list(0, args_.MAX_SEED, ranges=False, what="seeds"),
        default="0",
        help="seed(s) of the disturbance draws",
    )
    p.add_argument(
        "--internal-mocap-hz",
        type=args_.non_negative(1000.0, "Hz"),
        default=0.0,
        help="feed the vehicle's own truth (1 mm noise) as vision at this rate (0..1000); "
        "0: vision only from MAVLink (VISION_POSITION_ESTIMATE)",
    )
    mocap = p.add_argument_group("motion capture on Zenoh (what the flight app reads)")
    mocap.add_argument("--mocap-zenoh", action="store_true", help="publish this body's pose")
    mocap.add_argument(
        "--swarm", type=args_.swarm_name, default="lab", help="swarm name in the key expressions"
    )
    mocap.add_argument(
        "--zenoh-listen", type=args_.port(), help="TCP port on 127.0.0.1 to listen on"
    )
    mocap.add_argument(
        "--zenoh-connect",
        type=args_.optional_list(args_.port_list),
        default=[],
        help="comma-separated TCP ports of peers to connect to",
    )
    mocap.add_argument("--zenoh-config", type=args_.path, default=LOOPBACK_CONFIG)
    mocap.add_argument("--mocap-hz", type=args_.rate_hz(1000.0), default=200.0)
    mocap.add_argument("--mocap-noise-mm", type=args_.non_negative(1000.0, "mm"), default=1.0)
    mocap.add_argument("--mocap-latency-ms", type=args_.non_negative(10_000.0, "ms"), default=6.0)
    mocap.add_argument(
        "--mocap-jitter-ms",
        type=args_.non_negative(10_000.0, "ms"),
        default=2.0,
        help="at most --mocap-latency-ms",
    )
    mocap.add_argument(
        "--mocap-dropout",
        type=args_.number(0.0, 1.0, high_open=True),
        default=0.0,
        help="probability of losing each frame, [0, 1)",
    )
    p.add_argument(
        "--truth-log",
        type=args_.output_pattern,
        help="record the true state (50 Hz) to this MCAP file ({id} in it: one per vehicle)",
    )
    p.add_argument(
        "--duration",
        type=args_.duration(allow_zero=True),
        default=0.0,
        help="stop after this many s (0: run until signalled)",
    )
    p.add_argument(
        "--sim-time",
        action="store_true",
        help="lockstep: advance only on the swarm clock's steps (swarm/<swarm>/clock/step, "
        "needs --zenoh-listen); --duration then counts simulated seconds",
    )
    hil = p.add_argument_group("the world as PX4's simulator (SITL over TCP)")
    hil.add_argument(
        "--hil-sitl",
        action="store_true",
        help="the world alone, for PX4 SITL: vehicle k listens on TCP --hil-port + k - 1",
    )
    hil.add_argument("--hil-host", type=_host, default="127.0.0.1", help="address to listen on")
    hil.add_argument("--hil-port", type=args_.port(), default=4560, help="vehicle 1's port")
    hil.add_argument(
        "--hil-connect-timeout",
        type=args_.positive(MAX_CONNECT_TIMEOUT_S, "s"),
        default=10.0,
        help="wall seconds for every PX4 to connect (else exit 2)",
    )
    hil.add_argument(
        "--hil-wait",
        type=args_.positive(MAX_HIL_WAIT_S, "s"),
        default=0.5,
        help="wall seconds a lockstep step waits for a PX4's HIL_ACTUATOR_CONTROLS",
    )
    hil.add_argument(
        "--hil-hz",
        type=_hil_hz,
        default=HIL_HZ,
        help=f"HIL_SENSOR rate, one lockstep step each (default {HIL_HZ}, PX4's; the mock "
        "firmware on the wire flies its inner loop at this rate: 500 as in process); with "
        "--sim, the simulator's",
    )
    hil.add_argument(
        "--hil-speed",
        type=args_.non_negative(MAX_HIL_SPEED, "x real time"),
        default=1.0,
        help="lockstep no faster than this many times real time (0: as fast as PX4 answers)",
    )
    hitl = p.add_argument_group("the world as PX4's simulator for a board in HITL (serial)")
    hitl.add_argument(
        "--hil-serial",
        type=_serial_device,
        metavar="DEVICE[:BAUD]",
        help="the world alone, for PX4 in HITL on this serial device (/dev/ttyACM0:921600); "
        "the board must answer the heartbeat within --hil-connect-timeout",
    )
    hitl.add_argument(
        "--hil-route-gcs",
        type=_route,
        default=("127.0.0.1", GCS_PORT),
        metavar="[HOST:]PORT",
        help="relay the board's MAVLink to and from a ground station here (0: none)",
    )
    hitl.add_argument(
        "--hil-route-sdk",
        type=_route,
        metavar="[HOST:]PORT",
        help="relay it to and from the flight app or MAVSDK here (default 14539+id; 0: none)",
    )
    sim = p.add_argument_group("the mock firmware as PX4 SITL, on a simulator's TCP port")
    sim.add_argument(
        "--sim",
        type=_sim_url,
        help="tcp://HOST:PORT: vehicle k connects to PORT + k - 1; no physics of its own",
    )
    sim.add_argument(
        "--sim-connect-timeout",
        type=args_.positive(MAX_CONNECT_TIMEOUT_S, "s"),
        default=10.0,
        help="wall seconds to connect to the simulator (else exit 2)",
    )
    p.add_argument(
        "--profile",
        type=args_.output_file,
        help="write cProfile statistics (main thread CPU) here at exit",
    )
    return p


def parse_ids(text: str) -> list[int]:
    """``1-4`` / ``1,3,5`` / ``1-3,7``: distinct MAVLink system ids, in the order given."""
    try:
        ids: list[int] = args_.drone_ids(text)
    except argparse.ArgumentTypeError as exc:
        raise UsageError(f"argument --ids: {exc}") from None
    return ids


def _per_vehicle(name: str, values: list[int] | None, n: int) -> list[int | None]:
    """One integer per vehicle (``None``: the default of each)."""
    if values is None:
        return [None] * n
    if len(values) != n:
        raise UsageError(f"argument --{name}: {len(values)} values for {n} vehicles")
    return list(values)


def _seeds(values: list[int], n: int) -> list[int]:
    if len(values) == 1:
        if values[0] + n - 1 > args_.MAX_SEED:
            raise UsageError(f"argument --seed: {values[0]} + {n - 1} is above {args_.MAX_SEED}")
        return [values[0] + k for k in range(n)]
    if len(values) != n:
        raise UsageError(f"argument --seed: {len(values)} seeds for {n} vehicles")
    return values


def _check_rates(args: argparse.Namespace) -> None:
    if args.physics_hz % args.attitude_hz != 0:
        raise UsageError(
            f"argument --attitude-hz: {args.attitude_hz} does not divide "
            f"--physics-hz {args.physics_hz}"
        )
    if args.mocap_jitter_ms > args.mocap_latency_ms:
        raise UsageError(
            f"argument --mocap-jitter-ms: {args.mocap_jitter_ms:g} is above "
            f"--mocap-latency-ms {args.mocap_latency_ms:g}"
        )


def _vehicles(args: argparse.Namespace) -> tuple[list[int], list[int], list[np.ndarray]]:
    """The vehicles' ids, seeds and starts, and the checks of the options every world takes."""
    ids: list[int] = args.ids if args.ids is not None else [args.id]
    n = len(ids)
    seeds = _seeds(args.seed, n)
    starts = args.start or [np.zeros(3)] * n
    if len(starts) != n:
        raise UsageError(f"argument --start: {len(starts)} given for {n} vehicles")
    if n > 1 and args.truth_log is not None and "{id}" not in args.truth_log:
        raise UsageError("argument --truth-log: with several vehicles, name the file with {id}")
    _check_rates(args)
    return ids, seeds, starts


def _airframe(args: argparse.Namespace, scenario: Scenario) -> tuple[VehicleParams, MagBaroModel]:
    """The vehicle file's airframe (default: the scenario's) and its sensors section: the
    Earth's field and the altitude at home."""
    params, site = (
        load_vehicle_with_sensors(args.vehicle)
        if args.vehicle
        else (scenario.vehicle, scenario.vehicle_sensors)
    )
    mag_baro = MagBaroModel(
        home_alt_amsl_m=site.home_alt_amsl_m, earth_field_ned_gauss=site.earth_field_ned_gauss
    )
    return params, mag_baro


def build(
    args: argparse.Namespace, clock: Callable[[], float] = time.monotonic
) -> tuple[Physics, list[MockPx4]]:
    """The world and one endpoint per vehicle, from the command line (``clock``: the real
    time of the physics, unless ``--sim-time``)."""
    ids, seeds, starts = _vehicles(args)
    n = len(ids)
    locals_ = _per_vehicle("local-port", args.local_port, n)
    remotes = _per_vehicle("remote-port", args.remote_port, n)
    scenario = load_scenario(args.scenario)
    params, mag_baro = _airframe(args, scenario)
    config = MockVehicleConfig(
        physics_hz=args.physics_hz,
        attitude_hz=args.attitude_hz,
        attitude_law=args.attitude_law,
        motor_time_constant_s=params.motor_time_constant_s,
    )
    if args.sim_time and args.zenoh_listen is None:
        raise UsageError("argument --sim-time: needs --zenoh-listen PORT")
    inner = InnerLoops(
        attitude_law(scenario, args.attitude_law, n), config.world(params, n), config
    )
    environment = Environment(
        [surroundings(scenario, drone, seeds[k], params) for k, drone in enumerate(ids)]
    )
    physics = Physics(inner, lockstep=args.sim_time, clock=clock, environment=environment)
    mocks = []
    for k, drone in enumerate(ids):
        vehicle = MockVehicle(params, inner, config, index=k)
        vehicle.x[0, 0:3] = starts[k]
        local, remote = sitl_udp_ports(drone)
        mock = MockPx4(
            drone,
            vehicle,
            local_port=locals_[k] or local,
            remote_port=remotes[k] or remote,
            rng=np.random.default_rng(seeds[k]),
            lockstep=args.sim_time,
            physics=physics,
            faults=[f for f in scenario.spec.faults if f.drone == drone],
            internal_mocap_hz=args.internal_mocap_hz,
            mocap=(
                MocapEmulator(_mocap_model(args), np.random.default_rng([seeds[k], drone]))
                if args.mocap_zenoh
                else None
            ),
            mag_baro=mag_baro,
        )
        mocks.append(mock)
    return physics, mocks


def build_hil(args: argparse.Namespace) -> tuple[HilWorld, list[HilLink]]:
    """``--hil-sitl``: the world alone, one :class:`HilLink` per vehicle on its TCP port; the
    same world, environment and sensing as :func:`build`'s, the motor commands from PX4."""
    for flag, given in (("--local-port", args.local_port), ("--remote-port", args.remote_port),
                        ("--internal-mocap-hz", args.internal_mocap_hz),
                        ("--sim", args.sim)):  # fmt: skip
        if given:
            raise UsageError(f"argument {flag}: not with --hil-sitl (PX4 is the firmware)")
    ids = args.ids if args.ids is not None else [args.id]
    if args.hil_port + max(ids) - 1 > 65535:
        raise UsageError(f"argument --hil-port: {args.hil_port} + {max(ids) - 1} "
                         f"(vehicle {max(ids)}) is above 65535")  # fmt: skip

    def link(drone: int, k: int, physics: Physics, sensing: Sensing) -> HilLink:
        return HilLink(drone, k, args.hil_host, args.hil_port + drone - 1, physics, sensing)

    physics, links = hil_world(args, link)
    # On the swarm clock the firmwares hold their first answers until the clock's first
    # step, which comes once every process has started: waited for as long as a connection.
    first_wait_s = args.hil_connect_timeout if args.sim_time else None
    world = HilWorld(physics, links, args.hil_wait, speed=args.hil_speed,
                     first_wait_s=first_wait_s, step_us=1_000_000 // args.hil_hz)  # fmt: skip
    return world, links


def hil_world(
    args: argparse.Namespace, make_link: Callable[[int, int, Physics, Sensing], L]
) -> tuple[Physics, list[L]]:
    """The world of ``--hil-sitl`` and ``--hil-serial``: the same world, environment and
    sensing as :func:`build`'s, on a stepped clock; vehicle k's firmware is at the other end
    of ``make_link(id, k, physics, sensing)``."""
    ids, seeds, starts = _vehicles(args)
    if args.physics_hz % args.hil_hz != 0:
        raise UsageError(f"argument --physics-hz: {args.physics_hz} is not a multiple of "
                         f"--hil-hz {args.hil_hz} (one HIL_SENSOR per step)")  # fmt: skip
    scenario = load_scenario(args.scenario)
    params, mag_baro = _airframe(args, scenario)
    config = MockVehicleConfig(args.physics_hz, args.attitude_hz,
                               motor_time_constant_s=params.motor_time_constant_s)  # fmt: skip
    world = config.world(params, len(ids))
    environment = Environment(
        [surroundings(scenario, drone, seeds[k], params) for k, drone in enumerate(ids)]
    )
    physics = Physics(world, lockstep=True, environment=environment)
    links: list[L] = []
    for k, drone in enumerate(ids):
        world.x[k, 0:3] = starts[k]
        rng = np.random.default_rng(seeds[k])  # the IMU's draws are the endpoint's
        suite = SensorSuite(Imu(ImuModel(), rng, params.gravity_m_s2), rng.spawn(1)[0], mag_baro)
        faults = FaultSchedule(
            lambda: physics.now, [f for f in scenario.spec.faults if f.drone == drone]
        )
        mocap = (
            MocapEmulator(_mocap_model(args), np.random.default_rng([seeds[k], drone]))
            if args.mocap_zenoh
            else None
        )
        # HIL_SENSOR is read once per 4 ms step by the link, not delivered per tick.
        sensing = Sensing(k, suite, faults, lambda: 0.0, lambda sample: None, mocap)
        link = make_link(drone, k, physics, sensing)
        if isinstance(link, HilLink):  # SITL: HIL_GPS only if the scenario asks (not HITL)
            link.gps = scenario.spec.hil_gps
        physics.attach(link, sensing)
        links.append(link)
    return physics, links


def build_sim(args: argparse.Namespace) -> list[SimLink]:
    """``--sim``: each vehicle's firmware and endpoint as :func:`build` makes them, each on a
    shadow world of one (:mod:`mock_px4.hil_firmware`), linked to its simulator's port."""
    if args.sim_time and args.zenoh_listen is None:
        raise UsageError("argument --sim-time: needs --zenoh-listen PORT (the swarm clock)")
    for flag, given in (("--mocap-zenoh", args.mocap_zenoh),
                        ("--truth-log", args.truth_log), ("--duration", args.duration),
                        ("--start", args.start)):  # fmt: skip
        if given:
            raise UsageError(f"argument {flag}: not with --sim (the simulator runs the world)")
    ids, seeds, _ = _vehicles(args)
    if args.hil_hz % args.attitude_hz != 0:
        raise UsageError(f"argument --attitude-hz: {args.attitude_hz} does not divide "
                         f"--hil-hz {args.hil_hz} (one firmware tick per HIL_SENSOR)")  # fmt: skip
    host, port = args.sim
    if port + max(ids) - 1 > 65535:
        raise UsageError(f"argument --sim: {port} + {max(ids) - 1} (vehicle {max(ids)}) "
                         "is above 65535")  # fmt: skip
    n = len(ids)
    locals_ = _per_vehicle("local-port", args.local_port, n)
    remotes = _per_vehicle("remote-port", args.remote_port, n)
    scenario = load_scenario(args.scenario)
    params, mag_baro = _airframe(args, scenario)
    config = MockVehicleConfig(args.hil_hz, args.attitude_hz, args.attitude_law,
                               motor_time_constant_s=params.motor_time_constant_s)  # fmt: skip
    links = []
    for k, drone in enumerate(ids):
        inner = InnerLoops(attitude_law(scenario, args.attitude_law), config.world(params, 1),
                           config)  # fmt: skip
        local, remote = sitl_udp_ports(drone)
        mock = MockPx4(
            drone, MockVehicle(params, inner, config), local_port=locals_[k] or local,
            remote_port=remotes[k] or remote, rng=np.random.default_rng(seeds[k]),
            lockstep=args.sim_time, physics=shadow_physics(inner, args.sim_time),
            faults=[f for f in scenario.spec.faults if f.drone == drone],
            internal_mocap_hz=args.internal_mocap_hz, mag_baro=mag_baro,
        )  # fmt: skip
        links.append(SimLink(mock, inner, host, port + drone - 1, 1_000_000 // args.hil_hz))
    return links


def main_sim(args: argparse.Namespace) -> int:
    """``--sim``: the firmwares until every simulator stream is gone or a signal."""
    links = build_sim(args)
    session = None
    if args.sim_time:  # the swarm clock's steps: each vehicle its drone's world member
        try:
            session = open_session(
                loopback(args.zenoh_listen, args.zenoh_connect), args.zenoh_config
            )
        except (ValueError, ZenohConfigError, OSError) as exc:
            return args_.fail(PROG, exc)
    try:
        _run(serve_sim(links, args.sim_connect_timeout, session, args.swarm), args.profile)
    except SimError as exc:
        return args_.fail(PROG, exc)
    except OSError as exc:
        mocks = [link.mock for link in links]
        return args_.fail(PROG, f"cannot open UDP ({exc.strerror}): {_ports_of(mocks)}")
    finally:
        if session is not None:
            session.close()  # type: ignore[no-untyped-call]
    return 0


def open_hil_outputs(
    links: Sequence[HilLink | HitlLink], args: argparse.Namespace
) -> tuple[Any, list[FlightLog]]:
    """``--hil-sitl``'s Zenoh session of the mocap streams (None without ``--mocap-zenoh``;
    stamped with the wall clock, or with ``--sim-time`` the simulated time, the swarm's) and
    the truth logs (stamped with the simulated time, PX4's clock)."""
    session = None
    if args.mocap_zenoh:
        session = open_session(loopback(args.zenoh_listen, args.zenoh_connect), args.zenoh_config)
        for link in links:
            now = link.physics.clock
            wall = now if args.sim_time else time.time  # the swarm clock's time, or the wall
            link.sensing.mocap_sink = MocapPublisher(
                session, args.swarm, link.system_id, now, wall_clock=wall
            )
    logs = []
    for link in links if args.truth_log is not None else []:
        path = Path(args.truth_log.replace("{id}", str(link.system_id)))
        source = "mock-px4 --hil-serial" if args.hil_serial is not None else "mock-px4 --hil-sitl"
        truth = FlightLog(path, {"source": source, "drone_id": str(link.system_id)})

        def write(x: np.ndarray, t_state: float, truth: FlightLog = truth) -> None:
            truth.write("/truth", t_state, {"pos": x[0:3], "vel": x[3:6], "rho": x[6:9]})

        link.sensing.truth_sink = write
        logs.append(truth)
    return session, logs


def surroundings(scenario: Scenario, drone: int, seed: int, params: VehicleParams) -> Surroundings:
    """The scenario's disturbances of vehicle ``drone``: its seeded sines, the lab's fans,
    its weights on ropes and its mass changes."""
    spec = scenario.spec
    fans = None
    if spec.fans:
        fans = FanField(
            tuple(
                Fan(f.position_m, f.direction, f.force_n, f.width_m, f.reach_m) for f in spec.fans
            ),
            turbulence=spec.fan_turbulence,
            seed=seed,
        )
    mass_delta: Callable[[float], float] | None = None
    drone_ids = scenario.formation.drone_ids
    if spec.mass_changes and drone in drone_ids:
        schedule, column = MassSchedule.build(spec.mass_changes, drone_ids), drone_ids.index(drone)

        def mass_delta(t: float) -> float:
            return float(schedule.at(t)[column])

    weights = [
        SuspendedMass(w.mass_kg, w.start_s, w.stiffness_hz, w.damping, params.gravity_m_s2)
        for w in spec.suspended_masses
        if w.drone == drone
    ]
    return Surroundings(Disturbance.draw(spec.disturbances, 1, seed), fans, weights, mass_delta)


def _mocap_model(args: argparse.Namespace) -> MocapModel:
    if args.zenoh_listen is None:
        raise UsageError("argument --mocap-zenoh: needs --zenoh-listen PORT")
    return MocapModel(
        rate_hz=args.mocap_hz,
        position_noise_m=args.mocap_noise_mm * 1e-3,
        latency_s=args.mocap_latency_ms * 1e-3,
        latency_jitter_s=args.mocap_jitter_ms * 1e-3,
        dropout_probability=args.mocap_dropout,
    )


def open_zenoh(mocks: list[MockPx4], args: argparse.Namespace) -> Any:
    """The one Zenoh session of the mocap outputs and the swarm clock (None if neither)."""
    if not args.mocap_zenoh and not args.sim_time:
        return None
    endpoints = loopback(args.zenoh_listen, args.zenoh_connect)
    session = open_session(endpoints, args.zenoh_config)
    for mock in mocks:
        if mock.mocap is not None:
            wall = mock.clock if mock.lockstep else time.time
            mock.sensing.mocap_sink = MocapPublisher(
                session, args.swarm, mock.system_id, _now_of(mock), wall
            )
    return session


def _now_of(mock: MockPx4) -> Callable[[], float]:
    return lambda: mock.now


def open_truth_logs(mocks: list[MockPx4], pattern: str | None) -> list[FlightLog]:
    """The true states as ``/truth`` records (wall-clock stamped) for ``flightapp-report``."""
    if pattern is None:
        return []
    return [_truth_log(m, Path(pattern.replace("{id}", str(m.system_id)))) for m in mocks]


def _truth_log(mock: MockPx4, path: Path) -> FlightLog:
    truth = FlightLog(path, {"source": "mock-px4", "drone_id": str(mock.system_id)})

    def write(x: np.ndarray, t_state: float) -> None:
        # Stamped when the state held (the last physics tick), as the mocap frames are.
        record = {"pos": x[0:3], "vel": x[3:6], "rho": x[6:9]}
        truth.write("/truth", mock.wall_of(t_state), record)

    mock.sensing.truth_sink = write
    return truth


class WorldError(Exception):
    """A task of the world process failed: every vehicle stops (one line, exit status 1)."""


class PhysicsError(WorldError):
    """The world's physics raised."""


async def serve(
    physics: Physics, mocks: list[MockPx4], duration_s: float, session: Any = None,
    swarm: str = "lab",
) -> None:  # fmt: skip
    """Run the world and its endpoints until signalled, ``duration_s`` or a failure. Every
    task of the world (the physics or the lockstep steps, each endpoint's heartbeat) belongs
    to one TaskGroup: the first that fails stops them all, and the world says so in one line
    (:class:`WorldError`)."""
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError):
            loop.add_signal_handler(sig, stop.set)
    started: list[MockPx4] = []
    try:
        async with asyncio.TaskGroup() as group:
            for mock in mocks:
                await mock.start(group)
                started.append(mock)
                log.info("mock-px4 %d: %s -> %s%s", mock.system_id, mock.local, mock.remote,
                         " (lockstep)" if mock.lockstep else "")  # fmt: skip
            if physics.lockstep:
                running = _serve_steps(physics, mocks, session, swarm, duration_s, stop)
            else:
                physics.start()
                running = _serve_realtime(physics, duration_s, stop)
            group.create_task(_then_stop(running, started), name="mock-world")
    except* EndpointTaskError as failed:
        raise WorldError(f"{failed.exceptions[0]}; every vehicle of this world stops") from None
    except* WorldError as failed:
        raise failed.exceptions[0] from None
    except* OSError as failed:  # a socket that would not open
        raise failed.exceptions[0] from None
    finally:
        for mock in started:
            with contextlib.suppress(Exception):  # its task's failure is the WorldError
                await mock.stop()
        if session is not None:
            session.close()


async def _then_stop(running: Coroutine[Any, Any, None], mocks: list[MockPx4]) -> None:
    """The world's run, then the end of its endpoints' tasks (their heartbeats run until
    stopped), so that the group ends with it."""
    try:
        await running
    finally:
        for mock in mocks:
            for task in mock.tasks:
                task.cancel()


async def _serve_realtime(physics: Physics, duration_s: float, stop: asyncio.Event) -> None:
    ticking = asyncio.create_task(physics.run(), name="mock-physics")
    stopping = asyncio.create_task(stop.wait())
    try:
        done, _ = await asyncio.wait(
            {ticking, stopping}, timeout=duration_s or None, return_when=asyncio.FIRST_COMPLETED
        )
        if ticking in done:
            exc = ticking.exception()
            raise PhysicsError(_failure(physics, exc)) from exc
    finally:
        for task in (ticking, stopping):
            task.cancel()
        await asyncio.gather(ticking, stopping, return_exceptions=True)


def _failure(physics: Physics, exc: BaseException | None) -> str:
    return (f"the physics failed at t = {physics.now:.3f} s ({type(exc).__name__}: {exc}); "
            f"every vehicle of this world stops")  # fmt: skip


async def _serve_steps(
    physics: Physics, mocks: list[MockPx4], session: Any, swarm: str, duration_s: float,
    stop: asyncio.Event,
) -> None:  # fmt: skip
    """Lockstep: run each step the swarm clock grants, in order, and report it done for
    every vehicle of the world."""
    steps: asyncio.Queue[Step] = asyncio.Queue()
    names = ", ".join(str(m.system_id) for m in mocks)

    def clock_lost() -> None:
        log.error("mock-px4 %s: the swarm clock is gone; stopping", names)
        stop.set()

    assert physics.vehicles == mocks  # the physics reports vehicle i of the step as mocks[i]
    members = tuple(Member(Role.WORLD, m.system_id) for m in mocks)
    member = StepMember(session, swarm, members, steps.put_nowait, on_clock_lost=clock_lost)
    member.start(asyncio.get_running_loop())
    last: list[StepDone] = []
    stopping = asyncio.ensure_future(stop.wait())
    try:
        while not stop.is_set():
            getter = asyncio.ensure_future(steps.get())
            await asyncio.wait({getter, stopping}, return_when=asyncio.FIRST_COMPLETED)
            if not getter.done():
                getter.cancel()
                break
            step = getter.result()
            dropped = [
                m.system_id for m in mocks if (d := step.drone(m.system_id)) and d.world_gone
            ]
            if dropped:
                log.error("mock-px4 %s: the swarm clock went on without vehicle %s (it was "
                          "late); stopping", names, dropped[0])  # fmt: skip
                break
            if last and step.t_us <= last[0].t_us:
                if step.t_us == last[0].t_us:  # the clock asked again: it lost our answers
                    for done in last:
                        member.done(done)
                continue
            await asyncio.gather(*(m.take_step_inputs(step) for m in mocks))
            last = []

            def report(i: int, step: Step = step, sent: list[StepDone] = last) -> None:
                sent.append(mocks[i].step_done(step))
                member.done(sent[-1])

            try:
                physics.advance_to(us_to_s(step.t_us), report)
            except Exception as exc:
                raise PhysicsError(_failure(physics, exc)) from exc
            if duration_s > 0 and physics.now >= duration_s:
                break
    finally:
        stopping.cancel()
        member.stop()


def main(argv: Sequence[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    try:
        args = build_parser().parse_args(argv)
        if args.hil_serial is not None:
            return main_hitl(args)
        if args.hil_sitl:
            return main_hil(args)
        if args.sim is not None:
            return main_sim(args)
        physics, mocks = build(args)
        session = open_zenoh(mocks, args)
        truths = open_truth_logs(mocks, args.truth_log)
    except (ValueError, ConfigError, ZenohConfigError, OSError) as exc:  # UsageError too
        return args_.fail(PROG, exc)
    try:
        _run(serve(physics, mocks, args.duration, session, args.swarm), args.profile)
    except WorldError as exc:
        print(f"{PROG}: error: {args_.one_line(exc)}", file=sys.stderr)
        return 1
    except OSError as exc:
        return args_.fail(PROG, f"cannot open UDP ({exc.strerror}): {_ports_of(mocks)}")
    finally:
        for truth in truths:
            truth.close()
    return 0


def _run(running: Coroutine[Any, Any, None], profile: Path | None) -> None:
    if profile is None:
        asyncio.run(running)
        return
    import cProfile  # a developer's aid (FLIGHTAPP_PROFILE=1 flightapp-rehearse ...)

    with cProfile.Profile(time.thread_time) as profiler:
        try:
            asyncio.run(running)
        finally:
            profiler.dump_stats(profile)


def main_hil(args: argparse.Namespace) -> int:
    """``--hil-sitl``: the world for PX4 SITL until ``--duration``, a signal or a failure."""
    world, links = build_hil(args)
    return _serve_wire_world(
        args, links, lambda: serve_hil(world, args.duration, args.hil_connect_timeout), "hil"
    )


def _serve_wire_world(
    args: argparse.Namespace,
    links: Sequence[HilLink | HitlLink],
    serving: Callable[[], Coroutine[Any, Any, None]],
    label: str,
) -> int:
    """A world whose firmware is on the wire, with its mocap and truth outputs, until it
    ends: exit 0; PX4 (or the board) never there: one line, exit 2; a failure of the
    world once it ran: one line, exit 1."""
    try:
        session, truths = open_hil_outputs(links, args)
    except (ValueError, ZenohConfigError, OSError) as exc:
        return args_.fail(PROG, exc)
    try:
        _run(serving(), args.profile)
    except HilError as exc:
        return args_.fail(PROG, exc)
    except HilWorldError as exc:
        print(f"{PROG}: error: {label}: {args_.one_line(exc)}", file=sys.stderr)
        return 1
    finally:
        for truth in truths:
            truth.close()
        if session is not None:
            session.close()
    return 0


def build_hitl(args: argparse.Namespace) -> HitlWorld:
    """``--hil-serial``: the world alone for one board in HITL, the world of
    :func:`build_hil` with a :class:`HitlLink` on the serial device and its UDP routes."""
    for flag, given in (("--hil-sitl", args.hil_sitl), ("--sim", args.sim),
                        ("--sim-time", args.sim_time), ("--local-port", args.local_port),
                        ("--remote-port", args.remote_port),
                        ("--internal-mocap-hz", args.internal_mocap_hz),
                        ("--hil-hz", args.hil_hz != HIL_HZ)):  # fmt: skip
        if given:
            raise UsageError(f"argument {flag}: not with --hil-serial (the board is the "
                             "firmware, in real time, at 250 Hz)")  # fmt: skip
    if args.ids is not None and len(args.ids) != 1:
        raise UsageError("argument --hil-serial: one vehicle (--id N): one board per line")
    drone = args.ids[0] if args.ids is not None else args.id
    sdk = args.hil_route_sdk
    if sdk is None:
        sdk = ("127.0.0.1", sitl_udp_ports(drone)[1])
    routes = [UdpRoute(name, *peer) for name, peer in (("ground station", args.hil_route_gcs),
                                                      ("flight app", sdk)) if peer]  # fmt: skip

    def link(drone: int, k: int, physics: Physics, sensing: Sensing) -> HitlLink:
        return HitlLink(drone, k, args.hil_serial, physics, sensing, routes, args.hil_wait)

    physics, (only,) = hil_world(args, link)
    return HitlWorld(physics, only)


def main_hitl(args: argparse.Namespace) -> int:
    """``--hil-serial``: the world for a board in HITL until ``--duration``, a signal or a
    failure."""
    world = build_hitl(args)
    return _serve_wire_world(
        args,
        [world.link],
        lambda: serve_hitl(world, args.duration, args.hil_connect_timeout),
        "hitl",
    )


def _ports_of(mocks: list[MockPx4]) -> str:
    return ", ".join(f"{m.local[0]}:{m.local[1]}" for m in mocks)


if __name__ == "__main__":
    sys.exit(main())
