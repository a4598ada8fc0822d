"""Figures of a flight, counterparts of the paper's Fig. 15 (‖e_i‖), Fig. 16 (3-D formation),
Fig. 17 (FTDO outputs z3) and Fig. 18 (gains), drawn over the formation phase."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from flightapp.control.gain_contract import ADAPTABLE, AXES, gain_index
from flightapp.report.logs import DroneLog
from flightapp.report.markdown import FIGURES


def _colors(n: int) -> list[tuple[float, float, float, float]]:
    return [tuple(c) for c in plt.get_cmap("tab10")(np.arange(n) % 10)]


def _save(fig: Figure, path: Path) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _no_data(ax: Axes) -> None:
    ax.text(0.5, 0.5, "no formation-phase data", ha="center", va="center", transform=ax.transAxes)


def plot_consensus_error(
    drones: list[DroneLog], threshold_m: float, convergence_s: float | None, path: Path
) -> None:
    """Fig. 15: ‖e_i‖₂ per drone over mission time, with the threshold and convergence time."""
    fig, ax = plt.subplots(figsize=(8, 3.6))
    plotted = False
    for d, color in zip(drones, _colors(len(drones)), strict=True):
        c = d.formation_control()
        if len(c):
            norm = np.linalg.norm(c["e"], axis=1)
            ax.plot(
                c["t_mission"],
                np.maximum(norm, 1e-5),
                color=color,
                lw=0.9,
                label=f"drone {d.drone_id}",
            )
            plotted = True
    if plotted:
        ax.set_yscale("log")
        ax.axhline(threshold_m, color="k", ls=":", lw=0.8, label=f"{threshold_m:g} m")
        if convergence_s is not None:
            ax.axvline(
                convergence_s, color="k", ls="--", lw=0.8, label=f"converged {convergence_s:.2f} s"
            )
        ax.legend(ncol=4, fontsize=7, loc="upper right")
    else:
        _no_data(ax)
    ax.set_xlabel("t_mission (s)")
    ax.set_ylabel("‖e_i‖ (m)")
    ax.grid(alpha=0.3)
    ax.set_title("Consensus error", fontsize=10)
    _save(fig, path)


def plot_formation_3d(drones: list[DroneLog], path: Path) -> None:
    """Fig. 16: flown paths (solid; truth where logged) against the targets (dashed)."""
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    plotted = False
    for d, color in zip(drones, _colors(len(drones)), strict=True):
        sp = d.formation_setpoint()
        if len(sp) == 0:
            continue
        pos = d.positions()
        inside = (pos.t_s >= sp.t_s.min()) & (pos.t_s < d.formation_end_s)
        path_m = pos["pos"][inside]
        label = f"drone {d.drone_id} ({d.position_source})"
        ax.plot(*path_m.T, color=color, lw=1.0, label=label)
        ax.plot(*sp["target"].T, color=color, lw=0.7, ls="--")
        if path_m.shape[0]:
            ax.scatter(*path_m[0], color=color, marker="o", s=12)
        plotted = True
    if plotted:
        ax.legend(fontsize=7, loc="upper left")
    else:
        ax.text2D(0.5, 0.5, "no formation-phase data", ha="center", transform=ax.transAxes)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title("Formation (dashed: targets; o: start)", fontsize=10)
    _save(fig, path)


def plot_observer(drones: list[DroneLog], path: Path) -> None:
    """Fig. 17: FTDO output z3 of every drone (columns) and axis (rows)."""
    n = len(drones)
    fig, axes = plt.subplots(3, n, figsize=(2.6 * n + 1, 6), sharex=True, squeeze=False)
    for i, d in enumerate(drones):
        c = d.formation_control()
        for a, name in enumerate(AXES):
            ax = axes[a, i]
            if len(c):
                ax.plot(c["t_mission"], c["z3"][:, a], color="tab:red", lw=0.9)
            elif a == 0:
                _no_data(ax)
            ax.grid(alpha=0.3)
            if i == 0:
                ax.set_ylabel(f"z3 {name} (m/s²)")
            if a == 0:
                ax.set_title(f"drone {d.drone_id}", fontsize=9)
    for ax in axes[-1]:
        ax.set_xlabel("t_mission (s)")
    fig.suptitle("Translational FTDO outputs", fontsize=10)
    _save(fig, path)


def plot_gains(drones: list[DroneLog], path: Path) -> None:
    """Fig. 18: gains k1, k2, k4 (rows) per axis (columns), one line per drone."""
    fig, axes = plt.subplots(3, 3, figsize=(10, 6.5), sharex=True, squeeze=False)
    colors = _colors(len(drones))
    for d, color in zip(drones, colors, strict=True):
        c = d.formation_control()
        if not len(c):
            continue
        for row, gain in enumerate(ADAPTABLE):
            for a in range(len(AXES)):
                axes[row, a].plot(
                    c["t_mission"],
                    c["gains"][:, gain_index(gain, a)],
                    color=color,
                    lw=0.9,
                    label=f"drone {d.drone_id}",
                )
    for row, gain in enumerate(ADAPTABLE):
        for a, name in enumerate(AXES):
            ax = axes[row, a]
            ax.grid(alpha=0.3)
            ax.set_title(f"{gain} {name}", fontsize=9)
    if axes[0, 0].lines:
        axes[0, 0].legend(fontsize=7)
    else:
        _no_data(axes[0, 0])
    for ax in axes[-1]:
        ax.set_xlabel("t_mission (s)")
    fig.suptitle("Translational gains", fontsize=10)
    _save(fig, path)


def write_figures(
    drones: list[DroneLog], threshold_m: float, convergence_s: float | None, folder: Path
) -> dict[str, Path]:
    """The four figures into ``folder``; returns their paths by key of :data:`FIGURES`."""
    paths = {key: folder / name for key, name in FIGURES.items()}
    plot_consensus_error(drones, threshold_m, convergence_s, paths["fig15"])
    plot_formation_3d(drones, paths["fig16"])
    plot_observer(drones, paths["fig17"])
    plot_gains(drones, paths["fig18"])
    return paths
