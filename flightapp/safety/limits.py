"""The safety configuration the app flies with: ``deploy/geofence.yaml`` resolved by
:func:`flightapp.config.load_geofence` into plain values (pure, no I/O). It lives here,
below the configuration layer, so that the monitor needs nothing of ``config/``."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from flightapp.safety.geofence import Fence


@dataclass(frozen=True)
class SafetyConfig:
    """``deploy/geofence.yaml`` resolved: the fence and every safety threshold."""

    path: Path
    name: str
    fence: Fence
    brake_accel_m_s2: float
    action: str  # "hold" | "land"
    speed_max_m_s: float
    accel_max_m_s2: float
    tilt_max_rad: float
    mocap_timeout_s: float
    neighbour_stale_after_s: float
    neighbour_land_after_s: float
