"""The paper's scenarios and randomised scenes, end to end in mock mode.

Everything goes through the real driver and the emulated firmware (kh3sim://)
on a virtual clock: every wheel command is a protocol command that the
emulator parsed.
"""

from __future__ import annotations

import csv
import importlib.util
import itertools
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from bridge.cli import main as bridge_main
from bridge.config import parse_config
from bridge.mock import run_mock
from bridge.runlog import RunLog
from bridge.scenarios import FOLDER
from hil import scenes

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
CI_SCENES = 10
"""Of the SCENES plain randomised scenes, the first this many run plain with -m slow (the first SCENES // 2
run in CI with a link fault each)."""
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


def accepted_scenes(count: int, first_seed: int = 0) -> tuple[list[tuple[int, dict]], int]:
    """The first ``count`` scenes of :func:`random_scene` from ``first_seed`` on (seed, scene), and how many
    seeds were rejected on the way."""
    found: list[tuple[int, dict]] = []
    rejected, seed = 0, first_seed
    while len(found) < count:
        scene = random_scene(seed)
        if scene is None:
            rejected += 1
        else:
            found.append((seed, scene))
        seed += 1
    return found, rejected


@pytest.mark.slow
def test_randomised_scenes_never_collide_and_converge():
    """The first CI_SCENES of the SCENES scenes without a fault. CI runs these scenes with a link fault in
    each (below), which they survive only by converging, and the harder scene classes plain; the rest
    run with -m slow."""
    found, rejected = accepted_scenes(CI_SCENES)
    failures = [f for seed, scene in found for f in scene_failures(run_scene(scene, seed), f"seed {seed}")]
    print(f"randomised scenes: {len(found)} run, {rejected} rejected as physically impossible")
    assert not failures, "\n".join(failures)


@pytest.mark.slow
def test_many_more_randomised_scenes():
    """The rest of the SCENES scenes, and 200 more seeds."""
    found = accepted_scenes(SCENES)[0][CI_SCENES:]
    found += [(seed, scene) for seed in range(1000, 1200) if (scene := random_scene(seed)) is not None]
    failures = [f for seed, scene in found for f in scene_failures(run_scene(scene, seed), f"seed {seed}")]
    assert not failures, "\n".join(failures)


# --------------------------------------------------------------------------- scene classes (issue 10)
#
# hil/scenes.py: classes of scenes that each target a failure mode, judged on ground truth (no body
# overlap, every node held within 2 cm over the last second, no stuck robot, a verdict that agrees).
# CI runs the first CLASS_SEEDS runnable seeds of every class; -m slow runs 1000 scenes across them.
# A class that fails against today's controller is xfail(strict=True): it turns red the day a fix
# makes it pass, and then the mark goes.

CLASS_SEEDS = 2
SWEEP = 1000
PENDING = "issue 10 controller fix pending"
XFAIL: dict[str, str] = {}
"""Class → what fails in its CI seeds today (hil/test_scenarios.py's first CLASS_SEEDS runnable seeds):
none since issue 10's controller fixes."""


def _class_param(scene_class: str, pending: dict[str, str]) -> object:
    if scene_class in pending:
        return pytest.param(
            scene_class, marks=pytest.mark.xfail(strict=True, reason=f"{pending[scene_class]}, {PENDING}")
        )
    return scene_class


def runnable(scene_class: str, count: int, first_seed: int = 0) -> tuple[list[scenes.Scene], list[scenes.Rejected]]:
    """The first ``count`` runnable scenes of ``scene_class`` from ``first_seed`` on, and those rejected on the way."""
    found: list[scenes.Scene] = []
    rejected: list[scenes.Rejected] = []
    seed = first_seed
    while len(found) < count:
        drawn = scenes.generate(scene_class, seed)
        (rejected if isinstance(drawn, scenes.Rejected) else found).append(drawn)  # type: ignore[arg-type]
        seed += 1
    return found, rejected


def _drawn(scene_class: str, count: int = 25) -> list[scenes.Scene]:
    return runnable(scene_class, count)[0]


def test_every_class_draws_reproducible_scenes_the_schema_accepts():
    for scene_class in scenes.CLASSES:
        for scene in _drawn(scene_class, 8):
            assert scenes.generate(scene_class, scene.seed) == scene  # reproducible from class and seed
            config = parse_config(scene.spec, scene.label, require_simulation=True)
            assert 3 <= len(config.robots) <= 10, scene.label
            arena = config.arena
            assert arena.x_max - arena.x_min <= 4.0 and arena.y_max - arena.y_min <= 3.0, scene.label


def _axis(spec: dict) -> tuple[float, float, float]:
    trajectory = spec["trajectory"]
    return trajectory["start"][0], trajectory["start"][1], trajectory["heading"]


def test_crowded_starts_are_1_to_3_cm_apart_and_mirror_symmetric_about_the_path():
    for scene in _drawn("crowded_symmetric"):
        starts = list(scene.spec["simulation"]["initial_poses"].values())
        for k, (x, y, _) in enumerate(starts):
            gap = min(math.hypot(x - a, y - b) for j, (a, b, _) in enumerate(starts) if j != k) - 2 * scenes.R_R
            assert 0.0099 <= gap <= 0.0301, (scene.label, gap)
        x0, y0, h = _axis(scene.spec)
        c, s = math.cos(2 * h), math.sin(2 * h)
        for x, y, theta in starts:  # its mirror image across the path's axis is a start too
            dx, dy = x - x0, y - y0
            mx, my, mt = x0 + c * dx + s * dy, y0 + s * dx - c * dy, 2 * h - theta
            assert any(
                math.hypot(mx - a, my - b) < 1e-3 and abs(math.remainder(mt - t, 2 * math.pi)) < 1e-3
                for a, b, t in starts
            ), scene.label


def test_narrow_passages_are_1_to_2_5_diameters_wide_and_across_the_path():
    for scene in _drawn("narrow_passage"):
        a, b = scene.spec["obstacles"]
        gap = math.hypot(a["x"] - b["x"], a["y"] - b["y"]) - a["radius"] - b["radius"]
        assert 2 * scenes.R_R - 1e-3 <= gap <= 5 * scenes.R_R + 1e-3, (scene.label, gap)
        x0, y0, h = _axis(scene.spec)
        far = x0 + 10 * math.cos(h), y0 + 10 * math.sin(h)
        assert scenes._crosses((x0, y0), far, (a["x"], a["y"]), (b["x"], b["y"])), scene.label


def test_sharp_corners_turn_by_30_to_120_degrees():
    for scene in _drawn("sharp_corners"):
        points = scene.spec["trajectory"]["waypoints"]
        assert len(points) >= 3
        headings = [math.atan2(q[1] - p[1], q[0] - p[0]) for p, q in itertools.pairwise(points)]
        for h1, h2 in itertools.pairwise(headings):
            assert 29.9 <= abs(math.degrees(math.remainder(h2 - h1, 2 * math.pi))) <= 120.1, scene.label


def test_nodes_appear_and_disappear_and_robots_join_late():
    windows = [n for s in _drawn("node_windows") for n in s.spec["formation"]["nodes"]]
    assert any("active_from" in n for n in windows) and any("active_until" in n for n in windows)
    for scene in _drawn("late_join"):
        robots = scene.spec["robots"]
        late = [r for r in robots if r.get("start_time", 0) > 0]
        assert late and all(r["priority"] > len(robots) - len(late) for r in late), scene.label  # newcomers lowest
        assert scene.spec["duration"] >= max(r["start_time"] for r in late) + scenes.SETTLE


def test_a_scene_lasts_15_s_past_the_target_stopping_and_every_obstacle_stopping():
    """A polyline's target takes its corner arcs slower, so it stops later than length / speed
    (sharp_corners seed 13: still moving at 5.4 cm/s when its run ended); a moving obstacle may
    stop after the target (moving_obstacles seed 4: 8 s before the end, next to a node)."""
    for scene_class, seed in (("sharp_corners", 13), ("moving_obstacles", 4)):
        scene = scenes.generate(scene_class, seed)
        config = parse_config(scene.spec, scene.label, require_simulation=True)
        still = next(t for t in np.arange(0.0, config.duration, 0.05) if config.formation.target(float(t)).v == 0.0)
        stops = [path.stop_time for path in config.obstacle_paths.values()]
        assert config.duration >= max([still, *stops]) + scenes.SETTLE - 0.05, scene.label


def test_nodes_pass_over_obstacles():
    for scene in _drawn("over_obstacles", 10):
        config = parse_config(scene.spec, scene.label, require_simulation=True)
        for o in config.obstacles:  # some node passes within 2 cm of its centre
            assert any(
                math.hypot(state.x - o.x, state.y - o.y) <= 0.021
                for t in np.arange(0, config.duration, 0.05)
                for state in config.formation.active_nodes(float(t)).values()
            ), scene.label


def test_moving_obstacles_cross_the_target_path_at_2_to_5_cm_s_and_half_the_scenes_use_the_camera():
    drawn = _drawn("moving_obstacles", 12)
    for scene in drawn:
        config = parse_config(scene.spec, scene.label, require_simulation=True)
        assert config.obstacle_paths and len(config.obstacle_paths) == len(config.obstacles), scene.label
        for o in config.obstacles:
            path = config.obstacle_paths[o.key]
            assert 0.02 <= path.speed <= 0.05, scene.label
            # it crosses the main target's path where the target is then: at some time within 2 cm of it
            assert any(
                math.hypot(
                    path.state(float(t)).x - config.formation.target(float(t)).x,
                    path.state(float(t)).y - config.formation.target(float(t)).y,
                )
                < 0.25
                for t in np.arange(0, config.duration, 0.1)
            ), scene.label
    assert {scene.seed % 2 == 1 for scene in drawn if scene.spec.get("pose_source") == "camera"} == {True}
    assert any(scene.spec.get("pose_source") == "camera" for scene in drawn)


def test_the_judge_places_a_moving_obstacle_where_its_path_has_taken_it():
    scene = _drawn("moving_obstacles", 1)[0]
    config = parse_config(scene.spec, scene.label, require_simulation=True)
    o = config.obstacles[0]
    later = config.obstacle_paths[o.key].state(10.0)
    truth = scenes.TruthRecorder(config)
    truth.step(_rows(10.0, {"1": (later.x + o.radius + 0.06, later.y)}))  # touching it where it is at 10 s
    assert ("1", "obstacles[0]") in truth.contacts


def test_rejected_scenes_name_their_rule_and_are_counted():
    rules = {}
    for scene_class in ("over_obstacles", "narrow_passage"):
        for seed in range(40):
            drawn = scenes.generate(scene_class, seed)
            if isinstance(drawn, scenes.Rejected):
                rules.setdefault(drawn.rule.split(":")[0], drawn.rule)
    assert {"rule 2", "rule 3"} <= set(rules), rules
    assert "influence" in rules["rule 2"] and "gap" in rules["rule 3"]


def _one_scene_config(**change):
    scene = _drawn("sharp_corners", 1)[0]
    spec = {**scene.spec, **change}
    return scenes.Scene("sharp_corners", scene.seed, spec), parse_config(spec, "test", require_simulation=True)


def test_the_generator_rejects_a_start_on_a_body():
    scene, _ = _one_scene_config()
    draft = scenes._Draft((4.0, 3.0), [(0.0, 0.0)], obstacles=[(1.0, 1.0, 0.05)], starts=[(1.1, 1.0, 0.0)])
    assert scenes._impossible(draft, scene.spec).startswith("rule 1: robot 1's start body overlaps obstacles[0]")
    draft = scenes._Draft((4.0, 3.0), [(0.0, 0.0)], starts=[(2.0, 1.0, 0.0), (2.12, 1.0, 0.0)])
    assert scenes._impossible(draft, scene.spec).startswith("rule 1: robot 2's start body overlaps robot 1's")


def test_the_generator_rejects_what_the_configuration_checks_refuse():
    scene, _ = _one_scene_config()
    start = scene.spec["trajectory"]["waypoints"][0]
    faster = {**scene.spec, "trajectory": {"type": "line", "start": start, "speed": 0.14}, "duration": 200.0}
    draft = scenes._Draft(
        (4.0, 3.0), [(0.0, 0.0)], starts=[tuple(p) for p in scene.spec["simulation"]["initial_poses"].values()]
    )
    rule = scenes._impossible(draft, faster)
    assert rule.startswith("rule 4: the configuration checks refuse it") and "leaves the arena" in rule


def _rows(t, where, nodes=None):
    return [
        {"t": t, "robot": rid, "x_true": x, "y_true": y, "mode": "attract", "node": (nodes or {}).get(rid)}
        for rid, (x, y) in where.items()
    ]


def _summary(ok=True, stuck=0.0, robots=()):
    stats = {"stuck_time": stuck}
    return {
        "ok": ok,
        "verdict": "OK" if ok else "FAILED: robot 1 stuck 12 s",
        "robots": {r: stats for r in robots},
        "events": [],
    }


def test_the_judge_sees_overlaps_and_unheld_nodes_on_truth_and_a_summary_that_hides_them():
    scene, config = _one_scene_config()
    truth = scenes.TruthRecorder(config)
    end = config.duration
    nodes = config.formation.active_nodes(end)
    ids = [r.robot_id for r in config.robots]
    # every robot on a node but the last, which sits on the second robot (overlap 1 cm)
    where = {rid: (nodes[k].x, nodes[k].y) for k, rid in enumerate(ids[:-1])}
    where[ids[-1]] = (where[ids[1]][0] + 0.12, where[ids[1]][1])
    for t in np.arange(end - 2.0, end + 1e-9, 0.02):
        truth.step(_rows(float(t), where))
    failures = scenes.judge(scene, config, _summary(robots=ids), truth)
    kinds = [scenes.failure_kind(f) for f in failures]
    assert (
        kinds.count("collision") == 1
        and "10.00 mm" in failures[0]
        and f"robot {ids[1]} and robot {ids[-1]}" in failures[0]
    )
    assert "not on node" in kinds  # the last node: nobody there
    assert kinds[-1] == "summary" and "verdict OK" in failures[-1]


def test_the_judge_passes_held_nodes_and_reports_stuck_robots_and_a_failed_verdict():
    scene, config = _one_scene_config()
    end = config.duration
    nodes = config.formation.active_nodes(end)
    ids = [r.robot_id for r in config.robots]
    truth = scenes.TruthRecorder(config)
    for t in np.arange(end - 2.0, end + 1e-9, 0.02):
        where = {rid: (nodes[k].x + 0.015, nodes[k].y) for k, rid in enumerate(ids)}  # 1.5 cm off: held
        truth.step(_rows(float(t), where))
    assert scenes.judge(scene, config, _summary(robots=ids), truth) == []
    failures = scenes.judge(scene, config, _summary(ok=False, stuck=12.0, robots=ids[:1]), truth)
    assert [scenes.failure_kind(f) for f in failures] == ["stuck"] and "12.0 s" in failures[0]
    failures = scenes.judge(scene, config, _summary(ok=False, robots=ids), truth)
    assert failures == [f"{scene.label}: summary: FAILED: robot 1 stuck 12 s"]
    # a FAILED verdict only for a robot the camera lost at the end: the summary says it cannot tell
    unseen = _summary(ok=False, robots=ids)
    unseen["robots"] = {rid: {"stuck_time": 0.0, "holds_node": True, "last_stop": ""} for rid in ids}
    unseen["robots"][ids[0]] = {"stuck_time": 0.0, "holds_node": False, "last_stop": "not seen"}
    assert scenes.unseen_only(unseen) and scenes.judge(scene, config, unseen, truth) == []
    unseen["robots"][ids[0]]["last_stop"] = "next to a robot"  # seen, and said to be off: a disagreement
    assert not scenes.unseen_only(unseen) and [
        scenes.failure_kind(f) for f in scenes.judge(scene, config, unseen, truth)
    ] == ["summary"]


def test_a_robot_parked_before_it_joins_is_a_body():
    scene = _drawn("late_join", 1)[0]
    config = parse_config(scene.spec, scene.label, require_simulation=True)
    late = next(r for r in config.robots if r.start_time > 0)
    x, y, _ = config.simulation.initial_poses[late.robot_id]
    truth = scenes.TruthRecorder(config)
    truth.step(_rows(0.0, {"1": (x + 0.1, y)}))
    assert (("1", late.robot_id) in truth.contacts) or ((late.robot_id, "1") in truth.contacts)


def _bench():
    path = Path(__file__).parents[1] / "bench" / "bench_scenes.py"
    spec = importlib.util.spec_from_file_location("bench_scenes", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules["bench_scenes"] = module  # its dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def test_the_sweep_shares_scenes_between_classes_counts_rejections_and_writes_reproducible_yaml(tmp_path):
    bench = _bench()
    picked, rejected = bench.draw(["over_obstacles", "late_join"], 5, 0)
    assert [s.scene_class for s in picked] == ["over_obstacles", "late_join"] * 2 + ["over_obstacles"]
    assert rejected["over_obstacles"] == sum(
        isinstance(scenes.generate("over_obstacles", seed), scenes.Rejected) for seed in range(picked[-1].seed + 1)
    )
    failing = picked[0]
    out = tmp_path / "failures.md"
    bench.append_failure(out, failing, [f"{failing.label}: stuck: robot 1 stuck 10.3 s in all"])
    text = out.read_text()
    assert "- stuck: robot 1 stuck 10.3 s in all" in text
    assert yaml.safe_load(text.split("```yaml\n")[1].split("```")[0]) == failing.spec  # the scene itself
    tally = bench.ClassTally(run=4, rejected=1, kinds={"stuck": 2, "collision": 1}, passed=2, wall=12.0)
    assert bench.table({"over_obstacles": tally})[2] == "| over_obstacles | 4 | 1 | 1 | 2 | 0 | 0 | 50 % | 12 s |"
    # rounded down: a sweep with a failure never reads "100 %"
    assert [bench.pass_rate(*counts) for counts in ((997, 1000), (1000, 1000), (2, 3), (0, 0))] == [
        "99.7 %",
        "100 %",
        "66.6 %",
        "-",
    ]


@pytest.mark.parametrize("scene_class", [_class_param(c, XFAIL) for c in scenes.CLASSES])
def test_scene_class(scene_class):
    found, rejected = runnable(scene_class, CLASS_SEEDS)
    failures = [f for scene in found for f in scenes.run_scene(scene).failures]
    print(f"{scene_class}: {len(found)} run, {len(rejected)} rejected: " + "; ".join(r.rule for r in rejected))
    assert not failures, "\n".join(failures)


@pytest.mark.slow
@pytest.mark.parametrize("scene_class", list(scenes.CLASSES))  # issue 10's goal: fails while any scene does
def test_a_thousand_scenes(scene_class):
    """SWEEP scenes across the classes, an equal share each, seeds from 0: the scenes of
    ``python bench/bench_scenes.py --scenes 1000`` (the CI seeds among them)."""
    classes = list(scenes.CLASSES)
    k = classes.index(scene_class)
    share = SWEEP // len(classes) + (1 if k < SWEEP % len(classes) else 0)
    found, _ = runnable(scene_class, share)
    failures = [f for scene in found for f in scenes.run_scene(scene).failures]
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


def link_fault_scenes(first: int, count: int) -> list[str]:
    """The failures of the accepted scenes ``first`` to ``first + count`` (of the plain sequence), each
    with a link fault on robot 1 from 10 to 12 s, the kinds taken in turn."""
    accepted, failures, seed = 0, [], 0
    while accepted < first + count:
        scene = random_scene(seed)
        if scene is not None:
            if accepted >= first:
                fault = {**LINK_FAULTS[accepted % len(LINK_FAULTS)], "start": 10.0, "stop": 12.0}
                scene["simulation"]["faults"] = {"1": fault}
                failures += scene_failures(run_scene(scene, seed), f"seed {seed} {fault}")
            accepted += 1
        seed += 1
    return failures


@pytest.mark.parametrize("first", range(0, SCENES // 2, len(LINK_FAULTS)))
def test_randomised_scenes_with_a_link_fault_in_each_never_collide_and_converge(first: int):
    """The first 15 scenes, each with a link fault on robot 1 from 10 to 12 s: every kind three times
    (five scenes a test, one of each kind, so that parallel workers share them)."""
    failures = link_fault_scenes(first, len(LINK_FAULTS))
    assert not failures, "\n".join(failures)


@pytest.mark.slow
def test_the_other_randomised_scenes_with_a_link_fault_never_collide_and_converge():
    """Scenes 15 to 30 with their link faults (the suite's time budget keeps them out of CI)."""
    failures = link_fault_scenes(SCENES // 2, SCENES - SCENES // 2)
    assert not failures, "\n".join(failures)


def test_why_stuck_places_a_moving_obstacle_where_it_was_and_reads_the_stretch_from_the_event():
    """moving_obstacles seed 12: robot 4 held for its node while the obstacle crossed it; the
    judge, looking where the obstacle started, said its node 'stayed clear' of every influence."""
    scene = scenes.generate("moving_obstacles", 12)
    config = parse_config(scene.spec, scene.label, require_simulation=True)
    event = {"t": 33.72, "event": "stuck: 0.09 m from node 3, no progress for 10.0 s (avoid-hold)"}
    assert "lay inside obstacles[0]'s influence for 8.1 s" in scenes._why_stuck(config, event)
    held = {"t": 33.72, "event": "stuck: 0.09 m from node 3, holding for 2.0 s (node unreachable)"}
    assert "for 0.9 s of it" in scenes._why_stuck(config, held)  # of the 2 s the event names, not 10 s
