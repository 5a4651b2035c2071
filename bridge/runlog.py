"""The run log (CSV, flushed every step) and the run summary (JSON)."""

from __future__ import annotations

import csv
import json
import math
import os
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, TextIO

import numpy as np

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
VECTOR_CLEARANCES = 16
"""Robots from which the robot-to-robot clearances of a step are computed for all pairs at once."""
NEAREST_CLEARANCES = 200
"""Robots from which each robot's nearest gap is found among its :data:`NEAREST_CANDIDATES` nearest
(a k-d tree) instead of all pairs: the same ``hypot``, on fewer pairs (issue 14: 1000 robots)."""
NEAREST_CANDIDATES = 8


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
        self._writer.writerows([_cells(row) for row in rows])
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


def _cells(row: dict[str, Any]) -> list[Any]:
    """One row's CSV cells in :data:`COLUMNS` order: floats to 6 significant digits, NaN and None empty.

    One loop per row with no call per cell (it runs for every robot in every step).
    """
    cells = []
    get = row.get
    for column in COLUMNS:
        value = get(column, "")
        if value.__class__ is float:
            value = "" if value != value else format(value, ".6g")  # NaN → empty
        elif value is None:
            value = ""
        cells.append(value)
    return cells


HOLD_TIME = 1.0
"""s: a robot holds its node at the end when within :data:`SETTLE_TOLERANCE` of it for this long
(or for all of its run, when that was shorter)."""
STOP_KINDS = (
    ("link failed", "link failed"),
    ("no pose", "not seen"),
    ("ms old", "pose too old"),
    ("outside the arena", "outside the arena"),
    ("from a robot body", "next to a robot"),
    ("from a obstacle body", "next to an obstacle"),
    ("battery low", "battery low"),
    ("motor blocked", "motor blocked"),
    ("agent out", "agent out"),
)
"""(words in a ``safety`` reason, the kind of stop it is) for the summary's ``stopped_reasons``."""
WAITING = "waiting"
"""How the ``safety`` reason of a robot not yet in the formation begins (a distributed agent before the
bridge's first structure or its admission): it stands still, but no safety rule stopped it, so it
is not counted as safety-stopped."""
MAY_BE_MOVING = "may still be moving"
"""In a ``safety`` reason: the robot was not stopped (an agent out that the bridge cannot reach, a
link whose last stop could not be sent); its rows say ``stopped`` for "not controlled", and are not
counted as safety-stopped."""
STOP_UNDER_WAY = "its last stop under way"
"""In a ``safety`` reason: a failed link's last stop is being sent (on its worker) and not known to
have arrived: not counted as safety-stopped until it is."""
REJOIN_UNFINISHED = "link back, the check that it reaches the same robot unfinished"
"""Why a robot is out of the formation at the end of a run that ended while its reopened link was
being checked (:class:`bridge.links.RejoinCheck`): what that link reaches may be another robot."""
UNSEEN_STOPS = ("not seen", "pose too old")
"""Kinds of stop of a robot whose place is not known: stopped so at the end, it is not known to hold
its node (the summary says so, rather than that it is off)."""


def stop_kind(reason: str) -> str:
    """The kind of a safety stop (``next to an obstacle``) from its logged reason (which carries numbers)."""
    for words, kind in STOP_KINDS:
        if words in reason:
            return kind
    return re.sub(r"-?[0-9]+(\.[0-9]+)?", "#", reason)


@dataclass
class RobotStats:
    """Per-robot figures accumulated during a run; times s, lengths m."""

    start_time: float
    last_above: float | None = None
    """s, the last time the robot was not within :data:`SETTLE_TOLERANCE` of its node (or not seen)."""
    final_error: float = math.nan
    """m, the distance to its node on its last row with a known place (NaN: never known)."""
    seen_until: float | None = None
    """s, the time of that row (None: never)."""
    seen_at_end: bool = False
    """Whether its last row had a known place (not unseen, link down or agent out)."""
    node: int | None = None
    """The node of its last controlled row (None: it had none)."""
    stopped_time: float = 0.0
    stopped_reasons: dict[str, float] = field(default_factory=dict)
    """kind of stop (:func:`stop_kind`) → s."""
    last_stop: str = ""
    """The kind of stop of its last row ('' when it was not stopped by the safety)."""
    last_mode: str = ""
    """The mode of its last row its controller decided (``park``: it waited out of the structure's way)."""
    min_obstacle_clearance: float = math.inf
    min_robot_clearance: float = math.inf
    switches: int = 0
    in_obstacle_contact: bool = False
    in_robot_contact: set[str] = field(default_factory=set)
    pose_error: float = math.nan
    """m, the last distance between the pose the controller used and the ground truth (mock only)."""
    max_pose_error: float = 0.0


def nearest_gaps(xy: np.ndarray, body: float) -> tuple[np.ndarray, Callable[[int], np.ndarray]]:
    """Each robot's gap (m) to its nearest other robot, centres ``xy`` (m, one row each), bodies of
    radius ``body`` (m); and a function of a robot's index giving its gaps to every robot (its own: inf).

    All pairs at once up to :data:`NEAREST_CLEARANCES` robots (or when a centre is not finite); beyond,
    each robot's gap is the smallest among its :data:`NEAREST_CANDIDATES` nearest centres (a k-d
    tree), unless the farthest of them is not clearly farther than that gap (then all its pairs):
    either way ``np.hypot(x_i - x_j, y_i - y_j) - 2 body``, the same floats as all pairs give.
    """
    count = len(xy)
    if count < NEAREST_CLEARANCES or not np.isfinite(xy).all():
        gaps = np.hypot(xy[:, None, 0] - xy[None, :, 0], xy[:, None, 1] - xy[None, :, 1]) - 2 * body
        np.fill_diagonal(gaps, np.inf)
        return gaps.min(axis=1), gaps.__getitem__

    def row(i: int) -> np.ndarray:
        out = np.hypot(xy[i, 0] - xy[:, 0], xy[i, 1] - xy[:, 1]) - 2 * body
        out[i] = np.inf
        return out

    from scipy.spatial import cKDTree  # only at scale: its import is not paid by small runs

    reach, index = cKDTree(xy).query(xy, k=NEAREST_CANDIDATES)
    gaps = np.hypot(xy[:, None, 0] - xy[index, 0], xy[:, None, 1] - xy[index, 1]) - 2 * body
    gaps[index == np.arange(count)[:, None]] = np.inf
    nearest = gaps.min(axis=1)
    # a centre beyond the candidates is at least the farthest candidate's distance away: trust the
    # candidates' smallest gap only when that distance clearly exceeds it (rounding of either)
    for i in np.flatnonzero(~(reach[:, -1] > (nearest + 2 * body) * (1 + 1e-9) + 1e-12)):
        nearest[i] = row(int(i)).min()
    return nearest, row


class SummaryBuilder:
    """Accumulates the summary while the run goes."""

    def __init__(self) -> None:
        self.robots: dict[str, RobotStats] = {}
        self.collisions = {"robot_robot": 0, "robot_obstacle": 0}
        self.measured_on = "truth"
        """What the clearances and collisions are measured on: ``truth`` (the mock's world), else
        the pose source's own estimates (``camera``, ``odometry``): on a real floor nothing else
        knows where the robots are."""
        self.overruns = {"compute": 0, "link": 0}
        self.steps = 0

    def robot(self, robot_id: str, start_time: float) -> RobotStats:
        stats = self.robots.get(robot_id)
        if stats is None:  # made only when new (called for every robot every step)
            stats = self.robots[robot_id] = RobotStats(start_time)
        return stats

    def record_error(self, robot_id: str, t: float, d: float) -> None:
        """Note the distance ``d`` (m, NaN: unknown) of the robot to its node at ``t`` (s)."""
        stats = self.robots[robot_id]
        if math.isnan(d) or d >= SETTLE_TOLERANCE:
            stats.last_above = t
        stats.final_error, stats.seen_until, stats.seen_at_end = d, t, True

    def record_rows(self, rows: list[dict[str, Any]], period: float) -> None:
        """Note one step's rows (as logged): distances, nodes, and ``period`` s of each safety stop."""
        for row in rows:
            stats = self.robots.get(row["robot"])
            if stats is None:
                continue
            if "d" in row:  # the robot was seen and its controller ran
                self.record_error(row["robot"], row["t"], row["d"])
                stats.node = row.get("node")
                stats.last_mode = row["mode"]
            else:
                stats.last_above, stats.seen_at_end = row["t"], False
            if "x_true" in row and row.get("x") not in (None, ""):
                stats.pose_error = math.hypot(row["x"] - row["x_true"], row["y"] - row["y_true"])
                stats.max_pose_error = max(stats.max_pose_error, stats.pose_error)
            reason = row.get("safety") or ""
            stopped = row["mode"] == "stopped" and reason and not reason.startswith(WAITING)
            stopped = stopped and MAY_BE_MOVING not in reason and STOP_UNDER_WAY not in reason
            stats.last_stop = stop_kind(reason) if stopped else ""
            if stats.last_stop:
                stats.stopped_time += period
                stats.stopped_reasons[stats.last_stop] = stats.stopped_reasons.get(stats.last_stop, 0.0) + period

    def record_clearances(
        self,
        positions: dict[str, tuple[float, float]],
        obstacles: Sequence[Circle],
        body: float,
        measured_on: str = "truth",
    ) -> None:
        """Note every robot's clearance (m) to the obstacles and to the other robots at these ``positions``
        (m), and count the contacts that begin now. Bodies are circles of radius ``body`` m;
        ``measured_on``: what the positions are (:attr:`measured_on`)."""
        self.measured_on = measured_on
        ids = sorted(positions)
        if len(ids) >= VECTOR_CLEARANCES:
            self._robot_gaps_at_scale(ids, positions, body)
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
            if len(ids) >= VECTOR_CLEARANCES:
                continue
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

    def _robot_gaps_at_scale(self, ids: list[str], positions: dict[str, tuple[float, float]], body: float) -> None:
        """The robot-to-robot part of :meth:`record_clearances` for many robots: all pairs at once (numpy),
        the same gaps (``hypot``) and the same contact bookkeeping as the loop."""
        xy = np.array([positions[robot_id] for robot_id in ids], dtype=np.float64)
        nearest, gaps = nearest_gaps(xy, body)
        present = set(ids)
        for i, robot_id in enumerate(ids):
            stats = self.robots.get(robot_id)
            if stats is None:
                continue
            stats.min_robot_clearance = min(stats.min_robot_clearance, float(nearest[i]))
            if nearest[i] >= 0 and not stats.in_robot_contact:
                continue
            touching = {ids[j] for j in np.flatnonzero(gaps(i) < 0)}
            for other in sorted(touching - stats.in_robot_contact):
                if robot_id < other:
                    self.collisions["robot_robot"] += 1
            stats.in_robot_contact = (stats.in_robot_contact - present) | touching

    def build(
        self, end_time: float, reason: str, extra: dict[str, Any], stuck: dict[str, float] | None = None
    ) -> dict[str, Any]:
        """The summary at ``end_time`` (s); ``stuck``: robot id → s it spent stuck (:class:`bridge.watch.Watch`).

        ``extra`` goes in as it is; its ``failed_robots`` (robot id → why its link is down) are robots
        that do not hold their node.
        """
        failed = extra.get("failed_robots", {})
        robots = {}
        for robot_id, stats in sorted(self.robots.items()):
            robots[robot_id] = self._robot_summary(stats, end_time, robot_id in failed)
            robots[robot_id]["stuck_time"] = round((stuck or {}).get(robot_id, 0.0), 3)
        total = sum(self.collisions.values())
        collisions = {**self.collisions, "total": total, "measured_on": self.measured_on}
        failures = _failures(reason, robots, total, failed)
        return {
            "end_time": round(end_time, 6),
            "end_reason": reason,
            "ok": not failures,
            "verdict": "FAILED: " + ", ".join(failures) if failures else "OK",
            "steps": self.steps,
            "collisions": collisions,
            "overruns": self.overruns,
            "robots": robots,
            **extra,
        }

    @staticmethod
    def _robot_summary(stats: RobotStats, end_time: float, link_down: bool) -> dict[str, Any]:
        settled = None
        if stats.seen_at_end and stats.final_error < SETTLE_TOLERANCE:
            settled = stats.start_time if stats.last_above is None else stats.last_above
        last_known = math.nan if stats.seen_at_end else stats.final_error
        holds = None
        if stats.node is not None:
            since = stats.start_time if stats.last_above is None else stats.last_above
            held = end_time - since >= min(HOLD_TIME, end_time - stats.start_time) - 1e-9
            holds = not link_down and stats.final_error < SETTLE_TOLERANCE and held
        return {
            "start_time": stats.start_time,
            "settle_time": settled,
            "settle_time_after_start": None if settled is None else round(settled - stats.start_time, 3),
            "final_error": _finite(stats.final_error) if stats.seen_at_end else None,
            "last_known_error": None
            if math.isnan(last_known)
            else {"t": round(stats.seen_until or 0.0, 6), "error": round(last_known, 6)},
            "holds_node": holds,
            "stopped_time": round(stats.stopped_time, 3),
            "stopped_reasons": {kind: round(seconds, 3) for kind, seconds in stats.stopped_reasons.items()},
            "last_stop": stats.last_stop,
            "last_mode": stats.last_mode,
            "min_obstacle_clearance": _finite(stats.min_obstacle_clearance),
            "min_robot_clearance": _finite(stats.min_robot_clearance),
            "switches": stats.switches,
            "pose_error": None
            if math.isnan(stats.pose_error)
            else {"final": round(stats.pose_error, 4), "max": round(stats.max_pose_error, 4)},
        }


def _failures(reason: str, robots: dict[str, dict[str, Any]], collisions: int, failed: dict[str, str]) -> list[str]:
    """What makes a run not a success, each in a few words (empty: it was one)."""
    failures = [] if reason == "duration reached" else [f"ended early ({reason})"]
    for robot_id, stats in robots.items():
        if stats["holds_node"] is False:
            failures.append(f"robot {robot_id} not on its node ({_why_off(stats, failed.get(robot_id))})")
        if stats["stuck_time"] > 0:
            failures.append(f"robot {robot_id} stuck {stats['stuck_time']:.0f} s")
    if collisions:
        failures.append(f"{collisions} collision{'s' if collisions > 1 else ''}")
    return failures


def _why_off(stats: dict[str, Any], failed: str | None) -> str:
    """How far off a robot that does not hold its node is, and why when it is known (``failed``:
    why it left the run, if it did: its link down, or its agent out)."""
    if failed is not None:
        why = "agent out" if failed.startswith("agent out") else "link down"
        why = "rejoin check unfinished" if REJOIN_UNFINISHED in failed else why
        return f"{why}, not stopped: {MAY_BE_MOVING}" if MAY_BE_MOVING in failed else why
    error = stats["final_error"]
    if stats["last_stop"] in UNSEEN_STOPS:
        known = error if stats["last_known_error"] is None else stats["last_known_error"]["error"]
        last = "" if known is None else f"; last seen {known:.2f} m from it"
        return f"{stats['last_stop']} at the end, so not known to hold it{last}"
    if error is None:
        where = "distance unknown"
    elif error < SETTLE_TOLERANCE:
        where = f"within {SETTLE_TOLERANCE * 100:.0f} cm for less than the last {HOLD_TIME:.0f} s"
    else:
        where = f"{error:.2f} m off"
    return f"{where}, stopped: {stats['last_stop']}" if stats["last_stop"] else where


def _finite(value: float) -> float | None:
    return None if (math.isnan(value) or math.isinf(value)) else round(value, 6)


def write_summary(path: str | Path, summary: dict[str, Any]) -> None:
    """Write the summary as JSON, whole or not at all (a full disk leaves no half-written file)."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    partial = target.with_name(f".{target.name}.partial")
    try:
        partial.write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
        os.replace(partial, target)
    except OSError:
        partial.unlink(missing_ok=True)
        raise
