"""Where a robot left without a node waits: out of the structure's way, behind it. Pure.

When the structure has fewer active nodes than robots (diamond → triangle), the robots the
assignment leaves without a node do not stop dead where they are, possibly in the structure's
path (issue 10): each goes to its own parking point and waits there, following the structure if it
moves (docs/controller.md §13.5). The points sit on a line across the structure's heading, at
``parking_distance`` behind the circle that holds its nodes (around their centroid); the k-th
robot without a node (by priority, then id) takes slot 0, +1, -1, +2, … of that line, one robot
diameter plus 2 Δ apart. A parking point is driven to like a node, with the same limit cycles
around obstacles and other robots.
"""

from __future__ import annotations

import math

from .formation import TargetState
from .params import ControllerParams


def parking_point(nodes: dict[int, TargetState], rank: int, params: ControllerParams) -> TargetState | None:
    """The parking point (a target moving with the structure) of the robot without a node of
    ``rank`` (0 = first) among those without one, or None when there is no node to park behind."""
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
    slot = (rank + 1) // 2 * (1 if rank % 2 else -1) if rank else 0
    side = slot * 2 * (params.robot_radius + params.delta)
    x = cx - back * math.cos(heading) - side * math.sin(heading)
    y = cy - back * math.sin(heading) + side * math.cos(heading)
    return TargetState(x, y, heading, speed, 0.0)


def unassigned_rank(assignment: dict[str, int | None], priorities: dict[str, int], robot_id: str) -> int:
    """The rank (0 = first) of ``robot_id`` among the robots ``assignment`` leaves without a node,
    by priority then id (``priorities``: robot id → priority)."""
    left = sorted((priorities[rid], rid) for rid, node in assignment.items() if node is None)
    return [rid for _, rid in left].index(robot_id)
