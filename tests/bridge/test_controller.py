"""The controller against the paper's equations and properties (eqs. 12-23, Algorithms 1-2)."""

from __future__ import annotations

import itertools
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from bridge.control.agent import RobotAgent
from bridge.control.assignment import Claim, greedy_assignment, optimal_assignment, sorted_distances
from bridge.control.attraction import attraction_setpoint
from bridge.control.avoidance import (
    CLOCKWISE,
    COUNTER_CLOCKWISE,
    SHRINK_EPSILON,
    Circle,
    influence_radius,
    select_obstacle,
)
from bridge.control.control_law import control, linear_speed
from bridge.control.formation import (
    CirclePath,
    Formation,
    LinePath,
    Node,
    PolylinePath,
    TargetState,
    Trajectory,
    node_state,
)
from bridge.control.params import ControllerParams
from khepera.units import DEFAULT_GEOMETRY, wrap_angle

P = ControllerParams()


def test_wrap_angle_range():
    assert wrap_angle(3 * math.pi) == pytest.approx(math.pi)
    assert wrap_angle(-math.pi) == pytest.approx(math.pi)
    assert wrap_angle(0.1 - 2 * math.pi) == pytest.approx(0.1)


def test_speed_law_20a():
    assert linear_speed(0.0, 0.15, 0.042, 0.1) == pytest.approx(0.042)
    assert linear_speed(10.0, 0.15, 0.042, 0.1) == pytest.approx(0.15)
    assert linear_speed(0.1, 0.15, 0.042, 0.1) == pytest.approx(0.15 - 0.108 * math.exp(-1))


@given(st.floats(0.2, 1.5), st.floats(-math.pi / 2 + 0.05, math.pi / 2 - 0.05), st.floats(-math.pi, math.pi))
def test_distance_strictly_decreases_for_an_escaping_target_eq13(d0, bearing, theta_t):
    # a robot that holds its set-point heading exactly: d must fall at every step (eq. 13)
    target = TargetState(0.0, 0.0, theta_t, 0.042, 0.0)
    x = -d0 * math.cos(theta_t + bearing)
    y = -d0 * math.sin(theta_t + bearing)
    dt, previous = 0.01, math.inf
    for step in range(200):
        node = TargetState(
            target.x + 0.042 * dt * step * math.cos(theta_t),
            target.y + 0.042 * dt * step * math.sin(theta_t),
            theta_t,
            0.042,
            0.0,
        )
        sp = attraction_setpoint(x, y, 0.0, 0.0, node, v_max=0.15, sigma=0.1, epsilon_d=1e-6)
        assert sp.d < previous or sp.d < 1e-3
        previous = sp.d
        x += sp.v * dt * math.cos(sp.theta_s)
        y += sp.v * dt * math.sin(sp.theta_s)


@given(st.floats(-math.pi / 2 + 0.01, math.pi / 2 - 0.01), st.floats(-math.pi, math.pi))
def test_setpoint_tends_to_the_target_heading_eq15(phi, theta_t):
    # escaping target: theta_T - gamma = phi in (-pi/2, pi/2); as d -> 0, b = v_T / v -> 1 and theta_S -> theta_T.
    # |theta_S - theta_T| = |phi - asin(b sin phi)| grows with |phi|, so it is at most acos(b) (phi -> pi/2)
    gamma = theta_t - phi
    errors = []
    for d in (1e-2, 1e-3, 1e-4):
        node = TargetState(d * math.cos(gamma), d * math.sin(gamma), theta_t, 0.042, 0.0)
        sp = attraction_setpoint(0.0, 0.0, theta_t, 0.042, node, v_max=0.15, sigma=0.1, epsilon_d=1e-9)
        error = abs(wrap_angle(sp.theta_s - theta_t))
        bound = math.acos(0.042 / linear_speed(d, 0.15, 0.042, 0.1))
        assert error <= bound + 1e-9, f"d = {d}: error {error} rad above {bound} rad"
        errors.append(error)
    assert all(later <= earlier + 1e-12 for earlier, later in itertools.pairwise(errors)), errors  # closer, better
    assert errors[-1] < 1e-3


def test_arcsin_argument_is_clamped_when_the_robot_is_slower_than_the_target():
    node = TargetState(1.0, 0.0, math.pi / 2, 0.3, 0.0)  # faster than v_max
    sp = attraction_setpoint(0.0, 0.0, 0.0, 0.0, node, v_max=0.15, sigma=0.1, epsilon_d=0.01)
    assert math.isfinite(sp.theta_s) and math.isfinite(sp.omega_s)


def test_analytic_omega_s_matches_a_central_difference():
    node0 = TargetState(0.5, 0.3, 0.4, 0.042, 0.0)
    theta, v, dt = 0.2, 0.12, 1e-6

    def theta_s(t):
        node = TargetState(node0.x + 0.042 * t * math.cos(0.4), node0.y + 0.042 * t * math.sin(0.4), 0.4, 0.042, 0.0)
        return attraction_setpoint(
            v * t * math.cos(theta), v * t * math.sin(theta), theta, v, node, v_max=0.15, sigma=0.1, epsilon_d=1e-6
        )

    numeric = (theta_s(dt).theta_s - theta_s(-dt).theta_s) / (2 * dt)
    assert theta_s(0).omega_s == pytest.approx(numeric, rel=1e-4, abs=1e-6)


@pytest.mark.parametrize(("y_robot", "sense"), [(0.04, CLOCKWISE), (-0.04, COUNTER_CLOCKWISE), (0.0, CLOCKWISE)])
def test_avoidance_side_by_the_sign_of_y_o(y_robot, sense):
    # target far along +x, obstacle at the origin (R_I = 0.155 m): a robot behind it on the left
    # (y_O > 0) goes clockwise, over the top, the short side
    state = select_obstacle(-0.14, y_robot, 2.0, 0.0, [Circle("o", 0.0, 0.0, 0.05)], 0.02, P)
    assert state is not None and state.sense == sense and state.phase == "attractive"


def test_no_avoidance_outside_influence_or_once_past_the_obstacle():
    obstacle = [Circle("o", 0.0, 0.0, 0.05)]
    assert select_obstacle(-0.5, 0.0, 2.0, 0.0, obstacle, 0.02, P) is None  # outside R_I
    assert select_obstacle(0.13, 0.06, 2.0, 0.0, obstacle, 0.02, P) is None  # x_O > 0: already past


def test_hard_override_inside_the_inner_margin():
    state = select_obstacle(0.08, 0.08, -2.0, -2.0, [Circle("o", 0.0, 0.0, 0.05)], 0.02, P)
    assert state is not None and state.hard and state.phase == "repulsive"


def test_influence_radius_shrinks_when_the_node_lies_inside():
    obstacle = Circle("o", 0.0, 0.0, 0.05)
    assert P.influence_radius(0.05) == pytest.approx(0.155)  # R_I = R_O + R_r + Δ
    assert influence_radius(obstacle, 1.0, 0.0, P) == pytest.approx(0.155)
    assert influence_radius(obstacle, 0.15, 0.0, P) == pytest.approx(0.15 - SHRINK_EPSILON)
    # a node within R_O + R_r + unreachable_margin is unreachable: no shrink, the robot holds R_I
    assert influence_radius(obstacle, 0.0, 0.0, P) == pytest.approx(0.155)


def test_controller_parameters_must_be_positive_numbers():
    assert ControllerParams(avoid_robots=False).avoid_robots is False  # the one switch is not a number
    with pytest.raises(ValueError, match=r"controller parameter sigma must be a positive number, got 0\.0"):
        ControllerParams(sigma=0.0)
    with pytest.raises(ValueError, match="controller parameter k1 must be a positive number, got nan"):
        ControllerParams(k1=math.nan)


def test_control_law_saturates_within_the_wheels_and_keeps_the_turn():
    command = control(math.pi / 2, 0.0, 0.0, 0.15, k1=3.0, wheel_max=0.196)
    half = DEFAULT_GEOMETRY.axle_track / 2
    for wheel in (command.v - half * command.omega, command.v + half * command.omega):
        assert abs(wheel) <= 0.196 + 1e-9, f"wheel speed {wheel} m/s"
    assert command.omega > 0
    assert command.lyapunov == pytest.approx(0.5 * (math.pi / 2) ** 2)


def run_agent(start, trajectory, obstacles, seconds=25.0, dt=0.02):
    agent = RobotAgent("1", 1, P, wheel_max=0.196, period=dt)
    formation = Formation(trajectory, (Node(0, 0.3, 0.0),))
    x, y, th = start
    history = []
    for k in range(int(seconds / dt)):
        nodes = formation.active_nodes(k * dt)
        out = agent.step((x, y, th), nodes, obstacles, [], [agent.claim(x, y, nodes)])
        history.append(out)
        x, y, th = x + out.v * dt * math.cos(th), y + out.v * dt * math.sin(th), th + out.omega * dt
    return history


def test_lyapunov_function_does_not_increase_between_switches():
    history = run_agent((-0.6, 0.2, 2.0), Trajectory(LinePath(0, 0, 0), 0.042), [Circle("o", -0.05, 0.08, 0.05)])
    modes = {h.mode for h in history}
    assert {"attract", "avoid-attractive"} <= modes
    increases = 0
    for before, after in itertools.pairwise(history):
        same = (before.mode, before.obstacle, before.node) == (after.mode, after.obstacle, after.node)
        if same and after.lyapunov > before.lyapunov + 1e-4:
            increases += 1
    assert increases <= 2  # only where saturation or an on-node transition bends the law
    assert history[-1].d < 0.02


def test_greedy_assignment_is_algorithm_1_with_hysteresis():
    nodes = {0: (0.0, 0.0), 1: (2.0, 0.0)}
    r1 = Claim("1", 1, sorted_distances((0.99, 0.0), nodes), None)
    r2 = Claim("2", 2, sorted_distances((-1.0, 0.0), nodes), None)
    assert greedy_assignment([r2, r1], 0.04) == {"1": 0, "2": 1}
    assert optimal_assignment([r1, r2]) == {"1": 1, "2": 0}  # docs/controller.md §6.4: sum 2.01 instead of 3.99
    # hysteresis: robot 1 keeps node 1 although node 0 is 2 cm closer
    keep = Claim("1", 1, sorted_distances((0.99, 0.0), nodes), 1)
    assert greedy_assignment([keep], 0.04) == {"1": 1}
    assert greedy_assignment([keep], 0.01) == {"1": 0}


def test_more_robots_than_nodes_leave_the_lowest_priority_without_a_node():
    nodes = {0: (0.0, 0.0)}
    claims = [Claim(str(i), i, sorted_distances((i, 0.0), nodes), None) for i in (1, 2)]
    assert greedy_assignment(claims, 0.04) == {"1": 0, "2": None}


def test_nodes_of_a_translating_and_a_turning_structure():
    target = TargetState(1.0, 2.0, math.pi / 2, 0.042, 0.0)
    node = node_state(target, Node(0, 0.3, -math.pi / 2))
    assert (node.x, node.y) == pytest.approx((1.3, 2.0))
    assert node.v == pytest.approx(0.042) and node.theta == pytest.approx(math.pi / 2)
    circle = Trajectory(CirclePath(0, 0, 0.6, -math.pi / 2), 0.042)
    state = circle.state(0.0)
    outer = node_state(state, Node(0, 0.3, -math.pi / 2))  # outside the circle
    assert outer.v == pytest.approx(0.042 * 0.9 / 0.6)


def test_trajectory_pauses_and_stops():
    trajectory = Trajectory(LinePath(0, 0, 0), 0.1, pauses=((1.0, 2.0),), stop_time=3.0)
    assert trajectory.state(1.5).v == 0.0 and trajectory.state(1.5).x == pytest.approx(0.1)
    assert trajectory.state(2.5).x == pytest.approx(0.15)
    assert trajectory.state(10.0).x == pytest.approx(0.2) and trajectory.state(10.0).v == 0.0


def test_a_polyline_runs_leg_by_leg_and_clamps_at_its_ends():
    path = PolylinePath([(0.0, 0.0), (1.0, 0.0), (1.0, 1.0)], corner_radius=0.0)  # the paper's sharp corners
    assert path.length == 2.0
    assert path.at(-1.0) == pytest.approx((0.0, 0.0, 0.0, 0.0))
    assert path.at(0.5) == pytest.approx((0.5, 0.0, 0.0, 0.0))
    assert path.at(1.0) == pytest.approx((1.0, 0.0, 0.0, 0.0))  # a joint belongs to the leg it ends
    assert path.at(1.5) == pytest.approx((1.0, 0.5, math.pi / 2, 0.0))
    assert path.at(5.0) == pytest.approx((1.0, 1.0, math.pi / 2, 0.0))
