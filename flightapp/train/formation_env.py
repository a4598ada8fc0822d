"""A batched formation environment: K whole formations per array call, on the simulator's
translational loop and the mock firmware's inner loop (docs/equations.md §4–§7, §10).

Each of the K episodes is a formation of ``N_k`` drones on its own graph, its own leader path
``η_d``, offsets ``v_i``, disturbances and masses. All the episodes' drones are one swarm whose
graph is block-diagonal (no episode hears another, as :func:`flightapp.sim.runner.replicate`
builds it, but with a different graph per block), so one call of
:class:`~flightapp.control.loops.ConsensusSmcLoop`, the eq. (6) mapping and the inner loop
steps every drone of every episode. As in the
simulator, each neighbour's virtual acceleration ``u_j`` is the one it commanded a period
earlier, its disturbance estimate ``z3_j`` the one it published then, and the consensus error
carries each drone's ``(d_i + b_i)`` factor (eq. 7).

The trainer sees one row per drone (parameter sharing: one policy, each drone acting on its
own observation): observation ``χ = [e, ė]`` of the drone's own consensus error as the drone
measures it (eqs. 7–8), action the 9 raw outputs that :func:`gain_contract.gains_from_action`
maps to the drone's translational ``k1, k2, k4`` (its NaN rule included); the attitude loop
flies the scenario's constant gains, as the flight app leaves it to PX4. Reward per drone
``−(χᵀ Q χ + uᵀ R u)`` on its true consensus error (eqs. 43, 45, the weights of
:mod:`flightapp.train.envs`). An episode ends for all of its drones together: by time limit
(truncation) or when any drone's ``‖e‖`` leaves the bound or its state stops being finite
(termination, every drone of the formation paid the constant penalty of
:mod:`flightapp.train.envs`: the team failed, and no drone gains from an early end).

Episodes are drawn from one seeded generator (:meth:`FormationEnv.reset`): a graph among
:attr:`FormationEnvConfig.graphs` of the slot's size (the deploy graphs s1, s2, p1, p2 with their
offsets; stars and rings of 3–8 drones on a circle of random radius, turning at a random rate),
the leader's sines per axis around ``altitude_m``, and what a lab flight meets, each with its
odds or range in :class:`FormationEnvConfig`: the scenario's disturbance sines (as
``flightapp-sim`` draws them), each drone's mass (±10 %) and a mass change on some drones,
fans, weights released on elastic ropes and a 1 − cos gust
(:mod:`flightapp.model.disturbances`, batched over the drones), and the vehicles' spread: each
rotor's efficiency, each drone's motor time constant and centre-of-gravity offset.

The inner loop is the mock firmware's by default (``inner_loop="firmware"``): each drone's
attitude and thrust setpoint, what the flight app sends PX4, is flown by
:class:`mock_px4.vehicle.InnerLoops` (the attitude law at 250 Hz and the quad-X mixer, which
knows nothing of the rotors' spread) on a :class:`mock_px4.world.World` (each rotor's lag and
efficiency, the plant and the floor at 500 Hz), with the disturbances of every tick, as
``mock-px4`` flies a rehearsal: the same code, shown to give the same states as ``mock-px4``'s
vehicles flown on the same setpoints (tests/test_formation_env.py). The position and velocity
that the controllers and the observation see are the truth by default, which of the models
measured reproduces the rehearsals' tracking (noise and latency are options: see
:class:`FormationEnvConfig`). With
``inner_loop="simulator"``, the flight-like options off and one graph fixed, every drone flies
exactly what ``flightapp-sim`` flies (tests/test_formation_env.py).

Slots keep their size: the trainer's row count ``num_envs`` (drones) is fixed, so a slot's new
episode draws among the graphs of its size. ``episodes_started`` counts drone episodes (rows),
as the single-drone environments count theirs.
"""

from __future__ import annotations

import dataclasses
import itertools
import logging
import math
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, TypeVar

import numpy as np
from numpy.typing import NDArray

from flightapp.config import FormationConfig, Scenario, ftdo_params, load_formation, smc_gains
from flightapp.config.paths import DEPLOY
from flightapp.control.consensus import ConsensusRows, Reference, consensus_error
from flightapp.control.fntsmc import SmcExponents
from flightapp.control.ftdo import FixedTimeObserver
from flightapp.control.gain_contract import (
    ACT_DIM,
    GAIN_FLOOR_EPS,
    OBS_DIM,
    gains_from_action,
    gains_vector,
    observation,
    smc_gains_from_rows,
)
from flightapp.control.graph import Graph, make_graph
from flightapp.control.loops import (
    AttitudeSmcLoop,
    ConsensusSmcLoop,
    ConstantGains,
    NeighbourStates,
    PidAttitudeLoop,
    RowAttitudeLaw,
)
from flightapp.control.mapping import attitude_thrust_from_accel
from flightapp.control.trajectory import SineSignals
from flightapp.model.airframe import MOTORS
from flightapp.model.disturbances import FanRows, GustRows, RopeRows, take_rows, write_rows
from flightapp.model.dynamics import OMEGA, POS, RHO, STATE_SIZE, VEL, PlantInputs
from flightapp.sim.disturbance import draw_sines
from flightapp.sim.runner import MotorLag, fly_period, mapping_limits
from flightapp.train.env_api import StepResult
from flightapp.train.envs import Q_DIAG, R_DIAG, SettableGains
from mock_px4.vehicle import InnerLoops, MockVehicleConfig, attitude_law

logger = logging.getLogger(__name__)

Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

DEPLOY_GRAPHS = ("s1", "s2", "p1", "p2")
CIRCLE_SIZES = tuple(range(3, 9))
DEFAULT_GRAPHS = (
    *DEPLOY_GRAPHS,
    *(f"star{n}" for n in CIRCLE_SIZES),
    *(f"ring{n}" for n in CIRCLE_SIZES),
)
"""Graph names: a deploy graph file's name, or ``star<N>`` / ``ring<N>`` (N drones on a circle)."""


@dataclass(frozen=True)
class FormationEnvConfig:
    """Episodes, their sampling ranges and the flight-like options (docs/equations.md §10)."""

    episodes: int = 16
    """formations stepped together (K)"""
    slot_sizes: tuple[int, ...] = ()
    """drones of each slot; empty: ``episodes`` slots of the graphs' sizes in turn (sorted)"""
    graphs: tuple[str, ...] = DEFAULT_GRAPHS
    """graphs to draw from (a slot draws among those of its size)"""
    episode_s: float = 10.0
    leader_amp_max_m: tuple[float, float, float] = (2.5, 2.5, 0.5)
    """per axis: the leader's sine amplitude is U(0, max)"""
    leader_period_min_s: float = 5.0
    leader_period_max_s: float = 10.0
    circle_radius_min_m: float = 0.5
    circle_radius_max_m: float = 2.0
    circle_rate_max_rad_s: float = 0.4 * math.pi
    """a circle formation turns at U(−max, max) (p1 turns at 0.4π rad/s, s1 at 0.2π)"""
    mass_error_frac: float = 0.1
    """each drone's mass is the vehicle's × U(1 − f, 1 + f); the controllers assume the nominal"""
    mass_change_probability: float = 0.5
    """chance that an episode has a mass change (a payload picked up or dropped)"""
    mass_change_max_kg: float = 0.2
    initial_spread_m: float = 0.0
    """each drone starts within this distance of its reference point (the scenarios: 0)"""
    motor_lag: bool = True
    """first-order lag of thrust and torque, the vehicle file's motor_time_constant_s"""
    mocap_noise: bool = False
    mocap_noise_m: float = 0.0007
    """std of the white noise on every coordinate of the position the controllers see (the
    app's estimate differs from the truth by 0.7 mm per axis in the p1 rehearsals). Off by
    default: fed white noise of that size, the translational FTDO's fractional-power
    innovation shakes p1's own mission to 41 cm RMS in this environment, where the flown
    mission holds 3.35 cm and the truth-fed environment 3.81 cm
    (bench/bench_formation_fidelity.py); the filter's error does not act like white noise,
    and why is not found"""
    velocity_noise_m_s: float = 0.0
    """the same on the velocity (with ``mocap_noise``). The app's estimate differs from the
    world's truth by 0.7 mm and 22 mm/s per axis in the p1 rehearsals, but 22 mm/s of white
    noise here makes the law's ``|ė|^{1/3}`` term shake ``u`` four times as hard as the
    rehearsals' ``u`` shakes (docs/performance.md): white noise is not that error, so off"""
    mocap_latency: bool = False
    mocap_latency_s: float = 0.006
    """age of the state the controllers see, rounded to whole periods (6 ms at 100 Hz: one
    period). Off by default: the app's filter carries the late mocap forward with the IMU,
    and its estimate lags the truth by 0.0 ms in the rehearsals; a controller fed the raw
    mocap would see it"""
    out_of_bounds: float = 5.0
    """termination bound on ‖e‖ of the consensus error (m)"""
    gain_floor_eps: float = GAIN_FLOOR_EPS
    with_observer: bool = True
    """the translational FTDO (``fntsmc-ftdo``); off: none (``fntsmc``). The simulator's
    attitude loop has its FTDO with it; the firmware's always has it, as the mock's has"""

    inner_loop: Literal["firmware", "simulator"] = "firmware"
    """``firmware``: each drone's attitude and thrust setpoint flown by the mock PX4's own
    code, as a rehearsal flies it (:class:`mock_px4.vehicle.InnerLoops`: the attitude loop at
    ``attitude_hz``, the quad-X mixer; :class:`mock_px4.world.World`: each rotor's lag and
    efficiency, the plant and the floor at ``physics_hz``, the disturbances every tick).
    ``simulator``: ``flightapp-sim``'s attitude loop and plant at the scenario's substeps, a
    lag on thrust and torque (``motor_lag``), the disturbances held over a period"""
    inner_law: Literal["fntsmc", "pid"] = "fntsmc"
    """the firmware's attitude law (a rehearsal's ``attitude_law``)"""
    physics_hz: int = 500
    attitude_hz: int = 250
    altitude_m: float = 1.5
    """the leader's mean height: the firmware's world has a floor at z = 0"""

    fan_probability: float = 0.3
    """chance that an episode's lab has fans (1 to ``fans_max``), the same for all its drones"""
    fans_max: int = 2
    fan_force_max_n: float = 1.0
    """a fan pushes a drone on its axis at the fan with U(0.2, max) N"""
    fan_distance_m: tuple[float, float] = (3.0, 5.0)
    """a fan stands this far from the lab's centre, blowing at it within ±0.3 rad"""
    rope_probability: float = 0.2
    """chance per drone of a weight released on an elastic rope during the episode"""
    rope_mass_max_kg: float = 0.1
    gust_probability: float = 0.3
    """chance that an episode has a 1 − cos gust, the same on all its drones"""
    gust_peak_max_n: float = 1.5
    gust_duration_s: tuple[float, float] = (0.5, 2.0)
    motor_spread_frac: float = 0.05
    """each rotor's thrust is its command's × U(1 − f, 1 + f) (firmware only: the mixer does
    not know)"""
    motor_lag_spread_frac: float = 0.25
    """each drone's motor time constant is the vehicle's × U(1 − f, 1 + f) (firmware only)"""
    cog_offset_max_m: float = 0.01
    """the centre of gravity sits up to this far off the rotors' centre: a constant body
    torque ``(−r_y m g, r_x m g, 0)``"""

    def __post_init__(self) -> None:
        checks = [
            (name, 0.0 <= getattr(self, name) <= 1.0, "must be in [0, 1]")
            for name in ("fan_probability", "rope_probability", "gust_probability")
        ]
        checks += [
            ("motor_spread_frac", 0.0 <= self.motor_spread_frac < 1.0, "must be in [0, 1)"),
            ("motor_lag_spread_frac", 0.0 <= self.motor_lag_spread_frac < 1.0, "must be in [0, 1)"),
            ("fans_max", self.fans_max >= 1, "must be >= 1"),
            ("cog_offset_max_m", self.cog_offset_max_m >= 0.0, "must be >= 0"),
            (
                "gust_duration_s",
                0.0 < self.gust_duration_s[0] <= self.gust_duration_s[1],
                "must be 0 < min <= max",
            ),
            (
                "motor_spread_frac",
                self.inner_loop == "firmware"
                or self.motor_spread_frac == self.motor_lag_spread_frac == 0.0,
                "and motor_lag_spread_frac need inner_loop firmware (the simulator has no rotors)",
            ),
        ]
        for name, ok, why in checks:
            if not ok:
                raise ValueError(f"FormationEnvConfig.{name} {why}")


@dataclass(frozen=True)
class Episode:
    """One formation's draw: its graph, leader path (M = 1), offsets and sine disturbances
    (M = N), mass error (N,) and mass change (``mass_change_kg`` (N,), active for
    ``start_s < t ≤ end_s`` as :class:`~flightapp.sim.disturbance.MassSchedule`), the lab's
    fans, ropes and gusts (rows of N), and the vehicles: each rotor's efficiency (N, 4), each
    drone's motor time constant (N,) and the torque of its centre-of-gravity offset (N, 3)."""

    name: str
    graph: Graph
    leader: SineSignals
    offsets: SineSignals
    force_n: SineSignals
    torque_n_m: SineSignals
    mass_error_kg: Array
    mass_change_kg: Array
    fans: FanRows
    ropes: RopeRows
    gusts: GustRows
    motor_efficiency: Array
    motor_tau_s: Array
    torque_bias_n_m: Array
    mass_change_start_s: float = 0.0
    mass_change_end_s: float = 0.0

    @property
    def size(self) -> int:
        return self.graph.size

    def permuted(self, order: Sequence[int]) -> Episode:
        """The same formation with its drones renumbered: drone ``i`` is the old ``order[i]``."""
        p = np.asarray(order)

        def rows(s: SineSignals) -> SineSignals:
            return SineSignals(s.offset[p], s.amp[p], s.omega_rad_s[p], s.phase_rad[p])

        return Episode(
            name=self.name,
            graph=make_graph(self.graph.adjacency[np.ix_(p, p)], self.graph.leader[p]),
            leader=self.leader,
            offsets=rows(self.offsets),
            force_n=rows(self.force_n),
            torque_n_m=rows(self.torque_n_m),
            mass_error_kg=self.mass_error_kg[p],
            mass_change_kg=self.mass_change_kg[p],
            fans=take_rows(self.fans, p),
            ropes=take_rows(self.ropes, p),
            gusts=take_rows(self.gusts, p),
            motor_efficiency=self.motor_efficiency[p],
            motor_tau_s=self.motor_tau_s[p],
            torque_bias_n_m=self.torque_bias_n_m[p],
            mass_change_start_s=self.mass_change_start_s,
            mass_change_end_s=self.mass_change_end_s,
        )


def star_graph(n: int) -> Graph:
    """Drone 1 the hub, hearing the leader (as s1 and p1)."""
    a = np.zeros((n, n))
    a[0, 1:] = a[1:, 0] = 1.0
    return make_graph(a, np.eye(n)[0])


def ring_graph(n: int) -> Graph:
    """Drone i hears i ± 1 (mod N); drone 1 hears the leader."""
    a = np.zeros((n, n))
    for i in range(n):
        a[i, (i + 1) % n] = a[(i + 1) % n, i] = 1.0
    return make_graph(a, np.eye(n)[0])


def circle_offsets(n: int, radius_m: float, rate_rad_s: float, phase_rad: float) -> SineSignals:
    """``v_i = r (cos(ωt + θ_i), sin(ωt + θ_i), 0)``, ``θ_i = θ_0 + 2π i / N``."""
    theta = phase_rad + 2.0 * math.pi * np.arange(n) / n
    amp = np.zeros((n, 3, 1))
    amp[:, 0:2] = radius_m
    omega = np.zeros((n, 3, 1))
    omega[:, 0:2] = rate_rad_s
    phase = np.zeros((n, 3, 1))
    phase[:, 0, 0] = theta + 0.5 * math.pi
    phase[:, 1, 0] = theta
    return SineSignals(np.zeros((n, 3)), amp, omega, phase)


def deploy_formations(names: Sequence[str] = DEPLOY_GRAPHS) -> dict[str, FormationConfig]:
    """The graph files ``deploy/graphs/<name>.yaml`` (validated by the config loader)."""
    return {name: load_formation(DEPLOY / "graphs" / f"{name}.yaml") for name in names}


def _at(s: SineSignals, t: Array) -> tuple[Array, Array, Array]:
    """Value and two derivatives of M signals, each at its own time ``t`` (M,): the
    arithmetic of :meth:`SineSignals.evaluate`, so a fixed time gives its very numbers."""
    arg = s.omega_rad_s * t[:, None, None] + s.phase_rad
    sin, cos = np.sin(arg), np.cos(arg)
    aw = s.amp * s.omega_rad_s
    pos = s.offset + np.sum(s.amp * sin, axis=2)
    return pos, np.sum(aw * cos, axis=2), -np.sum(aw * s.omega_rad_s * sin, axis=2)


def _value_at(s: SineSignals, t: Array) -> Array:
    """:meth:`SineSignals.position` of M signals at their own times ``t`` (M,)."""
    out: Array = s.offset + np.sum(
        s.amp * np.sin(s.omega_rad_s * t[:, None, None] + s.phase_rad), axis=2
    )
    return out


class BlockDiagonal(np.ndarray):
    """The swarm's adjacency (D, D), block-diagonal by slot, whose ``@`` multiplies block by
    block: the slots of one size are one stacked product ``(G, N, N) @ (G, N, c)``, each
    block the very (N, N) product that the simulator computes for that formation alone, at a
    cost linear in D instead of D². It stays a dense array for everything else (reading,
    indexing); write a block with :meth:`set_block` so both views agree."""

    _runs: list[tuple[slice, int, int]] | None = None  # rows, slots, drones per slot
    _blocks: list[Array]

    @staticmethod
    def of(sizes: Sequence[int]) -> BlockDiagonal:
        d = int(sum(sizes))
        out = np.zeros((d, d)).view(BlockDiagonal)
        out._runs, out._blocks = [], []
        start = 0
        for n, run in itertools.groupby(sizes):
            g = len(list(run))
            out._runs.append((slice(start, start + g * n), g, n))
            out._blocks.append(np.zeros((g, n, n)))
            start += g * n
        return out

    def set_block(self, start: int, a: Array) -> None:
        """Write block ``a`` (N, N) at rows and columns ``start : start + N``."""
        n = a.shape[0]
        self[start : start + n, start : start + n] = a
        assert self._runs is not None
        for (rows, _, size), blocks in zip(self._runs, self._blocks, strict=True):
            if size == n and rows.start <= start < rows.stop:
                blocks[(start - rows.start) // n] = a

    def __matmul__(self, x: Array) -> Array:  # type: ignore[override]
        if self._runs is None or x.ndim != 2:  # a view or a slice of it: the dense product
            dense: Array = np.asarray(self) @ x
            return dense
        out = np.empty(x.shape)
        for (rows, g, n), blocks in zip(self._runs, self._blocks, strict=True):
            out[rows] = (blocks @ x[rows].reshape(g, n, x.shape[1])).reshape(g * n, x.shape[1])
        return out


@dataclass
class _Signals:
    """Per-drone rows (D, 3, terms) of one kind of signal, every slot's episode written in."""

    rows: SineSignals

    @staticmethod
    def empty(drones: int, terms: int) -> _Signals:
        z = np.zeros((drones, 3, terms))
        return _Signals(SineSignals(np.zeros((drones, 3)), z, z.copy(), z.copy()))

    def write(self, block: slice, s: SineSignals) -> None:
        terms = self.rows.amp.shape[2]
        if s.amp.shape[2] > terms:
            raise ValueError(f"a signal of {s.amp.shape[2]} sine terms; this env holds {terms}")
        n = block.stop - block.start
        if s.count not in (1, n):
            raise ValueError(f"{s.count} signals for {n} drones")
        s = SineSignals.stack([s] * (n // s.count))  # a leader (M = 1) repeated per drone
        self.rows.offset[block] = s.offset
        for dst, src in (
            (self.rows.amp, s.amp),
            (self.rows.omega_rad_s, s.omega_rad_s),
            (self.rows.phase_rad, s.phase_rad),
        ):
            dst[block] = 0.0
            dst[block, :, : src.shape[2]] = src


@dataclass
class _Measured:
    """What the drones' controllers see of their state: the true state ``latency`` periods
    ago plus white noise on the position and the velocity (the app's estimate)."""

    latency: int
    noise_m: float
    velocity_noise_m_s: float
    rng: np.random.Generator
    history: deque[tuple[Array, Array]] = field(default_factory=deque)

    def fill(self, pos: Array, vel: Array) -> None:
        self.history = deque((pos.copy(), vel.copy()) for _ in range(self.latency + 1))

    def restart(self, rows: BoolArray, pos: Array, vel: Array) -> None:
        for p, v in self.history:
            p[rows], v[rows] = pos[rows], vel[rows]

    def push(self, pos: Array, vel: Array) -> None:
        self.history.append((pos.copy(), vel.copy()))
        while len(self.history) > self.latency + 1:
            self.history.popleft()

    def read(self, rows: BoolArray) -> tuple[Array, Array]:
        """The measured position and velocity of the drones in ``rows``."""
        pos, vel = self.history[0]
        pos, vel = pos[rows], vel[rows]
        if self.noise_m > 0.0:
            pos = pos + self.rng.normal(0.0, self.noise_m, pos.shape)
        if self.velocity_noise_m_s > 0.0:
            vel = vel + self.rng.normal(0.0, self.velocity_noise_m_s, vel.shape)
        return pos, vel


class FormationEnv:
    """K formation episodes (one row per drone) stepped in one array call per period."""

    obs_dim = OBS_DIM
    act_dim = ACT_DIM

    def __init__(
        self,
        scenario: Scenario,
        config: FormationEnvConfig,
        formations: Mapping[str, FormationConfig] | None = None,
    ) -> None:
        self.scenario = scenario
        self.config = config
        c, v = scenario.spec.control, scenario.vehicle
        deploy = [g for g in config.graphs if g in DEPLOY_GRAPHS]
        self.formations = dict(formations) if formations is not None else deploy_formations(deploy)
        self.candidates = self._candidates()
        self.slot_sizes = self._slot_sizes()
        starts = np.concatenate([[0], np.cumsum(self.slot_sizes)])
        self.blocks = [slice(int(a), int(b)) for a, b in itertools.pairwise(starts)]
        self.num_envs = d = int(starts[-1])
        self.slot_of = np.repeat(np.arange(len(self.slot_sizes)), self.slot_sizes)
        self.dt = scenario.spec.dt_s
        self.max_steps = round(config.episode_s / self.dt)
        self.limits = mapping_limits(scenario)

        base = smc_gains(c.translational)
        self.k3, self.boundary = base.k3, base.sign_boundary
        self.fallback = gains_vector(base)  # what a non-finite action row flies
        self.gain_source = SettableGains(base)
        self.adjacency = BlockDiagonal.of(self.slot_sizes)
        self.rows = ConsensusRows(adjacency=self.adjacency, leader=np.zeros(d), gain=np.zeros(d))
        observed = config.with_observer
        self.trans = ConsensusSmcLoop(
            rows=self.rows,
            gains=self.gain_source,
            exponents=SmcExponents(),
            observer=FixedTimeObserver(ftdo_params(c.translational_ftdo), d) if observed else None,
            drag_over_mass=v.drag_trans_n_s_m / v.mass_kg,
            accel_limit_m_s2=c.accel_limit_m_s2,
        )
        self.x = np.zeros((d, STATE_SIZE))
        self.firmware: InnerLoops | None = None
        self.lag: MotorLag | None = None
        self.att: RowAttitudeLaw
        if config.inner_loop == "firmware":
            self.firmware = self._firmware(d)
            self.att = self.firmware.law
            self.x = self.firmware.world.x  # the world's truth, updated in place
        else:
            self.att = AttitudeSmcLoop(
                gains=ConstantGains(smc_gains(c.attitude)),
                exponents=SmcExponents(),
                observer=FixedTimeObserver(ftdo_params(c.attitude_ftdo), d) if observed else None,
                inertia=v.inertia,
                drag_rot=v.drag_rot_n_m_s,
                torque_max=v.torque_max,
            )
            self.lag = MotorLag(v.motor_time_constant_s, d) if config.motor_lag else None

        terms = max([1, *(f.offsets.amp.shape[2] for f in self.formations.values())])
        self.leader = _Signals.empty(d, terms)
        self.offsets = _Signals.empty(d, terms)
        dist = scenario.spec.disturbances
        self.force = _Signals.empty(d, dist.force_n.sines_per_axis)
        self.torque = _Signals.empty(d, dist.torque_n_m.sines_per_axis)
        self.mass_error = np.zeros(d)
        self.mass_change = np.zeros(d)
        self.mass_change_start = np.zeros(d)
        self.mass_change_end = np.zeros(d)
        self.fans = FanRows.empty(d, config.fans_max)
        self.ropes = RopeRows.empty(d, 1)
        self.gusts = GustRows.empty(d, 1)
        self.torque_bias = np.zeros((d, 3))
        self.motor_tau = np.full(d, v.motor_time_constant_s)
        self.episodes: list[Episode | None] = [None] * len(self.blocks)
        self.rho_d_cmd = np.zeros((d, 3))  # the last period's setpoints, as the app sends them
        self.thrust_cmd = np.zeros(d)

        self.steps = np.zeros(d, dtype=np.int64)
        self.u_prev = np.zeros((d, 3))
        self.z3_pub = np.zeros((d, 3))
        self.rho_d_prev = np.zeros((d, 3))
        self.fresh = np.ones(d, dtype=bool)
        self._no_rows = np.zeros(d, dtype=bool)
        latency = round(config.mocap_latency_s / self.dt) if config.mocap_latency else 0
        noise = config.mocap_noise_m if config.mocap_noise else 0.0
        vel_noise = config.velocity_noise_m_s if config.mocap_noise else 0.0
        self.measured = _Measured(latency, noise, vel_noise, np.random.default_rng(0))
        self.seen_pos = np.zeros((d, 3))
        self.seen_vel = np.zeros((d, 3))
        self.ref = Reference(*(np.zeros((d, 3)) for _ in range(6)))
        self._rng = np.random.default_rng(0)
        self._episodes = 0

    def _firmware(self, d: int) -> InnerLoops:
        """The mock firmware's inner loops of ``d`` drones on a world of their own, its motor
        time constants per drone (:attr:`motor_tau`, each episode's)."""
        cfg, v = self.config, self.scenario.vehicle
        ticks = cfg.physics_hz * self.dt
        if abs(ticks - round(ticks)) > 1e-9 or round(ticks) < 1:
            raise ValueError(
                f"FormationEnvConfig.physics_hz {cfg.physics_hz} is not a whole number of "
                f"ticks per {self.dt} s period"
            )
        self.ticks_per_period = round(ticks)
        mock = MockVehicleConfig(
            physics_hz=cfg.physics_hz,
            attitude_hz=cfg.attitude_hz,
            attitude_law=cfg.inner_law,
            motor_time_constant_s=v.motor_time_constant_s if cfg.motor_lag else 0.0,
        )
        inner = InnerLoops(attitude_law(self.scenario, cfg.inner_law, d), mock.world(v, d), mock)
        self.motor_alpha = np.full((d, 1), inner.world.motor_alpha)  # one per drone
        inner.world.motor_alpha = self.motor_alpha
        if isinstance(inner.law, PidAttitudeLoop):  # a rate derivative from the first step on
            inner.law.pid.prev_omega = np.zeros((d, 3))
        return inner

    # ------------------------------------------------------------------ what to draw from

    def _candidates(self) -> dict[int, list[str]]:
        by_size: dict[int, list[str]] = {}
        for name in self.config.graphs:
            by_size.setdefault(self._graph_of(name).size, []).append(name)
        return by_size

    def _slot_sizes(self) -> list[int]:
        sizes = list(self.config.slot_sizes)
        if not sizes:
            pool = sorted(self.candidates)  # the sizes in turn, then sorted: one run per size
            sizes = sorted(pool[k % len(pool)] for k in range(self.config.episodes))
        missing = sorted({n for n in sizes if n not in self.candidates})
        if missing:
            raise ValueError(f"no graph of {missing} drones among {self.config.graphs}")
        return sizes

    def _graph_of(self, name: str) -> Graph:
        if name in self.formations:
            return self.formations[name].graph
        for kind, build in (("star", star_graph), ("ring", ring_graph)):
            if name.startswith(kind) and name[len(kind) :].isdigit():
                return build(int(name[len(kind) :]))
        raise ValueError(f"unknown graph '{name}' (a deploy graph, star<N> or ring<N>)")

    # ------------------------------------------------------------------ episodes

    @property
    def episodes_started(self) -> int:
        return self._episodes

    def draw_episode(self, size: int) -> Episode:
        """One formation of ``size`` drones from the env's generator."""
        rng, cfg = self._rng, self.config
        names = self.candidates[size]
        name = names[int(rng.integers(len(names)))]
        graph = self._graph_of(name)
        if name in self.formations:
            offsets = self.formations[name].offsets
        else:
            radius = rng.uniform(cfg.circle_radius_min_m, cfg.circle_radius_max_m)
            rate = rng.uniform(-cfg.circle_rate_max_rad_s, cfg.circle_rate_max_rad_s)
            offsets = circle_offsets(size, radius, rate, rng.uniform(0.0, 2.0 * math.pi))
        shape = (1, 3, 1)
        leader = SineSignals(
            np.array([[0.0, 0.0, cfg.altitude_m]]),
            rng.uniform(0.0, 1.0, shape) * np.asarray(cfg.leader_amp_max_m)[None, :, None],
            2.0 * math.pi / rng.uniform(cfg.leader_period_min_s, cfg.leader_period_max_s, shape),
            rng.uniform(0.0, 2.0 * math.pi, shape),
        )
        dist = self.scenario.spec.disturbances
        force, torque = draw_sines(rng, dist.force_n, size), draw_sines(rng, dist.torque_n_m, size)
        mass = self.scenario.vehicle.mass_kg
        mass_error = mass * rng.uniform(-cfg.mass_error_frac, cfg.mass_error_frac, size)
        changed = rng.uniform(size=size) < 0.5
        delta = rng.uniform(-cfg.mass_change_max_kg, cfg.mass_change_max_kg)
        start, end = np.sort(rng.uniform(0.0, cfg.episode_s, 2))
        if rng.uniform() >= cfg.mass_change_probability:
            changed[:] = False
        fans, ropes, gusts = self._draw_fans(size), self._draw_ropes(size), self._draw_gusts(size)
        # The vehicles: every value drawn whatever the options, so that switching one off
        # leaves the rest of the draw as it was.
        efficiency = 1.0 + cfg.motor_spread_frac * rng.uniform(-1.0, 1.0, (size, MOTORS))
        tau = self.scenario.vehicle.motor_time_constant_s * (
            1.0 + cfg.motor_lag_spread_frac * rng.uniform(-1.0, 1.0, size)
        )
        r = cfg.cog_offset_max_m * np.sqrt(rng.uniform(size=size))  # uniform on the disc
        bearing = rng.uniform(0.0, 2.0 * math.pi, size)
        weight = mass * self.scenario.vehicle.gravity_m_s2
        bias = np.zeros((size, 3))
        bias[:, 0], bias[:, 1] = -r * np.sin(bearing) * weight, r * np.cos(bearing) * weight
        return Episode(
            name=name,
            graph=graph,
            leader=leader,
            offsets=offsets,
            force_n=force,
            torque_n_m=torque,
            mass_error_kg=mass_error,
            mass_change_kg=np.where(changed, delta, 0.0),
            fans=fans,
            ropes=ropes,
            gusts=gusts,
            motor_efficiency=efficiency,
            motor_tau_s=tau,
            torque_bias_n_m=bias,
            mass_change_start_s=float(start),
            mass_change_end_s=float(end),
        )

    def _draw_fans(self, size: int) -> FanRows:
        """The lab's fans (:attr:`FormationEnvConfig.fan_probability`), the same for every drone
        of the formation: each on a circle around the lab's centre at the leader's height,
        blowing at the centre within ±0.3 rad."""
        rng, cfg = self._rng, self.config
        k = cfg.fans_max
        present = rng.uniform() < cfg.fan_probability
        count = int(rng.integers(1, k + 1))
        azimuth = rng.uniform(0.0, 2.0 * math.pi, k)
        distance = rng.uniform(*cfg.fan_distance_m, k)
        aim = azimuth + math.pi + rng.uniform(-0.3, 0.3, k)
        one = FanRows.empty(1, k)
        one.position_m[0, :, 0] = distance * np.cos(azimuth)
        one.position_m[0, :, 1] = distance * np.sin(azimuth)
        one.position_m[0, :, 2] = cfg.altitude_m + rng.uniform(-0.3, 0.3, k)
        one.direction[0, :, 0], one.direction[0, :, 1] = np.cos(aim), np.sin(aim)
        on = present & (np.arange(k) < count)
        one.force_n[0] = np.where(on, rng.uniform(0.2, max(0.2, cfg.fan_force_max_n), k), 0.0)
        one.width_m[0] = rng.uniform(0.5, 1.5, k)
        one.reach_m[0] = rng.uniform(2.0, 5.0, k)
        one.gust_hz[0] = rng.uniform(0.3, 1.5, k)
        one.gust_phase_rad[0] = rng.uniform(0.0, 2.0 * math.pi, k)
        one.turbulence[0] = rng.uniform(0.0, 0.3)
        one.direction[0, ~on] = 0.0
        return take_rows(one, np.zeros(size, dtype=np.intp))

    def _draw_ropes(self, size: int) -> RopeRows:
        """A weight on an elastic rope per drone (:attr:`FormationEnvConfig.rope_probability`),
        released at a random time of the episode."""
        rng, cfg = self._rng, self.config
        hung = rng.uniform(size=size) < cfg.rope_probability
        mass = rng.uniform(min(0.02, cfg.rope_mass_max_kg), cfg.rope_mass_max_kg, size)
        return RopeRows(
            mass_kg=np.where(hung, mass, 0.0)[:, None],
            start_s=rng.uniform(0.0, cfg.episode_s, (size, 1)),
            stiffness_hz=rng.uniform(1.0, 3.0, (size, 1)),
            damping=rng.uniform(0.1, 0.4, (size, 1)),
            gravity_m_s2=np.full((size, 1), self.scenario.vehicle.gravity_m_s2),
        )

    def _draw_gusts(self, size: int) -> GustRows:
        """One horizontal 1 − cos gust (:attr:`FormationEnvConfig.gust_probability`) that hits
        every drone of the formation at once."""
        rng, cfg = self._rng, self.config
        present = rng.uniform() < cfg.gust_probability
        bearing = rng.uniform(0.0, 2.0 * math.pi)
        duration = rng.uniform(*cfg.gust_duration_s)
        start = rng.uniform(0.0, max(0.0, cfg.episode_s - duration))
        peak = rng.uniform(0.2 * cfg.gust_peak_max_n, cfg.gust_peak_max_n)
        peak = peak if present else 0.0
        direction = np.zeros((size, 1, 3))
        direction[:, 0, 0], direction[:, 0, 1] = math.cos(bearing), math.sin(bearing)
        return GustRows(
            direction=direction,
            peak_n=np.full((size, 1), peak),
            start_s=np.full((size, 1), start),
            duration_s=np.full((size, 1), duration),
        )

    def reset(self, seed: int) -> Array:
        """K fresh episodes from ``seed``: the episodes from one stream, the mocap noise
        from another (switching the noise off leaves the episodes as they were)."""
        self._rng = np.random.default_rng([seed, 0])
        self.measured.rng = np.random.default_rng([seed, 1])
        self._episodes = 0
        for slot, n in enumerate(self.slot_sizes):
            self._install(slot, self.draw_episode(n))
        self.measured.fill(self.x[:, POS], self.x[:, VEL])
        return self._observe()

    def set_episode(self, slot: int, episode: Episode) -> Array:
        """Restart ``slot`` on ``episode`` (a fixed formation: evaluation, tests) after
        :meth:`reset`; returns every drone's observation."""
        if not self.measured.history:
            raise ValueError("set_episode restarts one slot of a running env: reset it first")
        if episode.size != self.slot_sizes[slot]:
            raise ValueError(
                f"slot {slot} holds {self.slot_sizes[slot]} drones, not {episode.size}"
            )
        rows = self._install(slot, episode)
        self.measured.restart(rows, self.x[:, POS], self.x[:, VEL])
        return self._observe(rows)

    def _install(self, slot: int, ep: Episode) -> BoolArray:
        """Write ``ep`` into ``slot``'s rows and start it at its reference (as
        :func:`flightapp.sim.runner.initial_state`); returns the slot's rows."""
        b = self.blocks[slot]
        self.episodes[slot] = ep
        self.adjacency.set_block(b.start, ep.graph.adjacency)
        self.rows.leader[b] = ep.graph.leader
        self.rows.gain[b] = ep.graph.gain
        self.leader.write(b, ep.leader)
        self.offsets.write(b, ep.offsets)
        self.force.write(b, ep.force_n)
        self.torque.write(b, ep.torque_n_m)
        self.mass_error[b] = ep.mass_error_kg
        self.mass_change[b] = ep.mass_change_kg
        self.mass_change_start[b] = ep.mass_change_start_s
        self.mass_change_end[b] = ep.mass_change_end_s
        write_rows(self.fans, b, ep.fans)
        write_rows(self.ropes, b, ep.ropes)
        write_rows(self.gusts, b, ep.gusts)
        self.torque_bias[b] = ep.torque_bias_n_m
        self.motor_tau[b] = ep.motor_tau_s
        if self.firmware is not None:
            world = self.firmware.world
            world.motor_efficiency[b] = ep.motor_efficiency
            tau = ep.motor_tau_s if self.config.motor_lag else np.zeros(ep.size)
            safe = np.where(tau > 0.0, tau, 1.0)
            self.motor_alpha[b, 0] = np.where(tau > 0.0, np.minimum(1.0, world.h / safe), 1.0)
        self.steps[b] = 0
        self._episodes += ep.size

        ref = self._reference_rows(b)
        n = ep.size
        pos = ref.leader_pos + ref.offset_pos
        spread = self.config.initial_spread_m
        if spread > 0.0:
            direction = self._rng.normal(size=(n, 3))
            direction /= np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-12)
            pos = pos + spread * self._rng.uniform(0.0, 1.0, (n, 1)) ** (1.0 / 3.0) * direction
        v = self.scenario.vehicle
        self.x[b] = 0.0
        self.x[b, POS] = pos
        self.x[b, VEL] = ref.leader_vel + ref.offset_vel
        self.x[b, RHO], _ = attitude_thrust_from_accel(
            ref.leader_acc + ref.offset_acc, np.zeros(n), v.mass_kg, v.gravity_m_s2, self.limits
        )
        self.u_prev[b] = 0.0
        self.z3_pub[b] = 0.0
        self.fresh[b] = True
        obs = self.trans.observer
        if obs is not None:
            obs.z1[b], obs.z2[b], obs.z3[b] = self.x[b, POS], self.x[b, VEL], 0.0
        rows = np.zeros(self.num_envs, dtype=bool)
        rows[b] = True
        return rows

    # ------------------------------------------------------------------ saving and restoring

    def state_dict(self) -> dict[str, Any]:
        """Everything that changes as the env runs, as plain Python values (a checkpoint's
        ``env_state``, :func:`flightapp.train.ppo.save_checkpoint`, read back with
        ``torch.load(weights_only=True)``): both generators' states, the counters, every
        slot's episode and the per-drone arrays written from it (graph block, consensus rows,
        signals, masses), the drones' states, the observers, the motor lag, the mocap history
        and what was last measured. :meth:`load_state_dict` into an env built with the same
        scenario and configuration continues bit for bit. (The gains the loop flies are not
        state: each step sets them from its action before use.)"""
        return {
            "format": STATE_FORMAT,
            "config": dataclasses.asdict(self.config),
            "slot_sizes": list(self.slot_sizes),
            "rng": self._rng.bit_generator.state,
            "noise_rng": self.measured.rng.bit_generator.state,
            "episodes_started": self._episodes,
            "episodes": [None if ep is None else _episode_state(ep) for ep in self.episodes],
            "blocks": [np.asarray(self.adjacency[b, b]).tolist() for b in self.blocks],
            "arrays": {name: a.tolist() for name, a in self._state_arrays().items()},
            "history": [[p.tolist(), v.tolist()] for p, v in self.measured.history],
            "inner_tick": None if self.firmware is None else self.firmware.tick,
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore what :meth:`state_dict` returned. A state of another layout (format, slot
        sizes, mocap latency, observers, motor lag, array shapes) is refused with a one-line
        ``ValueError`` before anything changes."""
        where = "FormationEnv.load_state_dict"
        if state.get("format") != STATE_FORMAT:
            raise ValueError(f"{where}: state format {state.get('format')!r}, not {STATE_FORMAT}")
        sizes = [int(n) for n in state["slot_sizes"]]
        if sizes != list(self.slot_sizes):
            raise ValueError(f"{where}: saved for slots of {sizes} drones, not {self.slot_sizes}")
        targets = self._state_arrays()
        saved = state["arrays"]
        if set(saved) != set(targets):
            odd = sorted(set(saved) ^ set(targets))
            raise ValueError(f"{where}: saved and built envs differ in {', '.join(odd)}")
        arrays = {k: np.array(saved[k], dtype=a.dtype).reshape(-1) for k, a in targets.items()}
        for k, a in targets.items():
            if arrays[k].size != a.size:
                raise ValueError(f"{where}: {k} holds {arrays[k].size} values, not {a.size}")
        history = [
            (np.array(p, dtype=np.float64), np.array(v, dtype=np.float64))
            for p, v in state["history"]
        ]
        if history and (
            len(history) != self.measured.latency + 1
            or any(p.shape != (self.num_envs, 3) or v.shape != p.shape for p, v in history)
        ):
            raise ValueError(
                f"{where}: a mocap history of {len(history)} periods, "
                f"not {self.measured.latency + 1} of ({self.num_envs}, 3)"
            )
        blocks = [np.array(a, dtype=np.float64) for a in state["blocks"]]
        if [a.shape for a in blocks] != [(n, n) for n in self.slot_sizes]:
            raise ValueError(f"{where}: graph blocks do not fit slots of {self.slot_sizes}")
        episodes = [None if e is None else _episode_from_state(e) for e in state["episodes"]]
        if len(episodes) != len(self.blocks):
            raise ValueError(f"{where}: {len(episodes)} episodes for {len(self.blocks)} slots")
        rng = np.random.default_rng(0)
        noise_rng = np.random.default_rng(0)
        rng.bit_generator.state = state["rng"]
        noise_rng.bit_generator.state = state["noise_rng"]

        # Validated: from here on nothing fails. After a step the published z3 is the
        # observer's very array; untied first, each is written with its own saved values
        # (always equal: every write of the env goes to both).
        self.z3_pub = self.z3_pub.copy()
        for k, a in self._state_arrays().items():
            a[...] = arrays[k].reshape(a.shape)
        for b, a in zip(self.blocks, blocks, strict=True):
            self.adjacency.set_block(b.start, a)
        self.episodes = episodes
        self.measured.history = deque(history)
        self._rng, self.measured.rng = rng, noise_rng
        self._episodes = int(state["episodes_started"])
        if self.firmware is not None:
            self.firmware.tick = int(state["inner_tick"])
        now = dataclasses.asdict(self.config)
        changed = sorted(k for k in now if state.get("config", {}).get(k) != now[k])
        if changed:
            logger.warning("%s: this env's settings differ: %s", where, ", ".join(changed))

    def _state_arrays(self) -> dict[str, Array]:
        """The arrays of the state, by name: each restored in place."""
        out: dict[str, Array] = {
            "x": self.x,
            "steps": self.steps,
            "u_prev": self.u_prev,
            "z3_pub": self.z3_pub,
            "rho_d_prev": self.rho_d_prev,
            "fresh": self.fresh,
            "seen_pos": self.seen_pos,
            "seen_vel": self.seen_vel,
            "mass_error": self.mass_error,
            "mass_change": self.mass_change,
            "mass_change_start": self.mass_change_start,
            "mass_change_end": self.mass_change_end,
            "rows.leader": self.rows.leader,
            "rows.gain": self.rows.gain,
        }
        for kind, signals in (
            ("leader", self.leader),
            ("offsets", self.offsets),
            ("force", self.force),
            ("torque", self.torque),
        ):
            for f, a in zip(_SINE_FIELDS, _fields(signals.rows), strict=True):
                out[f"{kind}.{f}"] = a
        for kind, rows in (("fans", self.fans), ("ropes", self.ropes), ("gusts", self.gusts)):
            for column in dataclasses.fields(rows):
                out[f"{kind}.{column.name}"] = getattr(rows, column.name)
        out |= {"torque_bias": self.torque_bias, "motor_tau": self.motor_tau}
        att_observer = self.att.observer if isinstance(self.att, AttitudeSmcLoop) else None
        for loop, obs in (("trans", self.trans.observer), ("att", att_observer)):
            if obs is not None:
                out |= {f"{loop}.z1": obs.z1, f"{loop}.z2": obs.z2, f"{loop}.z3": obs.z3}
        if isinstance(self.att, PidAttitudeLoop):
            assert self.att.pid.prev_omega is not None  # set in _firmware
            out |= {
                "att.integral": self.att.pid.integral,
                "att.prev_omega": self.att.pid.prev_omega,
            }
        if self.lag is not None:
            out |= {"lag.thrust_n": self.lag.thrust_n, "lag.torque_n_m": self.lag.torque_n_m}
        fw = self.firmware
        if fw is not None:
            w, rate = fw.world, fw.rate
            out |= {
                "world.commands": w.commands,
                "world.rotor_thrust_n": w.rotor_thrust_n,
                "world.motor_efficiency": w.motor_efficiency,
                "world.motor_alpha": self.motor_alpha,
                "inner.rho_d": fw.rho_d,
                "inner.thrust_n": fw.thrust_n,
                "inner.flying": fw.flying,
                "inner.restart": fw.restart,
                "inner.rate.prev": rate.prev,
                "inner.rate.dot": rate.dot,
                "inner.rate.since_s": rate.since_s,
                "inner.rate.interval_s": rate.interval_s,
            }
        for f in _REFERENCE_FIELDS:
            out[f"ref.{f}"] = getattr(self.ref, f)
        return out

    # ------------------------------------------------------------------ one period

    def _time(self) -> Array:
        """Every drone's episode time ``k · dt``, as the simulator's (not a running sum)."""
        return np.asarray(self.steps * self.dt, dtype=np.float64)

    def _reference_rows(self, b: slice) -> Reference:
        t = self._time()[b]
        lead = _at(SineSignals(*(a[b] for a in _fields(self.leader.rows))), t)
        off = _at(SineSignals(*(a[b] for a in _fields(self.offsets.rows))), t)
        return Reference(*lead, *off)

    def _update_reference(self) -> None:
        """Every drone's leader ``η_d`` (its episode's, (D, 3)) and offset ``v_i`` with
        derivatives, each at its episode's time: ``self.ref`` until the time moves on."""
        t = self._time()
        self.ref = Reference(*_at(self.leader.rows, t), *_at(self.offsets.rows, t))

    def _consensus(self, pos: Array, vel: Array) -> tuple[Array, Array]:
        """Eqs. (7)–(8) for every drone of the swarm from the states ``pos``, ``vel``."""
        ref = self.ref
        e = consensus_error(self.rows, pos, ref.offset_pos, pos, ref.offset_pos, ref.leader_pos)
        e_dot = consensus_error(self.rows, vel, ref.offset_vel, vel, ref.offset_vel, ref.leader_vel)
        return e, e_dot

    def _observe(self, rows: BoolArray | None = None) -> Array:
        """Measure the drones in ``rows`` (all by default); returns every drone's χ of
        what it measures (eqs. 7–8)."""
        rows = np.ones(self.num_envs, dtype=bool) if rows is None else rows
        self.seen_pos[rows], self.seen_vel[rows] = self.measured.read(rows)
        self._update_reference()
        return observation(*self._consensus(self.seen_pos, self.seen_vel))

    def _disturbances(self, t: Array, pos: Array) -> tuple[Array, Array, Array]:
        """Every drone's disturbance force (D, 3), torque (D, 3) and mass change (D,) at its
        episode time ``t`` (D,) and true position ``pos`` (D, 3); a kind that no drone has
        costs nothing."""
        force = _value_at(self.force.rows, t)
        if self.fans.force_n.any():
            force += self.fans.force(pos, t)
        if self.ropes.mass_kg.any():
            force += self.ropes.force(t)
        if self.gusts.peak_n.any():
            force += self.gusts.force(t)
        torque = _value_at(self.torque.rows, t)
        if self.torque_bias.any():
            torque += self.torque_bias
        active = (self.mass_change_start < t) & (t <= self.mass_change_end)
        return force, torque, self.mass_error + np.where(active, self.mass_change, 0.0)

    def _fly(self, action: Array) -> Array:
        """One period of every drone on the gains of ``action``; returns the commanded ``u``."""
        g, _ = gains_from_action(action, self.config.gain_floor_eps, self.fallback)
        self.gain_source.value = smc_gains_from_rows(g, self.k3, self.boundary)
        v, d = self.scenario.vehicle, self.num_envs
        ref = self.ref
        pos, vel = self.seen_pos, self.seen_vel
        nb = NeighbourStates(
            pos, vel, self.u_prev, self.z3_pub, ref.offset_pos, ref.offset_vel, ref.offset_acc
        )
        cmd = self.trans.step(pos, vel, nb, ref, self.dt)
        rho_d, thrust = attitude_thrust_from_accel(
            cmd.u, np.zeros(d), v.mass_kg, v.gravity_m_s2, self.limits
        )
        self.rho_d_cmd, self.thrust_cmd = rho_d, thrust
        if self.firmware is not None:
            self._fly_firmware(self.firmware, rho_d, thrust)
        else:
            self._fly_simulator(rho_d, thrust)
        self.u_prev = cmd.u
        self.z3_pub = self.trans.z3
        return cmd.u

    def _fly_firmware(self, fw: InnerLoops, rho_d: Array, thrust: Array) -> None:
        """The period's setpoints flown by the firmware, tick by tick as ``mock-px4``'s
        physics flies them (:class:`mock_px4.swarm.Physics`): the disturbances of the tick, the
        setpoint on each attitude period, the inner loops, the world. A fresh drone starts
        its law and setpoint rate afresh, its motors settled at its first command."""
        world = fw.world
        fresh = self.fresh
        if fresh.any():
            settled = fw.airframe.commands(thrust[fresh], np.zeros((int(fresh.sum()), 3)))
            world.commands[fresh] = settled
            world.rotor_thrust_n[fresh] = (
                fw.airframe.thrust_of(settled) * world.motor_efficiency[fresh]
            )
            self.fresh = self._no_rows.copy()
        t = self._time()
        for j in range(self.ticks_per_period):
            force, torque, mass = self._disturbances(t + j * world.h, world.x[:, POS])
            world.force_dist_n[:], world.torque_dist_n_m[:] = force, torque
            world.mass_delta_kg[:] = mass
            if fw.due:  # the setpoint read on every attitude period, as the mock's commander
                fw.fly_all(rho_d, thrust, fresh)
                fresh = self._no_rows  # read-only: no row restarts after the first
            fw.run()
            world.step()

    def _fly_simulator(self, rho_d: Array, thrust: Array) -> None:
        """The period flown by the simulator's loops (:func:`flightapp.sim.runner.fly_period`),
        the disturbances of the period's start held."""
        d = self.num_envs
        if self.fresh.any():
            f = self.fresh
            self.att.reset_rows(f, self.x[:, RHO], self.x[:, OMEGA], rho_d)
            self.rho_d_prev[f] = rho_d[f]
            if self.lag is not None:
                self.lag.start(f, thrust)
            self.fresh = np.zeros(d, dtype=bool)
        rho_d_dot = (rho_d - self.rho_d_prev) / self.dt
        self.rho_d_prev = rho_d
        force, torque, mass = self._disturbances(self._time(), self.x[:, POS])
        inputs = PlantInputs(thrust, np.zeros((d, 3)), force, torque, mass)
        self.x = fly_period(
            self.scenario.vehicle,
            self.x,
            self.att,
            rho_d,
            rho_d_dot,
            thrust,
            inputs,
            self.dt,
            self.scenario.spec.attitude_substeps,
            self.lag,
        )

    def step(self, action: Array) -> StepResult:
        """Apply raw actions (D, 9), one row per drone, and advance one period."""
        e, e_dot = self._consensus(self.x[:, POS], self.x[:, VEL])  # the true error
        u = self._fly(action)
        chi = observation(e, e_dot)
        reward = -(chi**2 @ Q_DIAG + R_DIAG * np.sum(u**2, axis=1))
        self.steps += 1

        # A formation with a non-finite drone fails whole; its rows are zeroed first, as a
        # NaN would reach every drone through the swarm's matrix products (0 · NaN is NaN).
        broken = ~np.isfinite(self.x).all(axis=1) | ~np.isfinite(u).all(axis=1)
        broken |= ~np.isfinite(self.z3_pub).all(axis=1) | ~np.isfinite(reward)
        broken = self._whole_slots(broken)
        self._zero_rows(broken)
        self.measured.push(self.x[:, POS], self.x[:, VEL])
        obs = self._observe()  # at the new time
        e_true, _ = self._consensus(self.x[:, POS], self.x[:, VEL])
        obs[broken] = 0.0
        terminated = self._whole_slots(
            broken | (np.linalg.norm(e_true, axis=1) > self.config.out_of_bounds)
        )
        truncated = ~terminated & (self.steps >= self.max_steps)
        penalty = -self.max_steps * self.config.out_of_bounds**2
        reward = np.where(terminated, penalty, reward)
        final_obs = obs.copy()
        ended = terminated | truncated
        if ended.any():
            for slot in np.unique(self.slot_of[ended]):
                self._install(int(slot), self.draw_episode(self.slot_sizes[slot]))
            self.measured.restart(ended, self.x[:, POS], self.x[:, VEL])
            obs[ended] = self._observe(ended)[ended]
        return StepResult(obs, reward, terminated, truncated, final_obs)

    def _whole_slots(self, rows: BoolArray) -> BoolArray:
        """Every drone of a slot where any drone is in ``rows``."""
        hit = np.zeros(len(self.blocks), dtype=bool)
        hit[self.slot_of[rows]] = True
        return np.asarray(hit[self.slot_of])

    def _zero_rows(self, rows: BoolArray) -> None:
        if not rows.any():
            return
        self.x[rows] = 0.0
        self.u_prev[rows] = 0.0
        self.z3_pub[rows] = 0.0
        for p, v in self.measured.history:
            p[rows], v[rows] = 0.0, 0.0


def _fields(s: SineSignals) -> tuple[Array, Array, Array, Array]:
    return s.offset, s.amp, s.omega_rad_s, s.phase_rad


STATE_FORMAT = 2
"""Layout of :meth:`FormationEnv.state_dict`."""
_SINE_FIELDS = ("offset", "amp", "omega_rad_s", "phase_rad")
_REFERENCE_FIELDS = tuple(f.name for f in dataclasses.fields(Reference))


def _sines_state(s: SineSignals) -> dict[str, Any]:
    return {f: a.tolist() for f, a in zip(_SINE_FIELDS, _fields(s), strict=True)}


def _sines_from_state(state: Mapping[str, Any]) -> SineSignals:
    return SineSignals(*(np.array(state[f], dtype=np.float64) for f in _SINE_FIELDS))


_Rows = TypeVar("_Rows", FanRows, RopeRows, GustRows)


def _rows_state(rows: FanRows | RopeRows | GustRows) -> dict[str, Any]:
    return {f.name: getattr(rows, f.name).tolist() for f in dataclasses.fields(rows)}


def _rows_from_state(cls: type[_Rows], state: Mapping[str, Any]) -> _Rows:
    return cls(
        **{f.name: np.array(state[f.name], dtype=np.float64) for f in dataclasses.fields(cls)}
    )


def _episode_state(ep: Episode) -> dict[str, Any]:
    return {
        "name": ep.name,
        "adjacency": ep.graph.adjacency.tolist(),
        "leader_links": ep.graph.leader.tolist(),
        "leader": _sines_state(ep.leader),
        "offsets": _sines_state(ep.offsets),
        "force_n": _sines_state(ep.force_n),
        "torque_n_m": _sines_state(ep.torque_n_m),
        "mass_error_kg": ep.mass_error_kg.tolist(),
        "mass_change_kg": ep.mass_change_kg.tolist(),
        "fans": _rows_state(ep.fans),
        "ropes": _rows_state(ep.ropes),
        "gusts": _rows_state(ep.gusts),
        "motor_efficiency": ep.motor_efficiency.tolist(),
        "motor_tau_s": ep.motor_tau_s.tolist(),
        "torque_bias_n_m": ep.torque_bias_n_m.tolist(),
        "mass_change_start_s": ep.mass_change_start_s,
        "mass_change_end_s": ep.mass_change_end_s,
    }


def _episode_from_state(state: Mapping[str, Any]) -> Episode:
    return Episode(
        name=str(state["name"]),
        graph=make_graph(state["adjacency"], state["leader_links"]),
        leader=_sines_from_state(state["leader"]),
        offsets=_sines_from_state(state["offsets"]),
        force_n=_sines_from_state(state["force_n"]),
        torque_n_m=_sines_from_state(state["torque_n_m"]),
        mass_error_kg=np.array(state["mass_error_kg"], dtype=np.float64),
        mass_change_kg=np.array(state["mass_change_kg"], dtype=np.float64),
        fans=_rows_from_state(FanRows, state["fans"]),
        ropes=_rows_from_state(RopeRows, state["ropes"]),
        gusts=_rows_from_state(GustRows, state["gusts"]),
        motor_efficiency=np.array(state["motor_efficiency"], dtype=np.float64),
        motor_tau_s=np.array(state["motor_tau_s"], dtype=np.float64),
        torque_bias_n_m=np.array(state["torque_bias_n_m"], dtype=np.float64),
        mass_change_start_s=float(state["mass_change_start_s"]),
        mass_change_end_s=float(state["mass_change_end_s"]),
    )
