"""The live view: a client speaking the Foxglove WebSocket protocol during mock runs."""

from __future__ import annotations

import contextlib
import csv
import json
import socket
import struct
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from bridge.config import Config, load_config
from bridge.live import LiveError, LiveView, parse_address
from bridge.mock import MockPlatform
from bridge.record import Recorder, nanoseconds
from bridge.runlog import RunLog
from bridge.runtime import Runtime
from bridge.scenarios import scenario_path
from tests.foxglove_client import Client, pose_xy, wait_for

ROOT = Path(__file__).parents[2]
FIG7 = scenario_path("fig7_obstacles")


@contextlib.contextmanager
def served(tmp_path: Path) -> Iterator[tuple[Config, MockPlatform, RunLog, Recorder, LiveView, Client]]:
    """Fig. 7 on the mock, its rows recorded and served live on a free port, one client connected."""
    config = load_config(FIG7)
    with MockPlatform(config) as platform:
        run_log = RunLog(tmp_path / "run.csv")
        recorder = Recorder(config, None, now=platform.now, truth=True)
        run_log.listeners.append(recorder)
        with LiveView(recorder.context, "127.0.0.1", 0) as live:
            yield config, platform, run_log, recorder, live, Client(live.url)


def test_a_client_gets_every_channel_and_the_runs_messages(tmp_path):
    with served(tmp_path) as (config, platform, run_log, recorder, live, client):
        assert client.info["name"] == "formation-bridge"
        kinds = ("pose", "truth", "control")
        expected = {"/arena", "/tf", "/events"} | {f"/robot/{r}/{kind}" for r in "123" for kind in kinds}
        assert set(client.channels) == expected  # every channel of the recording, advertised before the run
        assert client.channels["/arena"]["schemaName"] == "foxglove.SceneUpdate"
        assert client.channels["/robot/1/pose"]["encoding"] == "protobuf"
        assert client.channels["/robot/1/control"]["encoding"] == "json"
        client.subscribe("/arena", "/robot/1/pose", "/robot/1/control")
        wait_for(lambda: len(live.subscriptions.topics) == 3)
        client.listen()
        runtime = Runtime(config, platform, run_log)
        runtime.event_listeners.append(recorder.event)
        summary = runtime.run(1.0)
        run_log.close()
        wait_for(lambda: len(client.received.get("/robot/1/control", [])) == summary["steps"] + 1)
        client.close()
    with open(tmp_path / "run.csv", encoding="utf-8") as handle:
        rows = [r for r in csv.DictReader(handle) if r["robot"] == "1"]
    assert len(client.received["/arena"]) == 12  # 10 Hz over 1 s from t = 0, and the last step
    poses = client.received["/robot/1/pose"]
    with_pose = [r for r in rows if r["x"]]
    assert len(poses) == len(with_pose)
    for row, (log_time, data) in zip(with_pose, poses, strict=True):
        assert log_time == nanoseconds(float(row["t_actual"]))
        assert pose_xy(data) == pytest.approx((float(row["x"]), float(row["y"])), abs=1e-5)
    controls = [json.loads(data) for _, data in client.received["/robot/1/control"]]
    assert [c["mode"] for c in controls] == [r["mode"] for r in rows]
    d = [c["d"] for c in controls if c.get("d") is not None]
    assert d == pytest.approx([float(r["d"]) for r in rows if r["d"]], rel=1e-5)


def test_a_client_that_dies_without_closing_is_one_warning_not_the_sdks_every_failed_send(tmp_path, caplog):
    with served(tmp_path) as (config, platform, run_log, _, live, client):
        client.subscribe(*client.channels)  # and reads nothing: its messages queue in the server
        wait_for(lambda: len(live.subscriptions.topics) == len(client.channels))
        runtime = Runtime(config, platform, run_log)
        runtime.run(0.5)
        raw = client.socket.socket  # a crashed viewer: the connection reset, no close handshake
        raw.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
        raw.close()
        runtime.run(1.0)
        run_log.close()
    lines = [(r.name, r.getMessage()) for r in caplog.records]
    assert not [name for name, _ in lines if name.startswith("foxglove")], lines
    gone = [text for _, text in lines if "went away" in text]
    assert len(gone) == 1 and gone[0].startswith("live view: client 127.0.0.1:"), lines


def test_the_command_line_serves_a_realtime_mock_run(tmp_path):
    command = [sys.executable, "-m", "bridge", "--mock", "--realtime", "--scenario", str(FIG7)]
    command += ["--duration", "1.5", "--live", "127.0.0.1:0", "--out", str(tmp_path / "run")]
    process = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert process.stdout is not None
    line = ""
    while not line.startswith("live view:") and process.poll() is None:
        line = process.stdout.readline()
    assert line.startswith("live view: ws://127.0.0.1:"), line + process.stderr.read()
    client = Client(line.split()[2])
    client.subscribe("/arena", "/robot/2/pose", "/events")
    client.listen()
    out, err = process.communicate(timeout=15)
    client.close()
    assert process.returncode == 1, err  # fig. 7 in 1.5 s: not on the nodes yet
    assert len(client.received["/arena"]) > 10  # most of 16 scenes (10 Hz over 1.5 s), paced at real time
    stamps = [t for t, _ in client.received["/robot/2/pose"]]
    assert stamps == sorted(stamps) and stamps[-1] == pytest.approx(1.5e9, abs=0.05e9)  # virtual time
    assert "recording:" in out  # the recording is written all the same
    assert not {"/camera/image", "/camera/annotations"} & set(client.channels)  # no camera, no image channels


@pytest.mark.parametrize(
    ("text", "address"),
    [("127.0.0.1:8765", ("127.0.0.1", 8765)), (":9000", ("127.0.0.1", 9000)), ("0.0.0.0:0", ("0.0.0.0", 0))],
)
def test_addresses(text, address):
    assert parse_address(text) == address


@pytest.mark.parametrize(("text", "problem"), [("host:port", "the port a number"), ("h:70000", "not in 0-65535")])
def test_bad_addresses_are_refused(text, problem):
    with pytest.raises(LiveError, match=problem):
        parse_address(text)


def test_a_port_in_use_is_a_clear_error(capsys):
    import foxglove

    with LiveView(foxglove.Context(), "127.0.0.1", 0) as first:
        in_use = rf"--live 127.0.0.1:{first.port}: cannot serve there .*in use"
        with pytest.raises(LiveError, match=in_use):
            LiveView(foxglove.Context(), "127.0.0.1", first.port)


def test_the_command_line_refuses_a_bad_live_address_before_anything_runs(tmp_path, capsys):
    from bridge.cli import main

    assert main(["--mock", "--live", "nowhere:x", "--out", str(tmp_path / "run")]) == 2
    assert "--live nowhere:x: expected HOST:PORT" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()
    assert main(["--config", "x.yaml", "--realtime"]) == 2
    assert "--realtime is for --mock" in capsys.readouterr().err


def test_the_command_line_refuses_a_live_port_in_use_before_any_robot_starts(tmp_path, capsys):
    import foxglove

    from bridge.cli import main

    with LiveView(foxglove.Context(), "127.0.0.1", 0) as first:
        port = first.port
        assert main(["--mock", "--live", f"127.0.0.1:{port}", "--out", str(tmp_path / "run")]) == 2
    captured = capsys.readouterr()
    assert f"--live 127.0.0.1:{port}: cannot serve there (Address already in use)" in captured.err
    assert "robot 1" not in captured.out and not (tmp_path / "run").exists()  # nothing started, no folder left


def test_realtime_paces_the_virtual_clock_at_real_time():
    config = load_config(FIG7)
    with MockPlatform(config, realtime=True) as platform:
        start = time.monotonic()
        summary = Runtime(config, platform, RunLog(None)).run(0.5)
        elapsed = time.monotonic() - start
    assert summary["end_time"] == pytest.approx(0.5)
    assert 0.5 <= elapsed < 1.5
