"""Scores of a run, docs/equations.md §12 (paper Tables 3, 4, 6)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flightapp.sim.runner import SimResult

Array = NDArray[np.float64]


def integrals(e: Array, dt_s: float) -> dict[str, float]:
    """``L2 = Σ_i ∫‖e_i‖₂ dt``, ``L1 = Σ_i ∫‖e_i‖₁ dt``, ``MSE = (1/T) Σ_i ∫‖e_i‖₂² dt``,
    ``EV = (1/T) Σ_i ∫‖e_i − μ_i‖₂² dt`` for ``e`` of shape (K, N, 3), rectangle rule."""
    duration = e.shape[0] * dt_s
    mu = e.mean(axis=0, keepdims=True)
    return {
        "l2": float(np.linalg.norm(e, axis=2).sum() * dt_s),
        "l1": float(np.abs(e).sum() * dt_s),
        "mse": float((e**2).sum() * dt_s / duration),
        "ev": float(((e - mu) ** 2).sum() * dt_s / duration),
    }


def settle_time(t_s: Array, e: Array, threshold_m: float) -> float | None:
    """First time after which every ``‖e_i‖`` stays below ``threshold_m``; None if never."""
    worst = np.linalg.norm(e, axis=2).max(axis=1)
    above = np.flatnonzero(~(worst < threshold_m))
    if above.size == 0:
        return float(t_s[0])
    if above[-1] == t_s.size - 1:
        return None
    return float(t_s[above[-1] + 1])


def rms(err: Array) -> float:
    """Root mean square of the per-drone error norm over time and drones."""
    return float(np.sqrt(np.mean(np.sum(err**2, axis=2))))


def summarize(result: SimResult, settle_threshold_m: float) -> dict[str, Any]:
    """The JSON object of ``flightapp-sim run``."""
    e = result.consensus_error
    n = e.shape[1]
    last = max(1, round(10.0 / result.dt_s))
    scores: dict[str, Any] = {
        "scenario": result.scenario,
        "controller": result.controller,
        "seed": result.seed,
        "drones": n,
        "duration_s": result.duration_s,
        "dt_s": result.dt_s,
    }
    if result.diverged:
        nan = math.nan
        scores |= dict.fromkeys(("l2", "l1", "mse", "ev"), nan)
        scores |= {"settle_time_s": None, "formation_rms_m": nan, "formation_rms_last10s_m": nan}
    else:
        scores |= integrals(e, result.dt_s)
        scores["settle_time_s"] = settle_time(result.t_s, e, settle_threshold_m)
        scores["formation_rms_m"] = rms(result.formation_error)
        scores["formation_rms_last10s_m"] = rms(result.formation_error[-last:])
    scores["settle_threshold_m"] = settle_threshold_m
    scores["diverged"] = result.diverged
    scores["wall_s"] = result.wall_s
    scores["realtime_factor"] = result.duration_s / result.wall_s if result.wall_s > 0 else math.inf
    return scores
