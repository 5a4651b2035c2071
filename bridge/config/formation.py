"""The ``formation`` and ``trajectory`` sections: the virtual structure and its main target."""

from __future__ import annotations

import math
from typing import Any

from ..control.formation import CORNER_RADIUS, CirclePath, Formation, LinePath, Node, Path, PolylinePath, Trajectory
from .checker import DEGREES, Bound, Checker
from .schema import Config, default

FORMATION_KEYS = ("nodes", "assignment")
ASSIGNMENTS = ("greedy", "optimal")
NODE_KEYS = ("distance", "angle", "active_from", "active_until")
COMMON_TRAJECTORY_KEYS = ("type", "speed", "pauses", "stop_time")
TRAJECTORY_KEYS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "line": (("start", "heading"), ()),
    "circle": (("center", "radius", "start_angle", "clockwise"), ("center", "radius")),
    "polyline": (("waypoints", "corner_radius"), ("waypoints",)),
}
"""Trajectory type → (its own keys, those of them required)."""
LINE_START = (0.0, 0.0)
"""m: where a line starts when ``trajectory.start`` is not given (LinePath itself has no default)."""
LINE_HEADING = 0.0
"""rad: a line's heading when ``trajectory.heading`` is not given."""
ANGLE = Bound(-math.tau, math.tau, "rad", *DEGREES)
"""A node's angle, a line's heading, a circle's start angle: one turn either way (90 is a slip for π/2)."""


def parse_formation(c: Checker, formation: Any, trajectory: Any) -> tuple[Formation, str]:
    """The formation (nodes D_j m, Φ_j rad, activity windows s) on its trajectory, and the assignment rule."""
    f = c.mapping(formation, "formation", FORMATION_KEYS, ("nodes",))
    assignment = default(Config, "assignment")
    if "assignment" in f:
        assignment = c.choice(f["assignment"], "formation.assignment", ASSIGNMENTS)
    node_list = f.get("nodes", [])
    if not isinstance(node_list, list) or not node_list:
        c.fail("formation.nodes", "a non-empty list of {distance, angle} nodes", node_list)
        node_list = []
    nodes = tuple(_node(c, item, i) for i, item in enumerate(node_list))
    return Formation(parse_trajectory(c, trajectory), nodes), assignment


def _node(c: Checker, item: Any, index: int) -> Node:
    path = f"formation.nodes[{index}]"
    n = c.mapping(item, path, NODE_KEYS, ("distance", "angle"))
    before = c.count
    values: dict[str, float] = {}
    if "active_from" in n:
        values["active_from"] = c.number(n["active_from"], f"{path}.active_from", minimum=0.0)
    if "active_until" in n:
        values["active_until"] = c.number(n["active_until"], f"{path}.active_until", positive=True)
    angle = c.bounded(n["angle"], f"{path}.angle", ANGLE) if "angle" in n else math.nan
    node = Node(index, c.number_in(n, "distance", path, minimum=0.0), angle, **values)
    if c.count == before and not node.active_until > node.active_from:
        c.problem(path, f"expected active_until > active_from, got {node.active_until} <= {node.active_from}")
    return node


def parse_trajectory(c: Checker, data: Any, where: str = "trajectory") -> Trajectory:
    """The main target (or a moving obstacle, at key path ``where``): its path (m, rad), speed v_T (m/s),
    pauses and stop time (s)."""
    every_key = {key for keys, _ in TRAJECTORY_KEYS.values() for key in keys}
    given = data.get("type") if isinstance(data, dict) else None
    kind = given if isinstance(given, str) and given in TRAJECTORY_KEYS else ""
    own, required = TRAJECTORY_KEYS[kind] if kind else ((), ())
    t = c.mapping(data, where, (*COMMON_TRAJECTORY_KEYS, *every_key), ("type", "speed", *required))
    if "type" in t and not kind:
        c.fail(f"{where}.type", f"one of {list(TRAJECTORY_KEYS)}", given)
    for key in sorted(every_key - set(own)) if kind else ():
        if key in t:
            c.problem(f"{where}.{key}", f"not used by a {kind} trajectory (it uses {', '.join(own)})")
    speed = c.number_in(t, "speed", where, minimum=0.0)
    values: dict[str, Any] = {}
    if t.get("pauses") is not None:
        values["pauses"] = _pauses(c, t["pauses"], where)
    if "stop_time" in t:
        values["stop_time"] = c.number(t["stop_time"], f"{where}.stop_time", minimum=0.0)
    return Trajectory(_path(c, kind or "line", t, where), speed, **values)


def _pauses(c: Checker, data: Any, where: str) -> tuple[tuple[float, float], ...]:
    """Windows [start, end] (s) in which the main target stands still."""
    pauses = []
    for i, window in enumerate(c.items(data, f"{where}.pauses", "a list of [start, end] windows (s)")):
        start, end = c.point(window, f"{where}.pauses[{i}]")
        if not end > start:
            c.problem(f"{where}.pauses[{i}]", "expected [start, end] with end > start")
        pauses.append((start, end))
    return tuple(pauses)


def _path(c: Checker, kind: str, t: dict[Any, Any], where: str) -> Path:
    if kind == "circle":
        return _circle(c, t, where)
    if kind == "polyline":
        return _polyline(c, t, where)
    x, y = c.point(t["start"], f"{where}.start") if "start" in t else LINE_START
    heading = c.bounded(t["heading"], f"{where}.heading", ANGLE) if "heading" in t else LINE_HEADING
    return LinePath(x, y, heading)


def _circle(c: Checker, t: dict[Any, Any], where: str) -> CirclePath:
    cx, cy = c.point(t["center"], f"{where}.center") if "center" in t else (math.nan, math.nan)
    radius = c.number_in(t, "radius", where, positive=True)
    values: dict[str, Any] = {}
    if "start_angle" in t:
        values["start_angle"] = c.bounded(t["start_angle"], f"{where}.start_angle", ANGLE)
    if "clockwise" in t:
        values["clockwise"] = c.boolean(t["clockwise"], f"{where}.clockwise")
    return CirclePath(cx, cy, radius if radius > 0 else 1.0, **values)


def _polyline(c: Checker, t: dict[Any, Any], where: str) -> Path:
    """The waypoints' polyline; a line placeholder when they are wrong (and reported)."""
    placeholder = LinePath(*LINE_START, LINE_HEADING)
    points = t.get("waypoints")
    if not isinstance(points, list) or len(points) < 2:
        if "waypoints" in t:
            c.fail(f"{where}.waypoints", "a list of at least two [x, y] points", points)
        return placeholder
    before = c.count
    parsed = [c.point(p, f"{where}.waypoints[{i}]") for i, p in enumerate(points)]
    if c.count > before:
        return placeholder
    radius = CORNER_RADIUS
    if "corner_radius" in t:
        radius = c.number(t["corner_radius"], "trajectory.corner_radius", minimum=0.0)
    try:
        return PolylinePath(parsed, radius)  # type: ignore[arg-type]
    except ValueError as error:
        c.problem(f"{where}.waypoints", str(error))
        return placeholder
