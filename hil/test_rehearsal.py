"""The lab rehearsal: formation-bridge's real path against a lab emulated in real time.

Every run is ``python -m bridge --config lab.yaml --port ID=PTY ...`` (the real path: ports, real
time, poses from the ceiling camera through the tracker, the pairing check, the run folder, exit
status, signals) against ``python -m bridge.rehearsal`` started by the test, whose robots the test
reads through their ptys once the bridge has exited: every wheel must have stopped. The bridge runs
in a session of its own and signals go to its process group, as a terminal's Ctrl-C does. One run
goes through ``formation-bridge --rehearse``, which starts and stops the rehearsal itself.

About a minute by default (each signal once, each in another phase); ``-m slow`` runs every signal
in every phase and the longer variants.
"""

from __future__ import annotations

import copy
import csv
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import cv2
import pytest
import yaml

from hil.labs import camera_table
from khepera import Khepera3, VirtualClock

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT), "PYTHONUNBUFFERED": "1"}
"""The subprocesses run this checkout's code, whatever the working directory."""
STOPPED = 200
"""Raw speed units: a wheel measured slower than this has stopped (full speed is ~30000)."""
SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT)
PHASES = ("opening", "pairing", "running", "plotting")

LAB: dict[str, Any] = camera_table(control_period=0.02, duration=7.0, safety={"max_link_lag": 0.3, "max_pose_age": 0.3})
"""Three robots under a 640x480 camera over a 1.6 m x 1.2 m table (small frames: CI has two cores).
A link may lag 0.3 s, not the default 0.1 s, before it counts as failed: the three emulated robots
and the camera share one rehearsal process, and that process shares two cores with another lane's
test; a stall of 100 ms failed all three links at once (a real robot answers in milliseconds).
A pose may be 0.3 s old, not 0.2 s, for the same reason: in about one run in fifteen of the whole
suite, all three robots' poses were 216-236 ms old for two periods early in a run, with the loop on
time and the rehearsal process not held up (its stall watch said nothing); a stream that stops
still shows. hil/test_dead_link.py, hil/test_faults.py and the fault suite keep the defaults."""


def lab(**changes: Any) -> dict[str, Any]:
    data = copy.deepcopy(LAB)
    data.update(changes)
    return data


SETTLING = lab(duration=7.0, trajectory={**LAB["trajectory"], "speed": 0.0})
SETTLING["robots"][2]["initial_pose"] = [0.6, 0.6, 0.0]
"""The lab with its structure standing still and robot 3 15 cm from its node: every robot is on its
node within about 4 s and holds it to the end, so the run's verdict is OK (exit status 0). From
LAB's starts robot 3 needs 10 s: a shorter run ends FAILED, exit status 1."""


def write(path: Path, data: dict[str, Any]) -> Path:
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


class Output:
    """A subprocess's stdout and stderr, collected by threads as they come."""

    def __init__(self, process: subprocess.Popen[str]) -> None:
        self.process = process
        self.out: list[str] = []
        self.err: list[str] = []
        self._readers = [
            threading.Thread(target=self._collect, args=(stream, lines), daemon=True)
            for stream, lines in ((process.stdout, self.out), (process.stderr, self.err))
        ]
        for reader in self._readers:
            reader.start()

    @staticmethod
    def _collect(stream: Any, lines: list[str]) -> None:
        for line in stream:
            lines.append(line)

    def stdout(self) -> str:
        return "".join(self.out)

    def stderr(self) -> str:
        return "".join(self.err)

    def join(self) -> None:
        """Wait for the ends of both streams and close them."""
        for reader in self._readers:
            reader.join(timeout=5)
        for stream in (self.process.stdout, self.process.stderr):
            stream.close()  # type: ignore[union-attr]


def wait_for(condition: Callable[[], object], what: str, timeout: float = 30.0, poll: float = 0.002) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")
        time.sleep(poll)


class Rehearsal:
    """``python -m bridge.rehearsal --stdin`` on a lab file: the ptys, the camera, the calibration."""

    def __init__(self, config: Path) -> None:
        self.process = subprocess.Popen(
            [sys.executable, "-m", "bridge.rehearsal", "--config", str(config), "--stdin"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=ENV,
        )
        self.ports: dict[str, str] = {}
        self.camera: str | None = None
        self.calibration: str | None = None
        self.unplugged: set[str] = set()
        self.err: str | None = None
        """Its stderr, once it ended (:meth:`stop`)."""
        self._links: dict[str, Path] = {}
        """Robot id → its by-id link (:meth:`port_args`)."""
        watchdog = threading.Timer(30, self.process.kill)
        watchdog.start()
        assert self.process.stdout is not None
        try:
            while (line := self.process.stdout.readline()) != "ready\n":
                assert line, f"the rehearsal ended before 'ready': {self.process.stderr.read()}"  # type: ignore[union-attr]
                kind, *rest = line.split()
                if kind == "robot":
                    self.ports[rest[0]] = rest[1]
                elif kind == "camera":
                    self.camera = rest[0]
                else:
                    assert kind == "calibration", line
                    self.calibration = rest[0]
        finally:
            watchdog.cancel()

    def lab_file(self, path: Path, data: dict[str, Any]) -> Path:
        """The lab's file as a person would write it: camera source and calibration are the rehearsal's."""
        data = copy.deepcopy(data)
        if "camera" in data:
            data["camera"].update(source=self.camera, calibration=self.calibration)
        return write(path, data)

    def port_args(self, by_id: Path | None = None) -> list[str]:
        """``--port ID=DEVICE`` for every robot; with ``by_id``, each DEVICE a link made in that folder
        to the robot's pty, as a lab names its adapters (``/dev/serial/by-id/…``): :meth:`unplug`
        removes it, as the adapter's name goes with the adapter."""
        devices = dict(self.ports)
        if by_id is not None:
            for rid, dev in self.ports.items():
                devices[rid] = str(by_id / f"robot-{rid}")
                os.symlink(dev, devices[rid])
                self._links[rid] = Path(devices[rid])
        return [arg for rid, dev in devices.items() for arg in ("--port", f"{rid}={dev}")]

    def unplug(self, robot_id: str) -> None:
        """Close the robot's pty, and remove its by-id link (:meth:`port_args`). A bare pty number is
        handed to the next pty opened anywhere: under pytest-xdist another test's emulator, which the
        bridge's reconnect attempts then reached and drove as this robot."""
        assert self.process.stdin is not None and self.process.stdout is not None
        if robot_id in self._links:
            self._links.pop(robot_id).unlink()
        self.process.stdin.write(f"unplug {robot_id}\n")
        self.process.stdin.flush()
        assert self.process.stdout.readline() == f"unplugged {robot_id}\n"
        self.unplugged.add(robot_id)

    def plug(self, robot_id: str, by_id: Path) -> None:
        """Plug unplugged ``robot_id`` in again: a new pty for it, and its by-id link in ``by_id`` back,
        pointing there (:meth:`port_args`), as a re-plugged adapter's name comes back."""
        assert self.process.stdin is not None and self.process.stdout is not None
        self.process.stdin.write(f"plug {robot_id}\n")
        self.process.stdin.flush()
        answer = self.process.stdout.readline().split()
        assert answer[:2] == ["plugged", robot_id], answer
        self.ports[robot_id] = answer[2]
        self._links[robot_id] = by_id / f"robot-{robot_id}"
        os.symlink(answer[2], self._links[robot_id])
        self.unplugged.discard(robot_id)

    def wheels(self, robot_id: str, timeout: float = 0.5) -> tuple[int, int]:
        """The robot's measured wheel speeds, once both are under STOPPED or ``timeout`` s have passed."""
        with Khepera3(self.ports[robot_id], deadman=None) as probe:
            deadline = time.monotonic() + timeout
            while True:
                speed = probe.read_speed()
                if max(abs(speed.left), abs(speed.right)) < STOPPED or time.monotonic() > deadline:
                    return speed.left, speed.right
                time.sleep(0.02)

    def assert_every_robot_stopped(self) -> None:
        wheels = {rid: self.wheels(rid) for rid in self.ports if rid not in self.unplugged}
        assert all(max(map(abs, w)) < STOPPED for w in wheels.values()), f"robots left moving: {wheels}"

    def stop(self) -> str:
        """End the rehearsal (its stdin closes); its stderr. Again: the same stderr."""
        if self.err is not None:
            return self.err
        assert self.process.stdin is not None
        self.process.stdin.close()
        try:
            self.process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
        self.err = self.process.stderr.read()  # type: ignore[union-attr]
        for stream in (self.process.stdout, self.process.stderr):
            stream.close()  # type: ignore[union-attr]
        return self.err


class Bridge:
    """``python -m bridge ARGS`` in a session of its own (signals go to its group, like a terminal's)."""

    def __init__(self, *args: str) -> None:
        self.process = subprocess.Popen(
            [sys.executable, "-m", "bridge", *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=ENV,
            start_new_session=True,
        )
        self.output = Output(self.process)

    def signal(self, signum: int) -> None:
        os.killpg(self.process.pid, signum)

    def said(self, prefix: str) -> bool:
        return any(line.startswith(prefix) for line in self.output.out)

    def holds_a_port_of(self, rehearsal: Rehearsal) -> bool:
        """Whether the bridge has opened one of the rehearsal's ptys (it is opening links)."""
        fds = Path(f"/proc/{self.process.pid}/fd")
        try:
            links = {os.readlink(fd) for fd in fds.iterdir()}
        except OSError:  # an fd closed while listing
            return False
        return bool(links & set(rehearsal.ports.values()))

    def finish(self, timeout: float = 60.0) -> int:
        try:
            code = self.process.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.signal(signal.SIGKILL)
            self.process.wait()
            raise AssertionError(f"the bridge did not exit within {timeout:.0f} s: {self.output.stderr()}") from None
        self.output.join()
        return code

    @property
    def out(self) -> str:
        return self.output.stdout()

    @property
    def err(self) -> str:
        return self.output.stderr()


@pytest.fixture
def rehearsal(tmp_path: Path, request: pytest.FixtureRequest) -> Iterator[Rehearsal]:
    """The lab of ``LAB`` (or of the test's ``lab_data`` marker-free override), emulated."""
    data = getattr(request, "param", None) or LAB
    started = Rehearsal(write(tmp_path / "rehearsal.yaml", data))
    yield started
    err = started.stop()
    print(err, end="")  # shown with a failure: the rehearsal says when it was held up (its robots answered late)
    assert "Traceback" not in err, err


def rows(run: Path) -> list[dict[str, str]]:
    with (run / "run.csv").open(newline="") as handle:
        return list(csv.DictReader(handle))


def data_rows(run: Path) -> int:
    """How many log rows are written so far (0 before the log exists)."""
    try:
        return max(0, (run / "run.csv").read_text().count("\n") - 1)
    except OSError:
        return 0


def _complete_json(path: Path) -> bool:
    try:
        json.loads(path.read_text())
    except (OSError, ValueError):
        return False
    return True


def summary(run: Path) -> dict[str, Any]:
    return json.loads((run / "summary.json").read_text())


def assert_log_ends_with_every_robot_stopped(
    run: Path, robot_ids: list[str], unreachable: tuple[str, ...] = ()
) -> None:
    """The last row of each robot says ``stopped``, with wheels 0 (acknowledged) unless it was unreachable."""
    last = {row["robot"]: row for row in rows(run)}
    assert set(last) == set(robot_ids)
    for rid, row in last.items():
        wheels = ("", "") if rid in unreachable else ("0", "0")  # an unreachable robot's wheels are not known
        assert (row["mode"], row["left"], row["right"]) == ("stopped", *wheels), row


def assert_interrupted(bridge: Bridge, rehearsal: Rehearsal, signum: int) -> None:
    code = bridge.finish()
    assert code == 128 + signum, f"exit status {code}, expected {128 + signum}:\n{bridge.err}"
    assert "Traceback" not in bridge.err, bridge.err
    rehearsal.assert_every_robot_stopped()


# ---------------------------------------------------------------------- a complete run


@pytest.mark.parametrize("rehearsal", [SETTLING], indirect=True, ids=["settling"])
def test_a_complete_run_checks_pairing_runs_the_formation_and_stops_every_robot(rehearsal, tmp_path):
    config = rehearsal.lab_file(tmp_path / "lab.yaml", SETTLING)
    run = tmp_path / "run"
    bridge = Bridge("--config", str(config), *rehearsal.port_args(), "--out", str(run))
    assert bridge.finish() == 0, bridge.out + bridge.err
    assert bridge.out.splitlines()[-1] == "OK"
    assert "Traceback" not in bridge.err
    assert "pairing check: every robot turned its own marker (3 robots)" in bridge.out
    # the rehearsal's floor has four reference markers, as a lab calibrates on: seen where surveyed
    assert "calibration check: reference marker(s) 46, 47, 48, 49 seen where surveyed (within" in bridge.out
    for rid, port in rehearsal.ports.items():
        assert f"robot {rid} on {port}: firmware 3.0, battery 7.90 V, marker {rid} seen" in bridge.out
    assert sorted(p.name for p in run.iterdir()) == ["config.yaml", "run.csv", "run.json", "run.mcap", "summary.json"]
    result = summary(run)
    assert result["end_reason"] == "duration reached" and result["end_time"] == pytest.approx(7.0)
    assert all(stats["holds_node"] for stats in result["robots"].values()), result["robots"]
    log = rows(run)
    moving = {row["robot"] for row in log if row["left"] not in ("", "0")}
    assert moving == {"1", "2", "3"}  # they did drive: "stopped afterwards" means something
    stale = [row for row in log if "ms old" in row["safety"]]
    # the stream is live: poses are fresh all along
    assert not stale, [(r["t"], r["robot"], r["safety"]) for r in stale[:6]]
    assert_log_ends_with_every_robot_stopped(run, ["1", "2", "3"])
    rehearsal.assert_every_robot_stopped()


# ---------------------------------------------------------------------- signals in every phase


def _signal_in(phase: str, signum: int, rehearsal: Rehearsal, tmp_path: Path) -> None:
    """Start a run, send ``signum`` in ``phase``, check the way out."""
    config = rehearsal.lab_file(tmp_path / "lab.yaml", lab(duration=1.0 if phase == "plotting" else 30.0))
    run = tmp_path / "run"
    extra = ["--plot"] if phase == "plotting" else []
    if phase in ("running", "plotting"):
        extra.append("--skip-pairing-check")  # the complete run checks pairing; these save its 3 s
    bridge = Bridge("--config", str(config), *rehearsal.port_args(), "--out", str(run), *extra)
    if phase == "opening":
        wait_for(lambda: bridge.holds_a_port_of(rehearsal), "the bridge to open a port")
    elif phase == "pairing":
        wait_for(lambda: bridge.said("robot 1 on "), "the start lines")
        time.sleep(0.4)  # robot 1 is turning
    elif phase == "running":
        wait_for(lambda: data_rows(run) >= 30, "log rows")
    else:
        wait_for(lambda: _complete_json(run / "summary.json"), "the summary (plotting starts)", poll=0.001)
    bridge.signal(signum)
    assert_interrupted(bridge, rehearsal, signum)
    if phase == "opening":
        assert not bridge.said("robot "), bridge.out  # it was still opening or waiting for first frames
    if phase == "pairing":
        assert "pairing check:" not in bridge.out and not (run / "run.csv").exists()
    if phase == "running":
        assert_log_ends_with_every_robot_stopped(run, ["1", "2", "3"])
        assert summary(run)["end_reason"] == f"interrupted ({signal.Signals(signum).name})"
    if phase == "plotting":
        assert "plots:" not in bridge.out, "the signal came after plotting"
        assert summary(run)["end_reason"] == "duration reached"
        assert "run ended at t=" in bridge.out and "  robot 3: " in bridge.out  # how it went, printed before plotting
        assert bridge.out.strip().splitlines()[-1].startswith(("OK", "FAILED")), bridge.out  # and the verdict last
        # the interruption is said before the verdict, not after it on the terminal
        assert "while plotting: not every panel is drawn" in bridge.err, bridge.err
        assert "every robot reached was stopped" not in bridge.err, bridge.err


ROTATION = [(signum, PHASES[i]) for i, signum in enumerate(SIGNALS)]
"""Each signal once, each in another phase (the default run)."""


@pytest.mark.parametrize(("signum", "phase"), ROTATION, ids=[f"{s.name}-{p}" for s, p in ROTATION])
def test_a_signal_in_any_phase_stops_every_robot_and_exits_128_plus_it(rehearsal, tmp_path, signum, phase):
    _signal_in(phase, signum, rehearsal, tmp_path)


OTHERS = [(s, p) for s in SIGNALS for p in PHASES if (s, p) not in ROTATION]


@pytest.mark.slow
@pytest.mark.parametrize(("signum", "phase"), OTHERS, ids=[f"{s.name}-{p}" for s, p in OTHERS])
def test_every_signal_in_every_phase(rehearsal, tmp_path, signum, phase):
    _signal_in(phase, signum, rehearsal, tmp_path)


def _mid_run(rehearsal: Rehearsal, tmp_path: Path) -> tuple[Bridge, Path]:
    config = rehearsal.lab_file(tmp_path / "lab.yaml", lab(duration=30.0))
    run = tmp_path / "run"
    bridge = Bridge("--config", str(config), *rehearsal.port_args(), "--out", str(run), "--skip-pairing-check")
    wait_for(lambda: data_rows(run) >= 30, "log rows")
    return bridge, run


def test_three_sigints_a_millisecond_apart_stop_the_run_once(rehearsal, tmp_path):
    bridge, run = _mid_run(rehearsal, tmp_path)
    for _ in range(3):
        bridge.signal(signal.SIGINT)
        time.sleep(0.001)
    assert_interrupted(bridge, rehearsal, signal.SIGINT)
    assert summary(run)["end_reason"] == "interrupted (SIGINT)"
    assert_log_ends_with_every_robot_stopped(run, ["1", "2", "3"])


def test_ctrl_c_every_60_ms_for_a_second_cannot_cut_the_stop_short(rehearsal, tmp_path):
    bridge, run = _mid_run(rehearsal, tmp_path)
    until = time.monotonic() + 1.0
    while time.monotonic() < until:
        if bridge.process.poll() is None:
            bridge.signal(signal.SIGINT)
        time.sleep(0.06)
    assert_interrupted(bridge, rehearsal, signal.SIGINT)
    assert summary(run)["end_reason"] == "interrupted (SIGINT)"
    assert_log_ends_with_every_robot_stopped(run, ["1", "2", "3"])


# ---------------------------------------------------------------------- a recorded video instead of the camera


def render_recording(path: Path, config_path: Path, seconds: float) -> None:
    """``seconds`` of the lab's scene (robots at their initial poses), as the rehearsal's camera renders it."""
    import sim
    from bridge.config import load_config
    from bridge.mock import synthetic_camera

    config = load_config(config_path)
    assert config.camera is not None
    clock = VirtualClock()
    with sim.World(clock) as world:
        for robot in config.robots:
            assert robot.initial_pose is not None
            world.add_robot(robot.robot_id, *robot.initial_pose)
        for obstacle in config.obstacles:
            world.add_obstacle(obstacle.x, obstacle.y, obstacle.radius, name=obstacle.key)
        camera = synthetic_camera(config, world)
        size = (config.camera.synthetic_width, config.camera.synthetic_height)
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), config.camera.rate, size, False)
        for _ in range(round(seconds * config.camera.rate)):
            frame = camera.read()
            assert frame is not None
            writer.write(frame.image)
            clock.advance(1 / config.camera.rate)
        writer.release()


def test_a_recorded_video_replays_at_its_rate_and_gives_fresh_poses(rehearsal, tmp_path):
    config = rehearsal.lab_file(tmp_path / "lab.yaml", lab(duration=5.0))
    video = tmp_path / "recording.avi"
    render_recording(video, config, seconds=8.0)
    run = tmp_path / "run"
    replayed = ["--camera-source", str(video), "--open-loop", "--out", str(run)]  # the robots move blind
    bridge = Bridge("--config", str(config), *rehearsal.port_args(), *replayed)
    assert bridge.finish() == 1, bridge.err  # the recording shows the robots standing at their starts
    assert bridge.out.splitlines()[-1].startswith("FAILED: robot 1 not on its node (")
    assert "Traceback" not in bridge.err
    assert "the pairing check is skipped" in bridge.err and "pairing check:" not in bridge.out
    assert summary(run)["end_reason"] == "duration reached"
    log = rows(run)
    stale = [row for row in log if "ms old" in row["safety"] and float(row["t"]) > 1.0]
    assert not stale, stale[:3]
    first = {row["robot"]: row for row in reversed(log) if row["x"]}
    for robot in LAB["robots"]:  # the poses are the recording's, not the live camera's
        x, y, _ = robot["initial_pose"]
        assert (float(first[robot["id"]]["x"]), float(first[robot["id"]]["y"])) == pytest.approx((x, y), abs=0.01)
    rehearsal.assert_every_robot_stopped()


# ---------------------------------------------------------------------- a link killed mid-run (odometry)

ODOMETRY = {key: value for key, value in lab(pose_source="odometry").items() if key != "camera"}


@pytest.mark.parametrize("turning", ["pairing", "identify"])
def test_a_link_lost_while_robots_turn_at_the_start_leaves_the_robot_said_possibly_turning(
    rehearsal, tmp_path, turning
):
    """The lab's link of a robot turning in the pairing check (or ``--identify``) died: the run was
    refused with status 2, 'no robot moved', and nothing said that its stop could not be sent (a
    newcomer's trial; ``--identify`` exited 1 without a word about it)."""
    config = rehearsal.lab_file(tmp_path / "lab.yaml", lab(duration=5.0))
    (tmp_path / "by-id").mkdir()
    extra = ["--identify"] if turning == "identify" else []
    out = ["--out", str(tmp_path / "run")]
    bridge = Bridge("--config", str(config), *rehearsal.port_args(tmp_path / "by-id"), *out, *extra)
    wait_for(lambda: bridge.said("robot 3 on "), "the start lines")
    time.sleep(0.4)  # robot 1 is turning
    rehearsal.unplug("1")
    assert bridge.finish() == 1, bridge.err
    failed = "not every robot could be identified" if extra else "the pairing check failed, no run started"
    assert failed in bridge.err, bridge.err
    assert "robot 1 (port " in bridge.err and "could not be sent: may still be moving; stop it by hand" in bridge.err
    assert "Traceback" not in bridge.err
    if not extra:  # robots 2 and 3 turned alone: not blamed for robot 1 turning on (they were)
        assert "keep the other robots still" not in bridge.err, bridge.err
        assert "may still be moving" in summary(tmp_path / "run")["end_reason"]


@pytest.mark.parametrize("rehearsal", [ODOMETRY], indirect=True, ids=["odometry"])
def test_a_link_killed_mid_run_stops_only_that_robot_and_the_others_finish(rehearsal, tmp_path):
    config = rehearsal.lab_file(tmp_path / "lab.yaml", {**ODOMETRY, "duration": 5.0})
    run = tmp_path / "run"
    (tmp_path / "by-id").mkdir()
    bridge = Bridge("--config", str(config), *rehearsal.port_args(tmp_path / "by-id"), "--out", str(run))
    wait_for(lambda: data_rows(run) >= 3 * 75, "1.5 s of log rows")
    rehearsal.unplug("2")
    assert bridge.finish() == 1, bridge.err  # the run reached its duration without robot 2: FAILED
    assert "Traceback" not in bridge.err
    result = summary(run)
    assert result["end_reason"] == "duration reached"
    # a pulled adapter: its last stop cannot go, and a robot without a watchdog drives on; the run said
    # "safety-stopped (link failed)" of a robot the camera saw leave the arena (a newcomer's trial)
    last_line = bridge.out.splitlines()[-1]
    assert "robot 2 not on its node (link down, not stopped: may still be moving)" in last_line, last_line
    assert list(result["failed_robots"]) == ["2"]
    assert [e["robot"] for e in result["events"] if "link failed" in e["event"]] == ["2"]
    assert [e["robot"] for e in result["events"] if "may still be moving at its last speed" in e["event"]] == ["2"]
    assert result["robots"]["2"]["stopped_time"] == 0, result["robots"]["2"]
    assert "robot 2: link failed" in bridge.out
    log = rows(run)
    failed_at = min(float(r["t"]) for r in log if r["robot"] == "2" and "link failed" in r["safety"])
    after = [r for r in log if float(r["t"]) > failed_at + 0.1]
    assert all(r["mode"] == "stopped" for r in after if r["robot"] == "2")
    assert {r["robot"] for r in after if r["mode"] != "stopped"} == {"1", "3"}  # the others went on
    assert_log_ends_with_every_robot_stopped(run, ["1", "2", "3"], unreachable=("2",))
    rehearsal.assert_every_robot_stopped()  # robots 1 and 3 (robot 2's port is gone)


@pytest.fixture
def foreign_robot() -> Iterator[str]:
    """Another emulated robot on a pty of its own (``khepera-sim --pty``), in no one's camera view:
    another lab's robot, or an adapter plugged in in the place of one of this run's."""
    process = subprocess.Popen(
        [sys.executable, "-m", "sim", "--pty"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV
    )
    assert process.stdout is not None
    device = process.stdout.readline().split()[-1]
    assert device.startswith("/dev/"), device
    try:
        yield device
    finally:
        process.terminate()
        process.communicate(timeout=10)


def test_the_rehearsals_commands_say_what_was_wrong_and_a_second_run_counts_nothing_again(rehearsal):
    """A second ``run`` re-timed the staged faults and sent moving obstacles back to their start."""
    stdin, stdout = rehearsal.process.stdin, rehearsal.process.stdout
    assert stdin is not None and stdout is not None
    for command in ("run", "run", "plug 1", "plug 9", "unplug 1"):
        stdin.write(f"{command}\n")
    stdin.flush()
    assert [stdout.readline(), stdout.readline()] == ["run\n", "unplugged 1\n"]
    rehearsal.unplugged.add("1")
    stdin.write("unplug 1\nunplug 9\n")
    stdin.flush()
    err = rehearsal.stop()
    assert "unplug 1: robot 1 is unplugged already" in err and "unplug 9: robot 9 is not a robot here" in err, err
    assert "rehearsal: run: the run began" in err and "ago; not counted again" in err, err
    assert "plug 1: robot 1 is plugged in" in err, err
    assert "plug 9: robot 9 is not a robot here (robots: 1, 2, 3)" in err, err


def unplugged_mid_run(
    rehearsal: Rehearsal, tmp_path: Path, data: dict[str, Any] | None = None
) -> tuple[Bridge, Path, Path]:
    """A 4.5 s run of ``data`` (the camera's lab) on the robots' by-id links, robot 2 unplugged 1 s in:
    the bridge, its run folder and the by-id folder (a reopened link's check ends about 3.3 s in)."""
    config = rehearsal.lab_file(tmp_path / "lab.yaml", {**(data or LAB), "duration": 4.5})
    run, by_id = tmp_path / "run", tmp_path / "by-id"
    by_id.mkdir()
    bridge = Bridge("--config", str(config), *rehearsal.port_args(by_id), "--out", str(run))
    wait_for(lambda: data_rows(run) >= 3 * 50, "1 s of log rows")
    rehearsal.unplug("2")
    return bridge, run, by_id


def test_a_link_that_comes_back_to_another_robot_is_let_go_not_driven(rehearsal, foreign_robot, tmp_path):
    """Main (a re-check of the lab path): after an unplug the bridge reopened whatever took the freed
    port name and drove it as the robot it had lost: there, another process's emulated robot."""
    bridge, run, by_id = unplugged_mid_run(rehearsal, tmp_path)
    os.symlink(foreign_robot, by_id / "robot-2")  # its name now reaches another robot
    assert bridge.finish() == 1, bridge.err
    assert "Traceback" not in bridge.err
    events = [e["event"] for e in summary(run)["events"] if e["robot"] == "2"]
    assert any(e.startswith("link back after") and "turning on the spot" in e for e in events), events
    refused = [e for e in events if e.startswith("not rejoining: its marker")]
    assert refused and "not tried again" in refused[0], events
    assert not any("rejoining with priority" in e for e in events), events
    back = min(float(r["t"]) for r in rows(run) if r["robot"] == "2" and "to rejoin: turning" in r["safety"])
    after = [r for r in rows(run) if r["robot"] == "2" and float(r["t"]) >= back]
    assert {r["mode"] for r in after} == {"stopped"}  # turned on the spot, never driven
    assert all(float(r["v"] or 0) == 0 for r in after if r["v"] != "nan")
    # the robot the run lost was never stopped (its adapter pulled mid-command): the stop went to the other
    last_line = bridge.out.splitlines()[-1]
    assert "robot 2 not on its node (link down, not stopped: may still be moving)" in last_line, last_line
    assert "robot 2 itself may still be moving at its last speed" in refused[0], refused
    with Khepera3(foreign_robot, deadman=None) as probe:  # the other robot: turned, then stopped
        speed = probe.read_speed()
        assert max(abs(speed.left), abs(speed.right)) < STOPPED, speed


@pytest.mark.parametrize("rehearsal", [ODOMETRY], indirect=True, ids=["odometry"])
def test_without_a_camera_a_link_that_comes_back_to_a_robot_whose_encoders_disagree_is_let_go(
    rehearsal, foreign_robot, tmp_path
):
    with Khepera3(foreign_robot, deadman=None) as other:
        other.set_encoders(150000, -150000)  # a robot that drove elsewhere
    bridge, run, by_id = unplugged_mid_run(rehearsal, tmp_path, ODOMETRY)
    os.symlink(foreign_robot, by_id / "robot-2")
    assert bridge.finish() == 1, bridge.err
    assert "Traceback" not in bridge.err
    events = [e["event"] for e in summary(run)["events"] if e["robot"] == "2"]
    refused = [e for e in events if e.startswith("not rejoining: its encoders read")]
    assert refused and "wheel could have gone" in refused[0], events
    assert not any("rejoining with priority" in e for e in events), events
    assert "may still be moving" in summary(run)["failed_robots"]["2"]
    with Khepera3(foreign_robot, deadman=None) as probe:  # the other robot: sent a stop, never driven
        speed = probe.read_speed()
        assert max(abs(speed.left), abs(speed.right)) < STOPPED, speed


@pytest.mark.parametrize("rehearsal", [LAB, ODOMETRY], indirect=True, ids=["camera", "odometry"])
def test_a_link_that_comes_back_to_the_same_robot_rejoins_once_checked(rehearsal, tmp_path, request):
    """With the camera its marker must turn; on odometry its encoders must read what it can have driven."""
    camera = request.node.callspec.id == "camera"
    bridge, run, by_id = unplugged_mid_run(rehearsal, tmp_path, None if camera else ODOMETRY)
    time.sleep(0.3)
    rehearsal.plug("2", by_id)
    bridge.finish()
    assert "Traceback" not in bridge.err
    events = [e["event"] for e in summary(run)["events"] if e["robot"] == "2"]
    admitted = [e for e in events if "rejoining with priority 4" in e]
    expected = (
        "its marker turned 0." if camera else "link back after 1 attempt(s); its encoders read what it can have driven"
    )
    assert admitted and admitted[0].startswith(expected), events
    assert not any(e.startswith("not rejoining") for e in events), events
    joined = next(e["t"] for e in summary(run)["events"] if e["event"] in admitted)
    controlled = [r for r in rows(run) if r["robot"] == "2" and float(r["t"]) > joined and r["mode"] != "stopped"]
    assert controlled, "robot 2 was not driven again after it rejoined"
    assert_log_ends_with_every_robot_stopped(run, ["1", "2", "3"])
    rehearsal.assert_every_robot_stopped()


# ---------------------------------------------------------------------- formation-bridge --rehearse


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def _rehearsal_pid(bridge: Bridge) -> int:
    line = next(line for line in bridge.output.out if line.startswith("rehearsal (pid "))
    return int(line.split()[2].rstrip(","))


def test_rehearse_runs_the_real_path_against_its_own_emulated_lab_and_stops_it(tmp_path):
    data = lab(duration=2.0)  # no ports, no camera source: the lab is emulated
    # a staged camera fault counts from the run's start, as in --mock (it struck 4.6 s early, during
    # the start-up's pairing check: the rehearsal counted from its own start; a newcomer's trial)
    data["simulation"] = {**data.get("simulation", {}), "camera_faults": [{"kind": "drop", "start": 1.0, "stop": 1.3}]}
    data["camera"] = {**data["camera"], "calibration": "my-calibration.yaml"}  # the lab's, not used here: said
    config = write(tmp_path / "lab.yaml", data)
    run = tmp_path / "run"
    bridge = Bridge("--rehearse", "--config", str(config), "--out", str(run))
    assert bridge.finish() == 1, bridge.err  # 2 s are too short for robot 3 to reach its node: FAILED
    assert "robot 3 not on its node (" in bridge.out.splitlines()[-1]
    assert "Traceback" not in bridge.err
    line = next(line for line in bridge.output.out if line.startswith("rehearsal "))
    assert "no real robot moves" in line and "robot 1 at (0.30, 0.30) m on /dev/pts/" in line
    assert "camera http://127.0.0.1:" in line
    assert "pairing check: every robot turned its own marker (3 robots)" in bridge.out
    assert "calibration stand in for the file's camera.calibration my-calibration.yaml: those are not used" in (
        bridge.out
    )
    assert summary(run)["end_reason"] == "duration reached"
    stale = sorted(float(r["t"]) for r in rows(run) if "ms old" in r["safety"])
    assert stale and stale[0] > 1.1 and stale[-1] < 1.8, stale  # 1.0-1.3 s without frames, + max_pose_age
    assert_log_ends_with_every_robot_stopped(run, ["1", "2", "3"])
    assert _gone(_rehearsal_pid(bridge))
    assert yaml.safe_load(config.read_text()) == data  # the person's file is untouched


@pytest.mark.slow
def test_a_long_rehearsal_keeps_every_pose_fresh_and_settles_the_formation(tmp_path):
    trajectory = {**LAB["trajectory"], "speed": 0.015}  # 45 cm in 30 s: the formation stays on the table
    config = write(tmp_path / "lab.yaml", lab(duration=30.0, trajectory=trajectory))
    run = tmp_path / "run"
    bridge = Bridge("--rehearse", "--config", str(config), "--out", str(run))
    assert bridge.finish(timeout=120) == 0, bridge.err
    result = summary(run)
    assert result["end_reason"] == "duration reached" and result["collisions"]["total"] == 0
    assert all(stats["settle_time"] is not None for stats in result["robots"].values()), result["robots"]
    assert not [row for row in rows(run) if "ms old" in row["safety"]]
    assert_log_ends_with_every_robot_stopped(run, ["1", "2", "3"])


@pytest.mark.parametrize(
    "signum", [signal.SIGINT, pytest.param(signal.SIGTERM, marks=pytest.mark.slow)], ids=["SIGINT", "SIGTERM"]
)
def test_rehearse_interrupted_mid_run_stops_the_robots_then_the_rehearsal(tmp_path, signum):
    config = write(tmp_path / "lab.yaml", lab(duration=30.0))
    run = tmp_path / "run"
    bridge = Bridge("--rehearse", "--config", str(config), "--out", str(run), "--skip-pairing-check")
    wait_for(lambda: data_rows(run) >= 30, "log rows")
    bridge.signal(signum)  # to the group: the rehearsal, in a session of its own, is not hit
    code = bridge.finish()
    assert code == 128 + signum, bridge.err
    assert "Traceback" not in bridge.err and "could not send stop" not in bridge.err
    assert summary(run)["end_reason"] == f"interrupted ({signal.Signals(signum).name})"
    assert_log_ends_with_every_robot_stopped(run, ["1", "2", "3"])
    assert _gone(_rehearsal_pid(bridge))


def _children(pid: int) -> list[int]:
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def test_rehearse_interrupted_while_the_rehearsal_starts_stops_it(tmp_path):
    config = write(tmp_path / "lab.yaml", lab())
    bridge = Bridge("--rehearse", "--config", str(config), "--out", str(tmp_path / "run"))
    wait_for(lambda: _children(bridge.process.pid), "the rehearsal to be started")
    [child] = _children(bridge.process.pid)
    bridge.signal(signal.SIGTERM)
    assert bridge.finish() == 128 + signal.SIGTERM, bridge.err
    assert "Traceback" not in bridge.err and not bridge.said("rehearsal (pid ")
    assert _gone(child)


def test_rehearse_is_the_real_path_only(tmp_path, capsys):
    from bridge.cli import main

    config = write(tmp_path / "lab.yaml", lab())
    assert main(["--rehearse", "--mock", "--config", str(config)]) == 2
    assert "--rehearse is the real path against an emulated lab" in capsys.readouterr().err
    assert main(["--rehearse", "--config", str(config), "--port", "1=/dev/ttyUSB0"]) == 2
    assert "--rehearse opens the emulated robots' ptys itself" in capsys.readouterr().err


# ---------------------------------------------------------------------- the rehearsal world, in-process


def test_robots_without_a_pose_stand_in_a_row_inside_the_arena(tmp_path):
    from bridge.config import parse_config
    from bridge.rehearsal import RehearsalWorld, placements

    data = lab(pose_source="odometry")
    del data["camera"]
    for robot in data["robots"][1:]:
        del robot["initial_pose"]
    config = parse_config(data, "lab.yaml")
    poses, row = placements(config)
    assert row == ("2", "3")
    assert poses["1"] == (0.3, 0.3, 0.0)
    assert poses["2"] == pytest.approx((0.2, 0.6, 0.0)) and poses["3"] == pytest.approx((0.6, 0.6, 0.0))
    world = RehearsalWorld(config, tmp_path)
    try:
        assert [line.split()[:2] for line in world.lines()] == [["robot", "1"], ["robot", "2"], ["robot", "3"]]
        assert world.world.robot("3").pose.x == pytest.approx(0.6)
        with Khepera3(world.servers["2"].address, deadman=None) as probe:
            assert probe.version().version == 3
        address = world.servers["2"].address
        world.unplug("2")
        assert not Path(address).exists()
    finally:
        world.close()
        world.close()
    assert world.servers == {}


def test_a_simulation_section_places_the_robots_and_stages_its_faults_from_the_start(tmp_path):
    from bridge.config import parse_config
    from bridge.rehearsal import RehearsalWorld

    data = lab()
    data["simulation"] = {
        "initial_poses": {"1": [0.5, 0.5, 1.0], "2": [0.9, 0.5, 0.0], "3": [1.3, 0.5, 0.0]},
        "faults": {"2": {"mute": True, "start": 100.0}},
        "markers": {"1": 2, "2": 1},
    }
    world = RehearsalWorld(parse_config(data, "lab.yaml"), tmp_path)
    try:
        assert world.in_row == ()
        assert world.world.robot("1").pose.theta == 1.0
        faults = world.world.robot("2").faults
        assert faults.mute and faults.start == pytest.approx(world.origin + 100.0)  # not 100 s after boot
        assert world.camera_url is not None and world.calibration is not None
        from tracker.calibration import Calibration

        assert Calibration.load(world.calibration).camera.intrinsics.width == 640
    finally:
        world.close()


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_the_rehearsal_serves_until_a_signal_then_exits_0_and_removes_its_calibration(tmp_path, signum):
    process = subprocess.Popen(
        [sys.executable, "-m", "bridge.rehearsal", "--config", str(write(tmp_path / "lab.yaml", LAB))],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=ENV,
    )
    err = ""
    try:
        assert process.stdout is not None
        lines = [process.stdout.readline() for _ in range(6)]
        assert [line.split()[0] for line in lines] == ["robot", "robot", "robot", "camera", "calibration", "ready"]
        calibration = Path(lines[4].split()[1])
        assert calibration.exists()
        time.sleep(0.2)
        assert process.poll() is None  # serving
        process.send_signal(signum)
        err = process.communicate(timeout=10)[1]
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate()
    assert process.returncode == 0, err
    assert not calibration.exists() and "Traceback" not in err


def test_a_rehearsal_that_cannot_start_is_a_clear_error(tmp_path):
    from bridge.rehearsal import RehearsalError, RehearsalProcess

    with pytest.raises(RehearsalError, match="exited with status 2 before it was ready"):
        RehearsalProcess(tmp_path / "missing.yaml")


# ---------------------------------------------------------------------- what the rehearsal found, in-process


@pytest.fixture
def signal_handlers() -> Iterator[None]:
    """Put pytest's own signal handlers back after a test that lets a StopSignals receive one."""
    from bridge.signals import HANDLED

    previous = {signum: signal.getsignal(signum) for signum in HANDLED}
    yield
    for signum, handler in previous.items():
        signal.signal(signum, handler)


def test_a_signal_while_the_summary_is_written_leaves_it_whole(tmp_path, monkeypatch, signal_handlers):
    """Found by the plotting phase: a signal as the summary was written left summary.json empty."""
    from bridge import cli, runlog
    from bridge.config import parse_config
    from bridge.runfolder import RunFolder
    from bridge.signals import StopSignals

    dumps = runlog.json.dumps

    def dumps_then_signal(*args: Any, **kwargs: Any) -> str:
        text = dumps(*args, **kwargs)
        os.kill(os.getpid(), signal.SIGTERM)  # handled before write_summary goes on
        return text

    out = RunFolder.choose(str(tmp_path / "run"), "lab")  # before: it claims the folder with a run.json
    monkeypatch.setattr(runlog.json, "dumps", dumps_then_signal)
    result = {
        "end_time": 1.0,
        "end_reason": "duration reached",
        "ok": True,
        "verdict": "OK",
        "collisions": {"total": 0},
        "overruns": {},
        "robots": {},
        "events": [],
    }
    with StopSignals():
        status = cli._finish(parse_config(lab(), "lab.yaml"), out, result)
    monkeypatch.undo()
    assert status == 128 + signal.SIGTERM
    assert summary(tmp_path / "run") == result


def test_rehearse_identify_finds_swapped_markers_and_writes_a_configuration_that_passes_the_pairing_check(tmp_path):
    """robots 1 and 2 wear each other's marker: --identify says so and writes the file that fixes it."""
    starts = {r["id"]: r["initial_pose"] for r in LAB["robots"]}
    simulation = {"initial_poses": starts, "markers": {"1": 2, "2": 1}}
    config = write(tmp_path / "lab.yaml", lab(duration=1.0, simulation=simulation))
    fixed = tmp_path / "fixed.yaml"
    bridge = Bridge("--rehearse", "--identify", "--config", str(config), "--write", str(fixed))
    assert bridge.finish() == 0, bridge.err
    assert "wears marker 2 (configured: 1)" in bridge.out and "wears marker 1 (configured: 2)" in bridge.out
    assert "wears marker 3\n" in bridge.out
    written = yaml.safe_load(fixed.read_text())
    assert [r["marker"] for r in written["robots"]] == [2, 1, 3]
    assert all("port" not in r for r in written["robots"])  # the rehearsal's ptys are gone with it
    assert "Traceback" not in bridge.err
    run = Bridge("--rehearse", "--config", str(fixed), "--out", str(tmp_path / "run"))
    run.finish()
    assert "pairing check: every robot turned its own marker (3 robots)" in run.out, run.err
    assert_log_ends_with_every_robot_stopped(tmp_path / "run", ["1", "2", "3"])


def test_a_moving_obstacle_is_tracked_by_the_camera_stream_and_avoided(tmp_path):
    """An obstacle wearing marker 20 crosses the table at 3 cm/s across the formation's path; the bridge
    knows it only from the camera stream (the file says where it starts) and avoids it."""
    path = {"type": "line", "start": [0.95, 0.05], "heading": 1.5707963, "speed": 0.03, "stop_time": 40.0}
    obstacle = {"x": 0.95, "y": 0.05, "radius": 0.05, "marker": 20, "path": path}
    config = write(tmp_path / "lab.yaml", lab(duration=16.0, obstacles=[obstacle]))
    run = tmp_path / "run"
    bridge = Bridge("--rehearse", "--config", str(config), "--out", str(run), "--skip-pairing-check")
    bridge.finish()
    assert "Traceback" not in bridge.err, bridge.err
    avoiding = [r for r in rows(run) if r["mode"].startswith("avoid") and r["obstacle"] == "obstacle 0"]
    # where they avoided it is far from where the file puts it: they avoided where the camera saw it
    far = [r for r in avoiding if math.hypot(float(r["x"]) - 0.95, float(r["y"]) - 0.05) > 0.3]
    assert far, bridge.out
    assert summary(run)["collisions"]["robot_obstacle"] == 0
    assert_log_ends_with_every_robot_stopped(run, ["1", "2", "3"])


def test_the_rehearsal_says_when_its_process_was_held_up(caplog):
    """All three links of a rehearsal failed at once, 302 ms behind the loop, while the bridge kept its
    periods: the rehearsal itself (robots and camera in one process) was late, and nothing said so."""
    from bridge.rehearsal import STALL_TICK, watch_stalls

    done = threading.Event()
    now = [0.0]
    looks = iter([0.0, 0.0] + [STALL_TICK * k for k in range(1, 4)] + [0.4] * 3 + [0.5] * 20)

    def clock() -> float:
        now[0] = next(looks, now[0])
        if now[0] >= 0.5:
            done.set()
        return now[0]

    watch_stalls(done, clock)
    held = [r.getMessage() for r in caplog.records if "held up" in r.getMessage()]
    assert len(held) == 1 and held[0].startswith("held up 3"), held


def test_robots_seen_off_the_floor_or_on_an_obstacle_are_not_started(rehearsal, tmp_path):
    """The start-up checks looked only at the file's start poses: with a wrong calibration the camera
    put robots 1.2 m off the floor and the bridge drove them at full speed on those poses; a robot
    the camera saw on an obstacle, or outside the arena, was started too (a newcomer's trial)."""
    data = lab(duration=5.0)
    del data["robots"][0]["initial_pose"]  # the file does not say where robot 1 is: the camera does
    data["obstacles"] = [*data["obstacles"], {"x": 0.3, "y": 0.3, "radius": 0.05}]  # where robot 1 stands
    data["arena"] = {**data["arena"], "x_min": 0.2}  # robot 3 stands at x 0.15
    data["robots"][2].pop("initial_pose")
    config = rehearsal.lab_file(tmp_path / "lab.yaml", data)
    bridge = Bridge("--config", str(config), *rehearsal.port_args(), "--out", str(tmp_path / "run"))
    assert bridge.finish() == 2, bridge.out + bridge.err
    assert "where the robots are seen, they cannot start:" in bridge.err
    assert "robot 1 is seen at (0.3" in bridge.err and "on obstacle 1 (at (0.300, 0.300) m) by" in bridge.err
    assert "robot 3 is seen at (0.1" in bridge.err and "not inside the arena [0.2, 1.6] x [0, 1.2] m" in bridge.err
    assert "no robot was moved" in bridge.err and "Traceback" not in bridge.err
    assert "pairing check" not in bridge.out  # refused before any robot turned
    reason = summary(tmp_path / "run")["end_reason"]  # all of it, not its first line only
    assert reason.startswith("not started: where the robots are seen") and "robot 3 is seen" in reason, reason
    rehearsal.assert_every_robot_stopped()


def _run_on_changed_calibration(
    rehearsal: Rehearsal, tmp_path: Path, change: Callable[[dict[str, Any]], None], duration: float = 5.0
) -> Bridge:
    """A lab run of ``duration`` s on the rehearsal's calibration file as ``change`` leaves it (a copy)."""
    assert rehearsal.calibration is not None
    calibration = yaml.safe_load(Path(rehearsal.calibration).read_text())
    change(calibration)
    changed = tmp_path / "calibration-changed.yaml"
    changed.write_text(yaml.safe_dump(calibration))
    config = rehearsal.lab_file(tmp_path / "lab.yaml", lab(duration=duration))
    data = yaml.safe_load(config.read_text())
    data["camera"]["calibration"] = str(changed)
    write(config, data)
    return Bridge("--config", str(config), *rehearsal.port_args(), "--out", str(tmp_path / "run"))


def test_a_calibration_made_at_another_image_size_is_said_and_no_robot_moves(rehearsal, tmp_path):
    """A calibration of another camera mode drove the robots on poses 1.2 m off (a newcomer's trial):
    frames of another size than the calibration's are not tracked, and the start says why."""

    def another_size(calibration: dict[str, Any]) -> None:
        calibration["intrinsics"].update(image_width=1280, image_height=960)

    bridge = _run_on_changed_calibration(rehearsal, tmp_path, another_size)
    assert bridge.finish() == 2, bridge.out + bridge.err
    assert "the camera gives 640x480 frames, but its calibration was made at 1280x960" in bridge.err, bridge.err
    assert "no robot was moved" in bridge.err and "Traceback" not in bridge.err
    rehearsal.assert_every_robot_stopped()


def test_a_camera_moved_since_its_calibration_is_refused_by_its_floor_references(rehearsal, tmp_path):
    """Another camera's calibration, or the right one with the camera bumped 6 x 4 cm, put every pose
    4-7 cm off and the run drove to OK (a newcomer's re-check): the reference markers the calibration
    was made on are seen where they were surveyed, or nothing starts."""

    def bumped(calibration: dict[str, Any]) -> None:  # as surveyed before the camera moved by (5, 3) cm
        references = calibration["reference_markers"].items()
        calibration["reference_markers"] = {mid: [x + 0.05, y + 0.03] for mid, (x, y) in references}

    bridge = _run_on_changed_calibration(rehearsal, tmp_path, bumped)
    assert bridge.finish() == 2, bridge.out + bridge.err
    assert "floor reference markers are seen away from where the calibration surveyed them (marker 46 5." in (
        bridge.err
    ), bridge.err  # 5.8 cm, and so for the three others
    assert "the camera has moved since its calibration" in bridge.err and "no robot was moved" in bridge.err
    assert "pairing check" not in bridge.out and "Traceback" not in bridge.err
    rehearsal.assert_every_robot_stopped()


def test_a_calibration_whose_floor_references_are_not_in_view_says_nothing_was_checked(rehearsal, tmp_path):
    """Another floor's calibration (its references 40-43; this floor has 46-49): the run drove on poses
    4-7 cm off and no line said the calibration check had not run (a newcomer's trial)."""

    def another_floor(calibration: dict[str, Any]) -> None:
        references = sorted(calibration["reference_markers"].items())
        calibration["reference_markers"] = {40 + k: xy for k, (_, xy) in enumerate(references)}

    bridge = _run_on_changed_calibration(rehearsal, tmp_path, another_floor, duration=1.0)
    bridge.finish()
    assert (
        "calibration check: none of the calibration's floor reference markers (40, 41, 42, 43) is in view" in bridge.err
    ), bridge.err
    assert "seen where surveyed" not in bridge.out and "Traceback" not in bridge.err
    rehearsal.assert_every_robot_stopped()


def test_ctrl_z_mid_run_stops_every_robot_and_ends_the_run(rehearsal, tmp_path):
    """Ctrl-Z suspended the bridge with its robots driving at their last speeds (the firmware has no
    watchdog): two of a newcomer's robots collided. It ends the run as Ctrl-C does, exit 148."""
    _signal_in("running", signal.SIGTSTP, rehearsal, tmp_path)
