"""What the world senses of one vehicle (pure: no clock of its own, no I/O).

After every physics tick the world samples each vehicle's :class:`~mock_px4.sensors.SensorSuite`
when a sample is due, at the rate its firmware asks for, and hands the sample, a
:class:`~mock_px4.hil.HilSensor`, across the simulator interface (``deliver``); and the lab's
motion capture (:class:`~mock_px4.sensors.MocapEmulator`) takes its frames of the vehicle.
Both at physics instants, so a late wake-up still delivers every sample it owes with its own
timestamp. After each wake-up's ticks (:meth:`Sensing.after_physics`) the mocap releases the
frames whose latency has passed to ``mocap_sink`` (the lab's Zenoh stream) and the ground
truth goes to ``truth_sink`` at :data:`TRUTH_HZ`. Faults act here as on a real vehicle's
sensors: ``imu_freeze`` repeats the last sample (restamped), ``imu_noise`` scales the IMU's
noise, ``mocap_dropout`` blacks the vehicle out of the mocap.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from mock_px4.faults import FaultSchedule
from mock_px4.hil import HilSensor
from mock_px4.sensors import MocapEmulator, MocapFrame, SensorSuite
from mock_px4.world import World

TRUTH_HZ = 50.0  # the ground truth's record rate
DUE_TOL_S = 1e-9  # an instant on another grid, a rounding early, is on time


def next_due(due_s: float, now_s: float, period_s: float) -> float:
    """The next instant of a rate served at ``now_s`` (due at ``due_s``): one period on, in
    phase, so that wake-ups on another grid (10 ms steps for a 50 Hz record) keep the rate;
    after a gap longer than a period, a period from now (no burst to catch up)."""
    return due_s + period_s if now_s - due_s < period_s else now_s + period_s


class Sensing:
    """Row ``row`` of a world: its sensors, its faults and the mocap's view of it."""

    def __init__(
        self,
        row: int,
        suite: SensorSuite,
        faults: FaultSchedule,
        rate_hz: Callable[[], float],
        deliver: Callable[[HilSensor], None],
        mocap: MocapEmulator | None = None,
    ) -> None:
        self.row = row
        self.suite = suite
        self.faults = faults
        self.rate_hz = rate_hz
        self.deliver = deliver
        self.mocap = mocap
        self.mocap_sink: Callable[[MocapFrame], None] | None = None  # connected later (Zenoh)
        self.truth_sink: Callable[[np.ndarray, float], None] | None = None  # state, its time
        self.last_capture_s = -1.0  # capture time of the last pose released to the sink
        self._next_s = 0.0
        self._next_truth_s = 0.0
        self._frozen: HilSensor | None = None

    def after_tick(self, world: World, t_next: float) -> None:
        """The tick that ended at mock time ``t_next``: a sensor sample if one is due, then
        the mocap's frame if one is due."""
        hz = self.rate_hz()
        if hz > 0 and t_next >= self._next_s:
            period = 1.0 / hz
            self._next_s = max(self._next_s + period, t_next - period)
            self.deliver(self.read(world, t_next))  # sampled regardless: Δv/Δt stay per period
        mocap = self.mocap
        if mocap is not None and mocap.capture_due(t_next):
            x = world.x[self.row]
            blacked_out = self.faults.first("mocap_dropout") is not None
            mocap.capture(t_next, x[0:3].copy(), x[6:9].copy(), blacked_out)

    def after_physics(self, world: World, now: float, t_state: float) -> None:
        """After a wake-up's ticks, at mock time ``now`` (the state's is ``t_state``): the
        mocap frames due, then the ground truth if its record is due."""
        if self.mocap is not None:
            for frame in self.mocap.released(now):
                if self.mocap_sink is not None:
                    self.mocap_sink(frame)
                    self.last_capture_s = frame.t_capture_s
        if self.truth_sink is not None and now >= self._next_truth_s - DUE_TOL_S:
            self._next_truth_s = next_due(self._next_truth_s, now, 1.0 / TRUTH_HZ)
            self.truth_sink(world.x[self.row].copy(), t_state)

    def read(self, world: World, t: float) -> HilSensor:
        """The vehicle's sensors at mock time ``t``, faults applied."""
        frozen = self._frozen
        if self.faults.first("imu_freeze") is not None and frozen is not None:
            return dataclasses.replace(frozen, time_usec=int(t * 1e6))
        noise = self.faults.first("imu_noise")
        gain = noise.magnitude if noise is not None else 1.0
        sample = self.suite.sample(t, world.x[self.row], world.accel[self.row], gain)
        self._frozen = sample
        return sample
