"""What a robot perceives: range, robots as obstacles by priority, merged influence circles, latches."""

from __future__ import annotations

import math

import pytest

from bridge.control.avoidance import CLOCKWISE, COUNTER_CLOCKWISE, Avoidance, Circle, cluster_sense
from bridge.control.params import ControllerParams
from bridge.control.perception import PerceivedRobot, find_latched, merge_overlapping, perceive

P = ControllerParams()  # R_r = 0.065 m, Δ = 0.04 m: circles merge when their surfaces are < 0.21 m apart
FAR_NODE = (5.0, 5.0)


def keys(circles: list[Circle]) -> list[str]:
    return [c.key for c in circles]


def test_robots_are_circles_by_priority_and_bodies_hold_everything():
    obstacles = [Circle("o", 0.0, 0.5, 0.05)]
    others = [
        PerceivedRobot("1", 0.5, 0.0, 1),  # higher priority than this robot (2): avoided like an obstacle
        PerceivedRobot("3", -0.5, 0.0, 3),  # lower: a guard, for the hard override only
        PerceivedRobot("lost", 0.0, -0.5, 0, radius=0.145),  # out of control: its own radius, avoided
    ]
    seen = perceive(0.0, 0.0, 2, FAR_NODE, obstacles, others, P)
    assert seen.circles == [
        obstacles[0],
        Circle("robot 1", 0.5, 0.0, 0.065, priority=1),
        Circle("robot lost", 0.0, -0.5, 0.145),
    ]
    assert seen.guards == [Circle("robot 3", -0.5, 0.0, 0.065, priority=3)]
    assert keys(seen.bodies) == ["o", "robot 1", "robot lost", "robot 3"]


def test_without_avoid_robots_only_obstacles_are_perceived():
    seen = perceive(0.0, 0.0, 2, FAR_NODE, [], [PerceivedRobot("1", 0.2, 0.0, 1)], ControllerParams(avoid_robots=False))
    assert (seen.circles, seen.guards, seen.bodies) == ([], [], [])


def test_bodies_whose_surface_is_beyond_the_perception_range_are_ignored():
    reach = P.perception_range
    obstacles = [Circle("near", reach + 0.05 - 1e-6, 0.0, 0.05), Circle("far", -(reach + 0.05 + 1e-6), 0.0, 0.05)]
    others = [PerceivedRobot("near", 0.0, reach + 0.065 - 1e-6, 1), PerceivedRobot("far", 0.0, -(reach + 0.066), 3)]
    seen = perceive(0.0, 0.0, 2, FAR_NODE, obstacles, others, P)
    assert keys(seen.bodies) == ["near", "robot near"]


def test_overlapping_influence_circles_merge_into_one_enclosing_circle():
    a, b, lone = Circle("b", 0.0, 0.0, 0.05), Circle("a", 0.2, 0.0, 0.05), Circle("c", 1.0, 0.0, 0.05)
    merged = merge_overlapping([a, b, lone], P)
    assert keys(merged) == ["a+b", "c"]
    cluster = merged[0]
    assert (cluster.x, cluster.y, cluster.radius) == pytest.approx((0.1, 0.0, 0.15))
    for member in (a, b):  # encloses both
        assert math.hypot(member.x - cluster.x, member.y - cluster.y) + member.radius <= cluster.radius + 1e-12


def test_a_cluster_that_would_cover_the_robots_node_stays_unmerged():
    a, b = Circle("a", 0.0, 0.0, 0.05), Circle("b", 0.2, 0.0, 0.05)
    assert keys(merge_overlapping([a, b], P, node=(0.1, 0.0))) == ["a", "b"]
    assert keys(merge_overlapping([a, b], P, node=(0.1, 1.0))) == ["a+b"]


def test_a_cluster_whose_orbit_leaves_the_floor_where_its_members_orbits_do_not_stays_unmerged():
    """An arm of three robots 0.29 m apart, 0.4 m from the edge: a robot orbiting the merged circle
    (R 0.355 m, orbit 0.525 m from its centre with the body) would leave the floor; round each member
    (0.235 m) it stays on it. Nearer the edge than a member's own orbit, merging is kept."""
    arm = [Circle(k, 0.6, y, 0.065) for k, y in (("a", 0.8), ("b", 1.09), ("c", 1.38))]
    assert keys(merge_overlapping(arm, P)) == ["a+b+c"]
    assert keys(merge_overlapping(arm, P, arena=(0.0, 3.0, 0.0, 3.0))) == ["a+b+c"]
    assert keys(merge_overlapping(arm, P, arena=(0.2, 3.0, 0.0, 3.0))) == ["a", "b", "c"]
    assert keys(merge_overlapping(arm, P, arena=(0.45, 3.0, 0.0, 3.0))) == ["a+b+c"]


def ring_with_a_slot() -> tuple[list[Circle], tuple[float, float]]:
    """Eight robots on a ring of radius 0.37 m, 40° apart (0.12 m between bodies: no robot passes),
    and the ninth slot, at angle 0, the node."""
    ring = [
        Circle(f"robot {k}", 0.37 * math.cos(math.radians(40 * k)), 0.37 * math.sin(math.radians(40 * k)), 0.065)
        for k in range(1, 9)
    ]
    return ring, (0.37, 0.0)


def unreachable(circle: Circle, node: tuple[float, float]) -> bool:
    return math.dist((circle.x, circle.y), node) < circle.radius + P.robot_radius + P.unreachable_margin


def test_a_ring_round_the_node_of_a_robot_outside_it_is_merged_in_parts_that_leave_the_node_reachable():
    """The ring's enclosing circle holds the node: unmerged, a robot on the far side (0.8 m from the
    node) went between two members 0.12 m apart and wedged there (generated node_windows seed 24).
    In parts: the far side merged, from the members farthest from the node (4 and 5), then what is
    left; no part makes the node unreachable."""
    ring, node = ring_with_a_slot()
    far_side = (-0.55, 0.0)
    parts = merge_overlapping(ring, P, node=node, robot=far_side)
    assert keys(parts) == ["robot 3+robot 4+robot 5+robot 6+robot 7", "robot 1+robot 2", "robot 8"]
    assert not any(unreachable(c, node) for c in parts)
    near_node = (0.55, 0.05)  # within make_way of its node: among its neighbours, as before
    assert keys(merge_overlapping(ring, P, node=node, robot=near_node)) == keys(ring)
    assert keys(merge_overlapping(ring, P, node=node)) == keys(ring)


def test_a_part_grows_over_a_wider_body_on_the_same_centre():
    """A robot out of control (a wider circle) on the centre of the member a part starts from: the
    part's circle widens to it (it grew by dividing by the distance between the centres)."""
    start, wide, near = Circle("a", 0.0, 0.0, 0.065), Circle("b", 0.0, 0.0, 0.145), Circle("c", 0.3, 0.0, 0.065)
    parts = merge_overlapping([start, wide, near], P, node=(0.45, 0.0), robot=(-1.0, 0.0))
    assert keys(parts) == ["a+b", "c"]
    assert (parts[0].x, parts[0].y, parts[0].radius) == (0.0, 0.0, 0.145)


def test_a_split_cluster_is_followed_by_the_part_nearest_the_robot():
    parts = [Circle("a+b", 0.0, 0.0, 0.2), Circle("c", 1.0, 0.0, 0.065), Circle("d+e", 2.0, 0.0, 0.2)]
    assert find_latched("a+c+e", parts) == parts[0]  # without a position: the first
    assert find_latched("a+c+e", parts, 2.5, 0.0) == parts[2]
    assert find_latched("a+c+e", parts, 1.1, 0.3) == parts[1]


def test_a_cluster_is_passed_on_the_side_its_members_reach_less_far():
    """A column at x = 0.5 from y = -0.2 to y = 1.0 between the robot at the origin and its node at
    (1, 0): round its lower end (the robot's right, counter-clockwise) is the short way; the paper's
    rule, by the side of the enclosing circle's axis, would pick by the column's centre."""
    column = [Circle(f"m{k}", 0.5, -0.2 + 0.2 * k, 0.065) for k in range(7)]
    assert cluster_sense(0.0, 0.0, 1.0, 0.0, column, P) == COUNTER_CLOCKWISE
    mirrored = [c._replace(y=-c.y) for c in column]
    assert cluster_sense(0.0, 0.0, 1.0, 0.0, mirrored, P) == CLOCKWISE
    symmetric = [Circle(f"m{k}", 0.5, -0.6 + 0.2 * k, 0.065) for k in range(7)]
    assert cluster_sense(0.0, 0.0, 1.0, 0.0, symmetric, P) is None  # a tie: the paper's rule
    shorter = [Circle(f"m{k}", 0.5, -0.6 + 0.2 * k, 0.065) for k in range(8)]  # longer by 0.2 m < 0.21 m
    assert cluster_sense(0.0, 0.0, 1.0, 0.0, shorter, P) is None
    behind = [c._replace(x=-0.5) for c in column]
    assert cluster_sense(0.0, 0.0, 1.0, 0.0, behind, P) is None  # nothing between the robot and its node


def test_circles_just_far_enough_apart_stay_single():
    gap = 2 * (P.robot_radius + P.delta)
    a, b = Circle("a", 0.0, 0.0, 0.05), Circle("b", 0.1 + gap + 1e-6, 0.0, 0.05)
    assert keys(merge_overlapping([a, b], P)) == ["a", "b"]


def test_a_latch_follows_its_cluster_but_a_hard_latch_holds_its_body():
    obstacles = [Circle("a", 0.3, 0.0, 0.05), Circle("b", 0.5, 0.0, 0.05)]
    seen = perceive(0.0, 0.0, 2, FAR_NODE, obstacles, [], P)
    assert keys(seen.circles) == ["a+b"]  # one cluster
    soft, hard = Avoidance("a", 1, 0.2, 0.2), Avoidance("a", 1, 0.2, 0.2, "repulsive", hard=True)
    assert seen.latched(soft) == seen.circles[0]
    assert seen.latched(hard) == seen.bodies[0]
    assert seen.latched(Avoidance("gone", 1, 0.2, 0.2)) is None
    assert find_latched("a+z", seen.circles) == seen.circles[0]  # any member is enough


def test_the_hard_override_checks_every_body_but_the_latched_one():
    others = [PerceivedRobot("1", 0.0, 0.3, 1), PerceivedRobot("3", 0.0, -0.3, 3)]
    seen = perceive(0.0, 0.0, 2, FAR_NODE, [Circle("o", 0.3, 0.0, 0.05)], others, P)
    assert keys(seen.override_candidates(None)) == ["o", "robot 1", "robot 3"]
    assert keys(seen.override_candidates("robot 3")) == ["o", "robot 1"]


def test_a_key_names_the_single_body_before_a_merged_cluster():
    body = Circle("a", 0.0, 0.0, 0.05)
    seen = perceive(0.1, 0.5, 2, FAR_NODE, [body, Circle("b", 0.2, 0.0, 0.05)], [], P)
    assert seen.circle("a") == body
    assert seen.circle("a+b") == seen.circles[0]
    with pytest.raises(KeyError):
        seen.circle("c")
