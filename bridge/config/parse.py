"""From parsed YAML to a :class:`Config`: every section, then the checks across them."""

from __future__ import annotations

import math
from typing import Any

from ..safety import Arena
from .camera import parse_camera
from .checker import METRES, MILLISECONDS, Bound, Checker
from .checks import check_setup
from .distributed import parse_distributed
from .errors import ConfigError
from .formation import parse_formation
from .robots import parse_obstacles, parse_robots
from .schema import CameraConfig, Config
from .simulation import parse_simulation
from .tuning import parse_controller, parse_geometry, parse_recording, parse_safety, parse_watch

TOP_KEYS = (
    "control_period",
    "duration",
    "arena",
    "robots",
    "obstacles",
    "formation",
    "trajectory",
    "controller",
    "robot_geometry",
    "pose_source",
    "simulation",
    "camera",
    "safety",
    "watch",
    "recording",
    "distributed",
)
REQUIRED_KEYS = ("robots", "formation", "trajectory", "arena")
ARENA_KEYS = ("x_min", "x_max", "y_min", "y_max")
POSE_SOURCES = ("sim", "odometry", "camera")


CONTROL_PERIOD = Bound(0.001, 1.0, "s", *MILLISECONDS)
"""The paper's T_e is 0.02 s; a period over a second is a unit slip (20 typed for 20 ms)."""
DURATION = Bound(None, 14400.0, "s", "seconds, not milliseconds; a longer session is several runs", (1e-3,))
"""s: a run of up to 4 hours (more than a Khepera III's battery gives); 40000 is 40 s typed in ms."""
ARENA_SIDE = Bound(None, 50.0, "m", *METRES)
"""m: the arena's width and depth, up to a 50 m hall; a 3200 wide one is millimetres typed for metres."""


def parse_config(data: Any, source: str, *, require_simulation: bool = False, identify: bool = False) -> Config:
    """Validate parsed YAML; raise :class:`ConfigError` listing every problem.

    ``identify``: for ``--identify``, robots may have no ``marker`` yet.

    Each section is checked first, every problem collected; once all are valid, the checks
    across sections (:mod:`bridge.config.checks`) run on the result.
    """
    c = Checker()
    top = c.mapping(data, "", TOP_KEYS, REQUIRED_KEYS)
    values: dict[str, Any] = {"source": source}
    if "control_period" in top:
        values["control_period"] = c.bounded(top["control_period"], "control_period", CONTROL_PERIOD)
    if "duration" in top:
        values["duration"] = c.bounded(top["duration"], "duration", DURATION)
    values["arena"] = _arena(c, top.get("arena", {}))
    values["robots"] = parse_robots(c, top.get("robots", []))
    values["obstacles"], obstacle_markers, values["obstacle_paths"] = parse_obstacles(c, top.get("obstacles"))
    values["formation"], values["assignment"] = parse_formation(c, top.get("formation", {}), top.get("trajectory", {}))
    values["controller"] = parse_controller(c, top.get("controller"))
    values["geometry"] = parse_geometry(c, top.get("robot_geometry"))
    values["safety"] = parse_safety(c, top.get("safety"))
    values["watch"] = parse_watch(c, top.get("watch"))
    values["recording"] = parse_recording(c, top.get("recording"))
    values["distributed"] = parse_distributed(c, top.get("distributed"), [r.robot_id for r in values["robots"]])
    if "pose_source" in top:
        values["pose_source"] = c.choice(top["pose_source"], "pose_source", POSE_SOURCES)
    if "camera" in top:
        values["camera"] = parse_camera(c, top["camera"], obstacle_markers)
    elif obstacle_markers:
        values["camera"] = CameraConfig(obstacle_markers=obstacle_markers)
    robot_ids = [r.robot_id for r in values["robots"]]
    placed = {r.robot_id: r.initial_pose for r in values["robots"] if r.initial_pose is not None}
    if "simulation" in top:
        values["simulation"] = parse_simulation(c, top["simulation"], robot_ids, len(values["obstacles"]), placed)
    elif require_simulation and robot_ids and len(placed) == len(robot_ids):
        # a lab file whose robots all have an initial_pose runs on the mock as it is (re-tracking its
        # run's recording, say): the emulated world puts them there
        values["simulation"] = parse_simulation(c, {}, robot_ids, len(values["obstacles"]), placed)
    elif require_simulation:
        c.problem(
            "simulation",
            "missing (a scenario is a configuration plus its simulation section; or give every robot an initial_pose)",
        )
    if c.problems:
        raise ConfigError(source, c.problems)
    config = Config(**values)
    check_setup(c, config, identify=identify)
    if c.problems:
        raise ConfigError(source, c.problems)
    return config


def _arena(c: Checker, data: Any) -> Arena:
    """The floor area (m): x_max > x_min, y_max > y_min."""
    a = c.mapping(data, "arena", ARENA_KEYS, ARENA_KEYS)
    arena = Arena(*(c.number_in(a, key, "arena") for key in ARENA_KEYS))
    given = all(math.isfinite(value) for value in (arena.x_min, arena.x_max, arena.y_min, arena.y_max))
    if given and not (arena.x_max > arena.x_min and arena.y_max > arena.y_min):
        c.problem("arena", "expected x_max > x_min and y_max > y_min")
    elif given:
        for side, size in (("x_max - x_min", arena.x_max - arena.x_min), ("y_max - y_min", arena.y_max - arena.y_min)):
            c.bounded(size, f"arena ({side})", ARENA_SIDE)
    return arena
