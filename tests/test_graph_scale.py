"""Graph files as large as the simulator flies (``schema.MAX_DRONES``): a ring of 256 loads and
flies a step in the simulator, one more is one line, and a rehearsal refuses drone ids that
have no MAVLink system id."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import yaml

from flightapp.config import load_formation, load_scenario, schema
from flightapp.rehearse.config import load_rehearsal
from tests.test_config_bad_input import expect, rehearsal_data, write

ROOT = Path(__file__).resolve().parents[1]


def ring_file(n: int, first_id: int = 1) -> dict[str, Any]:
    """A ring of ``n`` on a circle of 1 m spacing, every eighth drone on the leader."""
    adj = np.zeros((n, n), dtype=int)
    for i in range(n):
        adj[i, (i + 1) % n] = adj[(i + 1) % n, i] = 1
    radius = n / (2 * np.pi)
    angles = 2 * np.pi * np.arange(n) / n
    offsets = [{"x": float(radius * np.cos(a)), "y": float(radius * np.sin(a)), "z": 0.0}
               for a in angles]  # fmt: skip
    return {
        "name": f"ring{n}",
        "drone_ids": list(range(first_id, first_id + n)),
        "adjacency": adj.tolist(),
        "leader_links": [int(k % 8 == 0) for k in range(n)],
        "formation": {"leader": {"x": 0.0, "y": 0.0, "z": 2.0}, "offsets": offsets},
    }


def test_a_ring_of_max_drones_loads_and_one_more_is_one_line(tmp_path: Path) -> None:
    n = schema.MAX_DRONES
    f = load_formation(write(tmp_path, ring_file(n), "ring.yaml"))
    assert len(f.drone_ids) == n and f.drone_ids[-1] == n  # ids beyond MAVLink's 250
    assert np.asarray(f.graph.adjacency).sum() == 2 * n
    expect(load_formation, write(tmp_path, ring_file(n + 1), "big.yaml"), "drone_ids", str(n))


def test_the_simulator_flies_a_ring_of_max_drones(tmp_path: Path) -> None:
    from flightapp.sim.runner import simulate

    graph = write(tmp_path, ring_file(schema.MAX_DRONES), "ring.yaml")
    data = yaml.safe_load((ROOT / "deploy" / "scenarios" / "s1.yaml").read_text())
    data["graph"] = str(graph)
    data["vehicle"] = str(ROOT / "deploy" / "scenarios" / data["vehicle"])
    data["duration_s"] = 0.1
    data.pop("mass_changes", None)
    scenario = load_scenario(write(tmp_path, data, "s.yaml"))
    result = simulate(scenario, "fntsmc-ftdo", 0)
    assert result.pos.shape[1] == schema.MAX_DRONES and np.isfinite(result.pos).all()
    assert np.isfinite(result.consensus_error).all()


def test_a_rehearsal_refuses_drones_without_a_mavlink_id(tmp_path: Path) -> None:
    data = rehearsal_data()
    data["graph"] = str(write(tmp_path, ring_file(4, first_id=249), "ids.yaml"))
    expect(load_rehearsal, write(tmp_path, data, "r.yaml"), "graph", "drone 251", "1-250")
