"""tracker.sources: the live grabber's clock, reconnection and shutdown; paced replay of recordings.

The properties every source shares are checked in hil/test_frame_sources.py.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

import tracker.sources as sources
from khepera import VirtualClock
from tracker.errors import TrackerError
from tracker.sources import ImageFolder, LatestFrameGrabber, VideoReplay, reconnect_delay

ROOT = Path(__file__).resolve().parents[2]


def wait_for(condition, timeout=2.0):
    """Poll ``condition`` (real time) until it returns something truthy; that value."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.002)
    raise AssertionError(f"not within {timeout} s: {condition}")


class FakeStream:
    """A camera stand-in: while ``alive`` it opens and gives frames; dead, reads and opening fail."""

    def __init__(self) -> None:
        self.alive = True
        self.gate: threading.Event | None = None
        """When set to an Event, every read waits for it (a stalled camera)."""
        self.opened: list[FakeCapture] = []
        self.open_times: list[float] = []

    def open(self, source):
        self.open_times.append(time.monotonic())
        capture = FakeCapture(self)
        self.opened.append(capture)
        return capture


class FakeCapture:
    def __init__(self, stream: FakeStream) -> None:
        self.stream = stream
        self.is_open = stream.alive
        self.reading = False
        self.released_while_reading = False

    def isOpened(self) -> bool:
        return self.is_open

    def read(self):
        self.reading = True
        try:
            if self.stream.gate is not None:
                self.stream.gate.wait()
            if not (self.is_open and self.stream.alive):
                return False, None
            time.sleep(0.002)  # a camera paces its frames
            return True, np.full((4, 6), 7, np.uint8)
        finally:
            self.reading = False

    def release(self) -> None:
        self.released_while_reading |= self.reading
        self.is_open = False


def test_backoff_doubles_up_to_five_seconds_then_repeats():
    assert [reconnect_delay(i) for i in range(7)] == [0.5, 1.0, 2.0, 4.0, 5.0, 5.0, 5.0]


def test_grabber_stamps_frames_on_its_clock_minus_the_latency():
    stream, clock = FakeStream(), VirtualClock(50.0)
    with LatestFrameGrabber(0, 0.03, clock=clock, capture_factory=stream.open) as grabber:
        frame = wait_for(grabber.read)
        assert frame.stamp == pytest.approx(49.97)
        clock.advance(1.0)
        wait_for(lambda: grabber.read() is None)  # the frame before the advance may still be taken
        assert wait_for(grabber.read).stamp == pytest.approx(50.97)


def test_a_dead_stream_is_reopened_and_frames_resume():
    stream = FakeStream()
    with LatestFrameGrabber(0, clock=VirtualClock(), capture_factory=stream.open, backoff=(0.02,)) as grabber:
        assert grabber.connected and grabber.last_error is None
        wait_for(grabber.read)
        stream.alive = False
        wait_for(lambda: not grabber.connected)
        assert "5 reads in a row failed" in grabber.last_error
        grabber.read()  # drop a frame from before the failure
        assert grabber.read() is None
        stream.alive = True
        wait_for(lambda: grabber.connected)
        assert wait_for(grabber.read) is not None
    assert len(stream.opened) >= 2
    assert not any(c.is_open for c in stream.opened)


def test_reopening_waits_the_backoff_and_reports_each_failure():
    stream = FakeStream()
    grabber = LatestFrameGrabber(0, capture_factory=stream.open, backoff=(0.05, 0.1, 0.2))
    stream.alive = False
    wait_for(lambda: len(stream.open_times) >= 4, timeout=3.0)
    assert "cannot reopen (attempt" in grabber.last_error
    grabber.close()
    gaps = np.diff(stream.open_times[1:4])
    assert gaps[0] >= 0.1 and gaps[1] >= 0.2
    assert not grabber.running
    assert not any(c.is_open for c in stream.opened)
    grabber.close()  # twice is harmless
    assert grabber.read() is None


def test_a_backend_error_while_reopening_is_reported_not_fatal():
    stream = FakeStream()

    def factory(source):
        if stream.opened:
            raise RuntimeError("backend says no")
        return stream.open(source)

    with LatestFrameGrabber(0, capture_factory=factory, backoff=(0.01,)) as grabber:
        stream.alive = False
        wait_for(lambda: grabber.last_error and "backend says no" in grabber.last_error)
        assert grabber.running


def test_a_source_that_cannot_be_opened_is_named():
    stream = FakeStream()
    stream.alive = False
    with pytest.raises(TrackerError, match="cannot open camera source 'rtsp://cam'"):
        LatestFrameGrabber("rtsp://cam", capture_factory=stream.open)
    assert not stream.opened[0].is_open


def test_close_never_releases_the_capture_during_a_read(monkeypatch, caplog):
    monkeypatch.setattr(sources, "JOIN_TIMEOUT", 0.1)
    stream = FakeStream()
    stream.gate = threading.Event()
    grabber = LatestFrameGrabber(0, capture_factory=stream.open)
    capture = stream.opened[0]
    wait_for(lambda: capture.reading)
    grabber.close()  # returns (the caller goes on to stop the robots) but says so
    assert "did not stop within 0.1 s" in grabber.last_error
    assert "did not stop within 0.1 s" in caplog.text
    assert capture.is_open
    stream.gate.set()
    wait_for(lambda: not grabber.running)
    assert not capture.is_open and not capture.released_while_reading


def test_a_read_that_raises_counts_as_a_failed_read():
    stream = FakeStream()
    with LatestFrameGrabber(0, capture_factory=stream.open, backoff=(0.01,)) as grabber:
        wait_for(grabber.read)
        stream.opened[0].read = lambda: 1 / 0
        wait_for(lambda: len(stream.opened) >= 2)  # five failures, then reopened
        assert grabber.running and grabber.connected
        assert wait_for(grabber.read) is not None


def test_a_grabber_nobody_closed_is_closed_at_exit():
    script = """
import numpy as np
from tracker.sources import LatestFrameGrabber

class Capture:
    def isOpened(self):
        return True
    def read(self):
        return True, np.zeros((2, 2), np.uint8)
    def release(self):
        print("released", flush=True)

LatestFrameGrabber(0, capture_factory=lambda source: Capture())
"""
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=30)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["released"]


def write_video(path, brightness, fps=10.0):
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (64, 48), False)
    for value in brightness:
        writer.write(np.full((48, 64), value, np.uint8))
    writer.release()


def test_video_replay_is_paced_at_the_recorded_rate(tmp_path):
    write_video(tmp_path / "v.avi", [0, 40, 80, 120, 160])
    clock = VirtualClock(100.0)
    replay = VideoReplay(tmp_path / "v.avi", clock=clock)
    first = replay.read()
    assert first.stamp == 100.0 and first.image.mean() == pytest.approx(0, abs=3)
    assert replay.read() is None  # frame 1 is due at 100.1
    clock.advance(0.09)
    assert replay.read() is None
    clock.advance(0.01)
    second = replay.read()
    assert second.stamp == pytest.approx(100.1) and second.image.mean() == pytest.approx(40, abs=3)
    clock.advance(0.25)  # 100.35: frames 2 and 3 are due, the newest is given
    third = replay.read()
    assert third.stamp == pytest.approx(100.3) and third.image.mean() == pytest.approx(120, abs=3)
    assert replay.skipped == 1
    clock.advance(0.1)
    assert replay.read().stamp == pytest.approx(100.4)
    clock.advance(1.0)
    assert replay.read() is None and replay.read() is None
    assert clock.now() == pytest.approx(101.45)  # read() never let time pass
    replay.close()


def test_video_replay_unpaced_gives_every_frame_at_once(tmp_path):
    write_video(tmp_path / "v.avi", [0, 40, 80, 120, 160])
    clock = VirtualClock(7.0)
    with VideoReplay(tmp_path / "v.avi", clock=clock, pace=False) as replay:
        stamps = [replay.read().stamp for _ in range(5)]
        assert replay.read() is None
    assert stamps == pytest.approx([7.0, 7.1, 7.2, 7.3, 7.4])
    assert clock.now() == 7.0


def test_video_without_usable_timestamps_advances_one_frame_period(tmp_path):
    write_video(tmp_path / "v.avi", [0, 40, 80], fps=20.0)
    replay = VideoReplay(tmp_path / "v.avi", clock=VirtualClock(), pace=False)
    real = replay._capture

    class NoTimestamps:
        def read(self):
            return real.read()

        def get(self, prop):
            return 0.0 if prop == cv2.CAP_PROP_POS_MSEC else real.get(prop)

    replay._capture = NoTimestamps()
    assert [replay.read().stamp for _ in range(3)] == pytest.approx([0.0, 0.05, 0.1])
    replay._capture = real
    replay.close()


def test_image_folder_stamps_index_over_fps_on_its_clock(tmp_path):
    for i in range(3):
        cv2.imwrite(str(tmp_path / f"{i:02d}.png"), np.full((8, 8), 50 * i, np.uint8))
    (tmp_path / "notes.txt").write_text("not an image")
    clock = VirtualClock(3.0)
    with ImageFolder(tmp_path, fps=4.0, clock=clock, pace=True) as folder:
        assert folder.read().stamp == 3.0
        assert folder.read() is None
        clock.advance(0.5)  # images 1 and 2 are due: the newest is given
        frame = folder.read()
        assert frame.stamp == 3.5 and frame.image.mean() == 100 and frame.image.ndim == 2
        assert folder.read() is None


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda p: VideoReplay(p / "none.avi"), "none.avi: cannot open the video"),
        (lambda p: ImageFolder(p), "no images"),
        (lambda p: ImageFolder(p / "none"), "none: not a folder of images"),
        (lambda p: ImageFolder(p, fps=0), "fps must be > 0"),
    ],
)
def test_bad_recordings_are_named(tmp_path, make, message):
    with pytest.raises(TrackerError, match=message):
        make(tmp_path)


def test_an_unreadable_image_is_named(tmp_path):
    (tmp_path / "broken.png").write_bytes(b"not a png")
    with ImageFolder(tmp_path, clock=VirtualClock()) as folder, pytest.raises(TrackerError, match=r"broken\.png"):
        folder.read()


def test_a_stream_that_is_not_up_is_not_reported_by_ffmpeg_too():
    """The grabber names the source itself; FFmpeg's own '[tcp @ 0x…] Connection refused' stays quiet."""
    code = "from tracker.sources import open_capture; print(open_capture('http://127.0.0.1:1/x.mjpg').isOpened())"
    env = {k: v for k, v in os.environ.items() if k != "OPENCV_FFMPEG_LOGLEVEL"}
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=ROOT, timeout=60)
    assert done.stdout.strip() == "False" and "Connection refused" not in done.stderr, done.stderr
