"""The flight app's side of the step contract (``flightapp.app.lockstep``): what a step
waits for before the app may run it, decided from the reports alone (no process, no
Zenoh: the waiting rule is pure)."""

from __future__ import annotations

import numpy as np

from comms.payloads import (
    MocapPose,
    Px4Flags,
    Role,
    Status,
    Step,
    StepDone,
    StepDrone,
)
from flightapp.app.lockstep import STREAMS_LIVE_S, AppLockstep
from flightapp.app.px4 import ImuReading
from flightapp.app.simloop import SimTimeLoop

ME, HUB, LEAF = 2, 1, 3  # drone 2 listens to 1 (numbered below it) and 3 (above)


class Fixture:
    def __init__(self) -> None:
        self.flags = (Px4Flags.NONE, Px4Flags.NONE)  # what the app's MAVSDK reports, known
        self.heard = {HUB: -1.0, LEAF: -1.0}
        self.loop = SimTimeLoop()
        self.app = AppLockstep(
            self.loop, None, "s", ME, frozenset({HUB, LEAF}),  # type: ignore[arg-type]
            self.heard.__getitem__, lambda inputs, now: None, lambda: None,  # type: ignore[arg-type,return-value]
            lambda: self.flags,
        )  # fmt: skip

    def world(self, t_us: int, imu_us: int = 0, mocap_t_s: float = -1.0,
              flags: Px4Flags = Px4Flags.NONE) -> None:  # fmt: skip
        self.app._on_world(StepDone(Role.WORLD, ME, t_us, imu_us, mocap_t_s, px4_flags=flags))

    def missing(self, t_us: int, hub_gone: bool = False, leaf_state_s: float = -1.0) -> list[str]:
        drones = (StepDrone(HUB, app_gone=hub_gone), StepDrone(ME),
                  StepDrone(LEAF, state_t_s=leaf_state_s))  # fmt: skip
        return self.app._missing(Step(t_us, t_us // 10_000, drones))


def imu(t_us: int) -> ImuReading:
    return ImuReading(t_us, np.zeros(3), np.zeros(3))


def test_imu_and_mocap_are_waited_for_from_streams_live_on_and_dropped_before() -> None:
    f = Fixture()
    live_us = int(STREAMS_LIVE_S * 1e6)
    f.app.inputs.imu_reading = True
    f.world(100_000, imu_us=100_000, mocap_t_s=0.098)
    assert f.missing(100_000) == []  # before it: whatever arrived, nothing is waited for
    f.world(live_us, imu_us=live_us, mocap_t_s=STREAMS_LIVE_S)
    assert f.missing(live_us) == ["IMU", "mocap"]
    f.app.inputs.add_imu(imu(live_us))
    f.app.inputs.add_mocap(MocapPose(ME, STREAMS_LIVE_S, np.zeros(3), np.array([1.0, 0, 0, 0])))
    assert f.missing(live_us) == []
    f.app.inputs.add_imu(imu(live_us - 5_000))
    taken = f.app.inputs.live()
    assert [s.timestamp_us for s in taken.imu] == [live_us] and len(taken.mocap) == 1


def test_the_px4_state_is_waited_for_once_mavsdk_has_reported_it() -> None:
    f = Fixture()
    f.world(10_000, flags=Px4Flags.LOCAL_POSITION | Px4Flags.ON_GROUND)
    assert f.missing(10_000) == []  # no health heard yet: not waited for
    f.flags = (Px4Flags.ON_GROUND, Px4Flags.LOCAL_POSITION | Px4Flags.ARMABLE)
    assert f.missing(10_000) == ["PX4 telemetry"]  # MAVSDK has not seen local position yet
    f.flags = (Px4Flags.LOCAL_POSITION, Px4Flags.LOCAL_POSITION | Px4Flags.ARMABLE)
    assert f.missing(10_000) == []  # the landed state is not heard: only what is, compared


def test_lower_numbered_neighbours_count_from_this_step_the_others_from_the_last() -> None:
    f = Fixture()
    f.world(20_000)
    f.heard[LEAF] = 0.0
    assert f.missing(20_000, leaf_state_s=0.01) == ["state of drone 3"]  # its step-1 state
    f.heard[LEAF] = 0.01
    assert f.missing(20_000, leaf_state_s=0.01) == []
    f.app._on_neighbour_done(StepDone(Role.APP, HUB, 10_000, state_t_s=0.01, status=Status.FLYING))
    assert f.missing(20_000) == ["step of drone 1"]  # it has not finished this step yet
    f.app._on_neighbour_done(StepDone(Role.APP, HUB, 20_000, state_t_s=0.02, status=Status.FLYING))
    f.heard[HUB] = 0.01
    assert f.missing(20_000) == ["state of drone 1"]  # its DONE names the state of t = 0.02
    f.heard[HUB] = 0.02
    assert f.missing(20_000) == []
    f.world(30_000)
    assert f.missing(30_000) == ["step of drone 1"]
    assert f.missing(30_000, hub_gone=True) == []  # the clock marked it gone: not waited for


def test_a_step_sent_again_updates_who_is_gone() -> None:
    f = Fixture()
    first = Step(20_000, 2, (StepDrone(HUB), StepDrone(ME), StepDrone(LEAF)))
    again = Step(20_000, 2, (StepDrone(HUB, app_gone=True), StepDrone(ME), StepDrone(LEAF)))
    f.app._on_step(first)
    f.app._on_step(again)
    assert f.app._pending == again
