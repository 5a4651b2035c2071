"""A scripted robot behind a real tty line discipline, for driver tests that need exact control.

The driver opens :attr:`FakeRobot.path`, the slave end of a first pty. A relay
thread copies bytes between that pty's master and the master of a second pty;
the robot reads whole lines from the second pty's slave end, which is in
canonical mode with CR-to-LF translation (``ICRNL``) on or off and echo on or
off, as kh3server reads the KoreBot's serial port. So line ends and echo are
those of a real tty, not a model of one.
"""

from __future__ import annotations

import os
import select
import termios
import threading
import time
import tty
from collections.abc import Callable

Answer = bytes | tuple[float, bytes] | None
"""An answer line (with its line end), or (delay in s, answer), or None for no answer. A delayed
answer delays the lines after it too: a robot answers in order, one command at a time."""

IR_ANSWER = b"," + b",".join(b"%d" % v for v in range(11)) + b",1234\r\n"


def kh3server(line: bytes) -> Answer:
    """What kh3server answers to a well-formed command (a subset), with ``\\r\\n`` endings."""
    letter = line[:1]
    answers = {
        b"A": b"a\r\n",
        b"B": b"b,3,0\r\n",
        b"D": b"d\r\n",
        b"E": b"e,0,0\r\n",
        b"F": b"f\r\n",
        b"L": b"l\r\n",
        b"M": b"m\r\n",
        b"N": b"n" + IR_ANSWER,
        b"O": b"o" + IR_ANSWER,
        b"P": b"p\r\n",
        b"R": b"r,0,0\r\n",
        b"V": b"v,7,9000\r\n",
    }
    return answers.get(letter, b"$\r\n")


class FakeRobot:
    """A robot on a pty whose answers come from ``respond(line)`` (the line without its end).

    Args:
        respond: the robot's answer to each line it reads.
        icrnl: the robot's tty translates CR to LF (a freshly opened tty does, one left raw does not).
        echo: the robot's tty echoes what it receives (a console with echo on).
    """

    def __init__(self, respond: Callable[[bytes], Answer] = kh3server, *, icrnl: bool = True, echo: bool = False):
        self.respond = respond
        self.lines: list[bytes] = []
        """Every line the robot read, in order, without its line end."""
        self._host_master, self._host_slave = os.openpty()
        tty.setraw(self._host_slave)
        self.path = os.ttyname(self._host_slave)
        self._robot_master, self._robot_slave = os.openpty()
        attributes = termios.tcgetattr(self._robot_slave)
        iflag, oflag, lflag = attributes[0], attributes[1], attributes[3]
        iflag = iflag | termios.ICRNL if icrnl else iflag & ~termios.ICRNL
        lflag = (lflag | termios.ICANON) & ~(termios.ECHO | termios.ECHONL)
        lflag = lflag | termios.ECHO if echo else lflag
        attributes[0], attributes[1], attributes[3] = iflag & ~termios.IGNCR, oflag & ~termios.OPOST, lflag
        termios.tcsetattr(self._robot_slave, termios.TCSANOW, attributes)
        self._stop = threading.Event()
        self._write_lock = threading.Lock()
        self._threads = [
            threading.Thread(target=self._relay, daemon=True, name="fake robot relay"),
            threading.Thread(target=self._serve, daemon=True, name="fake robot"),
        ]
        for thread in self._threads:
            thread.start()

    def _relay(self) -> None:
        routes = {self._host_master: self._robot_master, self._robot_master: self._host_master}
        while not self._stop.is_set():
            ready, _, _ = select.select(list(routes), [], [], 0.02)
            for fd in ready:
                try:
                    os.write(routes[fd], os.read(fd, 4096))
                except OSError:
                    return

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                data = os.read(self._robot_slave, 4096)  # canonical mode: one line per read
            except OSError:
                return
            if not data:
                return
            line = data.rstrip(b"\n")
            self.lines.append(line)
            answer = self.respond(line)
            if isinstance(answer, tuple):
                delay, answer = answer
                if self._stop.wait(delay):  # answers stay in order: the next line waits in the tty meanwhile
                    return
            if answer is not None:
                with self._write_lock:
                    if not self._stop.is_set():
                        os.write(self._robot_slave, answer)

    def wait_for(self, count: int, timeout: float = 2.0) -> list[bytes]:
        """The lines read so far, once there are at least ``count`` of them (or ``timeout`` s passed)."""
        end = time.monotonic() + timeout
        while len(self.lines) < count and time.monotonic() < end:
            time.sleep(0.005)
        return list(self.lines)

    def close(self) -> None:
        """Stop the threads and close every descriptor."""
        self._stop.set()
        relay, serve = self._threads
        relay.join(timeout=2.0)
        with self._write_lock:
            os.close(self._robot_master)  # wakes the robot's read with EIO
        serve.join(timeout=2.0)
        for fd in (self._robot_slave, self._host_master, self._host_slave):
            os.close(fd)

    def __enter__(self) -> FakeRobot:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()
