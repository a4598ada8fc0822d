"""Swarm holds (flightapp.app.holds): one drone's stop stops the whole formation, through
any graph, and everyone resumes once the cause ends, with no deadlock on the graph's cycles."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from comms.payloads import NeighbourState, Status
from flightapp.app.controller import FormationController
from flightapp.app.cycle import ControlCycle
from flightapp.app.holds import BEAT_MOD, SwarmHolds
from flightapp.app.sensing import OwnState
from flightapp.config import load_geofence, load_scenario
from flightapp.safety.monitor import Action, SafetyMonitor

ROOT = Path(__file__).resolve().parents[1]
DT = 0.01
TTL = 0.3
Z = np.zeros(3)


def state(origin: int = 0, beat: int = 0, status: Status = Status.FLYING) -> NeighbourState:
    return NeighbourState(Z, Z, Z, Z, status, 0.0, origin, beat)


def simulate(edges: list[tuple[int, int]], causes, seconds: float) -> dict[int, list[bool]]:
    """Drones that stop while they have a cause or hear of a hold in force; each hears its
    neighbours' previous-period messages. Returns who was stopped, period by period."""
    ids = sorted({d for e in edges for d in e})
    nbrs = {d: [b if a == d else a for a, b in edges if d in (a, b)] for d in ids}
    holds = {d: SwarmHolds(d, TTL) for d in ids}
    sent = {d: state() for d in ids}
    stopped: dict[int, list[bool]] = {d: [] for d in ids}
    for k in range(int(seconds / DT)):
        t = k * DT
        new = {}
        for d in ids:
            holds[d].observe([sent[j] for j in nbrs[d]], t)
            own = causes(d, t)
            stopped[d].append(own or bool(holds[d].in_force(t)))
            new[d] = state(*holds[d].claim(own, t))
        sent = new
    return stopped


# A ring of six with two chords: cycles of three, four and six.
RING = [(1, 2), (2, 3), (3, 4), (4, 5), (5, 6), (6, 1), (1, 4), (2, 5)]


def first(flags: list[bool], value: bool, after_s: float) -> float:
    k0 = round(after_s / DT)
    return next(k for k in range(k0, len(flags)) if flags[k] is value) * DT - after_s


def test_one_origin_stops_every_drone_and_all_resume_after_it() -> None:
    stopped = simulate(RING, lambda d, t: d == 1 and 1.0 <= t < 3.0, 6.0)
    for d, flags in stopped.items():
        assert first(flags, True, 1.0) <= 3 * DT  # at most three hops from drone 1
        assert all(flags[int(1.1 / DT) : int(3.0 / DT)]), d  # held throughout
        assert first(flags, False, 3.0) <= TTL + 4 * DT, d  # the hold ended everywhere
        assert not any(flags[int((3.0 + TTL + 0.1) / DT) :]), d  # and nobody kept it alive


def test_overlapping_holds_keep_the_swarm_stopped_until_the_last_ends() -> None:
    def causes(d: int, t: float) -> bool:
        return (d == 1 and 1.0 <= t < 3.0) or (d == 4 and 2.0 <= t < 5.0)

    stopped = simulate(RING, causes, 7.0)
    for d, flags in stopped.items():
        # Forwarders take the two holds in turn: neither lapses while its origin beats.
        assert all(flags[int(1.1 / DT) : int(5.0 / DT)]), d
        assert not any(flags[int((5.0 + TTL + 0.1) / DT) :]), d


def test_a_beat_that_does_not_advance_is_not_a_hold() -> None:
    h = SwarmHolds(own_id=3, ttl_s=TTL)
    h.observe([state(1, BEAT_MOD - 1)], 0.0)
    h.observe([state(1, 0)], 0.1)  # wrapped round: newer
    h.observe([state(1, 0)], 0.35)  # the same beat, forwarded again by another drone
    assert h.in_force(0.39) == [1]
    assert h.in_force(0.41) == []  # 0.31 s since the beat last advanced
    h.observe([state(1, 0), state(3, 9)], 0.5)  # the old beat echoing back; our own hold
    assert h.in_force(0.5) == [] and h.claim(False, 0.5) == (0, 0)
    h.observe([state(1, 5)], 1.0)  # drone 1 stopped again
    assert h.in_force(1.0) == [1] and h.claim(False, 1.0) == (1, 5)  # forwarded unchanged
    # Our own beat is our clock in ms, so it keeps advancing across an app restart.
    assert h.claim(True, 1000.0) == (3, 1_000_000)
    assert h.claim(True, 1000.0) == (3, 1_000_001)  # two periods in one ms still advance
    assert SwarmHolds(3, TTL).claim(True, 1000.5) == (3, 1_000_500)


def cycle_for(drone: int) -> tuple[ControlCycle, OwnState]:
    scenario = load_scenario(ROOT / "deploy" / "scenarios" / "p1.yaml")
    safety = load_geofence(ROOT / "deploy" / "geofence.yaml")
    c, v, f = scenario.spec.control, scenario.vehicle, scenario.formation
    controller = FormationController(f, drone, c, v, policy=None)
    target = controller.target(0.0)
    controller.reset(target, Z)
    return ControlCycle(controller, SafetyMonitor(safety, DT), drone, DT), OwnState(
        target, Z.copy(), 0.0, 0.0, Z.copy()
    )


def run_cycle(cycle: ControlCycle, own: OwnState, hub: NeighbourState, seconds: float):
    result = None
    for k in range(int(seconds / DT)):
        t = 100.0 + k * DT
        hub = NeighbourState(hub.eta_m, Z, Z, Z, hub.status, t, hub.hold_origin, k + 1)
        result = cycle.step(t, k * DT, own, {1: hub}, [], 0.0)
    assert result is not None
    return result


def test_a_follower_of_a_waiting_hub_holds_and_forwards_its_hold() -> None:
    """p1's drone 3 hears only drone 1. Drone 1 waiting for drone 2 (its own neighbour) is
    the origin of a hold: drone 3 stops too, WAITING, and forwards drone 1's beat."""
    cycle, own = cycle_for(3)
    hub_pos = np.array([0.0, 1.5, 2.0])
    waiting = NeighbourState(hub_pos, Z, Z, Z, Status.WAITING, 0.0, 1, 0)
    r = run_cycle(cycle, own, waiting, 1.0)
    assert r.action in (Action.BRAKE, Action.HOLD)
    assert (r.publish.status, r.publish.hold_origin) == (Status.WAITING, 1)
    assert cycle.safety.events[0].detail == "waiting for hold of 1"

    # The hub stopped by its own cause (the fence): drone 3 becomes an origin itself.
    cycle, own = cycle_for(3)
    r = run_cycle(cycle, own, NeighbourState(hub_pos, Z, Z, Z, Status.HOLDING, 0.0), 1.0)
    assert (r.publish.status, r.publish.hold_origin) == (Status.WAITING, 3)
    assert r.publish.hold_beat > 0

    # A hub flying with no hold: the formation goes on.
    cycle, own = cycle_for(3)
    r = run_cycle(cycle, own, NeighbourState(hub_pos, Z, Z, Z, Status.FLYING, 0.0), 1.0)
    assert r.action is Action.FLY and (r.publish.status, r.publish.hold_origin) == (
        Status.FLYING,
        0,
    )
