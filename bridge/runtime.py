"""The control loop: poses in, one agent per robot, (v, ω) out through each robot's driver.

Every period T_e: get the stamped poses from the platform, let every agent
broadcast its claim, run every agent on the same claims (a synchronous radio
round), send each robot's (v, ω) through its own :class:`khepera.Khepera3`, log
one row per robot. Each link has its own byte-time budget in a period (links run
in parallel); a period whose computation or whose traffic on any link overruns
T_e is counted and reported, never silently stretched. Each row has the step's
nominal time ``t`` (step × T_e) and its actual time ``t_actual`` on the run's
clock, so a late step shows.

Each robot's traffic of a step (its set-point, then the battery and wheel-speed
readings that are due) is one job given to the platform for that robot's link
(:meth:`bridge.platform.Platform.submit`); the loop waits for the answers until
the next period begins, never longer. An exchange still unanswered then is
taken in at a later step (the next step's exchange waits behind it on the link,
sent the moment it is answered; beyond those two the robot is sent nothing new),
counted as a link overrun once it takes longer than a period, and fails the link
once it lags more than ``safety.max_link_lag``: a dead link is that robot's
failure alone. On the emulator the job ends before ``submit`` returns, so mock
runs are unchanged.

The safety supervisor (:mod:`bridge.safety`) overrides the controller: stale
poses, leaving the arena, bodies about to touch, a low battery or a blocked
motor stop that robot, with the reason in the log's ``safety`` column. A robot
whose link fails leaves the formation alone (:mod:`bridge.links`). A robot that makes no progress
toward its node, or keeps switching, is reported as it happens (:mod:`bridge.watch`). On any exit
(end of run, Ctrl-C, SIGTERM, error) every reachable robot gets a stop command
and a last log row with mode ``stopped`` and zero wheels.

The runtime talks only to a :class:`bridge.platform.Platform`; it never asks
whether the robots are real.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from khepera import KheperaError, LinkTimeout
from khepera.protocol import WheelPair

from .config import Config
from .control.agent import AgentOutput, PerceivedRobot, RobotAgent
from .control.avoidance import Circle
from .control.formation import Formation, TargetState
from .control.moving import swept
from .control.params import ControllerParams
from .control.pose import Pose
from .control.spatial import Grid
from .links import REJOIN_CHECK, TURNING, LinkSupervisor, RejoinCheck
from .platform import Platform
from .runlog import MAY_BE_MOVING, RunLog, SummaryBuilder
from .safety import SafetySupervisor, arena_bounds
from .signals import RunInterrupted, shielded
from .watch import Watch
from .workers import Pending

__all__ = ["EXCHANGES_PER_LINK", "RunInterrupted", "Runtime", "scale_speeds"]

log = logging.getLogger(__name__)

EXCHANGES_PER_LINK = 2
"""Exchanges a robot's link may hold at once: one in flight, and the next step's, sent the moment the
first is answered (an answer a little late costs no step); beyond that the robot is sent nothing new."""


@dataclass
class _Exchange:
    """What one robot's link did for one step: set-point acknowledged, readings, time taken, failure."""

    raw: WheelPair | None = None
    """The raw set-point the robot acknowledged (None: it did not)."""
    voltage: float | None = None
    """V, when the battery reading was due and came."""
    speeds: tuple[WheelPair, WheelPair] | None = None
    """(set-point, measured wheel speeds), raw units, when the speed check was due and came."""
    lag: float = 0.0
    """s by which the link was behind the loop once done (:meth:`Platform.link_lag`)."""
    error: KheperaError | None = None
    """Why the link failed during the exchange."""


def _exchange(
    platform: Platform, robot_id: str, v: float, omega: float, battery: bool, speed: bool, since: float
) -> _Exchange:
    """One step's traffic on a robot's link (run where the platform drives that link): set-point, then readings."""
    result = _Exchange()
    try:
        driver = platform.driver(robot_id)
        result.raw = driver.set_velocity(v, omega)
        if battery:
            result.voltage = driver.battery_reading("voltage")
        if speed:
            result.speeds = (driver.setpoint, driver.read_speed())
        result.lag = platform.link_lag(robot_id, since)
    except KheperaError as error:
        result.error = error
    return result


@dataclass
class _Flight:
    """A robot's exchange handed to its link and not yet taken into the run."""

    t: float
    """s, nominal time of the step that sent it."""
    since: float
    """s on the run's clock, when it was handed over."""
    pending: Pending[_Exchange]
    row: dict[str, Any] | None
    """Its step's log row, until that row is written."""
    late: bool = False
    """Counted as a link overrun already."""


def scale_speeds(config: Config, factor: float) -> Config:
    """``config`` with v_max and the trajectory's speed scaled by ``factor`` in (0, 1] (slow first runs)."""
    if not 0 < factor <= 1:
        raise ValueError(f"speed scale must be in (0, 1], got {factor!r}")
    if factor == 1:
        return config
    formation = Formation(config.formation.trajectory.scaled(factor), config.formation.nodes)
    controller = dataclasses.replace(config.controller, v_max=config.controller.v_max * factor)
    return dataclasses.replace(config, formation=formation, controller=controller)


class Runtime:
    """Runs the formation on the robots of a platform.

    Args:
        config: the validated configuration.
        platform: robots, poses, clock and link health (real or emulated: the runtime does not ask).
        run_log: where the rows go.
    """

    def __init__(self, config: Config, platform: Platform, run_log: RunLog) -> None:
        self.config = config
        self.platform = platform
        self.run_log = run_log
        self.formation = Formation(config.formation.trajectory, config.formation.nodes)
        self.params: ControllerParams = config.controller
        self.robots = {r.robot_id: r for r in config.robots}
        self.priorities = {r.robot_id: r.priority for r in config.robots}
        self.agents = {r.robot_id: self._agent(r.robot_id, r.priority) for r in config.robots}
        self.events: list[dict[str, Any]] = []
        self.event_listeners: list[Callable[[float, str, str], None]] = []
        """Called with (t s, robot id, what) for every event as it happens (the recording)."""
        self.links = LinkSupervisor(platform, config.safety.max_link_lag, self._event)
        self.summary = SummaryBuilder()
        self.watch = Watch(config.watch)
        self.safety = SafetySupervisor(config.safety, config.arena, self.params.robot_radius, platform.obstacles())
        self.summary_result: dict[str, Any] | None = None
        self.error: Exception | None = None
        """The error that ended the run, if one did (its reason is in the summary's ``end_reason``)."""
        self._next_battery: dict[str, float] = {}
        self._next_speed: dict[str, float] = {}
        self._flights: dict[str, list[_Flight]] = {}
        """Robot id → its exchanges handed to its link and not yet taken in, oldest first."""
        self._avoided: list[Circle] = list(config.obstacles)
        """This step's obstacles as the agents avoid them (moving ones swept)."""
        self._stale_obstacles: set[str] = set()
        self._camera_ended = False
        """Whether the event that the camera's recording has no more frames was given."""
        self._near: _Neighbours | None = None
        """This step's robots by place: whom each agent and the safety check need to see."""
        self._checks: dict[str, RejoinCheck] = {}
        """Robot id → the check that its reopened link reaches it, while it is turned (camera runs)."""
        self.t = 0.0
        self.t_actual = 0.0
        """s since the run's start on the run's clock, at the current step's start."""

    @property
    def failed(self) -> dict[str, str]:
        """Robot id → why its link failed, for the robots whose link is down."""
        return self.links.failed

    def _standing(self) -> dict[str, str]:
        """Robot id → why, for the robots out of the formation: links down, and those being checked
        after their link came back (:class:`~bridge.links.RejoinCheck`). The others yield to them."""
        if not self._checks:
            return self.links.failed
        return {**self.links.failed, **dict.fromkeys(self._checks, REJOIN_CHECK)}

    def _left_out(self) -> dict[str, str]:
        """Robot id → why, for the robots out of the formation at the end: links down, and links back
        whose check had not ended (:class:`~bridge.links.RejoinCheck`): the stop at the end went to
        whatever that link reaches, so a lost robot whose stop never went out may still be moving."""
        return {**self.links.failed, **{rid: self.links.unfinished(rid) for rid in self._checks}}

    def _agent(self, robot_id: str, priority: int) -> RobotAgent:
        return RobotAgent(
            robot_id,
            priority,
            self.params,
            wheel_max=self.platform.driver(robot_id).profile.max_wheel_speed,
            period=self.config.control_period,
            assignment=self.config.assignment,
            geometry=self.config.geometry,
            arena=arena_bounds(self.config),
        )

    def run(self, duration: float) -> dict[str, Any]:
        """Run for ``duration`` seconds (or until interrupted, or an error); return the summary.

        Every way out is an orderly stop: every robot the platform reaches is sent a stop and gets a
        last ``stopped`` row, and the summary's ``end_reason`` says why the run ended (an error is
        kept in :attr:`error`, not raised).
        """
        period = self.config.control_period
        start = self.platform.now()
        reason = "duration reached"
        step = 0
        try:
            while step * period <= duration + 1e-9:
                self.t = step * period
                if self.platform.wait_until(start + self.t) > period:
                    self.summary.overruns["compute"] += 1
                self.t_actual = self.platform.now() - start
                self._step(self.t, start + self.t + period)
                step += 1
        except RunInterrupted as interruption:
            reason = str(interruption)
        except KeyboardInterrupt:
            reason = "interrupted (SIGINT)"
        except Exception as error:
            self.error = error
            reason = f"error: {type(error).__name__}: {error}"
        with shielded():
            self.t_actual = self.platform.now() - start
            self._stop_all()
            stuck = {rid: self.watch.stuck_time(rid, self.t) for rid in self.robots}
            self.summary_result = self.summary.build(
                self.t, reason, {"failed_robots": self._left_out(), "events": self.events}, stuck
            )
        return self.summary_result

    def _event(self, t: float, robot: str, what: str) -> None:
        """Log and keep an event of ``robot`` ('' for one of the run's, e.g. an obstacle's)."""
        log.warning("t=%.2f s%s: %s", t, f" robot {robot}" if robot else "", what)
        self.events.append({"t": round(t, 3), "robot": robot, "event": what})
        for listener in self.event_listeners:
            listener(t, robot, what)

    def _rejoin(self, t: float) -> None:
        """Robots whose link came back rejoin; where the camera sees them, once it saw that each link
        reaches the same robot (:class:`~bridge.links.RejoinCheck`), else the link is let go."""
        for rid, attempts in self.links.retry_due(t):
            if self.platform.has_camera and self.platform.poses_from != "recording":  # a camera that sees it now
                self._checks[rid] = RejoinCheck(rid, self.platform.ports.get(rid), t, attempts)
                self._event(t, rid, f"link back after {attempts} attempt(s); {TURNING}")
            else:  # on odometry its encoders were checked (LinkSupervisor.same_robot): no proof, no camera
                odometry = self.platform.poses_from == "odometry"
                plausible = "; its encoders read what it can have driven" if odometry else ""
                if odometry and rid in self.links.unstopped:  # its stop was lost: the encoders prove nothing
                    plausible += f" (no camera to confirm it: were it another robot, robot {rid} {MAY_BE_MOVING})"
                self._admit(t, rid, f"link back after {attempts} attempt(s){plausible}")
        for rid, check in list(self._checks.items()):
            same = self.links.conclude(check, t)
            if same is not None:
                del self._checks[rid]
            if same:
                self._admit(t, rid, f"its marker turned {check.peak:.2f} rad and back: the same robot")

    def _admit(self, t: float, rid: str, why: str) -> None:
        """Robot ``rid`` rejoins at ``t`` (s), like a newcomer: the lowest priority, a fresh agent."""
        priority = max(self.priorities.values()) + 1
        self.links.unstopped.discard(rid)  # its reconnect sent it a stop
        self.priorities[rid] = priority
        self.agents[rid] = self._agent(rid, priority)
        self._event(t, rid, f"{why}; rejoining with priority {priority}")

    def _step(self, t: float, deadline: float) -> None:
        """One control step at nominal time ``t`` (s); waits for the links until ``deadline`` (s, run's clock)."""
        self._rejoin(t)
        self._collect(None)
        poses = self.platform.poses()
        now = self.platform.now()
        if not self._camera_ended and self.platform.camera_ended():
            self._camera_ended = True
            self._event(t, "", "the camera's recording has no more frames: no robot is seen from now on")
        obstacles = self._obstacles(t)
        nodes = self.formation.active_nodes(t)
        active = [rid for rid, robot in self.robots.items() if t >= robot.start_time]
        standing = self._standing()
        seen = [rid for rid in active if rid not in standing and rid in poses]
        claims = [self.agents[rid].claim(poses[rid].x, poses[rid].y, nodes) for rid in seen]
        self._near = _Neighbours(poses, self.robots, self.priorities, self._reach())
        truth = self.platform.truth()
        rows = []
        for rid in active:
            self.summary.robot(rid, self.robots[rid].start_time)
            if rid in self.failed:
                row = {"t": t, "robot": rid, "mode": "stopped", "safety": f"link failed: {self.failed[rid]}"}
                where = poses.get(rid)
                if where is not None:  # where the camera sees it: it may be moving yet (a pulled cable)
                    row.update(x=where.x, y=where.y, theta=where.theta)
                rows.append(_with_truth(row, truth, rid))
                continue
            if rid in self._checks:
                rows.append(self._check_turn(rid, t, now, poses, truth))
                continue
            rows.append(self._control(rid, t, now, poses, nodes, claims, truth))
        self._collect(deadline)
        for flight in itertools.chain.from_iterable(self._flights.values()):
            flight.row = None  # written below, without the answer
        for row in rows:
            row["t_actual"] = self.t_actual
        positions = truth if truth is not None else poses
        really = self.platform.obstacle_truth()
        self.summary.record_clearances(
            {rid: (positions[rid].x, positions[rid].y) for rid in active if rid in positions},
            obstacles if really is None else really,
            self.params.robot_radius,
            "truth" if truth is not None else self.platform.poses_from,
        )
        self.summary.steps += 1
        self.summary.record_rows(rows, self.config.control_period)
        self._watch(t, rows)
        self.run_log.write_step(rows)

    def _reach(self) -> float:
        """m: how far from a robot another robot can matter to its agent (perception range, measured
        to the other's surface) or to the safety check (bodies within ``min_gap``), with 1 cm to spare."""
        perceived = self.params.perception_range + self.params.robot_radius
        return max(perceived, 2 * self.safety.body_radius + self.config.safety.min_gap) + 0.01

    def _obstacles(self, t: float) -> list[Circle]:
        """The obstacles where the platform says they are now, for this step's safety and agents (the
        agents avoid moving ones swept: :mod:`bridge.control.moving`); an event when a tracked one's
        place goes stale (older than ``safety.max_pose_age``: kept at its last place) or comes back."""
        obstacles, ages = self.platform.obstacle_places()
        self.safety.obstacles = obstacles
        self._avoided = [swept(o, self.params.reaction_time) for o in obstacles]
        for key, age in ages.items():
            stale = age > self.config.safety.max_pose_age
            if stale != (key in self._stale_obstacles):
                self._stale_obstacles ^= {key}
                what = "not seen by the camera: kept at its last place" if stale else "seen by the camera again"
                self._event(t, "", f"{key} {what}")  # no robot's event
        return obstacles

    def _watch(self, t: float, rows: list[dict[str, Any]]) -> None:
        """Report robots that stop making progress toward their node, or keep switching (:mod:`bridge.watch`)."""
        for row in rows:
            rid = row["robot"]
            node, d = row.get("node"), row.get("d", math.nan)
            for what in self.watch.step(rid, t, node, d, row["mode"], row.get("obstacle") or ""):
                self._event(t, rid, what)

    def _decide(
        self, rid: str, poses: dict[str, Pose], nodes: dict[int, TargetState], claims: list[Any]
    ) -> AgentOutput | None:
        """The agent's output for a robot that is seen (None when it is not)."""
        pose = poses.get(rid)
        if pose is None:
            return None
        failed = self._standing()
        if self._near is not None and not failed:
            others = self._near.perceived(rid)  # each as every agent perceives it (its link is up)
        else:
            wide = self.params.robot_radius + 2 * self.params.delta
            bodies = self._near.bodies if self._near is not None else {}
            others = [
                # a robot whose link failed is still there, maybe still moving at its last speed:
                # everyone yields to it, and keeps 2 delta more room from it
                PerceivedRobot(o, p.x, p.y, 0, wide)
                if o in failed
                else bodies.get(o) or PerceivedRobot(o, p.x, p.y, self.priorities[o])
                for o, p in self._others(rid, poses)
            ]
        agent = self.agents[rid]
        out = agent.step((pose.x, pose.y, pose.theta), nodes, self._avoided, others, claims)
        self.summary.robots[rid].switches = agent.switches
        return out

    def _others(self, rid: str, poses: dict[str, Pose]) -> list[tuple[str, Pose]]:
        """The other robots of the run near robot ``rid`` (all within :meth:`_reach`, in the poses'
        order): the agents perceive nothing farther, the safety check stops for nothing farther."""
        if self._near is None:
            return [(o, p) for o, p in poses.items() if o != rid and o in self.robots]
        return self._near.around(rid)

    def _control(
        self,
        rid: str,
        t: float,
        now: float,
        poses: dict[str, Pose],
        nodes: dict[int, TargetState],
        claims: list[Any],
        truth: dict[str, Pose] | None,
    ) -> dict[str, Any]:
        out = self._decide(rid, poses, nodes, claims)
        period = self.config.control_period
        v, omega = (out.v, out.omega) if out is not None else (0.0, 0.0)
        decision = self.safety.decide(rid, poses.get(rid), now, v, omega, self._touching(rid, poses), period)
        fields: dict[str, Any] = {"mode": "stopped", "safety": decision.reason}
        v = omega = 0.0
        if out is not None:
            fields.update(node=out.node, node_x=out.node_x, node_y=out.node_y, d=out.d, V=out.lyapunov)
            if not decision.reason:
                fields.update(mode=out.mode, obstacle=out.obstacle, cycle=out.cycle)  # cycle: not a CSV column
            if not decision.stopped:  # as commanded, or (safety) turning in place: logged as stopped
                v, omega = decision.v, decision.omega
        row = {"t": t, "robot": rid, "v": v, "omega": omega, **fields}
        return self._command(rid, t, v, omega, poses, truth, row)

    def _touching(self, rid: str, poses: dict[str, Pose]) -> list[tuple[float, float]]:
        """The places (m) of the other robots near enough to robot ``rid`` for its safety check. A
        robot out of the formation (:meth:`_standing`) is not a body to freeze next to: it may be
        moving, so freezing in its way cannot help; the controller flees it instead (everyone yields to it)."""
        failed = self._standing()
        pose = poses.get(rid)
        touch = 2 * self.safety.body_radius + self.config.safety.min_gap + 0.01  # m: nothing farther can touch
        x, y = (pose.x, pose.y) if pose is not None and math.isfinite(pose.x + pose.y) else (math.nan, math.nan)
        if self._near is not None and not failed:
            return self._near.places_around(rid, x, y, touch)
        return [
            (p.x, p.y)
            for o, p in self._others(rid, poses)
            if o not in failed and (x != x or (x - touch <= p.x <= x + touch and y - touch <= p.y <= y + touch))
        ]

    def _check_turn(
        self, rid: str, t: float, now: float, poses: dict[str, Pose], truth: dict[str, Pose] | None
    ) -> dict[str, Any]:
        """The row of a robot whose reopened link is being checked (:class:`~bridge.links.RejoinCheck`):
        turned on the spot, then held still, within what the safety allows; not controlled."""
        check = self._checks[rid]
        pose = poses.get(rid)
        decision = self.safety.decide(
            rid, pose, now, 0.0, check.omega(t), self._touching(rid, poses), self.config.control_period
        )
        check.see(t, pose, not decision.stopped)
        omega = 0.0 if decision.stopped else decision.omega
        row = {
            "t": t,
            "robot": rid,
            "v": 0.0,
            "omega": omega,
            "mode": "stopped",
            "safety": decision.reason or self.links.waiting(rid),
        }
        return self._command(rid, t, 0.0, omega, poses, truth, row)

    def _command(
        self,
        rid: str,
        t: float,
        v: float,
        omega: float,
        poses: dict[str, Pose],
        truth: dict[str, Pose] | None,
        row: dict[str, Any],
    ) -> dict[str, Any]:
        """Send robot ``rid`` (``v`` m/s, ``omega`` rad/s) unless its link is too far behind; its ``row``
        with its pose (seen and true)."""
        if rid in poses:
            row.update(x=poses[rid].x, y=poses[rid].y, theta=poses[rid].theta)
        row = _with_truth(row, truth, rid)
        queued = self._flights.get(rid, [])
        if len(queued) >= EXCHANGES_PER_LINK:  # the link is that far behind: nothing more until it answers
            waited = self.platform.now() - queued[0].since
            busy = f"link busy ({waited * 1000:.0f} ms): not sent"
            row.update(v=math.nan, omega=math.nan, safety=row["safety"] or busy)
            return row
        self._send(rid, t, v, omega, row)
        return row

    def _send(self, rid: str, t: float, v: float, omega: float, row: dict[str, Any]) -> None:
        """Hand the robot's set-point and the readings due to its link; take the answer in if it is there."""
        limits = self.config.safety
        battery = t >= self._next_battery.get(rid, 0.0)
        speed = t >= self._next_speed.get(rid, 0.0)
        if speed:
            self._next_speed[rid] = t + limits.speed_check_period
        since = self.platform.now()
        job = functools.partial(_exchange, self.platform, rid, v, omega, battery, speed, since)
        flight = _Flight(t, since, self.platform.submit(rid, job), row)
        if flight.pending.done():
            self._land(rid, flight)
        else:
            self._flights.setdefault(rid, []).append(flight)

    def _collect(self, deadline: float | None) -> None:
        """Take in the exchanges that have ended (waiting for them up to ``deadline`` s); fail those that lag."""
        if deadline is not None and self._flights:
            pendings = [f.pending for f in itertools.chain.from_iterable(self._flights.values())]
            self.platform.wait_for(pendings, deadline)
        for rid in list(self._flights):
            self._collect_robot(rid)

    def _collect_robot(self, rid: str) -> None:
        """Take in the robot's exchanges that have ended, in order; count and fail the oldest if it lags."""
        queued = self._flights[rid]
        while queued and queued[0].pending.done():
            self._land(rid, queued.pop(0))
            if rid in self.failed:  # the exchanges behind it are void: their robot has left
                _void(queued, self.failed[rid])
        if queued:
            period, limit = self.config.control_period, self.config.safety.max_link_lag
            now = self.platform.now()
            for flight in queued:
                if now - flight.since > period and not flight.late:
                    flight.late = True
                    self.summary.overruns["link"] += 1
            lag = now - queued[0].since
            if lag > limit:
                error = LinkTimeout(f"robot {rid}: no answer for {lag * 1000:.0f} ms (more than max_link_lag)")
                self.links.fail(rid, self.t, error)
                _void(queued, self.failed[rid])
        if not queued:
            del self._flights[rid]

    def _land(self, rid: str, flight: _Flight) -> None:
        """Take a finished exchange into the run: the row's wheels, the safety readings, the link's health."""
        result = flight.pending.result()  # the job catches link errors: anything raised here is a bug
        row = flight.row
        if result.raw is None:
            assert result.error is not None
            self.links.fail(rid, self.t, result.error)
            _mark_failed(row, self.failed[rid])
            return
        if row is not None:
            row.update(left=result.raw.left, right=result.raw.right)
        self._monitor(rid, flight.t, result)
        if result.error is not None:
            self.links.fail(rid, self.t, result.error)
            return
        if result.lag > self.config.control_period and not flight.late:
            self.summary.overruns["link"] += 1
        if result.lag > self.config.safety.max_link_lag:
            lagging = LinkTimeout(f"robot {rid}: link lags {result.lag * 1000:.0f} ms behind the control loop")
            self.links.fail(rid, self.t, lagging)

    def _monitor(self, rid: str, t: float, result: _Exchange) -> None:
        """Battery and blocked-motor checks on the readings of an exchange sent at ``t`` (s)."""
        if result.voltage is not None:
            before = self.safety.latched(rid)
            if self.safety.record_battery(rid, result.voltage) and not before:
                self._event(self.t, rid, self.safety.latched(rid))
            suspect = self.safety.battery_suspect(rid)
            self._next_battery[rid] = t + (self.config.control_period if suspect else self.config.safety.battery_period)
        if result.speeds is not None:
            before = self.safety.latched(rid)
            if self.safety.record_speed(rid, t, *result.speeds) and not before:
                self._event(self.t, rid, self.safety.latched(rid))

    def _stop_all(self) -> None:
        stopped = self.platform.stop_all()
        truth = self.platform.truth()
        left_out = self._left_out()
        rows = []
        for rid, robot in self.robots.items():
            if self.t < robot.start_time:
                continue
            row: dict[str, Any] = {"t": self.t, "t_actual": self.t_actual, "robot": rid, "mode": "stopped"}
            row.update(v=0.0, omega=0.0, d=math.nan)
            if stopped.get(rid):
                row.update(left=0, right=0)
            if rid in left_out:  # not in the formation: its last row says why (a pulled cable: it may be moving)
                row["safety"] = f"link failed: {left_out[rid]}" if rid in self.failed else left_out[rid]
            rows.append(_with_truth(row, truth, rid))
        try:
            self.run_log.write_step(rows)
        except OSError as error:  # a full disk: the robots are stopped all the same
            log.error("the last rows (robots stopped) could not be written: %s", error)


class _Neighbours:
    """The robots of a run where the poses put them, for finding those near one robot (:class:`Grid`),
    and each as the agents perceive it while its link is up (one object a step for all the agents)."""

    def __init__(
        self, poses: dict[str, Pose], robots: dict[str, Any], priorities: dict[str, int], reach: float
    ) -> None:
        self.items = [(o, p) for o, p in poses.items() if o in robots]
        self.poses = poses
        self.reach = reach
        self.grid = Grid([(p.x, p.y) for _, p in self.items], reach)
        self._perceived = [PerceivedRobot(o, p.x, p.y, priorities[o]) for o, p in self.items]
        self.bodies = {body.robot_id: body for body in self._perceived}
        self._index = {o: i for i, (o, _) in enumerate(self.items)}
        self._xs = [p.x for _, p in self.items]
        self._ys = [p.y for _, p in self.items]
        self._around: dict[str, list[int]] = {}
        self._items_around: dict[str, list[tuple[str, Pose]]] = {}

    def around(self, rid: str) -> list[tuple[str, Pose]]:
        """(id, pose) of the other robots within ``reach`` (m) of robot ``rid`` in x and in y, in the
        poses' order (a pose that is not finite is near everything); all of them when ``rid`` has no pose."""
        found = self._items_around.get(rid)
        if found is None:
            items = self.items
            found = self._items_around[rid] = [items[i] for i in self._near(rid)]
        return found

    def perceived(self, rid: str) -> list[PerceivedRobot]:
        """The robots :meth:`around` robot ``rid``, each as :attr:`bodies` has it."""
        bodies = self._perceived
        return [bodies[i] for i in self._near(rid)]

    def places_around(self, rid: str, x: float, y: float, span: float) -> list[tuple[float, float]]:
        """(x, y) (m) of the robots :meth:`around` robot ``rid`` that lie within ``span`` (m) of
        (``x``, ``y``) in x and in y (all of them when ``x`` is NaN)."""
        xs, ys = self._xs, self._ys
        near = self._near(rid)
        if x != x:
            return [(xs[i], ys[i]) for i in near]
        low_x, high_x, low_y, high_y = x - span, x + span, y - span, y + span
        return [(xs[i], ys[i]) for i in near if low_x <= xs[i] <= high_x and low_y <= ys[i] <= high_y]

    def _near(self, rid: str) -> list[int]:
        """The indices in :attr:`items` of the robots :meth:`around` robot ``rid`` (found once a step)."""
        found = self._around.get(rid)
        if found is None:
            pose, me = self.poses.get(rid), self._index.get(rid)
            if pose is None:
                found = [i for i in range(len(self.items)) if i != me]
            else:
                found = [i for i in self.grid.within(pose.x, pose.y) if i != me]
            self._around[rid] = found
        return found


def _mark_failed(row: dict[str, Any] | None, why: str) -> None:
    """A row not yet written (not None) of a robot whose link failed: stopped, and why."""
    if row is not None:
        row.update(v=0.0, omega=0.0, mode="stopped", safety=f"link failed: {why}")


def _void(flights: list[_Flight], why: str) -> None:
    """Drop a failed robot's exchanges: those not started are never sent, their rows say why."""
    for flight in flights:
        flight.pending.cancel()
        _mark_failed(flight.row, why)
    flights.clear()


def _with_truth(row: dict[str, Any], truth: dict[str, Pose] | None, rid: str) -> dict[str, Any]:
    """``row`` with the robot's ground-truth pose, where the platform knows it."""
    if truth is not None and rid in truth:
        pose = truth[rid]
        row.update(x_true=pose.x, y_true=pose.y, theta_true=pose.theta)
    return row
