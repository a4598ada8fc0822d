"""Issue 11: a lockstep rehearsal does not depend on what the machine does.

Two p1 rehearsals (four mocks, four apps, every process separate, on the swarm clock) with
the same seed:

* ``plain``: as deployed, the suite's 30.5 s flight (``p1_flight``, ``tests/conftest.py``);
* ``disturbed``: the same with a 12 s formation, one CPU-burning process per core running
  beside it all along, and drone 2's app SIGSTOPped for 2 s of wall time in formation.

The length of the formation changes nothing before it ends (a lockstep flight is a
function of its configuration), so the two flights must agree, state for state, until
the disturbed one lands: the same events at the same simulated instants, the same true
states to the last bit, the same formation RMS over its last 10 s. Each disturbance alone
would cost a flight of its own, and any effect of either shows here. A frozen app stops
simulated time for everyone (nobody goes stale, no period is lost, the pause shows in the
logs' wall time only); a loaded machine costs no deadline, no input and no member, and
changes nothing in the flight.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.rehearsing import flight_log, fly, phases, safety, window_rms

pytestmark = [pytest.mark.slow, pytest.mark.flight]  # real processes: not in make check

DURATION_S = 12.0
PAUSE_S = 2.0
Flight = tuple[dict[str, Any], Path]


@pytest.fixture(scope="module")
def plain(p1_flight: Flight) -> Flight:
    return p1_flight


@pytest.fixture(scope="module")
def disturbed(tmp_path_factory: pytest.TempPathFactory) -> Flight:
    """The plain flight with a 12 s formation, one CPU-burning process per core beside it
    and drone 2's app frozen for ``PAUSE_S`` of wall time, 4 s into the formation."""
    fault = f"faults: [{{kind: pause_app, drone: 2, at_s: 4.0, duration_s: {PAUSE_S}}}]"
    procs = [
        subprocess.Popen([sys.executable, "-c", "while True: pass"])
        for _ in range(os.cpu_count() or 2)
    ]
    try:
        flight = fly(tmp_path_factory.mktemp("disturbed"), DURATION_S, fault)
        assert all(p.poll() is None for p in procs)  # they burned all along
        return flight
    finally:
        for p in procs:
            p.kill()
            p.wait()


def rms(flight: Flight) -> float:
    return float(flight[0]["report"]["total"]["tracking"]["rms_last10s_m"])


def events(flight: Flight, before_s: float) -> dict[int, list[tuple[float, str]]]:
    """Each drone's phases and safety events before ``before_s``, at their simulated
    instants."""
    out = flight[1]
    topics = {d: flight_log(out / f"drone{d}.mcap").topics for d in (1, 2, 3, 4)}
    every = {
        d: [(round(r["t"], 3), r["phase"]) for r in t["/lifecycle"]]
        + [(round(r["t"], 3), r["kind"]) for r in t.get("/safety", [])]
        for d, t in topics.items()
    }
    return {d: [e for e in evs if e[0] < before_s] for d, evs in every.items()}


def formation_end(flight: Flight) -> float:
    """When the flight's formation ended (its drones' first ``land``), simulated."""
    topics = flight_log(flight[1] / "drone1.mcap").topics
    return min(r["t"] for r in topics["/lifecycle"] if r["phase"] == "land")


def truth(flight: Flight, drone: int, before_s: float) -> list[tuple[float, list[float]]]:
    records = flight_log(flight[1] / f"truth{drone}.mcap").topics["/truth"]
    return [(r["t"], r["pos"] + r["vel"]) for r in records if r["t"] < before_s]


def last_10s_rms(flight: Flight) -> float:
    """The formation RMS of the disturbed flight's last 10 s (mission 2-12 s), read from
    the logs with the report's own error (so the 30.5 s flight gives the same window)."""
    return window_rms(flight[1], DURATION_S - 10.0, DURATION_S)


def assert_clean_lockstep_flight(flight: Flight, worlds: tuple[str, ...] = ("world",)) -> None:
    """Everyone flew the mission and landed; nobody was dropped, late or over deadline.
    ``worlds``: the processes whose endpoints took the apps' inputs (their logs)."""
    result, out = flight
    assert result["time"] == "lockstep" and set(result["exit_codes"].values()) == {0}
    gone = result["clock"]["gone"]
    assert gone.keys() == {f"app-{d}" for d in (1, 2, 3, 4)}  # each left when it was done
    assert all("left" in why or "exited" in why for why in gone.values()), gone
    assert rms(flight) <= 0.10
    for d in (1, 2, 3, 4):
        assert phases(out, d)[-3:] == ["formation", "land", "done"]
        counters = flight_log(out / f"drone{d}.mcap").topics["/counters"][-1]
        assert counters["app"].get("deadline_miss", 0) == 0, counters
        late = [k for k in counters["lockstep"] if k.startswith("late_")]
        assert not late, counters  # no input ever waited for in vain
    # Nor on the world's side: a setpoint or vision that did not arrive in time is logged.
    for name in worlds:
        world = (out / f"{name}.log").read_text()
        assert "did not arrive" not in world, world[-2000:]


def test_the_plain_flight_flew_in_lockstep(plain: Flight) -> None:
    assert_clean_lockstep_flight(plain)


def test_the_same_seed_flies_the_same_flight(plain: Flight, disturbed: Flight) -> None:
    end = formation_end(disturbed)
    assert end < formation_end(plain)
    assert events(disturbed, end) == events(plain, end)
    for d in (1, 2, 3, 4):
        assert truth(disturbed, d, end) == truth(plain, d, end), d  # to the last bit
    assert last_10s_rms(disturbed) == pytest.approx(last_10s_rms(plain), rel=0.02)
    # The report's figure for the disturbed flight is that same window.
    assert rms(disturbed) == pytest.approx(last_10s_rms(disturbed), rel=0.02)


def test_a_paused_app_stops_simulated_time_for_everyone(disturbed: Flight) -> None:
    result, out = disturbed
    (fault,) = result["faults"]
    assert fault["kind"] == "pause_app" and fault["acknowledged"]
    for d in (1, 2, 3, 4):
        assert not [e for e in safety(out, d) if e["kind"].startswith("neighbour")], d
        timing = flight_log(out / f"drone{d}.mcap").topics["/timing"]
        t = np.array([r["t"] for r in timing])
        wall = np.array([r["wall_s"] for r in timing])
        assert np.allclose(np.diff(t), 0.01, atol=1e-6)  # not one period lost or stretched
        # The pause, in wall time only, at the fault's simulated time. (Not the largest wall
        # gap: beside a verdict's 18 processes a stall of 3.6 s came 3.6 s after the pause.)
        at = np.flatnonzero(np.abs(t[:-1] - fault["t"]) <= 0.02)
        assert at.size, (d, fault["t"])
        assert np.diff(wall)[at].max() >= PAUSE_S * 0.95, (d, np.diff(wall)[at])


def test_a_loaded_machine_flies_the_same_clean_mission(plain: Flight, disturbed: Flight) -> None:
    assert_clean_lockstep_flight(disturbed)  # 0 deadline misses among its checks
    end = formation_end(disturbed)
    assert events(disturbed, end) == events(plain, end)  # no drone drifted
    assert last_10s_rms(disturbed) == pytest.approx(last_10s_rms(plain), rel=0.05)
