"""Mock mode: the configured robots as emulated Khepera III in a world on a virtual clock.

The only place the bridge imports ``sim``. Every wheel command still goes
through the real driver and is parsed by the emulated firmware (``kh3sim://``).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import serial

import sim
from khepera import Khepera3, VirtualClock

from .config import Config, ConfigError
from .poses import TruthPoses

_worlds = itertools.count()


@dataclass
class MockPlatform:
    world: sim.World
    clock: VirtualClock
    drivers: dict[str, Khepera3]
    poses: TruthPoses

    def advance(self, t: float) -> None:
        """Move virtual time to ``t`` s and integrate the world."""
        self.clock.advance_to(t)
        self.world.sync()

    def close(self) -> None:
        for driver in self.drivers.values():
            driver.close()
        self.world.close()


def build_mock(config: Config) -> MockPlatform:
    """Create the world of ``config.simulation`` and open one driver per robot into it."""
    simulation = config.simulation
    if simulation is None:
        raise ConfigError(config.source, ["simulation: missing; --mock needs a scenario with a simulation section"])
    clock = VirtualClock()
    world = sim.World(clock, name=f"bridge-mock-{next(_worlds)}")
    for obstacle in config.obstacles:
        world.add_obstacle(obstacle.x, obstacle.y, obstacle.radius)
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
        port = serial.serial_for_url(f"kh3sim://{robot.robot_id}?world={world.name}", baudrate=115200)
        drivers[robot.robot_id] = Khepera3(
            port, clock=port.link_clock, name=f"robot {robot.robot_id}", geometry=config.geometry
        )
    poses = TruthPoses(world, simulation.position_noise, simulation.heading_noise, simulation.seed)
    return MockPlatform(world, clock, drivers, poses)
