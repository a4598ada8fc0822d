"""Turn validated config models into the core's typed objects."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from flightapp.config import schema
from flightapp.config.errors import ConfigError
from flightapp.config.loader import load, read_json, validate
from flightapp.config.paths import resolve
from flightapp.control.fntsmc import SmcGains
from flightapp.control.ftdo import FtdoParams
from flightapp.control.graph import Graph, GraphError, make_graph
from flightapp.control.trajectory import SineSignals
from flightapp.model.dynamics import VehicleParams
from flightapp.safety.geofence import Fence, FenceError
from flightapp.safety.limits import SafetyConfig


@dataclass(frozen=True)
class FormationConfig:
    """A graph file: drone ids, the validated graph, leader path and offsets."""

    path: Path
    name: str
    drone_ids: tuple[int, ...]
    graph: Graph
    leader: SineSignals  # M = 1
    offsets: SineSignals  # M = N

    def index_of(self, drone_id: int) -> int:
        return self.drone_ids.index(drone_id)

    def place(self, drone_id: int, t_s: float) -> np.ndarray:
        """Where the formation puts ``drone_id`` at path time ``t_s``: ``η_d + v_i``;
        ``place(i, 0)`` is its start point."""
        offset = self.offsets.position(t_s)[self.index_of(drone_id)]
        return np.asarray(self.leader.position(t_s)[0] + offset)


@dataclass(frozen=True)
class Scenario:
    """A scenario file with its graph and vehicle resolved."""

    path: Path
    spec: schema.ScenarioFile
    formation: FormationConfig
    vehicle: VehicleParams
    # The vehicle file's sensors section (the world's magnetometer field and home altitude).
    vehicle_sensors: schema.VehicleSensors = field(default_factory=schema.VehicleSensors)

    @property
    def name(self) -> str:
        return self.spec.name


def _path_signal(p: schema.Path3) -> SineSignals:
    axes = [p.x, p.y, p.z]
    k = max([1, *(len(a.sines) for a in axes if isinstance(a, schema.Axis))])
    offset = np.zeros((1, 3))
    amp, omega, phase = (np.zeros((1, 3, k)) for _ in range(3))
    for i, ax in enumerate(axes):
        if isinstance(ax, schema.Axis):
            offset[0, i] = ax.offset
            for j, sine in enumerate(ax.sines):
                amp[0, i, j] = sine.amp
                omega[0, i, j] = 2.0 * math.pi * sine.freq_hz
                phase[0, i, j] = math.radians(sine.phase_deg)
        else:
            offset[0, i] = ax
    return SineSignals(offset, amp, omega, phase)


def load_formation(path: Path | str) -> FormationConfig:
    """Load a graph file and check Assumption 1, sizes and ids; a bare name (``p1`` or
    ``p1.yaml``) is looked for as :func:`flightapp.config.paths.resolve` says."""
    path = resolve(path, "graphs")
    f = load(schema.GraphFile, path)
    n = len(f.drone_ids)
    if len(set(f.drone_ids)) != n:
        raise ConfigError(path, "drone_ids", "ids must be unique")
    if len(f.adjacency) != n or any(len(row) != n for row in f.adjacency):
        raise ConfigError(path, "adjacency", f"size mismatch: must be {n}x{n} for {n} drone_ids")
    if len(f.leader_links) != n:
        raise ConfigError(path, "leader_links", f"size mismatch: must have {n} entries")
    for i, row in enumerate(f.adjacency):
        for j, value in enumerate(row):
            if value not in (0, 1):
                raise ConfigError(path, f"adjacency[{i}][{j}]", f"must be 0 or 1, not {value}")
    for i, value in enumerate(f.leader_links):
        if value not in (0, 1):
            raise ConfigError(path, f"leader_links[{i}]", f"must be 0 or 1, not {value}")
    if len(f.formation.offsets) != n:
        raise ConfigError(path, "formation.offsets", f"size mismatch: must have {n} entries")
    try:
        graph = make_graph(
            [[float(v) for v in row] for row in f.adjacency], [float(v) for v in f.leader_links]
        )
    except GraphError as exc:
        key = (
            "leader_links"
            if exc.rule == "leader spanning tree" and not any(f.leader_links)
            else "adjacency"
        )
        raise ConfigError(path, key, str(exc)) from None
    return FormationConfig(
        path=path,
        name=f.name,
        drone_ids=tuple(f.drone_ids),
        graph=graph,
        leader=_path_signal(f.formation.leader),
        offsets=SineSignals.stack([_path_signal(p) for p in f.formation.offsets]),
    )


def load_vehicle(path: Path | str) -> VehicleParams:
    return load_vehicle_with_sensors(path)[0]


def load_vehicle_with_sensors(path: Path | str) -> tuple[VehicleParams, schema.VehicleSensors]:
    """A vehicle file's airframe and its sensors section (for the world's sensor suite)."""
    path = resolve(path, "vehicles")
    v = load(schema.VehicleFile, path)
    return _vehicle_params(v), v.sensors


def _vehicle_params(v: schema.VehicleFile) -> VehicleParams:
    i, t = v.inertia_kg_m2, v.torque_max_n_m
    return VehicleParams(
        mass_kg=v.mass_kg,
        inertia_kg_m2=(i[0], i[1], i[2]),
        drag_trans_n_s_m=v.drag_trans_n_s_m,
        drag_rot_n_m_s=v.drag_rot_n_m_s,
        gravity_m_s2=v.gravity_m_s2,
        thrust_max_n=v.thrust_max_n,
        torque_max_n_m=(t[0], t[1], t[2]),
        motor_time_constant_s=v.motor_time_constant_s,
        arm_length_m=v.arm_length_m,
        yaw_moment_per_thrust_m=v.yaw_moment_per_thrust_m,
        thrust_curve=v.thrust_curve,
    )


def load_geofence(path: Path | str) -> SafetyConfig:
    path = resolve(path, "geofence")
    g = load(schema.GeofenceFile, path)
    if g.box is not None:
        corners = [(g.box.x_m[0], g.box.y_m[0]), (g.box.x_m[1], g.box.y_m[0])]
        corners += [(g.box.x_m[1], g.box.y_m[1]), (g.box.x_m[0], g.box.y_m[1])]
    else:
        assert g.polygon_m is not None
        corners = list(g.polygon_m)
    try:
        fence = Fence(np.array(corners, dtype=np.float64), g.floor_m, g.ceiling_m, g.margin_m)
    except FenceError as exc:  # the schema checks all of these first; kept as a backstop
        text = str(exc)
        key = next((k for k in ("ceiling_m", "margin_m") if text.startswith(k)), "")
        key = key or ("box" if g.box is not None else "polygon_m")
        raise ConfigError(path, key, text) from None
    return SafetyConfig(
        path=path,
        name=g.name,
        fence=fence,
        brake_accel_m_s2=g.brake_accel_m_s2,
        action=g.action,
        speed_max_m_s=g.limits.speed_max_m_s,
        accel_max_m_s2=g.limits.accel_max_m_s2,
        tilt_max_rad=float(np.deg2rad(g.limits.tilt_max_deg)),
        mocap_timeout_s=g.mocap_timeout_s,
        neighbour_stale_after_s=g.neighbours.stale_after_s,
        neighbour_land_after_s=g.neighbours.land_after_s,
    )


def _referenced(path: Path, key: str, name: str) -> Path:
    """A file named by a scenario, relative to it; a missing one is the scenario's error."""
    ref = (path.parent / name).resolve()
    if not ref.is_file():
        raise ConfigError(path, key, f"no such file: {ref}")
    return ref


def _check_masses(path: Path, changes: list[schema.MassChange], mass_kg: float) -> None:
    """Every drone's mass plus the changes active at a time (``start_s < t <= end_s``,
    overlapping ones add up) stays > 0; the active set only changes at starts and ends."""
    times = sorted({t for c in changes for t in (c.start_s, c.end_s)})
    drones = sorted({d for c in changes for d in c.drones})
    for t in times:
        for d in drones:
            active = [
                k for k, c in enumerate(changes) if d in c.drones and c.start_s < t <= c.end_s
            ]
            if active and mass_kg + sum(changes[k].delta_kg for k in active) <= 0.0:
                raise ConfigError(
                    path,
                    f"mass_changes[{active[-1]}].delta_kg",
                    f"mass plus delta_kg must stay > 0 (drone {d} at t = {t:g} s)",
                )


def load_scenario(path: Path | str) -> Scenario:
    """Load a scenario and the graph and vehicle files it names (paths relative to it); a
    bare name is looked for as :func:`flightapp.config.paths.resolve` says."""
    path = resolve(path, "scenarios")
    spec = load(schema.ScenarioFile, path)
    formation = load_formation(_referenced(path, "graph", spec.graph))
    vehicle, sensors = load_vehicle_with_sensors(_referenced(path, "vehicle", spec.vehicle))
    ids = set(formation.drone_ids)
    for k, change in enumerate(spec.mass_changes):
        bad = [d for d in change.drones if d not in ids]
        if bad:
            raise ConfigError(
                path, f"mass_changes[{k}].drones", f"drone {bad[0]} is not in the graph"
            )
    for k, weight in enumerate(spec.suspended_masses):
        if weight.drone not in ids:
            raise ConfigError(
                path, f"suspended_masses[{k}].drone", f"drone {weight.drone} is not in the graph"
            )
    for k, fault in enumerate(spec.faults):
        if fault.drone not in ids:
            raise ConfigError(
                path, f"faults[{k}].drone", f"drone {fault.drone} is not in the graph"
            )
    _check_masses(path, spec.mass_changes, vehicle.mass_kg)
    if spec.dt_s * 10 > spec.duration_s:
        raise ConfigError(path, "duration_s", "must be at least 10 * dt_s")
    steps = spec.duration_s / spec.dt_s
    if steps * len(ids) > schema.MAX_SAMPLES:
        raise ConfigError(
            path,
            "dt_s",
            f"duration_s / dt_s = {steps:.4g} steps for {len(ids)} drones is more than "
            f"{schema.MAX_SAMPLES} samples (the simulator's arrays would not fit in memory)",
        )
    for name, dist in (("force_n", spec.disturbances.force_n),
                       ("torque_n_m", spec.disturbances.torque_n_m)):  # fmt: skip
        if dist.amp_max > 0 and dist.period_min_s < 2 * spec.dt_s:
            raise ConfigError(
                path,
                f"disturbances.{name}.period_min_s",
                f"must be at least 2 * dt_s ({2 * spec.dt_s:g} s): faster than the step samples",
            )
    return Scenario(
        path=path, spec=spec, formation=formation, vehicle=vehicle, vehicle_sensors=sensors
    )


def load_tuned_gains(path: Path) -> SmcGains:
    """A CMA-ES gain file (``deploy/policies/position_cmaes.json``): its ``k1`` … ``k4`` and
    ``sign_boundary`` validated like a scenario's (finite, > 0, ``sign_boundary`` >= 0)."""
    return smc_gains(_tuned_file(path))


def with_tuned_gains(scenario: Scenario, path: Path) -> Scenario:
    """``scenario`` flying a CMA-ES gain file's translational ``k1``, ``k2``, ``k4``: the
    gains CMA-ES searched (``flightapp.train.cmaes``); ``k3`` and the sign boundary stay the
    scenario's. The file is read and checked as :func:`load_tuned_gains` does."""
    tuned = _tuned_file(path)
    control = scenario.spec.control
    trans = replace(control.translational, k1=tuned.k1, k2=tuned.k2, k4=tuned.k4)
    spec = replace(scenario.spec, control=replace(control, translational=trans))
    return replace(scenario, spec=spec)


def _tuned_file(path: Path) -> schema.TunedGainsFile:
    return validate(schema.TunedGainsFile, read_json(path), path)


def smc_gains(s: schema.Smc | schema.TunedGainsFile) -> SmcGains:
    return SmcGains.of(
        np.asarray(s.k1), np.asarray(s.k2), np.asarray(s.k3), np.asarray(s.k4), s.sign_boundary
    )


def ftdo_params(f: schema.Ftdo) -> FtdoParams:
    return FtdoParams(
        omega=(f.omega[0], f.omega[1], f.omega[2]), switch_threshold=f.switch_threshold
    )
