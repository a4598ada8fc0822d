"""Cost surfaces of the paper's Fig. 3b / 4b: episode cost over reference amplitude × period.

Each cell flies the same seeded episodes (disturbances, phases) for every gain source:
the scenario's hand-tuned constants, the CMA-ES constants (position loop) and the DRL
policy, through the training environments (so the cost is the training reward).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from numpy.typing import NDArray

from flightapp.config import Scenario, load_tuned_gains, smc_gains
from flightapp.config.policy_file import load_policy
from flightapp.control.fntsmc import SmcGains
from flightapp.control.policy import GainPolicy
from flightapp.train.envs import (
    AttitudeLoopEnv,
    EnvConfig,
    PositionLoopEnv,
    attitude_env_config,
    constant_action,
)

Array = NDArray[np.float64]
ActionFn = Callable[[Array], Array]  # observations (K, 6) → raw actions (K, 9)

GRIDS = {
    "position": (np.linspace(0.25, 2.5, 4), np.linspace(5.0, 8.0, 4)),
    "attitude": (np.linspace(0.1, np.pi / 3.0, 4), np.linspace(3.0, 6.0, 4)),
}


def constant_fn(gains: SmcGains, eps: float) -> ActionFn:
    action = constant_action(gains, eps)
    return lambda obs: np.tile(action, (obs.shape[0], 1))


def policy_fn(policy: GainPolicy) -> ActionFn:
    return policy.evaluate_raw


def episode_costs(scenario: Scenario, loop: str, cfg: EnvConfig, act: ActionFn, seed: int) -> Array:
    """Cost (−return) of each of ``cfg.num_envs`` episodes, one episode each."""
    env = (PositionLoopEnv if loop == "position" else AttitudeLoopEnv)(scenario, cfg)
    obs = env.reset(seed)
    total = np.zeros(cfg.num_envs)
    done = np.zeros(cfg.num_envs, dtype=bool)
    for _ in range(env.max_steps):
        r = env.step(act(obs))
        total += np.where(done, 0.0, r.reward)
        done |= r.terminated | r.truncated
        obs = r.obs
        if done.all():
            break
    return -total


def cost_surface(
    scenario: Scenario, loop: str, act: ActionFn, episodes: int = 8, seed: int = 0
) -> Array:
    """Mean episode cost on the (amplitude × period) grid of :data:`GRIDS`."""
    amps, periods = GRIDS[loop]
    base = (
        EnvConfig(num_envs=episodes)
        if loop == "position"
        else attitude_env_config(num_envs=episodes)
    )
    out = np.zeros((amps.size, periods.size))
    for i, a in enumerate(amps):
        for j, t in enumerate(periods):
            cfg = replace(base, amp_min=a, amp_max=a, period_min_s=t, period_max_s=t)
            out[i, j] = episode_costs(scenario, loop, cfg, act, seed).mean()
    return out


def gain_sources(scenario: Scenario, loop: str, policy_dir: Path) -> dict[str, ActionFn]:
    """Hand-tuned constants, CMA-ES constants (position) and the DRL policy, if present."""
    c = scenario.spec.control
    eps = EnvConfig().gain_floor_eps
    sources = {
        "hand-tuned constants": constant_fn(
            smc_gains(c.translational if loop == "position" else c.attitude), eps
        )
    }
    cma_path = policy_dir / "position_cmaes.json"
    if loop == "position" and cma_path.is_file():
        g = load_tuned_gains(cma_path)  # ConfigError if bad
        sources["CMA-ES constants"] = constant_fn(g, eps)
    if (policy_dir / f"{loop}.json").is_file():
        sources["DRL policy"] = policy_fn(load_policy(policy_dir / loop, loop=loop))
    return sources


def plot_surfaces(loop: str, surfaces: dict[str, Array], path: Path) -> None:
    amps, periods = GRIDS[loop]
    names = list(surfaces)
    vmin = min(float(s.min()) for s in surfaces.values())
    vmax = max(float(s.max()) for s in surfaces.values())
    fig, axes = plt.subplots(
        1, len(names), figsize=(4.6 * len(names) + 1.0, 4.0), squeeze=False, constrained_layout=True
    )
    unit = "m" if loop == "position" else "rad"
    im = None
    for k, (ax, name) in enumerate(zip(axes[0], names, strict=True)):
        im = ax.imshow(
            surfaces[name],
            origin="lower",
            cmap="viridis",
            vmin=vmin,
            vmax=vmax,
            aspect="auto",
            extent=(periods[0], periods[-1], amps[0], amps[-1]),
        )
        ax.set_title(f"{name} (mean {surfaces[name].mean():.3g})", fontsize=9)
        ax.set_xlabel("reference period T (s)")
        if k == 0:
            ax.set_ylabel(f"amplitude A ({unit})")
    if im is not None:
        fig.colorbar(im, ax=axes[0].tolist(), label="episode cost (−return)")
    fig.suptitle(f"{loop} loop: cost over reference amplitude × period (Fig. 3b/4b)", fontsize=10)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def surfaces_for(
    scenario: Scenario, loop: str, policy_dir: Path, episodes: int = 8
) -> dict[str, Array]:
    return {
        name: cost_surface(scenario, loop, act, episodes)
        for name, act in gain_sources(scenario, loop, policy_dir).items()
    }


def summary_line(loop: str, surfaces: dict[str, Array]) -> str:
    """One sentence: each source's mean cost relative to the hand-tuned constants."""
    ref = surfaces["hand-tuned constants"]
    parts = []
    for name, s in surfaces.items():
        better = int((s < ref).sum())
        parts.append(
            f"{name}: mean cost {s.mean():.2f} ({s.mean() / ref.mean():.2f}× hand-tuned), "
            f"lower than hand-tuned in {better}/{s.size} cells"
        )
    return f"{loop} loop — " + "; ".join(parts) + "."
