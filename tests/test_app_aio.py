"""flightapp.app.aio.unless_stopped: the await every stoppable wait of the app goes through."""

from __future__ import annotations

import asyncio

import pytest

from flightapp.app.aio import unless_stopped


class StoppedError(Exception):
    pass


def test_result_stop_and_a_cancelled_caller_leave_no_task_behind() -> None:
    async def scenario() -> None:
        stop = asyncio.Event()
        assert await unless_stopped(stop, asyncio.sleep(0.01, "done"), StoppedError()) == "done"

        inner = asyncio.ensure_future(asyncio.sleep(60))
        asyncio.get_running_loop().call_later(0.02, stop.set)
        with pytest.raises(StoppedError):
            await unless_stopped(stop, inner, StoppedError())
        assert inner.cancelled()

        stop.clear()
        inner = asyncio.ensure_future(asyncio.sleep(60))
        caller = asyncio.ensure_future(unless_stopped(stop, inner, StoppedError()))
        await asyncio.sleep(0.02)
        caller.cancel()  # a task group cancelling the mission
        with pytest.raises(asyncio.CancelledError):
            await caller
        await asyncio.sleep(0)
        assert inner.cancelled()  # not left polling on its own

    asyncio.run(asyncio.wait_for(scenario(), 10))
