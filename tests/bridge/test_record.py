"""The run's recording: run.mcap in Foxglove's schemas, read back with the ``mcap`` reader."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from bridge.cli import main
from bridge.config import ConfigError, load_config, parse_config
from bridge.config.schema import RecordingConfig
from bridge.control.avoidance import Circle
from bridge.control.formation import Formation
from bridge.record import CONTROL_FIELDS, Recorder, arena_scene, control_message, nanoseconds
from bridge.runfolder import OutputError
from bridge.scenarios import scenario_path
from tests.helpers import read_mcap
from tracker.mcap_source import compressed_image, double, protobuf_fields

ROOT = Path(__file__).parents[2]
FIG7 = scenario_path("fig7_obstacles")


def pose_xy_theta(data: bytes) -> tuple[float, float, float]:
    """(x m, y m, θ rad) of an encoded foxglove.PoseInFrame."""
    pose = protobuf_fields(bytes(protobuf_fields(data)[3][0]))
    position = protobuf_fields(bytes(pose[1][0]))
    x, y = (double(position[k][0]) if k in position else 0.0 for k in (1, 2))
    quaternion = protobuf_fields(bytes(pose[2][0]))
    z, w = (double(quaternion[k][0]) if k in quaternion else 0.0 for k in (3, 4))
    return x, y, 2 * math.atan2(z, w)


def log_rows(folder: Path) -> list[dict[str, str]]:
    with open(folder / "run.csv", newline="", encoding="utf-8") as handle:
        return list(csv.DictReader(handle))


@pytest.fixture
def mock_run(fig7_run: Path) -> Path:
    """A 2 s recorded mock run of Fig. 7 (tests/bridge/conftest.py)."""
    return fig7_run


def test_a_mock_run_records_every_channel_in_foxglove_schemas(mock_run):
    schemas, _, _ = read_mcap(mock_run / "run.mcap")
    expected = {"/tf": "foxglove.FrameTransforms", "/arena": "foxglove.SceneUpdate", "/events": "foxglove.Log"}
    for rid in ("1", "2", "3"):
        expected[f"/robot/{rid}/pose"] = "foxglove.PoseInFrame"
        expected[f"/robot/{rid}/truth"] = "foxglove.PoseInFrame"
        expected[f"/robot/{rid}/control"] = "formation.Control"
    assert schemas == expected  # no camera: no image channels


def test_message_counts_match_the_steps_and_the_log(mock_run):
    _, messages, _ = read_mcap(mock_run / "run.mcap")
    summary = json.loads((mock_run / "summary.json").read_text())
    rows = log_rows(mock_run)
    steps = summary["steps"] + 1  # and the last step, every robot stopped
    assert len(messages["/arena"]) == len(messages["/tf"]) == scenes_at(10.0, 2.0) + 1  # and the last step
    per_robot = Counter(row["robot"] for row in rows)
    with_pose = Counter(row["robot"] for row in rows if row["x"])
    for rid, count in per_robot.items():
        assert len(messages[f"/robot/{rid}/control"]) == count == steps
        assert len(messages[f"/robot/{rid}/pose"]) == with_pose[rid]
        assert len(messages[f"/robot/{rid}/truth"]) == count


def scenes_at(rate: float, duration: float) -> int:
    """How many scenes a run of ``duration`` s draws at ``rate`` Hz from its first step (t = 0)."""
    return math.floor(duration * rate + 1e-9) + 1


def test_the_arena_scene_is_drawn_at_the_scene_rate_and_at_the_last_step(mock_run):
    _, messages, _ = read_mcap(mock_run / "run.mcap")
    scenes = [t / 1e9 for t, _ in messages["/arena"]]
    assert scenes[0] == 0.0
    assert np.diff(scenes[:-1]) == pytest.approx(0.1, abs=0.021)  # 10 Hz on the 20 ms control clock
    assert scenes[-1] == messages["/robot/1/control"][-1][0] / 1e9  # the end as the run left it
    assert [t / 1e9 for t, _ in messages["/tf"]] == scenes


def test_a_scene_rate_at_the_control_rate_draws_every_step(tmp_path):
    scenario = yaml.safe_load(FIG7.read_text())
    scenario["recording"] = {"scene_rate": 50}
    path = tmp_path / "fig7.yaml"
    path.write_text(yaml.safe_dump(scenario))
    main(["--mock", "--scenario", str(path), "--duration", "0.5", "--out", str(tmp_path / "run")])
    _, messages, _ = read_mcap(tmp_path / "run" / "run.mcap")
    assert len(messages["/arena"]) == len(messages["/robot/1/control"]) == 27  # 26 steps in 0.5 s, and the last


def test_a_recording_that_cannot_be_written_is_said_once_and_closes_without_a_traceback(tmp_path, caplog):
    """A full disk mid-run: foxglove-sdk reported each message it could not write (83 lines in 3 s),
    then closing the file raised, and the run ended on a traceback with no verdict (a newcomer's trial)."""
    import logging

    from bridge.record import SDK_LOG

    config = load_config(FIG7)
    recorder = Recorder(config, tmp_path / "run.mcap", now=lambda: 0.0)
    sdk = logging.getLogger(SDK_LOG)
    full = 'McapError(Io(Os { code: 28, kind: StorageFull, message: "No space left on device" }))'
    with caplog.at_level(logging.WARNING):
        sdk.warning("error logging message: %s", full)
        for _ in range(80):
            sdk.warning("error logging message: McapError(AttemptedWriteAfterFailure)")
        sdk.warning("something else the SDK says")
    said = [r.getMessage() for r in caplog.records]
    assert said == [
        f"the recording {tmp_path / 'run.mcap'} could not be written from here on: No space left on device",
        "something else the SDK says",
    ]
    assert recorder.write_failed == "No space left on device"

    class Broken:
        def close(self) -> None:
            raise RuntimeError("FoxgloveError: MCAP error: attempted another write after a write method failed")

    writer, recorder._writer = recorder._writer, Broken()
    recorder.close()  # said already: no second line, no exception
    writer.close()
    assert len(caplog.records) == 2 and not logging.getLogger(SDK_LOG).filters


def test_timestamps_are_the_virtual_clock_and_contents_the_log(mock_run):
    _, messages, _ = read_mcap(mock_run / "run.mcap")
    rows = [row for row in log_rows(mock_run) if row["robot"] == "2"]
    controls = messages["/robot/2/control"]
    for row, (log_time, data) in zip(rows, controls, strict=True):
        message = json.loads(data)
        assert log_time == nanoseconds(float(row["t_actual"]))  # the mock's clock starts at 0
        assert message["t"] == pytest.approx(float(row["t"]))
        assert message["mode"] == row["mode"]
        if row["d"]:
            assert message["d"] == pytest.approx(float(row["d"]), rel=1e-5)
    assert [t for t, _ in controls] == sorted(t for t, _ in controls)
    assert controls[-1][0] == pytest.approx(2.0e9, abs=0.03e9)  # 2 s of virtual time, not the wall clock's
    poses = messages["/robot/2/pose"]
    for row, (_, data) in zip([r for r in rows if r["x"]], poses, strict=True):
        x, y, theta = pose_xy_theta(data)
        assert (x, y, theta) == pytest.approx((float(row["x"]), float(row["y"]), float(row["theta"])), abs=1e-5)


def test_the_configuration_and_the_version_are_metadata(mock_run):
    _, _, metadata = read_mcap(mock_run / "run.mcap")
    recorded = yaml.safe_load(metadata["configuration"]["yaml"])
    config = parse_config(recorded, "run.mcap", require_simulation=True)
    assert config.formation == load_config(FIG7).formation
    assert config.duration == 2.0
    assert "version" in metadata["run"] and json.loads(metadata["run"]["json"])["argv"][0] == "--mock"


def test_events_say_start_and_end(mock_run):
    _, messages, _ = read_mcap(mock_run / "run.mcap")
    texts = [bytes(protobuf_fields(data)[3][0]).decode() for _, data in messages["/events"]]
    assert "run started" in texts[0]
    assert "run ended: duration reached" in texts[-1]


def test_safety_stops_are_events_once_per_kind_and_when_they_end(tmp_path):
    recorder = Recorder(load_config(FIG7), tmp_path / "run.mcap", now=lambda: 1.0)
    safety = ["", "pose 300 ms old", "pose 320 ms old", "0.004 m from a robot body", "", ""]
    for k, reason in enumerate(safety):
        recorder.step([{"robot": "1", "t": 0.02 * k, "mode": "stopped" if reason else "attract", "safety": reason}])
    recorder.close()
    _, messages, _ = read_mcap(tmp_path / "run.mcap")
    texts = [bytes(protobuf_fields(data)[3][0]).decode() for _, data in messages["/events"]]
    assert texts == [
        "t=0.00 s: run started",
        "t=0.02 s robot 1: safety stop: pose 300 ms old",
        "t=0.06 s robot 1: safety stop: 0.004 m from a robot body",
        "t=0.08 s robot 1: safety stop over (next to a robot)",
    ]


def test_the_scene_draws_each_robot_and_the_limit_cycle_it_follows():
    config = load_config(FIG7)
    formation = Formation(config.formation.trajectory, config.formation.nodes)
    row = {"robot": "1", "x": 0.5, "y": 0.6, "theta": 0.3, "mode": "avoid-attractive", "node_x": 1.0, "node_y": 1.3}
    plain = arena_scene(config, formation, 1.0, 1.0, [row])
    avoiding = arena_scene(config, formation, 1.0, 1.0, [{**row, "cycle": Circle("obstacle 0", 1.05, 0.55, 0.15)}])

    def robot_entity(update):
        for entity in protobuf_fields(update.encode())[2]:
            fields = protobuf_fields(bytes(entity))
            if fields[3] == [b"robot 1"]:
                return fields
        raise AssertionError("no robot entity")

    assert len(robot_entity(plain)[10]) == 1  # its body
    assert len(robot_entity(plain)[11]) == 1  # its line to its node
    assert len(robot_entity(avoiding)[11]) == 2  # and its limit cycle
    ids = {bytes(protobuf_fields(bytes(e))[3][0]) for e in protobuf_fields(plain.encode())[2]}
    assert ids == {b"arena", b"obstacle 0", b"obstacle 1", b"structure", b"robot 1"}


def test_an_avoiding_robot_records_its_limit_cycle(tmp_path):
    folder = tmp_path / "run"
    main(["--mock", "--scenario", str(FIG7), "--duration", "8", "--out", str(folder)])
    _, messages, _ = read_mcap(folder / "run.mcap")
    controls = [json.loads(d) for rid in "123" for _, d in messages[f"/robot/{rid}/control"]]
    avoiding = [m for m in controls if m["mode"].startswith("avoid")]
    assert avoiding, "fig. 7 has robots avoiding within 8 s"
    for message in avoiding:
        off_cycle = math.hypot(message["cycle_x"] - message["x"], message["cycle_y"] - message["y"])
        assert 0 < message["cycle_radius"] < 0.5 and off_cycle < 0.5
    assert all("cycle_x" not in m for m in controls if not m["mode"].startswith("avoid"))


def test_no_record_writes_no_recording_even_live(tmp_path, capsys):
    folder = tmp_path / "run"
    main(["--mock", "--scenario", str(FIG7), "--duration", "0.2", "--out", str(folder), "--no-record"])
    assert (folder / "run.csv").exists() and not (folder / "run.mcap").exists()
    assert "recording:" not in capsys.readouterr().out
    folder = tmp_path / "live"
    main(["--mock", "--scenario", str(FIG7), "--duration", "0.2", "--out", str(folder), "--no-record", "--live", ":0"])
    out = capsys.readouterr().out
    assert "live view: ws://127.0.0.1:" in out and "add --realtime to watch it" in out
    assert not (folder / "run.mcap").exists()


@pytest.fixture(scope="module")
def camera_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 1 s mock run of Fig. 7 seen through the synthetic camera and the tracker, recorded."""
    folder = tmp_path_factory.mktemp("fig7-camera") / "run"
    main(["--mock", "--camera", "--scenario", str(FIG7), "--duration", "1", "--out", str(folder)])
    return folder


def test_a_camera_run_records_jpeg_images_and_the_markers_on_them(camera_run):
    schemas, messages, _ = read_mcap(camera_run / "run.mcap")
    assert schemas["/camera/image"] == "foxglove.CompressedImage"
    assert schemas["/camera/annotations"] == "foxglove.ImageAnnotations"
    images = messages["/camera/image"]
    assert len(images) == len(messages["/camera/annotations"]) == 6  # 5 Hz over 1 s, both ends
    stamp, jpeg, fmt = compressed_image(images[-1][1])
    assert fmt == "jpeg" and stamp == pytest.approx(images[-1][0] * 1e-9)
    image = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_UNCHANGED)
    assert image.shape[:2] == (960, 1280)
    texts = [bytes(t) for t in protobuf_fields(messages["/camera/annotations"][-1][1])[3]]
    assert len(texts) == 5  # three robots, two obstacles
    assert any(b"(robot 2) x=" in t for t in texts)


def test_camera_source_re_tracks_a_recording_with_the_controller_open_loop(tmp_path):
    scenario = yaml.safe_load(FIG7.read_text())
    scenario["recording"] = {"camera_rate": 25}  # every frame the tracker read (camera.rate)
    path = tmp_path / "fig7.yaml"
    path.write_text(yaml.safe_dump(scenario))
    main(["--mock", "--camera", "--scenario", str(path), "--duration", "1", "--out", str(tmp_path / "recorded")])
    recording = tmp_path / "recorded" / "run.mcap"
    command = ["--mock", "--scenario", str(path), "--duration", "1", "--camera-source", str(recording)]
    main([*command, "--out", str(tmp_path / "again")])
    recorded, again = log_rows(tmp_path / "recorded"), log_rows(tmp_path / "again")
    assert len(again) == len(recorded)
    seen = 0
    for before, after in zip(recorded, again, strict=True):
        assert after["x_true"] == ""  # the emulated world is not where the recorded poses are
        if before["x"] and after["x"]:
            seen += 1
            assert math.hypot(float(after["x"]) - float(before["x"]), float(after["y"]) - float(before["y"])) < 0.005
    assert seen > 0.9 * len(again)
    schemas, _, _ = read_mcap(tmp_path / "again" / "run.mcap")
    assert "/robot/1/truth" not in schemas and "/camera/image" in schemas
    assert not json.loads((tmp_path / "again" / "summary.json").read_text())["events"]  # it lasted the run
    # a recording shorter than the run: the run says when it ran out (main: every robot 'not seen',
    # and nothing said why)
    main([*command[:4], "2", *command[5:], "--out", str(tmp_path / "longer")])
    events = json.loads((tmp_path / "longer" / "summary.json").read_text())["events"]
    ended = [e for e in events if "recording has no more frames" in e["event"]]
    assert len(ended) == 1 and 0.9 < ended[0]["t"] < 1.2, events


def test_a_recording_too_sparse_to_keep_poses_fresh_is_refused_as_the_camera_saying_what_would_do(
    camera_run, tmp_path, capsys
):
    """A 5 Hz recording (the default camera_rate) as the camera: every robot stopped and went between
    frames, with 20 'obstacle not seen' events and every robot 'oscillating' in 4 s, and nothing said
    why (a newcomer's trial)."""
    command = ["--mock", "--scenario", str(FIG7), "--duration", "0.5", "--camera-source", str(camera_run / "run.mcap")]
    assert main([*command, "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert "its images are 5 per second, 0.20 s apart, which safety.max_pose_age (0.2 s) does not cover" in err, err
    assert "Record at a recording.camera_rate above 5 (15, or the camera's own rate)" in err
    # with the poses allowed to be that old, the replay runs
    scenario = yaml.safe_load(FIG7.read_text())
    scenario["safety"] = {**scenario.get("safety", {}), "max_pose_age": 0.3}
    (tmp_path / "fig7.yaml").write_text(yaml.safe_dump(scenario))
    command[2] = str(tmp_path / "fig7.yaml")
    assert main([*command, "--out", str(tmp_path / "again")]) in (0, 1)
    assert json.loads((tmp_path / "again" / "summary.json").read_text())["end_reason"] == "duration reached"


def test_a_camera_source_that_is_not_a_recording_is_refused(tmp_path, capsys):
    (tmp_path / "run.mcap").write_bytes(b"nothing")
    command = ["--mock", "--scenario", str(FIG7), "--camera-source", str(tmp_path / "run.mcap")]
    assert main([*command, "--out", str(tmp_path / "run")]) == 2
    assert "--camera-source " in capsys.readouterr().err


def test_the_shipped_layout_shows_channels_a_run_has(camera_run):
    layout = json.loads((ROOT / "docs" / "foxglove-layout.json").read_text(encoding="utf-8"))
    schemas, _, _ = read_mcap(camera_run / "run.mcap")
    panels = layout["configById"]
    topics = {path["value"].split(".")[0] for panel in panels.values() for path in panel.get("paths", [])}
    topics |= set(panels["3D!arena"]["topics"]) | {panels["Image!camera"]["imageMode"]["imageTopic"]}
    topics |= set(panels["Image!camera"]["imageMode"]["annotations"]) | {panels["RosOut!events"]["topicToRender"]}
    assert topics <= set(schemas), topics - set(schemas)
    fields = {path["value"].split(".")[1] for panel in panels.values() for path in panel.get("paths", [])}
    assert fields <= set(CONTROL_FIELDS)

    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])

    assert sorted(leaves(layout["layout"])) == sorted(panels)


def test_a_frame_that_cannot_be_encoded_is_reported_and_the_next_ones_recorded(tmp_path, caplog):
    from bridge.poses import CameraView
    from tracker.sources import Frame

    views = [CameraView(Frame(np.zeros((0, 0), np.uint8), 0.0), [], {})]  # nothing to encode
    views += [CameraView(Frame(np.full((48, 64), 128, np.uint8), 0.2 * k), [], {}) for k in (1, 2)]
    shown = iter(views)
    recorder = Recorder(load_config(FIG7), tmp_path / "run.mcap", now=lambda: 0.0, camera=lambda: next(shown))
    for k in range(3):
        recorder.step([{"robot": "1", "t": 0.2 * k, "mode": "stopped"}])
    recorder.close()
    _, messages, _ = read_mcap(tmp_path / "run.mcap")
    assert [t for t, _ in messages["/camera/image"]] == [200_000_000, 400_000_000]
    assert "camera image at 0.000 s not recorded" in caplog.text


@pytest.mark.parametrize(
    ("camera_rate", "stamps", "recorded"),
    [
        (5, [0.04 * k for k in range(26)], [0.0, 0.16, 0.36, 0.56, 0.76, 0.96]),  # 25 Hz frames: 5 a second
        (15, [0.0, 0.071, 0.129, 0.2, 0.272, 0.333], [0.0, 0.071, 0.129, 0.2, 0.272, 0.333]),  # jitter: every one
        (15, [0.0, 0.0, 0.0, 0.067, 0.067, 0.4, 0.41, 0.467], [0.0, 0.067, 0.4, 0.467]),  # same frame once; no burst
    ],
)
def test_images_are_recorded_on_schedule_whatever_the_jitter(tmp_path, camera_rate, stamps, recorded):
    from bridge.poses import CameraView
    from tracker.sources import Frame

    image = np.full((48, 64), 128, np.uint8)
    views = iter([CameraView(Frame(image, stamp), [], {}) for stamp in stamps])
    config = dataclasses.replace(load_config(FIG7), recording=RecordingConfig(camera_rate=camera_rate))
    recorder = Recorder(config, tmp_path / "run.mcap", now=lambda: 0.0, camera=lambda: next(views))
    for k in range(len(stamps)):
        recorder.step([{"robot": "1", "t": 0.02 * k, "mode": "stopped"}])
    recorder.close()
    _, messages, _ = read_mcap(tmp_path / "run.mcap")
    assert [t * 1e-9 for t, _ in messages["/camera/image"]] == pytest.approx(recorded)


def test_camera_rate_zero_records_no_images(tmp_path):
    scenario = yaml.safe_load(FIG7.read_text())
    scenario["recording"] = {"camera_rate": 0}
    path = tmp_path / "fig7.yaml"
    path.write_text(yaml.safe_dump(scenario))
    main(["--mock", "--camera", "--scenario", str(path), "--duration", "0.5", "--out", str(tmp_path / "run")])
    schemas, _, _ = read_mcap(tmp_path / "run" / "run.mcap")
    assert "/camera/image" not in schemas


@pytest.mark.parametrize(
    ("value", "problem"),
    [
        (-1, "recording.camera_rate: expected a number from 0 to 60 (Hz), got -1"),
        (500, "recording.camera_rate: expected a number from 0 to 60 (Hz), got 500; images per second"),
        ("fast", "recording.camera_rate: expected a finite number, got 'fast'"),
    ],
)
def test_a_bad_camera_rate_is_refused_with_its_key_path(value, problem):
    scenario = yaml.safe_load(FIG7.read_text())
    scenario["recording"] = {"camera_rate": value}
    with pytest.raises(ConfigError) as error:
        parse_config(scenario, "fig7.yaml")
    assert problem in str(error.value)


def test_an_unknown_recording_key_is_refused():
    scenario = yaml.safe_load(FIG7.read_text())
    scenario["recording"] = {"camera_fps": 5}
    expected = r"recording.camera_fps: unknown key; expected one of \['camera_rate', 'scene_rate'\]"
    with pytest.raises(ConfigError, match=expected):
        parse_config(scenario, "fig7.yaml")


def test_the_documentation_states_the_recording_range():
    from bridge.config.tuning import RECORDING_BOUNDS

    doc = (ROOT / "docs" / "configuration.md").read_text()
    for key, bound in RECORDING_BOUNDS.items():
        row = next(line for line in doc.splitlines() if line.startswith(f"| `recording.{key}`"))
        low = "(0" if bound.minimum is None else f"[{bound.minimum:g}"
        assert f"{low}, {bound.maximum:g}]" in row


def test_an_existing_recording_is_never_overwritten(tmp_path):
    path = tmp_path / "run.mcap"
    path.write_bytes(b"precious")
    with pytest.raises(OutputError, match="exists already"):
        Recorder(load_config(FIG7), path, now=lambda: 0.0)
    assert path.read_bytes() == b"precious"


def test_control_messages_have_no_nan():
    message = control_message({"robot": "1", "t": 0.0, "d": math.nan, "mode": "stopped", "left": 0})
    assert message == {"t": 0.0, "d": None, "mode": "stopped", "left": 0}
    json.dumps(message, allow_nan=False)


def test_closing_twice_is_harmless_and_later_steps_are_ignored(tmp_path):
    recorder = Recorder(load_config(FIG7), tmp_path / "run.mcap", now=lambda: 1.0)
    recorder.step([{"robot": "1", "t": 0.0, "mode": "stopped"}])
    recorder.close()
    recorder.close()
    recorder.step([{"robot": "1", "t": 0.02, "mode": "stopped"}])
    _, messages, _ = read_mcap(tmp_path / "run.mcap")
    assert len(messages["/arena"]) == 1


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_an_interrupted_run_leaves_a_readable_recording(tmp_path, signum):
    folder = tmp_path / "run"
    command = [sys.executable, "-m", "bridge", "--mock", "--realtime", "--scenario", str(FIG7), "--out", str(folder)]
    process = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 10
    while not (folder / "run.mcap").exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)  # some steps recorded
    os.kill(process.pid, signum)
    _, err = process.communicate(timeout=10)
    assert process.returncode == 128 + signum, err
    _, messages, _ = read_mcap(folder / "run.mcap")
    assert len(messages["/arena"]) > 5
    last = bytes(protobuf_fields(messages["/events"][-1][1])[3][0]).decode()
    assert f"run ended: interrupted ({signal.Signals(signum).name})" in last


def test_the_scene_draws_obstacles_where_the_platform_knows_them_now():
    """A tracked or moving obstacle is drawn where it is, not where the file put it at the start."""
    config = load_config(FIG7)
    formation = Formation(config.formation.trajectory, config.formation.nodes)
    moved = [config.obstacles[0]._replace(x=2.0, y=1.5), config.obstacles[1]]
    there = dataclasses.replace(config, obstacles=tuple(moved))
    drawn = arena_scene(config, formation, 1.0, 1.0, [], obstacles=moved).encode()
    assert drawn == arena_scene(there, formation, 1.0, 1.0, []).encode()
    assert drawn != arena_scene(config, formation, 1.0, 1.0, []).encode()
