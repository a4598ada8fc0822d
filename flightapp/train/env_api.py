"""The contract between the trainer and its environments (numpy only)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True)
class StepResult:
    """One step of K environments.

    ``obs`` is the observation to act on next: for an environment whose episode just
    ended it is already the first observation of its new episode (auto-reset), and the
    last observation of the ended episode is in ``final_obs`` (needed to bootstrap the
    value of a time-limit truncation). ``terminated`` (failure, e.g. out of bounds: value
    0 after it) and ``truncated`` (time limit: bootstrap from ``final_obs``) are never both
    true for one environment.
    """

    obs: Array  # (K, obs_dim)
    reward: Array  # (K,)
    terminated: BoolArray  # (K,)
    truncated: BoolArray  # (K,)
    final_obs: Array  # (K, obs_dim); equals obs where the episode did not end


class BatchedEnv(Protocol):
    """K independent episodes stepped together in arrays."""

    num_envs: int
    obs_dim: int
    act_dim: int

    def reset(self, seed: int) -> Array:
        """Start K fresh episodes from ``seed``; returns obs (K, obs_dim)."""
        ...

    def step(self, action: Array) -> StepResult:
        """Apply raw actions (K, act_dim) (the env maps them to gains) and advance one step."""
        ...

    @property
    def episodes_started(self) -> int:
        """Episodes begun since the last reset, including the first K."""
        ...
