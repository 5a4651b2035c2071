"""Scene classes that each target a failure mode of the controller, and a judge on ground truth.

Every scene is a plain scenario dict in the project's own schema (docs/configuration.md): what
:func:`generate` returns goes through ``parse_config(spec, label, require_simulation=True)`` and
``run_mock`` like any scenario file, and can be written out as YAML and run with
``formation-bridge --mock --scenario FILE``.

Common to every class (seeded by class name and seed, so a scene is reproducible from both):
3-10 robots (fewer in some classes, below), an arena of 3.2-4.0 m x 2.0-3.0 m, pose noise of a
ceiling camera (2 mm, 0.5°), the default controller, a target moving 15-30 s at 2.5-5 cm/s
(polylines: up to 6 cm/s), the structure kept inside the arena (every node's robot body at least
5 cm from the walls), and a run that lasts :data:`SETTLE` s past the last change (the target's
stop, at a polyline's end when its slowed corner arcs bring it there, a node appearing or
disappearing, a late robot's join plus its way to the structure at 10 cm/s, a moving obstacle's
stop). The classes (:data:`CLASSES`):

``over_obstacles``
    3-8 robots, 1-4 obstacles (radius 3-8 cm) put on the paths of the nodes (a random node's
    position at a random time, within 2 cm): the robot must leave its node to go around, then
    rejoin it.
``crowded_symmetric``
    Robots start mirror-symmetric about the path's axis and 1-3 cm apart body to body: a ring
    facing its centre (each facing the opposite one), two rows facing each other, or a ring facing
    out; the nodes are symmetric too. No obstacles.
``narrow_passage``
    3-8 robots, two obstacles (radius 4-10 cm) across the target's path with a gap of 1.0-2.5
    robot diameters between their surfaces; the structure (wider than the gap) must get through
    or around.
``sharp_corners``
    3-7 robots, a polyline with 1-3 corners turning by 30°-120° each way, 0-2 obstacles anywhere.
``node_windows``
    Nodes that appear and disappear (``active_from`` / ``active_until``): one shape that gives way
    to another (a diamond becoming a triangle, or back), or single nodes with windows; as many
    nodes as robots, one more or one fewer; 0-2 obstacles.
``late_join``
    One to a third of the robots join late (``robots[].start_time`` 5 s to 80 % of the way;
    lowest priorities, as a newcomer should be), parked anywhere in the arena until then;
    0-2 obstacles.
``many_robots``
    7-10 robots, an arena of 3.6-4.0 m x 2.6-3.0 m, 1-5 obstacles anywhere.
``moving_obstacles``
    3-6 robots on a line, 1-2 obstacles (radius 3-8 cm) crossing the target's path at 60°-120° and
    2-5 cm/s, timed to meet the structure 30-70 % of the way (``obstacles[].path``), two of them
    never closer than their influence circles (a robot could not pass between); the odd seeds see
    the robots and the obstacles only through the synthetic ceiling camera.

A scene impossible by construction is not run: :func:`generate` returns a :class:`Rejected`
naming the rule it breaks (the bench and the tests count them). The rules, checked for every
class:

1. a start pose whose body (radius R_r) is not inside the arena or overlaps an obstacle or another
   robot's body (touching is allowed);
2. a node active at the end of the run lying inside an obstacle's influence circle plus the
   hold tolerance, R_O + R_r + Δ + 2 cm: the robot cannot hold it (the controller keeps out of
   R_O + R_r + Δ);
3. two obstacles whose surfaces are closer than a robot's diameter plus the safety's gap on both
   sides (2 R_r + 2 ``safety.min_gap``, 14 cm by default) with a node's path crossing between
   them: that robot cannot follow its node through without being safety-stopped, and the
   structure it must stay with is wider than the gap;
4. anything the project's own checks of impossible set-ups refuse (docs/configuration.md), such as
   a node leaving the arena (the generator keeps every node inside it for turns in place at the
   corners; a different corner model could still take one out).

Otherwise a scene is what its class draws: starts are drawn again until they are 30 cm apart (centre
to centre) and 5 cm clear of obstacles (the crowded class places its own), obstacles 'anywhere'
until their influence circles are apart; nothing is moved to make a scene easy.

:func:`judge` decides on ground truth (the log's ``x_true``, ``y_true``, recorded by
:class:`TruthRecorder`): no body-body or body-obstacle overlap at any step (robots parked before
they join count as bodies), every node active at the end held by a robot within 2 cm over the
last second (as many nodes as there are robots, or every robot when there are more nodes), no
robot ``stuck`` (the summary's ``stuck_time`` and events, :mod:`bridge.watch`), and the
summary's verdict ``ok`` agreeing with all that. Units: metres, seconds, radians.
"""

from __future__ import annotations

import itertools
import math
import re
import time
import zlib
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bridge.config import Config, ConfigError, parse_config
from bridge.control.formation import PolylinePath
from bridge.mock import run_mock
from bridge.runlog import UNSEEN_STOPS, RunLog

R_R = 0.065
"""m: robot body radius (the default ``robot_geometry.body_radius`` and ``controller.robot_radius``)."""
DELTA = 0.04
"""m: the default ``controller.delta`` (influence R_I = R_O + R_r + Δ)."""
MIN_GAP = 0.005
"""m: the default ``safety.min_gap``."""
HOLD_TOLERANCE = 0.02
"""m: a robot holds its node when its true position is within this of it."""
HOLD_WINDOW = 1.0
"""s: ... for this long at the end of the run."""
SETTLE = 15.0
"""s: how long a run lasts after the last change (:func:`_settled_from`)."""
WALL_MARGIN = 0.05
"""m: every node keeps its robot's body at least this far from the walls."""
NOISE = {"position": 0.002, "heading": 0.0087}
CAMERA = {"marker_size": 0.10, "rate": 15, "synthetic": {"width": 960, "height": 720}}
"""The synthetic ceiling camera of a camera scene: 10 cm markers in 960x720 frames at 15 Hz (faster
than the default 1280x960 at 25 Hz, and the markers still 20 px or more across)."""
"""The pose noise of every scene (m, rad): at most 2 mm and 0.5°, like the ceiling camera."""

Point = tuple[float, float]


@dataclass(frozen=True)
class Scene:
    """One generated scene: its class, its seed and the scenario dict."""

    scene_class: str
    seed: int
    spec: dict[str, Any]

    @property
    def label(self) -> str:
        return f"{self.scene_class} seed {self.seed}"


@dataclass(frozen=True)
class Rejected:
    """A scene impossible by construction, with the rule it breaks."""

    scene_class: str
    seed: int
    rule: str


@dataclass
class Outcome:
    """What happened in one scene: the judge's failures (empty: it passed), the summary, wall time (s)."""

    scene: Scene
    failures: list[str]
    summary: dict[str, Any]
    wall_time: float


FAILURE_KINDS = ("collision", "stuck", "not on node", "summary")
"""The kinds of failure :func:`judge` reports; each failure string reads ``<label>: <kind>: <detail>``."""


def failure_kind(failure: str) -> str:
    """The kind (one of :data:`FAILURE_KINDS`) of a failure string from :func:`judge`."""
    for kind in FAILURE_KINDS:
        if f": {kind}: " in failure:
            return kind
    raise ValueError(f"not a failure from judge(): {failure!r}")


# --------------------------------------------------------------------------- building blocks


def _r(value: float) -> float:
    """A coordinate rounded to 0.1 mm (so the YAML of a scene is the scene)."""
    return round(float(value), 4)


@dataclass
class _Draft:
    """A scene being built: the pieces of the scenario dict, in SI units."""

    arena: tuple[float, float]
    offsets: list[Point] = field(default_factory=list)
    """Nodes as (ahead m, left m) of the main target."""
    windows: list[tuple[float, float]] = field(default_factory=list)
    """(active_from s, active_until s; inf: never ends) per node; empty: always active."""
    trajectory: dict[str, Any] = field(default_factory=dict)
    moving: float = 0.0
    """s the target moves."""
    obstacles: list[tuple[float, float, float]] = field(default_factory=list)
    starts: list[tuple[float, float, float]] = field(default_factory=list)
    start_times: list[float] = field(default_factory=list)
    last_change: float = 0.0
    paths: dict[int, dict[str, Any]] = field(default_factory=dict)
    """obstacle index → the trajectory it moves along (``obstacles[].path``); absent: it stands still."""
    camera: bool = False
    """Poses (and the moving obstacles' places) only through the synthetic ceiling camera."""

    @property
    def reach(self) -> float:
        return max(math.hypot(a, b) for a, b in self.offsets)


def _arena(rng: np.random.Generator, large: bool = False) -> tuple[float, float]:
    if large:
        return round(float(rng.uniform(3.6, 4.0)), 1), round(float(rng.uniform(2.6, 3.0)), 1)
    return round(float(rng.uniform(3.2, 4.0)), 1), round(float(rng.uniform(2.0, 3.0)), 1)


def _shape(rng: np.random.Generator, n: int, kind: str | None = None) -> list[Point]:
    """``n`` node offsets (ahead, left) m around the main target, nodes at least 20 cm apart."""
    kinds = ["polygon", "wedge", "double_column"]
    if n <= 6:
        kinds += ["column", "abreast"]
    kind = kind or kinds[int(rng.integers(len(kinds)))]
    s = float(rng.uniform(0.22, 0.3))
    if kind == "polygon":
        radius = max(0.3, 0.11 / math.sin(math.pi / n)) + float(rng.uniform(0.0, 0.08))
        phase = 0.0 if rng.random() < 0.5 else math.pi / n
        return [
            (radius * math.cos(phase + 2 * math.pi * k / n), radius * math.sin(phase + 2 * math.pi * k / n))
            for k in range(n)
        ]
    if kind == "column":
        return [(-k * s, 0.0) for k in range(n)]
    if kind == "abreast":
        return [(0.0, (k - (n - 1) / 2) * s) for k in range(n)]
    if kind == "wedge":
        out = [(0.0, 0.0)]
        for k in range(1, n):
            row = (k + 1) // 2
            out.append((-row * s * 0.8, row * s * 0.7 * (1 if k % 2 else -1)))
        return out
    # double column: pairs side by side
    return [(-(k // 2) * s, (0.5 if k % 2 == 0 else -0.5) * s) for k in range(n)]


def _fits(draft: _Draft, points: list[Point]) -> bool:
    """Whether every node keeps its robot's body :data:`WALL_MARGIN` inside the arena while the target
    follows ``points`` (turning in place at each corner, every heading in between)."""
    w, h = draft.arena
    m = R_R + WALL_MARGIN
    headings = [math.atan2(b[1] - a[1], b[0] - a[0]) for a, b in itertools.pairwise(points)]
    poses = [(points[0], headings[0]), (points[-1], headings[-1])]
    for k in range(1, len(points) - 1):
        turn = math.atan2(math.sin(headings[k] - headings[k - 1]), math.cos(headings[k] - headings[k - 1]))
        steps = max(1, int(abs(turn) / math.radians(10)))
        poses += [(points[k], headings[k - 1] + turn * i / steps) for i in range(steps + 1)]
    for (x, y), heading in poses:
        for node in draft.offsets:
            nx, ny = _node_position((x, y, heading), node)
            if not (m <= nx <= w - m and m <= ny <= h - m):
                return False
    return True


def _line(rng: np.random.Generator, draft: _Draft, min_length: float = 0.6) -> list[Point]:
    """A straight path at 2.5-5 cm/s, moving 15-30 s, at least ``min_length`` m; returns its end points."""
    w, h = draft.arena
    for _ in range(400):
        start = (float(rng.uniform(0.2, w - 0.2)), float(rng.uniform(0.2, h - 0.2)))
        heading = float(rng.uniform(-math.pi, math.pi))
        speed = float(rng.uniform(0.025, 0.05))
        moving = float(rng.uniform(15.0, 30.0))
        end = (start[0] + speed * moving * math.cos(heading), start[1] + speed * moving * math.sin(heading))
        if speed * moving >= min_length and _fits(draft, [start, end]):
            break
    else:
        raise _Retry
    draft.trajectory = {
        "type": "line",
        "start": [_r(start[0]), _r(start[1])],
        "heading": _r(heading),
        "speed": _r(speed),
        "stop_time": _r(moving),
    }
    draft.moving = round(moving, 4)
    draft.last_change = draft.moving
    return [start, end]


def _polyline(rng: np.random.Generator, draft: _Draft, corners: int, turn: tuple[float, float]) -> list[Point]:
    """A polyline with ``corners`` corners turning by ``turn`` (rad, min, max) either way, legs of 0.4-1.0 m."""
    w, h = draft.arena
    for _ in range(400):
        points = [(float(rng.uniform(0.2, w - 0.2)), float(rng.uniform(0.2, h - 0.2)))]
        heading = float(rng.uniform(-math.pi, math.pi))
        for k in range(corners + 1):
            if k:
                heading += float(rng.uniform(*turn)) * (1 if rng.random() < 0.5 else -1)
            length = float(rng.uniform(0.4, 1.0))
            x, y = points[-1]
            points.append((_r(x + length * math.cos(heading)), _r(y + length * math.sin(heading))))
        points[0] = (_r(points[0][0]), _r(points[0][1]))
        if _fits(draft, points):
            break
    else:
        raise _Retry
    length = sum(math.dist(a, b) for a, b in itertools.pairwise(points))
    speed = min(0.06, max(float(rng.uniform(0.025, 0.045)), length / 35.0))
    draft.trajectory = {"type": "polyline", "waypoints": [list(p) for p in points], "speed": _r(speed)}
    draft.moving = round(length / round(speed, 4), 4)
    draft.last_change = draft.moving
    return points


class _Retry(Exception):
    """The drawn pieces do not fit (a generator limit, not an impossible scene): draw again."""


def _clear_of(p: Point, obstacles: list[tuple[float, float, float]], margin: float) -> bool:
    return all(math.hypot(p[0] - ox, p[1] - oy) >= r + R_R + margin for ox, oy, r in obstacles)


def _scatter(
    rng: np.random.Generator,
    draft: _Draft,
    count: int,
    region: tuple[float, float, float, float],
    separation: float = 0.3,
) -> list[tuple[float, float, float]]:
    """``count`` start poses, uniform in ``region`` (clipped to the arena), ``separation`` m apart centre
    to centre, bodies 5 cm clear of obstacles, any heading."""
    w, h = draft.arena
    x0, x1 = max(region[0], 0.15), min(region[1], w - 0.15)
    y0, y1 = max(region[2], 0.15), min(region[3], h - 0.15)
    taken = [(x, y) for x, y, _ in draft.starts]
    out: list[tuple[float, float, float]] = []
    for _ in range(4000):
        if len(out) == count:
            return out
        p = (float(rng.uniform(x0, x1)), float(rng.uniform(y0, y1)))
        if _clear_of(p, draft.obstacles, 0.05) and all(math.dist(p, q) >= separation for q in taken):
            taken.append(p)
            out.append((_r(p[0]), _r(p[1]), _r(rng.uniform(-math.pi, math.pi))))
    raise _Retry


def _near_start(draft: _Draft, path: list[Point], spread: float = 0.7) -> tuple[float, float, float, float]:
    x, y = path[0]
    m = draft.reach + spread
    return x - m, x + m, y - m, y + m


def _random_obstacles(rng: np.random.Generator, draft: _Draft, count: int) -> None:
    """``count`` obstacles (radius 3-8 cm) anywhere in the arena, their influence circles apart."""
    w, h = draft.arena
    for _ in range(count):
        for _ in range(100):
            r = float(rng.uniform(0.03, 0.08))
            x, y = float(rng.uniform(0.1, w - 0.1)), float(rng.uniform(0.1, h - 0.1))
            if all(math.hypot(x - ox, y - oy) >= r + orr + 2 * (R_R + DELTA) for ox, oy, orr in draft.obstacles):
                draft.obstacles.append((_r(x), _r(y), _r(r)))
                break


def _node_position(path_state: tuple[float, float, float], offset: Point) -> Point:
    x, y, heading = path_state
    a, b = offset
    return x + a * math.cos(heading) - b * math.sin(heading), y + a * math.sin(heading) + b * math.cos(heading)


def _along(path: list[Point], fraction: float) -> tuple[float, float, float]:
    """The point (x, y m) and heading (rad) at ``fraction`` of the polyline ``path``'s length."""
    segments = list(itertools.pairwise(path))
    s = fraction * sum(math.dist(a, b) for a, b in segments)
    for k, (a, b) in enumerate(segments):
        length = math.dist(a, b)
        if s <= length or k == len(segments) - 1:
            f = min(1.0, s / length)
            heading = math.atan2(b[1] - a[1], b[0] - a[0])
            return a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]), heading
        s -= length
    raise ValueError("a path needs two points")


def _count(rng: np.random.Generator, low: int = 3, high: int = 10) -> int:
    return int(rng.integers(low, high + 1))


# --------------------------------------------------------------------------- the classes


def _over_obstacles(rng: np.random.Generator) -> _Draft:
    n = _count(rng, 3, 8)
    draft = _Draft(_arena(rng), _shape(rng, n, "column" if n <= 6 and rng.random() < 0.4 else None))
    path = _line(rng, draft) if rng.random() < 0.6 else _polyline(rng, draft, 1, (0.0, math.radians(25)))
    for _ in range(int(rng.integers(1, 5))):
        node = draft.offsets[int(rng.integers(n))]
        x, y = _node_position(_along(path, float(rng.uniform(0.1, 0.7))), node)
        angle = float(rng.uniform(-math.pi, math.pi))
        jitter = float(rng.uniform(0.0, 0.02))
        draft.obstacles.append(
            (_r(x + jitter * math.cos(angle)), _r(y + jitter * math.sin(angle)), _r(rng.uniform(0.03, 0.08)))
        )
    draft.starts = _scatter(rng, draft, n, _near_start(draft, path))
    return draft


def _crowded_symmetric(rng: np.random.Generator) -> _Draft:
    n = _count(rng)
    draft = _Draft(_arena(rng), _shape(rng, n, "polygon" if rng.random() < 0.6 else None))
    path = _line(rng, draft)
    gap = float(rng.uniform(0.01, 0.03))
    x0, y0 = path[0]
    heading = draft.trajectory["heading"]
    layout = ["ring_in", "ring_out", "rows"][int(rng.integers(3))]
    local: list[tuple[float, float, float]] = []  # (ahead, left, heading relative to the path)
    pitch = 2 * R_R + gap
    if layout.startswith("ring"):
        radius = pitch / (2 * math.sin(math.pi / n))
        phase = 0.0 if rng.random() < 0.5 else math.pi / n  # both are mirror-symmetric about the axis
        for k in range(n):
            a = phase + 2 * math.pi * k / n
            local.append((radius * math.cos(a), radius * math.sin(a), a + (math.pi if layout == "ring_in" else 0.0)))
    else:
        per_row = n // 2
        for k in range(per_row):
            ahead = (k - (per_row - 1) / 2) * pitch
            local += [(ahead, pitch / 2, -math.pi / 2), (ahead, -pitch / 2, math.pi / 2)]
        if n % 2:  # the odd one on the axis in front, facing back, as close to the front two
            local.append(((per_row - 1) / 2 * pitch + pitch * math.sqrt(0.75), 0.0, math.pi))
    shift = float(rng.uniform(-0.1, 0.1))  # along the axis: keeps the mirror symmetry
    c, s = math.cos(heading), math.sin(heading)
    for a, b, th in local:
        a += shift
        theta = math.atan2(math.sin(th + heading), math.cos(th + heading))
        draft.starts.append((_r(x0 + a * c - b * s), _r(y0 + a * s + b * c), _r(theta)))
    return draft


def _narrow_passage(rng: np.random.Generator) -> _Draft:
    n = _count(rng, 3, 8)
    draft = _Draft(_arena(rng), _shape(rng, n))
    path = _line(rng, draft, min_length=1.0)
    gap = float(rng.uniform(1.0, 2.5)) * 2 * R_R
    x, y, heading = _along(path, float(rng.uniform(0.3, 0.55)))
    lateral = float(rng.uniform(-0.05, 0.05))
    for side in (1, -1):
        radius = float(rng.uniform(0.04, 0.10))
        off = lateral + side * (gap / 2 + radius)
        draft.obstacles.append((_r(x - off * math.sin(heading)), _r(y + off * math.cos(heading)), _r(radius)))
    draft.starts = _scatter(rng, draft, n, _near_start(draft, path))
    return draft


def _sharp_corners(rng: np.random.Generator) -> _Draft:
    n = _count(rng, 3, 7)
    draft = _Draft(_arena(rng), _shape(rng, n))
    path = _polyline(rng, draft, int(rng.integers(1, 4)), (math.radians(30), math.radians(120)))
    _random_obstacles(rng, draft, int(rng.integers(0, 3)))
    draft.starts = _scatter(rng, draft, n, _near_start(draft, path))
    return draft


def _node_windows(rng: np.random.Generator) -> _Draft:
    n = _count(rng)
    draft = _Draft(_arena(rng), [])
    switch_shape = rng.random() < 0.5
    if switch_shape:  # one shape gives way to another at t1
        first, second = (max(1, n + int(rng.integers(-1, 2))) for _ in range(2))
        draft.offsets = _shape(rng, first) + _shape(rng, second)
        draft.windows = [(0.0, math.inf)] * (first + second)  # times filled in once the path is known
    else:
        count = max(1, n + int(rng.integers(-1, 2)))
        draft.offsets = _shape(rng, count)
    path = _line(rng, draft)

    def t(low: float, high: float) -> float:
        return round(float(rng.uniform(low, high)) * draft.moving, 2)

    if switch_shape:
        t1 = t(0.25, 0.75)
        draft.windows = [(0.0, t1)] * first + [(t1, math.inf)] * second
    else:
        windows = []
        for _ in draft.offsets:
            kind = rng.random()
            if kind < 0.3:
                windows.append((t(0.2, 0.7), math.inf))  # appears
            elif kind < 0.55:
                windows.append((0.0, t(0.2, 0.7)))  # disappears
            elif kind < 0.7:
                a = t(0.1, 0.5)
                windows.append((a, a + t(0.15, 0.4)))  # comes and goes
            else:
                windows.append((0.0, math.inf))
        if all(until < math.inf for _, until in windows):
            windows[0] = (windows[0][0], math.inf)
        draft.windows = windows
    edges = [e for w in draft.windows for e in w if 0 < e < math.inf]
    draft.last_change = max([draft.moving, *edges])
    _random_obstacles(rng, draft, int(rng.integers(0, 3)))
    draft.starts = _scatter(rng, draft, n, _near_start(draft, path))
    return draft


def _late_join(rng: np.random.Generator) -> _Draft:
    n = _count(rng)
    draft = _Draft(_arena(rng), _shape(rng, n))
    path = _line(rng, draft) if rng.random() < 0.6 else _polyline(rng, draft, 1, (0.0, math.radians(25)))
    _random_obstacles(rng, draft, int(rng.integers(0, 3)))
    late = int(rng.integers(1, max(1, n // 3) + 1))
    draft.starts = _scatter(rng, draft, n - late, _near_start(draft, path))
    w, h = draft.arena
    draft.starts += _scatter(rng, draft, late, (0.0, w, 0.0, h))
    joins = [0.0] * (n - late) + sorted(round(float(rng.uniform(5.0, 0.8 * draft.moving)), 2) for _ in range(late))
    draft.start_times = joins
    end = _along(path, 1.0)
    for (x, y, _), join in zip(draft.starts, joins, strict=True):
        # time to reach the structure's end at 10 cm/s once it joins
        draft.last_change = max(draft.last_change, join + math.hypot(x - end[0], y - end[1]) / 0.1)
    return draft


def _many_robots(rng: np.random.Generator) -> _Draft:
    n = _count(rng, 7, 10)
    draft = _Draft(_arena(rng, large=True), _shape(rng, n))
    path = _line(rng, draft)
    _random_obstacles(rng, draft, int(rng.integers(1, 6)))
    draft.starts = _scatter(rng, draft, n, _near_start(draft, path, 0.9))
    return draft


def _moving_obstacles(rng: np.random.Generator) -> _Draft:
    n = _count(rng, 3, 6)
    draft = _Draft(_arena(rng), _shape(rng, n))
    path = _line(rng, draft, min_length=0.8)
    w, h = draft.arena
    for _ in range(int(rng.integers(1, 3))):
        meet = float(rng.uniform(0.3, 0.7))  # where on the target's way the obstacle crosses it, and when
        x, y, heading = _along(path, meet)
        across = heading + float(rng.choice([-1.0, 1.0])) * float(rng.uniform(math.radians(60), math.radians(120)))
        speed, r = float(rng.uniform(0.02, 0.05)), float(rng.uniform(0.03, 0.08))
        reach = speed * meet * draft.moving  # it starts this far before the crossing, and goes as far past it
        start = (x - reach * math.cos(across), y - reach * math.sin(across))
        end = (x + reach * math.cos(across), y + reach * math.sin(across))
        if not all(r + 0.05 <= px <= w - r - 0.05 and r + 0.05 <= py <= h - r - 0.05 for px, py in (start, end)):
            raise _Retry
        draft.paths[len(draft.obstacles)] = {
            "type": "line",
            "start": [_r(start[0]), _r(start[1])],
            "heading": _r(across),
            "speed": _r(speed),
            "stop_time": _r(2 * meet * draft.moving),
        }
        draft.obstacles.append((_r(start[0]), _r(start[1]), _r(r)))
    if len(draft.obstacles) == 2 and _closest_approach(draft) < sum(o[2] for o in draft.obstacles) + 2 * (R_R + DELTA):
        raise _Retry  # two obstacles crossing each other's way: no robot could pass between them
    draft.starts = _scatter(rng, draft, n, _near_start(draft, path))
    return draft


def _closest_approach(draft: _Draft) -> float:
    """m, the least distance between the centres of the first two obstacles over the run (0.1 s steps)."""

    def place(j: int, t: float) -> Point:
        x, y, _ = draft.obstacles[j]
        path = draft.paths.get(j)
        if path is None:
            return x, y
        travelled = path["speed"] * min(t, path["stop_time"])
        return x + travelled * math.cos(path["heading"]), y + travelled * math.sin(path["heading"])

    times = np.arange(0.0, draft.moving + SETTLE, 0.1)
    return min(math.dist(place(0, float(t)), place(1, float(t))) for t in times)


CLASSES: dict[str, Callable[[np.random.Generator], _Draft]] = {
    "over_obstacles": _over_obstacles,
    "crowded_symmetric": _crowded_symmetric,
    "narrow_passage": _narrow_passage,
    "sharp_corners": _sharp_corners,
    "node_windows": _node_windows,
    "late_join": _late_join,
    "many_robots": _many_robots,
    "moving_obstacles": _moving_obstacles,
}
"""Scene class name → its builder (see the module docstring for what each targets)."""
CAMERA_CLASSES = ("moving_obstacles",)
"""Classes whose odd seeds see everything only through the synthetic ceiling camera."""


# --------------------------------------------------------------------------- generation


def generate(scene_class: str, seed: int) -> Scene | Rejected:
    """The scene of ``scene_class`` for ``seed`` (≥ 0), or why it is impossible by construction.

    Raises ``KeyError`` for an unknown class.
    """
    build = CLASSES[scene_class]
    rng = np.random.default_rng([zlib.crc32(scene_class.encode()), seed])
    for _ in range(20):
        try:
            draft = build(rng)
            break
        except _Retry:
            continue
    else:
        raise RuntimeError(f"{scene_class} seed {seed}: the generator found no layout that fits in 20 draws")
    draft.camera = scene_class in CAMERA_CLASSES and seed % 2 == 1
    spec = _spec(draft, seed)
    rule = _impossible(draft, spec)
    return Rejected(scene_class, seed, rule) if rule else Scene(scene_class, seed, spec)


def _spec(draft: _Draft, seed: int) -> dict[str, Any]:
    """The scenario dict of ``draft`` (docs/configuration.md)."""
    w, h = draft.arena
    ids = [str(k + 1) for k in range(len(draft.starts))]
    robots: list[dict[str, Any]] = [{"id": rid, "priority": k + 1} for k, rid in enumerate(ids)]
    for robot, join in zip(robots, draft.start_times, strict=False):
        if join > 0:
            robot["start_time"] = join
    nodes: list[dict[str, Any]] = []
    for k, (a, b) in enumerate(draft.offsets):
        node: dict[str, Any] = {"distance": _r(math.hypot(a, b)), "angle": _r(math.atan2(b, a))}
        if draft.windows:
            since, until = draft.windows[k]
            if since > 0:
                node["active_from"] = since
            if until < math.inf:
                node["active_until"] = until
        nodes.append(node)
    obstacles: list[dict[str, Any]] = [{"x": x, "y": y, "radius": r} for x, y, r in draft.obstacles]
    for j, obstacle_path in draft.paths.items():
        obstacles[j]["path"] = obstacle_path
    spec = {
        "duration": round(_settled_from(draft) + SETTLE, 2),
        "arena": {"x_min": 0.0, "x_max": w, "y_min": 0.0, "y_max": h},
        "robots": robots,
        "obstacles": obstacles,
        "formation": {"nodes": nodes},
        "trajectory": draft.trajectory,
        "simulation": {
            "seed": seed,
            "pose_noise": dict(NOISE),
            "initial_poses": {rid: list(p) for rid, p in zip(ids, draft.starts, strict=True)},
        },
    }
    if draft.camera:
        for k, robot in enumerate(robots):
            robot["marker"] = k + 1
        for j, obstacle in enumerate(obstacles):
            obstacle["marker"] = 20 + j
        spec["pose_source"] = "camera"
        spec["camera"] = CAMERA
    return spec


def _settled_from(draft: _Draft) -> float:
    """s, from when nothing changes any more: the structure's last change, the target's arrival at
    the end of a polyline (its corner arcs are taken slower, :meth:`PolylinePath.travelled`, so it
    arrives later than its length / speed) and every moving obstacle's stop."""
    ends = [draft.last_change, *(path["stop_time"] for path in draft.paths.values())]
    if draft.trajectory.get("type") == "polyline":
        path = PolylinePath([tuple(p) for p in draft.trajectory["waypoints"]])
        ends.append(path.full_speed_length(draft.reach) / draft.trajectory["speed"])
    return max(ends)


def _impossible(draft: _Draft, spec: dict[str, Any]) -> str:
    """The rule (module docstring) ``draft`` breaks, '' when it breaks none."""
    w, h = draft.arena
    for k, (x, y, _) in enumerate(draft.starts):
        if not (R_R <= x <= w - R_R and R_R <= y <= h - R_R):
            return f"rule 1: robot {k + 1}'s start body is not inside the arena"
        for j, (ox, oy, r) in enumerate(draft.obstacles):
            if math.hypot(x - ox, y - oy) < r + R_R:
                return f"rule 1: robot {k + 1}'s start body overlaps obstacles[{j}]"
        for m, (px, py, _) in enumerate(draft.starts[:k]):
            if math.hypot(x - px, y - py) < 2 * R_R:
                return f"rule 1: robot {k + 1}'s start body overlaps robot {m + 1}'s"
    try:
        config = parse_config(spec, "generated scene", require_simulation=True)
    except ConfigError as error:  # e.g. a structure that leaves the arena on a changed trajectory model
        return f"rule 4: the configuration checks refuse it: {error}"
    end = config.duration
    for node_id, state in config.formation.active_nodes(end).items():
        for j, (ox, oy, r) in enumerate(_places(config, end)):
            if math.hypot(state.x - ox, state.y - oy) < r + R_R + DELTA + HOLD_TOLERANCE:
                return f"rule 2: node {node_id} at the end lies inside obstacles[{j}]'s influence (+2 cm)"
    return _narrow_gap_rule(config, draft.obstacles)


def _places(config: Config, t: float) -> list[tuple[float, float, float]]:
    """Every obstacle's (x, y, radius) m at ``t`` s: a moving one where its path has taken it."""
    out = []
    for o in config.obstacles:
        path = config.obstacle_paths.get(o.key)
        state = None if path is None else path.state(t)
        out.append((o.x, o.y, o.radius) if state is None else (state.x, state.y, o.radius))
    return out


def _narrow_gap_rule(config: Config, obstacles: list[tuple[float, float, float]]) -> str:
    """Rule 3: a gap narrower than 2 R_r + 2 min_gap that a node's path crosses ('' when none)."""
    narrow = [
        (i, j)
        for i, a in enumerate(obstacles)
        for j, b in enumerate(obstacles)
        if i < j and math.hypot(a[0] - b[0], a[1] - b[1]) - a[2] - b[2] < 2 * R_R + 2 * MIN_GAP
    ]
    if not narrow:
        return ""
    times = np.arange(0.0, config.duration, 0.25)
    tracks: dict[int, list[Point]] = {}
    for t in times:
        for node_id, state in config.formation.active_nodes(float(t)).items():
            tracks.setdefault(node_id, []).append((state.x, state.y))
    for i, j in narrow:
        a, b = obstacles[i][:2], obstacles[j][:2]
        for node_id, track in tracks.items():
            if any(_crosses(p, q, a, b) for p, q in itertools.pairwise(track)):
                gap = math.dist(a, b) - obstacles[i][2] - obstacles[j][2]
                return (
                    f"rule 3: node {node_id}'s path crosses the {gap * 100:.1f} cm gap between obstacles[{i}] "
                    f"and obstacles[{j}] (narrower than {(2 * R_R + 2 * MIN_GAP) * 100:.0f} cm)"
                )
    return ""


def _crosses(p: Point, q: Point, a: Point, b: Point) -> bool:
    """Whether segments pq and ab intersect."""

    def side(u: Point, v: Point, w: Point) -> float:
        return (v[0] - u[0]) * (w[1] - u[1]) - (v[1] - u[1]) * (w[0] - u[0])

    return side(p, q, a) * side(p, q, b) < 0 and side(a, b, p) * side(a, b, q) < 0


# --------------------------------------------------------------------------- the judge


class TruthRecorder:
    """A :class:`bridge.runlog.RowListener` that checks bodies for overlap on ground truth at every step
    and keeps the last :data:`HOLD_WINDOW` s of true positions and each robot's last node."""

    def __init__(self, config: Config) -> None:
        self.body = config.geometry.body_radius
        self.parked = {r.robot_id: (r.start_time, config.simulation.initial_poses[r.robot_id]) for r in config.robots}  # type: ignore[union-attr]
        self.config = config
        self.obstacles = np.array([(o.x, o.y, o.radius) for o in config.obstacles]).reshape(-1, 3)
        self.moving = bool(config.obstacle_paths)
        """Obstacles that move are placed where their paths have taken them, every step."""
        self.contacts: dict[tuple[str, str], tuple[float, float]] = {}
        """(robot, other robot or 'obstacles[j]') → (t of first overlap s, deepest overlap m)."""
        self.recent: deque[tuple[float, dict[str, Point]]] = deque()
        self.last_rows: dict[str, dict[str, Any]] = {}
        """Robot → its last row that the controller decided (its last node, None: none)."""
        self.end_time = 0.0

    def step(self, rows: list[dict[str, Any]]) -> None:
        if not rows:
            return
        t = float(rows[0]["t"])
        self.end_time = t
        where: dict[str, Point] = {}
        for row in rows:
            if row.get("x_true") is not None:
                where[row["robot"]] = (float(row["x_true"]), float(row["y_true"]))
            if "node" in row:  # a row the controller decided (the last stop row has none)
                self.last_rows[row["robot"]] = row
        bodies = dict(where)
        for rid, (since, pose) in self.parked.items():
            if rid not in bodies and t < since:
                bodies[rid] = (pose[0], pose[1])
        if self.moving:
            self.obstacles = np.array(_places(self.config, t)).reshape(-1, 3)
        self._overlaps(t, bodies)
        self.recent.append((t, where))
        while self.recent and self.recent[0][0] < t - HOLD_WINDOW - 1e-9:
            self.recent.popleft()

    def _overlaps(self, t: float, bodies: dict[str, Point]) -> None:
        ids = sorted(bodies)
        xy = np.array([bodies[i] for i in ids]).reshape(-1, 2)
        gaps = np.hypot(xy[:, None, 0] - xy[None, :, 0], xy[:, None, 1] - xy[None, :, 1]) - 2 * self.body
        for a, b in zip(*np.nonzero(np.triu(gaps < 0, 1)), strict=True):
            self._contact(ids[a], ids[b], t, -float(gaps[a, b]))
        if len(self.obstacles):
            o = self.obstacles
            gaps = np.hypot(xy[:, None, 0] - o[None, :, 0], xy[:, None, 1] - o[None, :, 1]) - o[None, :, 2] - self.body
            for a, j in zip(*np.nonzero(gaps < 0), strict=True):
                self._contact(ids[a], f"obstacles[{j}]", t, -float(gaps[a, j]))

    def _contact(self, a: str, b: str, t: float, depth: float) -> None:
        first, deepest = self.contacts.get((a, b), (t, 0.0))
        self.contacts[(a, b)] = (first, max(deepest, depth))

    def close(self) -> None:
        pass


def run_scene(scene: Scene) -> Outcome:
    """Run ``scene`` in mock mode (virtual clock) and judge it."""
    began = time.perf_counter()
    config = parse_config(scene.spec, scene.label, require_simulation=True)
    log = RunLog(None)
    truth = TruthRecorder(config)
    log.listeners.append(truth)
    summary = run_mock(config, log)
    return Outcome(scene, judge(scene, config, summary, truth), summary, time.perf_counter() - began)


def judge(scene: Scene, config: Config, summary: dict[str, Any], truth: TruthRecorder) -> list[str]:
    """What failed in one run, on ground truth: collisions, nodes not held at the end, stuck robots,
    and a summary verdict that disagrees (each ``<class> seed <seed>: <kind>: <detail>``)."""
    label = scene.label
    failures = [
        f"{label}: collision: robot {a} and {'robot ' if not b.startswith('obstacles') else ''}{b} overlap "
        f"from t = {t:.2f} s, by up to {depth * 1000:.2f} mm"
        for (a, b), (t, depth) in sorted(truth.contacts.items(), key=lambda item: item[1][0])
    ]
    failures += _off_node(label, config, truth)
    events = summary.get("events", [])
    for rid, stats in summary["robots"].items():
        stuck = [e for e in events if e["robot"] == rid and e["event"].startswith("stuck")]
        if stats["stuck_time"] > 0 or stuck:
            first = (
                f"; first at t = {stuck[0]['t']} s: {stuck[0]['event']}{_why_stuck(config, stuck[0])}" if stuck else ""
            )
            failures.append(f"{label}: stuck: robot {rid} stuck {stats['stuck_time']:.1f} s in all{first}")
    if summary["ok"] and failures:
        failures.append(f"{label}: summary: verdict OK, but the truth shows the failures above")
    elif not summary["ok"] and not failures and not unseen_only(summary):
        failures.append(f"{label}: summary: {summary['verdict']}")
    return failures


def unseen_only(summary: dict[str, Any]) -> bool:
    """Whether a FAILED summary fails only robots it could not see at the end (safety-stopped for
    a pose missing or too old, e.g. a marker hidden by a moving obstacle): it says it does not know
    whether they hold their nodes, which is no disagreement with a truth that shows they do."""
    robots = summary["robots"].values()
    return (
        summary.get("end_reason", "duration reached") == "duration reached"
        and summary.get("collisions", {}).get("total", 0) == 0
        and all(stats.get("stuck_time", 0.0) == 0 for stats in robots)
        and any(stats.get("holds_node") is False for stats in robots)
        and all(stats.get("holds_node") is not False or stats.get("last_stop") in UNSEEN_STOPS for stats in robots)
    )


def _why_stuck(config: Config, event: dict[str, Any]) -> str:
    """What the stuck robot's node did during the stretch without progress, where the event names it:
    how long it lay inside an obstacle's influence R_O + R_r + Δ (where the controller cannot follow),
    a moving obstacle taken where its path had taken it then."""
    match = re.search(r"from node (\d+)", event["event"])
    if not match:
        return ""
    node_id, end = int(match.group(1)), float(event["t"])
    inside: dict[int, float] = {}
    step = 0.1
    lasted = re.search(r"for (\d+(?:\.\d+)?) s", event["event"])  # no progress for / holding for
    stretch = float(lasted.group(1)) if lasted else config.watch.stuck_time
    for t in np.arange(max(0.0, end - stretch), end, step):
        state = config.formation.active_nodes(float(t)).get(node_id)
        for j, (ox, oy, radius) in enumerate(_places(config, float(t))):
            if state and math.hypot(state.x - ox, state.y - oy) < radius + R_R + DELTA:
                inside[j] = inside.get(j, 0.0) + step
    if not inside:
        return " [its node stayed clear of every obstacle's influence meanwhile]"
    return (
        " [its node lay inside "
        + ", ".join(f"obstacles[{j}]'s influence for {s:.1f} s" for j, s in inside.items())
        + " of it]"
    )


def _off_node(label: str, config: Config, truth: TruthRecorder) -> list[str]:
    """Nodes active at the end that no robot held within 2 cm over the last second."""
    if not truth.recent:
        return [f"{label}: not on node: the run logged no step"]
    active = [r.robot_id for r in config.robots if r.start_time <= truth.end_time]
    held: dict[int, str] = {}
    nodes_now = config.formation.active_nodes(truth.end_time)
    for node_id in nodes_now:
        holders = None
        for t, where in truth.recent:
            state = config.formation.active_nodes(t).get(node_id)
            close = {
                rid for rid, p in where.items() if state and math.hypot(p[0] - state.x, p[1] - state.y) < HOLD_TOLERANCE
            }
            holders = close if holders is None else holders & close
        if holders:
            held[node_id] = min(holders)
    needed = min(len(active), len(nodes_now))
    if len(held) >= needed:
        return []
    _, where = truth.recent[-1]
    out = []
    for node_id, state in sorted(nodes_now.items()):
        if node_id in held:
            continue
        followers = [rid for rid, row in truth.last_rows.items() if row.get("node") == node_id and rid in where]
        if not followers:  # nobody follows it: name the nearest robot
            followers = sorted(where, key=lambda rid: math.hypot(where[rid][0] - state.x, where[rid][1] - state.y))[:1]
            who = "nobody follows it; nearest"
        else:
            who = "followed by"
        details = []
        for rid in followers:
            row = truth.last_rows.get(rid, {})
            d = math.hypot(where[rid][0] - state.x, where[rid][1] - state.y)
            text = f"robot {rid} {d:.3f} m off (its node {row.get('node')}, mode {row.get('mode')}"
            details.append(text + (f", safety: {row['safety']})" if row.get("safety") else ")"))
        out.append(
            f"{label}: not on node: node {node_id} at ({state.x:.2f}, {state.y:.2f}) m not held at the end; "
            f"{who} {', '.join(details) or 'no robot'}"
        )
    out.append(f"{label}: not on node: {len(held)} of {needed} nodes held at the end")
    return out
