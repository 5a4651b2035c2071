"""Moving obstacles: what the controller avoids when an obstacle has a velocity. Pure.

The paper's obstacles stand still. A moving one (a box carried across the arena, a robot that does
not cooperate; its velocity from the camera's track or, in the emulated world, its path) is avoided
with the same limit cycle, around where it is *now*, with its radius R_O grown by the distance it
covers in the reaction time: R_O' = R_O + |v|·T_r, so R_I = R_O' + R_r + Δ. The circle moves with
the obstacle every period; growing it keeps the robot out of the part of the floor the obstacle
will cover before the robot can have turned away. A still obstacle is unchanged.
"""

from __future__ import annotations

import math

from .avoidance import Circle


def swept(circle: Circle, reaction_time: float) -> Circle:
    """``circle`` grown by the distance (m) it covers at its speed (m/s) in ``reaction_time`` (s)."""
    speed = math.hypot(circle.vx, circle.vy)
    return circle if speed == 0.0 else circle._replace(radius=circle.radius + speed * reaction_time)
