"""One vehicle's PX4-like firmware, between the world and the MAVLink endpoint (no I/O).

What PX4 does between its simulator interface and its MAVLink link, for one vehicle:

- the commander (:class:`~mock_px4.autopilot.FlightLogic`: modes, arming, failsafes), updated
  every physics tick with the estimate;
- the outer loops and the vehicle's row of the world's attitude loops and mixer
  (:class:`~mock_px4.vehicle.MockVehicle`), which set the world's motor commands;
- the EKF2-like estimate (:class:`~mock_px4.estimator.VisionEstimator`) from vision and the
  acceleration;
- lost vision while a ``mocap_dropout`` fault lasts (the vehicle's other faults act in the
  world: its motors, its sensors, the mocap; :mod:`mock_px4.faults`).

Its sensors are the world's (:mod:`mock_px4.sensing`): their samples, PX4's HIL_SENSOR, cross
the simulator interface to the endpoint (:mod:`mock_px4.endpoint`), which owns the firmware
and speaks MAVLink for it: it hands it commands and vision and streams what it reports.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable

import numpy as np

from mock_px4.autopilot import FlightLogic
from mock_px4.estimator import VisionEstimator
from mock_px4.faults import FaultSchedule
from mock_px4.sensing import DUE_TOL_S, next_due
from mock_px4.vehicle import MockVehicle

INTERNAL_MOCAP_NOISE_M = 0.001  # the firmware's own vision from truth (no mocap needed)


class Firmware:
    """One vehicle's firmware (see the module doc). ``now``: mock time; ``faults``: the
    vehicle's (the world's schedule); ``rng``: the internal mocap's noise; ``counters``:
    where rejected vision is counted (the endpoint's)."""

    def __init__(
        self,
        vehicle: MockVehicle,
        logic: FlightLogic,
        rng: np.random.Generator,
        now: Callable[[], float],
        faults: FaultSchedule,
        counters: Counter[str],
        internal_mocap_hz: float = 0.0,
    ) -> None:
        if not 0.0 <= internal_mocap_hz <= 1000.0:
            raise ValueError("internal_mocap_hz must be 0..1000")
        self.vehicle = vehicle
        self.logic = logic
        hover = vehicle.params.hover_thrust_n / vehicle.params.thrust_max_n
        self.logic.set_param("MPC_THR_HOVER", min(max(hover, 0.1), 0.8))
        self.rng = rng
        self.now = now
        self.faults = faults
        self.counters = counters
        self.internal_mocap_hz = internal_mocap_hz
        self.estimator = VisionEstimator()  # PX4's EKF2, from vision and the IMU
        self._next_internal_vision_s = 0.0

    # --- the estimate -----------------------------------------------------------------------

    def pos_or_zero(self) -> np.ndarray:
        return self.estimator.pos_or_zero()

    def vision(self, pos: np.ndarray) -> None:
        """One vision sample (ENU), from MAVLink or the internal mocap: lost while a
        ``mocap_dropout`` fault lasts, else into the estimate (a rejection is counted)."""
        if self.faults.first("mocap_dropout") is not None:
            self.counters["dropped_mocap_dropout"] += 1
            return
        now = self.now()
        outcome = self.estimator.fuse(pos, now, self.logic.position_valid(now))
        if outcome.accepted:
            self.logic.vision_received(now)
        else:
            self.counters[outcome.value] += 1

    def internal_vision(self) -> None:
        """The firmware's own vision from truth plus noise, at ``internal_mocap_hz``."""
        now = self.now()
        if self.internal_mocap_hz > 0 and now >= self._next_internal_vision_s - DUE_TOL_S:
            period = 1.0 / self.internal_mocap_hz
            self._next_internal_vision_s = next_due(self._next_internal_vision_s, now, period)
            noisy = self.vehicle.pos + INTERNAL_MOCAP_NOISE_M * self.rng.standard_normal(3)
            self.vision(noisy)

    # --- the physics tick -------------------------------------------------------------------

    def before_tick(self, t: float) -> None:
        """The tick at mock time ``t``, before the world moves: the commander, then the outer
        loops (the setpoint changes only at the attitude rate)."""
        now = self.now()
        self.logic.update(now, self.pos_or_zero(), self.estimator.vel)
        if self.vehicle.inner.due:
            self.vehicle.command(self.logic.guidance(now), self.pos_or_zero(), self.estimator.vel)

    def after_tick(self, t_next: float) -> None:
        """The tick's end at mock time ``t_next``: the estimate's prediction on the tick's
        acceleration (as EKF2 predicts on the IMU)."""
        self.estimator.predict(self.vehicle.accel, self.vehicle.h)
