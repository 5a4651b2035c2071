"""Where a robot left without a node waits: out of the structure's way, behind it. Pure.

When the structure has fewer active nodes than robots (diamond → triangle), the robots the
assignment leaves without a node do not stop dead where they are, possibly in the structure's
path (issue 10): each goes to its own parking point and waits there, following the structure if it
moves (docs/controller.md §13.5). The points sit on a line across the structure's heading, at
``parking_distance`` behind the circle that holds its nodes (around their centroid); the k-th
robot without a node (by priority, then id) takes slot 0, +1, -1, +2, … of that line,
:func:`slot_spacing` apart: the bodies parked there leave a passage between them, so a robot whose
slot lies beyond the line goes between them, not round the whole line. Given the arena and the
obstacles, only places a robot can stand count, filled row by row (:func:`parking_point`). A
parking point is driven to like a node, with the same limit cycles around obstacles and other
robots.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from .avoidance import Circle
from .formation import TargetState
from .params import ControllerParams

ROWS = 8
"""Rows of slots behind the structure a parking robot may be given, the first row first."""


def parking_point(
    nodes: dict[int, TargetState],
    rank: int,
    params: ControllerParams,
    arena: tuple[float, float, float, float] | None = None,
    obstacles: Sequence[Circle] = (),
) -> TargetState | None:
    """The parking point (a target moving with the structure) of the robot without a node of
    ``rank`` (0 = first) among those without one, or None when there is no node to park behind,
    or no place for this rank.

    Without ``arena`` and ``obstacles``, the slots of one line (:func:`slot_spacing` apart) in the
    order 0, +1, -1, +2, …. With them, only the places a robot can stand count: its body and Δ
    inside every edge of ``arena`` (x_min, x_max, y_min, y_max, m) and outside every obstacle's
    influence circle R_O + R_r + Δ; the ranks fill the first row's places from the one nearest
    the line's middle outwards, then a second row a slot farther back, and so on (:data:`ROWS`).
    A rank beyond the places there are gets None: that robot stands where it is (as with
    ``parking: false``) rather than share a point with another.
    """
    if not nodes:
        return None
    states = list(nodes.values())
    cx = sum(s.x for s in states) / len(states)
    cy = sum(s.y for s in states) / len(states)
    vx = sum(s.v * math.cos(s.theta) for s in states) / len(states)
    vy = sum(s.v * math.sin(s.theta) for s in states) / len(states)
    speed = math.hypot(vx, vy)
    if speed > 1e-9:
        heading = math.atan2(vy, vx)
    else:  # standing still: every node has the target's heading
        heading = math.atan2(sum(math.sin(s.theta) for s in states), sum(math.cos(s.theta) for s in states))
    extent = max(math.hypot(s.x - cx, s.y - cy) for s in states)
    back = extent + params.robot_radius + params.parking_distance
    spacing = slot_spacing(params)
    ux, uy = math.cos(heading), math.sin(heading)
    bx, by = cx - back * ux, cy - back * uy  # row 0, slot 0
    ax, ay = -uy * spacing, ux * spacing  # one slot on, across the heading
    if arena is None and not obstacles:
        slot = (rank + 1) // 2 * (1 if rank % 2 else -1) if rank else 0
        return TargetState(bx + slot * ax, by + slot * ay, heading, speed, 0.0)
    inset = None if arena is None else _inset(arena, params.robot_radius + params.delta)
    if arena is not None and inset is None:
        return None  # a floor narrower than a robot: nowhere to park
    found = 0
    for row in range(ROWS):
        rx, ry = bx - row * spacing * ux, by - row * spacing * uy
        span = (-rank - 1, rank + 1) if inset is None else floor_slots(rx, ry, ax, ay, inset)
        if span is None:
            continue
        for slot in _middle_out(*span):
            x, y = rx + slot * ax, ry + slot * ay
            if any(math.hypot(x - c.x, y - c.y) <= params.influence_radius(c.radius) for c in obstacles):
                continue
            if found == rank:
                return TargetState(x, y, heading, speed, 0.0)
            found += 1
    return None


def floor_slots(
    bx: float, by: float, ax: float, ay: float, floor: tuple[float, float, float, float]
) -> tuple[int, int] | None:
    """The slots j (lowest, highest) whose points (bx + j ax, by + j ay) (m) lie in ``floor`` (x_min,
    x_max, y_min, y_max, m): a run of consecutive slots, the line being straight and the floor
    convex; None when none does."""
    lo, hi = -math.inf, math.inf
    for base, step, low, high in ((bx, ax, floor[0], floor[1]), (by, ay, floor[2], floor[3])):
        if abs(step) < 1e-12:
            if not low <= base <= high:
                return None
            continue
        a, b = (low - base) / step, (high - base) / step
        lo, hi = max(lo, min(a, b)), min(hi, max(a, b))
    first, last = math.ceil(lo - 1e-9), math.floor(hi + 1e-9)
    return (first, last) if first <= last else None


def _middle_out(lo: int, hi: int) -> list[int]:
    """The slots lo..hi from the line's middle outwards: the slot nearest to 0, then +1, -1, +2, …
    from it, skipping those beyond lo..hi."""
    middle = min(max(0, lo), hi)
    return sorted(range(lo, hi + 1), key=lambda j: (abs(j - middle), j < middle))


def _inset(arena: tuple[float, float, float, float], margin: float) -> tuple[float, float, float, float] | None:
    """``arena`` shrunk by ``margin`` (m) on every side (None: nothing left)."""
    x_min, x_max, y_min, y_max = arena[0] + margin, arena[1] - margin, arena[2] + margin, arena[3] - margin
    return (x_min, x_max, y_min, y_max) if x_min <= x_max and y_min <= y_max else None


def slot_spacing(params: ControllerParams) -> float:
    """m, between neighbouring parking points: a body's diameter 2 R_r, the passage 2 (R_r + Δ) below
    which perception merges two bodies into one cluster (:func:`.perception.merge_overlapping`), and
    Δ more, so that two robots parked within Δ/2 of their slots stay two bodies, not a cluster that
    merges and splits as they settle. One diameter plus 2 Δ (the spacing before) made the parked
    robots one wall: a robot left without a node between the structure and that wall (generated
    node_windows seed 26) orbited the cluster of the wall and the robots on their nodes to reach
    its slot at the wall's far end, pushed a robot 2.3 cm off its node and was still going round
    when the run ended."""
    return 4.0 * params.robot_radius + 3.0 * params.delta


def unassigned_rank(assignment: dict[str, int | None], priorities: dict[str, int], robot_id: str) -> int:
    """The rank (0 = first) of ``robot_id`` among the robots ``assignment`` leaves without a node,
    by priority then id (``priorities``: robot id → priority)."""
    left = sorted((priorities[rid], rid) for rid, node in assignment.items() if node is None)
    return [rid for _, rid in left].index(robot_id)
