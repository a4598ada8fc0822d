"""From Zenoh's callback thread into asyncio, without blocking either side.

Zenoh calls subscribers on its own thread. :class:`ThreadBridge` timestamps each sample
there, appends it to a bounded queue under a lock and, if no drain is pending, schedules one
on the event loop with ``call_soon_threadsafe``. The drain runs the handler in the loop
thread for every queued sample in order. Nothing waits: a full queue drops the oldest sample
and counts it under ``overflow``; a closed loop drops it under ``loop_closed``.
"""

from __future__ import annotations

import asyncio
import threading
from collections import Counter, deque
from collections.abc import Callable
from typing import Any

Handler = Callable[[bytes, str, float], None]


class ThreadBridge:
    def __init__(
        self,
        loop: asyncio.AbstractEventLoop,
        handler: Handler,
        clock: Callable[[], float],
        maxlen: int = 256,
    ) -> None:
        self.loop = loop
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
