"""formation-bridge: mock runs, outputs, errors, plot and stop sub-commands, signals."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time

import pytest
import serial
import yaml

from bridge import platform as platform_module
from bridge.cli import default_scenario, main
from tests.helpers import start_khepera_sim, stop_process

FIG7 = default_scenario().parent / "fig7_obstacles.yaml"
TOO_SHORT = 1
"""The exit status of a run that reached its duration before the robots reached their nodes: FAILED."""


def test_print_config_is_a_valid_commented_configuration(capsys, tmp_path):
    assert main(["--print-config"]) == 0
    text = capsys.readouterr().out
    assert "# formation-bridge configuration" in text
    path = tmp_path / "default.yaml"
    path.write_text(text)
    from bridge.config import load_config

    assert len(load_config(path).robots) == 3


def test_mock_run_writes_log_summary_and_plots_and_ends_with_its_verdict(tmp_path, capsys):
    log, summary, plots = tmp_path / "run.csv", tmp_path / "s.json", tmp_path / "plots"
    code = main(
        [
            "--mock",
            "--scenario",
            str(FIG7),
            "--log",
            str(log),
            "--summary",
            str(summary),
            "--plot",
            str(plots),
        ]
    )
    assert code == 0
    out = capsys.readouterr().out
    assert f"log: {log}" in out and f"summary: {summary}" in out
    assert out.splitlines()[-1] == "OK"
    assert "  robot 2: holds its node, settled 12.1 s after start" in out
    assert "min clearance obstacle 0.032 m / robot 0.092 m" in out  # millimetres, as README gives them
    with log.open(newline="") as handle:
        header = next(csv.reader(handle))
    for column in (
        "t",
        "robot",
        "x",
        "y",
        "theta",
        "node",
        "node_x",
        "node_y",
        "mode",
        "obstacle",
        "d",
        "V",
        "v",
        "omega",
        "left",
        "right",
    ):
        assert column in header
    data = json.loads(summary.read_text())
    assert data["end_reason"] == "duration reached" and set(data["robots"]) == {"1", "2", "3"}
    assert data["ok"] is True and data["verdict"] == "OK"
    assert all(stats["holds_node"] is True for stats in data["robots"].values())
    assert sorted(p.name for p in plots.iterdir()) == [
        "distance.png",
        "formation.png",
        "lyapunov.png",
        "trajectories.png",
    ]
    assert main(["plot", str(log), "--out", str(tmp_path / "again"), "--config", str(FIG7)]) == 0


def test_speed_scale_slows_everything(tmp_path):
    log = tmp_path / "run.csv"
    assert (
        main(
            [
                "--mock",
                "--scenario",
                str(FIG7),
                "--duration",
                "6",
                "--speed-scale",
                "0.5",
                "--log",
                str(log),
                "--summary",
                str(tmp_path / "s.json"),
            ]
        )
        == TOO_SHORT
    )
    with log.open(newline="") as handle:
        speeds = [float(r["v"]) for r in csv.DictReader(handle) if r["v"]]
    assert max(speeds) <= 0.075 + 1e-9


def test_bad_scenario_is_reported_without_traceback(tmp_path, capsys):
    data = yaml.safe_load(FIG7.read_text())
    data["robots"][0]["priority"] = "first"
    data["controller"]["gain"] = 1
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data))
    assert main(["--mock", "--scenario", str(path)]) == 2
    err = capsys.readouterr().err
    assert "2 problem(s)" in err and "robots[0].priority" in err and "controller.gain: unknown key" in err
    assert "Traceback" not in err


def test_help_says_when_the_exit_status_is_0(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    help_text = " ".join(capsys.readouterr().out.split())
    assert "Exit status: 0 duration reached and verdict OK; 1 verdict FAILED (a collision, a robot stuck" in help_text


def test_real_mode_needs_a_config_and_ports(tmp_path, capsys):
    assert main([]) == 2
    assert "real robots need --config" in capsys.readouterr().err
    assert main(["--camera"]) == 2
    assert "--camera is for --mock" in capsys.readouterr().err
    assert main(["--mock", "--speed-scale", "2"]) == 2


def test_stop_of_a_port_a_running_program_holds_says_so_and_who(capsys):
    """``formation-bridge stop PORT`` on a port a live bridge drove said 'stopped', status 0, and the
    robot drove on at the bridge's next command (a newcomer's trial)."""
    process, robots = start_khepera_sim("--pty")
    try:
        from khepera import Khepera3

        with Khepera3(robots[0][1], deadman=None) as driving:  # this test stands for the running bridge
            driving.set_velocity(0.05, 0.0)
            assert main(["stop", robots[0][1]]) == 1
            err = capsys.readouterr().err
            assert f"{robots[0][1]}: stop sent, but pid {os.getpid()} (" in err, err
            assert "holds the port and may drive the robot again: end it" in err
            time.sleep(0.3)
            assert driving.read_speed() == (0, 0)  # the stop went all the same
        assert main(["stop", robots[0][1]]) == 0
        assert capsys.readouterr().out == f"{robots[0][1]}: stopped\n"
    finally:
        stop_process(process)


def test_stop_subcommand_stops_robots_left_moving():
    process, robots = start_khepera_sim("--tcp", "127.0.0.1:0")
    try:
        from khepera import Khepera3

        address = robots[0][1]
        crashed_host = serial.serial_for_url(address, timeout=0.5)  # a host that dies without stopping
        crashed_host.write(b"D,l5000,l5000\r")
        assert crashed_host.read(3) == b"d\r\n"
        crashed_host.close()
        with Khepera3(address, deadman=None) as robot:
            assert robot.read_speed().left > 1000  # still driving
            robot._closed = True
            robot._port.close()
        assert main(["stop", address]) == 0
        with Khepera3(address, deadman=None) as robot:
            time.sleep(0.2)
            speed = robot.read_speed()
        assert abs(speed.left) < 200 and abs(speed.right) < 200
    finally:
        stop_process(process)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_signal_stops_every_robot_and_completes_log_and_summary(tmp_path, signum):
    log, summary = tmp_path / "run.csv", tmp_path / "s.json"
    slow = tmp_path / "long.yaml"
    data = yaml.safe_load(FIG7.read_text())
    # an hour: far past the signal (the mock runs ~50x real time) and cheap to check at load (the check that
    # the structure stays in the arena samples the whole duration every 0.1 s: 100000 s cost ~6 s)
    data["duration"] = 3600.0
    data["trajectory"]["stop_time"] = 30.0  # the structure stays in the arena however long the run
    slow.write_text(yaml.safe_dump(data))
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "bridge",
            "--mock",
            "--scenario",
            str(slow),
            "--log",
            str(log),
            "--summary",
            str(summary),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    deadline = time.monotonic() + 30
    while (not log.exists() or log.stat().st_size < 5000) and time.monotonic() < deadline:
        time.sleep(0.05)
    process.send_signal(signum)
    _, err = process.communicate(timeout=30)
    assert process.returncode == 128 + signum, err
    assert "Traceback" not in err
    with log.open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    last = {r["robot"]: r for r in rows}
    assert all(r["mode"] == "stopped" and r["left"] == "0" and r["right"] == "0" for r in last.values())
    assert json.loads(summary.read_text())["end_reason"] == f"interrupted ({signal.Signals(signum).name})"


def _fig7_with(tmp_path, **simulation):
    data = yaml.safe_load(FIG7.read_text())
    data["simulation"].update(simulation)
    path = tmp_path / "fig7.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _pairing_run(tmp_path, scenario):
    """Arguments of a short mock camera run that starts with the pairing check."""
    return [
        "--mock",
        "--camera",
        "--pairing-check",
        "--scenario",
        str(scenario),
        "--duration",
        "0.5",
        "--log",
        str(tmp_path / "r.csv"),
        "--summary",
        str(tmp_path / "s.json"),
    ]


def test_pairing_check_passes_when_every_robot_wears_its_marker(tmp_path, capsys):
    path = _fig7_with(tmp_path)
    args = _pairing_run(tmp_path, path)
    assert main(args) == TOO_SHORT
    assert "pairing check: every robot turned its own marker (3 robots)" in capsys.readouterr().out


def test_pairing_check_refuses_swapped_markers_and_names_them(tmp_path, capsys):
    path = _fig7_with(tmp_path, markers={"1": 2, "2": 1})  # robots 1 and 2 wear each other's markers
    args = _pairing_run(tmp_path, path)
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "the pairing check failed, no run started" in err
    assert "(robot 1) turned the marker of robot 2: ports or markers are swapped" in err
    assert "(robot 2) turned the marker of robot 1" in err
    assert not (tmp_path / "r.csv").exists()


def test_a_run_leaves_one_complete_run_folder_that_plot_needs_nothing_else_for(tmp_path, capsys):
    assert (
        main(["--mock", "--scenario", "fig7_obstacles", "--duration", "3", "--out", str(tmp_path / "run")]) == TOO_SHORT
    )
    run = tmp_path / "run"
    assert sorted(p.name for p in run.iterdir()) == ["config.yaml", "run.csv", "run.json", "run.mcap", "summary.json"]
    from bridge.config import load_config

    recorded = load_config(run / "config.yaml", require_simulation=True)
    assert recorded.duration == 3.0 and len(recorded.obstacles) == 2
    assert json.loads((run / "run.json").read_text())["argv"][:3] == ["--mock", "--scenario", "fig7_obstacles"]
    capsys.readouterr()
    assert main(["plot", str(run)]) == 0
    assert "obstacles are not drawn" not in capsys.readouterr().err
    assert (run / "formation.png").exists()


def test_a_short_run_says_which_robots_are_not_on_their_node_last_and_exits_1(tmp_path, capsys):
    assert main(["--mock", "--scenario", "fig7_obstacles", "--duration", "2", "--out", str(tmp_path / "run")]) == 1
    verdict = capsys.readouterr().out.splitlines()[-1]
    assert verdict.startswith("FAILED: robot 1 not on its node (") and "robot 3 not on its node (" in verdict
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["verdict"] == verdict


def test_a_robot_stopped_for_good_by_a_blocked_motor_is_stuck_and_fails_the_run(tmp_path, capsys, caplog):
    path = _fig7_with(tmp_path, faults={"3": {"blocked": "both", "start": 0.0}})
    assert main(["--mock", "--scenario", str(path), "--duration", "16", "--out", str(tmp_path / "run")]) == 1
    captured = capsys.readouterr()
    assert "robot 3: stuck: " in caplog.text  # logged as it happened (stderr, outside pytest)
    verdict = captured.out.splitlines()[-1]
    assert verdict.startswith("FAILED: robot 3 not on its node (") and "m off, stopped: motor blocked)" in verdict
    assert verdict.endswith("robot 3 stuck 16 s")  # the others made it: only robot 3 is named
    assert "robot 3: NOT on its node, settled never" in captured.out
    assert "safety-stopped 15.0 s (motor blocked 15.0 s)" in captured.out
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert [e["event"].split(":")[0] for e in summary["events"] if e["robot"] == "3"] == [
        "left and right motor blocked",
        "stuck",
    ]


def test_a_collision_fails_a_run_that_reached_its_duration(tmp_path, capsys):
    from bridge.cli import _finish
    from bridge.config import load_config
    from bridge.control.avoidance import Circle
    from bridge.runfolder import RunFolder
    from bridge.runlog import SummaryBuilder
    from bridge.signals import StopSignals

    builder = SummaryBuilder()
    builder.robot("1", 0.0)
    builder.record_rows([{"t": 0.0, "robot": "1", "mode": "attract", "node": 0, "d": 0.001}], 0.02)
    ok = builder.build(0.0, "duration reached", {"events": []})
    with StopSignals():  # as the command runs it (a signal an earlier test took is not this run's)
        assert _finish(load_config(FIG7), RunFolder.choose(str(tmp_path / "a"), "fig7"), ok) == 0
    assert capsys.readouterr().out.splitlines()[-1] == "OK"
    builder.record_clearances({"1": (1.0, 1.0)}, [Circle("obstacle 0", 1.0, 1.1, 0.05)], 0.065)
    collided = builder.build(0.0, "duration reached", {"events": []})
    with StopSignals():
        assert _finish(load_config(FIG7), RunFolder.choose(str(tmp_path / "b"), "fig7"), collided) == 1
    out = capsys.readouterr().out.splitlines()
    assert out[-1] == "FAILED: 1 collision" and "collisions: 1 (on the ground truth)" in out[0]
    # on a real floor the count is the pose source's, and the line says so (main said "collisions: 0")
    builder.record_clearances({"1": (2.0, 2.0)}, [Circle("obstacle 0", 1.0, 1.1, 0.05)], 0.065, "camera")
    with StopSignals():
        _finish(
            load_config(FIG7), RunFolder.choose(str(tmp_path / "c"), "fig7"), builder.build(0.0, "x", {"events": []})
        )
    assert "collisions: 1 (on the camera poses: no ground truth on a real floor)" in capsys.readouterr().out
    # odometry drifts: a newcomer's lab run ended OK, 'holds its node, 1 mm', with robots 7-30 cm off
    builder.record_clearances({"1": (2.0, 2.0)}, [], 0.065, "odometry")
    with StopSignals():
        _finish(
            load_config(FIG7), RunFolder.choose(str(tmp_path / "d"), "fig7"), builder.build(0.0, "x", {"events": []})
        )
    assert "(on the odometry poses, as are the nodes held: no ground truth on a real floor, and odometry drifts)" in (
        capsys.readouterr().out
    )


def test_the_default_run_folder_is_new_for_every_run(tmp_path):
    for _ in range(2):
        assert main(["--mock", "--duration", "0.5"]) == TOO_SHORT
    folders = sorted((tmp_path / "runs").iterdir())  # the tests run in tmp_path
    assert len(folders) == 2 and all(f.name.split("-", 2)[2].startswith("fig6") for f in folders)


@pytest.mark.parametrize(
    ("flag", "value", "expected"),
    [
        ("--log", "/proc/x.csv", "--log /proc: cannot write there"),
        ("--log", "somedir/", "is a folder; give a file name"),
        ("--summary", "/proc/s.json", "--summary /proc: cannot write there"),
        ("--plot", "/proc/plots", "--plot /proc/plots: cannot write there"),
        ("--log", "{tmp}/typo/run.csv", "--log {tmp}/typo/run.csv: there is no folder {tmp}/typo; make it first"),
        ("--out", "/proc/run", "--out /proc/run: cannot write there"),
    ],
)
def test_output_paths_are_checked_before_any_robot_moves(tmp_path, capsys, flag, value, expected):
    (tmp_path / "somedir").mkdir()
    assert main(["--mock", "--duration", "1", flag, value.format(tmp=tmp_path)]) == 2
    err = capsys.readouterr().err
    assert expected.format(tmp=tmp_path) in err and "Traceback" not in err
    assert not (tmp_path / "typo").exists()  # no folder made for a mistyped path
    assert "robot 1 on" not in capsys.readouterr().out  # refused before the platform opened


def test_nothing_is_overwritten(tmp_path, capsys):
    (tmp_path / "old.csv").write_text("precious\n")
    assert main(["--mock", "--duration", "1", "--log", str(tmp_path / "old.csv")]) == 2
    assert "exists already; nothing is overwritten" in capsys.readouterr().err
    assert (tmp_path / "old.csv").read_text() == "precious\n"
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "run.csv").write_text("x")
    assert main(["--mock", "--duration", "1", "--out", str(tmp_path / "full")]) == 2
    assert "exists and is not an empty folder" in capsys.readouterr().err


def test_an_unknown_shipped_scenario_names_the_choices(capsys):
    assert main(["--mock", "--scenario", "fig8"]) == 2
    assert "shipped: fig6_triangle_to_diamond, fig7_obstacles" in capsys.readouterr().err


LAB_ODOMETRY = """
arena: {x_min: 0.0, x_max: 3.0, y_min: 0.0, y_max: 2.0}
pose_source: odometry
robots:
  - {id: "1", port: /dev/pts/91, initial_pose: [0.5, 0.5, 0.0]}
  - {id: "2", port: /dev/pts/92, initial_pose: [1.0, 0.5, 0.0]}
formation: {nodes: [{distance: 0.3, angle: 3.14}, {distance: 0.3, angle: 1.57}]}
trajectory: {type: line, start: [0.8, 1.0], heading: 0.0, speed: 0.02}
"""


def _lab(tmp_path, text=LAB_ODOMETRY):
    path = tmp_path / "lab.yaml"
    path.write_text(text)
    return path


def test_two_robots_on_one_port_are_refused(tmp_path, capsys):
    same = _lab(tmp_path, LAB_ODOMETRY.replace("/dev/pts/92", "/dev/pts/91"))
    assert main(["--config", str(same)]) == 2
    assert "robots[1].port: /dev/pts/91 is already robots[0]'s" in capsys.readouterr().err
    lab = _lab(tmp_path)
    assert main(["--config", str(lab), "--port", "2=/dev/pts/91"]) == 2
    assert "robots '1' and '2' are both on /dev/pts/91" in capsys.readouterr().err


def test_a_robot_given_twice_in_port_is_refused(tmp_path, capsys):
    """Main took the last --port of a robot given twice: a slip of "3=" for "1=" ran robot 1 on its
    file's port, or on a device meant for another, without a word."""
    lab = _lab(tmp_path)
    assert main(["--config", str(lab), "--port", "2=/dev/pts/93", "--port", "2=/dev/pts/94"]) == 2
    assert "--port 2=/dev/pts/94: robot '2' is given twice (first --port 2=/dev/pts/93)" in capsys.readouterr().err


def test_a_port_that_does_not_open_in_time_is_named_without_a_traceback(tmp_path, capsys, monkeypatch):
    from khepera import LinkTimeout

    def slow(robot_id, port, config, clock):  # an unreachable socket:// host: the open gives up after 1 s
        raise LinkTimeout(f"robot {robot_id} ({port}): port {port!r} did not open within 1 s")

    monkeypatch.setattr(platform_module, "open_robot", slow)
    assert main(["--config", str(_lab(tmp_path)), "--out", str(tmp_path / "run")]) == 1  # a TimeoutError, an OSError
    expected = "\n  robot 1 (/dev/pts/91): port '/dev/pts/91' did not open within 1 s"
    assert expected in capsys.readouterr().err


@pytest.mark.parametrize(
    ("camera", "problem"),
    [
        ("", "camera: missing; pose_source 'camera' needs a camera section"),
        ("camera: {source: '0'}\n", "camera.calibration: missing; make one with 'tracker-calibrate floor'"),
        ("camera: {calibration: floor.yaml}\n", "camera.source: missing"),
        ("camera: {source: '0', calibration: floor.yaml}\n", "floor.yaml"),
    ],
)
def test_a_camera_that_cannot_work_is_refused_before_any_link_opens(tmp_path, capsys, camera, problem):
    text = LAB_ODOMETRY.replace("pose_source: odometry", "pose_source: camera").replace(
        ", initial_pose", ", marker: 1, initial_pose", 1
    )
    lab = _lab(tmp_path, text.replace("port: /dev/pts/92,", "port: /dev/pts/92, marker: 2,") + camera)
    assert main(["--config", str(lab), "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert problem in err and "did not open" not in err and "Traceback" not in err  # not after the links


def test_every_link_that_does_not_open_is_named_at_once(tmp_path, capsys):
    assert main(["--config", str(_lab(tmp_path)), "--out", str(tmp_path / "run")]) == 1  # neither pty is there
    err = capsys.readouterr().err
    assert "formation-bridge: 2 links did not open:\n" in err
    assert "  robot 1 (/dev/pts/91): cannot open port '/dev/pts/91': No such file or directory\n" in err
    assert "  robot 2 (/dev/pts/92): cannot open port '/dev/pts/92': No such file or directory" in err


def test_unit_slips_in_start_poses_and_periods_are_refused(tmp_path, capsys):
    degrees = _lab(tmp_path, LAB_ODOMETRY.replace("[0.5, 0.5, 0.0]", "[0.5, 0.5, 90]"))
    assert main(["--config", str(degrees)]) == 2
    assert "robots[0].initial_pose: robot 1 at (0.5, 0.5) m: expected a heading in radians" in capsys.readouterr().err
    period = _lab(tmp_path, "control_period: 20\n" + LAB_ODOMETRY)
    assert main(["--config", str(period)]) == 2
    assert "control_period: expected" in (err := capsys.readouterr().err) and "seconds, not milliseconds" in err


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["--mock", "--duration", "inf"], "--duration: expected a number > 0 and <= 14400 (s), got inf"),
        (["--mock", "--duration", "30000"], "got 30000; seconds, not milliseconds"),
        (["--mock", "--open-loop"], "--open-loop is for real robots"),
        (["--mock", "--scenario", "fig7_obstacles", "--config", "x.yaml"], "--mock takes one file"),
        (["--config", "x.yaml", "--scenario", "fig7_obstacles"], "--scenario is for --mock"),
    ],
)
def test_conflicting_or_impossible_options_are_refused(capsys, args, expected):
    assert main(args) == 2
    assert expected in capsys.readouterr().err


def test_a_link_that_fails_at_start_leaves_a_summary_saying_so(tmp_path, capsys):
    lab = _lab(tmp_path)
    code = main(["--config", str(lab), "--port", "1=/dev/no-such-1", "--port", "2=/dev/no-such-2", "--out", "r"])
    assert code == 1
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["ok"] is False and summary["end_reason"].startswith("not started: 2 links did not open: robot 1")
    assert "; robot 2 (/dev/no-such-2): cannot open port" in summary["end_reason"]
    assert "Traceback" not in capsys.readouterr().err


def test_plot_does_not_overwrite_panels(tmp_path, capsys):
    assert main(["--mock", "--scenario", "fig7_obstacles", "--duration", "2", "--out", "r", "--plot"]) == 1
    capsys.readouterr()
    assert main(["plot", "r"]) == 2
    assert "already has formation.png" in capsys.readouterr().err
    assert main(["plot", "r", "--force"]) == 0


def test_a_terminal_that_went_away_ends_the_progress_line_quietly():
    from bridge.feedback import Progress

    class Gone:
        def write(self, text):
            raise OSError(5, "Input/output error")

        def flush(self):
            raise OSError(5, "Input/output error")

    progress = Progress(10.0, Gone())  # type: ignore[arg-type]
    progress.step([{"t": 0.0, "robot": "1", "d": 0.1, "mode": "attract"}])
    progress.close()


def test_a_structure_that_would_leave_the_arena_is_refused(tmp_path, capsys):
    assert main(["--mock", "--scenario", "fig7_obstacles", "--duration", "2000"]) == 2
    assert "with --duration 2000: formation.nodes[" in (err := capsys.readouterr().err) and "leaves the arena" in err
    leaving = _lab(tmp_path, "duration: 200\n" + LAB_ODOMETRY)
    assert main(["--config", str(leaving)]) == 2
    assert "leaves the arena at t = " in capsys.readouterr().err


@pytest.mark.parametrize("given", ["nope.mcap", "runs/missing-run", "nope.csv"])
def test_plot_of_something_that_is_not_there_says_what_it_expected(tmp_path, capsys, given):
    assert main(["plot", str(tmp_path / given)]) == 2
    err = capsys.readouterr().err
    assert "no such file; expected a run folder" in err and "Traceback" not in err


def test_plot_of_a_file_that_is_no_run_says_what_it_is_not(tmp_path, capsys):
    table = tmp_path / "table.csv"
    table.write_text("a,b\n1,2\n")
    assert main(["plot", str(table), "--out", str(tmp_path / "p1")]) == 2
    assert "table.csv: not a run log: it has no robot, t, x, y column" in capsys.readouterr().err
    assert main(["--mock", "--duration", "0.5", "--out", str(tmp_path / "run")]) == 1  # too short to settle
    cut = tmp_path / "cut.mcap"  # a recording cut short (a full disk, a copy interrupted)
    whole = (tmp_path / "run" / "run.mcap").read_bytes()
    cut.write_bytes(whole[: len(whole) // 2])
    capsys.readouterr()
    assert main(["plot", str(cut), "--out", str(tmp_path / "p2")]) == 2
    assert "cut.mcap: not a readable MCAP recording" in capsys.readouterr().err


def test_warnings_speak_as_the_command_and_name_their_module_with_v(tmp_path):
    scenario = yaml.safe_load(FIG7.read_text())
    scenario["simulation"]["faults"] = {"1": {"mute": True, "start": 0.5, "stop": 1.5}}  # a link failure event
    path = tmp_path / "muted.yaml"
    path.write_text(yaml.safe_dump(scenario))
    for flags, voice in (([], "formation-bridge: t="), (["-v"], "WARNING bridge.runtime: t=")):
        command = [sys.executable, "-m", "bridge", "--mock", "--scenario", str(path), "--duration", "2", *flags]
        done = subprocess.run([*command, "--out", str(tmp_path / f"run{len(flags)}")], capture_output=True, text=True)
        events = [line for line in done.stderr.splitlines() if " robot 1: link " in line and "t=" in line]
        assert events and all(line.startswith(voice) for line in events), done.stderr


def test_an_output_closed_before_the_run_says_so_and_is_no_success(tmp_path):
    """``formation-bridge … | head -2`` with the reader gone before the run: main exited 0 with
    nothing printed and an empty run folder, though no run had happened; then exited 1 and still left
    the run folder empty."""
    read_end, write_end = os.pipe()
    os.close(read_end)  # the reader is gone before the first line
    command = [sys.executable, "-m", "bridge", "--mock", "--scenario", str(FIG7), "--duration", "1"]
    done = subprocess.run(
        [*command, "--out", str(tmp_path / "run"), "--no-record"],
        stdout=write_end,
        stderr=subprocess.PIPE,
        text=True,
        timeout=60,
    )
    os.close(write_end)
    assert done.returncode == 1, done.stderr
    assert "formation-bridge: the output was closed: its reader went away; stopped" in done.stderr
    assert "Traceback" not in done.stderr
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())  # the folder says why, as it did not
    assert summary["end_reason"] == "not started: the output was closed: its reader went away", summary


def test_a_run_folder_is_taken_by_one_run_and_plots_never_replace_another_runs(tmp_path, monkeypatch):
    """Two runs on one --out at once: both passed the check, the second turned every robot in its
    pairing check, then failed on run.csv with a traceback; --plot DIR replaced another run's panels
    (a newcomer's trial)."""
    import datetime

    from bridge import runfolder
    from bridge.runfolder import OutputError, RunFolder

    first = RunFolder.choose(str(tmp_path / "same"), "lab")
    assert json.loads((first.folder / "run.json").read_text())["pid"] == os.getpid()  # taken at the check
    with pytest.raises(OutputError, match="exists and is not an empty folder"):
        RunFolder.choose(str(tmp_path / "same"), "lab")
    made = runfolder._writable_folder

    def beaten(folder, flag):  # the other run claims it between this one's check and its claim
        made(folder, flag)
        (folder / "run.json").write_text("{}")

    monkeypatch.setattr(runfolder, "_writable_folder", beaten)
    with pytest.raises(OutputError, match="another run has just taken it; choose a new one"):
        RunFolder.choose(str(tmp_path / "race"), "lab")
    monkeypatch.undo()
    monkeypatch.chdir(tmp_path)  # runs/ here
    now = datetime.datetime(2026, 12, 15, 6, 30, 0)
    a, b = RunFolder.choose(None, "lab", now=now), RunFolder.choose(None, "lab", now=now)  # the same second
    assert (a.folder.name, b.folder.name) == ("20261215-063000-lab", "20261215-063000-lab-2")
    (tmp_path / "panels").mkdir()
    (tmp_path / "panels" / "distance.png").write_bytes(b"another run's")
    with pytest.raises(OutputError, match=r"--plot .*panels: it has distance.png already"):
        RunFolder.choose(str(tmp_path / "run"), "lab", plot=str(tmp_path / "panels"))
    RunFolder.choose(str(tmp_path / "run"), "lab", plot="")  # the refusal took nothing: the folder is free
    # a --summary into a running run's folder replaced its summary.json at the end (a newcomer's re-check)
    with pytest.raises(OutputError, match=r"--summary .*run/summary.json: .*run is another run's folder"):
        RunFolder.choose(str(tmp_path / "run3"), "lab", summary=str(tmp_path / "run" / "summary.json"))


def test_a_full_disk_before_the_run_is_said_without_a_traceback(tmp_path, monkeypatch, capsys):
    """The run folder's disk full when its configuration is written (after the links opened): a traceback."""
    import errno

    from bridge.runfolder import RunFolder

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(RunFolder, "write_config", full)
    assert main(["--mock", "--scenario", str(FIG7), "--duration", "1", "--out", str(tmp_path / "run")]) == 1
    err = capsys.readouterr().err
    assert "formation-bridge: [Errno 28] No space left on device; every robot reached was stopped" in err, err


def test_the_run_folders_configuration_names_its_files_absolutely(tmp_path, monkeypatch):
    """Re-tracking a lab run from its own config.yaml stopped at 'cannot read' its calibration: the
    copy kept the lab file's relative ``calibration: rcal.yaml``, which is not beside the copy."""
    from bridge.runfolder import RunFolder

    lab = tmp_path / "lab"
    lab.mkdir()
    (lab / "video.avi").write_bytes(b"")
    data = yaml.safe_load(FIG7.read_text())
    data["camera"] = {"calibration": "rcal.yaml", "source": "video.avi"}
    (lab / "lab.yaml").write_text(yaml.safe_dump(data))
    monkeypatch.chdir(lab)  # a camera file opens from the working folder, as the camera opens it
    out = RunFolder.choose(str(tmp_path / "run"), "lab", log=None, summary=None, plot=None)
    out.write_config(lab / "lab.yaml", {}, [])
    copied = yaml.safe_load((tmp_path / "run" / "config.yaml").read_text())
    assert copied["camera"] == {"calibration": str(lab / "rcal.yaml"), "source": str(lab / "video.avi")}
