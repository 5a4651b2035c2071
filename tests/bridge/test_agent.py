"""One robot's agent (Fig. 2): pinned outputs of a short run, and the robots-as-obstacles rules."""

from __future__ import annotations

import dataclasses
import math

import pytest

from bridge.control.agent import AgentOutput, PerceivedRobot, RobotAgent
from bridge.control.avoidance import Circle
from bridge.control.formation import Formation, LinePath, Node, Trajectory
from bridge.control.params import ControllerParams

P = ControllerParams()
DT = 0.02

# Two robots, perfect unicycle kinematics, nodes 0.3 m ahead of and left of a target moving along +x
# at v_T = 0.042 m/s, one obstacle between robot 1 and its node. Every output of each step where a
# robot's mode, obstacle or node changes, and of the last step: robot 1 avoids the obstacle in both
# phases; robot 2 avoids the obstacle (once by a hard override on the cluster of the obstacle and
# robot 1, merged, until the hard override looked at single bodies only: docs/controller.md §13.3;
# it is back on its node's way at step 132 instead of 364). Values are pinned to 1e-9: any change in
# the controller's arithmetic shows, last-bit differences between math libraries do not.
PINNED = {
    ("1", 0): AgentOutput(
        v=0.14344988990754876,
        omega=1.1875731094339266,
        mode="attract",
        node=1,
        node_x=1.8369701987210297e-17,
        node_y=0.3,
        obstacle="",
        d=0.5830951894845301,
        lyapunov=0.07835166056947583,
    ),
    ("1", 124): AgentOutput(
        v=0.056503367910047286,
        omega=3.1524662619198356,
        mode="avoid-attractive",
        node=1,
        node_x=0.10416000000000002,
        node_y=0.3,
        obstacle="obstacle 1",
        d=0.3082580193685442,
        lyapunov=0.5521135295857122,
    ),
    ("1", 163): AgentOutput(
        v=0.1386227126416149,
        omega=0.3124357867259202,
        mode="avoid-repulsive",
        node=1,
        node_x=0.13692000000000004,
        node_y=0.3,
        obstacle="obstacle 1",
        d=0.2705627267145153,
        lyapunov=0.0054231178237247055,
    ),
    ("1", 194): AgentOutput(
        v=0.13463689771736867,
        omega=-1.386736774748731,
        mode="attract",
        node=1,
        node_x=0.16296000000000002,
        node_y=0.3,
        obstacle="",
        d=0.22372044286754927,
        lyapunov=0.10683549346891735,
    ),
    ("1", 599): AgentOutput(
        v=0.04372698365766252,
        omega=1.2425221518087499e-05,
        mode="attract",
        node=1,
        node_x=0.50316,
        node_y=0.3,
        obstacle="",
        d=0.012696384674741072,
        lyapunov=1.811538505036527e-16,
    ),
    ("2", 0): AgentOutput(
        v=0.15,
        omega=-0.11429469110776908,
        mode="attract",
        node=0,
        node_x=0.3,
        node_y=0.0,
        obstacle="",
        d=0.6708203932499369,
        lyapunov=0.0007257375786344638,
    ),
    ("2", 77): AgentOutput(
        v=2.7755575615628914e-17,
        omega=4.429378531073446,
        mode="avoid-repulsive",
        node=0,
        node_x=0.36468,
        node_y=0.0,
        obstacle="obstacle 1",
        d=0.4996966318406442,
        lyapunov=1.7917492693924704,
    ),
    ("2", 132): AgentOutput(
        v=0.08581932617599212,
        omega=-2.489958730486054,
        mode="attract",
        node=0,
        node_x=0.41088,
        node_y=0.0,
        obstacle="",
        d=0.5033341539186513,
        lyapunov=0.3444385821957623,
    ),
    ("2", 599): AgentOutput(
        v=0.04368490864293996,
        omega=0.010776044401568043,
        mode="attract",
        node=0,
        node_x=0.8031600000000001,
        node_y=0.0,
        obstacle="",
        d=0.012539530437964368,
        lyapunov=4.125280994104221e-11,
    ),
}


def run_two_robots(steps: int = 600) -> tuple[dict[str, list[AgentOutput]], list[RobotAgent]]:
    formation = Formation(Trajectory(LinePath(0.0, 0.0, 0.0), 0.042), (Node(0, 0.3, 0.0), Node(1, 0.3, math.pi / 2)))
    obstacles = [Circle("obstacle 1", 0.0, 0.12, 0.05)]
    agents = [RobotAgent("1", 1, P, wheel_max=0.196, period=DT), RobotAgent("2", 2, P, wheel_max=0.196, period=DT)]
    poses = {"1": (-0.5, 0.0, 0.0), "2": (-0.3, 0.3, -0.3)}
    history: dict[str, list[AgentOutput]] = {"1": [], "2": []}
    for k in range(steps):
        nodes = formation.active_nodes(k * DT)
        claims = [a.claim(poses[a.robot_id][0], poses[a.robot_id][1], nodes) for a in agents]
        outputs = {}
        for a in agents:
            others = [PerceivedRobot(o.robot_id, *poses[o.robot_id][:2], o.priority) for o in agents if o is not a]
            outputs[a.robot_id] = a.step(poses[a.robot_id], nodes, obstacles, others, claims)
        for robot_id, out in outputs.items():
            x, y, theta = poses[robot_id]
            poses[robot_id] = (
                x + out.v * DT * math.cos(theta),
                y + out.v * DT * math.sin(theta),
                theta + out.omega * DT,
            )
            history[robot_id].append(out)
    return history, agents


def test_pinned_outputs_of_two_robots_passing_an_obstacle():
    history, agents = run_two_robots()
    changes = {}
    for robot_id, outputs in history.items():
        previous = None
        for k, out in enumerate(outputs):
            if (out.mode, out.obstacle, out.node) != previous or k == len(outputs) - 1:
                changes[(robot_id, k)] = out
                previous = (out.mode, out.obstacle, out.node)
    assert sorted(changes) == sorted(PINNED)
    for key, expected in PINNED.items():
        out = changes[key]
        assert (out.mode, out.node, out.obstacle) == (expected.mode, expected.node, expected.obstacle), key
        for name in ("v", "omega", "node_x", "node_y", "d", "lyapunov"):
            pinned = getattr(expected, name)
            assert getattr(out, name) == pytest.approx(pinned, rel=1e-9, abs=1e-12), (key, name)
    assert [a.switches for a in agents] == [2, 2]


def test_a_robot_without_a_node_stops_when_parking_is_off():
    formation = Formation(Trajectory(LinePath(0.0, 0.0, 0.0), 0.042), (Node(0, 0.3, 0.0),))
    nodes = formation.active_nodes(0.0)
    unparked = dataclasses.replace(P, parking=False)  # parking: tests/bridge/test_control_robustness.py
    first, second = (RobotAgent(str(i), i, unparked, wheel_max=0.196, period=DT) for i in (1, 2))
    claims = [first.claim(0.0, 0.5, nodes), second.claim(0.3, 0.1, nodes)]
    out = second.step((0.3, 0.1, 0.0), nodes, [], [], claims)
    assert (out.v, out.omega, out.mode, out.node, out.obstacle, out.lyapunov) == (0.0, 0.0, "stopped", None, "", 0.0)
    assert math.isnan(out.node_x) and math.isnan(out.node_y) and math.isnan(out.d)
    assert first.step((0.0, 0.5, 0.0), nodes, [], [], claims).node == 0  # the higher priority takes the node
    assert second.switches == 0


def one_step_near(other_priority: int, gap: float, params: ControllerParams = P) -> AgentOutput:
    """Robot "me" (priority 2) at the origin heading +x toward its node 0.5 m ahead; robot "other" ``gap`` m ahead."""
    formation = Formation(Trajectory(LinePath(0.2, 0.0, 0.0), 0.0), (Node(0, 0.3, 0.0),))
    nodes = formation.active_nodes(0.0)
    agent = RobotAgent("me", 2, params, wheel_max=0.196, period=DT)
    other = PerceivedRobot("other", gap, 0.0, other_priority)
    return agent.step((0.0, 0.0, 0.0), nodes, [], [other], [agent.claim(0.0, 0.0, nodes)])


# R_I of a robot is 2 R_r + Δ = 0.17 m, the hard override acts inside 2 R_r + Δ/2 = 0.15 m
@pytest.mark.parametrize(
    ("other_priority", "gap", "mode"),
    [
        (1, 0.16, "avoid-attractive"),  # a higher-priority robot is avoided like an obstacle
        (3, 0.16, "attract"),  # a lower-priority one is not, by the limit cycle
        (3, 0.14, "avoid-repulsive"),  # but by the hard override when the bodies are about to touch
        (1, 0.14, "avoid-repulsive"),
        (1, 0.18, "attract"),  # outside the influence circle
    ],
)
def test_other_robots_are_avoided_by_priority(other_priority, gap, mode):
    out = one_step_near(other_priority, gap)
    assert out.mode == mode
    assert out.obstacle == ("" if mode == "attract" else "robot other")


def test_without_avoid_robots_other_robots_are_not_perceived():
    assert one_step_near(1, 0.14, ControllerParams(avoid_robots=False)).mode == "attract"
