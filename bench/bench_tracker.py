"""Benchmark: tracker accuracy against rendered ground truth, and time per frame on one core.

Setup (the tracker issue's): synthetic 1280x960 frames of a 2 m x 1.5 m arena,
camera 2 m above its centre looking down, lens distortion k1 = -0.25,
k2 = 0.08, optical blur 0.6 px, sensor noise 2 grey levels, 10 markers of 5 cm
(DICT_4X4_50) on robot plates 0.10 m high (~30 px in the image), at random
poses at least a body apart, on a textured floor. For every corner refinement
method: detection rate, position and heading RMS error against ground truth.
Then the time of one tracker step (detect + poses + tracks) on one core
(cv2.setNumThreads(1)) at 1280x960 and 1920x1080. Baseline: the issue's
targets (1 mm, 0.5 deg, 99 %, 8 ms).

Then small markers: one 0.1 m marker at random poses under the mock's synthetic camera of a
3.5 m x 2.1 m arena at 960x720 (~24 px across, 4 px a cell; generated scene classes use such
cameras), read at OpenCV's default 4 px a cell and at the tracker's 8, on the same frames: the
share of frames the marker is missed in.

Usage: python bench/bench_tracker.py [--scenes 30] [--poses 3000]
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import time

import cv2
import numpy as np

import sim
from hil.small_camera import small_marker_camera
from khepera import VirtualClock
from khepera.units import wrap_angle
from sim.camera import SyntheticCamera
from tracker.camera import CameraModel, Intrinsics, look_down_pose, marker_pose
from tracker.detect import PIXELS_PER_CELL, REFINEMENTS, MarkerDetector
from tracker.markers import MarkerSpec
from tracker.pipeline import MarkerTracker, expected_marker_pixels
from tracker.tracks import Tracker

ARENA = (2.0, 1.5)
HEIGHT = 2.0
PLATE = 0.10
SIZE = 0.05


def camera(width: int, height: int) -> CameraModel:
    focal = width * (HEIGHT - PLATE) / (ARENA[0] * 1.1)
    k = np.array([[focal, 0, width / 2 - 0.5], [0, focal, height / 2 - 0.5], [0, 0, 1.0]])
    d = np.array([-0.25, 0.08, 0.0, 0.0, 0.0])
    return CameraModel(Intrinsics(k, d, width, height), *look_down_pose(ARENA[0] / 2, ARENA[1] / 2, HEIGHT))


def scene(seed: int, cam: CameraModel) -> tuple[sim.World, SyntheticCamera]:
    rng = np.random.default_rng(seed)
    world = sim.World(VirtualClock())
    specs = {}
    placed: list[tuple[float, float]] = []
    while len(placed) < 10:
        x, y = rng.uniform(0.1, ARENA[0] - 0.1), rng.uniform(0.1, ARENA[1] - 0.1)
        if all(math.hypot(x - a, y - b) > 0.15 for a, b in placed):
            placed.append((x, y))
            robot_id = str(len(placed) - 1)
            world.add_robot(robot_id, x, y, float(rng.uniform(-math.pi, math.pi)))
            specs[len(placed) - 1] = MarkerSpec(len(placed) - 1, "robot", SIZE, PLATE, name=robot_id)
    return world, SyntheticCamera(world, cam, specs, "DICT_4X4_50", seed=seed)


def accuracy(refinement: str, scenes: int, sized: bool) -> tuple[float, float, float, float]:
    cam = camera(1280, 960)
    detector = MarkerDetector(refinement=refinement, marker_pixels=marker_pixels(cam) if sized else None)
    position, heading, seen, total, times = [], [], 0, 0, []
    for seed in range(scenes):
        world, synthetic = scene(seed, cam)
        frame, _ = synthetic.render()
        start = time.perf_counter()
        detections = detector.detect(frame)
        times.append(time.perf_counter() - start)
        total += 10
        for d in detections:
            x, y, theta = marker_pose(cam.pixels_to_plane(d.corners, PLATE))
            truth = world.robot(str(d.marker_id)).pose
            position.append(math.hypot(x - truth.x, y - truth.y))
            heading.append(math.degrees(wrap_angle(theta - truth.theta)))
            seen += 1
    rms = lambda values: math.sqrt(statistics.fmean(v * v for v in values))  # noqa: E731
    return seen / total, rms(position) * 1000, rms(heading), statistics.median(times) * 1000


def marker_pixels(cam: CameraModel) -> float:
    return expected_marker_pixels(cam, {0: MarkerSpec(0, "robot", SIZE, PLATE)})


def step_time(width: int, height: int, refinement: str, repeats: int = 40) -> float:
    cam = camera(width, height)
    _world, synthetic = scene(99, cam)
    frame, _ = synthetic.render()
    markers = {i: MarkerSpec(i, "robot", SIZE, PLATE, name=str(i)) for i in range(10)}
    detector = MarkerDetector(refinement=refinement, marker_pixels=marker_pixels(cam))
    pipeline = MarkerTracker(cam, markers, detector, Tracker())
    times = []
    for k in range(repeats):
        start = time.perf_counter()
        pipeline.process(frame, k * 0.04)
        times.append(time.perf_counter() - start)
    return statistics.median(times) * 1000


def small_marker_misses(poses: int) -> dict[int, int]:
    """Pixels per cell → frames (of ``poses``) in which one 0.1 m marker at a random pose is missed."""
    world, synthetic, specs = small_marker_camera(1.0, 1.0, 0.0)
    size = expected_marker_pixels(synthetic.camera, specs)
    detectors = {
        cells: MarkerDetector(allowed_ids=specs, marker_pixels=size, pixels_per_cell=cells)
        for cells in (4, PIXELS_PER_CELL)
    }
    missed = dict.fromkeys(detectors, 0)
    rng = np.random.default_rng(0)
    pose = world.robot("4").pose
    for _ in range(poses):
        pose.x, pose.y, pose.theta = rng.uniform(0.1, 3.4), rng.uniform(0.1, 2.0), rng.uniform(-math.pi, math.pi)
        frame, _ = synthetic.render()
        for cells, detector in detectors.items():
            missed[cells] += not any(d.marker_id == 4 for d in detector.detect(frame))
    return missed


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=30, help="random scenes (10 markers each) per method")
    parser.add_argument("--poses", type=int, default=3000, help="random poses of the small marker")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python "
        f"{platform.python_version()}, OpenCV {cv2.__version__}, 1 OpenCV thread"
    )
    print(f"accuracy at 1280x960, 5 cm markers (~30 px), {args.scenes} scenes x 10 markers:")
    for sized in (False, True):
        print(" one threshold window sized to the markers:" if sized else " OpenCV's default threshold windows:")
        for refinement in REFINEMENTS:
            rate, position, heading, ms = accuracy(refinement, args.scenes, sized)
            print(
                f"  {refinement:8s} detection {rate:6.1%}  position RMS {position:5.2f} mm  heading RMS "
                f"{heading:5.2f} deg  detect {ms:6.1f} ms"
            )
    for width, height in ((1280, 960), (1920, 1080)):
        print(
            f"tracker step (detect + poses + tracks), {width}x{height}, contour: "
            f"{step_time(width, height, 'contour'):.1f} ms per frame"
        )
    print(f"small markers (0.1 m at 960x720 over 3.5 m x 2.1 m, ~24 px), {args.poses} random poses:")
    for cells, missed in small_marker_misses(args.poses).items():
        print(f"  read at {cells} px a cell: missed in {missed} frames ({missed / args.poses:.2%})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
