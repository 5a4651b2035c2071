"""Mock mode: the configured robots as emulated Khepera III in a world on a virtual clock.

The only place the bridge imports ``sim``. Every wheel command still goes
through the real driver and is parsed by the emulated firmware (``kh3sim://``).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import serial

import sim
from khepera import Khepera3, LinkClosed, VirtualClock

from .config import CameraConfig, Config, ConfigError, SimulationConfig
from .control.avoidance import Circle
from .control.formation import Trajectory
from .platform import Platform, Pose, PoseSource
from .poses import OdometryPoses, TruthPoses, camera_poses, marker_table
from .runlog import RunLog

if TYPE_CHECKING:
    from sim.camera import SyntheticCamera

_worlds = itertools.count()
WHEELS_STREAM = 0x57
"""Seeds the wheels' true sizes apart from every other random stream of a scenario."""


def populate(
    world: sim.World, config: Config, poses: dict[str, tuple[float, float, float]], *, fault_origin: float = 0.0
) -> dict[str, sim.EmulatedRobot]:
    """Put the configuration's obstacles and robots (at ``poses``: x, y m, θ rad) into ``world``.

    Firmware, battery, noise seed, injected faults and the wheels' true sizes (seeded per robot, about
    the nominal geometry) come from ``config.simulation`` when the file has one; fault times count
    from ``fault_origin`` (s on the world's clock).
    """
    simulation = config.simulation or SimulationConfig()
    for index, obstacle in enumerate(config.obstacles):
        path = config.obstacle_paths.get(obstacle.key)
        motion = None if path is None else along(path, fault_origin)
        x, y = simulation.obstacle_places.get(index, (obstacle.x, obstacle.y))
        world.add_obstacle(x, y, obstacle.radius, name=obstacle.key, motion=motion)
    robots = {}
    for index, robot in enumerate(config.robots):
        wheels = np.random.default_rng([simulation.seed, index, WHEELS_STREAM])
        diameters = 1.0 + simulation.diameter_error * wheels.standard_normal(2)
        track = config.geometry.axle_track * (1.0 + simulation.track_error * wheels.standard_normal())
        emulated = robots[robot.robot_id] = world.add_robot(
            robot.robot_id,
            *poses[robot.robot_id],
            firmware_version=simulation.firmware,
            geometry=dataclasses.replace(config.geometry, axle_track=float(track)),
            battery_voltage=simulation.battery.get(robot.robot_id, 7.9),
            seed=simulation.seed + index,
        )
        emulated.wheel_scale = (float(diameters[0]), float(diameters[1]))
        faults = simulation.faults.get(robot.robot_id)
        if faults:
            where = f"{config.source}: simulation.faults.{robot.robot_id}"
            try:
                plan = sim.FaultPlan.from_options({k: str(v) for k, v in faults.items()}, where)
            except sim.SimError as error:
                raise ConfigError(config.source, [str(error)]) from error
            emulated.faults = plan.counted_from(fault_origin)
    return robots


def along(path: Trajectory, origin: float) -> Callable[[float], tuple[float, float]]:
    """World time (s) → where an obstacle moving along ``path`` from world time ``origin`` is (m)."""

    def position(t: float) -> tuple[float, float]:
        state = path.state(t - origin)
        return state.x, state.y

    return position


class MockPlatform(Platform):
    """The robots of ``config.simulation`` in one :class:`sim.World`, each behind its own ``kh3sim://`` link.

    Time is virtual: :meth:`wait_until` advances it and integrates the world. Each link charges its
    byte time to its own :class:`khepera.clock.LinkClock`. Ground truth is offered for clearances.

    Poses come from the configuration's ``pose_source``, as they would on real robots:

    * ``sim`` (the default): ground truth plus the scenario's pose noise;
    * ``camera`` (or ``camera=True``): the synthetic ceiling camera read by the tracker;
    * ``odometry``: each robot's encoders read through its driver and dead-reckoned from its
      ``initial_pose`` (else from where the scenario puts it), drift included: the emulated wheels
      slip and are noisy as the firmware models them, and the start may be measured wrong.

    Args:
        config: a scenario (configuration plus ``simulation`` section).
        camera: poses through the synthetic camera whatever ``pose_source`` says (``--camera``).
        realtime: pace the virtual clock at real time (a run to watch live); the world stays virtual.
        camera_source: a recording (``run.mcap`` or a video) whose frames the tracker reads instead of the
            synthetic camera's, on the same camera model (or ``camera.calibration``'s): the controller runs
            open-loop on the recorded poses, the emulated robots only take its commands (no ground truth).
        identify: the camera also tracks markers no robot is configured with (``--identify``).
    """

    def __init__(
        self,
        config: Config,
        *,
        camera: bool = False,
        realtime: bool = False,
        camera_source: str | None = None,
        identify: bool = False,
    ) -> None:
        super().__init__()
        simulation = config.simulation
        if simulation is None:
            raise ConfigError(config.source, ["simulation: missing; --mock needs a scenario with a simulation section"])
        camera = camera or identify or camera_source is not None
        if camera and config.camera is None:
            config = dataclasses.replace(config, camera=CameraConfig())
        self.config = config
        self.clock = self.virtual_clock = VirtualClock()
        self.world = sim.World(self.clock, name=f"bridge-mock-{next(_worlds)}")
        self._realtime = realtime
        self._pace: tuple[float, float] | None = None
        """(real s, virtual s) at the first wait, when paced at real time."""
        self.ports = {r.robot_id: f"kh3sim://{r.robot_id}?world={self.world.name}" for r in config.robots}
        self._truth = TruthPoses(self.world, simulation.position_noise, simulation.heading_noise, simulation.seed)
        self._source: PoseSource = self._truth
        self._replayed = camera_source is not None
        try:
            self._populate()
            self._open_all()
            if camera_source is not None:
                self._source = _recorded_camera_poses(config, self.world, camera_source, self.clock)
            elif camera or config.pose_source == "camera":
                self._source = _synthetic_camera_poses(config, self.world, identify)
            elif config.pose_source == "odometry":
                self._source = OdometryPoses(self, _with_start_poses(config, simulation.initial_poses))
        except BaseException:
            self.close()
            raise

    def _populate(self) -> None:
        simulation = self.config.simulation
        assert simulation is not None
        populate(self.world, self.config, simulation.initial_poses)

    def _open(self, robot_id: str) -> Khepera3:
        try:
            port = serial.serial_for_url(self.ports[robot_id], baudrate=115200)
        except serial.SerialException as error:
            raise LinkClosed(f"robot {robot_id}: cannot open its link: {error}") from error
        return Khepera3(port, clock=port.link_clock, name=f"robot {robot_id}", geometry=self.config.geometry)

    def poses(self) -> dict[str, Pose]:
        return self._source.poses(self.clock.now())

    def truth(self) -> dict[str, Pose] | None:
        """The emulated world's poses (None when the poses come from a recording: it is not that world)."""
        return None if self._replayed else self._truth.truth()

    def obstacle_truth(self) -> list[Circle]:
        """The world's obstacles where they are now, with the velocity (m/s) of those on a path."""
        now, out = self.world.time, []
        for o in self.world.obstacles:
            path = self.config.obstacle_paths.get(o.name)
            state = None if path is None else path.state(now)
            vx, vy = (0.0, 0.0) if state is None else (state.v * math.cos(state.theta), state.v * math.sin(state.theta))
            out.append(Circle(o.name, o.x, o.y, o.radius, vx, vy))
        return out

    def obstacle_places(self) -> tuple[list[Circle], dict[str, float]]:
        """As the pose source would know them: with the camera where it sees them, with odometry where
        the configuration says (as on real robots), with ``sim`` where they really are."""
        if hasattr(self._source, "obstacles") or self.config.pose_source == "odometry":
            return super().obstacle_places()
        return self.obstacle_truth(), {}

    def wait_until(self, t: float) -> float:
        """Advance virtual time to ``t`` s and integrate the world (late only when ``t`` is already past)."""
        lateness = self.clock.now() - t
        if self._realtime:
            if self._pace is None:
                self._pace = (time.monotonic(), t)
            real, virtual = self._pace
            ahead = real + (t - virtual) - time.monotonic()
            if ahead > 0:
                time.sleep(ahead)
            lateness = max(lateness, -ahead)
        self.virtual_clock.advance_to(t)
        self.world.sync()
        return max(0.0, lateness)

    def _release(self) -> None:
        try:
            self._source.close()
        finally:
            self.world.close()


def _with_start_poses(config: Config, poses: dict[str, tuple[float, float, float]]) -> Config:
    """``config`` with each robot's ``initial_pose`` (where odometry starts) defaulting to where the
    scenario puts it in the world (x, y m, θ rad)."""
    robots = tuple(
        r if r.initial_pose is not None else dataclasses.replace(r, initial_pose=poses[r.robot_id])
        for r in config.robots
    )
    return dataclasses.replace(config, robots=robots)


def _synthetic_camera_poses(config: Config, world: sim.World, unassigned: bool = False) -> PoseSource:
    """A synthetic ceiling camera that sees the whole arena, and the tracker reading its frames."""
    synthetic = synthetic_camera(config, world)
    return camera_poses(config, synthetic.camera, synthetic, unassigned=unassigned)


def _recorded_camera_poses(config: Config, world: sim.World, path: str, clock: VirtualClock) -> PoseSource:
    """The tracker reading a recording's frames paced on the virtual clock, on the camera that took them:
    ``camera.calibration`` when the configuration has one, else the synthetic camera's model."""
    from tracker.calibration import Calibration
    from tracker.errors import TrackerError

    from .platform import recorded_frames

    cam = config.camera
    assert cam is not None
    try:
        if cam.calibration:
            model = Calibration.load(Path(config.source).parent / cam.calibration).camera
        else:
            synthetic = synthetic_camera(config, world)
            model = synthetic.camera
            synthetic.close()
        frames = recorded_frames(config, path, clock, pace=True)
    except TrackerError as error:
        raise ConfigError(config.source, [f"--camera-source {path}: {error}"]) from error
    return camera_poses(config, model, frames)


def synthetic_camera(
    config: Config, world: sim.World, *, origin: float = 0.0, references: dict[int, Any] | None = None
) -> SyntheticCamera:
    """A synthetic ceiling camera looking straight down on the whole arena of ``config``, rendering ``world``.

    Its model (``.camera``) is what the tracker must use to read it: the mock gives it to the tracker
    directly, the rehearsal (:mod:`bridge.rehearsal`) writes it as the calibration file. With a
    ``simulation`` section the camera renders the markers the robots physically wear
    (``simulation.markers``) and its ``camera_faults``, whose times count from world time ``origin`` (s).
    """

    from sim.camera import CameraFault, Exposure, SyntheticCamera
    from tracker.camera import CameraModel, Intrinsics, look_down_pose

    cam, arena = config.camera, config.arena
    assert cam is not None
    width, height = cam.synthetic_width, cam.synthetic_height
    span_x, span_y = (arena.x_max - arena.x_min) * 1.08, (arena.y_max - arena.y_min) * 1.08
    depth = cam.synthetic_mount_height - cam.robot_marker_height
    focal = min(width / span_x, height / span_y) * depth
    k = np.array([[focal, 0, (width - 1) / 2], [0, focal, (height - 1) / 2], [0, 0, 1.0]])
    pose = look_down_pose((arena.x_min + arena.x_max) / 2, (arena.y_min + arena.y_max) / 2, cam.synthetic_mount_height)
    model = CameraModel(Intrinsics(k, np.array(cam.synthetic_distortion), width, height), *pose)
    simulation = config.simulation or SimulationConfig()
    # the camera renders the marker each robot physically wears (simulation.markers may stage a swap
    # for the pairing check); the tracker expects the configuration's
    rendered = {**(references or {}), **marker_table(config, simulation.markers)}  # references: on the floor
    faults = tuple(
        CameraFault(
            str(f["kind"]),
            origin + float(f["start"]),
            origin + float(f["stop"]),
            f.get("marker"),
            float(f.get("x", 0.0)),
            float(f.get("y", 0.0)),
        )
        for f in simulation.camera_faults
    )
    return SyntheticCamera(
        world,
        model,
        rendered,
        cam.dictionary,
        Exposure(blur=cam.synthetic_blur, noise=cam.synthetic_noise),
        seed=simulation.seed,
        floor_extent=(arena.x_min - 0.5, arena.x_max + 0.5, arena.y_min - 0.5, arena.y_max + 0.5),
        faults=faults,
    )


def run_mock(config: Config, run_log: RunLog, *, camera: bool = False) -> dict[str, Any]:
    """Run ``config`` in mock mode to its duration (reconnects enabled); return the summary."""
    from .runtime import Runtime

    with MockPlatform(config, camera=camera) as platform:
        return Runtime(config, platform, run_log).run(config.duration)
