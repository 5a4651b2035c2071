"""The emulator's two parser rule sets: how the bytes of a command line become a command. Pure, no I/O.

``strict`` (the default) accepts only the forms that mean the same on every server whose
parsing is known, and answers ``$`` to the rest, so that a client tested on it works on any
robot. ``kh3server`` reproduces how K-Team's ``kh3server`` (the KoreBot II's serial server)
reads the same bytes, so that a user can see what a KoreBot robot would do with them.
What the dsPIC's native firmware does with forms outside the manual's examples is
UNCONFIRMED; ``strict`` rejects them for that reason. Sources: docs/protocol.md §2.1 and §5.1.

Each rule set has two parts: a *framer*, which cuts the byte stream into command lines
(where a line ends depends on the port's ``icrnl`` input flag), and a *parser*, which turns
one line into a :class:`Command` or ``None`` (answer ``$``).
"""

from __future__ import annotations

import re
from typing import NamedTuple

RULE_SETS = ("strict", "kh3server")
"""The parser rule sets, by the name ``khepera-sim --parser`` and ``kh3sim://…?parser=`` take."""

MAX_LINE = 82
"""Longest command line, characters: kh3server's ``readLine`` reads at most 82 (``LineLength - 1``)."""
ARG_BUFFER = 10
"""kh3server copies each argument into a 10-byte buffer (9 characters and the terminating NUL)."""
MAX_ARGS = 4
"""kh3server reads at most 4 arguments; more are ignored."""
INT32 = (-(2**31), 2**31 - 1)

_LINE_END = re.compile(rb"[\r\n]")
_PRINTABLE = re.compile(rb"[\x21-\x7e]+")
_SIGNED = re.compile(r"-?[0-9]+")
_UNSIGNED = re.compile(r"[0-9]+")
_SPACE = b" \t\n\v\f\r"


class Command(NamedTuple):
    """One parsed command line.

    Attributes:
        letter: the command character (any byte, as a one-character ``latin-1`` string).
        args: the argument values. ``strict``: exactly those of the line. ``kh3server``: its
            four argument buffers, read the way the command's handler reads them (a buffer the
            line did not fill still holds what an earlier line left there).
        argc: how many arguments the line carried (kh3server's ``narg``; see
            :class:`Kh3serverParser` for a line of at most two characters).
    """

    letter: str
    args: tuple[int, ...]
    argc: int


# --------------------------------------------------------------------------- strict


class _Field(NamedTuple):
    prefixes: str
    """Width prefixes the field must start with (one of them); empty: a bare 8-bit field."""
    lo: int
    hi: int


_L32 = _Field("l", *INT32)
_D16 = _Field("d", -(2**15), 2**15 - 1)

STRICT_GRAMMAR: dict[str, tuple[_Field, ...]] = {
    "A": (_Field("", 0, 2),),
    "B": (),
    "C": (_Field("", 0, 6), _Field("d", 0, 0xFFFF)),
    "D": (_L32, _L32),
    "E": (),
    "F": (_L32, _L32),
    "G": (_Field("", 1, 5),),
    "H": (_Field("d", 0, 1), _D16, _D16, _D16),
    "I": (_L32, _L32),
    "J": (_Field("ld", 0, 48000), _Field("ld", 0, INT32[1])),
    "K": (_Field("", 0, 255), _Field("", 0, 255)),
    "L": (_L32, _L32),
    "M": (),
    "N": (),
    "O": (),
    "P": (_L32, _L32),
    "R": (),
    "V": (_Field("", 0, 5),),
    "Z": (),
}
"""What ``strict`` accepts: per command, its arguments' width prefix and range.

The prefixes are the manual's (``l`` 32-bit, ``d`` 16-bit, none for 8-bit); ``J``'s widths
are UNCONFIRMED, so either prefix is taken. A field is at most 9 characters (kh3server's
argument buffer), so a 32-bit argument spans -9999999 … 99999999 here.
"""


def parse_strict(line: bytes) -> Command | None:
    """Parse one line under the ``strict`` rule set; ``None`` means the firmware answers ``$``.

    Accepted: an upper-case letter alone, or followed by ``,``-separated fields of the
    command's grammar (:data:`STRICT_GRAMMAR`): the manual's width prefix, then an optional
    ``-`` (prefixed fields only) and decimal digits. Refused, because kh3server reads them
    differently from the manual's meaning or the native firmware is UNCONFIRMED: a missing
    or wrong prefix, a sign on an 8-bit field, a decimal point, an exponent, ``+``, spaces,
    empty fields (a trailing comma), a field over 9 characters, a line over
    :data:`MAX_LINE` characters, control characters, the wrong number of arguments, a
    value out of range, commands kh3server alone has (``X``).
    """
    if len(line) > MAX_LINE or not _PRINTABLE.fullmatch(line):
        return None
    text = line.decode("ascii")
    letter, rest = text[0], text[1:]
    grammar = STRICT_GRAMMAR.get(letter)
    if grammar is None or (rest and rest[0] != ","):
        return None
    fields = rest[1:].split(",") if rest else []
    if len(fields) != len(grammar):
        return None
    values = []
    for field, spec in zip(fields, grammar, strict=True):
        value = _strict_value(field, spec)
        if value is None:
            return None
        values.append(value)
    return Command(letter, tuple(values), len(values))


def _strict_value(field: str, spec: _Field) -> int | None:
    if len(field) > ARG_BUFFER - 1:
        return None
    if spec.prefixes:
        if not field or field[0] not in spec.prefixes or not _SIGNED.fullmatch(field[1:]):
            return None
        value = int(field[1:])
    else:
        if not _UNSIGNED.fullmatch(field):
            return None
        value = int(field)
    return value if spec.lo <= value <= spec.hi else None


# --------------------------------------------------------------------------- kh3server

KH3SERVER_STRIPPED: dict[str, tuple[int, ...]] = {
    "C": (1,),
    "D": (0, 1),
    "F": (0, 1),
    "H": (0, 1, 2, 3),
    "I": (0, 1),
    "J": (0, 1),
    "L": (0, 1),
    "P": (0, 1),
}
"""The arguments whose first character kh3server overwrites with a space ("remove 32 bit
indicator") before ``atol``/``atoi``; the other commands' arguments are read as they are."""

_FRAME = 128
"""Bytes of the modelled argument area: the 4 × 10-byte buffers and room for the longest
argument a 82-character line can hold to run past them (kh3server's ``strcpy`` does)."""


class Kh3serverParser:
    """kh3server's ``process_command`` and ``getArgs``, byte for byte.

    The letter is the line's first byte; the character after it is skipped whatever it is;
    the arguments are the rest split with ``strtok(",")`` (empty fields vanish, at most
    :data:`MAX_ARGS`), each ``strcpy``-ed into a 10-byte buffer of one contiguous area, so a
    longer argument runs into the next buffer and is cut where the next one starts (derived
    from the C). The handler then overwrites the first character of its prefixed arguments
    (:data:`KH3SERVER_STRIPPED`) with a space and reads each buffer with ``atol`` (glibc:
    leading white space, a sign, digits, the rest ignored, saturated to 32 bits). A NUL byte
    ends the line as a C string.

    The argument area and ``narg`` live in ``process_command``'s stack frame, which
    kh3server's main loop re-enters at the same place for every line: a line with fewer
    arguments than its command reads, or of at most two characters (``narg`` is then not
    set at all), sees what the previous line left. That is undefined behaviour in C; the
    model keeps the previous line's values, which is what that stack holds (derived).
    """

    def __init__(self) -> None:
        self._frame = bytearray(_FRAME)
        self._count = 0

    def parse(self, line: bytes) -> Command:
        """Parse one line (without its line end, at most :data:`MAX_LINE` bytes)."""
        if not line:
            raise ValueError("kh3server does not process an empty line")
        text = line.split(b"\0", 1)[0]
        if len(text) > 2:
            self._count = 0
            for token in text[2:].split(b","):
                if not token:
                    continue  # strtok skips empty fields
                start = ARG_BUFFER * self._count
                end = min(start + len(token) + 1, _FRAME)
                self._frame[start:end] = (token + b"\0")[: end - start]
                self._count += 1
                if self._count == MAX_ARGS:
                    break
        letter = chr(line[0])
        for index in KH3SERVER_STRIPPED.get(letter, ()):
            self._frame[ARG_BUFFER * index] = 0x20
        values = tuple(_atol(self._frame, ARG_BUFFER * index) for index in range(MAX_ARGS))
        return Command(letter, values, self._count)


def _atol(buffer: bytearray, start: int) -> int:
    """glibc ``atol`` of the C string at ``buffer[start:]`` with a 32-bit ``long`` (the KoreBot's ARM)."""
    end = buffer.find(0, start)
    text = bytes(buffer[start : len(buffer) if end < 0 else end]).lstrip(_SPACE)
    sign = 1
    if text[:1] in (b"+", b"-"):
        sign = -1 if text[:1] == b"-" else 1
        text = text[1:]
    digits = 0
    while digits < len(text) and 0x30 <= text[digits] <= 0x39:
        digits += 1
    value = sign * int(text[:digits]) if digits else 0
    return max(INT32[0], min(INT32[1], value))


def wrap(value: int, bits: int, *, signed: bool) -> int:
    """``value`` cast to a C integer of ``bits`` bits (two's complement), as kh3server's ``short``/``char``."""
    value &= (1 << bits) - 1
    return value - (1 << bits) if signed and value >> (bits - 1) else value


# --------------------------------------------------------------------------- framing


class StrictFramer:
    """Cuts host bytes into command lines under ``strict``.

    A line ends at ``\\n``, and at ``\\r`` too when the port translates CR to LF (``icrnl``,
    as on a freshly opened tty). Without ``icrnl`` a ``\\r`` just before the ``\\n`` is
    dropped, and any other ``\\r`` stays in the line, which is then refused. Empty lines are
    skipped. At most :data:`MAX_LINE` + 1 bytes of a line are kept: a longer line is refused.
    """

    def __init__(self, *, icrnl: bool = True) -> None:
        self.icrnl = icrnl
        self._line = bytearray()

    @property
    def buffered(self) -> int:
        """Bytes of an unfinished line held, at most :data:`MAX_LINE` + 1."""
        return len(self._line)

    def push(self, data: bytes, start: int = 0) -> tuple[int, bytes | None]:
        """Take ``data[start:]`` up to the end of the first complete line.

        Returns the index just after the bytes taken and the line (``None`` when ``data``
        ended first; then all of it was taken).
        """
        position = start
        for match in _LINE_END.finditer(data, start):
            end = match.start()
            if data[end] == 0x0D and not self.icrnl:
                continue
            self._keep(data, position, end)
            position = end + 1
            line = bytes(self._line)
            self._line.clear()
            if not self.icrnl and line.endswith(b"\r"):
                line = line[:-1]
            if line:
                return position, line
        self._keep(data, position, len(data))
        return len(data), None

    def _keep(self, data: bytes, start: int, end: int) -> None:
        room = MAX_LINE + 1 - len(self._line)
        if room > 0:
            self._line += data[start : min(end, start + room)]


class TtyFramer:
    """Cuts host bytes into command lines the way kh3server reads them.

    kh3server reads a canonical tty (``ICANON``) and leaves its input flags as it found
    them: a line reaches the program at ``\\n``, or at ``\\r`` when the port translates CR
    (``icrnl``: set on a freshly opened tty, off on a port another program left raw). Its
    ``readLine`` then takes bytes up to the first ``\\r`` or ``\\n``, at most
    :data:`MAX_LINE`; an empty result is no command (and no answer). Whatever follows the
    command in the tty line is discarded by the ``tcflush`` before the answer. So without
    ``icrnl`` a bare ``\\r`` never ends a command, and ``\\r\\n`` works either way.

    Not modelled: the tty's editing characters (ERASE 0x7f, KILL 0x15, EOF 0x04), ``IXON``
    flow control (0x11/0x13 on a fresh tty) and the 4095-byte canonical line limit, which
    change nothing in the first 82 bytes of a line that ends.
    """

    def __init__(self, *, icrnl: bool = True) -> None:
        self.icrnl = icrnl
        self._segment = bytearray()
        self._done = False

    @property
    def buffered(self) -> int:
        """Bytes of an unfinished command held, at most :data:`MAX_LINE`."""
        return len(self._segment)

    def push(self, data: bytes, start: int = 0) -> tuple[int, bytes | None]:
        """Take ``data[start:]`` up to the end of the first complete command (see :meth:`StrictFramer.push`)."""
        position = start
        for match in _LINE_END.finditer(data, start):
            end = match.start()
            self._keep(data, position, end)
            position = end + 1
            if data[end] == 0x0A or self.icrnl:  # the tty line is complete
                line = bytes(self._segment)
                self._segment.clear()
                self._done = False
                if line:
                    return position, line
            elif self._segment:
                self._done = True  # readLine stopped at this \r; the rest of the tty line is flushed
        self._keep(data, position, len(data))
        return len(data), None

    def _keep(self, data: bytes, start: int, end: int) -> None:
        if self._done:
            return
        room = MAX_LINE - len(self._segment)
        self._segment += data[start : min(end, start + room)]
        if len(self._segment) >= MAX_LINE:
            self._done = True


def framer_for(rules: str, *, icrnl: bool) -> StrictFramer | TtyFramer:
    """The framer of rule set ``rules`` on a port with (``icrnl=True``) or without CR translation."""
    check_rules(rules)
    return TtyFramer(icrnl=icrnl) if rules == "kh3server" else StrictFramer(icrnl=icrnl)


def check_rules(rules: str) -> str:
    """``rules`` if it names a rule set; :class:`ValueError` naming the choices otherwise."""
    if rules not in RULE_SETS:
        raise ValueError(f"parser must be one of {', '.join(RULE_SETS)}, got {rules!r}")
    return rules
