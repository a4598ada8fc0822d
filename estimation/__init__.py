"""Motion-capture + IMU Kalman fusion: position, velocity, accelerometer bias and yaw.

Pure numpy/filterpy code with no I/O and no clock of its own, like the control core: every
measurement carries its timestamps. Nothing in this package imports asyncio, zenoh,
pymavlink, mavsdk or torch.

* :mod:`estimation.measurements`: :class:`ImuSample`, :class:`MocapPose` (typed, stamped).
* :mod:`estimation.config`: :class:`KalmanConfig`, every tunable, validated.
* :mod:`estimation.model`: state layout and the discrete model ``x' = F x + u``.
* :mod:`estimation.history`: the short state history used for delayed poses.
* :mod:`estimation.kalman`: :class:`MocapImuFilter` (latency, gating, dropouts, health).
* :mod:`estimation.report`: verdicts, counts, :class:`StateEstimate`, :class:`FilterHealth`.
"""

from estimation.config import KalmanConfig, KalmanConfigError
from estimation.kalman import MocapImuFilter
from estimation.measurements import ImuSample, MeasurementShapeError, MocapPose
from estimation.report import (
    FilterCounts,
    FilterHealth,
    FilterNotInitialisedError,
    StateEstimate,
    Verdict,
)

__all__ = [
    "FilterCounts",
    "FilterHealth",
    "FilterNotInitialisedError",
    "ImuSample",
    "KalmanConfig",
    "KalmanConfigError",
    "MeasurementShapeError",
    "MocapImuFilter",
    "MocapPose",
    "StateEstimate",
    "Verdict",
]
