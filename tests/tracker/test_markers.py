"""tracker.markers.marker_table: the one builder of the marker table, and the CLI's use of it."""

from __future__ import annotations

import pytest

from tracker.calibration import platform_markers
from tracker.errors import TrackerError
from tracker.markers import MarkerSpec, marker_table


def test_marker_table_names_robots_and_obstacles():
    specs = marker_table(
        {"alpha": 3, "beta": 4},
        {"post": (10, 0.05)},
        size=0.07,
        robot_height=0.08,
        obstacle_height=0.12,
    )
    assert specs == {
        3: MarkerSpec(3, "robot", 0.07, 0.08, name="alpha"),
        4: MarkerSpec(4, "robot", 0.07, 0.08, name="beta"),
        10: MarkerSpec(10, "obstacle", 0.07, 0.12, name="post", radius=0.05),
    }


def test_marker_table_refuses_one_id_for_two_things():
    with pytest.raises(TrackerError, match=r"marker 3 is given to robot 'alpha' and to obstacle 'post'"):
        marker_table({"alpha": 3}, {"post": (3, 0.05)}, size=0.07, robot_height=0.07, obstacle_height=0.1)
    with pytest.raises(TrackerError, match=r"marker 3 is given to robot 'alpha' and to robot 'beta'"):
        marker_table({"alpha": 3, "beta": 3}, {}, size=0.07, robot_height=0.07, obstacle_height=0.1)


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"size": 0.0}, "size must be > 0 m"),
        ({"robot_height": -0.1}, "robot_height must be >= 0 m"),
        ({"obstacle_height": float("nan")}, "obstacle_height must be >= 0 m"),
    ],
)
def test_marker_table_refuses_unusable_sizes(options, message):
    arguments = {"size": 0.07, "robot_height": 0.07, "obstacle_height": 0.1} | options
    with pytest.raises(TrackerError, match=message):
        marker_table({"alpha": 1}, {"post": (2, 0.05)}, **arguments)


def test_platform_markers_reads_a_configuration_through_the_one_builder():
    data = {
        "robots": [{"id": "r1", "marker": 1}, {"id": "r2"}, {"marker": 2}],
        "obstacles": [{"marker": 20, "radius": 0.1}, {"radius": 0.2}],
        "camera": {"marker_size": 0.05, "robot_marker_height": 0.06, "dictionary": "DICT_5X5_50"},
    }
    specs, dictionary, size = platform_markers(data, "lab.yaml")
    assert (dictionary, size) == ("DICT_5X5_50", 0.05)
    assert specs == marker_table(
        {"r1": 1, "2": 2}, {"obstacle 0": (20, 0.1)}, size=0.05, robot_height=0.06, obstacle_height=0.10
    )


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"robots": [{"id": "a", "marker": "one"}]}, r"lab\.yaml: robots\[0\]\.marker: expected a marker id"),
        ({"obstacles": [{"marker": 4, "radius": "big"}]}, r"lab\.yaml: obstacles\[0\]\.radius: expected the radius"),
        ({"camera": {"marker_size": "7 cm"}, "robots": []}, r"lab\.yaml: camera\.marker_size: expected metres"),
        ({"camera": [1]}, r"lab\.yaml: camera: expected a mapping"),
        (
            {"robots": [{"id": "a", "marker": 4}], "obstacles": [{"marker": 4, "radius": 0.1}]},
            r"lab\.yaml: marker 4 is given to robot 'a' and to obstacle 'obstacle 0'",
        ),
    ],
)
def test_platform_markers_names_the_file_and_field_of_bad_input(data, message):
    with pytest.raises(TrackerError, match=message):
        platform_markers(data, "lab.yaml")
