"""The paper's scenarios and randomised scenes, end to end in mock mode.

Everything goes through the real driver and the emulated firmware (kh3sim://)
on a virtual clock: every wheel command is a protocol command that the
emulator parsed.
"""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from bridge.cli import main as bridge_main
from bridge.config import parse_config
from bridge.mock import run_mock
from bridge.runlog import RunLog
from bridge.scenarios import FOLDER

SCENARIOS = FOLDER
TOLERANCE = 0.02


def run_scenario(tmp_path, name, *extra):
    log, summary = tmp_path / "run.csv", tmp_path / "summary.json"
    code = bridge_main(
        ["--mock", "--scenario", str(SCENARIOS / name), "--log", str(log), "--summary", str(summary), *extra]
    )
    assert code == 0
    with log.open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    return rows, json.loads(summary.read_text())


def errors_after(rows, robot, t_from):
    return [float(r["d"]) for r in rows if r["robot"] == robot and r["mode"] != "stopped" and float(r["t"]) >= t_from]


def test_fig6_triangle_to_diamond(tmp_path):
    rows, summary = run_scenario(tmp_path, "fig6_triangle_to_diamond.yaml")
    assert summary["collisions"]["total"] == 0
    assert summary["overruns"] == {"compute": 0, "link": 0}
    for robot, start in (("1", 0.0), ("2", 0.0), ("3", 0.0), ("4", 40.0)):
        stats = summary["robots"][robot]
        assert stats["settle_time_after_start"] is not None and stats["settle_time_after_start"] <= 20.0, (robot, stats)
        assert max(errors_after(rows, robot, start + 20.0)) < TOLERANCE, robot
    # the fourth robot joins without disturbing the others
    for robot in ("1", "2", "3"):
        assert max(errors_after(rows, robot, 38.0)) < TOLERANCE
    assert not any(r["robot"] == "4" and float(r["t"]) < 40.0 for r in rows)  # no rows before it joins
    nodes = {r["node"] for r in rows if float(r["t"]) > 60 and r["mode"] != "stopped"}
    assert nodes == {"0", "1", "2", "3"}  # a diamond
    arena_rows = [r for r in rows if r["x_true"]]
    assert all(
        0.065 <= float(r["x_true"]) <= 3.2 - 0.065 and 0.065 <= float(r["y_true"]) <= 2.0 - 0.065 for r in arena_rows
    )


def test_fig7_obstacles(tmp_path):
    rows, summary = run_scenario(tmp_path, "fig7_obstacles.yaml")
    assert summary["collisions"]["total"] == 0
    avoiding = {r["robot"] for r in rows if r["mode"].startswith("avoid")}
    assert avoiding == {"2", "3"}
    for robot in ("2", "3"):
        modes = [r["mode"] for r in rows if r["robot"] == robot]
        assert "avoid-attractive" in modes and "avoid-repulsive" in modes
        assert modes[-2] == "attract"  # it left avoidance and rejoined its node
        assert summary["robots"][robot]["switches"] == 2
        assert summary["robots"][robot]["min_obstacle_clearance"] >= 0.01
    for robot in ("1", "2", "3"):
        assert summary["robots"][robot]["settle_time_after_start"] <= 20.0
        assert max(errors_after(rows, robot, 20.0)) < TOLERANCE
    last = {r["robot"]: r for r in rows}
    assert all(r["mode"] == "stopped" and r["left"] == "0" and r["right"] == "0" for r in last.values())


# --------------------------------------------------------------------------- randomised scenes
#
# Distribution (seeded): 3-6 robots with uniform start poses anywhere in the 3.2 m x 2.0 m arena
# (0.15 m from the walls, at least 0.35 m apart, any heading); 0-4 obstacles of radius 3-8 cm,
# uniform in the arena; a regular polygon of nodes at D = 0.35 m around a main target moving
# along +x from (0.8, 1.0) at 3 cm/s for 35 s, where it stops (the path end); the run lasts 50 s.
# A scene is rejected, and counted, only when it is physically impossible: an obstacle within
# its influence radius (+2 cm) of a start pose or of a node at the path end, or two obstacles
# whose influence circles overlap (no way between). Nodes may pass through obstacles on the way.

ARENA = (0.0, 3.2, 0.0, 2.0)
SCENES = 30
MOVING = 35.0
DURATION = 50.0


def random_scene(seed: int) -> dict | None:
    rng = np.random.default_rng(seed)
    n_robots, n_obstacles = int(rng.integers(3, 7)), int(rng.integers(0, 5))
    starts: list[tuple[float, float, float]] = []
    while len(starts) < n_robots:
        x, y = rng.uniform(0.15, 3.05), rng.uniform(0.15, 1.85)
        if all(math.hypot(x - a, y - b) >= 0.35 for a, b, _ in starts):
            starts.append((float(x), float(y), float(rng.uniform(-math.pi, math.pi))))
    d_node, speed = 0.35, 0.03
    angles = [2 * math.pi * k / n_robots for k in range(n_robots)]
    end = (0.8 + speed * MOVING, 1.0)
    finals = [(end[0] + d_node * math.cos(a), end[1] + d_node * math.sin(a)) for a in angles]
    obstacles: list[dict[str, float]] = []
    for _ in range(n_obstacles):
        r = float(rng.uniform(0.03, 0.08))
        x, y = float(rng.uniform(0.1, 3.1)), float(rng.uniform(0.1, 1.9))
        r_i = r + 0.065 + 0.04
        if any(math.hypot(x - a, y - b) < r_i + 0.02 for a, b, *_ in starts + finals):
            return None
        if any(math.hypot(x - o["x"], y - o["y"]) < r_i + o["radius"] + 0.105 for o in obstacles):
            return None
        obstacles.append({"x": x, "y": y, "radius": r})
    return {
        "duration": DURATION,
        "arena": dict(zip(("x_min", "x_max", "y_min", "y_max"), ARENA, strict=True)),
        "robots": [{"id": str(i + 1), "priority": i + 1} for i in range(n_robots)],
        "obstacles": obstacles,
        "formation": {"nodes": [{"distance": d_node, "angle": a} for a in angles]},
        "trajectory": {"type": "line", "start": [0.8, 1.0], "heading": 0.0, "speed": speed, "stop_time": MOVING},
        "simulation": {
            "seed": seed,
            "pose_noise": {"position": 0.002, "heading": 0.0087},
            "initial_poses": {str(i + 1): list(p) for i, p in enumerate(starts)},
        },
    }


def run_scene(scene: dict, seed: int) -> dict:
    config = parse_config(scene, f"random scene seed {seed}", require_simulation=True)
    return run_mock(config, RunLog(None))


def scene_failures(summary: dict, label: str) -> list[str]:
    """What went wrong in one scene: any collision, any robot not within 2 cm of its node at the end."""
    failures = [f"{label}: collisions {summary['collisions']}"] if summary["collisions"]["total"] else []
    for robot, stats in summary["robots"].items():
        if stats["final_error"] is None or stats["final_error"] >= TOLERANCE:
            failures.append(f"{label}: robot {robot} did not converge (final error {stats['final_error']})")
    return failures


def test_randomised_scenes_never_collide_and_converge():
    accepted, rejected, failures = 0, 0, []
    seed = 0
    while accepted < SCENES:
        scene = random_scene(seed)
        if scene is None:
            rejected += 1
        else:
            accepted += 1
            failures += scene_failures(run_scene(scene, seed), f"seed {seed}")
        seed += 1
    print(f"randomised scenes: {accepted} run, {rejected} rejected as physically impossible")
    assert not failures, "\n".join(failures)


@pytest.mark.slow
def test_many_more_randomised_scenes():
    failures = []
    for seed in range(1000, 1200):
        scene = random_scene(seed)
        if scene is None:
            continue
        failures += scene_failures(run_scene(scene, seed), f"seed {seed}")
    assert not failures, "\n".join(failures)


# --------------------------------------------------------------------------- camera in the loop
# The same scenarios with poses only from the synthetic ceiling camera (1280x960, 2.5 m up, lens
# distortion, blur and noise, seeing the whole 3.2 m x 2.0 m arena) through the tracker.


def test_fig6_through_the_camera(tmp_path):
    rows, summary = run_scenario(tmp_path, "fig6_triangle_to_diamond.yaml", "--camera")
    assert summary["collisions"]["total"] == 0
    for robot, start in (("1", 0.0), ("2", 0.0), ("3", 0.0), ("4", 40.0)):
        assert summary["robots"][robot]["settle_time_after_start"] <= 20.0, robot
        assert max(errors_after(rows, robot, start + 20.0)) < TOLERANCE, robot
    for robot in ("1", "2", "3"):
        assert max(errors_after(rows, robot, 38.0)) < TOLERANCE


def test_fig7_through_the_camera(tmp_path):
    rows, summary = run_scenario(tmp_path, "fig7_obstacles.yaml", "--camera")
    assert summary["collisions"]["total"] == 0
    for robot in ("2", "3"):
        modes = [r["mode"] for r in rows if r["robot"] == robot]
        assert any(m.startswith("avoid") for m in modes) and modes[-2] == "attract"
        assert summary["robots"][robot]["min_obstacle_clearance"] >= 0.01
    for robot in ("1", "2", "3"):
        assert summary["robots"][robot]["settle_time_after_start"] <= 20.0
        assert max(errors_after(rows, robot, 20.0)) < TOLERANCE
    # the controller saw the camera's poses, not the truth: they differ by tracker error, not by noise injected
    errors = [
        math.hypot(float(r["x"]) - float(r["x_true"]), float(r["y"]) - float(r["y_true"]))
        for r in rows
        if r["x"] and r["x_true"]
    ]
    assert 0 < max(errors) < 0.01


LINK_FAULTS = (
    {"drop": 0.3},
    {"corrupt": 0.2},
    {"delay": 0.5},
    {"mute": True},
    {"disconnect": True},
)


def test_randomised_scenes_with_a_link_fault_in_each_never_collide_and_converge():
    """The same scenes, each with a link fault on robot 1 from 10 to 12 s (cycling through the kinds)."""
    accepted, failures, seed = 0, [], 0
    while accepted < SCENES:
        scene = random_scene(seed)
        if scene is not None:
            fault = {**LINK_FAULTS[accepted % len(LINK_FAULTS)], "start": 10.0, "stop": 12.0}
            scene["simulation"]["faults"] = {"1": fault}
            failures += scene_failures(run_scene(scene, seed), f"seed {seed} {fault}")
            accepted += 1
        seed += 1
    assert not failures, "\n".join(failures)
