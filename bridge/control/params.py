"""Controller parameters, SI units, with the values docs/controller.md §7.2 recommends."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields


@dataclass(frozen=True)
class ControllerParams:
    """Gains and margins of one robot's controller.

    Attributes:
        v_max: m/s, the robot's top linear speed in eq. (20a).
        sigma: m, the distance scale of eq. (20a); 2 cm is reached ~5 s after pursuit at 0.10.
        k1: 1/s, heading gain of eq. (20b).
        mu: 1, pull of the normalised limit-cycle field onto its orbit (docs/controller.md §3.4).
        robot_radius: m, R_r: radius of the circle holding a robot's body.
        delta: m, Δ: safety margin in R_I = R_O + R_r + Δ.
        xi_rate: m/s, growth rate of R_c in the repulsive phase (ξ = xi_rate · T_e).
        epsilon_d: m, below this distance to its node the robot takes the node's heading (eq. 15).
        hysteresis: m, a robot changes node only for one closer by more than this.
        avoid_robots: treat higher-priority robots as moving obstacles (beyond the paper).
        target_margin: m, Δ_min of the shrunken influence circle when a node lies inside one (docs/controller.md §2.5).
        unreachable_margin: m, a moving node closer than R_O + R_r + unreachable_margin to an
            obstacle's centre is unreachable: the robot holds the limit cycle at R_I around that
            obstacle until the node comes out, instead of shrinking the circle onto the obstacle
            and following the node in (issue 10: a robot safety-stopped 1.5 mm from an obstacle
            for good). 3 cm: a node moving into the band beyond R_O + R_r + target_margin goes on
            into the obstacle; a node that stands still is unreachable only within
            R_O + R_r + target_margin, where the shrunken circle would hold it.
        tie_tolerance: m, two obstacles whose depths inside their influence circles (d - R_I)
            differ by less than this are equally near: the one of better rank (obstacles, then
            robots by priority), then of smaller key, is avoided, so pose noise cannot make the
            choice flip between two equidistant bodies every period (issue 10: four robots 1.1 cm
            apart spinning for 50 s); likewise two free nodes in the assignment (the smaller id).
            Above the 2 mm pose noise of a ceiling camera.
        make_way: m, a robot that holds its node more closely (by ``hysteresis``) than a robot of
            lower priority holds its own, and stands within this of that robot's node, makes way for
            it: it avoids it by the limit cycle, and the other drives on past it (docs/controller.md
            §13.6). Without it a robot of low priority whose node lay between or beyond robots on
            theirs (nodes 0.22 m apart leave 9 cm gaps between bodies) pushed into a gap, was
            escaped out of it and tried again until the run ended 0.3-1.1 m off (issue 10: 22 of
            1000 generated scenes). 2 R_I of a robot (0.34 m): the structure's neighbouring nodes.
        parking_distance: m, a robot left without a node waits this far behind the circle holding
            the structure's nodes, at its own slot (docs/controller.md §13.5), and follows it there,
            instead of stopping dead where it is, possibly in the structure's path (issue 10:
            diamond → triangle).
        parking: whether a robot left without a node parks (``parking_distance``) or stops.
        exit_margin: m, avoidance ends at d > R_I + exit_margin: hysteresis against pose noise, which
            otherwise pushes a robot orbiting at R_I - ξ across R_I and back every few periods.
        perception_range: m, obstacles and robots whose surface is farther than this are ignored
            (about five influence radii; keeps a robot's step O(N) in a large flotilla).
        reaction_time: s, a moving obstacle (tracked or scripted velocity) is avoided as the circle
            around where it is now, its radius grown by the distance it covers in this time
            (:func:`bridge.control.moving.swept`): the time a robot needs to leave the obstacle's way
            at the paper's speeds, so one crossing the formation's path at 5 cm/s does not reach it.
    """

    v_max: float = 0.15
    sigma: float = 0.10
    k1: float = 3.0
    mu: float = 3.0
    robot_radius: float = 0.065
    delta: float = 0.04
    xi_rate: float = 0.025
    epsilon_d: float = 0.01
    hysteresis: float = 0.04
    avoid_robots: bool = True
    target_margin: float = 0.01
    unreachable_margin: float = 0.03
    tie_tolerance: float = 0.005
    make_way: float = 0.34
    parking_distance: float = 0.3
    parking: bool = True
    exit_margin: float = 0.01
    perception_range: float = 1.0
    reaction_time: float = 2.0

    def __post_init__(self) -> None:
        for field in fields(self):
            value = getattr(self, field.name)
            if field.type == "bool":
                continue
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"controller parameter {field.name} must be a positive number, got {value!r}")

    def influence_radius(self, obstacle_radius: float) -> float:
        """R_I = R_O + R_r + Δ (m) for an obstacle of radius ``obstacle_radius`` R_O (m)."""
        return obstacle_radius + self.robot_radius + self.delta
