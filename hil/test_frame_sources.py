"""Frame-source conformance: every FrameSource passes the same checks.

The sources under test are the live grabber (on a video file, through ``cv2.VideoCapture``), an
image folder, a video replayed paced and unpaced, a run's recording (``/camera/image`` of an MCAP,
as ``bridge.record`` writes it) paced and unpaced, and the synthetic camera. The recordings are
rendered by the synthetic camera, so their markers are real: the tracker finds them in every
source's frames. Recorded and synthetic sources run on a virtual clock that starts at 100 s (a
stamp counted from zero is not on that clock); the grabber runs in real time.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest

import sim
from khepera import VirtualClock
from khepera.clock import Clock, RealClock
from sim.camera import SyntheticCamera
from tracker.camera import CameraModel, Intrinsics, look_down_pose
from tracker.detect import MarkerDetector
from tracker.markers import marker_table
from tracker.mcap_source import McapFrames
from tracker.sources import Frame, FrameSource, ImageFolder, LatestFrameGrabber, VideoReplay

FRAMES = 6
FPS = 25.0
START = 100.0
"""s: where the virtual clocks of the sources under test start."""
LATENCY = 0.03
K = np.array([[600.0, 0, 319.5], [0, 600.0, 239.5], [0, 0, 1]])
CAMERA = CameraModel(Intrinsics(K, np.array([-0.1, 0.02, 0, 0, 0]), 640, 480), *look_down_pose(0.6, 0.45, 1.5))
MARKERS = marker_table({"1": 1, "2": 2}, {"post": (7, 0.05)}, size=0.1, robot_height=0.07, obstacle_height=0.1)
SOURCES = ("grabber", "folder", "video", "video-unpaced", "mcap", "mcap-unpaced", "synthetic")


def scene() -> tuple[VirtualClock, SyntheticCamera]:
    """Two robots driving through the camera's view past an obstacle, on a clock at START."""
    clock = VirtualClock(START)
    world = sim.World(clock, physics_dt=0.01)
    for robot_id, y in (("1", 0.3), ("2", 0.6)):
        robot = world.add_robot(robot_id, 0.3, y, 0.0)
        for wheel in robot.firmware.wheels:
            wheel.mode = "open_loop"
            wheel.speed = wheel.setpoint = 0.2 * 218720
    world.add_obstacle(0.9, 0.45, 0.05, name="post")
    return clock, SyntheticCamera(world, CAMERA, MARKERS, "DICT_4X4_50", seed=3)


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """FRAMES rendered frames at FPS, as PNGs in ``frames/``, as ``run.avi`` (MJPG) and as ``run.mcap``
    (``/camera/image`` JPEG messages stamped with their capture time, as a run records them)."""
    import foxglove
    from foxglove.channels import CompressedImageChannel
    from foxglove.messages import CompressedImage, Timestamp

    folder = tmp_path_factory.mktemp("recording")
    (folder / "frames").mkdir()
    clock, camera = scene()
    writer = cv2.VideoWriter(str(folder / "run.avi"), cv2.VideoWriter.fourcc(*"MJPG"), FPS, (640, 480), False)
    context = foxglove.Context()
    with foxglove.open_mcap(folder / "run.mcap", context=context):
        images = CompressedImageChannel("/camera/image", context=context)
        for k in range(FRAMES):
            frame = camera.read()
            assert frame is not None
            cv2.imwrite(str(folder / "frames" / f"{k:03d}.png"), frame.image)
            writer.write(frame.image)
            jpeg = cv2.imencode(".jpg", frame.image, [cv2.IMWRITE_JPEG_QUALITY, 80])[1].tobytes()
            ns = round(frame.stamp * 1e9)
            stamp = Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)
            images.log(CompressedImage(timestamp=stamp, data=jpeg, format="jpeg"), log_time=ns)
            clock.advance(1 / FPS)
    writer.release()
    return folder


@dataclass
class Subject:
    """A source under test and what the checks need to know about it."""

    source: FrameSource
    clock: Clock
    let_time_pass: Callable[[float], None]
    released: Callable[[], bool]
    frames: int | None
    """How many frames it gives before its end; None for a live source."""
    ahead: float = 0.0
    """s: how far past ``clock.now()`` a stamp may be (a recording read faster than recorded)."""
    latency: float = 0.0
    opened: float = START
    """s: the clock's reading just before the source was made (a live source may grab at once)."""


def open_subject(kind: str, recording: Path) -> Subject:
    if kind == "grabber":
        captures: list[cv2.VideoCapture] = []

        def factory(source: int | str) -> cv2.VideoCapture:
            captures.append(cv2.VideoCapture(source))
            return captures[-1]

        # the file ends after FRAMES frames, then it is a dead stream reopened after 0.05 s
        path, real = str(recording / "run.avi"), RealClock()
        opened = real.now()
        grabber = LatestFrameGrabber(path, LATENCY, clock=real, capture_factory=factory, backoff=(0.05,))

        def grabber_released() -> bool:
            return not grabber.running and not any(c.isOpened() for c in captures)

        return Subject(grabber, real, time.sleep, grabber_released, None, latency=LATENCY, opened=opened)
    clock = VirtualClock(START)
    if kind == "folder":
        folder = ImageFolder(recording / "frames", FPS, clock=clock)
        return Subject(folder, clock, clock.advance, lambda: folder.closed, FRAMES, ahead=FRAMES / FPS)
    if kind.startswith("video"):
        paced = kind == "video"
        video = VideoReplay(recording / "run.avi", clock=clock, pace=paced)

        def video_released() -> bool:
            return video.closed and not video._capture.isOpened()

        return Subject(video, clock, clock.advance, video_released, FRAMES, ahead=0.0 if paced else FRAMES / FPS)
    if kind.startswith("mcap"):
        paced = kind == "mcap"
        mcap = McapFrames(recording / "run.mcap", clock=clock, pace=paced)

        def mcap_released() -> bool:
            return mcap.closed and mcap._file is None

        return Subject(mcap, clock, clock.advance, mcap_released, FRAMES, ahead=0.0 if paced else FRAMES / FPS)
    synthetic_clock, camera = scene()
    return Subject(camera, synthetic_clock, synthetic_clock.advance, lambda: camera.closed, None)


@pytest.fixture(params=SOURCES)
def subject(request: pytest.FixtureRequest, recording: Path) -> Iterator[Subject]:
    opened = open_subject(request.param, recording)
    yield opened
    opened.source.close()


def take(subject: Subject, count: int, step: float = 0.01, patience: float = 2.0) -> list[Frame]:
    """Up to ``count`` frames, letting ``step`` s pass while none is ready (at most ``patience`` s)."""
    frames: list[Frame] = []
    waited = 0.0
    while len(frames) < count and waited < patience:
        frame = subject.source.read()
        if frame is None:
            subject.let_time_pass(step)
            waited += step
        else:
            frames.append(frame)
    return frames


def test_is_a_frame_source(subject):
    assert isinstance(subject.source, FrameSource)


def test_frames_are_uint8_images_that_show_the_markers(subject):
    frames = take(subject, 3)
    assert len(frames) == 3
    detector = MarkerDetector("DICT_4X4_50", allowed_ids=MARKERS)
    for frame in frames:
        assert isinstance(frame, Frame)
        assert frame.image.dtype == np.uint8 and frame.image.ndim in (2, 3)
        assert frame.image.shape[:2] == (480, 640)
        assert {d.marker_id for d in detector.detect(frame.image)} == set(MARKERS)


def test_stamps_are_non_decreasing_and_on_the_sources_clock(subject):
    frames = take(subject, 5)
    stamps = [f.stamp for f in frames]
    assert len(stamps) == 5
    assert stamps == sorted(stamps)
    assert stamps[0] >= subject.opened - subject.latency - 1e-9
    assert stamps[-1] <= subject.clock.now() + subject.ahead + 1e-9


def test_read_after_the_end_returns_none(subject):
    if subject.frames is None:
        pytest.skip("a live source has no end")
    assert len(take(subject, subject.frames + 1)) == subject.frames
    subject.let_time_pass(1.0)
    assert subject.source.read() is None
    assert subject.source.read() is None


def test_close_releases_and_twice_is_harmless(subject):
    take(subject, 1)
    subject.source.close()
    assert subject.released()
    subject.source.close()
    assert subject.source.read() is None


def test_is_a_context_manager_that_closes(subject):
    with subject.source as source:
        assert source is subject.source
        assert len(take(subject, 1)) == 1
    assert subject.released()


def test_a_recording_cut_short_gives_the_frames_written_whole(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """A run killed by SIGKILL leaves run.mcap without its summary and its last chunk unfinished:
    main refused it whole, so ``--camera-source RUN.mcap`` could not re-track what the camera saw."""
    import foxglove
    from foxglove.channels import CompressedImageChannel
    from foxglove.mcap import MCAPWriteOptions
    from foxglove.messages import CompressedImage

    from tracker.errors import TrackerError

    clock, camera = scene()
    context = foxglove.Context()
    whole = tmp_path / "whole.mcap"
    count = 12
    with foxglove.open_mcap(whole, context=context, writer_options=MCAPWriteOptions(chunk_size=40_000)):
        images = CompressedImageChannel("/camera/image", context=context)
        for _ in range(count):
            frame = camera.read()
            assert frame is not None
            jpeg = cv2.imencode(".jpg", frame.image, [cv2.IMWRITE_JPEG_QUALITY, 80])[1].tobytes()
            images.log(CompressedImage(data=jpeg, format="jpeg"), log_time=round(frame.stamp * 1e9))
            clock.advance(1 / FPS)
    data = whole.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 6 // 10])
    with McapFrames(cut, clock=VirtualClock(), pace=False) as frames:
        read = []
        while (got := frames.read()) is not None:
            read.append(got)
    assert 0 < len(read) < count and all(f.image.shape == (480, 640) for f in read)
    assert "the recording is cut short" in caplog.text and f"using the {len(read)} camera images" in caplog.text
    head = tmp_path / "head.mcap"  # not even its first chunk whole
    head.write_bytes(data[:200])
    with pytest.raises(TrackerError, match=r"head\.mcap: not a readable MCAP recording"):
        McapFrames(head, clock=VirtualClock(), pace=False)
