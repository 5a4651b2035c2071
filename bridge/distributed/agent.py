"""``formation-agent``: one robot's agent as its own process, on any host, over Zenoh.

formation-agent --robot 2 --config lab.yaml --port /dev/ttyUSB1 --connect tcp/BRIDGE-HOST:7447

The process (:mod:`.cli`) owns its robot's link (a :class:`khepera.Khepera3` with its dead-man, behind a
one-robot :class:`bridge.platform.Platform`; a failed link is released and reopened with backoff
by :class:`bridge.links.LinkSupervisor`), the robot's safety checks
(:class:`bridge.safety.SafetySupervisor` on its own pose, the others' and the battery), and the
same :class:`bridge.control.agent.RobotAgent` as the in-process runtime. It subscribes to the
poses, the structure, the other agents' claims and the stop (:mod:`.keys`); it publishes its claim,
its state (one log row) and its events.

It steps once per structure received (the bridge's period), or after a period without one. The
asynchrony rules (:mod:`.timing`): each step uses the latest claim of every other robot; a robot
whose claim is older than ``distributed.claim_max_age`` periods is out (everyone yields to it and
keeps 2 δ more room, as from a robot whose link failed); a structure that old stops the robot
(the bridge is gone); a robot the structure does not list (not admitted yet, or readmitted with a
new priority after being out) stands still. A ``stop`` message stops the robot at once and ends
the process (status 0); so do SIGINT, SIGTERM and SIGHUP. It prints ``ready`` (flushed) once its
link and session are open. It names itself (``host:pid``) and its configuration's digest in a
hello (every second) and in every state; it stands down, without moving its robot, when the
bridge's structure carries another configuration's digest or names another agent for its robot
(:mod:`.keys`). Exit status: 0 stopped, 1 the link never opened or the bridge went silent, 2 bad
input (a configuration other than the bridge's, a second agent for one robot).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import socket
import threading
import time
from dataclasses import dataclass, field
from typing import Any

from khepera import Khepera3, KheperaError
from khepera.clock import RealClock

from ..config import Config, ConfigError
from ..control.agent import AgentOutput, PerceivedRobot, RobotAgent
from ..control.pose import Pose
from ..links import TURNING, LinkSupervisor, RejoinCheck
from ..platform import Platform, open_robot
from ..poses import OdometryPoses
from ..runlog import MAY_BE_MOVING
from ..safety import SafetySupervisor, arena_bounds
from .keys import (
    ClaimMessage,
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
)
from .timing import SkewTracker, message_age, split_claims
from .transport import Bus

__all__ = ["BRIDGE_GONE", "STANDS_DOWN", "FormationAgent", "OneRobot"]

log = logging.getLogger("formation-agent")

BRIDGE_GONE = "the bridge silent"
"""How the reason begins when an agent ends because its bridge is gone (its exit status is then 1)."""

STANDS_DOWN = "stands down"
"""How the reason begins when an agent ends because the bridge will not take it (exit status 2)."""

HELLO_PERIOD = 1.0
"""s between two hellos (a bridge started after its agents hears them within this)."""


class OneRobot(Platform):
    """The platform of one agent process: its own robot's link, on the real clock.

    Poses are not the platform's here (they come over the bus); :meth:`poses` is empty.
    """

    def __init__(self, config: Config, robot_id: str, port: str) -> None:
        super().__init__()
        self.config = config
        self.clock = RealClock()
        self.ports = {robot_id: port}
        self._id = robot_id
        self._open_all()

    @property
    def robot_ids(self) -> tuple[str, ...]:
        return (self._id,)

    def _open(self, robot_id: str) -> Khepera3:
        return open_robot(robot_id, self.ports[robot_id], self.config, self.clock)

    def poses(self) -> dict[str, Pose]:
        return {}

    def wait_until(self, t: float) -> float:
        lateness = self.clock.now() - t
        if lateness < 0:
            time.sleep(-lateness)
        return max(0.0, lateness)

    def _release(self) -> None:
        """Nothing beyond the driver."""


@dataclass
class _Inbox:
    """The latest messages heard, written by Zenoh's threads, read by the agent's loop."""

    poses: dict[str, PoseMessage] = field(default_factory=dict)
    claims: dict[str, ClaimMessage] = field(default_factory=dict)
    structure: StructureMessage | None = None
    stop: StopMessage | None = None


class FormationAgent:
    """One robot's agent process: inbox, link, safety, controller, and what it publishes.

    Args:
        config: the formation's configuration (the same file as the bridge's).
        robot_id: this agent's robot.
        platform: its robot's link.
        bus: the Zenoh session.
    """

    def __init__(self, config: Config, robot_id: str, platform: Platform, bus: Bus) -> None:
        if robot_id not in {r.robot_id for r in config.robots}:
            known = ", ".join(r.robot_id for r in config.robots)
            raise ConfigError(config.source, [f"--robot {robot_id}: no such robot in the file (robots: {known})"])
        self.config = config
        self.robot_id = robot_id
        self.platform = platform
        self.bus = bus
        self.keys = KeySpace(config.distributed.name)
        self.period = config.control_period
        self.max_age = config.distributed.claim_max_age * self.period
        self.params = config.controller
        self.robots = [r.robot_id for r in config.robots]
        self.agent: RobotAgent | None = None
        self.wheel_max = platform.driver(robot_id).profile.max_wheel_speed
        """m/s, from the firmware profile read when the link opened (a link down later does not change it)."""
        self.safety = SafetySupervisor(config.safety, config.arena, self.params.robot_radius, list(config.obstacles))
        self.links = LinkSupervisor(platform, config.safety.max_link_lag, self._link_event)
        self._check: RejoinCheck | None = None
        """The check that its reopened link reaches this robot, while it is turned (camera runs)."""
        self.skew = SkewTracker(config.distributed.skew_bound)
        self.inbox = _Inbox()
        self.instance = f"{socket.gethostname()}:{os.getpid()}"
        """This agent process, as the bridge names it (``host:pid``)."""
        self.sections = config_sections(config)
        self.digest = config_digest(self.sections)
        self._next_hello = 0.0
        self._hello_heard = False
        """Whether a hello went out since the bridge was first heard."""
        self._stand_down = ""
        """Why the bridge will not take this agent ('' while it may)."""
        self.odometry: OdometryPoses | None = None
        """This robot's dead reckoning from its encoders, with ``pose_source: odometry``."""
        if config.pose_source == "odometry":
            own = next(r for r in config.robots if r.robot_id == robot_id)
            placed = config.simulation.initial_poses.get(robot_id) if config.simulation else None
            if own.initial_pose is None and placed is not None:  # an emulated robot starts where the scenario puts it
                own = dataclasses.replace(own, initial_pose=placed)
            self.odometry = OdometryPoses(platform, dataclasses.replace(config, robots=(own,)))
            self.links.same_robot = self.odometry.same_robot  # a reopened link's encoders checked, as in-process
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._next_battery = 0.0
        self._next_speed = 0.0
        self._partitioned = False
        self.steps = 0

    # ------------------------------------------------------------------ what comes in (Zenoh threads)

    def listen(self) -> None:
        """Subscribe to the poses, the structure, the claims and the stop."""
        self.bus.subscribe(self.keys.pose(), self._take)
        self.bus.subscribe(self.keys.structure, self._take)
        self.bus.subscribe(self.keys.claim(), self._take)
        self.bus.subscribe(self.keys.stop, self._take)
        self._hello(time.time())  # first: a bridge that will not take this agent can say why

    def _hello(self, now: float) -> None:
        """Who this agent is and its configuration's digest, when due: at start, once the bridge is
        first heard (a put before the session knows the bridge's subscription may go nowhere), then
        every second."""
        heard = self.inbox.structure is not None
        if now >= self._next_hello or (heard and not self._hello_heard):
            self.bus.put(self.keys.hello(self.robot_id), HelloMessage(self.robot_id, self.instance, now, self.sections))
            self._next_hello = now + HELLO_PERIOD
            self._hello_heard = heard

    def _take(self, message: Message, received: float) -> None:
        sender = "the bridge"
        with self._lock:
            if isinstance(message, PoseMessage):
                if self.odometry is not None and message.robot == self.robot_id:
                    return  # its own encoders know better
                self.inbox.poses[message.robot] = message
                if self.config.pose_source == "odometry":
                    sender = f"agent {message.robot}"
            elif isinstance(message, ClaimMessage):
                if message.robot == self.robot_id:
                    return
                self.inbox.claims[message.robot] = message
                sender = f"agent {message.robot}"
            elif isinstance(message, StructureMessage):
                self.inbox.structure = message
            elif isinstance(message, StopMessage):
                self.inbox.stop = message
        if isinstance(message, (StructureMessage, StopMessage)):
            self._wake.set()
        stamp = getattr(message, "stamp", received)
        with self._lock:
            report = self.skew.note(sender, stamp, received)
        if report:
            self.event(report)

    def stop_requested(self) -> str:
        """Why to stop ('' to go on): a bridge that will not take this agent (:meth:`_refusal`), a stop
        published or asked for, or a bridge gone (heard once, then silent for ``distributed.bridge_timeout``)."""
        structure = self.inbox.structure
        if self._stand_down or (structure is not None and self._refusal(structure)):
            return self._stand_down  # before a stop: the bridge's stop after its refusal is this agent's too
        stop = self.inbox.stop
        if stop is not None:
            return f"stop: {stop.reason}"
        limit = self.config.distributed.bridge_timeout
        if structure is not None and message_age(structure.stamp, time.time()) > limit:
            self.event(f"the bridge has been silent for {limit:g} s: taken as gone; robot stopped, agent ending")
            return f"{BRIDGE_GONE} for {limit:g} s"
        return ""

    def request_stop(self, reason: str) -> None:
        """Stop at once (from a signal handler or a test)."""
        with self._lock:
            self.inbox.stop = StopMessage(time.time(), reason)
        self._wake.set()

    # ------------------------------------------------------------------ what goes out

    def event(self, what: str) -> None:
        log.warning("robot %s: %s", self.robot_id, what)
        self.bus.put(self.keys.event, EventMessage(self.robot_id, time.time(), what))

    def _link_event(self, t: float, robot: str, what: str) -> None:
        self.event(what)

    def _publish_state(self, t: float, mode: str, fields: dict[str, Any]) -> None:
        if self.agent is not None:
            fields.setdefault("priority", self.agent.priority)
            fields.setdefault("switches", self.agent.switches)
        state = StateMessage(self.robot_id, t, time.time(), mode, fields, self.instance, self.digest)
        self.bus.put(self.keys.state(self.robot_id), state)

    # ------------------------------------------------------------------ the loop

    def run(self) -> str:
        """Step until a stop; stop the robot; return why it ended."""
        while True:
            self._wake.wait(self.period)
            self._wake.clear()
            self._hello(time.time())  # before standing down: the bridge names what differs from it
            reason = self.stop_requested()
            if reason:
                break
            self.step(time.time())
        self._halt(self._t(), reason)
        return reason

    def _t(self) -> float:
        structure = self.inbox.structure
        return structure.t if structure is not None else 0.0

    @property
    def may_be_moving(self) -> bool:
        """Whether its robot may be moving after the end: its last stop could not be sent, or its link
        came back and the run ended before the check saw that it reaches the same robot
        (:class:`~bridge.links.RejoinCheck`; the last stop then went to whatever the link reaches)."""
        if any(MAY_BE_MOVING in why for why in self.links.failed.values()):
            return True
        return self._check is not None and self.robot_id in self.links.unstopped

    def _halt(self, t: float, reason: str) -> None:
        """Stop the robot now (the link's own stop), say why in the state."""
        unchecked = self._check is not None and self.robot_id in self.links.unstopped
        why = f"{reason}: {self.links.unfinished(self.robot_id)}" if unchecked else reason
        fields: dict[str, Any] = {"v": 0.0, "omega": 0.0, "safety": why}
        if self.robot_id not in self.links.failed:
            try:
                self.platform.driver(self.robot_id).stop()
                fields.update(left=0, right=0)
            except KheperaError as error:
                log.error("robot %s: could not send stop: %s", self.robot_id, error)
        self._publish_state(t, "stopped", fields)

    def step(self, now: float) -> None:
        """One control period at ``now`` (s, wall clock): claim, decide, check, send, publish."""
        self.steps += 1
        self._hello(now)
        with self._lock:
            structure = self.inbox.structure
        if structure is not None and self._refusal(structure):
            return  # not a command or a pose more: the robot may be another agent's
        self._odometry_pose(now, structure)
        with self._lock:
            poses = dict(self.inbox.poses)
            claims = dict(self.inbox.claims)
        for _, attempts in self.links.retry_due(now):
            if self.config.pose_source == "camera":  # as in-process: first see that it reaches the same robot
                self._check = RejoinCheck(self.robot_id, self.platform.ports.get(self.robot_id), now, attempts)
                self.event(f"link back after {attempts} attempt(s); {TURNING}")
            else:
                self.links.unstopped.discard(self.robot_id)  # its reconnect sent it a stop (as in-process)
                self.event(f"link back after {attempts} attempt(s)")
        if self._check is not None and self._checking(now, poses):
            return
        self._partition(structure, now)
        waiting = self._waiting(structure, now)
        if waiting:
            fields: dict[str, Any] = {"mode": "stopped", "safety": waiting}
            seen = poses.get(self.robot_id)
            if seen is not None:  # where it is seen: with its link down it may be moving yet (a pulled cable)
                fields.update(x=seen.x, y=seen.y, theta=seen.theta)
            self._send(self._t(), 0.0, 0.0, fields)
            return
        assert structure is not None
        own = poses.get(self.robot_id)
        agent = self._agent(structure.priorities[self.robot_id])
        others_ids = [rid for rid in structure.priorities if rid != self.robot_id]
        fresh, out = split_claims(claims, others_ids, now, self.max_age)
        decided: AgentOutput | None = None
        if own is not None:
            claim = agent.claim(own.x, own.y, structure.nodes)
            self.bus.put(
                self.keys.claim(self.robot_id),
                ClaimMessage(
                    self.robot_id, claim.priority, tuple(claim.sorted_distances), claim.current_node, structure.t, now
                ),
            )
            others = self._perceived(poses, fresh, out)
            obstacles = list(self.config.obstacles)
            decided = agent.step(
                (own.x, own.y, own.theta), structure.nodes, obstacles, others, [claim, *(c.claim() for c in fresh)]
            )
        self._act(structure.t, now, own, decided, poses, out)

    def _checking(self, now: float, poses: dict[str, PoseMessage]) -> bool:
        """Whether this period went to the check that the reopened link reaches this robot
        (:class:`~bridge.links.RejoinCheck`): it is turned on the spot, then held still; once the check
        ends, the robot goes on, or the link is let go (:meth:`LinkSupervisor.refuse`)."""
        check = self._check
        assert check is not None
        same = self.links.conclude(check, now)
        if same is not None:
            self._check = None
            if same:
                self.event(f"its marker turned {check.peak:.2f} rad and back: the same robot; rejoining")
            return False
        own = poses.get(self.robot_id)
        pose = None if own is None else Pose(own.x, own.y, own.theta, own.stamp)
        others_xy = [(p.x, p.y) for rid, p in poses.items() if rid != self.robot_id]
        decision = self.safety.decide(self.robot_id, pose, now, 0.0, check.omega(now), others_xy, self.period)
        check.see(now, pose, not decision.stopped)
        fields: dict[str, Any] = {"mode": "stopped", "safety": decision.reason or self.links.waiting(self.robot_id)}
        if pose is not None:
            fields.update(x=pose.x, y=pose.y, theta=pose.theta)
        self._send(self._t(), 0.0, 0.0 if decision.stopped else decision.omega, fields)
        return True

    def _odometry_pose(self, now: float, structure: StructureMessage | None) -> None:
        """With ``pose_source: odometry``: this robot's pose from its encoders, published for everyone
        once the bridge has been heard (before, no one drives, and this agent may be a second one)."""
        if self.odometry is None or structure is None or self.robot_id in self.links.failed:
            return
        pose = self.odometry.read(self.robot_id)
        if pose is None:
            return
        stamp = now - (self.platform.clock.now() - pose.stamp)  # the encoders' reading time, on the wall clock
        message = PoseMessage(self.robot_id, pose.x, pose.y, pose.theta, stamp)
        with self._lock:
            self.inbox.poses[self.robot_id] = message
        self.bus.put(self.keys.pose(self.robot_id), message)

    def _partition(self, structure: StructureMessage | None, now: float) -> None:
        """The injected partition of this agent (``distributed.partitions``), once its start time has come."""
        span = self.config.distributed.partitions.get(self.robot_id)
        if span is None or self._partitioned or structure is None or structure.t < span[0]:
            return
        self._partitioned = True
        self.event(f"partitioned from the others for {span[1] - structure.t:.1f} s (injected)")
        self.bus.partition(now + span[1] - structure.t)

    def _waiting(self, structure: StructureMessage | None, now: float) -> str:
        """Why this robot must stand still before deciding anything ('' when it may go on)."""
        if self.robot_id in self.links.failed:
            return f"link failed: {self.links.failed[self.robot_id]}"
        if structure is None:
            return "waiting for the bridge's structure"
        age = message_age(structure.stamp, now)
        if age > self.max_age:
            return f"structure {age * 1000:.0f} ms old: the bridge is silent"
        if self.robot_id not in structure.priorities:
            return "waiting to be admitted by the bridge"
        return ""

    def _refusal(self, structure: StructureMessage) -> str:
        """Why the bridge of ``structure`` will not take this agent ('' if it will): another
        configuration's digest, or another agent named for this robot. Said once, and the agent
        stands down: its loop ends without another command to the robot."""
        if not self._stand_down:
            other = structure.agents.get(self.robot_id, self.instance)
            if structure.config and structure.config != self.digest:
                why = (
                    f"the bridge runs another configuration than {self.config.source} (its digest "
                    f"{structure.config}, this agent's {self.digest}; the bridge's events name the sections that "
                    "differ): start this agent with the bridge's file"
                )
            elif other != self.instance:
                why = f"robot {self.robot_id} is driven by another agent ({other})"
            else:
                return ""
            self._stand_down = f"{STANDS_DOWN}: {why}"
            self.event(f"agent {self.instance} {self._stand_down}")
            self._wake.set()
        return self._stand_down

    def _agent(self, priority: int) -> RobotAgent:
        """The controller, anew when the bridge (re)admits this robot with another priority (a newcomer)."""
        if self.agent is None or self.agent.priority != priority:
            if self.agent is not None:
                self.event(f"readmitted with priority {priority}")
            self.agent = RobotAgent(
                self.robot_id,
                priority,
                self.params,
                wheel_max=self.wheel_max,
                period=self.period,
                assignment=self.config.assignment,
                geometry=self.config.geometry,
                arena=arena_bounds(self.config),
            )
        return self.agent

    def _perceived(
        self, poses: dict[str, PoseMessage], fresh: list[ClaimMessage], out: list[str]
    ) -> list[PerceivedRobot]:
        """The other robots as the controller sees them; a robot that is out gets way and 2 δ more room."""
        ranks = {c.robot: c.priority for c in fresh}
        room = self.params.robot_radius + 2 * self.params.delta
        return [
            PerceivedRobot(rid, pose.x, pose.y, ranks[rid])
            if rid in ranks
            else PerceivedRobot(rid, pose.x, pose.y, 0, room)
            for rid, pose in poses.items()
            if rid != self.robot_id and rid in self.robots and not math.isnan(pose.x)
        ]

    def _act(
        self,
        t: float,
        now: float,
        own: PoseMessage | None,
        decided: AgentOutput | None,
        poses: dict[str, PoseMessage],
        out: list[str],
    ) -> None:
        """The safety check on the decision, then the command to the robot and the state to the bridge."""
        pose = None if own is None else Pose(own.x, own.y, own.theta, own.stamp)
        others_xy = [(p.x, p.y) for rid, p in poses.items() if rid != self.robot_id and rid not in out]
        v, omega = (decided.v, decided.omega) if decided is not None else (0.0, 0.0)
        decision = self.safety.decide(self.robot_id, pose, now, v, omega, others_xy, self.period)
        fields: dict[str, Any] = {"mode": "stopped", "safety": decision.reason}
        v = omega = 0.0
        if decided is not None:
            fields.update(node=decided.node, node_x=decided.node_x, node_y=decided.node_y, d=decided.d)
            fields.update(V=decided.lyapunov)
            if not decision.reason:
                fields.update(mode=decided.mode, obstacle=decided.obstacle)
            if not decision.stopped:  # as commanded, or (safety) turning in place, as the in-process runtime
                v, omega = decision.v, decision.omega
        if pose is not None:
            fields.update(x=pose.x, y=pose.y, theta=pose.theta)
        self._send(t, v, omega, fields)

    def _send(self, t: float, v: float, omega: float, fields: dict[str, Any]) -> None:
        """(v, ω) to the robot, its battery when due; the state out. A link error fails the link."""
        mode = fields.pop("mode")
        fields.update(v=v, omega=omega)
        if self.robot_id not in self.links.failed:
            try:
                driver = self.platform.driver(self.robot_id)
                raw = driver.set_velocity(v, omega)
                fields.update(left=raw.left, right=raw.right)
                self._battery(driver)
                self._motors(driver)
            except KheperaError as error:
                self.links.fail(self.robot_id, time.time(), error)  # retries are timed on the wall clock
                fields.update(safety=f"link failed: {self.links.failed[self.robot_id]}")
                mode = "stopped"
        self._publish_state(t, mode, fields)

    def _motors(self, driver: Khepera3) -> None:
        """Read the wheels' speeds every ``safety.speed_check_period`` s; a motor blocked (measured under
        ``blocked_ratio`` of its set-point) for ``blocked_time`` stops the robot for good (an event), as
        the in-process bridge does."""
        now = time.monotonic()
        if now < self._next_speed:
            return
        self._next_speed = now + self.config.safety.speed_check_period
        before = self.safety.latched(self.robot_id)
        if self.safety.record_speed(self.robot_id, now, driver.setpoint, driver.read_speed()) and not before:
            self.event(self.safety.latched(self.robot_id))

    def _battery(self, driver: Khepera3) -> None:
        """Read the battery when due; a confirmed low battery stops the robot for good (an event)."""
        now = time.monotonic()
        if now < self._next_battery:
            return
        before = self.safety.latched(self.robot_id)
        if self.safety.record_battery(self.robot_id, driver.battery_reading("voltage")) and not before:
            self.event(self.safety.latched(self.robot_id))
        suspect = self.safety.battery_suspect(self.robot_id)
        self._next_battery = now + (self.period if suspect else self.config.safety.battery_period)
