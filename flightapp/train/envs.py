"""Batched single-drone training environments (SPEC §10), on the simulator's own code.

:class:`PositionLoopEnv` steps K independent drones, each tracking its own reference
``η_d = A sin(2π t / T + φ)`` per axis with its own seeded disturbance and mass error. The
K drones are a graph with no edges in which every drone hears its own leader, so the
consensus error is each drone's tracking error and the very same
:class:`~flightapp.control.loops.ConsensusSmcLoop`, attitude loop, eq. (6) mapping and
RK4 plant (:func:`flightapp.sim.runner.fly_period`) run as in ``flightapp-sim``.

Observation ``χ = [e, ė]`` (6); action: 9 raw outputs mapped to the gains
``ReLU(a) + ε`` in the order k1 (x, y, z), k2 (x, y, z), k4 (x, y, z); k3 stays at the
scenario's value. Reward ``−(χᵀ Q χ + uᵀ R u)`` with ``Q = diag(I3, 0.01 I3)``,
``R = 0.01 I3`` (eqs. 43, 45). An episode ends by time limit (truncation, 10 s) or when
``‖e‖`` leaves the bound (termination, with a penalty worth the cost of staying at the
bound for the rest of the episode, so that failing early never pays).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from flightapp.config import Scenario, ftdo_params, smc_gains
from flightapp.control.consensus import ConsensusRows, Reference
from flightapp.control.fntsmc import SmcExponents, SmcGains
from flightapp.control.ftdo import FixedTimeObserver
from flightapp.control.loops import (
    AttitudeSmcLoop,
    ConsensusSmcLoop,
    ConstantGains,
    NeighbourStates,
)
from flightapp.control.mapping import attitude_thrust_from_accel
from flightapp.control.trajectory import SineSignals
from flightapp.sim.runner import fly_period, mapping_limits
from flightapp.train.env_api import StepResult
from mock_px4.dynamics import POS, RHO, STATE_SIZE, VEL, PlantInputs

Array = NDArray[np.float64]
Index = NDArray[np.intp]

OBS_DIM = 6
ACT_DIM = 9
Q_DIAG = np.array([1.0, 1.0, 1.0, 0.01, 0.01, 0.01])
R_DIAG = 0.01


@dataclass(frozen=True)
class PositionEnvConfig:
    """Sampling ranges of the translational training episodes (SPEC §10)."""

    num_envs: int = 16
    episode_s: float = 10.0
    amp_max_m: float = 2.5
    period_min_s: float = 5.0
    period_max_s: float = 8.0
    force_amp_max_n: float = 1.0
    force_period_min_s: float = 2.0
    force_period_max_s: float = 4.0
    mass_error_max_kg: float = 0.2
    out_of_bounds_m: float = 5.0
    gain_floor_eps: float = 0.01
    with_observer: bool = True


class SettableGains:
    """A gain source whose gains the environment sets before every step."""

    def __init__(self, value: SmcGains) -> None:
        self.value = value

    def gains(self, e: Array, e_dot: Array) -> SmcGains:
        return self.value


def action_to_gains(action: Array, k3: Array, eps: float, boundary: float) -> SmcGains:
    """Raw outputs (K, 9) → ``SmcGains`` with (K, 3) arrays: ``ReLU(a) + ε``."""
    g = np.maximum(np.nan_to_num(action, nan=0.0, posinf=0.0, neginf=0.0), 0.0) + eps
    return SmcGains(
        k1=g[:, 0:3],
        k2=g[:, 3:6],
        k3=np.broadcast_to(k3, (g.shape[0], 3)),
        k4=g[:, 6:9],
        sign_boundary=boundary,
    )


def _reset_rows(observer: FixedTimeObserver | None, idx: Index, y: Array, y_dot: Array) -> None:
    if observer is None:
        return
    observer.z1[idx] = y
    observer.z2[idx] = y_dot
    observer.z3[idx] = 0.0


class PositionLoopEnv:
    """K single-drone episodes of the translational loop, stepped in one array call."""

    obs_dim = OBS_DIM
    act_dim = ACT_DIM

    def __init__(self, scenario: Scenario, config: PositionEnvConfig) -> None:
        self.scenario = scenario
        self.config = config
        self.num_envs = k = config.num_envs
        v = scenario.vehicle
        c = scenario.spec.control
        self.dt = scenario.spec.dt_s
        self.max_steps = round(config.episode_s / self.dt)
        self.limits = mapping_limits(scenario)
        base = smc_gains(c.translational)
        self.k3 = base.k3
        self.boundary = base.sign_boundary
        self.gain_source = SettableGains(base)
        ones = np.ones(k)
        rows = ConsensusRows(adjacency=np.zeros((k, k)), leader=ones, gain=ones)
        self.trans = ConsensusSmcLoop(
            rows=rows,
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
        self.x = np.zeros((k, STATE_SIZE))
        self.t = np.zeros(k)
        self.steps = np.zeros(k, dtype=np.int64)
        self.rho_d_prev = np.zeros((k, 3))
        self.fresh = np.ones(k, dtype=bool)
        zeros = np.zeros((k, 3, 1))
        self.ref = SineSignals(np.zeros((k, 3)), zeros, zeros.copy(), zeros.copy())
        self.force = SineSignals(np.zeros((k, 3)), zeros.copy(), zeros.copy(), zeros.copy())
        self.mass_delta = np.zeros(k)
        self._rng = np.random.default_rng(0)
        self._episodes = 0

    @property
    def episodes_started(self) -> int:
        return self._episodes

    # --- episodes ----------------------------------------------------------------------

    def reset(self, seed: int) -> Array:
        self._rng = np.random.default_rng(seed)
        self._episodes = 0
        self._start(np.arange(self.num_envs))
        return self._observe()[0]

    def _start(self, idx: Index) -> None:
        """Draw new references, disturbances and mass errors for the envs in ``idx``."""
        cfg, rng, m = self.config, self._rng, idx.size
        amp = rng.uniform(0.0, cfg.amp_max_m, (m, 3, 1))
        period = rng.uniform(cfg.period_min_s, cfg.period_max_s, (m, 3, 1))
        phase = rng.uniform(0.0, 2.0 * np.pi, (m, 3, 1))
        famp = rng.uniform(0.0, cfg.force_amp_max_n, (m, 3, 1))
        fperiod = rng.uniform(cfg.force_period_min_s, cfg.force_period_max_s, (m, 3, 1))
        fphase = rng.uniform(0.0, 2.0 * np.pi, (m, 3, 1))
        self.ref.amp[idx] = amp
        self.ref.omega_rad_s[idx] = 2.0 * np.pi / period
        self.ref.phase_rad[idx] = phase
        self.force.amp[idx] = famp
        self.force.omega_rad_s[idx] = 2.0 * np.pi / fperiod
        self.force.phase_rad[idx] = fphase
        self.mass_delta[idx] = rng.uniform(-cfg.mass_error_max_kg, cfg.mass_error_max_kg, m)
        self.t[idx] = 0.0
        self.steps[idx] = 0
        # Start at rest, level, on the reference point: the policy must handle the
        # transient of a reference that is already moving.
        pos0 = np.sum(amp * np.sin(phase), axis=2)
        self.x[idx] = 0.0
        self.x[idx, 0:3] = pos0
        _reset_rows(self.trans.observer, idx, pos0, np.zeros((m, 3)))
        self.fresh[idx] = True
        self._episodes += m

    def _reference(self) -> Reference:
        t = self.t[:, None, None]
        arg = self.ref.omega_rad_s * t + self.ref.phase_rad
        aw = self.ref.amp * self.ref.omega_rad_s
        pos = np.sum(self.ref.amp * np.sin(arg), axis=2)
        vel = np.sum(aw * np.cos(arg), axis=2)
        acc = -np.sum(aw * self.ref.omega_rad_s * np.sin(arg), axis=2)
        z = np.zeros(3)
        return Reference(z, z, z, pos, vel, acc)

    def _observe(self) -> tuple[Array, Reference]:
        ref = self._reference()
        e = self.x[:, POS] - ref.offset_pos
        e_dot = self.x[:, VEL] - ref.offset_vel
        return np.concatenate([e, e_dot], axis=1), ref

    # --- stepping ----------------------------------------------------------------------

    def step(self, action: Array) -> StepResult:
        v, k = self.scenario.vehicle, self.num_envs
        self.gain_source.value = action_to_gains(
            action, self.k3, self.config.gain_floor_eps, self.boundary
        )
        _, ref = self._observe()
        pos, vel = self.x[:, POS].copy(), self.x[:, VEL].copy()
        zeros = np.zeros((k, 3))
        nb = NeighbourStates(pos, vel, zeros, zeros, ref.offset_pos, ref.offset_vel, ref.offset_acc)
        cmd = self.trans.step(pos, vel, nb, ref, self.dt)
        rho_d, thrust = attitude_thrust_from_accel(
            cmd.u, np.zeros(k), v.mass_kg, v.gravity_m_s2, self.limits
        )
        if self.fresh.any():
            f = self.fresh
            self.rho_d_prev[f] = rho_d[f]
            _reset_rows(
                self.att.observer, np.flatnonzero(f), self.x[f][:, RHO] - rho_d[f], zeros[f]
            )
            self.fresh[:] = False
        rho_d_dot = (rho_d - self.rho_d_prev) / self.dt
        self.rho_d_prev = rho_d
        arg = self.force.omega_rad_s * self.t[:, None, None] + self.force.phase_rad
        inputs = PlantInputs(
            thrust_n=thrust,
            torque_n_m=zeros,
            force_dist_n=np.sum(self.force.amp * np.sin(arg), axis=2),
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
        chi = np.concatenate([cmd.e, cmd.e_dot], axis=1)
        reward = -(chi**2 @ Q_DIAG + R_DIAG * np.sum(cmd.u**2, axis=1))
        self.t += self.dt
        self.steps += 1
        obs, _ = self._observe()
        bad = ~np.all(np.isfinite(obs), axis=1)
        obs = np.where(bad[:, None], 0.0, obs)
        err = np.linalg.norm(obs[:, :3], axis=1)
        terminated = bad | (err > self.config.out_of_bounds_m)
        truncated = ~terminated & (self.steps >= self.max_steps)
        remaining = (self.max_steps - self.steps).astype(np.float64)
        reward = np.where(terminated, -remaining * self.config.out_of_bounds_m**2, reward)
        final_obs = obs.copy()
        ended = np.flatnonzero(terminated | truncated)
        if ended.size:
            self._start(ended)
            obs[ended] = self._observe()[0][ended]
        return StepResult(obs, reward, terminated, truncated, final_obs)


def constant_action(gains: SmcGains, eps: float) -> Array:
    """The raw action (9,) whose mapped gains are ``gains`` (for baselines and tests)."""
    return np.concatenate([gains.k1, gains.k2, gains.k4]) - eps
