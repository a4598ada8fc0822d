"""The indoor geofence: a polygon (a box is a 4-gon) between a floor and a ceiling, shrunk
by a margin, and the check that a setpoint still lets the drone stop inside it.

A commanded acceleration ``u`` is accepted only if, after one control period under ``u``,
braking at ``brake_m_s2`` stops the drone at a point whose whole straight path stays at
least ``margin_m`` inside the fence. World frame ENU (z up), metres.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from flightapp.control.sig import clip_norm

Array = NDArray[np.float64]
PATH_SAMPLES = 8  # points checked along the braking path (for non-convex polygons)
REACTION_S = 0.5  # at 3 m/s a bare v²/2a overshot by 0.9 m; 0.3 s still let one drone 5 mm out
_PATH_FRACTIONS = np.linspace(0.0, 1.0, PATH_SAMPLES)[:, None]


class FenceError(ValueError):
    """A fence that cannot be flown (degenerate polygon, floor above ceiling, ...)."""


class _Edges(NamedTuple):
    """The polygon's edges, precomputed once (the check runs every control period)."""

    a: Array  # (1, K, 2) starts
    ab: Array  # (1, K, 2) start → end
    inv_len2: Array  # (1, K) 1 / |ab|²
    a_y: Array  # (1, K)
    b_y: Array  # (1, K)
    x_slope: Array  # (1, K) Δx/Δy (inf/nan for horizontal edges, which never cross)


@dataclass(frozen=True)
class Fence:
    polygon_xy: Array  # (K, 2), counter-clockwise, K >= 3
    floor_m: float
    ceiling_m: float
    margin_m: float
    _edges: _Edges = field(init=False, repr=False, compare=False)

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
        object.__setattr__(self, "_edges", _edges_of(poly))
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
        horizontal = _polygon_clearance(self._edges, points[:, :2])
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
    return clip_norm(-gain_per_s * vel, brake_m_s2)


def _signed_area(poly: Array) -> float:
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def _edges_of(poly: Array) -> _Edges:
    a, b = poly, np.roll(poly, -1, axis=0)
    ab = b - a
    with np.errstate(divide="ignore", invalid="ignore"):
        x_slope = ab[:, 0] / ab[:, 1]
    return _Edges(
        a[None], ab[None], 1.0 / (ab * ab).sum(axis=1)[None], a[None, :, 1], b[None, :, 1],
        x_slope[None],
    )  # fmt: skip


def _polygon_clearance(edges: _Edges, q: Array) -> Array:
    """Distance from each point of ``q`` (P, 2) to the polygon's edges, positive inside
    (even-odd rule); shape (P,)."""
    a, ab = edges.a, edges.ab
    rel = q[:, None, :] - a  # (P, K, 2)
    t = np.clip((rel * ab).sum(axis=2) * edges.inv_len2, 0.0, 1.0)
    off = rel - t[:, :, None] * ab  # from the nearest point of each edge
    dist = np.sqrt((off * off).sum(axis=2).min(axis=1))
    # Even-odd ray casting along +x.
    qy = q[:, 1:2]
    crosses = (edges.a_y > qy) != (edges.b_y > qy)
    with np.errstate(invalid="ignore"):
        x_at = a[:, :, 0] + (qy - edges.a_y) * edges.x_slope
    inside = np.count_nonzero(crosses & (q[:, 0:1] < x_at), axis=1) % 2 == 1
    out: Array = np.where(inside, dist, -dist)
    return out
