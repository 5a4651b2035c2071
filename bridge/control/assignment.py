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

At scale (issue 14): an agent's claim is :class:`SortedDistances`, sorted lazily (a robot's pass
needs only its nearest free nodes), and :func:`round_assignment` runs Algorithm 1 once per round
of claims (every agent of a synchronous round passes the same list) instead of once per agent.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, overload

import numpy as np

FIRST_PREFIX = 8
"""Nodes sorted first in a lazy claim; the prefix grows fourfold while a pass needs more."""
SMALL = 48
"""Nodes up to which a claim is sorted whole at once, in Python (cheaper than numpy's calls)."""


@dataclass(frozen=True)
class Claim:
    """What one agent broadcasts each control period."""

    robot_id: str
    priority: int
    sorted_distances: Sequence[tuple[int, float]]
    """(node id, distance m) ascending; ties broken by node id (a tuple, or :class:`SortedDistances`)."""
    current_node: int | None


def sorted_distances(
    position: tuple[float, float], nodes: dict[int, tuple[float, float]]
) -> tuple[tuple[int, float], ...]:
    """Distances (m) from ``position`` to every node, ascending, ties by node id."""
    x, y = position
    pairs = [(node_id, float(np.hypot(nx - x, ny - y))) for node_id, (nx, ny) in nodes.items()]
    return tuple(sorted(pairs, key=lambda pair: (pair[1], pair[0])))


class NodeTable:
    """The active nodes of one period as arrays: ids, x and y (m), and each id's index."""

    __slots__ = ("id_list", "id_tuple", "ids", "index", "states", "xs", "ys")

    def __init__(self, nodes: Mapping[int, Any]) -> None:
        self.states = tuple(nodes.values())
        """The node states the table was built from (for :func:`node_table`'s check)."""
        self.ids = np.fromiter(nodes.keys(), dtype=np.int64, count=len(nodes))
        self.xs = np.fromiter((s.x for s in self.states), dtype=np.float64, count=len(nodes))
        self.ys = np.fromiter((s.y for s in self.states), dtype=np.float64, count=len(nodes))
        self.index = {node_id: i for i, node_id in enumerate(nodes)}
        self.id_list = list(nodes)
        self.id_tuple = tuple(nodes)


_TABLE: list[NodeTable] = []
"""The last table built (every agent of a period claims against the same nodes)."""


def node_table(nodes: Mapping[int, Any]) -> NodeTable:
    """The :class:`NodeTable` of ``nodes`` (node id → state with ``x``, ``y`` in m), reused while the
    states are the same objects (one table per period however many agents claim)."""
    if _TABLE and len(_TABLE[0].states) == len(nodes):
        table = _TABLE[0]
        if table.states == tuple(nodes.values()) and table.id_tuple == tuple(nodes):
            return table
    table = NodeTable(nodes)
    _TABLE[:] = [table]
    return table


class SortedDistances(Sequence[tuple[int, float]]):
    """(node id, distance m) from one position to every node of a :class:`NodeTable`, ascending, ties
    by node id, sorted lazily: a prefix on demand. Compares equal to the tuple it stands for.

    The distances are those of :func:`sorted_distances` (the same ``hypot``, element by element).
    """

    __slots__ = ("_dists", "_sorted", "table")

    def __init__(self, table: NodeTable, x: float, y: float) -> None:
        self.table = table
        self._dists = np.hypot(table.xs - x, table.ys - y)
        self._sorted: list[tuple[int, float]] = []
        if len(table.id_list) <= SMALL:
            pairs = sorted(zip(self._dists.tolist(), table.id_list, strict=True))
            self._sorted = [(node_id, dist) for dist, node_id in pairs]

    def __len__(self) -> int:
        return len(self._dists)

    @overload
    def __getitem__(self, index: int) -> tuple[int, float]: ...
    @overload
    def __getitem__(self, index: slice) -> Sequence[tuple[int, float]]: ...
    def __getitem__(self, index: int | slice) -> tuple[int, float] | Sequence[tuple[int, float]]:
        if isinstance(index, slice) or not 0 <= index < len(self._sorted):
            return tuple(self)[index]
        return self._sorted[index]

    def __iter__(self) -> Iterator[tuple[int, float]]:
        return self.free(None)

    def __eq__(self, other: object) -> bool:
        if isinstance(other, SortedDistances) and np.array_equal(other.table.ids, self.table.ids):
            return bool(np.array_equal(other._dists, self._dists))  # the same pairs, unsorted: no sort needed
        if not isinstance(other, Sequence):
            return NotImplemented
        return len(other) == len(self) and tuple(self) == tuple(other)

    def __hash__(self) -> int:
        return hash(tuple(self))

    def __repr__(self) -> str:
        return f"SortedDistances({tuple(self)!r})"

    def free(self, taken: np.ndarray | None) -> Iterator[tuple[int, float]]:
        """The (node id, distance m) pairs in order, skipping the nodes ``taken`` (booleans by the
        table's index; None: none taken): first from the pairs sorted already, then, if the pass
        needs more, from the others with the taken ones masked."""
        if taken is None:
            yield from self._pairs(self._dists, len(self._dists), self._sorted, 0)
            return
        if not self._sorted:
            self._sorted[:] = _prefix(self.table.ids, self._dists, min(FIRST_PREFIX, len(self._dists)))
        index, skipped = self.table.index, 0
        for pair in self._sorted:
            if taken[index[pair[0]]]:
                skipped += 1
            else:
                yield pair
        if len(self._sorted) < len(self._dists):
            count = len(self._dists) - int(np.count_nonzero(taken))
            masked = np.where(taken, np.inf, self._dists)
            yield from self._pairs(masked, count, [], len(self._sorted) - skipped)

    def _pairs(
        self, dists: np.ndarray, count: int, done: list[tuple[int, float]], yielded: int
    ) -> Iterator[tuple[int, float]]:
        """The ``count`` finite ``dists``' pairs in order from the ``yielded``-th, sorting prefixes
        into ``done`` as they are needed (growing fourfold)."""
        want = max(FIRST_PREFIX, 4 * yielded)
        while yielded < count:
            if len(done) <= yielded:
                done[:] = _prefix(self.table.ids, dists, min(want, count))
                want *= 4
            while yielded < len(done):
                yield done[yielded]
                yielded += 1


def _prefix(ids: np.ndarray, dists: np.ndarray, k: int) -> list[tuple[int, float]]:
    """The first ``k`` or more of the (id, distance m) pairs in (distance, id) order (``k`` at most
    the number of finite distances: taken nodes are at inf); all those at the k-th distance are in."""
    if k < len(dists):
        kth = dists[dists.argpartition(k - 1)[k - 1]]
        chosen = np.flatnonzero(dists <= kth)
    else:
        chosen = np.arange(len(dists))
    if len(chosen) <= SMALL:  # a few: sorted in Python, cheaper than numpy's calls
        pairs = sorted(zip(dists[chosen].tolist(), ids[chosen].tolist(), strict=True))
        return [(node_id, dist) for dist, node_id in pairs]
    chosen = chosen[np.lexsort((ids[chosen], dists[chosen]))]
    return list(zip(ids[chosen].tolist(), dists[chosen].tolist(), strict=True))


def node_distances(position: tuple[float, float], nodes: Mapping[int, Any]) -> SortedDistances:
    """Distances (m) from ``position`` to every node (id → state with ``x``, ``y`` m), ascending,
    ties by node id, sorted lazily: :func:`sorted_distances` at scale."""
    return SortedDistances(node_table(nodes), position[0], position[1])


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
    table = _shared_table(claims)
    mask = None if table is None else np.zeros(len(table.ids), dtype=bool)  # taken, by the table's index
    for claim in sorted(claims, key=lambda c: (c.priority, c.robot_id)):
        choice: int | None = None
        best = current = None
        pairs = claim.sorted_distances
        for node, dist in pairs.free(mask) if isinstance(pairs, SortedDistances) else pairs:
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
            if mask is not None and table is not None:
                mask[table.index[choice]] = True
        result[claim.robot_id] = choice
        if claim.robot_id == until:
            break
    return result


_ROUND: list[tuple[tuple[Claim, ...], float, float, dict[str, int | None]]] = []
"""The last round's claims, hysteresis, tie tolerance and assignment."""


def round_assignment(claims: list[Claim], hysteresis: float, *, tie: float = 0.0) -> dict[str, int | None]:
    """:func:`greedy_assignment` of every robot (no ``until``), computed once per round of ``claims``:
    the agents of one synchronous round pass the same claims and get the same dict back (read it,
    do not change it). Claims are frozen: equal claims are the same claims."""
    key = tuple(claims)
    if _ROUND:
        last, last_hysteresis, last_tie, result = _ROUND[0]
        # equal claims give the same assignment; the same objects compare at once (a new round's
        # first claim differs from the last round's: lazy claims compare their distances unsorted)
        if last_hysteresis == hysteresis and last_tie == tie and last == key:
            return result
    result = greedy_assignment(claims, hysteresis, tie=tie)
    _ROUND[:] = [(key, hysteresis, tie, result)]
    return result


def _shared_table(claims: list[Claim]) -> NodeTable | None:
    """The node table all ``claims`` are lazy claims on, if they are and it is not :data:`SMALL`
    (None: plain claims, or claims sorted whole)."""
    first = claims[0].sorted_distances if claims else None
    if not isinstance(first, SortedDistances) or len(first.table.id_list) <= SMALL:
        return None
    for claim in claims:
        pairs = claim.sorted_distances
        if not isinstance(pairs, SortedDistances) or pairs.table is not first.table:
            return None
    return first.table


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
