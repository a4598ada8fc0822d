"""``NeighbourLink``: publish this drone's state, keep the latest state of its neighbours.

One Zenoh session per process. The link publishes on its own ``state`` key, subscribes to the
``state`` key of each drone the graph says it listens to, declares a liveliness token and
watches everyone's. Samples cross from Zenoh's thread through :class:`comms.bridge.ThreadBridge`
into :class:`comms.table.NeighbourTable`, which accepts or counts each one. A neighbour whose
token disappears (its process died) is forgotten at once, which Zenoh reports within a few
milliseconds; a silently lost Wi-Fi link is only caught by the table's age check.

In a lockstep rehearsal (``held=True``) states do not reach the table when they arrive: the
step contract hands them in at the start of a step (:meth:`take_held`), so that which of
them a cycle sees is decided by the contract, not by how the processes happened to race.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

import zenoh

from comms import keys, payloads
from comms.bridge import Inbox, ThreadBridge
from comms.payloads import NeighbourState
from comms.table import Entry, NeighbourTable

log = logging.getLogger(__name__)


class NeighbourLink:
    def __init__(
        self,
        session: zenoh.Session,
        swarm: str,
        table: NeighbourTable,
        clock: Callable[[], float] = time.time,
        held: bool = False,
        inbox: Inbox | None = None,
    ) -> None:
        """``inbox``: hand received samples to it, for the app to take once a period, rather
        than wake the event loop for each (:mod:`comms.bridge`)."""
        self.session = session
        self.inbox = inbox
        self.swarm = keys.check_swarm(swarm)
        self.table = table
        self.own_id = table.own_id
        self.clock = clock
        self.present: set[int] = set()
        self.departed_at: dict[int, float] = {}
        self.counters: Counter[str] = Counter()
        self._seq = 0
        self.last_published_s = -1.0  # send time of the last state published
        self.heard: dict[int, float] = {}  # newest send time seen on each neighbour's key
        self.latencies_s: list[float] | None = None  # set to a list to record publish→table
        self.held: list[tuple[int, float, bytes, str, float]] | None = [] if held else None
        self._changed = asyncio.Event()
        self._declared: list[Any] = []
        self._publisher: Any = None
        self._states: ThreadBridge | None = None
        self._presence: ThreadBridge | None = None

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        self._states = ThreadBridge(loop, self._on_state, self.clock, inbox=self.inbox)
        self._presence = ThreadBridge(loop, self._on_presence, self.clock, inbox=self.inbox)
        self._publisher = self.session.declare_publisher(
            keys.state_key(self.swarm, self.own_id),
            congestion_control=zenoh.CongestionControl.DROP,
            express=True,
        )
        self._declared.append(self._publisher)
        for j in sorted(self.table.listens_to):
            key = keys.state_key(self.swarm, j)
            self._declared.append(self.session.declare_subscriber(key, self._states))
        liveliness = self.session.liveliness()
        self._declared.append(
            liveliness.declare_subscriber(
                keys.all_alive_keys(self.swarm), self._presence_sample, history=True
            )
        )
        self._declared.append(liveliness.declare_token(keys.alive_key(self.swarm, self.own_id)))

    async def stop(self) -> None:
        for entity in reversed(self._declared):
            entity.undeclare()
        self._declared.clear()
        self._publisher = None

    # --- publishing -------------------------------------------------------------------

    def publish(self, state: NeighbourState) -> None:
        """Send this drone's state to whoever listens (never blocks: congestion drops)."""
        if self._publisher is None:
            raise RuntimeError("NeighbourLink.publish before start()")
        t_send = self.clock()
        data = payloads.encode(state, self.own_id, self._seq, t_send)
        self._seq = (self._seq + 1) & 0xFFFFFFFF
        self.last_published_s = t_send
        self._publisher.put(data)
        self.counters["published"] += 1

    # --- receiving (event-loop thread) -------------------------------------------------

    def heard_s(self, drone_id: int) -> float:
        """The newest send time of anything on ``drone_id``'s key (-1 if nothing yet)."""
        return self.heard.get(drone_id, -1.0)

    def _on_state(self, data: bytes, key: str, t_recv_s: float) -> None:
        drone, t_send = keys.drone_of(key), _send_time(data)
        if drone is not None and t_send is not None:
            self.heard[drone] = max(self.heard.get(drone, -1.0), t_send)
            if self.held is not None:
                self.held.append((drone, t_send, data, key, t_recv_s))
                return
        self._offer(data, key, t_recv_s)

    def take_held(self, now_s: float, fresh_from: frozenset[int] = frozenset()) -> None:
        """Lockstep: hand the table, in the order they came, the held states sent before
        ``now_s``, and those sent at ``now_s`` by the drones in ``fresh_from``; keep the rest."""
        if not self.held:
            return

        def due(h: tuple[int, float, bytes, str, float]) -> bool:
            return h[1] < now_s or (h[0] in fresh_from and h[1] <= now_s)

        taken = [h for h in self.held if due(h)]
        self.held = [h for h in self.held if not due(h)]
        for _, _, data, key, t_recv_s in taken:
            self._offer(data, key, t_recv_s)

    def _offer(self, data: bytes, key: str, t_recv_s: float) -> None:
        if self.table.offer(data, keys.drone_of(key), t_recv_s):
            if self.latencies_s is not None:
                entry = self.table.entries[self.table.last_sender]
                self.latencies_s.append(self.clock() - entry.header.t_send_s)
            self._changed.set()

    def _presence_sample(self, sample: Any) -> None:
        """Liveliness callback (Zenoh thread): encode the kind into the bridged payload."""
        assert self._presence is not None
        kind = b"+" if sample.kind == zenoh.SampleKind.PUT else b"-"
        self._presence.push((kind, str(sample.key_expr), self.clock()))

    def _on_presence(self, kind: bytes, key: str, t_s: float) -> None:
        drone = keys.drone_of(key)
        if drone is None or drone == self.own_id:
            return
        if kind == b"+":
            self.present.add(drone)
            self.departed_at.pop(drone, None)
        else:
            self.present.discard(drone)
            self.departed_at[drone] = t_s
            self.table.forget(drone)
            self.counters["departures"] += 1
            log.warning("drone %d left the swarm (liveliness token gone)", drone)
        self._changed.set()

    # --- queries ----------------------------------------------------------------------

    def neighbours(self) -> dict[int, Entry]:
        """The fresh neighbour states now."""
        return self.table.fresh(self.clock())

    def missing(self) -> list[int]:
        """Neighbours that are stale, never heard from, or whose process is gone."""
        now = self.clock()
        stale = set(self.table.stale(now))
        gone = {j for j in self.table.listens_to if j not in self.present}
        return sorted(stale | gone)

    async def wait_for_neighbours(self, timeout_s: float) -> list[int]:
        """Wait until every neighbour is present and fresh; the ones still missing. The
        timeout is on the event loop's clock (simulated seconds on a simulated loop)."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while missing := self.missing():
            left = deadline - loop.time()
            if left <= 0:
                return missing
            self._changed.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._changed.wait(), timeout=min(left, 0.05))
        return []

    @property
    def rejections(self) -> dict[str, int]:
        counts = {k: v for k, v in self.table.counters.items() if k.startswith("rejected_")}
        if self._states is not None:
            counts.update({f"bridge_{k}": v for k, v in self._states.counters.items()})
        return counts


def _send_time(data: bytes) -> float | None:
    """The header's send time, if the header is whole (the table checks the rest)."""
    if len(data) < payloads.HEADER.size:
        return None
    t_send = float(payloads.HEADER.unpack_from(data)[5])
    return t_send if math.isfinite(t_send) else None
