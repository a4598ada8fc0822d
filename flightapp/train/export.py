"""Export a trained torch actor to the numpy policy files of :mod:`flightapp.config.policy_file`.

The actor is an ``nn.Sequential`` of ``nn.Linear`` layers, each followed by at most one
``nn.Tanh`` / ``nn.ReLU`` / ``nn.Identity`` (or any module exposing such a Sequential as
``.net``). Its raw output ``a`` (9) becomes gains ``ReLU(a) + ε`` at run time; the
observation normaliser's mean and variance are saved with the weights (docs/equations.md §10).
"""

from __future__ import annotations

import copy
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray
from torch import nn

from flightapp.config.policy_file import save_policy
from flightapp.control.gain_contract import VAR_EPS

Array = NDArray[np.float64]

_ACTIVATION_NAMES: dict[type[nn.Module], str] = {
    nn.Tanh: "tanh",
    nn.ReLU: "relu",
    nn.Identity: "linear",
}


class ExportError(ValueError):
    """The actor's structure cannot be written in the policy format."""


def _sequential(actor: nn.Module) -> nn.Sequential:
    if isinstance(actor, nn.Sequential):
        return actor
    net = getattr(actor, "net", None)
    if isinstance(net, nn.Sequential):
        return net
    raise ExportError(
        f"actor {type(actor).__name__} is neither an nn.Sequential nor exposes one as .net"
    )


def _flat(seq: nn.Sequential) -> Iterator[nn.Module]:
    for m in seq:
        if isinstance(m, nn.Sequential):
            yield from _flat(m)
        else:
            yield m


def actor_layers(actor: nn.Module) -> tuple[list[Array], list[Array], list[str]]:
    """``(weights (out, in), biases, activations)`` of the actor's layers, as float64."""
    weights: list[Array] = []
    biases: list[Array] = []
    acts: list[str] = []
    for m in _flat(_sequential(actor)):
        if isinstance(m, nn.Linear):
            w = m.weight.detach().to("cpu", torch.float64).numpy().copy()
            b = (
                np.zeros(w.shape[0])
                if m.bias is None
                else m.bias.detach().to("cpu", torch.float64).numpy().copy()
            )
            weights.append(w)
            biases.append(b)
            acts.append("linear")
        elif type(m) in _ACTIVATION_NAMES:
            if not weights or acts[-1] != "linear":
                raise ExportError(
                    f"activation {type(m).__name__} must directly follow an nn.Linear"
                )
            acts[-1] = _ACTIVATION_NAMES[type(m)]
        else:
            raise ExportError(
                f"cannot export layer {type(m).__name__}: only nn.Linear, "
                f"{', '.join(t.__name__ for t in _ACTIVATION_NAMES)}"
            )
    if not weights:
        raise ExportError("actor has no nn.Linear layer")
    return weights, biases, acts


def _numpy(x: ArrayLike | torch.Tensor) -> Array:
    if isinstance(x, torch.Tensor):
        return x.detach().to("cpu", torch.float64).numpy().copy()
    return np.asarray(x, dtype=np.float64)


def export_actor(
    actor: nn.Module,
    normalizer_mean: ArrayLike | torch.Tensor,
    normalizer_var: ArrayLike | torch.Tensor,
    path: Path | str,
    loop: str,
    eps: float,
    fallback_gains: ArrayLike,
    clip_obs: float = 10.0,
    training_info: Mapping[str, Any] | None = None,
) -> tuple[Path, Path]:
    """Write ``<path>.json`` + ``<path>.npz``; returns their paths.

    ``fallback_gains`` (9) in :data:`flightapp.control.gain_contract.GAIN_ORDER` are used at
    run time for NaN observations: the configured k1, k2, k4 of that loop.
    ``training_info`` (config, seed, episodes, …) goes into the header's ``training``.
    Raises :class:`ExportError` for an unsupported actor and
    :class:`flightapp.config.policy_file.PolicyFormatError` for invalid values.
    """
    weights, biases, acts = actor_layers(actor)
    return save_policy(
        path,
        weights,
        biases,
        acts,
        loop=loop,
        obs_mean=_numpy(normalizer_mean),
        obs_var=_numpy(normalizer_var),
        clip_obs=clip_obs,
        gain_floor_eps=eps,
        fallback_gains=fallback_gains,
        training=training_info,
    )


def torch_gains(
    actor: nn.Module,
    mean: ArrayLike | torch.Tensor,
    var: ArrayLike | torch.Tensor,
    clip: float,
    eps: float,
    obs: ArrayLike | torch.Tensor,
) -> Array:
    """Reference gains ``ReLU(actor(z)) + eps`` (R, 9) computed by torch in float64.

    ``z = clip((obs − mean) / sqrt(var + 1e-8), ±clip)``; no NaN fallback (tests only).
    """
    net = copy.deepcopy(_sequential(actor)).to(torch.float64).eval()
    x = torch.as_tensor(_numpy(obs))
    m, v = torch.as_tensor(_numpy(mean)), torch.as_tensor(_numpy(var))
    z = torch.clamp((x - m) / torch.sqrt(v + VAR_EPS), -clip, clip)
    with torch.no_grad():
        g = torch.relu(net(z)) + eps
    return g.numpy().copy()
