"""tracker: camera model, conventions, camera_info files, tracks, and the pipeline on rendered frames."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import sim
from hil.small_camera import small_marker_camera
from khepera import VirtualClock
from khepera.units import wrap_angle
from sim.camera import SyntheticCamera
from tracker.camera import CameraModel, Intrinsics, look_down_pose, marker_corners, marker_pose
from tracker.detect import MarkerDetector, threshold_window
from tracker.errors import TrackerError
from tracker.markers import MarkerSpec, get_dictionary
from tracker.pipeline import MarkerTracker, expected_marker_pixels
from tracker.tracks import Tracker

K = np.array([[1150.0, 0, 639.5], [0, 1150.0, 479.5], [0, 0, 1]])
D = np.array([-0.25, 0.08, 0.0, 0.0, 0.0])
CAMERA = CameraModel(Intrinsics(K, D, 1280, 960), *look_down_pose(1.0, 0.75, 2.0))


def test_reference_marker_corners_follow_the_issue_convention():
    s = 0.1
    corners = marker_corners(2.0, 1.5, 0.0, s)
    assert corners == pytest.approx(np.array([[1.95, 1.55], [2.05, 1.55], [2.05, 1.45], [1.95, 1.45]]))
    assert marker_pose(corners) == pytest.approx((2.0, 1.5, 0.0))


@given(st.floats(0.2, 1.8), st.floats(0.2, 1.3), st.floats(-math.pi, math.pi), st.floats(0.0, 0.3))
def test_pixels_to_plane_inverts_projection_at_any_height(x, y, theta, height):
    corners = marker_corners(x, y, theta, 0.05)
    pixels = CAMERA.project(np.column_stack([corners, np.full(4, height)]))
    back = CAMERA.pixels_to_plane(pixels, height)
    assert back == pytest.approx(corners, abs=1e-5)  # undistortion is iterative: 10 µm at the corners
    px, py, ptheta = marker_pose(back)
    assert (px, py) == pytest.approx((x, y), abs=1e-5)
    assert math.cos(ptheta - theta) == pytest.approx(1.0, abs=1e-7)


def test_ignoring_the_marker_height_costs_centimetres():
    pixels = CAMERA.project(np.array([[1.8, 1.3, 0.1]]))
    assert np.hypot(*(CAMERA.pixels_to_plane(pixels, 0.0)[0] - [1.8, 1.3])) > 0.03


def test_camera_info_round_trip_and_errors(tmp_path):
    path = tmp_path / "camera.yaml"
    CAMERA.intrinsics.save(path)
    loaded = Intrinsics.load(path)
    assert loaded.camera_matrix == pytest.approx(K) and loaded.distortion == pytest.approx(D)
    assert "distortion_coefficients" in path.read_text() and "image_width: 1280" in path.read_text()
    path.write_text("image_width: 640\nimage_height: 480\n")
    with pytest.raises(TrackerError, match=r"camera\.yaml: camera_info field 'camera_matrix' is missing"):
        Intrinsics.load(path)
    with pytest.raises(TrackerError, match="cannot read"):
        Intrinsics.load(tmp_path / "none.yaml")


def test_unknown_dictionary_and_refinement_are_named():
    with pytest.raises(TrackerError, match="unknown marker dictionary 'DICT_9X9'"):
        get_dictionary("DICT_9X9")
    with pytest.raises(TrackerError, match="unknown corner refinement 'best'"):
        MarkerDetector(refinement="best")
    assert get_dictionary("DICT_APRILTAG_36h11").markerSize == 6
    assert threshold_window(28) == 7 and threshold_window(200) == 23 and threshold_window(4) == 5


def rendered_world(seed=1, dictionary="DICT_4X4_50"):
    world = sim.World(VirtualClock())
    rng = np.random.default_rng(seed)
    specs = {}
    for i in range(6):
        world.add_robot(str(i), 0.25 + 0.3 * i, 0.3 + 0.15 * (i % 3) + rng.uniform(0, 0.1), rng.uniform(-3, 3))
        specs[i] = MarkerSpec(i, "robot", 0.05, 0.1, name=str(i))
    world.add_obstacle(1.2, 1.2, 0.05)
    specs[20] = MarkerSpec(20, "obstacle", 0.05, 0.12, name="obstacle 0", radius=0.05)
    return world, specs, SyntheticCamera(world, CAMERA, specs, dictionary, seed=seed)


@pytest.mark.parametrize("dictionary", ["DICT_4X4_50", "DICT_APRILTAG_36h11"])
def test_pipeline_locates_every_marker_within_a_millimetre(dictionary):
    world, specs, camera = rendered_world(dictionary=dictionary)
    detector = MarkerDetector(dictionary, marker_pixels=expected_marker_pixels(CAMERA, specs), allowed_ids=specs)
    pipeline = MarkerTracker(CAMERA, specs, detector, Tracker())
    frame, stamp = camera.render()
    observed = pipeline.process(frame, stamp)
    assert set(observed) == set(specs)
    for marker_id, [(x, y, theta)] in observed.items():
        if specs[marker_id].kind == "robot":
            truth = world.robot(str(marker_id)).pose
            assert math.hypot(x - truth.x, y - truth.y) < 0.001
            assert abs(wrap_angle(theta - truth.theta)) < math.radians(1)
        else:
            assert math.hypot(x - 1.2, y - 1.2) < 0.001


def test_tracks_age_from_capture_time_and_predict():
    tracker = Tracker(max_speed=0.5, lost_after=0.2)
    for k in range(5):
        tracker.update({1: [(0.1 * 0.04 * k, 0.0, 0.0)]}, stamp=0.04 * k)
    track = tracker.tracks[1]
    assert track.age(0.2) == pytest.approx(0.04)
    assert track.vx == pytest.approx(0.1, rel=0.05)
    assert tracker.predicted(0.2)[1][0] == pytest.approx(0.1 * 0.2, abs=1e-3)
    assert tracker.live(0.5) == {}  # lost


def test_outliers_and_duplicates_are_rejected():
    tracker = Tracker(max_speed=0.5)
    tracker.update({1: [(0.0, 0.0, 0.0)]}, 0.0)
    tracker.update({1: [(0.5, 0.0, 0.0)]}, 0.04)  # 12.5 m/s: impossible
    assert tracker.tracks[1].x == 0.0 and tracker.outliers == 1
    tracker.update({1: [(0.9, 0.9, 0.0), (0.004, 0.0, 0.0)]}, 0.08)  # the same id twice
    assert tracker.tracks[1].x == pytest.approx(0.004) and tracker.duplicates == 1
    tracker.update({2: [(1.0, 1.0, 0.0), (0.0, 1.0, 0.0)]}, 0.08)  # twice, and no track to decide
    assert 2 not in tracker.tracks


def test_a_small_marker_is_read_at_a_pose_where_four_pixels_a_cell_misread_a_bit():
    """A 0.1 m marker of a 960x720 camera over a 3.5 x 2.1 m arena is about 24 px across, 4 px a
    cell. Unwarped at OpenCV's default 4 px a cell, its ignored cell margin truncates to 0 px: at
    this pose one black cell read white, in every frame while the robot stood there, so a robot
    stopped there was never seen again (generated moving_obstacles seed 91). Read at 8 px a cell."""
    _world, camera, specs = small_marker_camera(1.1589, 1.4877, 3.0304)
    detector = MarkerDetector(allowed_ids=specs, marker_pixels=expected_marker_pixels(camera.camera, specs))
    frame, _ = camera.render()
    assert [d.marker_id for d in detector.detect(frame)] == [4]
