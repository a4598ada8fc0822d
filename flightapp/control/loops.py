"""Stateful control loops assembled from the pure laws; shared by simulator, app and mock.

* :class:`ConsensusSmcLoop`: consensus error → (FTDO) → gains → translational FNTSMC →
  acceleration norm limit. Runs for any set of rows of the graph: all drones in the
  simulator, one drone in the flight app.
* :class:`AttitudeSmcLoop`: rotational FNTSMC + (FTDO) → saturated torque.
* :class:`PidPositionLoop` / :class:`PidAttitudeLoop`: the PX4-style baseline with the
  same interfaces.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from flightapp.control.consensus import ConsensusRows, Reference, consensus_error, lambda0
from flightapp.control.fntsmc import (
    SmcExponents,
    SmcGains,
    TranslationalTerms,
    rotational_fntsmc,
    rotational_terms,
    translational_fntsmc,
)
from flightapp.control.ftdo import FixedTimeObserver
from flightapp.control.pid import AttitudePid, PositionPid
from flightapp.control.sig import clip_norm
from flightapp.model.dynamics import clamp

Array = NDArray[np.float64]


@dataclass(frozen=True)
class NeighbourStates:
    """What drone i knows of every drone of the graph (rows of non-neighbours unused).

    ``pos``/``vel`` (N, 3): latest states; ``u`` (N, 3): each drone's most recent virtual
    acceleration (one period old in a distributed system); ``z3`` (N, 3): each drone's
    disturbance estimate; ``offset_pos``/``offset_vel``/``offset_acc`` (N, 3): every
    drone's formation offset ``v_j`` and derivatives (known from the shared config).
    """

    pos: Array
    vel: Array
    u: Array
    z3: Array
    offset_pos: Array
    offset_vel: Array
    offset_acc: Array


@dataclass(frozen=True)
class TranslationalOutput:
    """``u`` (R, 3) is the limited virtual acceleration actually commanded."""

    u: Array
    e: Array
    e_dot: Array
    s: Array
    z3: Array
    gains: SmcGains


class GainSource(Protocol):
    """Supplies the translational (or rotational) sliding-mode gains for this period.

    A constant source returns fixed gains; the DRL optimiser maps ``(e, ė)`` to gains.
    """

    def gains(self, e: Array, e_dot: Array) -> SmcGains: ...


@dataclass(frozen=True)
class ConstantGains:
    value: SmcGains

    def gains(self, e: Array, e_dot: Array) -> SmcGains:
        return self.value


class TranslationalLaw(Protocol):
    @property
    def z3(self) -> Array:
        """The disturbance estimate this drone publishes to its neighbours after a step."""
        ...

    def reset(self, pos: Array, vel: Array) -> None: ...

    def step(
        self, pos: Array, vel: Array, nb: NeighbourStates, ref: Reference, dt_s: float
    ) -> TranslationalOutput: ...


class AttitudeLaw(Protocol):
    def reset(self, rho: Array, omega: Array, rho_d: Array) -> None: ...

    def step(
        self, rho: Array, omega: Array, rho_d: Array, rho_d_dot: Array, dt_s: float
    ) -> Array: ...


class RowAttitudeLaw(AttitudeLaw, Protocol):
    """An attitude law over several vehicles that can restart some of them alone."""

    def reset_rows(
        self, rows: NDArray[np.bool_], rho: Array, omega: Array, rho_d: Array
    ) -> None: ...


class ConsensusSmcLoop:
    """Distributed translational loop (docs/equations.md §4, §5 (29), §7) for the drones in
    ``rows``."""

    def __init__(
        self,
        rows: ConsensusRows,
        gains: GainSource,
        exponents: SmcExponents,
        observer: FixedTimeObserver | None,
        drag_over_mass: float,
        accel_limit_m_s2: float,
    ) -> None:
        self.rows = rows
        self.gain_source = gains
        self.exponents = exponents
        self.observer = observer
        self.drag_over_mass = drag_over_mass
        self.accel_limit_m_s2 = accel_limit_m_s2

    @property
    def z3(self) -> Array:
        """Current disturbance estimate Δ̂_i (zeros without an observer)."""
        if self.observer is None:
            return np.zeros((self.rows.gain.shape[0], 3))
        return self.observer.z3

    def reset(self, pos: Array, vel: Array) -> None:
        if self.observer is not None:
            self.observer.reset(pos, vel)

    def step(
        self,
        pos: Array,
        vel: Array,
        nb: NeighbourStates,
        ref: Reference,
        dt_s: float,
        observe: bool = True,
    ) -> TranslationalOutput:
        """One period. ``observe=False`` leaves the observer to :meth:`observe`, for a
        caller that may fly something else than ``u`` (the flight app's safety monitor)."""
        rows = self.rows
        e = consensus_error(rows, pos, ref.offset_pos, nb.pos, nb.offset_pos, ref.leader_pos)
        e_dot = consensus_error(rows, vel, ref.offset_vel, nb.vel, nb.offset_vel, ref.leader_vel)
        lam0 = lambda0(
            rows, ref.leader_acc, ref.offset_acc, nb.vel, nb.u, nb.offset_acc, self.drag_over_mass
        )
        z3 = self.z3
        gains = self.gain_source.gains(e, e_dot)
        terms = TranslationalTerms(rows.gain, lam0, vel, self.drag_over_mass)
        u, s = translational_fntsmc(
            e, e_dot, terms, z3, rows.adjacency @ nb.z3, gains, self.exponents
        )
        u = clip_norm(u, self.accel_limit_m_s2)
        if observe:
            self.observe(pos, vel, u, dt_s)
        return TranslationalOutput(u=u, e=e, e_dot=e_dot, s=s, z3=z3, gains=gains)

    def observe(self, pos: Array, vel: Array, u_sent: Array, dt_s: float) -> None:
        """Advance the observer on model (5), η̈ = −(k_t/m) η̇ + u + Δ, fed the command
        actually sent."""
        if self.observer is not None:
            self.observer.update(pos, -self.drag_over_mass * vel + u_sent, dt_s)


class AttitudeSmcLoop:
    """Rotational FNTSMC (docs/equations.md §6) with the rotational FTDO (14), torque saturated."""

    def __init__(
        self,
        gains: GainSource,
        exponents: SmcExponents,
        observer: FixedTimeObserver | None,
        inertia: Array,
        drag_rot: float,
        torque_max: Array,
    ) -> None:
        self.gain_source = gains
        self.exponents = exponents
        self.observer = observer
        self.inertia = inertia
        self.drag_rot = drag_rot
        self.torque_max = torque_max

    def reset(self, rho: Array, omega: Array, rho_d: Array) -> None:
        if self.observer is not None:
            self.observer.reset(rho - rho_d, np.zeros_like(rho))

    def reset_rows(self, rows: NDArray[np.bool_], rho: Array, omega: Array, rho_d: Array) -> None:
        """:meth:`reset` of the drones in ``rows`` alone, the others' state kept."""
        if self.observer is not None:
            self.observer.reset_rows(rows, rho - rho_d)

    def step(self, rho: Array, omega: Array, rho_d: Array, rho_d_dot: Array, dt_s: float) -> Array:
        terms = rotational_terms(rho, omega, rho_d, rho_d_dot, self.inertia, self.drag_rot)
        z3 = np.zeros_like(rho) if self.observer is None else self.observer.z3
        gains = self.gain_source.gains(terms.e, terms.e_dot)
        torque, _ = rotational_fntsmc(rho, terms, z3, gains, self.exponents)
        torque = clamp(torque, -self.torque_max, self.torque_max)
        if self.observer is not None:
            self.observer.update(terms.e, terms.a_rho + terms.b_times(torque), dt_s)
        return torque


class PidPositionLoop:
    """PX4-style position/velocity PID tracking ``η_d + v_i`` with feed-forward.

    It is not a consensus law: each drone tracks its own absolute reference, as PX4 does
    when it is handed a trajectory setpoint.
    """

    def __init__(self, pid: PositionPid, accel_limit_m_s2: float, n_rows: int) -> None:
        self.pid = pid
        self.accel_limit_m_s2 = accel_limit_m_s2
        self._zeros = np.zeros((n_rows, 3))

    @property
    def z3(self) -> Array:
        """No observer: nothing to publish."""
        return self._zeros

    def reset(self, pos: Array, vel: Array) -> None:
        self.pid.integral[:] = 0.0
        self.pid.prev_err = None

    def step(
        self, pos: Array, vel: Array, nb: NeighbourStates, ref: Reference, dt_s: float
    ) -> TranslationalOutput:
        pos_ref = ref.leader_pos + ref.offset_pos
        vel_ref = ref.leader_vel + ref.offset_vel
        acc_ref = ref.leader_acc + ref.offset_acc
        u = clip_norm(
            self.pid.step(pos, vel, pos_ref, vel_ref, acc_ref, dt_s), self.accel_limit_m_s2
        )
        z = self._zeros
        no_gains = SmcGains(z[0], z[0], z[0], z[0])
        return TranslationalOutput(
            u=u, e=pos - pos_ref, e_dot=vel - vel_ref, s=z, z3=z, gains=no_gains
        )


class PidAttitudeLoop:
    """PX4-style attitude P → rate PID, torque saturated."""

    def __init__(self, pid: AttitudePid, inertia: Array, torque_max: Array) -> None:
        self.pid = pid
        self.inertia = inertia
        self.torque_max = torque_max

    def reset(self, rho: Array, omega: Array, rho_d: Array) -> None:
        self.pid.integral[:] = 0.0
        self.pid.prev_omega = None

    def reset_rows(self, rows: NDArray[np.bool_], rho: Array, omega: Array, rho_d: Array) -> None:
        """:meth:`reset` of the drones in ``rows`` alone: no integral, no rate derivative
        on their next step; the others' state kept."""
        self.pid.integral[rows] = 0.0
        if self.pid.prev_omega is not None:
            self.pid.prev_omega[rows] = omega[rows]

    def step(self, rho: Array, omega: Array, rho_d: Array, rho_d_dot: Array, dt_s: float) -> Array:
        torque = self.pid.step(rho, omega, rho_d, rho_d_dot, self.inertia, dt_s)
        return clamp(torque, -self.torque_max, self.torque_max)
