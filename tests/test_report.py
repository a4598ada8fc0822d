"""``flightapp-report`` on a synthetic swarm flight whose consensus and tracking errors are
known functions, so every Table 6 score has a closed form.

Each of 4 drones logs at 100 Hz: ``e_i = a_i exp(−t/τ)`` on every axis during the formation
(0 ≤ t_mission ≤ 20 s), and a large error (5 m) before it (t_mission < 0) and after the
``land`` lifecycle record, which the formation phase must leave out. The estimate is the
target plus an offset of 5 cm (2 cm from t = 10 s on), the mock's truth the target plus
10 cm (4 cm from t = 10 s on), logged at 50 Hz on other instants."""

from __future__ import annotations

import contextlib
import io
import json
import math
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from flightapp.flightlog import FlightLog
from flightapp.report import cli
from flightapp.report.logs import load_logdir
from flightapp.report.metrics import swarm_metrics
from tests import support

ROOT = Path(__file__).resolve().parents[1]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
T0_S = 1_700_000_000.0  # wall time of t_mission = 0
TAU_S = 2.0
DURATION_S = 20.0
DT_S = 0.01
AMPLITUDE_M = {1: 0.5, 2: 1.0, 3: 1.5, 4: 2.0}
CENTRES = {1: (0.0, 0.0, 1.5), 2: (2.0, 0.0, 1.5), 3: (0.0, 2.0, 1.0), 4: (2.0, 2.0, 1.0)}
EST_OFFSET = (np.array([0.03, 0.0, 0.04]), np.array([0.0, 0.012, 0.016]))  # 5 cm, 2 cm
TRUTH_OFFSET = (np.array([0.0, 0.06, 0.08]), np.array([0.024, 0.032, 0.0]))  # 10 cm, 4 cm
FIGURES = (
    "fig15_consensus_error.png",
    "fig16_formation_3d.png",
    "fig17_observer.png",
    "fig18_gains.png",
)


def target(i: int, t: float) -> np.ndarray:
    return np.array(CENTRES[i]) + np.array([math.cos(0.2 * t), math.sin(0.2 * t), 0.0])


def offset(pair: tuple[np.ndarray, np.ndarray], t: float) -> np.ndarray:
    return pair[0] if t < 10.0 else pair[1]


def write_drone(path: Path, i: int) -> None:
    with FlightLog(path, {"drone_id": str(i)}) as flog:
        flog.write("/lifecycle", T0_S - 3.0, {"phase": "wait_start", "detail": ""})
        flog.write("/lifecycle", T0_S, {"phase": "formation", "detail": ""})
        for k in range(-50, 2101):  # t_mission −0.5 … 21 s
            t = round(k * DT_S, 9)
            now = T0_S + t
            if k == 2001:
                flog.write("/lifecycle", now, {"phase": "land", "detail": "mission over"})
            inside = 0 <= k <= 2000
            e = np.full(3, AMPLITUDE_M[i] * math.exp(-t / TAU_S) if inside else 5.0)
            tgt = target(i, t)
            gains = np.r_[np.full(3, 0.3), np.full(3, 1.0 + 0.01 * i), np.full(3, 2.0)]
            fallback = "policy_nan" if i == 4 and 0 <= k < 50 else None
            flog.write(
                "/setpoint",
                now,
                {
                    "t_mission": t,
                    "action": "fly" if inside else "land",
                    "u": np.zeros(3),
                    "rho_d": np.zeros(3),
                    "thrust_n": 14.7,
                    "thrust_frac": 0.5,
                    "target": tgt if inside else tgt + 5.0,
                },
            )
            flog.write(
                "/control",
                now,
                {
                    "t_mission": t,
                    "e": e,
                    "e_dot": -e / TAU_S,
                    "z3": np.full(3, 0.1 * i),
                    "gains": gains,
                    "gain_fallback": fallback,
                },
            )
            flog.write(
                "/estimate",
                now,
                {
                    "pos": tgt + offset(EST_OFFSET, t),
                    "vel": np.zeros(3),
                    "accel_bias": np.zeros(3),
                    "yaw": 0.0,
                    "pos_sigma": 0.003,
                    "ok": True,
                },
            )
            flog.write(
                "/timing",
                now,
                {
                    "period_s": DT_S,
                    "compute_s": 0.001 * i,
                    "late_s": 0.0,
                    "deadline_miss": i == 1 and k in (5, 6, 7),
                },
            )
            others = {str(j): 0.01 * j for j in AMPLITUDE_M if j != i}
            flog.write("/neighbours", now, {"ages": others, "missing": []})
        if i == 3:
            for kind in ("geofence", "geofence", "neighbour_lost"):
                flog.write("/safety", T0_S + 5.0, {"kind": kind, "detail": "", "action": "brake"})
    assert set(flog.counters) == {"written"}


def write_truth(path: Path, i: int) -> None:
    with FlightLog(path, {"drone_id": str(i), "source": "mock_px4"}) as flog:
        for k in range(-25, 1051):  # 50 Hz, 3 ms after the app's instants
            t = k * 0.02 + 0.003
            p = target(i, t) + offset(TRUTH_OFFSET, t)
            flog.write("/truth", T0_S + t, {"pos": p, "vel": np.zeros(3), "rho": np.zeros(3)})


@pytest.fixture(scope="module")
def swarm(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Two log folders of the same flight: with and without the mock's truth logs."""
    with_truth = tmp_path_factory.mktemp("with_truth")
    for i in AMPLITUDE_M:
        write_drone(with_truth / f"drone{i}.mcap", i)
        write_truth(with_truth / f"truth{i}.mcap", i)
    no_truth = tmp_path_factory.mktemp("no_truth")
    for i in AMPLITUDE_M:
        shutil.copy(with_truth / f"drone{i}.mcap", no_truth)
    return {"truth": with_truth, "estimate": no_truth}


@pytest.fixture(scope="module")
def reports(swarm: dict[str, Path]) -> dict[str, dict[str, Any]]:
    """``metrics.json`` of each folder, from ``flightapp-report`` run in this process: with
    truth into ``--out``, without truth into the default ``LOGDIR/report``; no figures
    (matplotlib's 4-5 s go to the slow tier: :func:`test_cli_as_a_process` draws them)."""
    got = {}
    for source, args in (
        ("truth", [swarm["truth"], "--out", swarm["truth"] / "out", "--no-figures"]),
        ("estimate", [swarm["estimate"], "--no-figures"]),
    ):
        stdout = io.StringIO()
        with contextlib.redirect_stdout(stdout):
            assert cli.main([str(a) for a in args]) == 0
        folder = swarm[source] / ("out" if source == "truth" else "report")
        got[source] = json.loads((folder / "metrics.json").read_text())
        assert json.loads(stdout.getvalue()) == got[source]  # the same JSON on stdout
    return got


def closed_form(a: float, threshold_m: float = 0.1) -> dict[str, float]:
    """Table 6 of ``e = a exp(−t/τ)`` on 3 axes over [0, T]."""
    T, tau = DURATION_S, TAU_S
    int_e = a * tau * (1 - math.exp(-T / tau))  # ∫ e dt, one axis
    int_e2 = a**2 * tau / 2 * (1 - math.exp(-2 * T / tau))
    return {
        "l2": math.sqrt(3) * int_e,
        "l1": 3 * int_e,
        "mse": 3 * int_e2 / T,
        "ev": 3 * (int_e2 - int_e**2 / T) / T,
        "convergence_time_s": tau * math.log(math.sqrt(3) * a / threshold_m),
    }


def run_report(capsys: Any, *args: str | Path) -> tuple[int, str, str]:
    code = cli.main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def check_consensus(got: dict[str, Any], want: dict[str, float]) -> None:
    for key in ("l2", "l1", "mse", "ev"):
        assert got[key] == pytest.approx(want[key], rel=0.01), key
    assert got["convergence_time_s"] == pytest.approx(want["convergence_time_s"], abs=0.02)


def test_report_with_truth_matches_closed_forms(reports: dict[str, dict[str, Any]]) -> None:
    metrics = reports["truth"]
    assert metrics["formation"]["t_start_s"] == 0.0
    assert metrics["formation"]["t_end_s"] == pytest.approx(DURATION_S)
    assert metrics["formation"]["drones"] == [1, 2, 3, 4]
    per = metrics["per_drone"]
    for i, a in AMPLITUDE_M.items():
        check_consensus(per[str(i)]["consensus"], closed_form(a))
    total = {k: sum(closed_form(a)[k] for a in AMPLITUDE_M.values()) for k in closed_form(1)}
    total["convergence_time_s"] = closed_form(max(AMPLITUDE_M.values()))["convergence_time_s"]
    check_consensus(metrics["total"]["consensus"], total)
    for i in AMPLITUDE_M:
        tr = per[str(i)]["tracking"]
        assert tr["position_source"] == "truth"
        assert tr["rms_m"] == pytest.approx(math.sqrt((0.1**2 + 0.04**2) / 2), rel=0.01)
        assert tr["rms_last10s_m"] == pytest.approx(0.04, rel=0.01)
        assert tr["max_m"] == pytest.approx(0.1, rel=0.01)
    assert metrics["total"]["tracking"]["position_source"] == "truth"
    assert metrics["total"]["tracking"]["rms_last10s_m"] == pytest.approx(0.04, rel=0.01)
    assert metrics["warnings"] == []


def test_no_figures_draws_none_and_links_none(swarm: dict[str, Path], reports: Any) -> None:
    folder = swarm["truth"] / "out"
    assert not [name for name in FIGURES if (folder / name).exists()]
    md = (folder / "report.md").read_text()
    assert "No figures were drawn" in md and "](fig" not in md


def test_report_without_truth_uses_the_estimate(
    swarm: dict[str, Path], reports: dict[str, dict[str, Any]]
) -> None:
    metrics = reports["estimate"]
    folder = swarm["estimate"] / "report"
    for i in AMPLITUDE_M:
        tr = metrics["per_drone"][str(i)]["tracking"]
        assert tr["position_source"] == "estimate"
        assert tr["rms_m"] == pytest.approx(math.sqrt((0.05**2 + 0.02**2) / 2), rel=0.01)
        assert tr["rms_last10s_m"] == pytest.approx(0.02, rel=0.01)
        assert tr["max_m"] == pytest.approx(0.05, rel=0.01)
    total = metrics["total"]
    assert total["tracking"]["position_source"] == "estimate"
    assert total["tracking"]["max_m"] == pytest.approx(0.05, rel=0.01)
    assert total["consensus"]["l2"] == pytest.approx(
        sum(closed_form(a)["l2"] for a in AMPLITUDE_M.values()), rel=0.01
    )
    md = (folder / "report.md").read_text()
    assert "| **total** |" in md and "| estimate |" in md


def test_health_summary(reports: dict[str, dict[str, Any]]) -> None:
    per = reports["truth"]["per_drone"]
    h = {i: per[str(i)]["health"] for i in AMPLITUDE_M}
    assert [h[i]["deadline_misses"] for i in AMPLITUDE_M] == [3, 0, 0, 0]
    assert [h[i]["periods"] for i in AMPLITUDE_M] == [2151] * 4
    for i in AMPLITUDE_M:
        assert h[i]["compute_p99_s"] == pytest.approx(0.001 * i)
        assert h[i]["neighbour_age_p99_s"] == pytest.approx(0.04 if i != 4 else 0.03)
    assert h[3]["safety_events"] == {"geofence": 2, "neighbour_lost": 1}
    assert h[1]["safety_events"] == {}
    assert h[4]["gain_fallbacks"] == {"policy_nan": 50}
    assert h[1]["gain_fallbacks"] == {}
    assert per["2"]["log"]["last_phase"] == "land"
    assert per["2"]["log"]["complete"] is True


def test_threshold_moves_the_convergence_time(swarm: dict[str, Path]) -> None:
    metrics = swarm_metrics(load_logdir(swarm["estimate"]), threshold_m=0.5)
    assert metrics["threshold_m"] == 0.5
    got = metrics["total"]["consensus"]["convergence_time_s"]
    assert got == pytest.approx(closed_form(2.0, 0.5)["convergence_time_s"], abs=0.02)


def test_unclosed_log_is_reported_with_a_warning(swarm: dict[str, Path], tmp_path: Path) -> None:
    for i in AMPLITUDE_M:
        shutil.copy(swarm["estimate"] / f"drone{i}.mcap", tmp_path)
    data = (tmp_path / "drone2.mcap").read_bytes()
    (tmp_path / "drone2.mcap").write_bytes(data[: len(data) // 2])  # writer killed mid-flight
    metrics = swarm_metrics(load_logdir(tmp_path), threshold_m=0.1)
    assert metrics["per_drone"]["2"]["log"]["complete"] is False
    assert metrics["per_drone"]["1"]["log"]["complete"] is True
    assert any("drone2.mcap was not closed" in w for w in metrics["warnings"])
    assert any("common span" in w for w in metrics["warnings"])
    assert metrics["formation"]["t_end_s"] < DURATION_S - 1.0  # the common span is shorter


@pytest.mark.slow  # a real process
def test_cli_as_a_process(swarm: dict[str, Path]) -> None:
    logdir = swarm["estimate"]
    out_dir = logdir / "proc"
    proc = subprocess.run(
        [sys.executable, "-m", "flightapp.report.cli", str(logdir), "--out", str(out_dir)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout) == json.loads((out_dir / "metrics.json").read_text())
    for name in FIGURES:
        assert (out_dir / name).read_bytes()[:8] == PNG_MAGIC, name
        assert (out_dir / name).stat().st_size > 10_000, name
    md = (out_dir / "report.md").read_text()
    for name in FIGURES:
        assert f"]({name})" in md


def _usage_error(capsys: Any, *args: str | Path) -> str:
    code, out, err = run_report(capsys, *args)
    proc = subprocess.CompletedProcess(list(map(str, args)), code, out, err)
    return support.assert_usage_error(proc, "flightapp-report")


def test_bad_inputs_give_one_line_and_exit_2(tmp_path: Path, capsys: Any) -> None:
    assert "no such folder" in _usage_error(capsys, tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "notes.txt").write_text("x")
    assert "no drone<N>.mcap" in _usage_error(capsys, tmp_path / "empty")
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "drone1.mcap").write_bytes(b"this is not an MCAP file" * 4)
    assert "drone1.mcap" in _usage_error(capsys, bad)
    assert "--threshold" in _usage_error(capsys, bad, "--threshold", "0")
    assert "unrecognized" in _usage_error(capsys, bad, "--frobnicate")
    (tmp_path / "file").write_text("x")
    with FlightLog(bad / "drone1.mcap", {}) as flog:
        flog.write("/lifecycle", T0_S, {"phase": "done", "detail": ""})
    assert "cannot write" in _usage_error(capsys, bad, "--out", tmp_path / "file" / "sub")


def test_bad_record_shape_is_an_error(tmp_path: Path, capsys: Any) -> None:
    with FlightLog(tmp_path / "drone1.mcap", {}) as flog:
        short_e = {"t_mission": 0.0, "e": [1.0, 2.0], "z3": [0, 0, 0], "gains": [1.0] * 9}
        flog.write("/control", T0_S, short_e)
    assert "/control" in _usage_error(capsys, tmp_path)


def test_missing_drone_dir_as_a_process(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "flightapp.report.cli", str(tmp_path / "nope")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    support.assert_usage_error(proc, "flightapp-report", "no such folder")
