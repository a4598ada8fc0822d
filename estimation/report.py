"""What the filter tells its caller: per-measurement verdicts, the estimate, its health."""

from __future__ import annotations

import enum
from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import NDArray

from estimation.model import ACC_BIAS, POS, VEL

Array = NDArray[np.float64]


class Verdict(enum.StrEnum):
    """What one call of ``predict`` or ``update`` did; every verdict but the first two is
    counted in :class:`FilterCounts` and leaves the state untouched."""

    APPLIED = "applied"
    INITIALISED = "initialised"  # the first pose, or a reset (``reset_after_rejections``)
    IGNORED_UNINITIALISED = "ignored_uninitialised"  # IMU before the first pose
    REJECTED_INVALID = "rejected_invalid"  # NaN/inf anywhere, zero quaternion, pitch ±90°
    REJECTED_OUT_OF_ORDER = "rejected_out_of_order"  # not after the last one (or too far ahead)
    REJECTED_TOO_OLD = "rejected_too_old"  # capture time before the state history
    REJECTED_GATE = "rejected_gate"  # position innovation beyond the χ² gate


class FilterNotInitialisedError(RuntimeError):
    """:meth:`estimate` before the first mocap pose."""


@dataclass(frozen=True)
class FilterCounts:
    """Counts since construction. ``mocap_accepted`` includes the initialising pose and
    resets; ``yaw_rejected_gate`` counts accepted poses whose yaw alone failed its gate."""

    imu_applied: int = 0
    imu_ignored_uninitialised: int = 0
    imu_rejected_invalid: int = 0
    imu_rejected_out_of_order: int = 0
    mocap_accepted: int = 0
    mocap_rejected_gate: int = 0
    mocap_rejected_too_old: int = 0
    mocap_rejected_out_of_order: int = 0
    mocap_rejected_invalid: int = 0
    yaw_rejected_gate: int = 0
    resets: int = 0

    @classmethod
    def zeros(cls) -> dict[str, int]:
        """A mutable tally with this type's keys, for the filter to increment."""
        return {f.name: 0 for f in fields(cls)}


@dataclass(frozen=True)
class StateEstimate:
    """The filter state at ``t_s`` (the newest IMU sample). World ENU; biases body FLU.

    ``covariance`` (11×11) is in the state order of :mod:`estimation.model`.
    """

    t_s: float
    position_m: Array
    velocity_m_s: Array
    accel_bias_body_m_s2: Array
    yaw_rad: float
    gyro_bias_z_rad_s: float
    covariance: Array

    @property
    def position_std_m(self) -> Array:
        out: Array = np.sqrt(np.diag(self.covariance)[POS])
        return out

    @property
    def velocity_std_m_s(self) -> Array:
        out: Array = np.sqrt(np.diag(self.covariance)[VEL])
        return out

    @property
    def accel_bias_std_m_s2(self) -> Array:
        out: Array = np.sqrt(np.diag(self.covariance)[ACC_BIAS])
        return out


@dataclass(frozen=True)
class FilterHealth:
    """Health at the caller's ``now_s``; ``ok`` is ``reasons == ()``.

    ``time_since_mocap_s`` is from the capture of the last accepted pose (``inf`` if none);
    ``nis_mean`` the running mean of the position NIS of gated poses, each clipped at the
    gate (3 when consistent);
    ``position_sigma_m`` √ of the largest eigenvalue of the position covariance;
    ``last_latency_s`` arrival − capture of the last valid pose (``nan`` if none).
    """

    ok: bool
    reasons: tuple[str, ...]
    initialised: bool
    time_since_mocap_s: float
    position_sigma_m: float
    nis_mean: float
    consecutive_rejections: int
    last_latency_s: float
    counts: FilterCounts


__all__ = [
    "FilterCounts",
    "FilterHealth",
    "FilterNotInitialisedError",
    "StateEstimate",
    "Verdict",
]
