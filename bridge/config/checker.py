"""Reading values out of parsed YAML, collecting every problem with its key path."""

from __future__ import annotations

import math
from collections.abc import Collection
from dataclasses import dataclass
from typing import Any

SHOWN_CHARS = 80
"""A wrong value is quoted in a problem up to this many characters."""


@dataclass(frozen=True)
class Bound:
    """The accepted range of a number: ``minimum`` to ``maximum`` inclusive, in ``unit``.

    ``minimum`` None means any number > 0. ``hint`` follows the problem of a value larger in size
    than ``maximum``: the likely unit slip ("seconds, not milliseconds", "radians, not degrees").
    ``slips``: the factors from the slipped units to ``unit`` (1e-3 for ms to s); when given, the
    hint follows only a value one of them brings into range (0.7 m is no millimetre slip).
    """

    minimum: float | None
    maximum: float
    unit: str = ""
    hint: str = ""
    slips: tuple[float, ...] = ()

    def slipped(self, value: float) -> bool:
        """Whether ``hint`` explains ``value``: larger in size than the maximum and, with ``slips``,
        in range once converted from a slipped unit."""
        if not self.hint or abs(value) <= self.maximum:
            return False
        return not self.slips or any(self.holds(value * factor) for factor in self.slips)

    def describe(self) -> str:
        """The range as a problem states it, e.g. ``a number from 0.001 to 10 (m)``."""
        unit = f" ({self.unit})" if self.unit else ""
        if self.minimum is None:
            return f"a number > 0 and <= {self.maximum:g}{unit}"
        return f"a number from {self.minimum:g} to {self.maximum:g}{unit}"

    def holds(self, value: float) -> bool:
        """Whether ``value`` lies in the range."""
        low = value > 0 if self.minimum is None else value >= self.minimum
        return low and value <= self.maximum


MILLISECONDS = ("seconds, not milliseconds", (1e-3,))
"""A :class:`Bound`'s hint and slips (``Bound(0.0, 1.0, "s", *MILLISECONDS)``): milliseconds for seconds."""
METRES = ("metres, not centimetres or millimetres", (1e-2, 1e-3))
MILLIMETRES = ("metres, not millimetres", (1e-3,))
DEGREES = ("radians, not degrees", (math.pi / 180,))
CENTIMETRES_PER_SECOND = ("metres per second, not cm/s", (1e-2,))
PERCENT = (1e-2,)
"""The slip of a share written as a percentage."""


def join(path: str, key: str) -> str:
    """The key path of ``key`` inside ``path`` (``""`` is the top level)."""
    return f"{path}.{key}" if path else key


def shown(value: Any) -> str:
    """``repr(value)``, shortened to :data:`SHOWN_CHARS` characters."""
    text = repr(value)
    return text if len(text) <= SHOWN_CHARS else text[: SHOWN_CHARS - 3] + "..."


class Checker:
    """Collects problems; each reader returns a placeholder of the right type when the value is wrong.

    A parser builds an object only when no problem was added while reading its values
    (compare :attr:`count` before and after), so placeholders never reach a constructor
    that would refuse them.
    """

    def __init__(self) -> None:
        self.problems: list[str] = []

    @property
    def count(self) -> int:
        """How many problems so far."""
        return len(self.problems)

    def problem(self, path: str, message: str) -> None:
        self.problems.append(f"{path or 'top level'}: {message}")

    def fail(self, path: str, expected: str, got: Any) -> None:
        self.problem(path, f"expected {expected}, got {shown(got)}")

    def mapping(
        self,
        value: Any,
        path: str,
        allowed: Collection[str],
        required: Collection[str] = (),
        what: str = "a mapping",
    ) -> dict[Any, Any]:
        """``value`` as a mapping whose keys are all ``allowed`` and include every ``required`` one."""
        if not isinstance(value, dict):
            self.fail(path, what, value)
            return {}
        for key in value:
            if key not in allowed:
                self.problem(join(path, str(key)), f"unknown key; expected one of {sorted(allowed)}")
        for key in sorted(set(required) - set(value)):
            self.problem(join(path, key), "missing (required)")
        return value

    def section(self, value: Any, path: str, allowed: Collection[str]) -> dict[Any, Any]:
        """An optional section: absent or empty (``controller:``) is an empty mapping."""
        return {} if value is None else self.mapping(value, path, allowed)

    def by_robot(self, value: Any, path: str, robot_ids: Collection[str]) -> dict[str, Any]:
        """A mapping robot id → value; an id written as an integer (``1:``) is the string ``"1"``."""
        if value is None:
            return {}
        if not isinstance(value, dict):
            self.fail(path, "a mapping robot id → value", value)
            return {}
        result: dict[str, Any] = {}
        for key, item in value.items():
            name = str(key) if isinstance(key, (str, int)) and not isinstance(key, bool) else None
            if name is None or name not in robot_ids:
                self.problem(join(path, str(key)), f"unknown robot id; expected one of {sorted(robot_ids)}")
            elif name in result:
                self.problem(join(path, name), "robot given twice (as a string and as an integer)")
            else:
                result[name] = item
        return result

    def number(self, value: Any, path: str, *, minimum: float | None = None, positive: bool = False) -> float:
        """A finite number (``minimum`` inclusive, or > 0 when ``positive``); NaN when wrong."""
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(path, "a finite number", value)
            return math.nan
        try:
            number = float(value)
        except OverflowError:
            number = math.inf
        if not math.isfinite(number):
            self.fail(path, "a finite number", value)
            return math.nan
        if positive and not number > 0:
            self.fail(path, "a number > 0", value)
        if minimum is not None and number < minimum:
            self.fail(path, f"a number >= {minimum}", value)
        return number

    def number_in(self, data: dict[Any, Any], key: str, path: str, **limits: Any) -> float:
        """``data[key]`` read by :meth:`number`; NaN without a second problem when it is missing."""
        return self.number(data[key], join(path, key), **limits) if key in data else math.nan

    def bounded(self, value: Any, path: str, bound: Bound) -> float:
        """A number within ``bound``; NaN when it is not a number."""
        before = self.count
        number = self.number(value, path)
        if self.count == before and not bound.holds(number):
            hint = f"; {bound.hint}" if bound.slipped(number) else ""
            self.problem(path, f"expected {bound.describe()}, got {shown(value)}{hint}")
        return number

    def integer(self, value: Any, path: str, minimum: int | None = None, maximum: int | None = None) -> int:
        """An integer within ``minimum`` and ``maximum`` (inclusive); 0 when wrong."""
        wrong = isinstance(value, bool) or not isinstance(value, int)
        if not wrong and ((minimum is not None and value < minimum) or (maximum is not None and value > maximum)):
            wrong = True
        if wrong:
            low = f" >= {minimum}" if minimum is not None else ""
            high = f"{' and' if low else ''} <= {maximum}" if maximum is not None else ""
            self.fail(path, f"an integer{low}{high}", value)
            return 0
        return int(value)

    def boolean(self, value: Any, path: str) -> bool:
        """``true`` or ``false`` (not a string that looks like one); False when wrong."""
        if not isinstance(value, bool):
            self.fail(path, "true or false", value)
            return False
        return value

    def point(self, value: Any, path: str, size: int = 2) -> tuple[float, ...]:
        """A list of ``size`` finite numbers; NaNs when wrong."""
        if not isinstance(value, (list, tuple)) or len(value) != size:
            self.fail(path, f"a list of {size} numbers", value)
            return (math.nan,) * size
        return tuple(self.number(v, f"{path}[{i}]") for i, v in enumerate(value))

    def items(self, value: Any, path: str, what: str) -> list[Any]:
        """An optional list (absent or empty is ``[]``)."""
        if value is None:
            return []
        if not isinstance(value, list):
            self.fail(path, what, value)
            return []
        return value

    def choice(self, value: Any, path: str, choices: tuple[str, ...]) -> str:
        """One of ``choices``; the first when wrong."""
        if not isinstance(value, str) or value not in choices:
            self.fail(path, f"one of {list(choices)}", value)
            return choices[0]
        return value
