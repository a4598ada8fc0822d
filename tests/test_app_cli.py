"""``flightapp`` and ``flightapp-rehearse`` refuse bad input before anything flies: one line
on stderr, exit status 2, no traceback. One case of each runs the real process; the others
call its ``main`` in this process (``tests.support.run_main``)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from flightapp.app.cli import build_config, build_parser
from flightapp.app.cli import main as app_main
from flightapp.config import load_scenario, load_tuned_gains
from flightapp.config.paths import APP_GAINS, APP_POLICIES
from flightapp.rehearse.cli import main as rehearse_main
from tests.support import run_main

pytestmark = pytest.mark.slow  # real processes or real time, or minutes: not in make check

ROOT = Path(__file__).resolve().parents[1]
GRAPH = str(ROOT / "deploy" / "graphs" / "p1.yaml")


def run(module: str, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", module, *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )


def one_line_error(proc: subprocess.CompletedProcess[str], prog: str, *words: str) -> None:
    assert "Traceback" not in proc.stderr, proc.stderr
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith(f"{prog}: error: "), lines[0]
    for word in words:
        assert word in lines[0], lines[0]


def write(tmp_path: Path, name: str, text: str) -> str:
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def test_an_id_not_in_the_graph(tmp_path: Path) -> None:
    proc = run("flightapp.app.cli", "--id", "7", "--graph", GRAPH, "--log-dir", str(tmp_path))
    one_line_error(proc, "flightapp", "--id", "drone 7", "ids 1, 2, 3, 4")


@pytest.mark.parametrize(
    ("flag", "content", "words"),
    [
        ("--graph", "name: x\ndrone_ids: [1, 2]\nadjacency: [[0, 1]]\n", ["leader_links"]),
        ("--graph", "not: [valid", ["YAML"]),
        ("--geofence", "name: g\nceiling_m: 3.0\n", ["box or polygon_m"]),
        ("--geofence", "name: g\nbox: {x_m: [1, 0], y_m: [0, 1]}\nceiling_m: 3\n", ["box"]),
        ("--scenario", "name: s\n", ["graph"]),
    ],
)
def test_bad_config_files(tmp_path: Path, flag: str, content: str, words: list[str]) -> None:
    path = write(tmp_path, "bad.yaml", content)
    args = ["--id", "2", "--graph", GRAPH, flag, path, "--log-dir", str(tmp_path)]
    if flag == "--graph":
        args = ["--id", "2", "--graph", path, "--log-dir", str(tmp_path)]
    one_line_error(run_main(app_main, *args), "flightapp", "bad.yaml", *words)


def test_a_start_point_outside_the_fence(tmp_path: Path) -> None:
    fence = write(
        tmp_path, "small.yaml", "name: s\nbox: {x_m: [-1, 1], y_m: [-1, 1]}\nceiling_m: 3\n"
    )
    proc = run_main(app_main, "--id", "1", "--graph", GRAPH, "--geofence", fence,
                    "--log-dir", tmp_path)  # fmt: skip
    one_line_error(proc, "flightapp", "drone 1 would start at", "small.yaml")


def test_a_bad_policy_file(tmp_path: Path) -> None:
    (tmp_path / "position.json").write_text("{not json")
    (tmp_path / "position.npz").write_bytes(b"\0")
    proc = run_main(app_main, "--id", "2", "--graph", GRAPH, "--policies", tmp_path,
                    "--log-dir", tmp_path)  # fmt: skip
    one_line_error(proc, "flightapp", "position.json")


def test_the_app_flies_the_cmaes_constants_unless_told_otherwise(tmp_path: Path) -> None:
    """On p1's scenario the default gains are ``APP_GAINS["p1"]``'s k1, k2, k4 on the
    scenario's k3 and sign boundary; a scenario without an entry flies its own, as does
    ``--scenario-gains``; a policy keeps the scenario's as its base and fallback (as it was
    trained)."""

    def flown(*more: str) -> tuple[Any, Any]:
        args = ["--id", "2", "--graph", GRAPH, "--log-dir", str(tmp_path), *more]
        cfg = build_config(build_parser().parse_args(args))
        return cfg.scenario.spec.control.translational, cfg

    def own(name: str) -> Any:
        return load_scenario(ROOT / "deploy" / "scenarios" / f"{name}.yaml").spec.control

    assert set(APP_GAINS) == {"p1"} and APP_POLICIES is None
    p1 = own("p1").translational
    tuned = load_tuned_gains(APP_GAINS["p1"])
    for gains, cfg in (flown(), flown("--no-policy"), flown("--gains", str(APP_GAINS["p1"]))):
        for k in ("k1", "k2", "k4"):
            np.testing.assert_array_equal(getattr(gains, k), getattr(tuned, k))
            assert not np.array_equal(getattr(gains, k), getattr(p1, k))
        assert (gains.k3, gains.sign_boundary) == (p1.k3, p1.sign_boundary)
        assert cfg.policy is None and cfg.config_texts["gains"]["path"] == str(APP_GAINS["p1"])
    gains, cfg = flown("--scenario-gains")
    assert gains == p1 and cfg.policy is None and cfg.config_texts["gains"] == {"path": None}
    gains, cfg = flown("--policies", str(ROOT / "deploy" / "policies" / "formation"))
    assert gains == p1 and cfg.policy is not None and cfg.config_texts["gains"]["path"] is None
    gains, cfg = flown("--scenario", str(ROOT / "deploy" / "scenarios" / "s1.yaml"))
    assert gains == own("s1").translational and cfg.config_texts["gains"] == {"path": None}


def test_a_bad_gains_file_is_one_line(tmp_path: Path) -> None:
    bad = write(tmp_path, "bad.json", '{"k1": [0.1, 0.2], "k2": 1, "k3": 2, "k4": 1}')
    for path, words in ((bad, ["bad.json", "k1"]), (str(tmp_path / "no.json"), ["no.json"])):
        proc = run_main(app_main, "--id", "2", "--graph", GRAPH, "--gains", path,
                        "--log-dir", tmp_path)  # fmt: skip
        one_line_error(proc, "flightapp", *words)


def test_a_missing_policy_and_bad_flags(tmp_path: Path) -> None:
    proc = run_main(app_main, "--id", "2", "--graph", GRAPH, "--policies", tmp_path)
    one_line_error(proc, "flightapp", "position")
    for args in (
        ["--id", "x", "--graph", GRAPH],
        ["--id", "2", "--graph", GRAPH, "--swarm", "Bad/Name"],
        ["--id", "2", "--graph", GRAPH, "--duration", "-1"],
        ["--id", "2", "--graph", GRAPH, "--zenoh-listen", "80"],
        ["--id", "2", "--graph", GRAPH, "--connect-timeout", "0"],
        ["--id", "2", "--graph", GRAPH, "--connect-attempts", "0"],
        ["--id", "2", "--graph", GRAPH, "--imu-hz", "20"],
        ["--id", "2", "--graph", GRAPH, "--imu-hz", "nan"],
        ["--id", "2", "--graph", GRAPH, "--gains", "x.json", "--scenario-gains"],
        ["--id", "2", "--graph", GRAPH, "--gains", "x.json", "--policies", str(tmp_path)],
        ["--id", "2", "--graph", GRAPH, "--no-policy", "--policies", str(tmp_path)],
        ["--id", "2"],
    ):
        one_line_error(run_main(app_main, *args), "flightapp")


@pytest.mark.parametrize(
    ("content", "words"),
    [
        ("name: r\ngraph: nope.yaml\nscenario: nope.yaml\n", ["graph", "no such file"]),
        ("name: r\ngraph: ../graphs/p1.yaml\nscenario: ../scenarios/p1.yaml\nsurprise: 1\n",
         ["surprise"]),
        ("name: r\ngraph: ../graphs/p1.yaml\nscenario: ../scenarios/p1.yaml\n"
         "faults: [{kind: kill_app, drone: 9, at_s: 1}]\n", ["faults[0].drone"]),
        ("name: r\ngraph: ../graphs/p1.yaml\nscenario: ../scenarios/p1.yaml\n"
         "mocap: {dropout: 1.5}\n", ["mocap.dropout"]),
        ("name: r\ngraph: ../graphs/p1.yaml\nscenario: ../scenarios/p1.yaml\n"
         "imu_hz: 10\n", ["imu_hz"]),
    ],
)  # fmt: skip
def test_bad_rehearsal_files(content: str, words: list[str]) -> None:
    path = ROOT / "deploy" / "rehearsals" / "_bad_test.yaml"
    path.write_text(content)
    try:
        proc = run_main(rehearse_main, path)
    finally:
        path.unlink()
    one_line_error(proc, "flightapp-rehearse", "_bad_test.yaml", *words)


def test_a_bad_rehearsal_file_as_a_process(tmp_path: Path) -> None:
    path = write(tmp_path, "bad_rehearsal.yaml", "name: r\ngraph: nope.yaml\n")
    one_line_error(run("flightapp.rehearse.cli", path), "flightapp-rehearse", "bad_rehearsal")


@pytest.mark.parametrize(("drone", "app_port"), [(1, 14540), (2, 14541), (4, 14543)])
def test_the_app_and_the_mock_meet_on_px4_sitls_ports(drone: int, app_port: int) -> None:
    """PX4 SITL's vehicle with system id N is instance N - 1 and sends its offboard link
    from 14580 + N - 1 to 14540 + N - 1 (PX4's px4-rc.mavlink): the flight app listens
    there by default and the mock sends there, so either autopilot needs no --px4."""
    from comms.ports import sitl_udp_ports
    from flightapp.app.cli import build_config, build_parser
    from flightapp.config import load_scenario
    from mock_px4.endpoint import MockPx4
    from mock_px4.vehicle import MockVehicle, MockVehicleConfig, attitude_law

    assert sitl_udp_ports(drone) == (14580 + drone - 1, app_port)
    args = build_parser().parse_args(["--id", str(drone), "--graph", "p1"])
    assert build_config(args).px4_url == f"udpin://127.0.0.1:{app_port}"
    scenario = load_scenario("p1")
    vehicle = MockVehicle(scenario.vehicle, attitude_law(scenario, "fntsmc"), MockVehicleConfig())
    mock = MockPx4(drone, vehicle, lockstep=True)
    assert mock.local == ("127.0.0.1", 14580 + drone - 1)
    assert mock.remote == ("127.0.0.1", app_port)
    with pytest.raises(ValueError, match="system id 0"):
        sitl_udp_ports(0)
