"""The vehicle files of ``deploy/vehicles/``: the iris-like airframe for PX4's SITL, and the
``sensors`` section (the Earth's field and the home altitude of the world's magnetometer
and barometer) from the file to the world's sensor suite."""

from __future__ import annotations

import copy
import math
import random
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from flightapp.config import ConfigError, load_scenario, load_vehicle, schema
from flightapp.config.build import load_vehicle_with_sensors
from flightapp.config.schema import inertia_problem
from flightapp.model.airframe import QuadX
from mock_px4 import cli as mock_cli
from mock_px4.sensors import (
    EARTH_FIELD_NED_GAUSS,
    HOME_ALT_AMSL_M,
    MagBaroModel,
    isa_pressure_pa,
)

ROOT = Path(__file__).resolve().parents[1]
DEPLOY = ROOT / "deploy"
IRIS = DEPLOY / "vehicles" / "iris.yaml"

# gazebo-classic's iris (PX4-SITL_gazebo-classic models/iris/iris.sdf.jinja, worlds/
# empty.world), written out here so that the file is checked against them, not itself.
GZ_MOTOR_CONSTANT = 5.84e-6  # N / (rad/s)²
GZ_INPUT_SCALING = 1000.0  # rad/s per unit of command
GZ_ZERO_POSITION_ARMED = 100.0  # rad/s at command 0 while armed
GZ_MAX_ROT_VELOCITY = 1100.0  # rad/s
GZ_MASS_KG = 1.5 + 0.015 + 0.01 + 4 * 0.005  # base_link, /imu_link, gps0, four rotors
GZ_GRAVITY = 9.8066
GZ_ROTORS_XY = [(0.13, -0.22), (-0.13, 0.20), (0.13, 0.22), (-0.13, -0.20)]  # FLU, PX4 order


def gazebo_rotor_thrust(u: np.ndarray) -> np.ndarray:
    """Gazebo's rotor thrust (N) for armed motor commands ``u`` in [0, 1]."""
    omega = np.minimum(GZ_INPUT_SCALING * u + GZ_ZERO_POSITION_ARMED, GZ_MAX_ROT_VELOCITY)
    out: np.ndarray = GZ_MOTOR_CONSTANT * omega * np.abs(omega)
    return out


def gazebo_hover_command() -> float:
    """The command at which Gazebo's four rotors carry its iris: ω_h = √(m g / 4 k_F)."""
    omega = math.sqrt(GZ_MASS_KG * GZ_GRAVITY / (4.0 * GZ_MOTOR_CONSTANT))
    return (omega - GZ_ZERO_POSITION_ARMED) / GZ_INPUT_SCALING


def write(tmp_path: Path, data: object, name: str = "v.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


def iris_data() -> dict[str, Any]:
    data: dict[str, Any] = yaml.safe_load(IRIS.read_text(encoding="utf-8"))
    return data


# --- the iris file ---------------------------------------------------------------------------


def test_iris_file_loads_and_is_physical() -> None:
    params, sensors = load_vehicle_with_sensors(IRIS)
    assert load_vehicle("iris") == params  # a bare name finds it in deploy/vehicles
    assert params.mass_kg == pytest.approx(GZ_MASS_KG)
    assert params.inertia_kg_m2 == (0.029125, 0.029125, 0.055225)
    assert inertia_problem(params.inertia_kg_m2) is None
    assert params.thrust_max_n > params.hover_thrust_n
    assert params.gravity_m_s2 == GZ_GRAVITY
    assert sensors == schema.VehicleSensors()  # PX4's default home, as the world had it


def test_iris_hover_command_is_gazebos() -> None:
    """PX4's iris hovers at about 0.7 in gazebo-classic: ω_h = √(1.545 · 9.8066 / (4 ·
    5.84e-6)) = 805.4 rad/s, u_h = (805.4 − 100) / 1000 = 0.7054. The project's prediction
    must be that within 1e-3: the file's thrust curve is fitted to be exact at hover, and
    only the rounding of its numbers to 4-5 digits (a few 1e-6 of command) may differ; 1e-3
    of command is 0.2 % of the hover thrust, well inside what PX4's hover-thrust estimator
    absorbs, and far below the 0.01 a wrong mass (1.52 kg) or gravity would give."""
    params = load_vehicle(IRIS)
    predicted = QuadX.of(params).hover_command(params)
    expected = gazebo_hover_command()
    assert expected == pytest.approx(0.7054, abs=1e-4)
    assert predicted == pytest.approx(expected, abs=1e-3)
    assert 0.69 < predicted < 0.72  # "about 0.7", as PX4's iris needs


def test_iris_thrust_curve_follows_gazebos() -> None:
    """The documented approximation: exact at full thrust and at hover, within 0.002 N a
    rotor above hover, 0.034 N from 0.2 to hover, Gazebo's armed idle (0.058 N) at 0."""
    params = load_vehicle(IRIS)
    frame = QuadX.of(params)
    u = np.linspace(0.0, 1.0, 1001)
    ours = frame.thrust_of(np.repeat(u[:, None], 4, axis=1))[:, 0]
    theirs = gazebo_rotor_thrust(u)
    assert ours[-1] == pytest.approx(theirs[-1], rel=1e-9)
    error = np.abs(ours - theirs)
    hover = gazebo_hover_command()
    assert np.max(error[u >= hover]) < 0.002
    assert np.max(error[u >= 0.2]) < 0.034
    assert np.max(error) == pytest.approx(GZ_MOTOR_CONSTANT * GZ_ZERO_POSITION_ARMED**2, abs=1e-3)


def test_iris_geometry_is_px4s_quad_x() -> None:
    """One moment arm on both axes, the geometric mean of Gazebo's (0.13 m in pitch, 0.21 m
    in roll); PX4's motor order; yaw moment 0.06 m; the torque limits just above what the
    rotors give (so the world's clip never acts)."""
    params = load_vehicle(IRIS)
    frame = QuadX.of(params)
    gx = np.mean([abs(x) for x, _ in GZ_ROTORS_XY])
    gy = np.mean([abs(y) for _, y in GZ_ROTORS_XY])
    mix = frame.mix  # rows: thrust, τx, τy, τz per unit of rotor thrust, motors 1..4
    assert np.abs(mix[1]) == pytest.approx(np.full(4, math.sqrt(gx * gy)), abs=1e-4)
    assert np.abs(mix[2]) == pytest.approx(np.full(4, math.sqrt(gx * gy)), abs=1e-4)
    # FLU: a rotor at y lifts τx = y f (motor 1, front-right, y < 0: τx < 0) and at x
    # pitches τy = −x f (front: nose up is τy < 0).
    signs = [(np.sign(mix[1, i]), np.sign(mix[2, i])) for i in range(4)]
    expected = [(np.sign(y), -np.sign(x)) for x, y in GZ_ROTORS_XY]
    assert signs == expected
    assert list(np.sign(mix[3])) == [-1.0, -1.0, 1.0, 1.0]  # 1, 2 CCW; 3, 4 CW
    assert np.abs(mix[3]) == pytest.approx(np.full(4, 0.06))
    rotor_max = params.thrust_max_n / 4
    roll_max = 2 * rotor_max * math.sqrt(gx * gy)
    assert roll_max < params.torque_max_n_m[0] < 1.01 * roll_max
    assert roll_max < params.torque_max_n_m[1] < 1.01 * roll_max
    yaw_max = 2 * rotor_max * 0.06
    assert yaw_max < params.torque_max_n_m[2] < 1.01 * yaw_max
    assert params.motor_time_constant_s == pytest.approx((0.0125 + 0.025) / 2)


# --- the sensors section ---------------------------------------------------------------------


def test_sensors_defaults_are_the_worlds_constants() -> None:
    """A file without the section (every file before it) gives the world what it had: the
    schema's defaults equal the sensor suite's constants, and the world built from the
    default scenario has the suite's default model."""
    default = schema.VehicleSensors()
    assert default.earth_field_ned_gauss == EARTH_FIELD_NED_GAUSS
    assert default.home_alt_amsl_m == HOME_ALT_AMSL_M
    others = [p for p in sorted((DEPLOY / "vehicles").glob("*.yaml")) if p != IRIS]
    assert others  # the files from before the section
    for path in others:
        assert "sensors" not in yaml.safe_load(path.read_text(encoding="utf-8")), path
        assert load_vehicle_with_sensors(path)[1] == default, path
    assert load_scenario("p1").vehicle_sensors == default
    _, mocks = mock_cli.build(mock_cli.build_parser().parse_args(["--ids", "1-2"]))
    assert [m.sensors.model for m in mocks] == [MagBaroModel()] * 2


BAD_SENSORS = [
    pytest.param({"earth_field_ned_gauss": [".nan", 0.0, 0.4]}, "sensors.earth_field_ned_gauss[0]",
                 ("finite",), id="nan-field"),
    pytest.param({"earth_field_ned_gauss": [0.2, 0.0, ".inf"]}, "sensors.earth_field_ned_gauss[2]",
                 ("finite",), id="inf-field"),
    pytest.param({"earth_field_ned_gauss": [21.5, 1.0, 43.0]}, "sensors.earth_field_ned_gauss",
                 ("48.09 gauss", "not the Earth's field"), id="field-in-microtesla"),
    pytest.param({"earth_field_ned_gauss": [2.15e-5, 1e-6, 4.3e-5]},
                 "sensors.earth_field_ned_gauss", ("not the Earth's field",), id="field-in-tesla"),
    pytest.param({"earth_field_ned_gauss": [0.1, 0.0, 0.1]}, "sensors.earth_field_ned_gauss",
                 ("0.1414 gauss", "0.2 to 0.7"), id="field-too-weak"),
    pytest.param({"earth_field_ned_gauss": [0.5, 0.0, 0.6]}, "sensors.earth_field_ned_gauss",
                 ("0.781 gauss",), id="field-too-strong"),
    pytest.param({"earth_field_ned_gauss": [0.2, 0.4]}, "sensors.earth_field_ned_gauss",
                 ("3 entries",), id="field-two-axes"),
    pytest.param({"home_alt_amsl_m": -1000.0}, "sensors.home_alt_amsl_m",
                 ("greater than or equal to -500",), id="below-any-land"),
    pytest.param({"home_alt_amsl_m": 488000.0}, "sensors.home_alt_amsl_m",
                 ("less than or equal to 9000",), id="absurd-altitude"),
    pytest.param({"home_alt_amsl_m": ".nan"}, "sensors.home_alt_amsl_m", ("finite",),
                 id="nan-altitude"),
    pytest.param({"home_alt_amsl_m": "high"}, "sensors.home_alt_amsl_m", ("number",),
                 id="altitude-not-a-number"),
    pytest.param({"home_alt_m": 488.0}, "sensors.home_alt_m", ("unknown key",), id="typo"),
    pytest.param(5, "sensors", ("mapping",), id="not-a-mapping"),
]  # fmt: skip


def _with_sensors(tmp_path: Path, section: object) -> Path:
    data = iris_data()
    data["sensors"] = section
    text = yaml.safe_dump(data, sort_keys=False)
    return write_text(tmp_path, text.replace("'.nan'", ".nan").replace("'.inf'", ".inf"))


def write_text(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "v.yaml"
    path.write_text(text, encoding="utf-8")
    return path


@pytest.mark.parametrize(("section", "key", "words"), BAD_SENSORS)
def test_bad_sensors_section_is_one_line_naming_the_key(
    tmp_path: Path, section: object, key: str, words: tuple[str, ...]
) -> None:
    path = _with_sensors(tmp_path, section)
    with pytest.raises(ConfigError) as info:
        load_vehicle(path)
    message = str(info.value)
    assert "\n" not in message and message.startswith(f"{path}: {key}: "), message
    assert info.value.key == key
    for word in words:
        assert word.lower() in message.lower(), message
    assert load_vehicle(IRIS) == load_vehicle(IRIS)  # nothing cached from the bad file


@pytest.mark.parametrize(("section", "key", "words"), BAD_SENSORS[:1] + BAD_SENSORS[7:8])
def test_bad_sensors_section_through_mock_main(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], section: object, key: str,
    words: tuple[str, ...],
) -> None:  # fmt: skip
    path = _with_sensors(tmp_path, section)
    assert mock_cli.main(["--vehicle", str(path), "--id", "1"]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and "Traceback" not in captured.err
    assert captured.err.count("\n") == 1 and f"{path}: {key}: " in captured.err, captured.err


def test_sensors_section_fuzz_is_loaded_exactly_or_refused_in_one_line(tmp_path: Path) -> None:
    """Seeded: fields of every scale and altitudes far and near. Each either loads with its
    values unchanged (and then |B| is the Earth's and the altitude on land) or is one line
    naming a key under ``sensors``, and the airframe of the file is untouched either way."""
    rng = random.Random(1414)
    airframe = load_vehicle(IRIS)
    loaded = refused = 0
    for _ in range(150):
        field = [rng.choice([-1, 1]) * 10 ** rng.uniform(-3, 2) for _ in range(3)]
        alt = rng.choice([rng.uniform(-2000, 20000), rng.uniform(-600, 600), 1e9])
        path = _with_sensors(tmp_path, {"earth_field_ned_gauss": field, "home_alt_amsl_m": alt})
        try:
            params, sensors = load_vehicle_with_sensors(path)
        except ConfigError as err:
            refused += 1
            assert "\n" not in str(err) and err.key.startswith("sensors."), str(err)
            continue
        loaded += 1
        assert params == airframe
        assert sensors.earth_field_ned_gauss == pytest.approx(tuple(field), rel=1e-12)
        assert sensors.home_alt_amsl_m == pytest.approx(alt, rel=1e-12)
        assert 0.2 <= math.hypot(*field) <= 0.7 and -500.0 <= alt <= 9000.0
    assert loaded > 0 and refused > 0


# --- from the file to the world's sensor suite -----------------------------------------------

FIELD = (0.18, -0.05, 0.55)  # |B| = 0.5808 gauss: not the default's 0.480
HOME_ALT = 1560.0


def _magnetometer_and_baro(mock: Any) -> tuple[np.ndarray, float]:
    """Mean magnetometer (FRD, gauss) and pressure altitude over 400 samples at rest."""
    suite = mock.sensors
    x = mock.vehicle.x[0].copy()
    mags, alts = [], []
    for k in range(400):
        s = suite.sample(0.004 * (k + 1), x, np.zeros(3))
        mags.append(s.mag_frd_gauss)
        alts.append(s.pressure_alt_m)
    return np.mean(mags, axis=0), float(np.mean(alts))


def _site_vehicle(tmp_path: Path) -> Path:
    data = iris_data()
    data["sensors"] = {"earth_field_ned_gauss": list(FIELD), "home_alt_amsl_m": HOME_ALT}
    return write(tmp_path, data, "site.yaml")


def _check_site(mocks: list[Any]) -> None:
    for mock in mocks:
        assert mock.sensors.model.earth_field_ned_gauss == FIELD
        mag, alt = _magnetometer_and_baro(mock)
        # Noise 0.005 gauss per axis: the mean of 400 samples is within 2.5e-4 (1σ).
        assert np.linalg.norm(mag) == pytest.approx(math.hypot(*FIELD), abs=2e-3)
        assert mag[2] == pytest.approx(FIELD[2], abs=2e-3)  # level: down is down at any yaw
        assert alt == pytest.approx(HOME_ALT, abs=0.5)  # at rest on the floor, 1 Pa noise
        sample = mock.sensors.sample(10.0, mock.vehicle.x[0], np.zeros(3))
        assert sample.abs_pressure_hpa * 100.0 == pytest.approx(isa_pressure_pa(HOME_ALT), abs=10)


def test_vehicle_files_field_reaches_the_worlds_sensor_suite(tmp_path: Path) -> None:
    """``mock-px4 --vehicle FILE``: the world's magnetometer reads the file's field (|mag|
    equals |B|) and its barometer the file's home altitude; the iris file's reads its own."""
    args = mock_cli.build_parser().parse_args(
        ["--ids", "1-2", "--vehicle", str(_site_vehicle(tmp_path))]
    )
    _, mocks = mock_cli.build(args)
    _check_site(mocks)
    _, (iris,) = mock_cli.build(
        mock_cli.build_parser().parse_args(["--id", "1", "--vehicle", "iris"])
    )
    mag, alt = _magnetometer_and_baro(iris)
    assert np.linalg.norm(mag) == pytest.approx(math.hypot(*EARTH_FIELD_NED_GAUSS), abs=2e-3)
    assert alt == pytest.approx(HOME_ALT_AMSL_M, abs=0.5)
    assert iris.vehicle.params == load_vehicle(IRIS)


def test_scenarios_vehicle_sensors_reach_the_world(tmp_path: Path) -> None:
    """Without ``--vehicle`` the scenario's vehicle file sets them (paths as in the file)."""
    scenario = yaml.safe_load((DEPLOY / "scenarios" / "p1.yaml").read_text())
    scenario = copy.deepcopy(scenario)
    scenario["graph"] = str(DEPLOY / "graphs" / "p1.yaml")
    scenario["vehicle"] = str(_site_vehicle(tmp_path))
    path = write(tmp_path, scenario, "scenario.yaml")
    assert load_scenario(path).vehicle_sensors.home_alt_amsl_m == HOME_ALT
    _, mocks = mock_cli.build(
        mock_cli.build_parser().parse_args(["--id", "1", "--scenario", str(path)])
    )
    _check_site(mocks)
