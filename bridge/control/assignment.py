"""Distributed target assignment: the paper's Algorithm 1, with hysteresis, and an optimal option. Pure.

Every agent broadcasts a :class:`Claim`: its priority (1 = highest), its node
distances sorted ascending, and the node it follows now. Every agent runs the
same deterministic computation on the same claims, so they all agree:

    for each robot in priority order:
        take the closest node not taken by a higher-priority robot,
        but keep the current node unless another free node is closer by more than `hysteresis` m.

The optimal option (minimum total distance, Hungarian method via
:func:`scipy.optimize.linear_sum_assignment`) is recomputed only on events
(robots or nodes added or removed); between events assignments stay put.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Claim:
    """What one agent broadcasts each control period."""

    robot_id: str
    priority: int
    sorted_distances: tuple[tuple[int, float], ...]
    """(node id, distance m) ascending; ties broken by node id."""
    current_node: int | None


def sorted_distances(
    position: tuple[float, float], nodes: dict[int, tuple[float, float]]
) -> tuple[tuple[int, float], ...]:
    """Distances (m) from ``position`` to every node, ascending, ties by node id."""
    x, y = position
    pairs = [(node_id, float(np.hypot(nx - x, ny - y))) for node_id, (nx, ny) in nodes.items()]
    return tuple(sorted(pairs, key=lambda pair: (pair[1], pair[0])))


def greedy_assignment(
    claims: list[Claim], hysteresis: float, *, until: str | None = None, tie: float = 0.0
) -> dict[str, int | None]:
    """Priority-greedy assignment (Algorithm 1) with ``hysteresis`` (m): robot id → node id (None if no node is left).

    A robot's choice depends only on the robots above it, so an agent that
    needs only its own node passes ``until=<its id>`` and the pass stops there.
    Free nodes within ``tie`` (m) of the closest are equally near: the smallest id of them is
    taken (docs/controller.md §13.3), so pose noise cannot flip a first choice between them.
    """
    taken: set[int] = set()
    result: dict[str, int | None] = {}
    for claim in sorted(claims, key=lambda c: (c.priority, c.robot_id)):
        choice: int | None = None
        best = current = None
        for node, dist in claim.sorted_distances:
            if node in taken:
                continue
            if choice is None:
                choice, best = node, dist
            elif best is not None and dist <= best + tie and node < choice:
                choice = node
            if node == claim.current_node:
                current = dist
                break
            if best is not None and dist > best + hysteresis:
                break  # farther nodes cannot win, nor can the current node beyond this
        if choice is not None and current is not None and best is not None and current <= best + hysteresis:
            choice = claim.current_node
        if choice is not None:
            taken.add(choice)
        result[claim.robot_id] = choice
        if claim.robot_id == until:
            break
    return result


def optimal_assignment(claims: list[Claim]) -> dict[str, int | None]:
    """Minimum-total-distance assignment: robot id → node id (None for robots beyond the node count)."""
    robots = sorted(claims, key=lambda c: (c.priority, c.robot_id))
    node_ids = sorted({node for claim in robots for node, _ in claim.sorted_distances})
    if not robots or not node_ids:
        return {claim.robot_id: None for claim in robots}
    cost = np.full((len(robots), len(node_ids)), 1e9)
    for i, claim in enumerate(robots):
        for node, dist in claim.sorted_distances:
            cost[i, node_ids.index(node)] = dist
    from scipy.optimize import linear_sum_assignment  # here: importing scipy.optimize costs 0.3 s of every start

    rows, cols = linear_sum_assignment(cost)
    result: dict[str, int | None] = {claim.robot_id: None for claim in robots}
    for row, col in zip(rows, cols, strict=True):
        result[robots[row].robot_id] = node_ids[col]
    return result


class OptimalAssigner:
    """Optimal assignment recomputed only when the set of robots or nodes changes."""

    def __init__(self) -> None:
        self._key: tuple[frozenset[str], frozenset[int]] | None = None
        self._assignment: dict[str, int | None] = {}

    def assign(self, claims: list[Claim]) -> dict[str, int | None]:
        """Robot id → node id: the optimum, recomputed only if the claims' robots or nodes changed."""
        key = (frozenset(c.robot_id for c in claims), frozenset(n for c in claims for n, _ in c.sorted_distances))
        if key != self._key:
            self._key = key
            self._assignment = optimal_assignment(claims)
        return dict(self._assignment)
