"""The controller's departures from the paper for the failure classes of issue 10, at agent and
safety level: pure, closed loop on an ideal unicycle (docs/controller.md §13)."""

from __future__ import annotations

import itertools
import math

import pytest

from bridge.control.agent import RobotAgent
from bridge.control.assignment import Claim, greedy_assignment
from bridge.control.avoidance import (
    Avoidance,
    Circle,
    avoidance_setpoint,
    enclose,
    escape_heading,
    exit_point,
    hard_override,
    influence_radius,
    node_unreachable,
    orbit_blocked,
    select_obstacle,
)
from bridge.control.formation import (
    CORNER_NODE_SPEED,
    CORNER_RADIUS,
    Formation,
    Node,
    PolylinePath,
    TargetState,
    Trajectory,
)
from bridge.control.params import ControllerParams
from bridge.control.parking import ROWS, parking_point
from bridge.control.perception import PerceivedRobot, merge_overlapping, perceive
from bridge.control.pose import Pose
from bridge.safety import Arena, SafetyLimits, SafetySupervisor

PARAMS = ControllerParams()
BODY = PARAMS.robot_radius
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
    gaps, modes, _ = follow_through(0.04, 12.5, 30.0)  # the node stops on the obstacle's centre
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


# --------------------------------------------------------------------------- symmetric crowds: ties and latches


def test_equally_near_obstacles_are_chosen_by_rank_then_key_whatever_their_order():
    a = Circle("obstacle 1", 0.95, 0.14, 0.05)
    b = Circle("obstacle 0", 0.95, -0.1415, 0.05)  # 1.5 mm less deep in its circle: within tie_tolerance
    for order in ([a, b], [b, a]):
        chosen = select_obstacle(0.9, 0.0, 2.0, 0.0, order, PERIOD, PARAMS)
        assert chosen is not None and chosen.key == "obstacle 0"
    nearer = Circle("robot 3", 0.9, 0.14, 0.065, priority=3)  # bodies about to touch, 2 mm apart in gap
    higher = Circle("robot 2", 0.9, -0.142, 0.065, priority=2)
    for order in ([nearer, higher], [higher, nearer]):
        urgent = hard_override(0.9, 0.0, 2.0, 0.0, order, PARAMS)
        assert urgent is not None and urgent.key == "robot 2"  # the higher priority, then the id


def test_a_second_body_about_to_touch_joins_the_override_instead_of_replacing_it():
    """Main dropped the latched body for the other one every period (each in turn the closest of
    the candidates): the avoided body alternated and the robot spun in place."""
    first = Circle("robot 2", 1.0, 0.14, 0.065, priority=2)
    second = Circle("robot 4", 1.0, -0.141, 0.065, priority=4)
    held = hard_override(1.0, 0.0, 2.0, 0.0, [first], PARAMS)
    assert held is not None and held.key == "robot 2" and not held.group
    joined = hard_override(1.0, 0.0, 2.0, 0.0, [second], PARAMS, latched=first)
    assert joined is not None and joined.key == "robot 2+robot 4" and joined.group


def square(gap: float) -> dict[str, list[float]]:
    """Four robots on the corners of a square, ``gap`` m body to body, each facing the opposite one."""
    half = (2 * PARAMS.robot_radius + gap) / 2 * math.sqrt(2)
    poses = {}
    for k in range(4):
        a = math.pi / 4 + k * math.pi / 2
        poses[str(k + 1)] = [1.5 + half * math.cos(a), 1.5 + half * math.sin(a), math.remainder(a + math.pi, math.tau)]
    return poses


def test_four_robots_in_a_symmetric_square_untangle():
    """Four robots 1.1 cm apart, each facing the opposite one, nodes on a square 0.35 m from a target
    1 m away, agents and safety supervisor in the loop: on main each spun in avoid-repulsive, its
    avoided body alternating every period, for good."""
    agents = {str(k): agent(str(k), k) for k in range(1, 5)}
    poses = square(0.011)
    nodes = {
        j: TargetState(0.5 + 0.35 * math.cos(j * math.pi / 2), 1.5 + 0.35 * math.sin(j * math.pi / 2), 0.0, 0.0, 0.0)
        for j in range(4)
    }
    bodies: dict[str, list[str]] = {rid: [] for rid in agents}
    safety = supervisor([])
    min_gap = math.inf
    for _ in range(int(40.0 / PERIOD)):
        claims = claims_for(agents, poses, nodes)
        outputs = {}
        for rid, a in agents.items():
            others = [PerceivedRobot(o, poses[o][0], poses[o][1], agents[o].priority) for o in agents if o != rid]
            outputs[rid] = a.step(tuple(poses[rid]), nodes, [], others, claims)
            bodies[rid].append(outputs[rid].obstacle)
        for rid, out in outputs.items():
            others_xy = [(p[0], p[1]) for o, p in poses.items() if o != rid]
            allowed = safety.decide(rid, Pose(*poses[rid], 0.0), 0.0, out.v, out.omega, others_xy, PERIOD)
            move(poses[rid], allowed.v, allowed.omega)
        ids = sorted(poses)
        for i, r1 in enumerate(ids):
            for r2 in ids[i + 1 :]:
                gap = math.hypot(poses[r1][0] - poses[r2][0], poses[r1][1] - poses[r2][1]) - 2 * PARAMS.robot_radius
                min_gap = min(min_gap, gap)
    assert min_gap > 0.002  # they start 1.1 cm apart
    for rid, seen in bodies.items():
        assert switches(seen) <= 6, (rid, switches(seen))
        out = outputs[rid]
        assert out.mode == "attract" and out.d < 0.02, (rid, out)


# --------------------------------------------------------------------------- polyline corners


def node_steps(corner_radius: float) -> float:
    """The largest move (m) in one period of a node 0.8 m behind a target at 4 cm/s on a 40° corner."""
    turn = math.radians(40)
    path = PolylinePath([(0.0, 0.0), (1.0, 0.0), (1.0 + math.cos(turn), math.sin(turn))], corner_radius)
    formation = Formation(Trajectory(path, 0.04), (Node(0, 0.8, math.pi),))
    positions = [formation.active_nodes(k * PERIOD)[0] for k in range(int(60.0 / PERIOD))]
    return max(math.hypot(b.x - a.x, b.y - a.y) for a, b in itertools.pairwise(positions))


def test_rounded_polyline_corners_move_nodes_smoothly():
    """Main's sharp corner moved the node 0.55 m in one period; on the 0.3 m arc, which the target
    takes slower, it moves at most CORNER_NODE_SPEED v_T T_e = 1.2 mm (unslowed: 2.9 mm)."""
    assert node_steps(0.0) > 0.5  # the paper's sharp corner, still there with corner_radius 0
    assert node_steps(CORNER_RADIUS) < CORNER_NODE_SPEED * 0.04 * PERIOD + 1e-6


def test_a_corner_arc_is_tangent_to_both_legs_and_shrinks_to_fit_short_legs():
    path = PolylinePath([(0.0, 0.0), (1.0, 0.0), (1.0, 1.0)], 0.3)
    assert path.at(0.7) == pytest.approx((0.7, 0.0, 0.0, 0.0))  # the arc starts 0.3 m before the corner
    end = 0.7 + 0.3 * math.pi / 2
    assert path.at(end) == pytest.approx((1.0, 0.3, math.pi / 2, 1 / 0.3))
    assert path.length == pytest.approx(0.7 + 0.3 * math.pi / 2 + 0.7)
    short = PolylinePath([(0.0, 0.0), (0.2, 0.0), (0.2, 0.2)], 0.3)  # legs of 0.2 m: rho = 0.1 m
    assert short.at(0.1 + 0.1 * math.pi / 2) == pytest.approx((0.2, 0.1, math.pi / 2, 10.0))


def test_equally_near_free_nodes_go_to_the_smaller_id():
    """A first choice between two nodes 3 mm apart in distance does not follow the pose noise."""
    for near, far in ((0, 1), (1, 0)):
        claim = Claim("1", 1, ((near, 0.500), (far, 0.503)), None)
        assert greedy_assignment([claim], PARAMS.hysteresis, tie=PARAMS.tie_tolerance) == {"1": 0}
    assert greedy_assignment([Claim("1", 1, ((1, 0.50), (0, 0.51)), None)], PARAMS.hysteresis, tie=0.005) == {"1": 1}


# --------------------------------------------------------------------------- a robot without a node parks


def test_parking_points_sit_behind_the_structure_in_slots_across_it():
    nodes = {
        j: TargetState(1.0 + 0.3 * math.cos(a), 1.0 + 0.3 * math.sin(a), 0.0, 0.04, 0.0)
        for j, a in enumerate((0.0, math.pi / 2, -math.pi / 2))
    }
    points = [parking_point(nodes, rank, PARAMS) for rank in range(3)]
    assert all(p is not None for p in points)
    xs = {round(p.x, 9) for p in points if p is not None}
    assert len(xs) == 1 and xs.pop() < 1.0 - 0.3 - PARAMS.robot_radius  # behind the rearmost node
    ys = [p.y for p in points if p is not None]
    spacing = 4 * PARAMS.robot_radius + 3 * PARAMS.delta  # a body, a passage between two bodies and Δ
    assert ys[1] - ys[0] == pytest.approx(spacing) and ys[0] - ys[2] == pytest.approx(spacing)
    # the robots parked there are bodies a robot goes between, not one wall it has to go round,
    # even with the outer two 0.9 Δ off their slots toward the middle one
    closer = [1.0 + (y - 1.0) * (1.0 - 0.9 * PARAMS.delta / spacing) for y in ys]
    parked = [Circle(f"robot {k}", 0.0, y, PARAMS.robot_radius) for k, y in enumerate(closer)]
    assert len(merge_overlapping(parked, PARAMS)) == len(parked)
    nearer = [1.0 + (y - 1.0) * (1.0 - 1.1 * PARAMS.delta / spacing) for y in ys]  # beyond Δ: one cluster
    assert (
        len(
            merge_overlapping([Circle(f"robot {k}", 0.0, y, PARAMS.robot_radius) for k, y in enumerate(nearer)], PARAMS)
        )
        == 1
    )
    assert all(p.v == pytest.approx(0.04) and p.theta == pytest.approx(0.0) for p in points if p is not None)
    assert parking_point({}, 0, PARAMS) is None


def test_parking_points_stay_on_the_floor_and_off_obstacles_each_robot_its_own():
    """A structure 0.4 m from the arena's lower edge, heading +x: the line behind it runs across the
    edge. Main put slot -1 off the floor (a robot drove to the edge and was held there by the
    safety, 8 s in generated node_windows seed 26), and, when the floor held too few slots, moved
    two robots' slots onto one point at the edge (a newcomer's 0.9 m wide arena: one robot pushed
    0.4 cm off the floor, safety-stopped 11 s, the run `OK`), and put a slot on an obstacle (the
    robot held an orbit round it for 68 s). Now the ranks fill the places on the floor and off the
    obstacles, row by row, from the middle outwards; beyond the last place, no point."""
    nodes = {j: TargetState(1.5, 0.3 + 0.2 * j, 0.0, 0.0, 0.0) for j in range(2)}
    arena = (0.0, 3.0, 0.0, 1.7)
    inside = PARAMS.robot_radius + PARAMS.delta
    spacing = 4 * PARAMS.robot_radius + 3 * PARAMS.delta

    def on_floor(point: TargetState | None) -> bool:
        return (
            point is not None
            and inside - 1e-9 <= point.x <= arena[1] - inside + 1e-9
            and inside - 1e-9 <= point.y <= arena[3] - inside + 1e-9
        )

    unbounded = parking_point(nodes, 2, PARAMS)  # slot -1, below slot 0: off this floor
    assert unbounded is not None and not on_floor(unbounded)
    points = [parking_point(nodes, rank, PARAMS, arena) for rank in range(12)]
    assert all(on_floor(p) for p in points)
    spots = [(round(p.x, 6), round(p.y, 6)) for p in points if p is not None]
    assert len(set(spots)) == len(spots)  # each robot its own
    first_row = points[0].x if points[0] is not None else math.nan
    row = [p.y for p in points[:4] if p is not None]  # the floor holds 4 slots a row here
    assert row == pytest.approx([0.4 + k * spacing for k in range(4)])
    assert all(p is not None and p.x == pytest.approx(first_row) for p in points[:4])
    assert all(p is not None and p.x == pytest.approx(first_row - spacing) for p in points[4:8])  # the next row
    assert parking_point(nodes, 4 * ROWS, PARAMS, arena) is None  # beyond every place: none
    # an obstacle on slot 0 of the first row: that place is skipped, the ranks move on by one
    blocked = parking_point(nodes, 0, PARAMS, arena, [Circle("obstacle 0", first_row, 0.45, 0.05)])
    assert blocked is not None and blocked.y == pytest.approx(0.4 + spacing) and blocked.x == pytest.approx(first_row)


def test_a_robot_left_without_a_node_goes_to_its_parking_point_and_waits():
    """Main stopped it dead where it was (mode stopped, v = 0)."""
    first, second = agent("1", 1), agent("2", 2)
    poses = {"1": [1.3, 1.0, 0.0], "2": [1.35, 1.2, 0.0]}  # robot 2 in front of the structure
    nodes = {0: TargetState(1.3, 1.0, 0.0, 0.0, 0.0)}
    for _ in range(int(20.0 / PERIOD)):
        claims = claims_for({"1": first, "2": second}, poses, nodes)
        before = tuple(poses["2"])
        out = second.step(before, nodes, [], [PerceivedRobot("1", *poses["1"][:2], 1)], claims)
        move(poses["2"], out.v, out.omega)
    point = parking_point(nodes, 0, PARAMS)
    assert point is not None and out.mode == "park" and out.node is None
    assert math.hypot(poses["2"][0] - point.x, poses["2"][1] - point.y) < 0.02
    # the log shows where it parks and how far it is from there (main: node_x, node_y, d empty)
    assert (out.node_x, out.node_y) == (point.x, point.y)
    assert out.d == pytest.approx(math.hypot(before[0] - point.x, before[1] - point.y))


def test_a_robot_with_no_parking_place_left_stands_where_it_is_parked_not_stopped():
    """A floor with no place behind the structure: main logged it ``stopped`` with no reason, which
    reads as a fault (a newcomer's trial); it is parked, waiting where it stands."""
    waiting = RobotAgent("2", 2, PARAMS, wheel_max=WHEEL_MAX, period=PERIOD, arena=(1.0, 1.6, 0.7, 1.3))
    nodes = {0: TargetState(1.3, 1.0, 0.0, 0.0, 0.0)}
    claims = [agent("1", 1).claim(1.3, 1.0, nodes), waiting.claim(1.3, 1.2, nodes)]
    out = waiting.step((1.3, 1.2, 0.0), nodes, [], [PerceivedRobot("1", 1.3, 1.0, 1)], claims)
    assert (out.mode, out.node, out.v, out.omega) == ("park", None, 0.0, 0.0)
    assert math.isnan(out.node_x) and math.isnan(out.d)


def test_a_robot_boxed_in_escapes_straight_out_and_along_a_gap():
    """Between two neighbours at right angles: out along the diagonal; in a gap between two bodies
    on opposite sides: along the gap, to the side it is on (radially away from the centre of the
    circle enclosing them pointed into the nearer one)."""
    corner = [Circle("a", -0.14, 0.0, 0.065), Circle("b", 0.0, -0.14, 0.065)]
    assert escape_heading(0.0, 0.0, corner, 0.0) == pytest.approx(math.pi / 4)
    gap = [Circle("o0", -0.19, 0.0, 0.09), Circle("o1", 0.11, 0.0, 0.047)]  # the robot 2 mm from o1
    heading = escape_heading(0.0, 0.005, gap, 0.0)
    assert math.sin(heading) > 0.9  # out of the gap on its own side (+y), not into o0 or o1


@pytest.mark.parametrize(
    ("surface_gap", "node_y", "through"),
    [(0.16, 1.0, True), (0.16, -1.0, False), (0.14, 1.0, False)],
)
def test_a_robot_in_a_gap_between_two_obstacles_goes_through_to_its_node_where_its_body_fits(
    surface_gap, node_y, through
):
    """Generated narrow_passage seed 64: a robot in a 15-21 cm gap between two obstacles (closer than
    Δ/2 to both) was escaped back out of it every time and retried until the end, 0.78 m off.
    Through where the gap leaves Δ/4 a side (2 (R_r + Δ/4) = 0.15 m), to the node's side; back out
    of a narrower one or when the node is on the robot's side."""
    half = surface_gap / 2 + 0.05
    gap = [Circle("o0", -half, 0.0, 0.05), Circle("o1", half, 0.0, 0.05)]
    passable = 2 * (PARAMS.robot_radius + PARAMS.delta / 4)
    heading = escape_heading(0.0, -0.01, gap, 0.0, (0.0, node_y), passable)
    assert math.sin(heading) > 0.9 if through else math.sin(heading) < -0.9


def test_a_hold_whose_orbit_runs_into_another_obstacle_turns_round_once():
    circle = Circle("o0", 0.0, 0.0, 0.05)
    blocker = Circle("o1", 0.20, -0.05, 0.03)  # in the passage the clockwise orbit runs through
    state = Avoidance("o0", 1, 0.155, 0.155, "hold")
    x, y = 0.155, 0.0
    assert orbit_blocked(state, x, y, circle, [blocker], PARAMS)
    assert not orbit_blocked(Avoidance("o0", -1, 0.155, 0.155, "hold"), x, y, circle, [blocker], PARAMS)


def test_a_node_that_stops_just_outside_the_body_zone_is_reached():
    """A still node 2.5 cm beyond R_O + R_r is reachable (the 3 cm margin is for moving nodes):
    with one margin for both the robot waited on the R_I orbit, 0.27 m away (narrow-passage sweep).
    (Nearer than R_O + R_r + delta/2 the hard override pushes a robot off its node, as on main.)"""
    obstacle = Circle("obstacle 0", 1.0, 1.0, 0.05)
    robot = agent()
    pose = [0.55, 1.0, 0.0]
    target = (1.0 - 0.05 - PARAMS.robot_radius - 0.025, 1.0)
    for k in range(int(20.0 / PERIOD)):
        t = k * PERIOD
        moving = t < 10.0
        x = 0.6 + (target[0] - 0.6) * min(t, 10.0) / 10.0
        node = TargetState(x, target[1], 0.0, (target[0] - 0.6) / 10.0 if moving else 0.0, 0.0)
        nodes = {0: node}
        out = robot.step(tuple(pose), nodes, [obstacle], [], claims_for({"1": robot}, {"1": pose}, nodes))
        move(pose, out.v, out.omega)
    assert math.hypot(pose[0] - target[0], pose[1] - target[1]) < 0.02


def test_a_hard_override_not_escaped_yet_groups_with_the_next_body():
    """Generated crowded_symmetric seed 11: a robot between two higher-priority robots swapped its
    hard override between them every half second for 7 s (stuck 16 s) while the first, no longer
    about to touch, was still latched. Now the second joins the first as a group."""
    first = Circle("robot 1", 1.0, 0.16, 0.065, priority=1)  # 3 cm gap: latched, no longer about to touch
    second = Circle("robot 2", 1.0, -0.14, 0.065, priority=2)
    joined = hard_override(1.0, 0.0, 2.0, 0.0, [second], PARAMS, latched=first)
    assert joined is not None and joined.key == "robot 1+robot 2" and joined.group


def test_a_robot_in_a_pocket_of_three_obstacles_heads_out_through_the_widest_opening_whatever_the_noise():
    """over_obstacles seed 47: a hard-override group of three obstacles round a robot 4-5 cm from
    each; the gradient rule's way out flipped with 2 mm of noise and the robot spun for 30 s."""
    pocket = [
        Circle("obstacle 0", 2.2198, 2.119, 0.0598),
        Circle("obstacle 1", 2.4596, 1.9565, 0.0435),
        Circle("obstacle 3", 2.5277, 2.2146, 0.0709),
    ]
    # the opening between obstacles 0 and 3 (19.2 cm; 0-1: 18.6 cm) is the widest; its middle lies at about 105°
    headings = [
        escape_heading(2.386 + 0.002 * math.cos(k), 2.094 + 0.002 * math.sin(k), pocket, 0.3 * k) for k in range(12)
    ]
    assert all(math.cos(h - math.radians(105)) > math.cos(math.radians(10)) for h in headings), headings
    # the robot out of the pocket (no longer surrounded): the gap rule of before
    outside = escape_heading(2.30, 2.00, [*pocket[:2], Circle("far", 3.5, 3.5, 0.05)], 0.0)
    assert outside == pytest.approx(escape_heading(2.30, 2.00, pocket[:2], 0.0), abs=0.3)
    # the robot in the widest opening itself, on the line through obstacles 0 and 3 (the angle between
    # them 179-181° with the noise): out across that line, away from obstacle 1, whatever the noise and
    # whatever side of the line the noise puts it; with a node beyond the gap (two bodies only go through)
    node = (2.39, 1.19)
    passable = 2 * (PARAMS.robot_radius + PARAMS.delta / 4)
    on_line = [
        escape_heading(2.368 + 0.002 * math.cos(k), 2.164 + 0.002 * math.sin(k), pocket, 0.3 * k, node, passable)
        for k in range(12)
    ]
    assert all(math.cos(h - math.radians(107)) > math.cos(math.radians(10)) for h in on_line), on_line


def test_a_robot_escaping_a_group_from_between_its_bodies_is_not_slowed_to_a_crawl():
    """narrow_passage seed 42: between an obstacle and a robot, eq. (20a)'s d_S from the enclosing
    circle's centre (next to the robot) gave 3-30 mm/s, and the robot crawled out for 6-10 s; d_S
    is now from the nearest member's centre."""
    members = [Circle("robot 3", -0.14, 0.0, 0.065, priority=3), Circle("obstacle 0", 0.15, 0.0, 0.07)]
    state = Avoidance("obstacle 0+robot 3", 1, 0.30, 0.30, "repulsive", hard=True, group=True)
    circle = enclose(members)._replace(key=state.key)
    setpoint = avoidance_setpoint(state, 0.0, 0.01, 0.0, 0.0, circle, 1.0, 0.0, PERIOD, PARAMS, members)
    assert setpoint.d_s == pytest.approx(math.hypot(0.14, 0.01))
    assert PARAMS.v_max * (1 - math.exp(-(setpoint.d_s**2) / PARAMS.sigma**2)) > 0.1  # m/s, eq. (20a) for v_T = 0


def drive_past_an_obstacle_at_the_edge(start_y: float, arena: tuple[float, float, float, float] | None) -> list[float]:
    """A robot heading east for a node beyond an obstacle 6.5 cm from the arena's top edge (its
    influence circle reaches past the edge), with the safety's arena rule; the robot's last pose."""
    a = Arena(0.0, 3.0, 0.0, 1.0)
    safety = SafetySupervisor(SafetyLimits(), a, 0.065, [])
    robot = RobotAgent("1", 1, PARAMS, wheel_max=WHEEL_MAX, period=PERIOD, arena=arena)
    obstacle = Circle("0", 1.5, 0.87, 0.05)
    nodes = {0: TargetState(2.2, 0.87, 0.0, 0.0, 0.0)}
    pose = [0.8, start_y, 0.0]
    for k in range(int(40.0 / PERIOD)):
        claims = [robot.claim(pose[0], pose[1], nodes)]
        out = robot.step((pose[0], pose[1], pose[2]), nodes, [obstacle], [], claims)
        decision = safety.decide(
            "1", Pose(pose[0], pose[1], pose[2], k * PERIOD), k * PERIOD, out.v, out.omega, [], PERIOD
        )
        move(pose, decision.v, decision.omega)
    return pose


def test_an_orbit_that_would_leave_the_arena_is_followed_the_other_way_round():
    """The paper's controller knows no arena: its orbit took the robot over the top edge, where the
    safety held it for good (issue 10, 4 of 1000 generated scenes); with the arena it goes round below."""
    stuck = drive_past_an_obstacle_at_the_edge(0.90, None)
    assert math.hypot(stuck[0] - 2.2, stuck[1] - 0.87) > 0.3 and stuck[1] > 0.93  # at the edge, far off
    done = drive_past_an_obstacle_at_the_edge(0.90, (0.0, 3.0, 0.0, 1.0))
    assert math.hypot(done[0] - 2.2, done[1] - 0.87) < 0.02


def make_way_scene(
    newcomer: tuple[float, float],
) -> tuple[dict[int, TargetState], dict[str, int | None], list[float], list[float]]:
    """Robot 1 on node 0; robot 2 (lower priority) at ``newcomer`` (m), its node 1 0.23 m beyond
    node 0 (neighbouring nodes of a grid)."""
    nodes = {0: TargetState(1.0, 1.0, 0.0, 0.0, 0.0), 1: TargetState(1.0, 1.23, 0.0, 0.0, 0.0)}
    return nodes, {"1": 0, "2": 1}, [1.0, 1.005, 0.0], [*newcomer, math.pi / 2]


@pytest.mark.parametrize(("newcomer", "swapped"), [((1.19, 1.0), True), ((1.0, 1.2), False)])
def test_a_robot_on_its_node_makes_way_for_a_lower_priority_one_farther_from_its_own(newcomer, swapped):
    """0.30 m from its node against 0.005 m: swapped; 0.03 m: within ``hysteresis``, not swapped."""
    nodes, assignment, settled, newcomer = make_way_scene(newcomer)
    first, second = agent("1", 1), agent("2", 2)
    seen_by_first = [PerceivedRobot("2", newcomer[0], newcomer[1], 2)]
    seen_by_second = [PerceivedRobot("1", settled[0], settled[1], 1)]
    # both agents decide the same from the same poses
    expected_first, expected_second = ({"2"}, {"1"}) if swapped else (set(), set())
    assert first._right_of_way(settled[0], settled[1], nodes[0], nodes, assignment, seen_by_first) == expected_first
    assert (
        second._right_of_way(newcomer[0], newcomer[1], nodes[1], nodes, assignment, seen_by_second) == expected_second
    )


def test_a_robot_made_way_for_is_avoided_whatever_x_o_and_at_its_full_influence_plus_delta():
    """The one making way: the newcomer is a circle marked right_of_way, avoided once within R_I + Δ
    although the robot is past it (x_O > 0), with no shrink and no hold for the node inside it;
    the newcomer sees it as a guard that starts no hard override before Δ/4."""
    nodes, _, settled, newcomer = make_way_scene((1.19, 1.0))
    seen = perceive(
        *settled[:2], 1, (nodes[0].x, nodes[0].y), [], [PerceivedRobot("2", *newcomer[:2], 2)], PARAMS, frozenset({"2"})
    )
    (circle,) = seen.circles
    assert circle.right_of_way and not seen.guards
    full = PARAMS.influence_radius(BODY) + PARAMS.delta
    assert influence_radius(circle, nodes[0].x, nodes[0].y, PARAMS) == pytest.approx(full)
    assert not node_unreachable(circle, 1.12, 1.0, PARAMS)  # a node 8 cm from its centre: no hold
    plain = circle._replace(right_of_way=False)
    assert select_obstacle(*settled[:2], nodes[0].x, nodes[0].y, [plain], PERIOD, PARAMS) is None  # x_O > 0
    assert select_obstacle(*settled[:2], nodes[0].x, nodes[0].y, [circle], PERIOD, PARAMS) is not None
    other = perceive(
        *newcomer[:2], 2, (nodes[1].x, nodes[1].y), [], [PerceivedRobot("1", *settled[:2], 1)], PARAMS, frozenset({"1"})
    )
    assert not other.circles and other.giving_way == {"robot 1"}
    assert other.override_candidates(None) == []


def test_a_robot_overriding_one_that_makes_way_for_it_latches_it_once():
    """The hard override on a robot making way (within Δ/4) joined the latched body to itself every
    period: its key grew ``robot 1+robot 1+…`` (generated narrow_passage seed 116), a new obstacle
    each period for the control law."""
    nodes, _, settled, _ = make_way_scene((1.19, 1.0))
    newcomer = [1.0, 1.005 - 0.135, math.pi / 2]  # 5 mm from robot 1's body, 0.36 m from its node
    second = agent("2", 2)
    first_claim = agent("1", 1).claim(settled[0], settled[1], nodes)
    keys = []
    for _ in range(5):
        claims = [first_claim, second.claim(newcomer[0], newcomer[1], nodes)]
        out = second.step(tuple(newcomer), nodes, [], [PerceivedRobot("1", settled[0], settled[1], 1)], claims)
        keys.append(out.obstacle)
    assert keys[0] == "robot 1" and all(len(k.split("+")) == len(set(k.split("+"))) for k in keys), keys
