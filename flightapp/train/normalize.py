"""Running observation statistics, saved with the policy (numpy only).

The trainer feeds every collected observation to :class:`RunningMeanStd` and acts on
``normalize(obs)``; the statistics travel in the checkpoint (and the exported policy) as
plain Python lists, so a runtime can rebuild them without torch.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from flightapp.control.gain_contract import normalise_observation, observation_scale

Array = NDArray[np.float64]


class RunningMeanStd:
    """Mean and (population) variance of a stream of batches, per feature.

    Batches are merged with the parallel-variance rule of Chan, Golub and LeVeque, so the
    result equals ``np.mean`` / ``np.var`` over all rows seen, whatever the batch sizes.
    Before the first update ``mean`` is 0 and ``var`` is 1 (``normalize`` is the identity).
    """

    def __init__(self, shape: tuple[int, ...]) -> None:
        self.shape = tuple(int(n) for n in shape)
        self.mean: Array = np.zeros(self.shape)
        self.var: Array = np.ones(self.shape)
        self.count = 0.0

    def update(self, batch: ArrayLike) -> None:
        """Merge a batch of rows shaped ``(N, *shape)``; every value must be finite."""
        x = np.asarray(batch, dtype=np.float64)
        if x.shape[1:] != self.shape:
            raise ValueError(f"RunningMeanStd: rows shaped {x.shape[1:]}, expected {self.shape}")
        if not np.all(np.isfinite(x)):
            raise ValueError("RunningMeanStd: non-finite value in an update batch")
        if x.shape[0] > 0:
            self.update_from_moments(x.mean(axis=0), x.var(axis=0), float(x.shape[0]))

    def update_from_moments(self, batch_mean: Array, batch_var: Array, batch_count: float) -> None:
        """Merge the moments of a batch of ``batch_count`` rows."""
        total = self.count + batch_count
        delta = batch_mean - self.mean
        m2 = self.var * self.count + batch_var * batch_count
        m2 = m2 + delta**2 * self.count * batch_count / total
        self.mean = self.mean + delta * batch_count / total
        self.var = m2 / total
        self.count = total

    def normalize(self, x: ArrayLike, clip: float = 10.0) -> Array:
        """``(x - mean) / sqrt(var + 1e-8)``, clipped to ``[-clip, clip]``: the runtime's
        normalisation (:func:`~flightapp.control.gain_contract.normalise_observation`)."""
        return normalise_observation(x, self.mean, observation_scale(self.var), clip)

    def state_dict(self) -> dict[str, Any]:
        """The statistics as plain Python values (lists and floats)."""
        return {
            "shape": list(self.shape),
            "mean": self.mean.tolist(),
            "var": self.var.tolist(),
            "count": float(self.count),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state_dict` returned; the shape must match."""
        shape = tuple(int(n) for n in state["shape"])
        if shape != self.shape:
            raise ValueError(f"RunningMeanStd: saved shape {shape}, expected {self.shape}")
        self.mean = np.asarray(state["mean"], dtype=np.float64).reshape(shape)
        self.var = np.asarray(state["var"], dtype=np.float64).reshape(shape)
        self.count = float(state["count"])

    @classmethod
    def from_state_dict(cls, state: dict[str, Any]) -> RunningMeanStd:
        """A new instance holding the saved statistics."""
        rms = cls(tuple(int(n) for n in state["shape"]))
        rms.load_state_dict(state)
        return rms
