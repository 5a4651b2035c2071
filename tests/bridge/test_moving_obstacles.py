"""Obstacles from the camera and obstacles that move: tracked places feed the controller, moving ones are swept."""

from __future__ import annotations

import copy
import csv
import math

import pytest

from bridge.cli import main as bridge_main
from bridge.config import ConfigError, parse_config
from bridge.mock import MockPlatform, run_mock
from bridge.runlog import RunLog
from hil.labs import CROSSING, DOWN, UP, crossing


def run(data: dict, camera: bool = False, log=None) -> dict:
    run_log = RunLog(log)
    try:
        return run_mock(parse_config(data, "crossing", require_simulation=True), run_log, camera=camera)
    finally:
        run_log.close()


def least_clearance(summary: dict) -> float:
    return min(stats["min_obstacle_clearance"] for stats in summary["robots"].values())


@pytest.mark.parametrize(("speed", "heading"), [(0.02, UP), (0.035, DOWN), (0.05, UP)])
def test_an_obstacle_crossing_the_formation_at_2_to_5_cm_s_is_never_touched(speed, heading):
    summary = run(crossing(speed, heading))
    assert summary["ok"], summary["verdict"]
    assert least_clearance(summary) >= 0.02  # on the world's truth, with the obstacle where it really is


def test_without_the_swept_circle_the_paper_rule_lets_it_come_within_millimetres():
    """The paper's static limit cycle around the obstacle's current place: 3 mm at 5 cm/s on the
    paper's rules, 1.4 cm with the hold and hard-override groups of docs/controller.md §13: under
    the 2 cm the swept circle keeps."""
    summary = run(crossing(0.05, UP, controller={"reaction_time": 0.001}))
    assert least_clearance(summary) < 0.02


def test_the_camera_tracks_a_moving_obstacle_and_the_formation_avoids_it(tmp_path):
    log = tmp_path / "run.csv"
    summary = run(crossing(0.05, UP), camera=True, log=log)
    assert summary["ok"], summary["verdict"]
    assert least_clearance(summary) >= 0.02
    with log.open(newline="") as handle:
        avoided = {r["obstacle"] for r in csv.DictReader(handle) if r["mode"].startswith("avoid")}
    assert "obstacle 0" in avoided


def test_in_camera_mode_obstacles_are_where_the_camera_sees_them_not_where_the_file_says(tmp_path, capsys):
    data = copy.deepcopy(CROSSING)
    data["obstacles"] = [{"x": 1.6, "y": 0.5, "radius": 0.06, "marker": 20}]
    data["simulation"]["obstacle_places"] = {0: [1.6, 1.45]}  # really in the way of the formation's top robot
    data["duration"] = 1.0
    with MockPlatform(parse_config(data, "moved", require_simulation=True), camera=True) as platform:
        platform.wait_until(0.2)
        platform.poses()
        seen = platform.obstacles()[0]
        assert math.hypot(seen.x - 1.6, seen.y - 1.45) < 0.01 and platform.obstacle_places()[1] == {"obstacle 0": 0.0}
        assert platform.obstacle_truth()[0][1:3] == (1.6, 1.45)
    # and the run avoids it there, after saying so at start-up
    data["duration"] = 45.0
    path = tmp_path / "moved.yaml"
    path.write_text(__import__("yaml").safe_dump(data))
    code = bridge_main(["--mock", "--camera", "--scenario", str(path), "--out", str(tmp_path / "run")])
    out = capsys.readouterr().out
    assert "obstacle 0 is at (1.60, 1.45) m, 0.95 m from where the configuration expects it" in out
    assert code == 0, out
    summary = __import__("json").loads((tmp_path / "run" / "summary.json").read_text())
    assert least_clearance(summary) >= 0.02


def test_a_marked_obstacle_the_camera_does_not_see_at_start_up_refuses_the_run(tmp_path, capsys):
    data = copy.deepcopy(CROSSING)
    data["simulation"]["camera_faults"] = [{"kind": "occlude", "start": 0.0, "stop": 60.0, "marker": 20}]
    path = tmp_path / "hidden.yaml"
    path.write_text(__import__("yaml").safe_dump(data))
    assert bridge_main(["--mock", "--camera", "--scenario", str(path), "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert "not seen by the camera: obstacle 0 (marker 20)" in err and "no robot was moved" in err


def test_an_obstacle_lost_mid_run_is_kept_at_its_last_place_and_reported(tmp_path):
    data = copy.deepcopy(CROSSING)
    data["duration"] = 4.0
    data["simulation"]["camera_faults"] = [{"kind": "occlude", "start": 1.0, "stop": 2.0, "marker": 20}]
    summary = run(data, camera=True)
    events = [(e["t"], e["event"]) for e in summary["events"] if e["robot"] == ""]
    assert [what for _, what in events] == [
        "obstacle 0 not seen by the camera: kept at its last place",
        "obstacle 0 seen by the camera again",
    ]
    assert 1.0 < events[0][0] < 1.5 and 2.0 <= events[1][0] < 2.3


def test_moving_obstacles_are_checked_with_their_key_paths():
    data = crossing(0.05)
    data["obstacles"][0]["path"]["start"] = [1.0, 0.2]
    with pytest.raises(ConfigError) as caught:
        parse_config(data, "c.yaml", require_simulation=True)
    assert "obstacles[0].path: starts at (1.000, 0.200) m, not at the obstacle's x, y (1.600, 0.200)" in str(
        caught.value
    )
    data = crossing(0.05)
    data["obstacles"][0]["path"]["type"] = "spiral"
    data["simulation"]["obstacle_places"] = {3: [1.0, 1.0]}
    with pytest.raises(ConfigError) as caught:
        parse_config(data, "c.yaml", require_simulation=True)
    text = str(caught.value)
    assert "obstacles[0].path.type" in text and "simulation.obstacle_places.3" in text
