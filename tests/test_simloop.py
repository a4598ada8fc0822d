"""The simulated-time event loop (flightapp.app.simloop) that the flight app runs on in
lockstep and in the in-process life-cycle tests."""

from __future__ import annotations

import asyncio
import threading
import time

import pytest

from flightapp.app import simloop
from flightapp.app.simloop import SimTimeLoop


def test_the_cpython_internals_it_relies_on_are_there() -> None:
    loop = SimTimeLoop()
    try:
        assert callable(loop._run_once)  # type: ignore[attr-defined]
        assert loop._timers is loop._scheduled  # type: ignore[attr-defined]
        assert loop._ready_queue is loop._ready  # type: ignore[attr-defined]
    finally:
        loop.close()


def test_autojump_runs_simulated_minutes_in_wall_milliseconds() -> None:
    async def main() -> tuple[float, float]:
        loop = asyncio.get_running_loop()
        await asyncio.sleep(100.0)
        with pytest.raises(TimeoutError):
            await asyncio.wait_for(asyncio.Event().wait(), 30.0)
        return loop.time(), time.monotonic()

    wall0 = time.monotonic()
    t_sim, wall1 = simloop.run(main(), SimTimeLoop(autojump=True))
    assert t_sim == pytest.approx(130.0)
    assert wall1 - wall0 < 5.0  # a generous bound; in practice a few ms


def test_autojump_waits_for_executor_jobs_instead_of_jumping() -> None:
    async def main() -> float:
        loop = asyncio.get_running_loop()
        sleeper = asyncio.ensure_future(asyncio.sleep(10.0))
        await loop.run_in_executor(None, time.sleep, 0.05)  # 50 ms of wall time
        assert loop.time() < 10.0  # the timer did not fire while the job ran
        await sleeper
        return loop.time()

    assert simloop.run(main(), SimTimeLoop(autojump=True)) == pytest.approx(10.0)


def test_external_time_moves_only_when_advanced_and_idleness_is_reported() -> None:
    loop = SimTimeLoop()
    idle_at: list[float] = []
    fired: list[float] = []
    loop.on_idle = lambda: idle_at.append(loop.time())

    def driver() -> None:  # another thread, like a Zenoh callback granting a step
        for t in (0.01, 0.02, 0.03):
            time.sleep(0.02)
            loop.call_soon_threadsafe(loop.advance, t)

    async def main() -> None:
        threading.Thread(target=driver, daemon=True).start()
        for _ in range(3):
            await asyncio.sleep(0.01)
            fired.append(loop.time())

    simloop.run(main(), loop)
    assert fired == pytest.approx([0.01, 0.02, 0.03])
    assert 0.0 in idle_at and 0.02 in idle_at  # idle between the steps


def test_time_never_goes_back() -> None:
    loop = SimTimeLoop(start_s=5.0)
    try:
        loop.advance(6.0)
        with pytest.raises(ValueError):
            loop.advance(5.5)
        assert loop.time() == 6.0
    finally:
        loop.close()


def test_a_step_at_the_instant_a_timer_within_the_resolution_moved_the_clock_to_is_taken() -> None:
    """A timer due a hair (1.6e-12 s) past the step's time runs at once and moves the clock
    there; the next STEP at the step's own time is the same instant, not a step back."""
    loop = SimTimeLoop(start_s=27.56)
    fired: list[float] = []
    try:
        loop.advance(27.57)
        loop.call_at(27.570000000001635, lambda: fired.append(loop.time()))
        loop.run_until_complete(asyncio.sleep(0))
        assert fired == [27.570000000001635]
        loop.advance(27.57)  # the swarm clock's step, as the app took it
        assert loop.time() == 27.570000000001635
        with pytest.raises(ValueError):
            loop.advance(27.569)
        loop.advance(27.58)
        assert loop.time() == 27.58
    finally:
        loop.close()


def test_a_busy_executor_or_a_due_timer_is_not_idle() -> None:
    async def main() -> list[bool]:
        loop = asyncio.get_running_loop()
        assert isinstance(loop, SimTimeLoop)
        seen = []
        job = loop.run_in_executor(None, time.sleep, 0.05)
        seen.append(loop.idle())  # a job in flight
        await job
        loop.call_later(0.0, lambda: None)
        seen.append(loop.idle())  # a timer due now
        return seen

    assert simloop.run(main(), SimTimeLoop(autojump=True)) == [False, False]
