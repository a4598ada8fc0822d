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
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np
from numpy.typing import ArrayLike, NDArray

from flightapp.control.checks import all_finite
from flightapp.control.fntsmc import SmcGains
from flightapp.control.gain_contract import (
    ACT_DIM,
    ADAPTABLE,
    GAIN_ORDER,
    GAIN_SLICES,
    OBS_DIM,
    VAR_EPS,
    any_nan_row,
    finite_statistics,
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
_K1, _K2, _K4 = (GAIN_SLICES[k] for k in ADAPTABLE)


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
    _finite_stats: bool = field(init=False, repr=False)  # see normalise_observation
    # Each layer's (w.T, b, activation), looked up once: views, so they follow the weights.
    _layers: tuple[tuple[Array, Array, Callable[[Array], Array]], ...] = field(
        init=False, repr=False
    )
    _quiet: bool = field(init=False, repr=False)  # see _cannot_overflow

    def __post_init__(self) -> None:
        std = observation_scale(self.obs_var)
        object.__setattr__(self, "_obs_std", std)
        object.__setattr__(self, "_finite_stats", finite_statistics(self.obs_mean, std))
        layers = tuple(
            (w.T, b, _ACTIVATIONS[act])
            for w, b, act in zip(self.weights, self.biases, self.activations, strict=True)
        )
        object.__setattr__(self, "_layers", layers)
        object.__setattr__(self, "_quiet", _cannot_overflow(layers, self.clip_obs))

    @property
    def nan_fallbacks(self) -> int:
        """Rows that held NaN and got the fallback gains."""
        return self.counters.nan_inputs

    @property
    def layer_sizes(self) -> tuple[int, ...]:
        return (self.weights[0].shape[1], *(w.shape[0] for w in self.weights))

    def normalise(self, obs: ArrayLike) -> Array:
        """``clip((χ − mean) / sqrt(var + 1e-8), ±clip_obs)`` of ``obs`` (R, 6); NaN stays."""
        return normalise_observation(
            _obs_rows(obs),
            self.obs_mean,
            self._obs_std,
            self.clip_obs,
            finite_stats=self._finite_stats,
        )

    def forward(self, z: Array) -> Array:
        """The MLP on already normalised rows ``z`` (R, 6) → raw outputs (R, 9)."""
        with np.errstate(over="ignore", invalid="ignore"):
            return self._mlp(z)

    def _mlp(self, z: Array) -> Array:
        x = z
        for w_t, b, act in self._layers:
            x = act(x @ w_t + b)
        return x

    def _forward_normalised(self, z: Array) -> Array:
        """:meth:`forward` on the rows of :meth:`normalise` (NaN rows zeroed), which are
        bounded by ``clip_obs``: without numpy's error state where no layer can overflow."""
        return self._mlp(z) if self._quiet else self.forward(z)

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
        if not any_nan_row(z):  # every period in flight
            g, n_bad = gains_from_action(self._forward_normalised(z), self.eps, self.fallback_gains)
            if n_bad:
                self._count(0, n_bad)
            return g
        nan = nan_rows(z)
        z[nan] = 0.0
        g, n_bad = gains_from_action(
            self._forward_normalised(z), self.eps, self.fallback_gains, nan
        )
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


def _cannot_overflow(
    layers: Sequence[tuple[Array, Array, Callable[[Array], Array]]], clip_obs: float
) -> bool:
    """No layer can overflow (nor then meet an infinity) on inputs bounded by ``clip_obs``:
    every weight and bias finite and a bound on each layer's output, ``Σ|w| · bound + |b|``
    (tanh: at most 1), doubled for rounding, far below the largest float. Numpy's error
    state would then never be consulted."""
    bound = float(clip_obs)
    if not math.isfinite(bound):
        return False
    for w_t, b, act in layers:
        if w_t.size == 0 or not all_finite(w_t, b):
            return False
        row_sums = float(np.abs(w_t).sum(axis=0).max())
        bound = 2.0 * (row_sums * bound + float(np.abs(b).max(initial=0.0)))
        if act is np.tanh:
            bound = min(bound, 1.0)
        if not bound < 1.0e300:
            return False
    return True


def _obs_rows(obs: ArrayLike) -> Array:
    x = np.asarray(obs, dtype=np.float64)  # read, never written: no copy
    if x.ndim < 2:
        x = np.array(x, ndmin=2)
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
        # Every gain adapted (the deployed policies): the policy's rows are the log's already.
        self._every = all(name in self.adapted for name in ADAPTABLE)

    def gains(self, e: Array, e_dot: Array) -> SmcGains:
        one_row = np.ndim(e) == 1  # one drone (the flight app): its observation as one row
        g = self.policy.gains(observation(e, e_dot))
        rows = g.shape[0]
        base = self.base
        if self._every:
            k1, k2, k4 = g[:, _K1], g[:, _K2], g[:, _K4]
            self.last_gains = g
        else:
            ks: dict[str, Array] = {}
            for name in ADAPTABLE:
                ks[name] = (
                    g[:, GAIN_SLICES[name]]
                    if name in self.adapted
                    else _rows_of(getattr(base, name), rows)
                )
            k1, k2, k4 = ks["k1"], ks["k2"], ks["k4"]
            self.last_gains = np.concatenate([ks[k] for k in ADAPTABLE], axis=1)
        if one_row:
            return SmcGains(k1[0], k2[0], base.k3.copy(), k4[0], base.sign_boundary)
        return SmcGains(k1, k2, _rows_of(base.k3, rows), k4, base.sign_boundary)


def _rows_of(k: Array, rows: int) -> Array:
    """A fresh (rows, 3) array of gain ``k`` (a scalar, (3,) or (rows, 3)) broadcast:
    ``np.broadcast_to(k, (rows, 3)).copy()`` at a fraction of its cost."""
    out = np.empty((rows, 3))
    out[...] = k
    return out
