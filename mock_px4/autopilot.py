"""PX4-like flight logic of the mock autopilot: modes, arming, failsafes, parameters.

Pure and clock-driven (the caller passes ``now_s``): no sockets, no MAVLink. The MAVLink
endpoint turns messages into calls here and sends what :class:`FlightLogic` reports; the
physics loop asks :meth:`FlightLogic.guidance` what to fly. Positions are in the plant's
world frame (ENU, z up) relative to home; the endpoint converts at the boundary.

Behaviour follows PX4 where a companion app or a ground station can tell the difference:
custom-mode encoding, COMMAND_ACK results, refusal to arm without a local position,
refusal of OFFBOARD without a setpoint stream, offboard loss after ``COM_OF_LOSS_T`` →
``COM_OBL_RC_ACT``, geofence → ``GF_ACTION``, loss of the vision position in flight →
land, and auto-disarm on the ground.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum, IntEnum

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


class MavResult(IntEnum):
    """MAV_RESULT values used in COMMAND_ACK."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4


class Mode(Enum):
    """PX4 modes the mock implements, with their ``(main, sub)`` custom-mode numbers."""

    POSCTL = (3, 0)
    AUTO_TAKEOFF = (4, 2)
    AUTO_LOITER = (4, 3)
    AUTO_LAND = (4, 6)
    OFFBOARD = (6, 0)

    @property
    def custom_mode(self) -> int:
        """PX4 ``custom_mode = main << 16 | sub << 24``."""
        main, sub = self.value
        return (main << 16) | (sub << 24)

    @staticmethod
    def from_numbers(main: int, sub: int) -> Mode | None:
        for mode in Mode:
            if mode.value == (main, sub) or (mode.value[0] == main and main != 4 and sub == 0):
                return mode
        return None


class LandedState(IntEnum):
    """MAV_LANDED_STATE."""

    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


# Parameters under PX4's names, with PX4's defaults where the mock uses them.
DEFAULT_PARAMS: dict[str, float] = {
    "COM_OF_LOSS_T": 1.0,  # s without offboard setpoints before the failsafe
    # 0 position, 1 altitude, 2 manual, 3 return, 4 land, 5 hold, 6 terminate, 7 disarm
    "COM_OBL_RC_ACT": 0.0,
    "GF_ACTION": 1.0,  # 0 none, 1 warning, 2 hold, 3 return, 4 terminate, 5 land
    "GF_MAX_HOR_DIST": 0.0,  # m from home, 0 = off
    "GF_MAX_VER_DIST": 0.0,  # m above home, 0 = off
    "MIS_TAKEOFF_ALT": 2.5,  # m
    "MPC_THR_HOVER": 0.5,  # hover thrust fraction
    "MPC_TKO_SPEED": 1.5,  # m/s climb in takeoff
    "MPC_LAND_SPEED": 0.7,  # m/s descent in land
    "COM_DISARM_LAND": 2.0,  # s on the ground after landing before auto-disarm
    "COM_DISARM_PRFLT": 10.0,  # s armed on the ground without takeoff before auto-disarm
    "COM_POS_FS_DELAY": 1.0,  # s without a position estimate before the failsafe
    "EKF2_EV_CTRL": 15.0,  # vision fusion bitmask (horizontal, vertical, velocity, yaw)
    "EKF2_EV_DELAY": 0.0,  # ms vision delay
    "SYS_FAILURE_EN": 0.0,  # 1 enables MAV_CMD_INJECT_FAILURE (PX4: off by default)
}
PARAM_RANGES: dict[str, tuple[float, float]] = {
    "COM_OF_LOSS_T": (0.0, 60.0),
    "COM_OBL_RC_ACT": (0.0, 7.0),
    "GF_ACTION": (0.0, 5.0),
    "GF_MAX_HOR_DIST": (0.0, 10000.0),
    "GF_MAX_VER_DIST": (0.0, 10000.0),
    "MIS_TAKEOFF_ALT": (0.0, 100.0),
    "MPC_THR_HOVER": (0.1, 0.8),
    "MPC_TKO_SPEED": (0.1, 5.0),
    "MPC_LAND_SPEED": (0.1, 3.0),
    "COM_DISARM_LAND": (-1.0, 20.0),
    "COM_DISARM_PRFLT": (-1.0, 1000.0),
    "COM_POS_FS_DELAY": (0.0, 60.0),
    "EKF2_EV_CTRL": (0.0, 15.0),
    "EKF2_EV_DELAY": (0.0, 300.0),
    "SYS_FAILURE_EN": (0.0, 1.0),
}
# PX4's INT32 parameters (an enum, a bitmask or a boolean): whole numbers only.
PARAM_INTEGER = frozenset({"COM_OBL_RC_ACT", "GF_ACTION", "EKF2_EV_CTRL", "SYS_FAILURE_EN"})
POSITION_VALID_S = 0.5  # vision older than this: no local position (EKF2 fusion timeout)
TOUCHDOWN_ALT_M = 0.05
TOUCHDOWN_SPEED_M_S = 0.2
TOUCHDOWN_HOLD_S = 0.3
SETPOINT_STREAM_MIN = 2  # setpoints within COM_OF_LOSS_T needed to accept OFFBOARD


class GuidanceKind(Enum):
    MOTORS_OFF = "motors_off"
    HOLD = "hold"  # position hold at ``target_pos``
    TAKEOFF = "takeoff"  # climb to ``target_pos`` at the takeoff speed
    LAND = "land"  # descend at the land speed above ``target_pos`` (x, y)
    DESCEND = "descend"  # no position: level, slightly below hover thrust
    ATTITUDE = "attitude"  # offboard attitude + thrust
    POSITION = "position"  # offboard position / velocity


@dataclass(frozen=True)
class Guidance:
    """What the physics loop should fly now."""

    kind: GuidanceKind
    target_pos: Array | None = None  # m, ENU relative to home
    target_vel: Array | None = None  # m/s, ENU
    attitude_rho: Array | None = None  # Euler ZYX, ENU/FLU
    thrust_frac: float = 0.0  # 0..1 of the maximum thrust
    climb_speed_m_s: float = 0.0


@dataclass
class OffboardSetpoint:
    time_s: float
    kind: GuidanceKind  # ATTITUDE or POSITION
    attitude_rho: Array | None = None
    thrust_frac: float = 0.0
    pos: Array | None = None
    vel: Array | None = None


@dataclass
class Event:
    """Something a log or a ground station should hear about (STATUSTEXT material)."""

    time_s: float
    text: str


@dataclass
class FlightLogic:
    """The mock's PX4 commander: call the ``command_*`` methods and :meth:`update` with the
    clock and the vehicle's state; read :attr:`mode`, :attr:`armed`, :attr:`landed`."""

    params: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_PARAMS))
    mode: Mode = Mode.POSCTL
    armed: bool = False
    landed: LandedState = LandedState.ON_GROUND
    events: list[Event] = field(default_factory=list)
    last_vision_s: float = -math.inf
    armed_at_s: float = -math.inf
    touchdown_since_s: float | None = None
    landed_since_s: float = 0.0
    hold_pos: Array = field(default_factory=lambda: np.zeros(3))
    takeoff_target: Array = field(default_factory=lambda: np.zeros(3))
    setpoint: OffboardSetpoint | None = None
    setpoint_times: list[float] = field(default_factory=list)
    position_lost: bool = False
    fence_breached: bool = False

    # --- inputs -------------------------------------------------------------------------

    def vision_received(self, now_s: float) -> None:
        self.last_vision_s = now_s

    def position_valid(self, now_s: float) -> bool:
        """EKF2 has a local position while vision fusion is on and vision data is fresh."""
        fusing = int(self.params["EKF2_EV_CTRL"]) & 0b11 != 0
        return fusing and now_s - self.last_vision_s <= POSITION_VALID_S

    def offboard_setpoint(self, sp: OffboardSetpoint) -> None:
        self.setpoint = sp
        self.setpoint_times = [t for t in self.setpoint_times if sp.time_s - t <= 1.0] + [sp.time_s]

    def _setpoint_stream_ok(self, now_s: float) -> bool:
        window = self.params["COM_OF_LOSS_T"]
        recent = [t for t in self.setpoint_times if now_s - t <= max(window, 0.5)]
        return len(recent) >= SETPOINT_STREAM_MIN

    # --- commands (each returns the MAV_RESULT of its COMMAND_ACK) ---------------------------

    def can_arm(self, now_s: float) -> bool:
        """PX4's pre-arm checks that the mock models: a local position, on the ground."""
        return self.position_valid(now_s) and self.landed == LandedState.ON_GROUND

    def command_arm(self, now_s: float, arm: bool, force: bool = False) -> MavResult:
        if not arm:
            if self.armed and self.landed != LandedState.ON_GROUND and not force:
                return MavResult.DENIED  # PX4 refuses to disarm in flight unless forced
            self._disarm(now_s, "disarmed by command")
            return MavResult.ACCEPTED
        if self.armed:
            return MavResult.ACCEPTED
        if not self.can_arm(now_s) and not force:
            self._event(
                now_s,
                "arming denied: no local position"
                if not self.position_valid(now_s)
                else "arming denied",
            )
            return MavResult.DENIED
        self.armed, self.armed_at_s = True, now_s
        self._event(now_s, "armed")
        return MavResult.ACCEPTED

    def command_takeoff(self, now_s: float, pos: Array, altitude_m: float | None) -> MavResult:
        if not self.armed:
            return MavResult.DENIED
        if not self.position_valid(now_s):
            return MavResult.TEMPORARILY_REJECTED
        alt = (
            altitude_m
            if altitude_m is not None and math.isfinite(altitude_m)
            else self.params["MIS_TAKEOFF_ALT"]
        )
        self.takeoff_target = np.array([pos[0], pos[1], max(alt, 0.5)])
        self._set_mode(now_s, Mode.AUTO_TAKEOFF)
        self.landed = LandedState.TAKEOFF
        return MavResult.ACCEPTED

    def command_land(self, now_s: float, pos: Array) -> MavResult:
        if not self.armed:
            return MavResult.DENIED
        self.hold_pos = np.array(pos, dtype=np.float64)
        self._set_mode(now_s, Mode.AUTO_LAND)
        return MavResult.ACCEPTED

    def command_set_mode(self, now_s: float, mode: Mode | None, pos: Array) -> MavResult:
        if mode is None:
            return MavResult.UNSUPPORTED
        if mode is Mode.OFFBOARD and not self._setpoint_stream_ok(now_s):
            self._event(now_s, "offboard denied: no setpoint stream")
            return MavResult.DENIED
        needs_position = mode in (Mode.POSCTL, Mode.AUTO_LOITER, Mode.AUTO_TAKEOFF)
        if needs_position and not self.position_valid(now_s) and self.armed:
            return MavResult.DENIED
        if mode is Mode.AUTO_TAKEOFF:
            return self.command_takeoff(now_s, pos, None)
        if mode is Mode.AUTO_LAND:
            return self.command_land(now_s, pos)
        self.hold_pos = np.array(pos, dtype=np.float64)
        self._set_mode(now_s, mode)
        return MavResult.ACCEPTED

    # --- the clock ----------------------------------------------------------------------

    def update(self, now_s: float, pos: Array, vel: Array) -> None:
        """Advance the commander: landing detection, auto-disarm and failsafes.

        ``pos``/``vel`` are the autopilot's own estimate (from vision), ENU from home.
        """
        self._detect_landing(now_s, pos, vel)
        if not self.armed:
            return
        if self.landed == LandedState.ON_GROUND:
            self._auto_disarm(now_s)
            return
        self._check_takeoff_done(now_s, pos)
        self._check_position_loss(now_s, pos)
        self._check_offboard_loss(now_s, pos)
        self._check_geofence(now_s, pos)

    def _detect_landing(self, now_s: float, pos: Array, vel: Array) -> None:
        if not self.armed:
            self.landed = LandedState.ON_GROUND
            return
        low = pos[2] < TOUCHDOWN_ALT_M and abs(vel[2]) < TOUCHDOWN_SPEED_M_S
        descending = self.mode is Mode.AUTO_LAND or self.position_lost
        if self.landed in (LandedState.IN_AIR, LandedState.LANDING) and low and descending:
            if self.touchdown_since_s is None:
                self.touchdown_since_s = now_s
            elif now_s - self.touchdown_since_s >= TOUCHDOWN_HOLD_S:
                self.landed, self.landed_since_s = LandedState.ON_GROUND, now_s
                self._event(now_s, "landing detected")
        else:
            self.touchdown_since_s = None
        if self.landed == LandedState.IN_AIR and self.mode is Mode.AUTO_LAND:
            self.landed = LandedState.LANDING
        if (
            self.landed == LandedState.ON_GROUND
            and pos[2] > 0.2
            and self.mode is not Mode.AUTO_LAND
        ):
            self.landed = LandedState.IN_AIR  # lifted off under offboard or hold

    def _auto_disarm(self, now_s: float) -> None:
        since_land = now_s - self.landed_since_s
        after_land = self.params["COM_DISARM_LAND"]
        if self.landed_since_s > self.armed_at_s and after_land >= 0 and since_land >= after_land:
            self._disarm(now_s, "auto-disarm after landing")
        preflight = self.params["COM_DISARM_PRFLT"]
        if (
            self.landed_since_s <= self.armed_at_s
            and preflight >= 0
            and now_s - self.armed_at_s >= preflight
        ):
            self._disarm(now_s, "auto-disarm: no takeoff")

    def _check_takeoff_done(self, now_s: float, pos: Array) -> None:
        if self.mode is Mode.AUTO_TAKEOFF:
            self.landed = LandedState.IN_AIR if pos[2] > 0.2 else LandedState.TAKEOFF
            if abs(pos[2] - self.takeoff_target[2]) < 0.1:
                self.hold_pos = self.takeoff_target.copy()
                self._set_mode(now_s, Mode.AUTO_LOITER)

    def _check_position_loss(self, now_s: float, pos: Array) -> None:
        lost = now_s - self.last_vision_s > POSITION_VALID_S + self.params["COM_POS_FS_DELAY"]
        if lost and not self.position_lost and self._needs_position():
            self.position_lost = True
            self._event(now_s, "failsafe: no local position, landing")
            self._set_mode(now_s, Mode.AUTO_LAND)
        elif not lost:
            self.position_lost = False

    def _needs_position(self) -> bool:
        """Whether the mode flown needs a local position: all but OFFBOARD on attitude
        setpoints. PX4 requires of OFFBOARD only an attitude, rates and the setpoint stream
        (commander's mode requirements), and its offboard check drops the mode for a lost
        position only under position or velocity setpoints; the hold, land and takeoff modes
        need one. So an app flying attitude goes on flying it through a vision gap, and the
        failsafe comes when it leaves OFFBOARD."""
        sp = self.setpoint
        attitude = sp is not None and sp.kind is GuidanceKind.ATTITUDE
        return not (self.mode is Mode.OFFBOARD and attitude)

    def _check_offboard_loss(self, now_s: float, pos: Array) -> None:
        if self.mode is not Mode.OFFBOARD:
            return
        age = math.inf if self.setpoint is None else now_s - self.setpoint.time_s
        if age > self.params["COM_OF_LOSS_T"]:
            self._event(now_s, "failsafe: offboard signal lost")
            self._failsafe(now_s, pos, int(self.params["COM_OBL_RC_ACT"]), rc_action=True)

    def _check_geofence(self, now_s: float, pos: Array) -> None:
        hor, ver = self.params["GF_MAX_HOR_DIST"], self.params["GF_MAX_VER_DIST"]
        outside = (hor > 0 and math.hypot(pos[0], pos[1]) > hor) or (ver > 0 and pos[2] > ver)
        if outside and not self.fence_breached:
            self.fence_breached = True
            self._event(now_s, "geofence breached")
            self._failsafe(now_s, pos, int(self.params["GF_ACTION"]), rc_action=False)
        elif not outside:
            self.fence_breached = False

    def _failsafe(self, now_s: float, pos: Array, action: int, rc_action: bool) -> None:
        """Apply a PX4 failsafe action. ``COM_OBL_RC_ACT``: 0–2 and 5 hold position (no RC
        here), 3 return → land (indoors home is the pad), 4 land, 6 terminate, 7 disarm.
        ``GF_ACTION``: 0 none, 1 warning, 2 hold, 3 return → land, 4 terminate, 5 land."""
        if rc_action:
            hold, land, kill = action in (0, 1, 2, 5), action in (3, 4), action in (6, 7)
        else:
            hold, land, kill = action == 2, action in (3, 5), action == 4
        if kill:
            self._disarm(now_s, "failsafe: motors off", force=True)
        elif land:
            self.command_land(now_s, pos)
        elif hold:
            self.hold_pos = np.array(pos, dtype=np.float64)
            self._set_mode(now_s, Mode.AUTO_LOITER)

    # --- what to fly ----------------------------------------------------------------------

    def guidance(self, now_s: float) -> Guidance:
        if not self.armed:
            return Guidance(GuidanceKind.MOTORS_OFF)
        if self.position_lost:
            return Guidance(GuidanceKind.DESCEND, thrust_frac=0.9 * self.params["MPC_THR_HOVER"])
        if self.mode is Mode.OFFBOARD and self.setpoint is not None:
            sp = self.setpoint
            if sp.kind is GuidanceKind.ATTITUDE:
                return Guidance(
                    GuidanceKind.ATTITUDE, attitude_rho=sp.attitude_rho, thrust_frac=sp.thrust_frac
                )
            return Guidance(GuidanceKind.POSITION, target_pos=sp.pos, target_vel=sp.vel)
        if self.mode is Mode.AUTO_TAKEOFF:
            return Guidance(
                GuidanceKind.TAKEOFF,
                target_pos=self.takeoff_target,
                climb_speed_m_s=self.params["MPC_TKO_SPEED"],
            )
        if self.mode is Mode.AUTO_LAND:
            return Guidance(
                GuidanceKind.LAND,
                target_pos=self.hold_pos,
                climb_speed_m_s=-self.params["MPC_LAND_SPEED"],
            )
        if self.landed == LandedState.ON_GROUND:
            return Guidance(GuidanceKind.MOTORS_OFF)  # armed on the pad: idle
        return Guidance(GuidanceKind.HOLD, target_pos=self.hold_pos)

    # --- parameters ---------------------------------------------------------------------

    def set_param(self, name: str, value: float) -> bool:
        """Set a known parameter within its range (:data:`PARAM_RANGES`; a whole number for
        the :data:`PARAM_INTEGER` ones); False (and unchanged) otherwise."""
        if name not in self.params or not math.isfinite(value):
            return False
        lo, hi = PARAM_RANGES.get(name, (-math.inf, math.inf))
        if not lo <= value <= hi or (name in PARAM_INTEGER and value != round(value)):
            return False
        self.params[name] = float(value)
        return True

    # --- helpers ------------------------------------------------------------------------

    def _set_mode(self, now_s: float, mode: Mode) -> None:
        if mode is not self.mode:
            self._event(now_s, f"mode {mode.name}")
        self.mode = mode

    def _disarm(self, now_s: float, why: str, force: bool = False) -> None:
        if self.armed or force:
            self._event(now_s, why)
        self.armed = False
        self.landed = LandedState.ON_GROUND
        self.position_lost = False

    def _event(self, now_s: float, text: str) -> None:
        self.events.append(Event(now_s, text))
