"""Recordings on the lab path: ``formation-bridge --rehearse`` (ptys, real time, the MJPEG camera through the
tracker) leaves a readable run.mcap with the camera's images, serves it live, and an interrupted run
(SIGINT, SIGTERM) still leaves a readable file; a lab recording stands in for the camera
(``--camera-source RUN.mcap``). About 35 s.
"""

from __future__ import annotations

import json
import math
import signal
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml

from hil.test_rehearsal import Bridge, Rehearsal, data_rows, lab, rows, wait_for, write
from tests.foxglove_client import Client
from tests.helpers import read_mcap
from tracker.mcap_source import compressed_image, protobuf_fields


def last_event(messages: dict[str, list[tuple[int, bytes]]]) -> str:
    return bytes(protobuf_fields(messages["/events"][-1][1])[3][0]).decode()


def test_a_rehearsal_records_the_camera_and_serves_it_live(tmp_path):
    config = write(tmp_path / "lab.yaml", lab(duration=4.0))
    run = tmp_path / "run"
    before = time.monotonic()
    bridge = Bridge("--rehearse", "--config", str(config), "--out", str(run), "--live", "127.0.0.1:0")
    try:
        wait_for(lambda: bridge.said("live view: ws://") or bridge.process.poll() is not None, "the live view")
    finally:  # a bridge that ended, or is still starting after 30 s, says why
        assert bridge.said("live view: ws://"), f"exit status {bridge.process.poll()}:\n{bridge.out}{bridge.err}"
    url = next(line for line in bridge.output.out if line.startswith("live view: ")).split()[2]
    client = Client(url)
    assert {"/camera/image", "/camera/annotations", "/arena", "/robot/3/pose"} <= set(client.channels)
    assert "/robot/1/truth" not in client.channels  # a real path has no ground truth
    client.subscribe("/camera/image", "/arena")
    client.listen()
    assert bridge.finish() == 1, bridge.err  # 4 s are too short for robot 3: FAILED, but a whole run
    after = time.monotonic()
    client.close()
    assert client.received["/camera/image"] and client.received["/arena"]
    schemas, messages, _ = read_mcap(run / "run.mcap")
    assert set(client.channels) == set(schemas)  # the live view served every channel the file has
    assert schemas["/camera/image"] == "foxglove.CompressedImage"
    images = messages["/camera/image"]
    assert 10 <= len(images) <= 22  # recording.camera_rate 5 Hz over 4 s (and the start-up frames)
    stamp, jpeg, fmt = compressed_image(images[-1][1])
    assert fmt == "jpeg" and jpeg.startswith(b"\xff\xd8") and before <= stamp <= after  # capture time
    annotations = protobuf_fields(messages["/camera/annotations"][-1][1])
    texts = b"".join(bytes(t) for t in annotations.get(3, []))
    assert b"(robot 1)" in texts and b"(robot 3)" in texts
    for log_time, _ in messages["/arena"]:  # the run's clock on the lab path: the real (monotonic) one
        assert before <= log_time * 1e-9 <= after
    controls = [json.loads(d) for _, d in messages["/robot/2/control"]]
    assert controls[-1]["mode"] == "stopped" and len(controls) > 150  # every step of 4 s at 20 ms
    assert 30 <= len(messages["/arena"]) <= 50  # recording.scene_rate 10 Hz over 4 s
    assert messages["/arena"][-1][0] == messages["/robot/2/control"][-1][0]  # and the last step, as it ended
    assert "run ended: duration reached" in last_event(messages)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_an_interrupted_rehearsal_leaves_a_readable_recording(tmp_path, signum):
    config = write(tmp_path / "lab.yaml", lab(duration=30.0))
    run = tmp_path / "run"
    bridge = Bridge("--rehearse", "--config", str(config), "--out", str(run), "--skip-pairing-check")
    wait_for(lambda: data_rows(run) >= 60, "log rows")
    bridge.signal(signum)
    assert bridge.finish() == 128 + signum, bridge.err
    assert "Traceback" not in bridge.err
    _, messages, _ = read_mcap(run / "run.mcap")
    assert len(messages["/arena"]) >= 4 and messages["/camera/image"]  # 20 steps or more, at 10 Hz
    assert f"run ended: interrupted ({signal.Signals(signum).name})" in last_event(messages)


@pytest.fixture
def rehearsal(tmp_path: Path) -> Iterator[Rehearsal]:
    """The lab, emulated in real time (robots on ptys, the camera as MJPEG) by ``python -m bridge.rehearsal``."""
    started = Rehearsal(write(tmp_path / "rehearsal.yaml", lab()))
    yield started
    err = started.stop()
    assert "Traceback" not in err, err


def test_a_lab_recording_stands_in_for_the_camera(rehearsal, tmp_path):
    recording_lab = {**lab(duration=4.0), "recording": {"camera_rate": 15}}  # every frame the tracker reads
    first = tmp_path / "first"
    config = rehearsal.lab_file(tmp_path / "lab.yaml", recording_lab)
    bridge = Bridge("--config", str(config), *rehearsal.port_args(), "--out", str(first), "--skip-pairing-check")
    bridge.finish()
    again = tmp_path / "again"
    replayed = ["--camera-source", str(first / "run.mcap"), "--duration", "2", "--out", str(again)]
    # real robots driven on a recording's poses move blind: refused unless asked for, whether the
    # recording is given on the command line or as the file's camera.source
    refused = Bridge("--config", str(config), *rehearsal.port_args(), *replayed)
    assert refused.finish() == 2 and "add --open-loop" in refused.err, refused.err
    in_file = yaml.safe_load(config.read_text())
    in_file["camera"]["source"] = str(first / "run.mcap")
    video_lab = write(tmp_path / "video-lab.yaml", in_file)
    refused = Bridge("--config", str(video_lab), *rehearsal.port_args(), "--out", str(tmp_path / "no"))
    assert refused.finish() == 2 and f"camera.source {first / 'run.mcap'} (a file) would stand in" in refused.err
    # a recording whose images are further apart than a pose may be old would stop every robot between
    # two of them (a 5 Hz recording: 'oscillating' and 'not seen' events, nothing saying why)
    strict = write(tmp_path / "strict-lab.yaml", {**in_file, "safety": {"max_pose_age": 0.05}})
    refused = Bridge("--config", str(strict), *rehearsal.port_args(), "--open-loop", "--out", str(tmp_path / "no2"))
    assert refused.finish() == 2 and "which safety.max_pose_age (0.05 s) does not cover" in refused.err, refused.err
    bridge = Bridge("--config", str(config), *rehearsal.port_args(), *replayed, "--open-loop")
    bridge.finish()
    assert "Traceback" not in bridge.err and "the pairing check is skipped" in bridge.err, bridge.err
    assert "--open-loop: the robots are driven on the poses of" in bridge.err
    assert "collisions: 0 (on the recording's poses: the robots were driven open loop" in bridge.out, bridge.out
    log = rows(again)
    assert not [row for row in log if "ms old" in row["safety"] and 0.5 < float(row["t"]) < 2.0]
    recorded = [row for row in rows(first) if row["x"] and float(row["t"]) < 2.0]
    last = {row["robot"]: row for row in rows(first) if row["x"]}  # where the live camera sees them now
    replayed_first = {row["robot"]: row for row in reversed(log) if row["x"]}
    for rid, row in replayed_first.items():  # the poses are the recording's, not the live camera's
        x, y = float(row["x"]), float(row["y"])
        track = [(float(r["x"]), float(r["y"])) for r in recorded if r["robot"] == rid]
        assert min(math.hypot(x - a, y - b) for a, b in track) < 0.01, (rid, x, y)  # on the recorded track,
        # wherever along its start the replay began (the bridge's start-up takes a load-dependent while)
        now = (float(last[rid]["x"]), float(last[rid]["y"]))
        moved = min(math.hypot(now[0] - a, now[1] - b) for a, b in track)
        assert moved < 0.01 or math.hypot(x - now[0], y - now[1]) > 0.01, (rid, x, y, now)
    rehearsal.assert_every_robot_stopped()
