"""One drone's formation step at 100 Hz, as the flight app runs it (pure, no I/O).

The same :class:`~flightapp.control.loops.ConsensusSmcLoop` the simulator runs for every
row, here for one row: filter state + the neighbours' latest states → consensus error
(docs/equations.md §4) → FTDO → gains (policy under a budget) → translational FNTSMC →
limited ``u``, then eq. (6) → attitude + thrust. Neighbour states are moved forward by
their age (at most :data:`MAX_EXTRAPOLATION_S`) on the translational model (5) with the
neighbour's own command and disturbance estimate, ``η̈_j = −(k_t/m) η̇_j + u_j + Δ̂_j``,
since they were estimated up to a period and a network hop ago.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from comms.payloads import NeighbourState
from flightapp.app.gains import DEFAULT_BUDGET_S, BudgetedGains
from flightapp.config.build import FormationConfig, ftdo_params, smc_gains
from flightapp.config.schema import Control
from flightapp.control.consensus import ConsensusRows, Reference, consensus_error
from flightapp.control.fntsmc import SmcExponents, SmcGains
from flightapp.control.ftdo import FixedTimeObserver
from flightapp.control.gain_contract import gains_vector as gains_vector  # the log's (9,) row
from flightapp.control.loops import ConsensusSmcLoop, NeighbourStates
from flightapp.control.mapping import MappingLimits, attitude_thrust_from_accel
from flightapp.control.policy import PolicyGainSource
from flightapp.control.trajectory import PreparedSines, SineSignals, start_blend
from flightapp.model.dynamics import VehicleParams

Array = NDArray[np.float64]
MAX_EXTRAPOLATION_S = 0.1
START_RAMP_S = 4.0  # the formation's clock accelerates from rest over this long


def mission_clock(t_s: float, ramp_s: float) -> tuple[float, float, float]:
    """``(s, ṡ, s̈)``: the formation runs on ``s(t)``, which starts at rest (ṡ = 0) and
    reaches real time (ṡ = 1) after ``ramp_s``, so drones hovering at their start points
    are not asked for the reference's full speed at t = 0. ``s = t²/(2T)`` then ``t − T/2``."""
    if ramp_s <= 0.0 or t_s >= ramp_s:
        return t_s - 0.5 * max(ramp_s, 0.0), 1.0, 0.0
    if t_s <= 0.0:
        return 0.0, 0.0, 0.0
    return t_s * t_s / (2.0 * ramp_s), t_s / ramp_s, 1.0 / ramp_s


def _warped(
    signals: SineSignals | PreparedSines, t_s: float, ramp_s: float
) -> tuple[Array, Array, Array]:
    s, s_dot, s_ddot = mission_clock(t_s, ramp_s)
    p, v, a = signals.evaluate(s)
    return p, v * s_dot, a * s_dot * s_dot + v * s_ddot


@dataclass(frozen=True)
class StepOutput:
    u_m_s2: Array  # (3,) virtual acceleration commanded (after the norm limit)
    e: Array  # (3,) consensus error
    e_dot: Array
    z3: Array  # (3,) disturbance estimate after this step (what neighbours receive)
    gains: SmcGains
    gain_fallback: str | None  # why the constant gains flew this step, or None
    target_m: Array  # (3,) η_d + v_i: where the formation wants this drone now
    neighbour_age_s: dict[int, float]


class FormationController:
    def __init__(
        self,
        formation: FormationConfig,
        drone_id: int,
        control: Control,
        vehicle: VehicleParams,
        policy: PolicyGainSource | None,
        budget_s: float = DEFAULT_BUDGET_S,
        start_ramp_s: float = START_RAMP_S,
        tilt_max_rad: float = math.pi / 2,
        budget_clock: Callable[[], float] = time.perf_counter,
        enforce_budget: bool = True,
    ) -> None:
        self.formation = formation
        self.start_ramp_s = start_ramp_s
        self.drone_id = drone_id
        self.index = formation.index_of(drone_id)
        graph = formation.graph
        self.listens_to = {formation.drone_ids[j]: j for j in graph.neighbours(self.index)}
        self.vehicle = vehicle
        self.gains = BudgetedGains(
            policy,
            smc_gains(control.translational),
            budget_s,
            clock=budget_clock,
            enforce_budget=enforce_budget,
        )
        self.loop = ConsensusSmcLoop(
            rows=ConsensusRows.of(graph, [self.index]),
            gains=self.gains,
            exponents=SmcExponents(),
            observer=FixedTimeObserver(ftdo_params(control.translational_ftdo), 1),
            drag_over_mass=vehicle.drag_trans_n_s_m / vehicle.mass_kg,
            accel_limit_m_s2=control.accel_limit_m_s2,
        )
        self.limits = MappingLimits(
            # The stricter of the scenario's and the safety file's tilt limits.
            tilt_max_rad=min(math.radians(control.tilt_max_deg), tilt_max_rad),
            thrust_max_n=vehicle.thrust_max_n,
        )
        # The leader's path (row 0) and every drone's offset (rows 1..N), evaluated in one
        # call a period.
        self._signals = SineSignals.stack([formation.leader, formation.offsets]).prepared()
        n = graph.size
        # What this drone knows of every drone: pos, vel, u, z3 (4, n, 3), one plane each.
        self._neighbours = np.zeros((4, n, 3))
        self._pos, self._vel, self._u, self._z3 = self._neighbours
        # (t₀, c₀, c₁) of the start error's fade-out, once the formation's first step took it
        self._start: tuple[float, Array, Array] | None = None

    def target(self, t_mission_s: float) -> Array:
        """Where the formation wants this drone at mission time ``t``: ``η_d + v_i``."""
        s = mission_clock(t_mission_s, self.start_ramp_s)[0]
        return self.formation.place(self.drone_id, s)

    def reset(self, pos: Array, vel: Array) -> None:
        """Start the observer at the drone's state (call when the formation begins); the
        next step with every neighbour heard takes the start error to fade out."""
        self.loop.reset(pos[None], vel[None])
        self._start = None

    def _start_shift(
        self, t_mission_s: float, pos: Array, vel: Array, p: Array, v: Array, heard: bool
    ) -> tuple[Array, Array, Array] | None:
        """The shift of this drone's own place that fades its start error out
        (``docs/equations.md`` §4, the start): ``c(t) = c₀ φ(t) + c₁ ψ(t)`` with
        ``c₀ = e(0) / (d_i + b_i)`` and ``c₁ = ė(0) / (d_i + b_i)``, so that the consensus
        error the law sees starts at zero with zero rate. The drones hover near their start
        points (within ``flight.ARRIVED_M``, wandering under the lab's gusts), so without it
        the law would open with a step, and a hub sums its neighbours' start errors: on the
        eight-drone mission such steps saturated the two hubs' commands into an oscillation
        that lost drones (the formation environment loses them too, from a 0.3 m start
        spread). Taken at the first step with every neighbour heard; ``(c, ċ, c̈)``, or
        None (no shift) before it and after the ramp."""
        if self._start is None:
            if not heard:
                return None
            rows, i = self.loop.rows, slice(self.index, self.index + 1)
            e0 = consensus_error(rows, pos[None], p[1:][i], self._pos, p[1:], p[0])
            e0_dot = consensus_error(rows, vel[None], v[1:][i], self._vel, v[1:], v[0])
            gain = float(rows.gain[0])
            self._start = (t_mission_s, e0[0] / gain, e0_dot[0] / gain)
        t0, c0, c1 = self._start
        if t_mission_s - t0 >= self.start_ramp_s:
            return None
        phi, phi_dot, phi_ddot, psi, psi_dot, psi_ddot = start_blend(
            t_mission_s - t0, self.start_ramp_s
        )
        return c0 * phi + c1 * psi, c0 * phi_dot + c1 * psi_dot, c0 * phi_ddot + c1 * psi_ddot

    def step(
        self,
        t_mission_s: float,
        pos: Array,
        vel: Array,
        neighbours: Mapping[int, NeighbourState],
        now_s: float,
        dt_s: float,
        observe: bool = True,
    ) -> StepOutput:
        """This drone's row of the law. ``observe=False``: the caller flies something else
        than ``u`` (a brake, a hold) and feeds that to :meth:`observe` instead; ``z3`` is
        then the estimate before this period's update."""
        p, v, a = _warped(self._signals, t_mission_s, self.start_ramp_s)
        ages = self._take_neighbours(neighbours, now_s, a[0] + a[1:])
        op, ov, oa = p[1:], v[1:], a[1:]
        i = slice(self.index, self.index + 1)  # this drone's row, (1, 3)
        own_p, own_v, own_a = op[i], ov[i], oa[i]
        heard = len(ages) == len(self.listens_to)
        shift = self._start_shift(t_mission_s, pos, vel, p, v, heard)
        if shift is not None:  # the law's own place, not the neighbours' view of it
            own_p, own_v, own_a = own_p + shift[0], own_v + shift[1], own_a + shift[2]
        ref = Reference(p[0], v[0], a[0], own_p, own_v, own_a)
        nb = NeighbourStates(self._pos, self._vel, self._u, self._z3, op, ov, oa)
        out = self.loop.step(pos[None], vel[None], nb, ref, dt_s, observe)
        return StepOutput(
            u_m_s2=out.u[0],
            e=out.e[0],
            e_dot=out.e_dot[0],
            z3=self.loop.z3[0].copy(),
            gains=out.gains,
            gain_fallback=self.gains.last_fallback,
            target_m=p[0] + op[self.index],
            neighbour_age_s=ages,
        )

    def observe(self, pos: Array, vel: Array, u_flown: Array, dt_s: float) -> Array:
        """Advance the observer with the acceleration actually flown; the new ``z3``."""
        self.loop.observe(pos[None], vel[None], u_flown[None], dt_s)
        z3: Array = self.loop.z3[0].copy()
        return z3

    def _take_neighbours(
        self, neighbours: Mapping[int, NeighbourState], now_s: float, ref_acc: Array
    ) -> dict[int, float]:
        """Copy the neighbours' latest states into the graph-sized arrays, each moved
        forward by its message's age (at most :data:`MAX_EXTRAPOLATION_S`) at the velocity it
        carries and the acceleration of its place in the formation, ``ref_acc[j]`` = η̈_d +
        v̈_j (every drone knows it from the graph file); a missing one keeps its last value
        (the safety monitor decides what a gap means).

        Not on model (5) with the neighbour's ``u_j``: ``u_j`` is its command, which reaches its
        acceleration only through PX4's attitude loop and the motors' lag (20 ms), so
        predicting with it adds the command's period-to-period swings to the neighbour's
        velocity (10 m/s² for 10 ms is 10 cm/s). Two hubs that hear each other and four drones
        each fed those swings back to each other until their commands saturated: on eight
        drones the constants lost drones at the fence on 2 seeds of 10. The reference's
        acceleration is smooth and closes no loop between drones; at constant velocity
        instead, p1 flew 15 % worse (``docs/performance.md``).
        """
        ages: dict[int, float] = {}
        for drone, j in self.listens_to.items():
            s = neighbours.get(drone)
            if s is None:
                continue
            age = now_s - s.t_state_s
            ages[drone] = age
            h = min(max(age, 0.0), MAX_EXTRAPOLATION_S)
            # Axis by axis on floats: the operations of the (3,) arrays, in the same order,
            # the four rows written in one assignment.
            p0, p1, p2 = s.eta_m.tolist()
            v0, v1, v2 = s.eta_dot_m_s.tolist()
            a0, a1, a2 = ref_acc[j].tolist()
            self._neighbours[:, j] = (
                (
                    p0 + (v0 + 0.5 * a0 * h) * h,
                    p1 + (v1 + 0.5 * a1 * h) * h,
                    p2 + (v2 + 0.5 * a2 * h) * h,
                ),
                (v0 + a0 * h, v1 + a1 * h, v2 + a2 * h),
                s.u_m_s2.tolist(),
                s.z3.tolist(),
            )
        return ages

    def attitude_thrust(self, u_m_s2: Array, yaw_rad: float = 0.0) -> tuple[Array, float]:
        """Eq. (6): ``(ρ_d (3,) ENU/FLU Euler, thrust in N)``."""
        v = self.vehicle
        rho, thrust = attitude_thrust_from_accel(
            u_m_s2[None], np.array([yaw_rad]), v.mass_kg, v.gravity_m_s2, self.limits
        )
        return rho[0], float(thrust[0])
