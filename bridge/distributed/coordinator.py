"""The bridge's side of ``--agents zenoh``: poses and the structure out, the agents' states in, one run.

Every control period (real time) the :class:`Coordinator` samples the poses, publishes each
robot's pose (with ``pose_source: odometry`` every agent publishes its own robot's instead) and
the virtual structure (active nodes, and the priorities of the robots admitted to the
formation), and logs one row per robot from the latest state its agent published, into
the same :class:`bridge.runlog.RunLog` rows and :class:`bridge.runlog.SummaryBuilder` summary as
the in-process runtime, with :class:`bridge.watch.Watch` on top. Clearances and collisions are
counted on the ground truth.

Admission: a robot is admitted once its ``start_time`` has come and its agent has been heard
(a state no older than ``distributed.agent_timeout``), with its configured priority the
first time. An admitted robot whose agent falls silent that long is out (its robot is in the
summary's ``failed_robots`` while it is); when it is heard again it is readmitted with the lowest
priority (a newcomer, as the paper's fourth robot). One agent per robot, reading the bridge's
configuration: a state whose configuration digest differs is not taken (before the run, the run
does not start; the event names the sections that differ, from the agent's hello), and a second
agent for a robot whose agent is heard is not taken either (the structure names the one taken,
so the other stands down); an agent silent for ``distributed.agent_timeout`` may be replaced by
another (a restarted agent: a newcomer). A ``stop`` published by anyone
(``formation-bridge stop --zenoh``) ends the run. At the end the coordinator publishes a stop,
waits for the agents it started to exit, and ends them if they do not.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Protocol

from khepera.clock import RealClock

from ..config import Config, ConfigError, load_config
from ..config.distributed import DistributedConfig
from ..control.formation import Formation
from ..control.pose import Pose
from ..runfolder import RunFolder
from ..runlog import MAY_BE_MOVING, RowListener, RunLog, SummaryBuilder
from ..signals import RunInterrupted, shielded
from ..watch import Watch
from .errors import AgentRefused, DistributedError
from .keys import (
    EventMessage,
    HelloMessage,
    KeySpace,
    Message,
    PoseMessage,
    StateMessage,
    StopMessage,
    StructureMessage,
    config_digest,
    config_sections,
    differing,
)
from .lab import TcpLab, free_port
from .timing import SkewTracker
from .transport import Bus

__all__ = [
    "STOP_REPEATS",
    "AgentProcesses",
    "CameraFeed",
    "Coordinator",
    "NoFeed",
    "PoseFeed",
    "agent_commands",
    "feed_for",
    "publish_stop",
    "run_agents",
    "run_in_folder",
    "run_mock",
]

log = logging.getLogger(__name__)


class PoseFeed(Protocol):
    """Where the bridge's poses come from, for the agents."""

    def sample(self) -> tuple[dict[str, Pose] | None, dict[str, Pose]]:
        """(ground truth where known, else None; the measured poses), stamped with the wall clock (s)."""
        ...


class NoFeed:
    """No poses at the bridge: with ``pose_source: odometry`` every agent publishes its robot's own."""

    def sample(self) -> tuple[None, dict[str, Pose]]:
        return None, {}


def feed_for(config: Config, camera_source: str | None) -> CameraFeed | NoFeed:
    """The bridge's pose feed on robots or a rehearsal: the camera, or none (odometry from the agents)."""
    return NoFeed() if config.pose_source == "odometry" else CameraFeed(config, camera_source)


class CameraFeed:
    """Poses from the ceiling camera through the tracker (``pose_source: camera``), wall-clock stamped.

    Args:
        config: the lab configuration (its ``camera`` section).
        camera_source: a recorded video standing in for ``camera.source``.

    Raises:
        ConfigError: no camera section, calibration or source.
    """

    def __init__(self, config: Config, camera_source: str | None = None) -> None:
        from ..platform import _camera_source as open_camera  # the real platform's camera, without its links
        from ..platform import camera_calibration

        if config.pose_source != "camera":
            raise ConfigError(
                config.source,
                [f"pose_source: {config.pose_source!r}; --agents zenoh on robots needs camera or odometry"],
            )
        self.clock = RealClock()
        self.source = open_camera(config, camera_calibration(config, camera_source), camera_source, self.clock, True)

    def sample(self) -> tuple[None, dict[str, Pose]]:
        now, wall = self.clock.now(), time.time()
        poses = self.source.poses(now)
        return None, {rid: Pose(p.x, p.y, p.theta, wall - (now - p.stamp)) for rid, p in poses.items()}

    def close(self) -> None:
        self.source.close()


HELLO_WAIT = 0.1
"""s a refusing bridge waits for the refused agent's hello (sent before its state, but on another key)."""

STOP_REPEATS = 3
"""A stop is published this many times, a period apart (a lossy network may drop one)."""
EXIT_WAIT = 3.0
"""s the coordinator waits for its agent processes to exit after the stop, before SIGTERM, then SIGKILL."""
ORPHAN_STOP_WAIT = 3.0
"""s the run's end waits for the stop of a robot whose agent exited (a Bluetooth port opens in seconds)."""
ROW_FIELDS = ("x", "y", "theta", "node", "node_x", "node_y", "obstacle", "d", "V", "v", "omega", "left", "right")


class AgentProcesses:
    """``formation-agent`` processes started by the bridge, one per robot, on this host.

    Args:
        config_path: the configuration file every agent reads.
        ports: robot id → the link its agent opens.
        connect: the Zenoh endpoint the agents connect to.
    """

    def __init__(self, config_path: Path, ports: dict[str, str], connect: str) -> None:
        self.config_path = config_path.resolve()
        self.ports = dict(ports)
        self.connect = connect
        self.processes: dict[str, subprocess.Popen[bytes]] = {}
        package_root = str(Path(__file__).resolve().parents[2])  # the children run this very product
        self._env = {
            **os.environ,
            "PYTHONPATH": os.pathsep.join(filter(None, [package_root, os.environ.get("PYTHONPATH")])),
        }

    def command(self, robot_id: str) -> list[str]:
        """The command line of ``robot_id``'s agent (what a user runs on another host, with its own port)."""
        return [
            sys.executable,
            "-m",
            "bridge.distributed.cli",
            "--robot",
            robot_id,
            "--config",
            str(self.config_path),
            "--port",
            self.ports[robot_id],
            "--connect",
            self.connect,
        ]

    def start(self, robot_id: str) -> None:
        """Start (or restart) ``robot_id``'s agent, in a session of its own (a Ctrl-C reaches the bridge only)."""
        self.processes[robot_id] = subprocess.Popen(
            self.command(robot_id), stdout=subprocess.DEVNULL, env=self._env, start_new_session=True
        )

    def start_all(self) -> None:
        for robot_id in self.ports:
            self.start(robot_id)

    def kill(self, robot_id: str) -> None:
        """SIGKILL ``robot_id``'s agent (a crash: nothing of it runs any more) and reap it."""
        process = self.processes[robot_id]
        process.send_signal(signal.SIGKILL)
        process.wait()

    def alive(self, robot_id: str) -> bool:
        process = self.processes.get(robot_id)
        return process is not None and process.poll() is None

    def wait_all(self, timeout: float) -> dict[str, int | None]:
        """Wait up to ``timeout`` s for every agent to exit; then SIGTERM, then SIGKILL; robot id → exit status."""
        deadline = time.monotonic() + timeout
        for process in self.processes.values():
            try:
                process.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                process.terminate()
        for robot_id, process in self.processes.items():
            try:
                process.wait(1.0)
            except subprocess.TimeoutExpired:
                log.warning("agent of robot %s (pid %d) did not exit: killed", robot_id, process.pid)
                process.kill()
                process.wait()
        return {robot_id: process.returncode for robot_id, process in self.processes.items()}


class Coordinator:
    """The bridge's loop over agent processes.

    Args:
        config: the configuration every agent reads too.
        feed: where the poses come from (:class:`TcpLab`: emulated, with ground truth; :class:`CameraFeed`).
        bus: the bridge's Zenoh session (a router the agents connect to).
        run_log: where the rows go.
    """

    def __init__(self, config: Config, feed: PoseFeed, bus: Bus, run_log: RunLog) -> None:
        self.config = config
        self.feed = feed
        self.bus = bus
        self.run_log = run_log
        self.keys = KeySpace(config.distributed.name)
        self.formation = Formation(config.formation.trajectory, config.formation.nodes)
        self.period = config.control_period
        self.timeout = config.distributed.agent_timeout
        self.robots = {r.robot_id: r for r in config.robots}
        self.priorities: dict[str, int] = {}
        """The admitted robots and their ranks, as published in the structure."""
        self.ever: set[str] = set()
        self.failed: dict[str, str] = {}
        self.events: list[dict[str, Any]] = []
        self.summary = SummaryBuilder()
        self.watch = Watch(config.watch)
        self.states: dict[str, tuple[StateMessage, float]] = {}
        """Robot id → its latest state and when it was received (s, wall clock)."""
        self.sections = config_sections(config)
        self.digest = config_digest(self.sections)
        self.agent_of: dict[str, str] = {}
        """Robot id → the agent (``host:pid``) whose states are taken for it."""
        self.hellos: dict[tuple[str, str], dict[str, str]] = {}
        """(robot id, agent) → the sections' digests its hello gave."""
        self.refused: dict[str, tuple[str, str]] = {}
        """Robot id → (agent, its digest) whose states are not taken (another configuration), until one is."""
        self._told: set[tuple[str, str, str]] = set()
        """(robot, agent, what) already said in the events (a refusal is said once, not every period)."""
        self.twins: dict[str, set[str]] = {}
        """Robot id → the other agents heard for it while its own was (not taken)."""
        self.started = False
        """True once every agent has reported and the run's loop runs."""
        self.odometry = config.pose_source == "odometry"
        """Poses come from the agents (their robots' encoders), not from the feed."""
        self.agent_poses: dict[str, Pose] = {}
        self.skew = SkewTracker(config.distributed.skew_bound)
        """The agents' clocks against the bridge's, from their states' stamps."""
        self.stop: StopMessage | None = None
        self.agents: AgentProcesses | None = None
        """The agent processes the bridge started (None when they run elsewhere)."""
        self.endpoint = ""
        """The Zenoh endpoint the bridge listens on."""
        self.t = 0.0
        self._lock = threading.Lock()
        self._orphan_stops: list[threading.Thread] = []
        """Threads stopping robots whose agents exited (joined before the summary, to report them)."""
        self._start = 0.0

    def listen(self) -> None:
        if self.odometry:
            self.bus.subscribe(self.keys.pose(), self._take)
        self.bus.subscribe(self.keys.hello(), self._take)
        self.bus.subscribe(self.keys.state(), self._take)
        self.bus.subscribe(self.keys.event, self._take)
        self.bus.subscribe(self.keys.stop, self._take)

    def _take(self, message: Message, received: float) -> None:
        with self._lock:
            if isinstance(message, PoseMessage) and message.robot in self.robots:
                self.agent_poses[message.robot] = Pose(message.x, message.y, message.theta, message.stamp)
            elif isinstance(message, HelloMessage) and message.robot in self.robots:
                self.hellos[(message.robot, message.agent)] = message.config
                digest = config_digest(message.config)
                if digest != self.digest and message.robot not in self.states:
                    # refused on its hello too (sent with BLOCK): its states may be lost, and one that stands
                    # down at once sends a single one (under load the bridge waited out start_timeout)
                    self._refuse(message.robot, message.agent, digest)
            elif isinstance(message, StateMessage) and message.robot in self.robots and self._taken(message, received):
                self.states[message.robot] = (message, received)
                report = self.skew.note(f"agent {message.robot}", message.stamp, received)
                if report:
                    self._event(self.t, message.robot, report)
            elif isinstance(message, EventMessage):
                self._event(self.t, message.robot, message.event)
            elif isinstance(message, StopMessage) and self.stop is None:
                self.stop = message

    def _taken(self, message: StateMessage, received: float) -> bool:
        """Whether ``message`` is the state of its robot's agent: one reading this configuration, and the
        robot's one agent (another is taken only once that one has been silent ``agent_timeout``)."""
        rid, agent = message.robot, message.agent
        if message.config != self.digest:
            self._refuse(rid, agent, message.config)
            return False
        current = self.agent_of.get(rid)
        last = self.states.get(rid)
        if current is not None and agent != current:
            if last is not None and received - last[1] <= self.timeout:
                self.twins.setdefault(rid, set()).add(agent)
                self._tell(
                    rid, agent, "twin", f"a second agent for robot {rid} ({agent}), not taken: its agent is {current}"
                )
                return False
            silent = "never heard" if last is None else f"silent {(received - last[1]) * 1000:.0f} ms"
            self._event(self.t, rid, f"a new agent ({agent}) in place of {current} ({silent})")
            self.priorities.pop(rid, None)  # readmitted as a newcomer
        self.agent_of[rid] = agent
        self.refused.pop(rid, None)
        return True

    def _refuse(self, rid: str, agent: str, digest: str) -> None:
        """Take no state from robot ``rid``'s ``agent``, whose configuration digests to ``digest``; said
        once during the run (before it, the run does not start and says why: :meth:`wait_for_agents`)."""
        self.refused[rid] = (agent, digest)
        if self.started:
            self._tell(rid, agent, "refused", self._refusal(rid))

    def _refusal(self, rid: str) -> str:
        """Why robot ``rid``'s agent is not taken: its configuration, and which sections differ when its
        hello has come (a hello and a state come on different keys, in either order)."""
        agent, digest = self.refused[rid]
        hello = self.hellos.get((rid, agent))
        what = (
            f"{', '.join(differing(self.sections, hello))} differ"
            if hello is not None
            else f"its digest {digest or 'none'}, the bridge's {self.digest}"
        )
        return (
            f"robot {rid}'s agent ({agent}) reads another configuration than the bridge's "
            f"{Path(self.config.source).name} ({what}): not taken, its robot not driven; start it with "
            "the bridge's file"
        )

    def _heard(self, now: float) -> dict[str, str]:
        """Robot id → its agent, for the robots whose agent was heard within ``agent_timeout`` of ``now``
        (s, wall clock): what the structure names (another agent for one of them stands down; one
        for a robot whose agent fell silent is taken, as a restarted agent)."""
        return {
            rid: agent
            for rid, agent in self.agent_of.items()
            if rid in self.states and now - self.states[rid][1] <= self.timeout
        }

    def _tell(self, robot: str, agent: str, what: str, text: str) -> None:
        """An event, once per robot, agent and kind."""
        if (robot, agent, what) not in self._told:
            self._told.add((robot, agent, what))
            self._event(self.t, robot, text)

    def _event(self, t: float, robot: str, what: str) -> None:
        log.warning("t=%.2f s robot %s: %s", t, robot, what)
        self.events.append({"t": round(t, 3), "robot": robot, "event": what})

    def _stop_orphan(self, t: float, rid: str) -> None:
        """A robot whose agent is out keeps its last wheel speeds (a serial link has no watchdog).
        When its agent was started here and has exited, its port is free: the bridge stops the
        robot through it, on a thread of its own (an open and one command, not in the loop's
        period), and says so. Otherwise the bridge has no link to it, and says that the robot
        may still be moving and how to stop it, unless the agent's last state had its wheels stopped."""
        status = self._exited().get(rid)
        last = self.states.get(rid)
        if (
            last is not None
            and last[0].mode == "stopped"
            and (last[0].fields.get("left"), last[0].fields.get("right")) == (0, 0)
        ):
            # its last word: the robot's wheels at 0, acknowledged (its agent stopped it as it ended, or the
            # safety had): nothing drives it now (a SIGHUPed agent's robot was called "may still be moving")
            why = last[0].fields.get("safety") or "stopped"
            self._event(t, rid, f"its robot was stopped when its agent was last heard ({why})")
            return
        if self.agents is None or status is None:
            port = next((r.port for r in self.config.robots if r.robot_id == rid and r.port), None)
            how = f"formation-bridge stop {port}" if port else "formation-bridge stop PORT, on its agent's host"
            why = "its agent is alive but silent" if self.agents is not None else "its agent runs elsewhere"
            self._event(t, rid, f"{MAY_BE_MOVING}: {why} and the bridge has no link to it; stop it ({how})")
            self.failed[rid] = f"{self.failed[rid]}: not stopped, {MAY_BE_MOVING}"  # its rows say so too
            return
        port = self.agents.ports[rid]
        ended = f"killed by {signal.Signals(-status).name}" if status < 0 else f"exited with status {status}"

        def stop() -> None:
            from khepera import KheperaError, stop_robot

            try:
                stop_robot(port)
            except KheperaError as error:
                self._event(t, rid, f"its agent {ended}; its robot could not be stopped on {port}: {error}")
                return
            self._event(t, rid, f"its agent {ended}: the bridge stopped its robot on {port}")

        thread = threading.Thread(target=stop, name=f"stop robot {rid}", daemon=True)
        thread.start()
        self._orphan_stops.append(thread)

    def _exited(self) -> dict[str, int]:
        """Robot id → exit status, for the agent processes started here that have ended."""
        if self.agents is None:
            return {}
        polled = {rid: process.poll() for rid, process in self.agents.processes.items()}
        return {rid: status for rid, status in polled.items() if status is not None}

    def wait_for_agents(self, timeout: float) -> None:
        """Wait until every robot's agent has published a state, the structure (no robot admitted yet)
        published meanwhile, so that an agent of another configuration or a second agent for a robot
        stands down at once. Raises :class:`AgentRefused` for an agent on another configuration,
        :class:`DistributedError` after ``timeout`` s."""
        deadline = time.monotonic() + timeout
        nodes = self.formation.active_nodes(0.0)
        while True:
            with self._lock:
                missing = sorted(set(self.robots) - set(self.states))
                refused = [rid for rid in missing if rid in self.refused]
                agents = self._heard(time.time())
                twins = {rid: sorted(others) for rid, others in self.twins.items()}
            structure = StructureMessage(0.0, time.time(), nodes, {}, self.digest, agents)
            if refused:
                self.bus.put(self.keys.structure, structure)  # its digest: the refused agent stands down
                time.sleep(HELLO_WAIT)  # its hello, if it comes on the heels of its state, names the sections
                with self._lock:
                    raise AgentRefused("; ".join(self._refusal(rid) for rid in refused))
            if not missing:
                self.started = True
                return
            self.bus.put(self.keys.structure, structure)
            gone = {rid: status for rid, status in self._exited().items() if rid in missing}
            if gone:
                said = ", ".join(f"robot {rid}'s exited with status {status}" for rid, status in gone.items())
                raise DistributedError(f"agents ended before they reported: {said} (see their messages above)")
            if time.monotonic() > deadline:
                typo = "".join(
                    f"; a second agent for robot {rid} was heard ({', '.join(others)}): a --robot typed for "
                    f"{' or '.join(missing)}?"
                    for rid, others in twins.items()
                )
                raise DistributedError(
                    f"no word within {timeout:.0f} s from the agents of robots {', '.join(missing)} "
                    f"(key {self.keys.state()}): check that each formation-agent runs and connects to the bridge"
                    f"{typo}"
                )
            time.sleep(0.05)

    def run(self, duration: float, on_step: Any = None) -> dict[str, Any]:
        """Run for ``duration`` s on the real clock (or until a stop is published); the summary.

        ``on_step(coordinator, t)`` is called after each step (tests inject faults with it).
        """
        start = time.monotonic()
        self._start = time.time()
        reason = "duration reached"
        step = 0
        try:
            while step * self.period <= duration + 1e-9:
                self.t = step * self.period
                lateness = time.monotonic() - (start + self.t)
                if lateness < 0:
                    time.sleep(-lateness)
                elif lateness > self.period:
                    self.summary.overruns["compute"] += 1
                if self.stop is not None:
                    reason = f"stop published: {self.stop.reason}"
                    break
                self._step(self.t, time.monotonic() - start)
                if on_step is not None:
                    on_step(self, self.t)
                step += 1
        except RunInterrupted as interruption:
            reason = str(interruption)
        except KeyboardInterrupt:
            reason = "interrupted (SIGINT)"
        except Exception as error:  # every way out stops the agents and writes the summary
            expected = isinstance(error, OSError)  # a full disk: said, not a traceback (as in-process)
            log.error(
                "the run ended on an error%s", f": {error}" if expected else "", exc_info=None if expected else error
            )
            reason = f"error: {type(error).__name__}: {error}"
        with shielded():
            self._stop_all(reason)
            for thread in self._orphan_stops:
                thread.join(ORPHAN_STOP_WAIT)
        stuck = {rid: self.watch.stuck_time(rid, self.t) for rid in self.robots}
        failed = dict(self.failed)
        for rid, (state, _) in self.states.items():  # an agent's own word that its robot may be moving
            safety = str(state.fields.get("safety") or "")
            if rid not in failed and MAY_BE_MOVING in safety:
                failed[rid] = safety
        extra = {"failed_robots": failed, "events": self.events, "agents": "zenoh"}
        return self.summary.build(self.t, reason, extra, stuck)

    def _admit(self, t: float, now: float) -> None:
        """Admit robots whose agents are heard and whose time has come; put out those gone silent."""
        for rid, robot in self.robots.items():
            state = self.states.get(rid)
            heard = state is not None and now - state[1] <= self.timeout
            if rid in self.priorities and not heard:
                del self.priorities[rid]
                age = "never heard" if state is None else f"no state for {(now - state[1]) * 1000:.0f} ms"
                self.failed[rid] = f"agent out ({age})"
                self._event(t, rid, f"agent out, leaving the formation: {age}")
                self._stop_orphan(t, rid)
            elif rid not in self.priorities and heard and t >= robot.start_time:
                if rid in self.ever:
                    rank = max([*self.priorities.values(), *(r.priority for r in self.robots.values())]) + 1
                    self._event(t, rid, f"agent back; rejoining with priority {rank}")
                else:
                    rank = robot.priority
                self.priorities[rid] = rank
                self.ever.add(rid)
                self.failed.pop(rid, None)

    def _step(self, t: float, t_actual: float) -> None:
        now = time.time()
        with self._lock:
            self._admit(t, now)
            states = dict(self.states)
        truth, poses = self.feed.sample()
        if self.odometry:  # every agent publishes its own robot's pose
            with self._lock:
                poses = dict(self.agent_poses)
        else:
            for rid, pose in poses.items():
                self.bus.put(self.keys.pose(rid), PoseMessage(rid, pose.x, pose.y, pose.theta, pose.stamp))
        nodes = self.formation.active_nodes(t)
        with self._lock:
            ranks = dict(self.priorities)
            agents = self._heard(now)
        self.bus.put(self.keys.structure, StructureMessage(t, now, nodes, ranks, self.digest, agents))
        rows = []
        for rid, robot in self.robots.items():
            if t < robot.start_time:
                continue
            self.summary.robot(rid, robot.start_time)
            rows.append(self._row(rid, t, t_actual, states.get(rid), now, truth or {}))
        positions = truth if truth is not None else poses
        self.summary.record_clearances(
            {
                rid: (pose.x, pose.y)
                for rid, pose in positions.items()
                if rid in self.robots and t >= self.robots[rid].start_time
            },
            list(self.config.obstacles),
            self.config.controller.robot_radius,
            "truth" if truth is not None else self.config.pose_source,
        )
        self.summary.steps += 1
        self.summary.record_rows(rows, self.period)
        for row in rows:
            for what in self.watch.step(
                row["robot"], t, row.get("node"), row.get("d", math.nan), row["mode"], row.get("obstacle") or ""
            ):
                self._event(t, row["robot"], what)
        self.run_log.write_step(rows)

    def _row(
        self,
        rid: str,
        t: float,
        t_actual: float,
        state: tuple[StateMessage, float] | None,
        now: float,
        truth: dict[str, Pose],
    ) -> dict[str, Any]:
        """The log row of ``rid`` at ``t``: its agent's latest state, or why there is none."""
        row: dict[str, Any] = {"t": t, "t_actual": t_actual, "robot": rid}
        if rid in self.failed or state is None or now - state[1] > self.timeout:
            row.update(mode="stopped", safety=self.failed.get(rid, "agent not heard"))
        else:
            message = state[0]
            row["mode"] = message.mode
            row.update({k: v for k, v in message.fields.items() if k in ROW_FIELDS and v is not None})
            row["safety"] = message.fields.get("safety", "")
            if rid not in self.priorities:
                row.update(mode="stopped", safety=row["safety"] or "not admitted yet")
        if rid in truth:
            row.update(x_true=truth[rid].x, y_true=truth[rid].y, theta_true=truth[rid].theta)
        return row

    def publish_stop(self, reason: str) -> None:
        """Publish a stop every agent obeys, :data:`STOP_REPEATS` times a period apart."""
        for index in range(STOP_REPEATS):
            self.bus.put(self.keys.stop, StopMessage(time.time(), reason))
            if index < STOP_REPEATS - 1:
                time.sleep(self.period)

    def _stop_all(self, reason: str) -> None:
        """The stop out, and a last ``stopped`` row per robot."""
        self.publish_stop(reason)
        truth = self.feed.sample()[0] or {}
        rows = []
        for rid, robot in self.robots.items():
            if self.t < robot.start_time:
                continue
            row: dict[str, Any] = {"t": self.t, "t_actual": self.t, "robot": rid, "mode": "stopped"}
            row.update(v=0.0, omega=0.0, d=math.nan)
            if rid in truth:
                row.update(x_true=truth[rid].x, y_true=truth[rid].y, theta_true=truth[rid].theta)
            rows.append(row)
        try:
            self.run_log.write_step(rows)
        except OSError as error:  # a full disk ended the run: the summary and verdict still come
            log.error("the last rows (robots stopped) could not be written: %s", error)


def run_agents(
    config: Config,
    feed: PoseFeed,
    run_log: RunLog,
    duration: float,
    *,
    endpoint: str,
    agents: AgentProcesses | None = None,
    on_step: Any = None,
    say: Callable[[str], None] = log.info,
    on_start: Callable[[], None] | None = None,
) -> dict[str, Any]:
    """Run ``config`` with its agents as processes: the bridge a Zenoh router on ``endpoint``.

    ``agents``: the processes to start here (None: they are started elsewhere, by hand). ``say``
    is told when every agent has reported (which agent each robot has) and the run starts. Returns the
    summary, with the agents' exit statuses and the bridge's message counters. Raises
    :class:`DistributedError` when an agent does not report within ``distributed.start_timeout``.
    """
    distributed = config.distributed
    with Bus(
        "router", listen=(endpoint,), delay=distributed.delay, loss=distributed.loss, seed=distributed.seed
    ) as bus:
        coordinator = Coordinator(config, feed, bus, run_log)
        coordinator.listen()
        coordinator.agents, coordinator.endpoint = agents, endpoint
        if agents is not None:
            agents.start_all()
        try:
            try:
                coordinator.wait_for_agents(distributed.start_timeout)
            except BaseException as error:  # an agent missing, a signal: those already in are stopped and end
                refused = sorted(coordinator.refused)
                why = f"the agents of robots {', '.join(refused)} read another configuration" if refused else error
                with shielded():  # the bridge says the whole of it; each agent gets the gist
                    coordinator.publish_stop(f"the run did not start: {why}")
                raise
            with coordinator._lock:
                heard = ", ".join(f"robot {rid} {agent}" for rid, agent in sorted(coordinator.agent_of.items()))
            say(f"every agent reported ({heard}): the run starts")
            if on_start is not None:
                on_start()
            summary = coordinator.run(duration, on_step)
        finally:
            statuses = agents.wait_all(EXIT_WAIT) if agents is not None else {}
        summary["agent_exit_status"] = statuses
        summary["messages"] = dataclasses.asdict(bus.stats)
    return summary


def run_mock(
    config: Config,
    config_path: Path,
    run_log: RunLog,
    duration: float,
    *,
    on_step: Any = None,
    endpoint: str | None = None,
    say: Callable[[str], None] = log.info,
) -> tuple[dict[str, Any], AgentProcesses]:
    """``config``'s scenario with every agent as its own ``formation-agent`` process, in real time.

    The robots are emulated (:class:`TcpLab`); the bridge is a Zenoh router on ``endpoint`` (None: a
    free local port, so that parallel runs never meet); one agent process per robot connects to it.
    Returns the summary and the agent processes.
    """
    endpoint = endpoint or f"tcp/127.0.0.1:{free_port()}"
    with TcpLab(config) as lab:
        agents = AgentProcesses(config_path, lab.ports, endpoint)
        summary = run_agents(config, lab, run_log, duration, endpoint=endpoint, agents=agents, on_step=on_step, say=say)
        return summary, agents


def agent_commands(config: Config, source: Path, endpoint: str) -> list[str]:
    """The command to start on each robot's host, for agents the bridge does not start itself."""
    host, _, port = endpoint.partition("/")[2].rpartition(":")
    if host in ("0.0.0.0", "[::]", ""):
        host = socket.gethostname()
    return [
        f"formation-agent --robot {r.robot_id} --config {source.name} --port {r.port or 'DEVICE'} "
        f"--connect tcp/{host}:{port}"
        for r in config.robots
    ]


def run_in_folder(
    config: Config,
    source: Path,
    duration: float,
    out: RunFolder,
    *,
    where: str,
    camera_source: str | None = None,
    say: Callable[[str], None] = log.info,
    listeners: Sequence[RowListener] = (),
    check: Callable[[Config, dict[str, str]], None] | None = None,
    on_feed: Callable[[PoseFeed], None] | None = None,
) -> dict[str, Any]:
    """``formation-bridge --agents zenoh`` into the run folder ``out``.

    ``check``: with ``where`` ``rehearse``, called with the configuration and the robots' ports
    before any agent starts (the bridge's own start-up checks on the ports it hands the agents);
    what it raises ends the run before it starts. ``on_feed``: called with the pose feed once it
    is open, before any agent starts (the recording takes its camera's frames from it).

    ``where``: ``mock`` (emulated robots on TCP, agents started here), ``rehearse`` (the lab's
    rehearsal: robots on ptys and its camera, agents started here) or ``robots`` (the camera here,
    the agents started by hand on their hosts: ``say`` tells their commands). ``listeners`` watch
    the rows (a progress line, the recording and the live view). The run folder's configuration is
    written by the caller (before a recording starts, which carries it).
    """
    run_log = RunLog(out.log)
    run_log.listeners.extend(listeners)
    try:
        summary = _run_in(config, source, duration, run_log, where, camera_source, say, check, on_feed)
        for listener in listeners:  # the recording's last event, before the log closes it
            finish = getattr(listener, "finish", None)
            if finish is not None:
                finish(summary)
        return summary
    finally:
        run_log.close()


def _run_in(
    config: Config,
    source: Path,
    duration: float,
    run_log: RunLog,
    where: str,
    camera_source: str | None,
    say: Callable[[str], None],
    check: Callable[[Config, dict[str, str]], None] | None = None,
    on_feed: Callable[[PoseFeed], None] | None = None,
) -> dict[str, Any]:
    """The run of :func:`run_in_folder`, where it says; the summary."""
    with contextlib.ExitStack() as stack:
        if where == "mock":
            endpoint = config.distributed.listen[0]
            say(f"bridge listening on {endpoint} (formation-bridge stop --zenoh --connect {endpoint})")
            return run_mock(config, source, run_log, duration, endpoint=endpoint, say=say)[0]
        if where == "rehearse":
            from ..rehearsal import RehearsalProcess

            rehearsal = stack.enter_context(RehearsalProcess(source))
            say(rehearsal.describe(config))
            config = rehearsal.configure(config)
            if check is not None:
                check(config, rehearsal.ports)
            endpoint = f"tcp/127.0.0.1:{free_port()}"
            agents: AgentProcesses | None = AgentProcesses(source, rehearsal.ports, endpoint)
        else:
            endpoint, agents = config.distributed.listen[0], None
        feed = feed_for(config, camera_source)
        if isinstance(feed, CameraFeed):
            stack.callback(feed.close)
        if on_feed is not None:
            on_feed(feed)
        if agents is None:
            say(f"bridge listening on {endpoint}; start each robot's agent on its host:")
            for command in agent_commands(config, source, endpoint):
                say(f"  {command}")
        on_start = rehearsal.start_run if where == "rehearse" else None
        return run_agents(config, feed, run_log, duration, endpoint=endpoint, agents=agents, say=say, on_start=on_start)


STOP_SETTLE = 2.0
"""s a stopping session waits at most after it opens for a subscription to the stop to reach it
(the agents' and the bridge's: a few hundred ms on a LAN); none by then: nobody is reached."""


def publish_stop(config_path: str | None, connect: list[str]) -> str:
    """``formation-bridge stop --zenoh``: publish a stop to the formation of ``config_path`` (else the
    default name) through ``connect`` (else the file's ``distributed.connect``); what was done.
    Raises :class:`DistributedError` when no session there subscribes to the formation's stop."""
    distributed = load_config(config_path).distributed if config_path else DistributedConfig()
    endpoints = tuple(connect) or distributed.connect
    keys = KeySpace(distributed.name)
    with Bus("client", connect=endpoints, connect_timeout=5.0) as bus:
        # an emergency stop that reached nobody exited 0 (a newcomer's trial)
        if not bus.heard_by(keys.stop, within=STOP_SETTLE):
            raise DistributedError(
                f"nobody listens on {keys.stop} through {', '.join(endpoints)}: no bridge or agent of the "
                f"formation '{distributed.name}' is reached, nothing was stopped"
                + ("" if config_path else " (a formation that sets distributed.name: give --config FILE.yaml)")
            )
        for _ in range(STOP_REPEATS):
            bus.put(keys.stop, StopMessage(time.time(), "formation-bridge stop --zenoh"))
            time.sleep(0.02)
    return f"stop published on {keys.stop} through {', '.join(endpoints)}"
