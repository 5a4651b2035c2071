"""What a person at the robots sees: a line per robot at start, a progress line while the run goes.

The start lines name each robot's port, firmware, battery and whether its marker (or pose) is
seen; the progress line (only on a terminal) gives the time, how many robots are on their node,
the worst distance error and how many are stopped, once per second of run time.
"""

from __future__ import annotations

import math
from typing import Any, TextIO

from khepera import KheperaError

from .platform import Platform
from .runlog import SETTLE_TOLERANCE

FIRST_POSES_TIMEOUT = 5.0
"""s: how long the start waits for every robot to be seen (a camera's first frames) before refusing."""


def wait_for_poses(platform: Platform, timeout: float) -> list[str]:
    """Read poses every control period until every robot is seen or ``timeout`` s pass; the unseen ids."""
    period = platform.config.control_period
    deadline = platform.now() + timeout
    while True:
        missing = [rid for rid in platform.robot_ids if rid not in platform.poses()]
        if not missing or platform.now() >= deadline:
            return missing
        platform.wait_until(platform.now() + period)


def describe_robot(platform: Platform, robot_id: str, *, seen: bool | None) -> str:
    """``robot 1 on /dev/ttyUSB0: firmware 3.0, battery 7.90 V, marker 1 seen`` (or what did not answer).

    ``seen`` None leaves out whether the robot is seen (a source that was not waited for).
    """
    port = platform.ports.get(robot_id)
    try:
        driver = platform.driver(robot_id)
        version = driver.version()
        volts = driver.battery_reading("voltage")
        state = f"firmware {version.version}.{version.revision}, battery {volts:.2f} V"
    except KheperaError as error:
        state = f"no answer ({error})"
    if seen is None:
        return f"robot {robot_id} on {port}: {state}"
    marker = next((r.marker for r in platform.config.robots if r.robot_id == robot_id), None)
    return f"robot {robot_id} on {port}: {state}, marker {marker} {'seen' if seen else 'NOT SEEN'}"


class Progress:
    """A one-line status on a terminal, rewritten once per second of run time (a :class:`RowListener`)."""

    def __init__(self, duration: float, stream: TextIO) -> None:
        self.duration = duration
        self.stream = stream
        self._next = 0.0
        self._written = False
        self._gone = False

    def step(self, rows: list[dict[str, Any]]) -> None:
        if not rows or rows[0]["t"] + 1e-9 < self._next:
            return
        self._next = rows[0]["t"] + 1.0
        errors = [  # to nodes only: a parked robot's d is to its parking place
            row["d"]
            for row in rows
            if row.get("node") is not None and isinstance(row.get("d"), float) and not math.isnan(row["d"])
        ]
        on_node = sum(1 for d in errors if d < SETTLE_TOLERANCE)
        stopped = sum(1 for row in rows if row.get("mode") == "stopped")
        worst = f"{max(errors):.3f} m" if errors else "-"
        self._write(
            f"\rt={rows[0]['t']:6.1f} / {self.duration:.0f} s  on node {on_node}/{len(rows)}  "
            f"worst error {worst}  stopped {stopped}   "
        )
        self._written = True

    def close(self) -> None:
        if self._written:
            self._write("\n")
            self._written = False

    def _write(self, text: str) -> None:
        """Write to the terminal; a terminal that went away (closed, SIGHUP) ends the progress line."""
        if self._gone:
            return
        try:
            self.stream.write(text)
            self.stream.flush()
        except OSError:
            self._gone = True
