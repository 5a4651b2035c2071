"""Mock mode: the configured robots as emulated Khepera III in a world on a virtual clock.

The only place the bridge imports ``sim``. Every wheel command still goes
through the real driver and is parsed by the emulated firmware (``kh3sim://``).
"""

from __future__ import annotations

import dataclasses
import itertools
from dataclasses import dataclass
from typing import Any

import serial

import sim
from khepera import Khepera3, LinkClosed, VirtualClock
from khepera.units import Geometry

from .config import CameraConfig, Config, ConfigError
from .poses import CameraPoses, TruthPoses, camera_poses, marker_table
from .runlog import RunLog
from .runtime import Runtime

_worlds = itertools.count()


@dataclass
class MockPlatform:
    world: sim.World
    clock: VirtualClock
    drivers: dict[str, Khepera3]
    truth: TruthPoses
    poses: TruthPoses | CameraPoses

    def advance(self, t: float) -> None:
        """Move virtual time to ``t`` s and integrate the world."""
        self.clock.advance_to(t)
        self.world.sync()

    def reconnect(self, robot_id: str) -> Khepera3:
        """Reopen a robot's link (raises :class:`khepera.LinkClosed` while it is disconnected)."""
        return open_driver(self.world, robot_id, self.drivers[robot_id].geometry)

    def close(self) -> None:
        for driver in self.drivers.values():
            driver.close()
        self.world.close()


def open_driver(world: sim.World, robot_id: str, geometry: Geometry) -> Khepera3:
    """A driver on a fresh ``kh3sim://`` link to ``robot_id`` of ``world``, on the link's own clock."""
    try:
        port = serial.serial_for_url(f"kh3sim://{robot_id}?world={world.name}", baudrate=115200)
    except serial.SerialException as error:
        raise LinkClosed(f"robot {robot_id}: cannot open its link: {error}") from error
    return Khepera3(port, clock=port.link_clock, name=f"robot {robot_id}", geometry=geometry)


def run_mock(config: Config, run_log: RunLog, *, camera: bool = False) -> dict[str, Any]:
    """Run ``config`` in mock mode to its duration (reconnects enabled); return the summary."""
    platform = build_mock(config, camera=camera)
    try:
        runtime = Runtime(
            config,
            platform.drivers,
            platform.poses,
            platform.clock,
            run_log=run_log,
            advance=platform.advance,
            truth=platform.truth.truth,
            reconnect=platform.reconnect,
        )
        return runtime.run(config.duration)
    finally:
        platform.close()


def build_mock(config: Config, *, camera: bool = False) -> MockPlatform:
    """Create the world of ``config.simulation`` and open one driver per robot into it.

    With ``camera`` the poses come only from the synthetic camera through the tracker.
    """
    simulation = config.simulation
    if simulation is None:
        raise ConfigError(config.source, ["simulation: missing; --mock needs a scenario with a simulation section"])
    clock = VirtualClock()
    world = sim.World(clock, name=f"bridge-mock-{next(_worlds)}")
    for obstacle in config.obstacles:
        world.add_obstacle(obstacle.x, obstacle.y, obstacle.radius, name=obstacle.key)
    drivers: dict[str, Khepera3] = {}
    for index, robot in enumerate(config.robots):
        x, y, theta = simulation.initial_poses[robot.robot_id]
        world.add_robot(
            robot.robot_id,
            x,
            y,
            theta,
            firmware_version=simulation.firmware,
            geometry=config.geometry,
            battery_voltage=simulation.battery.get(robot.robot_id, 7.9),
            seed=simulation.seed + index,
        )
        faults = simulation.faults.get(robot.robot_id)
        if faults:
            try:
                world.robot(robot.robot_id).faults = sim.FaultPlan.from_options(
                    {k: str(v) for k, v in faults.items()}, f"{config.source}: simulation.faults.{robot.robot_id}"
                )
            except sim.SimError as error:
                world.close()
                raise ConfigError(config.source, [str(error)]) from error
        drivers[robot.robot_id] = open_driver(world, robot.robot_id, config.geometry)
    truth = TruthPoses(world, simulation.position_noise, simulation.heading_noise, simulation.seed)
    poses: TruthPoses | CameraPoses = truth
    if camera:
        if config.camera is None:
            config = dataclasses.replace(config, camera=CameraConfig())
        poses = _camera_poses(config, world, clock, config.camera)
    return MockPlatform(world, clock, drivers, truth, poses)


def _camera_poses(config: Config, world: sim.World, clock: VirtualClock, cam: CameraConfig) -> CameraPoses:
    """A synthetic ceiling camera that sees the whole arena, and the tracker reading its frames."""
    import numpy as np

    from sim.camera import CameraFault, Exposure, SyntheticCamera
    from tracker.camera import CameraModel, Intrinsics, look_down_pose

    arena = config.arena
    width, height = cam.synthetic_width, cam.synthetic_height
    span_x, span_y = (arena.x_max - arena.x_min) * 1.08, (arena.y_max - arena.y_min) * 1.08
    depth = cam.synthetic_mount_height - cam.robot_marker_height
    focal = min(width / span_x, height / span_y) * depth
    k = np.array([[focal, 0, (width - 1) / 2], [0, focal, (height - 1) / 2], [0, 0, 1.0]])
    pose = look_down_pose((arena.x_min + arena.x_max) / 2, (arena.y_min + arena.y_max) / 2, cam.synthetic_mount_height)
    model = CameraModel(Intrinsics(k, np.array(cam.synthetic_distortion), width, height), *pose)
    # the camera renders the marker each robot physically wears (simulation.markers may stage a swap
    # for the pairing check); the tracker expects the configuration's
    rendered = marker_table(config, config.simulation.markers if config.simulation else None)
    exposure = Exposure(blur=cam.synthetic_blur, noise=cam.synthetic_noise)
    seed = config.simulation.seed if config.simulation else 0
    faults = tuple(
        CameraFault(
            str(f["kind"]),
            float(f["start"]),
            float(f["stop"]),
            f.get("marker"),
            float(f.get("x", 0.0)),
            float(f.get("y", 0.0)),
        )
        for f in (config.simulation.camera_faults if config.simulation else ())
    )
    synthetic = SyntheticCamera(
        world,
        model,
        rendered,
        cam.dictionary,
        exposure,
        seed=seed,
        floor_extent=(arena.x_min - 0.5, arena.x_max + 0.5, arena.y_min - 0.5, arena.y_max + 0.5),
        faults=faults,
    )

    def grab() -> tuple[object, float] | None:
        world.sync()
        return synthetic.render()

    return camera_poses(config, model, grab, clock)
