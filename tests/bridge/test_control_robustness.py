"""The controller's departures from the paper for the failure classes of issue 10, at agent and
safety level: pure, closed loop on an ideal unicycle (docs/controller.md §13)."""

from __future__ import annotations

import itertools
import math

from bridge.control.agent import RobotAgent
from bridge.control.assignment import Claim
from bridge.control.avoidance import Circle, exit_point, node_unreachable
from bridge.control.formation import TargetState
from bridge.control.params import ControllerParams
from bridge.control.pose import Pose
from bridge.safety import Arena, SafetyLimits, SafetySupervisor

PARAMS = ControllerParams()
PERIOD = 0.02
WHEEL_MAX = 0.3


def agent(robot_id: str = "1", priority: int = 1) -> RobotAgent:
    return RobotAgent(robot_id, priority, PARAMS, wheel_max=WHEEL_MAX, period=PERIOD)


def claims_for(
    agents: dict[str, RobotAgent], poses: dict[str, list[float]], nodes: dict[int, TargetState]
) -> list[Claim]:
    return [a.claim(poses[rid][0], poses[rid][1], nodes) for rid, a in agents.items()]


def move(pose: list[float], v: float, omega: float) -> None:
    """One period of an ideal unicycle."""
    pose[0] += v * PERIOD * math.cos(pose[2])
    pose[1] += v * PERIOD * math.sin(pose[2])
    pose[2] = math.remainder(pose[2] + omega * PERIOD, math.tau)


# --------------------------------------------------------------------------- safety: turn in place


def supervisor(obstacles: list[Circle]) -> SafetySupervisor:
    return SafetySupervisor(SafetyLimits(), Arena(0.0, 3.0, 0.0, 3.0), 0.065, obstacles)


def test_a_robot_next_to_an_obstacle_may_turn_in_place_but_not_close_the_gap():
    obstacle = Circle("obstacle 0", 1.0, 1.0, 0.03)
    safety = supervisor([obstacle])
    facing = Pose(1.0 - 0.03 - 0.065 - 0.002, 1.0, 0.0, 0.0)  # 2 mm from it, facing it
    decision = safety.decide("1", facing, 0.0, 0.1, 2.0, [], PERIOD)
    assert (decision.v, decision.omega, decision.stopped) == (0.0, 2.0, False)
    assert "obstacle body" in decision.reason
    away = Pose(facing.x, facing.y, math.pi, 0.0)
    assert safety.decide("1", away, 0.0, 0.1, 2.0, [], PERIOD) == (0.1, 2.0, "", False)


def test_a_robot_outside_the_arena_may_turn_in_place():
    safety = supervisor([])
    out = Pose(0.05, 1.0, math.pi, 0.0)  # its body 1.5 cm over the wall, facing out
    decision = safety.decide("1", out, 0.0, 0.1, -1.0, [], PERIOD)
    assert (decision.v, decision.omega, decision.stopped) == (0.0, -1.0, False)


def test_a_stale_pose_still_stops_the_robot():
    decision = supervisor([]).decide("1", Pose(1.0, 1.0, 0.0, -1.0), 0.0, 0.1, 1.0, [], PERIOD)
    assert decision.stopped and (decision.v, decision.omega) == (0.0, 0.0)


# --------------------------------------------------------------------------- a node through an obstacle


def follow_through(speed: float, stop_time: float, duration: float) -> tuple[list[float], list[str], list[float]]:
    """A lone robot on a node that runs along y = 1 m through a 3 cm obstacle at (1, 1) at
    ``speed`` (m/s) until ``stop_time`` (s): the robot's body gaps (m), modes, and final pose."""
    obstacle = Circle("obstacle 0", 1.0, 1.0, 0.03)
    robot = agent()
    pose = [0.5, 1.0, 0.0]
    gaps, modes = [], []
    for k in range(int(duration / PERIOD)):
        t = k * PERIOD
        node = TargetState(0.5 + speed * min(t, stop_time), 1.0, 0.0, speed if t < stop_time else 0.0, 0.0)
        nodes = {0: node}
        out = robot.step(tuple(pose), nodes, [obstacle], [], claims_for({"1": robot}, {"1": pose}, nodes))
        modes.append(out.mode)
        move(pose, out.v, out.omega)
        gaps.append(math.hypot(pose[0] - 1.0, pose[1] - 1.0) - 0.03 - PARAMS.robot_radius)
    return gaps, modes, [*pose, node.x, node.y]


def switches(modes: list[str]) -> int:
    return sum(1 for a, b in itertools.pairwise(modes) if a != b)


def test_a_node_that_stops_inside_an_obstacle_is_held_at_r_i():
    """Main shrank the circle onto the obstacle and chattered in and out of avoidance (21 switches
    in 30 s, ending 2.9 cm from the body in avoid-repulsive); now the robot holds the orbit."""
    gaps, modes, _ = follow_through(0.04, 12.5, 30.0)  # the node stops 0 cm from the obstacle's centre
    assert switches(modes) <= 2
    assert set(modes[-500:]) == {"avoid-hold"}
    assert all(abs(gap - PARAMS.delta) < 0.003 for gap in gaps[-250:])  # on R_I = R_O + R_r + delta


def test_a_node_passing_through_an_obstacle_is_held_then_rejoined():
    """At 4 cm/s main switched 8 times; now the robot waits where the node comes out and rejoins it."""
    gaps, modes, (x, y, _, node_x, node_y) = follow_through(0.04, math.inf, 25.0)
    assert "avoid-hold" in modes and switches(modes) <= 4
    assert min(gaps) >= 0.01
    assert math.hypot(x - node_x, y - node_y) < 0.02


def test_the_exit_point_is_where_the_node_leaves_the_unreachable_disc():
    circle = Circle("o", 0.0, 0.0, 0.03)
    node = TargetState(-0.05, 0.0, 0.0, 0.04, 0.0)
    assert node_unreachable(circle, node.x, node.y, PARAMS)
    x, y = exit_point(circle, node, PARAMS)
    assert math.isclose(x, 0.03 + PARAMS.robot_radius + PARAMS.unreachable_margin) and y == 0.0
