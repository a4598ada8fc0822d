"""What a rehearsal shows while it runs, and the one line a real-time rehearsal prints when
the machine could not keep up (flightapp.rehearse.progress)."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

from flightapp.flightlog import FlightLog
from flightapp.rehearse.progress import Progress, diagnose, stopped_early
from flightapp.report.logs import load_logdir
from flightapp.report.metrics import health
from mock_px4.swarm import BEHIND_REAL_TIME


class Wall:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


class Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_a_terminal_gets_one_refreshing_line_with_the_speed() -> None:
    out, wall = Tty(), Wall()
    progress = Progress(40.0, out=out, wall=wall)
    for k in range(1, 21):
        wall.t = 0.1 * k
        progress.show("formation", 0.05 * k, 10.0 + 0.05 * k)  # half real time
    progress.close()
    text = out.getvalue()
    assert text.count("\r") >= 2 and text.endswith("\n") and text.count("\n") == 1
    last = text.rstrip("\n").split("\r")[-1]
    assert "formation" in last and "mission   1.0 / 40 s" in last, last
    assert "0.50× real time" in last and "t =   11.00 s simulated" in last, last


def test_a_log_gets_plain_lines_a_few_seconds_apart() -> None:
    out, wall = io.StringIO(), Wall()
    progress = Progress(40.0, out=out, wall=wall)
    for k in range(100):
        wall.t = 0.1 * k  # 10 s of wall time
        progress.show("setup", None, 0.05 * k)
    lines = out.getvalue().splitlines()
    assert 2 <= len(lines) <= 3 and "\r" not in out.getvalue()
    assert all(line.startswith("rehearse: setup") for line in lines)


def test_a_quiet_progress_prints_nothing() -> None:
    out = io.StringIO()
    progress = Progress(40.0, enabled=False, out=out)
    progress.show("formation", 1.0, 2.0)
    progress.close()
    assert out.getvalue() == ""


def _flight(path: Path, rate_hz: float, misses: int, lost: int) -> None:
    log = FlightLog(path, {"drone_id": "2"})
    for k in range(int(rate_hz * 5)):  # 5 s of formation at rate_hz
        record = {"period_s": 1 / rate_hz, "compute_s": 0.001, "cpu_s": 0.001,
                  "compute_wall_s": 0.001, "wall_s": 1.7e9, "late_s": 0.0,
                  "deadline_miss": k < misses}  # fmt: skip
        log.write("/timing", 100.0 + k / rate_hz, record)
    for k in range(lost):
        event = {"kind": "px4_link_lost", "detail": "no IMU for > 0.3 s", "action": "log"}
        log.write("/safety", 100.0 + k, event)
    log.close()


def test_a_saturated_real_time_rehearsal_is_named_in_one_line(tmp_path: Path) -> None:
    _flight(tmp_path / "drone1.mcap", 100.0, 0, 0)  # kept up
    _flight(tmp_path / "drone2.mcap", 79.0, 40, 6)
    lines = diagnose(tmp_path, (1, 2, 3), 40.0)  # drone 3 left no log
    assert lines == [
        "drone 2 ran its loop at 79 Hz of 100 and missed 40 of 395 deadlines and lost PX4's "
        "IMU 6 times: this machine cannot rehearse 3 drones in real time; use time: lockstep"
    ]


def test_a_world_behind_real_time_is_named_in_one_line(tmp_path: Path) -> None:
    """A world that skipped physics ticks says so in its log; the rehearsal reads the
    worst figure into one line (before, goto_start timed out with no reason given)."""
    lines = [
        "mock_px4.swarm: " + BEHIND_REAL_TIME.format(percent=81.4, span=5.0),
        "mock_px4.swarm: " + BEHIND_REAL_TIME.format(percent=62.0, span=5.0),
    ]
    (tmp_path / "world.log").write_text("mock_px4: mock-px4 1: up\n" + "\n".join(lines) + "\n")
    assert diagnose(tmp_path, (1, 2, 3, 4), 40.0) == [
        "the world ran its physics at 62 % of real time: this machine cannot rehearse 4 drones "
        "in real time; use time: lockstep"
    ]
    (tmp_path / "world.log").write_text("mock_px4: mock-px4 1: up\n")
    assert diagnose(tmp_path, (1, 2, 3, 4), 40.0) == []


def _stops(path: Path, formation_at: float, events: list[tuple[float, str, str]]) -> None:
    log = FlightLog(path, {"drone_id": "1"})
    log.write("/lifecycle", formation_at - 5.0, {"phase": "goto_start", "detail": ""})
    log.write("/lifecycle", formation_at, {"phase": "formation", "detail": "t0"})
    for t, kind, action in events:
        log.write("/safety", t, {"kind": kind, "detail": f"{kind} detail", "action": action})
    log.close()


def _report(logdir: Path) -> dict[str, Any]:
    """The part of the flight report's metrics that :func:`stopped_early` reads, made by
    the report's own reading of the logs."""
    return {"per_drone": {str(d.drone_id): {"health": health(d)} for d in load_logdir(logdir)}}


def test_a_formation_cut_short_by_the_safety_monitors_is_named_in_one_line(
    tmp_path: Path,
) -> None:
    """Every app exits 0 after its monitor held or landed it (a 5-drone real-time rehearsal,
    2026-12-25: two drones braked at the fence 18 s in, the rest held and landed); the
    rehearsal says so, naming the first drone to stop and why."""
    _stops(tmp_path / "drone1.mcap", 100.0, [(90.0, "fence", "brake"),  # before: not counted
                                             (117.81, "neighbour_stale", "brake")])  # fmt: skip
    _stops(tmp_path / "drone2.mcap", 100.05, [(117.79, "fence", "brake"),
                                              (118.5, "fence", "hold")])  # fmt: skip
    _stops(tmp_path / "drone3.mcap", 100.0, [(117.80, "fence", "brake")])
    _stops(tmp_path / "drone4.mcap", 100.0, [(110.0, "px4_link_lost", "log")])  # flew on
    assert stopped_early(_report(tmp_path)) == [  # drone 5 left no log
        "the formation was not flown whole: drone 2 stopped 17.7 s in (fence: fence detail; "
        "brake); then fence: drone 3; neighbour_stale: drone 1"
    ]
    for d in (1, 2, 3):
        _stops(tmp_path / f"drone{d}.mcap", 100.0, [(110.0, "px4_link_lost", "log")])
    assert stopped_early(_report(tmp_path)) == []
