"""Khepera III ASCII protocol: commands to bytes, answers to typed values. Pure, no I/O.

A command is one upper-case letter, then comma-separated arguments, each written
with the width prefix the K-Team manual uses: ``l`` for 32-bit values, ``d`` for
16-bit values, nothing for 8-bit values (``D,l20000,l20000``, ``C,0,d3``,
``G,3``). The answer starts with the same letter in lower case, followed by
comma-separated decimal values, and ends in ``\\r\\n`` (``\\r`` or ``\\n`` alone are
accepted too). ``$`` means the firmware rejected the command. Encoded commands end in
:data:`LINE_END` (``\\n``: the one line end every server reads, docs/protocol.md §1).

Encoders check every argument's range and raise :class:`ValueError` naming the
value and the range before anything could be sent. Parsers raise
:class:`~khepera.errors.ProtocolError` (showing the bytes) for anything that is
not a well-formed answer to the command, and
:class:`~khepera.errors.CommandRejected` for ``$``.

Sources for every command: docs/protocol.md §2.
"""

from __future__ import annotations

from typing import NamedTuple

from .errors import CommandRejected, ProtocolError

LINE_END = b"\n"
"""What ends an encoded command. ``\\n`` ends a line on every server: kh3server reads a canonical
tty, where ``\\r`` alone ends a line only if the port translates CR to LF (``ICRNL``), which a
port left raw does not (docs/protocol.md §1)."""

REJECTED = "$"

INT32 = (-(2**31), 2**31 - 1)
INT16 = (-(2**15), 2**15 - 1)
UINT32 = (0, 2**32 - 1)
UINT16 = (0, 2**16 - 1)
UINT8 = (0, 255)
MAGNITUDE15 = (-(2**15 - 1), 2**15 - 1)
"""A sign-magnitude 16-bit word as kh3server prints it (bit 15 is the sign): the battery's first field."""
MAX_FIELD = 11
"""Longest numeric answer field accepted (``-2147483648``); longer is garbage, not a number."""

SPEED_LIMIT_REGULATED = 43000
"""Largest speed set-point (raw units) for ``D``, the regulated speed mode."""
SPEED_LIMIT_OPEN_LOOP = 48000
"""Largest open-loop set-point (raw units) for ``L``."""

IR_SENSOR_NAMES = (
    "back_left",
    "left_90",
    "left_45",
    "front_left",
    "front_right",
    "right_45",
    "right_90",
    "back_right",
    "back",
    "ground_right",
    "ground_left",
)
"""The 11 IR sensors in the order of the manual's ``N``/``O`` answers."""

ULTRASOUND_SENSOR_NAMES = ("left", "front_left", "front", "front_right", "right")
"""US1..US5 in order: 90°, 45°, 0°, -45°, -90° from the robot's heading."""

BATTERY_SELECTORS = {
    "voltage": 0,
    "current": 1,
    "average_current": 2,
    "remaining_capacity": 3,
    "temperature": 4,
    "relative_capacity": 5,
}
"""Argument of ``V`` for each battery reading."""


class WheelPair(NamedTuple):
    """A value per wheel, in raw firmware units (speed units or encoder pulses)."""

    left: int
    right: int


class Version(NamedTuple):
    """Answer to ``B``: firmware version and revision."""

    version: int
    revision: int


class InfraRed(NamedTuple):
    """Answer to ``N`` (proximity) or ``O`` (ambient): 11 raw readings and the timestamp.

    Values are raw sensor counts (10-bit per the manual, up to ~4095 seen in
    K-Team code). The timestamp is the firmware's relative timestamp (unit
    UNCONFIRMED; the emulator counts milliseconds since ``Z``).
    """

    back_left: int
    left_90: int
    left_45: int
    front_left: int
    front_right: int
    right_45: int
    right_90: int
    back_right: int
    back: int
    ground_right: int
    ground_left: int
    timestamp: int


class Echo(NamedTuple):
    """One ultrasonic echo: distance in cm, amplitude and time in raw units."""

    distance_cm: int
    amplitude: int
    time: int


class Ultrasound(NamedTuple):
    """Answer to ``G``: the echoes actually received, and the noise level."""

    sensor: int
    echoes: tuple[Echo, ...]
    noise: int


class BatteryValue(NamedTuple):
    """Answer to ``V``: the decoded value and the raw fields it came from.

    Two-field answers are an integer part and a fraction in units of 1e-4
    (Khepera III Toolbox decoding); a leading ``-`` on the first field makes the
    whole value negative (``v,-0,1500`` is -0.15).
    """

    selector: int
    value: float
    raw: tuple[int, ...]


# ---------------------------------------------------------------------------
# encoding


def _check(name: str, value: int, bounds: tuple[int, int]) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise TypeError(f"{name} must be an int, got {value!r}")
    lo, hi = bounds
    if not lo <= value <= hi:
        raise ValueError(f"{name}={value} is outside the firmware's range [{lo}, {hi}]")
    return value


def _command(letter: str, *fields: str) -> bytes:
    return (",".join((letter, *fields))).encode("ascii") + LINE_END


def encode_braitenberg(mode: int) -> bytes:
    """``A``: 0 IR Braitenberg, 1 US Braitenberg, 2 stop the Braitenberg mode."""
    return _command("A", str(_check("mode", mode, (0, 2))))


def encode_version() -> bytes:
    """``B``: read firmware version and revision."""
    return _command("B")


def encode_configure(index: int, value: int) -> bytes:
    """``C``: write entry ``index`` (0-6) of the firmware configuration array."""
    return _command("C", str(_check("index", index, (0, 6))), f"d{_check('value', value, UINT16)}")


def encode_set_speed(left: int, right: int) -> bytes:
    """``D``: regulated speed set-points in raw speed units (|value| <= 43000)."""
    limit = (-SPEED_LIMIT_REGULATED, SPEED_LIMIT_REGULATED)
    return _command("D", f"l{_check('left speed', left, limit)}", f"l{_check('right speed', right, limit)}")


def encode_read_speed() -> bytes:
    """``E``: read the measured wheel speeds."""
    return _command("E")


def encode_move_profile(left: int, right: int) -> bytes:
    """``F``: position move with trapezoidal profile to absolute targets in pulses."""
    return _command("F", f"l{_check('left target', left, INT32)}", f"l{_check('right target', right, INT32)}")


def encode_ultrasound(sensor: int) -> bytes:
    """``G``: one measurement of ultrasonic sensor 1-5."""
    return _command("G", str(_check("ultrasound sensor", sensor, (1, 5))))


def encode_pid(kind: int, kp: int, ki: int, kd: int) -> bytes:
    """``H``: PID gains; ``kind`` 0 = speed PID, 1 = position PID."""
    return _command(
        "H",
        f"d{_check('PID kind', kind, (0, 1))}",
        f"d{_check('Kp', kp, INT16)}",
        f"d{_check('Ki', ki, INT16)}",
        f"d{_check('Kd', kd, INT16)}",
    )


def encode_set_position(left: int, right: int) -> bytes:
    """``I``: load the encoder position counters (pulses)."""
    return _command("I", f"l{_check('left position', left, INT32)}", f"l{_check('right position', right, INT32)}")


def encode_speed_profile(max_speed: int, acceleration: int) -> bytes:
    """``J``: speed profile of ``F`` moves (widths UNCONFIRMED; sent as 32-bit)."""
    return _command(
        "J",
        f"l{_check('max speed', max_speed, (0, SPEED_LIMIT_OPEN_LOOP))}",
        f"l{_check('acceleration', acceleration, (0, INT32[1]))}",
    )


def encode_led(index: int, state: int) -> bytes:
    """``K``: set LED ``index`` to ``state`` (numbering UNCONFIRMED)."""
    return _command("K", str(_check("LED index", index, UINT8)), str(_check("LED state", state, UINT8)))


def encode_open_loop(left: int, right: int) -> bytes:
    """``L``: open-loop (PWM) set-points, |value| <= 48000."""
    limit = (-SPEED_LIMIT_OPEN_LOOP, SPEED_LIMIT_OPEN_LOOP)
    return _command("L", f"l{_check('left open-loop', left, limit)}", f"l{_check('right open-loop', right, limit)}")


def encode_reset_motors() -> bytes:
    """``M``: re-initialise both motor controllers."""
    return _command("M")


def encode_proximity() -> bytes:
    """``N``: read the 11 IR proximity sensors."""
    return _command("N")


def encode_ambient() -> bytes:
    """``O``: read the 11 IR ambient-light sensors."""
    return _command("O")


def encode_move_direct(left: int, right: int) -> bytes:
    """``P``: position move without acceleration profile, absolute pulses."""
    return _command("P", f"l{_check('left target', left, INT32)}", f"l{_check('right target', right, INT32)}")


def encode_read_position() -> bytes:
    """``R``: read the encoder positions (pulses)."""
    return _command("R")


def encode_battery(selector: int) -> bytes:
    """``V``: battery reading 0-5 (see :data:`BATTERY_SELECTORS`)."""
    return _command("V", str(_check("battery selector", selector, (0, 5))))


def encode_reset_timestamp() -> bytes:
    """``Z``: reset the relative timestamp."""
    return _command("Z")


# ---------------------------------------------------------------------------
# decoding


def split_answer(line: bytes, command: str) -> list[str]:
    """Check that ``line`` answers ``command`` and return its fields after the letter.

    ``line`` may carry its line end. Raises :class:`CommandRejected` on ``$`` and
    :class:`ProtocolError` for anything else that is not ``<letter>[,field]*``.
    """
    text_bytes = line.rstrip(b"\r\n")
    try:
        text = text_bytes.decode("ascii")
    except UnicodeDecodeError:
        raise ProtocolError(f"answer to {command!r} is not ASCII", line) from None
    if text == REJECTED:
        raise CommandRejected(f"the firmware rejected command {command!r} (answered '$')")
    expected = command.lower()
    fields = text.split(",")
    if fields[0] != expected:
        raise ProtocolError(f"expected an answer starting with {expected!r} to command {command!r}", line)
    return fields[1:]


def _ints(
    fields: list[str], command: str, line: bytes, counts: tuple[int, ...], bounds: tuple[tuple[int, int], ...]
) -> list[int]:
    """The decimal fields of an answer, each within its firmware range (``bounds`` per field, the last repeats)."""
    if len(fields) not in counts:
        wanted = " or ".join(str(c) for c in counts)
        raise ProtocolError(f"answer to {command!r} should have {wanted} values, has {len(fields)}", line)
    values = []
    for index, field in enumerate(fields):
        body = field[1:] if field[:1] == "-" else field
        if not body.isdigit() or not body.isascii():
            raise ProtocolError(f"non-numeric field {field!r} in answer to {command!r}", line)
        if len(field) > MAX_FIELD:
            raise ProtocolError(f"field {index + 1} of the answer to {command!r} has {len(field)} digits", line)
        value = int(field)
        lo, hi = bounds[min(index, len(bounds) - 1)]
        if not lo <= value <= hi:
            raise ProtocolError(
                f"field {index + 1} of the answer to {command!r} is {value}, outside the firmware's range [{lo}, {hi}]",
                line,
            )
        values.append(value)
    return values


def parse_ack(line: bytes, command: str) -> None:
    """Parse the bare acknowledgement of a command that returns no values (``d``, ``c`` …)."""
    _ints(split_answer(line, command), command, line, (0,), ())


def parse_version(line: bytes) -> Version:
    """Parse ``b,<version>,<revision>`` (16-bit words, libkorebot)."""
    return Version(*_ints(split_answer(line, "B"), "B", line, (2,), (UINT16,)))


def parse_wheel_pair(line: bytes, command: str) -> WheelPair:
    """Parse ``e,<left>,<right>`` or ``r,<left>,<right>`` (32-bit motor-controller registers)."""
    return WheelPair(*_ints(split_answer(line, command), command, line, (2,), (INT32,)))


def parse_infrared(line: bytes, command: str) -> InfraRed:
    """Parse an ``n`` or ``o`` answer: 11 sensors (16-bit) then the timestamp (32-bit)."""
    bounds = (UINT16,) * len(IR_SENSOR_NAMES) + (UINT32,)
    return InfraRed(*_ints(split_answer(line, command), command, line, (12,), bounds))


def parse_ultrasound(line: bytes, sensor: int) -> Ultrasound:
    """Parse ``g,<count>,<d1>,<a1>,<t1>,…,<d5>,<a5>,<t5>,<noise>`` (17 values).

    Widths as libkorebot's frame: 16-bit count, distance, amplitude and noise, 32-bit time.
    """
    bounds = ((0, 5), *((UINT16, UINT16, UINT32) * 5), UINT16)
    values = _ints(split_answer(line, "G"), "G", line, (17,), bounds)
    count = values[0]
    echoes = tuple(Echo(*values[1 + 3 * i : 4 + 3 * i]) for i in range(count))
    return Ultrasound(sensor, echoes, values[16])


def parse_battery(line: bytes, selector: int) -> BatteryValue:
    """Parse ``v,<a>,<b>`` (sign-magnitude integer and 1e-4 fraction) or ``v,<a>`` (16-bit)."""
    fields = split_answer(line, "V")
    bounds = (UINT16,) if len(fields) == 1 else (MAGNITUDE15, (0, 9999))
    raw = tuple(_ints(fields, "V", line, (1, 2), bounds))
    if len(raw) == 1:
        return BatteryValue(selector, float(raw[0]), raw)
    whole, fraction = raw
    negative = fields[0].startswith("-")
    value = abs(whole) + fraction * 1e-4
    return BatteryValue(selector, -value if negative else value, raw)
