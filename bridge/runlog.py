"""The run log (CSV, flushed every step) and the run summary (JSON)."""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, TextIO

from .control.avoidance import Circle

COLUMNS = (
    "t",
    "t_actual",
    "robot",
    "x",
    "y",
    "theta",
    "node",
    "node_x",
    "node_y",
    "mode",
    "obstacle",
    "d",
    "V",
    "v",
    "omega",
    "left",
    "right",
    "safety",
    "x_true",
    "y_true",
    "theta_true",
)
SETTLE_TOLERANCE = 0.02
"""m: the distance error a robot must stay under to count as settled."""


class RowListener(Protocol):
    """Something that watches the rows as they are logged (a progress line, a live view)."""

    def step(self, rows: list[dict[str, Any]]) -> None: ...

    def close(self) -> None: ...


class RunLog:
    """CSV with its header first, one row per robot per step, flushed after every step.

    ``path`` None keeps no file (the listeners still see every step). A file that cannot be
    created or written raises ``OSError`` (a full disk mid-run ends the run in order).
    """

    def __init__(self, path: str | Path | None) -> None:
        self._file: TextIO | None = None
        self._writer: Any = None
        self.listeners: list[RowListener] = []
        if path is not None:
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            self._file = open(path, "x", newline="", encoding="utf-8")  # noqa: SIM115 (closed in close())
            try:
                self._writer = csv.writer(self._file)
                self._writer.writerow(COLUMNS)
                self._file.flush()
            except OSError:
                self.close()
                raise

    def write_step(self, rows: list[dict[str, Any]]) -> None:
        for listener in self.listeners:
            listener.step(rows)
        if self._writer is None:
            return
        get = dict.get
        self._writer.writerows([[_format(get(row, column, "")) for column in COLUMNS] for row in rows])
        self._file.flush()  # type: ignore[union-attr]

    def close(self) -> None:
        """Close the file and the listeners; safe to call twice."""
        for listener in self.listeners:
            listener.close()
        self.listeners.clear()
        if self._file is not None:
            file, self._file, self._writer = self._file, None, None
            try:
                file.close()
            except OSError:  # buffered rows that no longer fit (a full disk): already reported by write_step
                pass


def _format(value: Any) -> Any:
    if value.__class__ is float:
        return "" if value != value else f"{value:.6g}"  # NaN → empty
    return "" if value is None else value


@dataclass
class RobotStats:
    """Per-robot figures accumulated during a run."""

    start_time: float
    last_above: float | None = None
    first_row: bool = True
    final_error: float = math.nan
    min_obstacle_clearance: float = math.inf
    min_robot_clearance: float = math.inf
    switches: int = 0
    in_obstacle_contact: bool = False
    in_robot_contact: set[str] = field(default_factory=set)


class SummaryBuilder:
    """Accumulates the summary while the run goes."""

    def __init__(self) -> None:
        self.robots: dict[str, RobotStats] = {}
        self.collisions = {"robot_robot": 0, "robot_obstacle": 0}
        self.overruns = {"compute": 0, "link": 0}
        self.steps = 0

    def robot(self, robot_id: str, start_time: float) -> RobotStats:
        return self.robots.setdefault(robot_id, RobotStats(start_time))

    def record_error(self, robot_id: str, t: float, d: float) -> None:
        stats = self.robots[robot_id]
        if math.isnan(d) or d >= SETTLE_TOLERANCE:
            stats.last_above = t
        stats.final_error = d

    def record_clearances(
        self, positions: dict[str, tuple[float, float]], obstacles: Sequence[Circle], body: float
    ) -> None:
        ids = sorted(positions)
        for robot_id in ids:
            stats = self.robots.get(robot_id)
            if stats is None:
                continue
            x, y = positions[robot_id]
            clearance = min((math.hypot(x - o.x, y - o.y) - o.radius - body for o in obstacles), default=math.inf)
            stats.min_obstacle_clearance = min(stats.min_obstacle_clearance, clearance)
            touching = clearance < 0
            if touching and not stats.in_obstacle_contact:
                self.collisions["robot_obstacle"] += 1
            stats.in_obstacle_contact = touching
            for other in ids:
                if other == robot_id:
                    continue
                ox, oy = positions[other]
                gap = math.hypot(x - ox, y - oy) - 2 * body
                stats.min_robot_clearance = min(stats.min_robot_clearance, gap)
                if gap < 0 and other not in stats.in_robot_contact:
                    stats.in_robot_contact.add(other)
                    if robot_id < other:
                        self.collisions["robot_robot"] += 1
                elif gap >= 0:
                    stats.in_robot_contact.discard(other)

    def build(self, end_time: float, reason: str, extra: dict[str, Any]) -> dict[str, Any]:
        robots = {}
        for robot_id, stats in sorted(self.robots.items()):
            settled = None
            if not math.isnan(stats.final_error) and stats.final_error < SETTLE_TOLERANCE:
                settled = stats.start_time if stats.last_above is None else stats.last_above
            robots[robot_id] = {
                "start_time": stats.start_time,
                "settle_time": settled,
                "settle_time_after_start": None if settled is None else round(settled - stats.start_time, 3),
                "final_error": _finite(stats.final_error),
                "min_obstacle_clearance": _finite(stats.min_obstacle_clearance),
                "min_robot_clearance": _finite(stats.min_robot_clearance),
                "switches": stats.switches,
            }
        return {
            "end_time": round(end_time, 6),
            "end_reason": reason,
            "steps": self.steps,
            "collisions": {**self.collisions, "total": sum(self.collisions.values())},
            "overruns": self.overruns,
            "robots": robots,
            **extra,
        }


def _finite(value: float) -> float | None:
    return None if (math.isnan(value) or math.isinf(value)) else round(value, 6)


def write_summary(path: str | Path, summary: dict[str, Any]) -> None:
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
