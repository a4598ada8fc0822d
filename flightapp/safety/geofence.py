"""The indoor geofence: a polygon (a box is a 4-gon) between a floor and a ceiling, shrunk
by a margin, and the check that a setpoint still lets the drone stop inside it.

A commanded acceleration ``u`` is accepted only if, after one control period under ``u``,
braking at ``brake_m_s2`` stops the drone at a point whose whole straight path stays at
least ``margin_m`` inside the fence. World frame ENU (z up), metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]
PATH_SAMPLES = 8  # points checked along the braking path (for non-convex polygons)
REACTION_S = 0.5  # at 3 m/s a bare v²/2a overshot by 0.9 m; 0.3 s still let one drone 5 mm out
_PATH_FRACTIONS = np.linspace(0.0, 1.0, PATH_SAMPLES)[:, None]


class FenceError(ValueError):
    """A fence that cannot be flown (degenerate polygon, floor above ceiling, ...)."""


@dataclass(frozen=True)
class Fence:
    polygon_xy: Array  # (K, 2), counter-clockwise, K >= 3
    floor_m: float
    ceiling_m: float
    margin_m: float

    def __post_init__(self) -> None:
        poly = np.asarray(self.polygon_xy, dtype=np.float64)
        if poly.ndim != 2 or poly.shape[0] < 3 or poly.shape[1] != 2:
            raise FenceError("polygon: needs at least 3 (x, y) vertices")
        area = _signed_area(poly)
        if abs(area) < 1e-6:
            raise FenceError("polygon: has no area")
        if area < 0:
            poly = poly[::-1].copy()  # store counter-clockwise
        object.__setattr__(self, "polygon_xy", poly)
        if not self.ceiling_m > self.floor_m:
            raise FenceError(f"ceiling_m {self.ceiling_m} must be above floor_m {self.floor_m}")
        if self.margin_m < 0:
            raise FenceError("margin_m must be >= 0")
        if self.ceiling_m - self.floor_m <= 2 * self.margin_m:
            raise FenceError("margin_m leaves no room between floor and ceiling")

    @staticmethod
    def box(x: tuple[float, float], y: tuple[float, float], **kw: float) -> Fence:
        corners = np.array([[x[0], y[0]], [x[1], y[0]], [x[1], y[1]], [x[0], y[1]]])
        return Fence(corners, **kw)

    def clearance(self, p: Array) -> float:
        """Signed distance from ``p`` (3,) to the fence boundary: > 0 inside."""
        return float(self.clearances(np.asarray(p, dtype=np.float64)[None, :])[0])

    def clearances(self, points: Array) -> Array:
        """:meth:`clearance` of each of ``points`` (P, 3), in one vectorised pass."""
        horizontal = _polygon_clearance(self.polygon_xy, points[:, :2])
        vertical = np.minimum(points[:, 2] - self.floor_m, self.ceiling_m - points[:, 2])
        out: Array = np.minimum(horizontal, vertical)
        return out

    def inside(self, p: Array) -> bool:
        """``p`` is at least ``margin_m`` inside."""
        return self.clearance(p) >= self.margin_m


@dataclass(frozen=True)
class FenceVerdict:
    ok: bool
    stop_point_m: Array  # where braking from the predicted state would end
    clearance_m: float  # the least clearance along the braking path


def stopping_point(pos: Array, vel: Array, brake_m_s2: float) -> Array:
    """Where constant deceleration ``brake_m_s2`` against ``vel`` stops the drone."""
    speed = float(np.linalg.norm(vel))
    return pos + vel * (speed / (2.0 * brake_m_s2))


def check_setpoint(
    fence: Fence,
    pos: Array,
    vel: Array,
    u: Array,
    dt_s: float,
    brake_m_s2: float,
    reaction_s: float = REACTION_S,
) -> FenceVerdict:
    """Can the drone at ``pos``/``vel`` fly ``u`` (m/s², net of gravity) for ``dt_s`` and
    still stop inside the fence (with its margin)? Braking starts only after
    ``reaction_s``: the vehicle must first tilt the other way (motor lag, attitude loop)."""
    pos_next = pos + vel * dt_s + 0.5 * u * dt_s**2
    vel_next = vel + u * dt_s
    stop = stopping_point(pos_next + vel_next * reaction_s, vel_next, brake_m_s2)
    path = pos + _PATH_FRACTIONS * (stop - pos)
    clearance = float(fence.clearances(path).min())
    return FenceVerdict(clearance >= fence.margin_m, stop, clearance)


def braking_accel(vel: Array, brake_m_s2: float, gain_per_s: float = 3.0) -> Array:
    """A velocity-damping acceleration no larger than ``brake_m_s2``."""
    u = -gain_per_s * vel
    norm = float(np.linalg.norm(u))
    return u if norm <= brake_m_s2 else u * (brake_m_s2 / norm)


def _signed_area(poly: Array) -> float:
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def _polygon_clearance(poly: Array, q: Array) -> Array:
    """Distance from each point of ``q`` (P, 2) to the polygon's edges, positive inside
    (even-odd rule); shape (P,)."""
    a, b = poly, np.roll(poly, -1, axis=0)  # (K, 2) edge starts and ends
    ab = b - a
    rel = q[:, None, :] - a[None, :, :]  # (P, K, 2)
    t = np.clip(np.einsum("pkj,kj->pk", rel, ab) / np.einsum("kj,kj->k", ab, ab), 0.0, 1.0)
    nearest = a[None, :, :] + t[:, :, None] * ab[None, :, :]
    dist = np.sqrt(np.min(np.sum((q[:, None, :] - nearest) ** 2, axis=2), axis=1))
    # Even-odd ray casting along +x.
    qy = q[:, 1:2]
    crosses = (a[None, :, 1] > qy) != (b[None, :, 1] > qy)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_at = a[None, :, 0] + (qy - a[None, :, 1]) * ab[None, :, 0] / ab[None, :, 1]
    inside = np.count_nonzero(crosses & (q[:, 0:1] < x_at), axis=1) % 2 == 1
    out: Array = np.where(inside, dist, -dist)
    return out
