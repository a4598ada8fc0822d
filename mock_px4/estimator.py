"""The firmware's position estimate from vision and the IMU, EKF2-like (pure: no clock, no I/O).

A fixed-gain second-order observer: between vision samples the estimate runs on the
acceleration (as EKF2 predicts with the IMU); a vision sample corrects it. A sample more
than :data:`VISION_GATE_M` from the estimate is rejected as an outlier; after
:data:`VISION_RESET_AFTER` rejections in a row the estimate resets to vision, as EKF2 resets
on a persistent jump. The velocity correction is the innovation over the time since the last
accepted sample (at least :data:`VISION_MIN_DT_S`), low-passed by :data:`VISION_VEL_GAIN`.
"""

from __future__ import annotations

import enum
import math

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

VISION_GATE_M = 0.5
VISION_RESET_AFTER = 25
VISION_MIN_DT_S = 0.002
VISION_POS_GAIN = 0.3
VISION_VEL_GAIN = 0.05


class Fused(enum.Enum):
    """What one vision sample did to the estimate."""

    CORRECTED = "corrected"
    RESET = "reset"  # the first sample, a stale estimate, or a persistent jump
    NOT_FINITE = "rejected_vision"
    OUTLIER = "rejected_vision_outlier"

    @property
    def accepted(self) -> bool:
        return self in (Fused.CORRECTED, Fused.RESET)


class VisionEstimator:
    """One vehicle's estimated position and velocity (ENU), from vision and acceleration."""

    def __init__(self) -> None:
        self.pos = np.full(3, np.nan)
        self.vel = np.zeros(3)
        self.valid = False  # pos holds an estimate (the first vision sample came)
        self._last_vision_s = -math.inf
        self._rejects = 0

    def pos_or_zero(self) -> Array:
        return self.pos if self.valid else np.zeros(3)

    def fuse(self, pos: Array, now_s: float, fresh: bool) -> Fused:
        """One vision sample at ``now_s``; ``fresh``: the commander still counts the
        position as valid (otherwise the estimate restarts from this sample)."""
        if not np.all(np.isfinite(pos)):
            return Fused.NOT_FINITE
        if not (fresh and self.valid) or self._rejects >= VISION_RESET_AFTER:
            self.pos, self.vel = pos.copy(), np.zeros(3)
            self.valid = True
            outcome = Fused.RESET
        else:
            innovation = pos - self.pos
            if np.linalg.norm(innovation) > VISION_GATE_M:
                self._rejects += 1
                return Fused.OUTLIER
            dt = max(now_s - self._last_vision_s, VISION_MIN_DT_S)
            self.pos = self.pos + VISION_POS_GAIN * innovation
            self.vel = self.vel + (VISION_VEL_GAIN / dt) * innovation
            outcome = Fused.CORRECTED
        self._rejects = 0
        self._last_vision_s = now_s
        return outcome

    def predict(self, accel: Array, h: float) -> None:
        """One period ``h`` on the acceleration ``accel`` (world frame)."""
        if self.valid:
            self.vel = self.vel + accel * h
            self.pos = self.pos + self.vel * h
