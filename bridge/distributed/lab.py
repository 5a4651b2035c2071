"""The emulated lab of ``--agents zenoh --mock --realtime``: a scenario's robots on TCP, on the real clock.

One :class:`sim.World` on a :class:`khepera.clock.RealClock`, populated as the mock and the
rehearsal populate theirs (:func:`bridge.mock.populate`: start poses, wheels, batteries, faults
counted from the lab's start), each robot behind its own :class:`sim.servers.TcpServer` on
127.0.0.1 (an agent process opens ``socket://127.0.0.1:<port>``), and the scenario's pose noise
on the ground truth (:class:`bridge.poses.TruthPoses`), stamped with the wall clock.

The emulated robots stop their motors when their TCP host goes away (the connection closes): a
WiFi-serial bridge with a link watchdog, which a robot driven from another computer needs, since
the firmware has none and a killed agent's dead-man dies with it (docs/distributed.md).
"""

from __future__ import annotations

import logging
import socket
import time

import sim
from khepera.clock import RealClock
from khepera.protocol import encode_set_speed
from sim.servers import TcpServer

from ..config import Config, ConfigError
from ..control.pose import Pose
from ..poses import TruthPoses

__all__ = ["BAUDRATE", "TcpLab", "free_port"]

log = logging.getLogger(__name__)

BAUDRATE = 115200
"""bit/s: the modelled line speed of every emulated robot's link."""
STOP_LINE = encode_set_speed(0, 0)
"""The firmware command the link watchdog executes when the host goes away (speed mode, both wheels 0)."""


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port free on ``host`` now (another process may take it before it is used: a small race)."""
    with socket.socket() as probe:
        probe.bind((host, 0))
        return int(probe.getsockname()[1])


class _WatchdogTcpServer(TcpServer):
    """A robot on TCP whose motors stop when the host it served disconnects."""

    def _lost(self) -> None:
        served = self._client is not None
        super()._lost()
        if served and self.robot.firmware.handle(STOP_LINE).startswith(b"$"):
            log.error("robot %s: the link watchdog's stop was refused", self.robot.robot_id)
        elif served:
            log.info("robot %s: host gone, motors stopped by the link watchdog", self.robot.robot_id)


class TcpLab:
    """A scenario's robots served over TCP in real time, with ground truth and noisy poses.

    Raises:
        ConfigError: no simulation section, or a fault the emulator refuses.
    """

    def __init__(self, config: Config) -> None:
        from ..mock import populate

        simulation = config.simulation
        if simulation is None:
            raise ConfigError(config.source, ["simulation: missing; --mock needs a scenario with a simulation section"])
        self.config = config
        self.world = sim.World(RealClock())
        self.servers: dict[str, TcpServer] = {}
        self._truth = TruthPoses(self.world, simulation.position_noise, simulation.heading_noise, simulation.seed)
        try:
            populate(self.world, config, simulation.initial_poses, fault_origin=self.world.clock.now())
            for index, robot in enumerate(config.robots):
                emulated = self.world.robot(robot.robot_id)
                server = _WatchdogTcpServer(
                    self.world, emulated, "127.0.0.1", 0, baudrate=BAUDRATE, processing=0.0, seed=index
                )
                self.servers[robot.robot_id] = server
                server.start()
        except BaseException:
            self.close()
            raise

    @property
    def ports(self) -> dict[str, str]:
        """Robot id → ``socket://127.0.0.1:<port>``."""
        return {robot_id: server.address for robot_id, server in self.servers.items()}

    def sample(self) -> tuple[dict[str, Pose], dict[str, Pose]]:
        """Every robot's exact pose now and its pose with the scenario's noise, both stamped with the wall clock (s)."""
        with self.world.lock:
            self.world.sync()
            truth = self._truth.truth()
            noisy = self._truth.poses(truth[next(iter(truth))].stamp if truth else 0.0)
        stamp = time.time()
        return (
            {rid: Pose(p.x, p.y, p.theta, stamp) for rid, p in truth.items()},
            {rid: Pose(p.x, p.y, p.theta, stamp) for rid, p in noisy.items()},
        )

    def __enter__(self) -> TcpLab:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Stop every server and the world; safe to call twice."""
        servers, self.servers = list(self.servers.values()), {}
        for server in servers:
            server.stop()
        self.world.close()
