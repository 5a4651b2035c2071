"""The virtual structure: a main dynamical target on a trajectory, and its nodes. Pure.

The main target moves along a path (straight line, circle, or waypoint polyline)
at speed ``v_T``, with optional pauses and a final stop. Node ``j`` sits at
distance ``D_j`` and angle ``Phi_j`` (counter-clockwise from the target's heading)
from it (docs/controller.md §1):

    x_Tj = x_T + D_j cos(theta_T + Phi_j),   y_Tj = y_T + D_j sin(theta_T + Phi_j)

While the structure translates every node moves like the target (the paper's
eq. 1). When it turns (circle), node ``j`` moves at
``v_T u(theta_T) + dtheta_T D_j u(theta_T + Phi_j + pi/2)``; its own speed and
heading are used for eq. (12) (docs/controller.md §1, PROPOSAL).

Units: metres, radians, seconds.
"""

from __future__ import annotations

import bisect
import functools
import itertools
import math
from dataclasses import dataclass
from typing import NamedTuple


class TargetState(NamedTuple):
    """A moving point: position (m), heading (rad), speed (m/s), turn rate (rad/s)."""

    x: float
    y: float
    theta: float
    v: float
    omega: float


@dataclass(frozen=True)
class Node:
    """A secondary target: ``distance`` D_j (m) and ``angle`` Phi_j (rad) from the main target.

    ``active_from`` / ``active_until`` (s) let nodes appear and disappear while
    running (the paper's triangle → diamond).
    """

    node_id: int
    distance: float
    angle: float
    active_from: float = 0.0
    active_until: float = math.inf

    def active(self, t: float) -> bool:
        """Whether the node is part of the structure at time ``t`` (s)."""
        return self.active_from <= t < self.active_until


class Path:
    """A path parametrised by arc length s (m): pose and curvature at s."""

    length: float = math.inf

    def at(self, s: float) -> tuple[float, float, float, float]:
        """(x (m), y (m), heading (rad), curvature (1/m)) at arc length ``s`` (m), clamped to the path."""
        raise NotImplementedError

    def travelled(self, u: float, offset: float) -> tuple[float, float]:
        """(arc length s (m), speed factor (1)) after ``u`` m of motion at full speed, for a structure
        whose nodes reach ``offset`` m from the target: the path is travelled at full speed."""
        return u, 1.0

    def full_speed_length(self, offset: float) -> float:
        """m of motion at full speed (:meth:`travelled`'s ``u``) the whole path takes, for nodes up
        to ``offset`` m from the target (divided by the speed: when the target arrives)."""
        return self.length


@dataclass(frozen=True)
class LinePath(Path):
    """Straight line from (x, y) (m) with heading ``theta`` (rad)."""

    x: float
    y: float
    theta: float

    def at(self, s: float) -> tuple[float, float, float, float]:
        return self.x + s * math.cos(self.theta), self.y + s * math.sin(self.theta), self.theta, 0.0


@dataclass(frozen=True)
class CirclePath(Path):
    """Circle of ``radius`` (m) around (cx, cy) (m), from angle ``start_angle`` (rad); ``clockwise`` sets the sense."""

    cx: float
    cy: float
    radius: float
    start_angle: float = 0.0
    clockwise: bool = False

    def at(self, s: float) -> tuple[float, float, float, float]:
        sign = -1.0 if self.clockwise else 1.0
        phi = self.start_angle + sign * s / self.radius
        x = self.cx + self.radius * math.cos(phi)
        y = self.cy + self.radius * math.sin(phi)
        return x, y, phi + sign * math.pi / 2, sign / self.radius


CORNER_NODE_SPEED = 1.5
"""1: on a corner arc the target slows so that no node moves faster than this many times v_T
(a node D off the target moves at up to v (1 + D/ρ) there; unslowed, a node 0.93 m behind on a
0.27 m arc ran at 4.4 v_T = 0.23 m/s, faster than the robots' 0.15 m/s: stuck behind it)."""
CORNER_RADIUS = 0.3
"""m: default turning radius of a polyline's corners. A sharp corner turns the structure at once: a
node D behind the target jumps 2 D sin(α/2) in one period (0.55 m for D = 0.8 m at 40°, issue 10).
On an arc of radius ρ the heading turns continuously; a node would move at up to v_T (1 + D/ρ), so
the target takes the arc slower (:data:`CORNER_NODE_SPEED`). 0.3 m keeps the detour from each
waypoint small, ρ (1/cos(α/2) - 1): 4.6 cm at 60° (docs/controller.md §13.4)."""


class _Leg(NamedTuple):
    """One piece of a rounded polyline: a straight leg (``radius`` 0) or a circular arc."""

    length: float
    """m."""
    x: float
    """m, the start point (straight) or the centre (arc)."""
    y: float
    heading: float
    """rad, the heading at the start."""
    radius: float = 0.0
    """m, the arc's radius (0: straight)."""
    sign: float = 1.0
    """+1 counter-clockwise, -1 clockwise (arcs)."""


class PolylinePath(Path):
    """Straight legs through waypoints (m), each corner rounded by a circular arc of ``corner_radius``
    (m) tangent to both legs (the paper's sharp corners with 0); the target stops at the last one.

    An arc's tangent points lie ``corner_radius`` tan(α/2) from its waypoint (α the turn); where
    that is more than half of either leg, the arc's radius shrinks to fit (a U-turn, α = π, stays
    sharp). The path misses a corner's waypoint by ρ (1/cos(α/2) - 1).
    """

    def __init__(self, points: list[tuple[float, float]], corner_radius: float = CORNER_RADIUS) -> None:
        if len(points) < 2:
            raise ValueError("a polyline needs at least two waypoints")
        if not corner_radius >= 0:
            raise ValueError(f"a polyline's corner_radius must be >= 0 m, got {corner_radius!r}")
        self.points = [(float(x), float(y)) for x, y in points]
        for (x0, y0), (x1, y1) in itertools.pairwise(self.points):
            if math.hypot(x1 - x0, y1 - y0) == 0:
                raise ValueError(f"two consecutive waypoints are equal: {(x0, y0)}")
        self.corner_radius = corner_radius
        self.legs = _rounded_legs(self.points, corner_radius)
        self.cumulative = [0.0]
        for leg in self.legs:
            self.cumulative.append(self.cumulative[-1] + leg.length)
        self.length = self.cumulative[-1]

    def travelled(self, u: float, offset: float) -> tuple[float, float]:
        """(s (m), speed factor) after ``u`` m at full speed: each corner arc of radius ρ is
        travelled at min(1, :data:`CORNER_NODE_SPEED` / (1 + ``offset`` / ρ)) of the speed."""
        done = 0.0  # m at full speed
        for i, (leg, factor) in enumerate(zip(self.legs, self._factors(offset), strict=True)):
            needed = leg.length / factor
            if u <= done + needed or i == len(self.legs) - 1:
                return min(self.length, self.cumulative[i] + (u - done) * factor), factor
            done += needed
        return self.length, 1.0

    def full_speed_length(self, offset: float) -> float:
        return sum(leg.length / factor for leg, factor in zip(self.legs, self._factors(offset), strict=True))

    def _factors(self, offset: float) -> list[float]:
        """The speed factor of each leg (1 on straight ones) for nodes up to ``offset`` m from the target."""
        return [min(1.0, CORNER_NODE_SPEED / (1.0 + offset / leg.radius)) if leg.radius else 1.0 for leg in self.legs]

    def at(self, s: float) -> tuple[float, float, float, float]:
        s = min(max(s, 0.0), self.length)
        # the first piece that ends at or after s (a joint belongs to the piece it ends)
        i = min(bisect.bisect_left(self.cumulative, s, 1), len(self.legs)) - 1
        leg = self.legs[i]
        along = s - self.cumulative[i]
        if leg.radius == 0:
            return leg.x + along * math.cos(leg.heading), leg.y + along * math.sin(leg.heading), leg.heading, 0.0
        heading = leg.heading + leg.sign * along / leg.radius
        normal = heading - leg.sign * math.pi / 2  # from the centre to the point
        x, y = leg.x + leg.radius * math.cos(normal), leg.y + leg.radius * math.sin(normal)
        return x, y, math.remainder(heading, math.tau), leg.sign / leg.radius


def _rounded_legs(points: list[tuple[float, float]], radius: float) -> list[_Leg]:
    """The straight legs and corner arcs of the polyline through ``points`` (m), corners of ``radius`` (m)."""
    lengths = [math.hypot(x1 - x0, y1 - y0) for (x0, y0), (x1, y1) in itertools.pairwise(points)]
    headings = [math.atan2(y1 - y0, x1 - x0) for (x0, y0), (x1, y1) in itertools.pairwise(points)]
    cut = [0.0] * len(points)  # m cut off the legs at each waypoint by its arc
    arcs: dict[int, _Leg] = {}
    for i in range(1, len(points) - 1):
        turn = math.remainder(headings[i] - headings[i - 1], math.tau)
        half = abs(turn) / 2
        if radius == 0 or half < 1e-9 or math.pi / 2 - half < 1e-9:
            continue  # no corner, or a U-turn: no tangent arc
        tangent = min(radius * math.tan(half), lengths[i - 1] / 2, lengths[i] / 2)
        rho = tangent / math.tan(half)
        sign = 1.0 if turn > 0 else -1.0
        cut[i] = tangent
        bx, by = points[i][0] - tangent * math.cos(headings[i - 1]), points[i][1] - tangent * math.sin(headings[i - 1])
        cx, cy = bx - sign * rho * math.sin(headings[i - 1]), by + sign * rho * math.cos(headings[i - 1])
        arcs[i] = _Leg(rho * abs(turn), cx, cy, headings[i - 1], rho, sign)
    legs = []
    for i, (length, heading) in enumerate(zip(lengths, headings, strict=True)):
        x0, y0 = points[i][0] + cut[i] * math.cos(heading), points[i][1] + cut[i] * math.sin(heading)
        legs.append(_Leg(length - cut[i] - cut[i + 1], x0, y0, heading))
        if i + 1 in arcs:
            legs.append(arcs[i + 1])
    return legs


@dataclass(frozen=True)
class Trajectory:
    """The main target's motion: a path travelled at ``speed`` m/s.

    ``pauses`` are (start, end) time windows (s) in which the target stands
    still; from ``stop_time`` (s) it stops for good; it also stops at the end of
    a finite path.
    """

    path: Path
    speed: float
    pauses: tuple[tuple[float, float], ...] = ()
    stop_time: float = math.inf

    def moving_time(self, t: float) -> float:
        """Seconds of motion up to time ``t`` (s)."""
        t_end = min(t, self.stop_time)
        paused = sum(max(0.0, min(end, t_end) - start) for start, end in self.pauses if start < t_end)
        return max(0.0, t_end - paused)

    def state(self, t: float, offset: float = 0.0) -> TargetState:
        """The main target at time ``t`` (s), for nodes up to ``offset`` m from it (a polyline's
        corners are slowed for them: :meth:`PolylinePath.travelled`)."""
        s, factor = self.path.travelled(self.speed * self.moving_time(t), offset)
        moving = t < self.stop_time and not any(start <= t < end for start, end in self.pauses)
        moving = moving and s < self.path.length
        x, y, theta, curvature = self.path.at(s)
        v = self.speed * factor if moving else 0.0
        return TargetState(x, y, theta, v, v * curvature)

    def scaled(self, factor: float) -> Trajectory:
        """The same path at ``factor`` times the speed (pauses and stop unchanged)."""
        return Trajectory(self.path, self.speed * factor, self.pauses, self.stop_time)


def node_state(target: TargetState, node: Node) -> TargetState:
    """Pose and motion of ``node`` for the main target ``target``."""
    angle = target.theta + node.angle
    x = target.x + node.distance * math.cos(angle)
    y = target.y + node.distance * math.sin(angle)
    vx = target.v * math.cos(target.theta) - target.omega * node.distance * math.sin(angle)
    vy = target.v * math.sin(target.theta) + target.omega * node.distance * math.cos(angle)
    speed = math.hypot(vx, vy)
    heading = math.atan2(vy, vx) if speed > 1e-9 else target.theta
    return TargetState(x, y, heading, speed, target.omega)


@dataclass(frozen=True)
class Formation:
    """The nodes of the virtual structure and the trajectory of its main target."""

    trajectory: Trajectory
    nodes: tuple[Node, ...]

    def target(self, t: float) -> TargetState:
        """The main target at time ``t`` (s)."""
        return self.trajectory.state(t, self.reach)

    @functools.cached_property
    def reach(self) -> float:
        """m, the farthest any node is from the main target."""
        return max((node.distance for node in self.nodes), default=0.0)

    def active_nodes(self, t: float) -> dict[int, TargetState]:
        """Node id → node state for every node active at time ``t`` (s)."""
        target = self.target(t)
        return {node.node_id: node_state(target, node) for node in self.nodes if node.active(t)}
