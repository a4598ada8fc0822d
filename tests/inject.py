"""A flight app with one fault planted, for the life-cycle tests: a real process, the real
CLI, one method replaced.

    python -m tests.inject FAULT -- <flightapp arguments>

FAULT is one of:

* ``cycle_raises``: the control cycle raises 1 s into the formation (the mission task);
* ``vision_raises``: the mocap-to-PX4 task raises 1 s into the formation (a background task);
* ``mocap_raises``: the Zenoh mocap handler (a loop callback, in no task) raises 1 s into
  the formation;
* ``term_armed``: SIGTERM to itself right after arming, before take-off (armed on the ground).
"""

from __future__ import annotations

import asyncio
import os
import signal
import sys
from typing import Any

from flightapp.app import cli
from flightapp.app.cycle import ControlCycle
from flightapp.app.flight import FlightApp

STEPS_BEFORE_FAULT = 100  # 1 s at 100 Hz


def cycle_raises() -> None:
    original = ControlCycle.step
    calls = 0

    def step(self: ControlCycle, *args: Any, **kwargs: Any) -> Any:
        nonlocal calls
        calls += 1
        if calls > STEPS_BEFORE_FAULT:
            raise FloatingPointError("injected: control cycle")
        return original(self, *args, **kwargs)

    ControlCycle.step = step  # type: ignore[method-assign]


def vision_raises() -> None:
    original = FlightApp._run_vision

    async def run_vision(self: FlightApp, px4: Any) -> None:
        task = asyncio.ensure_future(original(self, px4))
        while self.mission.phase != "formation":
            await asyncio.sleep(0.05)
        await asyncio.sleep(1.0)
        task.cancel()
        raise ConnectionError("injected: vision task")

    FlightApp._run_vision = run_vision  # type: ignore[method-assign]


def mocap_raises() -> None:
    original = FlightApp._on_mocap
    since: list[float] = []  # when the formation began

    def on_mocap(self: FlightApp, data: bytes, key: str, t_recv: float) -> None:
        if self.mission.phase == "formation" and not since:
            since.append(t_recv)
        if since and t_recv - since[0] > 1.0:
            raise KeyError("injected: mocap handler")
        original(self, data, key, t_recv)

    FlightApp._on_mocap = on_mocap  # type: ignore[method-assign]


def term_armed() -> None:
    async def takeoff(self: FlightApp, px4: Any) -> None:
        os.kill(os.getpid(), signal.SIGTERM)
        await self._wait(lambda: False, 30.0, "a take-off that never comes")

    FlightApp._takeoff = takeoff  # type: ignore[method-assign]


FAULTS = {f.__name__: f for f in (cycle_raises, vision_raises, mocap_raises, term_armed)}

if __name__ == "__main__":
    fault, sep, *argv = sys.argv[1:]
    assert sep == "--" and fault in FAULTS, __doc__
    FAULTS[fault]()
    sys.exit(cli.main(argv))
