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
