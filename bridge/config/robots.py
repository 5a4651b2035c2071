"""The ``robots`` and ``obstacles`` sections."""

from __future__ import annotations

from typing import Any

from ..control.avoidance import Circle
from ..control.formation import Trajectory
from .checker import Checker
from .formation import parse_trajectory
from .schema import RobotConfig

ROBOT_KEYS = ("id", "port", "priority", "marker", "start_time", "initial_pose")
OBSTACLE_KEYS = ("x", "y", "radius", "marker", "path")
ID_FORBIDDEN = "/?#="
"""Characters a robot id may not hold: it is written into ``kh3sim://<id>?…`` URLs and ``--port ID=DEVICE``."""


def parse_robot_id(c: Checker, value: Any, path: str) -> str:
    """A robot id: a string, or an integer written as such (``1`` is ``"1"``), with no space or control character."""
    if isinstance(value, bool) or not isinstance(value, (str, int)):
        c.fail(path, "a robot id (a string or an integer)", value)
        return f"?{path}"
    text = str(value)
    if not text:
        c.fail(path, "a non-empty robot id", value)
    elif any(ch.isspace() or not ch.isprintable() for ch in text):
        c.fail(path, "a robot id without spaces or control characters", value)
    elif any(ch in ID_FORBIDDEN for ch in text):
        c.fail(path, f"a robot id without any of {' '.join(ID_FORBIDDEN)}", value)
    return text


def parse_robots(c: Checker, data: Any) -> tuple[RobotConfig, ...]:
    """The ``robots`` list: unique ids and priorities (a robot's priority defaults to its position)."""
    if not isinstance(data, list) or not data:
        c.fail("robots", "a non-empty list of robots", data)
        return ()
    robots: list[RobotConfig] = []
    seen_ids: set[str] = set()
    seen_priorities: set[int] = set()
    for i, item in enumerate(data):
        robot = _robot(c, item, f"robots[{i}]", i)
        if robot.robot_id in seen_ids:
            c.problem(f"robots[{i}].id", f"duplicate robot id {robot.robot_id!r}")
        if robot.priority in seen_priorities:
            c.problem(f"robots[{i}].priority", f"duplicate priority {robot.priority}")
        seen_ids.add(robot.robot_id)
        seen_priorities.add(robot.priority)
        robots.append(robot)
    return tuple(robots)


def _robot(c: Checker, item: Any, path: str, index: int) -> RobotConfig:
    r = c.mapping(item, path, ROBOT_KEYS, ("id",))
    robot_id = parse_robot_id(c, r["id"], f"{path}.id") if "id" in r else f"?{index}"
    priority = c.integer(r.get("priority", index + 1), f"{path}.priority", 1)
    values: dict[str, Any] = {}
    if "port" in r:
        if not isinstance(r["port"], str) or not r["port"]:
            c.fail(f"{path}.port", "a device path or URL string", r["port"])
        values["port"] = r["port"]
    if "marker" in r:
        values["marker"] = c.integer(r["marker"], f"{path}.marker", 0)
    if "start_time" in r:
        values["start_time"] = c.number(r["start_time"], f"{path}.start_time", minimum=0.0)
    if "initial_pose" in r:
        values["initial_pose"] = c.point(r["initial_pose"], f"{path}.initial_pose", 3)
    return RobotConfig(robot_id, priority, **values)


def parse_obstacles(c: Checker, data: Any) -> tuple[tuple[Circle, ...], dict[int, int], dict[str, Trajectory]]:
    """The ``obstacles`` list (circles, m, keyed ``obstacle <index>``), obstacle index → marker id, and
    obstacle key → the trajectory it moves along (``path``: the main target's trajectory schema; the
    emulated world moves it, a camera tracks it, ``x, y`` is where it starts)."""
    obstacles: list[Circle] = []
    markers: dict[int, int] = {}
    paths: dict[str, Trajectory] = {}
    for i, item in enumerate(c.items(data, "obstacles", "a list of {x, y, radius} mappings")):
        path = f"obstacles[{i}]"
        o = c.mapping(item, path, OBSTACLE_KEYS, ("x", "y", "radius"))
        if "marker" in o:
            markers[i] = c.integer(o["marker"], f"{path}.marker", 0)
        if "path" in o:
            paths[f"obstacle {i}"] = parse_trajectory(c, o["path"], f"{path}.path")
        obstacles.append(
            Circle(
                f"obstacle {i}",
                c.number_in(o, "x", path),
                c.number_in(o, "y", path),
                c.number_in(o, "radius", path, positive=True),
            )
        )
    return tuple(obstacles), markers, paths
