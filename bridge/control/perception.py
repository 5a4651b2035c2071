"""What one robot perceives: the circles it avoids, and the bodies it must not touch. Pure.

Range: obstacles and other robots whose surface lies farther than ``perception_range`` (m) from
the robot's centre are ignored (a robot's surface is taken at the robot radius R_r).

Robots as obstacles (beyond the paper, docs/controller.md §8), when ``avoid_robots`` is set: a
robot of higher priority (a smaller number) is avoided like an obstacle, by the limit cycle; one
of lower priority is a *guard*, avoided only by the hard override (bodies about to touch). A
newcomer that keeps to its own influence margin never comes that close, so it cannot push a robot
off its node; one that does is yielded to. Near a node, the robot farther from its own node has
the right of way (``make_way``, docs/controller.md §13.6): the agent names the robots whose roles
swap. A robot is a circle of its perceived radius (R_r unless
the runtime gives a larger one, e.g. for a robot out of control), keyed ``"robot <id>"``.

Influence circles that overlap are merged into one enclosing circle (docs/controller.md §8), so
the robot does not flip between two limit cycles into the gap; a merged circle's key joins its
members' keys with ``+``, so a latch can follow a cluster whose membership changes.

The hard override checks every single body in range (obstacles and robots of any priority,
unmerged) except the one already latched.
"""

from __future__ import annotations

import heapq
import itertools
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .avoidance import Avoidance, Circle, cluster_circle, enclose, grow, unreachable_reach
from .params import ControllerParams


class PerceivedRobot(NamedTuple):
    """Another robot as this robot perceives it: id, position (m), priority, and the radius (m) to
    keep clear of (None: the robot radius R_r; larger for a robot that is out of control)."""

    robot_id: str
    x: float
    y: float
    priority: int
    radius: float | None = None


@dataclass(frozen=True)
class Perception:
    """What one robot perceives in one control period (centres and radii in m).

    Attributes:
        circles: what the limit cycle avoids: obstacles and higher-priority robots in range, with
            overlapping influence circles merged.
        guards: lower-priority robots in range, avoided only by the hard override.
        bodies: every single body in range (obstacles, then robots), unmerged.
    """

    circles: list[Circle]
    guards: list[Circle]
    bodies: list[Circle]
    giving_way: frozenset[str] = frozenset()
    """Keys of the robots that make way for this one (docs/controller.md §13.6): they start a hard
    override of this one's only nearer (:meth:`giving_way_candidates`); the safety's ``min_gap``
    still holds."""

    def latched(self, state: Avoidance, x: float | None = None, y: float | None = None) -> Circle | None:
        """The circle that holds the obstacle ``state`` is latched on, or None if it is out of sight.

        A hard-override latch holds one body, or the bodies of its group (:meth:`group`); any other
        latch follows its cluster as it merges and splits (:func:`find_latched`; with the robot at
        (``x``, ``y``) m, the part of a split cluster nearest to it).
        """
        if state.group:
            return self.group(state.key)
        if state.hard:
            return next((c for c in self.bodies if c.key == state.key), None)
        return find_latched(state.key, self.circles + self.guards, x, y)

    def members(self, key: str) -> list[Circle]:
        """The single bodies in sight named in ``key`` (keys joined with ``+``)."""
        names = set(key.split("+"))
        return [c for c in self.bodies if c.key in names]

    def group(self, key: str) -> Circle | None:
        """The bodies named in ``key`` (a hard-override latch on one or several bodies, keys joined
        with ``+``) that are in sight: the one body, or the circle enclosing them; None if none is."""
        present = self.members(key)
        if not present:
            return None
        return present[0] if len(present) == 1 else enclose(present)._replace(key=key)

    def override_candidates(self, latched_key: str | None, *, group: bool = False) -> list[Circle]:
        """The bodies whose nearness may start a hard override: every single body but those latched
        already (all the members of a hard override's ``group``; the one body of any other latch)."""
        excluded = _latched_keys(latched_key, group) | self.giving_way
        return [c for c in self.bodies if c.key not in excluded]

    def giving_way_candidates(self, latched_key: str | None, *, group: bool = False) -> list[Circle]:
        """The robots making way for this one whose nearness may start a hard override (within a
        smaller gap than :meth:`override_candidates`'), but those latched already, likewise."""
        if not self.giving_way:
            return []
        excluded = _latched_keys(latched_key, group)
        return [c for c in self.bodies if c.key in self.giving_way and c.key not in excluded]

    def circle(self, key: str) -> Circle:
        """The perceived circle named ``key``: the single body of that name before a merged cluster,
        then a hard-override group (:meth:`group`)."""
        for circle in itertools.chain(self.bodies, self.circles):
            if circle.key == key:
                return circle
        found = self.group(key)
        if found is None:
            raise KeyError(key)
        return found


def _latched_keys(latched_key: str | None, group: bool) -> set[str]:
    """The bodies a latch holds: all the members of a hard override's ``group``, else the one key."""
    if latched_key is None:
        return set()
    return set(latched_key.split("+")) if group else {latched_key}


def perceive(
    x: float,
    y: float,
    priority: int,
    node: tuple[float, float],
    obstacles: list[Circle],
    others: list[PerceivedRobot],
    params: ControllerParams,
    swapped: frozenset[str] = frozenset(),
    arena: tuple[float, float, float, float] | None = None,
) -> Perception:
    """What the robot at (``x``, ``y``) (m) of ``priority`` perceives, its own node at ``node`` (m),
    on the floor ``arena`` (x_min, x_max, y_min, y_max, m; None: unbounded).

    ``obstacles`` are the static circles, ``others`` the other robots (any order; the order is
    kept, and decides ties downstream). The robots named in ``swapped`` swap roles
    (docs/controller.md §13.6): one of higher priority that makes way for this robot is a guard,
    one of lower priority this robot makes way for is a circle, marked ``right_of_way``.
    """
    reach = params.perception_range
    hypot = math.hypot
    circles = [c for c in obstacles if hypot(c.x - x, c.y - y) - c.radius <= reach]
    guards: list[Circle] = []
    giving_way: list[str] = []
    if params.avoid_robots:
        robot_radius = params.robot_radius
        keys = _ROBOT_KEYS
        new = tuple.__new__  # Circle(...) without its Python-level __new__: the same tuple
        for robot_id, ox, oy, rank, radius in others:
            if hypot(ox - x, oy - y) - robot_radius > reach:
                continue
            key = keys.get(robot_id) or _robot_key(robot_id)
            if robot_id in swapped:  # it makes way for this robot, or this robot for it (§13.6)
                avoided = rank > priority
                if not avoided:
                    giving_way.append(key)
            else:
                avoided = rank < priority
            body = new(Circle, (key, ox, oy, radius or robot_radius, 0.0, 0.0, rank, avoided and rank > priority))
            if avoided:
                circles.append(body)
            else:
                guards.append(body)
    bodies = circles + guards
    return Perception(merge_overlapping(circles, params, node, arena, (x, y)), guards, bodies, frozenset(giving_way))


SWEEP_FROM = 8
"""Circles from which :func:`_clusters` sweeps along x instead of testing every pair."""
_ROBOT_KEYS: dict[str, str] = {}
"""Robot id → its circle's key (made once, not once per robot per period)."""


def _robot_key(robot_id: str) -> str:
    key = _ROBOT_KEYS[robot_id] = f"robot {robot_id}"
    return key


def merge_overlapping(
    circles: list[Circle],
    params: ControllerParams,
    node: tuple[float, float] | None = None,
    arena: tuple[float, float, float, float] | None = None,
    robot: tuple[float, float] | None = None,
) -> list[Circle]:
    """Merge circles whose influence circles overlap into one enclosing circle each (docs/controller.md §8).

    Two obstacles closer than 2 (R_r + Δ) (m) leave no room to orbit between them:
    the robot would flip between two limit cycles and end up in the gap. A merged
    circle's key joins its members' keys with ``+`` (sorted), so a latch can
    follow a cluster whose membership changes. A cluster whose enclosing circle
    would make the robot's own ``node`` (m) unreachable (within R_r + ``unreachable_margin``
    of it) stays unmerged: the node may be reachable between its members, and a robot
    cannot avoid its own target; for a ``robot`` (its position, m) farther than ``make_way``
    from its node it is merged in parts that leave the node reachable (:func:`_parts_clear_of`):
    a closed ring round a slot is gone round, not pushed through (docs/controller.md §13.2.2).
    A cluster also stays unmerged where its orbit would leave ``arena`` (x_min, x_max, y_min,
    y_max, m) and no member's orbit would: round the members, the robot passes between them and
    the edge; round the cluster it could pass neither way (docs/controller.md §13.2.1).
    """
    merged = []
    gap = 2.0 * (params.robot_radius + params.delta)
    for members in _clusters(circles, gap):
        if len(members) == 1:
            merged.append(members[0])
            continue
        cluster = enclose(members)
        if node is not None and _covers(cluster.x, cluster.y, cluster.radius, node, params):
            if robot is not None and math.hypot(robot[0] - node[0], robot[1] - node[1]) > params.make_way:
                merged.extend(_parts_clear_of(node, members, gap, params, arena))
            else:
                merged.extend(members)
        elif arena is not None and _only_cluster_off_floor(cluster, members, arena, params):
            merged.extend(members)
        else:
            merged.append(cluster)
    return merged


def _covers(x: float, y: float, radius: float, node: tuple[float, float], params: ControllerParams) -> bool:
    """Whether a circle at (``x``, ``y``) of ``radius`` (m) makes ``node`` (m) unreachable: within
    R + R_r + ``unreachable_margin`` of its centre (as :func:`~.avoidance.node_unreachable`)."""
    return math.hypot(node[0] - x, node[1] - y) < unreachable_reach(radius, params)


def _parts_clear_of(
    node: tuple[float, float],
    members: list[Circle],
    gap: float,
    params: ControllerParams,
    arena: tuple[float, float, float, float] | None,
) -> list[Circle]:
    """A cluster whose enclosing circle holds the ``node`` (m), split into parts whose enclosing
    circles do not (docs/controller.md §13.2.2): from the member farthest from the node, a part takes
    on the members within ``gap`` (m) of its members, farthest first, while its circle leaves the node
    reachable; the members left start the next part. A part of one member is that member; one whose
    orbit would leave ``arena`` stays its members (:func:`_orbit_off_floor`): stricter than for a
    whole cluster (:func:`_only_cluster_off_floor`), a part near the edge falls back to what the
    robot did before parts, round the single members.

    Cost: the members' contacts in one numpy pass (k² pairs for a cluster of k), then each part
    grows over a heap of its members' neighbours, each tried once a part; it runs only for a robot
    farther than ``make_way`` from a node its cluster holds."""
    nx, ny = node
    count = len(members)
    order = sorted(range(count), key=lambda i: (-math.hypot(members[i].x - nx, members[i].y - ny), members[i].key))
    rank = [0] * count
    for position, i in enumerate(order):
        rank[i] = position
    xs = np.array([c.x for c in members])
    ys = np.array([c.y for c in members])
    rs = np.array([c.radius for c in members])
    touching = np.hypot(xs[:, None] - xs[None, :], ys[:, None] - ys[None, :]) - rs[:, None] - rs[None, :] < gap
    neighbours = [np.flatnonzero(row).tolist() for row in touching]
    taken = [False] * count
    parts: list[Circle] = []
    for seed in order:
        if taken[seed]:
            continue
        taken[seed] = True
        part = [members[seed]]
        cx, cy, r = part[0].x, part[0].y, part[0].radius
        tried = {seed}
        frontier = [(rank[j], j) for j in neighbours[seed] if not taken[j]]
        heapq.heapify(frontier)
        while frontier:  # the farthest from the node first, each tried once for this part
            _, j = heapq.heappop(frontier)
            if taken[j] or j in tried:
                continue
            tried.add(j)
            gx, gy, gr = grow(cx, cy, r, members[j])
            if _covers(gx, gy, gr, node, params):
                continue
            taken[j] = True
            part.append(members[j])
            cx, cy, r = gx, gy, gr
            for k in neighbours[j]:
                if not taken[k] and k not in tried:
                    heapq.heappush(frontier, (rank[k], k))
        if len(part) == 1:
            parts.append(part[0])
            continue
        circle = cluster_circle(part, cx, cy, r)
        if arena is not None and _orbit_off_floor(circle, arena, params):
            parts.extend(part)
        else:
            parts.append(circle)
    return parts


def _only_cluster_off_floor(
    cluster: Circle, members: list[Circle], arena: tuple[float, float, float, float], params: ControllerParams
) -> bool:
    """Whether a robot orbiting ``cluster`` would put its body off ``arena`` while orbiting each of
    its ``members`` would not (:func:`_orbit_off_floor`)."""
    return _orbit_off_floor(cluster, arena, params) and not any(_orbit_off_floor(m, arena, params) for m in members)


def _orbit_off_floor(circle: Circle, arena: tuple[float, float, float, float], params: ControllerParams) -> bool:
    """Whether a robot orbiting ``circle`` at R_I = R + R_r + Δ would put its body off ``arena``
    (x_min, x_max, y_min, y_max, m)."""
    reach = circle.radius + 2.0 * params.robot_radius + params.delta  # R_I beyond R is R_r + Δ, then the body
    x_min, x_max, y_min, y_max = arena
    return circle.x - reach < x_min or circle.x + reach > x_max or circle.y - reach < y_min or circle.y + reach > y_max


def _clusters(circles: list[Circle], gap: float) -> list[list[Circle]]:
    """The circles grouped by surfaces closer than ``gap`` (m), transitively; groups and members in input order.

    More than :data:`SWEEP_FROM` circles are swept along x (only circles whose x differ by less than
    the gap and both radii can be that close are tested); each pair's gap is computed as in input
    order, so the groups are those of every pair tested.
    """
    count = len(circles)
    if count < 2:
        return [[circle] for circle in circles]
    parent = list(range(count))
    hypot = math.hypot
    xs, ys, rs = [c.x for c in circles], [c.y for c in circles], [c.radius for c in circles]
    sweep = count > SWEEP_FROM  # few circles: every pair (sorting them would cost more than it saves)
    order = sorted(range(count), key=xs.__getitem__) if sweep else range(count)
    widest = max(rs)
    for rank, i in enumerate(order):
        xi, yi, ri = xs[i], ys[i], rs[i]
        span = gap + ri + widest + 1e-9  # beyond it in x, no circle can be within the gap
        for j in order[rank + 1 :]:
            xj = xs[j]
            if sweep and xj - xi > span:
                break
            # each pair's gap as in input order (the earlier circle first): the same rounding
            if i < j:
                near = hypot(xi - xj, yi - ys[j]) - ri - rs[j] < gap
            else:
                near = hypot(xj - xi, ys[j] - yi) - rs[j] - ri < gap
            if near:  # join the two groups (by their roots, halving the paths on the way)
                a = i
                while parent[a] != a:
                    parent[a] = a = parent[parent[a]]
                b = j
                while parent[b] != b:
                    parent[b] = b = parent[parent[b]]
                parent[a] = b
    clusters: dict[int, list[Circle]] = {}
    for i, circle in enumerate(circles):
        a = i
        while parent[a] != a:
            a = parent[a]
        group = clusters.get(a)
        if group is None:
            clusters[a] = [circle]
        else:
            group.append(circle)
    return list(clusters.values())


def find_latched(key: str, circles: list[Circle], x: float | None = None, y: float | None = None) -> Circle | None:
    """The circle of ``circles`` that holds any member of the latched ``key`` (clusters merge and
    split): the first, or with the robot's position (``x``, ``y``) (m), the one whose surface is
    nearest to it: a cluster split in parts is followed by the part next to the robot, not by one
    across the cluster, whose orbit (R_c is never set below the robot's distance) would lead the
    robot far round (docs/controller.md §13.2.2)."""
    members = set(key.split("+"))
    found = None
    nearest = math.inf
    for circle in circles:
        held = circle.key  # a single body's key, or a cluster's members joined by "+"
        if (held in members) if "+" not in held else not members.isdisjoint(held.split("+")):
            if x is None or y is None:
                return circle
            gap = math.hypot(circle.x - x, circle.y - y) - circle.radius
            if gap < nearest:
                found, nearest = circle, gap
    return found
