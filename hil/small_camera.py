"""One small marker under the mock's synthetic camera: the case the tracker's bit reading is tested and measured on."""

from __future__ import annotations

import sim
from bridge.config.parse import parse_config
from bridge.mock import synthetic_camera
from bridge.poses import marker_table
from khepera import VirtualClock
from sim.camera import SyntheticCamera
from tracker.markers import MarkerSpec


def small_marker_camera(x: float, y: float, theta: float) -> tuple[sim.World, SyntheticCamera, dict[int, MarkerSpec]]:
    """The mock's synthetic 960x720 ceiling camera over a 3.5 m x 2.1 m arena (as the generated scene
    classes use), one robot wearing a 0.1 m marker (id 4, about 24 px across: 4 px a cell) at
    (``x``, ``y``) m, ``theta`` rad: the world (its robot ``"4"`` movable), the camera (its model is
    ``.camera``) and the tracker's marker table."""
    config = parse_config(
        {
            "arena": {"x_min": 0.0, "x_max": 3.5, "y_min": 0.0, "y_max": 2.1},
            "robots": [{"id": "4", "marker": 4}],
            "formation": {"nodes": [{"distance": 0.0, "angle": 0.0}]},
            "trajectory": {"type": "line", "start": [1.0, 1.0], "heading": 0.0, "speed": 0.0},
            "pose_source": "camera",
            "camera": {"marker_size": 0.1, "rate": 15, "synthetic": {"width": 960, "height": 720}},
            "simulation": {"initial_poses": {"4": [x, y, theta]}},
        },
        "small marker camera",
        require_simulation=True,
    )
    world = sim.World(VirtualClock())
    world.add_robot("4", x, y, theta)
    return world, synthetic_camera(config, world), marker_table(config)
