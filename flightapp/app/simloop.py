"""An asyncio event loop on simulated time, for the flight app in lockstep and for tests.

:class:`SimTimeLoop` is a selector event loop whose ``time()`` is a simulated clock: every
``asyncio.sleep``, ``wait_for`` timeout and ``call_later`` of the app then counts
simulated seconds, without the app's code knowing. The clock moves in one of two ways:

* **external** (lockstep): only :meth:`SimTimeLoop.advance` moves it, called when the swarm
  clock grants a step. Between steps the loop blocks on its sockets and its self-pipe
  (threads wake it with ``call_soon_threadsafe``), never on a simulated deadline.
* **autojump** (tests): when nothing is ready and no executor job is running, the clock
  jumps to the next timer, so minutes of simulated life-cycle run in milliseconds.

The loop is **idle** when nothing is ready, no timer is due and no executor job (a MAVSDK
call: MAVSDK's asyncio API runs its C calls in the default executor) is in flight; after
every iteration that leaves it idle it calls :attr:`SimTimeLoop.on_idle`. In lockstep that
is where the app learns it has finished its step.

This leans on two details of CPython's ``BaseEventLoop`` (3.11–3.13): ``_run_once`` is one
iteration, and ``_ready`` / ``_scheduled`` hold the ready handles and the timer heap.
``tests/test_simloop.py`` pins both.
"""

from __future__ import annotations

import asyncio
import selectors
from collections import deque
from collections.abc import Callable
from typing import Any

WALL_POLL_S = 0.05  # external mode: wake at least this often (wall) to run on_idle


class _SimSelector:
    """The loop's selector, with the timeout asyncio computes from simulated deadlines
    replaced: those deadlines mean nothing in wall seconds."""

    def __init__(self, inner: selectors.BaseSelector, loop: SimTimeLoop) -> None:
        self._inner = inner
        self._loop = loop

    def select(self, timeout: float | None = None) -> list[Any]:
        loop = self._loop
        if timeout == 0:
            return self._inner.select(0)
        if loop.autojump and loop.executor_jobs == 0:
            events = self._inner.select(0)
            if events:
                return events
            when = loop.next_timer()
            if when is not None:
                loop.advance(max(when, loop.time()))
                return []
            return self._inner.select(WALL_POLL_S)
        return self._inner.select(WALL_POLL_S)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)


class SimTimeLoop(asyncio.SelectorEventLoop):
    def __init__(self, start_s: float = 0.0, autojump: bool = False) -> None:
        super().__init__()
        self._sim_now = start_s
        self.autojump = autojump
        self.executor_jobs = 0
        self.on_idle: Callable[[], None] | None = None
        self._selector = _SimSelector(self._selector, self)  # type: ignore[has-type]
        self._resolution: float = self._clock_resolution  # type: ignore[attr-defined]

    # BaseEventLoop's timer heap and ready queue, read where they are now: _run_once
    # rebuilds the heap as a new list when over half of many timers are cancelled.
    @property
    def _timers(self) -> list[asyncio.TimerHandle]:
        return self._scheduled  # type: ignore[attr-defined,no-any-return]

    @property
    def _ready_queue(self) -> deque[Any]:
        return self._ready  # type: ignore[attr-defined,no-any-return]

    def time(self) -> float:
        return self._sim_now

    def advance(self, t_s: float) -> None:
        """Move simulated time forward to ``t_s`` (never back). A ``t_s`` behind the clock by
        no more than its resolution is the instant it is at: a timer due within the resolution
        has moved it there (:meth:`_run_once`), e.g. to 27.570000000001635 for a step at 27.57
        (an app's traceback in an eight-drone lockstep rehearsal, 2026-12-25)."""
        if t_s < self._sim_now:
            if self._sim_now - t_s <= self._resolution:
                return
            raise ValueError(f"simulated time cannot go back from {self._sim_now} to {t_s}")
        self._sim_now = t_s

    def run_in_executor(  # type: ignore[override]
        self, executor: Any, func: Callable[..., Any], *args: Any
    ) -> asyncio.Future[Any]:
        future = super().run_in_executor(executor, func, *args)
        self.executor_jobs += 1
        future.add_done_callback(self._job_done)
        return future

    def _job_done(self, _: Any) -> None:
        self.executor_jobs -= 1

    def next_timer(self) -> float | None:
        """The earliest live timer's simulated time, or None."""
        timers = self._timers
        if timers and not timers[0].cancelled():  # a heap: the earliest is on top
            return timers[0].when()
        live = [h.when() for h in timers if not h.cancelled()]
        return min(live) if live else None

    def idle(self) -> bool:
        if self._ready_queue or self.executor_jobs:
            return False
        when = self.next_timer()
        return when is None or when > self._sim_now + self._resolution

    def _run_once(self) -> None:
        # A timer due within the clock's resolution runs at once in asyncio, without the
        # clock reaching its time: a wait that loops until a deadline 1e-12 s away
        # (``wait_for(..., deadline - now)``) would spin for ever. Such a timer moves the
        # clock to its time (by less than a nanosecond).
        when = self.next_timer()
        if when is not None and self._sim_now < when <= self._sim_now + self._resolution:
            self._sim_now = when
        super()._run_once()  # type: ignore[misc]
        if self.on_idle is not None and self.idle():
            self.on_idle()


def run(main: Any, loop: SimTimeLoop) -> Any:
    """``asyncio.run`` on ``loop``: run ``main`` to completion, then close the loop."""
    try:
        asyncio.set_event_loop(loop)
        return loop.run_until_complete(main)
    finally:
        try:
            _cancel_all(loop)
            loop.run_until_complete(loop.shutdown_asyncgens())
            loop.run_until_complete(loop.shutdown_default_executor())
        finally:
            asyncio.set_event_loop(None)
            loop.close()


def _cancel_all(loop: asyncio.AbstractEventLoop) -> None:
    tasks = [t for t in asyncio.all_tasks(loop) if not t.done()]
    for task in tasks:
        task.cancel()
    if tasks:
        loop.run_until_complete(asyncio.gather(*tasks, return_exceptions=True))
