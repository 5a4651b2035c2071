"""bridge.poses: odometry from the encoders against the emulator's ground truth, and camera-like noise."""

from __future__ import annotations

import math

import pytest
import yaml

from bridge.config import parse_config
from bridge.poses import OdometryPoses, TruthPoses
from khepera import LinkClosed
from tests.helpers import open_robot


class _Drivers:
    """The two things odometry asks of a platform: a robot's driver, and the time."""

    def __init__(self, world, drivers):
        self.world, self.drivers = world, drivers

    def driver(self, robot_id):
        driver = self.drivers[robot_id]
        if driver.closed:
            raise LinkClosed(f"robot {robot_id}: its link is closed")
        return driver

    def now(self):
        return self.world.clock.now()


def _odometry_config(*robots):
    lines = "\n".join(f"  - {{id: '{rid}', initial_pose: {list(pose)}}}" for rid, pose in robots)
    text = (
        "arena: {x_min: 0, x_max: 3, y_min: 0, y_max: 2}\npose_source: odometry\n"
        f"robots:\n{lines}\n"
        "formation: {nodes: [{distance: 0.3, angle: 0}]}\ntrajectory: {type: line, start: [1.0, 1.0], speed: 0.0}\n"
    )
    return parse_config(yaml.safe_load(text), "odometry.yaml")


def test_odometry_follows_the_true_pose(world):
    world.add_robot("1", 0.5, 0.2, 0.3)
    with open_robot(world, "1") as driver:
        odometry = OdometryPoses(_Drivers(world, {"1": driver}), _odometry_config(("1", (0.5, 0.2, 0.3))))
        for k in range(250):  # 5 s of an arc
            world.clock.advance(0.02)
            world.sync()
            driver.set_velocity(0.08, 0.4)
            estimate = odometry.poses(k * 0.02)["1"]
            assert estimate.stamp == pytest.approx(driver.clock.now())
        truth = world.robot("1").pose
        assert estimate.x == pytest.approx(truth.x, abs=2e-3)
        assert estimate.y == pytest.approx(truth.y, abs=2e-3)
        assert math.cos(estimate.theta - truth.theta) > math.cos(0.01)


def test_odometry_leaves_out_a_robot_whose_link_is_down_and_keeps_the_others(world):
    world.add_robot("1", 0.5, 0.2, 0.0)
    world.add_robot("2", 1.5, 0.2, 0.0)
    one, two = open_robot(world, "1"), open_robot(world, "2")
    odometry = OdometryPoses(
        _Drivers(world, {"1": one, "2": two}), _odometry_config(("1", (0.5, 0.2, 0)), ("2", (1.5, 0.2, 0)))
    )
    two.close()
    world.clock.advance(0.02)
    assert set(odometry.poses(0.02)) == {"1"}
    one.close()


def test_truth_noise_is_bounded_and_seeded(world):
    world.add_robot("1", 1.0, 1.0, 0.0)
    a, b = TruthPoses(world, 0.002, 0.0087, seed=3), TruthPoses(world, 0.002, 0.0087, seed=3)
    samples = [a.poses(0.0)["1"] for _ in range(500)]
    assert samples[:5] == [b.poses(0.0)["1"] for _ in range(5)]
    bound = 0.002 + 1e-12
    assert all(abs(p.x - 1.0) <= bound and abs(p.y - 1.0) <= bound and abs(p.theta) <= 0.0087 for p in samples)
    assert max(abs(p.x - 1.0) for p in samples) > 0.001
    assert all(p.stamp == world.clock.now() for p in samples)
