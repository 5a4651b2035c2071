"""Checks across sections: set-ups that every section accepts alone but that cannot work together.

They run on a :class:`Config` whose sections are each valid, so they compare real values.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

from ..control.avoidance import Circle
from ..control.formation import CirclePath
from ..safety import Arena
from .checker import Checker
from .schema import Config

HEADING_LOOP_LIMIT = 2.0
"""k1 · T_e must stay below this: the sampled heading error is multiplied by (1 - k1 T_e) each
period, so from 2 on it grows instead of shrinking (eq. 20b at the control period)."""


def check_setup(c: Checker, config: Config, *, identify: bool = False) -> None:
    """Add a problem for every impossible combination of sections in ``config``; with ``identify``
    (``--identify`` finds out which marker each robot wears) robots may have no marker yet."""
    _check_controller(c, config)
    check_structure_in_arena(c, config, config.duration)
    _check_ports(c, config)
    _check_markers(c, config, identify)
    _check_worn_markers(c, config)
    _check_camera_faults(c, config)
    _check_obstacle_paths(c, config)
    _check_timeline(c, config)
    for starts in _start_pose_sets(config):
        _check_start_poses(c, config, starts)


Start = tuple[str, str, tuple[float, float, float]]
"""A start pose to check: (its key path, robot id, (x m, y m, θ rad))."""


def _start_pose_sets(config: Config) -> list[list[Start]]:
    """The start poses, one list per set that must fit together: ``robots[].initial_pose`` (odometry)
    and ``simulation.initial_poses`` (the emulated world, given or drawn at random)."""
    given = [(f"robots[{i}].initial_pose", r.robot_id, r.initial_pose) for i, r in enumerate(config.robots)]
    sets = [[(path, rid, pose) for path, rid, pose in given if pose is not None]]
    simulation = config.simulation
    if simulation is not None:
        random, path = simulation.random_placed, "simulation.initial_poses."
        sets.append(
            [
                ("simulation.random_initial_poses" if rid in random else path + rid, rid, pose)
                for rid, pose in simulation.initial_poses.items()
            ]
        )
    return sets


def _check_controller(c: Checker, config: Config) -> None:
    p, period = config.controller, config.control_period
    speed = config.formation.trajectory.speed
    if not speed < p.v_max:
        c.problem(
            "trajectory.speed",
            f"expected less than controller.v_max ({p.v_max} m/s), got {speed} m/s; "
            "the robots could never catch the main target (eq. 20a)",
        )
    if not p.k1 * period < HEADING_LOOP_LIMIT:
        c.problem(
            "controller.k1",
            f"expected k1 · control_period < {HEADING_LOOP_LIMIT:g}, got {p.k1} 1/s · {period} s = "
            f"{p.k1 * period:g}; the sampled heading loop diverges: lower k1 or control_period",
        )
    if not p.xi_rate * period < p.delta:
        c.problem(
            "controller.xi_rate",
            f"expected xi_rate · control_period < delta ({p.delta} m), got {p.xi_rate * period:g} m per period; "
            "R_c would grow past its cap R_I + delta in one step",
        )


STRUCTURE_SAMPLE = 0.1
"""s between the instants at which the nodes are checked to stay inside the arena."""


def check_structure_in_arena(c: Checker, config: Config, duration: float) -> None:
    """Every active node keeps a robot's body inside the arena for the whole ``duration`` (s).

    A node outside the arena cannot be held: its robot is stopped at the wall by the safety
    supervisor and the run cannot succeed (the trajectory, its speed or the duration are wrong).
    """
    r, a = config.geometry.body_radius, config.arena
    for t in _structure_samples(config, duration):
        for node_id, state in config.formation.active_nodes(t).items():
            if not a.contains(state.x, state.y, margin=r):
                c.problem(
                    f"formation.nodes[{node_id}]",
                    f"leaves the arena at t = {t:.1f} s (at ({state.x:.2f}, {state.y:.2f}) m, a body of "
                    f"{r:g} m must fit inside [{a.x_min:g}, {a.x_max:g}] x [{a.y_min:g}, {a.y_max:g}] m); "
                    "shorten the duration, slow or stop the trajectory, or enlarge the arena",
                )
                return


STRUCTURE_TRAVEL = 0.02
"""m the main target may move between two checked instants (a slow structure is checked less often)."""


def _structure_samples(config: Config, duration: float) -> list[float]:
    """The instants (s) at which to check the nodes: every :data:`STRUCTURE_SAMPLE` s (or every
    :data:`STRUCTURE_TRAVEL` m of the target's motion, if that is longer), each node window's edges,
    and no further than the structure changes. After its last window edge and pause it changes no
    more once the target has stopped for good; a target that never stops has been everywhere it will
    be after one lap of a circle, or once a line has crossed the arena. So the check ends however long
    the duration (a mistyped ``duration: 1e9`` is checked as fast as 60 s)."""
    formation, trajectory = config.formation, config.formation.trajectory
    edges = [e for n in formation.nodes for e in (n.active_from, n.active_until) if 0 < e < duration]
    settled = max([*edges, *(end for _, end in trajectory.pauses)], default=0.0)
    step = STRUCTURE_SAMPLE
    horizon = duration
    if trajectory.speed > 0:
        step = max(STRUCTURE_SAMPLE, STRUCTURE_TRAVEL / trajectory.speed)
        path = trajectory.path
        if not math.isfinite(path.length):  # a lap of a circle, or a line across the arena and out
            a = config.arena
            across = math.hypot(a.x_max - a.x_min, a.y_max - a.y_min) + 2 * formation.reach
            lap = 2 * math.pi * path.radius if isinstance(path, CirclePath) else across
            horizon = min(duration, settled + lap / trajectory.speed + step)
    samples, t = [], 0.0
    while t < horizon:
        samples.append(t)
        if t > settled and formation.target(t).v == 0.0:  # stopped for good: nothing changes after
            return sorted({*samples, *edges})
        t += step
    return sorted({*samples, *edges, horizon})


def check_duration(config: Config, duration: float) -> None:
    """Raise :class:`ConfigError` when the structure cannot stay in the arena for ``duration`` s (``--duration``)."""
    from .errors import ConfigError

    c = Checker()
    check_structure_in_arena(c, config, duration)
    if c.problems:
        raise ConfigError(config.source, [f"with --duration {duration:g}: {problem}" for problem in c.problems])


def _check_timeline(c: Checker, config: Config) -> None:
    """A robot's ``start_time`` or a node's ``active_from`` typed in milliseconds (1000 or more, and
    before the run's end in seconds: a newcomer's ``start_time: 5000`` was accepted and the robot
    never joined). Other times past the end are not refused (a run folder's ``config.yaml`` keeps a
    shorter ``--duration`` as its own): :func:`after_the_end` says them at the start."""
    for path, t, what in _late(config, config.duration):
        if t >= 1000.0 and t / 1000.0 < config.duration:
            c.problem(path, f"{_after(t, config.duration, what)}; seconds, not milliseconds")


def after_the_end(config: Config, duration: float) -> list[str]:
    """The robots that would join, and the nodes that would appear, only at or after ``duration`` (s):
    what a run of that length never sees, one sentence each."""
    return [f"{path}: {_after(t, duration, what)}" for path, t, what in _late(config, duration)]


def _late(config: Config, end: float) -> list[tuple[str, float, str]]:
    """(key path, time s, what would not happen) of every join and node window starting at or after ``end``."""
    late = [
        (f"robots[{i}].start_time", r.start_time, f"robot {r.robot_id} would never join")
        for i, r in enumerate(config.robots)
        if r.start_time >= end
    ]
    late += [
        (f"formation.nodes[{k}].active_from", n.active_from, "the node would never be active")
        for k, n in enumerate(config.formation.nodes)
        if n.active_from >= end
    ]
    return late


def _after(t: float, end: float, what: str) -> str:
    return f"{t:g} s is not before the run's end (duration {end:g} s): {what}"


def _check_ports(c: Checker, config: Config) -> None:
    """No two robots on one port: two agents would drive one robot and leave the other uncontrolled."""
    seen: dict[str, str] = {}
    for i, robot in enumerate(config.robots):
        if robot.port is None:
            continue
        if robot.port in seen:
            c.problem(
                f"robots[{i}].port", f"{robot.port} is already {seen[robot.port]}'s; every robot needs its own link"
            )
        else:
            seen[robot.port] = f"robots[{i}]"


def _check_markers(c: Checker, config: Config, identify: bool) -> None:
    camera = config.camera
    if config.pose_source == "camera" and camera is None:
        c.problem("camera", "missing; pose_source 'camera' needs a camera section")
    if camera is None:
        return
    from tracker.markers import get_dictionary

    size = int(get_dictionary(camera.dictionary).bytesList.shape[0])
    named = [(f"robots[{i}].marker", r.marker) for i, r in enumerate(config.robots)]
    named += [(f"obstacles[{i}].marker", m) for i, m in camera.obstacle_markers.items()]
    seen: dict[int, str] = {}
    for path, marker in named:
        if marker is None:
            if not identify:
                c.problem(path, "missing; the camera identifies robots by their marker (--identify finds it)")
        elif marker >= size:
            c.problem(path, f"expected a marker id of {camera.dictionary} (0 to {size - 1}), got {marker}")
        elif marker in seen:
            c.problem(path, f"marker {marker} is already {seen[marker]}'s; every robot and obstacle needs its own")
        else:
            seen[marker] = path.removesuffix(".marker")


def _check_worn_markers(c: Checker, config: Config) -> None:
    """No marker worn by two robots in the emulated world (``simulation.markers`` over ``robots[].marker``):
    the synthetic camera cannot tell them apart either (the rehearsal died of it with a traceback)."""
    simulation = config.simulation
    if simulation is None or not simulation.markers:
        return
    wearers: dict[int, list[str]] = {}
    for robot in config.robots:
        marker = simulation.markers.get(robot.robot_id, robot.marker)
        if marker is not None:
            wearers.setdefault(marker, []).append(robot.robot_id)
    for marker, robots in sorted(wearers.items()):
        if len(robots) > 1:
            c.problem(
                "simulation.markers",
                f"marker {marker} is worn by robots {', '.join(robots)} in the emulated world; each wears its own",
            )


def _check_camera_faults(c: Checker, config: Config) -> None:
    simulation = config.simulation
    if simulation is None:
        return
    known = {r.marker for r in config.robots if r.marker is not None}
    known |= set(simulation.markers.values())
    known |= set(config.camera.obstacle_markers.values()) if config.camera else set()
    for i, fault in enumerate(simulation.camera_faults):
        marker = fault.get("marker")
        if marker is not None and marker not in known:
            c.problem(
                f"simulation.camera_faults[{i}].marker",
                f"expected one of the configured markers {sorted(known)}, got {marker}; the fault would do nothing",
            )


class Conflict(NamedTuple):
    """Where a robot's body cannot stand: ``kind`` ``arena`` (not inside it), ``obstacle`` (the
    ``other``-th obstacle's body) or ``robot`` (the ``other``-th robot's, an earlier one); ``depth`` m
    of the overlap (0 for the arena)."""

    robot: int
    kind: str
    other: int
    depth: float


def body_conflicts(
    bodies: Sequence[tuple[float, float]], arena: Arena, obstacles: Sequence[Circle], radius: float
) -> list[Conflict]:
    """Every body (centre m, ``radius`` m) not inside ``arena``, overlapping an obstacle, or an
    earlier body, in order: robot by robot, the arena, then the obstacles, then the robots before it.
    Pure: the configuration's start poses and the poses the camera sees are checked alike."""
    conflicts = []
    for k, (x, y) in enumerate(bodies):
        if not arena.contains(x, y, margin=radius):
            conflicts.append(Conflict(k, "arena", -1, 0.0))
        for j, o in enumerate(obstacles):
            gap = math.hypot(x - o.x, y - o.y) - o.radius - radius
            if gap < 0:
                conflicts.append(Conflict(k, "obstacle", j, -gap))
        for i, (ox, oy) in enumerate(bodies[:k]):
            gap = math.hypot(x - ox, y - oy) - 2 * radius
            if gap < 0:
                conflicts.append(Conflict(k, "robot", i, -gap))
    return conflicts


def _check_start_poses(c: Checker, config: Config, starts: list[tuple[str, str, tuple[float, float, float]]]) -> None:
    """Every start (key path, robot id, (x m, y m, θ rad)): its body inside the arena, clear of the
    obstacles and of the other robots' bodies (radius ``robot_geometry.body_radius``)."""
    r, a = config.geometry.body_radius, config.arena
    conflicts = body_conflicts([(x, y) for _, _, (x, y, _) in starts], a, config.obstacles, r)
    for k, (path, rid, (x, y, theta)) in enumerate(starts):
        at = f"robot {rid} at ({x:g}, {y:g}) m"
        if not -math.pi - 1e-9 <= theta <= math.pi + 1e-9:
            c.problem(path, f"{at}: expected a heading in radians within [-pi, pi], got {theta:g} (degrees?)")
        for _, kind, other, depth in (conflict for conflict in conflicts if conflict.robot == k):
            if kind == "arena":
                c.problem(
                    path,
                    f"{at}: expected its body (radius {r:g} m) inside the arena "
                    f"[{a.x_min:g}, {a.x_max:g}] x [{a.y_min:g}, {a.y_max:g}] m",
                )
            elif kind == "obstacle":
                o = config.obstacles[other]
                c.problem(
                    path,
                    f"{at}: its body (radius {r:g} m) overlaps obstacles[{other}] (at ({o.x:g}, {o.y:g}) m, "
                    f"radius {o.radius:g} m) by {depth * 100:.1f} cm",
                )
            else:
                other_path, other_id, _ = starts[other]
                c.problem(
                    path,
                    f"{at}: its body (radius {r:g} m) overlaps robot {other_id}'s ({other_path}) "
                    f"by {depth * 100:.1f} cm",
                )


PATH_START_TOLERANCE = 0.01
"""m: how far a moving obstacle's path may start from the obstacle's ``x, y``."""


def _check_obstacle_paths(c: Checker, config: Config) -> None:
    """A moving obstacle's path starts where the obstacle is (its ``x, y`` is what start-up checks use)."""
    for index, obstacle in enumerate(config.obstacles):
        path = config.obstacle_paths.get(obstacle.key)
        if path is None:
            continue
        start = path.state(0.0)
        if math.hypot(start.x - obstacle.x, start.y - obstacle.y) > PATH_START_TOLERANCE:
            c.problem(
                f"obstacles[{index}].path",
                f"starts at ({start.x:.3f}, {start.y:.3f}) m, not at the obstacle's x, y "
                f"({obstacle.x:.3f}, {obstacle.y:.3f}); make them agree",
            )
