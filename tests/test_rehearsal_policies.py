"""A rehearsal that flies another gain policy (``policies:``): the apps get its folder, and a
folder that the apps could not load is one line when the rehearsal loads, not four apps
failing at their start."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from flightapp.app.cli import build_parser as app_parser
from flightapp.config import ConfigError
from flightapp.rehearse.config import load_rehearsal
from flightapp.rehearse.run import DronePorts, app_argv
from tests.test_config_bad_input import expect, rehearsal_data, write

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "deploy" / "policies"


def _ports() -> dict[int, DronePorts]:
    return {d: DronePorts(21_000 + d, 21_100 + d, 21_200 + d, 21_300 + d) for d in (1, 2, 3, 4)}


def _candidate(tmp_path: Path) -> Path:
    folder = tmp_path / "candidate"
    folder.mkdir()
    for suffix in (".json", ".npz"):
        shutil.copyfile(SHIPPED / f"position{suffix}", folder / f"position{suffix}")
    return folder


def test_the_apps_fly_the_named_policy_folder(tmp_path: Path) -> None:
    folder = _candidate(tmp_path)
    data = rehearsal_data() | {"policy": True}
    data["policies"] = "candidate"  # relative to the rehearsal file
    r = load_rehearsal(write(tmp_path, data, "candidate.yaml"))
    assert r.policies_path == folder.resolve()
    app = app_parser().parse_args(app_argv(r, 2, _ports(), "lab", tmp_path, None)[1:])
    assert app.policies == folder.resolve() and not app.no_policy
    plain = load_rehearsal(write(tmp_path, rehearsal_data(), "plain.yaml"))
    assert plain.policies_path is None and not plain.spec.policy  # as shipped: the constants
    app = app_parser().parse_args(app_argv(plain, 2, _ports(), "lab", tmp_path, None)[1:])
    assert app.no_policy and app.policies is None
    learned = load_rehearsal(write(tmp_path, rehearsal_data() | {"policy": True}, "on.yaml"))
    app = app_parser().parse_args(app_argv(learned, 2, _ports(), "lab", tmp_path, None)[1:])
    assert app.policies == SHIPPED / "formation" and not app.no_policy  # policy: true's own
    assert app_parser().parse_args(["--id", "2", "--graph", "g.yaml"]).policies is None
    assert app.imu_hz == 200.0
    data = rehearsal_data() | {"imu_hz": 100}
    slow = load_rehearsal(write(tmp_path, data, "slow.yaml"))
    app = app_parser().parse_args(app_argv(slow, 2, _ports(), "lab", tmp_path, None)[1:])
    assert app.imu_hz == 100.0  # every app asks PX4 for the rehearsal's IMU rate


def test_a_policies_folder_the_apps_could_not_load_is_one_line(tmp_path: Path) -> None:
    data = rehearsal_data() | {"policy": True}
    data["policies"] = "nowhere"
    expect(load_rehearsal, write(tmp_path, data, "missing.yaml"), "policies", "no such folder")
    broken = _candidate(tmp_path)
    (broken / "position.npz").write_bytes(b"not a policy")
    data["policies"] = "candidate"
    expect(load_rehearsal, write(tmp_path, data, "broken.yaml"), "policies", "position.npz")
    data["policy"] = False
    (broken / "position.npz").unlink()
    _ = shutil.copyfile(SHIPPED / "position.npz", broken / "position.npz")
    expect(load_rehearsal, write(tmp_path, data, "off.yaml"), "policies", "policy is false")


def test_the_apps_fly_the_rehearsals_constant_gains(tmp_path: Path) -> None:
    """``gains:`` default (the app's own), scenario, or a CMA-ES file relative to the file."""
    shutil.copyfile(SHIPPED / "position_cmaes_formation_s1.json", tmp_path / "tuned.json")
    for value, flags in (("default", ["--no-policy"]), ("scenario", ["--scenario-gains"]),
                         ("tuned.json", ["--gains", str(tmp_path / "tuned.json")])):  # fmt: skip
        r = load_rehearsal(write(tmp_path, rehearsal_data() | {"gains": value}, "g.yaml"))
        argv = app_argv(r, 2, _ports(), "lab", tmp_path, None)
        assert argv[-len(flags) :] == flags and "--policies" not in argv
        app = app_parser().parse_args(argv[1:])  # the app takes them
        assert app.policies is None and (app.gains is not None) == (value == "tuned.json")


def test_rehearsal_gains_the_apps_could_not_read_are_one_line(tmp_path: Path) -> None:
    data = rehearsal_data() | {"gains": "nowhere.json"}
    expect(load_rehearsal, write(tmp_path, data, "missing.yaml"), "gains", "no such file")
    (tmp_path / "bad.json").write_text('{"k1": -1, "k2": 1, "k3": 2, "k4": 1, "sign_boundary": 0}')
    data["gains"] = "bad.json"
    with pytest.raises(ConfigError, match=r"bad\.json.*k1"):
        load_rehearsal(write(tmp_path, data, "bad.yaml"))
    shutil.copyfile(SHIPPED / "position_cmaes_formation_s1.json", tmp_path / "tuned.json")
    data |= {"gains": "tuned.json", "policy": True}
    expect(load_rehearsal, write(tmp_path, data, "both.yaml"), "gains", "policy is true")
