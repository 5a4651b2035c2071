"""A kinematic world of emulated Khepera III robots and circular obstacles.

Robots are unicycles driven by the wheel speeds of their emulated firmware
(:mod:`sim.firmware`), integrated exactly along arcs in physics steps of at most
``physics_dt`` seconds. The world is integrated lazily: anything that reads or
commands a robot first brings the world up to ``clock.now()``. On a
:class:`~khepera.clock.VirtualClock` the owner advances the clock; on a
:class:`~khepera.clock.RealClock` the world follows wall time (the pty and TCP servers
also bring it up to date while their hosts are quiet).

Physics does not wait for a command: over a gap longer than :data:`LONG_GAP` in which
every robot is settled (wheels at their set-points or targets, no Braitenberg mode, no
fault starting or ending), the wheel speeds are constant, so the world advances in one
exact arc per robot instead of ``gap / physics_dt`` steps, and an answer after any idle
time costs its byte time, not the idle time.

Not modelled: collisions (bodies pass through each other and through obstacles;
contacts are counted by whoever checks clearances), wheel slip, floor friction,
arena walls. Modelled for odometry: each wheel's true diameter (``wheel_scale``) and the true axle
track (the robot's ``geometry``) may differ from what the host assumes. Worlds never share state;
a world created with a ``name`` is registered so that ``kh3sim://<robot>?world=<name>`` links attach to it.

Units: metres, radians, seconds.
"""

from __future__ import annotations

import math
import threading
import weakref
from collections.abc import Callable
from dataclasses import dataclass, field

from khepera.clock import Clock
from khepera.units import DEFAULT_GEOMETRY, Geometry, wrap_angle

from .errors import SimError
from .faults import FaultPlan
from .firmware import Khepera3Firmware

LONG_GAP = 1.0
"""Seconds: a gap at least this long in which every robot is settled is integrated in one step."""


@dataclass
class Obstacle:
    """A circular obstacle: centre (m), radius (m), marker height above the floor (m).

    ``motion`` (world time s → centre (x, y) m) makes it move: a box carried across the arena, a
    robot that does not cooperate. The world moves it whenever it is brought up to date.
    """

    x: float
    y: float
    radius: float
    height: float = 0.10
    name: str = ""
    """What the configuration calls it (a marker's ``name`` in the synthetic camera's table)."""
    motion: Callable[[float], tuple[float, float]] | None = None

    def __post_init__(self) -> None:
        if not self.radius > 0:
            raise SimError(f"obstacle radius must be > 0 m, got {self.radius!r}")


@dataclass
class Pose:
    """Position (m) and heading (rad) on the floor."""

    x: float
    y: float
    theta: float


@dataclass
class EmulatedRobot:
    """One robot in a world: its body pose, geometry, firmware and faults."""

    robot_id: str
    pose: Pose
    geometry: Geometry
    firmware: Khepera3Firmware
    faults: FaultPlan = field(default_factory=FaultPlan)
    distance_travelled: float = 0.0
    wheel_scale: tuple[float, float] = (1.0, 1.0)
    """Ground travel per unit of wheel travel the encoders count, (left, right): real wheels differ
    from their nominal diameter (manufacturing, tyre wear), which is what makes odometry drift."""

    def faults_active(self, now: float) -> FaultPlan | None:
        """The robot's fault plan if it is active at ``now``, else ``None``."""
        return self.faults if self.faults.active(now) else None


_REGISTRY: weakref.WeakValueDictionary[str, World] = weakref.WeakValueDictionary()
_REGISTRY_LOCK = threading.Lock()


def get_world(name: str) -> World:
    """The registered world called ``name``; :class:`SimError` names the known ones."""
    with _REGISTRY_LOCK:
        world = _REGISTRY.get(name)
        if world is None:
            known = ", ".join(sorted(_REGISTRY)) or "none"
            raise SimError(f"no emulated world named {name!r} (registered worlds: {known})")
        return world


class World:
    """Robots and obstacles integrated on one clock.

    Args:
        clock: the world's time source.
        name: registers the world for ``kh3sim://…?world=<name>`` links; must be
            unique among live worlds.
        physics_dt: longest integration step, seconds.
    """

    def __init__(self, clock: Clock, *, name: str | None = None, physics_dt: float = 0.005) -> None:
        if not physics_dt > 0:
            raise SimError(f"physics_dt must be > 0 s, got {physics_dt!r}")
        self.clock = clock
        self.name = name
        self.physics_dt = physics_dt
        self.robots: dict[str, EmulatedRobot] = {}
        self.obstacles: list[Obstacle] = []
        self.lock = threading.RLock()
        self._t = clock.now()
        if name is not None:
            with _REGISTRY_LOCK:
                if name in _REGISTRY:
                    raise SimError(f"an emulated world named {name!r} already exists")
                _REGISTRY[name] = self

    def close(self) -> None:
        """Unregister the world's name (its robots stay readable)."""
        if self.name is not None:
            with _REGISTRY_LOCK:
                if _REGISTRY.get(self.name) is self:
                    del _REGISTRY[self.name]

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    @property
    def time(self) -> float:
        """The time up to which the world is integrated, seconds."""
        return self._t

    def add_robot(
        self,
        robot_id: str,
        x: float = 0.0,
        y: float = 0.0,
        theta: float = 0.0,
        *,
        firmware_version: tuple[int, int] = (3, 0),
        geometry: Geometry = DEFAULT_GEOMETRY,
        battery_voltage: float = 7.9,
        seed: int = 0,
        rules: str = "strict",
    ) -> EmulatedRobot:
        """Put a robot with a fresh firmware on the floor; ``rules`` is its parser rule set (:mod:`sim.rules`)."""
        with self.lock:
            if robot_id in self.robots:
                raise SimError(f"robot {robot_id!r} is already in this world")
            for value, label in ((x, "x"), (y, "y"), (theta, "theta")):
                if not math.isfinite(value):
                    raise SimError(f"robot {robot_id!r}: {label} must be finite, got {value!r}")
            self.sync()
            firmware = Khepera3Firmware(
                self, robot_id, version=firmware_version, battery_voltage=battery_voltage, seed=seed, rules=rules
            )
            robot = EmulatedRobot(robot_id, Pose(float(x), float(y), float(theta)), geometry, firmware)
            self.robots[robot_id] = robot
            return robot

    def robot(self, robot_id: str) -> EmulatedRobot:
        """The robot called ``robot_id``; :class:`SimError` names the known ones."""
        try:
            return self.robots[robot_id]
        except KeyError:
            known = ", ".join(sorted(self.robots)) or "none"
            raise SimError(f"no robot {robot_id!r} in this world (robots: {known})") from None

    def add_obstacle(
        self,
        x: float,
        y: float,
        radius: float,
        height: float = 0.10,
        name: str = "",
        motion: Callable[[float], tuple[float, float]] | None = None,
    ) -> Obstacle:
        """Put a circular obstacle on the floor (centre and radius m, marker height m); with ``motion``
        (world time s → centre m) it moves, and starts where ``motion`` puts it now."""
        obstacle = Obstacle(
            float(x), float(y), float(radius), float(height), name or f"obstacle {len(self.obstacles)}", motion
        )
        if motion is not None:
            obstacle.x, obstacle.y = motion(self._t)
        with self.lock:
            self.obstacles.append(obstacle)
        return obstacle

    def sync(self) -> None:
        """Integrate the world up to ``clock.now()``."""
        with self.lock:
            target = self.clock.now()
            if target - self._t < LONG_GAP:
                self._advance(target)
            while self._t < target - 1e-12:
                remaining = target - self._t
                if remaining >= LONG_GAP and self._settled(self._t, target):
                    self._step(remaining)  # constant wheel speeds: the arcs are exact over any step
                    self._t = target
                    break
                dt = min(self.physics_dt, remaining)
                self._step(dt)
                self._t += dt
            for obstacle in self.obstacles:
                if obstacle.motion is not None:
                    obstacle.x, obstacle.y = obstacle.motion(self._t)

    def _advance(self, target: float) -> None:
        """Integrate a gap shorter than :data:`LONG_GAP` in steps of at most ``physics_dt``: the usual case,
        a control period. Robot by robot over all the steps when no robot senses the others (the
        Braitenberg mode), else step by step; the same arithmetic either way."""
        steps = []
        t = self._t
        while t < target - 1e-12:
            dt = min(self.physics_dt, target - t)
            steps.append((t, dt))
            t += dt
        if not steps:
            return
        if any(robot.firmware.braitenberg for robot in self.robots.values()):
            for start, dt in steps:
                self._t = start
                self._step(dt)
        else:
            for robot in self.robots.values():
                _drive(robot, steps)
        self._t = t

    def _settled(self, start: float, end: float) -> bool:
        """True when no robot's motion changes between world times ``start`` and ``end``."""
        for robot in self.robots.values():
            plan = robot.faults
            if start < plan.start <= end or start < plan.stop <= end:
                return False
            faults = robot.faults_active(start)
            if not robot.firmware.settled(faults.blocked if faults else ""):
                return False
        return True

    def _step(self, dt: float) -> None:
        step = ((self._t, dt),)
        for robot in self.robots.values():
            _drive(robot, step)

    def ranges(self, robot_id: str, bearing: float, half_cone: float, mount_radius: float) -> list[float]:
        """Distances (m) from a body-mounted sensor to the surfaces it sees, nearest first.

        The sensor sits ``mount_radius`` m from the robot's centre at ``bearing``
        rad from its heading and looks outwards within ±``half_cone`` rad.
        Obstacles and other robots' bodies (circles) are seen.
        """
        me = self.robots[robot_id]
        direction = me.pose.theta + bearing
        sx = me.pose.x + mount_radius * math.cos(direction)
        sy = me.pose.y + mount_radius * math.sin(direction)
        circles = [(o.x, o.y, o.radius) for o in self.obstacles]
        circles += [
            (r.pose.x, r.pose.y, r.geometry.body_radius) for r in self.robots.values() if r.robot_id != robot_id
        ]
        found = []
        for cx, cy, radius in circles:
            dx, dy = cx - sx, cy - sy
            centre = math.hypot(dx, dy)
            if centre <= radius:
                found.append(0.0)
                continue
            off_axis = abs(wrap_angle(math.atan2(dy, dx) - direction))
            if off_axis <= half_cone + math.asin(min(1.0, radius / centre)):
                found.append(centre - radius)
        return sorted(found)


def _drive(robot: EmulatedRobot, steps: list[tuple[float, float]] | tuple[tuple[float, float], ...]) -> None:
    """Move ``robot`` through physics steps (start time s, duration s): its motors, then an exact arc per step."""
    firmware, pose, axle_track = robot.firmware, robot.pose, robot.geometry.axle_track
    scale_left, scale_right = robot.wheel_scale
    sin, cos = math.sin, math.cos
    speeds = firmware.speeds_over(steps)  # the motors over all the steps at once, where they can be
    for k, (t, dt) in enumerate(steps):
        left, right = firmware.step(dt, t) if speeds is None else speeds[k]
        left, right = left * scale_left, right * scale_right
        v = (left + right) / 2.0
        omega = (right - left) / axle_track
        theta = pose.theta
        if abs(omega) < 1e-9:
            pose.x += v * dt * cos(theta)
            pose.y += v * dt * sin(theta)
        else:
            radius = v / omega
            new_theta = theta + omega * dt
            pose.x += radius * (sin(new_theta) - sin(theta))
            pose.y -= radius * (cos(new_theta) - cos(theta))
            pose.theta = wrap_angle(new_theta)
        robot.distance_travelled += abs(v) * dt
