"""The controller at scale (issue 14): lazy claims, one assignment per round, swept clusters, the grid.

Each fast path must give exactly what the plain computation gives (the run log must not change).
"""

from __future__ import annotations

import math
import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bridge.control import assignment as assignment_module
from bridge.control import perception as perception_module
from bridge.control.assignment import (
    SMALL,
    Claim,
    SortedDistances,
    greedy_assignment,
    node_distances,
    round_assignment,
    sorted_distances,
)
from bridge.control.avoidance import Circle
from bridge.control.formation import TargetState
from bridge.control.spatial import Grid


def _nodes(rng: random.Random, count: int, grid: bool) -> dict[int, TargetState]:
    """``count`` nodes, on a coarse lattice when ``grid`` (many equal distances: ties by id)."""
    ids = rng.sample(range(3 * count + 5), count)
    place = (lambda: float(rng.randint(-3, 3))) if grid else (lambda: rng.uniform(-3, 3))
    return {node_id: TargetState(place(), place(), 0.0, 0.0, 0.0) for node_id in ids}


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(0, 3 * SMALL), st.booleans())
def test_a_lazy_claim_is_the_sorted_claim(seed: int, count: int, grid: bool) -> None:
    rng = random.Random(seed)
    nodes = _nodes(rng, count, grid)
    position = (float(rng.randint(-2, 2)), 0.0) if grid else (rng.uniform(-3, 3), rng.uniform(-3, 3))
    plain = sorted_distances(position, {k: (s.x, s.y) for k, s in nodes.items()})
    lazy = node_distances(position, nodes)
    assert isinstance(lazy, SortedDistances)
    assert lazy == plain and plain == lazy and hash(lazy) == hash(plain)
    assert len(lazy) == len(plain) and list(lazy) == list(plain)
    if plain:
        assert lazy[0] == plain[0] and lazy[-1] == plain[-1] and lazy[1:] == plain[1:]


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 3 * SMALL), st.integers(1, 3 * SMALL), st.booleans())
def test_the_greedy_pass_on_lazy_claims_is_algorithm_1(seed: int, robots: int, count: int, grid: bool) -> None:
    """Free nodes found by masking the taken ones give the same assignment as the plain claims."""
    rng = random.Random(seed)
    nodes = _nodes(rng, count, grid)
    points = {k: (s.x, s.y) for k, s in nodes.items()}
    lazy, plain = [], []
    for i in range(robots):
        position = (rng.uniform(-3, 3), rng.uniform(-3, 3))
        current = rng.choice([None, *nodes])
        priority = rng.randint(1, robots)
        lazy.append(Claim(str(i), priority, node_distances(position, nodes), current))
        plain.append(Claim(str(i), priority, sorted_distances(position, points), current))
    for hysteresis, tie in ((0.04, 0.005), (0.5, 0.6), (1e-9, 0.0)):
        assert greedy_assignment(lazy, hysteresis, tie=tie) == greedy_assignment(plain, hysteresis, tie=tie)


def test_a_round_is_assigned_once_and_a_new_round_anew(monkeypatch: pytest.MonkeyPatch) -> None:
    nodes = {0: TargetState(1.0, 0.0, 0.0, 0.0, 0.0), 1: TargetState(-1.0, 0.0, 0.0, 0.0, 0.0)}
    a, b = node_distances((0.9, 0.0), nodes), node_distances((0.0, 0.0), nodes)
    claims = [Claim("a", 1, a, None), Claim("b", 2, b, None)]
    passes = []
    plain = assignment_module.greedy_assignment
    monkeypatch.setattr(assignment_module, "greedy_assignment", lambda *a, **k: passes.append(1) or plain(*a, **k))
    first = round_assignment(claims, 0.04, tie=0.005)
    assert first == {"a": 0, "b": 1}
    assert round_assignment(list(claims), 0.04, tie=0.005) is first  # the same claims: the same round
    assert len(passes) == 1
    again = [Claim("a", 1, node_distances((0.9, 0.0), nodes), None), Claim("b", 2, node_distances((0, 0), nodes), None)]
    assert again == claims and round_assignment(again, 0.04, tie=0.005) is first  # equal claims
    assert len(passes) == 1
    assert node_distances((0.9, 0.0), nodes) != node_distances((0.9, 0.01), nodes)
    assert round_assignment(claims, 0.04, tie=0.01) == first and len(passes) == 2  # other parameters
    moved = [Claim("a", 1, node_distances((-0.9, 0.0), nodes), None), claims[1]]
    assert round_assignment(moved, 0.04, tie=0.01) == {"a": 1, "b": 0} and len(passes) == 3


def test_a_node_table_is_rebuilt_when_the_nodes_change() -> None:
    nodes = {0: TargetState(1.0, 0.0, 0.0, 0.0, 0.0), 1: TargetState(-1.0, 0.0, 0.0, 0.0, 0.0)}
    assert list(node_distances((0.9, 0.0), nodes)) == [(0, pytest.approx(0.1)), (1, pytest.approx(1.9))]
    nodes[0] = TargetState(-3.0, 0.0, 0.0, 0.0, 0.0)  # the same dict, changed
    assert [n for n, _ in node_distances((0.9, 0.0), nodes)] == [1, 0]
    del nodes[1]
    assert [n for n, _ in node_distances((0.9, 0.0), nodes)] == [0]


def _brute_clusters(circles: list[Circle], gap: float) -> list[list[Circle]]:
    """The plain all-pairs grouping the sweep must reproduce."""
    parent = list(range(len(circles)))

    def root(i: int) -> int:
        while parent[i] != i:
            i = parent[i]
        return i

    for i, a in enumerate(circles):
        for j in range(i + 1, len(circles)):
            b = circles[j]
            if math.hypot(a.x - b.x, a.y - b.y) - a.radius - b.radius < gap:
                parent[root(i)] = root(j)
    groups: dict[int, list[Circle]] = {}
    for i, circle in enumerate(circles):
        groups.setdefault(root(i), []).append(circle)
    return list(groups.values())


@settings(max_examples=80, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(0, 40))
def test_swept_clusters_are_the_all_pairs_clusters(seed: int, count: int) -> None:
    rng = random.Random(seed)
    circles = [
        Circle(f"c{i}", rng.uniform(0, 2), rng.uniform(0, 2), rng.choice([0.065, 0.065, 0.2, rng.uniform(0.01, 0.4)]))
        for i in range(count)
    ]
    gap = 2 * (0.065 + 0.04)
    assert perception_module._clusters(circles, gap) == _brute_clusters(circles, gap)


def test_clusters_touching_exactly_at_the_gap_stay_apart_and_just_inside_join() -> None:
    gap = 0.21
    apart = [Circle("a", 0.0, 0.0, 0.1), Circle("b", 0.41, 0.0, 0.1)]  # surfaces 0.21 m apart: not < gap
    assert perception_module._clusters(apart, gap) == _brute_clusters(apart, gap)
    near = [Circle("a", 0.0, 0.0, 0.1), Circle("b", 0.4099, 0.0, 0.1)]
    assert perception_module._clusters(near, gap) == [near]


@settings(max_examples=80, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(0, 60), st.floats(0.05, 2.0))
def test_the_grid_finds_every_point_within_reach_in_order(seed: int, count: int, reach: float) -> None:
    rng = random.Random(seed)
    points = [(rng.uniform(-4, 4), rng.uniform(-4, 4)) for _ in range(count)]
    if count:
        points[rng.randrange(count)] = (math.nan, 0.0)  # a body not placed: near everything
    grid = Grid(points, reach)
    for x, y in [(rng.uniform(-4, 4), rng.uniform(-4, 4)) for _ in range(5)] + points[:3]:
        within = [i for i, (px, py) in enumerate(points) if not math.hypot(px - x, py - y) > reach]
        square = grid.within(x, y)
        assert square == sorted(set(square)) and set(within) <= set(square)
        if not math.isfinite(x):
            assert square == list(range(count))
        else:
            outside = [i for i in square if abs(points[i][0] - x) > reach or abs(points[i][1] - y) > reach]
            assert all(not math.isfinite(points[i][0]) for i in outside)


def test_a_grid_needs_a_positive_reach() -> None:
    with pytest.raises(ValueError, match="grid reach must be a positive number of metres, got 0"):
        Grid([], 0)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 60))
def test_places_in_one_cell_each_get_exactly_their_square(seed: int, count: int) -> None:
    """The cells around a cell are gathered once and shared by every place asked about in it."""
    rng = random.Random(seed)
    reach = 0.5
    points = [(rng.uniform(-2, 2), rng.uniform(-2, 2)) for _ in range(count)]
    points[0] = (math.inf, 1.0)
    grid = Grid(points, reach)
    for x, y in [(0.1 + rng.uniform(0, 0.3), 0.1 + rng.uniform(0, 0.3)) for _ in range(6)]:
        square = [
            i
            for i, (px, py) in enumerate(points)
            if not math.isfinite(px) or (x - reach <= px <= x + reach and y - reach <= py <= y + reach)
        ]
        assert grid.within(x, y) == square
