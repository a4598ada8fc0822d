"""Paper Algorithm 2 for the whole formation: translational loop at ``dt_s``, attitude
loop and plant at ``dt_s / attitude_substeps``, every drone stepped in one array call.

Neighbour data: positions and velocities are the current ones; each neighbour's virtual
acceleration ``u_j`` is the one it commanded in the previous period (what a distributed
app receives), its disturbance estimate ``z3_j`` is the one it published then.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from flightapp.config import Scenario
from flightapp.control.consensus import ConsensusRows, Reference, consensus_error
from flightapp.control.gain_contract import ACT_DIM, gain_rows
from flightapp.control.graph import Graph
from flightapp.control.loops import AttitudeLaw, NeighbourStates
from flightapp.control.mapping import MappingLimits, attitude_thrust_from_accel
from flightapp.control.trajectory import SineSignals
from flightapp.model.dynamics import (
    OMEGA,
    POS,
    RHO,
    VEL,
    PlantInputs,
    VehicleParams,
    hover_state,
    rk4_step,
    saturate_inputs,
)
from flightapp.sim import controllers
from flightapp.sim.controllers import Controller
from flightapp.sim.disturbance import Disturbance, MassSchedule

Array = NDArray[np.float64]

DIVERGENCE_LIMIT_M = 1.0e3


@dataclass
class SimResult:
    """Time series of one run (K samples, N drones) and its identity."""

    scenario: str
    controller: str
    seed: int
    dt_s: float
    duration_s: float
    t_s: Array  # (K,)
    consensus_error: Array  # (K, N, 3)
    formation_error: Array  # (K, N, 3)
    pos: Array  # (K, N, 3)
    ref_pos: Array  # (K, N, 3)
    u: Array  # (K, N, 3)
    z3: Array  # (K, N, 3) translational disturbance estimate
    disturbance_true: Array  # (K, N, 3) equivalent Δ_i of model (5)
    disturbance_injected: Array  # (K, N, 3) δ_η / (m + Δm)
    gains: Array  # (K, N, 9) translational k1, k2, k4 (x, y, z each) in force that step
    diverged: bool
    wall_s: float


def reference_at(scenario: Scenario, t_s: float) -> Reference:
    lp, lv, la = scenario.formation.leader.evaluate(t_s)
    op, ov, oa = scenario.formation.offsets.evaluate(t_s)
    return Reference(lp[0], lv[0], la[0], op, ov, oa)


def initial_state(scenario: Scenario, seed: int) -> Array:
    """At the formation at t = 0, plus a seeded offset of at most ``spread_m``.

    With ``initial.match_reference_velocity`` the drones start in trimmed flight along the
    reference: its velocity, and the attitude that eq. (6) gives for its acceleration, so
    the run does not open with an attitude step on top of the observers' cold start.
    """
    ref = reference_at(scenario, 0.0)
    n = scenario.formation.graph.size
    rng = np.random.default_rng([seed, 1])  # independent of the disturbance stream
    direction = rng.normal(size=(n, 3))
    direction /= np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-12)
    radius = scenario.spec.initial.spread_m * rng.uniform(0.0, 1.0, (n, 1)) ** (1.0 / 3.0)
    x = hover_state(ref.leader_pos + ref.offset_pos + radius * direction)
    if scenario.spec.initial.match_reference_velocity:
        x[:, VEL] = ref.leader_vel + ref.offset_vel
        v = scenario.vehicle
        limits = mapping_limits(scenario)
        x[:, RHO], _ = attitude_thrust_from_accel(
            ref.leader_acc + ref.offset_acc, np.zeros(n), v.mass_kg, v.gravity_m_s2, limits
        )
    return x


class MotorLag:
    """First-order motor lag of time constant ``τ`` on every drone's thrust (N,) and torque
    (N, 3), applied after saturation: over a step ``h`` of held command ``c`` the output
    moves ``y ← y + (1 − e^{−h/τ}) (c − y)``, exact for a first-order lag (τ = 0: ``y = c``).
    The flown inputs stay within the limits, as the command's do."""

    def __init__(self, time_constant_s: float, n_drones: int) -> None:
        self.time_constant_s = time_constant_s
        self.thrust_n = np.zeros(n_drones)
        self.torque_n_m = np.zeros((n_drones, 3))

    def start(self, rows: NDArray[np.bool_], thrust_n: Array) -> None:
        """Drones in ``rows`` start settled: at ``thrust_n`` (their first command), no torque."""
        self.thrust_n[rows] = thrust_n[rows]
        self.torque_n_m[rows] = 0.0

    def apply(self, thrust_n: Array, torque_n_m: Array, h_s: float) -> tuple[Array, Array]:
        tc = self.time_constant_s
        a = 1.0 if tc <= 0.0 else -math.expm1(-h_s / tc)
        self.thrust_n = self.thrust_n + a * (thrust_n - self.thrust_n)
        self.torque_n_m = self.torque_n_m + a * (torque_n_m - self.torque_n_m)
        return self.thrust_n, self.torque_n_m


def fly_period(
    vehicle: VehicleParams,
    x: Array,
    attitude: AttitudeLaw,
    rho_d: Array,
    rho_d_dot: Array,
    thrust_n: Array,
    inputs: PlantInputs,
    dt_s: float,
    substeps: int,
    lag: MotorLag | None = None,
) -> Array:
    """One translational period: the attitude loop and the plant at ``dt_s / substeps``,
    the thrust command and the disturbances held. Shared by the simulator and the
    training environments so both fly the same physics; ``lag`` (the training
    environment's motor model) sits between the saturated command and the plant."""
    h = dt_s / substeps
    for j in range(substeps):
        # Within a period the attitude reference moves on at the commanded rate.
        tau = attitude.step(x[:, RHO], x[:, OMEGA], rho_d + rho_d_dot * (j * h), rho_d_dot, h)
        inputs.thrust_n, inputs.torque_n_m = saturate_inputs(vehicle, thrust_n, tau)
        if lag is not None:
            inputs.thrust_n, inputs.torque_n_m = lag.apply(inputs.thrust_n, inputs.torque_n_m, h)
        x = rk4_step(vehicle, x, inputs, h)
    return x


def mapping_limits(scenario: Scenario) -> MappingLimits:
    return MappingLimits(
        tilt_max_rad=math.radians(scenario.spec.control.tilt_max_deg),
        thrust_max_n=scenario.vehicle.thrust_max_n,
    )


def replicate(scenario: Scenario, copies: int) -> Scenario:
    """The scenario's formation ``copies`` times over, as one swarm of ``copies · N`` drones
    in which no copy hears another: a block-diagonal graph, the offsets repeated. Each copy
    then flies exactly what the formation flies alone, so one array call steps every copy
    (``simulate_seeds``)."""
    if copies == 1:
        return scenario
    f = scenario.formation
    adjacency = np.asarray(np.kron(np.eye(copies), f.graph.adjacency), dtype=np.float64)
    graph = Graph(adjacency, np.tile(f.graph.leader, copies))
    formation = dataclasses.replace(
        f,
        drone_ids=tuple(range(1, copies * len(f.drone_ids) + 1)),
        graph=graph,
        offsets=SineSignals.stack([f.offsets] * copies),
    )
    return dataclasses.replace(scenario, formation=formation)


def simulate(
    scenario: Scenario,
    controller: str | Controller,
    seed: int,
    disturbance: Disturbance | None = None,
) -> SimResult:
    """Run one scenario with one controller on the seed's disturbance draws.

    ``controller`` is a registry name or an already built :class:`Controller`;
    ``disturbance`` replaces the seed's draws (the training environment's equivalence
    test uses it).
    """
    (result,) = _simulate(scenario, controller, [seed], disturbance)
    return result


def simulate_seeds(scenario: Scenario, controller: str, seeds: Sequence[int]) -> list[SimResult]:
    """:func:`simulate` for every seed at once: the formation replicated once per seed
    (:func:`replicate`), every copy on its own seed's draws, all stepped in one array
    call. Each result equals its own :func:`simulate` to rounding; a copy that diverges
    stops alone. ``wall_s`` of each is its share of the batch's wall time."""
    return _simulate(scenario, controller, list(seeds), None)


def _simulate(
    scenario: Scenario,
    controller: str | Controller,
    seeds: list[int],
    disturbance: Disturbance | None,
) -> list[SimResult]:
    spec = scenario.spec
    vehicle = scenario.vehicle
    copies, n = len(seeds), scenario.formation.graph.size
    swarm = replicate(scenario, copies)
    total = copies * n
    dt = spec.dt_s
    steps = round(spec.duration_s / dt)
    if isinstance(controller, str):
        name, ctrl = controller, controllers.get(controller).build(swarm)
    elif copies == 1:
        name, ctrl = "custom", controller
    else:
        raise ValueError("a built controller flies one seed; pass a registry name")
    if disturbance is not None and copies == 1:
        dist = disturbance
    else:
        dist = Disturbance.stack([Disturbance.draw(spec.disturbances, n, s) for s in seeds])
    one = MassSchedule.build(spec.mass_changes, scenario.formation.drone_ids)
    mass = dataclasses.replace(one, masks=np.tile(one.masks, (1, copies)))
    limits = mapping_limits(scenario)
    rows = ConsensusRows.of(swarm.formation.graph)
    drag_over_m = vehicle.drag_trans_n_s_m / vehicle.mass_kg
    yaw_sp = np.zeros(total)

    out = {
        k: np.zeros((steps, total, 3)) for k in ("e", "f", "pos", "ref", "u", "z3", "dtrue", "dinj")
    }
    gains = np.zeros((steps, total, ACT_DIM))
    t_s = np.arange(steps, dtype=np.float64) * dt

    x = np.concatenate([initial_state(scenario, seed) for seed in seeds])
    ctrl.translational.reset(x[:, POS], x[:, VEL])
    u_prev = np.zeros((total, 3))
    z3_pub = np.zeros((total, 3))
    rho_d_prev: Array | None = None
    stopped = np.full(copies, -1)  # the step each copy diverged at, -1 while it flies
    started = time.perf_counter()
    for k in range(steps):
        t = k * dt
        ref = reference_at(swarm, t)
        pos, vel = x[:, POS].copy(), x[:, VEL].copy()
        nb = NeighbourStates(
            pos, vel, u_prev, z3_pub, ref.offset_pos, ref.offset_vel, ref.offset_acc
        )
        cmd = ctrl.translational.step(pos, vel, nb, ref, dt)
        rho_d, thrust = attitude_thrust_from_accel(
            cmd.u, yaw_sp, vehicle.mass_kg, vehicle.gravity_m_s2, limits
        )
        if rho_d_prev is None:
            ctrl.attitude.reset(x[:, RHO], x[:, OMEGA], rho_d)
            rho_d_prev = rho_d
        rho_d_dot = (rho_d - rho_d_prev) / dt
        rho_d_prev = rho_d

        inputs = PlantInputs(
            thrust_n=thrust,
            torque_n_m=np.zeros((total, 3)),
            force_dist_n=dist.force_n.position(t),
            torque_dist_n_m=dist.torque_n_m.position(t),
            mass_delta_kg=mass.at(t),
        )
        out["dinj"][k] = inputs.force_dist_n / (vehicle.mass_kg + inputs.mass_delta_kg)[:, None]

        x = fly_period(
            vehicle, x, ctrl.attitude, rho_d, rho_d_dot, thrust, inputs, dt, spec.attitude_substeps
        )

        # Equivalent disturbance of model (5), averaged over the step, for the observer plot.
        out["dtrue"][k] = (x[:, VEL] - vel) / dt - (-drag_over_m * vel + cmd.u)
        u_prev = cmd.u
        z3_pub = ctrl.translational.z3
        out["e"][k] = consensus_error(
            rows, pos, ref.offset_pos, pos, ref.offset_pos, ref.leader_pos
        )
        out["f"][k] = pos - ref.leader_pos - ref.offset_pos
        out["pos"][k] = pos
        out["ref"][k] = ref.leader_pos + ref.offset_pos
        out["u"][k] = cmd.u
        out["z3"][k] = cmd.z3
        gains[k] = gain_rows(cmd.gains, total)
        lost = _diverged(x, u_prev, z3_pub, copies) & (stopped < 0)
        stopped[lost] = k
        if (stopped >= 0).all():
            break
        if (stopped >= 0).any():
            # A copy that diverged must not reach the others through the graph's matrix
            # products (0 · NaN is NaN): from then on it hovers at the origin, silent.
            gone = np.repeat(stopped >= 0, n)
            x[gone] = hover_state(np.zeros((int(gone.sum()), 3)))
            u_prev, z3_pub = u_prev.copy(), z3_pub.copy()
            u_prev[gone] = z3_pub[gone] = 0.0
    wall = time.perf_counter() - started
    results = []
    for c, seed in enumerate(seeds):
        block = slice(c * n, (c + 1) * n)
        series = {key: a[:, block].copy() for key, a in out.items()}
        g_c = gains[:, block].copy()
        if stopped[c] >= 0:
            for a in (*series.values(), g_c):
                a[stopped[c] + 1 :] = np.nan
        results.append(
            SimResult(
                scenario=scenario.name,
                controller=name,
                seed=seed,
                dt_s=dt,
                duration_s=spec.duration_s,
                t_s=t_s,
                consensus_error=series["e"],
                formation_error=series["f"],
                pos=series["pos"],
                ref_pos=series["ref"],
                u=series["u"],
                z3=series["z3"],
                disturbance_true=series["dtrue"],
                disturbance_injected=series["dinj"],
                gains=g_c,
                diverged=bool(stopped[c] >= 0),
                wall_s=wall / copies,
            )
        )
    return results


def _diverged(x: Array, u: Array, z3: Array, copies: int) -> NDArray[np.bool_]:
    """Per copy: a state, command or estimate that is not finite, or a drone beyond
    ``DIVERGENCE_LIMIT_M``."""
    bad = ~np.isfinite(x).all(axis=1) | ~np.isfinite(u).all(axis=1)
    bad |= ~np.isfinite(z3).all(axis=1)
    with np.errstate(invalid="ignore"):
        bad |= np.abs(x[:, POS]).max(axis=1) > DIVERGENCE_LIMIT_M
    return np.asarray(bad.reshape(copies, -1).any(axis=1))
