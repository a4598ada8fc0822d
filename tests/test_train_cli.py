"""Smoke runs of ``flightapp-train`` and ``python -m flightapp.train.cmaes``."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from flightapp.config.policy_file import load_policy
from flightapp.train.cli import main as train_main
from tests.support import assert_usage_error, run_main

pytestmark = pytest.mark.slow  # real processes or real time, or minutes: not in make check

ROOT = Path(__file__).resolve().parents[1]


def _train(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "flightapp.train.cli", *args],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
    )


def test_short_training_run_exports_a_loadable_policy(tmp_path: Path) -> None:
    proc = _train(
        "--loop",
        "attitude",
        "--total-episodes",
        "8",
        "--stages",
        "2",
        "--envs",
        "4",
        "--rollout-steps",
        "500",
        "--out",
        str(tmp_path / "run"),
        "--export",
        str(tmp_path / "att"),
        "--no-progress-bar",
    )
    assert proc.returncode == 0, proc.stderr
    policy = load_policy(tmp_path / "att", loop="attitude")
    gains = policy.gains(np.zeros((1, 6)))
    assert gains.shape == (1, 9) and np.all(gains >= 0.01)
    header = json.loads((tmp_path / "att.json").read_text(encoding="utf-8"))
    assert header["training"]["episodes"] >= 8
    assert header["training"]["command"].startswith("flightapp-train --loop attitude")
    assert (tmp_path / "att_progress.csv").read_text(encoding="utf-8").startswith("iteration,")
    assert (tmp_path / "att_reward_curve.png").read_bytes().startswith(b"\x89PNG")
    # Warm start: the untrained policy sits near the scenario's hand-tuned attitude gains.
    np.testing.assert_allclose(gains[0, 6:9], 100.0, rtol=0.2)


@pytest.mark.parametrize(
    "args",
    [
        ["--loop", "nope"],
        ["--loop", "position", "--envs", "0"],
        ["--loop", "position", "--gamma", "2"],
        ["--loop", "position", "--scenario", "/nonexistent.yaml"],
    ],
)
def test_bad_input_is_one_line_and_exit_2(args: list[str], tmp_path: Path) -> None:
    proc = run_main(train_main, *args, "--out", tmp_path / "r", "--export", tmp_path / "p")
    assert_usage_error(proc, "flightapp-train")


def test_resume_without_checkpoint_is_refused(tmp_path: Path) -> None:
    proc = run_main(train_main, "--loop", "position", "--resume", "--out", tmp_path / "none")
    assert_usage_error(proc, "flightapp-train", "no checkpoint")


@pytest.mark.parametrize(
    ("content", "words"),
    [
        (b"not a checkpoint at all", ["cannot read the checkpoint"]),
        (b"", ["cannot read the checkpoint"]),
    ],
)
def test_resume_from_a_checkpoint_that_cannot_be_read_is_one_line(
    tmp_path: Path, content: bytes, words: list[str]
) -> None:
    out = tmp_path / "run"
    out.mkdir()
    (out / "checkpoint.pt").write_bytes(content)
    proc = run_main(train_main, "--loop", "position", "--resume", "--out", out,
                    "--export", tmp_path / "p")  # fmt: skip
    assert_usage_error(proc, "flightapp-train", "--resume", *words)
    assert sorted(p.name for p in out.iterdir()) == ["checkpoint.pt"]  # nothing written


def test_cmaes_smoke(tmp_path: Path) -> None:
    out = tmp_path / "cma.json"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "flightapp.train.cmaes",
            "--episodes",
            "20",
            "--batch",
            "2",
            "--episode-s",
            "2",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr
    data = json.loads(out.read_text(encoding="utf-8"))
    assert data["episodes"] <= 20 and data["generations"] >= 1
    assert all(g > 0 for key in ("k1", "k2", "k4") for g in data[key])
    assert data["command"].endswith("--episode-s 2")


@pytest.mark.parametrize("bad", ["0", "-1", "nan", "soon"])
def test_cmaes_bad_episode_length_is_one_line(bad: str, capsys: pytest.CaptureFixture[str]) -> None:
    from flightapp.train import cmaes

    assert cmaes.main(["--episode-s", bad]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--episode-s" in err[0], err
    assert err[0].startswith("python -m flightapp.train.cmaes: error: argument --episode-s: ")
