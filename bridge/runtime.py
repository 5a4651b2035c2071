"""The control loop: poses in, one agent per robot, (v, ω) out through each robot's driver.

Every period T_e: get the poses, let every agent broadcast its claim, run every
agent on the same claims (a synchronous radio round), send each robot's
(v, ω) through its own :class:`khepera.Khepera3`, log one row per robot. Each
link has its own byte-time budget in a period (links run in parallel); a period
whose computation or whose traffic on any link overruns T_e is counted and
reported, never silently stretched.

A robot the pose source does not see is stopped; a robot whose link fails is
stopped (best effort) and leaves the formation, its node released for the
others. On any exit (end of run, Ctrl-C, SIGTERM, error) every reachable robot
gets a stop command and a last log row with mode ``stopped`` and zero wheels.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import Any

from khepera import Khepera3, KheperaError
from khepera.clock import Clock, LinkClock

from .agent import PerceivedRobot, RobotAgent
from .avoidance import Circle
from .config import Config
from .formation import Formation
from .params import ControllerParams
from .poses import PoseSource
from .runlog import RunLog, SummaryBuilder

log = logging.getLogger(__name__)


class RunInterrupted(Exception):
    """Raised inside the loop by a signal handler (SIGINT, SIGTERM); carries the reason."""


class Runtime:
    """Runs the formation on a set of robots.

    Args:
        config: the validated configuration.
        drivers: robot id → open driver.
        poses: where poses come from.
        clock: the clock periods are timed on (virtual in mock mode).
        advance: in mock mode, moves the world to a given time (s); None on hardware.
        truth: in mock mode, the ground-truth poses for clearances; None on hardware.
        run_log: where the rows go.
        speed_scale: F ≤ 1 scales v_max and the trajectory's speed (slow first runs).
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
        self.formation = Formation(config.formation.trajectory.scaled(speed_scale), config.formation.nodes)
        params = config.controller
        self.params = ControllerParams(**{**params.__dict__, "v_max": params.v_max * speed_scale})
        self.agents = {
            r.robot_id: RobotAgent(
                r.robot_id,
                r.priority,
                self.params,
                wheel_max=drivers[r.robot_id].profile.max_wheel_speed,
                period=config.control_period,
                assignment=config.assignment,
                geometry=config.geometry,
            )
            for r in config.robots
        }
        self.robots = {r.robot_id: r for r in config.robots}
        self.failed: dict[str, str] = {}
        self.summary = SummaryBuilder()
        self.obstacles = [Circle(f"obstacle {i}", o.x, o.y, o.radius) for i, o in enumerate(config.obstacles)]
        self.t = 0.0

    def run(self, duration: float) -> dict[str, Any]:
        """Run for ``duration`` seconds (or until interrupted); return the summary."""
        period = self.config.control_period
        start = self.clock.now()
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
            self.summary_result = self.summary.build(self.t, reason, {"failed_robots": self.failed})
        return self.summary_result

    def _step(self, t: float) -> None:
        poses = self.pose_source.poses(t)
        nodes = self.formation.active_nodes(t)
        active = [rid for rid, robot in self.robots.items() if t >= robot.start_time and rid not in self.failed]
        seen = [rid for rid in active if rid in poses]
        claims = [self.agents[rid].claim(poses[rid][0], poses[rid][1], nodes) for rid in seen]
        truth = self.truth() if self.truth is not None else None
        rows = []
        for rid in active:
            stats = self.summary.robot(rid, self.robots[rid].start_time)
            agent = self.agents[rid]
            if rid not in poses:
                rows.append(self._send(rid, t, None, 0.0, 0.0, {"mode": "stopped"}, truth))
                continue
            others = [
                PerceivedRobot(o, poses[o][0], poses[o][1], self.robots[o].priority)
                for o in poses
                if o != rid and o in self.robots
            ]
            out = agent.step(poses[rid], nodes, self.obstacles, others, claims)
            stats.switches = agent.switches
            fields = {
                "mode": out.mode,
                "node": out.node,
                "node_x": out.node_x,
                "node_y": out.node_y,
                "obstacle": out.obstacle,
                "d": out.d,
                "V": out.lyapunov,
            }
            rows.append(self._send(rid, t, poses[rid], out.v, out.omega, fields, truth))
            self.summary.record_error(rid, t, out.d)
        for driver in self.drivers.values():
            if isinstance(driver.clock, LinkClock) and driver.clock.overrun() > self.config.control_period:
                self.summary.overruns["link"] += 1
        positions = truth if truth is not None else poses
        self.summary.record_clearances(
            {rid: positions[rid][:2] for rid in active if rid in positions},
            [(o.x, o.y, o.radius) for o in self.obstacles],
            self.params.robot_radius,
        )
        self.summary.steps += 1
        self.run_log.write_step(rows)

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
            log.error("robot %s: link failed, leaving the formation: %s", rid, error)
            self.failed[rid] = str(error)
            self._try_stop(rid)
            raw, fields, v, omega = None, {"mode": "stopped"}, 0.0, 0.0
        row = {"t": t, "robot": rid, "v": v, "omega": omega, **fields}
        if pose is not None:
            row.update(x=pose[0], y=pose[1], theta=pose[2])
        if raw is not None:
            row.update(left=raw.left, right=raw.right)
        if truth is not None and rid in truth:
            row.update(x_true=truth[rid][0], y_true=truth[rid][1], theta_true=truth[rid][2])
        return row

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
            stopped = self._try_stop(rid)
            if self.t < robot.start_time:
                continue
            row: dict[str, Any] = {"t": self.t, "robot": rid, "mode": "stopped", "v": 0.0, "omega": 0.0, "d": math.nan}
            if stopped:
                row.update(left=0, right=0)
            if truth is not None and rid in truth:
                row.update(x_true=truth[rid][0], y_true=truth[rid][1], theta_true=truth[rid][2])
            rows.append(row)
        self.run_log.write_step(rows)
