"""One contract for every platform: what the runtime may rely on, whatever the robots are.

Runs over :class:`bridge.mock.MockPlatform` (a scenario's emulated world on a virtual clock) and
:class:`bridge.platform.RealPlatform` on the real clock against robots served by
``khepera-sim --pty`` (the lab path: real ports, real time, wheel odometry as the pose source).
"""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import pytest
import yaml

from bridge.config import parse_config
from bridge.mock import MockPlatform
from bridge.platform import Platform, Pose, RealPlatform
from bridge.scenarios import scenario_path
from khepera import Khepera3, KheperaError, LinkClosed
from tests.helpers import start_khepera_sim, stop_process

LAB = """
control_period: 0.02
arena: {x_min: 0.0, x_max: 3.0, y_min: 0.0, y_max: 2.0}
pose_source: odometry
robots:
  - {id: "1", initial_pose: [0.5, 0.5, 0.0]}
  - {id: "2", initial_pose: [1.0, 0.5, 0.0]}
formation: {nodes: [{distance: 0.3, angle: 3.14}, {distance: 0.3, angle: 1.57}]}
trajectory: {type: line, start: [0.8, 1.0], heading: 0.0, speed: 0.02}
"""


@dataclass
class Case:
    platform: Platform
    wheels: Callable[[str], tuple[float, float]]
    """Robot id → its wheel speeds as the robot itself knows them (read without the platform)."""


def _mock() -> Iterator[Case]:
    platform = MockPlatform(parse_config(yaml.safe_load(scenario_path().read_text()), "fig6.yaml"))
    world = platform.world

    def wheels(robot_id: str) -> tuple[float, float]:
        left, right = world.robots[robot_id].firmware.wheels
        return left.setpoint, right.setpoint

    yield Case(platform, wheels)
    platform.close()


def _lab() -> Iterator[Case]:
    process, robots = start_khepera_sim("--pty", "--robots", "2")
    try:
        config = parse_config(yaml.safe_load(LAB), "lab.yaml")
        ports = {"1": robots[0][1], "2": robots[1][1]}
        platform = RealPlatform(config, ports)

        def wheels(robot_id: str) -> tuple[float, float]:
            time.sleep(0.4)  # the measured speed follows the set-point with a lag
            with Khepera3(ports[robot_id], deadman=None) as probe:
                speed = probe.read_speed()
            return float(speed.left), float(speed.right)

        yield Case(platform, wheels)
        platform.close()
    finally:
        stop_process(process)


@pytest.fixture(params=["mock", "lab"])
def case(request: pytest.FixtureRequest) -> Iterator[Case]:
    yield from (_mock() if request.param == "mock" else _lab())


def test_every_configured_robot_has_a_driver_that_answers(case):
    platform = case.platform
    assert platform.robot_ids == tuple(r.robot_id for r in platform.config.robots)
    for robot_id in platform.robot_ids:
        assert platform.driver(robot_id).version().version >= 1
        assert platform.ports[robot_id]


def test_poses_are_stamped_on_the_platform_clock_and_fresh(case):
    platform = case.platform
    poses = platform.poses()
    now = platform.now()
    assert set(poses) == set(platform.robot_ids)
    for pose in poses.values():
        assert isinstance(pose, Pose)
        assert 0.0 <= pose.age(now) < 0.1


def test_wait_until_lets_time_reach_the_target(case):
    platform = case.platform
    target = platform.now() + 0.05
    lateness = platform.wait_until(target)
    assert platform.now() >= target - 1e-9
    assert 0.0 <= lateness < 0.05
    assert platform.wait_until(platform.now() - 1.0) >= 1.0  # a deadline already past says how late it is


def test_link_lag_is_small_on_a_healthy_link(case):
    platform = case.platform
    since = platform.now()
    platform.driver("1").set_speed(0, 0)
    assert 0.0 <= platform.link_lag("1", since) < 0.05


def test_a_dropped_link_is_closed_for_that_robot_alone_and_reopens(case):
    platform = case.platform
    platform.drop("1")
    with pytest.raises(LinkClosed):
        platform.driver("1")
    platform.driver("2").stop()
    assert "2" in platform.poses()
    driver = platform.reopen("1")
    assert driver is platform.driver("1")
    driver.stop()


def test_a_job_on_a_robots_link_answers_through_its_pending(case):
    platform = case.platform
    asked = platform.submit("1", lambda: platform.driver("1").version())
    assert platform.wait_for([asked], platform.now() + 1.0)
    assert asked.result().version >= 1
    platform.drop("2")
    failed = platform.submit("2", lambda: platform.driver("2").version())
    assert platform.wait_for([failed], platform.now() + 1.0)
    assert isinstance(failed.error(), LinkClosed)  # a link failure is the pending's, not raised at submit


def test_a_closed_platform_reopens_nothing_and_stops_nothing(case):
    platform = case.platform
    platform.close()
    with pytest.raises(LinkClosed, match="closed"):
        platform.reopen("1")
    assert platform.stop_all() == {rid: False for rid in platform.robot_ids}


def test_close_stops_every_robot_and_is_idempotent(case):
    platform = case.platform
    for robot_id in platform.robot_ids:
        platform.driver(robot_id).set_speed(5000, -5000)
    platform.close()
    platform.close()
    assert platform.closed
    for robot_id in platform.robot_ids:
        assert case.wheels(robot_id) == pytest.approx((0.0, 0.0), abs=200)
    with pytest.raises(LinkClosed):
        platform.driver("1")


def test_truth_is_optional_but_stamped_where_offered(case):
    truth = case.platform.truth()
    if isinstance(case.platform, MockPlatform):
        assert truth is not None and set(truth) == set(case.platform.robot_ids)
    else:
        assert truth is None


def test_camera_view_is_none_without_a_camera(case):
    case.platform.poses()
    assert case.platform.camera_view() is None
    assert not case.platform.has_camera  # so the recording and the live view offer no image channels


def test_a_camera_platform_shows_its_newest_frame_and_the_markers_found_in_it():
    with MockPlatform(parse_config(yaml.safe_load(scenario_path().read_text()), "fig6.yaml"), camera=True) as mock:
        assert mock.has_camera and mock.camera_view() is None  # no frame read yet
        poses = mock.poses()
        view = mock.camera_view()
    assert view is not None and view.frame.stamp == pytest.approx(mock.now())
    markers = {r.marker for r in mock.config.robots}
    assert {d.marker_id for d in view.detections} == markers == set(view.observations)
    assert len(poses) == len(markers)


def test_a_port_that_fails_to_open_stops_and_closes_the_robots_already_open():
    process, robots = start_khepera_sim("--pty")
    try:
        config = parse_config(yaml.safe_load(LAB), "lab.yaml")
        with pytest.raises(KheperaError, match="/dev/no-such-robot"):
            RealPlatform(config, {"1": robots[0][1], "2": "/dev/no-such-robot"})
        with Khepera3(robots[0][1], deadman=None) as probe:  # robot 1's port was released
            assert probe.read_speed() == (0, 0)
    finally:
        stop_process(process)


def test_a_mute_link_holds_up_neither_the_other_robots_nor_their_poses_nor_their_stop(monkeypatch):
    """Robot 1's emulator is frozen (SIGSTOP): its calls hang for the driver's timeout, on its worker only."""
    import bridge.platform

    monkeypatch.setattr(bridge.platform, "STOP_WAIT", 0.3)
    processes = [start_khepera_sim("--pty") for _ in range(2)]
    mute = processes[0][0]
    try:
        config = parse_config(yaml.safe_load(LAB), "lab.yaml")
        platform = RealPlatform(config, {"1": processes[0][1][0][1], "2": processes[1][1][0][1]})
        with platform:
            os.kill(mute.pid, signal.SIGSTOP)
            started = time.monotonic()
            hung = platform.submit("1", lambda: platform.driver("1").set_speed(3000, 3000))
            answered = platform.submit("2", lambda: platform.driver("2").set_speed(3000, 3000))
            assert platform.wait_for([answered], platform.now() + 0.5) and answered.error() is None
            poses = platform.poses()
            assert time.monotonic() - started < 0.3 and not hung.done()
            assert poses["2"].age(platform.now()) < 0.1  # robot 1 keeps its last pose (older), robot 2 is read
            assert platform.stop_all() == {"1": False, "2": True}
            assert time.monotonic() - started < 1.0  # robot 1's stop waits behind its hung call, not the others
    finally:
        os.kill(mute.pid, signal.SIGCONT)
        for process, _ in processes:
            stop_process(process)
