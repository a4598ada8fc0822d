"""The neighbour table refuses states no drone of the swarm can be in (issue 13, class 1).

Each refusal is counted under its own reason, logged once per neighbour and reason, and
leaves the table as it was; a neighbour refused ``refusals_to_stale`` times in a row counts
as stale until it sends a plausible state again; the flight app builds the limits from its
own geofence; and a seeded fuzz of hostile payloads keeps every promise at once.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import math
import random
import re
import struct
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from comms import keys, payloads
from comms.link import NeighbourLink
from comms.payloads import NeighbourState, Status
from comms.table import (
    PLAUSIBILITY_REASONS,
    LinkLimits,
    NeighbourTable,
    Plausibility,
)
from flightapp.app.flight import neighbour_plausibility
from flightapp.config import load_geofence
from tests.rehearsing import fence_file

ROOT = Path(__file__).resolve().parents[1]
MEMBERS = frozenset({1, 2, 3, 4})  # drone 1 listens to 2 and 3; 4 is only a member
LIMITS = LinkLimits(stale_after_s=0.3, future_tolerance_s=0.05)
# deploy/geofence.yaml's fence and envelope: box ±4 m, floor 0, ceiling 3.5 m, 3 m/s, 2 g.
# With the default margin (1 m) and factors (3, 2, 5): |x|, |y| <= 5, -1 <= z <= 4.5,
# |v| <= 9 m/s, |u| <= 39.2 m/s², |z3| <= 98 m/s².
LAB = Plausibility(
    fence_xy=((-4.0, -4.0), (4.0, -4.0), (4.0, 4.0), (-4.0, 4.0)),
    floor_m=0.0,
    ceiling_m=3.5,
    speed_max_m_s=3.0,
    accel_max_m_s2=19.6,
)
T0 = 1000.0
Z3 = np.zeros(3)


def table(plausibility: Plausibility | None = LAB) -> NeighbourTable:
    return NeighbourTable(1, MEMBERS, frozenset({2, 3}), LIMITS, plausibility)


def state(**changes: Any) -> NeighbourState:
    """A plausible state of a drone flying at 1 m, stamped at T0, with ``changes``."""
    base = NeighbourState(
        np.array([1.0, -2.0, 1.0]),
        np.array([0.5, 0.2, 0.0]),
        np.array([0.1, 0.0, -0.3]),
        np.array([0.01, 0.02, 0.0]),
        Status.FLYING,
        T0,
    )
    return dataclasses.replace(base, **{k: _array(v) for k, v in changes.items()})


def _array(v: Any) -> Any:
    return np.array(v, dtype=np.float64) if isinstance(v, tuple) else v


def msg(s: NeighbourState, seq: int, t_send: float = T0, sender: int = 2) -> bytes:
    return payloads.encode(s, sender, seq, t_send)


def warnings_of(caplog: pytest.LogCaptureFixture) -> list[str]:
    return [
        r.getMessage()
        for r in caplog.records
        if r.name == "comms.table" and r.levelno == logging.WARNING
    ]


REFUSED_LINE = re.compile(r"neighbour (\d+): state refused as implausible \((\w+): ")
STALE_LINE = re.compile(r"neighbour (\d+): \d+ implausible states in a row")


def logged(caplog: pytest.LogCaptureFixture) -> tuple[list[str], list[str]]:
    """The refusals logged, as "reason@neighbour", and the neighbours logged as stale."""
    refused, stale = [], []
    for line in warnings_of(caplog):
        if m := REFUSED_LINE.match(line):
            refused.append(f"{m[2]}@{m[1]}")
        elif m := STALE_LINE.match(line):
            stale.append(m[1])
        else:
            raise AssertionError(line)
    return refused, stale


def primed(caplog: pytest.LogCaptureFixture) -> NeighbourTable:
    """A table holding one plausible state of neighbour 2, logs captured from here on."""
    caplog.set_level(logging.WARNING, logger="comms.table")
    t = table()
    assert t.offer(msg(state(), 0), 2, T0)
    return t


# --- each reason: counted, logged once per neighbour, the table untouched ---------------------

REFUSED = [
    # outside the fence (margin 1 m beyond the ±4 m box, floor 0, ceiling 3.5 m)
    ("outside_fence", {"eta_m": (3e38, 0.0, 1.0)}),  # the probe's
    ("outside_fence", {"eta_m": (-3e38, -3e38, -3e38)}),
    ("outside_fence", {"eta_m": (5.01, 0.0, 1.0)}),  # just beyond the margin
    ("outside_fence", {"eta_m": (0.0, -5.01, 1.0)}),
    ("outside_fence", {"eta_m": (0.0, 0.0, -1.01)}),  # below the floor
    ("outside_fence", {"eta_m": (0.0, 0.0, 4.51)}),  # above the ceiling
    ("outside_fence", {"eta_m": (1e6, 1e6, 1.0)}),
    # speed beyond 3 × 3 m/s
    ("speed", {"eta_dot_m_s": (9.01, 0.0, 0.0)}),
    ("speed", {"eta_dot_m_s": (6.0, 6.0, 6.0)}),  # each part below, the norm 10.4
    ("speed", {"eta_dot_m_s": (0.0, 0.0, -1e30)}),
    ("speed", {"eta_dot_m_s": (3e38, 3e38, 3e38)}),  # squares still finite in float64
    # |u| beyond 2 × 19.6 m/s²
    ("accel", {"u_m_s2": (0.0, 0.0, 39.3)}),
    ("accel", {"u_m_s2": (-30.0, 30.0, 0.0)}),
    ("accel", {"u_m_s2": (1e38, 0.0, 0.0)}),
    # |z3| beyond 5 × 19.6 m/s²
    ("disturbance", {"z3": (98.5, 0.0, 0.0)}),
    ("disturbance", {"z3": (-1e20, 1e20, 0.0)}),
    # state time not within [send − 0.3 s, send + 0.05 s]
    ("state_time", {"t_state_s": T0 + 1e9}),  # the probe's
    ("state_time", {"t_state_s": T0 - 1e9}),
    ("state_time", {"t_state_s": T0 + 0.06}),
    ("state_time", {"t_state_s": T0 - 0.31}),
    ("state_time", {"t_state_s": 0.0}),
    ("state_time", {"t_state_s": -1e300}),
    # a hold whose origin is not a member (0 is none)
    ("hold_origin", {"hold_origin": 9, "hold_beat": 4}),  # the probe's
    ("hold_origin", {"hold_origin": 65535}),
    ("hold_origin", {"hold_origin": 5, "status": Status.WAITING}),
]


@pytest.mark.parametrize(("reason", "changes"), REFUSED)
def test_an_implausible_state_is_counted_logged_once_and_changes_nothing(
    caplog: pytest.LogCaptureFixture, reason: str, changes: dict[str, Any]
) -> None:
    t = primed(caplog)
    before, counters = dict(t.entries), dict(t.counters)
    bad = state(**changes)
    for k in range(1, 3):  # twice (newer sequence numbers): counted twice, logged once
        assert not t.offer(msg(bad, k), 2, T0 + 0.001)
    assert t.counters[f"rejected_{reason}"] == 2
    assert dict(t.counters) == counters | {f"rejected_{reason}": 2}  # nothing else counted
    assert t.entries == before and t.entries[2] is before[2]
    assert t.last_sender == 2 and t.distrusted == set()
    [line] = warnings_of(caplog)
    assert line.startswith(f"neighbour 2: state refused as implausible ({reason}: ")
    assert f"rejected_{reason}" in line


ACCEPTED = [
    {"eta_m": (4.99, 0.0, 1.0)},  # within the margin outside the fence
    {"eta_m": (0.0, -4.99, 1.0)},
    {"eta_m": (4.9, 4.9, 1.0)},  # near a corner: the hull's edges pushed out, not rounded
    {"eta_m": (0.0, 0.0, -0.99)},  # on the pad, its estimate a little below the floor
    {"eta_m": (0.0, 0.0, 4.49)},
    {"eta_dot_m_s": (8.99, 0.0, 0.0)},
    {"eta_dot_m_s": (0.0, 0.0, -8.3)},  # a fall from the ceiling
    {"u_m_s2": (0.0, 0.0, 39.1)},
    {"z3": (0.0, -97.0, 0.0)},
    {"t_state_s": T0 - 0.29},  # estimated up to stale_after_s before it was sent
    {"t_state_s": T0 + 0.04},  # a little after (clock offset within tolerance)
    {"hold_origin": 1, "hold_beat": 7},  # a hold this drone called, forwarded back
    {"hold_origin": 4, "status": Status.WAITING},  # of a member that is not a neighbour
    {"hold_origin": 2, "status": Status.HOLDING},
]


@pytest.mark.parametrize("changes", ACCEPTED)
def test_a_plausible_state_at_the_edge_is_accepted(
    caplog: pytest.LogCaptureFixture, changes: dict[str, Any]
) -> None:
    t = primed(caplog)
    good = state(**changes)
    assert t.offer(msg(good, 1), 2, T0 + 0.001)
    assert t.counters["accepted"] == 2
    assert not [k for k in t.counters if k.startswith("rejected_")]
    assert t.entries[2].header.seq == 1
    np.testing.assert_allclose(t.entries[2].state.eta_m, good.eta_m, rtol=1e-6)
    assert warnings_of(caplog) == []


def test_each_neighbour_and_reason_is_logged_once(caplog: pytest.LogCaptureFixture) -> None:
    t = primed(caplog)
    far = state(eta_m=(50.0, 0.0, 1.0))
    fast = state(eta_dot_m_s=(20.0, 0.0, 0.0))
    for k in range(1, 21):
        for sender in (2, 3):
            bad = far if k % 2 else fast
            assert not t.offer(msg(bad, k, T0, sender), sender, T0)
    assert t.counters["rejected_outside_fence"] == 20 and t.counters["rejected_speed"] == 20
    refused, stale = logged(caplog)
    assert sorted(refused) == ["outside_fence@2", "outside_fence@3", "speed@2", "speed@3"]
    assert sorted(stale) == ["2", "3"]  # and each went stale, logged once
    assert t.entries[2].header.seq == 0 and 3 not in t.entries


def test_the_log_line_says_what_was_wrong(caplog: pytest.LogCaptureFixture) -> None:
    t = primed(caplog)
    assert not t.offer(msg(state(eta_m=(3e38, 0.0, 1.0)), 1), 2, T0)
    assert not t.offer(msg(state(t_state_s=T0 + 1e9), 2), 2, T0)
    assert not t.offer(msg(state(hold_origin=9), 3), 2, T0)
    fence, when, origin = [line for line in warnings_of(caplog) if "refused" in line]
    assert "position (3e+38, 0, 1) m is 3e+38 m outside the fence (margin 1 m)" in fence
    assert "state time 1e+09 s, sent at 1000 s" in when
    assert "hold origin 9 is not a member of [1, 2, 3, 4]" in origin


def test_a_replayed_or_malformed_message_is_refused_before_plausibility() -> None:
    """One reason per message: a replay of an implausible state is a replay."""
    t = table()
    assert t.offer(msg(state(), 5), 2, T0)
    assert not t.offer(msg(state(eta_m=(1e9, 0.0, 0.0)), 5), 2, T0)
    assert not t.offer(msg(state(eta_m=(1e9, 0.0, 0.0)), 6, sender=3), 2, T0)
    assert t.counters["rejected_replay"] == 1 and t.counters["rejected_key_mismatch"] == 1
    assert "rejected_outside_fence" not in t.counters and t.refused_in_row == {}


def test_without_limits_the_table_checks_only_the_message() -> None:
    """The default (tests, the stand-alone peer) refuses nothing it did not refuse before."""
    t = table(plausibility=None)
    wild = state(eta_m=(3e38, 0.0, 1.0), t_state_s=T0 + 1e9, hold_origin=9)
    assert t.offer(msg(wild, 0), 2, T0)
    assert t.counters == {"accepted": 1}


def test_a_fence_without_a_box_and_a_non_convex_one() -> None:
    """An L-shaped fence is checked as its convex hull: the notch is not refused, beyond
    the hull is; with no horizontal fence only the floor and ceiling count."""
    corners = ((0.0, 0.0), (6.0, 0.0), (6.0, 2.0), (2.0, 2.0), (2.0, 6.0), (0.0, 6.0))
    ell = Plausibility(fence_xy=corners, ceiling_m=3.0)
    t = table(ell)
    assert t.offer(msg(state(eta_m=(4.0, 4.0, 1.0)), 0), 2, T0)  # in the notch
    assert t.offer(msg(state(eta_m=(6.9, 0.0, 1.0)), 1), 2, T0)
    assert not t.offer(msg(state(eta_m=(6.5, 6.5, 1.0)), 2), 2, T0)  # 3.5 m beyond (6,2)-(2,6)
    assert not t.offer(msg(state(eta_m=(-1.1, 3.0, 1.0)), 3), 2, T0)
    assert t.counters["rejected_outside_fence"] == 2
    room = table(Plausibility(floor_m=0.0, ceiling_m=3.0))
    assert room.offer(msg(state(eta_m=(1e30, -1e30, 3.9)), 0), 2, T0)
    assert not room.offer(msg(state(eta_m=(0.0, 0.0, 4.1)), 1), 2, T0)


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"fence_margin_m": -0.1}, "fence_margin_m"),
        ({"fence_margin_m": math.inf}, "fence_margin_m"),
        ({"speed_factor": 0.5}, "speed_factor"),
        ({"accel_factor": math.nan}, "accel_factor"),
        ({"speed_max_m_s": 0.0}, "speed_max_m_s"),
        ({"accel_max_m_s2": math.nan}, "accel_max_m_s2"),
        ({"floor_m": 3.0, "ceiling_m": 1.0}, "floor_m"),
        ({"floor_m": math.nan}, "floor_m"),
        ({"refusals_to_stale": 0}, "refusals_to_stale"),
        ({"fence_xy": ((0.0, 0.0), (1.0, 1.0), (2.0, 2.0))}, "not on one line"),
        ({"fence_xy": ((0.0, 0.0), (1.0, 0.0), (math.inf, 1.0))}, "finite"),
    ],
)
def test_limits_that_cannot_be_checked_are_refused_when_built(
    changes: dict[str, Any], match: str
) -> None:
    with pytest.raises(ValueError, match=match):
        Plausibility(**changes)


# --- refused repeatedly: stale ----------------------------------------------------------------


def test_a_neighbour_refused_k_times_in_a_row_is_stale_until_it_is_plausible(
    caplog: pytest.LogCaptureFixture,
) -> None:
    t = primed(caplog)
    assert t.offer(msg(state(), 0, sender=3), 3, T0)
    bad = state(eta_m=(0.0, 0.0, 1e3))
    k = LAB.refusals_to_stale
    for i in range(1, k):
        assert not t.offer(msg(bad, i), 2, T0)
    assert t.stale(T0 + 0.05) == [] and t.distrusted == set()  # still its last good state
    assert not t.offer(msg(bad, k), 2, T0)
    assert t.stale(T0 + 0.05) == [2] and sorted(t.fresh(T0 + 0.05)) == [3]
    assert t.counters["implausible_stale"] == 1
    assert not t.offer(msg(bad, k + 1), 2, T0)  # still stale, not counted again
    assert t.counters["implausible_stale"] == 1
    assert t.entries[2].header.seq == 0  # the last plausible one, kept for the replay check
    assert not t.offer(msg(state(), 0), 2, T0 + 0.02)  # a replay of it does not clear it
    assert t.stale(T0 + 0.05) == [2]
    assert t.offer(msg(state(t_state_s=T0 + 0.03), k + 2, T0 + 0.03), 2, T0 + 0.03)
    assert t.stale(T0 + 0.05) == [] and t.counters["implausible_recovered"] == 1
    assert sum("in a row" in line for line in warnings_of(caplog)) == 1


def test_a_plausible_state_between_refusals_starts_the_count_again() -> None:
    t = table()
    bad, seq = state(u_m_s2=(100.0, 0.0, 0.0)), iter(range(100))
    for _ in range(3):
        for _ in range(LAB.refusals_to_stale - 1):
            assert not t.offer(msg(bad, next(seq)), 2, T0)
        assert t.offer(msg(state(), next(seq)), 2, T0)
    assert t.counters["rejected_accel"] == 3 * (LAB.refusals_to_stale - 1)
    assert t.distrusted == set() and t.stale(T0) == [3]  # 3: never heard from


def test_the_link_reports_a_distrusted_neighbour_as_missing() -> None:
    """What the app's cycle sees: ``missing()`` is the stale list it holds, then lands, for."""
    clock = [T0]
    link = NeighbourLink(None, "lab", table(), clock=lambda: clock[0])  # type: ignore[arg-type]
    link.present |= {2, 3}
    for sender in (2, 3):
        link._on_state(msg(state(), 0, sender=sender), keys.state_key("lab", sender), T0)
    assert link.missing() == []
    for i in range(1, LAB.refusals_to_stale + 1):
        link._on_state(msg(state(hold_origin=77), i), keys.state_key("lab", 2), T0)
    assert link.missing() == [2] and sorted(link.neighbours()) == [3]
    assert link.rejections == {"rejected_hold_origin": LAB.refusals_to_stale}


# --- the flight app passes its own fence ------------------------------------------------------


def test_the_app_builds_the_limits_from_its_geofence(tmp_path: Path) -> None:
    lab = neighbour_plausibility(load_geofence(ROOT / "deploy" / "geofence.yaml"))
    assert lab == LAB  # the lab's box, floor, ceiling and envelope; default margins
    assert lab.box_m == (-5.0, 5.0, -5.0, 5.0, -1.0, 4.5) and lab.oblique == ()  # a box
    path = fence_file(
        tmp_path,
        ("box: {x_m: [-4.0, 4.0], y_m: [-4.0, 4.0]}", ""),
        ("# polygon_m: [[-4, -4], [4, -4], [4, 4]", "polygon_m: [[-4, -4], [10, -4], [10, 4]"),
        ("speed_max_m_s: 3.0", "speed_max_m_s: 2.0"),
    )
    wide = neighbour_plausibility(load_geofence(path))
    assert wide.fence_xy == ((-4.0, -4.0), (10.0, -4.0), (10.0, 4.0), (-4.0, 4.0))
    assert wide.speed_max_m_s == 2.0
    t = table(wide)
    assert t.offer(msg(state(eta_m=(10.5, 0.0, 1.0)), 0), 2, T0)
    assert not t.offer(msg(state(eta_m=(11.5, 0.0, 1.0)), 1), 2, T0)
    assert not t.offer(msg(state(eta_dot_m_s=(6.5, 0.0, 0.0)), 2), 2, T0)
    assert t.counters["rejected_outside_fence"] == 1 and t.counters["rejected_speed"] == 1


def test_the_flight_app_refuses_an_implausible_neighbour_at_the_barrier(tmp_path: Path) -> None:
    """The app itself: its table has its fence, and a neighbour at 3·10³⁸ m is counted,
    never seen, and does not pass the start barrier."""
    from tests import test_app_lifecycle as life

    cfg = life.config(tmp_path, n=2)

    async def script(app: Any, _: Any) -> None:
        await life.phase(app, "barrier", 0.5)
        assert app._link.table.plausibility == neighbour_plausibility(cfg.safety)
        app._link.present.add(2)  # its liveliness token is there
        now, key = app.clock(), keys.state_key(cfg.swarm, 2)
        for i in range(5):
            bad = state(eta_m=(3e38, 0.0, 1.0), t_state_s=now)
            app._link._on_state(msg(bad, i, now), key, now)
        await asyncio.sleep(1.0)
        app.stop.set()

    out = life.fly(cfg, life.fake(cfg), script)
    assert out.code == 0
    assert out.detail("barrier") == "waiting for neighbours [2]"
    assert out.phases == ["health", "barrier", "stopping", "done"], out.lifecycle
    [counters] = out.log.topics["/counters"]
    table_counts = counters["table"]
    assert table_counts["rejected_outside_fence"] == 5
    assert table_counts["implausible_stale"] == 1
    assert "accepted" not in table_counts
    life.assert_never_armed(out)


# --- a seeded fuzz of hostile payloads --------------------------------------------------------

VALUES = [math.inf, -math.inf, math.nan, 3e38, -3e38, 1e30, -1e9, 1e6, -50.0, 0.0, 5.2, 1e-40]
STATE_AT = 18  # the body after the 18-byte header (comms/payloads.py)


def plausible(s: NeighbourState, t_send: float) -> bool:
    """An oracle written apart from the table's: numpy norms on the lab's numbers."""
    x, y, z = s.eta_m
    return bool(
        abs(x) <= 5.0
        and abs(y) <= 5.0
        and -1.0 <= z <= 4.5
        and np.linalg.norm(s.eta_dot_m_s) <= 9.0 * (1 + 1e-9)
        and np.linalg.norm(s.u_m_s2) <= 39.2 * (1 + 1e-9)
        and np.linalg.norm(s.z3) <= 98.0 * (1 + 1e-9)
        and t_send - 0.3 <= s.t_state_s <= t_send + 0.05
        and (s.hold_origin == 0 or s.hold_origin in MEMBERS)
    )


def random_state(rng: random.Random, t: float) -> NeighbourState:
    def vec(scale: float) -> Any:
        return np.array([rng.uniform(-scale, scale) for _ in range(3)])

    return NeighbourState(
        np.array([rng.uniform(-4, 4), rng.uniform(-4, 4), rng.uniform(0, 3.5)]),
        vec(3.0),
        vec(19.0),
        vec(5.0),
        rng.choice(list(Status)),
        t - rng.uniform(0.0, 0.02),
        rng.choice([0, 0, 1, 2, 3, 4]),
        rng.randrange(1 << 32),
    )


def mutate(rng: random.Random, data: bytes, t: float) -> tuple[bytes, bool]:
    """A hostile variant of a valid message; True if only its numbers were changed (the
    header, length and status still valid)."""
    buf = bytearray(data)
    kind = rng.randrange(8)
    if kind <= 2:  # numbers: a vector part, the state time, the hold origin
        for _ in range(rng.randint(1, 3)):
            field = rng.randrange(14)
            if field < 12:
                value = rng.choice(VALUES) if rng.random() < 0.5 else rng.uniform(-60, 60)
                struct.pack_into("<f", buf, STATE_AT + 4 * field, value)
            elif field == 12:
                dt = rng.choice([1e9, -1e9, 0.04, 0.06, -0.29, -0.31, math.nan, -math.inf])
                struct.pack_into("<d", buf, STATE_AT + 49, t + dt)
            else:
                struct.pack_into("<H", buf, STATE_AT + 57, rng.randrange(65536))
        return bytes(buf), True
    if kind == 3:  # bit flips anywhere
        for _ in range(rng.randint(1, 8)):
            buf[rng.randrange(len(buf))] ^= 1 << rng.randrange(8)
        return bytes(buf), False
    if kind == 4:  # truncated or extended
        cut = rng.randrange(len(buf) + 10)
        return (bytes(buf[:cut]) + bytes(rng.randrange(256) for _ in range(cut - len(buf)))), False
    if kind == 5:  # random bytes
        return bytes(rng.randrange(256) for _ in range(rng.randrange(100))), False
    if kind == 6:  # the status byte or the header's send time
        if rng.random() < 0.5:
            buf[STATE_AT + 48] = rng.randrange(256)
        else:
            struct.pack_into("<d", buf, 10, t + rng.choice([1e9, -1e9, math.nan, 0.2]))
        return bytes(buf), False
    return data, True  # unchanged: plausible


def test_fuzzed_neighbour_payloads_are_accepted_plausible_or_refused_once(
    caplog: pytest.LogCaptureFixture,
) -> None:
    caplog.set_level(logging.WARNING, logger="comms.table")
    rng = random.Random(13)
    t = table()
    seqs = {2: 0, 3: 0}
    n = 4000
    accepted_clean = 0
    for i in range(n):
        now = T0 + 0.01 * i
        sender = rng.choice([2, 3])
        seqs[sender] += 1
        data = msg(random_state(rng, now), seqs[sender], now, sender)
        hostile, numbers_only = mutate(rng, data, now)
        key = sender if rng.random() < 0.95 else rng.choice([1, 2, 3, 4, None])
        before, counts = dict(t.entries), dict(t.counters)
        ok = t.offer(hostile, key, now + 0.001)
        changed = {
            k: t.counters[k] - counts.get(k, 0)
            for k in t.counters
            if (k == "accepted" or k.startswith("rejected_")) and t.counters[k] != counts.get(k, 0)
        }
        assert len(changed) == 1 and next(iter(changed.values())) == 1, (i, changed)
        if ok:
            assert changed == {"accepted": 1}
            entry = t.entries[sender]
            assert entry.header == payloads.decode(hostile)[0]  # this message's (bits may flip)
            assert plausible(entry.state, entry.header.t_send_s), (i, entry)
            assert {j: e for j, e in t.entries.items() if j != sender} == {
                j: e for j, e in before.items() if j != sender
            }
        else:
            assert t.entries == before, i
            reason = next(iter(changed))
            assert reason.startswith("rejected_")
            # A well-formed message from its own key is refused only if it is implausible.
            if numbers_only and key == sender and reason != "rejected_nonfinite":
                _, body = payloads.decode(hostile)
                assert reason[len("rejected_") :] in PLAUSIBILITY_REASONS, (i, reason)
                assert isinstance(body, NeighbourState) and not plausible(body, now), (i, body)
        if numbers_only and key == sender and ok:
            accepted_clean += 1
    offered = t.counters["accepted"] + sum(
        v for k, v in t.counters.items() if k.startswith("rejected_")
    )
    assert offered == n
    assert all(plausible(e.state, e.header.t_send_s) for e in t.entries.values())
    # Every class of refusal was reached, and most untouched messages got through.
    reached = {k[len("rejected_") :] for k in t.counters if k.startswith("rejected_")}
    assert set(PLAUSIBILITY_REASONS) <= reached
    assert {"short", "length", "nonfinite", "key_mismatch", "status"} <= reached
    assert accepted_clean > n // 10
    # Logged once per neighbour and reason, and once per neighbour when it went stale.
    refused, stale = logged(caplog)
    assert sorted(refused) == sorted(f"{r}@{j}" for r in PLAUSIBILITY_REASONS for j in (2, 3))
    assert sorted(stale) == ["2", "3"]
