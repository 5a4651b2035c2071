"""The serial line of one emulated robot: byte times, line framing and link faults.

Host bytes arrive one byte time apart (10 bits per byte: 86.8 µs at 115200
baud). A command is executed when its line end arrives; each answer byte
becomes readable one byte time after the previous one, plus the firmware's
processing time and any injected delay. Like kh3server, the robot discards
input that arrives between a line end and the start of its answer (kh3server
flushes its input before it writes), so hosts must not pipeline.

The endpoint only computes *when* bytes exist; the exposures decide how to wait
for them: the URL handler charges a virtual link clock or sleeps, the pty and
TCP servers sleep in real time.
"""

from __future__ import annotations

import random
from collections import deque

from .firmware import MAX_LINE
from .world import EmulatedRobot, World


class LinkEndpoint:
    """The robot's end of one serial line.

    Args:
        world: the robot's world (its clock is the time base of faults).
        robot: the robot answering on this line.
        baudrate: bits per second; 10 bits per byte (8N1).
        processing: seconds the firmware takes between a line end and its answer.
        seed: seed of the fault injection's randomness.
    """

    def __init__(
        self, world: World, robot: EmulatedRobot, *, baudrate: int = 115200, processing: float = 0.0, seed: int = 0
    ) -> None:
        if baudrate <= 0:
            raise ValueError(f"baudrate must be > 0, got {baudrate!r}")
        self.world = world
        self.robot = robot
        self.byte_time = 10.0 / baudrate
        self.processing = processing
        self._rng = random.Random(seed)
        self._line = bytearray()
        self._overlong = False
        self._rx_free = -1.0
        self._busy_until = -1.0
        self._out: deque[tuple[float, int]] = deque()
        self.discarded = 0
        """Input bytes thrown away because they arrived while the robot was busy with a command."""

    def disconnected(self, now: float) -> bool:
        """True while a disconnect fault is active."""
        faults = self.robot.faults_active(now)
        return bool(faults and faults.disconnect)

    def feed(self, data: bytes, t: float) -> None:
        """Host bytes written at time ``t`` (they then take their byte times to arrive)."""
        byte_time = self.byte_time
        first = max(t, self._rx_free)  # the first byte starts arriving here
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
            ends = [k for k in (data.find(b"\r", i), data.find(b"\n", i)) if k >= 0]
            j = min(ends) if ends else n
            chunk = data[i:j]
            if len(self._line) + len(chunk) <= MAX_LINE:
                self._line += chunk
            else:
                self._line.clear()
                self._overlong = True
            if j < n:  # a line end arrived
                arrival = first + (j + 1) * byte_time
                if self._overlong:
                    self._overlong = False
                    self._execute(b"\x00" * (MAX_LINE + 1), arrival)
                elif self._line:
                    line = bytes(self._line)
                    self._line.clear()
                    self._execute(line, arrival)
            i = j + 1

    def _execute(self, line: bytes, t: float) -> None:
        faults = self.robot.faults_active(t)
        if faults and (faults.mute or faults.disconnect):
            return
        answer = self.robot.firmware.handle(line)
        start = t + self.processing + (faults.delay if faults else 0.0)
        ready = max(start, self._out[-1][0] if self._out else start)
        for byte in answer:
            if faults and faults.drop and self._rng.random() < faults.drop:
                continue
            if faults and faults.corrupt and self._rng.random() < faults.corrupt:
                byte = self._rng.randrange(256)
            ready += self.byte_time
            self._out.append((ready, byte))
        self._busy_until = max(self._busy_until, start)

    def next_ready(self) -> float | None:
        """When the next answer byte becomes readable, or ``None`` if none is pending."""
        return self._out[0][0] if self._out else None

    def next_flush(self) -> float | None:
        """When the pending output up to its next line end is readable, or ``None``.

        A server that writes at these times hands the host each answer line the
        moment its line end would have arrived on the wire.
        """
        for ready, byte in self._out:
            if byte in (0x0D, 0x0A):
                return ready
        return self._out[-1][0] if self._out else None

    def ready_count(self, t: float) -> int:
        """How many answer bytes are readable at time ``t``."""
        count = 0
        for ready, _ in self._out:
            if ready > t:
                break
            count += 1
        return count

    def take(self, t: float, size: int | None = None) -> bytes:
        """Remove and return the answer bytes readable at ``t`` (at most ``size``)."""
        out = bytearray()
        while self._out and self._out[0][0] <= t and (size is None or len(out) < size):
            out.append(self._out.popleft()[1])
        return bytes(out)

    def discard_ready(self, t: float) -> None:
        """Drop the bytes already readable at ``t`` (the host flushed its input buffer)."""
        self.take(t)
