"""bridge.config: strict validation, every problem at once, with file and key path."""

from __future__ import annotations

import pytest

from bridge.cli import default_scenario
from bridge.config import ConfigError, load_config


def write(tmp_path, text):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    return path


def test_the_scenarios_load():
    config = load_config(default_scenario(), require_simulation=True)
    assert len(config.robots) == 4 and config.robots[3].start_time == 40.0
    assert set(config.simulation.initial_poses) == {"1", "2", "3", "4"}


def test_every_problem_is_reported_with_its_path(tmp_path):
    path = write(
        tmp_path,
        """
arena: {x_min: 0, x_max: 3.2, y_min: 0}
robots:
  - {id: "1", priority: high}
  - {id: "1", colour: red}
formation: {nodes: [{distance: -1, angle: 0}]}
trajectory: {type: spiral, speed: 0.04}
controller: {k1: -3}
obstacles: [{x: 1, y: 1}]
wheels: 2
""",
    )
    with pytest.raises(ConfigError) as info:
        load_config(path)
    text = str(info.value)
    for fragment in [
        "bad.yaml: arena.y_max: missing (required)",
        "robots[0].priority: expected an integer >= 1, got 'high'",
        "robots[1].id: duplicate robot id '1'",
        "robots[1].colour: unknown key",
        "formation.nodes[0].distance: expected a number >= 0.0, got -1",
        "trajectory.type: expected one of ['line', 'circle', 'polyline'], got 'spiral'",
        "controller.k1: expected a number > 0, got -3",
        "obstacles[0].radius: missing (required)",
        "wheels: unknown key",
    ]:
        assert fragment in text, text


def test_malformed_yaml_names_line_and_column(tmp_path):
    with pytest.raises(ConfigError, match=r"bad.yaml: line \d+, column \d+: not valid YAML"):
        load_config(write(tmp_path, "robots:\n  - {id: 1\n"))


def test_scenario_needs_its_simulation_section(tmp_path):
    text = default_scenario().read_text().split("simulation:")[0]
    with pytest.raises(ConfigError, match="simulation: missing"):
        load_config(write(tmp_path, text), require_simulation=True)


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="cannot read the file"):
        load_config(tmp_path / "nowhere.yaml")


def test_a_reversed_random_region_is_a_clear_error(tmp_path):
    text = default_scenario().read_text().replace("region: [0.9, 2.3, 0.15, 0.9]", "region: [2.3, 0.9, 0.15, 0.9]")
    with pytest.raises(ConfigError, match=r"random_initial_poses\.region: expected \[x_min, x_max, y_min, y_max\]"):
        load_config(write(tmp_path, text), require_simulation=True)


def test_an_impossible_random_placement_names_the_file_and_key(tmp_path):
    text = default_scenario().read_text().replace("min_separation: 0.35", "min_separation: 5.0")
    with pytest.raises(ConfigError, match=r"bad\.yaml: simulation\.random_initial_poses: cannot place robot"):
        load_config(write(tmp_path, text), require_simulation=True)
