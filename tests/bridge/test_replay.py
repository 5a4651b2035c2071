"""Replay: a recording played back gives the same messages, at the recorded pace or faster, live."""

from __future__ import annotations

import os
from pathlib import Path

import foxglove
import pytest
from mcap.reader import make_reader

from bridge.cli import main
from bridge.live import LiveView
from bridge.replay import Replay, ReplayError, recorded_config, recorded_rows
from bridge.scenarios import scenario_path
from tests.foxglove_client import Client, wait_for

FIG7 = scenario_path("fig7_obstacles")


def messages(path: Path, topic: str) -> list[tuple[int, bytes]]:
    with open(path, "rb") as handle:
        return [(m.log_time, m.data) for _, _, m in make_reader(handle).iter_messages(topics=[topic])]


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("fig7") / "run"
    main(["--mock", "--scenario", str(FIG7), "--duration", "1", "--out", str(folder)])
    return folder / "run.mcap"


def test_a_replay_reproduces_the_same_arena_messages(recording, tmp_path):
    context = foxglove.Context()
    replay = Replay(recording, context)
    writer = foxglove.open_mcap(tmp_path / "again.mcap", context=context)
    count = replay.play(float("inf"))
    replay.close()
    writer.close()
    arena = messages(recording, "/arena")
    assert len(arena) == 12  # 10 Hz over 1 s from t = 0, and the last step (stopped)
    assert messages(tmp_path / "again.mcap", "/arena") == arena
    assert messages(tmp_path / "again.mcap", "/robot/2/pose") == messages(recording, "/robot/2/pose")
    with open(recording, "rb") as handle:
        stats = make_reader(handle).get_summary().statistics  # type: ignore[union-attr]
    assert count == stats.message_count


def test_a_replay_goes_at_the_recorded_pace_divided_by_the_speed(recording):
    now = [0.0]

    def sleep(seconds: float) -> None:
        now[0] += seconds

    replay = Replay(recording, foxglove.Context())
    replay.play(4.0, sleep=sleep, clock=lambda: now[0])
    replay.close()
    assert replay.duration == pytest.approx(1.0)
    assert now[0] == pytest.approx(0.25)


def test_a_replay_serves_a_live_client(recording):
    context = foxglove.Context()
    replay = Replay(recording, context)
    with LiveView(context, "127.0.0.1", 0) as live:
        client = Client(live.url)
        assert {"/arena", "/robot/1/pose", "/events"} <= set(client.channels)
        assert client.channels["/arena"]["schemaName"] == "foxglove.SceneUpdate"
        client.subscribe("/arena")
        assert live.wait_for_client(5)
        client.listen()
        replay.play(50.0)
        wait_for(lambda: len(client.received.get("/arena", [])) == 12)
        client.close()
    replay.close()
    assert client.received["/arena"] == messages(recording, "/arena")


def test_what_cannot_be_replayed_is_refused(tmp_path, capsys):
    with pytest.raises(ReplayError, match="cannot open the recording"):
        Replay(tmp_path / "none.mcap", foxglove.Context())
    (tmp_path / "short.mcap").write_bytes(b"\x89MC")
    with pytest.raises(ReplayError, match="not a readable MCAP recording"):
        Replay(tmp_path / "short.mcap", foxglove.Context())
    (tmp_path / "run.csv").write_text("t,robot\n")
    with pytest.raises(ReplayError, match="not a readable MCAP recording"):
        Replay(tmp_path / "run.csv", foxglove.Context())
    assert main(["replay", str(tmp_path / "run.csv"), "--live", "127.0.0.1:0", "--now"]) == 2
    assert "formation-bridge replay: " in capsys.readouterr().err
    assert main(["replay", str(tmp_path / "run.csv"), "--live", "--speed", "0"]) == 2  # --live alone: the default
    assert "--speed must be > 0" in capsys.readouterr().err
    # a run folder of a --no-record run: said as such, not "cannot open the recording"
    assert main(["replay", str(tmp_path), "--live", "127.0.0.1:0", "--now"]) == 2
    assert "has no run.mcap: the run was made with --no-record" in capsys.readouterr().err


def test_a_replay_whose_reader_went_away_ends_quietly(recording):
    import subprocess
    import sys

    command = [sys.executable, "-m", "bridge", "replay", str(recording), "--live", "127.0.0.1:0", "--now"]
    done = subprocess.run([*command, "--speed", "100"], capture_output=True, text=True, timeout=60, stdin=None)
    assert done.returncode == 0, done.stderr
    read_end, write_end = os.pipe()
    replay = subprocess.Popen([*command, "--speed", "100"], stdout=write_end, stderr=subprocess.PIPE, text=True)
    os.close(write_end)
    with os.fdopen(read_end) as reader:
        reader.readline()  # | head -1: one line, then the reader is gone
    _, err = replay.communicate(timeout=60)
    assert "Traceback" not in err and replay.returncode in (0, 141), (replay.returncode, err)


def test_the_command_line_replays_a_run_folder(recording, capsys):
    assert main(["replay", str(recording.parent), "--live", "127.0.0.1:0", "--now", "--speed", "100"]) == 0
    out = capsys.readouterr().out
    assert f"replaying {recording} (1.0 s) on ws://127.0.0.1:" in out
    assert "replayed " in out


def test_a_recording_cut_short_is_read_as_far_as_it_is_whole(tmp_path, caplog):
    """A newcomer's run killed by SIGKILL left run.mcap without its summary and its last chunk
    unfinished: main refused the whole file ("unknown (opcode 255) record has length
    18446744073709551615 ..."), though every chunk before the last was whole."""
    folder = tmp_path / "run"
    main(["--mock", "--scenario", str(FIG7), "--duration", "10", "--out", str(folder)])
    whole = (folder / "run.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(whole[: len(whole) * 6 // 10])  # the second of its two chunks unfinished
    rows = recorded_rows(cut)
    assert 0 < len(rows) < len(recorded_rows(folder / "run.mcap"))
    assert 2.0 < max(row["t"] for row in rows) < 9.0
    assert "the recording is cut short" in caplog.text
    config = recorded_config(cut)
    assert config is not None and config.duration == pytest.approx(10.0)
    replay = Replay(cut, foxglove.Context())
    assert "cut short" in replay.cut_short and 2.0 < replay.duration < 9.0
    count = replay.play(float("inf"))
    replay.close()
    assert count > len(rows)  # every whole message, of every channel
    head = tmp_path / "head.mcap"  # not even its first chunk whole: nothing to read
    head.write_bytes(whole[:5000])
    with pytest.raises(ReplayError, match="not a readable MCAP recording"):
        Replay(head, foxglove.Context())
