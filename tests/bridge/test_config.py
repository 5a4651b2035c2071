"""bridge.config: strict validation, every problem at once, with file and key path."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import pytest
import yaml

from bridge.cli import default_scenario
from bridge.config import (
    MAX_DEPTH,
    MAX_FILE_BYTES,
    MAX_INT_CHARS,
    MAX_NODES,
    ConfigError,
    check_duration,
    load_config,
    parse_config,
)
from bridge.config.checks import after_the_end
from bridge.config.loader import load_yaml
from bridge.config.tuning import CONTROLLER_BOUNDS, GEOMETRY_BOUNDS, SAFETY_BOUNDS, WATCH_BOUNDS
from bridge.control.params import ControllerParams
from bridge.safety import SafetyLimits
from bridge.watch import WatchLimits
from sim import FaultPlan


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
        "controller.k1: expected a number from 0.01 to 100 (1/s), got -3",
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


# --- the loader: bounded, and never a traceback --------------------------------------------------

FIG7 = default_scenario().parent / "fig7_obstacles.yaml"


def refused(path, *, require_simulation=False):
    """The text of the ConfigError that loading ``path`` must raise."""
    with pytest.raises(ConfigError) as info:
        load_config(path, require_simulation=require_simulation)
    return str(info.value)


def test_a_file_over_the_size_limit_is_refused_unread(tmp_path):
    path = tmp_path / "big.yaml"
    path.write_text("# a comment\n" * (MAX_FILE_BYTES // 12 + 1))
    assert "big.yaml: larger than 1024 KiB; expected a YAML configuration" in refused(path)


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (b"robots: [\x00\x01\x02]", "a binary file (NUL byte at offset 9); expected YAML text"),
        (b"robots: caf\xe9\n", "not UTF-8 text (byte 0xe9 at offset 11); expected YAML in UTF-8"),
        (b"\xff\xfe\x00r\x00o", "a binary file"),
    ],
)
def test_binary_and_non_utf8_files_get_a_clear_message(tmp_path, data, message):
    path = tmp_path / "bad.yaml"
    path.write_bytes(data)
    assert f"bad.yaml: {message}" in refused(path)


def billion_laughs(levels=9, width=9, merge=False):
    """The classic alias bomb: each level lists ``width`` aliases of the one before (9**9 values)."""
    lines = ["l0: &l0 {x: lol}" if merge else "l0: &l0 [lol, lol, lol, lol, lol, lol, lol, lol, lol]"]
    for i in range(1, levels + 1):
        aliases = ", ".join([f"*l{i - 1}"] * width)
        lines.append(f"l{i}: &l{i} {{<<: [{aliases}]}}" if merge else f"l{i}: &l{i} [{aliases}]")
    return "\n".join([*lines, f"robots: *l{levels}"]) + "\n"


@pytest.mark.parametrize("merge", [False, True], ids=["lists", "merge keys"])
def test_an_alias_bomb_is_refused_before_it_expands(tmp_path, merge):
    start = time.perf_counter()
    text = refused(write(tmp_path, billion_laughs(merge=merge)))
    assert time.perf_counter() - start < 0.5
    assert f"aliases expand to more than {MAX_NODES} values" in text, text


def test_a_few_aliases_and_merge_keys_still_load():
    data = load_yaml("base: &b {priority: 1, marker: 1}\nrobot: {<<: *b, priority: 2}\nagain: *b\n", "ok.yaml")
    assert data["robot"] == {"priority": 2, "marker": 1} and data["again"] == {"priority": 1, "marker": 1}


@pytest.mark.parametrize("depth", [MAX_DEPTH + 1, 1000, 100_000])
def test_nesting_deeper_than_the_limit_is_refused_not_a_recursion_error(tmp_path, depth):
    text = refused(write(tmp_path, "duration: " + "[" * depth + "]" * depth + "\n"))
    assert f"bad.yaml: line 1, column {MAX_DEPTH + 10}: nested deeper than {MAX_DEPTH} levels" in text, text


def test_nesting_within_the_limit_loads():
    depth = MAX_DEPTH - 1  # the document's own mapping is the first level
    nest = load_yaml("x: " + "[" * depth + "]" * depth, "ok.yaml")["x"]
    for _ in range(depth - 1):
        nest = nest[0]
    assert nest == []


def test_nesting_built_from_aliases_is_refused(tmp_path):
    chain = ["l0: &l0 [0]"] + [f"l{i}: &l{i} [*l{i - 1}]" for i in range(1, MAX_DEPTH + 5)]
    text = refused(write(tmp_path, "\n".join(chain) + "\n"))
    assert f"aliases nest deeper than {MAX_DEPTH} levels" in text, text


def test_a_recursive_alias_is_refused(tmp_path):
    assert "alias *a lies inside its own anchor" in refused(write(tmp_path, "robots: &a [*a]\n"))


@pytest.mark.parametrize(
    ("literal", "length"), [("1" + "0" * 4999, 5000), (":".join(["1"] + ["0"] * 30), 61)], ids=["digits", "base 60"]
)
def test_an_integer_too_long_for_a_configuration_is_refused(tmp_path, literal, length):
    text = refused(write(tmp_path, f"duration: {literal}\n"))
    assert f"line 1, column 11: an integer of {length} characters; expected at most {MAX_INT_CHARS}" in text, text


@pytest.mark.parametrize(
    ("text", "line", "key", "first"),
    [
        ('robots: []\nduration: 5\nrobots:\n  - {id: "9"}\n', 3, "robots", 1),
        ("arena: {x_min: 0, x_max: 1, x_min: 2}\n", 1, "x_min", 1),
        ("robots:\n  - id: a\n    priority: 1\n    priority: 2\n", 4, "priority", 3),
    ],
)
def test_a_key_written_twice_is_refused_with_its_line(tmp_path, text, line, key, first):
    message = refused(write(tmp_path, text))
    assert f"line {line}, column" in message and f"duplicate key {key!r} (first on line {first})" in message, message


@pytest.mark.parametrize(
    ("value", "expected"),
    [
        ("2001-13-45", "'2001-13-45' is not a valid timestamp"),
        ("!!int abc", "'abc' is not a valid int"),
        ("!!float abc", "'abc' is not a valid float"),
        ("!!bool maybe", "'maybe' is not a valid bool"),
        ("!!timestamp soon", "'soon' is not a valid timestamp"),
        ("!!int ''", "'' is not a valid int"),
    ],
)
def test_a_value_its_yaml_tag_cannot_hold_is_refused_with_its_line(tmp_path, value, expected):
    text = refused(write(tmp_path, f"duration: 1\nstart: {value}\n"))
    assert f"bad.yaml: line 2, column 8: {expected}" in text, text


# --- the parser: ids, ranges that catch unit slips, scenario faults ------------------------------


def fig7(**changes):
    """The fig7 scenario as parsed YAML, with top-level sections updated (dicts merged one level deep)."""
    data = yaml.safe_load(FIG7.read_text())
    for key, value in changes.items():
        data[key] = {**data[key], **value} if isinstance(value, dict) and isinstance(data.get(key), dict) else value
    return data


def problems(data):
    """The problems ``parse_config`` finds in ``data`` (a scenario), as one text."""
    with pytest.raises(ConfigError) as info:
        parse_config(data, "s.yaml", require_simulation=True)
    return str(info.value)


@pytest.mark.parametrize(
    ("robot_id", "expected"),
    [
        (None, "a robot id (a string or an integer), got None"),
        ([1], "a robot id (a string or an integer), got [1]"),
        ({"a": 1}, "a robot id (a string or an integer), got {'a': 1}"),
        (True, "a robot id (a string or an integer), got True"),
        (1.5, "a robot id (a string or an integer), got 1.5"),
        ("", "a non-empty robot id, got ''"),
        ("robot 1", "a robot id without spaces or control characters, got 'robot 1'"),
        ("r\t1", "a robot id without spaces or control characters"),
        ("r\x071", "a robot id without spaces or control characters"),
        ("r/1", "a robot id without any of / ? # ="),
        ("r=1", "a robot id without any of / ? # ="),
    ],
)
def test_a_robot_id_is_a_plain_string_or_integer(robot_id, expected):
    data = fig7()
    data["robots"][0]["id"] = robot_id
    assert f"robots[0].id: expected {expected}" in problems(data)


def test_robot_ids_written_as_integers_are_strings_everywhere():
    data = fig7()
    for robot in data["robots"]:
        robot["id"] = int(robot["id"])
    data["simulation"]["initial_poses"] = {int(k): v for k, v in data["simulation"]["initial_poses"].items()}
    data["simulation"]["battery"] = {2: 7.0}
    config = parse_config(data, "s.yaml", require_simulation=True)
    assert [r.robot_id for r in config.robots] == ["1", "2", "3"]
    assert set(config.simulation.initial_poses) == {"1", "2", "3"} and config.simulation.battery == {"2": 7.0}
    data["simulation"]["battery"] = {2: 7.0, "2": 7.1}
    assert "simulation.battery.2: robot given twice" in problems(data)
    data["simulation"]["battery"] = {9: 7.0}
    assert "simulation.battery.9: unknown robot id; expected one of ['1', '2', '3']" in problems(data)


@pytest.mark.parametrize("key", ["max_pose_age", "max_link_lag"])
def test_safety_times_typed_in_milliseconds_are_refused_with_a_hint(key):
    text = problems(fig7(safety={key: 200}))
    assert f"safety.{key}: expected a number > 0 and <= 1 (s), got 200; seconds, not milliseconds" in text, text


def test_angles_typed_in_degrees_are_refused_with_a_hint():
    """A newcomer's node at `angle: 90` (a slip for π/2) ran, the node 90 rad round."""
    data = fig7()
    data["formation"]["nodes"][1]["angle"] = 90
    data["trajectory"] = {"type": "line", "start": [0.5, 1.0], "heading": -180, "speed": 0.02}
    text = problems(data)
    for path, value in (("formation.nodes[1].angle", 90), ("trajectory.heading", -180)):
        assert f"{path}: expected a number from -6.28319 to 6.28319 (rad), got {value}; radians, not degrees" in text
    data = fig7()
    data["trajectory"] = {"type": "circle", "center": [1.5, 1.0], "radius": 0.5, "start_angle": 270}
    assert "trajectory.start_angle: expected a number from -6.28319 to 6.28319 (rad), got 270" in problems(data)


def bound_cases():
    for key, bound in CONTROLLER_BOUNDS.items():
        yield pytest.param(key, bound.minimum / 10, id=f"{key} too small")
        yield pytest.param(key, bound.maximum * 10, id=f"{key} too large")
    yield pytest.param("sigma", 1e-300, id="sigma 1e-300")
    yield pytest.param("mu", 1e300, id="mu 1e300")


@pytest.mark.parametrize(("key", "value"), list(bound_cases()))
def test_controller_values_that_make_the_law_degenerate_are_refused(key, value):
    bound = CONTROLLER_BOUNDS[key]
    expected = f"controller.{key}: expected a number from {bound.minimum:g} to {bound.maximum:g} ({bound.unit})"
    assert expected in problems(fig7(controller={key: value}))


def test_every_numeric_controller_parameter_has_a_range_its_default_satisfies():
    numeric = {f.name for f in dataclasses.fields(ControllerParams) if f.name not in ("avoid_robots", "parking")}
    assert set(CONTROLLER_BOUNDS) == numeric
    for key, bound in CONTROLLER_BOUNDS.items():
        assert bound.holds(getattr(ControllerParams(), key)), key
    for key, bound in SAFETY_BOUNDS.items():
        assert bound.holds(getattr(SafetyLimits(), key)), key
    for key, bound in WATCH_BOUNDS.items():
        assert bound.holds(getattr(WatchLimits(), key)), key


def test_the_documentation_states_every_range():
    doc = (Path(__file__).parents[2] / "docs" / "configuration.md").read_text()
    rows = {line.split("|")[1].strip(): line for line in doc.splitlines() if line.startswith("| `")}
    sections = (
        ("controller", CONTROLLER_BOUNDS),
        ("robot_geometry", GEOMETRY_BOUNDS),
        ("safety", SAFETY_BOUNDS),
        ("watch", WATCH_BOUNDS),
    )
    for section, bounds in sections:
        for key, bound in bounds.items():
            row = next((row for name, row in rows.items() if f"{section}.{key}" in name), "")
            low = "(0" if bound.minimum is None else f"[{bound.minimum:g}"
            assert f"{low}, {bound.maximum:g}]" in row, f"{section}.{key}: {row!r}"


def test_the_shipped_files_cite_the_users_docs_not_the_developers_notes():
    root = Path(__file__).parents[2]
    for path in (root / "bridge" / "default_config.yaml", root / "docs" / "configuration.md"):
        text = path.read_text()
        assert "control-notes" not in text and "shared/reference" not in text, path
    assert "docs/controller.md §7.2" in (root / "bridge" / "default_config.yaml").read_text()


@pytest.mark.parametrize(
    ("faults", "expected"),
    [
        ({"1": "mute"}, "simulation.faults.1: expected a mapping of fault options (drop, corrupt, "),
        ({"1": {"explode": True}}, "simulation.faults.1.explode: unknown key; expected one of ['blocked', "),
        ({"1": {"mute": True, "start": "soon"}}, "simulation.faults.1.start: expected a finite number, got 'soon'"),
        ({"1": {"mute": "yes"}}, "simulation.faults.1.mute: expected true or false, got 'yes'"),
        ({"1": {"blocked": 1}}, "simulation.faults.1.blocked: expected a string, got 1"),
        ({"1": {"blocked": "up"}}, "simulation.faults.1: fault blocked must be one of"),
        ({"1": {"drop": 2}}, "simulation.faults.1: fault drop is a probability in [0, 1], got 2"),
        ({"1": {"mute": True, "start": 5, "stop": 2}}, "simulation.faults.1: fault stop (2.0 s) must be after start"),
        ({"9": {"mute": True}}, "simulation.faults.9: unknown robot id"),
        (["mute"], "simulation.faults: expected a mapping robot id → value, got ['mute']"),
    ],
)
def test_link_faults_of_a_scenario_are_validated_with_their_key_path(faults, expected):
    assert expected in problems(fig7(simulation={"faults": faults}))


@pytest.mark.parametrize(
    ("fault", "expected"),
    [
        ({"kind": "drop", "start": "soon", "stop": 2}, "camera_faults[0].start: expected a finite number, got 'soon'"),
        ({"kind": "blur", "start": 1, "stop": 2}, "camera_faults[0].kind: expected one of ['drop', 'occlude'"),
        ({"kind": "drop", "start": 3, "stop": 2}, "camera_faults[0]: expected stop > start"),
        ({"kind": "occlude", "start": 1, "stop": 2}, "camera_faults[0].marker: missing; a occlude fault acts on"),
        ({"kind": "drop", "start": 1}, "camera_faults[0].stop: missing (required)"),
        ("drop", "camera_faults[0]: expected a mapping, got 'drop'"),
    ],
)
def test_camera_faults_of_a_scenario_are_validated_with_their_key_path(fault, expected):
    assert f"simulation.{expected}" in problems(fig7(simulation={"camera_faults": [fault]}))


def test_valid_faults_are_typed_and_the_emulator_accepts_them():
    link = {"mute": True, "start": 4, "stop": 7.5}
    camera = [{"kind": "duplicate", "marker": 1, "x": 0.5, "y": 1, "start": 1, "stop": 2}]
    config = parse_config(fig7(simulation={"faults": {1: link}, "camera_faults": camera}), "s", require_simulation=True)
    assert config.simulation.faults == {"1": {"mute": True, "start": 4.0, "stop": 7.5}}
    assert config.simulation.camera_faults == (
        {"kind": "duplicate", "marker": 1, "x": 0.5, "y": 1.0, "start": 1.0, "stop": 2.0},
    )
    plan = FaultPlan.from_options({k: str(v) for k, v in config.simulation.faults["1"].items()}, "test")
    assert plan == FaultPlan(mute=True, start=4.0, stop=7.5)


def test_a_camera_fault_on_a_marker_nobody_wears_is_refused():
    camera = [{"kind": "occlude", "marker": 7, "start": 1, "stop": 2}]
    assert "simulation.camera_faults[0].marker: expected one of the configured markers [1, 2, 3, 20, 21], got 7" in (
        problems(fig7(simulation={"camera_faults": camera}))
    )


@pytest.mark.parametrize(
    "firmware", ["9" * 5000, "three", True, [3, 0], "3.0.1"], ids=["5000 digits", "word", "bool", "list", "three parts"]
)
def test_a_firmware_version_is_two_small_numbers(firmware):
    assert "simulation.firmware: expected a version such as 3.0" in problems(fig7(simulation={"firmware": firmware}))


@pytest.mark.parametrize(("firmware", "expected"), [("2.1", (2, 1)), (3, (3, 0)), (3.0, (3, 0))])
def test_firmware_versions_as_written(firmware, expected):
    config = parse_config(fig7(simulation={"firmware": firmware}), "s.yaml", require_simulation=True)
    assert config.simulation.firmware == expected


def test_a_number_too_large_for_a_float_is_refused_not_an_overflow():
    assert "arena.x_max: expected a finite number, got 1000000" in problems(fig7(arena={"x_max": 10**400}))


def test_a_section_that_is_not_a_mapping_is_refused():
    text = problems(fig7(controller=0, safety=[1]))
    assert "controller: expected a mapping, got 0" in text and "safety: expected a mapping, got [1]" in text


def test_camera_values_with_unit_slips_are_refused():
    camera = {"latency": 30, "synthetic": {"width": 100_000}, "marker_size": 70, "robot_marker_height": -0.07}
    text = problems(fig7(camera=camera))
    assert "camera.latency: expected a number from 0 to 1 (s), got 30; seconds, not milliseconds" in text, text
    assert "camera.marker_size: expected a number from 0.01 to 0.5 (m), got 70; metres, not millimetres" in text, text
    assert "camera.robot_marker_height: expected a number from 0 to 1 (m), got -0.07" in text, text
    # a value too large that no unit slip explains gets no hint: 0.7 m is not millimetres
    plain = problems(fig7(camera={"marker_size": 0.7}))
    assert plain.endswith("camera.marker_size: expected a number from 0.01 to 0.5 (m), got 0.7"), plain
    assert "camera.synthetic.width: expected an integer >= 64 and <= 8192, got 100000" in text, text


def test_trajectory_keys_are_checked_for_their_type():
    text = problems(fig7(trajectory={"radius": 0.5}))
    assert "trajectory.radius: not used by a line trajectory (it uses start, heading)" in text
    circle = {"type": "circle", "center": [1.6, 1.0], "radius": 0.6, "speed": 0.04, "clockwise": "false"}
    assert "trajectory.clockwise: expected true or false, got 'false'" in problems(fig7(trajectory=circle))


@pytest.mark.parametrize(
    ("changes", "expected"),
    [
        ({"trajectory": {"speed": 0.2}}, "trajectory.speed: expected less than controller.v_max (0.15 m/s)"),
        ({"controller": {"k1": 50.0}, "control_period": 0.05}, "controller.k1: expected k1 · control_period < 2"),
        ({"controller": {"xi_rate": 1.0}, "control_period": 0.05}, "controller.xi_rate: expected xi_rate · control_"),
        ({"pose_source": "camera", "obstacles": []}, "camera: missing; pose_source 'camera' needs a camera section"),
    ],
)
def test_impossible_combinations_of_sections_are_refused(changes, expected):
    assert expected in problems(fig7(**changes))


def test_a_join_or_a_node_typed_in_milliseconds_is_refused_and_the_others_past_the_end_are_said():
    data = fig7()  # duration 30 s
    data["robots"][2]["start_time"] = 5000  # 5 s, typed in milliseconds
    data["formation"]["nodes"][1]["active_from"] = 30
    assert problems(data).endswith(
        "robots[2].start_time: 5000 s is not before the run's end (duration 30 s): robot 3 would never join; "
        "seconds, not milliseconds"
    )  # and only that: a node from 30 s is no slip (a run folder's config.yaml keeps a shorter --duration)
    data["robots"][2]["start_time"] = 20
    config = parse_config(data, "s.yaml", require_simulation=True)
    assert after_the_end(config, 10.0) == [
        "robots[2].start_time: 20 s is not before the run's end (duration 10 s): robot 3 would never join",
        "formation.nodes[1].active_from: 30 s is not before the run's end (duration 10 s): the node would never be "
        "active",
    ]
    assert after_the_end(config, 30.5) == []


def test_markers_must_exist_in_the_dictionary_and_be_distinct():
    data = fig7(camera={"dictionary": "DICT_4X4_50"})
    data["robots"][0]["marker"] = 60
    data["robots"][2]["marker"] = 2
    del data["robots"][1]["marker"]
    data["robots"].append({"id": "4", "priority": 4, "marker": 21})
    data["simulation"]["initial_poses"]["4"] = [2.0, 1.0, 0.0]
    text = problems(data)
    assert "robots[0].marker: expected a marker id of DICT_4X4_50 (0 to 49), got 60" in text
    assert "robots[1].marker: missing; the camera identifies robots by their marker" in text
    assert "obstacles[1].marker: marker 21 is already robots[3]'s" in text


def test_robot_geometry_typed_in_millimetres_is_refused_with_a_hint():
    text = problems(fig7(robot_geometry={"axle_track": 88.5}))
    assert "robot_geometry.axle_track: expected a number from 0.01 to 1 (m), got 88.5; metres, not centimetres" in text


def test_a_node_active_for_no_time_is_refused():
    data = fig7()
    data["formation"]["nodes"][1].update(active_from=20.0, active_until=10.0)
    assert "formation.nodes[1]: expected active_until > active_from, got 10.0 <= 20.0" in problems(data)


# --- impossible set-ups: start poses, firmware; the watch section ---------------------------------


@pytest.mark.parametrize(
    ("pose", "expected"),
    [
        (
            [1.05, 0.6, 0.0],
            "simulation.initial_poses.3: robot 3 at (1.05, 0.6) m: its body (radius 0.065 m) overlaps obstacles[0] "
            "(at (1.05, 0.55) m, radius 0.05 m) by 6.5 cm",
        ),
        ([0.05, 1.0, 0.0], "simulation.initial_poses.3: robot 3 at (0.05, 1) m: expected its body (radius 0.065 m)"),
        ([3.5, 1.0, 0.0], "inside the arena [0, 3.2] x [0, 2] m"),
        (
            [0.45, 1.5, 0.0],
            "simulation.initial_poses.3: robot 3 at (0.45, 1.5) m: its body (radius 0.065 m) overlaps robot 1's "
            "(simulation.initial_poses.1) by 8.0 cm",
        ),
    ],
    ids=["in an obstacle", "across a wall", "outside", "on another robot"],
)
def test_a_start_pose_that_cannot_be_is_refused_with_its_key_path(pose, expected):
    data = fig7()
    data["simulation"]["initial_poses"]["3"] = pose
    assert expected in problems(data)


def test_bodies_may_start_a_centimetre_apart_and_the_body_radius_is_the_geometrys():
    data = fig7()
    data["simulation"]["initial_poses"]["3"] = [0.4 + 0.13 + 0.011, 1.5, 0.0]  # 1.1 cm from robot 1, body to body
    parse_config(data, "s.yaml", require_simulation=True)
    assert "overlaps robot 1's" in problems(fig7(simulation=data["simulation"], robot_geometry={"body_radius": 0.08}))


def test_an_odometry_start_pose_is_checked_too():
    data = fig7()
    data["robots"][1]["initial_pose"] = [0.65, 1.0, 0.0]
    data["robots"][2]["initial_pose"] = [0.65, 1.1, 0.0]
    text = problems(data)
    assert "robots[1].initial_pose: robot 2 at (0.65, 1) m: its body (radius 0.065 m) overlaps obstacles[1]" in text
    assert "robots[2].initial_pose: robot 3 at (0.65, 1.1) m: its body (radius 0.065 m) overlaps robot 2's" in text


def test_a_random_placement_on_an_obstacle_is_refused_under_its_key():
    data = yaml.safe_load(default_scenario().read_text())
    data["obstacles"] = [{"x": 1.6, "y": 0.5, "radius": 0.4}]  # most of the placement region
    text = problems(data)
    assert "simulation.random_initial_poses: robot 1 at (" in text and "overlaps obstacles[0]" in text


@pytest.mark.parametrize("firmware", ["9.9", "1.0", 4])
def test_a_firmware_version_the_driver_has_no_units_for_is_refused(firmware):
    text = problems(fig7(simulation={"firmware": firmware}))
    assert (
        f"simulation.firmware: expected a firmware version the driver has units for (2.x or 3.x), got {firmware!r}"
        in (text)
    )


def test_the_watch_section_sets_when_a_robot_is_stuck_or_oscillating():
    watch = {"stuck_time": 5.0, "min_progress": 0.02, "oscillation_switches": 4, "oscillation_time": 3.0}
    config = parse_config(fig7(watch=watch | {"hold_time": 20.0}), "s.yaml", require_simulation=True)
    assert config.watch == WatchLimits(5.0, 0.02, 4, 3.0, hold_time=20.0)
    assert parse_config(fig7(), "s.yaml", require_simulation=True).watch == WatchLimits()
    text = problems(fig7(watch={"stuck_time": 10000, "oscillation_switches": 2.5, "patience": 1}))
    assert "watch.stuck_time: expected a number > 0 and <= 3600 (s), got 10000; seconds, not milliseconds" in text
    assert "watch.oscillation_switches: expected an integer >= 1 and <= 100000, got 2.5" in text
    assert "watch.patience: unknown key" in text
    text = problems(fig7(watch={"hold_time": 30000}))
    assert "watch.hold_time: expected a number > 0 and <= 3600 (s), got 30000; seconds, not milliseconds" in text
    assert "watch.hold_time: expected a number > 0" in problems(fig7(watch={"hold_time": -1}))


def test_a_huge_duration_is_checked_as_fast_as_a_short_one():
    """The structure-in-the-arena check ends where the structure stops changing, not at the duration
    (a fuzzed ``duration: 1e300`` hung the loader)."""
    started = time.perf_counter()
    text = problems(fig7(duration=1e300))  # a file's duration is bounded (4 h) before the check
    assert "duration: expected a number > 0 and <= 14400 (s), got 1e+300" in text, text
    fig7_config = parse_config(fig7(), "fig7.yaml", require_simulation=True)
    with pytest.raises(ConfigError, match=r"formation.nodes\[0\]: leaves the arena at t = 43.8 s"):
        check_duration(fig7_config, 1e300)  # found as at any duration past 44 s
    circling = yaml.safe_load((FIG7.parent / "fig6_triangle_to_diamond.yaml").read_text())
    check_duration(parse_config(circling, "fig6.yaml", require_simulation=True), 1e9)  # a lap shows it stays in
    assert time.perf_counter() - started < 1.0


def test_a_duration_or_an_arena_in_milliseconds_is_refused_as_such():
    """A newcomer's ``duration: 40000`` ran 11 hours without a word, and an arena of 3200 x 2000
    (millimetres) turned the safety's arena check off."""
    text = problems(fig7(duration=40000, arena={"x_min": 0, "x_max": 3200, "y_min": 0, "y_max": 2000}))
    assert "duration: expected a number > 0 and <= 14400 (s), got 40000; seconds, not milliseconds" in text, text
    assert "arena (x_max - x_min): expected a number > 0 and <= 50 (m), got 3200.0; metres, not" in text, text
    assert "arena (y_max - y_min): expected a number > 0 and <= 50 (m), got 2000.0; metres, not" in text, text


def test_a_marker_worn_by_two_emulated_robots_is_refused_as_a_file_problem():
    """``simulation.markers: {2: 1}`` passed the loader, then the rehearsal died with a traceback."""
    robots = [{**robot, "marker": k + 1} for k, robot in enumerate(fig7()["robots"])]
    text = problems(fig7(robots=robots, pose_source="camera", simulation={**fig7()["simulation"], "markers": {"2": 1}}))
    assert "simulation.markers: marker 1 is worn by robots 1, 2 in the emulated world; each wears its own" in text


def test_a_lab_file_whose_robots_have_initial_poses_runs_on_the_mock_as_it_is():
    """Re-tracking a lab run (``--mock --config RUN/config.yaml --camera-source RUN/run.mcap``) asked for
    a simulation section and then for simulation.initial_poses, though every robot had its
    initial_pose (README: the world puts robots at simulation.initial_poses, else at initial_pose)."""
    from hil.labs import table

    lab = table(pose_source="odometry")
    config = parse_config(lab, "lab.yaml", require_simulation=True)
    assert config.simulation is not None
    assert config.simulation.initial_poses == {r["id"]: tuple(r["initial_pose"]) for r in lab["robots"]}
    staged = parse_config({**lab, "simulation": {"initial_poses": {"1": [0.5, 0.3, 0.0]}}}, "lab.yaml")
    assert staged.simulation is not None and staged.simulation.initial_poses["1"] == (0.5, 0.3, 0.0)
    assert staged.simulation.initial_poses["2"] == (0.3, 0.9, 0.0)  # the others at their own
    del lab["robots"][1]["initial_pose"]
    text = problems(lab)
    assert "simulation: missing (a scenario is a configuration plus its simulation section; or give every" in text
