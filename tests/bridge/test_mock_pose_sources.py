"""Under --mock every pose source runs as on real robots: odometry through the encoders, camera through the camera."""

from __future__ import annotations

import csv
import math

import pytest
import yaml

from bridge.cli import main as bridge_main
from bridge.config import ConfigError, parse_config
from bridge.mock import run_mock
from bridge.runlog import RunLog


def scene(pose_source: str, **wheels: float) -> dict:
    """Two robots driving a line formation for 12 s."""
    return {
        "duration": 12.0,
        "pose_source": pose_source,
        "arena": {"x_min": 0.0, "x_max": 3.2, "y_min": 0.0, "y_max": 2.0},
        "robots": [{"id": "1", "priority": 1}, {"id": "2", "priority": 2}],
        "formation": {"nodes": [{"distance": 0.3, "angle": math.pi / 2}, {"distance": 0.3, "angle": -math.pi / 2}]},
        "trajectory": {"type": "line", "start": [0.8, 1.0], "heading": 0.0, "speed": 0.05},
        "simulation": {
            "seed": 3,
            "initial_poses": {"1": [0.5, 1.4, 0.0], "2": [0.5, 0.6, 0.0]},
            **({"wheels": wheels} if wheels else {}),
        },
    }


def run(tmp_path, data: dict, name: str) -> tuple[dict, list[dict]]:
    log = tmp_path / f"{name}.csv"
    run_log = RunLog(log)
    try:
        summary = run_mock(parse_config(data, name, require_simulation=True), run_log)
    finally:
        run_log.close()
    with log.open(newline="") as handle:
        return summary, list(csv.DictReader(handle))


def pose_errors(rows: list[dict]) -> list[float]:
    return [math.hypot(float(r["x"]) - float(r["x_true"]), float(r["y"]) - float(r["y_true"])) for r in rows if r["x"]]


def test_odometry_integrates_the_emulated_encoders_and_drifts_as_the_wheels_differ(tmp_path):
    ideal, ideal_rows = run(tmp_path, scene("odometry", diameter_error=0.0, track_error=0.0), "ideal")
    worn, worn_rows = run(tmp_path, scene("odometry", diameter_error=0.01, track_error=0.03), "worn")
    # ideal wheels: dead reckoning from the encoders follows the truth to well under a millimetre
    assert max(pose_errors(ideal_rows)) < 0.001
    assert ideal["robots"]["1"]["pose_error"]["max"] < 0.001
    # wheels that differ from nominal: the measured pose walks away from the truth, and it grows
    errors = pose_errors([r for r in worn_rows if r["robot"] == "1"])
    assert errors[-1] > 0.01 and errors[-1] > 3 * errors[len(errors) // 4]
    stats = worn["robots"]["1"]["pose_error"]
    assert stats["final"] == pytest.approx(errors[-1], abs=1e-4) and stats["max"] >= stats["final"]
    # the log is not the truth-plus-noise run: the controller steered by its odometry
    sim_summary, sim_rows = run(tmp_path, scene("sim"), "sim")
    assert [r["x"] for r in sim_rows] != [r["x"] for r in worn_rows]
    assert sim_summary["robots"]["1"]["pose_error"]["max"] < 0.001  # no pose noise in this scene


def test_the_command_line_names_the_drift(tmp_path, capsys):
    path = tmp_path / "worn.yaml"

    path.write_text(yaml.safe_dump(scene("odometry", diameter_error=0.01, track_error=0.03)))
    bridge_main(["--mock", "--scenario", str(path), "--out", str(tmp_path / "run")])
    out = capsys.readouterr().out
    assert "off the truth at the end" in out


def test_camera_pose_source_goes_through_the_synthetic_camera(tmp_path):
    data = {**scene("camera"), "duration": 3.0, "camera": {"marker_size": 0.07}}
    data["robots"] = [{**robot, "marker": k + 1} for k, robot in enumerate(data["robots"])]
    summary, rows = run(tmp_path, data, "camera")
    errors = pose_errors(rows)
    assert 0 < max(errors) < 0.01  # the tracker's error, not zero as the truth would be
    robot_1 = pose_errors([r for r in rows if r["robot"] == "1"])
    assert summary["robots"]["1"]["pose_error"]["max"] == pytest.approx(max(robot_1), abs=1e-4)


def test_wheel_errors_are_ratios_and_a_percentage_slip_is_named(tmp_path):
    with pytest.raises(ConfigError) as caught:
        parse_config(scene("odometry", diameter_error=0.3), "worn.yaml", require_simulation=True)
    assert "simulation.wheels.diameter_error" in str(caught.value) and "0.3 %" in str(caught.value)
