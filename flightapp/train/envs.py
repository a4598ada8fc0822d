"""Batched single-drone training environments (docs/equations.md §10), on the simulator's own code.

Both environments step K independent drones, each tracking its own reference
``A sin(2π t / T + φ)`` per axis with its own seeded disturbance, and run the very loops,
eq. (6) mapping and RK4 plant of ``flightapp-sim``
(:func:`flightapp.sim.runner.fly_period`):

* :class:`PositionLoopEnv`: the translational loop. The K drones are a graph with no
  edges in which every drone hears its own leader, so the consensus error of
  :class:`~flightapp.control.loops.ConsensusSmcLoop` is each drone's tracking error. The
  attitude loop keeps the scenario's constant gains. References: ``A ∈ [0, 2.5] m``,
  ``T ∈ [5, 8] s``; force disturbance and a mass error per episode.
* :class:`AttitudeLoopEnv`: the rotational loop alone at hover thrust. References:
  ``A ∈ [0, π/3]``, ``T ∈ [3, 6] s``; torque disturbance per episode.

Observation ``χ = [e, ė]`` (6); action: 9 raw outputs mapped to the gains
``ReLU(a) + ε`` in the order k1 (x, y, z), k2 (x, y, z), k4 (x, y, z); k3 stays at the
scenario's value. A row of actions that maps to a non-finite gain flies the scenario's
constant gains of that loop, the policy's NaN rule (the layout, the mapping and the
observation: :mod:`flightapp.control.gain_contract`).
Reward ``−(χᵀ Q χ + uᵀ R u)`` with ``Q = diag(I3, 0.01 I3)``,
``R = 0.01 I3`` (eqs. 43, 45), ``u`` the loop's command (virtual acceleration or
torque). An episode ends by time limit (truncation, 10 s) or when ``‖e‖`` leaves the
bound (termination, with a constant penalty of a whole episode's cost at the bound, so
that failing early never pays and the reward stays a function of the state).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from flightapp.config import Scenario, ftdo_params, smc_gains
from flightapp.control.consensus import ConsensusRows, Reference
from flightapp.control.fntsmc import SmcExponents, SmcGains
from flightapp.control.ftdo import FixedTimeObserver
from flightapp.control.gain_contract import (
    ACT_DIM,
    GAIN_FLOOR_EPS,
    OBS_DIM,
    gains_from_action,
    gains_vector,
    observation,
    smc_gains_from_rows,
    split_observation,
)
from flightapp.control.gain_contract import constant_action as constant_action  # baselines
from flightapp.control.loops import (
    AttitudeSmcLoop,
    ConsensusSmcLoop,
    ConstantGains,
    NeighbourStates,
)
from flightapp.control.mapping import attitude_thrust_from_accel
from flightapp.control.trajectory import SineSignals
from flightapp.model.dynamics import (
    OMEGA,
    POS,
    RHO,
    STATE_SIZE,
    VEL,
    EulerTrig,
    PlantInputs,
    euler_rates,
)
from flightapp.model.frames import wrap_angle
from flightapp.sim.runner import fly_period, mapping_limits
from flightapp.train.env_api import StepResult

Array = NDArray[np.float64]
Index = NDArray[np.intp]

Q_DIAG = observation(np.ones(3), np.full(3, 0.01))[0]  # weights of e and ė in the reward
R_DIAG = 0.01


@dataclass(frozen=True)
class EnvConfig:
    """Sampling ranges of the training episodes; defaults are the position loop's
    (docs/equations.md §10). :data:`ATTITUDE_DEFAULTS` holds the attitude loop's."""

    num_envs: int = 16
    episode_s: float = 10.0
    amp_max: float = 2.5  # m (position) or rad (attitude)
    amp_min: float = 0.0
    period_min_s: float = 5.0
    period_max_s: float = 8.0
    dist_amp_max: float = 1.0  # N (position) or N·m (attitude)
    dist_period_min_s: float = 2.0
    dist_period_max_s: float = 4.0
    mass_error_max_kg: float = 0.2
    out_of_bounds: float = 5.0  # m or rad
    gain_floor_eps: float = GAIN_FLOOR_EPS
    with_observer: bool = True


PositionEnvConfig = EnvConfig
ATTITUDE_DEFAULTS = {
    "amp_max": math.pi / 3.0,
    "period_min_s": 3.0,
    "period_max_s": 6.0,
    "dist_amp_max": 0.02,
    "mass_error_max_kg": 0.0,
    "out_of_bounds": 1.2,
}


def attitude_env_config(**overrides: float | int | bool) -> EnvConfig:
    return EnvConfig(**{**ATTITUDE_DEFAULTS, **overrides})  # type: ignore[arg-type]


class SettableGains:
    """A gain source whose gains the environment sets before every step."""

    def __init__(self, value: SmcGains) -> None:
        self.value = value

    def gains(self, e: Array, e_dot: Array) -> SmcGains:
        return self.value


def _reset_rows(observer: FixedTimeObserver | None, idx: Index, y: Array, y_dot: Array) -> None:
    if observer is None:
        return
    observer.z1[idx] = y
    observer.z2[idx] = y_dot
    observer.z3[idx] = 0.0


def _empty_sines(k: int) -> SineSignals:
    return SineSignals(
        np.zeros((k, 3)), np.zeros((k, 3, 1)), np.zeros((k, 3, 1)), np.zeros((k, 3, 1))
    )


def _sines_at(s: SineSignals, t: Array) -> tuple[Array, Array, Array]:
    """Value and derivatives of K signals, each at its own time ``t`` (K,)."""
    arg = s.omega_rad_s * t[:, None, None] + s.phase_rad
    sin, cos = np.sin(arg), np.cos(arg)
    aw = s.amp * s.omega_rad_s
    return (
        s.offset + np.sum(s.amp * sin, axis=2),
        np.sum(aw * cos, axis=2),
        -np.sum(aw * s.omega_rad_s * sin, axis=2),
    )


class _TrackingEnv:
    """Episode bookkeeping shared by both loops: per-env time, seeded draws of the
    reference and the disturbance, auto-reset, termination and truncation."""

    obs_dim = OBS_DIM
    act_dim = ACT_DIM

    def __init__(self, scenario: Scenario, config: EnvConfig, base: SmcGains) -> None:
        self.scenario = scenario
        self.config = config
        self.num_envs = k = config.num_envs
        self.dt = scenario.spec.dt_s
        self.max_steps = round(config.episode_s / self.dt)
        self.k3 = base.k3
        self.boundary = base.sign_boundary
        self.fallback = gains_vector(base)  # what a non-finite action row flies
        self.gain_source = SettableGains(base)
        self.x = np.zeros((k, STATE_SIZE))
        self.t = np.zeros(k)
        self.steps = np.zeros(k, dtype=np.int64)
        self.ref = _empty_sines(k)
        self.dist = _empty_sines(k)
        self.mass_delta = np.zeros(k)
        self._rng = np.random.default_rng(0)
        self._episodes = 0

    @property
    def episodes_started(self) -> int:
        return self._episodes

    def reset(self, seed: int) -> Array:
        self._rng = np.random.default_rng(seed)
        self._episodes = 0
        self._start(np.arange(self.num_envs))
        return self.observe()

    def _draw(
        self,
        sines: SineSignals,
        idx: Index,
        amp: float,
        pmin: float,
        pmax: float,
        amin: float = 0.0,
    ) -> None:
        shape = (idx.size, 3, 1)
        sines.amp[idx] = self._rng.uniform(amin, amp, shape)
        sines.omega_rad_s[idx] = 2.0 * np.pi / self._rng.uniform(pmin, pmax, shape)
        sines.phase_rad[idx] = self._rng.uniform(0.0, 2.0 * np.pi, shape)

    def _start(self, idx: Index) -> None:
        cfg = self.config
        self._draw(self.ref, idx, cfg.amp_max, cfg.period_min_s, cfg.period_max_s, cfg.amp_min)
        self._draw(self.dist, idx, cfg.dist_amp_max, cfg.dist_period_min_s, cfg.dist_period_max_s)
        m = cfg.mass_error_max_kg
        self.mass_delta[idx] = self._rng.uniform(-m, m, idx.size)
        self.t[idx] = 0.0
        self.steps[idx] = 0
        self.x[idx] = 0.0
        self._episodes += idx.size
        self._start_rows(idx)

    # Subclasses: what the loop tracks and how one period is flown.
    def _start_rows(self, idx: Index) -> None:
        raise NotImplementedError

    def observe(self) -> Array:
        raise NotImplementedError

    def _fly(self) -> tuple[Array, Array, Array]:
        """Fly one period with ``self.gain_source``; return ``(e, ė, u)`` of that step."""
        raise NotImplementedError

    def step(self, action: Array) -> StepResult:
        g, _ = gains_from_action(action, self.config.gain_floor_eps, self.fallback)
        self.gain_source.value = smc_gains_from_rows(g, self.k3, self.boundary)
        e, e_dot, u = self._fly()
        chi = observation(e, e_dot)
        reward = -(chi**2 @ Q_DIAG + R_DIAG * np.sum(u**2, axis=1))
        self.t += self.dt
        self.steps += 1
        obs = self.observe()
        bad = ~np.all(np.isfinite(obs), axis=1) | ~np.isfinite(reward)
        obs = np.where(bad[:, None], 0.0, obs)
        e_norm = np.linalg.norm(split_observation(obs)[0], axis=1)
        terminated = bad | (e_norm > self.config.out_of_bounds)
        truncated = ~terminated & (self.steps >= self.max_steps)
        # A constant penalty (a function of the state only, as the observation carries no
        # time) at least the cost of a whole episode spent at the bound.
        penalty = -self.max_steps * self.config.out_of_bounds**2
        reward = np.where(terminated, penalty, reward)
        final_obs = obs.copy()
        ended = np.flatnonzero(terminated | truncated)
        if ended.size:
            self._start(ended)
            obs[ended] = self.observe()[ended]
        return StepResult(obs, reward, terminated, truncated, final_obs)


class PositionLoopEnv(_TrackingEnv):
    """K single-drone episodes of the translational loop, stepped in one array call."""

    def __init__(self, scenario: Scenario, config: EnvConfig) -> None:
        c, v = scenario.spec.control, scenario.vehicle
        super().__init__(scenario, config, smc_gains(c.translational))
        k = config.num_envs
        self.limits = mapping_limits(scenario)
        ones = np.ones(k)
        self.trans = ConsensusSmcLoop(
            rows=ConsensusRows(adjacency=np.zeros((k, k)), leader=ones, gain=ones),
            gains=self.gain_source,
            exponents=SmcExponents(),
            observer=FixedTimeObserver(ftdo_params(c.translational_ftdo), k)
            if config.with_observer
            else None,
            drag_over_mass=v.drag_trans_n_s_m / v.mass_kg,
            accel_limit_m_s2=c.accel_limit_m_s2,
        )
        self.att = AttitudeSmcLoop(
            gains=ConstantGains(smc_gains(c.attitude)),
            exponents=SmcExponents(),
            observer=FixedTimeObserver(ftdo_params(c.attitude_ftdo), k),
            inertia=v.inertia,
            drag_rot=v.drag_rot_n_m_s,
            torque_max=v.torque_max,
        )
        self.rho_d_prev = np.zeros((k, 3))
        self.fresh = np.ones(k, dtype=bool)

    def _start_rows(self, idx: Index) -> None:
        # At rest, level, on the reference point: the policy must handle the transient
        # of a reference that is already moving.
        pos0 = _sines_at(self.ref, self.t)[0][idx]
        self.x[idx, 0:3] = pos0
        _reset_rows(self.trans.observer, idx, pos0, np.zeros((idx.size, 3)))
        self.fresh[idx] = True

    def _reference(self) -> Reference:
        pos, vel, acc = _sines_at(self.ref, self.t)
        z = np.zeros(3)
        return Reference(z, z, z, pos, vel, acc)

    def observe(self) -> Array:
        ref = self._reference()
        return observation(self.x[:, POS] - ref.offset_pos, self.x[:, VEL] - ref.offset_vel)

    def _fly(self) -> tuple[Array, Array, Array]:
        v, k = self.scenario.vehicle, self.num_envs
        ref = self._reference()
        pos, vel = self.x[:, POS].copy(), self.x[:, VEL].copy()
        zeros = np.zeros((k, 3))
        nb = NeighbourStates(pos, vel, zeros, zeros, ref.offset_pos, ref.offset_vel, ref.offset_acc)
        cmd = self.trans.step(pos, vel, nb, ref, self.dt)
        rho_d, thrust = attitude_thrust_from_accel(
            cmd.u, np.zeros(k), v.mass_kg, v.gravity_m_s2, self.limits
        )
        if self.fresh.any():
            f = np.flatnonzero(self.fresh)
            self.rho_d_prev[f] = rho_d[f]
            _reset_rows(self.att.observer, f, self.x[f][:, RHO] - rho_d[f], zeros[f])
            self.fresh[:] = False
        rho_d_dot = (rho_d - self.rho_d_prev) / self.dt
        self.rho_d_prev = rho_d
        inputs = PlantInputs(
            thrust_n=thrust,
            torque_n_m=zeros,
            force_dist_n=_sines_at(self.dist, self.t)[0],
            torque_dist_n_m=zeros,
            mass_delta_kg=self.mass_delta,
        )
        self.x = fly_period(
            v,
            self.x,
            self.att,
            rho_d,
            rho_d_dot,
            thrust,
            inputs,
            self.dt,
            self.scenario.spec.attitude_substeps,
        )
        return cmd.e, cmd.e_dot, cmd.u


class AttitudeLoopEnv(_TrackingEnv):
    """K single-drone episodes of the rotational loop at hover thrust."""

    def __init__(self, scenario: Scenario, config: EnvConfig) -> None:
        c, v = scenario.spec.control, scenario.vehicle
        super().__init__(scenario, config, smc_gains(c.attitude))
        k = config.num_envs
        self.att = AttitudeSmcLoop(
            gains=self.gain_source,
            exponents=SmcExponents(),
            observer=FixedTimeObserver(ftdo_params(c.attitude_ftdo), k)
            if config.with_observer
            else None,
            inertia=v.inertia,
            drag_rot=v.drag_rot_n_m_s,
            torque_max=v.torque_max,
        )
        self.thrust = np.full(k, v.hover_thrust_n)
        self.last_torque = np.zeros((k, 3))

    def _start_rows(self, idx: Index) -> None:
        # At rest on the reference attitude, which is already moving.
        self.x[idx, 6:9] = _sines_at(self.ref, self.t)[0][idx]
        _reset_rows(self.att.observer, idx, np.zeros((idx.size, 3)), np.zeros((idx.size, 3)))

    def observe(self) -> Array:
        rho_d, rho_d_dot, _ = _sines_at(self.ref, self.t)
        rho_dot = euler_rates(EulerTrig.of(self.x[:, RHO]), self.x[:, OMEGA])
        return observation(wrap_angle(self.x[:, RHO] - rho_d), rho_dot - rho_d_dot)

    def _fly(self) -> tuple[Array, Array, Array]:
        v, k = self.scenario.vehicle, self.num_envs
        obs = self.observe()
        rho_d, rho_d_dot, _ = _sines_at(self.ref, self.t)
        zeros = np.zeros((k, 3))
        inputs = PlantInputs(
            thrust_n=self.thrust,
            torque_n_m=zeros,
            force_dist_n=zeros,
            torque_dist_n_m=_sines_at(self.dist, self.t)[0],
            mass_delta_kg=zeros[:, 0],
        )
        before = self.x
        self.x = fly_period(
            v,
            self.x,
            self.att,
            rho_d,
            rho_d_dot,
            self.thrust,
            inputs,
            self.dt,
            self.scenario.spec.attitude_substeps,
        )
        self.x[:, POS] = before[:, POS]  # the attitude task ignores where the drone drifts
        self.x[:, VEL] = 0.0
        e, e_dot = split_observation(obs)
        return e, e_dot, inputs.torque_n_m
