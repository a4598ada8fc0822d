"""A tiny gain-tuning problem that implements :mod:`flightapp.train.env_api`, for tests.

A first-order plant ``ẋ = −k x + w`` under a constant disturbance ``w``; each step the agent
picks the gain ``k = ReLU(a) + ε`` (as the real environments map actions to gains) and pays
``x² + c k²`` for the state it reaches. In steady state ``x = w / k``, so the cost per step is
``w²/k² + c k²``, minimised by ``k* = (w²/c)^{1/4}``; :func:`optimal_constant_gain` finds the
best constant gain for the finite, randomly started episodes by a 1-D search.

Episodes last ``episode_steps`` steps (time-limit truncation) and end early, terminated, when
``|x| > bound``, with a constant ``termination_penalty``. The penalty must not depend on the
steps left: the observation holds no time, and such a penalty makes the reward non-Markov
(PPO with a well-fitted critic then fails to leave the runaway region).

Observation: ``[x, ẋ]`` with ``ẋ`` the finite difference of the last step (0 at the start
of an episode). The step is the exact solution over ``dt_s`` for the chosen k.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from flightapp.control.gain_contract import squash
from flightapp.train.env_api import Array, StepResult

Policy = Callable[[Array], Array]
"""Maps observations (K, 2) to raw actions (K, 1)."""


@dataclass(frozen=True)
class ToyGainParams:
    """Parameters of :class:`ToyGainEnv`."""

    disturbance: float = 1.0  # w, constant input to the plant
    gain_cost: float = 0.2  # c, weight of k² in the step cost
    dt_s: float = 0.1  # step length
    episode_steps: int = 50  # time limit (truncation)
    bound: float = 3.0  # |x| above this terminates the episode
    termination_penalty: float = 200.0  # subtracted from the reward of a terminating step
    gain_eps: float = 0.05  # ε of k = ReLU(a) + ε
    x0_low: float = 0.0  # initial x ~ U(x0_low, x0_high)
    x0_high: float = 1.0

    def __post_init__(self) -> None:
        checks = {
            "gain_cost": self.gain_cost > 0,
            "dt_s": self.dt_s > 0,
            "episode_steps": self.episode_steps > 0,
            "bound": self.bound > max(abs(self.x0_low), abs(self.x0_high)),
            "gain_eps": self.gain_eps > 0,
            "x0_high": self.x0_high >= self.x0_low,
        }
        bad = [name for name, ok in checks.items() if not ok]
        if bad:
            raise ValueError(f"ToyGainParams: invalid {', '.join(bad)}")


def steady_state_optimal_gain(params: ToyGainParams) -> float:
    """``k* = (w²/c)^{1/4}``, the gain that minimises the steady-state cost per step."""
    return float((params.disturbance**2 / params.gain_cost) ** 0.25)


class ToyGainEnv:
    """K independent toy plants stepped together (a :class:`~env_api.BatchedEnv`)."""

    obs_dim = 2
    act_dim = 1

    def __init__(self, num_envs: int = 8, params: ToyGainParams | None = None) -> None:
        if num_envs < 1:
            raise ValueError(f"ToyGainEnv: num_envs must be >= 1, got {num_envs}")
        self.num_envs = num_envs
        self.params = params if params is not None else ToyGainParams()
        self._rng = np.random.default_rng(0)
        self._x = np.zeros(num_envs)
        self._xdot = np.zeros(num_envs)
        self._t = np.zeros(num_envs, dtype=np.int64)
        self._episodes = 0

    @property
    def episodes_started(self) -> int:
        """Episodes begun since the last reset, including the first K."""
        return self._episodes

    def reset(self, seed: int) -> Array:
        """Start K fresh episodes from ``seed``; returns obs (K, 2)."""
        self._rng = np.random.default_rng(seed)
        self._x = self._draw_x0(self.num_envs)
        self._xdot = np.zeros(self.num_envs)
        self._t = np.zeros(self.num_envs, dtype=np.int64)
        self._episodes = self.num_envs
        return self._obs()

    def step(self, action: Array) -> StepResult:
        """Apply raw actions (K, 1): gain ``ReLU(a) + ε``, one exact step, auto-reset."""
        p = self.params
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (self.num_envs, 1):
            raise ValueError(
                f"ToyGainEnv.step: action shaped {a.shape}, expected ({self.num_envs}, 1)"
            )
        k = gain_from_action(a[:, 0], p.gain_eps)
        x_ss = p.disturbance / k
        x_new = x_ss + (self._x - x_ss) * np.exp(-k * p.dt_s)
        self._xdot = (x_new - self._x) / p.dt_s
        self._x = x_new
        self._t = self._t + 1
        reward = -(x_new**2 + p.gain_cost * k**2)
        terminated = np.abs(x_new) > p.bound
        reward = reward - terminated * p.termination_penalty
        truncated = ~terminated & (self._t >= p.episode_steps)
        final_obs = self._obs()
        self._restart(terminated | truncated)
        return StepResult(self._obs(), reward, terminated, truncated, final_obs)

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue exactly (plain Python values)."""
        return {
            "x": self._x.tolist(),
            "xdot": self._xdot.tolist(),
            "t": self._t.tolist(),
            "episodes": self._episodes,
            "rng": self._rng.bit_generator.state,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state_dict` returned."""
        self._x = np.asarray(state["x"], dtype=np.float64)
        self._xdot = np.asarray(state["xdot"], dtype=np.float64)
        self._t = np.asarray(state["t"], dtype=np.int64)
        self._episodes = int(state["episodes"])
        self._rng.bit_generator.state = state["rng"]

    def _restart(self, done: np.ndarray) -> None:
        n = int(done.sum())
        if n:
            self._x[done] = self._draw_x0(n)
            self._xdot[done] = 0.0
            self._t[done] = 0
            self._episodes += n

    def _draw_x0(self, n: int) -> Array:
        return self._rng.uniform(self.params.x0_low, self.params.x0_high, size=n)

    def _obs(self) -> Array:
        return np.stack([self._x, self._xdot], axis=1)


def gain_from_action(action: Array, eps: float) -> Array:
    """``k = ReLU(a) + ε``: positive for any raw action (the policies' own squashing)."""
    return squash(action, eps)


@dataclass(frozen=True)
class ToyEvaluation:
    """Outcome of :func:`evaluate_policy` over K first episodes."""

    mean_return: float  # undiscounted return per episode
    late_gain: float  # mean gain over the second half of the episodes that did not terminate
    terminated_fraction: float


def evaluate_policy(
    policy: Policy, params: ToyGainParams, seed: int, num_envs: int = 64
) -> ToyEvaluation:
    """Run the first episode of ``num_envs`` plants under ``policy`` (no exploration)."""
    env = ToyGainEnv(num_envs, params)
    obs = env.reset(seed)
    returns = np.zeros(num_envs)
    alive = np.ones(num_envs, dtype=bool)
    late_gains: list[Array] = []
    for t in range(params.episode_steps):
        action = np.asarray(policy(obs), dtype=np.float64).reshape(num_envs, 1)
        if t >= params.episode_steps // 2:
            late_gains.append(gain_from_action(action[:, 0], params.gain_eps)[alive])
        result = env.step(action)
        returns += np.where(alive, result.reward, 0.0)
        alive &= ~result.terminated
        obs = result.obs
    late = np.concatenate(late_gains)
    return ToyEvaluation(
        mean_return=float(returns.mean()),
        late_gain=float(late.mean()) if late.size else float("nan"),
        terminated_fraction=float(1.0 - alive.mean()),
    )


def constant_gain_policy(gain: float, params: ToyGainParams) -> Policy:
    """The raw action that makes ``ReLU(a) + ε`` equal ``gain`` at every step."""
    action = gain - params.gain_eps
    return lambda obs: np.full((obs.shape[0], 1), action)


def optimal_constant_gain(params: ToyGainParams, seed: int = 0, num_envs: int = 64) -> float:
    """Best constant gain for :func:`evaluate_policy`'s episodes: a grid, then a finer grid."""

    def ret(gain: float) -> float:
        policy = constant_gain_policy(gain, params)
        return evaluate_policy(policy, params, seed, num_envs).mean_return

    grid = np.geomspace(params.gain_eps + 0.05, 20.0, 120)
    best = float(grid[int(np.argmax([ret(g) for g in grid]))])
    fine = np.linspace(best * 0.93, best * 1.07, 141)
    return float(fine[int(np.argmax([ret(g) for g in fine]))])
