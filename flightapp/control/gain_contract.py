"""The contracts every user of a gain policy shares, each written once (docs/equations.md §10).

The simulator's controllers, the trainer's environments and evaluation, the exporter, the
flight app, the flight log's readers and the plots all speak about the same nine gains and
the same six observations; they import these names instead of spelling the layout again.

(a) **Gain layout.** A gain vector is 9 floats: k1 (x, y, z), k2 (x, y, z), k4 (x, y, z),
    :data:`GAIN_ORDER`. k3 and the sign boundary are not in it (they stay configured).
    :data:`GAIN_SLICES` names each gain's three columns; :func:`gains_vector` and
    :func:`gain_rows` pack :class:`~flightapp.control.fntsmc.SmcGains` into it,
    :func:`smc_gains_from_rows` unpacks it.
(b) **Action → gain mapping.** A policy's (or the trainer's) 9 raw outputs ``a`` become the
    gains ``g = ReLU(a) + ε`` (:func:`squash`), so every gain is ``>= ε > 0`` whatever the
    network outputs; :func:`action_for_gains` is its inverse on ``g >= ε``. The NaN rule
    (:func:`gains_from_action`): a row whose gains are not all finite (a NaN or +inf output),
    or a row the caller marks (a NaN observation), gets the loop's fallback gains instead.
(c) **Observation layout.** What goes into the network: ``χ = [e, ė]`` (6 floats per drone:
    e (x, y, z) then ė (x, y, z), :data:`OBS_ORDER`), normalised as
    ``clip((χ − mean) / sqrt(var + 1e-8), ±clip)`` (:func:`normalise_observation`) with the
    running statistics saved beside the weights.

Numpy only, no I/O.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Final, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from flightapp.control.checks import all_finite, any_nan
from flightapp.control.fntsmc import SmcGains

Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

# --------------------------------------------------------------------------- (a) gain layout

ADAPTABLE: Final = ("k1", "k2", "k4")
"""The gains a policy sets, in the order of the gain vector (k3 stays configured)."""
AXES: Final = ("x", "y", "z")
GAIN_ORDER: Final = tuple(f"{k}_{axis}" for k in ADAPTABLE for axis in AXES)
"""Names of the gain vector's entries: ``("k1_x", "k1_y", "k1_z", "k2_x", …, "k4_z")``."""
ACT_DIM: Final = len(GAIN_ORDER)
"""Width of a gain vector and of a policy's raw output (9)."""
GAIN_SLICES: Final[Mapping[str, slice]] = {
    name: slice(len(AXES) * j, len(AXES) * (j + 1)) for j, name in enumerate(ADAPTABLE)
}
"""Columns of each gain (x, y, z) in a gain vector: k1 → 0:3, k2 → 3:6, k4 → 6:9."""
_K1, _K2, _K4 = (GAIN_SLICES[k] for k in ADAPTABLE)


def gain_index(name: str, axis: int) -> int:
    """Column of gain ``name`` (``"k1"``, ``"k2"`` or ``"k4"``) on axis 0, 1, 2 (x, y, z)."""
    return int(GAIN_SLICES[name].start) + axis


def gains_vector(g: SmcGains) -> Array:
    """``[k1, k2, k4]`` per axis, (9,), of gains whose k's are each a scalar, (3,) or (1, 3)
    (an assignment broadcasts them all): the flight log's row."""
    out = np.empty(ACT_DIM)
    out[_K1], out[_K2], out[_K4] = g.k1, g.k2, g.k4
    return out


def gain_rows(g: SmcGains, rows: int) -> Array:
    """``[k1, k2, k4]`` per axis for ``rows`` drones, (rows, 9), of gains whose k's are each
    a scalar, (3,) or (rows, 3): the simulator's record."""
    out = np.empty((rows, ACT_DIM))
    out[:, _K1], out[:, _K2], out[:, _K4] = g.k1, g.k2, g.k4
    return out


def smc_gains_from_rows(g: Array, k3: ArrayLike, sign_boundary: float) -> SmcGains:
    """Gain rows (R, 9) → :class:`SmcGains` with (R, 3) views ``k1, k2, k4`` and the
    configured ``k3`` (3,) broadcast to (R, 3)."""
    return SmcGains(
        k1=g[:, _K1],
        k2=g[:, _K2],
        k3=np.broadcast_to(np.asarray(k3, dtype=np.float64), (g.shape[0], len(AXES))),
        k4=g[:, _K4],
        sign_boundary=sign_boundary,
    )


# --------------------------------------------------------------------------- (b) action → gains

GAIN_FLOOR_EPS: Final = 0.01
"""ε of ``ReLU(a) + ε``, the smallest gain a policy can set (the trainer's default)."""


_QUIET_EPS: Final = 1.0e6
"""For ``0 <= ε <= this``, ``max(a, 0) + ε`` can neither overflow (the largest float plus
ε rounds to itself) nor be invalid (NaN is quiet, ``max(−inf, 0)`` is 0): no error state
to set."""


def squash(action: ArrayLike, eps: float) -> Array:
    """``ReLU(a) + ε``: raw outputs → gains, elementwise (NaN stays NaN, +inf stays +inf;
    :func:`gains_from_action` applies the NaN rule on top)."""
    if 0.0 <= eps <= _QUIET_EPS:
        out: Array = np.maximum(action, 0.0) + eps
        return out
    with np.errstate(over="ignore", invalid="ignore"):
        return np.maximum(action, 0.0) + eps


def action_for_gains(gains: ArrayLike, eps: float) -> Array:
    """The raw action whose :func:`squash` is ``gains`` (every gain ``>= ε``): ``g − ε``."""
    return np.asarray(gains, dtype=np.float64) - eps


def constant_action(gains: SmcGains, eps: float) -> Array:
    """The raw action (9,) whose mapped gains are the constants ``gains`` (baselines)."""
    return action_for_gains(gains_vector(gains), eps)


def gains_from_action(
    action: Array, eps: float, fallback: Array, fallback_rows: BoolArray | None = None
) -> tuple[Array, int]:
    """Raw outputs (R, 9) → gains (R, 9) in :data:`GAIN_ORDER`, and how many rows got the
    fallback because their gains were not finite.

    The NaN rule: ``g = ReLU(a) + ε`` (:func:`squash`); a row whose gains are not all finite
    (a NaN or +inf output; −inf squashes to ε), or one marked in ``fallback_rows`` (a NaN
    observation, which the caller counts itself), gets ``fallback`` (9,), the loop's
    configured gains. Every gain returned is then finite and ``>= ε`` (for a ``fallback``
    that is).
    """
    g = squash(action, eps)
    if fallback_rows is None and all_finite(g):  # every period in flight: nothing to replace
        return g, 0
    finite = np.isfinite(g).all(axis=1)
    if fallback_rows is None:
        bad = ~finite
        g[bad] = fallback
    else:
        bad = ~finite & ~fallback_rows
        g[bad | fallback_rows] = fallback
    return g, int(bad.sum())


# --------------------------------------------------------------------------- (c) observation

OBS_ORDER: Final = tuple(f"{q}_{axis}" for q in ("e", "e_dot") for axis in AXES)
"""Names of the observation's entries: ``("e_x", "e_y", "e_z", "e_dot_x", …)``."""
OBS_DIM: Final = len(OBS_ORDER)
"""Width of one drone's observation ``χ = [e, ė]`` (6)."""
VAR_EPS: Final = 1e-8
"""Added to the running variance before the square root: a constant feature maps to 0."""


def observation(e: Array, e_dot: Array) -> Array:
    """``χ = [e, ė]`` rows (R, 6) of errors ``e``, ``ė`` (R, 3); one drone's (3,) as (1, 6)."""
    if np.ndim(e) == 1:
        return np.concatenate((e, e_dot)).reshape(1, -1)
    return np.concatenate((e, e_dot), axis=1)


def split_observation(obs: Array) -> tuple[Array, Array]:
    """``(e, ė)`` views (R, 3) of observation rows (R, 6)."""
    n = len(AXES)
    return obs[:, :n], obs[:, n:]


def observation_scale(var: ArrayLike) -> Array:
    """``sqrt(var + 1e-8)``, the divisor of :func:`normalise_observation`."""
    return np.sqrt(np.asarray(var, dtype=np.float64) + VAR_EPS)


def normalise_observation(
    obs: ArrayLike, mean: Array, scale: Array, clip: float, *, finite_stats: bool = False
) -> Array:
    """``clip((χ − mean) / scale, −clip, clip)`` with ``scale`` from :func:`observation_scale`;
    ±inf becomes ±clip, NaN stays NaN (see :func:`nan_rows`).

    ``finite_stats``: the caller has checked that ``mean`` and ``scale`` are finite and
    ``scale > 0`` (:func:`finite_statistics`), so no operation here can be invalid and the
    error state is left alone (it costs more than the arithmetic on one drone's row)."""
    x = np.asarray(obs, dtype=np.float64)
    if finite_stats:
        z = (x - mean) / scale
    else:
        with np.errstate(invalid="ignore"):
            z = (x - mean) / scale
    out: Array = np.minimum(np.maximum(z, -clip), clip)  # np.clip, without its wrappers
    return out


def finite_statistics(mean: ArrayLike, scale: ArrayLike) -> bool:
    """``mean`` and ``scale`` finite and ``scale > 0``: see :func:`normalise_observation`."""
    s = np.asarray(scale, dtype=np.float64)
    return all_finite(mean, s) and bool((s > 0.0).all())


def nan_rows(z: Array) -> BoolArray:
    """Rows (R,) of normalised observations (R, 6) that hold a NaN: they fly the fallback."""
    return cast(BoolArray, np.isnan(z).any(axis=1))


def any_nan_row(z: Array) -> bool:
    """Some row of ``z`` holds a NaN (``nan_rows(z).any()``, cheaper on one drone's row)."""
    return any_nan(z)
