"""The mock's vehicle: same plant as the simulator, PX4-style inner loops, ground contact."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from flightapp.config import Scenario, load_scenario
from flightapp.model.dynamics import PlantInputs
from flightapp.sim.runner import fly_period
from mock_px4.autopilot import Guidance, GuidanceKind
from mock_px4.vehicle import MockVehicle, MockVehicleConfig, attitude_law

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    return load_scenario(ROOT / "deploy" / "scenarios" / "p1.yaml")


def _vehicle(scenario: Scenario, law: str = "fntsmc", **kw: float) -> MockVehicle:
    cfg = MockVehicleConfig(attitude_law=law, **kw)  # type: ignore[arg-type]
    return MockVehicle(scenario.vehicle, attitude_law(scenario, law), cfg)


def _fly(v: MockVehicle, g: Guidance, seconds: float) -> np.ndarray:
    track = []
    for _ in range(round(seconds * v.config.physics_hz)):
        v.step(g, v.pos, v.vel)
        track.append(v.pos)
    return np.array(track)


@pytest.mark.parametrize("law", ["fntsmc", "pid"])
def test_takeoff_then_hold(scenario: Scenario, law: str) -> None:
    v = _vehicle(scenario, law)
    # Off the start point in x and y, so that the vehicle tilts and the attitude law flies
    # (straight up, both laws see zero attitude error and fly the same bits).
    target = np.array([0.4, -0.3, 1.5])
    _fly(v, Guidance(GuidanceKind.TAKEOFF, target_pos=target, climb_speed_m_s=1.5), 4.0)
    track = _fly(v, Guidance(GuidanceKind.HOLD, target_pos=target), 3.0)
    assert np.abs(track[-500:] - target).max() < 0.05, track[-1]


def test_motors_off_stays_on_the_floor(scenario: Scenario) -> None:
    v = _vehicle(scenario)
    track = _fly(v, Guidance(GuidanceKind.MOTORS_OFF), 2.0)
    assert np.all(track[:, 2] == 0.0) and np.all(np.isfinite(track))


def test_land_descends_and_stays_on_the_floor(scenario: Scenario) -> None:
    v = _vehicle(scenario)
    v.x[0, 2] = 1.0
    track = _fly(v, Guidance(GuidanceKind.LAND, target_pos=np.zeros(3), climb_speed_m_s=-0.7), 4.0)
    assert track[-1, 2] == 0.0 and track.min() >= 0.0
    speeds = -np.diff(track[:, 2]) * v.config.physics_hz
    assert speeds.max() < 1.2  # a controlled descent near the land speed, not a fall


def test_motor_lag_delays_thrust(scenario: Scenario) -> None:
    v = _vehicle(scenario, motor_time_constant_s=0.05)
    v.x[0, 2] = 2.0
    v.step(Guidance(GuidanceKind.ATTITUDE, attitude_rho=np.zeros(3), thrust_frac=0.5), v.pos, v.vel)
    assert 0.0 < v.thrust_n[0] < 0.5 * scenario.vehicle.thrust_max_n * 0.05


def _attitude_commands(k: int, rng: np.random.Generator) -> tuple[np.ndarray, float]:
    rho_d = 0.2 * np.sin(0.05 * k + rng.uniform(0, 0.1, 3)).reshape(1, 3)
    return rho_d, 0.42 + 0.02 * np.sin(0.1 * k)


def test_same_plant_as_the_simulator(scenario: Scenario) -> None:
    """Off the floor, a world tick is the simulator's period: for the same thrust and torque
    commands the same RK4 gives the same trajectory, to the last bit."""
    hz = 100
    world = MockVehicleConfig(physics_hz=hz, attitude_hz=hz).world(scenario.vehicle, 1)
    world.x[0, 2] = 5.0
    x = world.x.copy()
    law = attitude_law(scenario, "fntsmc")
    rng = np.random.default_rng(0)
    rho_prev = None
    for k in range(300):
        rho_d, frac = _attitude_commands(k, rng)
        if rho_prev is None:
            law.reset(x[:, 6:9], x[:, 9:12], rho_d)
            rho_prev = rho_d
        rho_dot = (rho_d - rho_prev) * hz
        rho_prev = rho_d
        thrust = np.array([frac * scenario.vehicle.thrust_max_n])
        torque = law.step(world.x[:, 6:9], world.x[:, 9:12], rho_d, rho_dot, 1.0 / hz)
        world.integrate(thrust, torque)
        inputs = PlantInputs(
            thrust, np.zeros((1, 3)), np.zeros((1, 3)), np.zeros((1, 3)), np.zeros(1)
        )
        x = fly_period(scenario.vehicle, x, _Replay(torque), rho_d, rho_dot, thrust, inputs,
                       1.0 / hz, 1)  # fmt: skip
        np.testing.assert_array_equal(world.x, x)


class _Replay:
    """An attitude law that returns the torque it was given (the simulator's side of the
    comparison above flies exactly the torque the world flew)."""

    def __init__(self, torque: np.ndarray) -> None:
        self.torque = torque

    def reset(self, *_: object) -> None:
        """Nothing to reset: it holds no state but the torque."""

    def step(self, *_: object) -> np.ndarray:
        return self.torque


def test_the_mixer_and_motors_hand_the_plant_the_attitude_laws_wrench(scenario: Scenario) -> None:
    """Without motor lag and within every motor's range, the firmware's mixer and the world's
    motor model give the plant exactly the thrust and torques the attitude law asked for
    (to rounding: the firmware divides by the time between setpoints where the twin
    multiplies by the rate), tick by tick over 3 s of smooth attitude commands. (With the same
    wrench the plant is the simulator's, bit for bit: the test above.)"""
    hz = 250
    v = _vehicle(scenario, physics_hz=hz, attitude_hz=hz, motor_time_constant_s=0.0)
    v.x[0, 2] = 5.0
    twin = attitude_law(scenario, "fntsmc")  # the same law, fed the same states
    rho_prev = None
    for k in range(3 * hz):
        t = k / hz
        rho_d = (0.15 * np.sin(2.0 * t) * np.array([1.0, -0.6, 0.8])).reshape(1, 3)
        frac = 0.42 + 0.02 * np.sin(3.0 * t)
        if rho_prev is None:
            twin.reset(v.x[:, 6:9], v.x[:, 9:12], rho_d)
            rho_prev = rho_d
        torque = twin.step(v.x[:, 6:9], v.x[:, 9:12], rho_d, (rho_d - rho_prev) * hz, 1.0 / hz)
        rho_prev = rho_d
        v.step(Guidance(GuidanceKind.ATTITUDE, attitude_rho=rho_d, thrust_frac=frac), v.pos, v.vel)
        assert v.world.commands.min() > 0.0 and v.world.commands.max() < 1.0  # none saturated
        assert v.world.thrust_n[0] == pytest.approx(frac * scenario.vehicle.thrust_max_n, abs=1e-12)
        np.testing.assert_allclose(v.world.torque_n_m, torque, rtol=0.0, atol=1e-9)
