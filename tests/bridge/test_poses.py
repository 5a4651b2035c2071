"""bridge.poses: odometry from the encoders against the emulator's ground truth, and camera-like noise."""

from __future__ import annotations

import math

import pytest

from bridge.poses import OdometryPoses, TruthPoses
from tests.helpers import open_robot


def test_odometry_follows_the_true_pose(world):
    world.add_robot("1", 0.5, 0.2, 0.3)
    with open_robot(world, "1") as driver:
        odometry = OdometryPoses({"1": driver}, {"1": (0.5, 0.2, 0.3)}, driver.geometry)
        for k in range(250):  # 5 s of an arc
            world.clock.advance(0.02)
            world.sync()
            driver.set_velocity(0.08, 0.4)
            estimate = odometry.poses(k * 0.02)["1"]
        truth = world.robot("1").pose
        assert estimate[0] == pytest.approx(truth.x, abs=2e-3)
        assert estimate[1] == pytest.approx(truth.y, abs=2e-3)
        assert math.cos(estimate[2] - truth.theta) > math.cos(0.01)


def test_truth_noise_is_bounded_and_seeded(world):
    world.add_robot("1", 1.0, 1.0, 0.0)
    a, b = TruthPoses(world, 0.002, 0.0087, seed=3), TruthPoses(world, 0.002, 0.0087, seed=3)
    samples = [a.poses(0.0)["1"] for _ in range(500)]
    assert samples[:5] == [b.poses(0.0)["1"] for _ in range(5)]
    bound = 0.002 + 1e-12
    assert all(abs(x - 1.0) <= bound and abs(y - 1.0) <= bound and abs(t) <= 0.0087 for x, y, t in samples)
    assert max(abs(x - 1.0) for x, _, _ in samples) > 0.001
