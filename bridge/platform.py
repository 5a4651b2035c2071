"""The platform seam: everything the runtime needs from the world, and nothing else.

A :class:`Platform` owns the robots' lifetime: it opens every link, gives the
runtime each robot's driver by id, stamped poses of robots (a :class:`Pose`
carries its capture time) and obstacles, the run's clock (now, wait for the next
period), each link's health, and :meth:`Platform.close`, which stops every robot
it can reach and releases every port and frame source. Two implementations pass
one contract suite (``hil/test_platforms.py``): :class:`RealPlatform` (serial,
Bluetooth or TCP ports; poses from the ceiling camera or wheel odometry) and
:class:`bridge.mock.MockPlatform` (a ``sim.World`` on a virtual clock, emulated
links, ground truth, the synthetic camera). The runtime never asks which one it
has.

The runtime gives its per-step link traffic to :meth:`Platform.submit` (a job for one robot's
link) and waits for the answers with :meth:`Platform.wait_for` up to a deadline. The base class runs
each job inline, so the emulator on its virtual clock stays synchronous and deterministic;
:class:`RealPlatform` hands each job to its robot's :class:`bridge.workers.LinkWorker` and returns at
once, so a link that hangs for its driver's timeout holds up that robot alone.
"""

from __future__ import annotations

import functools
import logging
import threading
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any, Protocol, TypeVar

from khepera import Khepera3, KheperaError, LinkClosed
from khepera.clock import Clock, RealClock

from .config import Config, ConfigError
from .control.avoidance import Circle
from .control.pose import Pose
from .signals import shielded
from .workers import LinkWorker, Pending, WorkerPoses, wait_all

if TYPE_CHECKING:
    from .poses import CameraPoses

__all__ = ["Pending", "Platform", "Pose", "PoseSource", "RealPlatform", "resolve_ports"]

log = logging.getLogger(__name__)

T = TypeVar("T")

STOP_WAIT = 3.0
"""s: how long :meth:`Platform.stop_all` waits for the robots' stops (a link's worker may first have to
finish a call to a dead robot, up to its driver's timeout, or a reconnect attempt)."""
WORKER_EXIT_WAIT = 1.0
"""s: how long closing a :class:`RealPlatform` waits, in all, for its link workers' threads to end."""
ODOMETRY_WAIT = 0.5
"""Part of the control period that reading wheel odometry may wait for the robots' encoders."""


class PoseSource(Protocol):
    """Where robot poses come from: ground truth, the camera through the tracker, or odometry."""

    def poses(self, now: float) -> dict[str, Pose]:
        """Robot id → its pose, for the robots seen at ``now`` (s); an unseen robot is absent."""
        ...

    def close(self) -> None:
        """Release what the source holds (a camera, a thread); safe to call twice."""
        ...


class Platform(ABC):
    """Robots, poses and time for one run; :meth:`close` stops every robot it can reach.

    Subclasses open their links in their constructor (closing what they opened if one
    fails) and set :attr:`clock`, :attr:`config` and :attr:`ports`.
    """

    config: Config
    clock: Clock
    ports: dict[str, str]
    """Robot id → what its link is called (device path or URL) in messages."""

    def __init__(self) -> None:
        self._drivers: dict[str, Khepera3] = {}
        self._closed = False
        self._links = threading.Lock()
        """Guards :attr:`_drivers` and :attr:`_closed` (links are dropped and reopened on worker threads)."""
        self._stops: dict[str, Pending[bool]] = {}

    # ------------------------------------------------------------------ robots and links

    @property
    def robot_ids(self) -> tuple[str, ...]:
        """Every configured robot, in configuration order."""
        return tuple(r.robot_id for r in self.config.robots)

    def driver(self, robot_id: str) -> Khepera3:
        """The open driver of ``robot_id``; raises :class:`khepera.LinkClosed` while its link is down."""
        driver = self._drivers.get(robot_id)
        if driver is None or driver.closed:
            raise LinkClosed(f"robot {robot_id}: its link is closed")
        return driver

    def drop(self, robot_id: str) -> None:
        """Give up a failed link: release its port without waiting on a dead robot (no stop sent)."""
        with self._links:
            driver = self._drivers.pop(robot_id, None)
        if driver is not None:
            driver.close(stop=False)

    def reopen(self, robot_id: str) -> Khepera3:
        """Open a fresh link to ``robot_id`` and make it the robot's driver; raises KheperaError while it cannot.

        A platform that is closing opens nothing (a reconnect attempt on a worker may end after
        :meth:`close` began: the link it opened is stopped and closed again, and it raises LinkClosed).
        """
        self.drop(robot_id)
        if self._closed:
            raise LinkClosed(f"robot {robot_id}: the platform is closed")
        driver = self._open(robot_id)
        with self._links:
            late = self._closed
            if not late:
                self._drivers[robot_id] = driver
        if late:
            driver.close()
            raise LinkClosed(f"robot {robot_id}: the platform closed while its link was reopened")
        return driver

    def submit(self, robot_id: str, job: Callable[[], T]) -> Pending[T]:
        """Run ``job`` (calls on ``robot_id``'s link) where that link is driven; its :class:`Pending` outcome.

        Jobs for one robot run one at a time, in submission order. Here they run inline (the pending is
        done on return: synchronous platforms stay deterministic); :class:`RealPlatform` runs them on
        the robot's own worker thread and returns at once.
        """
        return Pending.run(job)

    def wait_for(self, pendings: Iterable[Pending[Any]], deadline: float) -> bool:
        """Wait until every pending is done or the run's clock reaches ``deadline`` (s); whether all are."""
        return wait_all(pendings, deadline, self.clock)

    def link_lag(self, robot_id: str, since: float) -> float:
        """Seconds by which the robot's link is behind the loop, for commands begun at ``since`` (s).

        On real links this is the time the commands took; on emulated links, the byte time charged
        to the link beyond the shared clock. Both are what a late set-point costs.
        """
        return self.driver(robot_id).clock.now() - since

    @abstractmethod
    def _open(self, robot_id: str) -> Khepera3:
        """A new driver on the robot's link (raises KheperaError when the link cannot be opened)."""

    def _open_all(self, on_open: Callable[[str, Khepera3], None] | None = None) -> None:
        """Open every robot's link in turn; if any fails, stop and close those open and raise one error
        naming every link that failed (the others are tried all the same: opening moves no robot, and
        a lab with three unplugged cables hears of the three at once)."""
        failures: list[KheperaError] = []
        try:
            for robot_id in self.robot_ids:
                try:
                    driver = self._open(robot_id)
                except KheperaError as error:
                    failures.append(error)
                    continue
                self._drivers[robot_id] = driver
                if on_open is not None:
                    on_open(robot_id, driver)
            if len(failures) == 1:
                raise failures[0]
            if failures:
                raise type(failures[0])("\n  ".join([f"{len(failures)} links did not open:", *map(str, failures)]))
        except BaseException:
            self.close()
            raise

    # ------------------------------------------------------------------ world

    @abstractmethod
    def poses(self) -> dict[str, Pose]:
        """Robot id → stamped pose, for the robots seen now."""

    def obstacles(self) -> list[Circle]:
        """The obstacles the robots must avoid, where they are now (see :meth:`obstacle_places`)."""
        return self.obstacle_places()[0]

    def obstacle_places(self) -> tuple[list[Circle], dict[str, float]]:
        """The obstacles where they are now, with their velocity (m/s) where known, and for each marked
        obstacle under a camera the age (s) of the camera's latest sight of it (inf: never seen).

        With the camera, marked obstacles are where the tracker sees them (a stale one is kept at its
        last place); otherwise where the configuration puts them (and no ages).
        """
        source = getattr(self, "_source", None)
        if hasattr(source, "obstacles"):
            return source.obstacles(self.now(), self.config.obstacles)  # type: ignore[union-attr]
        return list(self.config.obstacles), {}

    def obstacle_truth(self) -> list[Circle] | None:
        """Where the obstacles really are (emulated worlds), for clearances; None on real robots."""
        return None

    def truth(self) -> dict[str, Pose] | None:
        """Ground-truth poses where the platform knows them (emulated worlds); None on real robots."""
        return None

    def markers(self) -> dict[int, Pose] | None:
        """Marker id → pose of every robot marker the camera tracks now; None without a camera.

        With ``identify`` the camera also tracks markers no robot is configured with.
        """
        source = getattr(self, "_source", None)
        if not hasattr(source, "markers"):
            return None
        return source.markers(self.now())  # type: ignore[union-attr]

    def same_robot(self, robot_id: str, driver: Khepera3, until: float) -> str:
        """Whether a reopened link's ``driver`` may reach ``robot_id`` by what the pose source knows
        ('' if it may, else why not; ``until``: s on its clock, until when it may have driven): wheel
        odometry compares its encoders (:meth:`bridge.poses.OdometryPoses.same_robot`); other sources
        say nothing here (the camera's check turns the robot: :class:`bridge.links.RejoinCheck`)."""
        check = getattr(getattr(self, "_source", None), "same_robot", None)
        return "" if check is None else str(check(robot_id, driver, until))

    @property
    def poses_from(self) -> str:
        """What the poses are, for what collisions are counted on: the pose source, or ``recording``
        when a recording stands in for the camera of robots that are not in it."""
        return self.config.pose_source

    def _camera(self) -> CameraPoses | None:
        """The pose source when it is a camera (mock, real or recorded) through the tracker, else None."""
        source = getattr(self, "_source", None)
        return source if hasattr(source, "latest") else None  # a CameraPoses, whatever built it

    @property
    def has_camera(self) -> bool:
        """Whether poses come from a camera (mock, real or recorded), so that it has frames to record."""
        return self._camera() is not None

    def reference_ids(self) -> list[int]:
        """The calibration's floor reference markers the camera watches (empty without a camera)."""
        camera = self._camera()
        return [] if camera is None else camera.reference_ids()

    def reference_offsets(self) -> dict[int, float]:
        """m, how far each floor reference marker the camera sees now is from where the calibration
        surveyed it, by marker id (empty without a camera, or with none in view)."""
        camera = self._camera()
        return {} if camera is None else camera.reference_offsets(self.now())

    def camera_ended(self) -> bool:
        """Whether the camera is a recording that has given its last frame."""
        camera = self._camera()
        return camera is not None and camera.source_ended

    def camera_problem(self) -> str:
        """Why the camera's frames are not tracked now ('' when they are, or without a camera)."""
        camera = self._camera()
        return "" if camera is None else camera.wrong_size

    def camera_view(self) -> Any:
        """The newest camera frame and the markers found in it (a :class:`bridge.poses.CameraView`), for the
        recording; None without a camera or before its first frame."""
        camera = self._camera()
        return None if camera is None else camera.latest

    def now(self) -> float:
        """The run's clock, s."""
        return self.clock.now()

    @abstractmethod
    def wait_until(self, t: float) -> float:
        """Let time reach ``t`` (s, on :attr:`clock`); return how late the call already was (s, >= 0)."""

    # ------------------------------------------------------------------ lifetime

    @property
    def closed(self) -> bool:
        return self._closed

    def stop_all(self) -> dict[str, bool]:
        """Send a stop to every robot whose link is open, all links at once; robot id → whether it was acknowledged.

        Waits at most :data:`STOP_WAIT` s; a robot whose link is still busy then (a call to a dead robot)
        counts as not stopped, and a later call waits for that same stop instead of queueing another.
        """
        for robot_id in self.robot_ids:
            if robot_id not in self._stops:
                self._stops[robot_id] = self.submit(robot_id, functools.partial(self._stop, robot_id))
        pendings = dict(self._stops)
        self.wait_for(pendings.values(), self.now() + STOP_WAIT)
        stopped = {}
        for robot_id, pending in pendings.items():
            if pending.done():
                del self._stops[robot_id]
                error = pending.error()  # _stop says a link failure itself: this is a closed worker
                if error is not None:
                    log.error("robot %s (%s): could not send stop: %s", robot_id, self.ports.get(robot_id), error)
                stopped[robot_id] = error is None and pending.result()
            else:
                log.error("robot %s (%s): could not send stop: its link is busy", robot_id, self.ports.get(robot_id))
                stopped[robot_id] = False
        return stopped

    def _stop(self, robot_id: str) -> bool:
        """Stop one robot if its link is open (on its link's worker); whether the stop was acknowledged."""
        driver = self._drivers.get(robot_id)
        if driver is None or driver.closed:
            return False
        try:
            driver.stop()
        except KheperaError as error:
            log.error("robot %s (%s): could not send stop: %s", robot_id, self.ports.get(robot_id), error)
            return False
        return True

    def close(self) -> None:
        """Stop every robot it can reach, close every link and source; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        with shielded():
            try:
                self.stop_all()
            finally:
                with self._links:
                    drivers, self._drivers = list(self._drivers.values()), {}
                for driver in drivers:
                    driver.close(stop=False)
                self._release()

    @abstractmethod
    def _release(self) -> None:
        """Release what the subclass holds beyond the drivers (pose source, world)."""

    def __enter__(self) -> Platform:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, error: BaseException | None, traceback: TracebackType | None
    ) -> None:
        self.close()


def resolve_ports(config: Config, overrides: list[str]) -> dict[str, str]:
    """Robot id → device, from ``robots[].port`` and ``--port [ID=]DEVICE`` overrides (which win)."""
    ports = {r.robot_id: r.port for r in config.robots}
    given: dict[str, str] = {}  # robot id → the --port that named it
    for spec in overrides:
        robot_id, sep, device = spec.partition("=")
        if not sep:
            if len(config.robots) != 1:
                raise ConfigError(config.source, [f"--port {spec}: name the robot (ID=DEVICE), the file has several"])
            robot_id, device = config.robots[0].robot_id, spec
        if robot_id not in ports:
            known = ", ".join(repr(r) for r in ports)
            raise ConfigError(config.source, [f"--port {spec}: no robot {robot_id!r} in the file (robots: {known})"])
        if not device:
            raise ConfigError(config.source, [f"--port {spec}: no device after '='"])
        if robot_id in given:  # a slip for another robot's id: that robot would run on the file's port
            raise ConfigError(
                config.source, [f"--port {spec}: robot {robot_id!r} is given twice (first --port {given[robot_id]})"]
            )
        given[robot_id] = spec
        ports[robot_id] = device
    missing = [rid for rid, port in ports.items() if not port]
    if missing:
        raise ConfigError(config.source, [f"robots {missing} have no port (set robots[].port or --port ID=DEVICE)"])
    owners: dict[str, str] = {}
    for rid, port in ports.items():
        if port in owners:
            raise ConfigError(
                config.source,
                [
                    f"robots {owners[port]!r} and {rid!r} are both on {port}: "
                    "every robot needs its own link (--port ID=DEVICE)"
                ],
            )
        owners[str(port)] = rid
    return {rid: str(port) for rid, port in ports.items()}


class RealPlatform(Platform):
    """Real robots on their ports, on the real clock; poses from the ceiling camera or odometry.

    Args:
        config: the validated configuration (``pose_source`` camera or odometry).
        ports: robot id → device path or URL (see :func:`resolve_ports`).
        camera_source: a recorded video to stand in for ``camera.source``.
        pace: replay ``camera_source`` at its recorded rate (False: as fast as it decodes, offline).
        on_open: called with (robot id, driver) after each link opens and answers (start-up lines).
        clock: the run's clock (real time; injectable for tests).
        identify: the camera also tracks markers no robot is configured with (``--identify``).
    """

    def __init__(
        self,
        config: Config,
        ports: Mapping[str, str],
        *,
        camera_source: str | None = None,
        pace: bool = True,
        on_open: Callable[[str, Khepera3], None] | None = None,
        clock: Clock | None = None,
        identify: bool = False,
    ) -> None:
        super().__init__()
        if config.pose_source not in ("camera", "odometry"):
            raise ConfigError(
                config.source,
                [
                    f"pose_source: {config.pose_source!r} (the default) is for --mock; "
                    "on real robots set pose_source: camera or odometry"
                ],
            )
        self.config = config
        self.clock = clock or RealClock()
        self.ports = dict(ports)
        self._recorded = recorded_camera(config, camera_source) is not None
        self._source: PoseSource | None = None
        calibration = camera_calibration(config, camera_source) if config.pose_source == "camera" else None
        self._workers = {rid: LinkWorker(f"link worker of robot {rid}") for rid in self.robot_ids}
        self._open_all(on_open)
        try:
            self._source = self._pose_source(calibration, camera_source, pace, identify)
        except BaseException:
            self.close()
            raise

    @property
    def poses_from(self) -> str:
        return "recording" if self._recorded else self.config.pose_source

    def _open(self, robot_id: str) -> Khepera3:
        return open_robot(robot_id, self.ports[robot_id], self.config, self.clock)

    def _pose_source(self, calibration: Any, camera_source: str | None, pace: bool, identify: bool) -> PoseSource:
        from .poses import OdometryPoses

        if self.config.pose_source == "odometry":  # encoders read on each robot's worker: a mute link holds up no one
            odometry = OdometryPoses(self, self.config)
            wait = ODOMETRY_WAIT * self.config.control_period
            first = odometry.poses(self.clock.now())  # at start-up, in turn: every link has just answered
            return WorkerPoses(odometry, self._workers, self.clock, wait, first)
        return _camera_source(self.config, calibration, camera_source, self.clock, pace, identify)

    def submit(self, robot_id: str, job: Callable[[], T]) -> Pending[T]:
        """Hand ``job`` to ``robot_id``'s link worker and return at once (see :meth:`Platform.submit`)."""
        return self._workers[robot_id].submit(job)

    def poses(self) -> dict[str, Pose]:
        assert self._source is not None
        return self._source.poses(self.clock.now())

    def wait_until(self, t: float) -> float:
        lateness = self.clock.now() - t
        if lateness < 0:
            self.clock.sleep(-lateness)
        return max(0.0, lateness)

    def _release(self) -> None:
        try:
            if self._source is not None:
                self._source.close()
        finally:
            until = self.clock.now() + WORKER_EXIT_WAIT
            for worker in self._workers.values():
                if not worker.close(until - self.clock.now()):
                    log.warning("%s is still in a call to its robot; left to its driver's timeout", worker.name)


def open_robot(robot_id: str, port: str, config: Config, clock: Clock) -> Khepera3:
    """A driver on a real robot's ``port`` that has answered (its firmware version read: a dead link
    fails here, closed again without a stop it could not send)."""
    driver = Khepera3(port, name=f"robot {robot_id} ({port})", geometry=config.geometry, clock=clock)
    try:
        driver.profile  # noqa: B018  (reads the firmware version: fails early on a dead link)
    except BaseException:
        driver.close(stop=False)
        raise
    return driver


def recorded_camera(config: Config, camera_source: str | None) -> str | None:
    """The recording that stands in for the camera: ``--camera-source``, or ``camera.source`` when it
    names a file (a video, a run.mcap) rather than a device or a stream; None for a live camera."""
    if config.pose_source != "camera":
        return None
    if camera_source:
        return camera_source
    source = config.camera.source if config.camera is not None else None
    if source is None or source.isdigit():
        return None
    return source if Path(source).is_file() else None


def camera_calibration(config: Config, camera_source: str | None) -> Any:
    """The camera's :class:`tracker.calibration.Calibration`, read before any link opens: a camera
    section, calibration or source missing, or a calibration that does not load, is a
    :class:`ConfigError` before a robot is reached."""
    from tracker.calibration import Calibration
    from tracker.errors import TrackerError

    cam = config.camera
    if cam is None:
        raise ConfigError(config.source, ["camera: missing; pose_source 'camera' needs a camera section"])
    if not cam.calibration:
        raise ConfigError(config.source, ["camera.calibration: missing; make one with 'tracker-calibrate floor'"])
    if not camera_source and cam.source is None:
        raise ConfigError(config.source, ["camera.source: missing (device index, file or stream URL)"])
    try:
        return Calibration.load(Path(config.source).parent / cam.calibration)
    except TrackerError as error:
        raise ConfigError(config.source, [f"camera: {error}"]) from error


def _camera_source(
    config: Config, calibration: Any, camera_source: str | None, clock: Clock, pace: bool, identify: bool = False
) -> PoseSource:
    """Poses from the live ceiling camera (or a recorded video) through the tracker, with ``calibration``
    (:func:`camera_calibration`)."""
    from tracker.errors import TrackerError
    from tracker.sources import FrameSource, LatestFrameGrabber

    from .poses import camera_poses

    cam = config.camera
    assert cam is not None and (camera_source or cam.source is not None)  # camera_calibration checked
    try:
        recording = recorded_camera(config, camera_source)  # --camera-source, or camera.source naming a file
        if recording:
            frames: FrameSource = recorded_frames(config, recording, clock, pace)
        else:
            assert cam.source is not None
            device = int(cam.source) if cam.source.isdigit() else cam.source
            frames = LatestFrameGrabber(device, cam.latency, clock=clock)
    except TrackerError as error:
        raise ConfigError(config.source, [f"camera: {error}"]) from error
    # the floor references the calibration was made on are watched too, where the markers can tell
    # them (one dictionary): seen elsewhere than surveyed, the camera has moved since
    references = calibration.reference_specs() if calibration.dictionary == cam.dictionary else {}
    return camera_poses(config, calibration.camera, frames, unassigned=identify, references=references)


def _too_sparse(path: str, rate: float | None, max_pose_age: float) -> str:
    """Why a recording of ``rate`` images/s cannot stand in for the camera ('' if it can): its poses
    would go older than ``max_pose_age`` (s) between two images, and every robot would stop and go
    (a newcomer replayed a 5 Hz recording: 20 'obstacle not seen' events and every robot
    'oscillating' in 4 s, with nothing to say why)."""
    if rate is None or rate * max_pose_age > 1.0:
        return ""
    return (
        f"the recording {path}: its images are {rate:.3g} per second, {1 / rate:.2f} s apart, which "
        f"safety.max_pose_age ({max_pose_age:g} s) does not cover: every robot would stop between two of "
        f"them. Record at a recording.camera_rate above {1 / max_pose_age:g} (15, or the camera's own rate), "
        f"or raise safety.max_pose_age above {1 / rate:.2f} s for this replay"
    )


def recorded_frames(config: Config, path: str, clock: Clock, pace: bool) -> Any:
    """A recording standing in for the camera of ``config``: a run's ``run.mcap`` (its ``/camera/image``)
    or a video file.

    Raises :class:`tracker.errors.TrackerError` when it cannot be read, and :class:`ConfigError` when
    its images are too far apart for ``safety.max_pose_age`` (:func:`_too_sparse`).
    """
    from tracker.mcap_source import McapFrames
    from tracker.sources import VideoReplay

    frames = (
        McapFrames(path, clock=clock, pace=pace)
        if Path(path).suffix == ".mcap"
        else VideoReplay(path, clock=clock, pace=pace)
    )
    sparse = _too_sparse(path, frames.rate, config.safety.max_pose_age)
    if sparse:
        frames.close()
        raise ConfigError(config.source, [sparse])
    return frames
