"""Bad input at the config edge (issue 13, classes 5-7 for files; Deliver 3 and 4).

Every file a program reads (YAML configs, the policy's JSON header and ``.npz`` weights,
the CMA-ES gain file) is read with a bounded size and nesting depth, physically impossible
values are refused by the schema under the key they are in, and a bare name (``p1`` or
``p1.yaml``) is found in the deploy folder of its kind. Each refusal is one line naming the
file and the key; through a program's ``main()`` it is exit status 2 and one stderr line.
The last test is a seeded fuzz of the shipped configs.
"""

from __future__ import annotations

import copy
import hashlib
import io
import json
import math
import random
import warnings
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from comms.keys import check_swarm
from flightapp.config import (
    ConfigError,
    load_formation,
    load_geofence,
    load_scenario,
    load_tuned_gains,
    load_vehicle,
    loader,
    paths,
    schema,
)
from flightapp.config import policy_file as pol
from flightapp.config.policy_file import PolicyFormatError, load_policy
from flightapp.config.schema import MAX_SAMPLES, MAX_SIGNAL_HZ, inertia_problem, polygon_problem
from flightapp.rehearse.config import load_rehearsal

ROOT = Path(__file__).resolve().parents[1]
DEPLOY = ROOT / "deploy"
GRAPH = DEPLOY / "graphs" / "s1.yaml"
VEHICLE = DEPLOY / "vehicles" / "sim_0p8kg.yaml"
SCENARIO = DEPLOY / "scenarios" / "s1.yaml"
REHEARSAL = DEPLOY / "rehearsals" / "p1.yaml"
GEOFENCE = DEPLOY / "geofence.yaml"
POLICY = DEPLOY / "policies" / "position"
CMAES = DEPLOY / "policies" / "position_cmaes.json"

Data = dict[str, Any]


def _read(path: Path) -> Data:
    data = yaml.safe_load(path.read_text(encoding="utf-8"))
    assert isinstance(data, dict)
    return data


def write(tmp_path: Path, data: object, name: str = "bad.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


def scenario_data() -> Data:
    data = _read(SCENARIO)
    data["graph"], data["vehicle"] = str(GRAPH), str(VEHICLE)
    return data


def rehearsal_data() -> Data:
    data = _read(REHEARSAL)
    for key, path in (("graph", "graphs/p1.yaml"), ("scenario", "scenarios/p1.yaml")):
        data[key] = str(DEPLOY / path)
    data["geofence"] = str(GEOFENCE)
    return data


def one_line(err: BaseException, path: Path | str, key: str, *words: str) -> None:
    """``err`` is one line starting with ``path``, naming ``key``, with every word."""
    message = str(err)
    assert "\n" not in message and "\r" not in message, message
    assert message.startswith(f"{path}: "), message
    if isinstance(err, ConfigError):
        assert err.key == key, message
    else:
        assert f": {key}" in message or not key, message
    for word in words:
        assert word.lower() in message.lower(), message


def expect(load: Callable[[Path], object], path: Path, key: str, *words: str) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        load(path)
    one_line(info.value, path, key, *words)
    return info.value


# --- bounded size and depth ------------------------------------------------------------------


def _nested_list(depth: int) -> str:
    return "[" * depth + "1" + "]" * depth


def _nested_map(depth: int) -> str:
    return "{a: " * depth + "1" + "}" * depth


@pytest.mark.parametrize("depth", [65, 490, 5000])
@pytest.mark.parametrize("nest", [_nested_list, _nested_map], ids=["lists", "mappings"])
@pytest.mark.parametrize(
    ("path", "load"),
    [(GRAPH, load_formation), (VEHICLE, load_vehicle), (GEOFENCE, load_geofence)],
    ids=["graph", "vehicle", "geofence"],
)
def test_deep_yaml_is_one_line(
    tmp_path: Path,
    path: Path,
    load: Callable[[Path], object],
    nest: Callable[[int], str],
    depth: int,
) -> None:
    bad = tmp_path / "deep.yaml"
    bad.write_text(path.read_text() + f"\nextra: {nest(depth)}\n")
    expect(load, bad, "", "nested deeper than 64", "line")


def test_nesting_up_to_the_bound_is_read() -> None:
    data = loader.parse_yaml("a: " + _nested_list(63), Path("x.yaml"))
    assert isinstance(data, dict)


@pytest.mark.parametrize(
    ("text", "words"),
    [
        # 9 levels of 10 aliases each: 10^9 values once expanded (a "billion laughs")
        (
            "a0: &a0 [1, 1, 1, 1, 1, 1, 1, 1, 1, 1]\n"
            + "".join(f"a{k}: &a{k} [{', '.join([f'*a{k - 1}'] * 10)}]\n" for k in range(1, 10)),
            ("more than", "values"),
        ),
        ("a: &a [1, *a]\n", ("refers to itself",)),
        # each alias is shallow, but they stack 70 levels deep
        (
            "a0: &a0 [1]\n" + "".join(f"a{k}: &a{k} [*a{k - 1}]\n" for k in range(1, 70)),
            ("nested deeper than 64",),
        ),
    ],
    ids=["billion-laughs", "recursive", "deep-aliases"],
)
def test_yaml_aliases_are_bounded(tmp_path: Path, text: str, words: tuple[str, ...]) -> None:
    bad = tmp_path / "alias.yaml"
    bad.write_text(text)
    expect(load_vehicle, bad, "", *words)


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("# padding\n" * 120_000, ("larger than 1048576 bytes",)),  # 1.2 MB
        ("mass_kg: " + "9" * 5000 + "\n", ("not accepted yaml",)),  # int() refuses 5000 digits
        ("name: [unclosed\n", ("not valid yaml", "line")),
        ("\xff\xfe", ("not utf-8",)),
    ],
    ids=["too-large", "huge-int", "syntax", "not-utf8"],
)
def test_bad_yaml_text_is_one_line(tmp_path: Path, text: str, words: tuple[str, ...]) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_bytes(text.encode("latin-1") if text.startswith("\xff") else text.encode())
    expect(load_vehicle, bad, "", *words)


def test_a_very_long_key_is_shortened_in_the_line(tmp_path: Path) -> None:
    data = _read(VEHICLE)
    data["k" * 100_000] = 1
    err = expect(load_vehicle, write(tmp_path, data), err_key := "k" * 199 + "…", "unknown key")
    assert len(str(err)) < 500 and err.key == err_key


# --- the policy files ------------------------------------------------------------------------


def _copy_policy(tmp_path: Path) -> Path:
    stem = tmp_path / "position"
    for suffix in (".json", ".npz"):
        stem.with_suffix(suffix).write_bytes(POLICY.with_suffix(suffix).read_bytes())
    return stem


def _edit_header(stem: Path, edit: Callable[[Data], None]) -> None:
    header = json.loads(stem.with_suffix(".json").read_text())
    edit(header)
    stem.with_suffix(".json").write_text(json.dumps(header))


@pytest.mark.parametrize(
    ("damage", "words"),
    [
        (lambda p: p.write_text("[" * 490 + "]" * 490), ("nested deeper than 64",)),
        (
            lambda p: p.write_text(
                json.dumps({**json.loads(p.read_text()), "training": 0})[:-1]
                + ', "x": '
                + "[" * 5000
                + "]" * 5000
                + "}"
            ),
            ("nested deeper than 64",),
        ),
        (lambda p: p.write_text(" " * (1 << 20) + "{}"), ("larger than",)),
        (lambda p: p.write_text('{"format_version": ' + "1" * 5000 + "}"), ("invalid json",)),
        (lambda p: p.write_bytes(b"\xff{}"), ("utf-8",)),
    ],
    ids=["deep-array", "deep-inside-object", "too-large", "huge-int", "not-utf8"],
)
def test_bad_policy_header_is_one_line(
    tmp_path: Path, damage: Callable[[Path], None], words: tuple[str, ...]
) -> None:
    stem = _copy_policy(tmp_path)
    damage(stem.with_suffix(".json"))
    with pytest.raises(PolicyFormatError) as info:
        load_policy(stem)
    one_line(info.value, stem.with_suffix(".json"), "", *words)


def _npz_claiming(shapes: dict[str, tuple[int, ...]], dtype: str = "<f8") -> bytes:
    """An .npz whose members' .npy headers claim ``shapes`` but carry 8 bytes of data."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for name, shape in shapes.items():
            member = io.BytesIO()
            header = {"descr": dtype, "fortran_order": False, "shape": shape}
            np.lib.format.write_array_header_2_0(member, header)
            member.write(b"\0" * 8)
            zf.writestr(f"{name}.npy", member.getvalue())
    return buf.getvalue()


def test_npz_claiming_2_pow_40_floats_is_refused_before_loading(tmp_path: Path) -> None:
    stem = _copy_policy(tmp_path)
    shapes = pol.expected_shapes(json.loads(stem.with_suffix(".json").read_text())["layer_sizes"])
    for name, claim in (("w0", (2**40,)), ("w1", (2**20, 2**20)), ("b0", (2**40, 1))):
        stem.with_suffix(".npz").write_bytes(_npz_claiming({**shapes, name: claim}))
        with pytest.raises(PolicyFormatError) as info:
            load_policy(stem)
        one_line(info.value, stem.with_suffix(".npz"), name, f"{name}: shape", "need")


@pytest.mark.parametrize(
    ("shapes", "dtype", "words"),
    [
        ({"w0": (64, 6)}, "<f8", ("missing",)),
        ({"w0": (64, 6), "zz": (1,)}, "<f8", ("unexpected", "zz")),
        (None, "|O", ("not numeric",)),
        (None, "<c16", ("not numeric",)),
    ],
    ids=["missing-array", "extra-array", "object-dtype", "complex-dtype"],
)
def test_npz_header_checks(
    tmp_path: Path, shapes: dict[str, tuple[int, ...]] | None, dtype: str, words: tuple[str, ...]
) -> None:
    stem = _copy_policy(tmp_path)
    layout = pol.expected_shapes(json.loads(stem.with_suffix(".json").read_text())["layer_sizes"])
    stem.with_suffix(".npz").write_bytes(_npz_claiming(shapes or layout, dtype))
    with pytest.raises(PolicyFormatError) as info:
        load_policy(stem)
    one_line(info.value, stem.with_suffix(".npz"), "", *words)


@pytest.mark.parametrize(
    "sizes", [[6, 10**6, 10**6, 9], [6, *[8] * 40, 9], [6, 5000, 9]], ids=["params", "deep", "wide"]
)
def test_policy_layer_sizes_are_bounded(tmp_path: Path, sizes: list[int]) -> None:
    stem = _copy_policy(tmp_path)
    _edit_header(stem, lambda h: h.update(layer_sizes=sizes))
    with pytest.raises(PolicyFormatError) as info:
        load_policy(stem)
    one_line(info.value, stem.with_suffix(".json"), "layer_sizes", "at most")


def test_shipped_policy_still_loads() -> None:
    assert load_policy(POLICY, loop="position").layer_sizes[0] == 6


# --- the CMA-ES gain file --------------------------------------------------------------------

DEEP_LIST: list[Any] = []
for _ in range(70):
    DEEP_LIST = [DEEP_LIST]


@pytest.mark.parametrize(
    ("edit", "key", "words"),
    [
        (lambda d: d.update(sign_boundary=math.nan), "sign_boundary", ("finite",)),
        (lambda d: d.update(sign_boundary=math.inf), "sign_boundary", ("finite",)),
        (lambda d: d.update(sign_boundary=-0.1), "sign_boundary", ("greater than or equal",)),
        (lambda d: d.pop("sign_boundary"), "sign_boundary", ("required",)),
        (lambda d: d.update(k1=[0.5, math.nan, 0.3]), "k1[1]", ("finite",)),
        (lambda d: d.update(k2=-1.0), "k2", ("greater than 0",)),
        (lambda d: d.update(k4="fast"), "k4", ("number", "list")),
        (lambda d: d.update(history=DEEP_LIST), "", ("nested deeper",)),
    ],
    ids=["nan", "inf", "negative", "missing", "nan-in-list", "negative-k2", "type", "deep"],
)
def test_bad_gain_file(
    tmp_path: Path, edit: Callable[[Data], None], key: str, words: tuple[str, ...]
) -> None:
    data = json.loads(CMAES.read_text())
    edit(data)
    path = tmp_path / "position_cmaes.json"
    path.write_text(json.dumps(data))  # json writes NaN and Infinity, as a careless tool would
    expect(load_tuned_gains, path, key, *words)


def test_bad_gain_file_through_the_simulator(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from flightapp.sim import cli as sim_cli

    data = json.loads(CMAES.read_text())
    data["sign_boundary"] = math.nan
    (tmp_path / "position_cmaes.json").write_text(json.dumps(data))
    scenario = scenario_data()
    scenario["control"]["position_policy"] = str(tmp_path / "position")
    path = write(tmp_path, scenario, "s.yaml")
    assert sim_cli.main(["run", str(path), "--controller", "fntsmc-ftdo-tuned"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert "sign_boundary" in err and "finite" in err, err


# --- physically impossible values ----------------------------------------------------------


@pytest.mark.parametrize(
    ("j", "axis"),
    [
        ([4e-3, 4e-3, 8.5e-3], "J_z"),
        ([9e-3, 4e-3, 4e-3], "J_x"),
        ([1e-3, 5e-3, 1e-3], "J_y"),
        ([1e-9, 1e-9, 1.0], "J_z"),
    ],
)
def test_inertia_triangle_inequality(tmp_path: Path, j: list[float], axis: str) -> None:
    data = _read(VEHICLE)
    data["inertia_kg_m2"] = j
    expect(load_vehicle, write(tmp_path, data), "inertia_kg_m2", axis, "triangle inequality")


def test_inertia_of_a_flat_plate_is_possible(tmp_path: Path) -> None:
    data = _read(VEHICLE)
    data["inertia_kg_m2"] = [4e-3, 4e-3, 8e-3]  # J_z = J_x + J_y: a plate
    assert load_vehicle(write(tmp_path, data)).inertia_kg_m2 == (4e-3, 4e-3, 8e-3)
    assert inertia_problem((1.0, 1.0, 1.0)) is None


@pytest.mark.parametrize(
    ("key", "value", "where", "words"),
    [
        ("torque_max_n_m", [3.0, 0.5, 0.1], "torque_max_n_m[0]", ("rotors", "arm_length_m")),
        ("torque_max_n_m", [0.5, 0.5, 1.0], "torque_max_n_m[2]", ("yaw_moment_per_thrust_m",)),
        ("gravity_m_s2", 1000.0, "gravity_m_s2", ("less than or equal to 30",)),
        ("mass_kg", 1e6, "mass_kg", ("less than or equal to 1000",)),
        ("inertia_kg_m2", [1e300, 1e300, 1e300], "inertia_kg_m2[0]", ("less than",)),
        ("mass_kg", math.nan, "mass_kg", ("finite",)),
        ("drag_rot_n_m_s", -1.0, "drag_rot_n_m_s", ("greater than or equal to 0",)),
        ("arm_length_m", 0.0, "arm_length_m", ("greater than 0",)),
        ("name", "../../etc/x", "name", ("'/'",)),
    ],
    ids=[
        "roll-torque",
        "yaw-torque",
        "gravity",
        "mass",
        "inertia-huge",
        "nan-mass",
        "negative-drag",
        "zero-arm",
        "name-path",
    ],
)
def test_bad_vehicle_values(
    tmp_path: Path, key: str, value: object, where: str, words: tuple[str, ...]
) -> None:
    data = _read(VEHICLE)
    data[key] = value
    expect(load_vehicle, write(tmp_path, data), where, *words)


POLYGON_CASES = [
    pytest.param([[0, 0], [4, 4], [4, 0], [0, 4]], "cross", id="bow-tie"),
    pytest.param([[0, 0], [4, 0], [4, 4], [0, 4], [0, 0]], "repeats vertex 0", id="closed"),
    pytest.param([[0, 0], [4, 0], [4, 4], [4, 0], [0, 4]], "repeats vertex 1", id="repeated"),
    pytest.param([[0, 0], [2, 0], [4, 0]], "no area", id="collinear"),
    pytest.param([[0, 0], [4, 0], [2, 0], [0, 4]], "overlap", id="spike"),
    pytest.param([[0, 0], [4, 0], [4, 4], [4, 6], [4, 2], [0, 4]], "cross or touch", id="seam"),
    pytest.param([[0, 0], [4, 0], [4, 4], [2, 0], [0, 4]], "cross", id="touching"),
    pytest.param([[0, 0], [4, 0]], "at least 3", id="two-vertices"),
    pytest.param([[k, k % 2] for k in range(300)], "at most 256", id="too-many"),
]


@pytest.mark.parametrize(("polygon", "words"), POLYGON_CASES)
def test_fence_polygon_must_be_simple(
    tmp_path: Path, polygon: list[list[float]], words: str
) -> None:
    data = _read(GEOFENCE)
    del data["box"]
    data["polygon_m"] = polygon
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no numpy RuntimeWarning before the line
        err = expect(load_geofence, write(tmp_path, data), "polygon_m", words)
    assert "inside the fence" not in str(err)


def test_a_concave_polygon_is_a_fence(tmp_path: Path) -> None:
    data = _read(GEOFENCE)
    del data["box"]
    data["polygon_m"] = [[-4, -4], [4, -4], [4, 4], [0, 4], [0, 0], [-4, 0]]  # an L
    fence = load_geofence(write(tmp_path, data)).fence
    assert fence.inside(np.array([2.0, 2.0, 1.0])) and not fence.inside(np.array([-2.0, 2.0, 1.0]))
    assert polygon_problem([(-4, -4), (4, -4), (4, 4), (0, 4), (0, 0), (-4, 0)]) is None


@pytest.mark.parametrize(
    ("edit", "key", "words"),
    [
        (lambda d: d.update(floor_m=4.0), "ceiling_m", ("above floor_m",)),
        (lambda d: d.update(floor_m=3.5), "ceiling_m", ("above floor_m",)),
        (lambda d: d.update(margin_m=2.0), "margin_m", ("floor_m and ceiling_m",)),
        (lambda d: d.update(margin_m=4.5, ceiling_m=20.0), "margin_m", ("box.x_m",)),
        (lambda d: d.update(box={"x_m": [4, -4], "y_m": [-4, 4]}), "box.x_m", ("min < max",)),
        (lambda d: d.update(box={"x_m": [-4, 4], "y_m": [1, 1]}), "box.y_m", ("min < max",)),
        (lambda d: d.update(ceiling_m=1e300), "ceiling_m", ("less than or equal",)),
        (lambda d: d["limits"].update(speed_max_m_s=1e9), "limits.speed_max_m_s", ("less",)),
    ],
    ids=[
        "floor-above",
        "floor-equal",
        "margin-vertical",
        "margin-box",
        "box-x",
        "box-y",
        "huge-ceiling",
        "speed",
    ],
)
def test_bad_fence_names_the_key(
    tmp_path: Path, edit: Callable[[Data], None], key: str, words: tuple[str, ...]
) -> None:
    data = _read(GEOFENCE)
    edit(data)
    expect(load_geofence, write(tmp_path, data), key, *words)


SINE = ("formation", "offsets", 0, "x", "sines", 0)


def _set(data: Data, where: tuple[str | int, ...], key: str, value: object) -> None:
    node: Any = data
    for part in where:
        node = node[part]
    node[key] = value


@pytest.mark.parametrize(
    ("key", "value", "words"),
    [
        ("freq_hz", 1e308, (f"less than or equal to {MAX_SIGNAL_HZ:g}",)),
        ("freq_hz", 5.5, ("less than or equal to 5",)),
        ("freq_hz", math.inf, ("finite",)),
        ("amp", 1e12, ("less than or equal to 10000",)),
        ("amp", -1e12, ("greater than or equal to -10000",)),
    ],
)
def test_formation_signals_are_bounded(
    tmp_path: Path, key: str, value: float, words: tuple[str, ...]
) -> None:
    data = _read(GRAPH)
    _set(data, SINE, key, value)
    where = "formation.offsets[0].x.sines[0]." + key
    expect(load_formation, write(tmp_path, data), where, *words)


def test_formation_offset_is_bounded(tmp_path: Path) -> None:
    data = _read(GRAPH)
    data["formation"]["leader"]["z"] = 1e20
    expect(load_formation, write(tmp_path, data), "formation.leader.z", "less than or equal")


@pytest.mark.parametrize(
    ("edit", "key", "words"),
    [
        (lambda d: d.update(dt_s=1e-9), "dt_s", ("samples", "memory")),
        (lambda d: d.update(dt_s=1e-5, duration_s=3600.0), "dt_s", ("samples",)),
        (lambda d: d.update(dt_s=1e-4, duration_s=1000.0), "dt_s", ("samples",)),
        (
            lambda d: d["disturbances"]["force_n"].update(period_min_s=0.01, period_max_s=0.02),
            "disturbances.force_n.period_min_s",
            ("2 * dt_s",),
        ),
        (
            lambda d: d.update(
                faults=[
                    {
                        "kind": "imu_noise",
                        "drone": 1,
                        "start_s": 1.0,
                        "duration_s": 1.0,
                        "magnitude": 1e30,
                    }
                ]
            ),
            "faults[0].magnitude",
            ("less than or equal",),
        ),
        (
            lambda d: d.update(
                faults=[{"kind": "link_outage", "drone": 1, "start_s": 1.0, "duration_s": 1e30}]
            ),
            "faults[0].duration_s",
            ("less than or equal to 3600",),
        ),
        (
            lambda d: d.update(
                faults=[
                    {
                        "kind": "imu_noise",
                        "drone": 1,
                        "start_s": 1.0,
                        "duration_s": 1.0,
                        "magnitude": 101.0,
                    }
                ]
            ),
            "faults[0].magnitude",
            ("less than or equal to 100",),  # the mock's INJECT_FAILURE bound, the same
        ),
        (
            lambda d: d.update(
                faults=[{"kind": "imu_freeze", "drone": 1, "start_s": 1.0, "duration_s": 3601.0}]
            ),
            "faults[0].duration_s",
            ("less than or equal to 3600",),
        ),
        (lambda d: d["control"].update(speed_max_m_s=1e9), "control.speed_max_m_s", ("less",)),
        (
            lambda d: d["control"]["translational"].update(k1=1e300),
            "control.translational.k1",
            ("less than or equal to 1000000",),
        ),
        (
            lambda d: d["control"]["attitude"].update(k2=[1.0, 1e300, 1.0]),
            "control.attitude.k2[1]",
            ("less than or equal",),
        ),
        (lambda d: d.update(name="a\\b"), "name", ("'/'",)),
    ],
    ids=[
        "dt-1e-9",
        "dt-1e-5-hour",
        "dt-1e-4",
        "disturbance-period",
        "fault-magnitude",
        "fault-duration",
        "fault-noise-gain",
        "fault-an-hour",
        "speed",
        "huge-gain",
        "huge-gain-in-list",
        "name",
    ],
)
def test_bad_scenario_values(
    tmp_path: Path, edit: Callable[[Data], None], key: str, words: tuple[str, ...]
) -> None:
    data = scenario_data()
    edit(data)
    expect(load_scenario, write(tmp_path, data), key, *words)


def test_largest_scenario_that_fits_loads(tmp_path: Path) -> None:
    data = scenario_data()
    n = len(_read(GRAPH)["drone_ids"])
    data["duration_s"] = 3600.0
    data["dt_s"] = 3600.0 * n / MAX_SAMPLES * 1.001  # just under the bound
    scenario = load_scenario(write(tmp_path, data))
    assert scenario.spec.duration_s / scenario.spec.dt_s * n <= MAX_SAMPLES


@pytest.mark.parametrize("swarm", ["a/b*c", "Lab", "", "x" * 33, "-x", "a b", "a**"])
def test_rehearsal_swarm_name(tmp_path: Path, swarm: str) -> None:
    data = rehearsal_data()
    data["swarm"] = swarm
    expect(load_rehearsal, write(tmp_path, data), "swarm", "swarm name", "a-z")


@pytest.mark.parametrize(
    ("key", "value", "where", "words"),
    [
        ("seed", -1, "seed", ("greater than or equal to 0",)),
        ("seed", 2**70, "seed", ("less than",)),
        ("duration_s", 1e9, "duration_s", ("less than or equal to 3600",)),
        ("speed_factor", math.inf, "speed_factor", ("finite",)),
        ("mocap", {"noise_mm": 1e30}, "mocap.noise_mm", ("less than",)),
        ("name", ".hidden", "name", ("not starting with '.'",)),
    ],
)
def test_bad_rehearsal_values(
    tmp_path: Path, key: str, value: object, where: str, words: tuple[str, ...]
) -> None:
    data = rehearsal_data()
    data[key] = value
    expect(load_rehearsal, write(tmp_path, data), where, *words)


@pytest.mark.parametrize(
    ("kind", "duration_s", "longest"),
    [("link_outage", 60.5, "60"), ("link_outage", 600.0, "60"), ("mocap_blackout", 3601.0, "3600")],
)
def test_a_rehearsal_fault_is_bounded_as_the_mock_bounds_its_command(
    tmp_path: Path, kind: str, duration_s: float, longest: str
) -> None:
    """A rehearsal's link outage and mocap blackout go to the mock as MAV_CMD_INJECT_FAILURE,
    which refuses a longer one (mock_px4.failure): the file is refused first, not the
    command mid-flight."""
    data = rehearsal_data()
    data["faults"] = [{"kind": kind, "drone": 1, "at_s": 2.0, "duration_s": duration_s}]
    expect(load_rehearsal, write(tmp_path, data), "faults[0].duration_s", f"at most {longest} s")
    data["faults"][0]["duration_s"] = float(longest)  # the bound itself is a fault
    loaded = load_rehearsal(write(tmp_path, data, "ok.yaml"))
    assert loaded.spec.faults[0].duration_s == float(longest)


def test_bad_rehearsal_through_main_is_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The issue's case: ``swarm: a/b*c`` used to start eight processes, then a traceback."""
    from flightapp.rehearse import cli as rehearse_cli

    data = rehearsal_data()
    data["swarm"] = "a/b*c"
    path = write(tmp_path, data, "r.yaml")
    before = sorted(p.name for p in tmp_path.iterdir())
    assert rehearse_cli.main([str(path), "--out", str(tmp_path / "logs"), "-q"]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.count("\n") == 1 and "Traceback" not in captured.err
    assert f"{path}: swarm: swarm name 'a/b*c'" in captured.err
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # no log folder made


@pytest.mark.parametrize(
    ("edit", "needle"),
    [
        (lambda d: d.update(dt_s=1e-9), ": dt_s: duration_s / dt_s"),
        (lambda d: d.update(extra="[" * 490 + "]" * 490), ": nested deeper than 64"),
    ],
    ids=["dt", "deep"],
)
def test_bad_scenario_through_the_simulator_is_exit_2(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    edit: Callable[[Data], None],
    needle: str,
) -> None:
    from flightapp.sim import cli as sim_cli

    data = scenario_data()
    edit(data)
    path = tmp_path / "s.yaml"
    text = yaml.safe_dump(data, sort_keys=False)
    path.write_text(text.replace("'[[[", "[[[").replace("]]]'", "]]]"))  # the nesting as YAML
    assert sim_cli.main(["run", str(path)]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and "Traceback" not in captured.err
    assert captured.err.count("\n") == 1 and needle in captured.err, captured.err


# --- bare names (Deliver 4) ----------------------------------------------------------------

KIND_LOADERS: list[tuple[str, str, Callable[[Path], Any]]] = [
    ("graphs", "p1", load_formation),
    ("scenarios", "p1", load_scenario),
    ("rehearsals", "p1", load_rehearsal),
    ("vehicles", "sim_0p8kg", load_vehicle),
]


@pytest.fixture
def elsewhere(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A current directory outside the repository, with no search path of the user's."""
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    monkeypatch.delenv(paths.ENV_VAR, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    return cwd


@pytest.mark.parametrize(("kind", "stem", "load"), KIND_LOADERS, ids=[k[0] for k in KIND_LOADERS])
@pytest.mark.parametrize("suffix", ["", ".yaml"])
def test_bare_name_resolves_in_deploy(
    elsewhere: Path, kind: str, stem: str, load: Callable[[Path], Any], suffix: str
) -> None:
    got = paths.resolve(stem + suffix, kind)  # type: ignore[arg-type]
    assert got == DEPLOY / kind / f"{stem}.yaml"
    loaded = load(Path(stem + suffix))
    if kind == "vehicles":  # VehicleParams keeps no path: compare with the file itself
        assert loaded == load_vehicle(got)
    else:
        assert Path(loaded.path) == got


def test_bare_geofence_name_resolves(elsewhere: Path) -> None:
    assert load_geofence(Path("geofence")).path == DEPLOY / "geofence.yaml"


def test_current_directory_comes_first(elsewhere: Path) -> None:
    data = _read(DEPLOY / "graphs" / "p1.yaml")
    data["name"] = "mine"
    write(elsewhere, data, "p1.yaml")
    assert load_formation(Path("p1")).name == "mine"
    assert load_formation(Path("p1.yaml")).path == Path("p1.yaml")


@pytest.mark.parametrize(("kind", "stem", "load"), KIND_LOADERS, ids=[k[0] for k in KIND_LOADERS])
def test_search_path_of_an_installed_app(
    elsewhere: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    kind: str,
    stem: str,
    load: Callable[[Path], Any],
) -> None:
    """FLIGHTAPP_PATH, then ~/.config/flightapp/<kind>, /etc/flightapp/<kind>."""
    mine = tmp_path / "site" / kind
    mine.mkdir(parents=True)
    (mine / "only-here.yaml").write_text((DEPLOY / kind / f"{stem}.yaml").read_text())
    with pytest.raises(ConfigError):
        paths.resolve("only-here", kind)  # type: ignore[arg-type]
    monkeypatch.setenv(paths.ENV_VAR, f"{tmp_path / 'nothing'}:{tmp_path / 'site'}")
    assert paths.resolve("only-here", kind) == mine / "only-here.yaml"  # type: ignore[arg-type]
    monkeypatch.delenv(paths.ENV_VAR)
    home = tmp_path / "home" / ".config" / "flightapp" / kind
    home.mkdir(parents=True)
    (mine / "only-here.yaml").rename(home / "only-here.yaml")
    assert paths.resolve("only-here.yaml", kind) == home / "only-here.yaml"  # type: ignore[arg-type]
    if kind == "vehicles":  # a file the loader reads, not only finds
        assert load(Path("only-here")).mass_kg == pytest.approx(0.8)


@pytest.mark.parametrize(("kind", "stem", "load"), KIND_LOADERS, ids=[k[0] for k in KIND_LOADERS])
def test_name_found_nowhere_lists_where_it_looked(
    elsewhere: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    kind: str,
    stem: str,
    load: Callable[[Path], Any],
) -> None:
    monkeypatch.setenv(paths.ENV_VAR, str(tmp_path / "site"))
    with pytest.raises(ConfigError) as info:
        load(Path("nowhere"))
    message = str(info.value)
    assert "\n" not in message and message.startswith("nowhere: file not found: ")
    assert "nowhere or nowhere.yaml" in message
    for place in (
        elsewhere,
        tmp_path / "site" / kind,
        DEPLOY / kind,
        tmp_path / "home" / ".config" / "flightapp" / kind,
        Path("/etc/flightapp") / kind,
    ):
        assert str(place) in message, message


def test_a_path_with_a_folder_is_not_searched(elsewhere: Path) -> None:
    expect(load_formation, Path("graphs/p1.yaml"), "", "file not found")
    with pytest.raises(ConfigError, match=r"file not found \(nor graphs/p1.yaml\)"):
        load_formation(Path("graphs/p1"))


def test_flight_app_finds_a_bare_graph(elsewhere: Path) -> None:
    """The design's usage line, ``flightapp --id 2 --graph p1.yaml``, from anywhere."""
    from flightapp.app import cli as app_cli

    args = app_cli.build_parser().parse_args(["--id", "2", "--graph", "p1.yaml"])
    cfg = app_cli.build_config(args)
    assert cfg.formation.path == DEPLOY / "graphs" / "p1.yaml"
    assert cfg.formation.drone_ids == (1, 2, 3, 4)


def test_mock_vehicle_bare_name_through_main(
    elsewhere: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from mock_px4 import cli as mock_cli

    assert mock_cli.main(["--vehicle", "no_such_vehicle", "--id", "1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert "no_such_vehicle: file not found: looked for" in err and str(DEPLOY / "vehicles") in err


# --- seeded fuzz of the shipped configs ------------------------------------------------------


def _leaves(node: Any, where: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    """Every path into ``node`` (mappings and lists), the node itself included."""
    out = [where]
    if isinstance(node, dict):
        for key, value in node.items():
            out += _leaves(value, (*where, key))
    elif isinstance(node, list):
        for k, value in enumerate(node):
            out += _leaves(value, (*where, k))
    return out


def _parent(data: Any, where: tuple[Any, ...]) -> Any:
    for part in where[:-1]:
        data = data[part]
    return data


BAD_VALUES: list[object] = [
    math.nan,
    math.inf,
    -math.inf,
    1e308,
    -1e308,
    10**30,
    -1,
    -1e-9,
    0,
    0.0,
    1e-300,
    True,
    None,
    "x",
    "x" * 100_000,
    [],
    {},
    [1, 2],
    {"a": 1},
    "1.0",
    2**64,
]


def _mutate(rng: random.Random, data: Data) -> tuple[Data, str]:
    data = copy.deepcopy(data)
    spots = _leaves(data)[1:]
    kind = rng.choice(["drop", "value", "value", "value", "deep", "unknown", "vertex", "swap"])
    where = rng.choice(spots)
    parent = _parent(data, where)
    if kind == "drop":
        if isinstance(parent, dict):
            del parent[where[-1]]
        else:
            parent.pop(where[-1])
    elif kind == "value":
        parent[where[-1]] = rng.choice(BAD_VALUES)
    elif kind == "deep":  # a marker, replaced by the nesting in the YAML text (_dump)
        parent[where[-1]] = f"DEEP{rng.choice([10, 64, 65, 200, 490])}{rng.choice('lm')}"
    elif kind == "unknown":
        target = parent if isinstance(parent, dict) else data
        target[rng.choice(["bogus", "x" * 300, "naMe", "a\nb"])] = 1
    elif kind == "vertex":
        if "box" in data or "polygon_m" in data:  # a geofence: a polygon with a flaw
            data.pop("box", None)
            poly = [[-4.0, -4.0], [4.0, -4.0], [4.0, 4.0], [-4.0, 4.0]]
            k = rng.randrange(len(poly))
            flaw = rng.choice(["repeat", "bow-tie", "collinear", "close"])
            if flaw == "repeat":
                poly.insert(rng.randrange(len(poly) + 1), list(poly[k]))
            elif flaw == "bow-tie":
                poly[0], poly[1] = poly[1], poly[0]
            elif flaw == "collinear":
                poly = [[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]
            else:
                poly.append(list(poly[0]))
            data["polygon_m"] = poly
        else:
            parent[where[-1]] = rng.uniform(-1e6, 1e6)
    else:  # swap two values of the same file
        other = rng.choice(spots)
        if other[: len(where)] != where and where[: len(other)] != other:
            a, b = _parent(data, other), parent
            a[other[-1]], b[where[-1]] = b[where[-1]], a[other[-1]]
    return data, kind


def _dump(data: Data) -> str:
    """YAML of ``data`` with each ``DEEP<n><l|m>`` marker replaced by n nested lists or
    mappings (yaml.safe_dump itself would recurse as deep)."""
    text = yaml.dump(data, Dumper=yaml.CSafeDumper, sort_keys=False, width=1 << 30)
    for depth in (10, 64, 65, 200, 490):
        text = text.replace(f"DEEP{depth}l", _nested_list(depth))
        text = text.replace(f"DEEP{depth}m", _nested_map(depth))
    return text


def _check_formation(f: Any) -> None:
    assert 1 <= len(f.drone_ids) <= schema.MAX_DRONES and len(set(f.drone_ids)) == len(f.drone_ids)
    for signals in (f.leader, f.offsets):
        for arr in (signals.offset, signals.amp, signals.omega_rad_s, signals.phase_rad):
            assert np.all(np.isfinite(arr))
        assert np.all(np.abs(signals.amp) <= schema.MAX_EXTENT_M)
        assert np.all(signals.omega_rad_s <= 2 * math.pi * MAX_SIGNAL_HZ + 1e-9)


def _check_vehicle(v: Any) -> None:
    values = [v.mass_kg, *v.inertia_kg_m2, v.thrust_max_n, *v.torque_max_n_m, v.gravity_m_s2]
    assert all(math.isfinite(x) and x > 0 for x in values)
    assert inertia_problem(v.inertia_kg_m2) is None
    assert v.thrust_max_n > v.mass_kg * v.gravity_m_s2


def _check_fence(s: Any) -> None:
    fence = s.fence
    assert fence.ceiling_m > fence.floor_m + 2 * fence.margin_m
    assert polygon_problem([tuple(p) for p in fence.polygon_xy]) is None
    assert math.isfinite(s.speed_max_m_s) and s.speed_max_m_s > 0


def _check_scenario(s: Any) -> None:
    _check_formation(s.formation)
    _check_vehicle(s.vehicle)
    n = len(s.formation.drone_ids)
    assert s.spec.duration_s / s.spec.dt_s * n <= MAX_SAMPLES
    assert s.spec.duration_s >= 10 * s.spec.dt_s


def _check_rehearsal(r: Any) -> None:
    assert check_swarm(r.spec.swarm) == r.spec.swarm
    _check_formation(r.formation)
    _check_scenario(r.scenario)
    _check_fence(r.safety)


def _scenario_from(path: Path) -> Data:
    """A shipped scenario with its graph and vehicle made absolute (it moves to tmp_path)."""
    data = _read(path)
    for key in ("graph", "vehicle"):
        data[key] = str((path.parent / data[key]).resolve())
    return data


FUZZ_TARGETS: list[tuple[str, Callable[[], Data], Callable[[Path], Any], Callable[[Any], None]]] = [
    *(
        (f"graph {p.stem}", lambda p=p: _read(p), load_formation, _check_formation)
        for p in sorted((DEPLOY / "graphs").glob("*.yaml"))
    ),
    *(
        (f"vehicle {p.stem}", lambda p=p: _read(p), load_vehicle, _check_vehicle)
        for p in sorted((DEPLOY / "vehicles").glob("*.yaml"))
    ),
    *(
        (f"scenario {p.stem}", lambda p=p: _scenario_from(p), load_scenario, _check_scenario)
        for p in sorted((DEPLOY / "scenarios").glob("*.yaml"))
    ),
    ("geofence", lambda: _read(GEOFENCE), load_geofence, _check_fence),
    ("rehearsal", rehearsal_data, load_rehearsal, _check_rehearsal),
]


def _tree_digest(folder: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(folder.rglob("*.yaml")):
        h.update(p.read_bytes())
    return h.hexdigest()


@pytest.mark.parametrize("seed", [0, 1])
def test_fuzzed_configs_load_or_give_one_line(tmp_path: Path, seed: int) -> None:
    """Seeded mutations of every shipped config: each file either loads and the loaded
    object passes the physical checks, or is one ConfigError line naming a key (a file-level
    refusal, like nesting too deep, names its line instead); never another exception."""
    rng = random.Random(seed)
    before = _tree_digest(DEPLOY)
    outcomes: dict[str, int] = {"loaded": 0, "refused": 0}
    bases = [(name, make(), load, check) for name, make, load, check in FUZZ_TARGETS]
    for case in range(300):
        name, base, load, check = bases[case % len(bases)]
        data, kind = _mutate(rng, base)
        for _ in range(rng.choice([0, 0, 1, 2])):  # sometimes several mutations at once
            data, kind = _mutate(rng, data)
        path = tmp_path / f"case{case}.yaml"
        path.write_text(_dump(data), encoding="utf-8")
        label = f"{name} case {case} ({kind})"
        try:
            loaded = load(path)
        except ConfigError as err:
            message = str(err)
            assert "\n" not in message and len(message) < 2000, label
            assert message.startswith(f"{path}: "), (label, message)
            file_level = ("nested deeper", "larger than", "not valid YAML", "not accepted YAML")
            assert err.key or any(w in err.rule for w in file_level), (label, message)
            outcomes["refused"] += 1
        else:
            check(loaded)
            outcomes["loaded"] += 1
    assert outcomes["refused"] > 50 and outcomes["loaded"] > 5, outcomes  # both sides exercised
    assert _tree_digest(DEPLOY) == before  # the shipped files were only read


def test_a_fence_with_both_shapes_or_none_names_the_key(tmp_path: Path) -> None:
    """Found by the fuzz above: the rule had no key, so the line named no key at all."""
    from flightapp.config import load_geofence

    data = _read(GEOFENCE)
    assert "box" in data and "polygon_m" not in data
    both = {**data, "polygon_m": [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]}
    expect(load_geofence, write(tmp_path, both, "both.yaml"), "polygon_m", "exactly one")
    neither = {k: v for k, v in data.items() if k != "box"}
    expect(load_geofence, write(tmp_path, neither, "neither.yaml"), "box", "exactly one")
