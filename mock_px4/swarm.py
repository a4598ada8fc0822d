"""The physics scheduler of one ``mock-px4`` process: one world, the firmware and endpoint of
each of its vehicles, one clock.

Each physics tick is the same sequence for every vehicle, with the world's one batched
integration in the middle (:meth:`Physics.tick`):

1. the environment's disturbances of the tick into the world (every row at once), then
   every vehicle's ``before_tick``: the commander and the outer loops (each vehicle's
   attitude and thrust setpoint);
2. ``InnerLoops.run``: every vehicle's attitude loop and mixer at once (motor commands);
3. ``World.step``: motor model and plant for all vehicles at once;
4. every vehicle's ``after_tick``: its estimator; then the world's sensing of every vehicle
   (its HIL_SENSOR sample and the mocap's frame, when due) from its new true state.

In real time :meth:`Physics.run` catches the ticks up with the wall clock every few
milliseconds; in lockstep :meth:`Physics.advance_to` runs exactly the ticks of a granted
step on a :class:`SteppedClock`. After either, every vehicle's ``after_physics`` sends
what is due (telemetry, mocap frames, the truth record).
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable
from typing import Protocol

from mock_px4.environment import Environment
from mock_px4.sensing import Sensing
from mock_px4.vehicle import InnerLoops
from mock_px4.world import World

log = logging.getLogger(__name__)

WAKE_PERIOD_S = 0.004  # physics catches up per wake-up; sensors keep their own instants
MAX_CATCH_UP_TICKS = 50  # at most 0.1 s (500 Hz) of catch-up per wake-up
LAG_REPORT_S = 5.0  # real time: how often a physics that falls behind says so
# The one line a real-time world logs when it cannot keep up; flightapp-rehearse reads it.
BEHIND_REAL_TIME = "the physics ran at {percent:.0f} % of real time over the last {span:.0f} s"


class SteppedClock:
    """A clock that reads what it was last set to (the lockstep mock's simulated time)."""

    def __init__(self, t_s: float = 0.0) -> None:
        self.t_s = t_s

    def __call__(self) -> float:
        return self.t_s


class Vehicle(Protocol):
    """What the scheduler needs of one vehicle's firmware and endpoint."""

    def before_tick(self, t: float) -> None: ...

    def after_tick(self, t_next: float) -> None: ...

    def after_physics(self, t_state: float) -> None: ...


class Physics:
    """Ticks one world, its vehicles' inner loops and its vehicles on one clock (see the
    module doc). Given a bare :class:`World` instead of inner loops, the motor commands
    come from elsewhere (PX4 on the wire, :mod:`mock_px4.hil_server`) and step 2 is skipped."""

    def __init__(
        self,
        inner: InnerLoops | World,
        lockstep: bool,
        clock: Callable[[], float] = time.monotonic,
        environment: Environment | None = None,
    ) -> None:
        self.inner = inner if isinstance(inner, InnerLoops) else None
        self.world = inner.world if isinstance(inner, InnerLoops) else inner
        self.environment = environment or Environment.still(self.world.n)
        self.sensing: list[Sensing] = []
        self.lockstep = lockstep
        self.stepped = SteppedClock()
        self.clock: Callable[[], float] = self.stepped if lockstep else clock
        self.vehicles: list[Vehicle] = []
        self.ticks = 0
        self.t0 = 0.0

    @property
    def now(self) -> float:
        """Mock time: seconds since :meth:`start` (lockstep: the simulated time)."""
        return self.clock() - self.t0

    def start(self) -> None:
        self.t0 = self.clock()

    def attach(self, vehicle: Vehicle, sensing: Sensing) -> None:
        """A vehicle joins the world: it takes part in every tick, the world senses its row
        from now on (``sensing``, kept in step with :attr:`vehicles`), and its faults act on
        its motors."""
        self.vehicles.append(vehicle)
        self.sensing.append(sensing)
        self.environment.rows[sensing.row].faults = sensing.faults

    def tick(self) -> None:
        h = self.world.h
        t = self.ticks * h
        self.environment.apply(self.world, t)
        for v in self.vehicles:
            v.before_tick(t)
        if self.inner is not None:
            self.inner.run()
        self.world.step()
        self.ticks += 1
        t_next = self.ticks * h
        for v in self.vehicles:
            v.after_tick(t_next)
        for s in self.sensing:
            s.after_tick(self.world, t_next)

    def after_physics(self, then: Callable[[int], None] | None = None) -> None:
        """Every vehicle's ``after_physics`` in turn; ``then(i)`` right after vehicle ``i``'s."""
        t_state = self.ticks * self.world.h
        now = self.now
        for i, (v, sensed) in enumerate(zip(self.vehicles, self.sensing, strict=True)):
            sensed.after_physics(self.world, now, t_state)  # the world's part first: mocap, truth
            v.after_physics(t_state)
            if then is not None:
                then(i)

    def advance_to(self, t_end: float, then: Callable[[int], None] | None = None) -> None:
        """Lockstep: the ticks up to simulated time ``t_end``, each at its own instant, then
        :meth:`after_physics` (``then``: a vehicle's report of the step, sent as soon as its
        own part is done, so that its app starts while the world sends the others')."""
        h = self.world.h
        end = round(t_end / h)
        while self.ticks < end:
            self.stepped.t_s = self.ticks * h
            self.tick()
        self.stepped.t_s = t_end
        self.after_physics(then)

    async def run(self) -> None:
        """Real time: catch up with the wall clock (late wake-ups tick several times). Ticks
        it cannot catch up are skipped, and every :data:`LAG_REPORT_S` in which it skipped
        any it says so in one line (:data:`BEHIND_REAL_TIME`)."""
        h = self.world.h
        report_at, flown, skipped = self.now + LAG_REPORT_S, 0, 0
        while True:
            due = int(self.now / h)
            for _ in range(min(due - self.ticks, MAX_CATCH_UP_TICKS)):
                self.tick()
                flown += 1
            if due - MAX_CATCH_UP_TICKS > self.ticks:
                skipped += due - MAX_CATCH_UP_TICKS - self.ticks
                self.ticks = due - MAX_CATCH_UP_TICKS
            self.after_physics()
            if self.now >= report_at:
                if skipped:
                    percent = 100.0 * flown / (flown + skipped)
                    log.warning(BEHIND_REAL_TIME.format(percent=percent, span=LAG_REPORT_S))
                report_at, flown, skipped = self.now + LAG_REPORT_S, 0, 0
            await asyncio.sleep(WAKE_PERIOD_S)
