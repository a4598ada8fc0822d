"""Lab disturbances of the paper's experiments, as force terms on the vehicles (pure).

Each kind has a batched form, one row per drone with up to K of its kind per row (a row's
unused places hold zero force), evaluated for every drone of a swarm in one array call:

* :class:`FanRows`: high-speed fans blowing horizontally. Each fan pushes along its axis
  with a Gaussian cross-section of width ``width_m`` that decays as ``1 / (1 + s / reach_m)``
  with the distance ``s`` in front of it, and not at all behind. A gust factor
  ``1 + turbulence · sin(2π f t + φ)`` per fan makes it unsteady.
* :class:`RopeRows`: a weight hung on an elastic rope and released at ``start_s``. The rope
  is a spring-damper (natural frequency ``stiffness_hz``, damping ratio ``damping``), so the
  vertical pull rises from 0, overshoots, and settles at ``m g``.
* :class:`GustRows`: a discrete gust of wind, the "1 − cosine" shape of the flight-loads
  standards: along ``direction`` the force rises from 0 to ``peak_n`` and back over
  ``duration_s`` from ``start_s``.

:class:`FanField` and :class:`SuspendedMass` are the single-vehicle forms the mock's
scenario files configure; they evaluate through the batched rows. Every force is in
newtons, in the plant's world frame (ENU, z up); times are each row's own (a swarm's
drones may be at different times, as a training batch's episodes are).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import ClassVar, Self, TypeVar

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

_Rows = TypeVar("_Rows", "FanRows", "RopeRows", "GustRows")


def stack_rows(rows: Sequence[_Rows]) -> _Rows:
    """Rows of several sets one after the other (each set's places, padded to the most)."""
    k = max(r.places for r in rows)
    out = type(rows[0]).empty(sum(r.count for r in rows), k)
    start = 0
    for r in rows:
        write_rows(out, slice(start, start + r.count), r)
        start += r.count
    return out


def write_rows(dst: _Rows, rows: slice, src: _Rows) -> None:
    """Write ``src``'s rows into ``dst``'s ``rows`` in place (its places first, the rest
    without force)."""
    if src.places > dst.places:
        raise ValueError(f"{src.places} disturbances a drone; these rows hold {dst.places}")
    for f in dataclasses.fields(dst):
        a, b = getattr(dst, f.name), getattr(src, f.name)
        if a.ndim == 1:
            a[rows] = b
        else:
            a[rows] = 0.0
            a[rows, : b.shape[1]] = b


def take_rows(src: _Rows, order: NDArray[np.intp] | Sequence[int]) -> _Rows:
    """The rows of ``src`` in ``order``."""
    p = np.asarray(order)
    return type(src)(**{f.name: getattr(src, f.name)[p] for f in dataclasses.fields(src)})


class _Places:
    """What the rows of every kind share: ``count`` drones of ``places`` places each, by the
    shape of the kind's (N, K) ``_key`` field; :meth:`empty` rows hold no force."""

    _key: ClassVar[str]

    @property
    def count(self) -> int:
        return int(getattr(self, self._key).shape[0])

    @property
    def places(self) -> int:
        return int(getattr(self, self._key).shape[1])

    @classmethod
    def empty(cls, n: int, k: int) -> Self:
        shapes = {"position_m": (n, k, 3), "direction": (n, k, 3), "turbulence": (n,)}
        fields = dataclasses.fields(cls)  # type: ignore[arg-type]
        return cls(**{f.name: np.zeros(shapes.get(f.name, (n, k))) for f in fields})


@dataclass(frozen=True)
class FanRows(_Places):
    """``K`` fans for each of ``N`` drones."""

    position_m: Array  # (N, K, 3)
    direction: Array  # (N, K, 3): unit and horizontal, or zero (no fan)
    force_n: Array  # (N, K): push on a drone on the axis, at the fan
    width_m: Array  # (N, K)
    reach_m: Array  # (N, K)
    gust_hz: Array  # (N, K)
    gust_phase_rad: Array  # (N, K)
    turbulence: Array  # (N,)
    _key: ClassVar[str] = "force_n"

    def force(self, pos_m: Array, t_s: Array) -> Array:
        """Fan force (N, 3) on drones at ``pos_m`` (N, 3) at their times ``t_s`` (N,)."""
        rel = pos_m[:, None, :] - self.position_m
        along = np.sum(rel * self.direction, axis=2)
        across2 = np.sum(rel * rel, axis=2) - along**2
        width = np.where(self.width_m > 0.0, self.width_m, 1.0)  # unused places: no force
        shape = np.exp(-across2 / (2.0 * width**2)) / (
            1.0 + np.maximum(along, 0.0) / np.where(self.reach_m > 0.0, self.reach_m, 1.0)
        )
        gust = 1.0 + self.turbulence[:, None] * np.sin(
            2.0 * math.pi * self.gust_hz * t_s[:, None] + self.gust_phase_rad
        )
        push = np.where(along > 0.0, self.force_n * shape * gust, 0.0)  # nothing behind
        out: Array = np.sum(push[:, :, None] * self.direction, axis=1)
        return out


@dataclass(frozen=True)
class RopeRows(_Places):
    """``K`` weights on elastic ropes for each of ``N`` drones (mass 0: no weight)."""

    mass_kg: Array  # (N, K)
    start_s: Array  # (N, K)
    stiffness_hz: Array  # (N, K)
    damping: Array  # (N, K), in (0, 1)
    gravity_m_s2: Array  # (N, K)
    _key: ClassVar[str] = "mass_kg"

    def force(self, t_s: Array) -> Array:
        """Vertical pull (N, 3) at the drones' times ``t_s`` (N,): each rope's step response."""
        tau = np.maximum(t_s[:, None] - self.start_s, 0.0)
        wn = 2.0 * math.pi * self.stiffness_hz
        z = self.damping
        wd = wn * np.sqrt(np.maximum(1.0 - z * z, 1e-9))
        safe_wd = np.where(wd > 0.0, wd, 1.0)
        response = 1.0 - np.exp(-z * wn * tau) * (
            np.cos(wd * tau) + z * wn / safe_wd * np.sin(wd * tau)
        )
        pull = np.where(t_s[:, None] >= self.start_s, self.mass_kg * self.gravity_m_s2, 0.0)
        out = np.zeros((self.count, 3))
        out[:, 2] = -np.sum(pull * response, axis=1)
        return out


@dataclass(frozen=True)
class GustRows(_Places):
    """``K`` discrete gusts for each of ``N`` drones (peak 0: no gust)."""

    direction: Array  # (N, K, 3): unit
    peak_n: Array  # (N, K)
    start_s: Array  # (N, K)
    duration_s: Array  # (N, K), > 0 where there is a gust
    _key: ClassVar[str] = "peak_n"

    def force(self, t_s: Array) -> Array:
        """Gust force (N, 3) at the drones' times ``t_s`` (N,)."""
        tau = t_s[:, None] - self.start_s
        duration = np.where(self.duration_s > 0.0, self.duration_s, 1.0)
        blowing = (tau >= 0.0) & (tau <= self.duration_s)
        size = np.where(
            blowing, 0.5 * self.peak_n * (1.0 - np.cos(2.0 * math.pi * tau / duration)), 0.0
        )
        out: Array = np.sum(size[:, :, None] * self.direction, axis=1)
        return out


@dataclass(frozen=True)
class Fan:
    position_m: tuple[float, float, float]
    direction: tuple[float, float]  # horizontal blowing direction (normalised here)
    force_n: float  # push on a drone on the axis, at the fan
    width_m: float = 0.5
    reach_m: float = 3.0


@dataclass(frozen=True)
class FanField:
    """A lab's fans around one vehicle; each fan's gust frequency (0.3–1.5 Hz) and phase
    are drawn from ``seed``, in the fans' order."""

    fans: tuple[Fan, ...]
    turbulence: float = 0.2
    seed: int = 0

    @cached_property
    def rows(self) -> FanRows:
        """The fans as one drone's row."""
        rows = FanRows.empty(1, max(1, len(self.fans)))
        rng = np.random.default_rng(self.seed)
        for k, fan in enumerate(self.fans):
            freq, phase = rng.uniform(0.3, 1.5), rng.uniform(0.0, 2.0 * math.pi)
            d = np.array([fan.direction[0], fan.direction[1], 0.0])
            norm = float(np.linalg.norm(d))
            if norm == 0.0:
                continue
            rows.position_m[0, k] = fan.position_m
            rows.direction[0, k] = d / norm
            rows.force_n[0, k] = fan.force_n
            rows.width_m[0, k], rows.reach_m[0, k] = fan.width_m, fan.reach_m
            rows.gust_hz[0, k], rows.gust_phase_rad[0, k] = freq, phase
        rows.turbulence[0] = self.turbulence
        return rows

    def force(self, pos_m: Array, t_s: float) -> Array:
        """Total fan force (3,) on a drone at ``pos_m`` (3,) at time ``t_s``."""
        pos = np.asarray(pos_m, dtype=np.float64).reshape(1, 3)
        out: Array = self.rows.force(pos, np.array([t_s]))[0]
        return out


@dataclass(frozen=True)
class SuspendedMass:
    mass_kg: float
    start_s: float
    stiffness_hz: float = 2.0
    damping: float = 0.2
    gravity_m_s2: float = 9.8

    @cached_property
    def rows(self) -> RopeRows:
        return RopeRows(*(np.array([[v]]) for v in dataclasses.astuple(self)))

    def force(self, t_s: float) -> Array:
        """Vertical pull (3,) of the weight: the step response of the rope's spring-damper."""
        out: Array = self.rows.force(np.array([t_s]))[0]
        return out
