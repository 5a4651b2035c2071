"""The Khepera III driver: one robot over any pyserial port.

``Khepera3`` opens anything :func:`serial.serial_for_url` opens (``/dev/ttyUSB0``,
``/dev/rfcomm0``, ``socket://host:port``, ``rfc2217://…``, ``loop://``,
``kh3sim://…``) or takes an already-open serial object. It keeps one command in
flight (the robot discards input that arrives while it answers), guarded by one
lock that every caller and the dead-man share. Every call has a deadline on the
driver's clock; nothing waits forever.

Failure handling:

* a garbled or late answer fails the attempt; the driver resynchronises on the
  next line end (stale input is discarded before every command);
* idempotent reads are retried, within the same overall timeout;
* speed set-points are absolute, so after an ambiguous failure the driver
  re-sends *the same* set-point, never an older one; configuration writes and
  position moves are not retried;
* the dead-man stops the motors when no motion command was sent for
  ``deadman`` seconds, since the firmware has no watchdog of its own;
* leaving the driver (``close()``, ``with`` exit, exception) stops the motors.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import NamedTuple, TypeVar

import serial

from . import protocol as p
from .clock import Clock, RealClock, Timer
from .errors import KheperaError, LinkClosed, LinkTimeout, ProtocolError
from .units import DEFAULT_GEOMETRY, FirmwareProfile, Geometry, profile_for_version, raw_to_velocity, velocity_to_raw

log = logging.getLogger(__name__)

T = TypeVar("T")

POLL_INTERVAL = 0.01
"""Seconds one read of the port may block; the driver's deadline is checked between reads."""
MAX_LINE = 512
"""Longest answer line accepted (the longest real answer, ``g``, is under 100 bytes)."""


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


class Khepera3:
    """Driver for one Khepera III over its ASCII protocol.

    Args:
        port: a port name or URL for :func:`serial.serial_for_url`, or an open
            serial object (the driver then does not close it, but still stops
            the robot when it leaves).
        baudrate: bits per second when the driver opens the port (8N1).
        timeout: seconds within which every call answers or raises
            :class:`LinkTimeout`, retries included.
        retries: extra attempts for idempotent commands after a failed one.
        deadman: seconds without a motion command after which the motors are
            stopped; ``None`` turns the dead-man off.
        clock: time source for deadlines and the dead-man; real time by
            default, the link's virtual clock in mock mode.
        profile: firmware unit profile; read from the robot (``B``) on first use
            when not given.
        geometry: wheel radius and axle track used by :meth:`set_velocity`.
        name: robot name used in messages (defaults to the port name).
    """

    _closed = True  # until __init__ finishes, close() has nothing to undo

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
    ) -> None:
        if not timeout > 0:
            raise ValueError(f"timeout must be > 0 s, got {timeout!r}")
        if retries < 0:
            raise ValueError(f"retries must be >= 0, got {retries!r}")
        if deadman is not None and not deadman > 0:
            raise ValueError(f"deadman must be > 0 s or None, got {deadman!r}")
        self.timeout = float(timeout)
        self.retries = int(retries)
        self.deadman = deadman
        self.geometry = geometry
        self._clock = clock or RealClock()
        self._profile = profile
        self._lock = threading.RLock()
        self._buffer = bytearray()
        if isinstance(port, str):
            self.name = name or port
            try:
                self._port = serial.serial_for_url(port, baudrate=baudrate, timeout=POLL_INTERVAL)
            except (serial.SerialException, OSError, ValueError) as error:
                raise LinkClosed(f"{self.name}: cannot open port {port!r}: {error}") from error
            self._owns_port = True
        else:
            self.name = name or str(getattr(port, "name", None) or getattr(port, "port", None) or port)
            self._port = port
            self._owns_port = False
            try:
                self._port.timeout = POLL_INTERVAL
            except (serial.SerialException, ValueError, OSError) as error:
                raise LinkClosed(f"{self.name}: cannot configure the port: {error}") from error
        self.setpoint = p.WheelPair(0, 0)
        """The last speed set-point the robot acknowledged (raw units)."""
        self.deadman_stops = 0
        """How many times the dead-man stopped the motors."""
        self._last_motion = self._clock.now()
        self._moving = False
        self._deadman_timer: Timer | None = None
        self._closed = False
        if deadman is not None:
            period = min(0.05, deadman / 3.0)
            self._deadman_timer = self._clock.every(period, self._deadman_tick, f"khepera dead-man for {self.name}")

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
            if self._owns_port:
                try:
                    self._port.close()
                except (serial.SerialException, OSError) as error:
                    log.warning("%s: error while closing the port: %s", self.name, error)

    # ------------------------------------------------------------------ transport

    def _transaction(self, command: bytes, parse: Callable[[bytes], T], *, idempotent: bool) -> T:
        """Send ``command``, read one answer line and parse it, within :attr:`timeout`."""
        letter = command[:1].decode("ascii")
        attempts = self.retries + 1 if idempotent else 1
        with self._lock:
            if self._closed:
                raise LinkClosed(f"{self.name}: the driver is closed (command {letter!r})")
            start = self._clock.now()
            overall = start + self.timeout
            last_error: KheperaError | None = None
            for attempt in range(attempts):
                now = self._clock.now()
                if now >= overall:
                    break
                deadline = min(overall, now + self.timeout / attempts)
                try:
                    self._discard_input()
                    self._write(command)
                    line = self._read_line(deadline, letter)
                    return parse(line)
                except (ProtocolError, LinkTimeout) as error:
                    last_error = error
                    log.debug("%s: attempt %d of %r failed: %s", self.name, attempt + 1, command, error)
            if isinstance(last_error, ProtocolError):
                raise ProtocolError(
                    f"{self.name}: no valid answer to {command!r} after {attempts} attempt(s); last: {last_error}",
                    last_error.received,
                ) from last_error
            raise LinkTimeout(
                f"{self.name}: no answer to {command!r} within {self.timeout:g} s "
                f"({attempts} attempt(s)); expected a line starting with {letter.lower()!r}"
            ) from last_error

    def _discard_input(self) -> None:
        self._buffer.clear()
        try:
            if self._port.in_waiting:
                self._port.reset_input_buffer()
        except (serial.SerialException, OSError) as error:
            raise LinkClosed(f"{self.name}: link lost: {error}") from error

    def _write(self, data: bytes) -> None:
        try:
            self._port.write(data)
        except serial.SerialTimeoutException as error:
            raise LinkTimeout(f"{self.name}: write of {data!r} timed out") from error
        except (serial.SerialException, OSError, AttributeError, TypeError) as error:
            raise LinkClosed(f"{self.name}: link lost while sending {data!r}: {error}") from error

    def _read_line(self, deadline: float, letter: str) -> bytes:
        """Read up to the next line end (``\\r`` or ``\\n``), skipping empty lines."""
        while True:
            for index, byte in enumerate(self._buffer):
                if byte in (0x0D, 0x0A):
                    line = bytes(self._buffer[:index])
                    del self._buffer[: index + 1]
                    if line:
                        return line
                    break
            else:
                if len(self._buffer) > MAX_LINE:
                    garbage = bytes(self._buffer)
                    self._buffer.clear()
                    raise ProtocolError(f"{self.name}: answer to {letter!r} has no line end", garbage[:80])
                if self._clock.now() >= deadline:
                    raise LinkTimeout(f"{self.name}: answer to {letter!r} did not arrive in time")
                try:
                    waiting = self._port.in_waiting
                    chunk = self._port.read(waiting if waiting > 0 else 1)
                except (serial.SerialException, OSError, AttributeError, TypeError) as error:
                    raise LinkClosed(f"{self.name}: link lost while waiting for {letter!r}: {error}") from error
                self._buffer += chunk
                continue
            # an empty line was consumed: look again
            continue

    def _ack(self, command: bytes, *, idempotent: bool) -> None:
        letter = command[:1].decode("ascii")
        self._transaction(command, lambda line: p.parse_ack(line, letter), idempotent=idempotent)

    # ------------------------------------------------------------------ dead-man

    def _deadman_tick(self) -> None:
        if self._closed or not self._moving or self.deadman is None:
            return
        if self._clock.now() - self._last_motion < self.deadman:
            return
        if not self._lock.acquire(blocking=False):
            return  # a command is in flight; the next tick looks again
        try:
            if not self._moving or self._closed:
                return
            log.warning("%s: dead-man: no motion command for %.3g s, stopping the motors", self.name, self.deadman)
            self.deadman_stops += 1
            self._send_speed(0, 0)
        except KheperaError as error:
            log.error("%s: dead-man could not stop the motors: %s", self.name, error)
        finally:
            self._lock.release()

    # ------------------------------------------------------------------ motion

    def _send_speed(self, left: int, right: int) -> None:
        command = p.encode_set_speed(left, right)
        self._ack(command, idempotent=True)  # an absolute set-point: re-sending the same one is safe
        self.setpoint = p.WheelPair(left, right)
        self._last_motion = self._clock.now()
        self._moving = left != 0 or right != 0

    def set_speed(self, left: int, right: int) -> None:
        """Regulated wheel speed set-points in raw speed units (|value| <= 43000)."""
        p.encode_set_speed(left, right)  # range check before taking the lock
        with self._lock:
            self._send_speed(left, right)

    def set_velocity(self, v: float, omega: float) -> p.WheelPair:
        """Drive at ``v`` m/s and ``omega`` rad/s, saturated to the wheel limits.

        Returns the raw set-points sent. The turn is kept when a wheel
        saturates (see :func:`khepera.units.saturate`).
        """
        raw = velocity_to_raw(v, omega, self.profile, self.geometry)
        self.set_speed(raw.left, raw.right)
        return raw

    def set_open_loop(self, left: int, right: int) -> None:
        """Open-loop (PWM) set-points, |value| <= 48000 (``L``)."""
        command = p.encode_open_loop(left, right)
        with self._lock:
            self._ack(command, idempotent=True)
            self._last_motion = self._clock.now()
            self._moving = left != 0 or right != 0

    def move_to(self, left: int, right: int, *, profile: bool = True) -> None:
        """Position move of each wheel to an absolute encoder target in pulses.

        ``profile`` selects the trapezoidal move (``F``) or the direct one (``P``).
        Not retried: a lost acknowledgement raises and the caller reads the
        encoders to see where the robot is. Position moves end by themselves,
        so the dead-man does not cut them.
        """
        command = p.encode_move_profile(left, right) if profile else p.encode_move_direct(left, right)
        with self._lock:
            self._ack(command, idempotent=False)
            self._moving = False

    def stop(self) -> None:
        """Set both wheel speeds to zero."""
        with self._lock:
            self._send_speed(0, 0)

    def braitenberg(self, mode: int) -> None:
        """Start (0 IR, 1 US) or stop (2) the firmware's own obstacle avoidance (``A``)."""
        self._ack(p.encode_braitenberg(mode), idempotent=False)

    # ------------------------------------------------------------------ reads

    def version(self) -> p.Version:
        """Firmware version and revision (``B``)."""
        return self._transaction(p.encode_version(), p.parse_version, idempotent=True)

    @property
    def profile(self) -> FirmwareProfile:
        """The unit profile of this robot's firmware (read once with ``B``)."""
        if self._profile is None:
            self._profile = profile_for_version(self.version().version)
        return self._profile

    def read_speed(self) -> p.WheelPair:
        """Measured wheel speeds in raw speed units (``E``)."""
        return self._transaction(p.encode_read_speed(), lambda line: p.parse_wheel_pair(line, "E"), idempotent=True)

    def read_velocity(self) -> tuple[float, float]:
        """Measured (v m/s, omega rad/s) from the wheel speeds."""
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
        """All six battery readings (``V,0`` … ``V,5``)."""
        return Battery(*(self.battery_reading(name) for name in p.BATTERY_SELECTORS))

    def raw_command(self, line: str) -> bytes:
        """Send one raw command line (no line end) and return the answer line, for diagnostics.

        Not retried and not parsed: the caller sees exactly what the robot said.
        Use the typed methods for anything that moves the robot.
        """
        command = line.encode("ascii") + p.LINE_END
        if not line or not line[0].isalpha():
            raise ValueError(f"a command starts with its letter, got {line!r}")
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
        self._ack(p.encode_reset_motors(), idempotent=False)
        self._moving = False
        self.setpoint = p.WheelPair(0, 0)

    def reset_timestamp(self) -> None:
        """Reset the relative timestamp of IR readings (``Z``)."""
        self._ack(p.encode_reset_timestamp(), idempotent=False)

    def __repr__(self) -> str:
        state = "closed" if self._closed else "open"
        return f"Khepera3({self.name!r}, {state})"


__all__ = ["Battery", "Khepera3"]
