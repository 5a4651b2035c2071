"""Where robot poses come from: an emulated world's ground truth, wheel odometry, or the ceiling camera.

Each source answers ``poses(now)`` with robot id → :class:`bridge.platform.Pose`
for the robots it sees now, each stamped with its capture time; a robot it does
not see is absent (and the runtime stops it once its last pose is too old).
"""

from __future__ import annotations

import logging
import math
import random
from typing import TYPE_CHECKING, NamedTuple

from khepera import KheperaError
from khepera.units import wrap_angle

from .config import Config
from .platform import Pose

if TYPE_CHECKING:
    from collections.abc import Mapping

    import sim
    from khepera import Khepera3
    from tracker.camera import CameraModel
    from tracker.detect import Detection
    from tracker.markers import MarkerSpec
    from tracker.pipeline import MarkerTracker
    from tracker.sources import Frame, FrameSource

    from .control.avoidance import Circle
    from .platform import Platform

log = logging.getLogger(__name__)


class TruthPoses:
    """Ground truth of an emulated world plus Gaussian noise clipped at 2σ (what a ceiling camera gives).

    Args:
        world: a :class:`sim.World`.
        position_noise: m, the largest position error (σ = half of it).
        heading_noise: rad, the largest heading error (σ = half of it).
        seed: noise seed.
    """

    def __init__(self, world: sim.World, position_noise: float, heading_noise: float, seed: int) -> None:
        self.world = world
        self.position_noise = position_noise
        self.heading_noise = heading_noise
        self._rng = random.Random(seed)

    def _noise(self, bound: float) -> float:
        if bound <= 0:
            return 0.0
        return max(-bound, min(bound, self._rng.gauss(0.0, bound / 2)))

    def truth(self) -> dict[str, Pose]:
        """The world's poses now, exact."""
        now = self.world.clock.now()
        return {rid: Pose(r.pose.x, r.pose.y, r.pose.theta, now) for rid, r in self.world.robots.items()}

    def poses(self, now: float) -> dict[str, Pose]:
        out = {}
        for robot_id, pose in self.truth().items():
            theta = wrap_angle(
                pose.theta + self._noise(self.heading_noise)
            )  # drawn first: seeded runs stay as they were
            out[robot_id] = Pose(
                pose.x + self._noise(self.position_noise),
                pose.y + self._noise(self.position_noise),
                theta,
                pose.stamp,
            )
        return out

    def close(self) -> None:
        """Nothing to release (the world belongs to the platform)."""


ENCODER_SLACK = 0.02
"""m of wheel travel a stopped robot may show between two encoder readings around a link's failure
(its motors ramping down, a nudge); :meth:`OdometryPoses.same_robot`."""


TURNING = 0.01
"""m/s: a wheel at least this fast at a link's failure kept turning that way (:meth:`OdometryPoses.same_robot`)."""


class OdometryPoses:
    """Dead reckoning from each robot's encoders, starting at its configured ``initial_pose``.

    A robot whose link is down is absent until it is back; its encoders kept counting on the
    robot, so the first reading after a reconnect integrates the whole gap as one step.

    Args:
        platform: where the robots' drivers are (read through :meth:`Platform.driver` every time,
            so a reopened link is used and a dropped one is not).
        config: robots with ``initial_pose`` and the wheel geometry.
    """

    def __init__(self, platform: Platform, config: Config) -> None:
        from .config import ConfigError

        self.platform = platform
        self.geometry = config.geometry
        self._pose: dict[str, Pose] = {}
        for robot in config.robots:
            if robot.initial_pose is None:
                raise ConfigError(config.source, [f"robots: robot {robot.robot_id} needs initial_pose for odometry"])
            self._pose[robot.robot_id] = Pose(*robot.initial_pose, stamp=platform.now())
        self._last: dict[str, tuple[int, int]] = {}
        self._read_at: dict[str, float] = {}
        """Robot id → its driver's clock (s) at its last encoder reading."""
        self._speeds: dict[str, tuple[float, float]] = {}
        """Robot id → its wheels' speeds (m/s) between its last two readings."""
        for robot_id in self._pose:
            driver = platform.driver(robot_id)
            driver.reset_encoders()
            self._last[robot_id] = (0, 0)
            self._read_at[robot_id] = driver.clock.now()

    def poses(self, now: float) -> dict[str, Pose]:
        out = {}
        for robot_id in self._pose:
            pose = self.read(robot_id)
            if pose is not None:
                out[robot_id] = pose
        return out

    def read(self, robot_id: str) -> Pose | None:
        """One robot's pose from its encoders now, or None while its link is down.

        Touches that robot's state only, so robots may be read on their own links' threads.
        """
        try:
            driver = self.platform.driver(robot_id)
            encoders = driver.read_encoders()
            stamp = driver.clock.now()
        except KheperaError as error:
            log.debug("robot %s: no odometry this period: %s", robot_id, error)
            return None
        last, then = self._last[robot_id], self._read_at[robot_id]
        self._last[robot_id], self._read_at[robot_id] = (encoders.left, encoders.right), stamp
        left = driver.profile.pulses_to_m(encoders.left - last[0])
        right = driver.profile.pulses_to_m(encoders.right - last[1])
        if stamp > then:
            self._speeds[robot_id] = (left / (stamp - then), right / (stamp - then))
        self._pose[robot_id] = _dead_reckon(self._pose[robot_id], left, right, self.geometry.axle_track, stamp)
        return self._pose[robot_id]

    def same_robot(self, robot_id: str, driver: Khepera3, until: float) -> str:
        """Whether a reopened link's ``driver`` may reach ``robot_id``, by its encoders ('' if it may,
        else why not). Each wheel may have travelled since the last reading :data:`ENCODER_SLACK`, and
        as far as the fastest a wheel turns from that reading ``until`` (s, the driver's clock: when its
        last stop was acknowledged, or now when it could not be sent), but only the way it was turning
        (a firmware without a watchdog keeps its set-point; a wheel slower than :data:`TURNING` may have
        been told either way; a last command that reversed a wheel is not known here: that robot is
        refused, the safe way). A robot
        started afresh reads about minus what it drove, another one counts of its own. A plausibility
        check, not a proof: a robot that drove alike, or a fresh one before much driving, passes."""
        encoders = driver.read_encoders()
        last = self._last[robot_id]
        travel = [driver.profile.pulses_to_m(now - then) for now, then in zip(encoders, last, strict=True)]
        reach = driver.profile.max_wheel_speed * max(0.0, until - self._read_at[robot_id])
        speeds = self._speeds.get(robot_id, (0.0, 0.0))
        for wheel, (moved, speed) in enumerate(zip(travel, speeds, strict=True)):
            low, high = -reach, reach
            if speed >= TURNING:
                low = 0.0
            elif speed <= -TURNING:
                high = 0.0
            if not low - ENCODER_SLACK <= moved <= high + ENCODER_SLACK:
                return (
                    f"its encoders read {travel[0]:+.2f} m and {travel[1]:+.2f} m of wheel travel since its last "
                    f"reading, where its {('left', 'right')[wheel]} wheel could have gone {low - ENCODER_SLACK:+.2f} "
                    f"to {high + ENCODER_SLACK:+.2f} m: the reopened port reaches another robot (an adapter plugged "
                    "in in its place, a robot restarted meanwhile)"
                )
        return ""

    def close(self) -> None:
        """Nothing to release (the drivers belong to the platform)."""


def _dead_reckon(pose: Pose, left: float, right: float, axle_track: float, stamp: float) -> Pose:
    """``pose`` moved by wheel travels ``left``/``right`` (m) on an axle of ``axle_track`` m (mid-point rule)."""
    distance, turn = (left + right) / 2, (right - left) / axle_track
    mid = pose.theta + turn / 2
    return Pose(
        pose.x + distance * math.cos(mid), pose.y + distance * math.sin(mid), wrap_angle(pose.theta + turn), stamp
    )


class CameraView(NamedTuple):
    """The newest frame the tracker read, the markers it detected in it and their floor poses (m, m, rad)."""

    frame: Frame
    detections: list[Detection]
    observations: dict[int, list[tuple[float, float, float]]]


class CameraPoses:
    """Poses only through the ceiling camera and the tracker.

    A frame is taken every 1/``rate`` s; between frames, and to make up for the
    camera's latency, every robot's track is predicted to the command time. A
    robot whose marker has not been seen for the tracker's ``lost_after`` is
    absent, and the runtime stops it.

    Args:
        frames: the camera (any :class:`tracker.sources.FrameSource`); closed with this source.
        pipeline: a :class:`tracker.pipeline.MarkerTracker`.
        robot_markers: marker id → robot id.
        rate: frames per second.

    Obstacles wearing a marker are tracked too (:meth:`obstacles`): the paper's camera gives "the
    positions and orientation of the robots and the obstacles to avoid".
    """

    def __init__(
        self, frames: FrameSource, pipeline: MarkerTracker, robot_markers: dict[int, str], rate: float
    ) -> None:
        self.frames = frames
        self.pipeline = pipeline
        self.robot_markers = robot_markers
        self.obstacle_markers = {s.name: mid for mid, s in pipeline.markers.items() if s.kind == "obstacle"}
        """obstacle key → its marker id."""
        self.period = 1.0 / rate
        self._next = -float("inf")
        self.latest: CameraView | None = None
        """The newest frame read and what the tracker found in it (None before the first)."""
        intrinsics = pipeline.camera.intrinsics
        self.size = (intrinsics.width, intrinsics.height)
        """px, the image size the calibration was made at."""
        self.wrong_size = ""
        """Why the latest frame was not tracked: its size is not the calibration's ('' when it is)."""

    def _take_frame(self, now: float) -> None:
        """Process a frame if one is due at ``now`` (s): one every period, whatever the loop's rounding.
        A frame of another size than the calibration's is not tracked (its poses would be wrong)."""
        if now + 1e-9 >= self._next:
            frame = self.frames.read()
            if frame is not None:
                height, width = frame.image.shape[:2]
                if (width, height) != self.size:
                    self.wrong_size = (
                        f"the camera gives {width}x{height} frames, but its calibration was made at "
                        f"{self.size[0]}x{self.size[1]}: calibrate this camera mode (tracker-calibrate "
                        "intrinsics and floor), or set the camera to the calibration's size"
                    )
                else:
                    self.wrong_size = ""
                    observations = self.pipeline.process(frame.image, frame.stamp)
                    self.latest = CameraView(frame, self.pipeline.last_detections, observations)
            self._next = now + self.period - 1e-6

    @property
    def source_ended(self) -> bool:
        """Whether the frames come from a recording that has no more (a live camera never ends)."""
        return bool(getattr(self.frames, "ended", False))

    def reference_ids(self) -> list[int]:
        """The calibration's floor reference markers this camera watches, by id."""
        return sorted(mid for mid, spec in self.pipeline.markers.items() if spec.kind == "reference")

    def reference_offsets(self, now: float) -> dict[int, float]:
        """m, how far each floor reference marker seen lately (within the tracker's ``lost_after``)
        is from where the calibration surveyed it, by marker id: a camera moved since its calibration
        moves them all (none seen: empty)."""
        self._take_frame(now)
        tracker = self.pipeline.tracker
        offsets = {}
        for mid, spec in self.pipeline.markers.items():
            track = tracker.tracks.get(mid)
            if spec.kind != "reference" or spec.position is None or track is None:
                continue
            if track.age(now) <= tracker.lost_after:
                offsets[mid] = math.hypot(track.x - spec.position[0], track.y - spec.position[1])
        return offsets

    def poses(self, now: float) -> dict[str, Pose]:
        self._take_frame(now)
        tracker = self.pipeline.tracker
        predicted = tracker.predicted(now)
        return {
            robot: Pose(*predicted[mid], stamp=tracker.tracks[mid].stamp)
            for mid, robot in self.robot_markers.items()
            if mid in predicted
        }

    def markers(self, now: float) -> dict[int, Pose]:
        """Every tracked marker's pose predicted to ``now`` (s), by marker id: the robots' and, when the
        pipeline watches them (``camera_poses(unassigned=True)``), markers no robot is configured with."""
        self._take_frame(now)
        tracker = self.pipeline.tracker
        return {
            mid: Pose(*pose, stamp=tracker.tracks[mid].stamp)
            for mid, pose in tracker.predicted(now).items()
            if self.pipeline.markers[mid].kind == "robot"
        }

    def obstacles(self, now: float, configured: tuple[Circle, ...]) -> tuple[list[Circle], dict[str, float]]:
        """The ``configured`` obstacles where the camera sees them at ``now`` (s), with their tracked
        velocity (m/s), and the age (s) of each marked one's position (inf: never seen).

        An obstacle with no marker stays where the configuration puts it; one whose marker has not
        been seen lately is kept at its last place, standing still.
        """
        self._take_frame(now)
        tracks = self.pipeline.tracker.tracks
        placed, ages = [], {}
        for circle in configured:
            marker = self.obstacle_markers.get(circle.key)
            track = None if marker is None else tracks.get(marker)
            if marker is not None:
                ages[circle.key] = math.inf if track is None else track.age(now)
            if track is None:
                placed.append(circle)
            elif track.age(now) <= self.pipeline.tracker.lost_after:
                x, y, _ = track.predict(now, self.pipeline.tracker.prediction_horizon)
                placed.append(circle._replace(x=x, y=y, vx=track.vx, vy=track.vy))
            else:
                placed.append(circle._replace(x=track.x, y=track.y, vx=0.0, vy=0.0))
        return placed, ages

    def close(self) -> None:
        self.frames.close()


def marker_table(config: Config, worn: dict[str, int] | None = None) -> dict[int, MarkerSpec]:
    """Marker id → :class:`tracker.markers.MarkerSpec` for the configuration's robots and obstacles.

    ``worn`` overrides the marker a robot wears (what the synthetic camera renders when a test
    stages a swap); without it, the table is what the tracker expects.
    """
    from tracker import markers

    cam = config.camera
    assert cam is not None
    worn = worn or {}
    robots: dict[str, int] = {}
    for r in config.robots:  # a robot the configuration gives no marker may still wear one (--identify)
        marker = worn.get(r.robot_id, r.marker)
        if marker is not None:
            robots[r.robot_id] = marker
    obstacles = {
        config.obstacles[i].key: (marker, config.obstacles[i].radius) for i, marker in cam.obstacle_markers.items()
    }
    return markers.marker_table(
        robots,
        obstacles,
        size=cam.marker_size,
        robot_height=cam.robot_marker_height,
        obstacle_height=cam.obstacle_marker_height,
    )


def camera_poses(
    config: Config,
    camera_model: CameraModel,
    frames: FrameSource,
    *,
    unassigned: bool = False,
    references: Mapping[int, MarkerSpec] | None = None,
) -> CameraPoses:
    """The tracker pipeline for the configuration's markers on ``camera_model``, reading ``frames``.

    ``unassigned``: also track every other marker of the dictionary as a robot marker (at the robots'
    marker height), for ``--identify``, which finds out which marker each robot wears.
    ``references``: the calibration's floor reference markers, tracked too, so that where they are
    seen can be compared with where they were surveyed (:meth:`CameraPoses.reference_offsets`); an id
    the configuration gives a robot or an obstacle is left out.
    """
    from tracker.detect import MarkerDetector
    from tracker.pipeline import MarkerTracker, expected_marker_pixels
    from tracker.tracks import Tracker

    cam = config.camera
    assert cam is not None
    specs = marker_table(config)
    floor = {mid: spec for mid, spec in (references or {}).items() if mid not in specs}
    if unassigned:
        specs = {**unassigned_markers(config, set(specs) | set(floor)), **specs}
    pixels = expected_marker_pixels(camera_model, specs)  # the markers on robots and obstacles set the scale
    specs = {**floor, **specs}
    detector = MarkerDetector(cam.dictionary, allowed_ids=specs, marker_pixels=pixels)
    tracker = Tracker(max_speed=2.0 * config.controller.v_max + 0.1, lost_after=0.5)
    pipeline = MarkerTracker(camera_model, specs, detector, tracker)
    robots = {r.marker: r.robot_id for r in config.robots if r.marker is not None}
    return CameraPoses(frames, pipeline, robots, cam.rate)


def unassigned_markers(config: Config, taken: set[int]) -> dict[int, MarkerSpec]:
    """A robot-marker spec for every id of the camera's dictionary not in ``taken``."""
    from tracker.markers import MarkerSpec, get_dictionary

    cam = config.camera
    assert cam is not None
    count = get_dictionary(cam.dictionary).bytesList.shape[0]
    return {
        mid: MarkerSpec(mid, "robot", cam.marker_size, cam.robot_marker_height, name=f"marker {mid}")
        for mid in range(count)
        if mid not in taken
    }
