"""The simulator's batched run: every seed of a table in one array call, each copy of the
formation flying exactly what it flies alone."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from flightapp.config import Scenario, load_scenario
from flightapp.model.dynamics import OMEGA
from flightapp.sim import runner
from flightapp.sim.runner import replicate, simulate, simulate_seeds

ROOT = Path(__file__).resolve().parents[1]


def short(name: str, duration_s: float) -> Scenario:
    scenario = load_scenario(ROOT / "deploy" / "scenarios" / f"{name}.yaml")
    spec = dataclasses.replace(scenario.spec, duration_s=duration_s)
    return type(scenario)(scenario.path, spec, scenario.formation, scenario.vehicle)


def assert_same_run(a: runner.SimResult, b: runner.SimResult) -> None:
    assert (a.seed, a.controller, a.diverged) == (b.seed, b.controller, b.diverged)
    for key in ("pos", "consensus_error", "u", "z3", "gains", "disturbance_injected"):
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key), err_msg=key)


@pytest.mark.parametrize("controller", ["fntsmc-ftdo", "pid", "proposed"])
def test_each_seed_of_a_batch_flies_its_single_run(controller: str) -> None:
    scenario = short("s2", 1.0)  # s2: mass changes and the observer's disturbances
    batch = simulate_seeds(scenario, controller, [4, 0, 7])
    for result, seed in zip(batch, [4, 0, 7], strict=True):
        assert_same_run(result, simulate(scenario, controller, seed))


def test_the_replicated_graph_joins_no_copies() -> None:
    scenario = short("s1", 1.0)
    n = scenario.formation.graph.size
    swarm = replicate(scenario, 3).formation
    assert swarm.graph.size == 3 * n
    assert not swarm.graph.adjacency[:n, n:].any() and not swarm.graph.adjacency[n:, :n].any()
    np.testing.assert_array_equal(swarm.graph.gain, np.tile(scenario.formation.graph.gain, 3))
    np.testing.assert_array_equal(swarm.offsets.position(0.7)[2 * n :],
                                  scenario.formation.offsets.position(0.7))  # fmt: skip


def test_a_copy_that_diverges_stops_alone(monkeypatch: pytest.MonkeyPatch) -> None:
    """Seed 99 starts with a NaN body rate: its first step leaves it NaN everywhere, it
    is marked diverged, its series are NaN from the next step, and the copies beside it
    fly on as they fly alone, although the graph's products span every copy (and
    0 · NaN is NaN)."""
    scenario = short("s1", 1.0)
    plain = runner.initial_state

    def spinning_for_99(s: Scenario, seed: int) -> np.ndarray:
        x = plain(s, seed)
        if seed == 99:
            x[:, OMEGA.start] = np.nan
        return x

    monkeypatch.setattr(runner, "initial_state", spinning_for_99)
    first, lost, last = simulate_seeds(scenario, "fntsmc-ftdo", [0, 99, 1])
    assert lost.diverged and np.isnan(lost.pos[1:]).all()
    monkeypatch.setattr(runner, "initial_state", plain)
    assert_same_run(first, simulate(scenario, "fntsmc-ftdo", 0))
    assert_same_run(last, simulate(scenario, "fntsmc-ftdo", 1))
