"""Limit-cycle obstacle avoidance: eqs. (17)-(19) and Algorithm 2, as control-notes §2-§3 settle them. Pure.

Activation (notes §12.1): an obstacle constrains the robot when the robot is
inside its influence circle R_I = R_O + R_r + Δ, the segment robot → node cuts
that circle, and the robot has not passed the obstacle yet (x_O ≤ 0); the
closest by d - R_I wins and is latched with its sense until the robot leaves
the circle (d > R_I). Inside R_O + R_r + Δ/2 of any obstacle the robot avoids it
regardless (hard override, starting repulsive). A node inside an influence
circle shrinks that circle so attraction and avoidance do not chatter.

Obstacle frame: X_O from the obstacle centre to the robot's own node, Y_O at
+90°; y_O ≥ 0 → clockwise (17), else counter-clockwise (18). Phases: x_O ≤ 0 →
attractive, R_c = R_I - ξ; x_O > 0 → repulsive, R_c grows by ξ = xi_rate·T_e per
step, capped at R_I + Δ. Once repulsive, the phase is latched until the robot
leaves the circle (the node moves, so x_O can change sign again; re-entering
the attractive phase would make the robot circle the obstacle).

Field: normalised, μ-weighted (notes §3.4), in world-aligned axes:
ẋ̄ = m ȳ + μ x̄ (1 - ρ̄²), ẏ̄ = -m x̄ + μ ȳ (1 - ρ̄²), θ_S = atan2(ẏ̄, ẋ̄); ω_S analytic (§5.2 a').
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from .params import ControllerParams

CLOCKWISE = 1
COUNTER_CLOCKWISE = -1
SHRINK_EPSILON = 0.005
"""m: how far inside the node the shrunken influence circle ends."""


class Circle(NamedTuple):
    """Something round to avoid: a key naming it, centre (m), radius (m)."""

    key: str
    x: float
    y: float
    radius: float


@dataclass
class Avoidance:
    """The latched state of one avoidance manoeuvre."""

    key: str
    sense: int
    influence: float
    rc: float
    phase: str = "attractive"


class AvoidanceSetpoint(NamedTuple):
    """θ_S (rad), ω_S (rad/s), d_S = |p - c| (m), and whether the phase just changed."""

    theta_s: float
    omega_s: float
    d_s: float
    phase_changed: bool


def obstacle_frame(px: float, py: float, tx: float, ty: float, cx: float, cy: float) -> tuple[float, float]:
    """(x_O, y_O) of the robot at (px, py) in the frame of obstacle (cx, cy) toward node (tx, ty)."""
    ux, uy = tx - cx, ty - cy
    norm = math.hypot(ux, uy)
    if norm < 1e-12:
        ux, uy, norm = 1.0, 0.0, 1.0
    ux, uy = ux / norm, uy / norm
    rx, ry = px - cx, py - cy
    return rx * ux + ry * uy, ux * ry - uy * rx


def segment_hits_disc(px: float, py: float, tx: float, ty: float, cx: float, cy: float, radius: float) -> bool:
    """True when the segment (px, py) → (tx, ty) comes within ``radius`` of (cx, cy)."""
    dx, dy = tx - px, ty - py
    fx, fy = px - cx, py - cy
    length2 = dx * dx + dy * dy
    t = 0.0 if length2 == 0 else max(0.0, min(1.0, -(fx * dx + fy * dy) / length2))
    return math.hypot(fx + t * dx, fy + t * dy) <= radius


def influence_radius(circle: Circle, tx: float, ty: float, params: ControllerParams) -> float:
    """R_I of ``circle``, shrunk when the node (tx, ty) lies inside it (notes §2.5)."""
    full = circle.radius + params.robot_radius + params.delta
    node_distance = math.hypot(tx - circle.x, ty - circle.y)
    if node_distance < full:
        return max(circle.radius + params.robot_radius + params.target_margin, node_distance - SHRINK_EPSILON)
    return full


def select_obstacle(
    px: float, py: float, tx: float, ty: float, obstacles: list[Circle], period: float, params: ControllerParams
) -> Avoidance | None:
    """The obstacle to start avoiding now, latched with its sense and R_c, or None."""
    best: tuple[float, float, Avoidance] | None = None
    for circle in obstacles:
        r_i = influence_radius(circle, tx, ty, params)
        d = math.hypot(px - circle.x, py - circle.y)
        x_o, y_o = obstacle_frame(px, py, tx, ty, circle.x, circle.y)
        sense = CLOCKWISE if y_o >= 0 else COUNTER_CLOCKWISE
        hard = d < circle.radius + params.robot_radius + params.delta / 2 and d < r_i
        if hard:
            candidate = Avoidance(circle.key, sense, r_i, max(d, 1e-3), "repulsive")
        elif d <= r_i and x_o <= 0 and segment_hits_disc(px, py, tx, ty, circle.x, circle.y, r_i):
            candidate = Avoidance(circle.key, sense, r_i, r_i - params.xi_rate * period)
        else:
            continue
        rank = (d - r_i, d)
        if best is None or rank < best[:2]:
            best = (rank[0], rank[1], candidate)
    return None if best is None else best[2]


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
) -> AvoidanceSetpoint:
    """Advance the latched manoeuvre ``state`` by one period and return the set-point."""
    xi = params.xi_rate * period
    x_o, _ = obstacle_frame(px, py, tx, ty, circle.x, circle.y)
    previous_phase = state.phase
    rc_dot = 0.0
    if x_o <= 0 and state.phase != "repulsive":
        state.rc = state.influence - xi
    else:
        state.phase = "repulsive"
        cap = state.influence + params.delta
        if state.rc + xi <= cap:
            state.rc += xi
            rc_dot = params.xi_rate
        else:
            state.rc = cap
    m = state.sense
    rc = state.rc
    xb, yb = (px - circle.x) / rc, (py - circle.y) / rc
    g = params.mu * (1.0 - xb * xb - yb * yb)
    fx = m * yb + xb * g
    fy = -m * xb + yb * g
    theta_s = math.atan2(fy, fx)
    # analytic rate of θ_S along the robot's motion (notes §5.2 a')
    xb_dot = v_robot * math.cos(theta) / rc - xb * rc_dot / rc
    yb_dot = v_robot * math.sin(theta) / rc - yb * rc_dot / rc
    fx_dot = (g - 2 * params.mu * xb * xb) * xb_dot + (m - 2 * params.mu * xb * yb) * yb_dot
    fy_dot = (-m - 2 * params.mu * xb * yb) * xb_dot + (g - 2 * params.mu * yb * yb) * yb_dot
    norm2 = fx * fx + fy * fy
    omega_s = (fx * fy_dot - fy * fx_dot) / norm2 if norm2 > 1e-12 else 0.0
    d_s = math.hypot(px - circle.x, py - circle.y)
    return AvoidanceSetpoint(theta_s, omega_s, d_s, state.phase != previous_phase)
