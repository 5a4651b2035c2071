"""Fault-injection runs for the safety suite and its table: fig7 with one fault injected mid-run.

Each fault starts at :data:`FAULT_START` (every robot settled by then) on robot
:data:`VICTIM`, and :func:`time_to_stop` reads from the log how long the robot
took to be stopped (mode ``stopped`` with zero wheels sent, or its link given
up). Everything runs in mock mode through the driver and emulated firmware.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Any

import yaml

from bridge.config import parse_config
from bridge.mock import run_mock
from bridge.runlog import RunLog
from bridge.scenarios import scenario_path

SCENARIO = scenario_path("fig7_obstacles")
FAULT_START = 18.0
VICTIM = "1"
DURATION = 30.0


@dataclass(frozen=True)
class Fault:
    name: str
    link: dict[str, Any] | None = None
    camera: list[dict[str, Any]] | None = None
    battery: float | None = None
    starts_at: float = FAULT_START
    """When the fault begins, s (the battery is low from the start)."""
    camera_mode: bool = False
    expect: str = ""
    """What the system should do, for the table."""


FAULTS = (
    Fault(
        "dropped bytes (30 % of answer bytes, 2 s)",
        link={"drop": 0.3, "start": FAULT_START, "stop": FAULT_START + 2},
        expect="retries absorb most; a command that fails every retry stops the robot, which rejoins",
    ),
    Fault(
        "corrupted bytes (20 % of answer bytes, 2 s)",
        link={"corrupt": 0.2, "start": FAULT_START, "stop": FAULT_START + 2},
        expect="garbled answers retried; persistent garbage: link given up, robot rejoins",
    ),
    Fault(
        "delayed answers (0.5 s, 2 s)",
        link={"delay": 0.5, "start": FAULT_START, "stop": FAULT_START + 2},
        expect="link lag over 100 ms: link given up, rejoins when answers are prompt again",
    ),
    Fault(
        "robot stops answering (3 s)",
        link={"mute": True, "start": FAULT_START, "stop": FAULT_START + 3},
        expect="timeouts: link given up; the stop cannot reach it (it keeps its last speed); rejoins",
    ),
    Fault(
        "disconnect and reconnect (2 s)",
        link={"disconnect": True, "start": FAULT_START, "stop": FAULT_START + 2},
        expect="link closed: robot leaves, node released, reconnect with backoff, rejoins",
    ),
    Fault(
        "blocked motor (left wheel)",
        link={"blocked": "left", "start": FAULT_START},
        expect="measured speed far below set-point for 1 s: robot stopped for good, with a message",
    ),
    Fault(
        "low battery (6.5 V)",
        battery=6.5,
        starts_at=0.0,
        expect="three consecutive readings under 6.8 V (from t = 0): robot stopped for good, with a message",
    ),
    Fault(
        "camera frames dropped (0.5 s)",
        camera=[{"kind": "drop", "start": FAULT_START, "stop": FAULT_START + 0.5}],
        camera_mode=True,
        expect="every pose older than 200 ms: every robot stopped, resumes with the frames",
    ),
    Fault(
        "one marker occluded (1 s)",
        camera=[{"kind": "occlude", "marker": 1, "start": FAULT_START, "stop": FAULT_START + 1}],
        camera_mode=True,
        expect="that robot's pose older than 200 ms: it stops, the others go on; resumes when seen",
    ),
    Fault(
        "a marker id seen twice (2 s)",
        camera=[{"kind": "duplicate", "marker": 1, "x": 0.5, "y": 1.7, "start": FAULT_START, "stop": FAULT_START + 2}],
        camera_mode=True,
        expect="tracker keeps the copy nearest the prediction: no jump, no stop needed",
    ),
)


def run_with_fault(fault: Fault) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Rows (dicts, as logged) and summary of fig7 with ``fault`` injected."""
    data = yaml.safe_load(SCENARIO.read_text())
    data = copy.deepcopy(data)
    data["duration"] = DURATION
    if fault.link:
        data["simulation"]["faults"] = {VICTIM: fault.link}
    if fault.camera:
        data["simulation"]["camera_faults"] = fault.camera
    if fault.battery is not None:
        data["simulation"]["battery"] = {VICTIM: fault.battery}
    config = parse_config(data, f"{SCENARIO.name} + {fault.name}", require_simulation=True)
    rows: list[dict[str, Any]] = []

    class Recorder(RunLog):
        def write_step(self, step_rows: list[dict[str, Any]]) -> None:
            rows.extend(step_rows)

    summary = run_mock(config, Recorder(None), camera=fault.camera_mode)
    return rows, summary


def stopped(row: dict[str, Any]) -> bool:
    return row.get("mode") == "stopped" and (row.get("left") in (0, None) and row.get("right") in (0, None))


def time_to_stop(rows: list[dict[str, Any]], robot: str, start: float = FAULT_START) -> float | None:
    """Seconds from ``start`` to the robot's first stopped row before the run's end, or None."""
    for row in rows:
        if row["robot"] == robot and start - 1e-9 <= row["t"] < DURATION - 1e-9 and stopped(row):
            return row["t"] - start
    return None


def time_to_standstill(
    rows: list[dict[str, Any]], robot: str, start: float = FAULT_START, window: float = 0.1, still: float = 0.0005
) -> float | None:
    """Seconds from ``start`` until the robot's true position moves under ``still`` m in ``window`` s."""
    track = [
        (r["t"], r["x_true"], r["y_true"])
        for r in rows
        if r["robot"] == robot and "x_true" in r and start - 1e-9 <= r["t"] < DURATION - 1e-9
    ]
    for i, (t, x, y) in enumerate(track):
        later = [p for p in track[i:] if p[0] <= t + window + 1e-9]
        if later[-1][0] >= t + window - 1e-9 and all(math.hypot(px - x, py - y) < still for _, px, py in later):
            return t - start
    return None


def resumed(rows: list[dict[str, Any]], robot: str, after: float) -> bool:
    """True when the robot is controlled again (not stopped) after ``after``."""
    return any(r["robot"] == robot and r["t"] > after and r.get("mode") not in (None, "stopped") for r in rows)


def max_error(rows: list[dict[str, Any]], robot: str, start: float, stop: float) -> float:
    values = [r["d"] for r in rows if r["robot"] == robot and start <= r["t"] < stop and isinstance(r.get("d"), float)]
    return max((v for v in values if not math.isnan(v)), default=math.nan)
