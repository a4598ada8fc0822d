"""The DRL controllers use the policy's gains through the same loops as the constants."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

from flightapp.config import Scenario, load_scenario
from flightapp.sim import controllers
from flightapp.sim.runner import simulate
from tests.support import assert_usage_error

ROOT = Path(__file__).resolve().parents[1]


def test_neutral_policy_reproduces_the_constant_gain_controllers(
    scenario_with_policy: Callable[[str, float], Scenario],
) -> None:
    scenario = scenario_with_policy("s1", 3.0)
    pairs = (
        ("proposed", "fntsmc-ftdo"),
        ("fntsmc-drl", "fntsmc"),
        ("fntsmc-ftdo-tuned", "fntsmc-ftdo"),
    )
    for drl, constant in pairs:
        a, b = simulate(scenario, drl, 2), simulate(scenario, constant, 2)
        np.testing.assert_array_equal(a.pos, b.pos)


def test_policy_gains_reach_the_law(
    scenario_with_policy: Callable[[str, float], Scenario],
) -> None:
    scenario = scenario_with_policy("p1", 1.0)
    ctrl = controllers.get("proposed").build(scenario)
    source = ctrl.translational.gain_source  # type: ignore[attr-defined]
    gains = source.gains(np.zeros((4, 3)), np.zeros((4, 3)))
    np.testing.assert_allclose(gains.k1, 0.3)
    np.testing.assert_allclose(gains.k4, 2.0)
    assert gains.k1.shape == (4, 3)


def test_missing_policy_is_a_clear_error(tmp_path: Path) -> None:
    base = load_scenario(ROOT / "deploy" / "scenarios" / "p1.yaml")
    control = dataclasses.replace(base.spec.control, position_policy=str(tmp_path / "none"))
    scenario = Scenario(
        base.path, dataclasses.replace(base.spec, control=control), base.formation, base.vehicle
    )
    reason = controllers.get("proposed").unavailable(scenario)
    assert reason is not None and "none.json" in reason
    assert "proposed" not in controllers.available(scenario)
    assert "fntsmc-ftdo" in controllers.available(scenario)


def test_cli_names_a_missing_policy(tmp_path: Path) -> None:
    text = (ROOT / "deploy" / "scenarios" / "p1.yaml").read_text(encoding="utf-8")
    text = text.replace("../graphs/", str(ROOT / "deploy" / "graphs") + "/")
    text = text.replace("../vehicles/", str(ROOT / "deploy" / "vehicles") + "/")
    text = text.replace(
        "  accel_limit_m_s2: 9.8\n",
        f"  accel_limit_m_s2: 9.8\n  position_policy: {tmp_path}/none\n",
    )
    path = tmp_path / "p1.yaml"
    path.write_text(text, encoding="utf-8")
    proc = subprocess.run(
        [sys.executable, "-m", "flightapp.sim.cli", "run", str(path), "--controller", "proposed"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert_usage_error(proc, "flightapp-sim", "needs a trained position policy")
