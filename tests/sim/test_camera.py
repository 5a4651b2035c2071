"""sim.camera.SyntheticCamera as a frame source: read() renders the world as it is now."""

from __future__ import annotations

import numpy as np
import pytest

import sim
from khepera import VirtualClock
from sim.camera import CameraFault, SyntheticCamera
from tracker.camera import CameraModel, Intrinsics, look_down_pose
from tracker.detect import MarkerDetector
from tracker.markers import MarkerSpec
from tracker.pipeline import MarkerTracker
from tracker.sources import FrameSource
from tracker.tracks import Tracker

K = np.array([[600.0, 0, 319.5], [0, 600.0, 239.5], [0, 0, 1]])
CAMERA = CameraModel(Intrinsics(K, np.zeros(5), 640, 480), *look_down_pose(0.5, 0.4, 1.5))
SPECS = {1: MarkerSpec(1, "robot", 0.1, 0.07, name="1")}


def driving_world() -> sim.World:
    """A robot at (0.3, 0.4) driving along x at 0.1 m/s."""
    world = sim.World(VirtualClock(), physics_dt=0.01)
    robot = world.add_robot("1", 0.3, 0.4, 0.0)
    for wheel in robot.firmware.wheels:
        wheel.mode = "open_loop"
        wheel.speed = wheel.setpoint = 0.1 * 218720
    return world


def test_read_integrates_the_world_before_rendering_and_stamps_on_its_clock():
    world = driving_world()
    camera = SyntheticCamera(world, CAMERA, SPECS, "DICT_4X4_50", seed=1)
    assert isinstance(camera, FrameSource)
    tracker = MarkerTracker(CAMERA, SPECS, MarkerDetector("DICT_4X4_50"), Tracker())
    world.clock.advance(1.0)  # nobody else brings the world up to date
    frame = camera.read()
    assert frame is not None and frame.stamp == 1.0 and world.time == pytest.approx(1.0)
    [(x, y, _)] = tracker.process(frame.image, frame.stamp)[1]
    assert (x, y) == pytest.approx((0.4, 0.4), abs=0.002)


def test_read_is_none_while_frames_drop_and_once_closed():
    world = driving_world()
    fault = CameraFault("drop", start=0.5, stop=1.0)
    with SyntheticCamera(world, CAMERA, SPECS, "DICT_4X4_50", faults=(fault,)) as camera:
        world.clock.advance(0.6)
        assert camera.read() is None
        world.clock.advance(0.5)
        assert camera.read() is not None
    assert camera.read() is None
    camera.close()


def test_developing_only_what_moves_gives_the_whole_frame():
    """Frame by frame, robots driving over an obstacle's marker and a floor reference, a duplicated and an
    occluded marker, with lens distortion: the frame developed around what moves is the frame developed
    whole, pixel for pixel (every pixel goes through the same operations in the same order)."""
    world = sim.World(VirtualClock(), physics_dt=0.01)
    for robot_id, (x, y, theta, left, right) in {
        "1": (0.2, 0.4, 0.0, 0.12, 0.12),
        "2": (0.75, 0.2, 2.0, 0.05, 0.09),
        "3": (0.5, 0.6, -1.0, 0.0, 0.0),  # standing still
    }.items():
        robot = world.add_robot(robot_id, x, y, theta)
        for wheel, speed in zip(robot.firmware.wheels, (left, right), strict=True):
            wheel.mode = "open_loop"
            wheel.speed = wheel.setpoint = speed * 218720
    world.add_obstacle(0.45, 0.4, 0.05, name="post")
    specs = {
        1: MarkerSpec(1, "robot", 0.06, 0.07, name="1"),
        2: MarkerSpec(2, "robot", 0.06, 0.07, name="2"),
        3: MarkerSpec(3, "robot", 0.06, 0.07, name="3"),
        20: MarkerSpec(20, "obstacle", 0.05, 0.1, name="post"),
        30: MarkerSpec(30, "reference", 0.05, 0.0, position=(0.6, 0.4)),
    }
    faults = (CameraFault("duplicate", 0.3, 0.6, marker=1, x=0.3, y=0.2), CameraFault("occlude", 0.5, 0.8, marker=2))
    distorted = CameraModel(Intrinsics(K, np.array([-0.2, 0.05, 0, 0, 0]), 640, 480), *look_down_pose(0.5, 0.4, 1.5))
    moving = SyntheticCamera(world, distorted, specs, "DICT_4X4_50", seed=4, faults=faults)
    whole = SyntheticCamera(world, distorted, specs, "DICT_4X4_50", seed=4, faults=faults)
    for _ in range(25):
        world.clock.advance(0.04)
        world.sync()
        frame, stamp = moving.render()
        expected, _ = whole.render(whole=True)
        assert np.array_equal(frame, expected), f"t={stamp:.2f} s: {np.count_nonzero(frame != expected)} pixels differ"
