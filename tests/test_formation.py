"""Issue 2 acceptance: the paper's simulation groups s1 and s2 on seeds 0–4.

All 40 runs (2 scenarios × 4 controllers × 5 seeds) are computed once per session, two
processes at a time, each controller's five seeds in one batched run
(``simulate_seeds``, checked against single runs in ``test_sim_batched.py``), and shared
by the assertions below.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from flightapp.config import Scenario, load_scenario
from flightapp.sim import controllers
from flightapp.sim.metrics import summarize
from flightapp.sim.runner import simulate, simulate_seeds

pytestmark = pytest.mark.slow  # real processes or real time, or minutes: not in make check

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ("s1", "s2")
SEEDS = range(5)
FORMATION_LIMIT_M = {"s1": 0.05, "s2": 0.10}
SHIPPED_POLICY = (ROOT / "deploy" / "policies" / "position.json").is_file()


def _score(job: tuple[str, str]) -> list[dict[str, Any]]:
    name, ctrl = job
    scenario = load_scenario(ROOT / "deploy" / "scenarios" / f"{name}.yaml")
    out = []
    for result in simulate_seeds(scenario, ctrl, SEEDS):
        scores = summarize(result, scenario.spec.metrics.settle_threshold_m)
        scores["finite"] = bool(
            np.all(np.isfinite(result.pos)) and np.all(np.isfinite(result.consensus_error))
        )
        out.append(scores)
    return out


@pytest.fixture(scope="module")
def scores() -> list[dict[str, Any]]:
    names = ["fntsmc", "fntsmc-ftdo", "pid"]
    if SHIPPED_POLICY:
        names.append("proposed")
    jobs = [(s, c) for s in SCENARIOS for c in names]
    with ProcessPoolExecutor(max_workers=2) as pool:
        return [scores for batch in pool.map(_score, jobs) for scores in batch]


def _select(scores: list[dict[str, Any]], scenario: str, ctrl: str) -> list[dict[str, Any]]:
    return [r for r in scores if r["scenario"] == scenario and r["controller"] == ctrl]


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_observer_lowers_mean_l2(scores: list[dict[str, Any]], scenario: str) -> None:
    with_obs = np.mean([r["l2"] for r in _select(scores, scenario, "fntsmc-ftdo")])
    without = np.mean([r["l2"] for r in _select(scores, scenario, "fntsmc")])
    assert with_obs < without


@pytest.mark.parametrize("scenario", SCENARIOS)
@pytest.mark.parametrize("ctrl", ["fntsmc", "fntsmc-ftdo", "pid"])
def test_no_controller_diverges(scores: list[dict[str, Any]], scenario: str, ctrl: str) -> None:
    runs = _select(scores, scenario, ctrl)
    assert len(runs) == len(SEEDS)
    for r in runs:
        assert not r["diverged"], r
        assert r["finite"], r
        assert all(math.isfinite(r[k]) for k in ("l2", "l1", "mse", "ev", "formation_rms_m"))


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_ftdo_formation_error_last_10s(scores: list[dict[str, Any]], scenario: str) -> None:
    for r in _select(scores, scenario, "fntsmc-ftdo"):
        assert r["formation_rms_last10s_m"] < FORMATION_LIMIT_M[scenario], r


def test_same_seed_same_run() -> None:
    scenario = load_scenario(ROOT / "deploy" / "scenarios" / "p1.yaml")
    spec = dataclasses.replace(scenario.spec, duration_s=1.0)
    scenario = type(scenario)(scenario.path, spec, scenario.formation, scenario.vehicle)
    a, b = simulate(scenario, "fntsmc-ftdo", 3), simulate(scenario, "fntsmc-ftdo", 3)
    c = simulate(scenario, "fntsmc-ftdo", 4)
    np.testing.assert_array_equal(a.pos, b.pos)
    assert not np.array_equal(a.pos, c.pos)
    # Every controller faces the same injected disturbance for a given seed.
    p = simulate(scenario, "pid", 3)
    np.testing.assert_array_equal(a.disturbance_injected, p.disturbance_injected)


@pytest.mark.parametrize("name", sorted(controllers.REGISTRY))
def test_every_registered_controller_builds_and_flies(
    name: str, scenario_with_policy: Callable[[str, float], Scenario]
) -> None:
    scenario = scenario_with_policy("p1", 2.0)
    assert controllers.get(name).unavailable(scenario) is None
    result = simulate(scenario, name, 0)
    assert result.pos.shape == (200, 4, 3)
    assert not result.diverged
    # Starting on the formation, two seconds of flight stay within half a metre of it.
    assert np.abs(result.formation_error).max() < 0.5


@pytest.mark.skipif(not SHIPPED_POLICY, reason="no shipped position policy")
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_proposed_is_never_worse_than_fntsmc_ftdo_beyond_noise(
    scores: list[dict[str, Any]], scenario: str
) -> None:
    """Issue 3: paired over the same seeds, the DRL gains may not raise L2 by more than two
    standard errors of the per-seed difference."""
    drl = {r["seed"]: r["l2"] for r in _select(scores, scenario, "proposed")}
    ftdo = {r["seed"]: r["l2"] for r in _select(scores, scenario, "fntsmc-ftdo")}
    diff = np.array([drl[s] - ftdo[s] for s in SEEDS])
    standard_error = diff.std(ddof=1) / np.sqrt(diff.size)
    assert diff.mean() <= 2.0 * standard_error, (diff, standard_error)
    for r in _select(scores, scenario, "proposed"):
        assert not r["diverged"] and r["finite"]
