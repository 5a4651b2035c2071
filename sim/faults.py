"""Fault injection for emulated robots, seeded and reproducible.

A :class:`FaultPlan` belongs to a robot and is read by every link to it. It may
be replaced while running (``world.robot("1").faults = FaultPlan(mute=True)``)
or scheduled with ``start``/``stop`` in world seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

from .errors import SimError

BLOCKED_CHOICES = ("", "left", "right", "both")


@dataclass(frozen=True)
class FaultPlan:
    """What goes wrong with one robot, and when.

    Attributes:
        drop: probability that each answer byte is lost (0-1).
        corrupt: probability that each answer byte is replaced by a random one (0-1).
        delay: extra seconds before every answer.
        mute: the robot ignores input and answers nothing (motors keep their set-point).
        disconnect: the link is gone (reads and writes fail; a TCP client is dropped).
        blocked: wheel(s) held still: ``""``, ``"left"``, ``"right"`` or ``"both"``.
        start: world time (s) from which the faults apply.
        stop: world time (s) from which they no longer apply.
    """

    drop: float = 0.0
    corrupt: float = 0.0
    delay: float = 0.0
    mute: bool = False
    disconnect: bool = False
    blocked: str = ""
    start: float = 0.0
    stop: float = math.inf

    def __post_init__(self) -> None:
        for name in ("drop", "corrupt"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise SimError(f"fault {name} is a probability in [0, 1], got {value!r}")
        if not self.delay >= 0.0:
            raise SimError(f"fault delay must be >= 0 s, got {self.delay!r}")
        if self.blocked not in BLOCKED_CHOICES:
            raise SimError(f"fault blocked must be one of {BLOCKED_CHOICES}, got {self.blocked!r}")
        if not self.stop > self.start:
            raise SimError(f"fault stop ({self.stop!r} s) must be after start ({self.start!r} s)")
        injects = bool(self.drop or self.corrupt or self.delay or self.mute or self.disconnect or self.blocked)
        object.__setattr__(self, "_injects", injects)

    def active(self, now: float) -> bool:
        """True when the plan injects anything at world time ``now``."""
        return self._injects and self.start <= now < self.stop  # type: ignore[attr-defined]

    def counted_from(self, origin: float) -> FaultPlan:
        """The same plan with ``start`` and ``stop`` counted from world time ``origin`` (s), e.g. the
        time the emulator started on a real clock, whose zero is arbitrary (boot)."""
        return replace(self, start=origin + self.start, stop=origin + self.stop)

    @classmethod
    def from_options(cls, options: dict[str, str], where: str) -> FaultPlan:
        """Build a plan from text options (URL query or CLI); ``where`` names the source."""
        kinds = {f.name: f.type for f in fields(cls)}
        values: dict[str, object] = {}
        for key, text in options.items():
            kind = kinds.get(key)
            if kind is None:
                raise SimError(f"{where}: unknown fault option {key!r}; expected one of {sorted(kinds)}")
            try:
                if kind == "bool":
                    if text.lower() not in ("0", "1", "true", "false", "yes", "no"):
                        raise ValueError(text)
                    values[key] = text.lower() in ("1", "true", "yes")
                elif kind == "str":
                    values[key] = text
                else:
                    values[key] = float(text)
            except ValueError:
                raise SimError(f"{where}: fault option {key}={text!r} is not a valid {kind}") from None
        return cls(**values)  # type: ignore[arg-type]


FAULT_OPTIONS = tuple(f.name for f in fields(FaultPlan))
