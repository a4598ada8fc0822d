"""The rehearsal file (``deploy/rehearsals/*.yaml``): which formation, which mocks, which
faults, and how long; validated like every config (one line naming file, key and rule)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Literal

from annotated_types import Ge, Gt, Le, Lt, MaxLen

from comms.keys import KeyExprError, check_swarm
from flightapp.config import (
    ConfigError,
    load_formation,
    load_geofence,
    load_scenario,
    load_tuned_gains,
)
from flightapp.config.args import MAX_DRONE_ID
from flightapp.config.build import FormationConfig, Scenario
from flightapp.config.errors import FieldError
from flightapp.config.loader import load
from flightapp.config.paths import resolve
from flightapp.config.policy_file import PolicyFormatError, load_policy
from flightapp.config.schema import (
    FAULT_DURATION_MAX_S,
    LINK_OUTAGE_MAX_S,
    MAX_TIME_S,
    Duration,
    FileRef,
    Name,
    Seconds,
    record,
)
from flightapp.safety.limits import SafetyConfig


@record
class MocapSpec:
    rate_hz: Annotated[float, Gt(0.0), Le(1000.0)] = 200.0
    noise_mm: Annotated[float, Ge(0.0), Le(1000.0)] = 1.0
    latency_ms: Annotated[float, Ge(0.0), Le(10_000.0)] = 6.0
    jitter_ms: Annotated[float, Ge(0.0), Le(10_000.0)] = 2.0
    dropout: Annotated[float, Ge(0.0), Lt(1.0)] = 0.0


@record
class FaultSpec:
    """A fault at mission time ``at_s`` (after START).

    ``kill_app``: SIGKILL drone N's flight app. ``interrupt_app``: SIGINT to it (an operator's
    Ctrl-C: it lands and exits). ``pause_app``: SIGSTOP it for ``duration_s``
    of *wall* time, then SIGCONT (a companion computer that froze; in lockstep the whole
    swarm waits for it). ``mocap_blackout``: the mocap loses drone N for ``duration_s``.
    ``link_outage``: drone N's MAVLink link is cut for ``duration_s``. The last two go to
    the mock through MAV_CMD_INJECT_FAILURE, as on PX4.
    """

    kind: Literal["kill_app", "interrupt_app", "pause_app", "mocap_blackout", "link_outage"]
    drone: Annotated[int, Ge(1)]
    at_s: Seconds
    duration_s: Duration = 1.0

    def __post_init__(self) -> None:
        # The last two are MAV_CMD_INJECT_FAILURE, which the mock bounds (mock_px4.failure).
        longest = LINK_OUTAGE_MAX_S if self.kind == "link_outage" else FAULT_DURATION_MAX_S
        if self.duration_s > longest:
            raise FieldError("duration_s", f"a {self.kind} lasts at most {longest:g} s")


AutopilotKind = Literal["mock", "px4-sitl", "hitl"]


@record
class AutopilotSpec:
    """One drone's autopilot (``autopilots:`` in the file; ``docs/hil.md``).

    ``mock``: the project's mock PX4 in the rehearsal's world. ``px4-sitl``: the world as PX4's
    simulator on TCP (``mock-px4 --hil-sitl``), flown by ``firmware``: ``mock`` (the mock
    firmware on the wire, ``mock-px4 --sim``, one process per drone: what CI flies) or ``px4``
    (your PX4 SITL instance id − 1, started by you: it connects to TCP 4560 + id − 1 and the
    app reaches it on UDP 14540 + id − 1). ``hitl``: a flight controller in PX4 HITL on
    ``serial`` (``DEVICE[:BAUD]``), the world relaying its MAVLink to the app."""

    kind: AutopilotKind = "mock"
    firmware: Literal["mock", "px4"] = "mock"
    serial: Annotated[str, MaxLen(4096)] | None = None

    def __post_init__(self) -> None:
        if self.kind == "hitl" and self.serial is None:
            raise FieldError("serial", "a hitl autopilot needs its serial device (DEVICE[:BAUD])")
        if self.kind != "hitl" and self.serial is not None:
            raise FieldError("serial", f"only a hitl autopilot has one (this is {self.kind})")
        if self.kind != "px4-sitl" and self.firmware != "mock":
            raise FieldError("firmware", f"only a px4-sitl autopilot has one (this is {self.kind})")


@record
class RehearsalFile:
    """In lockstep ``start_timeout_s`` and ``total_timeout_s`` count simulated seconds."""

    name: Name
    graph: FileRef
    scenario: FileRef
    geofence: FileRef = "../geofence.yaml"
    swarm: str = "rehearsal"  # goes into Zenoh key expressions: comms.keys.check_swarm
    duration_s: Annotated[float, Gt(0.0), Le(3600.0)] = 40.0
    seed: Annotated[int, Ge(0), Lt(2**63)] = 0
    attitude_law: Literal["fntsmc", "pid"] = "fntsmc"
    # true: the apps fly a gain policy; false (as the app does by default): constant gains.
    policy: bool = False
    # The folder of the gain policy the apps fly with policy: true (its position.json/.npz),
    # relative to this file; none: deploy/policies/formation. A candidate is rehearsed before
    # it ships.
    policies: FileRef | None = None
    # The constant gains the apps fly with policy: false: "default", the app's own
    # (flightapp.config.paths.APP_GAINS: on p1's scenario the formation CMA-ES constants, on
    # any other the scenario's); "scenario", the scenario's; or a CMA-ES gain file relative
    # to this file (its k1, k2, k4 fly).
    gains: FileRef = "default"
    mocap: MocapSpec = MocapSpec()
    # The IMU rate every app asks PX4 for and fuses (flightapp --imu-hz).
    imu_hz: Annotated[float, Ge(50.0), Le(1000.0)] = 200.0
    faults: Annotated[list[FaultSpec], MaxLen(256)] = field(default_factory=list)
    start_timeout_s: Duration = 120.0
    total_timeout_s: Duration = 300.0
    # lockstep: every process on the swarm clock's simulated time (any machine, any load);
    # realtime: wall clock, as in flight (hardware in the loop; needs spare CPU).
    time: Literal["lockstep", "realtime"] = "lockstep"
    # Lockstep's upper bound of simulated over wall seconds; 0 = as fast as the machine goes.
    speed_factor: Annotated[float, Ge(0.0), Le(MAX_TIME_S)] = 1.0
    # Lockstep: wall seconds a live member may take for one step before it counts as gone.
    member_timeout_s: Annotated[float, Gt(0.0), Le(600.0)] = 5.0
    # Every drone's autopilot, unless ``autopilots`` names another for it (AutopilotSpec).
    autopilot: AutopilotKind = "mock"
    autopilots: Annotated[dict[int, AutopilotSpec], MaxLen(256)] = field(default_factory=dict)

    def __post_init__(self) -> None:
        try:
            check_swarm(self.swarm)
        except KeyExprError as exc:
            raise FieldError("swarm", str(exc)) from None
        if self.autopilot == "hitl":
            raise FieldError("autopilot", "hitl needs a serial device per drone: autopilots")

    def autopilot_of(self, drone: int) -> AutopilotSpec:
        return self.autopilots.get(drone, AutopilotSpec(kind=self.autopilot))


@dataclass(frozen=True)
class Rehearsal:
    path: Path
    spec: RehearsalFile
    graph_path: Path
    scenario_path: Path
    geofence_path: Path
    policies_path: Path | None
    # The CMA-ES gain file the apps fly (gains: a file), else None (gains: default or scenario)
    gains_path: Path | None
    formation: FormationConfig
    scenario: Scenario
    safety: SafetyConfig


def _clock_rule(autopilot: AutopilotSpec, time: str) -> str | None:
    """Why this autopilot cannot fly on this clock, if it cannot."""
    if time != "lockstep":
        return None
    if autopilot.kind == "hitl":
        return "hitl needs time: realtime (a board in HITL runs on its own clock)"
    if autopilot.kind == "px4-sitl" and autopilot.firmware == "px4":
        return "PX4 SITL's own firmware needs time: realtime (it cannot join the swarm clock)"
    return None


def _fault_rule(fault: FaultSpec, autopilot: AutopilotSpec) -> str | None:
    """Why this fault cannot be injected into this drone's autopilot, if it cannot: the
    MAVLink faults are the mock firmware's MAV_CMD_INJECT_FAILURE, and a mocap blackout
    acts on the mock's own mocap."""
    if fault.kind == "mocap_blackout" and autopilot.kind != "mock":
        return f"mocap_blackout needs autopilot mock (drone {fault.drone} flies {autopilot.kind})"
    mock_firmware = autopilot.kind == "mock" or autopilot.firmware == "mock"
    if fault.kind == "link_outage" and (autopilot.kind == "hitl" or not mock_firmware):
        return f"link_outage needs the mock firmware (drone {fault.drone} flies PX4's)"
    return None


def _ref(path: Path, key: str, name: str) -> Path:
    ref = (path.parent / name).resolve()
    if not ref.is_file():
        raise ConfigError(path, key, f"no such file: {ref}")
    return ref


def _policies(path: Path, spec: RehearsalFile) -> Path:
    """The ``policies`` folder, checked as the apps will load it (a missing or broken policy
    is one line now, not four apps failing at start)."""
    assert spec.policies is not None
    folder = (path.parent / spec.policies).resolve()
    if not folder.is_dir():
        raise ConfigError(path, "policies", f"no such folder: {folder}")
    if not spec.policy:
        raise ConfigError(path, "policies", "names a policy, but policy is false")
    try:
        load_policy(folder / "position", loop="position")
    except PolicyFormatError as exc:
        raise ConfigError(path, "policies", str(exc)) from None
    return folder


def _gains(path: Path, spec: RehearsalFile) -> Path | None:
    """The ``gains`` file, checked as the apps will read it; None for ``default`` and
    ``scenario``."""
    if spec.gains in ("default", "scenario"):
        return None
    if spec.policy:
        raise ConfigError(path, "gains", "names constant gains, but policy is true")
    tuned = _ref(path, "gains", spec.gains)
    load_tuned_gains(tuned)  # ConfigError naming the gain file if it is bad
    return tuned


def load_rehearsal(path: Path | str) -> Rehearsal:
    """Load a rehearsal and every file it names (relative to it); a bare name (``p1``) is
    looked for as :func:`flightapp.config.paths.resolve` says."""
    path = resolve(path, "rehearsals")
    spec = load(RehearsalFile, path)
    graph_path = _ref(path, "graph", spec.graph)
    scenario_path = _ref(path, "scenario", spec.scenario)
    geofence_path = _ref(path, "geofence", spec.geofence)
    policies_path = None if spec.policies is None else _policies(path, spec)
    gains_path = _gains(path, spec)
    formation = load_formation(graph_path)
    if too_big := [d for d in formation.drone_ids if d > MAX_DRONE_ID]:
        rule = f"drone {too_big[0]} has no MAVLink system id (1-{MAX_DRONE_ID}) to fly with"
        raise ConfigError(path, "graph", rule)
    for k, fault in enumerate(spec.faults):
        if fault.drone not in formation.drone_ids:
            where, rule = f"faults[{k}].drone", f"drone {fault.drone} is not in the graph"
            raise ConfigError(path, where, rule)
        if fault.at_s >= spec.duration_s:
            raise ConfigError(path, f"faults[{k}].at_s", "must be within duration_s")
        if why := _fault_rule(fault, spec.autopilot_of(fault.drone)):
            raise ConfigError(path, f"faults[{k}].kind", why)
    for drone in spec.autopilots:
        if drone not in formation.drone_ids:
            raise ConfigError(path, f"autopilots[{drone}]", f"drone {drone} is not in the graph")
    for drone in formation.drone_ids:
        if why := _clock_rule(spec.autopilot_of(drone), spec.time):
            key = f"autopilots[{drone}]" if drone in spec.autopilots else "autopilot"
            raise ConfigError(path, key, why)
    return Rehearsal(
        path=path,
        spec=spec,
        graph_path=graph_path,
        scenario_path=scenario_path,
        geofence_path=geofence_path,
        policies_path=policies_path,
        gains_path=gains_path,
        formation=formation,
        scenario=load_scenario(scenario_path),
        safety=load_geofence(geofence_path),
    )
