"""The serial line of one emulated robot: byte times, line framing, bounded buffers and link faults.

Host bytes arrive one byte time apart (10 bits per byte: 86.8 µs at 115200
baud). A command is executed when its line end arrives (where a line ends is the
robot's rule set and the port's ``icrnl`` flag: :mod:`sim.rules`); each answer byte
becomes readable one byte time after the previous one, plus the firmware's
processing time and any injected delay. Like kh3server, the robot discards
input that arrives between a line end and the start of its answer (kh3server
flushes its input before it writes), so hosts must not pipeline.

A UART, not a pipe: the robot never waits for the host.

* Output: at most :data:`TX_BUFFER` answer bytes wait for a host to read them;
  an answer that does not fit is lost whole (counted in :attr:`LinkEndpoint.output_dropped`,
  logged), and the robot goes on executing commands.
* Input: a host can be at most :data:`RX_BACKLOG` bytes ahead of the wire (its serial
  driver's transmit buffer); bytes written beyond that are lost (counted in
  :attr:`LinkEndpoint.input_dropped`, logged). A real host's ``write`` would block there
  instead; dropping keeps a flood from making the robot deaf for longer than the
  backlog's byte time (0.36 s at 115200 baud). A line longer than the firmware's buffer
  is cut there (:mod:`sim.rules`). Memory stays flat whatever the host sends.

The endpoint only computes *when* bytes exist; the exposures decide how to wait
for them: the URL handler charges a virtual link clock or sleeps, the pty and
TCP servers sleep in real time.
"""

from __future__ import annotations

import logging
import random
from collections import deque

from .rules import StrictFramer, TtyFramer, framer_for
from .world import EmulatedRobot, World

log = logging.getLogger(__name__)

TX_BUFFER = 4096
"""Answer bytes the robot holds for a host that does not read them (a serial driver's receive buffer)."""
RX_BACKLOG = 4096
"""Bytes a host can have written ahead of the wire before more are lost."""


class _Answer:
    """One answer on its way: byte ``k`` of ``data`` is readable at ``start + (k + 1) · byte_time``."""

    __slots__ = ("data", "start", "taken")

    def __init__(self, start: float, data: bytes) -> None:
        self.start = start
        self.data = data
        self.taken = 0


class LinkEndpoint:
    """The robot's end of one serial line.

    Args:
        world: the robot's world (its clock is the time base of faults).
        robot: the robot answering on this line.
        baudrate: bits per second; 10 bits per byte (8N1).
        processing: seconds the firmware takes between a line end and its answer.
        seed: seed of the fault injection's randomness.
        icrnl: the robot's port translates a received CR to LF, so ``\\r`` ends a
            command too (a freshly opened tty, as kh3server leaves it); ``False``
            models a port left raw, where only ``\\n`` does.
    """

    def __init__(
        self,
        world: World,
        robot: EmulatedRobot,
        *,
        baudrate: int = 115200,
        processing: float = 0.0,
        seed: int = 0,
        icrnl: bool = True,
    ) -> None:
        if baudrate <= 0:
            raise ValueError(f"baudrate must be > 0, got {baudrate!r}")
        self.world = world
        self.robot = robot
        self.byte_time = 10.0 / baudrate
        self.processing = processing
        self._rng = random.Random(seed)
        self._framer: StrictFramer | TtyFramer = framer_for(robot.firmware.rules, icrnl=icrnl)
        self._rx_free = -1.0
        self._busy_until = -1.0
        self._tx_free = -1.0
        self._out: deque[_Answer] = deque()
        self._pending = 0
        self._input_lost_since_logged = 0
        self._output_lost_since_logged = 0
        self.discarded = 0
        """Input bytes thrown away because they arrived while the robot was busy with a command."""
        self.input_dropped = 0
        """Input bytes lost because the host wrote more than :data:`RX_BACKLOG` ahead of the wire."""
        self.output_dropped = 0
        """Answer bytes lost because :data:`TX_BUFFER` was full (the host did not read)."""

    @property
    def icrnl(self) -> bool:
        """Whether a ``\\r`` from the host ends a command line (see the class)."""
        return self._framer.icrnl

    @property
    def buffered_input(self) -> int:
        """Bytes of an unfinished command line held (bounded by the firmware's line buffer)."""
        return self._framer.buffered

    @property
    def pending_output(self) -> int:
        """Answer bytes not yet taken by the host (at most :data:`TX_BUFFER`)."""
        return self._pending

    def disconnected(self, now: float) -> bool:
        """True while a disconnect fault is active."""
        faults = self.robot.faults  # read on every port call: no FaultPlan.active() call when nothing is injected
        return faults.disconnect and faults.start <= now < faults.stop

    # ------------------------------------------------------------------ input

    def feed(self, data: bytes, t: float) -> None:
        """Host bytes written at time ``t`` (they then take their byte times to arrive)."""
        byte_time = self.byte_time
        first = max(t, self._rx_free)  # the first byte starts arriving here
        ahead = int((first - t) / byte_time + 1e-9)  # bytes the host has queued before these
        room = max(0, RX_BACKLOG - ahead)
        if len(data) > room:
            self._lose_input(len(data) - room)
            data = data[:room]
        elif self._input_lost_since_logged:
            robot_id = self.robot.robot_id
            log.info("robot %s: the host writes at the line rate again; %d bytes lost", robot_id, self.input_dropped)
            self._input_lost_since_logged = 0
        if not data:
            return
        self._rx_free = first + len(data) * byte_time
        i, n = 0, len(data)
        while i < n:
            # bytes that arrive while the firmware is busy are discarded (kh3server flushes its input)
            if first + (i + 1) * byte_time <= self._busy_until:
                busy = min(n, int((self._busy_until - first) / byte_time + 1e-9))
                busy = max(busy, i + 1)
                self.discarded += busy - i
                i = busy
                continue
            i, line = self._framer.push(data, i)
            if line is not None:
                self._execute(line, first + i * byte_time)

    def _lose_input(self, count: int) -> None:
        if not self._input_lost_since_logged:
            log.warning(
                "robot %s: the host writes faster than %d baud can carry: input lost past %d bytes ahead",
                self.robot.robot_id,
                round(10.0 / self.byte_time),
                RX_BACKLOG,
            )
        self.input_dropped += count
        self._input_lost_since_logged += count

    def _execute(self, line: bytes, t: float) -> None:
        faults = self.robot.faults_active(t)
        if faults and (faults.mute or faults.disconnect):
            return
        answer = self.robot.firmware.handle(line)
        start = t + self.processing + (faults.delay if faults else 0.0)
        self._busy_until = max(self._busy_until, start)
        if faults and (faults.drop or faults.corrupt):
            answer = self._damage(answer, faults.drop, faults.corrupt)
        if answer:
            self._send(answer, start)

    def _damage(self, answer: bytes, drop: float, corrupt: float) -> bytes:
        out = bytearray()
        for byte in answer:
            if drop and self._rng.random() < drop:
                continue
            if corrupt and self._rng.random() < corrupt:
                byte = self._rng.randrange(256)
            out.append(byte)
        return bytes(out)

    # ------------------------------------------------------------------ output

    def _send(self, answer: bytes, start: float) -> None:
        if self._pending + len(answer) > TX_BUFFER:
            if not self._output_lost_since_logged:
                log.warning(
                    "robot %s: the host is not reading: answers lost past %d unread bytes (the robot goes on)",
                    self.robot.robot_id,
                    TX_BUFFER,
                )
            self.output_dropped += len(answer)
            self._output_lost_since_logged += len(answer)
            return
        if self._output_lost_since_logged:
            robot_id = self.robot.robot_id
            log.info("robot %s: the host reads again; %d answer bytes were lost", robot_id, self.output_dropped)
            self._output_lost_since_logged = 0
        begin = max(start, self._tx_free)
        self._out.append(_Answer(begin, answer))
        self._pending += len(answer)
        self._tx_free = begin + len(answer) * self.byte_time

    def _ready(self, answer: _Answer, t: float) -> int:
        """How many bytes of ``answer`` are readable at ``t`` (taken ones included)."""
        elapsed = (t - answer.start) / self.byte_time + 1e-9
        return len(answer.data) if elapsed >= len(answer.data) else max(0, int(elapsed))

    def next_ready(self) -> float | None:
        """When the next answer byte becomes readable, or ``None`` if none is pending."""
        if not self._out:
            return None
        answer = self._out[0]
        return answer.start + (answer.taken + 1) * self.byte_time

    def next_flush(self) -> float | None:
        """When the first pending answer is readable whole, or ``None``.

        A server that writes at these times hands the host each answer in one piece the
        moment its last byte would have arrived on the wire.
        """
        if not self._out:
            return None
        answer = self._out[0]
        return answer.start + len(answer.data) * self.byte_time

    def ready_count(self, t: float) -> int:
        """How many answer bytes are readable at time ``t``."""
        count = 0
        for answer in self._out:
            ready = self._ready(answer, t)
            count += ready - answer.taken
            if ready < len(answer.data):
                break
        return count

    def take(self, t: float, size: int | None = None) -> bytes:
        """Remove and return the answer bytes readable at ``t`` (at most ``size``)."""
        if not self._out:
            return b""
        out = bytearray()  # stays empty when nothing new is readable (a host polling between two byte times)
        while self._out and (size is None or len(out) < size):
            answer = self._out[0]
            ready = self._ready(answer, t)
            end = ready if size is None else min(ready, answer.taken + size - len(out))
            out += answer.data[answer.taken : end]
            self._pending -= end - answer.taken
            answer.taken = end
            if answer.taken < len(answer.data):
                break
            self._out.popleft()
        return bytes(out)

    def take_line(self, t: float, wait: float, deadline: float, line: int, longest: int) -> tuple[bytes, float] | None:
        """What a host that reads one byte at a time takes from ``t`` (s) on toward a line end, in one call.

        That host reads while its clock is before ``deadline`` (s) and its line holds at most
        ``longest`` bytes (``line``: the bytes it holds already); each read waits at most ``wait`` (s)
        for the next byte; it stops after a line end (``\\r`` or ``\\n``) that ends a non-empty line
        and skips empty ones. Returns the bytes, and when the last of them is readable (s): the
        bytes and times :meth:`next_ready` and :meth:`take` give byte by byte. ``None`` (nothing
        taken) when a byte is readable at ``t`` already or none within ``wait`` of it: the host's
        own read decides then.
        """
        out = bytearray()
        now = t
        byte_time = self.byte_time
        queue = self._out
        stop = False
        while queue and not stop:
            answer = queue[0]
            data, begin, taken = answer.data, answer.start, answer.taken
            due = begin + (taken + 1) * byte_time  # as next_ready()
            if due > now + wait or self._ready(answer, now) > taken:
                break  # not within one read, or readable already (the host reads what is waiting)
            k, end = taken, len(data)
            while True:  # the answer's bytes, one byte time apart (none readable before its time)
                byte = data[k]
                now = due
                k += 1
                if byte == 13 or byte == 10:  # CR, LF
                    stop = line > 0
                else:
                    line += 1
                stop = stop or now >= deadline or line > longest
                if stop or k == end:
                    break
                due = begin + (k + 1) * byte_time
                if due > now + wait:
                    stop = True
                    break
            out += data[taken:k]
            self._pending -= k - taken
            answer.taken = k
            if k == end:
                queue.popleft()
        if not out:
            return None
        return bytes(out), now

    def take_answers(self, t: float) -> list[bytes]:
        """Remove and return the answers readable whole at ``t``, each in one piece."""
        answers = []
        while self._out and self._ready(self._out[0], t) == len(self._out[0].data):
            answer = self._out.popleft()
            answers.append(answer.data[answer.taken :])
            self._pending -= len(answer.data) - answer.taken
        return answers

    def discard_ready(self, t: float) -> None:
        """Drop the bytes already readable at ``t`` (the host flushed its input buffer)."""
        self.take(t)
