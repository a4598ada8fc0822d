"""Run-time fault injection through PX4's own command, ``MAV_CMD_INJECT_FAILURE`` (420).

As on PX4 it needs ``SYS_FAILURE_EN = 1`` and takes ``param1`` = FAILURE_UNIT, ``param2`` =
FAILURE_TYPE, ``param3`` = instance (motor number; PX4's 0 = all is taken as motor 1
here). The mock adds two parameters PX4 leaves unused: ``param4`` = duration in s (0 or
NaN: until a ``FAILURE_TYPE_OK`` for the same unit) and ``param5`` = magnitude. What each
pair means here:

================================  =========================  ==================================
unit                              type                       fault (``flightapp`` Fault kind)
================================  =========================  ==================================
SENSOR_GYRO / SENSOR_ACCEL        STUCK                      ``imu_freeze``
SENSOR_GYRO / SENSOR_ACCEL        GARBAGE                    ``imu_noise`` (× param5, default 20)
SENSOR_VIO                        OFF                        ``mocap_dropout``
SYSTEM_MOTOR                      OFF / WRONG                ``thrust_loss`` of motor param3
                                                             (1 or param5 of its thrust)
SYSTEM_MAVLINK_SIGNAL             OFF                        ``link_outage`` (param4 required:
                                                             nothing can clear it over the link)
any of the above                  OK                         clears that unit's faults
================================  =========================  ==================================

MAVSDK's ``failure.inject(unit, type, instance)`` sends the same command (without the
mock's extra parameters, so its faults last until cleared).

Bounds (a command outside them is refused with ``DENIED`` and changes nothing): ``param1``
to ``param3`` are read as PX4 reads them (``int(value + 0.5)``) and must be finite whole
numbers (unit and type 0..255; a motor 0..4); ``param4`` is NaN, 0 or in
(0, :data:`DURATION_MAX_S`], and for the link in (0, :data:`LINK_OUTAGE_MAX_S`] (the mock
hears nothing while it lasts, so it must end on its own soon); ``param5`` is NaN, 0 or in
(0, :data:`IMU_NOISE_GAIN_MAX`] for the IMU's noise, in (0, 1] for a weak motor. PX4 has no
duration or magnitude here, so these bounds are the mock's own.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from flightapp.config.schema import FAULT_DURATION_MAX_S as DURATION_MAX_S
from flightapp.config.schema import IMU_NOISE_GAIN_MAX, LINK_OUTAGE_MAX_S, Fault, FaultKind
from mock_px4.autopilot import MavResult

UNTIL_CLEARED_S = 1e9
IMU_NOISE_GAIN_DEFAULT = 20.0
WEAK_MOTOR_DEFAULT = 0.5  # share of thrust lost by FAILURE_TYPE_WRONG without param5
MOTORS = 4
IMU_UNITS = (mavlink.FAILURE_UNIT_SENSOR_GYRO, mavlink.FAILURE_UNIT_SENSOR_ACCEL)
KINDS_OF_UNIT: dict[int, tuple[FaultKind, ...]] = {
    mavlink.FAILURE_UNIT_SENSOR_GYRO: ("imu_freeze", "imu_noise"),
    mavlink.FAILURE_UNIT_SENSOR_ACCEL: ("imu_freeze", "imu_noise"),
    mavlink.FAILURE_UNIT_SENSOR_VIO: ("mocap_dropout",),
    mavlink.FAILURE_UNIT_SYSTEM_MOTOR: ("thrust_loss",),
    mavlink.FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL: ("link_outage",),
}


@dataclass(frozen=True)
class Injection:
    """The outcome of one command: the result to ack, and what to add or clear."""

    result: MavResult
    add: Fault | None = None
    clear: tuple[str, ...] = ()


DENIED = Injection(MavResult.DENIED)


def px4_int(value: float, lo: int, hi: int) -> int | None:
    """A whole-number parameter as PX4 reads it (``int(value + 0.5)``), or None when it is
    not finite, not a whole number or outside ``lo..hi``."""
    if not math.isfinite(value) or value != round(value):
        return None
    n = int(value)  # a whole number: PX4's rounding gives the same
    return n if lo <= n <= hi else None


def _optional(value: float, hi: float) -> float | None:
    """``param4`` / ``param5``: NaN or 0 mean "not given" (0.0 here); otherwise a number in
    (0, ``hi``]; None when out of range (negative, above ``hi``, infinite)."""
    if math.isnan(value) or value == 0.0:
        return 0.0
    return value if 0.0 < value <= hi else None


def interpret(drone: int, now_s: float, p: list[float]) -> Injection:
    """What ``MAV_CMD_INJECT_FAILURE`` with params ``p`` (7 values) asks of drone ``drone``."""
    unit, kind_code = px4_int(p[0], 0, 255), px4_int(p[1], 0, 255)
    instance = px4_int(p[2], 0, 255)
    if unit is None or kind_code is None or instance is None:
        return DENIED
    if unit not in KINDS_OF_UNIT:
        return Injection(MavResult.UNSUPPORTED)
    if kind_code == mavlink.FAILURE_TYPE_OK:
        return Injection(MavResult.ACCEPTED, clear=KINDS_OF_UNIT[unit])
    kind = _fault_kind(unit, kind_code)
    if kind is None:
        return Injection(MavResult.UNSUPPORTED)
    longest = LINK_OUTAGE_MAX_S if kind == "link_outage" else DURATION_MAX_S
    duration = _optional(p[3], longest)
    if duration is None:
        return DENIED
    if kind == "link_outage" and duration == 0.0:
        return DENIED  # it could never be cleared over the link
    magnitude: float | None = 1.0
    if kind == "imu_noise":
        gain = _optional(p[4], IMU_NOISE_GAIN_MAX)
        magnitude = None if gain is None else gain or IMU_NOISE_GAIN_DEFAULT
    elif kind == "thrust_loss" and kind_code == mavlink.FAILURE_TYPE_WRONG:
        share = _optional(p[4], 1.0)
        magnitude = None if share is None else share or WEAK_MOTOR_DEFAULT
    if magnitude is None or (kind == "thrust_loss" and instance > MOTORS):
        return DENIED
    fault = Fault(
        kind=kind,
        drone=drone,
        start_s=max(now_s, 0.0),
        duration_s=duration or UNTIL_CLEARED_S,
        magnitude=magnitude,
        motor=max(instance, 1),
    )
    return Injection(MavResult.ACCEPTED, add=fault)


def _fault_kind(unit: int, kind_code: int) -> FaultKind | None:
    if unit in IMU_UNITS:
        imu: dict[int, FaultKind] = {
            mavlink.FAILURE_TYPE_STUCK: "imu_freeze",
            mavlink.FAILURE_TYPE_GARBAGE: "imu_noise",
        }
        return imu.get(kind_code)
    off = kind_code == mavlink.FAILURE_TYPE_OFF
    if unit == mavlink.FAILURE_UNIT_SENSOR_VIO and off:
        return "mocap_dropout"
    if unit == mavlink.FAILURE_UNIT_SYSTEM_MOTOR and kind_code in (
        mavlink.FAILURE_TYPE_OFF,
        mavlink.FAILURE_TYPE_WRONG,
    ):
        return "thrust_loss"
    if unit == mavlink.FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL and off:
        return "link_outage"
    return None
