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
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from flightapp.config.schema import Fault, FaultKind
from mock_px4.autopilot import MavResult

UNTIL_CLEARED_S = 1e9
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


def _number(value: float, default: float) -> float:
    return value if math.isfinite(value) and value > 0 else default


def interpret(drone: int, now_s: float, p: list[float]) -> Injection:
    """What ``MAV_CMD_INJECT_FAILURE`` with params ``p`` (7 values) asks of drone ``drone``."""
    if not all(math.isfinite(v) for v in p[:3]):
        return Injection(MavResult.DENIED)
    unit, kind_code, instance = int(p[0]), int(p[1]), int(p[2])
    if unit not in KINDS_OF_UNIT:
        return Injection(MavResult.UNSUPPORTED)
    if kind_code == mavlink.FAILURE_TYPE_OK:
        return Injection(MavResult.ACCEPTED, clear=KINDS_OF_UNIT[unit])
    duration = _number(p[3], UNTIL_CLEARED_S)
    magnitude = p[4]
    kind = _fault_kind(unit, kind_code)
    if kind is None:
        return Injection(MavResult.UNSUPPORTED)
    if kind == "link_outage" and duration == UNTIL_CLEARED_S:
        return Injection(MavResult.DENIED)  # it could never be cleared over the link
    if kind == "imu_noise":
        magnitude = _number(magnitude, 20.0)
    elif kind == "thrust_loss":
        if not 0 <= instance <= 4:
            return Injection(MavResult.DENIED)
        wrong = kind_code == mavlink.FAILURE_TYPE_WRONG
        magnitude = min(_number(magnitude, 0.5), 1.0) if wrong else 1.0
    else:
        magnitude = 1.0
    fault = Fault(
        kind=kind,
        drone=drone,
        start_s=max(now_s, 0.0),
        duration_s=duration,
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
