"""The lockstep rehearsal's step loop before START, on a stub clock server and process table.

START needs every drone waiting at its start point. A drone whose flight app leaves before
(it aborted: an OFFBOARD refused, a command that timed out) never will be, so the loop
stops at once, naming it, instead of stepping on until ``start_timeout_s`` of simulated
time, which took 10 minutes of wall time at 0.1× on a loaded machine.
"""

from __future__ import annotations

import asyncio
import logging
from pathlib import Path
from typing import Any

import pytest

from comms.lockstep import SwarmClock
from comms.payloads import Status, StepDone
from flightapp.rehearse.config import load_rehearsal
from flightapp.rehearse.progress import Progress
from flightapp.rehearse.run import Swarm, _steps
from tests.rehearsing import DEPLOY


class StubServer:
    """Grants steps at once; every live member answers with the given app status."""

    def __init__(self, clock: SwarmClock, status: Status) -> None:
        self.clock = clock
        self.status = status

    async def run_step(self) -> None:
        self.clock.grant(0.0)
        for m in self.clock.live():
            self.clock.on_done(StepDone(m.role, m.drone, self.clock.t_us, status=self.status))

    def drop(self, member: Any, why: str) -> None:
        self.clock.drop(member, why)


class Exited:
    """A flight app's process that has ended with ``code`` after ``after`` polls."""

    def __init__(self, code: int | None, after: int = 0) -> None:
        self.code, self.polls_left = code, after
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.polls_left > 0:
            self.polls_left -= 1
            return None
        self.returncode = self.code
        return self.code


def run_steps(tmp_path: Path, procs: dict[str, Exited], status: Status) -> tuple[SwarmClock, dict]:
    r = load_rehearsal(DEPLOY / "rehearsals" / "p1.yaml")
    clock = SwarmClock(r.formation.drone_ids)
    swarm = Swarm(tmp_path)
    swarm.procs = procs  # type: ignore[assignment]
    seen: dict[str, Any] = {"start_sent": False, "faults": []}
    progress = Progress(r.spec.duration_s, enabled=False)
    server = StubServer(clock, status)
    asyncio.run(_steps(r, server, None, {}, swarm, seen, progress))  # type: ignore[arg-type]
    return clock, seen


def test_an_app_that_leaves_before_start_stops_the_rehearsal_at_once(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    procs = {f"app{d}": Exited(None) for d in (1, 3, 4)} | {"app2": Exited(0, after=30)}
    with caplog.at_level(logging.ERROR):
        clock, seen = run_steps(tmp_path, procs, Status.FLYING)
    assert not seen["start_sent"]
    assert clock.index <= 32  # the step it was seen gone, not start_timeout_s later
    (line,) = [r.getMessage() for r in caplog.records]
    assert "drone 2's flight app exited with 0 before START" in line, line
    assert str(tmp_path) in line  # where to look
