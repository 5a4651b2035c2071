"""The control loop: poses in, one agent per robot, (v, ω) out through each robot's driver.

Every period T_e: get the poses, let every agent broadcast its claim, run every
agent on the same claims (a synchronous radio round), send each robot's
(v, ω) through its own :class:`khepera.Khepera3`, log one row per robot. Each
link has its own byte-time budget in a period (links run in parallel); a period
whose computation or whose traffic on any link overruns T_e is counted and
reported, never silently stretched.

The safety supervisor (:mod:`bridge.safety`) overrides the controller: stale
poses, leaving the arena, bodies about to touch, a low battery or a blocked
motor stop that robot, with the reason in the log's ``safety`` column. A robot
whose link fails (timeouts, garbage, disconnect) leaves the formation, its node
released for the others; its link is reopened with exponential backoff and,
when it answers again, it rejoins with the lowest priority, like the paper's
fourth robot. On any exit (end of run, Ctrl-C, SIGTERM, error) every reachable
robot gets a stop command and a last log row with mode ``stopped`` and zero
wheels.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import Any

from khepera import Khepera3, KheperaError, LinkTimeout
from khepera.clock import Clock, LinkClock

from .config import Config
from .control.agent import PerceivedRobot, RobotAgent
from .control.formation import Formation
from .control.params import ControllerParams
from .poses import PoseSource
from .runlog import RunLog, SummaryBuilder
from .safety import SafetySupervisor

log = logging.getLogger(__name__)


class RunInterrupted(Exception):
    """Raised inside the loop by a signal handler (SIGINT, SIGTERM); carries the reason."""


RECONNECT_BACKOFF = (0.5, 1.0, 2.0, 4.0, 5.0)
"""Seconds between attempts to reopen a failed link (the last one repeats)."""


class Runtime:
    """Runs the formation on a set of robots.

    Args:
        config: the validated configuration.
        drivers: robot id → open driver.
        poses: where poses come from.
        clock: the clock periods are timed on (virtual in mock mode).
        run_log: where the rows go.
        advance: in mock mode, moves the world to a given time (s); None on hardware.
        truth: in mock mode, the ground-truth poses for clearances; None on hardware.
        speed_scale: F ≤ 1 scales v_max and the trajectory's speed (slow first runs).
        reconnect: opens a fresh driver for a robot id (raises KheperaError while it cannot); the
            runtime checks that it answers promptly before the robot rejoins.
    """

    def __init__(
        self,
        config: Config,
        drivers: dict[str, Khepera3],
        poses: PoseSource,
        clock: Clock,
        *,
        run_log: RunLog,
        advance: Callable[[float], None] | None = None,
        truth: Callable[[], dict[str, tuple[float, float, float]]] | None = None,
        speed_scale: float = 1.0,
        reconnect: Callable[[str], Khepera3] | None = None,
    ) -> None:
        if not 0 < speed_scale <= 1:
            raise ValueError(f"speed scale must be in (0, 1], got {speed_scale!r}")
        self.config = config
        self.drivers = drivers
        self.pose_source = poses
        self.clock = clock
        self.run_log = run_log
        self.advance = advance
        self.truth = truth
        self.reconnect = reconnect
        self.formation = Formation(config.formation.trajectory.scaled(speed_scale), config.formation.nodes)
        params = config.controller
        self.params = ControllerParams(**{**params.__dict__, "v_max": params.v_max * speed_scale})
        self.robots = {r.robot_id: r for r in config.robots}
        self.priorities = {r.robot_id: r.priority for r in config.robots}
        self.agents = {r.robot_id: self._agent(r.robot_id, r.priority) for r in config.robots}
        self.failed: dict[str, str] = {}
        self._retry: dict[str, tuple[float, int]] = {}
        self.events: list[dict[str, Any]] = []
        self.summary = SummaryBuilder()
        self.obstacles = list(config.obstacles)
        self.safety = SafetySupervisor(config.safety, config.arena, self.params.robot_radius, self.obstacles)
        self._next_battery: dict[str, float] = {}
        self._next_speed: dict[str, float] = {}
        self.t = 0.0
        self._start = 0.0

    def _agent(self, robot_id: str, priority: int) -> RobotAgent:
        return RobotAgent(
            robot_id,
            priority,
            self.params,
            wheel_max=self.drivers[robot_id].profile.max_wheel_speed,
            period=self.config.control_period,
            assignment=self.config.assignment,
            geometry=self.config.geometry,
        )

    def run(self, duration: float) -> dict[str, Any]:
        """Run for ``duration`` seconds (or until interrupted); return the summary."""
        period = self.config.control_period
        self._start = start = self.clock.now()
        reason = "duration reached"
        step = 0
        try:
            while step * period <= duration + 1e-9:
                self.t = step * period
                if self.advance is not None:
                    self.advance(start + self.t)
                else:
                    lateness = self.clock.now() - (start + self.t)
                    if lateness > period:
                        self.summary.overruns["compute"] += 1
                    elif lateness < 0:
                        self.clock.sleep(-lateness)
                self._step(self.t)
                step += 1
        except (KeyboardInterrupt, RunInterrupted) as interruption:
            reason = str(interruption) or "interrupted (SIGINT)"
        except Exception as error:
            reason = f"error: {type(error).__name__}: {error}"
            raise
        finally:
            self._stop_all()
            self.summary_result = self.summary.build(
                self.t, reason, {"failed_robots": self.failed, "events": self.events}
            )
        return self.summary_result

    def _event(self, t: float, robot: str, what: str) -> None:
        log.warning("t=%.2f s robot %s: %s", t, robot, what)
        self.events.append({"t": round(t, 3), "robot": robot, "event": what})

    def _step(self, t: float) -> None:
        self._retry_failed(t)
        poses = self.pose_source.poses(t)
        stamps = self.pose_source.capture_times()
        now = self.clock.now() if self.advance is None else self._start + t
        nodes = self.formation.active_nodes(t)
        active = [rid for rid, robot in self.robots.items() if t >= robot.start_time]
        working = [rid for rid in active if rid not in self.failed]
        seen = [rid for rid in working if rid in poses]
        claims = [self.agents[rid].claim(poses[rid][0], poses[rid][1], nodes) for rid in seen]
        truth = self.truth() if self.truth is not None else None
        rows = []
        for rid in active:
            self.summary.robot(rid, self.robots[rid].start_time)
            if rid in self.failed:
                row = {"t": t, "robot": rid, "mode": "stopped", "safety": f"link failed: {self.failed[rid]}"}
                if truth is not None and rid in truth:
                    row.update(x_true=truth[rid][0], y_true=truth[rid][1], theta_true=truth[rid][2])
                rows.append(row)
                continue
            rows.append(self._control(rid, t, now, poses, stamps, nodes, claims, truth))
        for driver in self.drivers.values():
            if isinstance(driver.clock, LinkClock) and driver.clock.overrun() > self.config.control_period:
                self.summary.overruns["link"] += 1
        positions = truth if truth is not None else poses
        self.summary.record_clearances(
            {rid: positions[rid][:2] for rid in active if rid in positions},
            self.obstacles,
            self.params.robot_radius,
        )
        self.summary.steps += 1
        self.run_log.write_step(rows)

    def _control(self, rid, t, now, poses, stamps, nodes, claims, truth) -> dict[str, Any]:
        pose = poses.get(rid)
        agent = self.agents[rid]
        out = None
        if pose is not None:
            others = [
                # a robot whose link failed is still there, maybe still moving at its last speed:
                # everyone yields to it, and keeps 2 delta more room from it
                PerceivedRobot(o, poses[o][0], poses[o][1], 0, self.params.robot_radius + 2 * self.params.delta)
                if o in self.failed
                else PerceivedRobot(o, poses[o][0], poses[o][1], self.priorities[o])
                for o in poses
                if o != rid and o in self.robots
            ]
            out = agent.step(pose, nodes, self.obstacles, others, claims)
            self.summary.robots[rid].switches = agent.switches
            self.summary.record_error(rid, t, out.d)
        age = now - stamps[rid] if rid in stamps else float("inf")
        # a robot whose link failed is not a body to freeze next to: it may be moving, so freezing
        # in its way cannot help; the controller flees it instead (everyone yields to it)
        others_xy = [poses[o][:2] for o in poses if o != rid and o in self.robots and o not in self.failed]
        reason = self.safety.check(rid, pose, age, out.v if out else 0.0, others_xy, self.config.control_period)
        fields: dict[str, Any] = {"mode": "stopped", "safety": reason}
        v = omega = 0.0
        if out is not None:
            fields.update(node=out.node, node_x=out.node_x, node_y=out.node_y, d=out.d, V=out.lyapunov)
            if not reason:
                fields.update(mode=out.mode, obstacle=out.obstacle)
                v, omega = out.v, out.omega
        started = self.clock.now()
        row = self._send(rid, t, pose, v, omega, fields, truth)
        if rid not in self.failed:
            self._monitor(rid, t)
        if rid not in self.failed:
            driver_clock = self.drivers[rid].clock
            lag = driver_clock.overrun() if isinstance(driver_clock, LinkClock) else self.clock.now() - started
            if lag > self.config.safety.max_link_lag:
                self._fail(rid, t, LinkTimeout(f"robot {rid}: link lags {lag * 1000:.0f} ms behind the control loop"))
        return row

    def _monitor(self, rid: str, t: float) -> None:
        """Battery and blocked-motor checks, at their own periods, on the robot's own link."""
        limits = self.config.safety
        driver = self.drivers[rid]
        try:
            if t >= self._next_battery.get(rid, 0.0):
                before = self.safety.latched(rid)
                if self.safety.record_battery(rid, driver.battery_reading("voltage")) and not before:
                    self._event(t, rid, self.safety.latched(rid))
                suspect = self.safety.battery_suspect(rid)
                self._next_battery[rid] = t + (self.config.control_period if suspect else limits.battery_period)
            if t >= self._next_speed.get(rid, 0.0):
                self._next_speed[rid] = t + limits.speed_check_period
                before = self.safety.latched(rid)
                if self.safety.record_speed(rid, t, driver.setpoint, driver.read_speed()) and not before:
                    self._event(t, rid, self.safety.latched(rid))
        except KheperaError as error:
            self._fail(rid, t, error)

    def _send(
        self,
        rid: str,
        t: float,
        pose: tuple[float, float, float] | None,
        v: float,
        omega: float,
        fields: dict[str, Any],
        truth: dict[str, tuple[float, float, float]] | None,
    ) -> dict[str, Any]:
        driver = self.drivers[rid]
        try:
            raw = driver.set_velocity(v, omega)
        except KheperaError as error:
            self._fail(rid, t, error)
            raw, v, omega = None, 0.0, 0.0
            fields = {**fields, "mode": "stopped", "safety": f"link failed: {error}"}
        row = {"t": t, "robot": rid, "v": v, "omega": omega, **fields}
        if pose is not None:
            row.update(x=pose[0], y=pose[1], theta=pose[2])
        if raw is not None:
            row.update(left=raw.left, right=raw.right)
        if truth is not None and rid in truth:
            row.update(x_true=truth[rid][0], y_true=truth[rid][1], theta_true=truth[rid][2])
        return row

    def _fail(self, rid: str, t: float, error: Exception) -> None:
        """A robot's link failed: it leaves the formation and its link is retried with backoff."""
        if rid in self.failed:
            return
        self.failed[rid] = str(error)
        self._event(t, rid, f"link failed, leaving the formation: {error}")
        self._try_stop(rid)
        self.drivers[rid].close(stop=False)
        self._retry[rid] = (t + RECONNECT_BACKOFF[0], 0)

    def _retry_failed(self, t: float) -> None:
        if self.reconnect is None:
            return
        for rid, (due, attempt) in list(self._retry.items()):
            if t < due:
                continue
            try:
                driver = self.reconnect(rid)
                try:  # prompt answers to B (the firmware profile the agent needs) and a stop: the link is back
                    started = driver.clock.now()
                    driver.profile  # noqa: B018
                    driver.stop()
                    lag = driver.clock.now() - started
                    if lag > self.config.safety.max_link_lag:
                        raise LinkTimeout(f"robot {rid}: link answers but lags {lag * 1000:.0f} ms")
                except KheperaError:
                    driver.close(stop=False)
                    raise
            except KheperaError as error:
                backoff = RECONNECT_BACKOFF[min(attempt + 1, len(RECONNECT_BACKOFF) - 1)]
                self._retry[rid] = (t + backoff, attempt + 1)
                log.info("robot %s: reconnect attempt %d failed (%s); next in %.1f s", rid, attempt + 1, error, backoff)
                continue
            del self._retry[rid], self.failed[rid]
            self.drivers[rid] = driver
            priority = max(self.priorities.values()) + 1  # rejoins like a newcomer
            self.priorities[rid] = priority
            self.agents[rid] = self._agent(rid, priority)
            self._event(t, rid, f"link back after {attempt + 1} attempt(s); rejoining with priority {priority}")

    def _try_stop(self, rid: str) -> bool:
        try:
            self.drivers[rid].stop()
            return True
        except KheperaError as error:
            log.error("robot %s: could not send stop: %s", rid, error)
            return False

    def _stop_all(self) -> None:
        rows = []
        truth = self.truth() if self.truth is not None else None
        for rid, robot in self.robots.items():
            stopped = rid not in self.failed and self._try_stop(rid)
            if self.t < robot.start_time:
                continue
            row: dict[str, Any] = {"t": self.t, "robot": rid, "mode": "stopped", "v": 0.0, "omega": 0.0, "d": math.nan}
            if stopped:
                row.update(left=0, right=0)
            if truth is not None and rid in truth:
                row.update(x_true=truth[rid][0], y_true=truth[rid][1], theta_true=truth[rid][2])
            rows.append(row)
        self.run_log.write_step(rows)
