"""tracker-calibrate on rendered images: sheets, intrinsics from ChArUco views, the floor, check."""

from __future__ import annotations

import json
import math
import re

import cv2
import numpy as np
import pytest
import yaml

import sim
from khepera import VirtualClock
from sim.camera import SyntheticCamera, render_target
from tracker.calibration import Board, calibrate_intrinsics
from tracker.camera import CameraModel, Intrinsics, look_down_pose
from tracker.cli import main
from tracker.errors import CalibrationError
from tracker.markers import MarkerSpec

K = np.array([[900.0, 0, 639.5], [0, 900.0, 479.5], [0, 0, 1]])
D = np.array([-0.22, 0.06, 0.0, 0.0, 0.0])
INTRINSICS = Intrinsics(K, D, 1280, 960)
BOARD = Board((7, 5), 0.04, 0.03, "DICT_5X5_100")


def board_views(count: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    board_image = BOARD.opencv().generateImage((1400, 1000), marginSize=0)
    views = []
    for i in range(count):
        tilt = cv2.Rodrigues(np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(-0.3, 0.3)]))[0]
        distance = rng.uniform(0.45, 0.7)
        centre = np.array([rng.uniform(-0.12, 0.12), rng.uniform(-0.08, 0.08), distance])
        translation = centre - tilt @ np.array([0.14, 0.10, 0.0])  # the board's centre goes to `centre`
        views.append(render_target(board_image, (0.28, 0.20), tilt, translation, INTRINSICS, seed=i))
    return views


def test_marker_sheets_at_true_size(tmp_path, capsys):
    assert main(["markers", "--kind", "robot", "--ids", "1-4", "--size", "0.07", "--output", str(tmp_path)]) == 0
    assert main(["markers", "--charuco", "--output", str(tmp_path)]) == 0
    pdf = (tmp_path / "robot_markers.pdf").read_bytes()
    width, height = (float(v) for v in re.search(rb"MediaBox \[ 0 0 ([\d.]+) ([\d.]+) \]", pdf).groups())
    assert width == pytest.approx(210 / 25.4 * 72, abs=1) and height == pytest.approx(297 / 25.4 * 72, abs=1)
    page = cv2.imread(str(tmp_path / "robot_markers.png"), cv2.IMREAD_GRAYSCALE)
    found, ids, _ = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)).detectMarkers(
        page
    )
    assert sorted(ids.ravel()) == [1, 2, 3, 4]
    side = np.linalg.norm(found[0][0][1] - found[0][0][0])
    assert side / 300 * 25.4 == pytest.approx(70, abs=0.5)  # 70 mm at 300 dpi
    assert (tmp_path / "charuco.pdf").exists()
    assert main(["markers", "--ids", "0-40", "--size", "0.07", "--output", str(tmp_path)]) == 2
    assert "do not fit on one A4 page" in capsys.readouterr().err


def test_intrinsics_from_charuco_views_recover_the_camera():
    result = calibrate_intrinsics(board_views(14), BOARD)
    k = result.intrinsics.camera_matrix
    assert result.rms < 0.5 and result.views >= 12
    assert k[0, 0] == pytest.approx(900, rel=0.01) and k[0, 2] == pytest.approx(639.5, abs=10)
    assert result.intrinsics.distortion[0] == pytest.approx(-0.22, abs=0.03)


def test_intrinsics_refuse_too_few_views_and_say_what_to_do(tmp_path, capsys):
    with pytest.raises(CalibrationError, match=r"need 10\. Take more views"):
        calibrate_intrinsics(board_views(3), BOARD)
    folder = tmp_path / "views"
    folder.mkdir()
    for i, view in enumerate(board_views(3)):
        cv2.imwrite(str(folder / f"{i}.png"), view)
    assert main(["intrinsics", "--images", str(folder), "--output", str(tmp_path / "cam.yaml")]) == 2
    assert "Take more views" in capsys.readouterr().err


def floor_scene(tmp_path, shift_reference=(0.0, 0.0)):
    camera = CameraModel(INTRINSICS, *look_down_pose(1.0, 0.75, 2.2, yaw=0.05))
    refs = {40: (0.1, 0.1), 41: (1.9, 0.1), 42: (1.9, 1.4), 43: (0.1, 1.4)}
    specs = {m: MarkerSpec(m, "reference", 0.10, 0.0, position=p) for m, p in refs.items()}
    world = sim.World(VirtualClock())
    world.add_robot("1", 1.2, 0.6, 0.8)
    specs[1] = MarkerSpec(1, "robot", 0.07, 0.07, name="1")
    frame, _ = SyntheticCamera(world, camera, specs, "DICT_4X4_50").render()
    cv2.imwrite(str(tmp_path / "frame.png"), frame)
    INTRINSICS.save(tmp_path / "camera.yaml")
    surveyed = {
        m: [p[0] + (shift_reference if m == 42 else (0, 0))[0], p[1] + (shift_reference if m == 42 else (0, 0))[1]]
        for m, p in refs.items()
    }
    (tmp_path / "refs.yaml").write_text(
        yaml.safe_dump({"dictionary": "DICT_4X4_50", "marker_size": 0.10, "markers": surveyed})
    )
    return world


def floor_command(tmp_path):
    """``tracker-calibrate floor`` on the files :func:`floor_scene` wrote."""
    return [
        "floor",
        "--image",
        str(tmp_path / "frame.png"),
        "--intrinsics",
        str(tmp_path / "camera.yaml"),
        "--reference",
        str(tmp_path / "refs.yaml"),
        "--output",
        str(tmp_path / "calib.yaml"),
    ]


def test_floor_calibration_then_check_gives_the_robot_pose(tmp_path, capsys):
    world = floor_scene(tmp_path)
    args = floor_command(tmp_path)
    assert main(args) == 0
    out = capsys.readouterr().out
    assert out.count("residual") == 4
    assert all(float(v) < 1.0 for v in re.findall(r"residual ([\d.]+) mm", out))
    check = [
        "check",
        "--image",
        str(tmp_path / "frame.png"),
        "--calibration",
        str(tmp_path / "calib.yaml"),
        "--height",
        "0.07",
        "--output",
        str(tmp_path / "annotated.png"),
        "--json",
    ]
    assert main(check) == 0
    objects = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    robot = next(o for o in objects if o["id"] == 1)
    truth = world.robot("1").pose
    assert math.hypot(robot["x"] - truth.x, robot["y"] - truth.y) < 0.002
    assert abs(robot["theta"] - truth.theta) < math.radians(1)
    assert {o["kind"] for o in objects} == {"reference", "marker"} and len(objects) == 5
    assert cv2.imread(str(tmp_path / "annotated.png")) is not None


def test_floor_calibration_refuses_a_badly_surveyed_reference(tmp_path, capsys):
    floor_scene(tmp_path, shift_reference=(0.05, 0.0))
    args = floor_command(tmp_path)
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "mm from its surveyed position" in err and "re-measure it" in err
    assert not (tmp_path / "calib.yaml").exists()


def test_bad_inputs_are_named(tmp_path, capsys):
    (tmp_path / "refs.yaml").write_text("dictionary: DICT_4X4_50\nmarkers: {40: [0, 0]}\n")
    assert (
        main(
            [
                "floor",
                "--image",
                str(tmp_path / "none.png"),
                "--intrinsics",
                str(tmp_path / "c.yaml"),
                "--reference",
                str(tmp_path / "refs.yaml"),
                "--output",
                str(tmp_path / "o.yaml"),
            ]
        )
        == 2
    )
    assert "none.png: not a readable image" in capsys.readouterr().err


def test_bridge_on_a_real_link_takes_its_poses_from_a_recorded_video(tmp_path):
    """The real-platform path: a calibration file, a recorded video standing in for the camera."""
    from bridge.cli import main as bridge_main
    from tracker.calibration import Calibration

    camera = CameraModel(INTRINSICS, *look_down_pose(1.0, 0.75, 2.2))
    Calibration(camera, "DICT_4X4_50", 0.10, {}, {}).save(tmp_path / "calib.yaml")
    world = sim.World(VirtualClock())
    world.add_robot("filmed", 1.2, 0.6, 0.5)
    specs = {1: MarkerSpec(1, "robot", 0.07, 0.07, name="filmed")}
    synthetic = SyntheticCamera(world, camera, specs, "DICT_4X4_50")
    writer = cv2.VideoWriter(str(tmp_path / "run.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 25, (1280, 960), False)
    for _ in range(30):
        writer.write(synthetic.render()[0])
    writer.release()
    config = {
        "control_period": 0.02,
        "duration": 0.6,
        "arena": {"x_min": 0, "x_max": 2, "y_min": 0, "y_max": 1.5},
        "robots": [{"id": "1", "port": "kh3sim://video-test", "marker": 1}],
        "formation": {"nodes": [{"distance": 0.0, "angle": 0.0}]},
        "trajectory": {"type": "line", "start": [1.2, 0.6], "speed": 0.0},
        "pose_source": "camera",
        "camera": {"calibration": "calib.yaml", "marker_size": 0.07, "robot_marker_height": 0.07, "rate": 25},
    }
    (tmp_path / "lab.yaml").write_text(yaml.safe_dump(config))
    log = tmp_path / "log.csv"
    assert (
        bridge_main(
            ["--config", str(tmp_path / "lab.yaml"), "--camera-source", str(tmp_path / "run.avi"), "--log", str(log)]
        )
        == 0
    )
    import csv

    with log.open(newline="") as handle:
        seen = [r for r in csv.DictReader(handle) if r["x"]]
    assert seen, "no pose ever came from the video"
    assert float(seen[-1]["x"]) == pytest.approx(1.2, abs=0.003)
    assert float(seen[-1]["theta"]) == pytest.approx(0.5, abs=0.02)
