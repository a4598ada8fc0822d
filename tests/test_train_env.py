"""The batched training environment flies the simulator's physics and control code."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from flightapp.config import FormationConfig, Scenario, load_scenario, schema, smc_gains
from flightapp.control.graph import make_graph
from flightapp.control.trajectory import SineSignals
from flightapp.sim.disturbance import Disturbance
from flightapp.sim.runner import simulate
from flightapp.train.envs import PositionEnvConfig, PositionLoopEnv, constant_action

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    return load_scenario(ROOT / "deploy" / "scenarios" / "s1.yaml")


def _single_drone_scenario(
    base: Scenario, env: PositionLoopEnv, j: int
) -> tuple[Scenario, Disturbance]:
    """The plain simulator's scenario for env j's episode: one drone hearing the leader at
    the origin, its reference as the formation offset, the env's disturbance draw."""
    row = slice(j, j + 1)
    # Copies: the env redraws these arrays in place when the episode ends.
    offsets = SineSignals(
        *(
            a[row].copy()
            for a in (env.ref.offset, env.ref.amp, env.ref.omega_rad_s, env.ref.phase_rad)
        )
    )
    formation = FormationConfig(
        path=base.formation.path,
        name="single",
        drone_ids=(1,),
        graph=make_graph([[0.0]], [1.0]),
        leader=SineSignals.zeros(1),
        offsets=offsets,
    )
    spec = dataclasses.replace(
        base.spec,
        duration_s=env.config.episode_s,
        mass_changes=[],
        initial=schema.Initial(spread_m=0.0, match_reference_velocity=False),
    )
    f = env.dist
    force = SineSignals(*(a[row].copy() for a in (f.offset, f.amp, f.omega_rad_s, f.phase_rad)))
    dist = Disturbance(force_n=force, torque_n_m=SineSignals.zeros(1))
    return dataclasses.replace(base, spec=spec, formation=formation), dist


def test_batched_episode_equals_plain_simulator(scenario: Scenario) -> None:
    k = 3
    # A gain floor of 0.25 makes (g − ε) + ε == g exactly for the scenario's gains, so the
    # two paths see bit-identical gains and must agree to rounding.
    # 4 s: a term, a delay or a frame that differs shows within the first second; the
    # training episodes' 10 s only cost the fast tier another 6 s.
    cfg = PositionEnvConfig(num_envs=k, mass_error_max_kg=0.0, gain_floor_eps=0.25, episode_s=4.0)
    env = PositionLoopEnv(scenario, cfg)
    env.reset(seed=11)
    action = np.tile(constant_action(smc_gains(scenario.spec.control.translational), 0.25), (k, 1))
    plain = [_single_drone_scenario(scenario, env, j) for j in range(k)]
    positions = np.zeros((env.max_steps, k, 3))
    for step in range(env.max_steps):
        positions[step] = env.x[:, 0:3]
        env.step(action)
    for j, (single, dist) in enumerate(plain):
        result = simulate(single, "fntsmc-ftdo", seed=0, disturbance=dist)
        # numpy's vectorised sin/pow differ from the short-array path by an ulp; the
        # sliding-mode loop amplifies that to ~1e-7 m over 10 s. Any modelling
        # difference (a term, a delay, a frame) shows up at millimetres or more.
        np.testing.assert_allclose(positions[:, j], result.pos[:, 0], rtol=0, atol=1e-5)
        np.testing.assert_allclose(positions[:50, j], result.pos[:50, 0], rtol=0, atol=1e-12)


def test_episodes_truncate_at_the_time_limit_and_reset(scenario: Scenario) -> None:
    env = PositionLoopEnv(scenario, PositionEnvConfig(num_envs=2, episode_s=0.5))
    obs = env.reset(seed=0)
    action = np.tile(constant_action(smc_gains(scenario.spec.control.translational), 0.01), (2, 1))
    for _ in range(49):
        r = env.step(action)
        assert not r.truncated.any() and not r.terminated.any()
    r = env.step(action)
    assert r.truncated.all() and not r.terminated.any()
    assert env.episodes_started == 4
    # The final observation is the ended episode's; obs is the new episode's first.
    assert not np.allclose(r.final_obs, r.obs)
    np.testing.assert_allclose(r.obs[:, 3:], -env._reference().offset_vel)
    assert obs.shape == (2, 6)


def test_leaving_the_bound_terminates_with_a_penalty(scenario: Scenario) -> None:
    env = PositionLoopEnv(scenario, PositionEnvConfig(num_envs=1, out_of_bounds=0.05))
    env.reset(seed=3)
    # Near-zero gains cannot hold a moving reference within 5 cm for long.
    action = np.full((1, 9), -1.0)
    for _ in range(env.max_steps):
        r = env.step(action)
        if r.terminated[0]:
            break
    assert r.terminated[0] and not r.truncated[0]
    assert r.reward[0] == -env.max_steps * 0.05**2


def test_non_finite_actions_fly_the_loops_constants(scenario: Scenario) -> None:
    """The policy's NaN rule in the trainer too: a row of actions with a NaN or +inf flies
    the scenario's constant gains of the loop (what the exported policy's fallback holds);
    −inf squashes to the floor ε; the other rows keep their own gains."""
    env = PositionLoopEnv(scenario, PositionEnvConfig(num_envs=4))
    env.reset(seed=0)
    action = np.full((4, 9), 0.5)
    action[0] = np.nan
    action[1, 4] = np.inf
    action[2, 7] = -np.inf
    r = env.step(action)
    g = env.gain_source.value
    base = smc_gains(scenario.spec.control.translational)
    for row in (0, 1):
        for name in ("k1", "k2", "k4"):
            np.testing.assert_array_equal(getattr(g, name)[row], getattr(base, name))
    np.testing.assert_array_equal(g.k4[2], [0.51, 0.01, 0.51])
    for name in ("k1", "k2", "k4"):
        np.testing.assert_array_equal(getattr(g, name)[3], np.full(3, 0.51))
    np.testing.assert_array_equal(g.k3, np.tile(base.k3, (4, 1)))
    assert np.all(np.isfinite(r.obs)) and np.all(np.isfinite(r.reward))


def test_attitude_env_rewards_the_tuned_gains_over_the_floor(scenario: Scenario) -> None:
    from flightapp.train.envs import AttitudeLoopEnv, attitude_env_config

    returns = {}
    for name, action in (
        ("tuned", constant_action(smc_gains(scenario.spec.control.attitude), 0.01)),
        ("floor", -np.ones(9)),
    ):
        env = AttitudeLoopEnv(scenario, attitude_env_config(num_envs=8, episode_s=3.0))
        env.reset(seed=5)
        total, terminated = 0.0, 0
        for _ in range(env.max_steps):
            r = env.step(np.tile(action, (8, 1)))
            total += float(r.reward.mean())
            terminated += int(r.terminated.sum())
        returns[name] = total
        assert terminated == 0
        assert env.episodes_started == 16  # every episode truncated once, all restarted
    assert returns["tuned"] > 5.0 * returns["floor"]  # both negative: tuned costs < 1/5
