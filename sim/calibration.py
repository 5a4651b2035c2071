"""A calibration rehearsal: everything a user needs to practise ``tracker-calibrate`` without a camera.

:func:`write_rehearsal` renders, for a camera whose true intrinsics and pose it knows,

* ``charuco/view_NN.png``: views of the default ChArUco board (the one ``tracker-calibrate markers
  --charuco`` prints) at varied tilts, distances and places in the image, for ``intrinsics``;
* ``ceiling.png``: one ceiling frame of an arena with reference markers flat on the floor at its
  corners, robots and obstacles wearing their markers, for ``floor`` and ``check``;
* ``refs.yaml``: the surveyed reference positions (``floor --reference``);
* ``lab.yaml``: the marker table of the robots and obstacles (``check --config``);
* ``truth.yaml``: the true values (intrinsics, camera centre and yaw, every marker's pose), which
  ``intrinsics``, ``floor`` and ``check`` compare their results with when given ``--truth``.

Lengths are metres, angles radians. The images go through the synthetic camera's whole image
formation (lens distortion, blur, sensor noise), so the errors read against truth are the ones the
calibration would have on such a camera.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from khepera import VirtualClock
from tracker.calibration import Board
from tracker.camera import CameraModel, Intrinsics, look_down_pose
from tracker.markers import DEFAULT_DICTIONARY, MarkerSpec, marker_table

from .camera import SyntheticCamera, render_target
from .world import World

BOARD = Board((7, 5), 0.036, 0.027, "DICT_5X5_100")
"""The board ``tracker-calibrate markers --charuco`` prints by default (7x5 squares of 36 mm)."""


@dataclass(frozen=True)
class RehearsalScene:
    """What the rehearsal renders.

    Attributes:
        arena: m, (width, depth) of the floor; the camera looks down on its middle.
        camera_height: m, the camera centre above the floor.
        camera_offset: m, (x, y) of the camera centre from the arena's middle (a mount is never exact).
        camera_yaw: rad, the camera's rotation about the vertical.
        focal: px, the true focal length (fx = fy).
        distortion: the true distortion coefficients (k1, k2, p1, p2, k3).
        resolution: px, (width, height) of every image.
        views: how many ChArUco views to render (``intrinsics`` wants at least 10).
        reference_size: m, side of the reference markers' black squares.
        marker_size: m, side of the robot and obstacle markers' black squares.
        seed: seed of the board poses, the robot and obstacle places, and the sensor noise.
    """

    arena: tuple[float, float] = (3.2, 2.0)
    camera_height: float = 2.5
    camera_offset: tuple[float, float] = (0.04, -0.03)
    camera_yaw: float = 0.03
    focal: float = 900.0
    distortion: tuple[float, float, float, float, float] = (-0.22, 0.06, 0.0, 0.0, 0.0)
    resolution: tuple[int, int] = (1280, 960)
    views: int = 15
    reference_size: float = 0.10
    marker_size: float = 0.07
    seed: int = 0

    def intrinsics(self) -> Intrinsics:
        """The true intrinsics."""
        w, h = self.resolution
        k = np.array([[self.focal, 0.0, (w - 1) / 2], [0.0, self.focal, (h - 1) / 2], [0.0, 0.0, 1.0]])
        return Intrinsics(k, np.array(self.distortion, dtype=np.float64), w, h)

    def camera(self) -> CameraModel:
        """The true camera: intrinsics and pose above the floor."""
        x = self.arena[0] / 2 + self.camera_offset[0]
        y = self.arena[1] / 2 + self.camera_offset[1]
        return CameraModel(self.intrinsics(), *look_down_pose(x, y, self.camera_height, yaw=self.camera_yaw))

    def references(self) -> dict[int, tuple[float, float]]:
        """Reference marker id → surveyed floor position (m), 15 cm in from each corner of the arena."""
        w, d = self.arena
        return {40: (0.15, 0.15), 41: (w - 0.15, 0.15), 42: (w - 0.15, d - 0.15), 43: (0.15, d - 0.15)}


ROBOTS = {"1": 1, "2": 2, "3": 3}
"""Robot id → marker id in the rehearsal's lab.yaml."""
OBSTACLES = {"obstacle 0": (10, 0.05), "obstacle 1": (11, 0.08)}
"""Obstacle name → (marker id, radius m) in the rehearsal's lab.yaml."""
ROBOT_MARKER_HEIGHT = 0.07
OBSTACLE_MARKER_HEIGHT = 0.10


def board_views(scene: RehearsalScene) -> list[np.ndarray]:
    """Grey views of :data:`BOARD` held in front of the camera: tilted up to ±30° about each axis,
    0.45–0.75 m away, spread over the image so the distortion at the edges is measured too."""
    rng = np.random.default_rng(scene.seed)
    intrinsics = scene.intrinsics()
    size = (BOARD.squares[0] * BOARD.square, BOARD.squares[1] * BOARD.square)
    target = BOARD.opencv().generateImage((1400, 1000), marginSize=0)
    views = []
    for i in range(scene.views):
        rotation = cv2.Rodrigues(np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(-0.3, 0.3)]))[0]
        distance = rng.uniform(0.45, 0.75)
        # the board's centre anywhere in the middle 84 % of the image at that distance
        half_w = 0.42 * intrinsics.width / scene.focal * distance
        half_h = 0.42 * intrinsics.height / scene.focal * distance
        centre = np.array([rng.uniform(-half_w, half_w), rng.uniform(-half_h, half_h), distance])
        translation = centre - rotation @ np.array([size[0] / 2, size[1] / 2, 0.0])
        views.append(render_target(target, size, rotation, translation, intrinsics, seed=scene.seed * 1000 + i))
    return views


def arena_world(scene: RehearsalScene) -> World:
    """A world with the rehearsal's robots and obstacles at seeded places inside the arena."""
    rng = np.random.default_rng(scene.seed + 1)
    world = World(VirtualClock())
    placed: list[tuple[float, float, float]] = []

    def free_place(radius: float) -> tuple[float, float]:
        while True:
            x = float(rng.uniform(0.4, scene.arena[0] - 0.4))
            y = float(rng.uniform(0.4, scene.arena[1] - 0.4))
            if all(math.hypot(x - a, y - b) > radius + r + 0.05 for a, b, r in placed):
                placed.append((x, y, radius))
                return x, y

    for robot_id in ROBOTS:
        x, y = free_place(0.065)
        world.add_robot(robot_id, x, y, float(rng.uniform(-math.pi, math.pi)))
    for name, (_, radius) in OBSTACLES.items():
        x, y = free_place(radius)
        world.add_obstacle(x, y, radius, name=name)
    return world


def ceiling_frame(scene: RehearsalScene, world: World) -> np.ndarray:
    """The ceiling camera's grey frame of ``world`` with the reference markers on the floor."""
    specs = marker_table(
        ROBOTS,
        OBSTACLES,
        size=scene.marker_size,
        robot_height=ROBOT_MARKER_HEIGHT,
        obstacle_height=OBSTACLE_MARKER_HEIGHT,
    )
    for marker, position in scene.references().items():
        specs[marker] = MarkerSpec(marker, "reference", scene.reference_size, 0.0, position=position)
    rendered = SyntheticCamera(world, scene.camera(), specs, DEFAULT_DICTIONARY, seed=scene.seed).render()
    assert rendered is not None  # no camera faults here
    return rendered[0]


def truth(scene: RehearsalScene, world: World) -> object:
    """The true values, as plain YAML-able data (m, rad, px; rounded to a micrometre)."""
    intrinsics = scene.intrinsics()
    centre = scene.camera().centre
    return _rounded(
        {
            "intrinsics": {
                "fx": float(intrinsics.camera_matrix[0, 0]),
                "fy": float(intrinsics.camera_matrix[1, 1]),
                "cx": float(intrinsics.camera_matrix[0, 2]),
                "cy": float(intrinsics.camera_matrix[1, 2]),
                "distortion": [float(v) for v in intrinsics.distortion],
                "width": intrinsics.width,
                "height": intrinsics.height,
            },
            "camera": {"x": float(centre[0]), "y": float(centre[1]), "z": float(centre[2]), "yaw": scene.camera_yaw},
            "markers": {
                **{
                    marker: {"kind": "reference", "x": x, "y": y, "theta": 0.0}
                    for marker, (x, y) in scene.references().items()
                },
                **{
                    ROBOTS[rid]: {"kind": "robot", "x": r.pose.x, "y": r.pose.y, "theta": r.pose.theta}
                    for rid, r in world.robots.items()
                },
                **{
                    OBSTACLES[o.name][0]: {"kind": "obstacle", "x": o.x, "y": o.y, "theta": 0.0}
                    for o in world.obstacles
                },
            },
        }
    )


def _rounded(data: Any) -> Any:
    """``data`` with every float rounded to 6 decimals (µm, µrad): a readable truth file."""
    if isinstance(data, float):
        return round(data, 6)
    if isinstance(data, dict):
        return {k: _rounded(v) for k, v in data.items()}
    if isinstance(data, list):
        return [_rounded(v) for v in data]
    return data


def write_rehearsal(folder: Path, scene: RehearsalScene | None = None) -> list[Path]:
    """Render the rehearsal into ``folder`` (created; existing rehearsal files are replaced) and return
    the files written, in the order a user needs them."""
    scene = scene or RehearsalScene()
    views_folder = folder / "charuco"
    views_folder.mkdir(parents=True, exist_ok=True)
    written = []
    for i, view in enumerate(board_views(scene)):
        path = views_folder / f"view_{i:02d}.png"
        cv2.imwrite(str(path), view)
        written.append(path)
    world = arena_world(scene)
    ceiling = folder / "ceiling.png"
    cv2.imwrite(str(ceiling), ceiling_frame(scene, world))
    refs = {
        "dictionary": DEFAULT_DICTIONARY,
        "marker_size": scene.reference_size,
        "markers": {marker: [x, y] for marker, (x, y) in scene.references().items()},
    }
    lab = {
        "robots": [{"id": rid, "marker": marker} for rid, marker in ROBOTS.items()],
        "obstacles": [
            {"x": o.x, "y": o.y, "radius": OBSTACLES[o.name][1], "marker": OBSTACLES[o.name][0]}
            for o in world.obstacles
        ],
        "camera": {
            "dictionary": DEFAULT_DICTIONARY,
            "marker_size": scene.marker_size,
            "robot_marker_height": ROBOT_MARKER_HEIGHT,
            "obstacle_marker_height": OBSTACLE_MARKER_HEIGHT,
        },
    }
    files = {"refs.yaml": refs, "lab.yaml": _rounded(lab), "truth.yaml": truth(scene, world)}
    for name, data in files.items():
        (folder / name).write_text(yaml.safe_dump(data, sort_keys=False))
    return [*written, ceiling, *(folder / name for name in files)]
