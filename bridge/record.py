"""The run's recording (``run.mcap``) and the channels of the live view, in Foxglove's well-known schemas.

One :class:`Recorder` per run owns a foxglove-sdk :class:`foxglove.Context`: the channels below are
created in it, and every sink attached to it gets the same messages: the MCAP writer (``run.mcap``
in the run folder, unless ``--no-record``) and the live WebSocket server (:mod:`bridge.live`, with
``--live``). The recorder is a :class:`bridge.runlog.RowListener` (it sees every step's rows as
they are logged) and takes the runtime's events as they happen; every timestamp is the run's
clock (virtual time in mock mode, the real monotonic clock on the lab path), in ns.

Channels (docs/recording.md):

* ``/tf`` ``foxglove.FrameTransforms``: ``world`` → ``arena`` (identity), with each scene;
* ``/arena`` ``foxglove.SceneUpdate``: the arena, robots (bodies with heading, red when the safety
  stopped them), the active nodes and which robot holds which, the main target and its path, the
  obstacles and their influence circles, the limit cycle each avoiding robot follows; at
  ``recording.scene_rate`` Hz (and the last step), the whole scene (previous entities deleted
  first), so any message alone shows the run;
* ``/robot/<id>/pose`` ``foxglove.PoseInFrame`` (measured) and, in mock mode, ``/robot/<id>/truth``;
* ``/robot/<id>/control`` JSON: the step's log row (t, node, d, V, v, ω, mode, obstacle, left,
  right, safety, x, y, θ …; NaN as null);
* ``/camera/image`` ``foxglove.CompressedImage`` (JPEG, at ``recording.camera_rate`` Hz) and
  ``/camera/annotations`` ``foxglove.ImageAnnotations`` (marker outlines, ids and floor poses),
  with a camera only;
* ``/events`` ``foxglove.Log``: run start and end, the runtime's events (latched safety stops, link
  failures and rejoins, stuck or oscillating robots) and every safety stop as it begins (once per
  kind) and ends.

The configuration and the run's facts (version, command line) are MCAP metadata records.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import foxglove
from foxglove import Channel
from foxglove.channels import (
    CompressedImageChannel,
    FrameTransformsChannel,
    ImageAnnotationsChannel,
    LogChannel,
    PoseInFrameChannel,
    SceneUpdateChannel,
)
from foxglove.messages import (
    ArrowPrimitive,
    CircleAnnotation,
    Color,
    CompressedImage,
    CylinderPrimitive,
    FrameTransform,
    FrameTransforms,
    ImageAnnotations,
    LinePrimitive,
    LinePrimitiveLineType,
    Log,
    LogLevel,
    Point2,
    Point3,
    PointsAnnotation,
    PointsAnnotationType,
    Pose,
    PoseInFrame,
    Quaternion,
    SceneEntity,
    SceneEntityDeletion,
    SceneEntityDeletionType,
    SceneUpdate,
    TextAnnotation,
    TextPrimitive,
    Timestamp,
    Vector3,
)

from .config import Config
from .control.avoidance import Circle
from .control.formation import Formation
from .runfolder import OutputError
from .runlog import COLUMNS, stop_kind
from .signals import shielded

__all__ = [
    "ARENA_FRAME",
    "CONTROL_FIELDS",
    "Recorder",
    "arena_scene",
    "control_message",
    "nanoseconds",
]

log = logging.getLogger(__name__)

SDK_LOG = "foxglove.log_sink_set"
"""The logger foxglove-sdk reports a failed write on (once per message it could not log)."""


class _WriteFailures(logging.Filter):
    """The SDK's reports that the recording could not be written (a full disk: one per message
    thereafter, ~80 lines in 3 s): the first said once in this program's words, the rest dropped."""

    def __init__(self, path: Path) -> None:
        super().__init__()
        self.path = path
        self.failed = ""

    def filter(self, record: logging.LogRecord) -> bool:
        text = record.getMessage()
        if "McapError" not in text:
            return True
        if not self.failed:
            self.failed = text.split("message: ", 1)[-1]
            log.error("the recording %s could not be written from here on: %s", self.path, _io_reason(self.failed))
        return False


def _io_reason(text: str) -> str:
    """The operating system's words in an SDK error (``… message: "No space left on device" …``)."""
    found = text.split('message: "', 1)
    return found[1].split('"', 1)[0] if len(found) > 1 else text


ARENA_FRAME = "arena"
"""The frame every scene entity and pose is in: the arena's floor, x and y in m, z up."""
WORLD_FRAME = "world"
CAMERA_FRAME = "camera"
ENCODER_BACKLOG = 8
"""Camera frames handed to the image encoder and not yet written, at most (the loop waits beyond)."""
ENCODER_WAIT = 5.0
"""s: how long closing the recording waits for the image encoder's last frames."""
JPEG_QUALITY = 80
"""Of the recorded camera images (0-100): markers stay readable (``--camera-source RUN.mcap`` re-tracks them)."""
PATH_STEP = 0.5
"""s between the points of the main target's drawn path."""
CIRCLE_POINTS = 48
BODY_HEIGHT = 0.05
"""m, the height the robots' bodies are drawn (a Khepera III is about 5 cm tall)."""
PALETTE = (
    (0.12, 0.47, 0.71),
    (1.0, 0.5, 0.05),
    (0.17, 0.63, 0.17),
    (0.58, 0.4, 0.74),
    (0.55, 0.34, 0.29),
    (0.89, 0.47, 0.76),
    (0.5, 0.5, 0.5),
    (0.74, 0.74, 0.13),
    (0.09, 0.75, 0.81),
)
"""The robots' colours (matplotlib's tab10 without its red: red is for stops and obstacles)."""
OBSTACLE = (0.84, 0.15, 0.16)
RED = Color(r=0.84, g=0.15, b=0.16, a=1.0)
GREY = Color(r=0.3, g=0.3, b=0.3, a=1.0)
BLACK = Color(r=0.0, g=0.0, b=0.0, a=1.0)
CONTROL_FIELDS = (*(c for c in COLUMNS if c != "robot"), "cycle_x", "cycle_y", "cycle_radius")
"""The keys of a ``/robot/<id>/control`` message: the log's columns but ``robot`` (in the topic), and the
limit cycle followed while avoiding (centre, R_c; m)."""
_NUMBER = {"type": ["number", "null"]}
CONTROL_SCHEMA: dict[str, Any] = {
    "title": "formation.Control",
    "type": "object",
    "description": "One robot's log row of one control step (SI units: m, s, rad, m/s, rad/s).",
    "properties": {
        **{key: _NUMBER for key in CONTROL_FIELDS},
        "node": {"type": ["integer", "null"]},
        "left": {"type": ["integer", "null"]},
        "right": {"type": ["integer", "null"]},
        "mode": {"type": "string"},
        "obstacle": {"type": "string"},
        "safety": {"type": "string"},
    },
}


def nanoseconds(t: float) -> int:
    """``t`` s on the run's clock as the integer ns MCAP and Foxglove use (a time before 0 is 0)."""
    return max(0, round(t * 1e9))


def _stamp(t: float) -> Timestamp:
    ns = nanoseconds(t)
    return Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)


def _colour(rgb: tuple[float, float, float], alpha: float = 1.0) -> Color:
    return Color(r=rgb[0], g=rgb[1], b=rgb[2], a=alpha)


def _yaw(theta: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=math.sin(theta / 2), w=math.cos(theta / 2))


def _pose(x: float, y: float, z: float = 0.0, theta: float = 0.0) -> Pose:
    return Pose(position=Vector3(x=x, y=y, z=z), orientation=_yaw(theta))


def _circle(x: float, y: float, radius: float, colour: Color, thickness: float = 0.006) -> LinePrimitive:
    """A circle of ``radius`` m around (``x``, ``y``) m on the floor."""
    points = [
        Point3(x=x + radius * math.cos(a), y=y + radius * math.sin(a), z=0.002)
        for a in (2 * math.pi * k / CIRCLE_POINTS for k in range(CIRCLE_POINTS))
    ]
    return LinePrimitive(type=LinePrimitiveLineType.LineLoop, thickness=thickness, points=points, color=colour)


def _finite(value: Any) -> bool:
    return isinstance(value, float | int) and not isinstance(value, bool) and math.isfinite(value)


def _numbers(row: dict[str, Any], keys: tuple[str, ...]) -> list[float] | None:
    """The row's values at ``keys`` as floats, or None when one is absent or not finite."""
    values = [row.get(key) for key in keys]
    return [float(v) for v in values] if all(_finite(v) for v in values) else None  # type: ignore[arg-type]


def _disc(x: float, y: float, radius: float, height: float, colour: Color) -> CylinderPrimitive:
    return CylinderPrimitive(
        pose=_pose(x, y, height / 2),
        size=Vector3(x=2 * radius, y=2 * radius, z=height),
        bottom_scale=1.0,
        top_scale=1.0,
        color=colour,
    )


class _StaticScene:
    """What does not move during a run: the arena's outline, the obstacles with their influence circles
    (R_I = R_O + R_r + Δ), the main target's path over the run's duration."""

    def __init__(self, config: Config, formation: Formation) -> None:
        a = config.arena
        corners = [(a.x_min, a.y_min), (a.x_max, a.y_min), (a.x_max, a.y_max), (a.x_min, a.y_max)]
        outline = LinePrimitive(
            type=LinePrimitiveLineType.LineLoop,
            thickness=0.01,
            points=[Point3(x=x, y=y, z=0.0) for x, y in corners],
            color=BLACK,
        )
        steps = max(1, math.ceil(config.duration / PATH_STEP))
        path_points = [formation.target(config.duration * k / steps) for k in range(steps + 1)]
        path = LinePrimitive(
            type=LinePrimitiveLineType.LineStrip,
            thickness=0.004,
            points=[Point3(x=p.x, y=p.y, z=0.001) for p in path_points],
            color=GREY,
        )
        self.arena = [outline, path]
        self.obstacles = {o.key: self.obstacle(o, config) for o in config.obstacles}
        self._where = {o.key: (o.x, o.y) for o in config.obstacles}

    def placed(self, o: Circle, config: Config) -> dict[str, Any]:
        """The primitives of obstacle ``o`` where it is now: the ones built at the start while it is
        still there (most obstacles never move: no new primitives every step)."""
        if self._where.get(o.key) == (o.x, o.y):
            return self.obstacles[o.key]
        return self.obstacle(o, config)

    @staticmethod
    def obstacle(o: Circle, config: Config) -> dict[str, Any]:
        """An obstacle's body (10 cm tall), its influence circle and its key."""
        influence = config.controller.influence_radius(o.radius)
        label = TextPrimitive(
            pose=_pose(o.x, o.y, 0.15), billboard=True, font_size=12, scale_invariant=True, color=RED, text=o.key
        )
        return {
            "cylinders": [_disc(o.x, o.y, o.radius, 0.1, _colour(OBSTACLE, 0.8))],
            "lines": [_circle(o.x, o.y, influence, _colour(OBSTACLE, 0.6), 0.004)],
            "texts": [label],
        }


def arena_scene(
    config: Config,
    formation: Formation,
    t: float,
    stamp: float,
    rows: Iterable[dict[str, Any]],
    static: _StaticScene | None = None,
    obstacles: Sequence[Circle] | None = None,
) -> SceneUpdate:
    """The whole arena at nominal time ``t`` (s) as one scene update stamped ``stamp`` (s, run's clock).

    ``rows`` are the step's log rows (a row's ``cycle``, a :class:`bridge.control.avoidance.Circle`,
    is the limit cycle its robot follows). ``obstacles``: where they are now (None: where the
    configuration puts them). Every entity is in :data:`ARENA_FRAME`; the update deletes every
    previous entity first, so it stands alone.
    """
    static = static or _StaticScene(config, formation)
    time = _stamp(stamp)
    entities = [SceneEntity(timestamp=time, frame_id=ARENA_FRAME, id="arena", lines=static.arena)]
    placed = static.obstacles if obstacles is None else {o.key: static.placed(o, config) for o in obstacles}
    for key, primitives in placed.items():
        entities.append(SceneEntity(timestamp=time, frame_id=ARENA_FRAME, id=key, **primitives))
    entities.append(_structure(formation, t, time))
    radius = config.geometry.body_radius
    colours = {r.robot_id: PALETTE[i % len(PALETTE)] for i, r in enumerate(config.robots)}
    entities.extend(_robot(row, radius, colours.get(row["robot"], PALETTE[0]), time) for row in rows)
    return SceneUpdate(
        deletions=[SceneEntityDeletion(timestamp=time, type=SceneEntityDeletionType.All)], entities=entities
    )


def _structure(formation: Formation, t: float, time: Timestamp) -> SceneEntity:
    """The main target and the active nodes at ``t`` (s), each node labelled with its id."""
    target = formation.target(t)
    nodes = formation.active_nodes(t)
    cylinders = [_disc(target.x, target.y, 0.02, 0.02, BLACK)]
    cylinders += [_disc(n.x, n.y, 0.012, 0.01, GREY) for n in nodes.values()]
    texts = [
        TextPrimitive(
            pose=_pose(n.x, n.y, 0.05), billboard=True, font_size=11, scale_invariant=True, color=GREY, text=f"node {i}"
        )
        for i, n in nodes.items()
    ]
    arrow = ArrowPrimitive(
        pose=_pose(target.x, target.y, 0.02, target.theta),
        shaft_length=0.08,
        shaft_diameter=0.008,
        head_length=0.03,
        head_diameter=0.02,
        color=BLACK,
    )
    return SceneEntity(
        timestamp=time, frame_id=ARENA_FRAME, id="structure", cylinders=cylinders, texts=texts, arrows=[arrow]
    )


def _robot(row: dict[str, Any], radius: float, rgb: tuple[float, float, float], time: Timestamp) -> SceneEntity:
    """One robot's entity: its body and heading where measured, its line to the node it holds, its limit cycle."""
    rid = row["robot"]
    entity: dict[str, Any] = {"cylinders": [], "arrows": [], "lines": [], "texts": []}
    stopped = row.get("mode") == "stopped" and bool(row.get("safety"))
    colour = _colour(rgb)
    position = _numbers(row, ("x", "y"))
    if position is not None:
        x, y = position
        body = _colour(OBSTACLE if stopped else rgb, 0.7)
        entity["cylinders"].append(_disc(x, y, radius, BODY_HEIGHT, body))
        if _finite(row.get("theta")):
            theta = float(row["theta"])
            entity["arrows"].append(
                ArrowPrimitive(
                    pose=_pose(x, y, BODY_HEIGHT + 0.005, theta),
                    shaft_length=radius,
                    shaft_diameter=0.01,
                    head_length=0.03,
                    head_diameter=0.03,
                    color=BLACK,
                )
            )
        label = f"{rid} {row.get('mode', '')}" + (f": {row['safety']}" if stopped else "")
        entity["texts"].append(
            TextPrimitive(
                pose=_pose(x, y, 0.12), billboard=True, font_size=12, scale_invariant=True, color=colour, text=label
            )
        )
        node = _numbers(row, ("node_x", "node_y"))
        if node is not None:
            link = [Point3(x=x, y=y, z=0.003), Point3(x=node[0], y=node[1], z=0.003)]
            entity["lines"].append(LinePrimitive(thickness=0.003, points=link, color=colour))
    cycle = row.get("cycle")
    if cycle is not None:
        entity["lines"].append(_circle(cycle.x, cycle.y, cycle.radius, colour, 0.004))
    return SceneEntity(timestamp=time, frame_id=ARENA_FRAME, id=f"robot {rid}", **entity)


def control_message(row: dict[str, Any]) -> dict[str, Any]:
    """A log row as a ``/robot/<id>/control`` message: :data:`CONTROL_FIELDS` present in it, NaN as None."""
    row = dict(row)
    cycle = row.pop("cycle", None)
    if cycle is not None:
        row.update(cycle_x=cycle.x, cycle_y=cycle.y, cycle_radius=cycle.radius)
    message = {}
    for key in CONTROL_FIELDS:
        if key in row:
            value = row[key]
            message[key] = None if isinstance(value, float) and not math.isfinite(value) else value
    return message


def image_annotations(view: Any, stamp: float, robot_markers: dict[int, str]) -> ImageAnnotations:
    """The markers of a :class:`bridge.poses.CameraView` drawn on its frame: outline, id, floor pose (m, °)."""
    time = _stamp(stamp)
    points, texts = [], []
    for detection in view.detections:
        corners = [Point2(x=float(u), y=float(v)) for u, v in detection.corners.reshape(-1, 2)]
        known = detection.marker_id in view.observations
        colour = Color(r=0.1, g=0.9, b=0.1, a=1.0) if known else RED
        points.append(
            PointsAnnotation(
                timestamp=time, type=PointsAnnotationType.LineLoop, points=corners, outline_color=colour, thickness=3.0
            )
        )
        name = robot_markers.get(detection.marker_id, "")
        label = f"{detection.marker_id}" + (f" (robot {name})" if name else "")
        if known:
            x, y, theta = view.observations[detection.marker_id][0]
            label += f" x={x:.3f} y={y:.3f} θ={math.degrees(theta):.0f}°"
        texts.append(
            TextAnnotation(
                timestamp=time,
                position=corners[0],
                text=label,
                font_size=14.0,
                text_color=colour,
                background_color=Color(r=0.0, g=0.0, b=0.0, a=0.6),
            )
        )
    return ImageAnnotations(timestamp=time, circles=list[CircleAnnotation](), points=points, texts=texts)


class _ImageEncoder:
    """JPEG-encodes and logs camera frames on a thread of its own: the loop only hands them over.

    An image costs milliseconds to encode (OpenCV releases the GIL meanwhile, so the second core
    does it); frames are kept in order, :data:`ENCODER_BACKLOG` at most: the loop waits only when
    the encoder is that many images behind (a machine far too busy).
    """

    def __init__(self, images: Any, annotations: Any, markers: dict[int, str]) -> None:
        self.images = images
        self.annotations = annotations
        self.markers = markers
        self.failed: str | None = None
        """Why an image could not be written (the first time), for the log."""
        self._queue: queue.Queue[Any] = queue.Queue(maxsize=ENCODER_BACKLOG)
        self._thread = threading.Thread(target=self._run, name="recording: camera images", daemon=True)
        self._thread.start()

    def put(self, view: Any) -> None:
        """Record a :class:`bridge.poses.CameraView`'s frame and markers (soon, on the encoder's thread)."""
        self._queue.put(view)

    def _run(self) -> None:
        while (view := self._queue.get()) is not None:
            try:
                self._write(view)
            except Exception as error:  # a bad frame must not end the thread: the next ones are recorded
                if self.failed is None:
                    self.failed = f"camera image at {view.frame.stamp:.3f} s not recorded: {error}"
                    log.error("%s", self.failed)

    def _write(self, view: Any) -> None:
        import cv2

        ok, jpeg = cv2.imencode(".jpg", view.frame.image, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        if not ok:
            raise ValueError("JPEG encoding failed")
        stamp = view.frame.stamp
        ns = nanoseconds(stamp)
        image = CompressedImage(timestamp=_stamp(stamp), frame_id=CAMERA_FRAME, data=jpeg.tobytes(), format="jpeg")
        self.images.log(image, log_time=ns)
        self.annotations.log(image_annotations(view, stamp, self.markers), log_time=ns)

    def close(self) -> None:
        """Write the frames handed over, then end the thread (waiting :data:`ENCODER_WAIT` s at most)."""
        try:
            self._queue.put(None, timeout=ENCODER_WAIT)
        except queue.Full:
            log.error("the camera images still queued are not recorded (the encoder is stuck)")
        self._thread.join(timeout=ENCODER_WAIT)


class Recorder:
    """The run's channels in one foxglove-sdk context, written to ``path`` (MCAP) when one is given.

    Feed it as a :class:`bridge.runlog.RowListener` (``run_log.listeners.append(recorder)``) and as an
    event listener of the runtime (``runtime.event_listeners.append(recorder.event)``); say how the
    run ended with :meth:`finish`; :meth:`close` (called by ``RunLog.close``) ends the file, whole,
    whatever ended the run. A live server (:mod:`bridge.live`) attached to :attr:`context` serves
    the same channels.

    Args:
        config: the configuration as it runs (``--speed-scale`` applied: the nodes drawn are the ones followed).
        path: where the MCAP goes (None: no file, the channels only feed a live view); an existing file
            is refused (:class:`bridge.runfolder.OutputError`), nothing is overwritten.
        now: the run's clock (s), which stamps every message.
        camera: gives the newest :class:`bridge.poses.CameraView` (None: no camera, no image channels).
        obstacles: gives the obstacles where the platform knows them now (tracked by the camera, moving
            in the emulated world); None: where the configuration puts them.
        truth: publish ``/robot/<id>/truth`` from the rows' ground truth (mock mode).
        metadata: MCAP metadata records, name → {key: text}.
    """

    def __init__(
        self,
        config: Config,
        path: str | Path | None,
        *,
        now: Callable[[], float],
        camera: Callable[[], Any] | None = None,
        obstacles: Callable[[], Sequence[Circle]] | None = None,
        truth: bool = False,
        metadata: dict[str, dict[str, str]] | None = None,
    ) -> None:
        self.config = config
        self._obstacles = obstacles
        self.path = Path(path) if path is not None else None
        self.now = now
        self.context = foxglove.Context()
        self.formation = Formation(config.formation.trajectory, config.formation.nodes)
        self._static = _StaticScene(config, self.formation)
        self._camera = camera if config.recording.camera_rate > 0 else None
        self._image_period = 1.0 / config.recording.camera_rate if config.recording.camera_rate > 0 else math.inf
        self._next_image: float | None = None
        """s, when the next camera image is due (on the frames' clock)."""
        self._scene_period = 1.0 / config.recording.scene_rate
        self._scene_slack = min(self._scene_period, config.control_period) / 4
        """s, how early a step may come and still draw the scene due (steps come with jitter)."""
        self._next_scene: float | None = None
        """s, when the next arena scene is due (on the run's clock); None: at the first step."""
        self._unscened: tuple[list[dict[str, Any]], float] | None = None
        """The last step's rows and stamp (s) if its scene was not drawn: drawn on closing, so the end shows."""
        self._markers = {r.marker: r.robot_id for r in config.robots if r.marker is not None}
        self._writer: Any = None
        self.steps = 0
        self._stops: dict[str, str] = {}
        """Robot id → the kind of safety stop it is in (:func:`bridge.runlog.stop_kind`), while stopped."""
        self.closed = False
        self._failures: _WriteFailures | None = None
        self._unfinished = ""
        """Why the file could not be finished, when its last writes failed only then."""
        if self.path is not None:
            if self.path.exists():
                raise OutputError(f"{self.path}: exists already; nothing is overwritten, choose another run folder")
            self._failures = _WriteFailures(self.path)
            logging.getLogger(SDK_LOG).addFilter(self._failures)
            self._writer = foxglove.open_mcap(self.path, context=self.context)
            for name, record in (metadata or {}).items():
                self._writer.write_metadata(name, record)
        ctx = self.context
        self.tf = FrameTransformsChannel("/tf", context=ctx)
        self.arena = SceneUpdateChannel("/arena", context=ctx)
        self.events = LogChannel("/events", context=ctx)
        ids = [r.robot_id for r in config.robots]
        self.poses = {rid: PoseInFrameChannel(f"/robot/{rid}/pose", context=ctx) for rid in ids}
        self.truth = {rid: PoseInFrameChannel(f"/robot/{rid}/truth", context=ctx) for rid in ids} if truth else {}
        self.control = {rid: Channel(f"/robot/{rid}/control", schema=CONTROL_SCHEMA, context=ctx) for rid in ids}
        self.image = CompressedImageChannel("/camera/image", context=ctx) if self._camera else None
        self.annotations = ImageAnnotationsChannel("/camera/annotations", context=ctx) if self._camera else None
        self._encoder = _ImageEncoder(self.image, self.annotations, self._markers) if self._camera else None

    @property
    def write_failed(self) -> str:
        """Why the recording could not be written from some point on ('' while it is written)."""
        failures = self._failures
        if failures is not None and failures.failed:
            return _io_reason(failures.failed)
        return self._unfinished

    def step(self, rows: list[dict[str, Any]]) -> None:
        """One step's rows, as logged: the scene, each robot's pose and control row, a camera image when due."""
        if self.closed or not rows:
            return
        stamp = self.now()
        ns = nanoseconds(stamp)
        if self.steps == 0:
            self.event(rows[0]["t"], "", "run started", LogLevel.Info)
        self.steps += 1
        time = _stamp(stamp)
        if self._next_scene is None or stamp >= self._next_scene - self._scene_slack:
            self._scene(rows, stamp)
            self._unscened = None
            self._next_scene = max((self._next_scene or stamp) + self._scene_period, stamp + self._scene_slack)
        else:
            self._unscened = (rows, stamp)
        for row in rows:
            self._robot(row, time, ns)
        if self._camera is not None:
            self._image()

    def _scene(self, rows: list[dict[str, Any]], stamp: float) -> None:
        """The arena scene of one step's ``rows`` at ``stamp`` (s, the run's clock), and its frame."""
        ns = nanoseconds(stamp)
        time = _stamp(stamp)
        world = FrameTransform(
            timestamp=time, parent_frame_id=WORLD_FRAME, child_frame_id=ARENA_FRAME, rotation=_yaw(0.0)
        )
        self.tf.log(FrameTransforms(transforms=[world]), log_time=ns)
        obstacles = None if self._obstacles is None else self._obstacles()
        scene = arena_scene(self.config, self.formation, rows[0]["t"], stamp, rows, self._static, obstacles)
        self.arena.log(scene, log_time=ns)

    def _robot(self, row: dict[str, Any], time: Timestamp, ns: int) -> None:
        rid = row["robot"]
        if rid not in self.control:
            return
        self.control[rid].log(control_message(row), log_time=ns)
        self._stop_event(rid, row)
        for channel, keys in ((self.poses, ("x", "y", "theta")), (self.truth, ("x_true", "y_true", "theta_true"))):
            values = _numbers(row, keys)
            if rid in channel and values is not None:
                x, y, theta = values
                pose = PoseInFrame(timestamp=time, frame_id=ARENA_FRAME, pose=_pose(x, y, 0.0, theta))
                channel[rid].log(pose, log_time=ns)

    def _stop_event(self, rid: str, row: dict[str, Any]) -> None:
        """An event when the safety stops a robot (once per kind of stop) and when it lets it go again."""
        reason = row.get("safety") or ""
        kind = stop_kind(reason) if row.get("mode") == "stopped" and reason else ""
        before = self._stops.get(rid, "")
        if kind == before:
            return
        if kind:
            self._stops[rid] = kind
            self.event(row["t"], rid, f"safety stop: {reason}")
        else:
            del self._stops[rid]
            self.event(row["t"], rid, f"safety stop over ({before})", LogLevel.Info)

    def _image(self) -> None:
        """Hand the newest camera frame to the image encoder, if one came since and it is due."""
        assert self._camera is not None and self._encoder is not None
        view = self._camera()
        if view is None:
            return
        stamp, period = view.frame.stamp, self._image_period
        if self._next_image is not None and stamp < self._next_image - period / 4:
            return  # not due yet (a quarter period early still is: frames come with jitter)
        due = stamp if self._next_image is None else self._next_image
        self._next_image = max(due + period, stamp + 0.75 * period)  # on schedule, no burst after a gap
        self._encoder.put(view)

    def event(self, t: float, robot: str, what: str, level: LogLevel = LogLevel.Warning) -> None:
        """One event of the run at nominal time ``t`` (s), stamped on the run's clock."""
        if self.closed:
            return
        stamp = self.now()
        text = f"t={t:.2f} s robot {robot}: {what}" if robot else f"t={t:.2f} s: {what}"
        entry = Log(timestamp=_stamp(stamp), level=level, message=text, name="formation-bridge")
        self.events.log(entry, log_time=nanoseconds(stamp))

    def finish(self, summary: dict[str, Any]) -> None:
        """The run's end: its reason and verdict as the last event."""
        level = LogLevel.Info if summary.get("ok") else LogLevel.Error
        self.event(summary.get("end_time", 0.0), "", f"run ended: {summary['end_reason']}; {summary['verdict']}", level)

    def close(self) -> None:
        """End the MCAP file (its summary and index written: readable) and the channels; safe to call twice."""
        if self.closed:
            return
        self.closed = True
        with shielded():
            if self._unscened is not None:
                self._scene(*self._unscened)  # the last step: every robot as the run left it
            if self._encoder is not None:
                self._encoder.close()  # its last images go in before the file ends
            if self._writer is not None:
                try:
                    self._writer.close()
                except RuntimeError as error:  # FoxgloveError: the file could not be finished (a full disk)
                    if not self.write_failed:
                        log.error("the recording %s could not be finished: %s", self.path, error)
                        self._unfinished = f"not finished: {error}"
                finally:
                    if self._failures is not None:
                        logging.getLogger(SDK_LOG).removeFilter(self._failures)
            channels: list[Any] = [self.tf, self.arena, self.events, self.image, self.annotations]
            channels += [*self.poses.values(), *self.truth.values(), *self.control.values()]
            for channel in channels:
                if channel is not None:
                    channel.close()
