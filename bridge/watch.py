"""Deadlock and livelock watch: robots that make no progress toward their node, or keep switching. Pure.

The runtime feeds it one sample per robot per control period, from the row it logs: time (s), the
node followed, the distance d (m) to it, the mode and the body avoided.

* **stuck**: the robot's distance to its node has not fallen ``min_progress`` m below where it was
  at its last progress for ``stuck_time`` s. Not counted: time on its node (d under the settle
  tolerance), time without a node or without a distance (not seen, link down), time before its
  start (it is not fed then). A new node starts afresh, and so does the end of an avoidance: the
  paper's detour takes a robot away from its node, and its way back is measured from where the
  detour ended (a detour itself counts: one that holds a robot where it is for good is stuck). A
  safety-stopped robot is counted: a robot stopped for good next to an obstacle is exactly the
  deadlock this is for.
* **holding**: a robot in mode ``avoid-hold`` waits by design next to the obstacle its node is
  inside (docs/controller.md §13.2: the node cannot be reached until it comes out), so that time
  does not count toward ``stuck`` either, and its way back is measured from where the hold ended.
  A hold longer than ``hold_time`` s is reported ``stuck`` all the same (``… holding for 30.0 s
  (node unreachable)``): a node does not stay inside an obstacle that long unless something is wrong.
* **oscillating**: more than ``oscillation_switches`` changes of mode or of the body avoided
  (``attract`` → ``avoid-attractive``, ``stopped`` → ``attract``, obstacle 1 → obstacle 2 …)
  within ``oscillation_time`` s. It ends once the window holds half as many.

Each is reported once when it begins, as the event text the runtime logs and puts in the summary.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

from .runlog import SETTLE_TOLERANCE

HOLD_MODE = "avoid-hold"
"""The mode of a robot waiting next to the obstacle its node is inside (docs/controller.md §13.2)."""


@dataclass(frozen=True)
class WatchLimits:
    """When a robot counts as stuck or oscillating; times s, lengths m."""

    stuck_time: float = 10.0
    """s without progress toward its node (off the node) before a robot is stuck."""
    min_progress: float = 0.01
    """m the distance must fall to count as progress (well above a camera's 2 mm of noise)."""
    oscillation_switches: int = 20
    """changes of mode or avoided body a robot may make within ``oscillation_time``: an avoidance
    makes 2 to 4, a crowded start up to 17 in 10 s; a robot chattering between attraction and
    avoidance every few periods makes 20 in a second."""
    oscillation_time: float = 10.0
    """s, the window in which switches are counted."""
    hold_time: float = 30.0
    """s a robot may wait in ``avoid-hold`` (its node inside an obstacle's influence, unreachable)
    before it is stuck all the same: at the shipped speeds (2.5-6 cm/s) a node crosses an
    obstacle's influence (R_O + R_r + Δ, 2 x 14-19 cm) in 6-10 s, so a hold three times as long
    hides a deadlock (a node parked on an obstacle for good) rather than a wait."""


@dataclass
class _Track:
    node: int | None = None
    reference: float = math.nan
    """m, the distance at the robot's last progress."""
    since: float | None = None
    """s, since when it has made no progress (None: not counted now)."""
    stuck_since: float | None = None
    """s, the start of the current stuck episode (None: not stuck)."""
    stuck_total: float = 0.0
    """s, in stuck episodes that ended."""
    hold_since: float | None = None
    """s, since when the robot has been holding (``avoid-hold``) for its node (None: not holding)."""
    state: tuple[str, str] | None = None
    switches: deque[float] = field(default_factory=deque)
    oscillating: bool = False


class Watch:
    """Per-robot progress and switching over one run.

    Args:
        limits: when to report.
        tolerance: m, the distance under which a robot is on its node (not counted as stuck).
    """

    def __init__(self, limits: WatchLimits, tolerance: float = SETTLE_TOLERANCE) -> None:
        self.limits = limits
        self.tolerance = tolerance
        self._tracks: dict[str, _Track] = {}

    def step(self, robot: str, t: float, node: int | None, d: float, mode: str, body: str = "") -> list[str]:
        """Note one sample at ``t`` (s): ``node`` followed (None: none), ``d`` (m, NaN: unknown),
        ``mode`` and ``body`` avoided; return the events it raises (``"stuck: …"``, ``"oscillating: …"``)."""
        track = self._tracks.setdefault(robot, _Track())
        events = []
        stuck = self._progress(track, t, node, d, mode)
        if stuck:
            events.append(stuck)
        oscillating = self._switching(track, t, mode, body)
        if oscillating:
            events.append(oscillating)
        return events

    def stuck_time(self, robot: str, t: float) -> float:
        """Seconds the robot has spent stuck up to ``t`` (s), counted from its last progress."""
        track = self._tracks.get(robot)
        if track is None:
            return 0.0
        ongoing = 0.0 if track.stuck_since is None else t - track.stuck_since
        return track.stuck_total + ongoing

    def _progress(self, track: _Track, t: float, node: int | None, d: float, mode: str) -> str:
        """Update the no-progress stretch; the stuck event text when one begins now ('' otherwise)."""
        if mode == HOLD_MODE and node is not None and not math.isnan(d):
            return self._holding(track, t, node, d)
        track.hold_since = None
        counted = node is not None and not math.isnan(d) and d >= self.tolerance
        since = track.since
        detour_ended = track.state is not None and track.state[0].startswith("avoid") and mode == "attract"
        if (
            since is None
            or not counted
            or node != track.node
            or detour_ended
            or d < track.reference - self.limits.min_progress
        ):
            self._end_stuck(track, t)  # progress, or a fresh start
            track.node, track.reference = node, d
            track.since = t if counted else None
            return ""
        if track.stuck_since is not None:
            return ""
        elapsed = t - since
        if elapsed < self.limits.stuck_time - 1e-9:
            return ""
        track.stuck_since = track.since
        return f"stuck: {d:.2f} m from node {node}, no progress for {elapsed:.1f} s ({mode})"

    def _holding(self, track: _Track, t: float, node: int, d: float) -> str:
        """A sample in ``avoid-hold``: not counted toward ``stuck`` (the way back starts afresh when
        the hold ends), unless the hold on this node lasts ``hold_time``; the event text then."""
        if track.hold_since is None or node != track.node:
            self._end_stuck(track, t)
            track.hold_since = t
        track.node, track.reference, track.since = node, d, None
        if track.stuck_since is not None:
            return ""
        elapsed = t - track.hold_since
        if elapsed < self.limits.hold_time - 1e-9:
            return ""
        track.stuck_since = track.hold_since
        return f"stuck: {d:.2f} m from node {node}, holding for {elapsed:.1f} s (node unreachable)"

    @staticmethod
    def _end_stuck(track: _Track, t: float) -> None:
        if track.stuck_since is not None:
            track.stuck_total += t - track.stuck_since
            track.stuck_since = None

    def _switching(self, track: _Track, t: float, mode: str, body: str) -> str:
        """Count a change of (mode, body); the oscillating event text when an episode begins now."""
        limits = self.limits
        state = (mode, body)
        if track.state is not None and state != track.state:
            track.switches.append(t)
        track.state = state
        while track.switches and track.switches[0] <= t - limits.oscillation_time + 1e-9:
            track.switches.popleft()
        count = len(track.switches)
        if track.oscillating:
            track.oscillating = count > limits.oscillation_switches // 2
            return ""
        if count <= limits.oscillation_switches:
            return ""
        track.oscillating = True
        where = f"{mode}, {body}" if body else mode
        return f"oscillating: {count} changes of mode or avoided body in {limits.oscillation_time:.0f} s ({where})"
