"""One vehicle's PX4-like firmware, between the world and the MAVLink endpoint (no I/O).

What PX4 does between its simulator interface and its MAVLink link, for one vehicle:

- the commander (:class:`~mock_px4.autopilot.FlightLogic`: modes, arming, failsafes), updated
  every physics tick with the estimate;
- the outer loops and the vehicle's row of the world's attitude loops and mixer
  (:class:`~mock_px4.vehicle.MockVehicle`), which set the world's motor commands;
- the EKF2-like estimate (:class:`~mock_px4.estimator.VisionEstimator`) from vision and the
  acceleration;
- the sensors as the simulator interface carries them (:class:`~mock_px4.hil.HilSensor`,
  sampled by :class:`~mock_px4.sensors.SensorSuite` from the vehicle's true state);
- failure injection (``MAV_CMD_INJECT_FAILURE`` and the scenario's faults): a frozen or noisy
  IMU, lost vision, a weak motor.

The endpoint (:mod:`mock_px4.endpoint`) owns one and speaks MAVLink for it: it hands it
commands and vision, streams what it reports, and takes each sensor sample through
``on_sample``.
"""

from __future__ import annotations

import dataclasses
from collections import Counter
from collections.abc import Callable, Sequence

import numpy as np

from flightapp.config.schema import Fault
from mock_px4.autopilot import FlightLogic
from mock_px4.estimator import VisionEstimator
from mock_px4.hil import HilSensor
from mock_px4.sensors import Imu, ImuModel, SensorSuite
from mock_px4.vehicle import MockVehicle

INTERNAL_MOCAP_NOISE_M = 0.001  # the firmware's own vision from truth (no mocap needed)


class Firmware:
    """One vehicle's firmware (see the module doc). ``now``: mock time; ``imu_hz``: the
    sensor sampling rate (PX4 streams HIGHRES_IMU at it); ``counters``: where rejected
    vision and other drops are counted (the endpoint's)."""

    def __init__(
        self,
        vehicle: MockVehicle,
        logic: FlightLogic,
        rng: np.random.Generator,
        now: Callable[[], float],
        imu_hz: Callable[[], float],
        counters: Counter[str],
        faults: Sequence[Fault] = (),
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
        self.imu_hz = imu_hz
        self.counters = counters
        self.faults: list[Fault] = list(faults)
        self.internal_mocap_hz = internal_mocap_hz
        self.estimator = VisionEstimator()  # PX4's EKF2, from vision and the IMU
        # The sensors as PX4's simulator interface carries them (HIL_SENSOR); the
        # magnetometer and barometer on a stream of their own, so the IMU's is as it was.
        imu = Imu(ImuModel(), rng, vehicle.params.gravity_m_s2)
        self.sensors = SensorSuite(imu, rng.spawn(1)[0])
        self.on_sample: Callable[[HilSensor], None] | None = None  # the endpoint's
        self._next_sample_s = 0.0
        self._next_internal_vision_s = 0.0
        self._frozen: HilSensor | None = None  # the last sample (imu_freeze repeats it)
        self._thrust_losses: tuple[Fault, ...] = ()  # those acting on the motors now
        self.accel = np.zeros(3)  # the true world acceleration over the last tick

    # --- faults ---------------------------------------------------------------------------

    def faults_active(self, kind: str) -> list[Fault]:
        """The scheduled faults of ``kind`` in force now."""
        if not self.faults:  # most flights: asked several times per vehicle and tick
            return []
        now = self.now()
        return [
            f for f in self.faults if f.kind == kind and f.start_s <= now < f.start_s + f.duration_s
        ]

    def fault_active(self, kind: str) -> Fault | None:
        """The first scheduled fault of ``kind`` in force now, if any."""
        active = self.faults_active(kind)
        return active[0] if active else None

    def clear_faults(self, kinds: tuple[str, ...]) -> None:
        """End every fault of ``kinds`` now (scheduled ones that have not begun included)."""
        self.faults = [f for f in self.faults if f.kind not in kinds]

    # --- the estimate -----------------------------------------------------------------------

    def pos_or_zero(self) -> np.ndarray:
        return self.estimator.pos_or_zero()

    def vision(self, pos: np.ndarray) -> None:
        """One vision sample (ENU), from MAVLink or the internal mocap: lost while a
        ``mocap_dropout`` fault lasts, else into the estimate (a rejection is counted)."""
        if self.fault_active("mocap_dropout") is not None:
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
        if self.internal_mocap_hz > 0 and now >= self._next_internal_vision_s:
            self._next_internal_vision_s = now + 1.0 / self.internal_mocap_hz
            noisy = self.vehicle.pos + INTERNAL_MOCAP_NOISE_M * self.rng.standard_normal(3)
            self.vision(noisy)

    # --- the physics tick -------------------------------------------------------------------

    def before_tick(self, t: float) -> None:
        """The tick at mock time ``t``, before the world moves: motor faults into the world,
        the commander, the outer loops (the setpoint changes only at the attitude rate)."""
        now = self.now()
        self.logic.update(now, self.pos_or_zero(), self.estimator.vel)
        losses = tuple(self.faults_active("thrust_loss"))
        if losses != self._thrust_losses:  # only when one starts or ends
            efficiency = np.ones(4)
            for loss in losses:  # several motors may be weak at once
                efficiency[loss.motor - 1] *= 1.0 - loss.magnitude
            self.vehicle.motor_efficiency = efficiency
            self._thrust_losses = losses
        if self.vehicle.inner.due:
            self.vehicle.command(self.logic.guidance(now), self.pos_or_zero(), self.estimator.vel)

    def after_tick(self, t_next: float) -> None:
        """The tick's end at mock time ``t_next``: the estimate's prediction, then the
        sensors if a sample is due (at physics instants, so a late wake-up still delivers
        every sample it owes with its own timestamp)."""
        self.accel = self.vehicle.accel.copy()
        self.estimator.predict(self.accel, self.vehicle.h)  # EKF2 predicts on the IMU
        hz = self.imu_hz()
        if hz > 0 and t_next >= self._next_sample_s:
            period = 1.0 / hz
            self._next_sample_s = max(self._next_sample_s + period, t_next - period)
            sample = self.sample(t_next)  # sampled regardless: Δv/Δt stay per period
            if self.on_sample is not None:
                self.on_sample(sample)

    def sample(self, t: float) -> HilSensor:
        """The sensors at mock time ``t``, as the firmware receives them: an
        ``imu_freeze`` fault repeats the last sample (restamped), ``imu_noise`` scales the
        IMU's noise."""
        frozen = self._frozen
        if self.fault_active("imu_freeze") is not None and frozen is not None:
            return dataclasses.replace(frozen, time_usec=int(t * 1e6))
        noise = self.fault_active("imu_noise")
        gain = noise.magnitude if noise is not None else 1.0
        sample = self.sensors.sample(t, self.vehicle.x[0], self.accel, gain)
        self._frozen = sample
        return sample
