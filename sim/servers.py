"""Serve emulated robots over pseudo-terminals and TCP, in real time.

Each robot gets one thread that moves bytes between its OS endpoint (the
master side of a pty, or an accepted TCP connection) and its
:class:`~sim.link.LinkEndpoint`, writing every answer when its last byte would
have arrived at the modelled baud rate. With ``spin`` a thread polls instead of
sleeping: it costs a core per robot but removes the operating system's wake-up
latency (~0.1 ms), for timing measurements. A disconnect fault closes the TCP
connection (the server accepts again once the fault is over) and makes a pty
swallow traffic.
"""

from __future__ import annotations

import logging
import os
import select
import socket
import threading
import time
import tty
from abc import ABC, abstractmethod

from .link import LinkEndpoint
from .world import EmulatedRobot, World

log = logging.getLogger(__name__)

SPIN = 0.0004
"""Seconds before an answer is due when the server stops sleeping and spins, for exact byte times."""
IDLE_WAKE = 0.05
"""Longest sleep of a server thread with nothing to do, seconds."""


class RobotServer(ABC):
    """Moves one robot's bytes between an OS endpoint and its emulated line."""

    def __init__(
        self, world: World, robot: EmulatedRobot, *, baudrate: int, processing: float, seed: int, spin: bool = False
    ) -> None:
        self.world = world
        self.spin = spin
        self.robot = robot
        self.link = LinkEndpoint(world, robot, baudrate=baudrate, processing=processing, seed=seed)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name=f"khepera-sim {robot.robot_id}", daemon=True)

    @property
    @abstractmethod
    def address(self) -> str:
        """What a host opens to reach this robot (device path or socket URL)."""

    def start(self) -> None:
        """Start serving in a background thread."""
        self._thread.start()

    def stop(self) -> None:
        """Stop serving and release the endpoint."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._release()

    @abstractmethod
    def _release(self) -> None: ...

    @abstractmethod
    def _endpoint(self) -> int | None:
        """File descriptor to exchange bytes with, or None while there is no peer."""

    @abstractmethod
    def _lost(self) -> None:
        """The peer went away or a disconnect fault is active."""

    def _serve(self) -> None:
        clock = self.world.clock
        while not self._stop.is_set():
            fd = self._endpoint()
            if fd is None:
                continue
            now = clock.now()
            if self.link.disconnected(now):
                self._lost()
                continue
            with self.world.lock:
                due = self.link.next_flush()
            wait = 0.0 if self.spin else IDLE_WAKE if due is None else max(0.0, due - now - SPIN)
            try:
                readable, _, _ = select.select([fd], [], [], wait)
                if readable:
                    data = os.read(fd, 4096)
                    if not data:
                        self._lost()
                        continue
                    with self.world.lock:
                        self.link.feed(data, clock.now())
                self._send_due(fd)
            except OSError as error:
                log.info("robot %s: peer gone (%s)", self.robot.robot_id, error)
                self._lost()

    def _send_due(self, fd: int) -> None:
        clock = self.world.clock
        with self.world.lock:
            due = self.link.next_flush()
        if due is None:
            return
        while due - clock.now() > SPIN:
            return  # not yet: the next select wakes in time
        while clock.now() < due:
            pass  # the last few hundred microseconds: spin for an exact byte time
        with self.world.lock:
            out = self.link.take(clock.now())
        if out:
            os.write(fd, out)


class PtyServer(RobotServer):
    """One robot behind a pseudo-terminal: hosts open ``address`` as a serial port."""

    def __init__(
        self, world: World, robot: EmulatedRobot, *, baudrate: int, processing: float, seed: int, spin: bool = False
    ) -> None:
        super().__init__(world, robot, baudrate=baudrate, processing=processing, seed=seed, spin=spin)
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        tty.setraw(self._master)
        self._path = os.ttyname(self._slave)

    @property
    def address(self) -> str:
        return self._path

    def _endpoint(self) -> int | None:
        return self._master

    def _lost(self) -> None:
        # a pty cannot be unplugged; while disconnected it swallows what comes
        try:
            readable, _, _ = select.select([self._master], [], [], IDLE_WAKE)
            if readable:
                os.read(self._master, 4096)
        except OSError:
            self._stop.wait(IDLE_WAKE)
        with self.world.lock:
            self.link.take(float("inf"))

    def _release(self) -> None:
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass


class TcpServer(RobotServer):
    """One robot behind a TCP port, standing in for a WiFi serial bridge."""

    def __init__(
        self,
        world: World,
        robot: EmulatedRobot,
        host: str,
        port: int,
        *,
        baudrate: int,
        processing: float,
        seed: int,
        spin: bool = False,
    ) -> None:
        super().__init__(world, robot, baudrate=baudrate, processing=processing, seed=seed, spin=spin)
        self._listener = socket.create_server((host, port))
        self._listener.settimeout(IDLE_WAKE)
        self._client: socket.socket | None = None
        bound_host, bound_port = self._listener.getsockname()[:2]
        self._address = f"socket://{bound_host}:{bound_port}"

    @property
    def address(self) -> str:
        return self._address

    def _endpoint(self) -> int | None:
        if self._client is not None:
            return self._client.fileno()
        if self.link.disconnected(self.world.clock.now()):
            time.sleep(IDLE_WAKE)
            return None
        try:
            client, peer = self._listener.accept()
        except TimeoutError:
            return None
        client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        log.info("robot %s: host connected from %s", self.robot.robot_id, peer)
        self._client = client
        return client.fileno()

    def _lost(self) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None
        with self.world.lock:
            self.link.take(float("inf"))

    def _release(self) -> None:
        self._lost()
        self._listener.close()
