"""One policy file, one set of gains: the simulator's controller, the trainer's evaluation and
the flight app's gain source agree on the shipped position policy (issue 15), and the pure
core that defines their shared contracts does no I/O."""

from __future__ import annotations

import ast
import json
from pathlib import Path

import numpy as np
import pytest

from flightapp.app import cli as app_cli
from flightapp.app.controller import FormationController
from flightapp.config import Scenario, load_scenario, smc_gains
from flightapp.config.policy_file import load_policy, policy_paths
from flightapp.control.fntsmc import SmcGains
from flightapp.model.dynamics import POS, VEL
from flightapp.sim import controllers
from flightapp.train.envs import EnvConfig, PositionLoopEnv
from flightapp.train.evaluate import gain_sources

ROOT = Path(__file__).resolve().parents[1]
POLICY = ROOT / "deploy" / "policies" / "position"
SHIPPED = policy_paths(POLICY)[0].is_file() and policy_paths(POLICY)[1].is_file()
STEPS, DRONES = 40, 4


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    return load_scenario(ROOT / "deploy" / "scenarios" / "p1.yaml")


def file_order_columns() -> dict[str, list[int]]:
    """Columns of k1, k2, k4 (x, y, z) in the policy's output, read from the file's own
    ``gain_order`` (not from the code under test)."""
    order = json.loads(policy_paths(POLICY)[0].read_text(encoding="utf-8"))["gain_order"]
    return {k: [order.index(f"{k}_{axis}") for axis in "xyz"] for k in ("k1", "k2", "k4")}


def errors_sequence() -> tuple[np.ndarray, np.ndarray]:
    """A seeded ``(e, ė)`` sequence (STEPS, DRONES, 3), errors of a formation in flight."""
    rng = np.random.default_rng(15)
    e = rng.normal(0.0, 0.4, (STEPS, DRONES, 3))
    e_dot = rng.normal(0.0, 0.8, (STEPS, DRONES, 3))
    return e, e_dot


def as_rows(g: SmcGains, rows: int) -> dict[str, np.ndarray]:
    return {k: np.broadcast_to(getattr(g, k), (rows, 3)) for k in ("k1", "k2", "k3", "k4")}


def simulator_gains(scenario: Scenario, e: np.ndarray, e_dot: np.ndarray) -> list[SmcGains]:
    """``flightapp-sim``'s ``proposed`` controller: its translational loop's gain source,
    asked for every drone at once, as the runner does each period."""
    ctrl = controllers.get("proposed").build(scenario)
    source = ctrl.translational.gain_source
    return [source.gains(e[t], e_dot[t]) for t in range(STEPS)]


def trainer_gains(scenario: Scenario, e: np.ndarray, e_dot: np.ndarray) -> list[SmcGains]:
    """The trainer's evaluation (cost surfaces): the ``DRL policy`` action function of
    :func:`gain_sources` on the environment's own observation, mapped to gains by the
    environment's step. Each step the drones are put where their errors are ``(e, ė)``
    (reference held at the origin)."""
    act = gain_sources(scenario, "position", POLICY.parent)["DRL policy"]
    env = PositionLoopEnv(scenario, EnvConfig(num_envs=DRONES, mass_error_max_kg=0.0))
    env.reset(seed=0)
    out = []
    for t in range(STEPS):
        env.ref.amp[:] = 0.0  # reference = its offset (zeros): the error is the state
        env.x[:, POS], env.x[:, VEL] = e[t], e_dot[t]
        obs = env.observe()
        np.testing.assert_array_equal(obs, np.hstack([e[t], e_dot[t]]))  # [e, ė] per row
        env.step(act(obs))
        out.append(env.gain_source.value)
    return out


def app_gains(scenario: Scenario, e: np.ndarray, e_dot: np.ndarray) -> list[list[SmcGains]]:
    """The flight app as ``flightapp --id N`` sets it up: the policy its CLI loads, under
    :class:`flightapp.app.gains.BudgetedGains` inside each drone's controller, one drone
    (1-D errors) per call. The budget is watched but not enforced (as in lockstep), so a
    loaded machine cannot turn a step into a fallback."""
    c, v, f = scenario.spec.control, scenario.vehicle, scenario.formation
    out: list[list[SmcGains]] = [[] for _ in range(STEPS)]
    for i, drone in enumerate(f.drone_ids[:DRONES]):
        args = app_cli.build_parser().parse_args(
            ["--id", str(drone), "--graph", str(f.path), "--policies", str(POLICY.parent)]
        )
        tuned, folder = app_cli._gains(args, scenario.name)
        assert tuned is None  # a policy flies on the scenario's constants, as it was trained
        source, info = app_cli._policy(folder, smc_gains(c.translational))
        assert source is not None and info["path"] == str(POLICY)
        app = FormationController(f, drone, c, v, source, enforce_budget=False)
        for t in range(STEPS):
            out[t].append(app.gains.gains(e[t, i], e_dot[t, i]))
        assert app.gains.counters["policy"] == STEPS and app.gains.last_fallback is None
    return out


@pytest.mark.skipif(not SHIPPED, reason="no shipped position policy")
def test_one_policy_file_gives_the_same_gains_to_simulator_trainer_and_app(
    scenario: Scenario,
) -> None:
    assert len(scenario.formation.drone_ids) >= DRONES
    assert controllers.position_policy_path(scenario) == POLICY  # the sim flies this file
    e, e_dot = errors_sequence()
    policy = load_policy(POLICY, loop="position")
    cols = file_order_columns()
    base = smc_gains(scenario.spec.control.translational)

    # The inputs tell the axes and e from ė apart: a reordered observation or gain vector
    # would change the gains by far more than the tolerance.
    x = np.hstack([e[0], e_dot[0]])
    g0 = policy.gains(x)
    for perm in ([1, 0, 2, 4, 3, 5], [3, 4, 5, 0, 1, 2]):
        assert np.abs(policy.gains(x[:, perm]) - g0).max() > 1e-3
    for a, b in (("k1", "k2"), ("k2", "k4")):
        assert np.abs(g0[:, cols[a]] - g0[:, cols[b]]).max() > 1e-3
    assert np.abs(g0[:, cols["k1"][0]] - g0[:, cols["k1"][1]]).max() > 1e-3

    sim = simulator_gains(scenario, e, e_dot)
    train = trainer_gains(scenario, e, e_dot)
    app = app_gains(scenario, e, e_dot)
    for t in range(STEPS):
        want = policy.gains(np.hstack([e[t], e_dot[t]]))  # the file's runtime, file's order
        got = {
            "simulator": as_rows(sim[t], DRONES),
            "trainer": as_rows(train[t], DRONES),
            "app": {
                k: np.stack([getattr(app[t][i], k) for i in range(DRONES)])
                for k in ("k1", "k2", "k3", "k4")
            },
        }
        for user, g in got.items():
            for k in ("k1", "k2", "k4"):
                np.testing.assert_allclose(
                    g[k], want[:, cols[k]], rtol=0, atol=1e-12, err_msg=f"{user} {k} step {t}"
                )
            np.testing.assert_array_equal(g["k3"], np.tile(base.k3, (DRONES, 1)), err_msg=user)
    assert sim[0].sign_boundary == train[0].sign_boundary == app[0][0].sign_boundary
    assert policy.nan_fallbacks == 0


# --------------------------------------------------------------------------- the core does no I/O

CONTROL = ROOT / "flightapp" / "control"
IO_MODULES = frozenset(
    {"json", "pathlib", "io", "os", "shutil", "tempfile", "zipfile", "pickle", "socket",
     "subprocess", "urllib", "yaml", "csv", "sqlite3", "logging.handlers"}
)  # fmt: skip
IO_CALLS = frozenset({"open", "input", "print", "__import__", "exec", "eval"})
IO_ATTRIBUTES = frozenset(
    {"load", "loads", "save", "savez", "savez_compressed", "loadtxt", "savetxt", "genfromtxt",
     "fromfile", "tofile", "memmap", "read_text", "write_text", "read_bytes", "write_bytes",
     "open", "mkdir", "unlink", "safe_load", "dump"}
)  # fmt: skip


def io_uses(source: str, name: str) -> list[str]:
    """What in ``source`` reads or writes files: imports of :data:`IO_MODULES`, calls of
    :data:`IO_CALLS` and of any ``x.<attr>`` in :data:`IO_ATTRIBUTES` (np.load, Path.open…)."""
    found = []
    for node in ast.walk(ast.parse(source, name)):
        if isinstance(node, ast.Import):
            mods = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            mods = [node.module or ""]
        else:
            mods = []
        for m in mods:
            if m in IO_MODULES or m.split(".")[0] in IO_MODULES:
                found.append(f"{name}:{node.lineno} imports {m}")
        if isinstance(node, ast.Call):
            f = node.func
            if isinstance(f, ast.Name) and f.id in IO_CALLS:
                found.append(f"{name}:{node.lineno} calls {f.id}()")
            if isinstance(f, ast.Attribute) and f.attr in IO_ATTRIBUTES:
                found.append(f"{name}:{node.lineno} calls .{f.attr}()")
    return found


def test_the_control_core_does_no_file_io() -> None:
    files = sorted(CONTROL.glob("*.py"))
    assert {"policy.py", "gain_contract.py", "loops.py"} <= {p.name for p in files}
    found = [u for p in files for u in io_uses(p.read_text(encoding="utf-8"), p.name)]
    assert found == []


@pytest.mark.parametrize(
    "snippet",
    [
        "import json",
        "from pathlib import Path",
        "import os.path",
        "from io import BytesIO",
        "with open('x') as f: pass",
        "np.load(f, allow_pickle=False)",
        "np.savez(f, **arrays)",
        "path.read_text()",
        "Path('x').open('rb')",
    ],
)
def test_the_io_guard_sees_each_kind_of_file_access(snippet: str) -> None:
    assert io_uses(snippet, "snippet.py") != []
