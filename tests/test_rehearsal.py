"""Issue 6 acceptance, end to end: p1 with four drones, every part its own OS process
(one mock-px4 world of four vehicles with the mocap emulator, four flightapp), flown by
flightapp-rehearse.

All take off, converge, fly the formation for at least 30 s, land and disarm; the
formation error over the last 10 s is at most 0.10 m on the mocks' true states; no
drone leaves the geofence; the logs parse and the report renders. The flight is
``p1_flight`` of ``tests/conftest.py``, flown once for the suite.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from flightapp.config import load_geofence
from tests.rehearsing import flight_log

pytestmark = [pytest.mark.slow, pytest.mark.flight]  # real processes: not in make check

DEPLOY = Path(__file__).resolve().parents[1] / "deploy"


def test_every_drone_flew_the_whole_mission(p1_flight: tuple[dict, Path]) -> None:
    result, out = p1_flight
    assert result["start_sent"] and set(result["exit_codes"].values()) == {0}
    for d in (1, 2, 3, 4):
        log = flight_log(out / f"drone{d}.mcap")
        phases = [r["phase"] for r in log.topics["/lifecycle"]]
        expected = ["health", "barrier", "arm", "takeoff", "goto_start", "wait_start"]
        assert phases[: len(expected)] == expected, phases
        assert phases[-3:] == ["formation", "land", "done"], phases
        truth = np.array([r["pos"] for r in flight_log(out / f"truth{d}.mcap").topics["/truth"]])
        assert truth[:, 2].max() > 0.8  # took off (the lowest start is 1.0 m)
        assert truth[-1, 2] == 0.0  # and is back on the floor


def test_formation_accuracy_on_the_true_states(p1_flight: tuple[dict, Path]) -> None:
    report = p1_flight[0]["report"]
    assert report["formation"]["duration_s"] >= 30.0
    tracking = report["total"]["tracking"]
    assert tracking["position_source"] == "truth"
    assert tracking["rms_last10s_m"] <= 0.10, tracking
    for d, per in report["per_drone"].items():
        assert per["tracking"]["rms_last10s_m"] <= 0.15, (d, per["tracking"])


def test_nobody_left_the_fence(p1_flight: tuple[dict, Path]) -> None:
    _, out = p1_flight
    fence = load_geofence(DEPLOY / "geofence.yaml").fence
    for d in (1, 2, 3, 4):
        truth = flight_log(out / f"truth{d}.mcap").topics["/truth"]
        worst = min(fence.clearance(np.array(r["pos"])) for r in truth)
        assert worst >= -1e-9, (d, worst)  # the floor itself counts as inside
        safety = flight_log(out / f"drone{d}.mcap").topics.get("/safety", [])
        assert not [e for e in safety if e["kind"] == "fence"], safety


def test_logs_parse_and_the_report_renders(p1_flight: tuple[dict, Path]) -> None:
    _, out = p1_flight
    report_dir = out / "report"
    for name in ("metrics.json", "report.md", "fig15_consensus_error.png",
                 "fig16_formation_3d.png", "fig17_observer.png", "fig18_gains.png"):  # fmt: skip
        assert (report_dir / name).stat().st_size > 0, name
    for d in (1, 2, 3, 4):
        log = flight_log(out / f"drone{d}.mcap")
        assert log.complete and len(log.topics["/control"]) > 2900  # 100 Hz for > 29 s
        assert log.topics["/config"][0]["drone_id"] == d
        counters = log.topics["/counters"][-1]  # what was counted, written at the end
        assert counters["table"]["accepted"] > 2900 and counters["link"]["published"] > 2900
        assert counters["sensing"]["mocap_applied"] > 5000, counters["sensing"]
        assert sum(counters["gains"].values()) >= len(log.topics["/control"])  # one a period
