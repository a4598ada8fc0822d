"""The batched formation environment flies the simulator's formation, drone by drone."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from flightapp.config import FormationConfig, Scenario, load_scenario, schema, smc_gains
from flightapp.control.gain_contract import constant_action
from flightapp.sim.disturbance import Disturbance
from flightapp.sim.runner import simulate
from flightapp.train.formation_env import DEFAULT_GRAPHS, Episode, FormationEnv, FormationEnvConfig

ROOT = Path(__file__).resolve().parents[1]
# A gain floor of 0.25 makes (g − ε) + ε == g exactly for the scenario's gains, so the
# constant action and the constant-gain controller fly bit-identical gains.
EXACT_EPS = 0.25
PLAIN = {
    "inner_loop": "simulator",
    "motor_lag": False,
    "mocap_noise": False,
    "mocap_latency": False,
    "mass_error_frac": 0.0,
    "mass_change_probability": 0.0,
    "fan_probability": 0.0,
    "rope_probability": 0.0,
    "gust_probability": 0.0,
    "motor_spread_frac": 0.0,
    "motor_lag_spread_frac": 0.0,
    "cog_offset_max_m": 0.0,
}
"""The flight-like options off: what ``flightapp-sim`` flies."""


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    return load_scenario(ROOT / "deploy" / "scenarios" / "s1.yaml")


def _constant(scenario: Scenario, env: FormationEnv, eps: float) -> np.ndarray:
    gains = smc_gains(scenario.spec.control.translational)
    return np.tile(constant_action(gains, eps), (env.num_envs, 1))


def _plain_run(base: Scenario, ep: Episode, duration_s: float) -> np.ndarray:
    """Positions (K, N, 3) that ``flightapp-sim`` flies for the episode's formation, leader,
    offsets and disturbance draw, with ``fntsmc-ftdo``'s constant gains."""
    formation = FormationConfig(
        path=base.formation.path,
        name=ep.name,
        drone_ids=tuple(range(1, ep.size + 1)),
        graph=ep.graph,
        leader=ep.leader,
        offsets=ep.offsets,
    )
    spec = dataclasses.replace(
        base.spec,
        duration_s=duration_s,
        mass_changes=[],
        initial=schema.Initial(spread_m=0.0, match_reference_velocity=True),
    )
    single = dataclasses.replace(base, spec=spec, formation=formation)
    dist = Disturbance(force_n=ep.force_n, torque_n_m=ep.torque_n_m)
    return simulate(single, "fntsmc-ftdo", seed=0, disturbance=dist).pos


def test_star_and_ring_equal_the_plain_simulator_drone_by_drone(scenario: Scenario) -> None:
    """One batch holds s1's star, a 5-drone ring and p2's chain (heterogeneous blocks of one
    swarm); each formation's every drone flies what the simulator flies alone, for 10 s."""
    cfg = FormationEnvConfig(
        slot_sizes=(6, 5, 4), graphs=("s1", "ring5", "p2"), gain_floor_eps=EXACT_EPS, **PLAIN
    )
    env = FormationEnv(scenario, cfg)
    env.reset(seed=3)
    episodes = list(env.episodes)
    assert [ep.name for ep in episodes if ep is not None] == ["s1", "ring5", "p2"]
    action = _constant(scenario, env, EXACT_EPS)
    positions = np.zeros((env.max_steps, env.num_envs, 3))
    for k in range(env.max_steps):
        positions[k] = env.x[:, 0:3]
        r = env.step(action)
        assert not r.terminated.any()
    assert r.truncated.all()  # the 10 s time limit, every drone at once
    for slot, ep in enumerate(episodes):
        assert ep is not None
        plain = _plain_run(scenario, ep, cfg.episode_s)
        flown = positions[:, env.blocks[slot]]
        assert np.ptp(flown[:, :, 0]) > 1.0  # the drones do move along the leader's path
        np.testing.assert_allclose(flown, plain, rtol=0, atol=1e-9)


def _rollout(
    scenario: Scenario, cfg: FormationEnvConfig, seed: int, steps: int = 60
) -> tuple[list[str], np.ndarray, np.ndarray]:
    env = FormationEnv(scenario, cfg)
    obs = [env.reset(seed)]
    rewards = []
    rng = np.random.default_rng(0)  # the same actions for every seed
    base = _constant(scenario, env, cfg.gain_floor_eps)
    for _ in range(steps):
        r = env.step(base + rng.normal(0.0, 0.3, base.shape))
        going = ~(r.terminated | r.truncated)
        np.testing.assert_array_equal(r.final_obs[going], r.obs[going])
        obs.append(r.obs)
        rewards.append(r.reward)
    names = [ep.name for ep in env.episodes if ep is not None]
    return names, np.array(obs), np.array(rewards)


def test_the_same_seed_gives_the_same_episodes_bit_for_bit(scenario: Scenario) -> None:
    # 0.25 s episodes: the 60 steps restart every slot twice, so the redraws are covered.
    cfg = FormationEnvConfig(episodes=6, episode_s=0.25)
    names, obs, rewards = _rollout(scenario, cfg, seed=5)
    names_again, obs_again, rewards_again = _rollout(scenario, cfg, seed=5)
    assert names == names_again
    np.testing.assert_array_equal(obs, obs_again)
    np.testing.assert_array_equal(rewards, rewards_again)
    other_names, other_obs, _ = _rollout(scenario, cfg, seed=6)
    assert other_names != names or not np.array_equal(other_obs[0], obs[0])
    assert not np.any(np.all(other_obs == obs, axis=(1, 2))[1:])  # no step alike


def test_mixed_slots_draw_every_kind_of_graph(scenario: Scenario) -> None:
    env = FormationEnv(scenario, FormationEnvConfig(episodes=6, episode_s=0.05))
    assert env.slot_sizes == [3, 4, 5, 6, 7, 8]
    env.reset(seed=1)
    action = _constant(scenario, env, env.config.gain_floor_eps)
    seen: set[str] = set()
    for _ in range(150):  # 30 episodes per slot
        seen |= {ep.name for ep in env.episodes if ep is not None}
        env.step(action)
    assert seen == set(DEFAULT_GRAPHS)  # s1, s2, p1, p2, stars and rings of 3 to 8
    assert env.episodes_started == 31 * env.num_envs


def test_a_nan_action_row_flies_the_constant_gains(scenario: Scenario) -> None:
    """gains_from_action's rule per drone: a row with a NaN or +inf flies the scenario's
    constant gains, exactly as the constant action does; the other rows keep theirs."""
    cfg = FormationEnvConfig(slot_sizes=(6, 5), graphs=("s1", "ring5"), gain_floor_eps=EXACT_EPS)
    constant = _constant(scenario, FormationEnv(scenario, cfg), EXACT_EPS)
    action = constant + 0.3
    with_nan, with_const = action.copy(), action.copy()
    with_nan[1] = np.nan
    with_nan[7, 4] = np.inf
    with_const[[1, 7]] = constant[[1, 7]]
    envs = [FormationEnv(scenario, cfg) for _ in range(2)]
    results = []
    for env, a in zip(envs, (with_nan, with_const), strict=True):
        env.reset(seed=2)
        results.append([env.step(a) for _ in range(30)])
    g = envs[0].gain_source.value
    base = smc_gains(scenario.spec.control.translational)
    for name in ("k1", "k2", "k4"):
        np.testing.assert_array_equal(
            getattr(g, name)[[1, 7]], np.tile(getattr(base, name), (2, 1))
        )
        np.testing.assert_array_equal(getattr(g, name)[0], getattr(base, name) + 0.3)
    for a, b in zip(*results, strict=True):
        np.testing.assert_array_equal(a.obs, b.obs)
        np.testing.assert_array_equal(a.reward, b.reward)
    assert np.all(np.isfinite(results[0][-1].obs))


@pytest.mark.parametrize("graph", ["s1", "ring5"])
def test_every_drone_observes_its_own_error(scenario: Scenario, graph: str) -> None:
    """Renumbering the drones of a formation renumbers their observations and rewards (each
    row is its own drone's χ), from the first period on, with every flight-like option on
    and every lab disturbance present (the ropes released within the 0.6 s episode), each
    drone its own rotors, lag and centre of gravity.

    Not to the bit: the drones start on their references, where the consensus error is a
    few 1e-16 whose reordered sums differ in the last bit, and the sliding surface's
    fractional powers (|e|^½ of 1e-16 is 1e-8) grow that to a few 1e-6 in 60 periods. A
    drone's rope, rotors, lag or torque given to another shows 1e-3 to 1e-1 by then."""
    cfg = FormationEnvConfig(
        slot_sizes=(6 if graph == "s1" else 5,),
        graphs=(graph,),
        mocap_noise=False,  # noise rows would not follow the drones
        mocap_latency=True,
        episode_s=0.6,
        fan_probability=1.0,
        rope_probability=1.0,
        gust_probability=1.0,
    )
    envs = [FormationEnv(scenario, cfg) for _ in range(2)]
    for env in envs:
        env.reset(seed=1)
    ep = envs[0].draw_episode(cfg.slot_sizes[0])
    assert ep.fans.force_n.any() and ep.gusts.peak_n.all() and ep.ropes.mass_kg.all()
    assert np.ptp(ep.ropes.start_s) > 0.1 and np.ptp(ep.motor_tau_s) > 0.0
    order = np.random.default_rng(4).permutation(ep.size)
    assert not np.array_equal(order, np.arange(ep.size))
    obs_a = envs[0].set_episode(0, ep)
    obs_b = envs[1].set_episode(0, ep.permuted(order))
    np.testing.assert_allclose(obs_b, obs_a[order], rtol=0, atol=1e-12)
    rng = np.random.default_rng(9)
    base = _constant(scenario, envs[0], cfg.gain_floor_eps)
    for _ in range(envs[0].max_steps - 1):
        action = base + rng.normal(0.0, 0.3, base.shape)  # each drone its own gains
        a, b = envs[0].step(action), envs[1].step(action[order])
        np.testing.assert_allclose(b.obs, a.obs[order], rtol=0, atol=1e-4)
        np.testing.assert_allclose(b.reward, a.reward[order], rtol=1e-3, atol=1e-6)
    # The rows are not all alike: the drones of a formation see different errors.
    assert np.ptp(a.obs, axis=0).max() > 1e-3


def test_latency_shows_the_state_of_one_period_ago(scenario: Scenario) -> None:
    cfg = FormationEnvConfig(slot_sizes=(4,), graphs=("p1",), mocap_noise=False, mocap_latency=True)
    env = FormationEnv(scenario, cfg)
    env.reset(seed=0)
    action = _constant(scenario, env, cfg.gain_floor_eps)
    env.step(action)
    before = env.x.copy()
    env.step(action)
    np.testing.assert_array_equal(env.seen_pos, before[:, 0:3])
    np.testing.assert_array_equal(env.seen_vel, before[:, 3:6])
    assert not np.array_equal(env.seen_pos, env.x[:, 0:3])
    noisy = FormationEnv(
        scenario, dataclasses.replace(cfg, mocap_noise=True, velocity_noise_m_s=0.02)
    )
    noisy.reset(seed=0)
    for _ in range(2):
        noisy.step(action)
    err = noisy.seen_pos - before[:, 0:3]
    assert 0.0 < np.abs(err).max() < 0.0045  # 0.7 mm std noise on that same state
    vel_err = noisy.seen_vel - before[:, 3:6]
    assert 0.005 < np.abs(vel_err).max() < 0.12  # and 20 mm/s on its velocity


def test_a_broken_formation_ends_alone_and_whole(scenario: Scenario) -> None:
    """A NaN in one formation's state terminates all of its drones with the penalty; the
    other formation flies on, bit for bit as it would have (0 · NaN never reaches it)."""
    # Mocap noise off: the restart draws noise for the star, which would shift the ring's.
    cfg = FormationEnvConfig(slot_sizes=(6, 5), graphs=("s1", "ring5"), mocap_noise=False)
    envs = [FormationEnv(scenario, cfg) for _ in range(2)]
    action = _constant(scenario, envs[0], cfg.gain_floor_eps)
    for env in envs:
        env.reset(seed=8)
        env.step(action)
    envs[0].force.rows.amp[2] = np.nan  # a NaN force on drone 3 for the next period
    a, b = envs[0].step(action), envs[1].step(action)
    star, ring = envs[0].blocks
    assert a.terminated[star].all() and not a.terminated[ring].any()
    assert not a.truncated.any()
    np.testing.assert_array_equal(a.reward[star], -envs[0].max_steps * cfg.out_of_bounds**2)
    np.testing.assert_array_equal(a.final_obs[star], 0.0)
    assert np.all(np.isfinite(a.obs))  # the star restarted on a new draw
    for key in ("obs", "reward"):
        np.testing.assert_array_equal(getattr(a, key)[ring], getattr(b, key)[ring])
    for _ in range(20):
        a, b = envs[0].step(action), envs[1].step(action)
        np.testing.assert_array_equal(a.obs[ring], b.obs[ring])


def test_leaving_the_bound_terminates_the_formation(scenario: Scenario) -> None:
    cfg = FormationEnvConfig(slot_sizes=(4,), graphs=("p1",), out_of_bounds=0.05)
    env = FormationEnv(scenario, cfg)
    env.reset(seed=3)
    action = np.full((env.num_envs, 9), -1.0)  # the gain floor cannot hold 5 cm for long
    for _ in range(env.max_steps):
        r = env.step(action)
        if r.terminated.any():
            break
    assert r.terminated.all() and not r.truncated.any()
    assert env.episodes_started == 2 * env.num_envs


def test_bad_configurations_are_refused(scenario: Scenario) -> None:
    with pytest.raises(ValueError, match="no graph of \\[9\\] drones"):
        FormationEnv(scenario, FormationEnvConfig(slot_sizes=(9,)))
    with pytest.raises(ValueError, match="unknown graph 'hex6'"):
        FormationEnv(scenario, FormationEnvConfig(graphs=("hex6",)))
    env = FormationEnv(scenario, FormationEnvConfig(slot_sizes=(4,), graphs=("p1",)))
    with pytest.raises(ValueError, match="reset it first"):
        env.set_episode(0, env.draw_episode(4))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="slot 0 holds 4 drones, not 6"):
        env.set_episode(
            0, FormationEnv(scenario, FormationEnvConfig(graphs=("s1",))).draw_episode(6)
        )


def test_the_trainer_trains_on_formations_and_exports_a_loadable_policy(tmp_path: Path) -> None:
    """``flightapp-train --env formation``: two seeded PPO iterations on 3 formations (3, 4
    and 5 drones: 12 rows), exported as a policy the simulator and the app load."""
    from flightapp.config.policy_file import load_policy
    from flightapp.train import cli

    argv = [
        "--loop", "position", "--env", "formation", "--envs", "3",
        "--total-episodes", "4", "--stages", "2", "--rollout-steps", "50",
        "--min-buffer-steps", "0", "--minibatch-size", "64", "--update-epochs", "1",
        "--seed", "0", "--stop-after-iterations", "2", "--no-progress-bar",
        "--out", str(tmp_path / "run"), "--export", str(tmp_path / "pos"),
    ]  # fmt: skip
    assert cli.main(argv) == 0
    policy = load_policy(tmp_path / "pos", loop="position")
    gains = policy.gains(np.zeros((2, 6)))
    assert gains.shape == (2, 9) and np.all(gains >= 0.01)
    rows = (tmp_path / "run" / "progress.csv").read_text(encoding="utf-8").splitlines()
    assert len(rows) == 3 and rows[2].split(",")[4] == str(2 * 12 * 50)  # env_steps
    header = json.loads((tmp_path / "pos.json").read_text(encoding="utf-8"))
    assert header["training"]["env"]["episodes"] == 3
    assert header["training"]["env"]["motor_lag"] is True


def test_the_formation_env_trains_the_position_loop_only(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from flightapp.train import cli

    argv = ["--loop", "attitude", "--env", "formation", "--out", str(tmp_path / "run")]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.splitlines() == [err] and "formation trains the position loop only" in err
    assert not (tmp_path / "run").exists()


# ---------------------------------------------------------------------------------------------
# Saving and restoring: a resumed training run continues bit for bit
# ---------------------------------------------------------------------------------------------

RESUME_ENV = FormationEnvConfig(
    slot_sizes=(3, 4),
    graphs=("star3", "ring3", "ring4", "p1"),
    episode_s=0.15,
    initial_spread_m=0.05,
    mass_change_probability=1.0,
    mocap_noise=True,
    mocap_latency=True,
    velocity_noise_m_s=0.02,
    fan_probability=1.0,
    rope_probability=0.5,
    gust_probability=1.0,
)
"""Two slots that draw among two graphs each, every flight-like option on (the firmware's
inner loop with each drone's rotors, noise on position and velocity, latency), a mass
change, fans and a gust in every episode, ropes on half the drones and a random start: all
of the state. 15-period episodes, so a 10-step rollout checkpoints mid-episode after a
redraw."""
SIMULATOR_RESUME = dataclasses.replace(
    RESUME_ENV, inner_loop="simulator", motor_spread_frac=0.0, motor_lag_spread_frac=0.0
)
"""The same on the simulator's inner loop (and its motor lag)."""


def _stepped(scenario: Scenario, cfg: FormationEnvConfig, seed: int, steps: int) -> FormationEnv:
    env = FormationEnv(scenario, cfg)
    env.reset(seed)
    base = _constant(scenario, env, cfg.gain_floor_eps)
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        env.step(base + rng.normal(0.0, 0.3, base.shape))
    return env


@pytest.mark.parametrize(
    "cfg",
    [RESUME_ENV, dataclasses.replace(RESUME_ENV, inner_law="pid"), SIMULATOR_RESUME],
    ids=["firmware", "firmware-pid", "simulator"],
)
def test_a_restored_env_continues_bit_for_bit(
    scenario: Scenario, cfg: FormationEnvConfig, tmp_path: Path
) -> None:
    """The state survives torch.save / torch.load(weights_only=True) (a checkpoint's path), and
    an env of the same configuration that ran other episodes continues exactly: every step's
    result, redraws included, and the drones' states. One slot flies a renumbered formation
    (its leader link on drone 3), which no draw gives: the saved graph rows are what it flies."""
    import torch

    env = _stepped(scenario, cfg, seed=5, steps=23)
    base = _constant(scenario, env, cfg.gain_floor_eps)
    env.set_episode(1, env.draw_episode(4).permuted([2, 0, 3, 1]))
    for _ in range(5):
        env.step(base)
    assert env.rows.leader[3 + 1] == 1.0 and env.rows.leader[3] == 0.0
    torch.save(env.state_dict(), tmp_path / "env.pt")
    other = _stepped(scenario, cfg, seed=9, steps=4)
    assert not np.array_equal(other.x, env.x)
    other.load_state_dict(torch.load(tmp_path / "env.pt", weights_only=True))
    rng = np.random.default_rng(1)
    redraws = 0
    for _ in range(40):
        action = base + rng.normal(0.0, 0.3, base.shape)
        a, b = env.step(action), other.step(action)
        for f in ("obs", "reward", "terminated", "truncated", "final_obs"):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
        redraws += int(a.truncated.any() or a.terminated.any())
    assert redraws >= 2  # the slots were redrawn from the restored generator
    np.testing.assert_array_equal(other.x, env.x)
    assert [e.name for e in other.episodes if e] == [e.name for e in env.episodes if e]
    assert other.episodes_started == env.episodes_started > 2 * env.num_envs


def test_a_state_of_another_layout_is_refused(
    scenario: Scenario, caplog: pytest.LogCaptureFixture
) -> None:
    """A one-line ValueError, and the env it was loaded into is left as it was. A state of
    the same layout under other settings loads, with a warning that names them."""
    saved = _stepped(scenario, RESUME_ENV, seed=5, steps=3).state_dict()
    noisier = _stepped(scenario, dataclasses.replace(RESUME_ENV, mocap_noise_m=0.002), 7, 2)
    with caplog.at_level("WARNING", logger="flightapp.train.formation_env"):
        noisier.load_state_dict(saved)
    assert "settings differ: mocap_noise_m" in caplog.text
    np.testing.assert_array_equal(noisier.x, np.array(saved["arrays"]["x"]))
    for cfg, message in (
        (dataclasses.replace(RESUME_ENV, slot_sizes=(3, 3)), r"slots of \[3, 4\] drones, not"),
        (dataclasses.replace(RESUME_ENV, with_observer=False), "differ in trans.z1"),
        (dataclasses.replace(RESUME_ENV, inner_law="pid"), "differ in att.integral"),
        (SIMULATOR_RESUME, "differ in inner.flying"),  # the firmware's arrays
    ):
        env = _stepped(scenario, cfg, seed=7, steps=2)
        before = env.state_dict()
        with pytest.raises(ValueError, match=message) as err:
            env.load_state_dict(saved)
        assert "\n" not in str(err.value)
        assert env.state_dict() == before


def test_training_on_formations_resumes_bit_for_bit(scenario: Scenario, tmp_path: Path) -> None:
    """Four seeded PPO iterations at once, and two then two more from the checkpoint: the
    same actor and critic weights, normaliser, progress rows and final checkpoint."""
    import torch

    from flightapp.train.ppo import CHECKPOINT_NAME, PPOConfig, read_progress, train

    config = PPOConfig(
        seed=3,
        total_episodes=100,
        stages=1,
        rollout_steps=10,
        min_buffer_steps=0,
        update_epochs=2,
        minibatch_size=16,
        std_decay_every_episodes=5,
        hidden_sizes=(16, 16),
        progress_bar=False,
        stop_after_iterations=4,
    )

    def factory() -> FormationEnv:
        return FormationEnv(scenario, RESUME_ENV)

    full = train(factory, config, tmp_path / "full")
    part = train(factory, dataclasses.replace(config, stop_after_iterations=2), tmp_path / "part")
    saved = torch.load(part.checkpoint_path, weights_only=True)
    assert saved["env_state"] is not None and saved["counters"]["iteration"] == 2
    rest = train(factory, config, tmp_path / "part", resume_from=part.checkpoint_path)

    def same(a: torch.nn.Module, b: torch.nn.Module) -> bool:
        sa, sb = a.state_dict(), b.state_dict()
        return sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)

    assert not same(part.actor, full.actor)  # the last two iterations do train
    assert same(rest.actor, full.actor) and same(rest.critic, full.critic)
    np.testing.assert_array_equal(rest.normalizer.mean, full.normalizer.mean)
    np.testing.assert_array_equal(rest.normalizer.var, full.normalizer.var)
    assert rest.normalizer.count == full.normalizer.count

    def timeless(path: Path) -> list[dict[str, float]]:
        return [{k: v for k, v in r.items() if k != "steps_per_s"} for r in read_progress(path)]

    rows = timeless(full.progress_csv)
    assert [r["iteration"] for r in rows] == [1, 2, 3, 4]
    assert rows[-1]["episodes"] >= 2 * factory().num_envs  # episodes ended (and redrew)
    np.testing.assert_equal(timeless(rest.progress_csv), rows)  # NaN-aware: equal rows
    a = torch.load(tmp_path / "full" / CHECKPOINT_NAME, weights_only=True)
    b = torch.load(tmp_path / "part" / CHECKPOINT_NAME, weights_only=True)
    for key in ("env_state", "obs", "episode_returns", "discounted_returns", "np_rng"):
        assert a[key] == b[key], key
    assert torch.equal(a["torch_rng"], b["torch_rng"])


# ---------------------------------------------------------------------------------------------
# The firmware inner loop is the mock firmware's, drone by drone
# ---------------------------------------------------------------------------------------------


def test_the_firmware_inner_loop_flies_what_the_mock_firmware_flies(scenario: Scenario) -> None:
    """p1's four drones in the env, each with its own rotors, lag and centre of gravity, two
    fans, a released rope each and a mass change: every period, the attitude and thrust
    setpoints the env commanded are flown again by four ``mock-px4`` vehicles, each a world
    of one with the mock's own disturbance environment, as the rehearsals fly it. Their
    states match the env's to 1e-9 over 2 s."""
    from flightapp.model.disturbances import Fan, FanField, SuspendedMass, stack_rows
    from mock_px4.autopilot import Guidance, GuidanceKind
    from mock_px4.environment import Environment, Surroundings
    from mock_px4.vehicle import MockVehicle, MockVehicleConfig, attitude_law

    cfg = FormationEnvConfig(
        slot_sizes=(4,),
        graphs=("p1",),
        episode_s=2.0,
        mass_change_probability=1.0,
        rope_probability=1.0,
        gust_probability=0.0,  # the mock's environment has no gusts (their shape: model tests)
        motor_spread_frac=0.1,
        cog_offset_max_m=0.02,
    )
    env = FormationEnv(scenario, cfg)
    env.reset(seed=4)
    fans = FanField(
        (Fan((4.0, 0.5, 1.5), (-1.0, 0.0), 0.8, 1.0, 4.0), Fan((0.5, -4.0, 1.4), (0.1, 1.0), 0.6)),
        turbulence=0.2,
        seed=7,
    )
    drawn = env.draw_episode(4)
    ep = dataclasses.replace(drawn, fans=stack_rows([fans.rows] * 4))
    env.set_episode(0, ep)
    assert ep.mass_change_kg.any() and ep.ropes.mass_kg.all()
    assert ep.ropes.start_s.min() < 1.5 and np.ptp(ep.motor_efficiency) > 0.05

    v = scenario.vehicle
    vehicles, surroundings = [], []
    for i in range(4):
        mock = MockVehicleConfig(motor_time_constant_s=float(ep.motor_tau_s[i]))
        vehicle = MockVehicle(v, attitude_law(scenario, "fntsmc"), mock)
        vehicle.world.x[0] = env.x[i]
        vehicle.motor_efficiency = ep.motor_efficiency[i]
        rows = slice(i, i + 1)
        torque = ep.torque_n_m
        sines = Disturbance(
            force_n=type(ep.force_n)(*(a[rows] for a in dataclasses.astuple(ep.force_n))),
            torque_n_m=type(torque)(
                torque.offset[rows] + ep.torque_bias_n_m[rows],  # the CoG's constant torque
                torque.amp[rows],
                torque.omega_rad_s[rows],
                torque.phase_rad[rows],
            ),
        )
        r = ep.ropes
        rope = SuspendedMass(
            float(r.mass_kg[i, 0]),
            float(r.start_s[i, 0]),
            float(r.stiffness_hz[i, 0]),
            float(r.damping[i, 0]),
            float(r.gravity_m_s2[i, 0]),
        )

        def mass(t: float, i: int = i) -> float:
            on = ep.mass_change_start_s < t <= ep.mass_change_end_s
            return float(ep.mass_error_kg[i] + (ep.mass_change_kg[i] if on else 0.0))

        vehicles.append(vehicle)
        surroundings.append(Environment([Surroundings(sines, fans, [rope], mass)]))

    action = _constant(scenario, env, cfg.gain_floor_eps)
    for k in range(env.max_steps - 1):
        env.step(action)
        for i, (vehicle, world_env) in enumerate(zip(vehicles, surroundings, strict=True)):
            if k == 0:  # the env starts its motors settled at the first command
                airframe = vehicle.inner.airframe
                settled = airframe.commands(env.thrust_cmd[i : i + 1], np.zeros((1, 3)))
                vehicle.world.commands[:] = settled
                vehicle.world.rotor_thrust_n[:] = (
                    airframe.thrust_of(settled) * ep.motor_efficiency[i]
                )
            g = Guidance(
                GuidanceKind.ATTITUDE,
                attitude_rho=env.rho_d_cmd[i].copy(),
                thrust_frac=float(env.thrust_cmd[i] / v.thrust_max_n),
            )
            for j in range(5):
                world_env.apply(vehicle.world, (5 * k + j) * vehicle.h)
                vehicle.step(g, vehicle.pos, vehicle.vel)
            np.testing.assert_allclose(vehicle.world.x[0], env.x[i], rtol=0, atol=1e-9)
    assert np.ptp(env.x[:, 0]) > 0.5  # the formation did fly
