"""The failure classes of issue 10, each as a scene in the project's own scenario schema.

Each scene runs end to end in mock mode (:func:`bridge.mock.run_mock`: the real driver, the emulated
firmware, a virtual clock) and is judged on ground truth (``x_true``, ``y_true``), not on what the
controller believed. Each failed before the controller fix it is named after (docs/controller.md §13).
"""

from __future__ import annotations

import math
from typing import Any

import pytest

from bridge.cli import _describe_robot
from bridge.config import parse_config
from bridge.mock import run_mock
from bridge.runlog import RunLog

BODY = 0.065
"""m, the robots' body radius (the default ``controller.robot_radius``)."""
TOLERANCE = 0.02
"""m, how close to its node a robot must end."""
NOISE = {"position": 0.002, "heading": 0.0087}


class _Rows:
    """A run log listener that keeps every row."""

    def __init__(self) -> None:
        self.rows: list[dict[str, Any]] = []

    def step(self, rows: list[dict[str, Any]]) -> None:
        self.rows.extend(dict(row) for row in rows)

    def close(self) -> None:
        pass


def run(scene: dict[str, Any], name: str) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Run ``scene`` in mock mode; its rows and its summary."""
    config = parse_config(scene, name, require_simulation=True)
    rows = _Rows()
    log = RunLog(None)
    log.listeners.append(rows)
    summary = run_mock(config, log)
    return rows.rows, summary


def scene(
    robots: int,
    starts: list[tuple[float, float, float]],
    nodes: list[dict[str, float]],
    trajectory: dict[str, Any],
    duration: float,
    obstacles: list[tuple[float, float, float]] = (),  # type: ignore[assignment]
    arena: tuple[float, float, float, float] = (0.0, 4.0, 0.0, 3.0),
    seed: int = 1,
) -> dict[str, Any]:
    """A scenario mapping: ``robots`` robots of priority 1..n at ``starts`` (x, y m, θ rad)."""
    return {
        "duration": duration,
        "arena": dict(zip(("x_min", "x_max", "y_min", "y_max"), arena, strict=True)),
        "robots": [{"id": str(i + 1), "priority": i + 1} for i in range(robots)],
        "obstacles": [{"x": x, "y": y, "radius": r} for x, y, r in obstacles],
        "formation": {"nodes": nodes},
        "trajectory": trajectory,
        "simulation": {
            "seed": seed,
            "pose_noise": NOISE,
            "initial_poses": {str(i + 1): list(p) for i, p in enumerate(starts)},
        },
    }


def truth_gaps(rows: list[dict[str, Any]], obstacles: list[tuple[float, float, float]]) -> tuple[float, float]:
    """The smallest true body-to-body gap (m) to an obstacle and to another robot over the run."""
    by_t: dict[float, dict[str, dict[str, Any]]] = {}
    for row in rows:
        if "x_true" in row:
            by_t.setdefault(row["t"], {})[row["robot"]] = row  # the last stop rows repeat the last step's t
    to_obstacle = to_robot = math.inf
    for robots in by_t.values():
        step = list(robots.values())
        for i, a in enumerate(step):
            for x, y, r in obstacles:
                to_obstacle = min(to_obstacle, math.hypot(a["x_true"] - x, a["y_true"] - y) - r - BODY)
            for b in step[i + 1 :]:
                gap = math.hypot(a["x_true"] - b["x_true"], a["y_true"] - b["y_true"]) - 2 * BODY
                to_robot = min(to_robot, gap)
    return to_obstacle, to_robot


def final_true_errors(rows: list[dict[str, Any]]) -> dict[str, float]:
    """Robot id → true distance (m) to its node in its last controlled row, for the robots that had
    a node then (a robot parked at the end is not judged by the node it had before)."""
    last: dict[str, dict[str, Any]] = {}
    for row in rows:
        if row["mode"] != "stopped" and "x_true" in row:
            last[row["robot"]] = row
    return {
        rid: math.hypot(r["x_true"] - r["node_x"], r["y_true"] - r["node_y"])
        for rid, r in last.items()
        if r.get("node") is not None
    }


def events(summary: dict[str, Any], word: str) -> list[dict[str, Any]]:
    return [e for e in summary["events"] if e["event"].startswith(word)]


# --------------------------------------------------------------------------- 1. nodes over obstacles

COLUMN_OBSTACLES = [(1.6, 0.8, 0.03), (2.05, 0.8, 0.03), (2.5, 0.8, 0.03)]


def column_over_obstacles() -> dict[str, Any]:
    """Five robots in a column (0.25 m apart) whose path runs over three small obstacles; the
    lowest-priority robot starts nearest the leader node."""
    starts = [(0.3, 0.5, 0.0), (0.55, 1.1, 0.0), (0.8, 0.5, 0.0), (1.05, 1.1, 0.0), (1.45, 0.8, 0.0)]
    nodes = [{"distance": 0.25 * k, "angle": math.pi} for k in range(5)]
    trajectory = {"type": "polyline", "waypoints": [[1.3, 0.8], [3.8, 0.8]], "speed": 0.04}
    return scene(5, starts, nodes, trajectory, 80.0, COLUMN_OBSTACLES)


# --------------------------------------------------------------------------- 2. symmetric crowded start


def symmetric_square(gap: float = 0.011) -> dict[str, Any]:
    """Four robots on the corners of a square, ``gap`` (m) body to body, each facing the opposite one."""
    half = (2 * BODY + gap) / 2
    cx, cy = 2.0, 1.5
    starts = []
    for k in range(4):
        a = math.pi / 4 + k * math.pi / 2
        x, y = cx + half * math.sqrt(2) * math.cos(a), cy + half * math.sqrt(2) * math.sin(a)
        starts.append((x, y, math.atan2(-math.sin(a), -math.cos(a))))
    nodes = [{"distance": 0.35, "angle": k * math.pi / 2} for k in range(4)]
    trajectory = {"type": "line", "start": [1.0, 1.5], "heading": 0.0, "speed": 0.03, "stop_time": 35.0}
    return scene(4, starts, nodes, trajectory, 50.0)


# --------------------------------------------------------------------------- 3. narrow passage

GAP_OBSTACLES = [(1.8, 1.5 + 0.13 + 0.05, 0.05), (1.8, 1.5 - 0.13 - 0.05, 0.05)]


def narrow_passage() -> dict[str, Any]:
    """A triangle whose target runs through the 0.26 m gap between two obstacles and stops beyond."""
    starts = [(0.6, 1.5, 0.0), (0.35, 1.75, 0.0), (0.35, 1.25, 0.0)]
    nodes = [{"distance": 0.25, "angle": a} for a in (0.0, 2.0944, -2.0944)]
    trajectory = {"type": "line", "start": [0.8, 1.5], "heading": 0.0, "speed": 0.04, "stop_time": 40.0}
    return scene(3, starts, nodes, trajectory, 60.0, GAP_OBSTACLES)


GENERATED_GAP = [(1.285, 0.7286, 0.0924), (1.3776, 1.0896, 0.0675)]


def generated_narrow_passage() -> dict[str, Any]:
    """The scenes helper's narrow_passage seed 4 (hil/scenes.py on its branch), copied: a chevron of
    seven robots whose target runs through a 0.24 m gap (1.8 robot diameters) between two obstacles."""
    nodes = [{"distance": 0.0, "angle": 0.0}]
    for distance in (0.24, 0.4801, 0.7201):
        nodes += [{"distance": distance, "angle": 2.4228}, {"distance": distance, "angle": -2.4228}]
    starts = [
        (0.5108, 1.7555, -1.5769),
        (2.7975, 1.768, 0.1535),
        (1.9855, 1.4485, -0.4416),
        (0.4128, 0.2604, 1.1218),
        (0.4349, 1.4124, -1.7454),
        (2.6462, 0.8507, -1.5352),
        (1.4417, 0.8878, 1.1645),
    ]
    trajectory = {"type": "line", "start": [1.6628, 0.8398], "heading": 2.8906, "speed": 0.0394, "stop_time": 26.0812}
    return scene(7, starts, nodes, trajectory, 41.08, GENERATED_GAP, arena=(0.0, 3.3, 0.0, 2.7), seed=4)


GRID_OBSTACLES = [
    (2.2246, 1.8543, 0.0744),
    (2.1643, 2.6809, 0.0339),
    (3.2021, 0.7625, 0.0668),
    (0.2544, 1.5486, 0.0785),
]


def grid_at_the_edge() -> dict[str, Any]:
    """Generated many_robots seed 32 (hil/scenes.py), copied: eight robots into a 2 × 4 grid of
    nodes 0.23 m apart (9 cm between bodies on them) whose top row lies 0.14-0.17 m from the arena's
    edge, too close for a body to pass: a node of the top row is reached from below, between robots
    already on theirs, or not at all."""
    nodes = []
    for distance, angle in ((0.1129, 1.5708), (0.2524, 2.6779), (0.4653, 2.8966), (0.6865, 2.9764)):
        nodes += [{"distance": distance, "angle": angle}, {"distance": distance, "angle": -angle}]
    starts = [
        (2.9765, 2.5802, -2.9017),
        (2.1742, 1.2888, -1.1148),
        (1.4988, 2.0063, 0.9433),
        (2.8265, 2.0838, -0.2792),
        (1.3733, 1.0635, 1.3993),
        (1.3772, 2.6755, 1.2824),
        (2.5103, 1.217, -1.438),
        (1.0422, 1.9715, -2.091),
    ]
    trajectory = {"type": "line", "start": [2.2235, 2.5564], "heading": 0.1021, "speed": 0.0478, "stop_time": 17.3041}
    return scene(8, starts, nodes, trajectory, 32.3, GRID_OBSTACLES, arena=(0.0, 3.6, 0.0, 2.9), seed=32)


def chevron_into_a_corner() -> dict[str, Any]:
    """Generated crowded_symmetric seed 42 (hil/scenes.py), copied: nine robots in a ring, a chevron
    whose target drives into the arena's corner, its arms 0.25 m from the two edges, and the last
    robots' nodes at the vertex, reached along the outside of an arm (between it and the edge)."""
    nodes = [{"distance": 0.0, "angle": 0.0}]
    for k in range(1, 5):
        nodes += [
            {"distance": round(0.2922 * k, 4), "angle": 2.4228},
            {"distance": round(0.2922 * k, 4), "angle": -2.4228},
        ]
    starts = [
        (0.8393, 0.5055, -1.9761),
        (0.9978, 0.4966, -1.278),
        (1.125, 0.5917, -0.5799),
        (1.1614, 0.7463, 0.1183),
        (1.0898, 0.888, 0.8164),
        (0.9439, 0.9507, 1.5145),
        (0.7918, 0.9048, 2.2127),
        (0.7048, 0.772, 2.9108),
        (0.7236, 0.6143, -2.6743),
    ]
    trajectory = {"type": "line", "start": [0.9683, 0.7587], "heading": -2.3252, "speed": 0.0401, "stop_time": 15.5648}
    return scene(9, starts, nodes, trajectory, 30.56, arena=(0.0, 3.4, 0.0, 2.3), seed=42)


def ring_round_a_slot() -> dict[str, Any]:
    """Generated node_windows seed 24 (hil/scenes.py), copied: ten robots, a chevron of nine nodes
    that at 11.78 s becomes a ring of nine, 0.25 m apart on a 0.37 m radius (0.12 m between bodies
    on their nodes), one robot's node a slot across the ring from it, the tenth robot parked."""
    chevron = [{"distance": 0.0, "angle": 0.0, "active_until": 11.78}]
    for distance in (0.2392, 0.4783, 0.7175, 0.9567):
        chevron += [
            {"distance": distance, "angle": 2.4228, "active_until": 11.78},
            {"distance": distance, "angle": -2.4228, "active_until": 11.78},
        ]
    ring = [
        {"distance": 0.3709, "angle": round(math.remainder(k * math.radians(40), math.tau), 4), "active_from": 11.78}
        for k in range(9)
    ]
    starts = [
        (1.4147, 0.6072, -3.0371),
        (1.2666, 1.4194, -1.6541),
        (1.9965, 0.5924, 2.9848),
        (1.7785, 1.7046, -2.7006),
        (0.2415, 0.7349, -2.7432),
        (2.1811, 0.3491, 0.1157),
        (1.9045, 0.899, 1.8744),
        (1.7035, 1.2443, -1.2406),
        (0.4984, 1.7472, 1.1476),
        (2.4113, 0.5817, 1.5888),
    ]
    trajectory = {"type": "line", "start": [1.6209, 0.9388], "heading": -0.1799, "speed": 0.0471, "stop_time": 17.329}
    obstacles = [(1.3337, 0.3884, 0.0446), (1.9376, 1.4923, 0.0412)]
    return scene(10, starts, chevron + ring, trajectory, 32.33, obstacles, arena=(0.0, 3.6, 0.0, 2.2), seed=24)


# --------------------------------------------------------------------------- 4. polyline corner


def polyline_corner() -> dict[str, Any]:
    """Two robots in a column, the rear node 0.8 m behind the target, on a polyline with a 40° corner."""
    turn = math.radians(40)
    corner = (2.0, 1.0)
    end = (corner[0] + 1.2 * math.cos(turn), corner[1] + 1.2 * math.sin(turn))
    starts = [(1.0, 1.0, 0.0), (0.2, 1.0, 0.0)]
    nodes = [{"distance": 0.0, "angle": 0.0}, {"distance": 0.8, "angle": math.pi}]
    waypoints = [[1.0, 1.0], list(corner), [round(end[0], 4), round(end[1], 4)]]
    trajectory = {"type": "polyline", "waypoints": waypoints, "speed": 0.04}
    return scene(2, starts, nodes, trajectory, 70.0)


# --------------------------------------------------------------------------- 5. a node disappears


def diamond_to_triangle() -> dict[str, Any]:
    """A diamond moving along +x loses its front node at 20 s: the back node then passes over the
    place where the front robot was."""
    starts = [(1.0, 1.8, 0.0), (1.0, 1.2, 0.0), (0.7, 1.5, 0.0), (1.3, 1.5, 0.0)]
    nodes = [
        {"distance": 0.3, "angle": math.pi / 2},
        {"distance": 0.3, "angle": -math.pi / 2},
        {"distance": 0.3, "angle": math.pi},
        {"distance": 0.3, "angle": 0.0, "active_until": 20.0},
    ]
    trajectory = {"type": "line", "start": [1.0, 1.5], "heading": 0.0, "speed": 0.04, "stop_time": 45.0}
    return scene(4, starts, nodes, trajectory, 60.0)


def parking_line_in_the_way() -> dict[str, Any]:
    """Generated node_windows seed 26 (hil/scenes.py), copied: eight robots, eight nodes opening and
    closing, two left at the end; six robots parked in a line behind the two, one of them (robot 7,
    its node gone at 24.2 s) between the structure and that line, its slot at the line's far end."""
    windows = [
        (0.1114, 1.5708, None, 20.55),
        (0.1114, -1.5708, None, 17.54),
        (0.2491, 2.6779, 3.64, 14.14),
        (0.2491, -2.6779, 19.38, None),
        (0.4592, 2.8966, None, 18.08),
        (0.4592, -2.8966, None, None),
        (0.6775, 2.9764, 13.04, 24.2),
        (0.6775, -2.9764, 5.33, 11.55),
    ]
    nodes = []
    for distance, angle, active_from, active_until in windows:
        node: dict[str, float] = {"distance": distance, "angle": angle}
        if active_from is not None:
            node["active_from"] = active_from
        if active_until is not None:
            node["active_until"] = active_until
        nodes.append(node)
    starts = [
        (0.2292, 0.459, -0.5621),
        (2.0412, 1.8383, -2.4597),
        (1.17, 2.3341, -2.8153),
        (0.6566, 1.3488, 2.4602),
        (0.9914, 1.5576, 2.0758),
        (0.8539, 1.9807, -1.7291),
        (1.3313, 0.292, 1.4888),
        (2.0398, 1.2402, 0.52),
    ]
    trajectory = {"type": "line", "start": [1.0849, 0.9771], "heading": 1.9364, "speed": 0.0366, "stop_time": 29.7}
    return scene(8, starts, nodes, trajectory, 44.7, arena=(0.0, 3.3, 0.0, 2.9), seed=26)


def parking_in_a_corridor() -> dict[str, Any]:
    """A newcomer's scene: seven robots in a corridor 0.9 m wide, a triangle and four nodes on its
    axis that close at 20 s; across the corridor the floor holds one parking slot a row."""
    nodes = [
        {"distance": 0.3, "angle": 0.0},
        {"distance": 0.3, "angle": math.pi / 2},
        {"distance": 0.3, "angle": -math.pi / 2},
        {"distance": 0.6, "angle": 0.0, "active_until": 20.0},
        {"distance": 0.3, "angle": math.pi, "active_until": 20.0},
        {"distance": 0.6, "angle": math.pi, "active_until": 20.0},
        {"distance": 0.9, "angle": math.pi, "active_until": 20.0},
    ]
    starts = [(x, 0.2, 0.0) for x in (0.3, 0.7, 1.1, 1.5)] + [(x, 0.7, 0.0) for x in (0.3, 0.7, 1.1)]
    trajectory = {"type": "line", "start": [1.4, 0.45], "heading": 0.0, "speed": 0.02, "stop_time": 40.0}
    return scene(7, starts, nodes, trajectory, 50.0, arena=(0.0, 3.2, 0.0, 0.9))


# --------------------------------------------------------------------------- the tests


def assert_clean(rows: list[dict[str, Any]], summary: dict[str, Any], obstacles: list[tuple[float, float, float]]):
    """No collision and every robot that has a node within 2 cm of it at the end, on truth; no stuck robot."""
    to_obstacle, to_robot = truth_gaps(rows, obstacles)
    assert to_obstacle > 0 and to_robot > 0, (to_obstacle, to_robot)
    assert summary["collisions"]["total"] == 0
    errors = final_true_errors(rows)
    assert all(error < TOLERANCE for error in errors.values()), errors
    assert not events(summary, "stuck"), events(summary, "stuck")


def test_symmetric_crowded_start_does_not_livelock():
    """Main: every robot spun in avoid-repulsive for the whole 50 s (the avoided body alternating
    between its two neighbours every period), all four 0.24-0.34 m off their nodes, stuck."""
    rows, summary = run(symmetric_square(), "symmetric square")
    assert_clean(rows, summary, [])
    assert not events(summary, "oscillating")
    assert summary["ok"], summary["verdict"]


def test_polyline_corner_moves_no_node_in_a_jump():
    """Main: the rear node (0.8 m behind the target) leapt 0.55 m in one period at the 40° corner."""
    rows, summary = run(polyline_corner(), "polyline corner")
    assert_clean(rows, summary, [])
    steps: dict[str, float] = {}
    last: dict[str, tuple[float, float]] = {}
    for row in rows:
        if "node_x" in row and not math.isnan(row["node_x"]):
            rid = row["robot"]
            if rid in last:
                steps[rid] = max(
                    steps.get(rid, 0.0), math.hypot(row["node_x"] - last[rid][0], row["node_y"] - last[rid][1])
                )
            last[rid] = (row["node_x"], row["node_y"])
    assert max(steps.values()) < 0.005, steps


def test_a_robot_whose_node_disappears_parks_behind_the_structure():
    """Main: the front robot stopped dead where its node vanished, in the rear node's path; the
    rear robot was held up behind it (stuck 11 s, 1.4 cm from its body)."""
    rows, summary = run(diamond_to_triangle(), "diamond to triangle")
    assert_clean(rows, summary, [])
    last = {row["robot"]: row for row in rows if row["mode"] != "stopped"}
    parked = last["4"]
    assert parked["mode"] == "park" and summary["robots"]["4"]["holds_node"] is None
    assert summary["robots"]["4"]["last_mode"] == "park"  # the command line says "parked", not "no node"
    # the log says where it parks and how far it is from there; the closing line, as far
    assert math.hypot(parked["x"] - parked["node_x"], parked["y"] - parked["node_y"]) == pytest.approx(parked["d"])
    assert parked["d"] < 0.02 and summary["robots"]["4"]["final_error"] == pytest.approx(parked["d"], abs=1e-6)
    assert "m from its parking place" in _describe_robot(summary["robots"]["4"])
    rear = last["3"]  # the rear node's robot: the parked one waits behind it, clear of the structure
    assert parked["x_true"] < rear["node_x"] - 2 * BODY
    assert truth_gaps(rows, [])[1] > 0.01
    assert summary["ok"], summary["verdict"]


def test_a_column_whose_nodes_pass_over_obstacles_is_not_trapped():
    """Main: robots alternated attract <-> avoid around the obstacles their nodes crossed (each
    stuck 22-28 s, oscillating); the issue's own scene ended with two robots stopped for good
    next to an obstacle, 1.1 m from their nodes."""
    rows, summary = run(column_over_obstacles(), "column over obstacles")
    assert_clean(rows, summary, COLUMN_OBSTACLES)
    assert truth_gaps(rows, COLUMN_OBSTACLES)[0] > 0.01  # held off the obstacles, not followed in
    assert not events(summary, "oscillating")
    assert summary["ok"], summary["verdict"]


def test_a_chevron_through_a_narrow_gap_leaves_no_robot_behind():
    """Main (generated narrow_passage seed 4): two robots ended safety-stopped against each other at
    the mouth of the gap, 0.50 and 0.59 m from their nodes, stuck 24-30 s; 5 of 7 nodes held."""
    rows, summary = run(generated_narrow_passage(), "generated narrow passage")
    assert_clean(rows, summary, GENERATED_GAP)
    assert summary["ok"], summary["verdict"]


def test_robots_on_their_nodes_make_way_for_one_whose_node_lies_beyond_them():
    """Main (generated many_robots seed 32): the last robots pushed into the 9 cm gaps between robots
    on their nodes, were escaped out and tried again until the end, 0.27 and 0.36 m off, and the
    robots they jostled ended 2-17 cm off: 2 of 8 nodes held."""
    rows, summary = run(grid_at_the_edge(), "grid at the edge")
    assert_clean(rows, summary, GRID_OBSTACLES)
    assert summary["ok"], summary["verdict"]


def test_a_robot_between_an_arm_and_the_arenas_edge_goes_round_its_members():
    """Main (generated crowded_symmetric seed 42): a robot outside the chevron's arm orbited the arm's
    merged circle, whose orbit runs off the floor on its side, the other way was the other arm: it
    went back and forth for 15 s, Algorithm 1 then gave its node to the robot behind, 5 s before the
    end: 0.34 and 0.96 m off, 7 of 9 nodes held."""
    rows, summary = run(chevron_into_a_corner(), "chevron into a corner")
    assert_clean(rows, summary, [])
    assert summary["ok"], summary["verdict"]


def test_a_robot_whose_node_is_a_slot_in_a_closed_ring_goes_round_the_ring():
    """Main (generated node_windows seed 24): the ring's enclosing circle holds the slot, so the ring
    stayed unmerged; the robot, on the far side 0.8 m off, went between two members 0.12 m apart and
    wedged there to the end, 0.82 m off, both members pushed 4 cm off theirs: 6 of 9 nodes held."""
    rows, summary = run(ring_round_a_slot(), "ring round a slot")
    assert_clean(rows, summary, [(1.3337, 0.3884, 0.0446), (1.9376, 1.4923, 0.0412)])
    assert summary["ok"], summary["verdict"]


def test_a_robot_parking_behind_the_line_of_parked_robots_goes_between_them():
    """Main (generated node_windows seed 26): the parked robots stood one wall (a body and 2 Δ apart),
    merged with the two robots on their nodes into one cluster; robot 7, between the structure and
    the wall, orbited it toward its slot at the wall's far end, pushed robot 2 2.3 cm off its node
    and was still going round at the end (oscillating); 1 of 2 nodes held."""
    rows, summary = run(parking_line_in_the_way(), "parking line in the way")
    assert_clean(rows, summary, [])
    assert {rid for rid, robot in summary["robots"].items() if robot["last_mode"] == "park"} == set("345678")
    assert summary["ok"], summary["verdict"]


def test_robots_parking_in_a_corridor_each_get_a_place_on_the_floor():
    """Main (a newcomer's trial): the four robots left without a node had slots across a corridor
    that holds one; two were moved onto one point at the edge, one was pushed 0.4 cm off the
    floor and safety-stopped there 11 s, and the run said `OK`. Now they park in rows."""
    rows, summary = run(parking_in_a_corridor(), "parking in a corridor")
    assert_clean(rows, summary, [])
    parked = {rid for rid, robot in summary["robots"].items() if robot["last_mode"] == "park"}
    assert parked == set("4567")
    assert all(robot["stopped_time"] == 0.0 for robot in summary["robots"].values()), summary["robots"]
    ends = {row["robot"]: (row["x_true"], row["y_true"]) for row in rows if row["mode"] != "stopped"}
    assert all(BODY < y < 0.9 - BODY for _, y in ends.values()), ends
    assert summary["ok"], summary["verdict"]
