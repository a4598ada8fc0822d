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
from flightapp.app.sensing import OwnState
from flightapp.safety.monitor import Action, SafetyMonitor

Array = NDArray[np.float64]
STATUS_OF = {
    Action.FLY: Status.FLYING,
    Action.BRAKE: Status.HOLDING,
    Action.HOLD: Status.HOLDING,
    Action.LAND: Status.FAILSAFE,
}


@dataclass(frozen=True)
class CycleResult:
    action: Action
    rho_d: Array  # attitude setpoint (ENU/FLU Euler) for FLY and BRAKE
    thrust_frac: float
    hold_point_m: Array | None  # for HOLD
    publish: NeighbourState  # this drone's state for its neighbours
    records: list[tuple[str, dict[str, Any]]]  # (flight-log topic, record)


class ControlCycle:
    def __init__(
        self, controller: FormationController, safety: SafetyMonitor, dt_s: float = 0.01
    ) -> None:
        self.controller = controller
        self.safety = safety
        self.dt_s = dt_s
        self.thrust_max_n = controller.vehicle.thrust_max_n

    def step(
        self,
        now_s: float,
        t_mission_s: float,
        own: OwnState,
        neighbours: Mapping[int, NeighbourState],
        missing: list[int],
        mocap_age_s: float,
    ) -> CycleResult:
        c = self.controller
        out = c.step(t_mission_s, own.pos_m, own.vel_m_s, neighbours, now_s, self.dt_s)
        d = self.safety.step(t_mission_s, own.pos_m, own.vel_m_s, out.u_m_s2, mocap_age_s, missing)
        u_flown = d.u_m_s2 if d.action in (Action.FLY, Action.BRAKE) else np.zeros(3)
        rho, thrust = c.attitude_thrust(u_flown)
        publish = NeighbourState(
            own.pos_m, own.vel_m_s, u_flown, out.z3, STATUS_OF[d.action], now_s
        )
        records: list[tuple[str, dict[str, Any]]] = [
            ("/setpoint", {
                "t_mission": t_mission_s,
                "action": d.action.value,
                "u": u_flown,
                "rho_d": rho,
                "thrust_n": thrust,
                "thrust_frac": thrust / self.thrust_max_n,
                "target": out.target_m,
            }),
            ("/control", {
                "t_mission": t_mission_s,
                "e": out.e,
                "e_dot": out.e_dot,
                "z3": out.z3,
                "gains": gains_vector(out.gains),
                "gain_fallback": out.gain_fallback,
            }),
            ("/neighbours", {
                "ages": {str(k): v for k, v in out.neighbour_age_s.items()},
                "missing": missing,
            }),
        ]  # fmt: skip
        records += [
            ("/safety", {"kind": e.kind, "detail": e.detail, "action": d.action.value})
            for e in d.events
        ]
        return CycleResult(
            d.action, rho, thrust / self.thrust_max_n, d.hold_point_m, publish, records
        )
