"""Shared fixtures."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from flightapp.config import Scenario, load_scenario, smc_gains
from flightapp.config.policy_file import save_policy
from flightapp.control.gain_contract import gains_vector

ROOT = Path(__file__).resolve().parents[1]


def neutral_policy(path: Path, scenario: Scenario, eps: float = 0.25) -> Path:
    """A position policy whose gains are exactly the scenario's constants: zero weights
    and the output bias ``g − ε`` (ε = 0.25 keeps ``(g − ε) + ε == g`` exact)."""
    base = smc_gains(scenario.spec.control.translational)
    target = gains_vector(base)
    sizes = [6, 8, 9]
    weights = [np.zeros((sizes[i + 1], sizes[i])) for i in range(2)]
    biases = [np.zeros(8), target - eps]
    save_policy(
        path,
        weights,
        biases,
        ["tanh", "linear"],
        loop="position",
        obs_mean=np.zeros(6),
        obs_var=np.ones(6),
        clip_obs=10.0,
        gain_floor_eps=eps,
        fallback_gains=target,
    )
    return path


@pytest.fixture
def scenario_with_policy(tmp_path: Path) -> Callable[[str, float], Scenario]:
    """``make(name, duration_s)``: a shipped scenario pointed at a neutral policy in tmp."""

    def make(name: str, duration_s: float) -> Scenario:
        base = load_scenario(ROOT / "deploy" / "scenarios" / f"{name}.yaml")
        stem = neutral_policy(tmp_path / "position", base)
        g = smc_gains(base.spec.control.translational)
        tuned = {k: getattr(g, k).tolist() for k in ("k1", "k2", "k3", "k4")}
        tuned["sign_boundary"] = g.sign_boundary
        (tmp_path / "position_cmaes.json").write_text(json.dumps(tuned), encoding="utf-8")
        control = dataclasses.replace(base.spec.control, position_policy=str(stem))
        spec = dataclasses.replace(base.spec, duration_s=duration_s, control=control)
        return Scenario(base.path, spec, base.formation, base.vehicle)

    return make


@pytest.fixture(scope="session")
def p1_flight(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Any], Path]:
    """The deployed p1 rehearsal with a 30.5 s formation (issue 6 asks for at least 30 s),
    with its report's figures: flown once for the suite and shared by the issue-6
    acceptance (``test_rehearsal.py``) and the lockstep checks that compare another flight
    with it (``test_rehearsal_lockstep.py``)."""
    from tests.rehearsing import fly

    return fly(tmp_path_factory.mktemp("p1"), 30.5, figures=True)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """The swarm flights (``-m flight``) first and in one xdist group: under ``--dist
    loadgroup`` one worker flies them one after the other while the other workers take
    the rest of the suite. A lockstep flight is a chain of processes waiting on each other
    and leaves part of the machine idle; two flights at once only slow each other
    (docs/performance.md)."""
    flights = [item for item in items if item.get_closest_marker("flight")]
    for item in flights:
        item.add_marker(pytest.mark.xdist_group("flights"))
    grouped = {id(item) for item in flights}
    items[:] = flights + [item for item in items if id(item) not in grouped]
