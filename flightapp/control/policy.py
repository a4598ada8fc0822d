"""The DRL gain policy's numpy runtime (docs/equations.md §10): no torch, no I/O.

A :class:`GainPolicy` holds a validated MLP and its observation statistics; it is read from
and written to its files (``<stem>.json`` header + ``<stem>.npz`` weights) by
:mod:`flightapp.config.policy_file`, so the flight app never imports torch and this package
never touches a file.

Runtime, on the contracts of :mod:`flightapp.control.gain_contract`
    ``χ = [e, ė]`` (6 floats, one drone) →
    ``z = clip((χ − obs_mean) / sqrt(obs_var + 1e-8), −clip_obs, clip_obs)`` →
    MLP ``a = f_L(W_L … f_1(W_1 z + b_1) … + b_L)`` (9 raw outputs) →
    ``g = ReLU(a) + gain_floor_eps``, in the order k1 (x, y, z), k2 (x, y, z), k4 (x, y, z).
    k3 stays the configured value. A row holding NaN, or whose output is not finite (only
    possible with absurd weights), gets ``fallback_gains`` instead and is counted in
    :class:`FallbackCounters`; ±inf inputs are finite after the clip. Every gain returned
    is finite and ``>= gain_floor_eps``.

Each weight ``w{i}`` has the ``torch.nn.Linear`` layout (out, in), so a layer is
``x @ w.T + b``.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np
from numpy.typing import ArrayLike, NDArray

from flightapp.control.fntsmc import SmcGains
from flightapp.control.gain_contract import (
    ACT_DIM,
    ADAPTABLE,
    GAIN_ORDER,
    GAIN_SLICES,
    OBS_DIM,
    VAR_EPS,
    gains_from_action,
    nan_rows,
    normalise_observation,
    observation,
    observation_scale,
)

Array = NDArray[np.float64]

logger = logging.getLogger(__name__)

__all__ = [
    "ACTIVATIONS",
    "ACT_DIM",
    "ADAPTABLE",
    "GAIN_ORDER",
    "LOOPS",
    "OBS_DIM",
    "VAR_EPS",
    "FallbackCounters",
    "GainPolicy",
    "PolicyGainSource",
]

LOOPS: Final = ("position", "attitude")
"""The loops a policy can be trained for (and is checked against when loaded)."""

_ACTIVATIONS: Final[dict[str, Callable[[Array], Array]]] = {
    "tanh": np.tanh,
    "relu": lambda x: np.maximum(x, 0.0),
    "linear": lambda x: x,
}
ACTIVATIONS: Final = tuple(_ACTIVATIONS)


@dataclass
class FallbackCounters:
    """Rows answered with the fallback gains since the policy was loaded."""

    nan_inputs: int = 0
    nonfinite_outputs: int = 0


@dataclass(frozen=True, eq=False)
class GainPolicy:
    """A validated gain policy; :func:`flightapp.config.policy_file.load_policy` builds it
    from its files (and checks every field against the format)."""

    weights: tuple[Array, ...]
    biases: tuple[Array, ...]
    activations: tuple[str, ...]
    obs_mean: Array
    obs_var: Array
    clip_obs: float
    eps: float
    fallback_gains: Array
    loop: str
    header: Mapping[str, Any]
    counters: FallbackCounters = field(default_factory=FallbackCounters)
    _obs_std: Array = field(init=False, repr=False)  # sqrt(obs_var + 1e-8), once

    def __post_init__(self) -> None:
        object.__setattr__(self, "_obs_std", observation_scale(self.obs_var))

    @property
    def nan_fallbacks(self) -> int:
        """Rows that held NaN and got the fallback gains."""
        return self.counters.nan_inputs

    @property
    def layer_sizes(self) -> tuple[int, ...]:
        return (self.weights[0].shape[1], *(w.shape[0] for w in self.weights))

    def normalise(self, obs: ArrayLike) -> Array:
        """``clip((χ − mean) / sqrt(var + 1e-8), ±clip_obs)`` of ``obs`` (R, 6); NaN stays."""
        return normalise_observation(_obs_rows(obs), self.obs_mean, self._obs_std, self.clip_obs)

    def forward(self, z: Array) -> Array:
        """The MLP on already normalised rows ``z`` (R, 6) → raw outputs (R, 9)."""
        x = z
        with np.errstate(over="ignore", invalid="ignore"):
            for w, b, act in zip(self.weights, self.biases, self.activations, strict=True):
                x = _ACTIVATIONS[act](x @ w.T + b)
        return x

    def evaluate_raw(self, obs: ArrayLike) -> Array:
        """Raw outputs ``a`` (R, 9) for ``obs`` (R, 6): normalise + MLP, no floor, no fallback."""
        return self.forward(self.normalise(obs))

    def gains(self, obs: ArrayLike) -> Array:
        """Gains (R, 9) in :data:`GAIN_ORDER` for observations ``χ`` (R, 6).

        Always finite and ``>= eps``; NaN rows (and rows whose output overflowed) get the
        fallback gains and are counted in :attr:`counters`
        (:func:`~flightapp.control.gain_contract.gains_from_action`).
        """
        z = self.normalise(obs)
        nan = nan_rows(z)
        if not nan.any():  # every period in flight
            g, n_bad = gains_from_action(self.forward(z), self.eps, self.fallback_gains)
            if n_bad:
                self._count(0, n_bad)
            return g
        z[nan] = 0.0
        g, n_bad = gains_from_action(self.forward(z), self.eps, self.fallback_gains, nan)
        self._count(int(nan.sum()), n_bad)
        return g

    def _count(self, n_nan: int, n_bad: int) -> None:
        c = self.counters
        if n_nan and c.nan_inputs == 0:
            logger.warning(
                "gain policy (%s loop): NaN observation, using fallback gains", self.loop
            )
        if n_bad and c.nonfinite_outputs == 0:
            logger.warning("gain policy (%s loop): non-finite output, using fallback", self.loop)
        c.nan_inputs += n_nan
        c.nonfinite_outputs += n_bad


def _obs_rows(obs: ArrayLike) -> Array:
    x = np.array(obs, dtype=np.float64, ndmin=2)
    if x.ndim != 2 or x.shape[1] != OBS_DIM:
        raise ValueError(f"gain policy observations must have shape (R, {OBS_DIM}), got {x.shape}")
    return x


class PolicyGainSource:
    """A :class:`flightapp.control.loops.GainSource` driven by a :class:`GainPolicy`.

    Each row of ``(e, ė)`` (R, 3) is one drone's observation ``[e, ė]``. The gains named
    in ``adapted`` come from the policy per drone and axis; the others, k3 and the sign
    boundary come from ``base``. (The authors adapted only k4 of the position loop at run
    time: ``adapted=("k4",)``.) ``last_gains`` (R, 9) holds the gains applied last, in
    :data:`GAIN_ORDER`, for logging.
    """

    def __init__(
        self, policy: GainPolicy, base: SmcGains, adapted: Sequence[str] = ADAPTABLE
    ) -> None:
        unknown = set(adapted) - set(ADAPTABLE)
        if unknown or not adapted:
            raise ValueError(f"adapted gains must be a non-empty subset of {ADAPTABLE}")
        self.policy = policy
        self.base = base
        self.adapted = tuple(adapted)
        self.last_gains: Array = np.zeros((0, ACT_DIM))

    def gains(self, e: Array, e_dot: Array) -> SmcGains:
        one_row = np.ndim(e) == 1  # one drone (the flight app): its observation as one row
        g = self.policy.gains(observation(e, e_dot))
        rows = g.shape[0]
        ks: dict[str, Array] = {}
        for name in ADAPTABLE:
            if name in self.adapted:
                ks[name] = g[:, GAIN_SLICES[name]]
            else:
                ks[name] = np.broadcast_to(getattr(self.base, name), (rows, 3)).copy()
        # Every gain adapted (the deployed policies): the policy's rows are the log's already.
        every = len(self.adapted) == len(ADAPTABLE)
        self.last_gains = g if every else np.concatenate([ks[k] for k in ADAPTABLE], axis=1)
        if one_row:
            ks = {k: v[0] for k, v in ks.items()}
            k3 = self.base.k3.copy()
        else:
            k3 = np.broadcast_to(self.base.k3, (rows, 3)).copy()
        return SmcGains(
            k1=ks["k1"], k2=ks["k2"], k3=k3, k4=ks["k4"], sign_boundary=self.base.sign_boundary
        )
