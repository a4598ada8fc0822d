"""Parameters of the mocap + IMU filter, validated once at construction.

Defaults suit a small quadrotor (a MEMS IMU of the ICM-20602 class, with some vibration) and
a lab motion-capture system (about 1 mm, a few mrad). Noise densities are per √Hz: a white
noise of density ``σ`` sampled at ``f`` Hz has a per-sample standard deviation ``σ √f``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

PredictBackend = Literal["numpy", "filterpy"]

_POSITIVE = (
    "accel_noise_m_s2_per_rthz",
    "accel_bias_walk_m_s3_per_rthz",
    "gyro_noise_rad_s_per_rthz",
    "gyro_bias_walk_rad_s2_per_rthz",
    "mocap_position_sigma_m",
    "mocap_yaw_sigma_rad",
    "gate_chi2_position",
    "gate_chi2_yaw",
    "init_position_sigma_m",
    "init_velocity_sigma_m_s",
    "init_accel_bias_sigma_m_s2",
    "init_yaw_sigma_rad",
    "init_gyro_bias_sigma_rad_s",
    "gravity_m_s2",
    "health_max_mocap_age_s",
    "health_max_position_sigma_m",
    "health_max_nis_mean",
)


class KalmanConfigError(ValueError):
    """A :class:`KalmanConfig` field has a value outside its rule."""


@dataclass(frozen=True)
class KalmanConfig:
    """Every tunable of :class:`estimation.kalman.MocapImuFilter`.

    Noise model
        ``accel_noise_m_s2_per_rthz``: accelerometer white-noise density (vibration included).
        ``accel_bias_walk_m_s3_per_rthz``: random walk of the accelerometer bias.
        ``gyro_noise_rad_s_per_rthz``, ``gyro_bias_walk_rad_s2_per_rthz``: the same for the gyro.
        ``mocap_position_sigma_m``, ``mocap_yaw_sigma_rad``: mocap noise (1σ, white).
    Gating
        ``gate_chi2_position``: a pose whose position NIS exceeds this is rejected (default:
        χ²(3 DoF) at 99.9 %). ``gate_chi2_yaw``: above this the pose's yaw alone is dropped
        (χ²(1 DoF) at 99.9 %). ``reset_after_rejections``: if set, that many consecutive gated
        poses re-initialise the position from the latest one (velocity and bias are kept,
        their covariance re-inflated); ``None`` (default) never resets and leaves it to
        :meth:`health` to report the inconsistency.
    Initialisation
        ``init_*_sigma_*``: 1σ of the state taken from the first pose (position from the pose,
        velocity and biases zero).
    Latency
        ``history_len``: IMU steps kept for delayed poses (128 = 128 ms at 1 kHz, 0.5 s at
        250 Hz); an older capture time is rejected. ``max_capture_lead_s``: a capture time up
        to this far after the newest IMU sample is fused by extrapolating that sample's
        state; later ones are rejected as out of order.
    Health (:meth:`health` is ``ok`` only within all of these)
        ``health_max_mocap_age_s``: since the capture of the last accepted pose.
        ``health_max_position_sigma_m``: √ of the largest eigenvalue of the position block.
        ``health_max_nis_mean``: running mean of the position NIS of every pose that reached
        the gate, each clipped at ``gate_chi2_position`` (3 when consistent; the gate value
        when every pose is rejected).
        ``health_max_consecutive_rejections``: gated poses in a row.
        ``nis_window``: samples of that running (exponential) mean.
    Other
        ``gravity_m_s2``: g of the world gravity vector ``(0, 0, −g)`` (the plant's 9.8).
        ``predict_backend``: ``"numpy"`` (fixed-structure predict, the default) or
        ``"filterpy"`` (``KalmanFilter.predict``, the reference the tests compare against).
    """

    accel_noise_m_s2_per_rthz: float = 0.005
    accel_bias_walk_m_s3_per_rthz: float = 1e-3
    gyro_noise_rad_s_per_rthz: float = 3e-4
    gyro_bias_walk_rad_s2_per_rthz: float = 1e-4
    mocap_position_sigma_m: float = 0.001
    mocap_yaw_sigma_rad: float = 0.005
    gate_chi2_position: float = 16.27
    gate_chi2_yaw: float = 10.83
    reset_after_rejections: int | None = None
    init_position_sigma_m: float = 0.01
    init_velocity_sigma_m_s: float = 0.5
    init_accel_bias_sigma_m_s2: float = 0.3
    init_yaw_sigma_rad: float = 0.05
    init_gyro_bias_sigma_rad_s: float = 0.05
    history_len: int = 128
    max_capture_lead_s: float = 0.005
    health_max_mocap_age_s: float = 0.1
    health_max_position_sigma_m: float = 0.02
    health_max_nis_mean: float = 10.0
    health_max_consecutive_rejections: int = 20
    nis_window: int = 50
    gravity_m_s2: float = 9.8
    predict_backend: PredictBackend = "numpy"

    def __post_init__(self) -> None:
        for name in _POSITIVE:
            value = getattr(self, name)
            if not (_is_number(value) and math.isfinite(value) and value > 0.0):
                raise KalmanConfigError(
                    f"KalmanConfig.{name} must be finite and > 0, got {value!r}"
                )
        _check_int("history_len", self.history_len, 2)
        _check_int("health_max_consecutive_rejections", self.health_max_consecutive_rejections, 1)
        _check_int("nis_window", self.nis_window, 1)
        if self.reset_after_rejections is not None:
            _check_int("reset_after_rejections", self.reset_after_rejections, 1)
        lead = self.max_capture_lead_s
        if not (_is_number(lead) and math.isfinite(lead) and lead >= 0.0):
            raise KalmanConfigError(f"KalmanConfig.max_capture_lead_s must be >= 0, got {lead!r}")
        if self.predict_backend not in ("numpy", "filterpy"):
            raise KalmanConfigError(
                f"KalmanConfig.predict_backend must be 'numpy' or 'filterpy', "
                f"got {self.predict_backend!r}"
            )


def _is_number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _check_int(name: str, value: object, minimum: int) -> None:
    if not (isinstance(value, int) and not isinstance(value, bool) and value >= minimum):
        raise KalmanConfigError(
            f"KalmanConfig.{name} must be an integer >= {minimum}, got {value!r}"
        )


__all__ = ["KalmanConfig", "KalmanConfigError", "PredictBackend"]
