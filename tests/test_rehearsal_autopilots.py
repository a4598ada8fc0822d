"""A rehearsal's autopilot per drone (``autopilot:`` and ``autopilots:``): what a file may
ask and the one line when it may not, and the processes the rehearsal starts for each kind,
parsed by the programs' own parsers."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from flightapp.app.cli import build_parser as app_parser
from flightapp.rehearse.config import AutopilotSpec, load_rehearsal
from flightapp.rehearse.run import (
    PX4_SITL_HIL_PORT,
    DronePorts,
    app_argv,
    px4_url,
    world_processes,
)
from mock_px4.cli import build_parser as mock_parser
from tests.test_config_bad_input import expect, rehearsal_data, write

DRONES = (1, 2, 3, 4)


def ports() -> dict[int, DronePorts]:
    return {d: DronePorts(20_000 + d, 20_100 + d, 20_200 + d, 20_300 + d) for d in DRONES}


# --- the file ----------------------------------------------------------------------------


def test_every_drone_is_a_mock_unless_the_file_says_otherwise(tmp_path: Path) -> None:
    r = load_rehearsal(write(tmp_path, rehearsal_data(), "ok.yaml"))
    assert [r.spec.autopilot_of(d) for d in DRONES] == [AutopilotSpec()] * 4
    data = rehearsal_data()
    data["autopilot"] = "px4-sitl"
    data["autopilots"] = {3: {"kind": "mock"}}
    r = load_rehearsal(write(tmp_path, data, "mixed.yaml"))
    kinds = [r.spec.autopilot_of(d).kind for d in DRONES]
    assert kinds == ["px4-sitl", "px4-sitl", "mock", "px4-sitl"]
    assert r.spec.autopilot_of(1).firmware == "mock"  # CI's stand-in for PX4 SITL


@pytest.mark.parametrize(
    ("change", "where", "words"),
    [
        ({"autopilot": "ardupilot"}, "autopilot", ("mock", "px4-sitl", "hitl")),
        ({"autopilot": "hitl"}, "autopilot", ("serial device per drone",)),
        ({"autopilots": {2: {"kind": "hitl"}}}, "autopilots[2].serial", ("serial device",)),
        ({"autopilots": {2: {"kind": "mock", "serial": "/dev/ttyACM0"}}}, "autopilots[2].serial",
         ("only a hitl",)),
        ({"autopilots": {2: {"kind": "hitl", "firmware": "px4", "serial": "/dev/ttyACM0"}}},
         "autopilots[2].firmware", ("only a px4-sitl",)),
        ({"autopilots": {9: {"kind": "px4-sitl"}}}, "autopilots[9]", ("not in the graph",)),
        ({"autopilots": {2: {"kind": "px4-sitl", "firmware": "px4"}}}, "autopilots[2]",
         ("time: realtime", "swarm clock")),
        ({"autopilots": {2: {"kind": "hitl", "serial": "/dev/ttyACM0"}}}, "autopilots[2]",
         ("time: realtime", "HITL")),
        ({"autopilot": "px4-sitl",
          "faults": [{"kind": "mocap_blackout", "drone": 1, "at_s": 2.0}]},
         "faults[0].kind", ("mocap_blackout needs autopilot mock", "drone 1 flies px4-sitl")),
        ({"time": "realtime", "autopilots": {1: {"kind": "px4-sitl", "firmware": "px4"}},
          "faults": [{"kind": "link_outage", "drone": 1, "at_s": 2.0}]},
         "faults[0].kind", ("link_outage needs the mock firmware",)),
    ],
)  # fmt: skip
def test_an_autopilot_that_cannot_fly_is_one_line_naming_its_key(
    tmp_path: Path, change: dict[str, Any], where: str, words: tuple[str, ...]
) -> None:
    data = rehearsal_data()
    data.update(change)
    expect(load_rehearsal, write(tmp_path, data), where, *words)


def test_the_shipped_hil_rehearsals_load() -> None:
    deploy = Path(__file__).resolve().parents[1] / "deploy" / "rehearsals"
    sitl = load_rehearsal(deploy / "p1-sitl.yaml")
    assert sitl.spec.time == "lockstep"
    assert {sitl.spec.autopilot_of(d) for d in DRONES} == {AutopilotSpec(kind="px4-sitl")}
    own = load_rehearsal(deploy / "p1-px4-sitl.yaml")
    assert own.spec.time == "realtime"
    assert {own.spec.autopilot_of(d) for d in DRONES} == {
        AutopilotSpec(kind="px4-sitl", firmware="px4")
    }


# --- the processes -------------------------------------------------------------------------


def _load(tmp_path: Path, **change: Any) -> Any:
    data = rehearsal_data()
    data.update(change)
    return load_rehearsal(write(tmp_path, data, "r.yaml"))


@pytest.mark.parametrize("lockstep", [False, True])
def test_px4_sitl_drones_get_one_wire_world_and_a_firmware_each(
    tmp_path: Path, lockstep: bool
) -> None:
    """Drones 1, 2 and 4 on the HIL wire with the mock firmware, drone 3 in the mock world:
    every command line parses with its program's parser, each vehicle's HIL port is the
    world's base plus its id minus one, and on the swarm clock the firmwares (not the wire
    world) are the drones' world members."""
    r = _load(tmp_path, autopilot="px4-sitl", autopilots={3: {"kind": "mock"}},
              time="lockstep" if lockstep else "realtime")  # fmt: skip
    p = ports()
    clock = 20_900 if lockstep else None
    procs = world_processes(r, p, "lab", tmp_path, clock)
    assert list(procs) == ["world", "hil-world", "firmware1", "firmware2", "firmware4"]
    parsed = {name: mock_parser().parse_args(argv[1:]) for name, argv in procs.items()}
    world, wire = parsed["world"], parsed["hil-world"]
    assert world.ids == [3] and world.local_port == [p[3].mock_udp] and not world.hil_sitl
    assert world.sim_time is lockstep and world.mocap_zenoh
    assert wire.hil_sitl and wire.ids == [1, 2, 4] and wire.mocap_zenoh
    assert wire.sim_time is lockstep and (wire.hil_speed == 0.0) is lockstep
    assert wire.hil_hz == 500  # the mock firmware's inner loop at its in-process rate
    everyone = [p[d].app_zenoh for d in DRONES] + ([clock] if clock else [])
    assert world.zenoh_connect == everyone and wire.zenoh_connect == everyone
    for d in (1, 2, 4):
        fw = parsed[f"firmware{d}"]
        assert fw.sim == ("127.0.0.1", wire.hil_port) and fw.id == d  # it adds d - 1 itself
        assert (fw.local_port, fw.remote_port) == ([p[d].mock_udp], [p[d].app_udp])
        assert fw.sim_time is lockstep and fw.hil_hz == wire.hil_hz
        if lockstep:
            assert fw.zenoh_listen == p[d].firmware_zenoh and fw.zenoh_connect == everyone
    assert wire.hil_port != PX4_SITL_HIL_PORT  # CI's block is a free one, not PX4's
    for d in DRONES:
        app = app_parser().parse_args(app_argv(r, d, p, "lab", tmp_path, clock)[1:])
        assert app.px4 == f"udpin://127.0.0.1:{p[d].app_udp}"


def test_a_mock_firmware_beside_px4s_own_runs_at_the_worlds_rate(tmp_path: Path) -> None:
    """One wire world for drones 1 (PX4's own SITL) and 2 (the mock firmware): PX4's 250 Hz
    for the world, and the mock firmware told the same rate, not its own 500 Hz."""
    r = _load(tmp_path, time="realtime", autopilots={
        1: {"kind": "px4-sitl", "firmware": "px4"}, 2: {"kind": "px4-sitl"},
    })  # fmt: skip
    procs = world_processes(r, ports(), "lab", tmp_path, None)
    parsed = {name: mock_parser().parse_args(argv[1:]) for name, argv in procs.items()}
    assert list(parsed) == ["world", "hil-world", "firmware2"]
    assert parsed["hil-world"].hil_hz == parsed["firmware2"].hil_hz == 250


def test_px4s_own_sitl_and_a_hitl_board_are_reached_where_px4_puts_them(tmp_path: Path) -> None:
    """PX4 SITL's own firmware: the world on PX4's 4560 + instance, no mock firmware, the app
    on PX4's 14540 + instance; a HITL board: its own world on the serial device, relaying
    to the app's port."""
    r = _load(tmp_path, time="realtime", autopilots={
        1: {"kind": "px4-sitl", "firmware": "px4"}, 2: {"kind": "px4-sitl", "firmware": "px4"},
        4: {"kind": "hitl", "serial": "/dev/ttyACM0:921600"},
    })  # fmt: skip
    p = ports()
    procs = world_processes(r, p, "lab", tmp_path, None)
    assert list(procs) == ["world", "hil-world", "hitl4"]
    parsed = {name: mock_parser().parse_args(argv[1:]) for name, argv in procs.items()}
    assert parsed["world"].ids == [3]
    assert parsed["hil-world"].ids == [1, 2] and parsed["hil-world"].hil_port == 4560
    assert parsed["hil-world"].hil_hz == 250  # what PX4 SITL gets from its simulators
    assert parsed["hil-world"].hil_connect_timeout == r.spec.start_timeout_s / 2  # PX4 by hand
    hitl = parsed["hitl4"]
    assert hitl.ids == [4] and hitl.hil_serial.path == "/dev/ttyACM0"
    assert hitl.hil_serial.baud == 921_600
    assert hitl.hil_route_sdk == ("127.0.0.1", p[4].app_udp)
    # the apps on PX4 by hand or a board wait for it as long as the rehearsal's start allows,
    # longer than their worlds wait for it to connect; a mock's app keeps its 3 tries of 5 s
    apps = {d: app_parser().parse_args(app_argv(r, d, p, "lab", tmp_path, None)[1:])
            for d in DRONES}  # fmt: skip
    for d in (1, 2, 4):
        patience = apps[d].connect_timeout * apps[d].connect_attempts
        assert patience >= r.spec.start_timeout_s > hitl.hil_connect_timeout
    assert (apps[3].connect_timeout, apps[3].connect_attempts) == (5.0, 3)
    assert [px4_url(r, d, p) for d in DRONES] == [
        "udpin://127.0.0.1:14540", "udpin://127.0.0.1:14541",
        f"udpin://127.0.0.1:{p[3].app_udp}", f"udpin://127.0.0.1:{p[4].app_udp}",
    ]  # fmt: skip


# --- a PX4 that never comes ------------------------------------------------------------------


@pytest.mark.slow
def test_px4_sitl_that_never_connects_ends_the_rehearsal_in_one_line(tmp_path: Path) -> None:
    """Real time, drone 1 on PX4 SITL's own firmware, which nobody starts: the wire world
    waits half of ``start_timeout_s`` for it, then exits 2 with one line, and the rehearsal
    ends at once with that line (not after waiting for the drones to reach their start)."""
    import json
    import subprocess
    import sys

    data = rehearsal_data()
    data.update(time="realtime", start_timeout_s=20.0, total_timeout_s=60.0,
                autopilots={1: {"kind": "px4-sitl", "firmware": "px4"}})  # fmt: skip
    spec = write(tmp_path, data, "never.yaml")
    port_free = _tcp_port_free(4560)  # PX4's port: another program may hold it
    proc = subprocess.run(
        [sys.executable, "-m", "flightapp.rehearse.cli", str(spec), "--out",
         str(tmp_path / "logs"), "-q", "--no-figures"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 1, proc.stderr[-2000:]
    assert json.loads(proc.stdout)["start_sent"] is False
    ended = [ln for ln in proc.stderr.splitlines() if "exited before START" in ln]
    assert len(ended) == 1, proc.stderr[-2000:]
    why = "did not connect to tcp://127.0.0.1:4560 within 10 s" if port_free else "cannot listen"
    assert "hil-world (exit 2): mock-px4: error: hil: " in ended[0] and why in ended[0], ended
    assert "Traceback" not in (tmp_path / "logs" / "hil-world.log").read_text()


def _tcp_port_free(port: int) -> bool:
    import socket

    with socket.socket() as sock:
        try:
            sock.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True
