"""Tracks: per marker id, the latest pose, its capture time, a velocity estimate, and prediction. Pure.

The age of a track is measured from the frame's *capture* time, not from when
it was processed, because the bridge's safety stops robots on it. A detection
farther from the prediction than the marker can move in the elapsed time is an
outlier and rejected; a marker seen twice in one frame keeps the detection
nearest the prediction (or none, for a marker with no track yet); a track not
seen for ``lost_after`` seconds is lost.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from khepera.units import wrap_angle


@dataclass
class Track:
    """One marker's state; positions m, heading rad, times s, velocities m/s and rad/s."""

    marker_id: int
    x: float
    y: float
    theta: float
    stamp: float
    vx: float = 0.0
    vy: float = 0.0
    omega: float = 0.0
    updates: int = 1
    rejected: int = 0

    def age(self, now: float) -> float:
        """Seconds since the frame this pose was measured in was captured."""
        return now - self.stamp

    def predict(self, t: float, horizon: float) -> tuple[float, float, float]:
        """The pose extrapolated to time ``t``, at most ``horizon`` s ahead of the measurement."""
        dt = max(0.0, min(t - self.stamp, horizon))
        theta = self.theta + self.omega * dt
        return self.x + self.vx * dt, self.y + self.vy * dt, wrap_angle(theta)


class Tracker:
    """Keeps a :class:`Track` per marker id.

    Args:
        max_speed: m/s, the fastest a marked object moves (gates outliers).
        gate_margin: m, added to the gate for measurement noise.
        lost_after: s without a detection after which a track is lost.
        smoothing: 0-1, weight of a new velocity measurement (exponential smoothing).
        prediction_horizon: s, the longest extrapolation :meth:`predicted` makes.
    """

    def __init__(
        self,
        max_speed: float = 0.5,
        gate_margin: float = 0.02,
        lost_after: float = 0.5,
        smoothing: float = 0.5,
        prediction_horizon: float = 0.15,
    ) -> None:
        self.max_speed = max_speed
        self.gate_margin = gate_margin
        self.lost_after = lost_after
        self.smoothing = smoothing
        self.prediction_horizon = prediction_horizon
        self.tracks: dict[int, Track] = {}
        self.outliers = 0
        self.duplicates = 0

    def update(self, observations: dict[int, list[tuple[float, float, float]]], stamp: float) -> None:
        """Fold in one frame: marker id → the poses it was seen at (usually one), captured at ``stamp``."""
        for marker_id, poses in observations.items():
            track = self.tracks.get(marker_id)
            if track is not None and stamp - track.stamp > self.lost_after:
                track = None  # a lost track starts afresh
            if len(poses) > 1:
                self.duplicates += 1
                if track is None:
                    continue  # ambiguous, and nothing to tell the copies apart
                px, py, _ = track.predict(stamp, self.prediction_horizon)
                poses = [min(poses, key=lambda p: math.hypot(p[0] - px, p[1] - py))]
            x, y, theta = poses[0]
            if track is None:
                self.tracks[marker_id] = Track(marker_id, x, y, theta, stamp)
                continue
            dt = stamp - track.stamp
            if dt <= 0:
                continue
            px, py, _ = track.predict(stamp, self.prediction_horizon)
            if math.hypot(x - px, y - py) > self.max_speed * dt + self.gate_margin:
                track.rejected += 1
                self.outliers += 1
                continue
            a = self.smoothing if track.updates > 1 else 1.0
            turn = wrap_angle(theta - track.theta)
            track.vx += a * ((x - track.x) / dt - track.vx)
            track.vy += a * ((y - track.y) / dt - track.vy)
            track.omega += a * (turn / dt - track.omega)
            track.x, track.y, track.theta, track.stamp = x, y, theta, stamp
            track.updates += 1

    def live(self, now: float) -> dict[int, Track]:
        """Tracks seen within ``lost_after`` of ``now``."""
        return {mid: t for mid, t in self.tracks.items() if t.age(now) <= self.lost_after}

    def predicted(self, now: float) -> dict[int, tuple[float, float, float]]:
        """Every live track's pose predicted to ``now`` (camera latency compensated)."""
        return {mid: t.predict(now, self.prediction_horizon) for mid, t in self.live(now).items()}
