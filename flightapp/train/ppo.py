"""PPO + GAE trainer of the DRL gain optimiser (docs/equations.md §10, paper Algorithm 1 and
Table 2).

It reads top to bottom like CleanRL's ``ppo_continuous_action.py``:

1. :class:`PPOConfig` holds every setting; each field's docstring is its CLI help.
2. :func:`compute_gae` is pure numpy and unit-tested: a time-limit truncation bootstraps from
   ``V(final_obs)``, a termination from 0, and the recursion stops at both.
3. :class:`Actor` / :class:`Critic` are tanh MLPs; the exploration std follows a schedule
   (:func:`exploration_std`) and is not learned.
4. :func:`train` runs ``stages`` stages of iterations: rollout → GAE → ``update_epochs`` epochs
   of minibatch PPO, then one row of ``progress.csv`` and one ``checkpoint.pt``. Each stage
   starts from the previous actor with a fresh critic, fresh optimisers (learning rates
   restart) and the exploration std back at ``std_init``. The observation normaliser is kept
   across stages and saved with the weights.
"""

from __future__ import annotations

import argparse
import ast
import csv
import dataclasses
import functools
import inspect
import itertools
import logging
import math
import os
import sys
import time
import types
import typing
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np
import torch
from torch import nn

from flightapp.config import args as args_
from flightapp.train.env_api import Array, BatchedEnv
from flightapp.train.normalize import RunningMeanStd

logger = logging.getLogger(__name__)

CHECKPOINT_NAME = "checkpoint.pt"
PROGRESS_NAME = "progress.csv"
CHECKPOINT_FORMAT = 1

PROGRESS_COLUMNS = (
    "iteration",  # 1-based, over all stages
    "stage",  # 0-based
    "episodes",  # episodes finished so far, all stages
    "stage_episodes",  # episodes finished so far in this stage
    "env_steps",  # transitions collected so far
    "episodic_return",  # mean undiscounted return of the episodes finished this iteration
    "episodes_finished",  # how many finished this iteration
    "policy_loss",
    "value_loss",
    "entropy",
    "approx_kl",
    "clip_fraction",
    "explained_variance",
    "std",  # exploration std used for this iteration's rollout
    "actor_lr",
    "critic_lr",
    "steps_per_s",  # env steps per wall-clock second, rollout and update together
)


# ---------------------------------------------------------------------------------------------
# Settings
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PPOConfig:
    """Every setting of :func:`train`; defaults from the paper's Table 2 and
    docs/equations.md §10."""

    seed: int = 0
    """seed of torch, of the numpy generator (action noise, minibatches) and of env.reset"""
    total_episodes: int = 6000
    """N_m: episodes over all stages; each stage gets total_episodes // stages"""
    stages: int = 4
    """training stages; each restarts the critic, optimisers and exploration std"""
    rollout_steps: int = 1000
    """steps collected from each of the K envs per iteration (buffer = K * rollout_steps)"""
    min_buffer_steps: int = 2000
    """Table 2 buffer: train refuses K * rollout_steps below this (0 turns the check off)"""
    update_epochs: int = 10
    """K_ep: passes over the buffer per iteration"""
    minibatch_size: int = 250
    """transitions per gradient step (the buffer is split into near-equal minibatches)"""
    gamma: float = 0.99
    """discount factor"""
    gae_lambda: float = 0.95
    """GAE lambda"""
    clip_coef: float = 0.2
    """surrogate clipping: the probability ratio is kept in [1 - clip_coef, 1 + clip_coef]"""
    actor_lr: float = 1e-4
    """actor (Adam) learning rate at the start of each stage"""
    critic_lr: float = 1e-3
    """critic (Adam) learning rate at the start of each stage"""
    anneal_lr: bool = True
    """decay both learning rates linearly towards 0 over each stage's episodes"""
    entropy_coef: float = 0.01
    """entropy bonus weight; with the scheduled std it has no gradient and only shows in logs"""
    value_coef: float = 0.5
    """weight of the value MSE in the critic loss"""
    max_grad_norm: float = 0.5
    """global gradient-norm clip, applied to actor and critic separately"""
    normalize_advantages: bool = True
    """standardise advantages within each minibatch"""
    normalize_rewards: bool = True
    """divide rewards by the running std of the discounted return (value targets near 1)"""
    target_kl: float | None = None
    """stop an iteration's epochs early once approx_kl exceeds this (None: never)"""
    std_init: float = 0.45
    """exploration std of the Gaussian policy at the start of each stage"""
    std_decay: float = 0.05
    """amount the exploration std drops every std_decay_every_episodes episodes"""
    std_decay_every_episodes: int = 250
    """episodes (within a stage) between two exploration-std drops"""
    std_min: float = 0.2
    """floor of the exploration std"""
    hidden_sizes: tuple[int, ...] = (64, 64, 32)
    """hidden layer widths of actor and critic (tanh)"""
    obs_clip: float = 10.0
    """normalised observations are clipped to [-obs_clip, obs_clip]"""
    num_threads: int = 1
    """torch.set_num_threads during training"""
    stop_after_iterations: int | None = None
    """end this call after this many iterations in total, resumed ones included (None: all)"""
    progress_bar: bool = True
    """draw a progress bar on stderr (only when stderr is a terminal)"""

    def __post_init__(self) -> None:
        for name, ok, rule in self._rules():
            if not ok:
                raise ValueError(f"PPOConfig.{name}: {rule}, got {getattr(self, name)!r}")

    def _rules(self) -> list[tuple[str, bool, str]]:
        return [
            ("total_episodes", self.total_episodes >= self.stages, "must be >= stages"),
            ("stages", self.stages >= 1, "must be >= 1"),
            ("rollout_steps", self.rollout_steps >= 1, "must be >= 1"),
            ("min_buffer_steps", self.min_buffer_steps >= 0, "must be >= 0"),
            ("update_epochs", self.update_epochs >= 1, "must be >= 1"),
            ("minibatch_size", self.minibatch_size >= 1, "must be >= 1"),
            ("gamma", 0.0 < self.gamma <= 1.0, "must be in (0, 1]"),
            ("gae_lambda", 0.0 <= self.gae_lambda <= 1.0, "must be in [0, 1]"),
            ("clip_coef", 0.0 < self.clip_coef < 1.0, "must be in (0, 1)"),
            ("actor_lr", self.actor_lr > 0.0, "must be > 0"),
            ("critic_lr", self.critic_lr > 0.0, "must be > 0"),
            ("max_grad_norm", self.max_grad_norm > 0.0, "must be > 0"),
            ("std_min", self.std_min > 0.0, "must be > 0"),
            ("std_init", self.std_init >= self.std_min, "must be >= std_min"),
            ("std_decay", self.std_decay >= 0.0, "must be >= 0"),
            ("std_decay_every_episodes", self.std_decay_every_episodes >= 1, "must be >= 1"),
            ("hidden_sizes", all(n >= 1 for n in self.hidden_sizes), "widths must be >= 1"),
            ("obs_clip", self.obs_clip > 0.0, "must be > 0"),
            ("num_threads", self.num_threads >= 1, "must be >= 1"),
        ]

    @property
    def episodes_per_stage(self) -> int:
        """Episode budget of one stage."""
        return self.total_episodes // self.stages


def config_field_help(cls: type = PPOConfig) -> dict[str, str]:
    """Each dataclass field's docstring (the string literal under it), by field name."""
    return dict(_field_help(cls))


@functools.cache
def _field_help(cls: type) -> dict[str, str]:
    """:func:`config_field_help`, read from the source once per class."""
    class_def = ast.parse(inspect.getsource(cls)).body[0]
    body = class_def.body if isinstance(class_def, ast.ClassDef) else []
    helps: dict[str, str] = {}
    for node, following in itertools.pairwise(body):
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            doc = following.value if isinstance(following, ast.Expr) else None
            if isinstance(doc, ast.Constant) and isinstance(doc.value, str):
                helps[node.target.id] = doc.value
    return helps


CLI_MAX_INT = 10**9
"""Largest integer a PPO setting takes on the command line."""
CLI_MAX_ABS_FLOAT = 1e6
"""Largest magnitude of a real PPO setting on the command line (rates, weights, stds)."""


def build_arg_parser(prog: str | None = None) -> argparse.ArgumentParser:
    """``--field`` options for every PPOConfig field, with the field docstrings as help.
    Every number is finite and bounded at parse time (the field's own rule is
    :meth:`PPOConfig.__post_init__`'s)."""
    parser = args_.Parser(prog=prog, description=PPOConfig.__doc__)
    helps = config_field_help()
    hints = typing.get_type_hints(PPOConfig)
    for f in dataclasses.fields(PPOConfig):
        flag = "--" + f.name.replace("_", "-")
        kind, nargs = _cli_type(hints[f.name])
        text = f"{helps.get(f.name, '')} (default: {f.default})"
        if kind is bool:
            action = argparse.BooleanOptionalAction
            parser.add_argument(flag, dest=f.name, action=action, default=f.default, help=text)
        else:
            convert = args_.seed if f.name == "seed" else _cli_converter(kind)
            parser.add_argument(
                flag, dest=f.name, type=convert, nargs=nargs, default=f.default, help=text
            )
    return parser


def config_from_args(argv: Sequence[str] | None = None) -> PPOConfig:
    """Parse ``argv`` with :func:`build_arg_parser` into a validated PPOConfig."""
    values = vars(build_arg_parser().parse_args(argv))
    if isinstance(values["hidden_sizes"], list):
        values["hidden_sizes"] = tuple(values["hidden_sizes"])
    return PPOConfig(**values)


def _cli_type(hint: Any) -> tuple[Callable[[str], Any], str | None]:
    """argparse ``type`` and ``nargs`` for a field annotation."""
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    if typing.get_origin(hint) is tuple:
        return args[0], "+"
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        return args[0], None
    return hint, None


def _cli_converter(kind: Callable[[str], Any]) -> Callable[[str], Any]:
    """The shared, bounded converter of a field's type (``int`` or ``float``)."""
    if kind is int:
        return args_.integer(0, CLI_MAX_INT)
    if kind is float:
        return args_.number(-CLI_MAX_ABS_FLOAT, CLI_MAX_ABS_FLOAT)
    return kind


def exploration_std(config: PPOConfig, stage_episodes: int) -> float:
    """Std after ``stage_episodes`` episodes of a stage: −std_decay every N, floored."""
    drops = stage_episodes // config.std_decay_every_episodes
    return max(config.std_min, config.std_init - config.std_decay * drops)


# ---------------------------------------------------------------------------------------------
# Generalised advantage estimation
# ---------------------------------------------------------------------------------------------


def compute_gae(
    rewards: Array,
    values: Array,
    next_values: Array,
    terminated: np.ndarray,
    truncated: np.ndarray,
    gamma: float,
    lam: float,
) -> tuple[Array, Array]:
    """Advantages and returns of a rollout, every array shaped (T, K).

    ``values[t] = V(s_t)`` and ``next_values[t] = V(s')`` of the observation after step t:
    for a truncated step it must be ``V(final_obs)``; for a terminated step it is ignored.
    With ``done_t = terminated_t or truncated_t``::

        delta_t = r_t + gamma * (1 - terminated_t) * next_values_t - values_t
        A_t     = delta_t + gamma * lam * (1 - done_t) * A_{t+1}      (A_T = 0)
        returns = A + values

    so a truncation bootstraps from the value of the state it cut off, a termination from 0,
    and neither lets the advantage of the next episode leak back across the boundary. The last
    row bootstraps from ``next_values[T-1]`` (the rollout simply stops there).
    """
    term = np.asarray(terminated, dtype=np.float64)
    cont = 1.0 - np.maximum(term, np.asarray(truncated, dtype=np.float64))
    deltas = rewards + gamma * (1.0 - term) * next_values - values
    advantages = np.zeros_like(deltas, dtype=np.float64)
    running = np.zeros(deltas.shape[1:], dtype=np.float64)
    for t in reversed(range(deltas.shape[0])):
        running = deltas[t] + gamma * lam * cont[t] * running
        advantages[t] = running
    return advantages, advantages + values


# ---------------------------------------------------------------------------------------------
# Networks
# ---------------------------------------------------------------------------------------------


def _mlp(sizes: Sequence[int], out_gain: float, generator: torch.Generator) -> nn.Sequential:
    """Linear layers with tanh between them, orthogonal weights, zero biases."""
    layers: list[nn.Module] = []
    for i, (n_in, n_out) in enumerate(itertools.pairwise(sizes)):
        layer = nn.Linear(n_in, n_out)
        last = i == len(sizes) - 2
        nn.init.orthogonal_(
            layer.weight, gain=out_gain if last else math.sqrt(2.0), generator=generator
        )
        nn.init.zeros_(layer.bias)
        layers.append(layer)
        if not last:
            layers.append(nn.Tanh())
    return nn.Sequential(*layers)


class Actor(nn.Module):
    """Mean of the Gaussian policy: obs → hidden (tanh) → raw actions (linear)."""

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden_sizes: Sequence[int] = (64, 64, 32),
        generator: torch.Generator | None = None,
    ) -> None:
        super().__init__()
        gen = generator if generator is not None else torch.Generator().manual_seed(0)
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.hidden_sizes = tuple(hidden_sizes)
        self.net = _mlp([obs_dim, *hidden_sizes, act_dim], out_gain=0.01, generator=gen)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return typing.cast(torch.Tensor, self.net(obs))


class Critic(nn.Module):
    """State value V(s): obs → hidden (tanh) → scalar."""

    def __init__(
        self,
        obs_dim: int,
        hidden_sizes: Sequence[int] = (64, 64, 32),
        generator: torch.Generator | None = None,
    ) -> None:
        super().__init__()
        gen = generator if generator is not None else torch.Generator().manual_seed(0)
        self.net = _mlp([obs_dim, *hidden_sizes, 1], out_gain=1.0, generator=gen)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return typing.cast(torch.Tensor, self.net(obs)).squeeze(-1)


def gaussian_log_prob(actions: torch.Tensor, mean: torch.Tensor, std: float) -> torch.Tensor:
    """Log-density of ``actions`` under N(mean, std² I), summed over action dimensions."""
    z = (actions - mean) / std
    return (-0.5 * z**2 - math.log(std) - 0.5 * math.log(2.0 * math.pi)).sum(-1)


def gaussian_entropy(act_dim: int, std: float) -> float:
    """Entropy of N(·, std² I) in ``act_dim`` dimensions."""
    return act_dim * (0.5 + 0.5 * math.log(2.0 * math.pi) + math.log(std))


def act_deterministic(
    actor: Actor, normalizer: RunningMeanStd, obs: Array, obs_clip: float = 10.0
) -> Array:
    """The policy mean for raw observations (K, obs_dim): what a deployed policy outputs."""
    with torch.no_grad():
        x = torch.as_tensor(normalizer.normalize(obs, obs_clip), dtype=torch.float32)
        mean: Array = actor(x).numpy().astype(np.float64)
    return mean


# ---------------------------------------------------------------------------------------------
# Training state, rollout buffer, checkpoint
# ---------------------------------------------------------------------------------------------


@runtime_checkable
class SupportsState(Protocol):
    """An environment whose state can be saved, so a resumed run continues bit for bit."""

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...


@dataclass
class TrainState:
    """Everything that changes during training (what the checkpoint holds)."""

    actor: Actor
    critic: Critic
    actor_opt: torch.optim.Adam
    critic_opt: torch.optim.Adam
    normalizer: RunningMeanStd
    reward_scaler: RunningMeanStd  # of the running discounted return, when normalize_rewards
    rng: np.random.Generator
    obs: Array  # raw observation to act on next, (K, obs_dim)
    episode_returns: Array  # running undiscounted return of each env's current episode
    discounted_returns: Array  # running discounted return of each env (reward scaling)
    stage: int = 0
    stage_episodes: int = 0
    episodes: int = 0
    iteration: int = 0
    env_steps: int = 0
    history: list[dict[str, float]] = field(default_factory=list)


@dataclass
class Rollout:
    """``rollout_steps`` transitions of K envs; observations already normalised."""

    obs: torch.Tensor  # (T, K, obs_dim)
    actions: torch.Tensor  # (T, K, act_dim)
    log_probs: torch.Tensor  # (T, K)
    rewards: Array  # (T, K)
    values: Array  # (T, K)
    next_values: Array  # (T, K), V(final_obs) where truncated
    terminated: np.ndarray  # (T, K) bool
    truncated: np.ndarray  # (T, K) bool
    finished_returns: list[float]  # returns of the episodes that ended in this rollout


@dataclass(frozen=True)
class TrainResult:
    """What :func:`train` hands back."""

    actor: Actor
    critic: Critic
    normalizer: RunningMeanStd
    history: list[dict[str, float]]  # one row per iteration, resumed ones included
    checkpoint_path: Path
    progress_csv: Path
    finished: bool  # every stage completed (False if stop_after_iterations cut it short)


def _stage_generator(config: PPOConfig, stage: int) -> torch.Generator:
    return torch.Generator().manual_seed(config.seed * 1009 + 1 + stage)


def new_state(
    env: BatchedEnv, config: PPOConfig, actor_init_bias: Sequence[float] | None = None
) -> TrainState:
    """Fresh networks and counters; stage 0 begun.

    ``actor_init_bias`` sets the output bias of the actor (its raw action at any input,
    since the output weights start near zero): a warm start from known-good gains.
    """
    actor = Actor(
        env.obs_dim, env.act_dim, config.hidden_sizes, torch.Generator().manual_seed(config.seed)
    )
    if actor_init_bias is not None:
        last = actor.net[-1]
        assert isinstance(last, nn.Linear)
        with torch.no_grad():
            last.bias.copy_(torch.as_tensor(list(actor_init_bias), dtype=last.bias.dtype))
    critic = Critic(env.obs_dim, config.hidden_sizes, _stage_generator(config, 0))
    state = TrainState(
        actor=actor,
        critic=critic,
        actor_opt=torch.optim.Adam(actor.parameters(), lr=config.actor_lr, eps=1e-5),
        critic_opt=torch.optim.Adam(critic.parameters(), lr=config.critic_lr, eps=1e-5),
        normalizer=RunningMeanStd((env.obs_dim,)),
        reward_scaler=RunningMeanStd(()),
        rng=np.random.default_rng(config.seed),
        obs=np.zeros((env.num_envs, env.obs_dim)),
        episode_returns=np.zeros(env.num_envs),
        discounted_returns=np.zeros(env.num_envs),
    )
    begin_stage(state, env, config, 0)
    return state


def begin_stage(state: TrainState, env: BatchedEnv, config: PPOConfig, stage: int) -> None:
    """Keep the actor and normaliser; new critic and optimisers; env reset; std restarts."""
    state.stage, state.stage_episodes = stage, 0
    state.critic = Critic(env.obs_dim, config.hidden_sizes, _stage_generator(config, stage))
    state.actor_opt = torch.optim.Adam(state.actor.parameters(), lr=config.actor_lr, eps=1e-5)
    state.critic_opt = torch.optim.Adam(state.critic.parameters(), lr=config.critic_lr, eps=1e-5)
    state.obs = env.reset(seed=config.seed + stage)
    state.normalizer.update(state.obs)
    state.episode_returns = np.zeros(env.num_envs)
    state.discounted_returns = np.zeros(env.num_envs)


def save_checkpoint(path: Path, state: TrainState, env: BatchedEnv, config: PPOConfig) -> None:
    """Write the whole training state atomically (temporary file, then rename)."""
    payload = {
        "format": CHECKPOINT_FORMAT,
        "config": asdict(config),
        "obs_dim": env.obs_dim,
        "act_dim": env.act_dim,
        "actor": state.actor.state_dict(),
        "critic": state.critic.state_dict(),
        "actor_opt": state.actor_opt.state_dict(),
        "critic_opt": state.critic_opt.state_dict(),
        "normalizer": state.normalizer.state_dict(),
        "reward_scaler": state.reward_scaler.state_dict(),
        "std": exploration_std(config, state.stage_episodes),
        "counters": {k: getattr(state, k) for k in _COUNTERS},
        "obs": state.obs.tolist(),
        "episode_returns": state.episode_returns.tolist(),
        "discounted_returns": state.discounted_returns.tolist(),
        "np_rng": state.rng.bit_generator.state,
        "torch_rng": torch.get_rng_state(),
        "env_state": env.state_dict() if isinstance(env, SupportsState) else None,
        "history": state.history,
    }
    tmp = path.with_name(path.name + ".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)


_COUNTERS = ("stage", "stage_episodes", "episodes", "iteration", "env_steps")


class CheckpointError(ValueError):
    """A checkpoint this run cannot resume from (unreadable, another format, or saved for
    another environment or network): one line naming the file and why."""


def load_checkpoint(path: Path, env: BatchedEnv, config: PPOConfig) -> TrainState:
    """Rebuild a TrainState from :func:`save_checkpoint`'s file and restore the env;
    :class:`CheckpointError` if it cannot be."""
    try:
        ckpt = torch.load(path, weights_only=True)
    except Exception as exc:  # a torn, foreign or unreadable file: torch raises many kinds
        raise CheckpointError(f"{path}: cannot read the checkpoint ({_one_line(exc)})") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
        found = ckpt.get("format") if isinstance(ckpt, dict) else type(ckpt).__name__
        raise CheckpointError(f"{path}: checkpoint format {found!r} is not supported")
    try:
        return _restored(path, ckpt, env, config)
    except CheckpointError:
        raise
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise CheckpointError(f"{path}: does not fit this run ({_one_line(exc)})") from None


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text[:300] + (" ..." if len(text) > 300 else "") if text else type(exc).__name__


def _restored(
    path: Path, ckpt: Mapping[str, Any], env: BatchedEnv, config: PPOConfig
) -> TrainState:
    if (ckpt["obs_dim"], ckpt["act_dim"]) != (env.obs_dim, env.act_dim):
        raise CheckpointError(
            f"{path}: saved for obs/act dims {ckpt['obs_dim']}/{ckpt['act_dim']}, "
            f"env has {env.obs_dim}/{env.act_dim}"
        )
    _warn_config_changes(path, ckpt["config"], config)
    state = new_state(env, config)
    state.actor.load_state_dict(ckpt["actor"])
    state.critic.load_state_dict(ckpt["critic"])
    state.actor_opt.load_state_dict(ckpt["actor_opt"])
    state.critic_opt.load_state_dict(ckpt["critic_opt"])
    state.normalizer.load_state_dict(ckpt["normalizer"])
    state.reward_scaler.load_state_dict(ckpt["reward_scaler"])
    state.rng.bit_generator.state = ckpt["np_rng"]
    torch.set_rng_state(ckpt["torch_rng"])
    for key in _COUNTERS:
        setattr(state, key, int(ckpt["counters"][key]))
    state.history = list(ckpt["history"])
    _restore_env(ckpt, env, config, state)
    return state


def _restore_env(
    ckpt: Mapping[str, Any], env: BatchedEnv, config: PPOConfig, state: TrainState
) -> None:
    if ckpt["env_state"] is not None and isinstance(env, SupportsState):
        env.load_state_dict(ckpt["env_state"])
        state.obs = np.asarray(ckpt["obs"], dtype=np.float64)
        state.episode_returns = np.asarray(ckpt["episode_returns"], dtype=np.float64)
        state.discounted_returns = np.asarray(ckpt["discounted_returns"], dtype=np.float64)
        return
    logger.warning("environment state not restorable: resuming from a fresh reset")
    state.obs = env.reset(seed=config.seed + 7919 * (state.iteration + 1))
    state.normalizer.update(state.obs)


def _warn_config_changes(path: Path, saved: Mapping[str, Any], config: PPOConfig) -> None:
    run_only = {"stop_after_iterations", "progress_bar", "num_threads"}
    now = asdict(config)
    changed = sorted(k for k in now if k not in run_only and saved.get(k) != now[k])
    if changed:
        logger.warning("%s: resuming with changed settings: %s", path, ", ".join(changed))


# ---------------------------------------------------------------------------------------------
# Rollout and PPO update
# ---------------------------------------------------------------------------------------------


def collect_rollout(env: BatchedEnv, state: TrainState, config: PPOConfig, std: float) -> Rollout:
    """Step the K envs ``rollout_steps`` times with the stochastic policy N(actor(obs), std²)."""
    T, K = config.rollout_steps, env.num_envs
    obs_buf = torch.zeros((T, K, env.obs_dim))
    act_buf = torch.zeros((T, K, env.act_dim))
    logp_buf = torch.zeros((T, K))
    rewards, values, next_values = np.zeros((T, K)), np.zeros((T, K)), np.zeros((T, K))
    terminated, truncated = np.zeros((T, K), dtype=bool), np.zeros((T, K), dtype=bool)
    finished: list[float] = []
    for t in range(T):
        obs_t = _normalized(state, state.obs, config)
        with torch.no_grad():
            mean = state.actor(obs_t)
            noise = torch.as_tensor(state.rng.standard_normal(mean.shape), dtype=torch.float32)
            action = mean + std * noise
            values[t] = state.critic(obs_t).numpy()
        result = env.step(action.numpy().astype(np.float64))
        state.normalizer.update(result.obs)
        bootstrap_obs = np.where(result.truncated[:, None], result.final_obs, result.obs)
        with torch.no_grad():
            next_values[t] = state.critic(_normalized(state, bootstrap_obs, config)).numpy()
        obs_buf[t], act_buf[t] = obs_t, action
        logp_buf[t] = gaussian_log_prob(action, mean, std)
        done = result.terminated | result.truncated
        rewards[t] = _scaled_rewards(state, result.reward, done, config)
        terminated[t], truncated[t] = result.terminated, result.truncated
        finished += _track_episodes(state, result.reward, done)
        state.obs = result.obs
    return Rollout(
        obs_buf, act_buf, logp_buf, rewards, values, next_values, terminated, truncated, finished
    )


def _normalized(state: TrainState, obs: Array, config: PPOConfig) -> torch.Tensor:
    return torch.as_tensor(state.normalizer.normalize(obs, config.obs_clip), dtype=torch.float32)


def _track_episodes(state: TrainState, reward: Array, done: np.ndarray) -> list[float]:
    """Add this step's reward to each running return; hand back those of ended episodes."""
    state.episode_returns += reward
    ended = [float(r) for r in state.episode_returns[done]]
    state.episode_returns[done] = 0.0
    return ended


def _scaled_rewards(state: TrainState, reward: Array, done: np.ndarray, config: PPOConfig) -> Array:
    """Reward / running std of the discounted return (``normalize_rewards``), else as is."""
    if not config.normalize_rewards:
        return reward
    state.discounted_returns = state.discounted_returns * config.gamma + reward
    state.reward_scaler.update(state.discounted_returns)
    state.discounted_returns[done] = 0.0
    return reward / np.sqrt(state.reward_scaler.var + 1e-8)


def minibatches(rng: np.random.Generator, n: int, size: int) -> Iterator[torch.Tensor]:
    """A random permutation of ``range(n)`` in ``ceil(n / size)`` near-equal parts."""
    for part in np.array_split(rng.permutation(n), max(1, math.ceil(n / size))):
        yield torch.as_tensor(part)


def ppo_update(
    state: TrainState,
    rollout: Rollout,
    advantages: Array,
    returns: Array,
    config: PPOConfig,
    std: float,
) -> dict[str, float]:
    """``update_epochs`` epochs of clipped-surrogate PPO; the mean of each loss term."""
    obs = rollout.obs.reshape(-1, rollout.obs.shape[-1])
    actions = rollout.actions.reshape(-1, rollout.actions.shape[-1])
    old_logp = rollout.log_probs.reshape(-1)
    adv = torch.as_tensor(advantages.reshape(-1), dtype=torch.float32)
    ret = torch.as_tensor(returns.reshape(-1), dtype=torch.float32)
    sums: dict[str, float] = {}
    steps = 0
    for _epoch in range(config.update_epochs):
        for mb in minibatches(state.rng, obs.shape[0], config.minibatch_size):
            terms = _minibatch_step(
                state, config, std, obs[mb], actions[mb], old_logp[mb], adv[mb], ret[mb]
            )
            sums = {k: sums.get(k, 0.0) + v for k, v in terms.items()}
            steps += 1
        if config.target_kl is not None and terms["approx_kl"] > config.target_kl:
            break
    return {k: v / steps for k, v in sums.items()}


def _minibatch_step(
    state: TrainState,
    config: PPOConfig,
    std: float,
    obs: torch.Tensor,
    actions: torch.Tensor,
    old_logp: torch.Tensor,
    adv: torch.Tensor,
    ret: torch.Tensor,
) -> dict[str, float]:
    """One gradient step of actor and critic on one minibatch."""
    new_logp = gaussian_log_prob(actions, state.actor(obs), std)
    log_ratio = new_logp - old_logp
    ratio = log_ratio.exp()
    with torch.no_grad():
        approx_kl = ((ratio - 1.0) - log_ratio).mean().item()
        clip_fraction = ((ratio - 1.0).abs() > config.clip_coef).float().mean().item()
    if config.normalize_advantages and adv.numel() > 1:
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    clipped = ratio.clamp(1.0 - config.clip_coef, 1.0 + config.clip_coef)
    policy_loss = torch.max(-adv * ratio, -adv * clipped).mean()
    entropy = gaussian_entropy(actions.shape[-1], std)  # constant: the std is scheduled
    value_loss = 0.5 * ((state.critic(obs) - ret) ** 2).mean()
    _step(state.actor_opt, state.actor, policy_loss - config.entropy_coef * entropy, config)
    _step(state.critic_opt, state.critic, config.value_coef * value_loss, config)
    return {
        "policy_loss": policy_loss.item(),
        "value_loss": value_loss.item(),
        "entropy": entropy,
        "approx_kl": approx_kl,
        "clip_fraction": clip_fraction,
    }


def _step(
    opt: torch.optim.Optimizer, net: nn.Module, loss: torch.Tensor, config: PPOConfig
) -> None:
    opt.zero_grad()
    loss.backward()  # type: ignore[no-untyped-call]
    nn.utils.clip_grad_norm_(net.parameters(), config.max_grad_norm)
    opt.step()


def explained_variance(predicted: Array, target: Array) -> float:
    """``1 − Var(target − predicted) / Var(target)`` (NaN when the target is constant)."""
    var = float(np.var(target))
    return float("nan") if var == 0.0 else 1.0 - float(np.var(target - predicted)) / var


def _set_learning_rates(state: TrainState, config: PPOConfig) -> tuple[float, float]:
    frac = 1.0
    if config.anneal_lr:
        frac = max(0.0, 1.0 - state.stage_episodes / config.episodes_per_stage)
    lrs = (config.actor_lr * frac, config.critic_lr * frac)
    for opt, lr in zip((state.actor_opt, state.critic_opt), lrs, strict=True):
        for group in opt.param_groups:
            group["lr"] = lr
    return lrs


# ---------------------------------------------------------------------------------------------
# The training loop
# ---------------------------------------------------------------------------------------------


def run_iteration(env: BatchedEnv, state: TrainState, config: PPOConfig) -> dict[str, float]:
    """Rollout → GAE → PPO epochs; advance the counters; the iteration's log row."""
    start = time.perf_counter()
    std = exploration_std(config, state.stage_episodes)
    actor_lr, critic_lr = _set_learning_rates(state, config)
    rollout = collect_rollout(env, state, config, std)
    advantages, returns = compute_gae(
        rollout.rewards,
        rollout.values,
        rollout.next_values,
        rollout.terminated,
        rollout.truncated,
        config.gamma,
        config.gae_lambda,
    )
    losses = ppo_update(state, rollout, advantages, returns, config, std)
    n_done = len(rollout.finished_returns)
    state.iteration += 1
    state.episodes += n_done
    state.stage_episodes += n_done
    state.env_steps += rollout.rewards.size
    return {
        "iteration": state.iteration,
        "stage": state.stage,
        "episodes": state.episodes,
        "stage_episodes": state.stage_episodes,
        "env_steps": state.env_steps,
        "episodic_return": float(np.mean(rollout.finished_returns)) if n_done else math.nan,
        "episodes_finished": n_done,
        **losses,
        "explained_variance": explained_variance(rollout.values, returns),
        "std": std,
        "actor_lr": actor_lr,
        "critic_lr": critic_lr,
        "steps_per_s": rollout.rewards.size / (time.perf_counter() - start),
    }


def train(
    env_factory: Callable[[], BatchedEnv],
    config: PPOConfig,
    out_dir: str | Path,
    resume_from: str | Path | None = None,
    log: Callable[[Mapping[str, float]], None] | None = None,
    actor_init_bias: Sequence[float] | None = None,
) -> TrainResult:
    """Train a gain policy; write ``out_dir/progress.csv`` and ``out_dir/checkpoint.pt``.

    ``resume_from`` names a checkpoint written by an earlier call: training continues from
    its iteration, stage and episode counters (bit for bit if the env has
    ``state_dict``/``load_state_dict``, otherwise from a fresh env reset). ``log`` is called
    with every iteration's row.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    threads = torch.get_num_threads()
    torch.set_num_threads(config.num_threads)
    try:
        return _train_loop(env_factory(), config, out, resume_from, log, actor_init_bias)
    finally:
        torch.set_num_threads(threads)


def _train_loop(
    env: BatchedEnv,
    config: PPOConfig,
    out: Path,
    resume_from: str | Path | None,
    log: Callable[[Mapping[str, float]], None] | None,
    actor_init_bias: Sequence[float] | None = None,
) -> TrainResult:
    torch.manual_seed(config.seed)
    _check_buffer(env, config)
    if resume_from is not None:
        state = load_checkpoint(Path(resume_from), env, config)
    else:
        state = new_state(env, config, actor_init_bias)
    csv_path, ckpt_path = out / PROGRESS_NAME, out / CHECKPOINT_NAME
    _write_csv(csv_path, state.history)
    bar = ProgressBar(config.stages * config.episodes_per_stage, enabled=config.progress_bar)
    while not _finished(state, config) and not _stopped(state, config):
        if state.stage_episodes >= config.episodes_per_stage:
            begin_stage(state, env, config, state.stage + 1)
        row = run_iteration(env, state, config)
        state.history.append(row)
        _append_csv(csv_path, row)
        save_checkpoint(ckpt_path, state, env, config)
        bar.update(state.episodes, _bar_text(row, config))
        if log is not None:
            log(row)
    bar.close()
    return TrainResult(
        state.actor,
        state.critic,
        state.normalizer,
        state.history,
        ckpt_path,
        csv_path,
        _finished(state, config),
    )


def _check_buffer(env: BatchedEnv, config: PPOConfig) -> None:
    buffer = env.num_envs * config.rollout_steps
    if buffer < config.min_buffer_steps:
        raise ValueError(
            f"PPOConfig.rollout_steps: buffer {env.num_envs} envs x "
            f"{config.rollout_steps} = {buffer} < min_buffer_steps "
            f"{config.min_buffer_steps}"
        )


def _finished(state: TrainState, config: PPOConfig) -> bool:
    last_stage = state.stage == config.stages - 1
    return last_stage and state.stage_episodes >= config.episodes_per_stage


def _stopped(state: TrainState, config: PPOConfig) -> bool:
    limit = config.stop_after_iterations
    return limit is not None and state.iteration >= limit


# ---------------------------------------------------------------------------------------------
# Progress: CSV, stderr bar, plot
# ---------------------------------------------------------------------------------------------


def _write_csv(path: Path, rows: Sequence[Mapping[str, float]]) -> None:
    """(Re)write the header and the given rows (a resumed run rewrites its saved history)."""
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=PROGRESS_COLUMNS)
        writer.writeheader()
        writer.writerows(rows)


def _append_csv(path: Path, row: Mapping[str, float]) -> None:
    with path.open("a", newline="") as fh:
        csv.DictWriter(fh, fieldnames=PROGRESS_COLUMNS).writerow(row)


def read_progress(path: str | Path) -> list[dict[str, float]]:
    """The rows of a ``progress.csv`` as floats (NaN where a value is missing)."""
    with Path(path).open(newline="") as fh:
        return [
            {k: float(v) if v not in ("", None) else math.nan for k, v in row.items()}
            for row in csv.DictReader(fh)
        ]


def _bar_text(row: Mapping[str, float], config: PPOConfig) -> str:
    return (
        f"stage {int(row['stage']) + 1}/{config.stages} return "
        f"{row['episodic_return']:9.2f} std {row['std']:.2f}"
    )


class ProgressBar:
    """A one-line bar on a terminal stream; silent when disabled or not a TTY."""

    def __init__(
        self, total: int, enabled: bool = True, stream: Any = None, width: int = 30
    ) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.total, self.width = max(1, total), width
        isatty = getattr(self.stream, "isatty", None)
        self.enabled = enabled and callable(isatty) and bool(isatty())
        self._drawn = False

    def update(self, done: int, text: str = "") -> None:
        if not self.enabled:
            return
        frac = min(1.0, done / self.total)
        filled = round(frac * self.width)
        bar = "#" * filled + "-" * (self.width - filled)
        self.stream.write(f"\r[{bar}] {done}/{self.total} episodes {text}")
        self.stream.flush()
        self._drawn = True

    def close(self) -> None:
        if self.enabled and self._drawn:
            self.stream.write("\n")
            self.stream.flush()


def plot_curve(progress_csv: str | Path, png_path: str | Path) -> Path:
    """Mean episodic return against episodes, one colour per stage (like Fig. 3a / 4a)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    rows = [r for r in read_progress(progress_csv) if math.isfinite(r["episodic_return"])]
    fig = Figure(figsize=(6.0, 3.5))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    for stage in sorted({int(r["stage"]) for r in rows}):
        pts = [(r["episodes"], r["episodic_return"]) for r in rows if int(r["stage"]) == stage]
        ax.plot(*zip(*pts, strict=True), label=f"stage {stage + 1}")
    ax.set_xlabel("episodes")
    ax.set_ylabel("mean episodic return")
    # Terminated episodes carry a large constant penalty; a symmetric log scale keeps
    # both those spikes and the small differences between good episodes readable.
    finite = [abs(float(r["episodic_return"])) for r in rows]
    if finite:
        ax.set_yscale("symlog", linthresh=max(1e-3, float(np.median(finite))))
    ax.grid(True, alpha=0.3)
    if rows:
        ax.legend()
    fig.tight_layout()
    out = Path(png_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    return out
