"""Swarm holds: when one drone stops, every drone of the formation stops, and all resume
together when the cause ends, without deadlock.

A drone that stops for a cause of its own (the fence, an operator hold, a neighbour that is
missing, failed or landed) is the *origin* of a hold: while the cause lasts it publishes
``hold_origin`` = its id with a ``hold_beat`` it advances every period (its clock in ms, so
the beat also advances across a restart of its app). A drone that learns of a hold from a
neighbour stops too (status WAITING) and forwards the origin's latest beat unchanged. A hold
is in force while its beat keeps advancing; once the beat has not advanced for ``ttl_s`` it
has ended, everywhere, whatever the forwarding graph's cycles, because only the origin can
advance it: each drone remembers the last beat of every origin, so an old beat still
echoing round a cycle is never taken for a new one. (Holding each other by status alone
deadlocks: two waiting neighbours would keep each other waiting forever.)

A drone forwards one hold per message; with several in force it takes them in turn, so each
is refreshed every few periods, well inside ``ttl_s``.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

from comms.payloads import NeighbourState
from comms.table import seq_newer as _newer  # u32 serial order: wrap-around is harmless

BEAT_MOD = 2**32  # hold_beat is a u32 on the wire: ms wrap after 49 days
FORGET_S = 60.0  # an origin silent this long is forgotten (serial order spans 24 days)


@dataclass
class SwarmHolds:
    own_id: int
    ttl_s: float = 0.3
    _heard: dict[int, tuple[int, float]] = field(default_factory=dict)  # origin → beat, when
    _own_beat: int = 0
    _turn: int = 0

    def observe(self, states: Iterable[NeighbourState], now_s: float) -> None:
        """Note the holds the neighbours forward; a beat counts only when it advanced."""
        self._forget(now_s)
        for s in states:
            if s.hold_origin in (0, self.own_id):
                continue
            known = self._heard.get(s.hold_origin)
            if known is None or _newer(s.hold_beat, known[0]):
                self._heard[s.hold_origin] = (s.hold_beat, now_s)

    def in_force(self, now_s: float) -> list[int]:
        """The origins of the holds in force, other than this drone's own."""
        return sorted(o for o, (_, heard_s) in self._heard.items() if now_s - heard_s <= self.ttl_s)

    def claim(
        self, own_cause: bool, now_s: float, in_force: list[int] | None = None
    ) -> tuple[int, int]:
        """What to publish this period as (hold_origin, hold_beat): this drone's own hold
        while ``own_cause``, else one of the holds in force (``in_force``, if the caller has
        just asked), else (0, 0)."""
        if own_cause:
            beat = round(now_s * 1000.0) % BEAT_MOD
            if not _newer(beat, self._own_beat):  # two periods in one ms, or a clock step back
                beat = (self._own_beat + 1) % BEAT_MOD
            self._own_beat = beat
            return self.own_id, beat
        origins = self.in_force(now_s) if in_force is None else in_force
        if not origins:
            return 0, 0
        self._turn = (self._turn + 1) % len(origins)
        origin = origins[self._turn]
        return origin, self._heard[origin][0]

    def _forget(self, now_s: float) -> None:
        for origin, (_, heard_s) in list(self._heard.items()):
            if now_s - heard_s > FORGET_S:
                del self._heard[origin]
