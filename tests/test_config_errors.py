"""Bad config files give one :class:`ConfigError` naming the file, the key and the rule.

Each case copies a shipped file from ``deploy/``, breaks one thing with yaml and checks
``.key``, that ``.rule`` names the problem, and that ``str(err)`` is one line starting
with the file's path.
"""

from __future__ import annotations

import copy
import dataclasses
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml

from flightapp.config import ConfigError, load_formation, load_scenario, load_vehicle

ROOT = Path(__file__).resolve().parents[1]
DEPLOY = ROOT / "deploy"
GRAPH = DEPLOY / "graphs" / "s1.yaml"
VEHICLE = DEPLOY / "vehicles" / "sim_0p8kg.yaml"
SCENARIO = DEPLOY / "scenarios" / "s1.yaml"

Data = dict[str, Any]
Loader = Callable[[Path], object]


def _read(path: Path) -> Data:
    data = yaml.safe_load(path.read_text(encoding="utf-8"))
    assert isinstance(data, dict)
    return data


_GRAPH, _VEHICLE, _SCENARIO = _read(GRAPH), _read(VEHICLE), _read(SCENARIO)


def graph_data() -> Data:
    return copy.deepcopy(_GRAPH)


def vehicle_data() -> Data:
    return copy.deepcopy(_VEHICLE)


def scenario_data() -> Data:
    """s1 with absolute ``graph``/``vehicle`` (they resolve relative to the scenario file)."""
    data = copy.deepcopy(_SCENARIO)
    data["graph"] = str(GRAPH)
    data["vehicle"] = str(VEHICLE)
    return data


def write(tmp_path: Path, data: object, name: str = "bad.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


def expect_error(load: Loader, path: Path, key: str, *words: str) -> ConfigError:
    """``load(path)`` raises ConfigError with ``key`` and a rule containing every word."""
    with pytest.raises(ConfigError) as info:
        load(path)
    err = info.value
    assert err.key == key, str(err)
    for word in words:
        assert word.lower() in err.rule.lower(), str(err)
    message = str(err)
    assert "\n" not in message and "\r" not in message
    assert err.path == str(path)
    assert message.startswith(f"{path}: ")
    assert message == (f"{path}: {key}: {err.rule}" if key else f"{path}: {err.rule}")
    return err


def test_unmutated_copies_load(tmp_path: Path) -> None:
    """The copies the cases start from are good, so each failure is the one mutation's."""
    assert load_formation(write(tmp_path, graph_data(), "g.yaml")).graph.size == 6
    assert load_vehicle(write(tmp_path, vehicle_data(), "v.yaml")).mass_kg == pytest.approx(0.8)
    assert load_scenario(write(tmp_path, scenario_data(), "s.yaml")).formation.graph.size == 6


# --- graph / formation file -------------------------------------------------------------


def _self_loop(d: Data) -> None:
    d["adjacency"][1][1] = 1


def _asymmetric(d: Data) -> None:
    d["adjacency"][1][2] = 1  # a_23 = 1 but a_32 = 0


def _unreachable(d: Data) -> None:
    d["adjacency"][0][5] = d["adjacency"][5][0] = 0  # drone 6 loses its only edge


def _no_leader(d: Data) -> None:
    d["leader_links"] = [0] * 6


def _adjacency_rows(d: Data) -> None:
    d["adjacency"] = d["adjacency"][:5]


def _adjacency_row_short(d: Data) -> None:
    d["adjacency"][2] = d["adjacency"][2][:5]


def _leader_links_size(d: Data) -> None:
    d["leader_links"] = [1, 0, 0]


def _offsets_count(d: Data) -> None:
    d["formation"]["offsets"] = d["formation"]["offsets"][:5]


def _duplicate_ids(d: Data) -> None:
    d["drone_ids"] = [1, 2, 3, 3, 5, 6]


def _adjacency_not_0_1(d: Data) -> None:
    d["adjacency"][0][1] = d["adjacency"][1][0] = 2


def _leader_not_0_1(d: Data) -> None:
    d["leader_links"][0] = 2


def _unknown_top(d: Data) -> None:
    d["colour"] = "red"


def _unknown_nested(d: Data) -> None:
    d["formation"]["leader"]["x"]["sines"][0]["amplitude"] = 1.0


def _negative_freq(d: Data) -> None:
    d["formation"]["leader"]["x"]["sines"][0]["freq_hz"] = -0.1


def _axis_not_number(d: Data) -> None:
    d["formation"]["leader"]["z"] = "high"


GRAPH_CASES = [
    pytest.param(_self_loop, "adjacency", ("self-loop", "drone 2"), id="self-loop"),
    pytest.param(_asymmetric, "adjacency", ("symmetric", "a_23"), id="asymmetric"),
    pytest.param(_unreachable, "adjacency", ("no path from the leader", "6"), id="unreachable"),
    pytest.param(_no_leader, "leader_links", ("no path from the leader",), id="no-leader-link"),
    pytest.param(_adjacency_rows, "adjacency", ("size mismatch", "6x6"), id="adjacency-rows"),
    pytest.param(_adjacency_row_short, "adjacency", ("size mismatch", "6x6"), id="adjacency-row"),
    pytest.param(
        _leader_links_size, "leader_links", ("size mismatch", "6"), id="leader-links-size"
    ),
    pytest.param(_offsets_count, "formation.offsets", ("size mismatch", "6"), id="offsets-count"),
    pytest.param(_duplicate_ids, "drone_ids", ("unique",), id="duplicate-ids"),
    pytest.param(_adjacency_not_0_1, "adjacency[0][1]", ("0 or 1",), id="adjacency-entry"),
    pytest.param(_leader_not_0_1, "leader_links[0]", ("0 or 1",), id="leader-entry"),
    pytest.param(_unknown_top, "colour", ("unknown key",), id="unknown-top"),
    pytest.param(
        _unknown_nested,
        "formation.leader.x.sines[0].amplitude",
        ("unknown key",),
        id="unknown-sine",
    ),
    pytest.param(
        _negative_freq,
        "formation.leader.x.sines[0].freq_hz",
        ("greater than or equal to 0",),
        id="negative-freq",
    ),
    pytest.param(_axis_not_number, "formation.leader.z", ("number", "mapping"), id="axis-type"),
]


@pytest.mark.parametrize(("mutate", "key", "words"), GRAPH_CASES)
def test_bad_graph(
    tmp_path: Path, mutate: Callable[[Data], None], key: str, words: tuple[str, ...]
) -> None:
    data = graph_data()
    mutate(data)
    expect_error(load_formation, write(tmp_path, data), key, *words)


# --- vehicle file --------------------------------------------------------------------------


def _negative_mass(d: Data) -> None:
    d["mass_kg"] = -0.8


def _thrust_below_hover(d: Data) -> None:
    d["thrust_max_n"] = 0.5 * d["mass_kg"] * d["gravity_m_s2"]


def _inertia_short(d: Data) -> None:
    d["inertia_kg_m2"] = [4e-3, 4e-3]


def _vehicle_unknown(d: Data) -> None:
    d["arms"] = 4


def _missing_mass(d: Data) -> None:
    del d["mass_kg"]


def _no_arm(d: Data) -> None:
    d["arm_length_m"] = 0.0


def _curve_above_one(d: Data) -> None:
    d["thrust_curve"] = 1.5


VEHICLE_CASES = [
    pytest.param(_negative_mass, "mass_kg", ("greater than 0",), id="negative-mass"),
    pytest.param(_thrust_below_hover, "thrust_max_n", ("hover",), id="thrust-below-hover"),
    pytest.param(_inertia_short, "inertia_kg_m2", ("3 entries",), id="inertia-length"),
    pytest.param(_vehicle_unknown, "arms", ("unknown key",), id="unknown-key"),
    pytest.param(_missing_mass, "mass_kg", ("required",), id="missing-key"),
    pytest.param(_no_arm, "arm_length_m", ("greater than 0",), id="zero-arm"),
    pytest.param(_curve_above_one, "thrust_curve", ("less than or equal to 1",), id="curve"),
]


@pytest.mark.parametrize(("mutate", "key", "words"), VEHICLE_CASES)
def test_bad_vehicle(
    tmp_path: Path, mutate: Callable[[Data], None], key: str, words: tuple[str, ...]
) -> None:
    data = vehicle_data()
    mutate(data)
    expect_error(load_vehicle, write(tmp_path, data), key, *words)


# --- scenario file -------------------------------------------------------------------------


def _trans(d: Data) -> Data:
    control: Data = d["control"]
    return control["translational"]  # type: ignore[no-any-return]


def _unknown_scenario_top(d: Data) -> None:
    d["bogus"] = 1


def _unknown_gain(d: Data) -> None:
    _trans(d)["k5"] = 1.0


def _nan_gain(d: Data) -> None:
    _trans(d)["k1"] = float("nan")  # yaml writes .nan


def _inf_gain(d: Data) -> None:
    _trans(d)["k1"] = float("inf")


def _nan_in_gain_list(d: Data) -> None:
    _trans(d)["k1"] = [0.3, float("nan"), 0.3]


def _negative_gain(d: Data) -> None:
    _trans(d)["k2"] = -1.0


def _negative_gain_in_list(d: Data) -> None:
    _trans(d)["k2"] = [1.0, -1.0, 1.0]


def _gain_list_short(d: Data) -> None:
    _trans(d)["k3"] = [2.0, 2.0]


def _gain_not_number(d: Data) -> None:
    _trans(d)["k4"] = "fast"


def _zero_dt(d: Data) -> None:
    d["dt_s"] = 0.0


def _missing_dt(d: Data) -> None:
    del d["dt_s"]


def _duration_too_short(d: Data) -> None:
    d["duration_s"] = 5 * d["dt_s"]


def _mass_change_unknown_drone(d: Data) -> None:
    d["mass_changes"][0]["drones"] = [1, 9]


def _mass_change_non_positive(d: Data) -> None:
    d["mass_changes"][1]["delta_kg"] = -0.8  # 0.8 kg frame → 0 kg


def _mass_changes_overlap(d: Data) -> None:
    """Each change alone leaves mass > 0; drone 2 is in both while they overlap."""
    d["mass_changes"] = [
        {"drones": [1, 2], "start_s": 0.0, "end_s": 10.0, "delta_kg": -0.5},
        {"drones": [2, 3], "start_s": 5.0, "end_s": 15.0, "delta_kg": -0.5},
    ]


def _mass_change_order(d: Data) -> None:
    d["mass_changes"][1]["end_s"] = d["mass_changes"][1]["start_s"]


def _period_order(d: Data) -> None:
    d["disturbances"]["force_n"]["period_min_s"] = 5.0  # period_max_s is 4.0


def _tilt_range(d: Data) -> None:
    d["control"]["tilt_max_deg"] = 90.0


def _control_not_mapping(d: Data) -> None:
    d["control"] = [1, 2]


def _neighbour_u(d: Data) -> None:
    d["neighbour_u"] = "instant"


def _graph_missing(d: Data) -> None:
    d["graph"] = "no_such_graph.yaml"


def _vehicle_missing(d: Data) -> None:
    d["vehicle"] = "no_such_vehicle.yaml"


SCENARIO_CASES = [
    pytest.param(_unknown_scenario_top, "bogus", ("unknown key",), id="unknown-top"),
    pytest.param(_unknown_gain, "control.translational.k5", ("unknown key",), id="unknown-nested"),
    pytest.param(_nan_gain, "control.translational.k1", ("finite", "nan"), id="nan-gain"),
    pytest.param(_inf_gain, "control.translational.k1", ("finite",), id="inf-gain"),
    pytest.param(_nan_in_gain_list, "control.translational.k1[1]", ("finite",), id="nan-in-list"),
    pytest.param(
        _negative_gain, "control.translational.k2", ("greater than 0",), id="negative-gain"
    ),
    pytest.param(
        _negative_gain_in_list,
        "control.translational.k2[1]",
        ("greater than 0",),
        id="negative-in-list",
    ),
    pytest.param(_gain_list_short, "control.translational.k3", ("3 entries",), id="gain-length"),
    pytest.param(_gain_not_number, "control.translational.k4", ("number", "list"), id="gain-type"),
    pytest.param(_zero_dt, "dt_s", ("greater than 0",), id="zero-dt"),
    pytest.param(_missing_dt, "dt_s", ("required",), id="missing-dt"),
    pytest.param(_duration_too_short, "duration_s", ("10 * dt_s",), id="duration-short"),
    pytest.param(
        _mass_change_unknown_drone,
        "mass_changes[0].drones",
        ("drone 9", "not in the graph"),
        id="mass-change-drone",
    ),
    pytest.param(
        _mass_change_non_positive, "mass_changes[1].delta_kg", ("> 0",), id="mass-non-positive"
    ),
    pytest.param(
        _mass_changes_overlap,
        "mass_changes[1].delta_kg",
        ("> 0", "drone 2"),
        id="mass-changes-overlap",
    ),
    pytest.param(_mass_change_order, "mass_changes[1].end_s", ("start_s",), id="mass-change-order"),
    pytest.param(
        _period_order,
        "disturbances.force_n.period_min_s",
        ("period_max_s",),
        id="period-min-above-max",
    ),
    pytest.param(_tilt_range, "control.tilt_max_deg", ("less than 90",), id="tilt-range"),
    pytest.param(_control_not_mapping, "control", ("mapping",), id="control-type"),
    pytest.param(_neighbour_u, "neighbour_u", ("delayed",), id="neighbour-u"),
    pytest.param(
        _graph_missing, "graph", ("no such file", "no_such_graph.yaml"), id="graph-missing"
    ),
    pytest.param(
        _vehicle_missing, "vehicle", ("no such file", "no_such_vehicle.yaml"), id="vehicle-missing"
    ),
]


@pytest.mark.parametrize(("mutate", "key", "words"), SCENARIO_CASES)
def test_bad_scenario(
    tmp_path: Path, mutate: Callable[[Data], None], key: str, words: tuple[str, ...]
) -> None:
    data = scenario_data()
    mutate(data)
    expect_error(load_scenario, write(tmp_path, data), key, *words)


def test_overlapping_mass_changes_that_stay_positive_load(tmp_path: Path) -> None:
    data = scenario_data()
    data["mass_changes"] = [
        {"drones": [1, 2], "start_s": 0.0, "end_s": 10.0, "delta_kg": -0.3},
        {"drones": [2, 3], "start_s": 5.0, "end_s": 15.0, "delta_kg": -0.3},
    ]
    assert len(load_scenario(write(tmp_path, data)).spec.mass_changes) == 2


def test_nan_is_written_as_yaml_nan(tmp_path: Path) -> None:
    """The NaN case really is the YAML ``.nan`` a user would type."""
    path = tmp_path / "nan.yaml"
    text = SCENARIO.read_text(encoding="utf-8")
    text = text.replace("../graphs/s1.yaml", str(GRAPH)).replace(
        "../vehicles/", f"{VEHICLE.parent}/"
    )
    text = text.replace("translational: {k1: 0.3,", "translational: {k1: .nan,")
    assert ".nan" in text
    path.write_text(text, encoding="utf-8")
    expect_error(load_scenario, path, "control.translational.k1", "finite")


def test_error_in_referenced_graph_names_the_graph_file(tmp_path: Path) -> None:
    graph = graph_data()
    _self_loop(graph)
    graph_path = write(tmp_path, graph, "graph.yaml")
    scenario = scenario_data()
    scenario["graph"] = "graph.yaml"  # relative to the scenario file
    with pytest.raises(ConfigError) as info:
        load_scenario(write(tmp_path, scenario, "scenario.yaml"))
    assert info.value.path == str(graph_path.resolve())
    assert info.value.key == "adjacency"
    assert "self-loop" in info.value.rule


def test_error_in_referenced_vehicle_names_the_vehicle_file(tmp_path: Path) -> None:
    vehicle = vehicle_data()
    _negative_mass(vehicle)
    vehicle_path = write(tmp_path, vehicle, "vehicle.yaml")
    scenario = scenario_data()
    scenario["vehicle"] = "vehicle.yaml"
    with pytest.raises(ConfigError) as info:
        load_scenario(write(tmp_path, scenario, "scenario.yaml"))
    assert info.value.path == str(vehicle_path.resolve())
    assert info.value.key == "mass_kg"


# --- file-level errors, every loader ------------------------------------------------------

LOADERS = [
    pytest.param(load_scenario, id="scenario"),
    pytest.param(load_formation, id="formation"),
    pytest.param(load_vehicle, id="vehicle"),
]


@pytest.mark.parametrize("load", LOADERS)
def test_missing_file(tmp_path: Path, load: Loader) -> None:
    expect_error(load, tmp_path / "absent.yaml", "", "file not found")


@pytest.mark.parametrize("load", LOADERS)
def test_invalid_yaml(tmp_path: Path, load: Loader) -> None:
    path = tmp_path / "broken.yaml"
    path.write_text("name: s1\nadjacency: [[0, 1], [1, 0\nleader_links: [1, 0]\n", encoding="utf-8")
    expect_error(load, path, "", "not valid yaml", "line")


@pytest.mark.parametrize("load", LOADERS)
@pytest.mark.parametrize(
    "text", ["- 1\n- 2\n", "just a string\n", "", "42\n"], ids=["list", "str", "empty", "int"]
)
def test_top_level_not_mapping(tmp_path: Path, load: Loader, text: str) -> None:
    path = tmp_path / "top.yaml"
    path.write_text(text, encoding="utf-8")
    expect_error(load, path, "", "top level", "mapping")


@pytest.mark.parametrize("load", LOADERS)
def test_not_utf8(tmp_path: Path, load: Loader) -> None:
    path = tmp_path / "latin1.yaml"
    path.write_bytes("name: caf\u00e9\n".encode("latin-1"))
    expect_error(load, path, "", "utf-8")


def test_folder_instead_of_file(tmp_path: Path) -> None:
    expect_error(load_vehicle, tmp_path, "", "cannot read")


def test_key_with_line_break_stays_one_line(tmp_path: Path) -> None:
    data = vehicle_data()
    data["bad\nkey"] = 1
    err = expect_error(load_vehicle, write(tmp_path, data), "bad\\nkey", "unknown key")
    assert "\\n" in str(err)


# --- shipped files -------------------------------------------------------------------------


@pytest.mark.parametrize(
    "path", sorted((DEPLOY / "scenarios").glob("*.yaml")), ids=lambda p: p.stem
)
def test_shipped_scenarios_load(path: Path) -> None:
    scenario = load_scenario(path)
    assert scenario.formation.graph.size == len(scenario.formation.drone_ids) >= 1
    assert scenario.vehicle.mass_kg > 0


@pytest.mark.parametrize("path", sorted((DEPLOY / "graphs").glob("*.yaml")), ids=lambda p: p.stem)
def test_shipped_graphs_load(path: Path) -> None:
    assert load_formation(path).graph.size >= 1


@pytest.mark.parametrize("path", sorted((DEPLOY / "vehicles").glob("*.yaml")), ids=lambda p: p.stem)
def test_shipped_vehicles_load(path: Path) -> None:
    assert load_vehicle(path).mass_kg > 0


def test_deploy_has_files() -> None:
    """The glob-parametrized tests above are not silently empty."""
    for kind in ("scenarios", "graphs", "vehicles"):
        assert list((DEPLOY / kind).glob("*.yaml")), kind


# --- deploy/README.md --------------------------------------------------------------------

README = DEPLOY / "README.md"
_EXAMPLE = re.compile(r"```yaml\n# deploy/(graphs|vehicles|scenarios)/(\w+\.yaml)\n(.*?)```", re.S)


def test_readme_examples_load(tmp_path: Path) -> None:
    """Every ``# deploy/<kind>/<file>`` YAML example of deploy/README.md is a valid file."""
    examples = _EXAMPLE.findall(README.read_text(encoding="utf-8"))
    kinds = {kind for kind, _, _ in examples}
    assert kinds == {"graphs", "vehicles", "scenarios"}, kinds
    for kind, name, body in examples:
        (tmp_path / kind).mkdir(exist_ok=True)
        (tmp_path / kind / name).write_text(body, encoding="utf-8")
    load = {"graphs": load_formation, "vehicles": load_vehicle, "scenarios": load_scenario}
    for kind, name, _ in examples:
        load[kind](tmp_path / kind / name)


def test_readme_keeps_gains_section() -> None:
    text = README.read_text(encoding="utf-8")
    assert "## How the gains were chosen" in text


def _objects(value: object) -> list[object]:
    """``value`` and everything inside it: dataclass fields, list and tuple items."""
    out = [value]
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        for f in dataclasses.fields(value):
            out += _objects(getattr(value, f.name))
    elif isinstance(value, list | tuple):
        for item in value:
            out += _objects(item)
    return out


@pytest.mark.parametrize("name", ["p1", "p2", "s1", "s2"])
def test_a_loaded_scenario_is_plain_frozen_dataclasses(name: str) -> None:
    """What the loader hands on is the schema's own dataclasses, with no pydantic object
    anywhere in it; a schema built in code is checked as a file would be."""
    from pydantic import BaseModel

    from flightapp.config import schema

    spec = load_scenario(DEPLOY / "scenarios" / f"{name}.yaml").spec
    inside = _objects(spec)
    assert type(spec) is schema.ScenarioFile and len(inside) > 20
    assert not [o for o in inside if isinstance(o, BaseModel)]
    assert all(type(o).__module__ != "pydantic" for o in inside)
    with pytest.raises(dataclasses.FrozenInstanceError):
        spec.control.translational.sign_boundary = 1.0  # type: ignore[misc]
    with pytest.raises(ValueError, match="end_s must be > start_s"):
        schema.MassChange(drones=[1], start_s=2.0, end_s=1.0, delta_kg=0.1)
