"""Scores of a flown formation (docs/equations.md §12, paper Table 6) and each drone's health.

Consensus error: the drones log ``e_i`` at their own control instants, so each drone's
formation-phase ``e_i`` is linearly interpolated (per axis, in mission time) onto one uniform
grid: step = the median logged control period, span = the mission time every drone covers
(latest first sample to earliest last sample). :func:`flightapp.sim.metrics.integrals`
and :func:`~flightapp.sim.metrics.settle_time` then score it exactly as they score a
simulation, so ``T`` is the grid's sample count × step. Samples with a non-finite ``e`` are
left out before interpolating.

Formation tracking error ``pos − target``: ``target`` from ``/setpoint`` (η_d + v_i),
``pos`` from the mock's ``/truth`` when the drone has a truth log, otherwise from the
filter's ``/estimate``, interpolated to the setpoint times (never extrapolated). RMS over
the formation phase and over its last 10 s (of each drone's mission time), and max ‖·‖;
the totals pool every drone's samples.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from typing import Any

import numpy as np

from flightapp.report.logs import Array, DroneLog, Series
from flightapp.sim.metrics import integrals, rms, settle_time

LAST_WINDOW_S = 10.0


@dataclass(frozen=True)
class ConsensusGrid:
    """Every drone's formation-phase consensus error on one uniform mission-time grid."""

    drone_ids: list[int]
    t_s: Array  # (K,) mission time
    dt_s: float
    e: Array  # (K, N, 3)


def consensus_grid(drones: list[DroneLog]) -> tuple[ConsensusGrid | None, list[str]]:
    """The common grid of the drones that have at least two formation samples, or None."""
    warnings: list[str] = []
    series: dict[int, tuple[Array, Array]] = {}
    for d in drones:
        c = d.formation_control()
        finite = np.isfinite(c["e"]).all(axis=1) & np.isfinite(c["t_mission"])
        if (~finite).any():
            warnings.append(
                f"drone {d.drone_id}: {int((~finite).sum())} /control samples with a "
                "non-finite e left out"
            )
        order = np.argsort(c["t_mission"][finite], kind="stable")
        tm, e = c["t_mission"][finite][order], c["e"][finite][order]
        if tm.size < 2:
            warnings.append(f"drone {d.drone_id}: no formation-phase /control records")
            continue
        series[d.drone_id] = (tm, e)
    if not series:
        return None, warnings
    steps = np.concatenate([np.diff(tm) for tm, _ in series.values()])
    steps = steps[steps > 0]
    if steps.size == 0:
        return None, [*warnings, "formation-phase /control records all share one time"]
    dt = float(np.median(steps))
    t0 = max(float(tm[0]) for tm, _ in series.values())
    t1 = min(float(tm[-1]) for tm, _ in series.values())
    if t1 <= t0:
        return None, [*warnings, "the drones' formation phases do not overlap in mission time"]
    for i, (tm, _) in series.items():
        if tm[-1] - t1 > 1.0 or t0 - tm[0] > 1.0:
            warnings.append(
                f"drone {i}: formation covered t_mission {tm[0]:.2f}-{tm[-1]:.2f} s; "
                f"the consensus scores cover only {t0:.2f}-{t1:.2f} s, the common span"
            )
    n = math.floor((t1 - t0) / dt + 1e-9) + 1
    grid = np.asarray(t0 + dt * np.arange(n), dtype=np.float64)
    e = np.stack(
        [
            np.stack([np.interp(grid, tm, ei[:, a]) for a in range(3)], axis=1)
            for tm, ei in series.values()
        ],
        axis=1,
    )
    return ConsensusGrid(list(series), grid, dt, e), warnings


def consensus_scores(e: Array, t_s: Array, dt_s: float, threshold_m: float) -> dict[str, Any]:
    """Table 6 columns of ``e`` (K, N, 3): L2, L1, MSE, EV and the convergence time."""
    scores: dict[str, Any] = dict(integrals(e, dt_s))
    scores["convergence_time_s"] = settle_time(t_s, e, threshold_m)
    return scores


def tracking_error(d: DroneLog) -> tuple[Array, Array]:
    """``(t_mission (K,), pos − target (K, 3))`` at the formation-phase setpoint times."""
    sp = d.formation_setpoint()
    pos = d.positions()
    order = np.argsort(pos.t_s, kind="stable")
    src_t, src_p = pos.t_s[order], pos["pos"][order]
    if src_t.size < 2 or len(sp) == 0:
        return np.empty(0), np.empty((0, 3))
    inside = (sp.t_s >= src_t[0]) & (sp.t_s <= src_t[-1])
    t = sp.t_s[inside]
    p = np.stack([np.interp(t, src_t, src_p[:, a]) for a in range(3)], axis=1)
    err = p - sp["target"][inside]
    finite = np.isfinite(err).all(axis=1)
    return sp["t_mission"][inside][finite], err[finite]


def tracking_scores(t_mission: Array, err: Array) -> dict[str, float | None]:
    if err.shape[0] == 0:
        return dict.fromkeys(("rms_m", "rms_last10s_m", "max_m"), None)
    last = t_mission >= t_mission.max() - LAST_WINDOW_S
    return {
        "rms_m": rms(err[:, None, :]),
        "rms_last10s_m": rms(err[last][:, None, :]),
        "max_m": float(np.linalg.norm(err, axis=1).max()),
    }


def _p99(values: Array) -> float | None:
    finite = values[np.isfinite(values)]
    return float(np.percentile(finite, 99)) if finite.size else None


STOP_FIELDS = ("t_s", "t_in_formation_s", "kind", "detail", "action")  # DroneLog.first_stop


def health(d: DroneLog) -> dict[str, Any]:
    """Deadline misses and compute p99 (``/timing``), neighbour age p99 (``/neighbours``),
    safety events by kind and gain fallbacks by reason (periods), over the whole flight; the
    first safety event that stopped it flying the formation, if one did."""
    timing: Series = d.timing
    fallbacks = Counter(r for r in d.gain_fallback if r is not None)
    stop = d.first_stop
    return {
        "periods": len(timing),
        "deadline_misses": int(np.nansum(timing["deadline_miss"])),
        "compute_p99_s": _p99(timing["compute_s"]),
        "late_p99_s": _p99(timing["late_s"]),
        "neighbour_age_p99_s": _p99(d.neighbour_ages_s),
        "neighbour_missing_periods": d.neighbour_missing,
        "safety_events": dict(sorted(Counter(d.safety_kinds).items())),
        "first_stop": stop and dict(zip(STOP_FIELDS, stop, strict=True)),
        "gain_fallbacks": dict(sorted(fallbacks.items())),
    }


def log_info(d: DroneLog) -> dict[str, Any]:
    phases = [phase for _, phase, _ in d.lifecycle]
    return {
        "file": d.path.name,
        "complete": d.complete,
        "truth_complete": d.truth_complete,
        "last_phase": phases[-1] if phases else None,
        "records": d.record_counts,
    }


def swarm_metrics(drones: list[DroneLog], threshold_m: float) -> dict[str, Any]:
    """The whole ``metrics.json`` object (NaN where a score is undefined is None)."""
    grid, warnings = consensus_grid(drones)
    per_drone: dict[str, dict[str, Any]] = {}
    pooled_t: list[Array] = []
    pooled_err: list[Array] = []
    for d in drones:
        entry: dict[str, Any] = {"consensus": None}
        if grid is not None and d.drone_id in grid.drone_ids:
            col = grid.drone_ids.index(d.drone_id)
            e = grid.e[:, col : col + 1]
            entry["consensus"] = consensus_scores(e, grid.t_s, grid.dt_s, threshold_m)
        t, err = tracking_error(d)
        pooled_t.append(t - (t.max() if t.size else 0.0))
        pooled_err.append(err)
        entry["tracking"] = {"position_source": d.position_source, **tracking_scores(t, err)}
        entry["health"] = health(d)
        entry["log"] = log_info(d)
        if not d.complete:
            warnings.append(f"{d.path.name} was not closed: read as far as it got")
        if d.truth_complete is False:
            warnings.append(f"truth{d.drone_id}.mcap was not closed: read as far as it got")
        if entry["tracking"]["rms_m"] is None:
            warnings.append(f"drone {d.drone_id}: no formation-phase tracking samples")
        per_drone[str(d.drone_id)] = entry
    sources = {d.position_source for d in drones}
    total: dict[str, Any] = {"consensus": None}
    if grid is not None:
        total["consensus"] = consensus_scores(grid.e, grid.t_s, grid.dt_s, threshold_m)
    # pooled over drones; times relative to each drone's last sample, so the last-10 s
    # window is each drone's own last 10 s
    total["tracking"] = {
        "position_source": sources.pop() if len(sources) == 1 else "mixed",
        **tracking_scores(np.concatenate(pooled_t), np.concatenate(pooled_err)),
    }
    formation = None
    if grid is not None:
        formation = {
            "drones": grid.drone_ids,
            "t_start_s": float(grid.t_s[0]),
            "t_end_s": float(grid.t_s[-1]),
            "dt_s": grid.dt_s,
            "samples": int(grid.t_s.size),
            "duration_s": float(grid.t_s.size * grid.dt_s),
        }
    return {
        "drones": [d.drone_id for d in drones],
        "threshold_m": threshold_m,
        "formation": formation,
        "total": total,
        "per_drone": per_drone,
        "warnings": warnings,
    }
