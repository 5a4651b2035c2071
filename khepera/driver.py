"""The Khepera III driver: one robot over any pyserial port.

``Khepera3`` opens anything :func:`serial.serial_for_url` opens (``/dev/ttyUSB0``,
``/dev/rfcomm0``, ``socket://host:port``, ``rfc2217://…``, ``loop://``,
``kh3sim://…``) or takes an already-open serial object. What it guarantees
(docs/protocol.md §5.2):

* **One command in flight**: the robot discards input that arrives while it
  answers, so one lock, shared by every caller and the dead-man, covers each
  exchange.
* **Every call answers or raises within** ``timeout`` (on the driver's clock):
  waiting for the lock, opening the port (in a helper thread: pyserial gives a
  TCP connection 5 s, Bluetooth takes longer), each write (the port's
  ``write_timeout``: a peer that does not read cannot hang a call) and each read.
  Idempotent commands are retried within the same budget; configuration writes
  and position moves are not.
* **Every line ending works**: commands end in ``\\n`` (``eol``), the one line
  end that a canonical tty ends a line at with or without CR translation; an
  echo of the driver's own command (a console with echo on) is skipped.
* **Answers are matched to their command**, although the protocol has no
  sequence numbers: the robot answers in order, one line per command, so the
  driver counts the answers it still waits for, per answer letter. A line whose
  letter is still owed to an earlier command is discarded as late. Before a
  command whose answer letter is still owed, the driver resynchronises: it sends
  a read-only query whose letter is not owed (``B``, ``E``, ``R``, ``N`` or ``O``)
  and discards every line up to that query's answer; nothing older can come
  after it. Waiting for the line to go quiet would prove nothing (a late answer
  can always be later); one round trip after a failure does. Within one call
  every attempt sends the same bytes, so an answer to an earlier attempt of the
  same call is accepted: the robot produced it during the call.
* **No silent nonsense**: fields outside the firmware's range are a
  :class:`ProtocolError` (:mod:`khepera.protocol`); the unit profile comes from
  two agreeing ``B`` answers (or the caller fixes it) and never changes while the
  driver is open: a later ``B`` answer that disagrees is taken as garbled.
* **The dead-man** stops the motors when no motion command came for
  ``deadman`` seconds, since the firmware has no watchdog of its own. It is armed
  *before* a command that moves is sent (the firmware may execute a command
  whose answer is lost) and covers every motion command: speed set-points,
  open loop, position moves and the Braitenberg mode (left with ``A,2``).
  :meth:`Khepera3.keep_moving` feeds it without sending anything.
* **Leaving stops the motors**: ``close()``, the ``with`` block, and, for a driver
  left open, interpreter exit, SIGTERM/SIGHUP without a handler of the caller's,
  and garbage collection (:mod:`khepera.shutdown` says what is not caught).
"""

from __future__ import annotations

import errno
import logging
import threading
import weakref
from collections.abc import Callable
from typing import NamedTuple, TypeVar

import serial

from . import protocol as p
from . import shutdown
from .clock import Clock, RealClock, Timer
from .errors import KheperaError, LinkClosed, LinkTimeout, PortInUse, ProtocolError
from .units import DEFAULT_GEOMETRY, FirmwareProfile, Geometry, profile_for_version, raw_to_velocity, velocity_to_raw

log = logging.getLogger(__name__)

T = TypeVar("T")

POLL_INTERVAL = 0.01
"""Seconds one read of the port may block; the driver's deadline is checked between reads."""
MAX_LINE = 512
"""Longest answer line accepted (the longest real answer, ``g``, is under 100 bytes)."""
EOLS = ("\n", "\r", "\r\n")
"""Line ends the driver can send; ``\\n`` is the default because it works on every server."""
SYNC_QUERIES = (b"B", b"E", b"R", b"N", b"O")
"""Read-only commands the driver resynchronises with: the first whose answer letter is not owed."""
REJECTED = p.REJECTED.encode("ascii")
"""The whole answer line of a command the firmware did not accept."""
PROFILE_READS = 3
"""At most this many ``B`` answers are read to find two that agree."""
SERIAL_ERRORS = (serial.SerialException, OSError, AttributeError, TypeError, ValueError)
"""What pyserial raises for a port that cannot be opened or whose device went away (a port closed
under the driver raises AttributeError or TypeError from inside pyserial)."""


class Battery(NamedTuple):
    """All six battery readings (units as the Toolbox decodes them; UNCONFIRMED by K-Team)."""

    voltage: float
    """Volts."""
    current: float
    """Amperes, negative while discharging."""
    average_current: float
    """Amperes."""
    remaining_capacity: float
    """mAh."""
    temperature: float
    """Degrees Celsius."""
    relative_capacity: float
    """Percent."""


class _Call:
    """One public call's hold on the link (:meth:`Khepera3._call`): the driver's lock, and the deadline
    the outermost call set. A plain class, not a generator context: it is entered several times per
    command."""

    __slots__ = ("_driver", "_outermost", "_what")

    def __init__(self, driver: Khepera3, what: str) -> None:
        self._driver = driver
        self._what = what
        self._outermost = False

    def __enter__(self) -> float:
        driver = self._driver
        start = driver._clock.now()
        if not driver._lock.acquire(timeout=driver.timeout):
            raise LinkTimeout(f"{driver.name}: {self._what!r} waited {driver.timeout:g} s for the command in flight")
        self._outermost = driver._deadline is None
        deadline = start + driver.timeout if driver._deadline is None else driver._deadline
        driver._deadline = deadline
        if driver._closed:
            self.__exit__()
            raise LinkClosed(f"{driver.name}: the driver is closed (command {self._what!r})")
        return deadline

    def __exit__(self, *exc_info: object) -> None:
        if self._outermost:
            self._driver._deadline = None
        self._driver._lock.release()


class Khepera3:
    """Driver for one Khepera III over its ASCII protocol.

    Args:
        port: a port name or URL for :func:`serial.serial_for_url`, or an open
            serial object (the driver then does not close it, but still stops
            the robot when it leaves, and bounds its writes by ``timeout``).
        baudrate: bits per second when the driver opens the port (8N1).
        timeout: seconds within which every call answers or raises
            :class:`LinkTimeout`, retries, opening and writes included.
        retries: extra attempts for idempotent commands after a failed one.
        deadman: seconds without a motion command after which the motors are
            stopped; ``None`` turns the dead-man off.
        clock: time source for deadlines and the dead-man; real time by
            default, the link's virtual clock in mock mode.
        profile: firmware unit profile; when not given, chosen on first use
            from two agreeing ``B`` answers.
        geometry: wheel radius and axle track used by :meth:`set_velocity`.
        name: robot name used in messages (defaults to the port name).
        eol: what ends each command: ``"\\n"`` (default, works on every server),
            ``"\\r"`` or ``"\\r\\n"``.
        exclusive: hold the port alone (a second program opening it is refused, POSIX); False
            only for a one-shot stop that must reach a robot whatever else holds its port.
    """

    _closed = True  # until __init__ finishes, close() and the finaliser have nothing to undo
    _deadman_timer: Timer | None = None

    def __init__(
        self,
        port: str | serial.SerialBase,
        *,
        baudrate: int = 115200,
        timeout: float = 1.0,
        retries: int = 2,
        deadman: float | None = 0.3,
        clock: Clock | None = None,
        profile: FirmwareProfile | None = None,
        geometry: Geometry = DEFAULT_GEOMETRY,
        name: str | None = None,
        eol: str = "\n",
        exclusive: bool = True,
    ) -> None:
        if not timeout > 0:
            raise ValueError(f"timeout must be > 0 s, got {timeout!r}")
        if retries < 0:
            raise ValueError(f"retries must be >= 0, got {retries!r}")
        if deadman is not None and not deadman > 0:
            raise ValueError(f"deadman must be > 0 s or None, got {deadman!r}")
        if eol not in EOLS:
            raise ValueError(f"eol must be one of {EOLS!r}, got {eol!r}")
        self.timeout = float(timeout)
        self.retries = int(retries)
        self.deadman = deadman
        self.geometry = geometry
        self._eol = eol.encode("ascii")
        self._clock = clock or RealClock()
        self._profile = profile
        self._version: p.Version | None = None
        self._lock = threading.RLock()
        self._deadline: float | None = None
        self._buffer = bytearray()
        self._pending: dict[str, int] = {}
        """Answer letter → answers still owed by the robot (sent, not yet seen), oldest letter first."""
        if isinstance(port, str):
            self.name = name or port
            self._port = _open_port(port, baudrate, self.timeout, self.name, exclusive)
            self._owns_port = True
        else:
            self.name = name or str(getattr(port, "name", None) or getattr(port, "port", None) or port)
            self._port = port
            self._owns_port = False
            _bound_port(port, self.timeout, self.name)
        self.setpoint = p.WheelPair(0, 0)
        """The last speed set-point the robot acknowledged (raw units)."""
        self.deadman_stops = 0
        """How many times the dead-man stopped the motors."""
        self._deadman_failed = 0
        """The dead-man's stops that failed in a row (said once: a dead link fails one every tick)."""
        self._last_motion = self._clock.now()
        self._moving = False
        self._braitenberg = False
        self._closed = False
        if deadman is not None:
            period = min(0.05, deadman / 3.0)
            self._deadman_timer = self._clock.every(period, _weak_tick(self), f"khepera dead-man for {self.name}")
        shutdown.register(self)

    # ------------------------------------------------------------------ lifecycle

    def __enter__(self) -> Khepera3:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        """True once :meth:`close` ran."""
        return self._closed

    @property
    def clock(self) -> Clock:
        """The clock the driver's deadlines and dead-man run on."""
        return self._clock

    def close(self, *, stop: bool = True) -> None:
        """Stop the motors (best effort) and release the port. Safe to call twice.

        ``stop=False`` skips the stop, for a link already known dead (it would only
        wait for its timeout).
        """
        if self._closed:
            return
        if self._deadman_timer is not None:
            self._deadman_timer.cancel()
        try:
            if stop:
                self.stop()
        except KheperaError as error:
            log.warning("%s: could not stop the motors while closing: %s", self.name, error)
        finally:
            self._closed = True
            shutdown.unregister(self)
            if self._owns_port:
                try:
                    self._port.close()
                except (serial.SerialException, OSError) as error:
                    log.warning("%s: error while closing the port: %s", self.name, error)

    def __del__(self) -> None:
        if self._closed:
            return
        log.warning("%s: driver garbage-collected while open: stopping the motors", self.name)
        try:
            self.close()
        except Exception as error:  # a finaliser must not raise; say what happened instead
            log.error("%s: could not close the driver in its finaliser: %s", self.name, error)

    # ------------------------------------------------------------------ transport

    def _call(self, what: str) -> _Call:
        """Hold the link for one public call (``with``); the context's value is its deadline (``timeout``
        after the outermost call began)."""
        return _Call(self, what)

    def _transaction(
        self, command: bytes, parse: Callable[[bytes], T], *, idempotent: bool, stopping: bool = False
    ) -> T:
        """Send ``command`` (an encoded line) and return its parsed answer, within the call's deadline.

        ``stopping`` marks a command that stops the robot: it is sent even when the
        link could not be resynchronised (unconfirmed: the call still raises).
        """
        text = command.removesuffix(p.LINE_END)
        with self._call(text.decode("ascii", "replace")) as deadline:
            self._take_stale_lines()
            if self._pending.get(_answer_letter(text)):
                now = self._clock.now()
                if not self._resync(now + (deadline - now) / 2):
                    if stopping:
                        self._send(text)
                    raise LinkTimeout(
                        f"{self.name}: no answer to the resynchronising queries before {text + self._eol!r}, "
                        "so answers to earlier commands may still come; "
                        + ("the stop was sent, unconfirmed" if stopping else "the command was not sent")
                    )
            return self._attempts(text, parse, self.retries + 1 if idempotent else 1, deadline)

    def _attempts(self, text: bytes, parse: Callable[[bytes], T], attempts: int, deadline: float) -> T:
        """Send ``text`` up to ``attempts`` times, sharing what is left of the budget, until an answer parses."""
        last_error: KheperaError | None = None
        made = 0
        for attempt in range(attempts):
            now = self._clock.now()
            if attempt and now >= deadline:
                break
            made += 1
            self._send(text)
            try:
                return parse(self._await(text, now + max(0.0, deadline - now) / (attempts - attempt)))
            except (ProtocolError, LinkTimeout) as error:
                last_error = error
                log.debug("%s: attempt %d of %r failed: %s", self.name, made, text, error)
        framed = text + self._eol
        if isinstance(last_error, ProtocolError):
            raise ProtocolError(
                f"{self.name}: no valid answer to {framed!r} after {made} attempt(s); last: {last_error}",
                last_error.received,
            ) from last_error
        raise LinkTimeout(
            f"{self.name}: no answer to {framed!r} within {self.timeout:g} s ({made} attempt(s)); "
            f"expected a line starting with {_answer_letter(text)!r}"
        ) from last_error

    def _resync(self, until: float) -> bool:
        """Read past every answer still owed: send a query whose answer letter is not owed, discard up to its answer."""
        attempts = self.retries + 1
        for attempt in range(attempts):
            now = self._clock.now()
            if now >= until:
                break
            query = self._sync_query()
            self._send(query)
            try:
                self._await(query, now + (until - now) / (attempts - attempt), syncing=True)
            except (ProtocolError, LinkTimeout) as error:
                log.debug("%s: resynchronising with %r failed: %s", self.name, query, error)
                continue
            self._pending.clear()  # the robot answers in order: nothing sent before the query can still come
            return True
        return False

    def _sync_query(self) -> bytes:
        free = [query for query in SYNC_QUERIES if not self._pending.get(_answer_letter(query))]
        if free:
            return free[0]
        letters = {_answer_letter(query) for query in SYNC_QUERIES}
        oldest = next(letter for letter in self._pending if letter in letters)
        log.warning("%s: answers owed to every resynchronising query; the oldest (%r) taken as lost", self.name, oldest)
        del self._pending[oldest]
        return oldest.upper().encode("ascii")

    def _send(self, text: bytes) -> None:
        letter = _answer_letter(text)
        self._pending[letter] = self._pending.get(letter, 0) + 1
        self._write(text + self._eol)

    def _settle(self, letter: str) -> None:
        """One answer with ``letter`` came: it is no longer owed."""
        left = self._pending.get(letter, 0) - 1
        if left > 0:
            self._pending[letter] = left
        else:
            self._pending.pop(letter, None)

    def _owed(self, line: bytes) -> str | None:
        """The letter of ``line`` if it has the form of an answer still owed to an earlier command."""
        head = chr(line[0])
        return head if self._pending.get(head) and line[1:2] in (b"", b",") else None

    def _take_stale_lines(self) -> None:
        """Before a command: whatever already came is not its answer; count the owed answers in it and drop it."""
        try:
            waiting = self._port.in_waiting
            if waiting:
                self._buffer += self._port.read(waiting)
        except SERIAL_ERRORS as error:
            raise LinkClosed(f"{self.name}: link lost: {error}") from error
        if self._buffer:
            for line in bytes(self._buffer).replace(b"\r", b"\n").split(b"\n")[:-1]:
                letter = self._owed(line) if line else None
                if letter is not None:
                    self._settle(letter)
            self._buffer.clear()

    def _await(self, text: bytes, until: float, *, syncing: bool = False) -> bytes:
        """The answer line to ``text``, skipping echoes and answers owed to earlier commands."""
        letter = _answer_letter(text)
        while True:
            line = self._next_line(until, letter)
            head = chr(line[0])
            if line == text or (head.isupper() and self._pending.get(head.lower())):
                continue  # an echo of this command, or of an earlier one
            if head == letter and line[1:2] in (b"", b","):
                self._settle(letter)
                return line
            if line == REJECTED:
                if syncing:
                    continue  # a rejection of some earlier command: it cannot be the query's answer
                self._settle(letter)
                return line
            late = self._owed(line)
            if late is not None:
                self._settle(late)
                log.debug("%s: discarded a late answer %r while waiting for %r", self.name, line, text)
                continue
            raise ProtocolError(f"{self.name}: unexpected line while waiting for the answer to {text!r}", line)

    def _write(self, data: bytes) -> None:
        try:
            self._port.write(data)
        except serial.SerialTimeoutException as error:
            raise LinkTimeout(
                f"{self.name}: the write of {data!r} did not finish within {self._port.write_timeout} s "
                "(the link takes no bytes: a peer that does not read, or flow control)"
            ) from error
        except SERIAL_ERRORS as error:
            raise LinkClosed(f"{self.name}: link lost while sending {data!r}: {error}") from error

    def _next_line(self, deadline: float, letter: str) -> bytes:
        """Read up to the next line end (``\\r`` or ``\\n``), skipping empty lines."""
        buffer = self._buffer
        while True:
            cr, lf = buffer.find(b"\r"), buffer.find(b"\n")
            index = lf if cr < 0 else cr if lf < 0 else min(cr, lf)
            if index >= 0:
                line = bytes(buffer[:index])
                del buffer[: index + 1]
                if line:
                    return line
            else:
                if len(buffer) > MAX_LINE:
                    garbage = bytes(buffer)
                    buffer.clear()
                    raise ProtocolError(f"{self.name}: answer to {letter.upper()!r} has no line end", garbage[:80])
                if self._clock.now() >= deadline:
                    raise LinkTimeout(f"{self.name}: answer to {letter.upper()!r} did not arrive in time")
                try:
                    chunk = self._read_part(deadline, len(buffer))
                except SERIAL_ERRORS as error:
                    raise LinkClosed(f"{self.name}: link lost while waiting for {letter!r}: {error}") from error
                buffer += chunk

    def _read_part(self, deadline: float, line: int) -> bytes:
        """The next bytes toward a line end: those waiting, else one read's (a byte, or none once
        :data:`POLL_INTERVAL` passed). A port that knows when its bytes arrive on this driver's clock
        (``kh3sim://`` on a virtual clock: ``read_line_part``) hands over at once what these reads,
        checking ``deadline`` and :data:`MAX_LINE` before each, would bring byte by byte (``line``:
        bytes of the line held already)."""
        port = self._port
        part = getattr(port, "read_line_part", None)
        chunk = None if part is None else part(self._clock, deadline, line, MAX_LINE)
        if chunk is None:
            waiting = port.in_waiting
            chunk = port.read(waiting if waiting > 0 else 1)
        return chunk

    def _ack(self, command: bytes, *, idempotent: bool, stopping: bool = False) -> None:
        letter = command[:1].decode("ascii")
        self._transaction(command, lambda line: p.parse_ack(line, letter), idempotent=idempotent, stopping=stopping)

    # ------------------------------------------------------------------ dead-man

    def _deadman_tick(self) -> None:
        if self._closed or not self._moving or self.deadman is None:
            return
        if self._clock.now() - self._last_motion < self.deadman:
            return
        if not self._lock.acquire(blocking=False):
            return  # a command is in flight; the next tick looks again
        try:
            if self._moving and not self._closed:
                if not self._deadman_failed:
                    log.warning(
                        "%s: dead-man: no motion command for %.3g s, stopping the motors", self.name, self.deadman
                    )
                self.deadman_stops += 1
                self.stop()
                if self._deadman_failed:
                    log.warning(
                        "%s: dead-man stopped the motors after %d failed tries", self.name, self._deadman_failed
                    )
                self._deadman_failed = 0
        except KheperaError as error:
            self._deadman_failed += 1
            if self._deadman_failed == 1:
                log.error("%s: dead-man could not stop the motors: %s (trying again, said once)", self.name, error)
        finally:
            self._lock.release()

    def keep_moving(self) -> None:
        """Tell the dead-man the caller is still in control: the current motion goes on ``deadman`` s more.

        Sends nothing. For motions that need no new set-points: a position move
        (:meth:`move_to`) or the Braitenberg mode.
        """
        self._last_motion = self._clock.now()

    # ------------------------------------------------------------------ motion

    def _drive(self, command: bytes, *, moving: bool, idempotent: bool, braitenberg: bool = False) -> None:
        """Send a motion command; the dead-man is armed before one that moves is sent. Call with the lock held.

        The Braitenberg mode is left first: kh3server leaves it only on ``A,2``, overwrites a
        set-point sent inside it, and nests a second ``A,0`` (one ``A,2`` then leaves one level).
        ``braitenberg`` marks the command that starts the mode.
        """
        if self._braitenberg:
            self._leave_braitenberg()
        if braitenberg:
            self._braitenberg = True  # before sending: the mode may start although its answer is lost
        if moving:
            self._moving = True  # armed first: the firmware may execute a command whose answer is lost
            self._last_motion = self._clock.now()
        self._ack(command, idempotent=idempotent, stopping=not moving)
        self._moving = moving
        self._last_motion = self._clock.now()
        self._deadman_failed = 0  # the link answers: a later dead-man episode is said afresh

    def _leave_braitenberg(self) -> None:
        self._ack(p.encode_braitenberg(2), idempotent=True, stopping=True)
        self._braitenberg = False

    def set_speed(self, left: int, right: int) -> None:
        """Regulated wheel speed set-points in raw speed units (|value| <= 43000)."""
        command = p.encode_set_speed(left, right)  # range check before taking the lock
        with self._call("D"):
            # an absolute set-point: re-sending the same one is safe
            self._drive(command, moving=bool(left or right), idempotent=True)
            self.setpoint = p.WheelPair(left, right)

    def set_velocity(self, v: float, omega: float) -> p.WheelPair:
        """Drive at ``v`` m/s and ``omega`` rad/s, saturated to the wheel limits.

        Returns the raw set-points sent. The turn is kept when a wheel
        saturates (see :func:`khepera.units.saturate`).
        """
        with self._call("D"):
            raw = velocity_to_raw(v, omega, self.profile, self.geometry)
            self.set_speed(raw.left, raw.right)
        return raw

    def set_open_loop(self, left: int, right: int) -> None:
        """Open-loop (PWM) set-points, |value| <= 48000 (``L``)."""
        command = p.encode_open_loop(left, right)
        with self._call("L"):
            self._drive(command, moving=bool(left or right), idempotent=True)

    def move_to(self, left: int, right: int, *, profile: bool = True) -> None:
        """Position move of each wheel to an absolute encoder target in pulses.

        ``profile`` selects the trapezoidal move (``F``) or the direct one (``P``).
        Not retried: a lost acknowledgement raises and the caller reads the
        encoders to see where the robot is. The dead-man covers the move: call
        :meth:`keep_moving` while it runs, or open the driver with ``deadman=None``.
        """
        command = p.encode_move_profile(left, right) if profile else p.encode_move_direct(left, right)
        with self._call(command[:1].decode("ascii")):
            self._drive(command, moving=True, idempotent=False)

    def stop(self) -> None:
        """Set both wheel speeds to zero, leaving the Braitenberg mode first if the driver started it."""
        self.set_speed(0, 0)

    def braitenberg(self, mode: int) -> None:
        """Start (0 IR, 1 US) or stop (2) the firmware's own obstacle avoidance (``A``).

        The dead-man covers the mode like any motion: call :meth:`keep_moving` while it runs.
        """
        command = p.encode_braitenberg(mode)
        with self._call("A"):
            if mode == 2:
                self._leave_braitenberg()
                self._moving = False  # leaving the mode stops the motors (kh3server, the emulator)
                self.setpoint = p.WheelPair(0, 0)
                return
            self._drive(command, moving=True, idempotent=False, braitenberg=True)

    # ------------------------------------------------------------------ reads

    def version(self) -> p.Version:
        """Firmware version and revision (``B``); one that disagrees with the confirmed one is a garbled answer."""
        return self._transaction(p.encode_version(), self._parse_version, idempotent=True)

    def _parse_version(self, line: bytes) -> p.Version:
        version = p.parse_version(line)
        if self._version is not None and version != self._version:
            raise ProtocolError(
                f"{self.name}: firmware {version.version}.{version.revision} is not the confirmed "
                f"{self._version.version}.{self._version.revision} (a garbled answer?)",
                line,
            )
        return version

    @property
    def profile(self) -> FirmwareProfile:
        """The unit profile of this robot's firmware: as given, or from two agreeing ``B`` answers (read once)."""
        if self._profile is None:
            with self._call("B"):
                answers: list[p.Version] = []
                while self._profile is None:
                    answers.append(self.version())
                    agreeing = [v for v in answers if answers.count(v) >= 2]
                    if agreeing:
                        self._version = agreeing[0]
                        self._profile = profile_for_version(self._version.version)
                    elif len(answers) >= PROFILE_READS:
                        raise ProtocolError(
                            f"{self.name}: {len(answers)} answers to 'B' disagree "
                            f"({', '.join(f'{v.version}.{v.revision}' for v in answers)}): cannot choose the unit "
                            "profile; check the link, or give profile= when opening the driver"
                        )
        return self._profile

    def read_speed(self) -> p.WheelPair:
        """Measured wheel speeds in raw speed units (``E``)."""
        return self._transaction(p.encode_read_speed(), lambda line: p.parse_wheel_pair(line, "E"), idempotent=True)

    def read_velocity(self) -> tuple[float, float]:
        """Measured (v m/s, omega rad/s) from the wheel speeds."""
        with self._call("E"):
            return raw_to_velocity(self.read_speed(), self.profile, self.geometry)

    def read_encoders(self) -> p.WheelPair:
        """Encoder positions in pulses (``R``)."""
        return self._transaction(p.encode_read_position(), lambda line: p.parse_wheel_pair(line, "R"), idempotent=True)

    def set_encoders(self, left: int, right: int) -> None:
        """Load the encoder counters (pulses, ``I``)."""
        self._ack(p.encode_set_position(left, right), idempotent=True)

    def reset_encoders(self) -> None:
        """Set both encoder counters to zero."""
        self.set_encoders(0, 0)

    def proximity(self) -> p.InfraRed:
        """The 11 IR proximity readings by name, then the timestamp (``N``)."""
        return self._transaction(p.encode_proximity(), lambda line: p.parse_infrared(line, "N"), idempotent=True)

    def ambient(self) -> p.InfraRed:
        """The 11 IR ambient-light readings by name, then the timestamp (``O``)."""
        return self._transaction(p.encode_ambient(), lambda line: p.parse_infrared(line, "O"), idempotent=True)

    def ultrasound(self, sensor: int) -> p.Ultrasound:
        """One measurement of ultrasonic sensor 1-5 (``G``)."""
        command = p.encode_ultrasound(sensor)
        return self._transaction(command, lambda line: p.parse_ultrasound(line, sensor), idempotent=True)

    def battery_reading(self, name: str) -> float:
        """One battery reading by name (see :data:`khepera.protocol.BATTERY_SELECTORS`)."""
        try:
            selector = p.BATTERY_SELECTORS[name]
        except KeyError:
            raise ValueError(
                f"unknown battery reading {name!r}; expected one of {sorted(p.BATTERY_SELECTORS)}"
            ) from None
        command = p.encode_battery(selector)
        return self._transaction(command, lambda line: p.parse_battery(line, selector), idempotent=True).value

    def battery(self) -> Battery:
        """All six battery readings (``V,0`` … ``V,5``), within one timeout."""
        with self._call("V"):
            return Battery(*(self.battery_reading(name) for name in p.BATTERY_SELECTORS))

    def raw_command(self, line: str) -> bytes:
        """Send one raw command line (no line end) and return its answer line, for diagnostics.

        Not retried and not parsed: the answer is the first line starting with the
        command's letter in lower case, or ``$``; echoes and late answers to earlier
        commands are skipped, anything else is a :class:`ProtocolError` showing it.
        Use the typed methods for anything that moves the robot.
        """
        if not (line.isascii() and line.isprintable() and line[:1].isalpha()):
            raise ValueError(f"a command is printable ASCII starting with its letter, got {line!r}")
        command = line.encode("ascii") + p.LINE_END
        return self._transaction(command, lambda answer: answer, idempotent=False)

    # ------------------------------------------------------------------ configuration

    def configure(self, index: int, value: int) -> None:
        """Write entry ``index`` of the firmware configuration array (``C``)."""
        self._ack(p.encode_configure(index, value), idempotent=False)

    def set_pid(self, kind: int, kp: int, ki: int, kd: int) -> None:
        """Set the speed (0) or position (1) PID gains (``H``)."""
        self._ack(p.encode_pid(kind, kp, ki, kd), idempotent=False)

    def set_speed_profile(self, max_speed: int, acceleration: int) -> None:
        """Speed profile of trapezoidal moves (``J``)."""
        self._ack(p.encode_speed_profile(max_speed, acceleration), idempotent=False)

    def set_led(self, index: int, state: int) -> None:
        """Set an LED (``K``)."""
        self._ack(p.encode_led(index, state), idempotent=False)

    def reset_motors(self) -> None:
        """Re-initialise both motor controllers (``M``)."""
        with self._call("M"):
            if self._braitenberg:
                self._leave_braitenberg()
            self._ack(p.encode_reset_motors(), idempotent=False)
            self._moving = False
            self.setpoint = p.WheelPair(0, 0)

    def reset_timestamp(self) -> None:
        """Reset the relative timestamp of IR readings (``Z``)."""
        self._ack(p.encode_reset_timestamp(), idempotent=False)

    def __repr__(self) -> str:
        state = "closed" if self._closed else "open"
        return f"Khepera3({self.name!r}, {state})"


def _answer_letter(text: bytes) -> str:
    """The letter the answer to command ``text`` starts with."""
    return chr(text[0]).lower()


def _weak_tick(driver: Khepera3) -> Callable[[], None]:
    """The dead-man's timer callback, holding the driver weakly: a driver nobody holds is collected (and stopped)."""
    ref = weakref.ref(driver)

    def tick() -> None:
        alive = ref()
        if alive is not None:
            alive._deadman_tick()

    return tick


def _bound_port(port: serial.SerialBase, timeout: float, name: str) -> None:
    """Make a caller's open port poll in short reads and give up a write after ``timeout`` s."""
    try:
        port.timeout = POLL_INTERVAL
        if port.write_timeout is None or port.write_timeout > timeout:
            port.write_timeout = timeout
    except SERIAL_ERRORS as error:
        raise LinkClosed(f"{name}: cannot configure the port: {error}") from error


def _open_port(url: str, baudrate: int, timeout: float, name: str, exclusive: bool = True) -> serial.SerialBase:
    """Open ``url`` within ``timeout`` s, in a helper thread: pyserial waits 5 s for TCP, Bluetooth waits longer.

    A port that opens after the driver gave up is closed by the helper thread.
    """
    try:
        # exclusive: a second program on the port (another bridge, a terminal) is refused at open,
        # not let in to interleave its commands with this one's (POSIX flock; released on close or exit)
        port = serial.serial_for_url(
            url, baudrate=baudrate, timeout=POLL_INTERVAL, write_timeout=timeout, do_not_open=True, exclusive=exclusive
        )
    except SERIAL_ERRORS as error:
        raise LinkClosed(f"{name}: cannot open port {url!r}: {error}") from error
    opener = _Opener(port)
    if not opener.finished(timeout):
        raise LinkTimeout(f"{name}: port {url!r} did not open within {timeout:g} s")
    if opener.error is not None:
        if getattr(opener.error, "errno", None) in (errno.EAGAIN, errno.EWOULDBLOCK):
            raise PortInUse(
                f"{name}: port {url!r} is in use by another program (another formation-bridge, a terminal?): "
                "end it first; two programs on one robot interleave their commands"
            ) from opener.error
        raise LinkClosed(f"{name}: cannot open port {url!r}: {_reason(opener.error)}") from opener.error
    return port


def _reason(error: BaseException) -> str:
    """Why a port did not open, in the operating system's words where it gave them (pyserial wraps them
    in a message that repeats the port twice)."""
    cause: BaseException | None = error
    while cause is not None:
        if isinstance(cause, OSError) and not isinstance(cause, serial.SerialException) and cause.strerror:
            return cause.strerror
        cause = cause.__cause__ or cause.__context__
    return str(error)


class _Opener:
    """Opens a port in a daemon thread; whoever comes second (the waiter giving up, or the open) cleans up."""

    def __init__(self, port: serial.SerialBase) -> None:
        self.port = port
        self.error: Exception | None = None
        self._lock = threading.Lock()
        self._done = False
        self._abandoned = False
        self._finished = threading.Event()
        threading.Thread(target=self._run, name=f"khepera open {port.portstr}", daemon=True).start()

    def _run(self) -> None:
        try:
            self.port.open()
        except Exception as error:  # handed to the waiting thread, which names it in a LinkClosed
            self.error = error
        with self._lock:
            self._done = True
            abandoned = self._abandoned
        self._finished.set()
        if abandoned and self.error is None:
            self.port.close()

    def finished(self, timeout: float) -> bool:
        """Wait up to ``timeout`` s; False (and the port is given up) if the open has not finished."""
        self._finished.wait(timeout)
        with self._lock:
            self._abandoned = not self._done
            return self._done


def stop_robot(port: str) -> bool:
    """Open ``port``, stop the robot's motors and close: a robot another process left moving
    (``formation-bridge stop``, an agent that exited). An emergency stop: it reaches the robot even
    while another program still holds the port (a hung or suspended bridge, an orphaned agent).

    Returns whether another program holds the port: the stop was sent all the same, but a program
    still running there may drive the robot again at its next command.
    Raises :class:`KheperaError` when it cannot."""
    try:
        with Khepera3(port, deadman=None, profile=None) as robot:
            robot.stop()
        return False
    except PortInUse:
        with Khepera3(port, deadman=None, profile=None, exclusive=False) as robot:
            robot.stop()
        return True


__all__ = ["Battery", "Khepera3", "stop_robot"]
