"""Fault injection in the mock: each fault with its stated expected behaviour."""

from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np
import pytest
import yaml

from flightapp.config import ConfigError, load_scenario
from flightapp.config.schema import Fault
from mock_px4.endpoint import mavlink as mav
from tests.support import run_simulated
from tests.test_mock_ground_station import _take_off, _until, mock_and_gcs

pytestmark = pytest.mark.slow  # simulated flights, seconds of CPU each: not in make check

ROOT = Path(__file__).resolve().parents[1]


def test_link_outage_silences_both_directions_then_recovers() -> None:
    async def run() -> None:
        async with mock_and_gcs(vision=False) as (mock, gcs):
            await gcs.wait_for("HEARTBEAT")
            mock.faults = [Fault(kind="link_outage", drone=3, start_s=mock.now, duration_s=2.0)]
            await asyncio.sleep(0.1)
            gcs.inbox.clear()
            await asyncio.sleep(1.5)
            assert not gcs.inbox["HEARTBEAT"] and not gcs.inbox["ATTITUDE_QUATERNION"]
            gcs.mav.command_long_send(3, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
            await asyncio.sleep(0.1)
            assert mock.counters["dropped_link_down"] >= 1
            assert not gcs.inbox["COMMAND_ACK"]
            await gcs.wait_for("HEARTBEAT", 3.0)  # back after the outage

    run_simulated(run(), 30.0)


def test_mocap_dropout_in_flight_triggers_the_vision_failsafe() -> None:
    async def run() -> None:
        async with mock_and_gcs() as (mock, gcs):
            await _take_off(mock, gcs)
            mock.faults = [Fault(kind="mocap_dropout", drone=3, start_s=mock.now, duration_s=5.0)]
            await _until(lambda: mock.logic.mode.name == "AUTO_LAND", 3.0, "vision-loss land")
            assert mock.counters["dropped_mocap_dropout"] > 10

    run_simulated(run(), 40.0)


def test_short_mocap_dropout_is_coasted_through() -> None:
    async def run() -> None:
        async with mock_and_gcs() as (mock, gcs):
            await _take_off(mock, gcs)
            mock.faults = [Fault(kind="mocap_dropout", drone=3, start_s=mock.now, duration_s=0.4)]
            await asyncio.sleep(1.5)
            assert mock.logic.mode.name == "AUTO_LOITER"  # 0.4 s < the position timeout
            assert abs(mock.vehicle.pos[2] - 1.5) < 0.15

    run_simulated(run(), 40.0)


def test_thrust_loss_is_flown_through_when_thrust_allows() -> None:
    """Motor 1 loses 60 % for 3 s: lift drops and a roll/pitch/yaw torque appears; the
    attitude loop holds the vehicle level, it sags while the altitude integrator catches
    up, stays airborne and recovers afterwards."""

    async def run() -> None:
        async with mock_and_gcs() as (mock, gcs):
            await _take_off(mock, gcs)
            start = mock.now
            mock.faults = [
                Fault(kind="thrust_loss", drone=3, start_s=start, duration_s=3.0, magnitude=0.6)
            ]
            await asyncio.sleep(0.2)
            np.testing.assert_allclose(mock.vehicle.motor_efficiency, [0.4, 1.0, 1.0, 1.0])
            lowest, tilt = 10.0, 0.0
            while mock.now < start + 3.0:
                lowest = min(lowest, float(mock.vehicle.pos[2]))
                tilt = max(tilt, float(np.abs(mock.vehicle.x[0, 6:8]).max()))
                await asyncio.sleep(0.02)
            assert mock.logic.armed and lowest > 0.5
            assert 0.002 < tilt < 0.5  # the torque was felt, and fought
            await asyncio.sleep(0.3)
            np.testing.assert_allclose(mock.vehicle.motor_efficiency, 1.0)
            await _until(lambda: abs(mock.vehicle.pos[2] - 1.5) < 0.15, 6.0, "recovery to 1.5 m")

    run_simulated(run(), 40.0)


def test_imu_freeze_repeats_the_last_sample() -> None:
    async def run() -> None:
        async with mock_and_gcs(vision=False) as (mock, gcs):
            await gcs.wait_for("HIGHRES_IMU")
            mock.faults = [Fault(kind="imu_freeze", drone=3, start_s=mock.now, duration_s=2.0)]
            await asyncio.sleep(0.1)
            gcs.inbox["HIGHRES_IMU"].clear()
            await asyncio.sleep(0.5)
            samples = {(m.xacc, m.yacc, m.zacc) for m in gcs.inbox["HIGHRES_IMU"]}
            assert len(gcs.inbox["HIGHRES_IMU"]) > 20 and len(samples) == 1

    run_simulated(run(), 30.0)


def _scenario_with(tmp_path: Path, faults: list[dict[str, object]]) -> Path:
    data = yaml.safe_load((ROOT / "deploy/scenarios/p1.yaml").read_text(encoding="utf-8"))
    data["graph"] = str(ROOT / "deploy/graphs/p1.yaml")
    data["vehicle"] = str(ROOT / "deploy/vehicles/exp_0p722kg.yaml")
    data["faults"] = faults
    path = tmp_path / "p1.yaml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return path


def test_faults_load_from_the_scenario_and_are_validated(tmp_path: Path) -> None:
    good = {"kind": "thrust_loss", "drone": 2, "start_s": 5.0, "duration_s": 1.0, "magnitude": 0.5}
    scenario = load_scenario(_scenario_with(tmp_path, [good]))
    assert scenario.spec.faults[0].kind == "thrust_loss"
    for bad, key in (
        ({**good, "kind": "gremlins"}, "faults[0].kind"),
        ({**good, "drone": 9}, "faults[0].drone"),
        ({**good, "magnitude": 1.5}, "faults[0]"),
        ({**good, "duration_s": 0.0}, "faults[0].duration_s"),
    ):
        with pytest.raises(ConfigError) as err:
            load_scenario(_scenario_with(tmp_path, [bad]))
        assert err.value.key.startswith(key), (err.value.key, key)
    assert np.isfinite(scenario.vehicle.motor_time_constant_s)


def test_fans_and_weights_load_from_the_scenario_and_are_validated(tmp_path: Path) -> None:
    data = yaml.safe_load((ROOT / "deploy/scenarios/p1.yaml").read_text(encoding="utf-8"))
    data["graph"] = str(ROOT / "deploy/graphs/p1.yaml")
    data["vehicle"] = str(ROOT / "deploy/vehicles/exp_0p722kg.yaml")
    data["fans"] = [{"position_m": [0, -2, 1.5], "direction": [0, 1], "force_n": 0.8}]
    data["suspended_masses"] = [{"drone": 1, "mass_kg": 0.1, "start_s": 10.0}]
    path = tmp_path / "lab.yaml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    spec = load_scenario(path).spec
    assert spec.fans[0].force_n == 0.8 and spec.suspended_masses[0].drone == 1
    for key, bad in (
        ("fans[0]", {"fans": [{"position_m": [0, 0, 1], "direction": [0, 0], "force_n": 1.0}]}),
        (
            "suspended_masses[0].drone",
            {"suspended_masses": [{"drone": 9, "mass_kg": 0.1, "start_s": 1.0}]},
        ),
        (
            "suspended_masses[0].mass_kg",
            {"suspended_masses": [{"drone": 1, "mass_kg": -1, "start_s": 1.0}]},
        ),
    ):
        path.write_text(yaml.safe_dump({**data, **bad}), encoding="utf-8")
        with pytest.raises(ConfigError) as err:
            load_scenario(path)
        assert err.value.key.startswith(key), (err.value.key, key)
