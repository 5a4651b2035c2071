"""Serve emulated robots over pseudo-terminals and TCP, in real time.

Each robot gets one thread that moves bytes between its OS endpoint (the
master side of a pty, or an accepted TCP connection) and its
:class:`~sim.link.LinkEndpoint`, writing every answer in one ``write`` when its last
byte would have arrived at the modelled baud rate, so that a host reading once per
command gets the whole answer. With ``spin`` a thread polls instead of
sleeping: it costs a core per robot but removes the operating system's wake-up
latency (~0.1 ms), for timing measurements. A disconnect fault closes the TCP
connection (the server accepts again once the fault is over) and makes a pty
swallow traffic. While its host is quiet a thread still brings the world up to date
every :data:`WORLD_TICK` seconds, so the robots move on their own in real time.

A UART, not a pipe: a server never blocks in ``write``. When its host does not read,
answers past :data:`PTY_UNREAD_LIMIT` unread bytes on a pty (past
:data:`TCP_UNSENT_LIMIT` bytes queued in the kernel on TCP) are lost whole, counted in
:attr:`RobotServer.output_dropped` and logged, and the robot goes on executing commands.

A pty cannot carry modem lines: Linux's pty driver answers ``ENOTTY`` to the modem-control
ioctls (``TIOCMGET``, ``TIOCMSET``, ``TIOCMBIS``), so a client that sets DTR or RTS (.NET's
``SerialPort`` with ``DtrEnable``/``RtsEnable``) fails on it; such a client needs the TCP
exposure or a null-modem driver (tty0tty) instead.
"""

from __future__ import annotations

import array
import fcntl
import logging
import os
import select
import socket
import termios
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
WORLD_TICK = 0.1
"""Seconds: a quiet server brings the world up to date at least this often."""
PTY_UNREAD_LIMIT = 2048
"""Unread bytes on a pty past which answers are lost (the kernel would block the writer at ~20 KiB)."""
TCP_UNSENT_LIMIT = 16384
"""Bytes queued in the kernel for a TCP host past which answers are lost."""
TCP_SEND_BUFFER = 65536
"""Send buffer asked of the kernel for each TCP host: well above :data:`TCP_UNSENT_LIMIT`, so a write never blocks."""


class RobotServer(ABC):
    """Moves one robot's bytes between an OS endpoint and its emulated line."""

    def __init__(
        self,
        world: World,
        robot: EmulatedRobot,
        *,
        baudrate: int,
        processing: float,
        seed: int,
        spin: bool = False,
        icrnl: bool = True,
    ) -> None:
        self.world = world
        self.spin = spin
        self.robot = robot
        self.link = LinkEndpoint(world, robot, baudrate=baudrate, processing=processing, seed=seed, icrnl=icrnl)
        self.output_dropped = 0
        """Answer bytes lost because the host did not read them (on top of the link's own)."""
        self._dropping = False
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

    @abstractmethod
    def _room(self, fd: int) -> int:
        """How many more bytes the host can be sent before answers are lost."""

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
                if now - self.world.time >= WORLD_TICK:
                    self.world.sync()  # the robots move on their own, not only when commanded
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
            answers = self.link.take_answers(clock.now())
        for answer in answers:
            self._write(fd, answer)

    def _write(self, fd: int, answer: bytes) -> None:
        """Hand ``answer`` to the host in one write, or lose it whole if the host is not reading."""
        if len(answer) <= self._room(fd):
            try:
                written = os.write(fd, answer)
            except BlockingIOError:
                written = 0
            if written == len(answer):
                if self._dropping:
                    log.info("robot %s: the host reads again (%d bytes lost)", self.robot.robot_id, self.output_dropped)
                    self._dropping = False
                return
            answer = answer[written:]  # only when the kernel's buffer ran out despite the limit
        if not self._dropping:
            log.warning("robot %s: the host is not reading: answers are lost (the robot goes on)", self.robot.robot_id)
            self._dropping = True
        self.output_dropped += len(answer)


class PtyServer(RobotServer):
    """One robot behind a pseudo-terminal: hosts open ``address`` as a serial port."""

    def __init__(
        self,
        world: World,
        robot: EmulatedRobot,
        *,
        baudrate: int,
        processing: float,
        seed: int,
        spin: bool = False,
        icrnl: bool = True,
    ) -> None:
        super().__init__(world, robot, baudrate=baudrate, processing=processing, seed=seed, spin=spin, icrnl=icrnl)
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        tty.setraw(self._master)
        os.set_blocking(self._master, False)
        self._path = os.ttyname(self._slave)

    @property
    def address(self) -> str:
        return self._path

    def _endpoint(self) -> int | None:
        return self._master

    def _room(self, fd: int) -> int:
        unread = array.array("i", [0])
        fcntl.ioctl(self._slave, termios.FIONREAD, unread)  # what the host has not read yet
        return PTY_UNREAD_LIMIT - unread[0]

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
        icrnl: bool = True,
    ) -> None:
        super().__init__(world, robot, baudrate=baudrate, processing=processing, seed=seed, spin=spin, icrnl=icrnl)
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
        client.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, TCP_SEND_BUFFER)
        client.setblocking(False)
        log.info("robot %s: host connected from %s", self.robot.robot_id, peer)
        self._client = client
        return client.fileno()

    def _room(self, fd: int) -> int:
        queued = array.array("i", [0])
        fcntl.ioctl(fd, termios.TIOCOUTQ, queued)  # SIOCOUTQ: bytes not yet acknowledged by the host
        return TCP_UNSENT_LIMIT - queued[0]

    def _lost(self) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None
        with self.world.lock:
            self.link.take(float("inf"))

    def _release(self) -> None:
        self._lost()
        self._listener.close()
