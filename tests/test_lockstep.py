"""The swarm clock's step contract (comms.lockstep): the pure bookkeeping, the pacing, the
wire format, and the server and a member over real Zenoh on loopback."""

from __future__ import annotations

import asyncio
import contextlib
import struct

import numpy as np
import pytest

from comms import payloads
from comms.lockstep import ClockServer, Member, Pacer, StepMember, SwarmClock
from comms.payloads import (
    PayloadError,
    Px4Flags,
    Role,
    SetpointKind,
    SetpointMark,
    Status,
    Step,
    StepDone,
    StepDrone,
)
from comms.session import loopback, open_session
from tests.support import free_tcp_port

APP1, WORLD1, APP2 = Member(Role.APP, 1), Member(Role.WORLD, 1), Member(Role.APP, 2)


def done(member: Member, t_us: int, **kw: object) -> StepDone:
    return StepDone(member.role, member.drone, t_us, **kw)  # type: ignore[arg-type]


# --- the wire -------------------------------------------------------------------------------


def test_step_and_done_round_trip() -> None:
    mark = SetpointMark(7, SetpointKind.ATTITUDE, (1.5, -2.0, 90.0, 0.5))
    step = Step(20_000, 2, (StepDrone(1, True, False, mark, 3, 0.01), StepDrone(2)))
    header, body = payloads.decode(payloads.encode(step, 0, 5, 0.02))
    assert body == step and header.kind is payloads.Kind.STEP and header.seq == 5
    report = StepDone(Role.APP, 2, 20_000, 0, -1.0, mark, 4, 0.01, Status.WAITING)
    assert payloads.decode(payloads.encode(report, 2, 0, 0.02))[1] == report
    assert len(payloads.encode(report, 2, 0, 0.02)) == 80
    world = StepDone(Role.WORLD, 2, 20_000, px4_flags=Px4Flags.ARMED | Px4Flags.ON_GROUND)
    assert payloads.decode(payloads.encode(world, 2, 0, 0.02))[1] == world
    assert len(payloads.encode(step, 0, 0, 0.02)) == 31 + 2 * 36


@pytest.mark.parametrize(
    ("mutate", "reason"),
    [
        (lambda b: b[:-1], "length"),  # one byte short of its two drones
        (lambda b: b + b"\0" * 36, "length"),  # a drone more than it says
        (lambda b: b[:30] + bytes([9]) + b[31:], "length"),  # claims nine drones
    ],
)
def test_a_malformed_step_is_refused_with_a_reason(mutate, reason: str) -> None:
    step = Step(10_000, 1, (StepDrone(1), StepDrone(2)))
    with pytest.raises(PayloadError) as info:
        payloads.decode(mutate(payloads.encode(step, 0, 0, 0.01)))
    assert info.value.reason == reason


def test_a_done_with_a_bad_field_is_refused() -> None:
    good = payloads.encode(StepDone(Role.WORLD, 1, 10_000), 1, 0, 0.01)
    body = bytearray(good)
    body[payloads.HEADER.size] = 9  # role
    with pytest.raises(PayloadError, match="role"):
        payloads.decode(bytes(body))
    nan = StepDone(Role.WORLD, 1, 10_000, mocap_t_s=float("nan"))
    with pytest.raises(PayloadError, match="nonfinite"):
        payloads.decode(payloads.encode(nan, 1, 0, 0.01))
    bad_kind = bytearray(good)
    offset = payloads.HEADER.size + struct.calcsize("<BHQQdI")
    bad_kind[offset] = 7  # setpoint kind
    with pytest.raises(PayloadError, match="setpoint"):
        payloads.decode(bytes(bad_kind))


def test_random_bytes_never_decode_to_anything_but_an_error() -> None:
    rng = np.random.default_rng(4)
    base = payloads.encode(Step(10_000, 1, (StepDrone(3),)), 0, 0, 0.01)
    for _ in range(2000):
        data = bytearray(base)
        for i in rng.integers(0, len(data), size=3):
            data[i] = int(rng.integers(0, 256))
        with contextlib.suppress(PayloadError):
            payloads.decode(bytes(data))


# --- the bookkeeping ------------------------------------------------------------------------


def test_a_step_completes_when_every_live_member_has_answered() -> None:
    clock = SwarmClock([1, 2])
    step = clock.grant(wall_s=0.0)
    assert step.t_us == 10_000 and step.index == 1 and clock.waiting_for() == sorted(clock.members)
    for m in (APP1, WORLD1, APP2):
        assert clock.on_done(done(m, 10_000))
    assert clock.waiting_for() == [Member(Role.WORLD, 2)] and not clock.complete()
    assert not clock.on_done(done(Member(Role.WORLD, 2), 20_000))  # not the step granted
    assert clock.counters["done_other_step"] == 1
    assert clock.on_done(done(Member(Role.WORLD, 2), 10_000)) and clock.complete()


def test_the_next_step_relays_what_each_app_sent() -> None:
    clock = SwarmClock([1, 2])
    clock.grant(0.0)
    mark = SetpointMark(3, SetpointKind.POSITION, (1.0, 2.0, -1.5, 90.0))
    clock.on_done(done(APP1, 10_000, setpoint=mark, vision_count=5, state_t_s=0.01))
    step = clock.grant(0.01)
    one, two = step.drone(1), step.drone(2)
    assert one is not None and two is not None
    assert one.setpoint == mark and one.vision_count == 5 and one.state_t_s == 0.01
    assert two.setpoint == SetpointMark() and two.state_t_s == -1.0  # never reported


def test_a_late_member_is_dropped_after_its_timeout_and_no_longer_waited_for() -> None:
    clock = SwarmClock([1], member_timeout_s=2.0)
    clock.grant(wall_s=100.0)
    clock.on_done(done(WORLD1, 10_000))
    assert clock.overdue(101.9) == []
    assert clock.overdue(102.1) == [APP1]
    clock.drop(APP1, "late")
    assert clock.complete()
    step = clock.grant(102.2)
    assert step.drone(1) is not None and step.drone(1).app_gone  # type: ignore[union-attr]
    assert not clock.on_done(done(APP1, step.t_us)) and clock.counters["done_from_gone"] == 1


def test_a_clock_of_worlds_only_never_waits_for_apps() -> None:
    clock = SwarmClock([1], roles=[Role.WORLD])
    clock.grant(0.0)
    assert clock.on_done(done(WORLD1, 10_000)) and clock.complete()
    assert not clock.on_done(done(APP1, 10_000))
    assert clock.grant(0.0).drone(1).app_gone  # type: ignore[union-attr]


# --- pacing --------------------------------------------------------------------------------


class FakeWall:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_the_pacer_bounds_simulated_over_wall_time() -> None:
    wall = FakeWall()
    pacer = Pacer(0.5, wall)
    assert pacer.delay_s(0.01) == 0.0  # the first step sets the reference
    assert pacer.delay_s(0.11) == pytest.approx(0.2)  # 0.1 s simulated at half speed
    wall.t = 0.2
    assert pacer.delay_s(0.11) == pytest.approx(0.0)
    assert Pacer(0.0, wall).delay_s(100.0) == 0.0  # as fast as the machine goes


def test_the_pacer_does_not_burst_after_a_stall() -> None:
    wall = FakeWall()
    pacer = Pacer(1.0, wall)
    pacer.delay_s(0.0)
    wall.t = 5.0  # a stall of 5 s at t = 0.01
    assert pacer.delay_s(0.01) == 0.0
    assert pacer.delay_s(0.02) == pytest.approx(0.01)  # paced again from here, no catch-up
    with pytest.raises(ValueError):
        Pacer(-1.0)


# --- over Zenoh -----------------------------------------------------------------------------


async def _serve(clock: SwarmClock, member_names: list[Member], answer: set[Member], steps: int):
    server_port = free_tcp_port()
    server_session = open_session(loopback(server_port))
    server = ClockServer(server_session, "steps", clock, speed_factor=0.0)
    await server.start()
    sessions, members = [], []
    loop = asyncio.get_running_loop()
    for m in member_names:
        session = open_session(loopback(free_tcp_port(), [server_port]))
        sessions.append(session)

        def on_step(step: Step, m: Member = m) -> None:
            if m in answer:
                members_by[m].done(StepDone(m.role, m.drone, step.t_us))

        members.append(StepMember(session, "steps", m, on_step))
    members_by = dict(zip(member_names, members, strict=True))
    for member in members:
        member.start(loop)
    try:
        missing = await server.wait_for_members(10.0)
        assert missing == []
        for _ in range(steps):
            await asyncio.wait_for(server.run_step(), 10.0)
        return server, members_by, sessions
    finally:
        server.stop()
        for member in members:
            member.stop()
        for session in [server_session, *sessions]:
            session.close()


def test_members_over_zenoh_step_together() -> None:
    clock = SwarmClock([1])
    server, _, _ = asyncio.run(_serve(clock, [APP1, WORLD1], {APP1, WORLD1}, 20))
    assert clock.t_us == 200_000 and clock.index == 20 and not clock.gone
    assert len(server.step_wall_s) == 20


def test_a_member_that_stops_answering_is_dropped_with_its_bound() -> None:
    clock = SwarmClock([1], member_timeout_s=0.3)
    asyncio.run(_serve(clock, [APP1, WORLD1], {WORLD1}, 3))
    assert set(clock.gone) == {APP1} and "0.3 s" in clock.gone[APP1]
    assert clock.t_us == 30_000  # it went on without it
