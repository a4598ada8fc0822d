"""The latest-value table of neighbour states, and every reason a message is refused.

Pure logic with the clock passed in: :class:`comms.link.NeighbourLink` feeds it from Zenoh,
tests feed it bytes directly. A message is accepted only if it decodes, is a STATE of this
build's version, was published on its sender's own key, comes from a drone of the graph that
this drone listens to, is newer than the last one from that sender, and is not stamped in the
future. Everything else is counted under its reason and leaves the table untouched.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

from comms import payloads
from comms.payloads import Header, Kind, NeighbourState, PayloadError

SEQ_HALF = 1 << 31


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
    def __init__(
        self,
        own_id: int,
        members: frozenset[int],
        listens_to: frozenset[int],
        limits: LinkLimits | None = None,
    ) -> None:
        if not listens_to <= members:
            raise ValueError(f"neighbours {sorted(listens_to - members)} are not in the graph")
        self.own_id = own_id
        self.members = members
        self.listens_to = listens_to
        self.limits = limits or LinkLimits()
        self.entries: dict[int, Entry] = {}
        self.counters: Counter[str] = Counter()
        self.last_sender = -1  # sender of the last accepted message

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
        if last is not None and not seq_newer(header.seq, last.header.seq):
            # A restarted process counts from 0 again but stamps a newer time; a replay
            # carries an old one.
            if header.t_send_s <= last.header.t_send_s:
                return "replay"
            self.counters["sequence_restart"] += 1
        self.entries[sender] = Entry(header, body, t_recv_s)
        self.last_sender = sender
        return None

    def fresh(self, now_s: float) -> dict[int, Entry]:
        """Neighbours whose latest state is younger than ``stale_after_s``."""
        limit = self.limits.stale_after_s
        return {j: e for j, e in self.entries.items() if e.age_s(now_s) < limit}

    def stale(self, now_s: float) -> list[int]:
        """Neighbours never heard from, or not within ``stale_after_s``."""
        fresh = self.fresh(now_s)
        return sorted(j for j in self.listens_to if j not in fresh)

    def forget(self, drone_id: int) -> None:
        """Drop a neighbour's entry (its process is gone)."""
        self.entries.pop(drone_id, None)
