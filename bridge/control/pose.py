"""The one pose type: where a body is on the floor and when that was measured."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Pose:
    """A floor pose and its capture time: x, y (m, world frame), θ (rad), stamp (s, on the run's clock)."""

    x: float
    y: float
    theta: float
    stamp: float

    def age(self, now: float) -> float:
        """Seconds since the pose was captured, at ``now`` (s)."""
        return now - self.stamp
