"""Attraction to a dynamical target: eq. (12) and its rate. Pure.

    γ = atan2(e_y, e_x),  b = v_T / v,  θ_S = γ + arcsin(b sin(θ_T - γ))    (7, 12)

Edge cases (docs/controller.md §4): the arcsin argument is clamped to [-1, 1]; atan2
instead of atan. On the node (entered below ``epsilon_d``, left above
2 ``epsilon_d``: hysteresis against pose noise) the set-point is the node's own
heading (eq. 15's limit) and the speed corrects the along-track error,
v = v_T + ALONG_TRACK_GAIN · e_along (≥ 0): a robot a centimetre *ahead* of its
node slows down instead of taking eq. (16)'s set-point, which points backwards
and would turn it around (PROPOSAL; the paper keeps v ≥ v_T, which only holds
its analysis outside this zone).

ω_S = dθ_S/dt is analytic (docs/controller.md §5.2 a), from the robot's actual speed and
heading, so it needs no finite difference that would amplify camera noise.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from khepera.units import wrap_angle

from .control_law import linear_speed
from .formation import TargetState

ALONG_TRACK_GAIN = 1.0
"""1/s: speed correction per metre of along-track error while on the node."""


class AttractionSetpoint(NamedTuple):
    """θ_S (rad), ω_S (rad/s), d (m) to the node, the speed v (m/s), and whether the robot is on its node."""

    theta_s: float
    omega_s: float
    d: float
    v: float
    on_node: bool


def attraction_setpoint(
    x: float,
    y: float,
    theta: float,
    v_robot: float,
    node: TargetState,
    *,
    v_max: float,
    sigma: float,
    epsilon_d: float,
    was_on_node: bool = False,
) -> AttractionSetpoint:
    """The attraction controller's set-point for a robot at (x, y) (m), heading θ (rad), moving at ``v_robot`` (m/s).

    ``node`` is the dynamical target T_j; ``v_max`` (m/s), ``sigma`` (m) are eq. (20a)'s, the robot
    is on its node below ``epsilon_d`` (m), or below 2 ``epsilon_d`` if it ``was_on_node``.
    """
    ex, ey = node.x - x, node.y - y
    d = math.hypot(ex, ey)
    v = linear_speed(d, v_max, node.v, sigma)
    if d < epsilon_d or (was_on_node and d < 2.0 * epsilon_d):
        along = ex * math.cos(node.theta) + ey * math.sin(node.theta)
        v_on_node = max(0.0, min(v_max, node.v + ALONG_TRACK_GAIN * along))
        return AttractionSetpoint(node.theta, node.omega, d, v_on_node, True)
    gamma = math.atan2(ey, ex)
    b = node.v / v if v > 0 else 1.0
    phi = node.theta - gamma
    argument = max(-1.0, min(1.0, b * math.sin(phi)))
    theta_s = wrap_angle(gamma + math.asin(argument))
    # analytic rate (docs/controller.md §5.2 a)
    d_dot = node.v * math.cos(phi) - v_robot * math.cos(theta - gamma)
    gamma_dot = (node.v * math.sin(phi) - v_robot * math.sin(theta - gamma)) / d
    v_dot = (v_max - node.v) * (2.0 * d * d_dot / (sigma * sigma)) * math.exp(-(d * d) / (sigma * sigma))
    b_dot = -node.v * v_dot / (v * v) if v > 0 else 0.0
    root = math.sqrt(max(1e-6, 1.0 - argument * argument))
    omega_s = gamma_dot + (b_dot * math.sin(phi) + b * math.cos(phi) * (node.omega - gamma_dot)) / root
    return AttractionSetpoint(theta_s, omega_s, d, v, False)
