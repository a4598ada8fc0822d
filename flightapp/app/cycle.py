"""One 100 Hz control period of the flight app, without I/O: state in, decision out.

:class:`ControlCycle` chains the formation step, the safety monitor and eq. (6) and says
what to send to PX4 (an attitude + thrust, a position to hold, or land), what to publish
to the neighbours, and what to log. :mod:`flightapp.app.flight` runs it on the clock.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from comms.payloads import NeighbourState, Status
from flightapp.app.controller import FormationController, gains_vector
from flightapp.app.holds import SwarmHolds
from flightapp.app.sensing import OwnState
from flightapp.control.consensus import ConsensusRows, Reference
from flightapp.control.fntsmc import SmcExponents
from flightapp.control.ftdo import FixedTimeObserver
from flightapp.control.graph import make_graph
from flightapp.control.loops import ConsensusSmcLoop, ConstantGains, NeighbourStates
from flightapp.safety.monitor import Action, SafetyMonitor

Array = NDArray[np.float64]
# A neighbour in one of these no longer flies the formation: it is a cause to stop.
STOPPED = (Status.HOLDING, Status.FAILSAFE, Status.LANDED)


@dataclass(frozen=True)
class CycleResult:
    action: Action
    rho_d: Array  # attitude setpoint (ENU/FLU Euler) for FLY, BRAKE and HOLD
    thrust_frac: float
    hold_point_m: Array | None  # for HOLD (flown by PositionHold, logged)
    publish: NeighbourState  # this drone's state for its neighbours
    records: list[tuple[str, dict[str, Any]]]  # (flight-log topic, record)


class PositionHold:
    """Holding a point with the same FNTSMC + FTDO as the formation (a one-drone graph
    pinned to the point), which rejects the lab's gusts far better than PX4's position hold
    (0.33 m of drift under p1's 1 N gusts in a rehearsal)."""

    def __init__(self, controller: FormationController) -> None:
        c = controller
        self.loop = ConsensusSmcLoop(
            rows=ConsensusRows.of(make_graph([[0.0]], [1.0])),
            gains=ConstantGains(c.gains.constant),
            exponents=SmcExponents(),
            observer=FixedTimeObserver(c.loop.observer.params, 1) if c.loop.observer else None,
            drag_over_mass=c.loop.drag_over_mass,
            accel_limit_m_s2=c.loop.accel_limit_m_s2,
        )
        self.point: Array | None = None

    def step(self, point: Array, pos: Array, vel: Array, dt_s: float) -> Array:
        if self.point is None or not np.array_equal(point, self.point):
            self.point = point.copy()
            self.loop.reset(pos[None], vel[None])
        z = np.zeros((1, 3))
        ref = Reference(point, np.zeros(3), np.zeros(3), z, z, z)
        nb = NeighbourStates(pos[None], vel[None], z, z, z, z, z)
        u: Array = self.loop.step(pos[None], vel[None], nb, ref, dt_s).u[0]
        return u


class ControlCycle:
    def __init__(
        self,
        controller: FormationController,
        safety: SafetyMonitor,
        own_id: int,
        dt_s: float = 0.01,
    ) -> None:
        self.controller = controller
        self.safety = safety
        self.dt_s = dt_s
        self.thrust_max_n = controller.vehicle.thrust_max_n
        self.hold = PositionHold(controller)
        self.holds = SwarmHolds(own_id, ttl_s=safety.config.neighbour_stale_after_s)

    def step(
        self,
        now_s: float,
        t_mission_s: float,
        own: OwnState,
        neighbours: Mapping[int, NeighbourState],
        missing: list[int],
        mocap_age_s: float,
        operator_hold: bool = False,
    ) -> CycleResult:
        """``missing``: the neighbours the link has not heard from lately."""
        c = self.controller
        out = c.step(t_mission_s, own.pos_m, own.vel_m_s, neighbours, now_s, self.dt_s, False)
        # Causes to stop: this drone's own (missing or stopped neighbours, an operator hold)
        # and the swarm holds its neighbours forward (flightapp.app.holds).
        stopped = [j for j, s in neighbours.items() if s.status in STOPPED]
        own_causes = [str(j) for j in sorted({*missing, *stopped})]
        own_causes += ["operator"] if operator_hold else []
        self.holds.observe(neighbours.values(), now_s)
        learned = self.holds.in_force(now_s)
        causes = own_causes + [f"hold of {o}" for o in learned]
        d = self.safety.step(t_mission_s, own.pos_m, own.vel_m_s, out.u_m_s2, mocap_age_s, causes)
        if d.action is Action.HOLD and d.hold_point_m is not None:
            u_flown = self.hold.step(d.hold_point_m, own.pos_m, own.vel_m_s, self.dt_s)
        elif d.action in (Action.FLY, Action.BRAKE):
            u_flown = d.u_m_s2
        else:
            u_flown = np.zeros(3)
        # The formation's observer sees what was flown (a brake, a hold), so the formation
        # resumes with a disturbance estimate that matches the drone, not a stale guess.
        z3 = c.observe(own.pos_m, own.vel_m_s, u_flown, self.dt_s)
        rho, thrust = c.attitude_thrust(u_flown)
        status, origin = self._status(d.action, bool(own_causes), operator_hold)
        claim = self.holds.claim(origin, now_s, learned) if d.action is not Action.LAND else (0, 0)
        publish = NeighbourState(own.pos_m, own.vel_m_s, u_flown, z3, status, now_s, *claim)
        # The log's vectors as lists: the flight log encodes a list in C, an array through
        # a Python hook per array (flightapp/flightlog.py).
        records: list[tuple[str, dict[str, Any]]] = [
            ("/setpoint", {
                "t_mission": t_mission_s,
                "action": d.action.value,
                "u": u_flown.tolist(),
                "rho_d": rho.tolist(),
                "thrust_n": thrust,
                "thrust_frac": thrust / self.thrust_max_n,
                "target": out.target_m.tolist(),
            }),
            ("/control", {
                "t_mission": t_mission_s,
                "e": out.e.tolist(),
                "e_dot": out.e_dot.tolist(),
                "z3": z3.tolist(),
                "gains": gains_vector(out.gains).tolist(),
                "gain_fallback": out.gain_fallback,
            }),
            ("/neighbours", {
                "ages": {str(k): v for k, v in out.neighbour_age_s.items()},
                "missing": missing,
                "holds": learned,
            }),
        ]  # fmt: skip
        records += [
            ("/safety", {"kind": e.kind, "detail": e.detail, "action": e.action.value})
            for e in d.events
        ]
        return CycleResult(
            d.action, rho, thrust / self.thrust_max_n, d.hold_point_m, publish, records
        )

    def _status(self, action: Action, own_causes: bool, operator_hold: bool) -> tuple[Status, bool]:
        """What to tell the neighbours, and whether this drone is the origin of a hold.

        HOLDING: stopped by a cause inside this drone (fence, envelope, operator), which its
        neighbours take as a cause of their own. WAITING: stopped for its neighbours; an
        origin if one of its own neighbours is the cause, else a forwarder of others' holds.
        """
        if action is Action.FLY:
            return Status.FLYING, False
        if action is Action.LAND:
            return Status.FAILSAFE, False
        if self.safety.reason != "neighbour_stale" or operator_hold:
            return Status.HOLDING, True
        return Status.WAITING, own_causes
