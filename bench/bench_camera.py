"""Camera mode: rendering plus tracking per frame against OpenCV's own ArucoDetector on the same frame.

The Fig. 6 scenario runs in mock mode with poses only through the synthetic ceiling camera
(``formation-bridge --mock --camera``: 1280x960 frames at 25 Hz, four robots, the tracker in the
loop). For every frame the camera renders, this bench times our two steps, the render
(``SyntheticCamera.render``) and the tracker step (``MarkerTracker.process``: detection, poses,
tracks), and then, on the same frame, OpenCV's ``cv2.aruco.ArucoDetector`` with its default
parameters (the baseline; its result is thrown away). Interleaved frame by frame (A B A B), in
process CPU time on one OpenCV thread; the ratio of the medians is printed (issue 14's goal:
render + track <= 0.5x ArucoDetector).

Usage: python bench/bench_camera.py [--seconds 20] [--whole]
  --whole renders every frame whole (the renderer before it developed only what moves), for comparison.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import cv2  # noqa: E402

from bridge.cli import default_scenario  # noqa: E402
from bridge.config import load_config  # noqa: E402
from bridge.mock import MockPlatform  # noqa: E402
from bridge.runlog import RunLog  # noqa: E402
from bridge.runtime import Runtime  # noqa: E402
from tracker.markers import get_dictionary  # noqa: E402


def camera_mode(seconds: float, whole: bool) -> dict[str, list[float]]:
    """CPU seconds per frame of our render, our tracker step and ArucoDetector, over a Fig. 6 camera run."""
    config = load_config(default_scenario(), require_simulation=True)
    times: dict[str, list[float]] = {"render": [], "track": [], "aruco": []}
    with MockPlatform(config, camera=True) as mock:
        source: Any = mock._source  # the CameraPoses of the mock: its frames and pipeline are timed here
        synthetic, pipeline = source.frames, source.pipeline
        assert mock.config.camera is not None  # the mock's default camera section
        dictionary = get_dictionary(mock.config.camera.dictionary)
        aruco = cv2.aruco.ArucoDetector(dictionary, cv2.aruco.DetectorParameters())
        render, process = synthetic.render, pipeline.process

        def timed_render(**kwargs: bool) -> Any:
            start = time.process_time()
            out = render(whole=whole)
            times["render"].append(time.process_time() - start)
            return out

        def timed_process(image: Any, stamp: float) -> Any:
            start = time.process_time()
            out = process(image, stamp)
            times["track"].append(time.process_time() - start)
            start = time.process_time()
            aruco.detectMarkers(image)
            times["aruco"].append(time.process_time() - start)
            return out

        synthetic.render, pipeline.process = timed_render, timed_process
        Runtime(config, mock, RunLog(None)).run(seconds)
    return times


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="simulated seconds of the Fig. 6 camera run")
    parser.add_argument("--whole", action="store_true", help="develop every frame whole (the former renderer)")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python "
        f"{platform.python_version()}, OpenCV {cv2.__version__}, 1 OpenCV thread"
    )
    times = camera_mode(args.seconds, args.whole)
    render, track, aruco = (statistics.median(times[k]) for k in ("render", "track", "aruco"))
    print(
        f"fig6 --camera, {len(times['aruco'])} frames 1280x960, {'whole frames' if args.whole else 'what moves'}: "
        f"render {render * 1e3:.2f} ms + track {track * 1e3:.2f} ms per frame; ArucoDetector (defaults) "
        f"{aruco * 1e3:.2f} ms on the same frames"
    )
    print(
        f"ratio (render + track) / ArucoDetector: {(render + track) / aruco:.3f}x (goal <= 0.5x); "
        f"track alone {track / aruco:.3f}x, render alone {render / aruco:.3f}x"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
