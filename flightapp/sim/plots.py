"""Figures of a run: the paper's Fig. 6 (‖e_i‖), Fig. 7 (3-D formation), Fig. 8 (FTDO)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from flightapp.config import Scenario
from flightapp.control.gain_contract import ADAPTABLE, AXES, gain_index
from flightapp.sim.runner import SimResult, simulate


def plot_error_norms(results: Sequence[SimResult], path: Path) -> None:
    """Fig. 6: ‖e_i‖₂ of each drone over time, one panel per controller."""
    fig, axes = plt.subplots(
        len(results), 1, figsize=(8, 2.4 * len(results)), sharex=True, squeeze=False
    )
    for ax, r in zip(axes[:, 0], results, strict=True):
        norms = np.linalg.norm(r.consensus_error, axis=2)
        for i in range(norms.shape[1]):
            ax.plot(r.t_s, np.maximum(norms[:, i], 1e-5), lw=0.9, label=f"drone {i + 1}")
        ax.set_ylabel("‖e_i‖ (m)")
        ax.set_yscale("log")
        ax.set_title(f"{r.scenario} · {r.controller} · seed {r.seed}", fontsize=9)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(ncol=6, fontsize=7, loc="upper right")
    axes[-1, 0].set_xlabel("t (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_formation_3d(r: SimResult, path: Path) -> None:
    """Fig. 7: flown paths (solid) against references η_d + v_i (dashed), with the
    formation polygon drawn at a few instants."""
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    n = r.pos.shape[1]
    colors = plt.get_cmap("tab10")(np.arange(n) % 10)
    for i in range(n):
        ax.plot(*r.pos[:, i].T, color=colors[i], lw=1.0, label=f"drone {i + 1}")
        ax.plot(*r.ref_pos[:, i].T, color=colors[i], lw=0.6, ls="--")
    for k in np.linspace(0, r.t_s.size - 1, 7).astype(int):
        ring = np.vstack([r.pos[k], r.pos[k, :1]])
        ax.plot(*ring.T, color="k", lw=0.6, alpha=0.6)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title(f"{r.scenario} · {r.controller} · seed {r.seed} (dashed: reference)", fontsize=9)
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_observer(r: SimResult, path: Path) -> None:
    """Fig. 8: FTDO estimate z3 against the true equivalent disturbance Δ_i of model (5)
    and the injected force part δ_η/(m+Δm), per axis, for every drone."""
    n = r.z3.shape[1]
    fig, axes = plt.subplots(3, n, figsize=(2.6 * n, 6), sharex=True, squeeze=False)
    for i in range(n):
        for a, name in enumerate("xyz"):
            ax = axes[a, i]
            ax.plot(r.t_s, r.disturbance_true[:, i, a], color="0.6", lw=0.8, label="true Δ")
            ax.plot(
                r.t_s,
                r.disturbance_injected[:, i, a],
                color="tab:green",
                lw=0.8,
                ls="--",
                label="δ/(m+Δm)",
            )
            ax.plot(r.t_s, r.z3[:, i, a], color="tab:red", lw=0.9, label="z3")
            ax.grid(alpha=0.3)
            if i == 0:
                ax.set_ylabel(f"{name} (m/s²)")
            if a == 0:
                ax.set_title(f"drone {i + 1}", fontsize=9)
    axes[0, 0].legend(fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    fig.suptitle(f"{r.scenario} · {r.controller} · seed {r.seed}: translational FTDO", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_gains(r: SimResult, path: Path, drone: int = 0) -> None:
    """Fig. 18: the translational gains k1, k2, k4 of one drone over time."""
    fig, axes = plt.subplots(3, 1, figsize=(8, 6), sharex=True)
    for row, name in enumerate(ADAPTABLE):
        for a, axis in enumerate(AXES):
            axes[row].plot(r.t_s, r.gains[:, drone, gain_index(name, a)], lw=0.9, label=axis)
        axes[row].set_ylabel(name)
        axes[row].grid(alpha=0.3)
    axes[0].legend(ncol=3, fontsize=8)
    axes[-1].set_xlabel("t (s)")
    fig.suptitle(
        f"{r.scenario} · {r.controller} · seed {r.seed}: gains of drone {drone + 1}", fontsize=10
    )
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def write_run_plots(r: SimResult, folder: Path) -> list[Path]:
    """The three figures of one run into ``folder``; returns their paths."""
    folder.mkdir(parents=True, exist_ok=True)
    stem = f"{r.scenario}_{r.controller}_seed{r.seed}"
    kinds = ("error_norms", "formation_3d", "observer", "gains")
    paths = [folder / f"{stem}_{kind}.png" for kind in kinds]
    plot_error_norms([r], paths[0])
    plot_formation_3d(r, paths[1])
    plot_observer(r, paths[2])
    plot_gains(r, paths[3])
    return paths


def write_compare_plots(
    scenario: Scenario, names: Sequence[str], seed: int, folder: Path
) -> list[Path]:
    """Fig. 6 with every controller stacked, plus the 3-D and observer figures of each."""
    folder.mkdir(parents=True, exist_ok=True)
    results = [simulate(scenario, name, seed) for name in names]
    stacked = folder / f"{scenario.name}_seed{seed}_error_norms_all.png"
    plot_error_norms(results, stacked)
    paths = [stacked]
    for r in results:
        paths += write_run_plots(r, folder)
    return paths
