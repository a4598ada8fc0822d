"""``flightapp-sim`` as a user runs it: bad input exits 2 with one line on stderr (its
``main`` in this process, ``tests.support.run_main``), and the README commands work, as
real processes, on a short copy of scenario s1."""

from __future__ import annotations

import importlib.util
import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml

from flightapp.sim.cli import main
from tests import support

pytestmark = pytest.mark.slow  # real processes or real time, or minutes: not in make check

ROOT = Path(__file__).resolve().parents[1]
DEPLOY = ROOT / "deploy"
S1 = DEPLOY / "scenarios" / "s1.yaml"
CONTROLLERS = ("fntsmc", "fntsmc-ftdo", "pid")
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def run_cli(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return support.run_main(main, *args)


def run_process(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "flightapp.sim.cli", *map(str, args)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


def assert_usage_error(proc: subprocess.CompletedProcess[str], *words: str) -> str:
    """Exit 2, nothing on stdout, one line ``flightapp-sim: error: …`` on stderr."""
    return support.assert_usage_error(proc, "flightapp-sim", *words)


@pytest.fixture(scope="module")
def short_s1(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """s1 cut to 2 s, with absolute ``graph``/``vehicle`` (resolved relative to the file)."""
    data = yaml.safe_load(S1.read_text(encoding="utf-8"))
    data["duration_s"] = 2.0
    data["graph"] = str((S1.parent / data["graph"]).resolve())
    data["vehicle"] = str((S1.parent / data["vehicle"]).resolve())
    path = tmp_path_factory.mktemp("scenario") / "s1_short.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def self_loop_s1(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A scenario whose graph file has a self-loop: (scenario, graph)."""
    folder = tmp_path_factory.mktemp("bad")
    graph = yaml.safe_load((DEPLOY / "graphs" / "s1.yaml").read_text(encoding="utf-8"))
    graph["adjacency"][2][2] = 1
    graph_path = folder / "graph.yaml"
    graph_path.write_text(yaml.safe_dump(graph), encoding="utf-8")
    data = yaml.safe_load(S1.read_text(encoding="utf-8"))
    data["graph"] = "graph.yaml"
    data["vehicle"] = str((S1.parent / data["vehicle"]).resolve())
    path = folder / "scenario.yaml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return path, graph_path


# --- bad input ---------------------------------------------------------------------------


@pytest.mark.parametrize("command", ["run", "compare"])
def test_missing_scenario_file(tmp_path: Path, command: str) -> None:
    missing = tmp_path / "nope.yaml"
    assert_usage_error(run_cli(command, missing), str(missing), "file not found")


@pytest.mark.parametrize(
    "args",
    [
        ("run", "{s}", "--controller", "nope"),
        ("compare", "{s}", "--controllers", "fntsmc,nope", "--seeds", "0"),
    ],
    ids=["run", "compare"],
)
def test_unknown_controller(short_s1: Path, args: tuple[str, ...]) -> None:
    line = assert_usage_error(run_cli(*(a.format(s=short_s1) for a in args)), "'nope'")
    assert "unknown controller" in line
    for name in CONTROLLERS:
        assert name in line  # the message lists what is available


@pytest.mark.parametrize("seeds", ["abc", "5-2", "", "1,,2", "-1", "0-x"])
def test_bad_seed_list(short_s1: Path, seeds: str) -> None:
    assert_usage_error(run_cli("compare", short_s1, "--seeds", seeds), "--seeds")


@pytest.mark.parametrize("seed", ["abc", "-1", "1.5"])
def test_bad_seed(short_s1: Path, seed: str) -> None:
    assert_usage_error(run_cli("run", short_s1, f"--seed={seed}"), "--seed")


def test_empty_controller_list(short_s1: Path) -> None:
    assert_usage_error(
        run_cli("compare", short_s1, "--controllers", ",", "--seeds", "0"), "--controllers"
    )


def test_bad_jobs(short_s1: Path) -> None:
    assert_usage_error(run_cli("compare", short_s1, "--seeds", "0", "--jobs", "0"), "--jobs")


@pytest.mark.parametrize("command", ["run", "compare"])
def test_bad_config_file(self_loop_s1: tuple[Path, Path], command: str) -> None:
    scenario, graph = self_loop_s1
    seed_flag = "--seeds" if command == "compare" else "--seed"
    line = assert_usage_error(run_cli(command, scenario, seed_flag, "0"))
    # The file to fix (the graph, not the scenario), the key and the rule.
    assert line.startswith(f"flightapp-sim: error: {graph}: adjacency: no self-loops: ")
    assert "drone 3" in line


def test_unwritable_out(short_s1: Path, tmp_path: Path) -> None:
    blocker = tmp_path / "a_file"
    blocker.write_text("", encoding="utf-8")
    out = blocker / "t.md"  # its parent is a file, so it cannot be created
    assert_usage_error(
        run_cli("compare", short_s1, "--seeds", "0", "--controllers", "pid", "--out", out), "--out"
    )


@pytest.mark.parametrize(
    "args",
    [(), ("frob",), ("run",), ("run", "{s}", "--bogus"), ("compare", "{s}", "--jobs", "two")],
    ids=["no-command", "bad-command", "no-scenario", "unknown-option", "bad-jobs-type"],
)
def test_bad_arguments(short_s1: Path, args: tuple[str, ...]) -> None:
    assert_usage_error(run_cli(*(a.format(s=short_s1) for a in args)))


# --- the README commands on a short scenario -------------------------------------------

SCORE_KEYS = {
    "scenario",
    "controller",
    "seed",
    "drones",
    "duration_s",
    "dt_s",
    "l2",
    "l1",
    "mse",
    "ev",
    "settle_time_s",
    "settle_threshold_m",
    "formation_rms_m",
    "formation_rms_last10s_m",
    "wall_s",
    "realtime_factor",
}


def test_run_json(short_s1: Path) -> None:
    proc = run_process("run", short_s1, "--controller", "fntsmc-ftdo", "--seed", "0", "--json")
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    scores: dict[str, Any] = json.loads(proc.stdout)
    assert scores.keys() >= SCORE_KEYS, SCORE_KEYS - scores.keys()

    assert scores["scenario"] == "s1"
    assert scores["controller"] == "fntsmc-ftdo"
    assert scores["seed"] == 0
    assert scores["drones"] == 6
    assert scores["duration_s"] == 2.0
    assert scores["dt_s"] == 0.01
    assert scores["settle_threshold_m"] == 0.1
    assert scores.get("diverged") is False
    for key in SCORE_KEYS - {"scenario", "controller", "settle_time_s"}:
        value = scores[key]
        assert isinstance(value, int | float) and not isinstance(value, bool), key
        assert math.isfinite(value), (key, value)
    settle = scores["settle_time_s"]
    assert settle is None or 0.0 <= settle <= scores["duration_s"]

    assert scores["l2"] > 0
    assert scores["l1"] >= scores["l2"]  # ‖e‖₁ ≥ ‖e‖₂ at every instant
    assert scores["mse"] >= scores["ev"] >= 0  # variance ≤ mean square
    assert scores["formation_rms_m"] >= 0
    # The last 10 s of a 2 s run is the whole run.
    assert scores["formation_rms_last10s_m"] == pytest.approx(scores["formation_rms_m"])
    assert scores["wall_s"] > 0
    assert scores["realtime_factor"] == pytest.approx(scores["duration_s"] / scores["wall_s"])


def test_compare_markdown(short_s1: Path, tmp_path: Path) -> None:
    out = tmp_path / "t.md"
    proc = run_process(
        "compare", short_s1, "--seeds", "0-1", "--controllers", ",".join(CONTROLLERS), "--out", out
    )
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    text = out.read_text(encoding="utf-8")
    assert text.strip() in proc.stdout  # the file holds the table that was printed

    rows = [line for line in text.splitlines() if line.startswith("|")]
    header, separator, *body = rows
    assert header.startswith("| controller |")
    assert set(separator.replace("|", "")) == {"-"}
    assert [row.split("|")[1].strip().strip("`") for row in body] == list(CONTROLLERS)
    width = header.count("|")
    assert all(row.count("|") == width for row in (separator, *body))
    assert "seeds 0–1" in text
    assert all(row.rstrip().endswith("/2 |") for row in body)  # diverged count over 2 seeds


def test_run_plots(short_s1: Path, tmp_path: Path) -> None:
    if importlib.util.find_spec("flightapp.sim.plots") is None:
        pytest.skip("flightapp/sim/plots.py is not written yet")
    folder = tmp_path / "plots"
    proc = run_process(
        "run", short_s1, "--controller", "fntsmc-ftdo", "--seed", "0", "--plots", folder
    )
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    pngs = sorted(folder.glob("*.png"))
    assert pngs, list(folder.iterdir())
    for png in pngs:
        data = png.read_bytes()
        assert len(data) > len(PNG_MAGIC)
        assert data.startswith(PNG_MAGIC), png.name
