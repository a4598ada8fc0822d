"""From Zenoh's callback thread into asyncio, without blocking either side.

Zenoh calls subscribers on its own thread. :class:`ThreadBridge` timestamps each sample
there, appends it to a bounded queue under a lock and, if no drain is pending, schedules one
on the event loop with ``call_soon_threadsafe``. The drain runs the handler in the loop
thread for every queued sample in order. Nothing waits: a full queue drops the oldest sample
and counts it under ``overflow``; a closed loop drops it under ``loop_closed``.

In real time the flight app does not wake its loop for each sample at all: every wake-up
(the self-pipe, a pass of the event loop, the callback) costs about 80 µs of the loop
thread's CPU on the reference machine, and its inputs (200 Hz IMU, 200 Hz mocap, the
neighbours' states) would make 500 of them a second. Bridges given an :class:`Inbox` hand
their samples to it instead, and the app takes them all, in arrival order across every
stream, once per control period (:meth:`Inbox.drain`).
"""

from __future__ import annotations

import asyncio
import threading
from collections import Counter, deque
from collections.abc import Callable
from typing import Any

Handler = Callable[[bytes, str, float], None]


class Inbox:
    """Samples from other threads held for the loop thread in arrival order, each with the
    handler that takes it, until the loop drains them: no wake-up per sample. A full inbox
    (the loop stalled for longer than ``maxlen`` samples) drops the oldest and counts it
    under ``overflow``."""

    def __init__(self, maxlen: int = 2048) -> None:
        self.counters: Counter[str] = Counter()
        self._items: deque[tuple[Callable[..., None], tuple[Any, ...]]] = deque()
        self._maxlen = maxlen
        self._lock = threading.Lock()

    def put(self, handler: Callable[..., None], *args: Any) -> None:
        """Hold ``handler(*args)`` for the next drain (any thread)."""
        with self._lock:
            if len(self._items) >= self._maxlen:
                self._items.popleft()
                self.counters["overflow"] += 1
            self._items.append((handler, args))

    def __len__(self) -> int:
        return len(self._items)

    def drain(self) -> int:
        """Run every held sample's handler, oldest first (the loop thread); how many ran.
        Samples that arrive meanwhile wait for the next drain."""
        with self._lock:
            items = list(self._items)
            self._items.clear()
        for handler, args in items:
            handler(*args)
        return len(items)


class ThreadBridge:
    def __init__(
        self,
        loop: asyncio.AbstractEventLoop,
        handler: Handler,
        clock: Callable[[], float],
        maxlen: int = 256,
        inbox: Inbox | None = None,
    ) -> None:
        """``inbox``: hand samples to it rather than wake the loop (see the module)."""
        self.loop = loop
        self.inbox = inbox
        self.handler = handler
        self.clock = clock
        self.counters: Counter[str] = Counter()
        self._queue: deque[tuple[bytes, str, float]] = deque()
        self._maxlen = maxlen
        self._lock = threading.Lock()
        self._scheduled = False

    def __call__(self, sample: Any) -> None:
        """The Zenoh callback (any thread)."""
        item = (sample.payload.to_bytes(), str(sample.key_expr), self.clock())
        self.push(item)

    def push(self, item: tuple[bytes, str, float]) -> None:
        if self.inbox is not None:
            self.inbox.put(self.handler, *item)
            return
        with self._lock:
            if len(self._queue) >= self._maxlen:
                self._queue.popleft()
                self.counters["overflow"] += 1
            self._queue.append(item)
            if self._scheduled:
                return
            self._scheduled = True
        try:
            self.loop.call_soon_threadsafe(self._drain)
        except RuntimeError:  # loop closed: the process is shutting down
            with self._lock:
                self._scheduled = False
            self.counters["loop_closed"] += 1

    def _drain(self) -> None:
        with self._lock:
            items = list(self._queue)
            self._queue.clear()
            self._scheduled = False
        for data, key, t_recv in items:
            self.handler(data, key, t_recv)
