"""The safety supervisor: what a robot may do whatever its controller wants. Pure.

Checked for every robot every control period, after its agent and before its
driver:

* **stale pose**: a pose older than ``max_pose_age`` (from the frame's capture
  time) stops the robot; losing the camera makes every pose stale;
* **arena**: a robot whose body leaves the arena may only move back in, or turn in place;
* **contact**: a robot whose body is within ``min_gap`` of another robot's or an
  obstacle's may only move away from it, or turn in place (below the controller's own
  margins). Turning a round robot on the spot closes no gap, and without it a robot facing a
  body that does not move (an obstacle) could never turn away: it would stay stopped for good;
* **battery**: a voltage under ``min_battery`` stops the robot for good;
* **blocked motor**: a wheel measured far below its set-point for
  ``blocked_time`` stops the robot for good;
* **slow link**: a link whose commands lag more than ``max_link_lag`` is a
  failed link (handled by the runtime: the robot leaves and rejoins).

Stale pose, arena and contact release the robot as soon as the situation
clears; battery and blocked motor need a person. :meth:`SafetySupervisor.decide` says what may go:
the command, the command turned into a turn in place (v = 0, its ω), or a stop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, NamedTuple

from .control.avoidance import Circle
from .control.pose import Pose

BATTERY_CONFIRMATIONS = 3
"""Consecutive low battery readings (one per control period once a low one came) before stopping."""


def arena_bounds(config: Any) -> tuple[float, float, float, float]:
    """(x_min, x_max, y_min, y_max) m of a configuration's arena, as the controller takes it."""
    a = config.arena
    return a.x_min, a.x_max, a.y_min, a.y_max


@dataclass(frozen=True)
class Arena:
    """The floor the robots may use, metres in the world frame."""

    x_min: float
    x_max: float
    y_min: float
    y_max: float

    def contains(self, x: float, y: float, margin: float = 0.0) -> bool:
        """Whether (x, y) m lies at least ``margin`` m inside the arena."""
        return self.x_min + margin <= x <= self.x_max - margin and self.y_min + margin <= y <= self.y_max - margin


@dataclass(frozen=True)
class SafetyLimits:
    """Thresholds of the supervisor; lengths m, times s, volts, ratio 1."""

    max_pose_age: float = 0.2
    min_gap: float = 0.005
    min_battery: float = 6.8
    blocked_ratio: float = 0.3
    blocked_time: float = 1.0
    blocked_min_setpoint: int = 3000
    battery_period: float = 5.0
    speed_check_period: float = 0.1
    max_link_lag: float = 0.1
    """s: a link whose commands take longer than this has failed (late set-points steer blind)."""


class Decision(NamedTuple):
    """What the supervisor lets a robot do this period.

    Attributes:
        v: m/s, the linear speed allowed (0 when the robot may only turn in place or must stop).
        omega: rad/s, the turn rate allowed (0 when it must stop).
        reason: why the command was changed ('' when it goes as it is).
        stopped: the robot must stand still (``reason`` says why).
    """

    v: float
    omega: float
    reason: str
    stopped: bool


@dataclass
class _RobotSafety:
    latched: str = ""
    blocked_since: float | None = None
    last_speed_check: float = -1e9
    low_battery_readings: int = 0


@dataclass
class SafetySupervisor:
    """Per-robot safety decisions for one run."""

    limits: SafetyLimits
    arena: Arena
    body_radius: float
    obstacles: list[Circle]
    _robots: dict[str, _RobotSafety] = field(default_factory=dict)

    def _state(self, robot_id: str) -> _RobotSafety:
        return self._robots.setdefault(robot_id, _RobotSafety())

    def latched(self, robot_id: str) -> str:
        """Why a robot is stopped for good ('' if it is not)."""
        return self._state(robot_id).latched

    def record_battery(self, robot_id: str, volts: float) -> str:
        """Note a battery reading; returns the stop reason it causes, if any.

        A low reading must be confirmed by :data:`BATTERY_CONFIRMATIONS` consecutive ones (a
        corrupted answer can parse as a low voltage); :meth:`battery_suspect` asks for a re-read.
        """
        state = self._state(robot_id)
        if volts >= self.limits.min_battery:
            state.low_battery_readings = 0
            return state.latched
        state.low_battery_readings += 1
        if state.low_battery_readings >= BATTERY_CONFIRMATIONS and not state.latched:
            state.latched = f"battery low: {volts:.2f} V < {self.limits.min_battery:.2f} V"
        return state.latched

    def battery_suspect(self, robot_id: str) -> bool:
        """True while a low reading waits for confirmation."""
        return self._state(robot_id).low_battery_readings > 0

    def record_speed(self, robot_id: str, t: float, setpoint: tuple[int, int], measured: tuple[int, int]) -> str:
        """Note measured wheel speeds against the set-point; returns the stop reason it causes, if any."""
        state = self._state(robot_id)
        if t - state.last_speed_check > 3 * self.limits.speed_check_period:
            state.blocked_since = None  # a gap in readings (a link failure, a rejoin): start afresh
        state.last_speed_check = t
        stuck = []
        for side, wanted, got in zip(("left", "right"), setpoint, measured, strict=True):
            if abs(wanted) >= self.limits.blocked_min_setpoint and abs(got) < self.limits.blocked_ratio * abs(wanted):
                stuck.append(side)
        if not stuck:
            state.blocked_since = None
        elif state.blocked_since is None:
            state.blocked_since = t
        elif t - state.blocked_since >= self.limits.blocked_time and not state.latched:
            state.latched = (
                f"{' and '.join(stuck)} motor blocked: measured speed under "
                f"{self.limits.blocked_ratio:.0%} of the set-point for {t - state.blocked_since:.1f} s"
            )
        return state.latched

    def decide(
        self,
        robot_id: str,
        pose: Pose | None,
        now: float,
        v: float,
        omega: float,
        others: list[tuple[float, float]],
        dt: float,
    ) -> Decision:
        """What of the command (``v`` m/s, ``omega`` rad/s, acting ``dt`` s) the robot may do now.

        ``now`` (s) is the command time the pose's age is measured at; ``others`` the (x, y) m of
        the other robots. A robot outside the arena, or within ``min_gap`` of a body, whose command
        would not improve that keeps its ω with v = 0 (a turn in place leaves every gap as it is).
        """
        state = self._state(robot_id)
        if state.latched:
            return Decision(0.0, 0.0, state.latched, True)
        if pose is None:
            return Decision(0.0, 0.0, "no pose: robot not seen", True)
        age = pose.age(now)
        if age > self.limits.max_pose_age:
            reason = f"pose {age * 1000:.0f} ms old (limit {self.limits.max_pose_age * 1000:.0f} ms)"
            return Decision(0.0, 0.0, reason, True)
        reason = self._confined(pose, v, others, dt)
        if reason:
            return Decision(0.0, omega, f"turn in place only: {reason}", False)
        return Decision(v, omega, "", False)

    def _confined(self, pose: Pose, v: float, others: list[tuple[float, float]], dt: float) -> str:
        """Why the robot at ``pose`` may not move at ``v`` m/s for ``dt`` s ('' when it may)."""
        x, y, theta = pose.x, pose.y, pose.theta
        nx, ny = x + v * dt * math.cos(theta), y + v * dt * math.sin(theta)
        r = self.body_radius
        a = self.arena
        outside = max(a.x_min + r - x, x - (a.x_max - r), a.y_min + r - y, y - (a.y_max - r))
        if outside > 0:
            after = max(a.x_min + r - nx, nx - (a.x_max - r), a.y_min + r - ny, ny - (a.y_max - r))
            if after >= outside and v != 0.0:
                return f"outside the arena by {outside * 100:.1f} cm"
        for kind, cx, cy, radius in [("robot", ox, oy, r) for ox, oy in others] + [
            ("obstacle", o.x, o.y, o.radius) for o in self.obstacles
        ]:
            gap = math.hypot(x - cx, y - cy) - r - radius
            if gap < self.limits.min_gap and v != 0.0 and math.hypot(nx - cx, ny - cy) - r - radius <= gap:
                return f"{gap * 100:.1f} cm from a {kind} body (limit {self.limits.min_gap * 100:.1f} cm)"
        return ""
