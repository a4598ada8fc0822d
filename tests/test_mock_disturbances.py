"""Lab disturbances of the mock: fans and a weight on an elastic rope."""

from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np
import pytest

from flightapp.config import load_scenario
from flightapp.model.disturbances import Fan, FanField, SuspendedMass
from flightapp.sim.disturbance import Disturbance
from mock_px4.cli import build, build_parser
from tests.support import run_simulated
from tests.test_mock_ground_station import _take_off, mock_and_gcs

pytestmark = pytest.mark.slow  # simulated flights, seconds of CPU each: not in make check

ROOT = Path(__file__).resolve().parents[1]
FAN = Fan(position_m=(0.0, 0.0, 1.5), direction=(1.0, 0.0), force_n=0.8, width_m=0.5, reach_m=3.0)


def test_fan_pushes_along_its_axis_and_decays() -> None:
    field = FanField((FAN,), turbulence=0.0)
    on_axis = field.force(np.array([1.0, 0.0, 1.5]), 0.0)
    assert on_axis[0] > 0 and on_axis[1] == 0 and on_axis[2] == 0
    np.testing.assert_allclose(on_axis[0], 0.8 / (1 + 1 / 3))
    assert field.force(np.array([3.0, 0.0, 1.5]), 0.0)[0] < on_axis[0]  # further: weaker
    assert field.force(np.array([1.0, 1.0, 1.5]), 0.0)[0] < 0.2 * on_axis[0]  # off axis
    np.testing.assert_array_equal(field.force(np.array([-1.0, 0.0, 1.5]), 0.0), 0.0)  # behind


def test_fan_gusts_are_seeded_and_bounded() -> None:
    a, b = FanField((FAN,), 0.3, seed=4), FanField((FAN,), 0.3, seed=4)
    p = np.array([1.0, 0.0, 1.5])
    samples = np.array([a.force(p, t)[0] for t in np.linspace(0, 10, 500)])
    np.testing.assert_array_equal(samples, [b.force(p, t)[0] for t in np.linspace(0, 10, 500)])
    steady = 0.8 / (1 + 1 / 3)
    assert samples.max() <= 1.3 * steady + 1e-12 and samples.min() >= 0.7 * steady - 1e-12
    assert samples.std() > 0.05 * steady


def test_suspended_mass_rises_overshoots_and_settles_at_its_weight() -> None:
    w = SuspendedMass(mass_kg=0.1, start_s=1.0, stiffness_hz=2.0, damping=0.2)
    assert np.all(w.force(0.5) == 0.0)
    pulls = np.array([-w.force(t)[2] for t in np.linspace(1.0, 6.0, 2000)])
    assert pulls[0] == 0.0
    assert pulls.max() > 1.3 * 0.98  # elastic overshoot
    np.testing.assert_allclose(-w.force(30.0)[2], 0.1 * 9.8, rtol=1e-6)


def test_mock_holds_through_a_released_weight() -> None:
    """A 0.1 kg weight (14 % of the airframe) released in hover: the altitude dips and the
    hold loop brings it back within 0.15 m."""

    async def run() -> None:
        async with mock_and_gcs() as (mock, gcs):
            await _take_off(mock, gcs)
            mock.physics.environment.rows[0].suspended = [SuspendedMass(0.1, mock.now + 0.2)]
            lowest = 10.0
            for _ in range(200):
                lowest = min(lowest, float(mock.vehicle.pos[2]))
                await asyncio.sleep(0.02)
            assert lowest < 1.47  # the weight was felt
            assert abs(mock.vehicle.pos[2] - 1.5) < 0.15 and mock.logic.armed

    run_simulated(run(), 40.0)


def test_scenario_mass_changes_reach_the_mock_vehicle() -> None:
    """s1 takes 0.2 kg off every drone for 0-10 s and puts 0.2 kg on for 10-20 s; the mock
    of drone 2 built from it applies the same Δm(t) as the simulator's schedule."""
    args = build_parser().parse_args(
        ["--id", "2", "--scenario", str(ROOT / "deploy/scenarios/s1.yaml")]
    )
    physics, (mock,) = build(args)
    assert physics.environment.rows[0].mass_delta_kg is not None
    for t, expected in ((5.0, -0.2), (15.0, 0.2), (25.0, 0.0)):
        physics.environment.apply(physics.world, t)
        assert mock.vehicle.mass_delta_kg[0] == pytest.approx(expected)
    other, _ = build(
        build_parser().parse_args(
            ["--id", "9", "--scenario", str(ROOT / "deploy/scenarios/s1.yaml")]
        )
    )
    assert other.environment.rows[0].mass_delta_kg is None  # drone 9 is not in s1's graph


def test_a_worlds_sines_are_each_vehicles_own() -> None:
    """The world evaluates every vehicle's seeded sines at once; each vehicle still gets
    the force and torque of its own draw, and one without a disturbance gets none."""
    args = build_parser().parse_args(["--ids", "1-3", "--seed", "5"])
    physics, _ = build(args)
    physics.environment.rows[1].sines = None
    for t in (0.0, 1.234, 7.5):
        physics.environment.apply(physics.world, t)
        spec = load_scenario(ROOT / "deploy/scenarios/p1.yaml").spec.disturbances
        for i in range(3):
            own = Disturbance.draw(spec, 1, 5 + i)
            want_f = own.force_n.position(t)[0] if i != 1 else np.zeros(3)
            want_t = own.torque_n_m.position(t)[0] if i != 1 else np.zeros(3)
            np.testing.assert_allclose(physics.world.force_dist_n[i], want_f, rtol=0, atol=1e-12)
            np.testing.assert_allclose(physics.world.torque_dist_n_m[i], want_t, rtol=0, atol=1e-12)
        assert np.abs(physics.world.force_dist_n[[0, 2]]).min() > 0.0
