"""Where robot poses come from: the simulator's ground truth, wheel odometry, (later) the camera.

A pose source answers ``poses(t)`` with robot id → (x m, y m, θ rad) for the
robots it sees now; a robot it does not see is absent.
"""

from __future__ import annotations

import math
import random
from typing import Protocol

from khepera import Khepera3
from khepera.units import Geometry, wrap_angle


class PoseSource(Protocol):
    def poses(self, t: float) -> dict[str, tuple[float, float, float]]: ...

    def capture_times(self) -> dict[str, float]:
        """Capture time (s, on the run's clock) of each pose the last :meth:`poses` returned."""
        ...


class TruthPoses:
    """Ground truth of an emulated world plus Gaussian noise clipped at 2σ (what a ceiling camera gives).

    Args:
        world: a :class:`sim.World`.
        position_noise: m, the largest position error (σ = half of it).
        heading_noise: rad, the largest heading error (σ = half of it).
        seed: noise seed.
    """

    def __init__(self, world: object, position_noise: float, heading_noise: float, seed: int) -> None:
        self.world = world
        self.position_noise = position_noise
        self.heading_noise = heading_noise
        self._rng = random.Random(seed)

    def _noise(self, bound: float) -> float:
        if bound <= 0:
            return 0.0
        return max(-bound, min(bound, self._rng.gauss(0.0, bound / 2)))

    def capture_times(self) -> dict[str, float]:
        now = self.world.clock.now()  # type: ignore[attr-defined]
        return {robot_id: now for robot_id in self.world.robots}  # type: ignore[attr-defined]

    def truth(self) -> dict[str, tuple[float, float, float]]:
        return {rid: (r.pose.x, r.pose.y, r.pose.theta) for rid, r in self.world.robots.items()}  # type: ignore[attr-defined]

    def poses(self, t: float) -> dict[str, tuple[float, float, float]]:
        out = {}
        for robot_id, (x, y, theta) in self.truth().items():
            angle = theta + self._noise(self.heading_noise)
            out[robot_id] = (
                x + self._noise(self.position_noise),
                y + self._noise(self.position_noise),
                wrap_angle(angle),
            )
        return out


class OdometryPoses:
    """Dead reckoning from each robot's encoders, starting at its configured pose."""

    def __init__(self, drivers: dict[str, Khepera3], start: dict[str, tuple[float, float, float]], geometry: Geometry):
        self.drivers = drivers
        self.geometry = geometry
        self._pose = {rid: list(pose) for rid, pose in start.items()}
        self._last: dict[str, tuple[int, int]] = {}
        for robot_id, driver in drivers.items():
            driver.reset_encoders()
            self._last[robot_id] = (0, 0)

    def poses(self, t: float) -> dict[str, tuple[float, float, float]]:
        for robot_id, driver in self.drivers.items():
            encoders = driver.read_encoders()
            last = self._last[robot_id]
            self._last[robot_id] = (encoders.left, encoders.right)
            left = driver.profile.pulses_to_m(encoders.left - last[0])
            right = driver.profile.pulses_to_m(encoders.right - last[1])
            pose = self._pose[robot_id]
            distance, turn = (left + right) / 2, (right - left) / self.geometry.axle_track
            mid = pose[2] + turn / 2
            pose[0] += distance * math.cos(mid)
            pose[1] += distance * math.sin(mid)
            pose[2] = wrap_angle(pose[2] + turn)
        self._stamp = next(iter(self.drivers.values())).clock.now() if self.drivers else 0.0
        return {rid: (p[0], p[1], p[2]) for rid, p in self._pose.items()}

    def capture_times(self) -> dict[str, float]:
        return {rid: self._stamp for rid in self._pose}


class CameraPoses:
    """Poses only through the ceiling camera and the tracker.

    A frame is taken every 1/``rate`` s; between frames, and to make up for the
    camera's latency, every robot's track is predicted to the command time. A
    robot whose marker has not been seen for the tracker's ``lost_after`` is
    absent, and the runtime stops it.

    Args:
        grab: returns the next (frame, capture time on ``clock``) or None.
        pipeline: a :class:`tracker.pipeline.MarkerTracker`.
        robot_markers: marker id → robot id.
        rate: frames per second.
        clock: the clock capture times are on.
    """

    def __init__(self, grab, pipeline, robot_markers: dict[int, str], rate: float, clock) -> None:
        self.grab = grab
        self.pipeline = pipeline
        self.robot_markers = robot_markers
        self.period = 1.0 / rate
        self.clock = clock
        self._next = -float("inf")

    def poses(self, t: float) -> dict[str, tuple[float, float, float]]:
        now = self.clock.now()
        if now + 1e-9 >= self._next:
            frame = self.grab()
            if frame is not None:
                self.pipeline.process(*frame)
            self._next = now + self.period - 1e-6  # a frame every period, whatever the loop's rounding
        predicted = self.pipeline.tracker.predicted(now)
        return {robot: predicted[mid] for mid, robot in self.robot_markers.items() if mid in predicted}

    def capture_times(self) -> dict[str, float]:
        tracks = self.pipeline.tracker.tracks
        return {robot: tracks[mid].stamp for mid, robot in self.robot_markers.items() if mid in tracks}


def marker_table(config, worn: dict[str, int] | None = None) -> dict:
    """Marker id → :class:`tracker.markers.MarkerSpec` for the configuration's robots and obstacles.

    ``worn`` overrides the marker a robot wears (what the synthetic camera renders when a test
    stages a swap); without it, the table is what the tracker expects.
    """
    from tracker.markers import MarkerSpec

    cam = config.camera
    specs = {}
    for robot in config.robots:
        if robot.marker is None:
            continue
        marker = (worn or {}).get(robot.robot_id, robot.marker)
        specs[marker] = MarkerSpec(marker, "robot", cam.marker_size, cam.robot_marker_height, name=robot.robot_id)
    for index, marker in cam.obstacle_markers.items():
        specs[marker] = MarkerSpec(
            marker,
            "obstacle",
            cam.marker_size,
            cam.obstacle_marker_height,
            name=config.obstacles[index].key,
            radius=config.obstacles[index].radius,
        )
    return specs


def camera_poses(config, camera_model, grab, clock) -> CameraPoses:
    """The tracker pipeline for the configuration's markers on ``camera_model``, reading ``grab``."""
    from tracker.detect import MarkerDetector
    from tracker.pipeline import MarkerTracker, expected_marker_pixels
    from tracker.tracks import Tracker

    cam = config.camera
    specs = marker_table(config)
    detector = MarkerDetector(
        cam.dictionary, allowed_ids=specs, marker_pixels=expected_marker_pixels(camera_model, specs)
    )
    tracker = Tracker(max_speed=2.0 * config.controller.v_max + 0.1, lost_after=0.5)
    pipeline = MarkerTracker(camera_model, specs, detector, tracker)
    robots = {r.marker: r.robot_id for r in config.robots if r.marker is not None}
    return CameraPoses(grab, pipeline, robots, cam.rate, clock)
