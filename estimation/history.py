"""Short history of filter states, for fusing measurements that refer to the past.

The last ``length`` IMU steps: time ``t``, state ``x``, covariance ``P`` and the transition
``Φ`` from a reference time to ``t`` (the filter re-bases ``Φ`` on every correction).

Entries live in a linear buffer a few times ``length`` long, compacted when it fills, so
the live entries are always one contiguous, time-ordered slice: the filter corrects them
in place through views (no gathers), and a lookup is one ``bisect``.

The filter owns the numerics (:mod:`estimation.kalman`); this module only stores and finds.
"""

from __future__ import annotations

import bisect

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

SPARE_FACTOR = 4  # buffer = SPARE_FACTOR × length: one compaction per (SPARE_FACTOR−1) × length


class StateHistory:
    """Past states, oldest first. The arrays are exposed for in-place batched edits of the
    live slice ``[lo, newest]``."""

    def __init__(self, length: int, dim_x: int) -> None:
        capacity = SPARE_FACTOR * length
        self.x = np.zeros((capacity, dim_x))
        self.p = np.zeros((capacity, dim_x, dim_x))
        self.phi = np.zeros((capacity, dim_x, dim_x))
        self._t: list[float] = []  # buffer index → time, since the last compaction
        self._lo = 0  # live entries are [_lo, len(_t))
        self._length = length
        self._eye = np.eye(dim_x)

    def __len__(self) -> int:
        return len(self._t) - self._lo

    def reset(self, t_s: float, x: Array, p: Array) -> None:
        """Forget everything; one entry at ``t_s`` with ``Φ = I``."""
        self._t.clear()
        self._lo = 0
        self.push(t_s, x, p, self._eye)

    def push(self, t_s: float, x: Array, p: Array, phi: Array) -> None:
        if len(self._t) == self.x.shape[0]:
            self._compact()
        i = len(self._t)
        self._t.append(t_s)
        self.x[i] = x
        self.p[i] = p
        self.phi[i] = phi
        if i + 1 - self._lo > self._length:
            self._lo += 1

    def _compact(self) -> None:
        """Move the live entries to the front (they never overlap their old place)."""
        lo, hi = self._lo, len(self._t)
        for arr in (self.x, self.p, self.phi):
            arr[: hi - lo] = arr[lo:hi]
        del self._t[:lo]
        self._lo = 0

    @property
    def lo(self) -> int:
        """Buffer index of the oldest live entry."""
        return self._lo

    @property
    def newest(self) -> int:
        """Buffer index of the newest entry (the current state)."""
        return len(self._t) - 1

    def time_of(self, i: int) -> float:
        return self._t[i]

    def first_at_or_after(self, t_s: float) -> int | None:
        """Index of the oldest entry at or after ``t_s`` (the newest if ``t_s`` is later than
        every entry); ``None`` if ``t_s`` is older than the history."""
        times, lo, hi = self._t, self._lo, len(self._t)
        if t_s < times[lo]:
            return None
        return min(bisect.bisect_left(times, t_s, lo, hi), hi - 1)


__all__ = ["StateHistory"]
