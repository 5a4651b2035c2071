"""tracker-calibrate on rendered images: sheets, intrinsics from ChArUco views, the floor, check."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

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
from tracker.markers import MarkerSpec, render_sheet, sheet_layout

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


A4_POINTS = (210 / 25.4 * 72, 297 / 25.4 * 72)


def media_boxes(pdf_path):
    """(width, height) in points of every page of a PDF."""
    found = re.findall(rb"MediaBox \[ 0 0 ([\d.]+) ([\d.]+) \]", pdf_path.read_bytes())
    return [(float(w), float(h)) for w, h in found]


def detect(png_path, dictionary=cv2.aruco.DICT_4X4_50):
    """{id: corners (4, 2) px} of the markers found on a sheet."""
    page = cv2.imread(str(png_path), cv2.IMREAD_GRAYSCALE)
    found, ids, _ = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(dictionary)).detectMarkers(page)
    return {} if ids is None else {int(i): c.reshape(4, 2) for i, c in zip(ids.ravel(), found, strict=True)}


def side_mm(corners, dpi):
    return float(np.linalg.norm(corners[1] - corners[0])) / dpi * 25.4


def test_marker_sheets_at_true_size(tmp_path, capsys):
    assert main(["markers", "--kind", "robot", "--ids", "1-4", "--size", "0.07", "--output", str(tmp_path)]) == 0
    assert capsys.readouterr().out.split() == [str(tmp_path / f"robot_1-4_70mm.{e}") for e in ("png", "pdf")]
    (width, height), *more = media_boxes(tmp_path / "robot_1-4_70mm.pdf")
    assert not more and (width, height) == pytest.approx(A4_POINTS, abs=1)
    found = detect(tmp_path / "robot_1-4_70mm.png")
    assert sorted(found) == [1, 2, 3, 4]
    assert all(side_mm(c, 300) == pytest.approx(70, abs=0.5) for c in found.values())  # 70 mm at 300 dpi


def test_markers_that_do_not_fit_one_page_go_on_numbered_pages(tmp_path, capsys):
    # the README's own command: four 100 mm reference markers, one per A4 page
    args = ["markers", "--kind", "reference", "--ids", "40-43", "--size", "0.10", "--dpi", "100"]
    assert main([*args, "--output", str(tmp_path)]) == 0
    pngs = [tmp_path / f"reference_40-43_100mm_p{k}of4.png" for k in range(1, 5)]
    assert capsys.readouterr().out.split() == [*map(str, pngs), str(tmp_path / "reference_40-43_100mm.pdf")]
    boxes = media_boxes(tmp_path / "reference_40-43_100mm.pdf")
    assert len(boxes) == 4 and all(box == pytest.approx(A4_POINTS, abs=1) for box in boxes)
    for marker_id, png in zip(range(40, 44), pngs, strict=True):
        found = detect(png)
        assert list(found) == [marker_id]
        assert side_mm(found[marker_id], 100) == pytest.approx(100, abs=1)


def test_one_id_per_call_never_overwrites_a_sheet(tmp_path, capsys):
    out = ["--size", "0.05", "--dpi", "100", "--output", str(tmp_path)]
    assert main(["markers", "--ids", "1", *out]) == 0
    assert main(["markers", "--ids", "2", *out]) == 0
    assert {p.name for p in tmp_path.iterdir()} == {f"robot_{i}_50mm.{e}" for i in (1, 2) for e in ("png", "pdf")}
    before = (tmp_path / "robot_1_50mm.png").read_bytes()
    capsys.readouterr()
    assert main(["markers", "--ids", "1", "--kind", "robot", *out]) == 2
    err = capsys.readouterr().err
    assert "robot_1_50mm.png already exists (and 1 more); nothing written" in err and "--force" in err
    assert (tmp_path / "robot_1_50mm.png").read_bytes() == before
    assert main(["markers", "--ids", "1", "--force", *out]) == 0


def test_per_id_writes_one_file_per_marker(tmp_path, capsys):
    assert main(["markers", "--ids", "5-7", "--per-id", "--dpi", "100", "--output", str(tmp_path)]) == 0
    for marker_id in (5, 6, 7):
        assert list(detect(tmp_path / f"robot_{marker_id}_70mm.png")) == [marker_id]
        assert len(media_boxes(tmp_path / f"robot_{marker_id}_70mm.pdf")) == 1


def test_robot_markers_carry_a_forward_arrow_along_the_heading_the_tracker_reads():
    layout = sheet_layout("DICT_4X4_50", [1, 2, 3], 0.05, "robot", dpi=100)
    page = render_sheet(layout)[0]
    found, ids, _ = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)).detectMarkers(
        page
    )
    seen = {int(i): c.reshape(4, 2) for i, c in zip(ids.ravel(), found, strict=True)}
    for placement in layout.pages[0]:
        corners = seen[placement.marker_id]
        heading = corners[1] - corners[0]  # TL -> TR: the marker's +x, its heading (tracker.camera.marker_corners)
        (tail_x, tail_y), (tip_x, tip_y) = placement.arrow
        arrow = np.array([tip_x - tail_x, tip_y - tail_y], dtype=float)
        cosine = heading @ arrow / (np.linalg.norm(heading) * np.linalg.norm(arrow))
        assert cosine > math.cos(math.radians(1))
        assert tail_y > corners[:, 1].max() + placement.side / 6  # below the marker, outside its quiet zone
        middle = ((tail_x + tip_x) // 2, tail_y)
        assert page[middle[1], middle[0]] < 128  # the arrow is printed
        assert (page[tail_y - 20 : tail_y + 20, tip_x + 4 : placement.box[2]] < 128).any()  # "forward" after it
        left, top, right, bottom = placement.box
        assert left < tail_x and tip_x < right and top < tail_y < bottom  # kept on the piece that is cut out
    for kind in ("obstacle", "reference"):
        assert all(p.arrow is None for p in sheet_layout("DICT_4X4_50", [1], 0.05, kind, dpi=100).pages[0])


def test_bad_sheet_requests_are_refused_with_the_reason(tmp_path, capsys):
    cases = [
        (["--ids", "1,2,1"], "marker id 1 is listed twice"),
        (["--ids", "48-52"], "marker id 50 is not in DICT_4X4_50 (ids 0-49)"),
        (["--ids", "1", "--size", "0.2"], "does not fit on an A4 page"),
        (["--ids", "1", "--size", "70"], "--size: expected a length from 0.01 to 0.5 m, got 70; metres, not"),
        (["--ids", "1", "--size", "0.7"], "--size: expected a length from 0.01 to 0.5 m, got 0.7\n"),
        (["--ids", "1", "--size", "7"], "--size: expected a length from 0.01 to 0.5 m, got 7; metres, not centimetres"),
        (["--charuco", "--square", "0.03", "--marker", "0.04"], "--marker 0.04 m must be smaller than --square 0.03 m"),
    ]
    for extra, message in cases:
        assert main(["markers", *extra, "--dpi", "100", "--output", str(tmp_path)]) == 2
        assert message in capsys.readouterr().err
    assert not list(tmp_path.iterdir())
    a3 = ["--page", "A3", "--dpi", "72", "--output", str(tmp_path)]
    assert main(["markers", "--ids", "1", "--size", "0.2", *a3]) == 0


def test_charuco_board_fits_an_a4_page_at_true_size(tmp_path, capsys):
    assert main(["markers", "--charuco", "--dpi", "150", "--output", str(tmp_path)]) == 0
    assert capsys.readouterr().out.split() == [str(tmp_path / f"charuco_7x5_36mm_A4.{e}") for e in ("png", "pdf")]
    assert media_boxes(tmp_path / "charuco_7x5_36mm_A4.pdf") == [pytest.approx(A4_POINTS[::-1], abs=1)]  # landscape
    page = cv2.imread(str(tmp_path / "charuco_7x5_36mm_A4.png"), cv2.IMREAD_GRAYSCALE)
    board = Board((7, 5), 0.036, 0.027, "DICT_5X5_100").opencv()
    corners, ids, _, _ = cv2.aruco.CharucoDetector(board).detectBoard(page)
    assert ids is not None and len(ids) == 24  # every inner corner of 7x5 squares
    points = dict(zip(ids.ravel().tolist(), corners.reshape(-1, 2), strict=True))
    across = np.linalg.norm(points[5] - points[0]) / 5  # corners 0 and 5 are one row, 5 squares apart
    assert across / 150 * 25.4 == pytest.approx(36, abs=0.2)
    rows, cols = np.nonzero(page < 128)
    margin = 0.008 * 150 / 0.0254
    assert rows.min() >= margin - 1 and cols.min() >= margin - 1 and cols.max() <= page.shape[1] - margin


def test_a_charuco_board_too_large_for_the_page_is_refused_with_what_fits(tmp_path, capsys):
    args = ["markers", "--charuco", "--square", "0.04", "--marker", "0.03", "--dpi", "100", "--output", str(tmp_path)]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "a 7x5 ChArUco board of 40 mm squares is 280 x 200 mm and does not fit on an A4 page" in err
    assert "squares up to 37 mm fit" in err and "--page" in err
    assert main([*args, "--page", "A3"]) == 0
    a3_landscape = (420 / 25.4 * 72, 297 / 25.4 * 72)
    assert media_boxes(tmp_path / "charuco_7x5_40mm_A3.pdf") == [pytest.approx(a3_landscape, abs=1)]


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
    # the board options of another board: not "take more views", but which options to give
    wrong = ["intrinsics", "--images", str(folder), "--squares", "8x6", "--output", str(tmp_path / "cam.yaml")]
    assert main(wrong) == 2
    err = capsys.readouterr().err
    assert "none of the 3 images shows the ChArUco board (8x6 squares, DICT_5X5_100)" in err and "--squares" in err
    assert not (tmp_path / "cam.yaml").exists()


def test_an_id_range_written_backwards_is_refused_as_such(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["markers", "--ids", "4-1", "--output", str(tmp_path)])
    assert "4-1 is an empty range: write the smaller id first (1-4)" in capsys.readouterr().err


def floor_scene(tmp_path, shift_reference=(0.0, 0.0), fifth=False):
    """A frame of four floor references (five with ``fifth``) and robot 1, with refs.yaml listing
    reference 42 ``shift_reference`` (m) off its true place."""
    camera = CameraModel(INTRINSICS, *look_down_pose(1.0, 0.75, 2.2, yaw=0.05))
    refs = {40: (0.1, 0.1), 41: (1.9, 0.1), 42: (1.9, 1.4), 43: (0.1, 1.4)}
    if fifth:
        refs[44] = (0.6, 1.0)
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


def test_floor_and_intrinsics_never_replace_their_output_without_force(tmp_path, capsys):
    floor_scene(tmp_path)
    assert main(floor_command(tmp_path)) == 0
    capsys.readouterr()
    kept = (tmp_path / "calib.yaml").read_text()
    (tmp_path / "calib.yaml").write_text(kept + "# the lab's own note\n")
    assert main(floor_command(tmp_path)) == 2
    assert "calib.yaml already exists; nothing written" in capsys.readouterr().err
    assert (tmp_path / "calib.yaml").read_text().endswith("# the lab's own note\n")
    assert main([*floor_command(tmp_path), "--force"]) == 0
    assert "# the lab's own note" not in (tmp_path / "calib.yaml").read_text()  # replaced (its 'created' is new)
    capsys.readouterr()
    # refused before any image is read: the camera.yaml the floor step needs is not overwritten either
    views = tmp_path / "views"
    views.mkdir()
    assert main(["intrinsics", "--images", str(views), "--output", str(tmp_path / "camera.yaml")]) == 2
    assert "camera.yaml already exists; nothing written" in capsys.readouterr().err


def test_floor_calibration_refuses_a_badly_surveyed_reference(tmp_path, capsys):
    # with five references the wrong survey stands out and is named
    floor_scene(tmp_path, shift_reference=(0.05, 0.0), fifth=True)
    assert main(floor_command(tmp_path)) == 2
    err = capsys.readouterr().err
    assert "reference marker 42 is" in err and "mm from its surveyed position" in err and "re-measure it" in err
    assert not (tmp_path / "calib.yaml").exists()
    # with four, the fitted camera spreads the error over all four: naming one would send the user to
    # re-measure a marker that may be right
    floor_scene(tmp_path, shift_reference=(0.05, 0.0))
    assert main(floor_command(tmp_path)) == 2
    err = capsys.readouterr().err
    assert "every reference marker is" in err and "cannot tell which survey is wrong" in err, err
    assert not (tmp_path / "calib.yaml").exists()


def test_floor_names_references_too_few_listed_not_seen_and_sizes_in_millimetres(tmp_path, capsys):
    floor_scene(tmp_path)
    refs = yaml.safe_load((tmp_path / "refs.yaml").read_text())
    for change, message in (
        ({"marker_size": 100}, "wrong.yaml: marker_size: expected a length from 0.01 to 0.5 m, got 100; metres, not"),
        ({"markers": {40: [0.1, 0.1], 41: [1.9, 0.1]}}, "the reference file lists 2 marker(s) ([40, 41]), need 4"),
    ):
        (tmp_path / "wrong.yaml").write_text(yaml.safe_dump({**refs, **change}))
        assert main([*floor_command(tmp_path)[:-4], "--reference", str(tmp_path / "wrong.yaml"), "--output", "x"]) == 2
        assert message in capsys.readouterr().err
    # a listed reference out of view is said, not silently dropped
    (tmp_path / "refs.yaml").write_text(yaml.safe_dump({**refs, "markers": {**refs["markers"], 7: [1.0, 1.0]}}))
    assert main(floor_command(tmp_path)) == 0
    assert f"reference 7: not seen in {tmp_path / 'frame.png'}, not used" in capsys.readouterr().out


def check_command(tmp_path, *extra):
    """``tracker-calibrate check`` on the frame and calibration of :func:`floor_scene`."""
    image, calibration = str(tmp_path / "frame.png"), str(tmp_path / "calib.yaml")
    return ["check", "--image", image, "--calibration", calibration, *extra]


def test_check_refuses_a_height_in_millimetres_and_an_output_it_cannot_write_before_any_work(tmp_path, capsys):
    floor_scene(tmp_path)
    assert main(floor_command(tmp_path)) == 0
    capsys.readouterr()
    for extra, message in (
        (["--height", "70"], "--height: expected a length from 0 to 1 m, got 70; metres, not millimetres"),
        (["--height", "-1"], "--height: expected a length from 0 to 1 m, got -1\n"),
        (["--output", str(tmp_path / "a5.txt")], "a5.txt: expected an image file name ending in .png or .jpg"),
    ):
        assert main(check_command(tmp_path, *extra)) == 2
        captured = capsys.readouterr()
        assert message.replace("\\n", "\n") in captured.err + "\n" and not captured.out, captured
    assert not (tmp_path / "a5.txt").exists()


def test_check_json_into_a_reader_that_goes_away_ends_quietly(tmp_path):
    floor_scene(tmp_path)
    assert main(floor_command(tmp_path)) == 0
    read_end, write_end = os.pipe()
    os.close(read_end)  # ``| head -0``: the reader is gone before the first line
    done = subprocess.run(
        [sys.executable, "-m", "tracker", *check_command(tmp_path, "--height", "0.07", "--json")],
        stdout=write_end,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])},
        timeout=60,
    )
    os.close(write_end)
    assert done.returncode == 128 + signal.SIGPIPE and done.stderr == "", done.stderr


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
    assert "none.png: no such image file" in capsys.readouterr().err


@pytest.mark.wall_clock  # the video is paced on the real clock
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


def test_a_binary_file_given_as_calibration_is_a_clear_error(tmp_path):
    from tracker.calibration import Calibration
    from tracker.errors import TrackerError

    path = tmp_path / "frame.png"
    path.write_bytes(b"\x89PNG\r\n\x1a\n\x00\xff\xfe")
    with pytest.raises(TrackerError, match=r"frame\.png: not a text file"):
        Calibration.load(path)


def test_ctrl_c_during_a_calibration_is_said_and_writes_nothing(tmp_path, capsys, monkeypatch):
    """A newcomer's Ctrl-C during intrinsics printed a KeyboardInterrupt traceback."""
    import tracker.cli

    folder = tmp_path / "views"
    folder.mkdir()
    for i, view in enumerate(board_views(2)):
        cv2.imwrite(str(folder / f"{i}.png"), view)

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(tracker.cli, "calibrate_intrinsics", interrupted)
    assert main(["intrinsics", "--images", str(folder), "--output", str(tmp_path / "cam.yaml")]) == 130
    assert "tracker-calibrate intrinsics: interrupted (SIGINT); nothing more written" in capsys.readouterr().err
    assert not (tmp_path / "cam.yaml").exists()
