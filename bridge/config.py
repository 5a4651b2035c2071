"""The bridge's configuration: one YAML file, validated strictly before anything moves.

Every problem in a file is reported at once, each with the file, the key path
and what was expected (``fig7.yaml: robots[1].priority: expected an integer >= 1,
got 'high'``). Unknown keys are errors. The schema, with units, is in
docs/configuration.md; ``formation-bridge --print-config`` prints a commented
default.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import yaml

from khepera.units import Geometry

from .control.avoidance import Circle
from .control.formation import CirclePath, Formation, LinePath, Node, PolylinePath, Trajectory
from .control.params import ControllerParams
from .safety import Arena, SafetyLimits


class ConfigError(Exception):
    """A configuration or scenario file that cannot be used; lists every problem."""

    def __init__(self, source: str, problems: list[str]) -> None:
        self.source = source
        self.problems = problems
        lines = "\n".join(f"  {source}: {problem}" for problem in problems)
        super().__init__(f"{len(problems)} problem(s) in {source}:\n{lines}")


@dataclass(frozen=True)
class RobotConfig:
    robot_id: str
    priority: int
    port: str | None = None
    marker: int | None = None
    start_time: float = 0.0
    initial_pose: tuple[float, float, float] | None = None


@dataclass(frozen=True)
class SimulationConfig:
    seed: int = 0
    position_noise: float = 0.0
    heading_noise: float = 0.0
    initial_poses: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    firmware: tuple[int, int] = (3, 0)
    faults: dict[str, dict[str, Any]] = field(default_factory=dict)
    camera_faults: tuple[dict[str, Any], ...] = ()
    markers: dict[str, int] = field(default_factory=dict)
    """robot id → the marker it physically wears, when it differs from the configuration (tests)."""
    battery: dict[str, float] = field(default_factory=dict)
    """robot id → initial battery voltage of the emulated robot, volts."""


@dataclass(frozen=True)
class CameraConfig:
    """The ceiling camera and its markers; lengths m, times s, rate Hz."""

    calibration: str | None = None
    source: str | None = None
    latency: float = 0.03
    rate: float = 25.0
    dictionary: str = "DICT_4X4_50"
    marker_size: float = 0.07
    robot_marker_height: float = 0.07
    obstacle_marker_height: float = 0.10
    obstacle_markers: dict[int, int] = field(default_factory=dict)
    """obstacle index → marker id."""
    synthetic_width: int = 1280
    synthetic_height: int = 960
    synthetic_mount_height: float = 2.5
    synthetic_distortion: tuple[float, ...] = (-0.25, 0.08, 0.0, 0.0, 0.0)
    synthetic_blur: float = 0.6
    synthetic_noise: float = 2.0


@dataclass(frozen=True)
class Config:
    source: str
    control_period: float
    duration: float
    arena: Arena
    robots: tuple[RobotConfig, ...]
    obstacles: tuple[Circle, ...]
    """The obstacles, one type from configuration to controller to log (key ``obstacle <index>``)."""
    formation: Formation
    assignment: str
    controller: ControllerParams
    geometry: Geometry
    pose_source: str
    simulation: SimulationConfig | None
    camera: CameraConfig | None = None
    safety: SafetyLimits = field(default_factory=lambda: SafetyLimits())


class _Checker:
    """Reads values out of parsed YAML, collecting every problem with its key path."""

    def __init__(self) -> None:
        self.problems: list[str] = []

    def fail(self, path: str, expected: str, got: Any) -> None:
        self.problems.append(f"{path}: expected {expected}, got {got!r}")

    def mapping(self, value: Any, path: str, allowed: set[str], required: set[str] = frozenset()) -> dict[str, Any]:
        if not isinstance(value, dict):
            self.fail(path or "top level", "a mapping", value)
            return {}
        for key in value:
            if key not in allowed:
                self.problems.append(f"{_join(path, str(key))}: unknown key; expected one of {sorted(allowed)}")
        for key in sorted(required - set(value)):
            self.problems.append(f"{_join(path, key)}: missing (required)")
        return value

    def number(self, value: Any, path: str, *, minimum: float | None = None, positive: bool = False) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            self.fail(path, "a finite number", value)
            return math.nan
        if positive and not value > 0:
            self.fail(path, "a number > 0", value)
        if minimum is not None and value < minimum:
            self.fail(path, f"a number >= {minimum}", value)
        return float(value)

    def integer(self, value: Any, path: str, minimum: int | None = None) -> int:
        if isinstance(value, bool) or not isinstance(value, int) or (minimum is not None and value < minimum):
            self.fail(path, "an integer" + (f" >= {minimum}" if minimum is not None else ""), value)
            return 0
        return value

    def point(self, value: Any, path: str, size: int = 2) -> tuple[float, ...]:
        if not isinstance(value, (list, tuple)) or len(value) != size:
            self.fail(path, f"a list of {size} numbers", value)
            return (math.nan,) * size
        return tuple(self.number(v, f"{path}[{i}]") for i, v in enumerate(value))

    def choice(self, value: Any, path: str, choices: tuple[str, ...]) -> str:
        if value not in choices:
            self.fail(path, f"one of {list(choices)}", value)
            return choices[0]
        return value


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


TOP_KEYS = {
    "control_period",
    "duration",
    "arena",
    "robots",
    "obstacles",
    "formation",
    "trajectory",
    "controller",
    "robot_geometry",
    "pose_source",
    "simulation",
    "camera",
    "safety",
}


def parse_config(data: Any, source: str, *, require_simulation: bool = False) -> Config:
    """Validate parsed YAML; raise :class:`ConfigError` listing every problem."""
    c = _Checker()
    top = c.mapping(data, "", TOP_KEYS, {"robots", "formation", "trajectory", "arena"})
    period = c.number(top.get("control_period", 0.02), "control_period", positive=True)
    duration = c.number(top.get("duration", 60.0), "duration", positive=True)

    arena_data = c.mapping(
        top.get("arena", {}), "arena", {"x_min", "x_max", "y_min", "y_max"}, {"x_min", "x_max", "y_min", "y_max"}
    )
    arena = Arena(*(c.number(arena_data.get(k, math.nan), f"arena.{k}") for k in ("x_min", "x_max", "y_min", "y_max")))
    if arena.x_max <= arena.x_min or arena.y_max <= arena.y_min:
        c.problems.append("arena: expected x_max > x_min and y_max > y_min")

    robots: list[RobotConfig] = []
    robot_list = top.get("robots", [])
    if not isinstance(robot_list, list) or not robot_list:
        c.fail("robots", "a non-empty list of robots", robot_list)
        robot_list = []
    seen_ids: set[str] = set()
    seen_priorities: set[int] = set()
    for i, item in enumerate(robot_list):
        path = f"robots[{i}]"
        r = c.mapping(item, path, {"id", "port", "priority", "marker", "start_time", "initial_pose"}, {"id"})
        robot_id = str(r.get("id", f"?{i}"))
        if robot_id in seen_ids:
            c.problems.append(f"{path}.id: duplicate robot id {robot_id!r}")
        seen_ids.add(robot_id)
        priority = c.integer(r.get("priority", i + 1), f"{path}.priority", 1)
        if priority in seen_priorities:
            c.problems.append(f"{path}.priority: duplicate priority {priority}")
        seen_priorities.add(priority)
        port = r.get("port")
        if port is not None and not isinstance(port, str):
            c.fail(f"{path}.port", "a device path or URL string", port)
        marker = r.get("marker")
        if marker is not None:
            c.integer(marker, f"{path}.marker", 0)
        pose = r.get("initial_pose")
        robots.append(
            RobotConfig(
                robot_id,
                priority,
                port,
                marker,
                c.number(r.get("start_time", 0.0), f"{path}.start_time", minimum=0.0),
                c.point(pose, f"{path}.initial_pose", 3) if pose is not None else None,  # type: ignore[arg-type]
            )
        )

    obstacles: list[Circle] = []
    obstacle_markers: dict[int, int] = {}
    obstacle_list = top.get("obstacles", []) or []
    if not isinstance(obstacle_list, list):
        c.fail("obstacles", "a list of {x, y, radius} mappings", obstacle_list)
        obstacle_list = []
    for i, item in enumerate(obstacle_list):
        o = c.mapping(item, f"obstacles[{i}]", {"x", "y", "radius", "marker"}, {"x", "y", "radius"})
        if "marker" in o:
            obstacle_markers[i] = c.integer(o["marker"], f"obstacles[{i}].marker", 0)
        obstacles.append(
            Circle(
                f"obstacle {i}",
                c.number(o.get("x", math.nan), f"obstacles[{i}].x"),
                c.number(o.get("y", math.nan), f"obstacles[{i}].y"),
                c.number(o.get("radius", math.nan), f"obstacles[{i}].radius", positive=True),
            )
        )

    f = c.mapping(top.get("formation", {}), "formation", {"nodes", "assignment"}, {"nodes"})
    assignment = c.choice(f.get("assignment", "greedy"), "formation.assignment", ("greedy", "optimal"))
    nodes: list[Node] = []
    node_list = f.get("nodes", [])
    if not isinstance(node_list, list) or not node_list:
        c.fail("formation.nodes", "a non-empty list of {distance, angle} nodes", node_list)
        node_list = []
    for i, item in enumerate(node_list):
        path = f"formation.nodes[{i}]"
        n = c.mapping(item, path, {"distance", "angle", "active_from", "active_until"}, {"distance", "angle"})
        nodes.append(
            Node(
                i,
                c.number(n.get("distance", math.nan), f"{path}.distance", minimum=0.0),
                c.number(n.get("angle", math.nan), f"{path}.angle"),
                c.number(n.get("active_from", 0.0), f"{path}.active_from", minimum=0.0),
                c.number(n.get("active_until", math.inf), f"{path}.active_until", positive=True)
                if "active_until" in n
                else math.inf,
            )
        )

    trajectory = _trajectory(c, top.get("trajectory", {}))

    controller_data = c.mapping(
        top.get("controller", {}) or {}, "controller", {f.name for f in fields(ControllerParams)}
    )
    controller_values: dict[str, Any] = {}
    for key, value in controller_data.items():
        if key not in {f.name for f in fields(ControllerParams)}:
            continue
        if key == "avoid_robots":
            if not isinstance(value, bool):
                c.fail("controller.avoid_robots", "true or false", value)
            controller_values[key] = bool(value)
        else:
            controller_values[key] = c.number(value, f"controller.{key}", positive=True)
    try:
        controller = ControllerParams(**controller_values)
    except ValueError as error:
        c.problems.append(f"controller: {error}")
        controller = ControllerParams()

    geometry_data = c.mapping(
        top.get("robot_geometry", {}) or {}, "robot_geometry", {"wheel_radius", "axle_track", "body_radius"}
    )
    geometry_values = {
        k: c.number(v, f"robot_geometry.{k}", positive=True)
        for k, v in geometry_data.items()
        if k in {"wheel_radius", "axle_track", "body_radius"}
    }
    try:
        geometry = Geometry(**geometry_values)
    except ValueError as error:
        c.problems.append(f"robot_geometry: {error}")
        geometry = Geometry()

    pose_source = c.choice(top.get("pose_source", "sim"), "pose_source", ("sim", "odometry", "camera"))

    if "camera" in top:
        camera: CameraConfig | None = _camera(c, top["camera"], obstacle_markers)
    else:
        camera = CameraConfig(obstacle_markers=obstacle_markers) if obstacle_markers else None
    if pose_source == "camera" and camera is None:
        c.problems.append("camera: missing; pose_source 'camera' needs a camera section")
    if camera is not None:
        for i, robot in enumerate(robots):
            if robot.marker is None:
                c.problems.append(f"robots[{i}].marker: missing; the camera identifies robots by their marker")
        ids = [r.marker for r in robots if r.marker is not None] + list(camera.obstacle_markers.values())
        if len(ids) != len(set(ids)):
            c.problems.append("camera: two robots or obstacles share a marker id")

    safety_data = c.mapping(top.get("safety", {}) or {}, "safety", {f.name for f in fields(SafetyLimits)})
    safety_values = {}
    for key, value in safety_data.items():
        if key in {f.name for f in fields(SafetyLimits)}:
            safety_values[key] = c.number(value, f"safety.{key}", positive=True)
    safety = SafetyLimits(**safety_values)

    simulation = None
    if "simulation" in top:
        simulation = _simulation(c, top["simulation"], [r.robot_id for r in robots])
    elif require_simulation:
        c.problems.append("simulation: missing (a scenario is a configuration plus its simulation section)")

    if c.problems:
        raise ConfigError(source, c.problems)
    return Config(
        source,
        period,
        duration,
        arena,
        tuple(robots),
        tuple(obstacles),
        Formation(trajectory, tuple(nodes)),
        assignment,
        controller,
        geometry,
        pose_source,
        simulation,
        camera,
        safety,
    )


def _trajectory(c: _Checker, data: Any) -> Trajectory:
    t = c.mapping(
        data,
        "trajectory",
        {
            "type",
            "start",
            "heading",
            "speed",
            "center",
            "radius",
            "start_angle",
            "clockwise",
            "waypoints",
            "pauses",
            "stop_time",
        },
        {"type", "speed"},
    )
    kind = c.choice(t.get("type", "line"), "trajectory.type", ("line", "circle", "polyline"))
    speed = c.number(t.get("speed", math.nan), "trajectory.speed", minimum=0.0)
    path: Any
    if kind == "line":
        x, y = c.point(t.get("start", [0.0, 0.0]), "trajectory.start")
        path = LinePath(x, y, c.number(t.get("heading", 0.0), "trajectory.heading"))
    elif kind == "circle":
        cx, cy = c.point(t.get("center"), "trajectory.center")
        radius = c.number(t.get("radius", math.nan), "trajectory.radius", positive=True)
        path = CirclePath(
            cx,
            cy,
            radius if radius > 0 else 1.0,
            c.number(t.get("start_angle", 0.0), "trajectory.start_angle"),
            bool(t.get("clockwise", False)),
        )
    else:
        points = t.get("waypoints")
        if not isinstance(points, list) or len(points) < 2:
            c.fail("trajectory.waypoints", "a list of at least two [x, y] points", points)
            points = [[0, 0], [1, 0]]
        parsed = [c.point(p, f"trajectory.waypoints[{i}]") for i, p in enumerate(points)]
        try:
            path = PolylinePath(parsed)  # type: ignore[arg-type]
        except ValueError as error:
            c.problems.append(f"trajectory.waypoints: {error}")
            path = LinePath(0, 0, 0)
    pauses = []
    for i, window in enumerate(t.get("pauses", []) or []):
        start, end = c.point(window, f"trajectory.pauses[{i}]")
        if not end > start:
            c.problems.append(f"trajectory.pauses[{i}]: expected [start, end] with end > start")
        pauses.append((start, end))
    stop_time = c.number(t["stop_time"], "trajectory.stop_time", minimum=0.0) if "stop_time" in t else math.inf
    return Trajectory(path, speed, tuple(pauses), stop_time)


CAMERA_KEYS = {
    "calibration",
    "source",
    "latency",
    "rate",
    "dictionary",
    "marker_size",
    "robot_marker_height",
    "obstacle_marker_height",
    "synthetic",
}
SYNTHETIC_KEYS = {"width", "height", "mount_height", "distortion", "blur", "noise"}


def _camera(c: _Checker, data: Any, obstacle_markers: dict[int, int]) -> CameraConfig:
    from tracker.markers import DICTIONARY_NAMES

    m = c.mapping(data, "camera", CAMERA_KEYS)
    for key in ("calibration", "source"):
        if key in m and not isinstance(m[key], (str, int)):
            c.fail(f"camera.{key}", "a path, URL or device index", m[key])
    synthetic = c.mapping(m.get("synthetic", {}) or {}, "camera.synthetic", SYNTHETIC_KEYS)
    distortion = synthetic.get("distortion", [-0.25, 0.08, 0.0, 0.0, 0.0])
    if not isinstance(distortion, list) or len(distortion) not in (4, 5, 8):
        c.fail("camera.synthetic.distortion", "a list of 4, 5 or 8 coefficients (k1 k2 p1 p2 [k3 …])", distortion)
        distortion = [0.0] * 5
    return CameraConfig(
        calibration=str(m["calibration"]) if "calibration" in m else None,
        source=str(m["source"]) if "source" in m else None,
        latency=c.number(m.get("latency", 0.03), "camera.latency", minimum=0.0),
        rate=c.number(m.get("rate", 25.0), "camera.rate", positive=True),
        dictionary=c.choice(m.get("dictionary", "DICT_4X4_50"), "camera.dictionary", DICTIONARY_NAMES),
        marker_size=c.number(m.get("marker_size", 0.07), "camera.marker_size", positive=True),
        robot_marker_height=c.number(m.get("robot_marker_height", 0.07), "camera.robot_marker_height", minimum=0.0),
        obstacle_marker_height=c.number(
            m.get("obstacle_marker_height", 0.10), "camera.obstacle_marker_height", minimum=0.0
        ),
        obstacle_markers=dict(obstacle_markers),
        synthetic_width=c.integer(synthetic.get("width", 1280), "camera.synthetic.width", 64),
        synthetic_height=c.integer(synthetic.get("height", 960), "camera.synthetic.height", 64),
        synthetic_mount_height=c.number(
            synthetic.get("mount_height", 2.5), "camera.synthetic.mount_height", positive=True
        ),
        synthetic_distortion=tuple(c.number(v, f"camera.synthetic.distortion[{i}]") for i, v in enumerate(distortion)),
        synthetic_blur=c.number(synthetic.get("blur", 0.6), "camera.synthetic.blur", minimum=0.0),
        synthetic_noise=c.number(synthetic.get("noise", 2.0), "camera.synthetic.noise", minimum=0.0),
    )


def _simulation(c: _Checker, data: Any, robot_ids: list[str]) -> SimulationConfig:
    s = c.mapping(
        data,
        "simulation",
        {
            "seed",
            "pose_noise",
            "initial_poses",
            "random_initial_poses",
            "firmware",
            "faults",
            "camera_faults",
            "markers",
            "battery",
        },
    )
    seed = c.integer(s.get("seed", 0), "simulation.seed", 0)
    noise = c.mapping(s.get("pose_noise", {}) or {}, "simulation.pose_noise", {"position", "heading"})
    position_noise = c.number(noise.get("position", 0.0), "simulation.pose_noise.position", minimum=0.0)
    heading_noise = c.number(noise.get("heading", 0.0), "simulation.pose_noise.heading", minimum=0.0)
    poses: dict[str, tuple[float, float, float]] = {}
    given = c.mapping(s.get("initial_poses", {}) or {}, "simulation.initial_poses", set(robot_ids))
    for key, value in given.items():
        poses[str(key)] = c.point(value, f"simulation.initial_poses.{key}", 3)  # type: ignore[assignment]
    if "random_initial_poses" in s:
        spec = c.mapping(
            s["random_initial_poses"], "simulation.random_initial_poses", {"region", "min_separation"}, {"region"}
        )
        region = c.point(spec.get("region"), "simulation.random_initial_poses.region", 4)
        separation = c.number(
            spec.get("min_separation", 0.3), "simulation.random_initial_poses.min_separation", minimum=0.0
        )
        if not (region[0] < region[1] and region[2] < region[3]):
            c.problems.append(
                f"simulation.random_initial_poses.region: expected [x_min, x_max, y_min, y_max] with "
                f"x_min < x_max and y_min < y_max, got {list(region)}"
            )
        if not c.problems:
            try:
                poses = {**_random_poses(seed, region, separation, [r for r in robot_ids if r not in poses]), **poses}
            except ValueError as error:
                c.problems.append(
                    f"simulation.random_initial_poses: {error}; enlarge the region or lower min_separation"
                )
    missing = [r for r in robot_ids if r not in poses]
    if missing:
        c.problems.append(f"simulation.initial_poses: missing for robot(s) {missing}")
    version, _, revision = str(s.get("firmware", "3.0")).partition(".")
    if not version.isdigit() or not (revision or "0").isdigit():
        c.fail("simulation.firmware", "a version such as 3.0", s.get("firmware"))
        version, revision = "3", "0"
    faults = c.mapping(s.get("faults", {}) or {}, "simulation.faults", set(robot_ids))
    camera_faults = s.get("camera_faults", []) or []
    if not isinstance(camera_faults, list):
        c.fail("simulation.camera_faults", "a list of {kind, start, stop, ...}", camera_faults)
        camera_faults = []
    for i, fault in enumerate(camera_faults):
        f = c.mapping(
            fault,
            f"simulation.camera_faults[{i}]",
            {"kind", "start", "stop", "marker", "x", "y"},
            {"kind", "start", "stop"},
        )
        c.choice(f.get("kind"), f"simulation.camera_faults[{i}].kind", ("drop", "occlude", "duplicate"))
    return SimulationConfig(
        seed,
        position_noise,
        heading_noise,
        poses,
        (int(version), int(revision or 0)),
        {str(k): v for k, v in faults.items()},
        tuple(dict(f) for f in camera_faults if isinstance(f, dict)),
        {
            str(k): c.integer(v, f"simulation.markers.{k}", 0)
            for k, v in c.mapping(s.get("markers", {}) or {}, "simulation.markers", set(robot_ids)).items()
        },
        {
            str(k): c.number(v, f"simulation.battery.{k}", positive=True)
            for k, v in c.mapping(s.get("battery", {}) or {}, "simulation.battery", set(robot_ids)).items()
        },
    )


def _random_poses(
    seed: int, region: tuple[float, ...], separation: float, robot_ids: list[str]
) -> dict[str, tuple[float, float, float]]:
    """Seeded uniform poses in region (x_min, x_max, y_min, y_max), at least ``separation`` m apart."""
    import numpy as np

    rng = np.random.default_rng(seed)
    poses: dict[str, tuple[float, float, float]] = {}
    x0, x1, y0, y1 = region
    for robot_id in robot_ids:
        for _ in range(10000):
            x, y = rng.uniform(x0, x1), rng.uniform(y0, y1)
            if all(math.hypot(x - px, y - py) >= separation for px, py, _ in poses.values()):
                poses[robot_id] = (float(x), float(y), float(rng.uniform(-math.pi, math.pi)))
                break
        else:
            raise ValueError(f"cannot place robot {robot_id} {separation} m from the others in region {list(region)}")
    return poses


def load_config(path: str | Path, *, require_simulation: bool = False) -> Config:
    """Read and validate a configuration (or, with ``require_simulation``, a scenario) file."""
    source = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as error:
        raise ConfigError(source, [f"cannot read the file: {error.strerror or error}"]) from error
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark else ""
        raise ConfigError(source, [f"{where}not valid YAML ({getattr(error, 'problem', error)})"]) from error
    return parse_config(data, source, require_simulation=require_simulation)
