"""Limit-cycle obstacle avoidance: eqs. (17)-(19) and Algorithm 2, as docs/controller.md §2-§3 settle them. Pure.

Activation (docs/controller.md §12.1): an obstacle constrains the robot when the robot is
inside its influence circle R_I = R_O + R_r + Δ and has not passed the obstacle
yet (x_O ≤ 0). (The third test there, "the segment robot → node cuts the
circle", always holds for a robot inside the circle, so it is not coded.) The
closest by d - R_I wins and is latched with its sense until the robot leaves
the circle (d > R_I + exit_margin). Inside R_O + R_r + Δ/2 of any obstacle the robot avoids it
regardless (hard override, starting repulsive). A node inside an influence
circle shrinks that circle so attraction and avoidance do not chatter. Which
circles the robot perceives (robots, merged clusters) is :mod:`.perception`'s.

Obstacle frame: X_O from the obstacle centre to the robot's own node, Y_O at
+90°; y_O ≥ 0 → clockwise (17), else counter-clockwise (18). Phases: x_O ≤ 0 →
attractive, R_c = R_I - ξ; x_O > 0 → repulsive, R_c grows by ξ = xi_rate·T_e per
step, capped at R_I + Δ. Once repulsive, the phase is latched until the robot
leaves the circle (the node moves, so x_O can change sign again; re-entering
the attractive phase would make the robot circle the obstacle).

Field: normalised, μ-weighted (docs/controller.md §3.4), in world-aligned axes:
ẋ̄ = m ȳ + μ x̄ (1 - ρ̄²), ẏ̄ = -m x̄ + μ ȳ (1 - ρ̄²), θ_S = atan2(ẏ̄, ẋ̄); ω_S analytic (docs/controller.md §5.2 a').
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from .formation import TargetState
from .params import ControllerParams

CLOCKWISE = 1
COUNTER_CLOCKWISE = -1
SHRINK_EPSILON = 0.02
"""m: how far inside the node a shrunken influence circle ends: the convergence tolerance, so a
robot tracking its node within it (pose noise, lag) never drops into avoidance of that circle."""
HOLD_LOOKAHEAD = 0.03
"""m of the hold orbit ahead checked for another body (:func:`hold_speed`)."""
POCKET_SLACK = math.radians(20)
"""rad: bodies around a robot leave no free half-plane, for :func:`widest_opening`, while no angle
between neighbouring ones exceeds π by more than this. At π exactly the choice between the pocket's
heading and the gradient rule's flipped with 2 mm of camera noise for a robot on the line between
two obstacles with a third on one side: its heading jumped ±90° every period and it spun in place
for 40 s (generated over_obstacles seed 47, 0.98 m off)."""
POCKET_BEYOND = 0.1
"""m: :func:`widest_opening` heads for the point this far outside the middle of the opening."""
GAP_FLOOR = 0.001
"""m: body gaps below this weigh as this in :func:`escape_heading` (touching bodies stay finite)."""


class Circle(NamedTuple):
    """Something round to avoid: a key naming it, centre (m), radius (m), its velocity (m/s) where
    it is known to move (a tracked or scripted obstacle; 0 for a fixed one), the rank that breaks
    ties between equally near circles (a robot's priority; 0 for obstacles, which come first), and
    whether it is a robot this one makes way for (docs/controller.md §13.6: avoided once inside its
    influence whether or not the robot has passed it, x_O > 0 too)."""

    key: str
    x: float
    y: float
    radius: float
    vx: float = 0.0
    vy: float = 0.0
    priority: int = 0
    right_of_way: bool = False


@dataclass
class Avoidance:
    """The latched state of one avoidance manoeuvre.

    Attributes:
        key: the latched circle's key (a merged cluster's keys joined with ``+``).
        sense: the sign m of eqs. (17)-(18): :data:`CLOCKWISE` (+1) or :data:`COUNTER_CLOCKWISE` (-1),
            latched at activation.
        influence: m, R_I of the latched circle (shrunk if the node lies inside it).
        rc: m, R_c, the radius of the limit cycle now.
        phase: ``"attractive"`` (R_c = R_I - ξ), ``"repulsive"`` (R_c grows by ξ per period) or
            ``"hold"`` (R_c = R_I while the node is unreachable inside the circle).
        hard: started by the hard override: latched on one body, not on the cluster it may belong to.
        group: a hard override on several bodies at once (their keys joined with ``+``), followed
            as the circle enclosing those of them in sight (docs/controller.md §13.3).
        reversed: the hold turned round once already, its orbit blocked by another body (§13.2).
        detour: going the long way round to the exit point since it turned round; ends once the
            robot is behind the exit point again the short way.
    """

    key: str
    sense: int
    influence: float
    rc: float
    phase: str = "attractive"
    hard: bool = False
    group: bool = False
    reversed: bool = False
    detour: bool = False


class AvoidanceSetpoint(NamedTuple):
    """θ_S (rad), ω_S (rad/s), d_S = |p - c| (m; for a group, to its nearest member's centre c), and
    whether the phase just changed."""

    theta_s: float
    omega_s: float
    d_s: float
    phase_changed: bool


def obstacle_frame(px: float, py: float, tx: float, ty: float, cx: float, cy: float) -> tuple[float, float]:
    """(x_O, y_O) of the robot at (px, py) in the frame of obstacle (cx, cy) toward node (tx, ty); all in m."""
    ux, uy = tx - cx, ty - cy
    norm = math.hypot(ux, uy)
    if norm < 1e-12:
        ux, uy, norm = 1.0, 0.0, 1.0
    ux, uy = ux / norm, uy / norm
    rx, ry = px - cx, py - cy
    return rx * ux + ry * uy, ux * ry - uy * rx


def unreachable_reach(radius: float, params: ControllerParams) -> float:
    """R_O + R_r + ``unreachable_margin`` (m) for a circle of ``radius`` R_O (m): a node nearer its
    centre is unreachable (:func:`node_unreachable`)."""
    return radius + params.robot_radius + params.unreachable_margin


def node_unreachable(circle: Circle, tx: float, ty: float, params: ControllerParams) -> bool:
    """Whether the node (tx, ty) (m) lies within R_O + R_r + ``unreachable_margin`` of ``circle``'s
    centre: no robot body fits there, and no shrunken influence circle can leave it outside
    (docs/controller.md §13.2). Never for a robot this one makes way for (§13.6): it is not waited
    for next to the node, in its way, but orbited out of its way."""
    if circle.right_of_way:
        return False
    reach = unreachable_reach(circle.radius, params)
    return math.hypot(tx - circle.x, ty - circle.y) < reach


def influence_radius(circle: Circle, tx: float, ty: float, params: ControllerParams) -> float:
    """R_I (m) of ``circle``, shrunk when the node (tx, ty) (m) lies inside it (docs/controller.md §2.5),
    but not for a node it makes unreachable (:func:`node_unreachable`): the robot holds the full R_I;
    nor for a robot it makes way for (§13.6): it gives that robot room, off its own node meanwhile,
    from R_I + Δ on (it turns out of the way before the other, which drives on, reaches it)."""
    full = params.influence_radius(circle.radius)
    if circle.right_of_way:
        return full + params.delta
    node_distance = math.hypot(tx - circle.x, ty - circle.y)
    if node_distance < full and not node_unreachable(circle, tx, ty, params):
        return max(circle.radius + params.robot_radius + params.target_margin, node_distance - SHRINK_EPSILON)
    return full


def exit_point(circle: Circle, node: TargetState, params: ControllerParams) -> tuple[float, float]:
    """Where (m) the node, moving on along its heading, leaves the disc of radius R_O + R_r +
    ``unreachable_margin`` around ``circle`` (the node itself when it is outside the disc); for a
    node that stands still, the point of that disc's edge nearest to it (it may stay there)."""
    reach = unreachable_reach(circle.radius, params)
    wx, wy = node.x - circle.x, node.y - circle.y
    if node.v <= 1e-9:
        norm = math.hypot(wx, wy)
        ux, uy = (wx / norm, wy / norm) if norm > 1e-9 else (math.cos(node.theta), math.sin(node.theta))
        return circle.x + reach * ux, circle.y + reach * uy
    ux, uy = math.cos(node.theta), math.sin(node.theta)
    along = wx * ux + wy * uy
    t = -along + math.sqrt(max(0.0, along * along - (wx * wx + wy * wy) + reach * reach))
    return node.x + t * ux, node.y + t * uy


def hold_lag(sense: int, px: float, py: float, circle: Circle, node: TargetState, params: ControllerParams) -> float:
    """rad: how far the robot at (px, py) (m) is behind the node's exit point (:func:`exit_point`)
    around ``circle`` in the sense ``sense``, in (-π, π] (≤ 0: level with it or past it)."""
    ex, ey = exit_point(circle, node, params)
    robot_angle = math.atan2(py - circle.y, px - circle.x)
    exit_angle = math.atan2(ey - circle.y, ex - circle.x)
    return math.remainder(sense * (robot_angle - exit_angle), math.tau)


def hold_sense(px: float, py: float, circle: Circle, node: TargetState, params: ControllerParams) -> int:
    """The sense of rotation (m of eqs. 17-18) by which the robot at (px, py) (m) reaches the
    node's exit point around ``circle`` the shorter way."""
    return CLOCKWISE if hold_lag(CLOCKWISE, px, py, circle, node, params) >= 0 else COUNTER_CLOCKWISE


def cluster_sense(
    px: float,
    py: float,
    tx: float,
    ty: float,
    members: list[Circle],
    params: ControllerParams,
) -> int | None:
    """The sense of rotation (m of eqs. 17-18) by which the robot at (px, py) (m) goes round a merged
    cluster of ``members`` toward its node (tx, ty) (m): on the side of the line from the robot to
    the node that their influence circles reach less far across (members behind the robot or
    beyond the node left out), if it is shorter by a passage's width, 2 (R_r + Δ); None when it is
    not, or no member lies between: then the sense the robot has, or the paper's rule (by the side
    of the enclosing circle's axis) for a manoeuvre that starts.

    The paper's rule looks at one circle's centre; a cluster's enclosing circle can stand far from
    where its members are: a robot level with the middle of a column whose enclosing circle sat by
    its lower end went round the upper end, 11 s without coming nearer (docs/controller.md §13.2.2)."""
    ux, uy = tx - px, ty - py
    length = math.hypot(ux, uy)
    if length < 1e-9:
        return None
    ux, uy = ux / length, uy / length
    left = right = -math.inf
    for c in members:
        rx, ry = c.x - px, c.y - py
        reach = params.influence_radius(c.radius)
        along = rx * ux + ry * uy
        if along < -reach or along > length + reach:
            continue
        across = ux * ry - uy * rx
        left, right = max(left, across + reach), max(right, reach - across)
    if left == -math.inf or abs(left - right) < 2.0 * (params.robot_radius + params.delta):
        return None
    return CLOCKWISE if left < right else COUNTER_CLOCKWISE  # passing on the left: the cluster on the right


def orbit_blocked(
    state: Avoidance, px: float, py: float, circle: Circle, others: list[Circle], params: ControllerParams
) -> bool:
    """Whether :data:`HOLD_LOOKAHEAD` further along the hold orbit the robot at (px, py) (m) would be
    about to touch one of ``others``, nearer to it than now."""
    angle = math.atan2(py - circle.y, px - circle.x) - state.sense * HOLD_LOOKAHEAD / state.rc
    ax, ay = circle.x + state.rc * math.cos(angle), circle.y + state.rc * math.sin(angle)
    return any(
        about_to_touch(ax, ay, c, params) and math.hypot(ax - c.x, ay - c.y) < math.hypot(px - c.x, py - c.y)
        for c in others
    )


def hold_speed(
    state: Avoidance,
    px: float,
    py: float,
    circle: Circle,
    node: TargetState,
    params: ControllerParams,
    others: list[Circle] = (),  # type: ignore[assignment]
) -> float:
    """m/s: the speed on the hold orbit (docs/controller.md §13.2), toward the node's exit point.

    The robot at (px, py) (m) goes around the orbit, in its latched sense, to the point in the
    direction of where its node will come out of the obstacle (:func:`exit_point`): behind it,
    at eq. (20a)'s speed for the arc length to it; level with it or past it, it waits (v = 0,
    still turning onto the orbit's heading), so it is next to its node when the node comes out,
    instead of circling the obstacle. Within the hard override's distance of the body (a robot's
    body can come at it) it goes at eq. (20a)'s speed, onto the orbit, whatever its lag. It also
    waits where the orbit ahead runs into another of ``others`` (:func:`orbit_blocked`; the agent
    turns the hold round once first).
    """
    d = math.hypot(px - circle.x, py - circle.y)
    if about_to_touch(px, py, circle, params):  # the body came at the robot (a robot's does): get out
        return params.v_max - (params.v_max - node.v) * math.exp(-(d * d) / (params.sigma**2))
    lag = hold_lag(state.sense, px, py, circle, node, params)
    if state.detour:  # turned round: the exit point lies the long way round until it is ahead again
        if lag > 0:
            state.detour = False
        else:
            lag += math.tau
    if lag <= 0 or orbit_blocked(state, px, py, circle, others, params):
        return 0.0
    arc = lag * state.rc
    return params.v_max - (params.v_max - node.v) * math.exp(-(arc * arc) / (params.sigma**2))


def relatch(
    state: Avoidance, circle: Circle, px: float, py: float, tx: float, ty: float, params: ControllerParams
) -> None:
    """Move the latch ``state`` onto ``circle``, which now holds the latched obstacle (a cluster it joined or left).

    The sense and the phase are kept. With d (m) the distance from the robot at (px, py) (m) to
    the new circle's centre, R_c is never set below d (it never orbits closer than it is now),
    and R_I becomes the new circle's (for the node at (tx, ty), m) but not below min(old R_I, d):
    a robot still within the old R_I is not let go by the handover alone.
    """
    here = math.hypot(px - circle.x, py - circle.y)
    state.key = circle.key
    state.influence = max(influence_radius(circle, tx, ty, params), min(state.influence, here))
    state.rc = max(state.rc, here)


def about_to_touch(px: float, py: float, circle: Circle, params: ControllerParams) -> bool:
    """Whether the robot at (px, py) (m) is within R_O + R_r + Δ/2 of ``circle``'s centre (the hard override)."""
    return math.hypot(px - circle.x, py - circle.y) < circle.radius + params.robot_radius + params.delta / 2


def hard_override(
    px: float,
    py: float,
    tx: float,
    ty: float,
    circles: list[Circle],
    params: ControllerParams,
    *,
    latched: Circle | None = None,
    gap: float | None = None,
) -> Avoidance | None:
    """The manoeuvre away from the closest of ``circles`` the robot at (px, py) is about to touch
    (:func:`about_to_touch`; within R_O + R_r + ``gap``, m, when it is given), or None.

    Checked every period, also during another avoidance: the latched obstacle is dropped for one
    that is about to be hit (docs/controller.md §2.5). Bodies whose gaps differ by less than
    ``tie_tolerance`` are equally near: the one of better rank, then smaller key, wins. When the
    robot is in a hard override already (its circle ``latched``, not escaped yet), the new
    manoeuvre avoids both, as the circle enclosing them (key ``a+b``): a robot boxed in by two
    neighbours then does not flip from one to the other (docs/controller.md §13.3).
    Starts repulsive with R_c = d + Δ rather than R_c = d: an orbit at the current distance does
    not open the gap when the other body is a robot coming closer, so the orbit is set outside it
    and the field points ~50° outwards. The sense comes from y_O toward the node (tx, ty). Positions in m.
    """
    # about_to_touch inlined (the same floats): this runs for every body in range, every period
    hypot, robot_radius = math.hypot, params.robot_radius
    margin = params.delta / 2 if gap is None else gap
    close = []
    for c in circles:
        d = hypot(px - c.x, py - c.y)
        if d < c.radius + robot_radius + margin:
            close.append((d - c.radius, c))
    if not close:
        return None
    nearest = min(depth for depth, _ in close)
    tied = (c for depth, c in close if depth <= nearest + params.tie_tolerance)
    circle = min(tied, key=lambda c: (c.priority, c.key))
    group = latched is not None
    if latched is not None and group:
        circle = enclose([latched, circle])
    d = math.hypot(px - circle.x, py - circle.y)
    _, y_o = obstacle_frame(px, py, tx, ty, circle.x, circle.y)
    sense = CLOCKWISE if y_o >= 0 else COUNTER_CLOCKWISE
    r_i = max(influence_radius(circle, tx, ty, params), d + params.delta)
    return Avoidance(circle.key, sense, r_i, d + params.delta, "repulsive", hard=True, group=group)


def escape_heading(
    px: float,
    py: float,
    members: list[Circle],
    theta: float,
    node: tuple[float, float] | None = None,
    passable: float = math.inf,
) -> float:
    """rad: the way out for a robot at (px, py) (m), heading ``theta`` (rad), boxed in by ``members``.

    Away from each body, weighted by 1 / gap (the nearest counts most): e = Σ u_i / g_i. Where the
    bodies are on opposite sides (a gap between two of them) e is short against Σ 1 / g_i and
    points across the gap; the way out is then along the gap, to the side of the line through the
    two nearest bodies the robot is on (its heading's side when on the line):
    direction = m ê + (1 - m) n̂, m = |e| / Σ 1 / g_i. Boxed in by just two obstacles whose surfaces
    are at least ``passable`` (m) apart, it is the side of the robot's ``node`` (m): the robot goes
    through the gap to its node, not back out of it (docs/controller.md §13.3). Enclosed by three or more
    (no free half-plane: :func:`widest_opening`), it heads out through the widest opening between
    two of them.
    """
    opening = widest_opening(px, py, members)
    if opening is not None:
        return opening
    weighted = []
    for c in members:
        dx, dy = px - c.x, py - c.y
        d = math.hypot(dx, dy) or 1e-12
        gap = max(GAP_FLOOR, d - c.radius)
        weighted.append((gap, dx / d / gap, dy / d / gap, c))
    ex, ey = sum(w[1] for w in weighted), sum(w[2] for w in weighted)
    total = sum(1.0 / w[0] for w in weighted)
    norm = math.hypot(ex, ey)
    share = min(1.0, norm / total) if total > 0 else 1.0
    if len(weighted) < 2 or share > 1 - 1e-9:
        return math.atan2(ey, ex)
    a, b = (w[3] for w in sorted(weighted, key=lambda w: w[0])[:2])
    lx, ly = b.x - a.x, b.y - a.y
    nx, ny = -ly, lx
    side = nx * (px - a.x) + ny * (py - a.y)
    pair = len(weighted) == 2 and a.priority == 0 == b.priority  # a third body may lie beyond the gap
    if node is not None and pair and math.hypot(lx, ly) - a.radius - b.radius >= passable:
        side = nx * (node[0] - a.x) + ny * (node[1] - a.y)
    if abs(side) < 1e-9:
        side = nx * math.cos(theta) + ny * math.sin(theta)
    if side < 0:
        nx, ny = -nx, -ny
    n_norm = math.hypot(nx, ny) or 1.0
    ux, uy = (ex / norm, ey / norm) if norm > 0 else (0.0, 0.0)
    return math.atan2(share * uy + (1 - share) * ny / n_norm, share * ux + (1 - share) * nx / n_norm)


def widest_opening(px: float, py: float, members: list[Circle]) -> float | None:
    """rad: the way out of a pocket, or None when the robot at (px, py) (m) is not in one.

    In a pocket the bodies ``members`` surround the robot: three or more, all obstacles (rank 0;
    robots move on, and a pocket of them opens by itself: the gradient rule, which makes way for
    them, stays), no angle between the directions to neighbouring ones (seen from the robot)
    wider than π. The gradient rule of
    :func:`escape_heading` then points nowhere in particular: the nearest two bodies, 4-5 mm apart in
    gap, change with the camera's noise, and their n̂ with them, so the robot spun in place for good
    (issue 10: over_obstacles seed 47, 3 cm gaps to three obstacles 15-19 cm apart). The way out
    goes through the middle of the opening between the two neighbouring bodies whose surfaces are
    the farthest apart (of static obstacles a fixed choice, whatever the noise; ties to the smaller
    keys): toward the point :data:`POCKET_BEYOND` outside the middle of that opening, away from the
    other bodies. (Toward the middle itself, a robot standing in the opening headed wherever the
    noise put that point, a few mm away: generated over_obstacles seed 47 again.)
    """
    if len(members) < 3 or any(c.priority != 0 for c in members):
        return None
    around = sorted(members, key=lambda c: math.atan2(c.y - py, c.x - px))
    angles = [math.atan2(c.y - py, c.x - px) for c in around]
    spans = [(angles[(i + 1) % len(angles)] - angles[i]) % math.tau for i in range(len(angles))]
    if max(spans) >= math.pi + POCKET_SLACK:
        return None
    pairs = [(around[i], around[(i + 1) % len(around)]) for i in range(len(around))]

    def opening(pair: tuple[Circle, Circle]) -> tuple[float, tuple[str, ...]]:
        a, b = pair
        return -(math.hypot(b.x - a.x, b.y - a.y) - a.radius - b.radius), tuple(sorted((a.key, b.key)))

    a, b = min(pairs, key=opening)
    span = math.hypot(b.x - a.x, b.y - a.y) or 1e-12
    middle = a.radius + (span - a.radius - b.radius) / 2
    ux, uy = (b.x - a.x) / span, (b.y - a.y) / span
    mx, my = a.x + ux * middle, a.y + uy * middle
    # out of the pocket: away from the other bodies, across the line through a and b
    rest = [c for c in members if c is not a and c is not b]
    cx, cy = sum(c.x for c in rest) / len(rest), sum(c.y for c in rest) / len(rest)
    nx, ny = -uy, ux
    if nx * (cx - mx) + ny * (cy - my) > 0:
        nx, ny = -nx, -ny
    return math.atan2(my + POCKET_BEYOND * ny - py, mx + POCKET_BEYOND * nx - px)


def enclose(members: list[Circle]) -> Circle:
    """The circle enclosing ``members`` (grown from the largest, :func:`grow`), keyed by their
    sorted keys joined with ``+``, ranked by the best (smallest) rank among them."""
    ordered = sorted(members, key=lambda c: (-c.radius, c.priority, c.key))
    cx, cy, r = ordered[0].x, ordered[0].y, ordered[0].radius
    for m in ordered[1:]:
        cx, cy, r = grow(cx, cy, r, m)
    return cluster_circle(members, cx, cy, r)


def grow(cx: float, cy: float, r: float, m: Circle) -> tuple[float, float, float]:
    """Centre (m) and radius (m) of a circle enclosing both the circle at (``cx``, ``cy``) of radius
    ``r`` and ``m``: either one if it holds the other, else the smallest holding both."""
    dist = math.hypot(m.x - cx, m.y - cy)
    if dist + m.radius <= r:
        return cx, cy, r
    if dist + r <= m.radius:  # m holds the circle (its centre may be the same: dist 0)
        return m.x, m.y, m.radius
    new_r = (dist + r + m.radius) / 2.0
    shift = new_r - r
    return cx + (m.x - cx) / dist * shift, cy + (m.y - cy) / dist * shift, new_r


def cluster_circle(members: list[Circle], cx: float, cy: float, r: float) -> Circle:
    """The circle at (``cx``, ``cy``) of radius ``r`` (m) that encloses ``members``, keyed by their
    sorted keys joined with ``+``, ranked by the best (smallest) rank among them, giving way if
    any of them does."""
    key = "+".join(sorted(member_key for c in members for member_key in c.key.split("+")))
    way = any(c.right_of_way for c in members)
    return Circle(key, cx, cy, r, priority=min(c.priority for c in members), right_of_way=way)


ARENA_LOOKAHEAD = 0.03
"""m along the set-point heading checked against the arena's edge (:func:`leaves_arena`)."""


def leaves_arena(
    px: float, py: float, theta_s: float, arena: tuple[float, float, float, float], params: ControllerParams
) -> bool:
    """Whether the robot at (px, py) (m), heading along θ_S = ``theta_s`` (rad), is within
    :data:`ARENA_LOOKAHEAD` of the edge of ``arena`` (x_min, x_max, y_min, y_max, m; its body, R_r,
    inside) and heads across it. The paper's controller knows no arena: an orbit around a body near
    the edge took a robot past it, where the safety lets it only turn in place or move back in,
    while the orbit kept steering it out, so it stayed there to the end (issue 10: 4 of 1000
    generated scenes, 0.8-1.1 m from their nodes)."""
    x_min, x_max, y_min, y_max = arena
    r = params.robot_radius
    ahead_x, ahead_y = px + ARENA_LOOKAHEAD * math.cos(theta_s), py + ARENA_LOOKAHEAD * math.sin(theta_s)
    return (
        (ahead_x < x_min + r and ahead_x < px)
        or (ahead_x > x_max - r and ahead_x > px)
        or (ahead_y < y_min + r and ahead_y < py)
        or (ahead_y > y_max - r and ahead_y > py)
    )


def select_obstacle(
    px: float, py: float, tx: float, ty: float, obstacles: list[Circle], period: float, params: ControllerParams
) -> Avoidance | None:
    """The obstacle to start avoiding now, latched with its sense and R_c, or None (hard override first).

    The robot at (px, py) heads for its node (tx, ty) (m); ``period`` is T_e (s), ξ = xi_rate · T_e.
    The hard override looks at single bodies only: a merged cluster's enclosing circle (key
    ``a+b``) is no body to touch, and a robot between its members (on its node, next to the
    cluster) was "about to touch" it every period, each time a new manoeuvre whose sense flipped
    with the noise: it spun in place 5 cm from its node for 12 s (generated node_windows seed 42).
    """
    urgent = hard_override(px, py, tx, ty, [c for c in obstacles if "+" not in c.key], params)
    if urgent is not None:
        return urgent
    candidates: list[tuple[float, Circle, float]] = []
    for circle in obstacles:
        r_i = influence_radius(circle, tx, ty, params)
        d = math.hypot(px - circle.x, py - circle.y)
        x_o, _ = obstacle_frame(px, py, tx, ty, circle.x, circle.y)
        if d <= r_i and (x_o <= 0 or circle.right_of_way or node_unreachable(circle, tx, ty, params)):
            candidates.append((d - r_i, circle, r_i))
        # else outside the influence circle, or already past the obstacle (and the node is not in it)
    if not candidates:
        return None
    # the closest by d - R_I; those within tie_tolerance of it are equally near: by rank, then key
    nearest = min(depth for depth, _, _ in candidates)
    tied = [(c.priority, c.key, c, r_i) for depth, c, r_i in candidates if depth <= nearest + params.tie_tolerance]
    _, _, circle, r_i = min(tied, key=lambda item: (item[0], item[1]))
    _, y_o = obstacle_frame(px, py, tx, ty, circle.x, circle.y)
    sense = CLOCKWISE if y_o >= 0 else COUNTER_CLOCKWISE
    return Avoidance(circle.key, sense, r_i, r_i - params.xi_rate * period)


def avoidance_setpoint(
    state: Avoidance,
    px: float,
    py: float,
    theta: float,
    v_robot: float,
    circle: Circle,
    tx: float,
    ty: float,
    period: float,
    params: ControllerParams,
    members: list[Circle] | None = None,
) -> AvoidanceSetpoint:
    """Advance the latched manoeuvre ``state`` by one period T_e = ``period`` (s) and return the set-point.

    The robot at (px, py) (m) with heading ``theta`` (rad) moves at ``v_robot`` (m/s), avoids
    ``circle`` and heads for its node (tx, ty) (m); ``members`` are the bodies of a group
    (:func:`escape_heading`).
    """
    xi = params.xi_rate * period
    x_o, _ = obstacle_frame(px, py, tx, ty, circle.x, circle.y)
    previous_phase = state.phase
    rc_dot = 0.0
    if not state.group and node_unreachable(circle, tx, ty, params):
        state.phase = "hold"  # orbit at R_I until the node comes out (docs/controller.md §13.2)
        state.influence = max(state.influence, params.influence_radius(circle.radius))
        state.rc = params.influence_radius(circle.radius)
    elif x_o <= 0 and state.phase != "repulsive":
        state.phase = "attractive"
        state.rc = state.influence - xi
    else:
        state.phase = "repulsive"
        cap = state.influence + params.delta
        if state.rc + xi <= cap:
            state.rc += xi
            rc_dot = params.xi_rate
        else:
            state.rc = cap
    d_s = math.hypot(px - circle.x, py - circle.y)
    if state.group and members:
        # boxed in by several bodies: straight out, not along a limit cycle, whose turn would lead
        # into one of them (docs/controller.md §13.3); d_S from the nearest member's centre, not the
        # enclosing circle's, which lies between them next to the robot: eq. (20a) gave it 3-30 mm/s
        # there, and it crawled out of a gap between two robots for 6-10 s (narrow_passage seed 42)
        nearest = min(math.hypot(px - c.x, py - c.y) for c in members)
        passable = 2 * (params.robot_radius + params.delta / 4)
        heading = escape_heading(px, py, members, theta, (tx, ty), passable)
        return AvoidanceSetpoint(heading, 0.0, nearest, state.phase != previous_phase)
    m = state.sense
    rc = state.rc
    xb, yb = (px - circle.x) / rc, (py - circle.y) / rc
    g = params.mu * (1.0 - xb * xb - yb * yb)
    fx = m * yb + xb * g
    fy = -m * xb + yb * g
    theta_s = math.atan2(fy, fx)
    # analytic rate of θ_S along the robot's motion (docs/controller.md §5.2 a')
    xb_dot = v_robot * math.cos(theta) / rc - xb * rc_dot / rc
    yb_dot = v_robot * math.sin(theta) / rc - yb * rc_dot / rc
    fx_dot = (g - 2 * params.mu * xb * xb) * xb_dot + (m - 2 * params.mu * xb * yb) * yb_dot
    fy_dot = (-m - 2 * params.mu * xb * yb) * xb_dot + (g - 2 * params.mu * yb * yb) * yb_dot
    norm2 = fx * fx + fy * fy
    omega_s = (fx * fy_dot - fy * fx_dot) / norm2 if norm2 > 1e-12 else 0.0
    return AvoidanceSetpoint(theta_s, omega_s, d_s, state.phase != previous_phase)
