"""The indoor geofence: a polygon (a box is a 4-gon) between a floor and a ceiling, shrunk
by a margin, and the check that a setpoint still lets the drone stop inside it.

A commanded acceleration ``u`` is accepted only if, after one control period under ``u``,
braking at ``brake_m_s2`` stops the drone at a point whose whole straight path stays at
least ``margin_m`` inside the fence. World frame ENU (z up), metres.
"""

from __future__ import annotations

import math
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
    """The polygon's edges, precomputed once (the check runs every control period), each
    field (1, K): one row, broadcast against a column of points."""

    a_x: Array  # starts
    a_y: Array
    ab_x: Array  # start → end
    ab_y: Array
    inv_len2: Array  # 1 / |ab|²
    b_y: Array  # ends' y
    x_slope: Array  # Δx/Δy; 0 for horizontal edges, which never cross a ray along +x


@dataclass(frozen=True)
class Fence:
    polygon_xy: Array  # (K, 2), counter-clockwise, K >= 3
    floor_m: float
    ceiling_m: float
    margin_m: float
    _edges: _Edges = field(init=False, repr=False, compare=False)
    # A convex polygon's edges as half-planes (nx, ny, c): n the inward unit normal, and
    # n·q − c the signed distance of q to the edge's line; None for a non-convex polygon.
    _half_planes: tuple[tuple[float, float, float], ...] | None = field(
        init=False, repr=False, compare=False
    )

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
        object.__setattr__(self, "_half_planes", _half_planes_of(poly))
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

    def convex_clearance(self, x: float, y: float, z: float) -> float | None:
        """:meth:`clearance` of one point on plain floats, if the polygon is convex and the
        point inside it (there the distance to the boundary is the least distance to an
        edge's line); None otherwise. The flight app asks every period."""
        planes = self._half_planes
        if planes is None:
            return None
        c = min(z - self.floor_m, self.ceiling_m - z)
        for nx, ny, offset in planes:
            c = min(c, nx * x + ny * y - offset)
        return c if c >= 0.0 else None


@dataclass(frozen=True)
class FenceVerdict:
    ok: bool
    stop_point_m: Array  # where braking from the predicted state would end
    clearance_m: float  # the least clearance along the braking path


def _half_planes_of(poly: Array) -> tuple[tuple[float, float, float], ...] | None:
    """The edges of a counter-clockwise ``poly`` as inward half-planes, None unless convex."""
    ab = np.roll(poly, -1, axis=0) - poly
    turns = ab[:, 0] * np.roll(ab[:, 1], -1) - ab[:, 1] * np.roll(ab[:, 0], -1)
    if np.any(turns < 0.0):
        return None
    planes = []
    for (ax, ay), (dx, dy) in zip(poly.tolist(), ab.tolist(), strict=True):
        length = math.hypot(dx, dy)
        nx, ny = -dy / length, dx / length  # left of the edge: inside
        planes.append((nx, ny, nx * ax + ny * ay))
    return tuple(planes)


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
    ``reaction_s``: the vehicle must first tilt the other way (motor lag, attitude loop).

    On plain floats. In a convex fence, with both ends of the braking path inside, the
    least clearance along the path is at one of its ends (the clearance is a minimum of
    affine functions there, so concave along a segment): two points, no arrays. Otherwise
    the path is sampled at :data:`PATH_SAMPLES` points."""
    (px, py, pz), (vx, vy, vz), (ux, uy, uz) = pos.tolist(), vel.tolist(), u.tolist()
    half_dt2 = 0.5 * dt_s * dt_s
    wx, wy, wz = vx + ux * dt_s, vy + uy * dt_s, vz + uz * dt_s  # velocity after dt_s
    # Where braking starts (reaction_s after the period) and, at brake_m_s2, ends.
    bx = px + vx * dt_s + ux * half_dt2 + wx * reaction_s
    by = py + vy * dt_s + uy * half_dt2 + wy * reaction_s
    bz = pz + vz * dt_s + uz * half_dt2 + wz * reaction_s
    k = math.sqrt(wx * wx + wy * wy + wz * wz) / (2.0 * brake_m_s2)
    sx, sy, sz = bx + wx * k, by + wy * k, bz + wz * k
    stop = np.array([sx, sy, sz])
    here, there = fence.convex_clearance(px, py, pz), fence.convex_clearance(sx, sy, sz)
    if here is not None and there is not None:
        clearance = min(here, there)
    else:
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
    flat = ab[:, 1] == 0.0
    x_slope = np.where(flat, 0.0, ab[:, 0] / np.where(flat, 1.0, ab[:, 1]))
    rows = (a[:, 0], a[:, 1], ab[:, 0], ab[:, 1], 1.0 / (ab * ab).sum(axis=1), b[:, 1], x_slope)
    return _Edges(*(np.ascontiguousarray(r)[None] for r in rows))


def _polygon_clearance(edges: _Edges, q: Array) -> Array:
    """Distance from each point of ``q`` (P, 2) to the polygon's edges, positive inside
    (even-odd rule); shape (P,). Component-wise on (P, K) arrays, without ``np.clip`` or
    ``np.errstate``, whose own overhead outweighs the arithmetic on a handful of points."""
    e = edges
    qx, qy = q[:, 0:1], q[:, 1:2]
    rx, ry = qx - e.a_x, qy - e.a_y  # (P, K): from each edge's start
    t = np.minimum(np.maximum((rx * e.ab_x + ry * e.ab_y) * e.inv_len2, 0.0), 1.0)
    ox, oy = rx - t * e.ab_x, ry - t * e.ab_y  # from the nearest point of each edge
    dist = np.sqrt((ox * ox + oy * oy).min(axis=1))
    # Even-odd ray casting along +x.
    crosses = (e.a_y > qy) != (e.b_y > qy)
    inside = np.count_nonzero(crosses & (qx < e.a_x + ry * e.x_slope), axis=1) % 2 == 1
    out: Array = np.where(inside, dist, -dist)
    return out
