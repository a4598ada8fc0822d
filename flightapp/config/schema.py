"""Schemas of the files under ``deploy/`` (documented in ``deploy/README.md``).

Each is a plain frozen dataclass: what the loader hands the core, the simulator, the app and
the mock. The constraints are ``annotated_types`` metadata and ``__post_init__`` checks,
which :mod:`flightapp.config.loader` enforces (with pydantic, which stops there) when it
reads a file; constructing one in code runs the ``__post_init__`` checks too.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Annotated, Any, Literal, TypeVar, dataclass_transform

from annotated_types import Ge, Gt, Le, Len, Lt, MaxLen

T = TypeVar("T")
# How the loader validates every schema below: unknown keys, NaN and ±inf are rejected.
STRICT: dict[str, Any] = {"extra": "forbid", "allow_inf_nan": False, "strict": False}


@dataclass_transform(kw_only_default=True, frozen_default=True, field_specifiers=(field,))
def record(cls: type[T]) -> type[T]:
    """A schema: a frozen, keyword-only dataclass that the loader validates with
    :data:`STRICT` (pydantic reads ``__pydantic_config__`` off a plain dataclass)."""
    setattr(cls, "__pydantic_config__", STRICT)  # noqa: B010 (not a field, so not typed)
    return dataclass(frozen=True, kw_only=True)(cls)


Positive = Annotated[float, Gt(0.0)]
NonNegative = Annotated[float, Ge(0.0)]
Vec3Positive = tuple[Positive, Positive, Positive]
Gain = Positive | Vec3Positive


# --- graphs and formations -------------------------------------------------------------


@record
class Sine:
    amp: float
    freq_hz: NonNegative
    phase_deg: float = 0.0


@record
class Axis:
    offset: float = 0.0
    sines: Annotated[list[Sine], MaxLen(16)] = field(default_factory=list)


AxisSpec = float | Axis


@record
class Path3:
    """A 3-D signal: each axis a constant or ``{offset, sines: [{amp, freq_hz, phase_deg}]}``."""

    x: AxisSpec = 0.0
    y: AxisSpec = 0.0
    z: AxisSpec = 0.0


@record
class Formation:
    leader: Path3
    offsets: list[Path3]


@record
class GraphFile:
    name: str
    drone_ids: Annotated[list[Annotated[int, Ge(1), Le(255)]], Len(1, 64)]
    adjacency: list[list[int]]
    leader_links: list[int]
    formation: Formation


# --- vehicles ------------------------------------------------------------------------


@record
class VehicleFile:
    name: str
    mass_kg: Positive
    inertia_kg_m2: Vec3Positive
    drag_trans_n_s_m: NonNegative
    drag_rot_n_m_s: NonNegative
    gravity_m_s2: Positive = 9.8
    thrust_max_n: Positive
    torque_max_n_m: Vec3Positive
    motor_time_constant_s: Annotated[float, Ge(0.0), Le(0.5)] = 0.02
    arm_length_m: Annotated[float, Gt(0.0), Le(2.0)] = 0.15  # quad-X, centre to motor
    yaw_moment_per_thrust_m: Annotated[float, Gt(0.0), Le(0.2)] = 0.016
    thrust_curve: Annotated[float, Ge(0.0), Le(1.0)] = 0.0  # PX4 THR_MDL_FAC

    def __post_init__(self) -> None:
        if self.thrust_max_n <= self.mass_kg * self.gravity_m_s2:
            raise ValueError("thrust_max_n must exceed the hover thrust mass_kg * gravity_m_s2")


# --- scenarios -----------------------------------------------------------------------


@record
class SineDisturbance:
    """Per drone and axis, ``sines_per_axis`` sines with amplitude U(0, amp_max),
    period U(period_min_s, period_max_s) and phase U(0, 2π), drawn from the run's seed."""

    amp_max: NonNegative = 0.0
    period_min_s: Positive = 2.0
    period_max_s: Positive = 4.0
    sines_per_axis: Annotated[int, Ge(1), Le(8)] = 1

    def __post_init__(self) -> None:
        if self.period_min_s > self.period_max_s:
            raise ValueError("period_min_s must be <= period_max_s")


@record
class Disturbances:
    force_n: SineDisturbance = SineDisturbance()
    torque_n_m: SineDisturbance = SineDisturbance()


@record
class MassChange:
    drones: Annotated[list[Annotated[int, Ge(1)]], Len(1)]
    start_s: NonNegative
    end_s: Positive
    delta_kg: float

    def __post_init__(self) -> None:
        if self.end_s <= self.start_s:
            raise ValueError("end_s must be > start_s")


@record
class Initial:
    """Start at the formation (``η_d(0) + v_i(0)``) plus a seeded offset of at most
    ``spread_m``; at rest, or moving with the reference when ``match_reference_velocity``."""

    spread_m: NonNegative = 0.0
    match_reference_velocity: bool = True


@record
class Smc:
    k1: Gain
    k2: Gain
    k3: Gain
    k4: Gain
    sign_boundary: NonNegative = 0.05


@record
class Ftdo:
    omega: Vec3Positive = (4.0, 4.0, 4.0)
    switch_threshold: Positive = 0.5


Triple = tuple[NonNegative, NonNegative, NonNegative]


@record
class PositionPid:
    pos_p: Triple = (0.95, 0.95, 1.0)
    vel_p: Triple = (1.8, 1.8, 4.0)
    vel_i: Triple = (0.4, 0.4, 2.0)
    vel_d: Triple = (0.2, 0.2, 0.0)


@record
class AttitudePid:
    att_p: Triple = (6.5, 6.5, 2.8)
    rate_p: Triple = (20.0, 20.0, 10.0)
    rate_i: Triple = (5.0, 5.0, 2.0)
    rate_d: Triple = (0.2, 0.2, 0.0)


@record
class Pid:
    position: PositionPid = PositionPid()
    attitude: AttitudePid = AttitudePid()


@record
class Control:
    translational: Smc
    attitude: Smc
    translational_ftdo: Ftdo = Ftdo()
    attitude_ftdo: Ftdo = Ftdo(omega=(3.5, 3.4, 4.0))
    accel_limit_m_s2: Positive = 9.8
    tilt_max_deg: Annotated[float, Gt(0.0), Lt(90.0)] = 60.0
    position_policy: str | None = None  # relative to the scenario; default deploy/policies/position
    speed_max_m_s: Positive = 12.0  # PX4 MPC_XY_VEL_MAX default; the paper flew with 3
    pid: Pid = Pid()


@record
class Metrics:
    settle_threshold_m: Positive = 0.1


FaultKind = Literal["link_outage", "imu_freeze", "imu_noise", "mocap_dropout", "thrust_loss"]


@record
class Fault:
    """A fault the mock autopilot injects for ``duration_s`` from ``start_s`` (mock time).

    ``link_outage``: no MAVLink in or out. ``imu_freeze``: HIGHRES_IMU repeats its last
    sample. ``imu_noise``: HIGHRES_IMU noise × ``magnitude``. ``mocap_dropout``: vision for
    this drone is lost (incoming and internal). ``thrust_loss``: motor ``motor`` (PX4's
    quad-X numbering, 1..4) delivers ``1 - magnitude`` of its commanded thrust, so the
    vehicle loses lift and gains a roll, pitch and yaw torque that its attitude loop must fight.
    """

    kind: FaultKind
    drone: Annotated[int, Ge(1)]
    start_s: NonNegative
    duration_s: Positive
    magnitude: NonNegative = 1.0
    motor: Annotated[int, Ge(1), Le(4)] = 1

    def __post_init__(self) -> None:
        if self.kind == "thrust_loss" and self.magnitude > 1.0:
            raise ValueError("magnitude of a thrust_loss must be <= 1 (a fraction of thrust)")


@record
class FanSpec:
    """A lab fan for the mock autopilot (see ``flightapp.model.disturbances.FanField``)."""

    position_m: tuple[float, float, float]
    direction: tuple[float, float]
    force_n: NonNegative
    width_m: Positive = 0.5
    reach_m: Positive = 3.0

    def __post_init__(self) -> None:
        if self.direction[0] == 0.0 and self.direction[1] == 0.0:
            raise ValueError("direction must not be (0, 0)")


@record
class SuspendedMassSpec:
    """A weight on an elastic rope released under ``drone`` at ``start_s`` (mock only)."""

    drone: Annotated[int, Ge(1)]
    mass_kg: Positive
    start_s: NonNegative
    stiffness_hz: Positive = 2.0
    damping: Annotated[float, Gt(0.0), Le(1.0)] = 0.2


@record
class ScenarioFile:
    name: str
    graph: str
    vehicle: str
    duration_s: Annotated[float, Gt(0.0), Le(3600.0)]
    dt_s: Annotated[float, Gt(0.0), Le(0.1)]
    attitude_substeps: Annotated[int, Ge(1), Le(20)] = 1
    neighbour_u: Literal["delayed"] = "delayed"
    initial: Initial = Initial()
    disturbances: Disturbances = Disturbances()
    mass_changes: list[MassChange] = field(default_factory=list)
    faults: list[Fault] = field(default_factory=list)
    fans: list[FanSpec] = field(default_factory=list)
    fan_turbulence: Annotated[float, Ge(0.0), Le(1.0)] = 0.2
    suspended_masses: list[SuspendedMassSpec] = field(default_factory=list)
    control: Control
    metrics: Metrics = Metrics()


# --- safety (deploy/geofence.yaml) ---------------------------------------------------------


@record
class BoxFence:
    x_m: tuple[float, float]
    y_m: tuple[float, float]

    def __post_init__(self) -> None:
        if not (self.x_m[0] < self.x_m[1] and self.y_m[0] < self.y_m[1]):
            raise ValueError("each of x_m, y_m must be [min, max] with min < max")


@record
class Limits:
    """The paper's flight envelope (Section 6): 3 m/s, 2 g, tilt π/3."""

    speed_max_m_s: Positive = 3.0
    accel_max_m_s2: Positive = 19.6
    tilt_max_deg: Annotated[float, Gt(0.0), Lt(90.0)] = 60.0


@record
class NeighbourPolicy:
    """A neighbour stale for ``hold_after_s``: hold in place; still gone after ``land_after_s``
    of holding: land. If it returns while holding, the formation resumes."""

    stale_after_s: Positive = 0.3
    land_after_s: Positive = 5.0


@record
class GeofenceFile:
    name: str
    box: BoxFence | None = None
    polygon_m: list[tuple[float, float]] | None = None
    floor_m: float = 0.0
    ceiling_m: Positive
    margin_m: NonNegative = 0.3
    brake_accel_m_s2: Positive = 3.0
    action: Literal["hold", "land"] = "hold"
    limits: Limits = Limits()
    mocap_timeout_s: Positive = 0.5
    neighbours: NeighbourPolicy = NeighbourPolicy()

    def __post_init__(self) -> None:
        if (self.box is None) == (self.polygon_m is None):
            raise ValueError("give exactly one of box or polygon_m")
        if self.polygon_m is not None and len(self.polygon_m) < 3:
            raise ValueError("polygon_m needs at least 3 vertices")
