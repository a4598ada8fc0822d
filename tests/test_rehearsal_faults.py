"""Issue 6 faults, each in its own rehearsal of p1 (four mocks, four apps, real processes),
each with the behaviour the app documents (``deploy/README.md``, safety file):

* mocap blacked out for 1 s on drone 4: its filter coasts, and since the blackout outlasts
  ``mocap_timeout_s`` (0.5 s) it lands; drone 1, which listens to it, holds and lands
  after ``land_after_s`` (it does not come back), and the followers of drone 1 do the same.
* drone 3's flight app killed: drone 1 notices within 0.5 s (liveliness) and holds, and
  with it drones 2 and 4, which hear only drone 1 (a swarm hold); drone 3's PX4, without
  offboard setpoints or mocap, lands by its own failsafe.
* drone 2's PX4 link cut for 1.5 s: logged; PX4's own failsafe leaves OFFBOARD and the app
  lands the drone rather than fight it; the rest of the formation holds, then lands.
* a ceiling the formation would cross: the drones that climb brake and hold below it, and
  their followers, seeing them stopped, hold too (then land when they do not resume).

Each fault comes 3 s into the formation, and a drone holding for a lost neighbour lands
after 2 s instead of the lab file's 5 s (``QUICK_LAND``): the same events, sooner.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from flightapp.config import load_geofence
from tests.rehearsing import QUICK_LAND, fence_file, flight_log, fly, phases, safety

pytestmark = [pytest.mark.slow, pytest.mark.flight]  # real processes: not in make check


def test_mocap_blackout_lands_the_drone_and_its_neighbours_follow(tmp_path: Path) -> None:
    fault = "faults: [{kind: mocap_blackout, drone: 4, at_s: 3.0, duration_s: 1.0}]"
    result, out = fly(tmp_path, 14.0, fault, geofence=str(fence_file(tmp_path, QUICK_LAND)))
    t_fault = result["faults"][0]["t"]
    lost = [e for e in safety(out, 4) if e["kind"] == "mocap_lost"]
    assert lost and 0.45 <= lost[0]["t"] - t_fault <= 1.0, lost  # coasted, then the threshold
    assert lost[0]["action"] == "land" and phases(out, 4)[-1] == "done"
    kinds = [e["kind"] for e in safety(out, 1)]
    assert kinds[:1] == ["neighbour_stale"] and "neighbour_gone" in kinds  # hold, then land
    # While the filter coasted, the estimate stayed near the truth.
    log = flight_log(out / "drone4.mcap")
    truth = flight_log(out / "truth4.mcap").topics["/truth"]
    tt = np.array([r["t"] for r in truth])
    tp = np.array([r["pos"] for r in truth])
    est = [r for r in log.topics["/estimate"] if t_fault < r["t"] < t_fault + 0.45]
    err = [np.linalg.norm(np.array(r["pos"]) - tp[np.searchsorted(tt, r["t"]) - 1]) for r in est]
    assert est and max(err) < 0.1, max(err)
    assert set(result["exit_codes"].values()) == {0}


def test_a_killed_app_is_noticed_within_half_a_second(tmp_path: Path) -> None:
    fault = "faults: [{kind: kill_app, drone: 3, at_s: 3.0}]"
    result, out = fly(tmp_path, 12.0, fault, geofence=str(fence_file(tmp_path, QUICK_LAND)))
    t_kill = result["faults"][0]["t"]
    stale = [e for e in safety(out, 1) if e["kind"] == "neighbour_stale"]
    assert stale and 0.0 <= stale[0]["t"] - t_kill < 0.5, (stale, t_kill)
    assert "3" in stale[0]["detail"]
    assert result["exit_codes"]["app3"] == -9
    for d in (2, 4):  # they do not hear drone 3: they stop for drone 1's hold
        held = [e for e in safety(out, d) if e["kind"] == "neighbour_stale"]
        assert held and held[0]["detail"] == "waiting for hold of 1", safety(out, d)
        assert held[0]["t"] - stale[0]["t"] < 0.1  # one hop
    assert {result["exit_codes"][f"app{d}"] for d in (1, 2, 4)} == {0}
    # With its companion dead, drone 3's PX4 lost both the offboard stream and the mocap the
    # app forwarded: its vision-loss failsafe landed it. (Blind, it may drift: the app's
    # fence no longer guards it, only PX4's own; see docs/hardware.md.)
    truth = flight_log(out / "truth3.mcap").topics["/truth"]
    after = [r for r in truth if r["t"] > t_kill]
    assert after[-1]["pos"][2] == 0.0
    # A blind descent (the mock's estimate coasts on the IMU), not a free fall (6 m/s).
    assert min(r["vel"][2] for r in after) > -3.0


def test_a_setpoint_that_would_cross_the_ceiling_brakes_and_holds(tmp_path: Path) -> None:
    # Drones 1 and 3 start at 2.0 m and climb to 2.3 m; a 2.5 m ceiling with a 0.3 m margin
    # lets them reach only 2.2 m.
    fence_path = fence_file(tmp_path, ("ceiling_m: 3.5", "ceiling_m: 2.5"), QUICK_LAND)
    fence = load_geofence(fence_path).fence
    # They reach the margin within 0.2 s of the formation's start; a drone that holds for
    # the fence (not for a neighbour) holds until the mission ends, and its followers land
    # 2 s after they began to hold (QUICK_LAND), so 5 s suffice.
    result, out = fly(tmp_path, 5.0, geofence=str(fence_path))
    # The first climber to reach the margin brakes for the ceiling, then holds; the other
    # (drones 1 and 3 hear each other through drone 1) either does the same or holds first
    # because its neighbour stopped.
    fenced = [d for d in (1, 3) if [e["action"] for e in safety(out, d) if e["kind"] == "fence"]
              [:2] == ["brake", "hold"]]  # fmt: skip
    assert fenced, (safety(out, 1), safety(out, 3))
    for d in (1, 3):  # and each climber stopped: held, or landed when the swarm did not resume
        assert {"hold", "land"} & {e["action"] for e in safety(out, d)}, safety(out, d)
    for d in (1, 2, 3, 4):
        truth = flight_log(out / f"truth{d}.mcap").topics["/truth"]
        assert max(r["pos"][2] for r in truth) < 2.5  # never above the ceiling
        assert min(fence.clearance(np.array(r["pos"])) for r in truth) >= -1e-9
    assert set(result["exit_codes"].values()) == {0}


def test_a_px4_link_outage_is_logged_and_px4s_failsafe_is_left_in_charge(
    tmp_path: Path,
) -> None:
    """Drone 2's MAVLink link is cut for 1.5 s, longer than COM_OF_LOSS_T (1 s): the app
    logs the silent link, PX4 leaves OFFBOARD by its own failsafe, and the app then stops
    flying the formation and lands the drone instead of fighting PX4."""
    fault = "faults: [{kind: link_outage, drone: 2, at_s: 3.0, duration_s: 1.5}]"
    fence_path = fence_file(tmp_path, QUICK_LAND)
    result, out = fly(tmp_path, 14.0, fault, geofence=str(fence_path))
    t_cut = result["faults"][0]["t"]
    events = safety(out, 2)
    kinds = [e["kind"] for e in events]
    lost = [e for e in events if e["kind"] == "px4_link_lost"]
    assert lost and 0.2 <= lost[0]["t"] - t_cut <= 0.8, events
    assert "px4_link_back" in kinds and "px4_left_offboard" in kinds, kinds
    assert phases(out, 2)[-2:] == ["land", "done"]
    fence = load_geofence(fence_path).fence
    for d in (1, 2, 3, 4):
        truth = flight_log(out / f"truth{d}.mcap").topics["/truth"]
        assert min(fence.clearance(np.array(r["pos"])) for r in truth) >= -1e-9, d
    assert flight_log(out / "truth2.mcap").topics["/truth"][-1]["pos"][2] == 0.0
    # Drone 2 published FAILSAFE while its link was down: drone 1 held for it, and drones 3
    # and 4 held with drone 1 (a swarm hold) instead of circling it; all landed in the end.
    assert "neighbour_stale" in [e["kind"] for e in safety(out, 1)], safety(out, 1)
    for d in (3, 4):
        events = safety(out, d)
        assert any(e["detail"] == "waiting for hold of 1" for e in events), events
        assert events[-1]["kind"] == "neighbour_gone" and phases(out, d)[-1] == "done"
    assert set(result["exit_codes"].values()) == {0}


def test_sigint_to_an_airborne_app_lands_disarms_and_exits_0(tmp_path: Path) -> None:
    """The operator's Ctrl-C, on one drone flying alone (one mock, one app, the clock)."""
    solo = tmp_path / "solo.yaml"
    solo.write_text(
        "name: solo\ndrone_ids: [1]\nadjacency: [[0]]\nleader_links: [1]\n"
        "formation:\n  leader: {x: 0.0, y: 0.2, z: 1.5}\n  offsets:\n"
        "    - {x: {sines: [{amp: 0.5, freq_hz: 0.1, phase_deg: 90}]}, y: 0.0, z: 0.0}\n"
    )
    fault = "faults: [{kind: interrupt_app, drone: 1, at_s: 2.0}]"
    result, out = fly(tmp_path, 8.0, fault, graph=str(solo))
    assert result["exit_codes"] == {"app1": 0}
    assert result["faults"][0]["kind"] == "interrupt_app"
    assert phases(out, 1)[-4:] == ["formation", "stopping", "land", "done"], phases(out, 1)
    truth = flight_log(out / "truth1.mcap").topics["/truth"]
    t_int = result["faults"][0]["t"]
    assert max(r["pos"][2] for r in truth if r["t"] <= t_int) > 1.0  # it was flying
    assert truth[-1]["pos"][2] == 0.0
    armed = [r for r in flight_log(out / "drone1.mcap").topics["/lifecycle"]]
    assert armed[-1]["detail"] == "stopped on request"
