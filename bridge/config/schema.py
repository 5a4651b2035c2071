"""The schema: what a validated configuration is, with units and defaults.

The parsers take every default from these dataclasses (and from the ones they
hold: :class:`~bridge.control.params.ControllerParams`,
:class:`~khepera.units.Geometry`, :class:`~bridge.safety.SafetyLimits`,
:class:`~bridge.watch.WatchLimits`), never
from a second literal: a key that is absent is simply not passed.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from khepera.units import Geometry

from ..control.avoidance import Circle
from ..control.formation import Formation, Trajectory
from ..control.params import ControllerParams
from ..safety import Arena, SafetyLimits
from ..watch import WatchLimits
from .distributed import DistributedConfig


@dataclass(frozen=True)
class RobotConfig:
    """One robot: its id, priority (1 is the highest), link, marker, join time (s) and start pose (m, m, rad)."""

    robot_id: str
    priority: int
    port: str | None = None
    marker: int | None = None
    start_time: float = 0.0
    initial_pose: tuple[float, float, float] | None = None


@dataclass(frozen=True)
class SimulationConfig:
    """The emulated world of a scenario: seed, pose noise (m, rad), start poses (m, m, rad), faults."""

    seed: int = 0
    position_noise: float = 0.0
    heading_noise: float = 0.0
    initial_poses: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    random_placed: tuple[str, ...] = ()
    """The robots whose ``initial_poses`` were drawn by ``random_initial_poses``."""
    firmware: tuple[int, int] = (3, 0)
    faults: dict[str, dict[str, Any]] = field(default_factory=dict)
    """robot id → :class:`sim.FaultPlan` fields, typed and validated (``start``/``stop`` s)."""
    camera_faults: tuple[dict[str, Any], ...] = ()
    """:class:`sim.camera.CameraFault` fields, typed and validated (``start``/``stop`` s, ``x``/``y`` m)."""
    markers: dict[str, int] = field(default_factory=dict)
    """robot id → the marker it physically wears, when it differs from the configuration (tests)."""
    battery: dict[str, float] = field(default_factory=dict)
    """robot id → initial battery voltage of the emulated robot, volts."""
    diameter_error: float = 0.003
    """ratio, σ of each emulated wheel's true diameter about the nominal one (seeded per robot): 0.3 %
    is a new tyre's tolerance; it makes odometry drift about 0.1 rad in heading per 3 m driven."""
    obstacle_places: dict[int, tuple[float, float]] = field(default_factory=dict)
    """obstacle index → where the emulated world puts it (m), unknown to the bridge (which expects the
    configured ``x, y``): what a camera must find out."""
    track_error: float = 0.01
    """ratio, σ of each emulated robot's true axle track about ``robot_geometry.axle_track`` (the
    wheels' contact patches are 8 mm wide on an 88.5 mm track)."""


@dataclass(frozen=True)
class CameraConfig:
    """The ceiling camera and its markers; lengths m, times s, rate Hz, image sizes px."""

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
class RecordingConfig:
    """What a run's recording (``run.mcap``) and its live view carry: camera images at ``camera_rate`` Hz
    (0: none), the arena scene (``/arena``, ``/tf``) at ``scene_rate`` Hz; poses and control rows every step."""

    camera_rate: float = 5.0
    scene_rate: float = 10.0
    """Hz: the arena scene is a picture for a viewer (10 Hz plays smoothly) and costs as much as the
    rest of the recording at 50 Hz; every pose and control row is in ``/robot/<id>/*`` at the control
    rate. A rate at or above the control rate draws every step."""


@dataclass(frozen=True, kw_only=True)
class Config:
    """A whole configuration; ``control_period`` and ``duration`` in s, everything else as its type says."""

    source: str
    arena: Arena
    robots: tuple[RobotConfig, ...]
    formation: Formation
    control_period: float = 0.02
    duration: float = 60.0
    obstacles: tuple[Circle, ...] = ()
    """The obstacles, one type from configuration to controller to log (key ``obstacle <index>``);
    where they are at the start (a camera tracks the marked ones)."""
    obstacle_paths: dict[str, Trajectory] = field(default_factory=dict)
    """obstacle key → the trajectory it moves along in the emulated world (``obstacles[].path``)."""
    assignment: str = "greedy"
    controller: ControllerParams = field(default_factory=ControllerParams)
    geometry: Geometry = field(default_factory=Geometry)
    pose_source: str = "sim"
    simulation: SimulationConfig | None = None
    camera: CameraConfig | None = None
    safety: SafetyLimits = field(default_factory=SafetyLimits)
    watch: WatchLimits = field(default_factory=WatchLimits)
    """When the runtime reports a robot stuck or oscillating."""
    recording: RecordingConfig = field(default_factory=RecordingConfig)
    """What the recording and the live view carry (:mod:`bridge.record`)."""
    distributed: DistributedConfig = field(default_factory=DistributedConfig)
    """How agent processes talk over Zenoh (``--agents zenoh``)."""


def default(cls: type, name: str) -> Any:
    """The default of dataclass ``cls``'s field ``name`` (its factory's value for a mutable one)."""
    for item in dataclasses.fields(cls):
        if item.name == name:
            if item.default is not dataclasses.MISSING:
                return item.default
            if item.default_factory is not dataclasses.MISSING:
                return item.default_factory()
            break
    raise KeyError(f"{cls.__name__}.{name} has no default")
