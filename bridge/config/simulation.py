"""The ``simulation`` section of a scenario: seed, noise, start poses, firmware, faults."""

from __future__ import annotations

import math
import re
from dataclasses import fields
from typing import Any

from .checker import PERCENT, Bound, Checker, join
from .schema import SimulationConfig, default

SIMULATION_KEYS = (
    "seed",
    "pose_noise",
    "initial_poses",
    "random_initial_poses",
    "firmware",
    "faults",
    "camera_faults",
    "markers",
    "battery",
    "wheels",
    "obstacle_places",
)
FIRMWARE = re.compile(r"([0-9]{1,3})(?:\.([0-9]{1,3}))?")
KNOWN_FIRMWARE = (2, 3)
"""Firmware major versions whose units :mod:`khepera.units` has measured (``FIRMWARE_BEFORE_3`` for
2.x, ``FIRMWARE_FROM_3`` for 3.x): ``profile_for_version`` would run any other with a guess."""
CAMERA_FAULT_KINDS = ("drop", "occlude", "duplicate")
CAMERA_FAULT_KEYS = ("kind", "start", "stop", "marker", "x", "y")
MIN_SEPARATION = 0.3
"""m: the default distance between randomly placed robots."""
WHEEL_ERROR = Bound(0.0, 0.2, "ratio", "a ratio: 0.003 is 0.3 %, not 0.3", PERCENT)
"""σ of a wheel's or an axle track's true size about the nominal one."""
PLACEMENT_TRIES = 10_000
"""Random draws per robot before a random placement is declared impossible."""


def parse_simulation(
    c: Checker,
    data: Any,
    robot_ids: list[str],
    obstacles: int = 0,
    placed: dict[str, tuple[float, float, float]] | None = None,
) -> SimulationConfig:
    """The emulated world (``obstacles``: how many the configuration has); absent keys keep the
    :class:`SimulationConfig` defaults. ``placed``: the robots' ``robots[].initial_pose`` (m, m,
    rad), where the world puts a robot that ``initial_poses`` (given or random) leaves out."""
    s = c.mapping(data, "simulation", SIMULATION_KEYS)
    values: dict[str, Any] = {}
    if "seed" in s:
        values["seed"] = c.integer(s["seed"], "simulation.seed", 0)
    noise = c.section(s.get("pose_noise"), "simulation.pose_noise", ("position", "heading"))
    for key in ("position", "heading"):
        if key in noise:
            values[f"{key}_noise"] = c.number(noise[key], f"simulation.pose_noise.{key}", minimum=0.0)
    seed = values.get("seed", default(SimulationConfig, "seed"))
    values["initial_poses"], values["random_placed"] = _initial_poses(c, s, robot_ids, seed, placed or {})
    if "firmware" in s:
        values["firmware"] = _firmware(c, s["firmware"])
    values["faults"] = _faults(c, s.get("faults"), robot_ids)
    faults = c.items(s.get("camera_faults"), "simulation.camera_faults", "a list of {kind, start, stop, ...}")
    values["camera_faults"] = tuple(_camera_fault(c, f, f"simulation.camera_faults[{i}]") for i, f in enumerate(faults))
    markers = c.by_robot(s.get("markers"), "simulation.markers", robot_ids)
    values["markers"] = {k: c.integer(v, f"simulation.markers.{k}", 0) for k, v in markers.items()}
    battery = c.by_robot(s.get("battery"), "simulation.battery", robot_ids)
    values["battery"] = {k: c.number(v, f"simulation.battery.{k}", positive=True) for k, v in battery.items()}
    wheels = c.section(s.get("wheels"), "simulation.wheels", ("diameter_error", "track_error"))
    for key in ("diameter_error", "track_error"):
        if key in wheels:
            values[key] = c.bounded(wheels[key], f"simulation.wheels.{key}", WHEEL_ERROR)
    values["obstacle_places"] = _obstacle_places(c, s.get("obstacle_places"), obstacles)
    return SimulationConfig(**values)


def _obstacle_places(c: Checker, data: Any, count: int) -> dict[int, tuple[float, float]]:
    """Obstacle index → where the emulated world puts it (m), when that is not its configured ``x, y``."""
    if data is None:
        return {}
    if not isinstance(data, dict):
        c.fail("simulation.obstacle_places", "a mapping obstacle index → [x, y]", data)
        return {}
    places = {}
    for key, value in data.items():
        path = f"simulation.obstacle_places.{key}"
        if isinstance(key, bool) or not isinstance(key, int) or not 0 <= key < count:
            c.problem(path, f"expected the index of one of the {count} obstacles (0 to {count - 1})")
            continue
        x, y = c.point(value, path)
        places[key] = (x, y)
    return places


def _initial_poses(
    c: Checker, s: dict[Any, Any], robot_ids: list[str], seed: int, placed: dict[str, tuple[float, float, float]]
) -> tuple[dict[str, tuple[float, float, float]], tuple[str, ...]]:
    """Given start poses (m, m, rad), then the robots' own ``initial_pose``, then seeded random ones
    for the robots without either; and those robots."""
    given = c.by_robot(s.get("initial_poses"), "simulation.initial_poses", robot_ids)
    poses = {**placed, **{k: c.point(v, f"simulation.initial_poses.{k}", 3) for k, v in given.items()}}
    random_placed: tuple[str, ...] = ()
    if "random_initial_poses" in s:
        path = "simulation.random_initial_poses"
        spec = c.mapping(s["random_initial_poses"], path, ("region", "min_separation"), ("region",))
        region = c.point(spec.get("region"), f"{path}.region", 4) if "region" in spec else (math.nan,) * 4
        separation = c.number(spec.get("min_separation", MIN_SEPARATION), f"{path}.min_separation", minimum=0.0)
        if "region" in spec and not (region[0] < region[1] and region[2] < region[3]):
            c.problem(
                f"{path}.region",
                f"expected [x_min, x_max, y_min, y_max] with x_min < x_max and y_min < y_max, got {list(region)}",
            )
        if not c.problems:
            random_placed = tuple(r for r in robot_ids if r not in poses)
            try:
                poses = {**random_poses(seed, region, separation, list(random_placed)), **poses}
            except ValueError as error:
                c.problem(path, f"{error}; enlarge the region or lower min_separation")
    missing = [r for r in robot_ids if r not in poses]
    if missing:
        c.problem("simulation.initial_poses", f"missing for robot(s) {missing} (nor a robots[].initial_pose)")
    return poses, random_placed  # type: ignore[return-value]


def _firmware(c: Checker, value: Any) -> tuple[int, int]:
    """A firmware version written ``3.0`` (or ``3``) as (version, revision), of a :data:`KNOWN_FIRMWARE` major."""
    match = FIRMWARE.fullmatch(str(value)) if isinstance(value, (str, int, float)) else None
    if isinstance(value, bool) or match is None:
        c.fail("simulation.firmware", "a version such as 3.0", value)
        return default(SimulationConfig, "firmware")
    version = int(match.group(1)), int(match.group(2) or 0)
    if version[0] not in KNOWN_FIRMWARE:
        known = " or ".join(f"{major}.x" for major in KNOWN_FIRMWARE)
        c.fail("simulation.firmware", f"a firmware version the driver has units for ({known})", value)
    return version


def _faults(c: Checker, data: Any, robot_ids: list[str]) -> dict[str, dict[str, Any]]:
    """robot id → the :class:`sim.FaultPlan` fields of its link faults, typed and checked by the plan itself."""
    given = c.by_robot(data, "simulation.faults", robot_ids)
    plans = {robot: _fault_plan(c, value, f"simulation.faults.{robot}") for robot, value in given.items()}
    return {robot: plan for robot, plan in plans.items() if plan}


def _fault_plan(c: Checker, data: Any, path: str) -> dict[str, Any]:
    from sim import FaultPlan, SimError

    kinds = {f.name: f.type for f in fields(FaultPlan)}
    f = c.mapping(data, path, kinds, what=f"a mapping of fault options ({', '.join(kinds)})")
    before = c.count
    values: dict[str, Any] = {}
    for key, value in f.items():
        if kinds.get(key) == "bool":
            values[key] = c.boolean(value, join(path, key))
        elif kinds.get(key) == "str":
            if not isinstance(value, str):
                c.fail(join(path, key), "a string", value)
            values[key] = value
        elif key in kinds:
            values[key] = c.number(value, join(path, key))
    if c.count > before:
        return {}
    try:
        FaultPlan(**values)
    except SimError as error:
        c.problem(path, str(error))
    return values


def _camera_fault(c: Checker, data: Any, path: str) -> dict[str, Any]:
    """One :class:`sim.camera.CameraFault`: kind, ``start``/``stop`` (s), ``marker``, ``x``/``y`` (m)."""
    f = c.mapping(data, path, CAMERA_FAULT_KEYS, ("kind", "start", "stop"))
    values: dict[str, Any] = {}
    if "kind" in f:
        values["kind"] = c.choice(f["kind"], f"{path}.kind", CAMERA_FAULT_KINDS)
    for key in ("start", "stop", "x", "y"):
        if key in f:
            values[key] = c.number(f[key], f"{path}.{key}", minimum=0.0 if key == "start" else None)
    if "marker" in f:
        values["marker"] = c.integer(f["marker"], f"{path}.marker", 0)
    elif values.get("kind") in ("occlude", "duplicate"):
        c.problem(f"{path}.marker", f"missing; a {values['kind']} fault acts on one marker")
    if "start" in values and "stop" in values and not values["stop"] > values["start"]:
        c.problem(path, f"expected stop > start, got start {values['start']} s, stop {values['stop']} s")
    return values


def random_poses(
    seed: int, region: tuple[float, ...], separation: float, robot_ids: list[str]
) -> dict[str, tuple[float, float, float]]:
    """Seeded uniform poses in region (x_min, x_max, y_min, y_max) m, at least ``separation`` m apart."""
    import numpy as np

    rng = np.random.default_rng(seed)
    poses: dict[str, tuple[float, float, float]] = {}
    x0, x1, y0, y1 = region
    for robot_id in robot_ids:
        for _ in range(PLACEMENT_TRIES):
            x, y = rng.uniform(x0, x1), rng.uniform(y0, y1)
            if all(math.hypot(x - px, y - py) >= separation for px, py, _ in poses.values()):
                poses[robot_id] = (float(x), float(y), float(rng.uniform(-math.pi, math.pi)))
                break
        else:
            raise ValueError(f"cannot place robot {robot_id} {separation} m from the others in region {list(region)}")
    return poses
