"""The DRL controllers use the policy's gains through the same loops as the constants."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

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


def test_the_formation_controllers_fly_the_apps_policy_and_their_scenarios_cmaes_file() -> None:
    """``formation-policy`` flies the formation policy (the app's ``--policies
    deploy/policies/formation``) in the position loop only; ``cmaes-formation`` the CMA-ES
    constants tuned with the scenario it flies."""
    from flightapp.config import load_tuned_gains
    from flightapp.config.policy_file import load_policy
    from flightapp.control.loops import AttitudeSmcLoop, ConstantGains

    for name in ("s1", "s2"):
        scenario = load_scenario(ROOT / "deploy" / "scenarios" / f"{name}.yaml")
        tuned = controllers.get("cmaes-formation").build(scenario).translational
        file = load_tuned_gains(ROOT / f"deploy/policies/position_cmaes_formation_{name}.json")
        got = tuned.gain_source.gains(np.zeros((6, 3)), np.zeros((6, 3)))  # type: ignore[attr-defined]
        for k in ("k1", "k2", "k4"):
            flown = np.broadcast_to(getattr(got, k), (6, 3))
            np.testing.assert_array_equal(flown, np.broadcast_to(getattr(file, k), (6, 3)))
    ctrl = controllers.get("formation-policy").build(scenario)
    policy = load_policy(ROOT / "deploy/policies/formation/position", loop="position")
    source = ctrl.translational.gain_source  # type: ignore[attr-defined]
    e, de = np.full((6, 3), 0.2), np.full((6, 3), -0.1)
    np.testing.assert_array_equal(
        source.gains(e, de).k1, source.__class__(policy, source.base).gains(e, de).k1
    )
    assert isinstance(ctrl.attitude, AttitudeSmcLoop)
    assert isinstance(ctrl.attitude.gain_source, ConstantGains)


def test_the_formation_controllers_say_what_is_missing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    scenario = load_scenario(ROOT / "deploy" / "scenarios" / "s1.yaml")
    monkeypatch.setattr(controllers, "DEFAULT_POLICY_DIR", tmp_path)
    monkeypatch.setattr(controllers, "FORMATION_POLICY", tmp_path / "formation" / "position")
    tuned = controllers.get("cmaes-formation").unavailable(scenario)
    policy = controllers.get("formation-policy").unavailable(scenario)
    assert tuned is not None and "position_cmaes_formation_s1.json" in tuned
    assert policy is not None and "formation/position.json" in policy
    assert not {"cmaes-formation", "formation-policy"} & set(controllers.available(scenario))
