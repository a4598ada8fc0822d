"""Distributed consensus error and its known dynamics, eqs. (7)–(12) corrected
(docs/equations.md §4).

Every function takes ``rows``: the adjacency rows and leader links of the drones being
controlled. In the simulator these are all N rows (``ConsensusRows.of(graph)``); on a
drone they are its own row (``ConsensusRows.of(graph, [i])``). Neighbour arrays always
have one row per drone of the graph; rows of non-neighbours are ignored (a_ij = 0), so
a drone that only knows its neighbours fills the rest with anything finite.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from flightapp.control.graph import Graph

Array = NDArray[np.float64]


@dataclass(frozen=True)
class ConsensusRows:
    """``adjacency`` (R, N), ``leader`` (R,), ``gain = d_i + b_i`` (R,) for R controlled drones."""

    adjacency: Array
    leader: Array
    gain: Array
    # (R, 1) views of ``leader`` and ``gain``, taken once (they follow in-place writes).
    leader_col: Array = field(init=False, repr=False, compare=False)
    gain_col: Array = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "leader_col", self.leader[:, None])
        object.__setattr__(self, "gain_col", self.gain[:, None])

    @staticmethod
    def of(graph: Graph, indices: Sequence[int] | None = None) -> ConsensusRows:
        idx = list(range(graph.size)) if indices is None else list(indices)
        adj = graph.adjacency[idx]
        return ConsensusRows(adjacency=adj, leader=graph.leader[idx], gain=graph.gain[idx])


@dataclass(frozen=True)
class Reference:
    """Leader ``η_d`` (3,) and own offsets ``v_i`` (R, 3), each with two time derivatives."""

    leader_pos: Array
    leader_vel: Array
    leader_acc: Array
    offset_pos: Array
    offset_vel: Array
    offset_acc: Array


def consensus_error(
    rows: ConsensusRows,
    own: Array,
    own_offset: Array,
    all_: Array,
    all_offset: Array,
    leader: Array,
) -> Array:
    """Eq. (7) (or (8) when fed velocities):
    ``e_i = (d_i + b_i)(η_i − v_i) − Σ_j a_ij (η_j − v_j) − b_i η_d``."""
    return (
        rows.gain_col * (own - own_offset)
        - rows.adjacency @ (all_ - all_offset)
        - rows.leader_col * leader
    )


def lambda0(
    rows: ConsensusRows,
    leader_acc: Array,
    own_offset_acc: Array,
    neighbour_vel: Array,
    neighbour_u: Array,
    neighbour_offset_acc: Array,
    drag_over_mass: float,
) -> Array:
    """Eq. (11): ``Λ_i0 = b_i η̈_d + (b_i + d_i) v̈_i + Σ_j a_ij (−(k_t/m_j) η̇_j + u_j − v̈_j)``.

    ``neighbour_u`` is each neighbour's most recent virtual acceleration. In the flight app
    that arrives in the neighbour's state message, so it is one control period old; the
    simulator feeds the same one-period-old value so that it flies what the app can fly.
    """
    return (
        rows.leader_col * leader_acc
        + rows.gain_col * own_offset_acc
        + rows.adjacency @ (-drag_over_mass * neighbour_vel + neighbour_u - neighbour_offset_acc)
    )


def formation_error(pos: Array, leader_pos: Array, offset_pos: Array) -> Array:
    """Formation tracking error ``η_i − η_d − v_i`` (reported beside the consensus error)."""
    return pos - leader_pos - offset_pos
