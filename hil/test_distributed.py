"""Agents as processes over Zenoh, in real time (issue 15): a Fig. 6-like triangle of 3 robots.

Each test runs ``bridge.distributed.coordinator.run_mock``, the code path of
``formation-bridge --agents zenoh --mock --realtime``: one ``formation-agent`` process per robot,
each on its emulated robot's TCP port, the bridge a Zenoh router on a free local port. The period
is 50 ms (the paper's 20 ms leaves little room on a busy 2-core machine) and the runs are short:
the five take about a minute and a half (``-m slow``: the shipped Fig. 6 and Fig. 7 at their own
20 ms period, with and without faults, about five minutes).
"""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path
from typing import Any

import pytest
import yaml

from bridge.config import load_config
from bridge.distributed import DistributedError
from bridge.distributed.coordinator import AgentProcesses, Coordinator, publish_stop, run_agents, run_mock
from bridge.distributed.lab import TcpLab, free_port
from bridge.runlog import RunLog
from bridge.scenarios import scenario_path
from hil.labs import triangle
from tests.helpers import read_mcap, stop_process

SCENARIO: dict[str, Any] = triangle(duration=14.0)
"""The triangle the suite runs (hil/labs.py)."""

CONVERGED = 0.03
"""m: the largest final distance to the node of a converged robot (settled is 2 cm; a lossy run jitters)."""


def run(
    tmp_path: Path, duration: float, on_step: Any = None, scenario: dict[str, Any] = SCENARIO, **distributed: Any
) -> tuple[dict[str, Any], Path]:
    path = tmp_path / "triangle.yaml"
    path.write_text(yaml.safe_dump({**scenario, "distributed": distributed}))
    config = load_config(path, require_simulation=True)
    run_log = RunLog(tmp_path / "run.csv")
    try:
        summary, _ = run_mock(config, path, run_log, duration, on_step=on_step)
    finally:
        run_log.close()
    return summary, path


def converged(summary: dict[str, Any]) -> dict[str, float]:
    """Robot id → final distance to its node (m), for the robots that did not converge."""
    return {
        rid: stats["final_error"]
        for rid, stats in summary["robots"].items()
        if stats["final_error"] is None or stats["final_error"] > CONVERGED
    }


def lab(coordinator: Coordinator) -> TcpLab:
    assert isinstance(coordinator.feed, TcpLab)
    return coordinator.feed


def wheels_stopped(coordinator: Coordinator) -> bool:
    robots = lab(coordinator).world.robots.values()
    return all(wheel.setpoint == 0 for robot in robots for wheel in robot.firmware.wheels)


def test_the_triangle_converges_and_a_published_stop_halts_every_robot_within_one_period(tmp_path: Path) -> None:
    latency: list[float] = []

    def stop_from_another_terminal(coordinator: Coordinator, t: float) -> None:
        if t < 12.0 or latency:
            return
        assert not wheels_stopped(coordinator)  # the robots are holding their moving nodes
        publish_stop(str(tmp_path / "triangle.yaml"), [coordinator.endpoint])
        published = time.monotonic()
        while not wheels_stopped(coordinator) and time.monotonic() - published < 1.0:
            time.sleep(0.002)
        latency.append(time.monotonic() - published)

    summary, _ = run(tmp_path, 14.0, stop_from_another_terminal)
    assert summary["collisions"]["total"] == 0
    assert converged(summary) == {}
    assert summary["end_reason"].startswith("stop published")
    # the publishing session waits STOP_SETTLE before it publishes; the agents then stop their robots at once
    assert latency and latency[0] <= SCENARIO["control_period"], f"robots stopped {latency[0] * 1000:.0f} ms after"
    assert summary["agent_exit_status"] == {"1": 0, "2": 0, "3": 0}


def shipped(name: str, **changes: Any) -> dict[str, Any]:
    return {**yaml.safe_load(scenario_path(name).read_text()), **changes}


def test_fig7_converges_around_its_obstacles_with_50_ms_delay_and_10_percent_loss_on_every_message(
    tmp_path: Path,
) -> None:
    fig7 = shipped("fig7_obstacles", control_period=0.05)
    summary, _ = run(tmp_path, 20.0, scenario=fig7, delay=0.05, loss=0.1, seed=3)
    assert summary["messages"]["dropped"] > 0
    assert summary["collisions"]["total"] == 0
    assert converged(summary) == {}, summary["events"]
    assert min(stats["min_obstacle_clearance"] for stats in summary["robots"].values()) > 0


def test_a_killed_agent_stops_its_robot_the_others_go_on_and_restarted_it_rejoins_as_a_newcomer(tmp_path: Path) -> None:
    seen: dict[str, Any] = {}

    def crash_and_restart(coordinator: Coordinator, t: float) -> None:
        agents = coordinator.agents
        assert agents is not None
        robot = lab(coordinator).world.robot("3")
        if "killed" not in seen and t >= 5.0:
            agents.kill("3")
            seen["killed"], seen["port"] = t, agents.ports["3"]
        elif "killed" in seen and "still" not in seen and t >= seen["killed"] + 1.0:
            seen["still"] = (robot.pose.x, robot.pose.y)
        elif "still" in seen and "restarted" not in seen and t >= seen["killed"] + 2.5:
            seen["moved_while_dead"] = math.dist(seen["still"], (robot.pose.x, robot.pose.y))
            agents.start("3")
            seen["restarted"] = t

    # an agent counts as gone after 1 s without a state, not the default 0.5 s: the restarted agent's
    # start (a Python process, Zenoh) starved another agent for 528 ms on the 2-core CI machine once
    summary, _ = run(tmp_path, 16.0, crash_and_restart, agent_timeout=1.0)
    events = [(e["robot"], e["event"]) for e in summary["events"]]
    assert any(rid == "3" and what.startswith("agent out") for rid, what in events), events
    # its port free, the bridge stopped it itself (a serial link has no watchdog; main only said "agent out")
    assert ("3", f"its agent killed by SIGKILL: the bridge stopped its robot on {seen['port']}") in events, events
    assert ("3", "agent back; rejoining with priority 4") in events, events
    assert seen["moved_while_dead"] < 0.005  # its motors stopped when its agent's connection went away
    assert summary["collisions"]["total"] == 0
    assert converged(summary) == {}, summary["events"]


@pytest.mark.slow  # the killed agent's test covers the same way out and back in CI; this one needs a quiet machine
def test_a_partitioned_agent_stops_its_robot_and_rejoins_as_a_newcomer_when_the_network_heals(tmp_path: Path) -> None:
    wheels: dict[float, bool] = {}

    def look(coordinator: Coordinator, t: float) -> None:
        robot = lab(coordinator).world.robot("2")
        if 5.9 <= t <= 6.5:
            wheels[t] = all(wheel.setpoint == 0 for wheel in robot.firmware.wheels)

    summary, _ = run(tmp_path, 15.0, look, partitions={"2": [5.0, 7.0]})
    events = [(e["robot"], e["event"]) for e in summary["events"]]
    assert any(rid == "2" and what.startswith("agent out") for rid, what in events), events
    assert ("2", "agent back; rejoining with priority 4") in events, events
    assert wheels and all(wheels.values())  # stopped: its structure went stale
    assert summary["collisions"]["total"] == 0
    assert converged(summary) == {}, summary["events"]


def test_an_agent_that_cannot_open_its_link_ends_the_start_at_once_naming_it(tmp_path: Path) -> None:
    path = tmp_path / "triangle.yaml"
    path.write_text(yaml.safe_dump(SCENARIO))
    config = load_config(path, require_simulation=True)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    agents = AgentProcesses(path, {"1": f"socket://127.0.0.1:{free_port()}"}, endpoint)
    with TcpLab(config) as feed, pytest.raises(DistributedError, match="robot 1's exited with status 1"):
        run_agents(config, feed, RunLog(None), 1.0, endpoint=endpoint, agents=agents)


@pytest.mark.slow
def test_the_triangle_converges_with_50_ms_delay_and_10_percent_loss_on_every_message(tmp_path: Path) -> None:
    summary, _ = run(tmp_path, 14.0, delay=0.05, loss=0.1, seed=3)
    assert summary["messages"]["dropped"] > 0
    assert summary["collisions"]["total"] == 0
    assert converged(summary) == {}, summary["events"]


@pytest.mark.slow
@pytest.mark.parametrize("name", ["fig6_triangle_to_diamond", "fig7_obstacles"])
# 50 ms of delay is 2.5 periods of 20 ms: claims must be allowed 8 periods (160 ms) or one lost claim puts
# a robot out for the others (README, "Agents on several hosts")
@pytest.mark.parametrize("faults", [{}, {"delay": 0.05, "loss": 0.1, "claim_max_age": 8}], ids=["clean", "delay-loss"])
def test_the_shipped_figures_at_their_own_period(tmp_path: Path, name: str, faults: dict[str, float]) -> None:
    scenario = shipped(name)
    summary, _ = run(tmp_path, scenario["duration"], scenario=scenario, **faults)
    assert summary["collisions"]["total"] == 0
    assert converged(summary) == {}, summary["events"]
    assert summary["ok"], summary["verdict"]


@pytest.mark.slow
@pytest.mark.parametrize("poses", ["camera", "odometry"])
def test_the_lab_rehearsal_with_agents_over_zenoh_runs_the_real_path_to_an_ok_verdict(
    tmp_path: Path, poses: str
) -> None:
    """``formation-bridge --config lab.yaml --rehearse --agents zenoh``: robots on ptys, poses from the
    rehearsal's camera through the tracker published by the bridge, or from each robot's encoders
    published by its agent. With the camera, its images are in the recording as in-process (they
    were not)."""
    from bridge.cli import main
    from hil.labs import camera_table, table

    lab = camera_table(control_period=0.05, duration=8.0) if poses == "camera" else table(pose_source="odometry")
    lab.update(control_period=0.05, duration=8.0)
    lab["trajectory"] = {**lab["trajectory"], "speed": 0.0}
    lab["robots"][2]["initial_pose"] = [0.6, 0.6, 0.0]
    path = tmp_path / "lab.yaml"
    path.write_text(yaml.safe_dump(lab, sort_keys=False))
    assert main(["--config", str(path), "--rehearse", "--agents", "zenoh", "--out", str(tmp_path / "run")]) == 0
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["agents"] == "zenoh" and summary["ok"], summary["verdict"]
    _, messages, _ = read_mcap(tmp_path / "run" / "run.mcap")
    images = len(messages.get("/camera/image", []))
    assert images > 20 if poses == "camera" else images == 0, images  # 5 Hz for 8 s


def lab_on(rehearsal: Any, lab: dict[str, Any], path: Path, **distributed: Any) -> Path:
    """``lab`` as a person writes it for agents started by hand on a running rehearsal: its robots on
    the rehearsal's ptys, its camera, a bridge on a free local port (and ``distributed`` keys); written."""
    for robot in lab["robots"]:
        robot["port"] = rehearsal.ports[robot["id"]]
    lab["camera"].update(source=rehearsal.camera_url, calibration=rehearsal.calibration)
    lab["distributed"] = {"listen": [f"tcp/127.0.0.1:{free_port()}"], "start_timeout": 60, **distributed}
    path.write_text(yaml.safe_dump(lab, sort_keys=False))
    return path


@pytest.mark.slow
def test_agents_started_by_hand_as_on_other_hosts_join_the_bridge_on_the_robots_path(tmp_path: Path) -> None:
    """``formation-bridge --config lab.yaml --agents zenoh`` prints each robot's agent command; agents
    started from those commands (here on this host, on the rehearsal's ptys) run the formation."""
    import subprocess
    import sys

    from bridge.rehearsal import RehearsalProcess
    from hil.labs import camera_table

    lab = camera_table(control_period=0.05, duration=8.0)
    lab["trajectory"] = {**lab["trajectory"], "speed": 0.0}
    lab["robots"][2]["initial_pose"] = [0.6, 0.6, 0.0]
    rehearsal_file = tmp_path / "rehearsal.yaml"
    rehearsal_file.write_text(yaml.safe_dump(lab, sort_keys=False))
    with RehearsalProcess(rehearsal_file) as rehearsal:
        path = lab_on(rehearsal, lab, tmp_path / "lab.yaml")
        command = [
            sys.executable,
            "-m",
            "bridge",
            "--config",
            str(path),
            "--agents",
            "zenoh",
            "--out",
            str(tmp_path / "r"),
        ]
        env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}  # this very product
        bridge = subprocess.Popen(command, stdout=subprocess.PIPE, text=True, cwd=tmp_path, env=env)
        assert bridge.stdout is not None
        agents: list[subprocess.Popen[str]] = []
        try:
            for line in bridge.stdout:
                words = line.split()
                if words[:1] == ["formation-agent"]:  # what a person copies to the robot's host
                    agent = [sys.executable, "-m", "bridge.distributed.cli", *words[1:]]
                    agents.append(subprocess.Popen(agent, cwd=tmp_path, env=env, text=True))
                if len(agents) == 3:
                    break
            assert bridge.wait(timeout=60) == 0
            assert [agent.wait(timeout=10) for agent in agents] == [0, 0, 0]
        finally:
            for process in [bridge, *agents]:
                stop_process(process)
            bridge.stdout.close()
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["ok"], summary["verdict"]


def test_an_agent_whose_link_comes_back_to_another_robot_lets_it_go_and_does_not_drive_it(tmp_path: Path) -> None:
    """As in-process (hil/test_rehearsal.py): an agent reopened whatever took its robot's freed port name
    and drove it; now it turns it on the spot first, and lets it go when the camera sees no marker turn."""
    import subprocess
    import sys

    from bridge.rehearsal import RehearsalProcess
    from hil.labs import camera_table
    from khepera import Khepera3

    lab = camera_table(control_period=0.05, duration=5.0)  # the check ends 3.4 s into the run
    rehearsal_file = tmp_path / "rehearsal.yaml"
    rehearsal_file.write_text(yaml.safe_dump(lab, sort_keys=False))
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    foreign = subprocess.Popen([sys.executable, "-m", "sim", "--pty"], stdout=subprocess.PIPE, text=True, env=env)
    assert foreign.stdout is not None
    other_robot = foreign.stdout.readline().split()[-1]
    with RehearsalProcess(rehearsal_file) as rehearsal:
        path = lab_on(rehearsal, lab, tmp_path / "lab.yaml")
        link = tmp_path / "robot-2"  # as a lab names its adapter (/dev/serial/by-id/...)
        link.symlink_to(rehearsal.ports["2"])
        data = yaml.safe_load(path.read_text())
        data["robots"][1]["port"] = str(link)
        path.write_text(yaml.safe_dump(data, sort_keys=False))
        bridge = subprocess.Popen(
            [sys.executable, "-m", "bridge", "--config", str(path), "--agents", "zenoh", "--out", str(tmp_path / "r")],
            stdout=subprocess.PIPE,
            text=True,
            cwd=tmp_path,
            env=env,
        )
        assert bridge.stdout is not None
        agents: dict[str, subprocess.Popen[str]] = {}
        try:
            for line in bridge.stdout:
                words = line.split()
                if words[:1] == ["formation-agent"]:
                    robot = words[words.index("--robot") + 1]
                    command = [sys.executable, "-m", "bridge.distributed.cli", *words[1:]]
                    agents[robot] = subprocess.Popen(command, cwd=tmp_path, env=env, text=True, stderr=subprocess.PIPE)
                if "the run starts" in line:
                    break
            time.sleep(1.0)
            assert rehearsal.process.stdin is not None
            rehearsal.process.stdin.write(b"unplug 2\n")  # its adapter pulled out ...
            rehearsal.process.stdin.flush()
            link.unlink()
            link.symlink_to(other_robot)  # ... and its name taken by another robot's
            bridge.wait(timeout=60)
            err = agents["2"].communicate(timeout=20)[1]
            with Khepera3(other_robot, deadman=None) as probe:  # the other robot: turned once, then stopped
                speed = probe.read_speed()
        finally:
            for process in [bridge, *agents.values(), foreign]:
                stop_process(process)
            bridge.stdout.close()
    assert "link back after" in err and "turning on the spot" in err, err
    assert "not rejoining: its marker" in err, err  # did not turn, or turned with robot 2 driving on
    assert "rejoining" not in err.split("not rejoining")[-1], err
    assert agents["2"].returncode == 1  # its own robot may still be moving: its adapter was pulled mid-command
    assert max(abs(speed.left), abs(speed.right)) < 200, speed


def test_the_command_line_run_with_agents_leaves_one_run_folder_with_its_recording(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``formation-bridge --mock --realtime --agents zenoh``: the log, the summary and run.mcap come out of
    the bridge as one run, the recording ending with the run's verdict, the closing lines naming it
    (they did not), and no robot called safety-stopped for waiting for the bridge's first structure."""
    from mcap.reader import make_reader

    from bridge.cli import main

    path = tmp_path / "triangle.yaml"
    path.write_text(yaml.safe_dump(SCENARIO))
    run = tmp_path / "run"
    code = main(
        ["--mock", "--realtime", "--agents", "zenoh", "--scenario", str(path), "--duration", "3", "--out", str(run)]
    )
    assert code in (0, 1)  # 3 s: the verdict may say a robot is not on its node yet
    assert {"run.csv", "summary.json", "config.yaml", "run.mcap"} <= {p.name for p in run.iterdir()}
    out = capsys.readouterr().out
    assert f"recording: {run / 'run.mcap'}" in out and "waiting for the bridge" not in out, out
    with (run / "run.mcap").open("rb") as handle:
        messages = [(channel.topic, message.data) for _, channel, message in make_reader(handle).iter_messages()]
    assert sum(topic == "/arena" for topic, _ in messages) > 10
    assert any(topic == "/events" and b"run ended" in data for topic, data in messages)


def test_the_lab_rehearsal_with_agents_runs_the_start_up_checks_before_any_agent_starts(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``--rehearse --agents zenoh`` skipped every start-up check: with robots 1 and 2 wearing each
    other's marker each agent drove its robot on the other's pose (a newcomer's trial). Now the
    bridge runs the in-process checks on the ports before it hands them to the agents."""
    from bridge.cli import main
    from hil.labs import camera_table

    lab = camera_table(control_period=0.05, duration=8.0)
    lab["simulation"] = {"markers": {"1": 2, "2": 1}}  # what each robot physically wears
    path = tmp_path / "lab.yaml"
    path.write_text(yaml.safe_dump(lab, sort_keys=False))
    assert main(["--config", str(path), "--rehearse", "--agents", "zenoh", "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert "the pairing check failed, no run started" in err and "ports or markers are swapped" in err, err
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["end_reason"].startswith("not started: the pairing check failed") and "agents" not in summary


def test_agents_started_by_hand_stray_ones_stand_down_and_a_killed_bridges_stop_their_robots(tmp_path: Path) -> None:
    """On the robots' path, agents started by hand from the commands the bridge prints.

    A second ``formation-agent --robot 2`` (a typo on another host, here on a fourth robot's pty) was
    taken as robot 2 and drove its robot on robot 2's pose, and an agent reading an older copy of the
    file drove at its own ``v_max`` (a newcomer's trial): now both stand down, status 2, their robot
    never turned, and the run goes on. Then the bridge is SIGKILLed, which left every agent running
    for good, holding its robot's port, so that neither documented stop reached the robots: an agent
    whose bridge has been silent for ``distributed.bridge_timeout`` ends, status 1, its robot stopped.
    """
    import signal
    import subprocess
    import sys
    import time

    from bridge.rehearsal import RehearsalProcess
    from hil.labs import camera_table
    from khepera import Khepera3

    lab = camera_table(control_period=0.05, duration=30.0)
    spare = {"id": "4", "marker": 4, "initial_pose": [1.45, 1.05, 0.0]}  # on the table, in no formation
    rehearsal_file = tmp_path / "rehearsal.yaml"
    rehearsal_file.write_text(yaml.safe_dump({**lab, "robots": [*lab["robots"], spare]}, sort_keys=False))
    with RehearsalProcess(rehearsal_file) as rehearsal:
        path = lab_on(rehearsal, lab, tmp_path / "lab.yaml", bridge_timeout=2)
        older = tmp_path / "older.yaml"  # the file as it was on another host before v_max was lowered
        older.write_text(yaml.safe_dump({**lab, "controller": {"v_max": 0.2}}, sort_keys=False))
        env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
        command = [sys.executable, "-m", "bridge", "--config", str(path), "--agents", "zenoh"]
        command += ["--out", str(tmp_path / "r")]
        bridge = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env)
        assert bridge.stdout is not None
        agents: list[subprocess.Popen[str]] = []
        strays: list[tuple[int | None, str]] = []
        try:
            for line in bridge.stdout:
                words = line.split()
                if words[:1] == ["formation-agent"]:
                    agent = [sys.executable, "-m", "bridge.distributed.cli", *words[1:]]
                    agents.append(subprocess.Popen(agent, cwd=tmp_path, env=env, text=True, stderr=subprocess.PIPE))
                if words[:2] == ["every", "agent"]:  # "every agent reported (robot 1 host:pid, …): the run starts"
                    break
            assert len(agents) == 3, agents
            for robot, config in (("2", path), ("3", older)):  # while the run goes
                stray = [sys.executable, "-m", "bridge.distributed.cli", "--robot", robot, "--config", str(config)]
                stray += ["--port", rehearsal.ports["4"], "--connect", lab["distributed"]["listen"][0]]
                process = subprocess.Popen(stray, env=env, text=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
                strays.append((process.wait(timeout=30), process.communicate()[1]))
            time.sleep(1.0)
            bridge.send_signal(signal.SIGKILL)
            killed = time.monotonic()
            statuses = [agent.wait(timeout=15) for agent in agents]
            waited = time.monotonic() - killed
            errors = [agent.stderr.read() for agent in agents if agent.stderr is not None]
        finally:
            for process in [bridge, *agents]:
                stop_process(process)
            bridge.stdout.close()
        (twin_status, twin_err), (older_status, older_err) = strays
        assert twin_status == 2 and "stands down: robot 2 is driven by another agent (" in twin_err, twin_err
        assert older_status == 2 and "stands down: the bridge runs another configuration than" in older_err, older_err
        assert statuses == [1, 1, 1] and waited < 8.0, (statuses, waited, errors)
        assert all("the bridge has been silent for 2 s: taken as gone" in err for err in errors), errors
        assert not any("readmitted" in err or "agent out" in err for err in errors), errors  # undisturbed
        for port in rehearsal.ports.values():  # the ports are free again, and every robot is still
            with Khepera3(port, deadman=None) as probe:
                speed = probe.read_speed()
                assert max(abs(speed.left), abs(speed.right)) < 200, (port, speed)
        with Khepera3(rehearsal.ports["4"], deadman=None) as probe:  # the spare robot never turned a wheel
            assert probe.read_encoders() == (0, 0)


def test_a_bridge_interrupted_while_it_waits_for_its_agents_says_so_in_its_run_folder(tmp_path: Path) -> None:
    """Ctrl-C while the bridge waited for agents started by hand left no summary.json (and the agents
    already in running): the run folder says it did not start, and the agents in get a stop."""
    import signal
    import subprocess
    import sys

    from hil.labs import odometry_table

    lab = odometry_table(control_period=0.05, duration=10.0)
    lab["distributed"] = {"listen": [f"tcp/127.0.0.1:{free_port()}"], "start_timeout": 60}
    for k, robot in enumerate(lab["robots"]):
        robot["port"] = f"/dev/ttyUSB{k}"  # on the robots' hosts: the bridge opens none
    path = tmp_path / "lab.yaml"
    path.write_text(yaml.safe_dump(lab, sort_keys=False))
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    command = [sys.executable, "-m", "bridge", "--config", str(path), "--agents", "zenoh", "--out", str(tmp_path / "r")]
    bridge = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    assert bridge.stdout is not None
    try:
        printed = [bridge.stdout.readline() for _ in range(4)]  # 'listening', then one command per robot
        assert printed[-1].startswith("  formation-agent"), printed
        bridge.send_signal(signal.SIGINT)
        _, err = bridge.communicate(timeout=20)
    finally:
        stop_process(bridge)
    assert bridge.returncode == 130, err
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["end_reason"] == "not started: interrupted (SIGINT)", summary


def test_an_agent_on_another_configuration_stops_the_start_with_status_2_on_both_sides(tmp_path: Path) -> None:
    """Agents by hand on the rehearsal's ptys, robot 3's reading another copy of the file: the run did
    not start, but the bridge exited 1 (as for a run that drove and failed) and the agent 0 (as for a
    normal stop), so a script could not tell a wrong file from a finished run (a newcomer's trial)."""
    import subprocess
    import sys

    from bridge.rehearsal import RehearsalProcess
    from hil.labs import odometry_table
    from khepera import Khepera3

    lab = odometry_table(control_period=0.05, duration=10.0)
    rehearsal_file = tmp_path / "rehearsal.yaml"
    rehearsal_file.write_text(yaml.safe_dump(lab, sort_keys=False))
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    with RehearsalProcess(rehearsal_file) as rehearsal:
        for robot in lab["robots"]:
            robot["port"] = rehearsal.ports[robot["id"]]
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        lab["distributed"] = {"listen": [endpoint], "start_timeout": 60}
        path = tmp_path / "lab.yaml"
        path.write_text(yaml.safe_dump(lab, sort_keys=False))
        older = tmp_path / "older.yaml"
        older.write_text(yaml.safe_dump({**lab, "controller": {"v_max": 0.2}}, sort_keys=False))
        command = [sys.executable, "-m", "bridge", "--config", str(path), "--agents", "zenoh"]
        bridge = subprocess.Popen(
            [*command, "--out", str(tmp_path / "r")], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
        )
        agents = []
        try:
            assert bridge.stdout is not None
            bridge.stdout.readline()  # listening: the bridge is up
            for robot, config in (("1", path), ("2", path), ("3", older)):
                agent = [sys.executable, "-m", "bridge.distributed.cli", "--robot", robot, "--config", str(config)]
                agent += ["--connect", endpoint]
                agents.append(
                    subprocess.Popen(agent, env=env, text=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
                )
            _, bridge_err = bridge.communicate(timeout=40)
            ended = [(agent.wait(timeout=20), agent.communicate()[1]) for agent in agents]
        finally:
            for process in [bridge, *agents]:
                stop_process(process)
        for port in rehearsal.ports.values():  # no robot turned a wheel
            with Khepera3(port, deadman=None) as probe:
                assert probe.read_encoders() == (0, 0), port
    assert bridge.returncode == 2, bridge_err
    assert "robot 3's agent (" in bridge_err and "(controller differ): not taken" in bridge_err, bridge_err
    assert bridge_err.count("reads another configuration") == 1, bridge_err  # said once
    assert [status for status, _ in ended] == [0, 0, 2], ended
    # the agents that had done nothing wrong say why they ended (they printed nothing after 'ready')
    assert "stop: the run did not start: the agents of robots 3 read another configuration" in ended[0][1], ended
    assert "stands down: the bridge runs another configuration than" in ended[2][1], ended[2][1]
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["end_reason"].startswith("not started: robot 3's agent"), summary
