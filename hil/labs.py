"""The small lab the real-time suites and benchmarks run: three robots on a 1.6 m x 1.2 m table.

A triangle of 0.25 m around a main target that crosses the table at 3 cm/s and stops at 20 s (so the
structure stays on the table however long a run lasts). ``table()`` gives a fresh copy to change.
"""

from __future__ import annotations

import copy
import math
from typing import Any

TABLE: dict[str, Any] = {
    "arena": {"x_min": 0.0, "x_max": 1.6, "y_min": 0.0, "y_max": 1.2},
    "robots": [
        {"id": "1", "initial_pose": [0.3, 0.3, 0.0]},
        {"id": "2", "initial_pose": [0.3, 0.9, 0.0]},
        {"id": "3", "initial_pose": [0.15, 0.6, 0.0]},
    ],
    "formation": {
        "nodes": [
            {"distance": 0.25, "angle": 0.0},
            {"distance": 0.25, "angle": 2.094},
            {"distance": 0.25, "angle": -2.094},
        ]
    },
    "trajectory": {"type": "line", "start": [0.5, 0.6], "heading": 0.0, "speed": 0.03, "stop_time": 20.0},
    "controller": {"v_max": 0.12},
}


def table(**changes: Any) -> dict[str, Any]:
    """A copy of :data:`TABLE` with top-level ``changes`` applied."""
    return {**copy.deepcopy(TABLE), **changes}


def odometry_table(**changes: Any) -> dict[str, Any]:
    """The table on wheel odometry (no camera)."""
    return table(pose_source="odometry", **changes)


def camera_table(**changes: Any) -> dict[str, Any]:
    """The table under a 640x480 ceiling camera (small frames: CI has two cores), one obstacle, markers 1-3."""
    data = table(
        pose_source="camera",
        camera={"rate": 15, "marker_size": 0.08, "synthetic": {"width": 640, "height": 480}},
        obstacles=[{"x": 1.2, "y": 0.85, "radius": 0.05}],
        **changes,
    )
    for robot in data["robots"]:
        robot["marker"] = int(robot["id"])
    return data


TRIANGLE: dict[str, Any] = {
    "control_period": 0.05,
    "duration": 12.0,
    "arena": {"x_min": 0.0, "x_max": 3.2, "y_min": 0.0, "y_max": 2.0},
    "robots": [{"id": "1", "priority": 1}, {"id": "2", "priority": 2}, {"id": "3", "priority": 3}],
    "formation": {
        "assignment": "greedy",
        "nodes": [
            {"distance": 0.3, "angle": 0.0},
            {"distance": 0.3, "angle": 1.5707963},
            {"distance": 0.3, "angle": -1.5707963},
        ],
    },
    "trajectory": {"type": "circle", "center": [1.6, 1.0], "radius": 0.6, "start_angle": -1.5707963, "speed": 0.042},
    "controller": {"v_max": 0.15, "sigma": 0.10, "k1": 3.0, "mu": 3.0, "robot_radius": 0.065, "delta": 0.04},
    "pose_source": "sim",
    "simulation": {
        "seed": 6,
        "pose_noise": {"position": 0.002, "heading": 0.0087},
        "random_initial_poses": {"region": [0.9, 2.3, 0.15, 0.9], "min_separation": 0.35},
    },
}
"""Fig. 6's triangle (three robots at random, a 0.6 m circle at 4.2 cm/s) at a 50 ms period: the scene of
the distributed suites and their benchmark (agents as processes need the longer period on 2 cores)."""


def triangle(**changes: Any) -> dict[str, Any]:
    """A copy of :data:`TRIANGLE` with top-level ``changes`` applied."""
    return {**copy.deepcopy(TRIANGLE), **changes}


UP, DOWN = math.pi / 2, -math.pi / 2
CROSSING: dict[str, Any] = {
    "control_period": 0.02,
    "duration": 45.0,
    "arena": {"x_min": 0.0, "x_max": 3.2, "y_min": 0.0, "y_max": 2.0},
    "robots": [{"id": str(i), "priority": i, "marker": i} for i in (1, 2, 3)],
    "obstacles": [{"x": 1.6, "y": 0.2, "radius": 0.06, "marker": 20}],
    "formation": {"nodes": [{"distance": 0.3, "angle": a} for a in (0.0, 2.094, -2.094)]},
    "trajectory": {"type": "line", "start": [0.6, 1.0], "heading": 0.0, "speed": 0.042, "stop_time": 35.0},
    "pose_source": "sim",
    "camera": {"marker_size": 0.10, "rate": 15, "synthetic": {"width": 960, "height": 720}},  # smaller frames: faster
    "simulation": {
        "seed": 3,
        "pose_noise": {"position": 0.002, "heading": 0.0087},
        "initial_poses": {"1": [0.5, 1.3, 0.0], "2": [0.5, 0.7, 0.0], "3": [0.2, 1.0, 0.0]},
    },
}
"""A triangle crossing the arena along +x at 4.2 cm/s while an obstacle crosses its path along y."""


def crossing(speed: float, heading: float = UP, **changes: Any) -> dict[str, Any]:
    """The obstacle crossing the formation's path at ``speed`` m/s, from the bottom (UP) or the top."""
    data = copy.deepcopy(CROSSING)
    y = 0.2 if heading == UP else 1.8
    obstacle = data["obstacles"][0]
    obstacle["y"] = y
    path = {"type": "line", "start": [1.6, y], "heading": heading, "speed": speed, "stop_time": 1.6 / speed}
    obstacle["path"] = path
    data.update(changes)
    return data
