"""Schemas of the files under ``deploy/`` (documented in ``deploy/README.md``).

Each is a plain frozen dataclass: what the loader hands the core, the simulator, the app and
the mock. The constraints are ``annotated_types`` metadata and ``__post_init__`` checks,
which :mod:`flightapp.config.loader` enforces (with pydantic, which stops there) when it
reads a file; constructing one in code runs the ``__post_init__`` checks too.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Annotated, Any, Final, Literal, TypeVar, dataclass_transform

from annotated_types import Ge, Gt, Le, Len, Lt, MaxLen, Predicate

from comms.keys import MAX_DRONE_ID
from flightapp.config.errors import FieldError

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
MAX_GAIN: Final = 1.0e6  # a control gain: beyond it the law's output overflows, not flies
GainValue = Annotated[float, Gt(0.0), Le(MAX_GAIN)]
Gain = GainValue | tuple[GainValue, GainValue, GainValue]

# --- physical bounds (summarised in README.md) --------------------------------------------
# Past these a value is a typo or an attack, not a vehicle, a lab or a flight; each keeps
# the arithmetic downstream finite and the arrays the simulator allocates small.
CONTROL_RATE_HZ: Final = 100.0  # the flight app's loop
# A formation signal faster than 5 Hz is beyond any quadrotor's position loop (of order
# 1 Hz of bandwidth), and would leave fewer than 20 steps of the 100 Hz loop per period
# (half the control rate, 50 Hz, is only where sampling breaks down altogether).
MAX_SIGNAL_HZ: Final = 5.0
MAX_EXTENT_M: Final = 10_000.0  # |coordinate|, amplitude, offset: larger than any arena
MAX_TIME_S: Final = 86_400.0  # a start, end or duration in a file: one day
# Faults, bounded alike in a file and in MAV_CMD_INJECT_FAILURE (mock_px4.failure): the
# longest one command may ask for, the longest the mock may be deaf (nothing can clear a
# link outage, so it must end on its own soon), the most the IMU's noise may be multiplied.
FAULT_DURATION_MAX_S: Final = 3600.0
LINK_OUTAGE_MAX_S: Final = 60.0
IMU_NOISE_GAIN_MAX: Final = 100.0
MAX_MASS_KG: Final = 1_000.0
MAX_GRAVITY_M_S2: Final = 30.0  # Jupiter's is 24.8
MAX_INERTIA_KG_M2: Final = 1_000.0
MAX_FORCE_N: Final = 1.0e5
MAX_SPEED_M_S: Final = 343.0  # the speed of sound
MAX_ACCEL_M_S2: Final = 1_000.0
# Simulated samples (steps × drones): the simulator records 33 float64 per drone and step,
# so 2^23 samples is 2.2 GB of arrays; a scenario that needs more is refused before any
# array is allocated (duration_s 3600 at dt_s 0.01 for 23 drones still fits).
MAX_SAMPLES: Final = 1 << 23
MAX_POLYGON_VERTICES: Final = 256
# Drones in one graph: the simulator and the trainer fly swarms this large; a flight (one
# app and one autopilot per drone) also needs MAVLink system ids, 1-250 (the rehearsal and
# the app check that). Ids are the wire's 16-bit sender ids (comms.keys.MAX_DRONE_ID).
MAX_DRONES: Final = 256

Metres = Annotated[float, Ge(-MAX_EXTENT_M), Le(MAX_EXTENT_M)]
Length = Annotated[float, Gt(0.0), Le(MAX_EXTENT_M)]
Seconds = Annotated[float, Ge(0.0), Le(MAX_TIME_S)]
Duration = Annotated[float, Gt(0.0), Le(MAX_TIME_S)]
Force = Annotated[float, Ge(0.0), Le(MAX_FORCE_N)]
_NAME = re.compile(r"^[^/\\\x00-\x1f\x7f.][^/\\\x00-\x1f\x7f]{0,63}$")
# A record's name: logs and file names carry it, so 1-64 characters, no path separator,
# no control character, not starting with a dot.
NAME_RULE: Final = (
    "must be 1-64 characters, no '/', '\\' or control character, not starting with '.'"
)


def is_name(text: str) -> bool:
    return bool(_NAME.match(text))


Name = Annotated[str, Predicate(is_name)]
# The rule each Predicate's function stands for, in the loader's one-line messages.
PREDICATE_RULES: dict[str, str] = {"is_name": NAME_RULE}
FileRef = Annotated[str, Len(1, 4096)]  # a file named in a file, relative to it


# --- graphs and formations -------------------------------------------------------------


@record
class Sine:
    amp: Metres
    freq_hz: Annotated[float, Ge(0.0), Le(MAX_SIGNAL_HZ)]
    phase_deg: float = 0.0


@record
class Axis:
    offset: Metres = 0.0
    sines: Annotated[list[Sine], MaxLen(16)] = field(default_factory=list)


AxisSpec = Metres | Axis


@record
class Path3:
    """A 3-D signal: each axis a constant or ``{offset, sines: [{amp, freq_hz, phase_deg}]}``."""

    x: AxisSpec = 0.0
    y: AxisSpec = 0.0
    z: AxisSpec = 0.0


@record
class Formation:
    leader: Path3
    offsets: Annotated[list[Path3], MaxLen(MAX_DRONES)]


@record
class GraphFile:
    name: Name
    drone_ids: Annotated[list[Annotated[int, Ge(1), Le(MAX_DRONE_ID)]], Len(1, MAX_DRONES)]
    adjacency: Annotated[list[Annotated[list[int], MaxLen(MAX_DRONES)]], MaxLen(MAX_DRONES)]
    leader_links: Annotated[list[int], MaxLen(MAX_DRONES)]
    formation: Formation


Inertia = Annotated[float, Gt(0.0), Le(MAX_INERTIA_KG_M2)]

# --- vehicles ------------------------------------------------------------------------

# The Earth's field at the surface spans about 0.22 gauss (the South Atlantic Anomaly) to
# 0.67 gauss (near the south magnetic pole); outside these it is a unit slip (µT, nT, tesla).
EARTH_FIELD_MIN_GAUSS: Final = 0.2
EARTH_FIELD_MAX_GAUSS: Final = 0.7
# The lowest dry land is the Dead Sea's shore (−430 m); the barometer's ISA form holds up to
# 11 km, and no lab flies above 9 km.
HOME_ALT_MIN_M: Final = -500.0
HOME_ALT_MAX_M: Final = 9000.0


@record
class VehicleSensors:
    """Where the world's magnetometer and barometer are (the world's sensor suite).

    The defaults are PX4's default home in both of its simulators (Zurich, 488 m above sea
    level) with jMAVSim's field there, the values the world used before this section."""

    earth_field_ned_gauss: tuple[float, float, float] = (0.21506, 0.01021, 0.42974)
    home_alt_amsl_m: Annotated[float, Ge(HOME_ALT_MIN_M), Le(HOME_ALT_MAX_M)] = 488.0

    def __post_init__(self) -> None:
        b = self.earth_field_ned_gauss
        if not all(math.isfinite(v) for v in b):
            raise FieldError("earth_field_ned_gauss", f"{list(b)}: every component must be finite")
        norm = math.sqrt(sum(v * v for v in b))
        if not EARTH_FIELD_MIN_GAUSS <= norm <= EARTH_FIELD_MAX_GAUSS:
            raise FieldError(
                "earth_field_ned_gauss",
                f"|B| = {norm:.4g} gauss is not the Earth's field ({EARTH_FIELD_MIN_GAUSS:g} to "
                f"{EARTH_FIELD_MAX_GAUSS:g} gauss at the surface; 1 gauss = 100 µT = 1e5 nT)",
            )
        h = self.home_alt_amsl_m
        if not HOME_ALT_MIN_M <= h <= HOME_ALT_MAX_M:  # the loader checks it too; code, here
            raise FieldError(
                "home_alt_amsl_m", f"{h:g} m must be in [{HOME_ALT_MIN_M:g}, {HOME_ALT_MAX_M:g}]"
            )


@record
class VehicleFile:
    name: Name
    mass_kg: Annotated[float, Gt(0.0), Le(MAX_MASS_KG)]
    inertia_kg_m2: tuple[Inertia, Inertia, Inertia]
    drag_trans_n_s_m: Annotated[float, Ge(0.0), Le(MAX_FORCE_N)]
    drag_rot_n_m_s: Annotated[float, Ge(0.0), Le(MAX_FORCE_N)]
    gravity_m_s2: Annotated[float, Gt(0.0), Le(MAX_GRAVITY_M_S2)] = 9.8
    thrust_max_n: Annotated[float, Gt(0.0), Le(MAX_FORCE_N)]
    torque_max_n_m: Vec3Positive
    motor_time_constant_s: Annotated[float, Ge(0.0), Le(0.5)] = 0.02
    arm_length_m: Annotated[float, Gt(0.0), Le(2.0)] = 0.15  # quad-X, centre to motor
    yaw_moment_per_thrust_m: Annotated[float, Gt(0.0), Le(0.2)] = 0.016
    thrust_curve: Annotated[float, Ge(0.0), Le(1.0)] = 0.0  # PX4 THR_MDL_FAC
    sensors: VehicleSensors = field(default_factory=VehicleSensors)

    def __post_init__(self) -> None:
        if self.thrust_max_n <= self.mass_kg * self.gravity_m_s2:
            raise ValueError("thrust_max_n must exceed the hover thrust mass_kg * gravity_m_s2")
        problem = inertia_problem(self.inertia_kg_m2)
        if problem:
            raise FieldError("inertia_kg_m2", problem)
        # No layout of rotors turns more than all their thrust at arm's length into a roll or
        # pitch torque, or more than thrust × yaw_moment_per_thrust_m into yaw.
        t = self.torque_max_n_m
        roll_pitch = self.thrust_max_n * self.arm_length_m
        yaw = self.thrust_max_n * self.yaw_moment_per_thrust_m
        for axis, value, bound, what in (
            (0, t[0], roll_pitch, "thrust_max_n * arm_length_m"),
            (1, t[1], roll_pitch, "thrust_max_n * arm_length_m"),
            (2, t[2], yaw, "thrust_max_n * yaw_moment_per_thrust_m"),
        ):
            if value > bound:
                raise FieldError(
                    f"torque_max_n_m[{axis}]",
                    f"{value:g} N m is more than the rotors can give ({what} = {bound:g})",
                )  # fmt: skip


def inertia_problem(j: Sequence[float]) -> str | None:
    """A rigid body's principal moments obey the triangle inequality ``J_i <= J_j + J_k``
    (``J_x + J_y = 2∫z² dm + ∫(x² + y²) dm >= J_z``); equality is a flat plate."""
    for i, axis in enumerate("xyz"):
        others = [j[k] for k in range(3) if k != i]
        if j[i] > (others[0] + others[1]) * (1.0 + 1e-9):
            a, b = ("xyz"[k] for k in range(3) if k != i)
            return (
                f"J_{axis} {j[i]:g} > J_{a} + J_{b} = {others[0] + others[1]:g}: no rigid body "
                "has such principal moments (triangle inequality)"
            )
    return None


# --- scenarios -----------------------------------------------------------------------


@record
class SineDisturbance:
    """Per drone and axis, ``sines_per_axis`` sines with amplitude U(0, amp_max),
    period U(period_min_s, period_max_s) and phase U(0, 2π), drawn from the run's seed."""

    amp_max: Force = 0.0
    period_min_s: Duration = 2.0
    period_max_s: Duration = 4.0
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
    drones: Annotated[list[Annotated[int, Ge(1)]], Len(1, MAX_DRONES)]
    start_s: Seconds
    end_s: Duration
    delta_kg: Annotated[float, Ge(-MAX_MASS_KG), Le(MAX_MASS_KG)]

    def __post_init__(self) -> None:
        if self.end_s <= self.start_s:
            raise ValueError("end_s must be > start_s")


@record
class Initial:
    """Start at the formation (``η_d(0) + v_i(0)``) plus a seeded offset of at most
    ``spread_m``; at rest, or moving with the reference when ``match_reference_velocity``."""

    spread_m: Annotated[float, Ge(0.0), Le(MAX_EXTENT_M)] = 0.0
    match_reference_velocity: bool = True


@record
class Smc:
    k1: Gain
    k2: Gain
    k3: Gain
    k4: Gain
    sign_boundary: Annotated[float, Ge(0.0), Le(MAX_GAIN)] = 0.05


@dataclass(frozen=True, kw_only=True)
class TunedGainsFile:
    """The gains of a CMA-ES result file; its other keys (history, command) are provenance."""

    __pydantic_config__ = {**STRICT, "extra": "ignore"}  # noqa: RUF012
    k1: Gain
    k2: Gain
    k3: Gain
    k4: Gain
    sign_boundary: Annotated[float, Ge(0.0), Le(MAX_GAIN)]


@record
class Ftdo:
    omega: tuple[GainValue, GainValue, GainValue] = (4.0, 4.0, 4.0)
    switch_threshold: GainValue = 0.5


PidGain = Annotated[float, Ge(0.0), Le(MAX_GAIN)]
Triple = tuple[PidGain, PidGain, PidGain]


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
    accel_limit_m_s2: Annotated[float, Gt(0.0), Le(MAX_ACCEL_M_S2)] = 9.8
    tilt_max_deg: Annotated[float, Gt(0.0), Lt(90.0)] = 60.0
    # relative to the scenario; default deploy/policies/position
    position_policy: FileRef | None = None
    # PX4 MPC_XY_VEL_MAX default; the paper flew with 3
    speed_max_m_s: Annotated[float, Gt(0.0), Le(MAX_SPEED_M_S)] = 12.0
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
    start_s: Seconds
    # (the mock's own commands fault 'until cleared' with a longer one; a file may not)
    duration_s: Annotated[float, Gt(0.0), Le(FAULT_DURATION_MAX_S)]
    magnitude: Annotated[float, Ge(0.0), Le(IMU_NOISE_GAIN_MAX)] = 1.0
    motor: Annotated[int, Ge(1), Le(4)] = 1

    def __post_init__(self) -> None:
        if self.kind == "thrust_loss" and self.magnitude > 1.0:
            raise ValueError("magnitude of a thrust_loss must be <= 1 (a fraction of thrust)")


@record
class FanSpec:
    """A lab fan for the mock autopilot (see ``flightapp.model.disturbances.FanField``)."""

    position_m: tuple[Metres, Metres, Metres]
    direction: tuple[Metres, Metres]
    force_n: Force
    width_m: Length = 0.5
    reach_m: Length = 3.0

    def __post_init__(self) -> None:
        if self.direction[0] == 0.0 and self.direction[1] == 0.0:
            raise ValueError("direction must not be (0, 0)")


@record
class SuspendedMassSpec:
    """A weight on an elastic rope released under ``drone`` at ``start_s`` (mock only)."""

    drone: Annotated[int, Ge(1)]
    mass_kg: Annotated[float, Gt(0.0), Le(MAX_MASS_KG)]
    start_s: Seconds
    # A rope stiffer than half the control rate oscillates faster than any loop sees.
    stiffness_hz: Annotated[float, Gt(0.0), Le(CONTROL_RATE_HZ / 2)] = 2.0
    damping: Annotated[float, Gt(0.0), Le(1.0)] = 0.2


# HIL_GPS (mock-px4 --hil-sitl): no faster than PX4's GPS drivers publish (50 Hz), no
# slower than EKF2's GPS checks tolerate; an accuracy from a centimetre (RTK) to 100 m.
GPS_RATE_MIN_HZ: Final = 1.0
GPS_RATE_MAX_HZ: Final = 50.0
GpsAccuracy = Annotated[float, Ge(0.01), Le(100.0)]


@record
class HilGps:
    """HIL_GPS to each vehicle's PX4 at ``rate_hz`` (on the 4 ms step nearest each due
    time), with this accuracy (PX4 reads ``eph``/``epv`` as cm of accuracy) and number of
    satellites. Outdoors only: indoors the mocap feeds PX4 vision instead (no section)."""

    rate_hz: Annotated[float, Ge(GPS_RATE_MIN_HZ), Le(GPS_RATE_MAX_HZ)] = 5.0
    eph_m: GpsAccuracy = 0.3
    epv_m: GpsAccuracy = 0.4
    satellites: Annotated[int, Ge(0), Le(50)] = 10

    def __post_init__(self) -> None:  # the loader checks them too; code, here
        if not GPS_RATE_MIN_HZ <= self.rate_hz <= GPS_RATE_MAX_HZ:
            raise FieldError(
                "rate_hz", f"{self.rate_hz:g} Hz must be in [{GPS_RATE_MIN_HZ:g}, "
                f"{GPS_RATE_MAX_HZ:g}]",
            )  # fmt: skip
        for key, value in (("eph_m", self.eph_m), ("epv_m", self.epv_m)):
            if not 0.01 <= value <= 100.0:
                raise FieldError(key, f"{value:g} m must be in [0.01, 100]")
        if not 0 <= self.satellites <= 50:
            raise FieldError("satellites", f"{self.satellites} must be in [0, 50]")


@record
class ScenarioFile:
    name: Name
    graph: FileRef
    vehicle: FileRef
    duration_s: Annotated[float, Gt(0.0), Le(3600.0)]
    dt_s: Annotated[float, Gt(0.0), Le(0.1)]
    attitude_substeps: Annotated[int, Ge(1), Le(20)] = 1
    neighbour_u: Literal["delayed"] = "delayed"
    initial: Initial = Initial()
    disturbances: Disturbances = Disturbances()
    mass_changes: Annotated[list[MassChange], MaxLen(256)] = field(default_factory=list)
    faults: Annotated[list[Fault], MaxLen(256)] = field(default_factory=list)
    fans: Annotated[list[FanSpec], MaxLen(64)] = field(default_factory=list)
    fan_turbulence: Annotated[float, Ge(0.0), Le(1.0)] = 0.2
    suspended_masses: Annotated[list[SuspendedMassSpec], MaxLen(64)] = field(default_factory=list)
    control: Control
    hil_gps: HilGps | None = None  # none: no HIL_GPS (indoors, the mocap feeds vision)
    metrics: Metrics = Metrics()


# --- safety (deploy/geofence.yaml) ---------------------------------------------------------


@record
class BoxFence:
    x_m: tuple[Metres, Metres]
    y_m: tuple[Metres, Metres]

    def __post_init__(self) -> None:
        for key, (lo, hi) in (("x_m", self.x_m), ("y_m", self.y_m)):
            if not lo < hi:
                raise FieldError(key, f"must be [min, max] with min < max, not [{lo:g}, {hi:g}]")


@record
class Limits:
    """The paper's flight envelope (Section 6): 3 m/s, 2 g, tilt π/3."""

    speed_max_m_s: Annotated[float, Gt(0.0), Le(MAX_SPEED_M_S)] = 3.0
    accel_max_m_s2: Annotated[float, Gt(0.0), Le(MAX_ACCEL_M_S2)] = 19.6
    tilt_max_deg: Annotated[float, Gt(0.0), Lt(90.0)] = 60.0


@record
class NeighbourPolicy:
    """A neighbour stale for ``hold_after_s``: hold in place; still gone after ``land_after_s``
    of holding: land. If it returns while holding, the formation resumes."""

    stale_after_s: Duration = 0.3
    land_after_s: Duration = 5.0


@record
class GeofenceFile:
    name: Name
    box: BoxFence | None = None
    polygon_m: Annotated[list[tuple[Metres, Metres]], MaxLen(MAX_POLYGON_VERTICES)] | None = None
    floor_m: Metres = 0.0
    ceiling_m: Annotated[float, Gt(0.0), Le(MAX_EXTENT_M)]
    margin_m: Annotated[float, Ge(0.0), Le(MAX_EXTENT_M)] = 0.3
    brake_accel_m_s2: Annotated[float, Gt(0.0), Le(MAX_ACCEL_M_S2)] = 3.0
    action: Literal["hold", "land"] = "hold"
    limits: Limits = Limits()
    mocap_timeout_s: Duration = 0.5
    neighbours: NeighbourPolicy = NeighbourPolicy()

    def __post_init__(self) -> None:
        if (self.box is None) == (self.polygon_m is None):  # blame the one to drop, or add
            key = "box" if self.box is None else "polygon_m"
            raise FieldError(key, "give exactly one of box or polygon_m")
        if self.polygon_m is not None:
            problem = polygon_problem(self.polygon_m)
            if problem:
                raise FieldError("polygon_m", problem)
        if not self.ceiling_m > self.floor_m:
            raise FieldError(
                "ceiling_m", f"must be above floor_m ({self.ceiling_m:g} <= {self.floor_m:g})"
            )
        if self.ceiling_m - self.floor_m <= 2 * self.margin_m:
            raise FieldError("margin_m", "leaves no room between floor_m and ceiling_m")
        if self.box is not None:
            for key, (lo, hi) in (("x_m", self.box.x_m), ("y_m", self.box.y_m)):
                if hi - lo <= 2 * self.margin_m:
                    raise FieldError("margin_m", f"leaves no room inside box.{key}")


def _cross(o: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> float:
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


def _on_segment(p: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> bool:
    """``p``, collinear with ``a b``, lies within the segment's bounding box."""
    in_x = min(a[0], b[0]) <= p[0] <= max(a[0], b[0])
    return in_x and min(a[1], b[1]) <= p[1] <= max(a[1], b[1])


def _segments_meet(
    a: tuple[float, float], b: tuple[float, float], c: tuple[float, float], d: tuple[float, float]
) -> bool:
    d1, d2, d3, d4 = _cross(c, d, a), _cross(c, d, b), _cross(a, b, c), _cross(a, b, d)
    if ((d1 > 0) != (d2 > 0)) and ((d3 > 0) != (d4 > 0)) and 0 not in (d1, d2, d3, d4):
        return True
    return (
        (d1 == 0 and _on_segment(a, c, d))
        or (d2 == 0 and _on_segment(b, c, d))
        or (d3 == 0 and _on_segment(c, a, b))
        or (d4 == 0 and _on_segment(d, a, b))
    )


def polygon_problem(points: Sequence[tuple[float, float]]) -> str | None:
    """Why ``points`` is not a simple polygon with area (``None`` when it is): fewer than 3
    vertices, a vertex given twice (the polygon closes itself: do not repeat the first),
    two edges that cross or touch, or no area."""
    pts = [(float(x), float(y)) for x, y in points]
    n = len(pts)
    if n < 3:
        return "needs at least 3 vertices"
    seen: dict[tuple[float, float], int] = {}
    for i, p in enumerate(pts):
        if p in seen:
            hint = " (the polygon closes itself)" if seen[p] == 0 and i == n - 1 else ""
            return f"vertex {i} {list(p)} repeats vertex {seen[p]}{hint}"
        seen[p] = i
    if all(_cross(pts[0], pts[1], p) == 0 for p in pts[2:]):
        return "has no area (its vertices are on one line)"
    for i in range(n):
        a, b = pts[i], pts[(i + 1) % n]
        for j in range(i + 1, n):
            c, d = pts[j], pts[(j + 1) % n]
            if j == i + 1 or (i == 0 and j == n - 1):
                # Adjacent edges share a vertex; they must not fold back onto each other.
                shared, other, far = (b, a, d) if j == i + 1 else (a, b, c)
                if _cross(shared, other, far) == 0 and _on_segment(far, shared, other):
                    return f"edges {i} and {j} overlap: the polygon must be simple"
                if _cross(shared, other, far) == 0 and _on_segment(other, shared, far):
                    return f"edges {i} and {j} overlap: the polygon must be simple"
                continue
            if _segments_meet(a, b, c, d):
                return f"edges {i} and {j} cross or touch: the polygon must be simple"
    area = 0.5 * math.fsum(
        pts[k][0] * pts[(k + 1) % n][1] - pts[(k + 1) % n][0] * pts[k][1] for k in range(n)
    )
    if abs(area) < 1e-6:
        return "has no area"
    return None
