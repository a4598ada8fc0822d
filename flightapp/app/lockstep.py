"""The flight app's side of the lockstep step contract (``docs/lockstep.md``).

The app runs on a :class:`~flightapp.app.simloop.SimTimeLoop` whose time only this class
moves. For each step the swarm clock grants (``t_k``):

1. wait until the step's inputs are here, each for at most ``INPUT_WAIT_S`` of wall time:
   the IMU samples and mocap poses its world said it sent up to ``t_k`` (the world's
   DONE), the PX4 state its telemetry announced (armed, mode, health, landed:
   ``Px4Flags``, as MAVSDK reports them), and the neighbours' states (below);
2. move the loop's time to ``t_k`` and hand the app every buffered input, IMU first, in
   the order they came (so the filter sees the same sequence whatever the arrival order),
   then the neighbours' states;
3. let the app run (its 100 Hz loop, its waits and timeouts fall due on simulated time);
4. once the loop is idle (nothing ready, no timer due, no MAVSDK call in flight, so the
   setpoint has left), answer DONE with what it sent: setpoints, vision, its state time and
   status.

Neighbours: a cycle at ``t_k`` sees the states of lower-numbered neighbours from this
step (the app waits for their DONE of ``t_k``, which names what they published) and those
of higher-numbered ones from the step before (the STEP relays what they published), as if
each drone's 100 Hz loop ran just after those of the drones numbered below it. In flight
the loops are not synchronised and a neighbour's state is 0 to 10 ms plus a network hop
old; this is one such order, the same in every run (``docs/lockstep.md``).

The IMU and mocap streams are waited for from ``STREAMS_LIVE_S`` of simulated time on,
and what they carry before it is dropped: their subscriptions go live at some wall instant
while the app starts, so which early samples arrive is chance, and the filter must not
start from chance. PX4 telemetry and neighbour states are waited for once they have
started (a subscription that is not yet live must not stall the swarm); no stream is
waited for once the app has stopped reading it (after an abort). A stream that was late
once (a lost link, a dropped sample) is not waited for again until it has caught up, so
an outage costs one wait, not one per step.
Each late input is counted and the first of each kind logged.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

import zenoh

from comms.lockstep import Member, StepMember, us_to_s
from comms.payloads import MocapPose, Px4Flags, Role, Status, Step, StepDone
from flightapp.app.px4 import ImuReading, Sent
from flightapp.app.simloop import SimTimeLoop

log = logging.getLogger(__name__)
INPUT_WAIT_S = 2.0  # wall seconds a step waits for its inputs before going on (< the
# clock's member timeout, so a late input never gets this app dropped)
STREAMS_LIVE_S = 0.2  # simulated: IMU and mocap from here on, all of them, every step


@dataclass
class StepInputs:
    """What arrived since the last step, in arrival order."""

    imu: list[ImuReading] = field(default_factory=list)
    mocap: list[MocapPose] = field(default_factory=list)
    imu_reading: bool = False  # the app's IMU task is running
    last_imu_us: int = -1  # stamp of the newest sample received (-1: none yet)
    last_capture_s: float = -1.0  # capture time of the newest pose received
    fresh_from: frozenset[int] = frozenset()  # neighbours whose states of this step count

    def carried_over(self) -> StepInputs:
        """An empty buffer for the next step, knowing what this one had received."""
        return StepInputs(
            last_imu_us=self.last_imu_us,
            last_capture_s=self.last_capture_s,
            imu_reading=self.imu_reading,
        )

    def add_imu(self, sample: ImuReading) -> None:
        self.imu.append(sample)
        self.last_imu_us = max(self.last_imu_us, sample.timestamp_us)

    def add_mocap(self, pose: MocapPose) -> None:
        self.mocap.append(pose)
        self.last_capture_s = max(self.last_capture_s, pose.t_capture_s)

    def live(self) -> StepInputs:
        """Only what was sensed from ``STREAMS_LIVE_S`` on."""
        return dataclasses.replace(
            self,
            imu=[s for s in self.imu if s.timestamp_us >= STREAMS_LIVE_S * 1e6],
            mocap=[p for p in self.mocap if p.t_capture_s >= STREAMS_LIVE_S],
        )


@dataclass(frozen=True)
class AppReport:
    """What the app tells the clock it did in a step (read when it is done)."""

    sent: Sent
    state_t_s: float
    status: Status


class AppLockstep:
    def __init__(
        self,
        loop: SimTimeLoop,
        session: zenoh.Session,
        swarm: str,
        drone_id: int,
        listens_to: frozenset[int],
        heard: Callable[[int], float],
        take: Callable[[StepInputs, float], None],
        report: Callable[[], AppReport],
        px4_flags: Callable[[], tuple[Px4Flags, Px4Flags]],
        wall: Callable[[], float] = time.monotonic,
        on_clock_lost: Callable[[], None] | None = None,
        on_dropped: Callable[[], None] | None = None,
    ) -> None:
        self.loop = loop
        self.drone_id = drone_id
        self.listens_to = listens_to
        self.heard = heard
        self.take = take
        self.report = report
        self.px4_flags = px4_flags
        self.wall = wall
        self.inputs = StepInputs()
        self.on_dropped = on_dropped
        self.counters: Counter[str] = Counter()
        self.lower = frozenset(j for j in listens_to if j < drone_id)
        self._neighbour_done: dict[int, StepDone] = {}  # lower neighbours' latest DONE
        watch = {Member(Role.APP, j): self._on_neighbour_done for j in self.lower}
        self.member = StepMember(
            session,
            swarm,
            Member(Role.APP, drone_id),
            self._on_step,
            watch={Member(Role.WORLD, drone_id): self._on_world, **watch},
            on_clock_lost=on_clock_lost,
        )
        self._pending: Step | None = None
        self._pending_since = 0.0
        self._world: StepDone | None = None
        self._running_us: int | None = None  # the step released and not yet answered
        self._last_done: StepDone | None = None
        self._late_logged: set[str] = set()
        self._lagging: set[str] = set()  # late once, not waited for until caught up

    def start(self) -> None:
        self.loop.on_idle = self._on_idle
        self.member.start(self.loop)

    def stop(self) -> None:
        """Leave the swarm clock (the app's flight is over): from here on, a STEP that marks
        this app gone, or the clock's end, is the expected consequence, not a reason to
        abort."""
        self.on_dropped = None
        self.member.on_clock_lost = None
        self.loop.on_idle = None
        self.member.stop()

    @property
    def done_us(self) -> int:
        return -1 if self._last_done is None else self._last_done.t_us

    # --- inputs (event-loop thread) ---------------------------------------------------------

    def _on_step(self, step: Step) -> None:
        mine = step.drone(self.drone_id)
        if mine is not None and mine.app_gone and self.on_dropped is not None:
            self.on_dropped()  # the swarm went on without this app: its world ignores it
            return
        if step.t_us == self.done_us and self._last_done is not None:
            self.member.done(self._last_done)  # the clock lost our answer
            self.counters["done_resent"] += 1
        elif step.t_us > self.done_us and (self._pending is None or step.t_us > self._pending.t_us):
            self._pending, self._pending_since = step, self.wall()
        elif self._pending is not None and step.t_us == self._pending.t_us:
            self._pending = step  # sent again: who is gone may have changed since

    def _on_neighbour_done(self, done: StepDone) -> None:
        last = self._neighbour_done.get(done.drone)
        if last is None or done.t_us > last.t_us:
            self._neighbour_done[done.drone] = done

    def _on_world(self, done: StepDone) -> None:
        if self._world is None or done.t_us > self._world.t_us:
            self._world = done

    # --- the step ---------------------------------------------------------------------------

    def _on_idle(self) -> None:
        if self._running_us is not None:  # idle at t_k: the step is finished
            self._finish(self._running_us)
        step = self._pending
        if step is None or self._running_us is not None:
            return
        if not self._inputs_here(step):
            return
        self._pending = None
        self._running_us = step.t_us
        now = us_to_s(step.t_us)
        self.loop.advance(now)
        inputs, self.inputs = self.inputs, self.inputs.carried_over()
        fresh = frozenset(self._waited_lower(step))  # heard from, live: waited for above
        self.take(dataclasses.replace(inputs.live(), fresh_from=fresh), now)
        self.loop.call_soon(_nothing)  # one more iteration, so idleness is seen at once

    def _finish(self, t_us: int) -> None:
        r = self.report()
        done = StepDone(
            Role.APP, self.drone_id, t_us, setpoint=r.sent.setpoint,
            vision_count=r.sent.visions, state_t_s=r.state_t_s, status=r.status,
        )  # fmt: skip
        self.member.done(done)
        self._last_done = done
        self._running_us = None

    def _inputs_here(self, step: Step) -> bool:
        behind = self._missing(step)
        self._lagging &= set(behind)  # caught up: waited for again
        missing = [what for what in behind if what not in self._lagging]
        if not missing:
            return True
        if self.wall() - self._pending_since <= INPUT_WAIT_S:
            return False
        for what in missing:
            self._lagging.add(what)
            self.counters[f"late_{what.replace(' ', '_')}"] += 1
            if what not in self._late_logged:
                self._late_logged.add(what)
                log.warning("drone %d: step to t = %.2f s went on without its %s (%.1f s late)",
                            self.drone_id, us_to_s(step.t_us), what, INPUT_WAIT_S)  # fmt: skip
        return True

    def _missing(self, step: Step) -> list[str]:
        missing = []
        mine = step.drone(self.drone_id)
        if mine is not None and not mine.world_gone:
            world = self._world
            if world is None or world.t_us < step.t_us:
                missing.append("world report")
            else:
                got = self.inputs
                imu_live = world.imu_us >= STREAMS_LIVE_S * 1e6
                if got.imu_reading and imu_live and got.last_imu_us < world.imu_us:
                    missing.append("IMU")
                mocap_live = world.mocap_t_s >= STREAMS_LIVE_S
                if mocap_live and got.last_capture_s < world.mocap_t_s:
                    missing.append("mocap")
                value, known = self.px4_flags()
                if (value ^ world.px4_flags) & known:
                    missing.append("PX4 telemetry")
        lower = self._waited_lower(step)
        for j in sorted(self.listens_to):
            other = step.drone(j)
            if other is None or other.app_gone:
                continue
            sent_s = other.state_t_s  # what it had published by the step before
            if j in lower:  # ... or by this one, as its DONE of this step says
                done = self._neighbour_done[j]
                if done.t_us < step.t_us:
                    missing.append(f"step of drone {j}")
                    continue
                sent_s = done.state_t_s
            heard = self.heard(j)
            if sent_s >= 0 and heard >= 0 and heard < sent_s:
                missing.append(f"state of drone {j}")
        return missing

    def _waited_lower(self, step: Step) -> list[int]:
        """The lower-numbered neighbours whose DONE of this step is waited for: live, and
        heard from once (a watch that is not yet live must not stall the swarm)."""
        return [
            j for j in sorted(self.lower)
            if j in self._neighbour_done and (d := step.drone(j)) is not None and not d.app_gone
        ]  # fmt: skip


def _nothing() -> None:
    pass
