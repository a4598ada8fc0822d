"""CMA-ES constants on the formation environment (``python -m flightapp.train.cmaes --env
formation``): common random numbers, the episode budget in PPO's unit, the gains through the
gain contract, and the command line's one-line refusals. Tiny runs: 0.3–0.5 s episodes,
formations of 3 and 4 drones, one or two generations."""

from __future__ import annotations

import dataclasses
import json
import shlex
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from flightapp.config import Scenario, load_scenario, load_tuned_gains, smc_gains
from flightapp.control.gain_contract import (
    GAIN_SLICES,
    constant_action,
    gains_from_action,
    gains_vector,
    squash,
)
from flightapp.train import cmaes
from flightapp.train.formation_env import FormationEnv, FormationEnvConfig
from tests.support import assert_usage_error, run_main

ROOT = Path(__file__).resolve().parents[1]
PROG = "python -m flightapp.train.cmaes"
TINY = FormationEnvConfig(episodes=2, episode_s=0.5)
"""Two formations, of 3 and 4 drones (the sizes in turn): 7 rows, 50 periods."""
TINY_ROWS = 7
TINY_GENERATION = cmaes.POPSIZE * TINY_ROWS  # drone episodes of one generation (70)
TINY_03 = dataclasses.replace(TINY, episode_s=0.3)
"""What the command lines below fly (``--batch 2 --episode-s 0.3``)."""


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    return load_scenario(ROOT / "deploy" / "scenarios" / "s1.yaml")


def _start(scenario: Scenario) -> np.ndarray:
    return constant_action(smc_gains(scenario.spec.control.translational), TINY.gain_floor_eps)


def _run(tmp_path: Path, name: str, *args: str) -> dict[str, Any]:
    out = tmp_path / name
    argv = ["--env", "formation", "--batch", "2", "--episode-s", "0.3", *args, "--out", out]
    proc = run_main(cmaes.main, *argv)
    assert proc.returncode == 0, proc.stderr
    data: dict[str, Any] = json.loads(out.read_text(encoding="utf-8"))
    return data


# --------------------------------------------------------------------- common random numbers


def test_the_same_action_on_the_same_seed_gives_the_same_return(scenario: Scenario) -> None:
    """Two candidates with the same action fly the same episodes (a candidate flown between
    them changes nothing); another action, or another seed, flies something else."""
    x0 = _start(scenario)
    first = cmaes.episode_return(scenario, TINY, x0, seed=7)
    other = cmaes.episode_return(scenario, TINY, x0 + 0.5, seed=7)
    again = cmaes.episode_return(scenario, TINY, x0.copy(), seed=7)
    assert first == again
    assert other != first
    assert cmaes.episode_return(scenario, TINY, x0, seed=8) != first
    assert np.isfinite(first) and first < 0.0


def test_every_candidate_of_a_generation_flies_the_generations_draw(
    scenario: Scenario, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Each generation's candidates all fly one seed, a new one per generation; the holdout
    (best and start) flies a seed no generation used."""
    calls: list[tuple[int, np.ndarray]] = []
    real = cmaes.episode_return

    def spy(sc: Scenario, cfg: Any, action: np.ndarray, seed: int) -> float:
        calls.append((seed, np.asarray(action).copy()))
        return real(sc, cfg, action, seed)

    monkeypatch.setattr(cmaes, "episode_return", spy)
    result = cmaes.search(scenario, 2 * TINY_GENERATION, 2, seed=3, episode_s=0.3, env="formation")
    assert result["generations"] == 2
    seeds = [s for s, _ in calls]
    p = cmaes.POPSIZE
    gen0, gen1, holdout = seeds[:p], seeds[p : 2 * p], seeds[2 * p :]
    assert len(set(gen0)) == 1 and len(set(gen1)) == 1 and gen0[0] != gen1[0]
    assert [h["seed"] for h in result["history"]] == [gen0[0], gen1[0]]
    assert holdout == [result["holdout_seed"]] * 2
    assert result["holdout_seed"] not in (gen0[0], gen1[0])
    np.testing.assert_array_equal(calls[-2][1], _start(scenario))  # the start point
    np.testing.assert_array_equal(calls[-1][1], result["best_action"])  # the best candidate
    start = real(scenario, TINY_03, _start(scenario), result["holdout_seed"])
    assert result["start_return"] == start


def test_the_same_seed_gives_the_same_gains_and_another_seed_others(tmp_path: Path) -> None:
    one = _run(tmp_path, "a.json", "--episodes", str(TINY_GENERATION), "--seed", "4")
    two = _run(tmp_path, "b.json", "--episodes", str(TINY_GENERATION), "--seed", "4")
    other = _run(tmp_path, "c.json", "--episodes", str(TINY_GENERATION), "--seed", "5")
    keys = ("k1", "k2", "k4", "best_action", "start_return", "best_return_holdout")
    assert {k: one[k] for k in keys} == {k: two[k] for k in keys}
    assert [h["best_return"] for h in one["history"]] == [h["best_return"] for h in two["history"]]
    assert one["best_action"] != other["best_action"]
    assert one["history"][0]["seed"] != other["history"][0]["seed"]


# --------------------------------------------------------------------- the budget


@pytest.mark.parametrize(("env", "rows"), [("formation", TINY_ROWS), ("single", 2)])
def test_the_episodes_used_stay_within_the_budget_in_drone_episodes(
    scenario: Scenario, env: str, rows: int
) -> None:
    """Whole generations while they fit: a budget one drone episode short of three
    generations runs two; every candidate costs one drone episode per row."""
    cfg = cmaes.env_config(env, 2, 0.3)
    assert cmaes.rows_per_candidate(scenario, cfg) == rows
    generation = cmaes.POPSIZE * rows
    budget = 3 * generation - 1
    result = cmaes.search(scenario, budget, 2, seed=0, episode_s=0.3, env=env)
    assert result["generations"] == 2
    assert result["episodes"] == 2 * generation <= budget
    assert [h["episodes"] for h in result["history"]] == [generation, 2 * generation]
    assert result["episodes_per_candidate"] == rows and result["popsize"] == cmaes.POPSIZE


def test_a_candidate_costs_what_ppo_and_the_env_count_as_episodes(
    scenario: Scenario, tmp_path: Path
) -> None:
    """The unit is PPO's: a PPO iteration of exactly one episode length on the same env
    finishes as many episodes as one CMA-ES candidate is charged, and the env's own
    ``episodes_started`` after a reset says the same (drone episodes, one per row)."""
    from flightapp.train import ppo

    rows = cmaes.rows_per_candidate(scenario, TINY)
    env = FormationEnv(scenario, TINY)
    env.reset(0)
    assert env.episodes_started == env.num_envs == rows == TINY_ROWS
    config = ppo.PPOConfig(
        total_episodes=10 * rows, stages=1, rollout_steps=env.max_steps, min_buffer_steps=0,
        update_epochs=1, minibatch_size=350, hidden_sizes=(8,), stop_after_iterations=1,
        progress_bar=False,
    )  # fmt: skip
    bias = list(gains_vector(smc_gains(scenario.spec.control.translational)) - 0.01)
    result = ppo.train(lambda: FormationEnv(scenario, TINY), config, tmp_path, actor_init_bias=bias)
    assert result.history[-1]["episodes"] == rows


# --------------------------------------------------------------------- the gains


def test_the_tuned_gains_are_the_gain_contracts_map_of_the_best_action(
    scenario: Scenario, tmp_path: Path
) -> None:
    data = _run(tmp_path, "g.json", "--episodes", str(TINY_GENERATION), "--seed", "1")
    base = smc_gains(scenario.spec.control.translational)
    eps = FormationEnvConfig().gain_floor_eps
    best = np.asarray(data["best_action"])
    gains, fallbacks = gains_from_action(best[None], eps, gains_vector(base))
    assert fallbacks == 0
    np.testing.assert_array_equal(gains[0], squash(best, eps))
    for k in ("k1", "k2", "k4"):
        assert data[k] == gains[0][GAIN_SLICES[k]].tolist()
    assert data["k3"] == base.k3.tolist() and data["sign_boundary"] == base.sign_boundary
    assert not np.array_equal(best, _start(scenario))  # it moved from the start point
    read = load_tuned_gains(tmp_path / "g.json")  # what flightapp-sim reads
    for k in ("k1", "k2", "k3", "k4"):
        np.testing.assert_array_equal(np.broadcast_to(getattr(read, k), (3,)), data[k])
    assert read.sign_boundary == base.sign_boundary


def test_the_result_records_the_env_the_holdout_and_a_command_that_reruns_it(
    tmp_path: Path,
) -> None:
    data = _run(tmp_path, "r.json", "--episodes", str(TINY_GENERATION), "--seed", "2")
    assert data["env"] == "formation"
    assert data["env_config"] == json.loads(
        json.dumps(dataclasses.asdict(TINY_03))
    )  # tuples as lists
    assert data["holdout_seed"] not in [h["seed"] for h in data["history"]]
    assert np.isfinite(data["start_return"]) and np.isfinite(data["best_return_holdout"])
    words = shlex.split(data["command"])
    assert " ".join(words[:3]) == PROG
    args = cmaes.build_parser().parse_args(words[3:])
    assert (args.env, args.batch, args.seed, args.episodes, args.episode_s) == (
        "formation", 2, 2, TINY_GENERATION, 0.3,
    )  # fmt: skip
    assert (ROOT / args.scenario).resolve() == (ROOT / "deploy/scenarios/s1.yaml").resolve()


def test_the_formation_result_goes_beside_the_single_drone_one(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Without ``--out`` the formation run writes its own file, never position_cmaes.json."""
    s2 = Path("deploy/scenarios/s2.yaml")
    formation = cmaes.default_out("formation", s2)
    assert formation == ROOT / "deploy/policies/position_cmaes_formation_s2.json"
    assert cmaes.default_out("single", s2) == ROOT / "deploy/policies/position_cmaes.json"
    outs = {"single": tmp_path / "single.json", "formation": tmp_path / "formation_{scenario}.json"}
    monkeypatch.setattr(cmaes, "DEFAULT_OUT", outs)
    monkeypatch.setattr(cmaes, "search", lambda *a, **k: {"k1": [1.0, 1.0, 1.0]})
    proc = run_main(cmaes.main, "--env", "formation")
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["formation_s1.json"]


# --------------------------------------------------------------------- bad input


class Started(BaseException):
    """The search started (a tripwire nothing catches)."""


def _tripwire(*_: object, **__: object) -> Any:
    raise Started


@pytest.mark.parametrize(
    ("argv", "option", "words"),
    [
        (["--env", "bogus"], "--env", ["invalid choice", "single", "formation"]),
        (["--env", ""], "--env", ["invalid choice"]),
        (["--env", "formation", "--episodes", "839"], "--episodes", ["839", "840"]),
        (["--env", "formation", "--batch", "2", "--episodes", "69"], "--episodes", ["70"]),
        (["--episodes", "159"], "--episodes", ["159", "160"]),  # single, 16 per candidate
        (["--env", "formation", "--batch", "1025"], "--batch", ["1024", "1025"]),
        (["--seed", str(2**32 - 1)], "--seed", []),  # CMA-ES seeds numpy with seed + 1
    ],
)
def test_bad_input_is_one_line_and_nothing_runs_or_is_written(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, argv: list[str], option: str,
    words: list[str],
) -> None:  # fmt: skip
    monkeypatch.setattr(cmaes, "search", _tripwire)
    results = [*(ROOT / "deploy" / "policies").glob("position_cmaes*.json")]
    shipped = {p: p.stat().st_mtime_ns for p in results}
    proc = run_main(cmaes.main, *argv, "--out", tmp_path / "out" / "x.json")
    line = assert_usage_error(proc, PROG, f"argument {option}: ", *words)
    assert line.startswith(f"{PROG}: error: argument {option}: ")
    assert list(tmp_path.iterdir()) == []  # nothing written, no folder made
    assert {p: p.stat().st_mtime_ns for p in results} == shipped


def test_a_budget_of_exactly_one_generation_runs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The edge of the budget check: one generation's cost is accepted."""
    seen: list[int] = []
    monkeypatch.setattr(cmaes, "search", lambda _s, episodes, *a: seen.append(episodes) or {})
    out = tmp_path / "x.json"
    argv = ["--env", "formation", "--batch", "2", "--episodes", str(TINY_GENERATION), "--out", out]
    proc = run_main(cmaes.main, *argv)
    assert proc.returncode == 0, proc.stderr
    assert seen == [TINY_GENERATION] and out.is_file()
