"""filterpy, without the parts of scipy it does not need to start.

filterpy's package ``__init__`` imports every one of its subpackages: ``filterpy.stats``
imports ``scipy.stats`` and ``filterpy.discrete_bayes`` imports ``scipy.ndimage``, about
1.4 s of CPU on the reference machine (2.5 s on a slow day), two thirds of a flight app's
start, paid again by every app of every rehearsal. The filter uses neither: every filterpy
module takes only ``logpdf`` from ``filterpy.stats``, for log-likelihoods this project never
asks for, and nothing imports ``discrete_bayes``.

So :func:`lazy_subpackages` registers those two first as stand-in packages, each of which
loads its real module (``filterpy.stats.stats``, ``filterpy.discrete_bayes.discrete_bayes``,
what the package's ``__init__`` would have star-imported) the first time anything of it is
used (``logpdf`` called, or any name looked up), and from then on holds that module's
names. This module registers them when it is imported and then hands out filterpy's
``KalmanFilter``: import it from here, not from filterpy, and the order is right.
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import sys
import types
from typing import Any

_LAZY = ("stats", "discrete_bayes")  # filterpy's subpackages whose __init__ is `from .X import *`


class _StandIn(types.ModuleType):
    """A filterpy subpackage until something of it is used, then its real module's names."""

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__") and name != "__all__":
            raise AttributeError(name)
        return getattr(_load(self), name)


def _load(stand_in: types.ModuleType) -> types.ModuleType:
    leaf = stand_in.__name__.rsplit(".", 1)[1]
    real = importlib.import_module(f"{stand_in.__name__}.{leaf}")
    names = getattr(real, "__all__", None) or [n for n in vars(real) if not n.startswith("_")]
    stand_in.__dict__.update({n: getattr(real, n) for n in names})
    return real


def _logpdf(*args: Any, **kwargs: Any) -> Any:
    """filterpy's ``logpdf``, loaded on first use (filterpy's modules import it by name)."""
    return _load(sys.modules["filterpy.stats"]).logpdf(*args, **kwargs)


def lazy_subpackages() -> None:
    """Register the stand-ins unless filterpy is imported already."""
    if "filterpy" in sys.modules:
        return
    spec = importlib.util.find_spec("filterpy")  # locates the package, runs nothing
    if spec is None or spec.origin is None:
        return  # not installed: the import that follows says so
    root = os.path.dirname(spec.origin)
    for leaf in _LAZY:
        stand_in = _StandIn(f"filterpy.{leaf}", f"filterpy.{leaf}, loaded on first use")
        stand_in.__path__ = [os.path.join(root, leaf)]
        sys.modules[stand_in.__name__] = stand_in
    sys.modules["filterpy.stats"].__dict__["logpdf"] = _logpdf


lazy_subpackages()
# isort: split
from filterpy.kalman import KalmanFilter  # noqa: E402  (after the stand-ins, on purpose)

__all__ = ["KalmanFilter", "lazy_subpackages"]
