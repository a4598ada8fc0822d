"""Issue 11: a lockstep rehearsal does not depend on what the machine does.

Two short p1 rehearsals (four mocks, four apps, every process separate, on the swarm clock)
with the same seed:

* ``plain``: as deployed;
* ``disturbed``: the same, with one CPU-burning process per core running beside it all
  along, and drone 2's flight app SIGSTOPped for 2 s of wall time in formation.

The same seed flies the same flight: the same events at the same simulated instants and
the same formation RMS, ``plain`` against ``disturbed``, a second flight on a machine as
different as the suite can make it (a flight for each disturbance alone would cost two
minutes of the suite each, and any effect of either shows here). A frozen app stops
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

from flightapp.flightlog import read_flight
from tests.rehearsing import fly, phases, safety

pytestmark = [pytest.mark.slow, pytest.mark.flight]  # real processes: not in make check

DURATION_S = 12.0
PAUSE_S = 2.0
Flight = tuple[dict[str, Any], Path]


@pytest.fixture(scope="module")
def plain(tmp_path_factory: pytest.TempPathFactory) -> Flight:
    return fly(tmp_path_factory.mktemp("plain"), DURATION_S)


@pytest.fixture(scope="module")
def disturbed(tmp_path_factory: pytest.TempPathFactory) -> Flight:
    """The plain flight again, with one CPU-burning process per core beside it and drone
    2's app frozen for ``PAUSE_S`` of wall time, 4 s into the formation."""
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


def events(flight: Flight) -> dict[int, list[tuple[float, str]]]:
    """Each drone's phases and safety events, at their simulated instants."""
    out = flight[1]
    topics = {d: read_flight(out / f"drone{d}.mcap").topics for d in (1, 2, 3, 4)}
    return {
        d: [(round(r["t"], 3), r["phase"]) for r in t["/lifecycle"]]
        + [(round(r["t"], 3), r["kind"]) for r in t.get("/safety", [])]
        for d, t in topics.items()
    }


def assert_clean_lockstep_flight(flight: Flight) -> None:
    """Everyone flew the mission and landed; nobody was dropped, late or over deadline."""
    result, out = flight
    assert result["time"] == "lockstep" and set(result["exit_codes"].values()) == {0}
    gone = result["clock"]["gone"]
    assert gone.keys() == {f"app-{d}" for d in (1, 2, 3, 4)}  # each left when it was done
    assert all("left" in why or "exited" in why for why in gone.values()), gone
    assert rms(flight) <= 0.10
    for d in (1, 2, 3, 4):
        assert phases(out, d)[-3:] == ["formation", "land", "done"]
        counters = read_flight(out / f"drone{d}.mcap").topics["/counters"][-1]
        assert counters["app"].get("deadline_miss", 0) == 0, counters
        late = [k for k in counters["lockstep"] if k.startswith("late_")]
        assert not late, counters  # no input ever waited for in vain


def test_the_plain_flight_flew_in_lockstep(plain: Flight) -> None:
    assert_clean_lockstep_flight(plain)


def test_the_same_seed_flies_the_same_flight(plain: Flight, disturbed: Flight) -> None:
    assert events(disturbed) == events(plain)
    assert rms(disturbed) == pytest.approx(rms(plain), rel=0.02)


def test_a_paused_app_stops_simulated_time_for_everyone(disturbed: Flight) -> None:
    result, out = disturbed
    (fault,) = result["faults"]
    assert fault["kind"] == "pause_app" and fault["acknowledged"]
    for d in (1, 2, 3, 4):
        assert not [e for e in safety(out, d) if e["kind"].startswith("neighbour")], d
        timing = read_flight(out / f"drone{d}.mcap").topics["/timing"]
        t = np.array([r["t"] for r in timing])
        wall = np.array([r["wall_s"] for r in timing])
        assert np.allclose(np.diff(t), 0.01, atol=1e-6)  # not one period lost or stretched
        gap = int(np.argmax(np.diff(wall)))
        assert np.diff(wall)[gap] >= PAUSE_S * 0.95, d  # the pause, in wall time only
        assert abs(t[gap] - fault["t"]) <= 0.02, (d, t[gap], fault["t"])


def test_a_loaded_machine_flies_the_same_clean_mission(plain: Flight, disturbed: Flight) -> None:
    assert_clean_lockstep_flight(disturbed)  # 0 deadline misses among its checks
    assert events(disturbed) == events(plain)  # no drone drifted: the flight is the same
    assert rms(disturbed) == pytest.approx(rms(plain), rel=0.05)
