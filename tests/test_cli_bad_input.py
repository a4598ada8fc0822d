"""Bad command-line values, every program: one line ``<prog>: error: argument --option: why``
on stderr, exit status 2, nothing on stdout, no traceback, nothing started and nothing
written (issue 13, classes 5, 6 and 8). Every program's ``main(argv)`` runs in this process
with what it would start replaced by a tripwire (:class:`Started`), so an accepted bad value
fails the test instead of flying, training or hanging. Last, strict JSON out: every JSON a
program prints parses with a parser that refuses ``NaN``.
"""

from __future__ import annotations

import argparse
import json
import math
import random
import re
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from flightapp.config import args as args_
from tests.support import run_main

ROOT = Path(__file__).resolve().parents[1]
GRAPH = str(ROOT / "deploy" / "graphs" / "p1.yaml")
S1 = ROOT / "deploy" / "scenarios" / "s1.yaml"
REHEARSAL = str(ROOT / "deploy" / "rehearsals" / "p1.yaml")


class Started(BaseException):  # a tripwire nothing may catch, not an error
    """A program got past its checks and started what it runs."""


def _tripwire(*_: object, **__: object) -> Any:
    raise Started


Main = Callable[[Sequence[str]], int]


def _programs(monkeypatch: pytest.MonkeyPatch) -> dict[str, tuple[str, Main, list[str]]]:
    """name → (prog as it prints itself, main, a good command line without the option under
    test), with everything the programs start replaced by the tripwire."""
    from flightapp import peer
    from flightapp.app import cli as app_cli
    from flightapp.app import command
    from flightapp.rehearse import cli as rehearse_cli
    from flightapp.report import cli as report_cli
    from flightapp.report import results
    from flightapp.sim import cli as sim_cli
    from flightapp.train import cli as train_cli
    from flightapp.train import cmaes, ppo
    from mock_px4 import cli as mock_cli

    for module, name in [
        (app_cli, "_run"),
        (command, "open_session"),
        (sim_cli, "simulate"),
        (sim_cli, "run_many"),
        (report_cli, "load_logdir"),
        (results, "build"),
        (ppo, "train"),
        (cmaes, "search"),
        (peer, "run"),
        (rehearse_cli, "fly"),
        (mock_cli, "serve"),
        (mock_cli, "open_zenoh"),
    ]:
        monkeypatch.setattr(module, name, _tripwire)
    return {
        "flightapp": ("flightapp", app_cli.main, ["--id", "2", "--graph", GRAPH]),
        "command": ("flightapp-command", command.main, ["start"]),
        "sim-run": ("flightapp-sim", sim_cli.main, ["run", str(S1)]),
        "sim-compare": ("flightapp-sim", sim_cli.main, ["compare", str(S1)]),
        "report": ("flightapp-report", report_cli.main, [str(ROOT)]),
        "results": ("python -m flightapp.report.results", results.main, []),
        "train": ("flightapp-train", train_cli.main, ["--loop", "position"]),
        "cmaes": ("python -m flightapp.train.cmaes", cmaes.main, []),
        "peer": (
            "python -m flightapp.peer",
            peer.main,
            ["--id", "1", "--members", "1,2", "--listen-port", "7777"],
        ),
        "rehearse": ("flightapp-rehearse", rehearse_cli.main, [REHEARSAL]),
        "mock-px4": ("mock-px4", mock_cli.main, ["--id", "2"]),
    }


def _snapshot(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def assert_one_line(
    main: Main, prog: str, argv: Sequence[str], option: str, sandbox: Path | None = None
) -> str:
    """``main(argv)`` refuses: exit 2, one line naming ``option``, nothing else, nothing
    written under ``sandbox``."""
    before = _snapshot(sandbox) if sandbox is not None else None
    proc = run_main(main, *argv)
    where = f"{prog} {' '.join(map(repr, argv))}"
    assert "Traceback" not in proc.stderr, (where, proc.stderr)
    assert proc.returncode == 2, (where, proc.returncode, proc.stderr)
    assert proc.stdout == "", (where, proc.stdout)
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, (where, proc.stderr)
    line = lines[0]
    head = f"{prog}: error: argument {option}"
    assert line.startswith(head) and re.match(r"[:/ ]", line[len(head) :]), (where, line)
    assert line[len(head) :].strip(" :"), (where, line)  # it says why
    if sandbox is not None:
        assert _snapshot(sandbox) == before, (where, "wrote files")
    return line


@pytest.fixture
def programs(monkeypatch: pytest.MonkeyPatch) -> dict[str, tuple[str, Main, list[str]]]:
    return _programs(monkeypatch)


@pytest.fixture
def blocker(tmp_path: Path) -> Path:
    """A plain file: no folder can be made under it, whoever runs the tests (root too)."""
    path = tmp_path / "a_file"
    path.write_text("", encoding="utf-8")
    return path


# --- the cases of the issue, each with several of its own ----------------------------------


def check(programs: dict[str, Any], name: str, option: str, *extra: str, value: str,
          sandbox: Path | None = None) -> str:  # fmt: skip
    prog, main, base = programs[name]
    return assert_one_line(main, prog, [*base, *extra, option, value], option, sandbox)


@pytest.mark.parametrize("seeds", ["0-1000000000000", "0-99999999999", "0-10000", "0-5,0-9999"])
def test_compare_refuses_a_seed_list_too_long_before_it_runs(
    programs: dict[str, Any], seeds: str
) -> None:
    line = check(programs, "sim-compare", "--seeds", value=seeds)
    assert f"at most {args_.MAX_LIST_COUNT}" in line


def test_a_seed_list_is_counted_before_it_is_expanded() -> None:
    huge = f"0-{10**18}"  # expanded, it would not fit in any memory
    with pytest.raises(argparse.ArgumentTypeError, match=f"names {10**18 + 1} seeds"):
        args_.seed_list(huge)
    with pytest.raises(argparse.ArgumentTypeError, match=f"seeds must be 0..{args_.MAX_SEED}"):
        args_.seed_list(f"0-{2**64}")
    assert args_.seed_list("0-2,7") == [0, 1, 2, 7]
    assert len(args_.seed_list(f"0-{args_.MAX_LIST_COUNT - 1}")) == args_.MAX_LIST_COUNT


@pytest.mark.parametrize("where", ["under-a-file", "the-file", "proc", "in-proc", "empty"])
def test_flightapp_refuses_a_log_dir_it_cannot_write(
    programs: dict[str, Any], blocker: Path, tmp_path: Path, where: str
) -> None:
    value = {
        "under-a-file": str(blocker / "logs"),
        "the-file": str(blocker),
        "proc": "/proc/version/logs",
        # /proc's mode bits say writable, which root (CI) passes: only trying tells
        "in-proc": "/proc/flightapp-logs",
        "empty": "",
    }[where]
    line = check(programs, "flightapp", "--log-dir", value=value, sandbox=tmp_path)
    assert "cannot write folder" in line or "empty path" in line


@pytest.mark.parametrize(
    "error", [PermissionError(13, "Permission denied"), OSError(28, "No space left on device")]
)
def test_a_log_that_cannot_be_opened_after_the_check_is_one_line(
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    tmp_path: Path,
    error: OSError,
) -> None:
    """The parse-time check cannot see everything (root passes ``os.access`` on /proc; a
    disk fills up): the flight log's own open failing is the same one line, exit 2,
    before the app connects to anything."""
    from flightapp.app import cli, flight

    def refuse(*_: object, **__: object) -> None:
        raise error

    monkeypatch.setattr(flight, "FlightLog", refuse)
    monkeypatch.setattr(flight.Px4, "connect", _tripwire)
    code = cli.main(["--id", "2", "--graph", "p1", "--log-dir", str(tmp_path / "logs")])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert err.startswith("flightapp: error: argument --log-dir: cannot write the flight log ")
    assert error.strerror in err


@pytest.mark.parametrize("hz", ["0", "-500", "nan", "inf", "1e9", "250.5", "", "x"])
def test_mock_px4_refuses_a_physics_rate_it_cannot_run(programs: dict[str, Any], hz: str) -> None:
    check(programs, "mock-px4", "--physics-hz", value=hz)


@pytest.mark.parametrize(("physics", "attitude"), [("500", "300"), ("250", "500"), ("1000", "0")])
def test_mock_px4_refuses_an_attitude_rate_that_does_not_divide_the_physics(
    programs: dict[str, Any], physics: str, attitude: str
) -> None:
    check(programs, "mock-px4", "--attitude-hz", "--physics-hz", physics, value=attitude)


@pytest.mark.parametrize("drone", ["-1", "251", "1.5", "x", "99999999999999999999", ""])
@pytest.mark.parametrize("command", ["hold", "land", "start"])
def test_command_refuses_a_drone_that_cannot_be(
    programs: dict[str, Any], command: str, drone: str
) -> None:
    prog, main, _ = programs["command"]
    assert_one_line(main, prog, [command, "--drone", drone], "--drone")


@pytest.mark.parametrize("in_s", ["nan", "inf", "-inf", "-1", "1e308", "3601", "soon", ""])
def test_command_refuses_a_start_time_that_is_not_one(programs: dict[str, Any], in_s: str) -> None:
    prog, main, _ = programs["command"]
    assert_one_line(main, prog, ["start", f"--in={in_s}"], "--in")  # -inf: a value, glued


@pytest.mark.parametrize("hz", ["0", "-1", "nan", "inf", "1e-400", "1e308"])
def test_peer_refuses_a_rate_that_would_hang_it(programs: dict[str, Any], hz: str) -> None:
    prog, main, base = programs["peer"]
    assert_one_line(main, prog, [*base, f"--hz={hz}"], "--hz")


@pytest.mark.parametrize(
    ("name", "option"),
    [
        ("flightapp", "--duration"),
        ("mock-px4", "--duration"),
        ("peer", "--duration"),
        ("cmaes", "--episode-s"),
        ("flightapp", "--start-timeout"),
        ("flightapp", "--barrier-timeout"),
        ("flightapp", "--connect-timeout"),
        ("peer", "--stale-after"),
    ],
)
@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "-1", "1e308"])
def test_durations_are_finite_positive_and_bounded(
    programs: dict[str, Any], name: str, option: str, value: str
) -> None:
    prog, main, base = programs[name]
    assert_one_line(main, prog, [*base, f"{option}={value}"], option)


def test_peer_members_must_hold_its_id_and_its_listens(programs: dict[str, Any]) -> None:
    prog, main, _ = programs["peer"]
    base = ["--listen-port", "7777"]
    assert_one_line(main, prog, [*base, "--id", "3", "--members", "1,2"], "--members")
    assert_one_line(main, prog, [*base, "--id", "1", "--members", "1,2", "--listens", "5"],
                    "--listens")  # fmt: skip
    assert_one_line(main, prog, [*base, "--id", "1", "--members", "1,1"], "--members")


@pytest.mark.parametrize(
    ("argv", "option"),
    [
        (["--hidden-sizes", "64", "100000"], "--hidden-sizes"),
        (["--envs", "4096", "--rollout-steps", "100000"], "--rollout-steps"),
        (["--gamma", "2"], "--gamma"),
        (["--actor-lr", "inf"], "--actor-lr"),
        (["--entropy-coef", "nan"], "--entropy-coef"),
        (["--total-episodes", "1", "--stages", "4"], "--total-episodes"),
        (["--seed", "-1"], "--seed"),
    ],
)
def test_train_names_the_option_of_a_broken_rule(
    programs: dict[str, Any], argv: list[str], option: str
) -> None:
    prog, main, base = programs["train"]
    assert_one_line(main, prog, [*base, *argv], option)


@pytest.mark.parametrize(
    ("argv", "option"),
    [
        (["--ids", "1-99999999999"], "--ids"),
        (["--ids", "1-3", "--local-port", "14581,14582"], "--local-port"),
        (["--ids", "1-3", "--seed", "1,2"], "--seed"),
        (["--id", "2", "--start", "1e308,0,0"], "--start"),
        (["--id", "2", "--start", "nan,0,1"], "--start"),
        (["--id", "2", "--mocap-dropout", "1"], "--mocap-dropout"),
        (["--id", "2", "--mocap-latency-ms", "1", "--mocap-jitter-ms", "2"], "--mocap-jitter-ms"),
        (["--ids", "1,2", "--truth-log", "/tmp/truth.mcap"], "--truth-log"),
    ],
)
def test_mock_px4_per_vehicle_values(
    programs: dict[str, Any], argv: list[str], option: str
) -> None:
    prog, main, _ = programs["mock-px4"]
    assert_one_line(main, prog, argv, option)


def test_output_paths_are_checked_before_anything_runs(
    programs: dict[str, Any], blocker: Path, tmp_path: Path
) -> None:
    under = str(blocker / "x" / "y")
    for name, option, value in [
        ("sim-run", "--plots", under),
        ("sim-compare", "--out", under),
        ("sim-compare", "--out", str(tmp_path)),  # a folder, not a file
        ("report", "--out", under),
        ("results", "--out", under),
        ("train", "--out", under),
        ("train", "--export", under),
        ("cmaes", "--out", under),
        ("peer", "--report", under),
        ("rehearse", "--out", under),
        ("mock-px4", "--truth-log", under),
        ("mock-px4", "--profile", under),
        ("flightapp", "--profile", under),
    ]:
        check(programs, name, option, value=value, sandbox=tmp_path)


# --- the shared converters ---------------------------------------------------------------


@pytest.mark.parametrize(
    ("convert", "good", "bad"),
    [
        (args_.finite_float, {"1": 1.0, "-2.5": -2.5, "1e-400": 0.0}, ["nan", "inf", "-inf", "x"]),
        (args_.positive(10.0), {"10": 10.0, "1e-9": 1e-9}, ["0", "-0", "1e-400", "10.5", "nan"]),
        (args_.non_negative(1.0), {"0": 0.0, "1": 1.0}, ["-1e-300", "1.01", "inf"]),
        (args_.number(0.0, 1.0, high_open=True), {"0": 0.0, "0.5": 0.5}, ["1", "1.0", "-0.1"]),
        (args_.duration(), {"3600": 3600.0}, ["0", "604801", "1e308"]),
        (args_.duration(allow_zero=True), {"0": 0.0}, ["-1", "nan"]),
        (args_.rate_hz(), {"0.5": 0.5, "10000": 10000.0}, ["0", "10001", "-inf"]),
        (args_.integer(1, 5), {"1": 1, " 5 ": 5}, ["0", "6", "1.0", "1e3", "", "9" * 5000]),
        (args_.drone_id, {"250": 250}, ["0", "251", "-1"]),
        (args_.seed, {"0": 0, str(2**64 - 1): 2**64 - 1}, ["-1", str(2**64)]),
        (args_.port(), {"1024": 1024, "65535": 65535}, ["80", "65536", "0", "-1", "x"]),
        (args_.port(allow_zero=True), {"0": 0, "7400": 7400}, ["1", "70000"]),
        (args_.drone_ids, {"1-3,7": [1, 2, 3, 7]}, ["1,1", "0-2", "3-1", "1-", "", "a"]),
        (args_.port_list, {"7401,7402": [7401, 7402]}, ["7401-7402", "80", "a,b"]),
        (args_.optional_list(args_.port_list), {"": [], " ": [], "7401": [7401]}, ["x"]),
        (args_.swarm_name, {"lab": "lab"}, ["Bad/Name", "", "a" * 40, "a*b"]),
        (args_.path, {"a.yaml": Path("a.yaml")}, ["", "  ", "a\0b"]),
        (args_.endpoint_list, {"": [], "7401, h:7447": ["7401", "h:7447"]}, ["a", "h:0", "q/h:1"]),
        (args_.px4_url, {"udp://:14540": "udp://:14540"}, ["x", "udp://h", "http://h:1"]),
    ],
)
def test_converters(convert: Callable[[str], Any], good: dict[str, Any], bad: list[str]) -> None:
    for text, value in good.items():
        assert convert(text) == value, text
    for text in bad:
        with pytest.raises(argparse.ArgumentTypeError) as info:
            convert(text)
        assert "\n" not in str(info.value) and str(info.value), text


def test_output_converters(tmp_path: Path, blocker: Path) -> None:
    assert args_.output_dir(str(tmp_path / "new" / "deeper")) == tmp_path / "new" / "deeper"
    assert not (tmp_path / "new").exists()  # checked, not created
    assert args_.output_file(str(tmp_path / "new" / "t.md")) == tmp_path / "new" / "t.md"
    for convert, text in [
        (args_.output_dir, str(blocker)),
        (args_.output_dir, str(blocker / "x")),
        (args_.output_file, str(tmp_path)),
        (args_.output_file, str(blocker / "x" / "t.md")),
        (args_.output_pattern, str(blocker / "truth{id}.mcap")),
    ]:
        with pytest.raises(argparse.ArgumentTypeError, match="cannot write"):
            convert(text)


def test_the_parser_raises_one_line_instead_of_exiting() -> None:
    p = args_.Parser(prog="x")
    p.add_argument("--n", type=args_.integer(1, 3), required=True)
    sub = p.add_subparsers(dest="cmd")
    sub.add_parser("go").add_argument("--k", type=args_.rate_hz())
    for argv, words in [
        (["--n", "4"], "argument --n: must be 1..3"),
        ([], "required: --n"),
        (["--n", "1", "--bogus"], "unrecognized arguments: --bogus"),
        (["--n", "1", "go", "--k", "0"], "argument --k: must be in (0, 10000] Hz"),
    ]:
        with pytest.raises(args_.UsageError, match=re.escape(words)):
            p.parse_args(argv)
    assert args_.one_line(ValueError("a\nb\rc")) == "a\\nb\\rc"


# --- a seeded fuzz of every numeric and path option of every program ----------------------

HUGE = "9" * 30
BAD: dict[str, list[str]] = {
    # a finite number > 0 with an upper bound
    "positive": ["nan", "inf", "-inf", "-1", "0", "-0", "1e308", "", "abc", "1e-400", HUGE],
    # a finite number >= 0 with an upper bound
    "non-negative": ["nan", "NaN", "inf", "-inf", "-1", "-1e-300", "1e308", "", "abc", HUGE],
    "int>=1": ["-1", "0", "1.5", "", "abc", "nan", "inf", HUGE, "1e3", "9" * 5000],
    "int>=0": ["-1", "1.5", "", "abc", "nan", HUGE, "1e3", "9" * 5000],
    "port": ["0", "-1", "80", "65536", "", "abc", "1.5", HUGE, "nan"],
    "port-or-0": ["-1", "1", "80", "65536", "", "abc", "1.5", HUGE, "nan", "00x"],
    "seeds": ["0-99999999999", "0-1000000000000", "5-2", "abc", "", "-1", "1,,2", "0-x"],
    "ids": ["1-99999999999", "0", "251", "1,1", "abc", "", "-1", "3-1"],
    "ports": ["80", "70000", "a,b", "7401-7402", "1.5", HUGE],
    "out-dir": ["{blocker}", "{blocker}/x", "{blocker}/x/y", "", "/proc/version/x"],
    "out-file": ["{blocker}/x", "{blocker}/x/y.txt", "{tmp}", "", "/proc/version/x/y"],
    "path": ["", "   "],
    "finite": ["nan", "inf", "-inf", "1e308", "-1e308", "", "abc", HUGE],
    "probability": ["nan", "-0.1", "1", "1.5", "inf", "", "x"],
    "swarm": ["", "Bad/Name", "a*b", "a" * 40, "-x"],
    "px4-url": ["", "nonsense", "udp://x:0", "udp://x:99999", "http://x:1", "udpin://127.0.0.1"],
    "endpoints": ["a,b", "80", "h:0", "zz/h:1", "7401-7402", "h:99999", "7401,x"],
}

# program → option → kind (what it takes: see BAD for what it refuses)
OPTIONS: dict[str, dict[str, str]] = {
    "flightapp": {
        "--id": "int>=1", "--graph": "path", "--scenario": "path", "--geofence": "path",
        "--policies": "path", "--connect-timeout": "positive", "--connect-attempts": "int>=1",
        "--swarm": "swarm", "--zenoh-listen": "port", "--zenoh-config": "path",
        "--px4": "px4-url", "--zenoh-connect": "endpoints", "--log-dir": "out-dir",
        "--duration": "positive", "--barrier-timeout": "positive",
        "--start-timeout": "positive", "--profile": "out-file", "--imu-hz": "positive",
    },
    "command": {
        "--swarm": "swarm", "--drone": "int>=0", "--in": "non-negative", "--repeat": "int>=1",
        "--connect": "endpoints", "--listen": "port-or-0",
    },
    "sim-run": {"--seed": "int>=0", "--plots": "out-dir"},
    "sim-compare": {
        "--seeds": "seeds", "--out": "out-file", "--plots": "out-dir", "--jobs": "int>=1",
    },
    "report": {"--out": "out-dir", "--threshold": "positive"},
    "results": {"--seeds": "seeds", "--jobs": "int>=1", "--out": "out-file"},
    "train": {
        "--scenario": "path", "--envs": "int>=1", "--out": "out-dir", "--export": "out-file",
        "--seed": "int>=0", "--total-episodes": "int>=1", "--stages": "int>=1",
        "--rollout-steps": "int>=1", "--update-epochs": "int>=1", "--minibatch-size": "int>=1",
        "--actor-lr": "positive", "--critic-lr": "positive", "--max-grad-norm": "positive",
        "--obs-clip": "positive", "--num-threads": "int>=1", "--hidden-sizes": "int>=1",
        "--std-decay-every-episodes": "int>=1", "--min-buffer-steps": "int>=0",
        "--gamma": "positive", "--gae-lambda": "non-negative", "--clip-coef": "positive",
        "--std-init": "positive", "--std-decay": "non-negative", "--std-min": "positive",
        "--entropy-coef": "finite", "--value-coef": "finite", "--target-kl": "finite",
        "--stop-after-iterations": "int>=0",
    },
    "cmaes": {
        "--scenario": "path", "--episodes": "int>=1", "--batch": "int>=1", "--seed": "int>=0",
        "--episode-s": "positive", "--out": "out-file",
    },
    "peer": {
        "--swarm": "swarm", "--id": "int>=1", "--members": "ids", "--listen-port": "port",
        "--connect": "ports", "--hz": "positive", "--duration": "non-negative",
        "--stale-after": "positive", "--zenoh-config": "path", "--report": "out-file",
    },
    "rehearse": {"--out": "out-dir"},
    "mock-px4": {
        "--id": "int>=1", "--ids": "ids", "--scenario": "path", "--vehicle": "path",
        "--physics-hz": "int>=1", "--attitude-hz": "int>=1", "--local-port": "ports",
        "--remote-port": "ports", "--seed": "int>=0", "--internal-mocap-hz": "non-negative",
        "--swarm": "swarm", "--zenoh-listen": "port", "--zenoh-connect": "ports",
        "--zenoh-config": "path", "--mocap-hz": "positive", "--mocap-noise-mm": "non-negative",
        "--mocap-latency-ms": "non-negative", "--mocap-jitter-ms": "non-negative",
        "--mocap-dropout": "probability", "--truth-log": "out-file",
        "--duration": "non-negative", "--profile": "out-file",
    },
}  # fmt: skip

# The first positional argument of a program, where it is a path.
POSITIONAL = {"sim-run": "scenario", "sim-compare": "scenario", "report": "logdir",
              "rehearse": "rehearsal"}  # fmt: skip


def _draw(rng: random.Random, kind: str) -> str:
    """One bad value of ``kind``: from the list, or made up (a number far out of range)."""
    if kind in ("positive", "non-negative", "probability") and rng.random() < 0.3:
        return rng.choice([f"{-rng.uniform(1e-3, 1e6):.6g}", f"1e{rng.randint(20, 308)}"])
    if kind in ("int>=1", "int>=0", "port", "port-or-0") and rng.random() < 0.3:
        return str(rng.choice([-1, 1]) * rng.randint(10**20, 10**40))
    return rng.choice(BAD[kind])


@pytest.mark.parametrize("name", sorted(OPTIONS))
def test_fuzz_every_option_refuses_bad_values_in_one_line(
    programs: dict[str, Any], name: str, tmp_path: Path, blocker: Path
) -> None:
    """Seeded: every numeric and path option of ``name``, six bad values each (listed or
    drawn), as ``--option VALUE`` or ``--option=VALUE``: one line naming the option, exit 2,
    nothing started, nothing written."""
    rng = random.Random(1300 + sorted(OPTIONS).index(name))
    prog, main, base = programs[name]
    fill = {"blocker": str(blocker), "tmp": str(tmp_path)}
    cases = 0
    for option, kind in OPTIONS[name].items():
        for _ in range(6):
            value = _draw(rng, kind).format(**fill)
            glued = rng.random() < 0.5 or value.startswith("-") or value == ""
            words = [f"{option}={value}"] if glued else [option, value]
            argv = [*base, *words]
            if name == "mock-px4" and option in ("--id", "--ids"):
                argv = words  # one of the two, not both
            if name == "peer" and option in ("--id", "--members"):
                argv = [*(["--id", "1"] if option == "--members" else ["--members", "1,2"]),
                        "--listen-port", "7777", *words]  # fmt: skip
            assert_one_line(main, prog, argv, option, sandbox=tmp_path)
            cases += 1
    if name in POSITIONAL:  # an empty path as the positional argument
        argv = [base[0], ""] if name.startswith("sim") else [""]
        assert_one_line(main, prog, argv, POSITIONAL[name], sandbox=tmp_path)
    assert cases == 6 * len(OPTIONS[name])


# --- strict JSON out ----------------------------------------------------------------------


def _refuse(token: str) -> Any:
    raise AssertionError(f"not JSON (RFC 8259): {token}")


def strict_loads(text: str) -> Any:
    """json.loads that refuses NaN, Infinity and -Infinity."""
    return json.loads(text, parse_constant=_refuse)


def test_the_strict_parser_is_strict() -> None:
    for text in ("NaN", '{"a": Infinity}', "[-Infinity]"):
        with pytest.raises(AssertionError, match="not JSON"):
            strict_loads(text)
    with pytest.raises(AssertionError):
        strict_loads(json.dumps({"l2": math.nan}))  # what the programs used to print


def test_dumps_writes_non_finite_numbers_as_null() -> None:
    obj = {
        "nan": math.nan,
        "inf": math.inf,
        "ninf": -math.inf,
        "np": np.float64("nan"),
        "array": np.array([1.0, np.nan, np.inf]),
        "nested": [{"x": (np.float32(2.5), math.nan)}],
        "int": np.int64(3),
        "ok": 1.5,
        "flag": np.bool_(True),
        "path": Path("a/b"),
        np.int64(7): "key",
    }
    for indent in (None, 2):
        back = strict_loads(args_.dumps(obj, indent=indent))
        assert back == {
            "nan": None, "inf": None, "ninf": None, "np": None, "array": [1.0, None, None],
            "nested": [{"x": [2.5, None]}], "int": 3, "ok": 1.5, "flag": True,
            "path": "a/b", "7": "key",
        }  # fmt: skip


@pytest.fixture(scope="module")
def diverging_s1(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """s1 cut to 2 s, with torque disturbances of 10 N·m: every controller diverges."""
    data = yaml.safe_load(S1.read_text(encoding="utf-8"))
    data["duration_s"] = 2.0
    data["graph"] = str((S1.parent / data["graph"]).resolve())
    data["vehicle"] = str((S1.parent / data["vehicle"]).resolve())
    data["disturbances"]["torque_n_m"]["amp_max"] = 10.0
    path = tmp_path_factory.mktemp("diverging") / "s1_diverging.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # the plant's overflow as it diverges
def test_sim_json_of_a_diverged_run_is_strict_json(diverging_s1: Path) -> None:
    from flightapp.sim.cli import main

    proc = run_main(main, "run", diverging_s1, "--controller", "pid", "--json")
    assert proc.returncode == 0, proc.stderr
    scores = strict_loads(proc.stdout)
    assert scores["diverged"] is True
    for key in ("l2", "l1", "mse", "ev", "formation_rms_m", "formation_rms_last10s_m"):
        assert scores[key] is None, key
    assert scores["seed"] == 0 and scores["controller"] == "pid"
    assert scores["duration_s"] == 2.0 and math.isfinite(scores["wall_s"])


def test_report_metrics_are_strict_json(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A flight whose scores are NaN (a drone that never converged): metrics.json and the
    printed metrics are strict JSON."""
    from flightapp.report import cli as report_cli

    metrics = {"total": {"consensus": None}, "warnings": [], "drones": {"1": {"l2": math.nan,
               "rms": [math.inf, 1.0]}}}  # fmt: skip
    monkeypatch.setattr(report_cli, "load_logdir", lambda logdir: [])
    monkeypatch.setattr(report_cli, "swarm_metrics", lambda drones, threshold: metrics)
    monkeypatch.setattr(report_cli, "render", lambda metrics, logdir, figures: "report\n")
    proc = run_main(report_cli.main, tmp_path, "--no-figures", "--out", tmp_path / "r")
    assert proc.returncode == 0, proc.stderr
    printed = strict_loads(proc.stdout)
    written = strict_loads((tmp_path / "r" / "metrics.json").read_text(encoding="utf-8"))
    assert printed == written
    assert printed["drones"]["1"] == {"l2": None, "rms": [None, 1.0]}


# --- what the programs pass each other still parses ---------------------------------------


@pytest.mark.parametrize("lockstep", [False, True])
def test_the_rehearsal_command_lines_parse(tmp_path: Path, lockstep: bool) -> None:
    """The stricter parsers take every command line ``flightapp-rehearse`` starts: the
    world's and each app's, from the shipped rehearsal."""
    from flightapp.app.cli import build_parser as app_parser
    from flightapp.rehearse.config import load_rehearsal
    from flightapp.rehearse.run import DronePorts, app_argv, world_argv
    from mock_px4.cli import build_parser as mock_parser

    rehearsal = load_rehearsal(Path(REHEARSAL))
    drones = rehearsal.formation.drone_ids
    ports = {d: DronePorts(20_000 + d, 20_100 + d, 20_200 + d) for d in drones}
    clock = 20_300 if lockstep else None
    world = mock_parser().parse_args(world_argv(rehearsal, ports, 20_400, "lab", tmp_path,
                                                clock)[1:])  # fmt: skip
    assert world.ids == list(drones) and len(world.start) == len(drones)
    assert world.local_port == [ports[d].mock_udp for d in drones]
    assert world.zenoh_connect == [ports[d].app_zenoh for d in drones] + ([clock] if clock else [])
    assert world.sim_time is lockstep
    for drone in drones:
        app = app_parser().parse_args(app_argv(rehearsal, drone, ports, "lab", tmp_path, clock)[1:])
        assert app.id == drone and app.log_dir == tmp_path and app.sim_time is lockstep
        assert app.px4 == f"udpin://127.0.0.1:{ports[drone].app_udp}"
        assert app.zenoh_connect == [str(ports[d].app_zenoh) for d in drones if d < drone] + (
            [str(clock)] if clock else []
        )
    assert _snapshot(tmp_path) == []  # parsing wrote nothing
