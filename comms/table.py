"""The latest-value table of neighbour states, and every reason a message is refused.

Pure logic with the clock passed in: :class:`comms.link.NeighbourLink` feeds it from Zenoh,
tests feed it bytes directly. A message is accepted only if it decodes, is a STATE of this
build's version, was published on its sender's own key, comes from a drone of the graph that
this drone listens to, is newer than the last one from that sender, and is not stamped in the
future. Everything else is counted under its reason and leaves the table untouched.

**Plausibility.** Given a :class:`Plausibility` (the flight app builds one from its geofence
and envelope), the table also refuses a state that no drone of the swarm can be in, each
reason counted as ``rejected_<reason>`` and logged once per neighbour and reason:

- ``hold_origin``: a swarm hold whose origin is not a member of the graph (0, none, is fine);
- ``state_time``: a state time more than ``stale_after_s`` before its send time or more than
  ``future_tolerance_s`` after it (:class:`LinkLimits`: the link's own tolerances);
- ``outside_fence``: a position more than ``fence_margin_m`` (default
  :data:`FENCE_MARGIN_M` = 1 m) outside the fence: outside the convex hull of its polygon,
  below its floor or above its ceiling (a drone's own monitor keeps it 0.3 m inside, so
  a metre out is a drone beyond its fence failsafe or a wrong number);
- ``speed``: |η̇| above ``speed_factor`` (:data:`SPEED_FACTOR` = 3) × the envelope's speed
  (3 m/s → 9 m/s: PX4's own 5 m/s cruise, a fall from a 3.5 m ceiling);
- ``accel``: |u| above ``accel_factor`` (:data:`ACCEL_FACTOR` = 2) × the envelope's
  acceleration (the monitor clips u to it; 2 g → 4 g);
- ``disturbance``: |z3| above ``disturbance_factor`` (:data:`DISTURBANCE_FACTOR` = 5) × the
  envelope's acceleration (the observer's transients, 2 g → 10 g).

Non-finite numbers never get this far (``rejected_nonfinite``, :mod:`comms.payloads`). A
neighbour refused ``refusals_to_stale`` (:data:`REFUSALS_TO_STALE` = 3) times in a row, with
no plausible state between, counts as stale at once (:meth:`NeighbourTable.stale`; the app
holds, then lands, as for a silent one) until it sends a plausible state again; its last
accepted entry is kept, so replays of it are still refused. The checks run on plain floats,
about a microsecond a state on the reference machine (``bench/bench_plausibility.py``).
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from dataclasses import dataclass, field

from comms import payloads
from comms.payloads import Header, Kind, NeighbourState, PayloadError

log = logging.getLogger(__name__)

SEQ_HALF = 1 << 31
FENCE_MARGIN_M = 1.0
SPEED_FACTOR = 3.0
ACCEL_FACTOR = 2.0
DISTURBANCE_FACTOR = 5.0
REFUSALS_TO_STALE = 3
PLAUSIBILITY_REASONS = (
    "hold_origin",
    "state_time",
    "outside_fence",
    "speed",
    "accel",
    "disturbance",
)


@dataclass(frozen=True)
class LinkLimits:
    """``stale_after_s``: a neighbour older than this is stale; ``future_tolerance_s``: how far
    ahead of the receiver's clock a send time may be (clock offset between drones)."""

    stale_after_s: float = 0.2
    future_tolerance_s: float = 0.05

    def __post_init__(self) -> None:
        if not self.stale_after_s > 0.0:
            raise ValueError(f"stale_after_s {self.stale_after_s}: must be > 0")
        if not self.future_tolerance_s >= 0.0:
            raise ValueError(f"future_tolerance_s {self.future_tolerance_s}: must be >= 0")


Plane = tuple[float, float, float]  # (nx, ny, c): outside by more than the margin if n·q < c
_NO_BOX = (-math.inf, math.inf, -math.inf, math.inf)


@dataclass(frozen=True)
class Plausibility:
    """What a neighbour's state must satisfy to be believed (see the module docstring).

    ``fence_xy``: the fence polygon's vertices (x, y) in metres, any winding, checked as its
    convex hull (which holds the polygon: never refuses a drone inside a non-convex fence);
    ``()``: no horizontal fence. ``floor_m`` / ``ceiling_m``: the vertical fence (±inf: none).
    ``speed_max_m_s`` / ``accel_max_m_s2``: the flight envelope (inf: unbounded). Every
    number is checked here, so a bad one fails when the table is built, not per message."""

    fence_xy: tuple[tuple[float, float], ...] = ()
    floor_m: float = -math.inf
    ceiling_m: float = math.inf
    fence_margin_m: float = FENCE_MARGIN_M
    speed_max_m_s: float = math.inf
    speed_factor: float = SPEED_FACTOR
    accel_max_m_s2: float = math.inf
    accel_factor: float = ACCEL_FACTOR
    disturbance_factor: float = DISTURBANCE_FACTOR
    refusals_to_stale: int = REFUSALS_TO_STALE
    # Derived, margins included: the hull's bounding box (x, y, z ranges, ±inf where there
    # is no fence), which holds its edges along an axis, and its other edges as half-planes.
    box_m: tuple[float, float, float, float, float, float] = field(
        init=False, repr=False, compare=False
    )
    oblique: tuple[Plane, ...] = field(init=False, repr=False, compare=False)
    speed2_max: float = field(init=False, repr=False, compare=False)  # squared bounds
    accel2_max: float = field(init=False, repr=False, compare=False)
    disturbance2_max: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in ("fence_margin_m", "speed_factor", "accel_factor", "disturbance_factor"):
            value = getattr(self, name)
            least = 0.0 if name == "fence_margin_m" else 1.0
            if not (math.isfinite(value) and value >= least):
                raise ValueError(f"{name} {value}: must be finite and >= {least:g}")
        for name in ("speed_max_m_s", "accel_max_m_s2"):
            if not getattr(self, name) > 0.0:  # NaN fails too
                raise ValueError(f"{name} {getattr(self, name)}: must be > 0 (inf: unbounded)")
        if not self.floor_m < self.ceiling_m:
            raise ValueError(f"floor_m {self.floor_m} must be below ceiling_m {self.ceiling_m}")
        if isinstance(self.refusals_to_stale, bool) or not (
            isinstance(self.refusals_to_stale, int) and self.refusals_to_stale >= 1
        ):
            raise ValueError(f"refusals_to_stale {self.refusals_to_stale!r}: an integer >= 1")
        m = self.fence_margin_m
        put = object.__setattr__
        xy, planes = _hull(self.fence_xy, m) if self.fence_xy else (_NO_BOX, ())
        put(self, "box_m", (*xy, self.floor_m - m, self.ceiling_m + m))
        put(self, "oblique", planes)
        put(self, "speed2_max", (self.speed_max_m_s * self.speed_factor) ** 2)
        put(self, "accel2_max", (self.accel_max_m_s2 * self.accel_factor) ** 2)
        put(self, "disturbance2_max", (self.accel_max_m_s2 * self.disturbance_factor) ** 2)

    def fence_excess_m(self, x: float, y: float, z: float) -> float:
        """How far ``(x, y, z)`` is beyond the fence's hull pushed out by the margin (> 0:
        refused), for the log line."""
        x_lo, x_hi, y_lo, y_hi, z_lo, z_hi = self.box_m
        worst = max(x_lo - x, x - x_hi, y_lo - y, y - y_hi, z_lo - z, z - z_hi)
        for nx, ny, c in self.oblique:
            worst = max(worst, c - (nx * x + ny * y))
        return worst


def _hull(
    points: tuple[tuple[float, float], ...], margin_m: float
) -> tuple[tuple[float, float, float, float], tuple[Plane, ...]]:
    """The convex hull of ``points`` pushed ``margin_m`` outwards: its bounding box (x_lo,
    x_hi, y_lo, y_hi), and its edges that are not along an axis as half-planes (an edge of
    a convex polygon along an axis lies on its bounding box)."""
    pts = sorted({(float(x), float(y)) for x, y in points})
    if not all(math.isfinite(x) and math.isfinite(y) for x, y in pts):
        raise ValueError("fence_xy: every vertex must be finite")

    def turn(o: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    def chain(seq: list[tuple[float, float]]) -> list[tuple[float, float]]:
        out: list[tuple[float, float]] = []
        for p in seq:
            while len(out) >= 2 and turn(out[-2], out[-1], p) <= 0.0:
                out.pop()
            out.append(p)
        return out[:-1]

    hull = chain(pts) + chain(pts[::-1])  # Andrew's monotone chain: counter-clockwise
    if len(hull) < 3:
        raise ValueError("fence_xy: needs at least 3 vertices that are not on one line")
    planes = []
    for (ax, ay), (bx, by) in zip(hull, hull[1:] + hull[:1], strict=True):
        if ax == bx or ay == by:
            continue
        length = math.hypot(bx - ax, by - ay)
        nx, ny = -(by - ay) / length, (bx - ax) / length  # inward (left of a → b)
        planes.append((nx, ny, nx * ax + ny * ay - margin_m))
    xs, ys = [x for x, _ in hull], [y for _, y in hull]
    box = (min(xs) - margin_m, max(xs) + margin_m, min(ys) - margin_m, max(ys) + margin_m)
    return box, tuple(planes)


@dataclass(frozen=True)
class Entry:
    """The latest accepted state of one neighbour."""

    header: Header
    state: NeighbourState
    t_recv_s: float

    def age_s(self, now_s: float) -> float:
        """Age of the data since its sender published it (synchronised clocks)."""
        return now_s - self.header.t_send_s


def seq_newer(seq: int, last: int) -> bool:
    """``seq`` is after ``last`` in 32-bit wrapping order (RFC 1982 serial numbers)."""
    return 0 < (seq - last) % (1 << 32) < SEQ_HALF


class NeighbourTable:
    """``plausibility``: None checks the message only, as before plausibility existed
    (tests, the stand-alone peer); the flight app always passes its fence and envelope."""

    def __init__(
        self,
        own_id: int,
        members: frozenset[int],
        listens_to: frozenset[int],
        limits: LinkLimits | None = None,
        plausibility: Plausibility | None = None,
    ) -> None:
        if not listens_to <= members:
            raise ValueError(f"neighbours {sorted(listens_to - members)} are not in the graph")
        self.own_id = own_id
        self.members = members
        self.listens_to = listens_to
        self.limits = limits or LinkLimits()
        self.plausibility = plausibility
        self.entries: dict[int, Entry] = {}
        self.counters: Counter[str] = Counter()
        self.last_sender = -1  # sender of the last accepted message
        self.refused_in_row: dict[int, int] = {}  # implausible states since the last good one
        self.distrusted: set[int] = set()  # refused refusals_to_stale times in a row: stale
        self._logged: set[tuple[int, str]] = set()

    def offer(self, data: bytes, key_drone: int | None, t_recv_s: float) -> bool:
        """Take one message received on the key of ``key_drone``; True if it was accepted."""
        reason = self._check(data, key_drone, t_recv_s)
        if reason is not None:
            self.counters[f"rejected_{reason}"] += 1
            return False
        self.counters["accepted"] += 1
        return True

    def _check(self, data: bytes, key_drone: int | None, t_recv_s: float) -> str | None:
        try:
            header, body = payloads.decode(data)
        except PayloadError as exc:
            return exc.reason
        if header.kind is not Kind.STATE or not isinstance(body, NeighbourState):
            return "kind"
        sender = header.sender
        if sender not in self.members:
            return "unknown_sender"
        if sender not in self.listens_to:
            return "not_neighbour"
        if key_drone != sender:
            return "key_mismatch"
        if header.t_send_s > t_recv_s + self.limits.future_tolerance_s:
            return "future"
        last = self.entries.get(sender)
        restart = False
        if last is not None and not seq_newer(header.seq, last.header.seq):
            # A restarted process counts from 0 again but stamps a newer time; a replay
            # carries an old one.
            if header.t_send_s <= last.header.t_send_s:
                return "replay"
            restart = True
        if self.plausibility is not None:
            vectors = payloads.state_floats(data)
            reason = self._implausible(vectors, body, header.t_send_s, self.plausibility)
            if reason is not None:
                self._refused(sender, reason, body, header.t_send_s, self.plausibility)
                return reason
            if self.refused_in_row:
                self._believed(sender)
        if restart:
            self.counters["sequence_restart"] += 1
        self.entries[sender] = Entry(header, body, t_recv_s)
        self.last_sender = sender
        return None

    def _implausible(
        self, vectors: tuple[float, ...], s: NeighbourState, t_send_s: float, p: Plausibility
    ) -> str | None:
        """The first plausibility check that ``s`` (its η, η̇, u, z3 as ``vectors``, 12 plain
        floats) fails, or None. No numpy: this runs for every state of every neighbour,
        ~100 a second each, on a companion computer."""
        if s.hold_origin and s.hold_origin not in self.members:
            return "hold_origin"
        lim = self.limits
        if not (t_send_s - lim.stale_after_s <= s.t_state_s <= t_send_s + lim.future_tolerance_s):
            return "state_time"
        x, y, z, vx, vy, vz, ux, uy, uz, dx, dy, dz = vectors
        x_lo, x_hi, y_lo, y_hi, z_lo, z_hi = p.box_m
        if not (x_lo <= x <= x_hi and y_lo <= y <= y_hi and z_lo <= z <= z_hi):
            return "outside_fence"
        for nx, ny, c in p.oblique:
            if not nx * x + ny * y >= c:
                return "outside_fence"
        if not vx * vx + vy * vy + vz * vz <= p.speed2_max:
            return "speed"
        if not ux * ux + uy * uy + uz * uz <= p.accel2_max:
            return "accel"
        if not dx * dx + dy * dy + dz * dz <= p.disturbance2_max:
            return "disturbance"
        return None

    def _refused(
        self, sender: int, reason: str, s: NeighbourState, t_send_s: float, p: Plausibility
    ) -> None:
        """Count an implausible state towards its sender's distrust; log the first of each
        reason from each neighbour (a faulty drone sends 100 a second)."""
        n = self.refused_in_row.get(sender, 0) + 1
        self.refused_in_row[sender] = n
        if (sender, reason) not in self._logged:
            self._logged.add((sender, reason))
            log.warning(
                "neighbour %d: state refused as implausible (%s: %s); counted as "
                "rejected_%s, logged once per neighbour",
                sender, reason, self._detail(reason, s, t_send_s, p), reason,
            )  # fmt: skip
        if n >= p.refusals_to_stale and sender not in self.distrusted:
            self.distrusted.add(sender)
            self.counters["implausible_stale"] += 1
            if (sender, "stale") not in self._logged:
                self._logged.add((sender, "stale"))
                log.warning(
                    "neighbour %d: %d implausible states in a row, stale until it sends a "
                    "plausible one (logged once per neighbour)",
                    sender, n,
                )  # fmt: skip

    def _believed(self, sender: int) -> None:
        self.refused_in_row.pop(sender, None)
        if sender in self.distrusted:
            self.distrusted.discard(sender)
            self.counters["implausible_recovered"] += 1

    def _detail(self, reason: str, s: NeighbourState, t_send_s: float, p: Plausibility) -> str:
        if reason == "hold_origin":
            return f"hold origin {s.hold_origin} is not a member of {sorted(self.members)}"
        if reason == "state_time":
            return f"state time {s.t_state_s:.6g} s, sent at {t_send_s:.6g} s"
        if reason == "outside_fence":
            x, y, z = s.eta_m.tolist()
            excess = p.fence_excess_m(x, y, z) + p.fence_margin_m
            return (
                f"position ({x:.4g}, {y:.4g}, {z:.4g}) m is {excess:.4g} m outside the fence "
                f"(margin {p.fence_margin_m:g} m)"
            )
        vec, bound = {
            "speed": (s.eta_dot_m_s, p.speed_max_m_s * p.speed_factor),
            "accel": (s.u_m_s2, p.accel_max_m_s2 * p.accel_factor),
            "disturbance": (s.z3, p.accel_max_m_s2 * p.disturbance_factor),
        }[reason]
        x, y, z = vec.tolist()
        return f"norm {math.sqrt(x * x + y * y + z * z):.4g}, at most {bound:.4g}"

    def fresh(self, now_s: float) -> dict[int, Entry]:
        """Neighbours whose latest state is younger than ``stale_after_s`` and who are not
        refused as implausible."""
        limit, distrusted = self.limits.stale_after_s, self.distrusted
        return {
            j: e for j, e in self.entries.items() if e.age_s(now_s) < limit and j not in distrusted
        }

    def stale(self, now_s: float) -> list[int]:
        """Neighbours never heard from, not within ``stale_after_s``, or distrusted."""
        fresh = self.fresh(now_s)
        return sorted(j for j in self.listens_to if j not in fresh)

    def forget(self, drone_id: int) -> None:
        """Drop a neighbour's entry (its process is gone)."""
        self.entries.pop(drone_id, None)
