"""The flight app's safety decisions, one call per control period.

Inputs are what the app knows at that instant (filter state, the commanded acceleration,
mocap age, the causes to stop for the formation's sake); the output is what to do:

* ``FLY``: send the (envelope-limited) command.
* ``BRAKE``: the command would not let the drone stop inside the fence, or there is a cause
  to stop (a neighbour stale or stopped, a swarm hold, an operator hold): fly
  :func:`~flightapp.safety.geofence.braking_accel` until slow, then
* ``HOLD``: hold position where it stopped (the app's own position hold, still fenced).
  A hold for such causes resumes the formation when they all end, and becomes
  ``LAND`` after ``neighbour_land_after_s``. A hold at the fence stays (or lands, per
  ``action``).
* ``LAND``: latched; the app hands over to PX4's land mode.

Every transition is a :class:`SafetyEvent` for the flight log.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from flightapp.safety.geofence import braking_accel, check_setpoint
from flightapp.safety.limits import SafetyConfig

Array = NDArray[np.float64]
STOPPED_M_S = 0.3  # slow enough to hand over to the position hold
BRAKE_MAX_S = 2.0  # under gusts the speed may never drop below that: hold anyway


class Action(enum.Enum):
    FLY = "fly"
    BRAKE = "brake"
    HOLD = "hold"
    LAND = "land"


@dataclass(frozen=True)
class SafetyEvent:
    t_s: float
    kind: str  # fence | speed | neighbour_stale | neighbour_back | neighbour_gone | mocap_lost
    detail: str
    action: Action  # what the monitor went to (a brake and a hold in one period are two)


@dataclass(frozen=True)
class Decision:
    action: Action
    u_m_s2: Array  # the acceleration to fly (FLY, BRAKE, HOLD); zeros for LAND
    hold_point_m: Array | None = None
    events: tuple[SafetyEvent, ...] = ()


@dataclass
class SafetyMonitor:
    config: SafetyConfig
    dt_s: float = 0.01
    action: Action = Action.FLY
    reason: str = ""
    hold_point: Array | None = None
    _hold_since_s: float = 0.0
    _brake_since_s: float = 0.0
    _log: list[SafetyEvent] = field(default_factory=list)

    def step(
        self,
        t_s: float,
        pos: Array,
        vel: Array,
        u_cmd: Array,
        mocap_age_s: float,
        causes: Sequence[str],
    ) -> Decision:
        """Decide for this period. ``u_cmd`` is the controller's acceleration (net of g);
        ``causes`` name why the formation must stop (``"3"``: neighbour 3 is stale or
        stopped; ``"hold of 1"``: drone 1's swarm hold; ``"operator"``), empty to fly."""
        events: list[SafetyEvent] = []
        c = self.config
        if self.action is not Action.LAND and mocap_age_s > c.mocap_timeout_s:
            detail = f"no accepted mocap for {mocap_age_s:.2f} s"
            self._to(Action.LAND, "mocap_lost", detail, t_s, events)
        if self.action is Action.LAND:
            return Decision(Action.LAND, np.zeros(3), events=tuple(events))
        if self._neighbours(t_s, causes, events):
            return Decision(Action.LAND, np.zeros(3), events=tuple(events))
        if self.action is Action.FLY:
            u = self._envelope(vel, u_cmd)
            verdict = check_setpoint(c.fence, pos, vel, u, self.dt_s, c.brake_accel_m_s2)
            if verdict.ok:
                return Decision(Action.FLY, u, events=tuple(events))
            detail = f"stop point {np.round(verdict.stop_point_m, 2).tolist()} too close"
            self._to(Action.BRAKE, "fence", detail, t_s, events)
        if self.action is Action.BRAKE:
            braking_s = t_s - self._brake_since_s
            if float(np.linalg.norm(vel)) > STOPPED_M_S and braking_s < BRAKE_MAX_S:
                u = braking_accel(vel, c.brake_accel_m_s2)
                return Decision(Action.BRAKE, u, events=tuple(events))
            self.hold_point = pos.copy()
            if self.reason == "fence" and c.action == "land":
                self._to(Action.LAND, "fence", "stopped at the fence: land", t_s, events)
                return Decision(Action.LAND, np.zeros(3), events=tuple(events))
            self._to(Action.HOLD, self.reason, "stopped: holding", t_s, events)
        return Decision(Action.HOLD, np.zeros(3), self.hold_point, tuple(events))

    def _neighbours(self, t_s: float, causes: Sequence[str], events: list[SafetyEvent]) -> bool:
        """Apply the neighbour policy; True if it decided to land."""
        c = self.config
        if causes and self.action is Action.FLY:
            self._to(Action.BRAKE, "neighbour_stale", _waiting(causes), t_s, events)
        elif self.reason == "neighbour_stale" and self.action in (Action.BRAKE, Action.HOLD):
            if not causes:
                self._to(Action.FLY, "neighbour_back", "all neighbours fresh", t_s, events)
            elif t_s - self._hold_since_s > c.neighbour_land_after_s:
                self._to(Action.LAND, "neighbour_gone", _waiting(causes), t_s, events)
                return True
        return False

    def _envelope(self, vel: Array, u: Array) -> Array:
        """The paper's limits: |u| ≤ accel_max; above speed_max no acceleration along v.
        On plain floats (3-vectors, every period)."""
        c = self.config
        (ux, uy, uz), (vx, vy, vz) = u.tolist(), vel.tolist()
        scale = min(1.0, c.accel_max_m_s2 / max(math.sqrt(ux * ux + uy * uy + uz * uz), 1e-12))
        ux, uy, uz = ux * scale, uy * scale, uz * scale
        speed = math.sqrt(vx * vx + vy * vy + vz * vz)
        if speed > c.speed_max_m_s:
            along = (ux * vx + uy * vy + uz * vz) / speed
            if along > 0:
                k = along / speed
                ux, uy, uz = ux - k * vx, uy - k * vy, uz - k * vz
        return np.array([ux, uy, uz])

    def _to(
        self, action: Action, kind: str, detail: str, t_s: float, events: list[SafetyEvent]
    ) -> None:
        if action is Action.BRAKE:
            self._brake_since_s = t_s
        if action is Action.BRAKE or (action is Action.HOLD and self.action is not Action.BRAKE):
            self._hold_since_s = t_s
        if action is Action.FLY:
            self.hold_point = None
        self.action, self.reason = action, kind if action is not Action.FLY else ""
        event = SafetyEvent(t_s, kind, detail, action)
        events.append(event)
        self._log.append(event)

    @property
    def events(self) -> list[SafetyEvent]:
        return list(self._log)


def _waiting(causes: Sequence[str]) -> str:
    return f"waiting for {', '.join(causes)}"
