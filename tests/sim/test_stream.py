"""sim.stream.MjpegStream: an emulated world's camera as an HTTP MJPEG stream that cv2.VideoCapture opens."""

from __future__ import annotations

import http.client
import socket
import threading
import time

import cv2
import numpy as np
import pytest

import sim
from khepera import VirtualClock
from sim.camera import SyntheticCamera
from sim.errors import SimError
from sim.stream import BOUNDARY, MjpegStream
from tracker.camera import CameraModel, Intrinsics, look_down_pose
from tracker.detect import MarkerDetector
from tracker.markers import marker_table
from tracker.sources import Frame

K = np.array([[600.0, 0, 319.5], [0, 600.0, 239.5], [0, 0, 1]])
CAMERA = CameraModel(Intrinsics(K, np.zeros(5), 640, 480), *look_down_pose(0.6, 0.45, 1.5))
MARKERS = marker_table({"1": 1, "2": 2}, {}, size=0.1, robot_height=0.07, obstacle_height=0.1)


def synthetic() -> SyntheticCamera:
    world = sim.World(VirtualClock())
    world.add_robot("1", 0.4, 0.3, 0.5)
    world.add_robot("2", 0.8, 0.6, -1.0)
    return SyntheticCamera(world, CAMERA, MARKERS, "DICT_4X4_50", seed=2)


class Counting:
    """A frame source that counts its reads and knows whether it was closed; ``noise`` frames barely compress."""

    def __init__(self, noise: bool = False) -> None:
        self.reads = 0
        self.closed = False
        self._noise = np.random.default_rng(0).integers(0, 256, (480, 640), np.uint8) if noise else None

    def read(self) -> Frame:
        self.reads += 1
        if self._noise is not None:
            return Frame(self._noise, 0.0)
        return Frame(np.full((48, 64), self.reads % 250, np.uint8), 0.0)

    def close(self) -> None:
        self.closed = True

    def __enter__(self) -> Counting:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


def get(stream: MjpegStream, path: str | None = None) -> http.client.HTTPResponse:
    host, port = stream.url.split("/")[2].split(":")
    connection = http.client.HTTPConnection(host, int(port), timeout=3)
    connection.request("GET", path or stream.path)
    return connection.getresponse()


def wait_for(condition, timeout: float = 2.0) -> bool:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


def test_video_capture_reads_frames_whose_markers_the_tracker_finds():
    with MjpegStream(synthetic(), rate=20) as stream:
        assert stream.url.startswith("http://127.0.0.1:") and stream.url.endswith("/camera.mjpg")
        capture = cv2.VideoCapture(stream.url)
        try:
            assert capture.isOpened()
            started = time.monotonic()
            images = [capture.read() for _ in range(5)]
            elapsed = time.monotonic() - started
        finally:
            capture.release()
    assert all(ok for ok, _ in images)
    image = images[-1][1]
    assert image.shape[:2] == (480, 640)
    assert sorted(d.marker_id for d in MarkerDetector("DICT_4X4_50").detect(image)) == [1, 2]
    assert elapsed >= 3 / 20  # paced at the rate, not as fast as it renders


def test_each_part_is_one_jpeg_of_the_newest_frame():
    with MjpegStream(Counting(), rate=50) as stream:
        response = get(stream)
        assert response.status == 200
        assert response.getheader("Content-Type") == f"multipart/x-mixed-replace; boundary={BOUNDARY}"
        values = []
        for _ in range(3):
            assert response.readline() == f"--{BOUNDARY}\r\n".encode()
            headers = dict(response.readline().decode().strip().split(": ", 1) for _ in range(2))
            assert response.readline() == b"\r\n"
            assert headers["Content-Type"] == "image/jpeg"
            jpeg = response.read(int(headers["Content-Length"]))
            assert response.read(2) == b"\r\n"
            values.append(int(cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_GRAYSCALE).mean().round()))
        response.close()
    assert values == sorted(values) and len(set(values)) == 3  # a new frame in every part


def test_frames_are_read_only_while_a_client_is_connected():
    source = Counting()
    with MjpegStream(source, rate=100) as stream:
        time.sleep(0.2)
        assert source.reads == 0
        response = get(stream)
        assert wait_for(lambda: source.reads >= 3)
        response.close()
        assert wait_for(lambda: stream.clients == 0)  # a client that left is noticed at the next part
        settled = source.reads
        time.sleep(0.1)
        assert source.reads <= settled + 1


def test_a_client_that_leaves_does_not_disturb_the_next_one():
    with MjpegStream(Counting(), rate=100) as stream:
        first = get(stream)
        first.read(100)
        first.close()
        second = get(stream)
        assert second.status == 200 and second.readline() == f"--{BOUNDARY}\r\n".encode()
        second.close()


def test_other_paths_answer_404_and_clients_beyond_the_limit_503():
    with MjpegStream(Counting(), rate=50, max_clients=1) as stream:
        assert get(stream, "/other.mjpg").status == 404
        first = get(stream)
        assert first.status == 200
        assert wait_for(lambda: stream.clients == 1)
        assert get(stream).status == 503
        first.close()


def test_close_ends_every_client_and_thread_even_one_that_stopped_reading():
    source = Counting(noise=True)  # ~300 kB a frame: the stalled client's socket buffers fill at once
    stream = MjpegStream(source, rate=100).start()
    host, port = stream.url.split("/")[2].split(":")
    stalled = socket.create_connection((host, int(port)))  # asks for the stream, then never reads
    stalled.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    stalled.sendall(f"GET {stream.path} HTTP/1.0\r\n\r\n".encode())
    reader = get(stream)
    assert wait_for(lambda: stream.clients == 2)
    time.sleep(0.5)  # its thread is now blocked sending to the stalled client
    before = {t.name for t in threading.enumerate()}
    started = time.monotonic()
    stream.close()
    stream.close()
    assert time.monotonic() - started < 1.5
    assert source.closed
    assert stream.clients == 0
    assert not {"mjpeg accept", "mjpeg frames"} & {t.name for t in threading.enumerate()}
    assert len(threading.enumerate()) < len(before)
    with pytest.raises(OSError):
        socket.create_connection((host, int(port)), timeout=1).close()
    reader.read()  # the response ends: read() returns what is left instead of waiting
    stalled.close()


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"rate": 0}, "rate must be > 0"),
        ({"rate": 10, "quality": 0}, "quality"),
        ({"rate": 10, "max_clients": 0}, "max_clients must be >= 1"),
    ],
)
def test_bad_settings_are_refused(options, message):
    with pytest.raises(SimError, match=message):
        MjpegStream(Counting(), **options)


def test_a_port_in_use_is_a_clear_error():
    with MjpegStream(Counting(), rate=10) as stream:
        port = int(stream.url.split(":")[2].split("/")[0])
        with pytest.raises(SimError, match=f"cannot listen on 127.0.0.1:{port}"):
            MjpegStream(Counting(), rate=10, port=port)
