"""The one control law of both controllers: eqs. (20a), (20b), (21), (23). Pure.

    v = v_max - (v_max - v_T) exp(-d_S² / σ²)                (20a)
    ω = ω_S + k1 θ̃,   θ̃ = wrap(θ_S - θ)                      (20b, 21)
    V = ½ θ̃²                                                 (23)

then saturation to the wheel limits of the robot's firmware profile
(docs/controller.md §5.4): ω clipped first, v lowered to fit; while attracting, ω is clipped further
rather than letting v drop below v_T, so that b = v_T / v stays ≤ 1.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from khepera.units import DEFAULT_GEOMETRY, Geometry, saturate, wrap_angle


class Command(NamedTuple):
    """Output of the control law: v (m/s), ω (rad/s), heading error θ̃ (rad), Lyapunov value V (rad²)."""

    v: float
    omega: float
    heading_error: float
    lyapunov: float


def linear_speed(d: float, v_max: float, v_target: float, sigma: float) -> float:
    """Eq. (20a): the robot's linear speed (m/s) at distance ``d`` (m) from its set-point."""
    return v_max - (v_max - v_target) * math.exp(-(d * d) / (sigma * sigma))


def control(
    theta_s: float,
    omega_s: float,
    theta: float,
    v: float,
    *,
    k1: float,
    wheel_max: float,
    v_floor: float = 0.0,
    geometry: Geometry = DEFAULT_GEOMETRY,
) -> Command:
    """Eq. (20b) on set-point heading ``theta_s`` (rad) and its rate ``omega_s`` (rad/s), then saturation.

    ``v`` is eq. (20a)'s speed (m/s); ``v_floor`` (m/s) is the speed saturation
    should not go below (v_T while attracting), by clipping ω instead.
    """
    error = wrap_angle(theta_s - theta)
    omega = omega_s + k1 * error
    half = geometry.axle_track / 2.0
    if v_floor > 0.0 and v >= v_floor:
        omega_room = max(0.0, (wheel_max - v_floor) / half)
        omega = max(-omega_room, min(omega_room, omega))
    v_sat, omega_sat = saturate(v, omega, wheel_max, geometry)
    return Command(v_sat, omega_sat, error, 0.5 * error * error)
