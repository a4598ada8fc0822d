"""The swarm clock: one simulated time for every process of a rehearsal (lockstep).

The simulation owns time. It grants one step at a time on ``swarm/S/clock/step``
(:class:`~comms.payloads.Step`: "advance to ``t_us``"); every member — each vehicle's world
(``world-N``, a ``mock-px4``) and each flight app (``app-N``) — runs that step and answers
:class:`~comms.payloads.StepDone` on ``swarm/S/clock/done/<member>``. The next step is
granted only once every live member has answered, so nothing advances past a participant
that has not finished, however slow the machine. ``docs/lockstep.md`` has the sequence of
one step and what each DONE carries.

A member that dies is gone at once (its liveliness token on ``swarm/S/clock/member/<member>``
disappears); one that stops answering is gone after ``member_timeout_s`` of wall time, with
one line naming it. From then on the others stop waiting for it, so a killed flight app
means what it would in flight: its neighbours see it go silent.

:class:`SwarmClock` is the pure bookkeeping (tests drive it directly); :class:`ClockServer`
runs it over Zenoh; :class:`StepMember` is a participant's end.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
import time
from collections import Counter
from collections.abc import Awaitable, Callable, Iterable
from dataclasses import dataclass
from typing import Any

import zenoh

from comms import keys, payloads
from comms.bridge import ThreadBridge
from comms.payloads import PayloadError, Role, Step, StepDone, StepDrone

log = logging.getLogger(__name__)

STEP_US = 10_000  # one step: the flight app's 100 Hz period
MEMBER_TIMEOUT_S = 5.0  # wall seconds a live member may take for one step before it is dropped
REPUBLISH_S = 0.5  # wall seconds without progress before the step is sent again
CLOCK_SENDER = 0
CLOCK_NAME = "clock"  # the clock's own liveliness token: members stop when it goes


def us_to_s(t_us: int) -> float:
    return t_us * 1e-6


@dataclass(frozen=True, order=True)
class Member:
    """One participant of the step contract."""

    role: Role
    drone: int

    @property
    def name(self) -> str:
        return f"{'world' if self.role is Role.WORLD else 'app'}-{self.drone}"

    @staticmethod
    def parse(name: str) -> Member | None:
        role, _, drone = name.partition("-")
        kinds = {"world": Role.WORLD, "app": Role.APP}
        if role not in kinds or not drone.isdigit():
            return None
        return Member(kinds[role], int(drone))


class SwarmClock:
    """Which step is granted, who has finished it, and who is gone (pure; wall time passed in).

    ``t_us`` is the end of the step granted last (0 before the first); members start at 0."""

    def __init__(
        self,
        drones: Iterable[int],
        step_us: int = STEP_US,
        member_timeout_s: float = MEMBER_TIMEOUT_S,
        roles: Iterable[Role] = (Role.WORLD, Role.APP),
    ) -> None:
        if step_us <= 0 or not member_timeout_s > 0:
            raise ValueError("step_us and member_timeout_s must be > 0")
        self.drones = tuple(sorted(set(drones)))
        self.members = frozenset(Member(r, d) for d in self.drones for r in roles)
        self.step_us = step_us
        self.member_timeout_s = member_timeout_s
        self.t_us = 0
        self.index = 0
        self.gone: dict[Member, str] = {}
        self.last: dict[Member, StepDone] = {}  # each member's latest DONE
        self.counters: Counter[str] = Counter()
        self._granted_wall_s = 0.0

    @property
    def t_s(self) -> float:
        return us_to_s(self.t_us)

    def _live(self, member: Member) -> bool:
        return member in self.members and member not in self.gone

    def live(self) -> list[Member]:
        return sorted(m for m in self.members if m not in self.gone)

    def grant(self, wall_s: float) -> Step:
        """Grant the next step."""
        self.t_us += self.step_us
        self.index += 1
        self._granted_wall_s = wall_s
        return self.step()

    def step(self) -> Step:
        """The step granted now, with what each app reported at the end of the last one."""
        drones = []
        for d in self.drones:
            app = self.last.get(Member(Role.APP, d))
            drones.append(
                StepDrone(
                    d,
                    app_gone=not self._live(Member(Role.APP, d)),
                    world_gone=not self._live(Member(Role.WORLD, d)),
                    setpoint=app.setpoint if app else payloads.SetpointMark(),
                    vision_count=app.vision_count if app else 0,
                    state_t_s=app.state_t_s if app else -1.0,
                )
            )
        return Step(self.t_us, self.index, tuple(drones))

    def on_done(self, done: StepDone) -> bool:
        """Take one DONE; False (counted) if it is not for the step granted now."""
        member = Member(done.role, done.drone)
        if member not in self.members:
            self.counters["done_unknown_member"] += 1
            return False
        if member in self.gone:
            self.counters["done_from_gone"] += 1
            return False
        if done.t_us != self.t_us:
            self.counters["done_other_step"] += 1
            return False
        self.last[member] = done
        return True

    def waiting_for(self) -> list[Member]:
        """Live members that have not finished the step granted now."""
        return [m for m in self.live() if m not in self.last or self.last[m].t_us != self.t_us]

    def complete(self) -> bool:
        return not self.waiting_for()

    def overdue(self, wall_s: float) -> list[Member]:
        """The members still waited for once ``member_timeout_s`` has passed since the grant."""
        if wall_s - self._granted_wall_s <= self.member_timeout_s:
            return []
        return self.waiting_for()

    def drop(self, member: Member, why: str) -> None:
        if member in self.members and member not in self.gone:
            self.gone[member] = why
            self.counters[f"dropped_{member.role.name.lower()}"] += 1

    def status(self, drone: int) -> payloads.Status | None:
        """The app's own status as of its last DONE (None before the first)."""
        done = self.last.get(Member(Role.APP, drone))
        return None if done is None else done.status


class Pacer:
    """Keeps simulated time at most ``speed_factor`` times faster than the wall clock
    (0: as fast as the machine goes). After a stall it does not burst to catch up."""

    def __init__(self, speed_factor: float, wall: Callable[[], float] = time.monotonic) -> None:
        if not speed_factor >= 0:
            raise ValueError(f"speed_factor {speed_factor}: must be >= 0")
        self.speed_factor = speed_factor
        self.wall = wall
        self._origin: tuple[float, float] | None = None  # (wall, sim) of the reference point

    def delay_s(self, sim_s: float) -> float:
        """Wall seconds to wait before simulated time may reach ``sim_s``."""
        now = self.wall()
        if self.speed_factor == 0:
            return 0.0
        if self._origin is None:
            self._origin = (now, sim_s)
            return 0.0
        wall0, sim0 = self._origin
        due = wall0 + (sim_s - sim0) / self.speed_factor
        if now - due > 0.1:  # behind by more than 0.1 s: restart the schedule from here
            self._origin = (now, sim_s)
            return 0.0
        return max(due - now, 0.0)


StepHook = Callable[[SwarmClock], Awaitable[None]]


class ClockServer:
    """Runs a :class:`SwarmClock` over Zenoh: grants, collects DONEs, drops dead members."""

    def __init__(
        self,
        session: zenoh.Session,
        swarm: str,
        clock: SwarmClock,
        speed_factor: float = 1.0,
        wall: Callable[[], float] = time.monotonic,
    ) -> None:
        self.session = session
        self.swarm = keys.check_swarm(swarm)
        self.clock = clock
        self.pacer = Pacer(speed_factor, wall)
        self.wall = wall
        self.present: set[Member] = set()
        self.counters: Counter[str] = Counter()
        self.step_wall_s: list[float] = []  # wall seconds per step (grant to complete)
        # DONEs are taken on Zenoh's thread (one hop into asyncio per step, not per DONE).
        self._lock = threading.Lock()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._complete: asyncio.Future[None] | None = None
        self._changed = asyncio.Event()
        self._declared: list[Any] = []
        self._publisher: Any = None
        self._seq = 0

    async def start(self) -> None:
        loop = self._loop = asyncio.get_running_loop()
        presence = ThreadBridge(loop, self._on_presence, self.wall)

        def presence_sample(sample: Any) -> None:
            kind = b"+" if sample.kind == zenoh.SampleKind.PUT else b"-"
            presence.push((kind, str(sample.key_expr), self.wall()))

        self._publisher = self.session.declare_publisher(
            keys.clock_step_key(self.swarm),
            congestion_control=zenoh.CongestionControl.BLOCK,
            express=True,
        )
        self._declared = [
            self._publisher,
            self.session.declare_subscriber(keys.all_clock_done_keys(self.swarm), self._on_done),
            self.session.liveliness().declare_subscriber(
                keys.all_clock_member_keys(self.swarm), presence_sample, history=True
            ),
            self.session.liveliness().declare_token(keys.clock_member_key(self.swarm, CLOCK_NAME)),
        ]

    def stop(self) -> None:
        for entity in reversed(self._declared):
            entity.undeclare()
        self._declared.clear()

    def _on_done(self, sample: Any) -> None:
        """Zenoh's thread: take a DONE; wake the loop once the step is complete."""
        try:
            _, body = payloads.decode(sample.payload.to_bytes())
        except PayloadError as exc:
            with self._lock:
                self.counters[f"rejected_{exc.reason}"] += 1
            return
        with self._lock:
            if not isinstance(body, StepDone):
                self.counters["rejected_kind"] += 1
                return
            if not self.clock.on_done(body) or not self.clock.complete():
                return
            complete = self._complete
        if complete is not None and self._loop is not None:
            with contextlib.suppress(RuntimeError):  # loop closed: shutting down
                self._loop.call_soon_threadsafe(_resolve, complete)

    def _on_presence(self, kind: bytes, key: str, t: float) -> None:
        member = Member.parse(key.rsplit("/", 1)[-1])
        if member is None or member not in self.clock.members:
            return
        if kind == b"+":
            self.present.add(member)
        else:
            self.present.discard(member)
            if member not in self.clock.gone:
                self.drop(member, "its process left")
                log.warning("clock: %s left at t = %.2f s (process gone)", member.name,
                            self.clock.t_s)  # fmt: skip
        self._changed.set()

    async def wait_for_members(self, timeout_s: float) -> list[Member]:
        """Wait until every member has joined; the ones still missing after ``timeout_s``."""
        deadline = self.wall() + timeout_s
        while missing := sorted(self.clock.members - self.present):
            if self.wall() > deadline:
                return missing
            await self._wait_change(0.05)
        return []

    def drop(self, member: Member, why: str) -> None:
        """Stop waiting for ``member`` (the rehearsal killed it, or it is late)."""
        with self._lock:
            if member in self.clock.gone:
                return
            self.clock.drop(member, why)
        self._changed.set()

    async def run_step(self) -> None:
        """Grant the next step (paced) and return once every live member has finished it."""
        delay = self.pacer.delay_s(us_to_s(self.clock.t_us + self.clock.step_us))
        if delay > 0:
            await asyncio.sleep(delay)
        loop = asyncio.get_running_loop()
        complete: asyncio.Future[None] = loop.create_future()
        granted = self.wall()
        with self._lock:
            self._complete = complete
            step = self.clock.grant(granted)
        self._publish(step)
        last_sent = granted
        while not self._is_complete():
            await asyncio.wait({complete}, timeout=0.05)
            now = self.wall()
            with self._lock:
                late = self.clock.overdue(now)
            for member in late:
                self.drop(member, f"no answer within {self.clock.member_timeout_s:.1f} s")
                log.warning(
                    "clock: %s did not finish the step to t = %.2f s within %.1f s of wall "
                    "time; going on without it", member.name, self.clock.t_s,
                    self.clock.member_timeout_s,
                )  # fmt: skip
            if not self._is_complete() and now - last_sent > REPUBLISH_S:
                with self._lock:  # a lost message must not stall the swarm
                    again = self.clock.step()
                self._publish(again)
                self.counters["republished"] += 1
                last_sent = now
        self.step_wall_s.append(self.wall() - granted)

    def _is_complete(self) -> bool:
        with self._lock:
            return self.clock.complete()

    def _publish(self, step: Step) -> None:
        data = payloads.encode(step, CLOCK_SENDER, self._seq, us_to_s(step.t_us))
        self._seq = (self._seq + 1) & 0xFFFFFFFF
        self._publisher.put(data)

    async def _wait_change(self, timeout_s: float) -> None:
        self._changed.clear()
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._changed.wait(), timeout_s)


def _resolve(future: asyncio.Future[None]) -> None:
    if not future.done():
        future.set_result(None)


class StepMember:
    """A participant's end of the contract: its liveliness token, the STEP subscription,
    its DONE publisher, and (optionally) the DONEs of other members it must read.

    One process may speak for several members (``member`` a tuple: a world of several
    vehicles): one STEP subscription, and a token and a DONE publisher per member, so the
    clock still counts each vehicle, and all of them go if the process dies.

    ``on_clock_lost`` is called (in the event loop) if the clock's liveliness token, once
    seen, disappears: the simulation is gone and nothing will move time again."""

    def __init__(
        self,
        session: zenoh.Session,
        swarm: str,
        member: Member | tuple[Member, ...],
        on_step: Callable[[Step], None],
        watch: dict[Member, Callable[[StepDone], None]] | None = None,
        on_clock_lost: Callable[[], None] | None = None,
    ) -> None:
        self.session = session
        self.swarm = keys.check_swarm(swarm)
        self.members = member if isinstance(member, tuple) else (member,)
        if not self.members:
            raise ValueError("a StepMember speaks for at least one member")
        self.on_step = on_step
        self.watch = watch or {}
        self.on_clock_lost = on_clock_lost
        self.clock_seen = False
        self.counters: Counter[str] = Counter()
        self._declared: list[Any] = []
        self._publishers: dict[Member, Any] = {}
        self._seq = 0

    def start(self, loop: asyncio.AbstractEventLoop) -> None:
        steps = ThreadBridge(loop, self._on_step, time.monotonic, maxlen=64)
        self._publishers = {
            m: self.session.declare_publisher(
                keys.clock_done_key(self.swarm, m.name),
                congestion_control=zenoh.CongestionControl.BLOCK,
                express=True,
            )
            for m in self.members
        }
        self._declared = [
            *self._publishers.values(),
            self.session.declare_subscriber(keys.clock_step_key(self.swarm), steps),
        ]
        for other in self.watch:
            bridge = ThreadBridge(loop, self._on_watched, time.monotonic, maxlen=64)
            key = keys.clock_done_key(self.swarm, other.name)
            self._declared.append(self.session.declare_subscriber(key, bridge))
        clock = ThreadBridge(loop, self._on_clock, time.monotonic, maxlen=8)

        def clock_sample(sample: Any) -> None:
            clock.push((b"+" if sample.kind == zenoh.SampleKind.PUT else b"-", "", 0.0))

        clock_key = keys.clock_member_key(self.swarm, CLOCK_NAME)
        self._declared.append(
            self.session.liveliness().declare_subscriber(clock_key, clock_sample, history=True)
        )
        # Last, so that the clock sees a member only once it can hear the steps.
        for m in self.members:
            token_key = keys.clock_member_key(self.swarm, m.name)
            self._declared.append(self.session.liveliness().declare_token(token_key))

    def stop(self) -> None:
        for entity in reversed(self._declared):
            entity.undeclare()
        self._declared.clear()
        self._publishers = {}

    def done(self, done: StepDone) -> None:
        publisher = self._publishers.get(Member(done.role, done.drone))
        if publisher is None:  # not started, stopped, or not one of ours
            return
        data = payloads.encode(done, done.drone, self._seq, us_to_s(done.t_us))
        self._seq = (self._seq + 1) & 0xFFFFFFFF
        publisher.put(data)
        self.counters["done"] += 1

    def _decode(self, data: bytes) -> payloads.Body | None:
        try:
            return payloads.decode(data)[1]
        except PayloadError as exc:
            self.counters[f"rejected_{exc.reason}"] += 1
            return None

    def _on_step(self, data: bytes, key: str, t: float) -> None:
        body = self._decode(data)
        if isinstance(body, Step):
            self.on_step(body)
        elif body is not None:
            self.counters["rejected_kind"] += 1

    def _on_clock(self, kind: bytes, key: str, t: float) -> None:
        if kind == b"+":
            self.clock_seen = True
        elif self.clock_seen and self.on_clock_lost is not None:
            self.on_clock_lost()

    def _on_watched(self, data: bytes, key: str, t: float) -> None:
        body = self._decode(data)
        if not isinstance(body, StepDone):
            return
        handler = self.watch.get(Member(body.role, body.drone))
        if handler is not None:
            handler(body)
