"""How p1's own mission flies in the formation environment under each model of what the
controllers see (not a test; prints JSON).

    .venv/bin/python bench/bench_formation_fidelity.py [--seconds 10]
    .venv/bin/python bench/bench_formation_fidelity.py --mission deploy/graphs/eight.yaml \
        --seconds 20 --seeds 10

One slot of p1 (its graph, offsets and its own leader, a fixed point at 1.5 m, as the
rehearsals fly it), the scenario's constant gains, the firmware's inner loop, for
``--seconds``; the lab's disturbances and the vehicles' spread off (``lab off``) or at their
default odds (``lab on``). The models of the state the controllers see: the truth (the
default); the truth one period late plus 1 mm of position noise (the environment's model
until 2026-12-25); 0.2 mm and 0.7 mm of white position noise (0.7 mm: the size of the app's
estimate error in the rehearsals, whose filter leaves no lag), the latter also without the
translational FTDO; 0.7 mm plus 22 mm/s of white velocity noise (the size of the estimate's
velocity error). Per run: the formation's RMS position error on the truth over
the second half, the hub's period-to-period change of ``u`` (std, m/s² per axis), and the
time a drone's consensus error left the 5 m bound, if it did (the run stops there). The p1
rehearsal with the same gains (lockstep, seed 0) flies 3.35 cm over its last 10 s with a hub
``u`` changing by 0.15 m/s² a period (``docs/performance.md``). ``--mission GRAPH``: that
graph file's mission instead (its graph, offsets and leader), lab on, the truth seen, one run
per seed; with each drone's command std over seconds 1–5 (median over the drones), the
figure the eight-drone rehearsals' losses were read by; ``--spread M`` starts the drones up to
M m off their places (the environment's ``initial_spread_m``), as the flight app's start from
PX4's position hold does. Figures, not timings.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from flightapp.config import FormationConfig, load_formation, load_scenario, smc_gains
from flightapp.control.gain_contract import constant_action
from flightapp.train.formation_env import FormationEnv, FormationEnvConfig

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_formation_failures import NO_LAB, NO_ROTORS
from speed import probe

ROOT = Path(__file__).resolve().parents[1]
P1 = ROOT / "deploy" / "scenarios" / "p1.yaml"
LAB_OFF = {**NO_LAB, **NO_ROTORS, "mass_error_frac": 0.0, "mass_change_probability": 0.0}

SEEN: dict[str, dict[str, Any]] = {
    "truth (default)": {},
    "one period late + 1 mm (before)": {
        "mocap_noise": True,
        "mocap_latency": True,
        "mocap_noise_m": 0.001,
    },
    "0.2 mm": {"mocap_noise": True, "mocap_noise_m": 0.0002},
    "0.7 mm": {"mocap_noise": True},
    "0.7 mm, no FTDO": {"mocap_noise": True, "with_observer": False},
    "0.7 mm + 22 mm/s white": {"mocap_noise": True, "velocity_noise_m_s": 0.022},
}


def fly(
    seconds: float,
    lab: dict[str, Any],
    seen: dict[str, Any],
    mission: FormationConfig | None = None,
    seed: int = 0,
) -> dict[str, Any]:
    """One slot flying p1's mission (or ``mission``: a graph file's graph, offsets and
    leader) on the scenario's constants; the env's draws of ``seed`` for the rest."""
    formations = None if mission is None else {"mission": mission}
    name = "p1" if mission is None else "mission"
    size = 4 if mission is None else mission.graph.size
    cfg = FormationEnvConfig(
        slot_sizes=(size,), graphs=(name,), episode_s=seconds + 1.0, **lab, **seen
    )
    env = FormationEnv(load_scenario(P1), cfg, formations=formations)
    env.reset(seed=seed)
    episode = env.draw_episode(size)
    env.set_episode(0, dataclasses.replace(episode, leader=env.formations[name].leader))
    gains = smc_gains(env.scenario.spec.control.translational)
    action = np.tile(constant_action(gains, cfg.gain_floor_eps), (env.num_envs, 1))
    periods = round(seconds / env.dt)
    errors: list[Any] = []
    hub_u: list[Any] = []
    commands: list[Any] = []
    left_bound_s = None
    for k in range(periods):
        r = env.step(action)
        if r.terminated.any():
            left_bound_s = (k + 1) * env.dt
            break
        target = env.ref.leader_pos + env.ref.offset_pos
        errors.append(np.sum((env.x[:, 0:3] - target) ** 2, axis=1))
        hub_u.append(env.u_prev[0].copy())
        commands.append(env.u_prev.copy())
    half = len(errors) // 2
    early = np.array(commands[round(1.0 / env.dt) : round(5.0 / env.dt)])
    return {
        "formation_rms_second_half_cm": round(100.0 * float(np.sqrt(np.mean(errors[half:]))), 2)
        if errors[half:]
        else None,
        "hub_u_change_std_m_s2": np.diff(np.array(hub_u), axis=0).std(axis=0).round(3).tolist(),
        # as read from the rehearsals' logs (docs/performance.md): over the drones, the
        # median of each drone's command std over seconds 1-5, per axis
        "u_std_1_to_5s_median_m_s2": np.median(early.std(axis=0), axis=0).round(2).tolist()
        if len(early) > 1
        else None,
        "left_bound_at_s": left_bound_s,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument(
        "--mission", type=Path, help="a graph file: fly its mission, lab on, the truth seen"
    )
    parser.add_argument("--seeds", type=int, default=10, help="with --mission: seeds 0 … n − 1")
    parser.add_argument(
        "--spread",
        type=float,
        default=0.0,
        help="with --mission: the drones start this far (m, at most) off their places, "
        "as the flight app's drones start within 0.3 m of their start points",
    )
    args = parser.parse_args()
    before = probe()
    if args.mission is not None:
        mission = load_formation(args.mission)
        spread = {"initial_spread_m": args.spread}
        results = {
            f"seed {s}": fly(args.seconds, {}, spread, mission, s) for s in range(args.seeds)
        }
    else:
        results = {
            f"lab {lab_name}, {seen_name}": fly(args.seconds, lab, seen)
            for lab_name, lab in (("off", LAB_OFF), ("on", {}))
            for seen_name, seen in SEEN.items()
        }
    out = {
        "benchmark": "formation_fidelity",
        "probe_before": before,
        "probe_after": probe(),
        "seconds": args.seconds,
        "mission": None if args.mission is None else str(args.mission),
        "start_spread_m": args.spread,
        "results": results,
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
