"""One robot's onboard-equivalent controller: the paper's Fig. 2 architecture.

A :class:`RobotAgent` sees only what a robot would see: its own pose, the main
target and the formation's nodes, the obstacles it perceives (static ones and,
beyond the paper, the other robots as moving circles), and the claims the other
agents broadcast. Each period it broadcasts its own :class:`Claim`, then
:meth:`step` runs the assignment, the hierarchical set-point selection
(attraction or limit-cycle avoidance), and the one control law.

ω_S is set to zero on every discrete change (controller switch, obstacle
change, phase change, node change), where θ_S jumps (notes §5.2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from khepera.units import DEFAULT_GEOMETRY, Geometry

from .assignment import Claim, OptimalAssigner, greedy_assignment, sorted_distances
from .attraction import attraction_setpoint
from .avoidance import (
    Avoidance,
    Circle,
    avoidance_setpoint,
    find_latched,
    hard_override,
    influence_radius,
    merge_overlapping,
    select_obstacle,
)
from .control_law import control
from .formation import TargetState
from .params import ControllerParams

MODES = ("attract", "avoid-attractive", "avoid-repulsive", "stopped")


class PerceivedRobot(NamedTuple):
    """Another robot as this robot perceives it: id, position (m), priority, and the radius (m) to
    keep clear of (None: the robot radius; larger for a robot that is out of control)."""

    robot_id: str
    x: float
    y: float
    priority: int
    radius: float | None = None


class AgentOutput(NamedTuple):
    """What one step decided, for the driver and the log."""

    v: float
    omega: float
    mode: str
    node: int | None
    node_x: float
    node_y: float
    obstacle: str
    d: float
    lyapunov: float


@dataclass
class _Memory:
    node: int | None = None
    avoidance: Avoidance | None = None
    mode: str = "stopped"
    obstacle: str = ""
    v: float = 0.0
    on_node: bool = False


class RobotAgent:
    """The controller of one robot.

    Args:
        robot_id: the robot's name.
        priority: its rank, 1 = highest (a newcomer gets the lowest).
        params: gains and margins.
        wheel_max: m/s, the fastest a wheel may turn (from the firmware profile).
        period: s, the control period T_e.
        assignment: ``"greedy"`` (the paper's Algorithm 1) or ``"optimal"``.
        geometry: wheel geometry for saturation.
    """

    def __init__(
        self,
        robot_id: str,
        priority: int,
        params: ControllerParams,
        *,
        wheel_max: float,
        period: float,
        assignment: str = "greedy",
        geometry: Geometry = DEFAULT_GEOMETRY,
    ) -> None:
        if assignment not in ("greedy", "optimal"):
            raise ValueError(f"assignment must be 'greedy' or 'optimal', got {assignment!r}")
        self.robot_id = robot_id
        self.priority = priority
        self.params = params
        self.wheel_max = wheel_max
        self.period = period
        self.geometry = geometry
        self.assignment = assignment
        self._optimal = OptimalAssigner()
        self._memory = _Memory()
        self.switches = 0
        """Number of controller switches (attraction ↔ avoidance) so far."""

    @property
    def node(self) -> int | None:
        """The node this robot follows now."""
        return self._memory.node

    def claim(self, x: float, y: float, nodes: dict[int, TargetState]) -> Claim:
        """The message this agent broadcasts this period."""
        positions = {node_id: (state.x, state.y) for node_id, state in nodes.items()}
        return Claim(self.robot_id, self.priority, sorted_distances((x, y), positions), self._memory.node)

    def step(
        self,
        pose: tuple[float, float, float],
        nodes: dict[int, TargetState],
        obstacles: list[Circle],
        others: list[PerceivedRobot],
        claims: list[Claim],
    ) -> AgentOutput:
        """One control period: assignment, set-point selection, control law."""
        memory = self._memory
        x, y, theta = pose
        params = self.params
        if self.assignment == "greedy":
            assignment = greedy_assignment(claims, params.hysteresis, until=self.robot_id)
        else:
            assignment = self._optimal.assign(claims)
        node_id = assignment.get(self.robot_id)
        if node_id is None or node_id not in nodes:
            memory.node, memory.avoidance, memory.v = None, None, 0.0
            self._note_mode("stopped")
            return AgentOutput(0.0, 0.0, "stopped", None, math.nan, math.nan, "", math.nan, 0.0)
        discrete_change = node_id != memory.node
        memory.node = node_id
        node = nodes[node_id]
        d_node = math.hypot(node.x - x, node.y - y)

        # higher-priority robots are avoided like obstacles; lower-priority ones only by the hard
        # override (bodies about to touch): a newcomer that keeps to its own influence margin never
        # comes that close, so it cannot push a robot off its node; one that does is yielded to
        reach = params.perception_range
        circles = [c for c in obstacles if math.hypot(c.x - x, c.y - y) - c.radius <= reach]
        guards: list[Circle] = []
        if params.avoid_robots:
            for o in others:
                if math.hypot(o.x - x, o.y - y) - params.robot_radius > reach:
                    continue
                circle = Circle(f"robot {o.robot_id}", o.x, o.y, o.radius or params.robot_radius)
                if o.priority < self.priority:
                    circles.append(circle)
                else:
                    guards.append(circle)
        bodies = circles + guards  # every single body, for the hard override
        circles = merge_overlapping(circles, params, (node.x, node.y))

        if memory.avoidance is not None:
            if memory.avoidance.hard:
                circle = next((c for c in bodies if c.key == memory.avoidance.key), None)
            else:
                circle = find_latched(memory.avoidance.key, circles + guards)
            if circle is not None and circle.key != memory.avoidance.key:
                # the latched obstacle joined or left a cluster: follow it, keep the sense and phase,
                # and never orbit closer than the robot is now
                here = math.hypot(x - circle.x, y - circle.y)
                memory.avoidance.key = circle.key
                memory.avoidance.influence = max(
                    influence_radius(circle, node.x, node.y, params), min(memory.avoidance.influence, here)
                )
                memory.avoidance.rc = max(memory.avoidance.rc, here)
            limit = memory.avoidance.influence + params.exit_margin
            if circle is None or math.hypot(x - circle.x, y - circle.y) > limit:
                memory.avoidance = None  # escaped (or the obstacle is no longer perceived)
        if memory.avoidance is None:
            memory.avoidance = select_obstacle(x, y, node.x, node.y, circles, self.period, params)
        latched = memory.avoidance.key if memory.avoidance is not None else None
        urgent = hard_override(x, y, node.x, node.y, [c for c in bodies if c.key != latched], params)
        if urgent is not None:
            memory.avoidance = urgent
        by_key = {c.key: c for c in circles + guards + bodies}

        v_floor = 0.0
        if memory.avoidance is not None:
            memory.on_node = False
            state = memory.avoidance
            setpoint = avoidance_setpoint(
                state, x, y, theta, memory.v, by_key[state.key], node.x, node.y, self.period, params
            )
            theta_s, omega_s, d_s = setpoint.theta_s, setpoint.omega_s, setpoint.d_s
            discrete_change |= setpoint.phase_changed
            mode = f"avoid-{state.phase}"
            obstacle = state.key
            v = params.v_max - (params.v_max - node.v) * math.exp(-(d_s * d_s) / (params.sigma**2))
        else:
            attraction = attraction_setpoint(
                x,
                y,
                theta,
                memory.v,
                node,
                v_max=params.v_max,
                sigma=params.sigma,
                epsilon_d=params.epsilon_d,
                was_on_node=memory.on_node,
            )
            theta_s, omega_s, v = attraction.theta_s, attraction.omega_s, attraction.v
            discrete_change |= attraction.on_node != memory.on_node
            memory.on_node = attraction.on_node
            mode, obstacle = "attract", ""
            v_floor = 0.0 if attraction.on_node else node.v
        if mode.split("-")[0] != memory.mode.split("-")[0] or obstacle != memory.obstacle:
            discrete_change = True
        memory.obstacle = obstacle
        if discrete_change:
            omega_s = 0.0
        command = control(
            theta_s, omega_s, theta, v, k1=params.k1, wheel_max=self.wheel_max, v_floor=v_floor, geometry=self.geometry
        )
        memory.v = command.v
        self._note_mode(mode)
        return AgentOutput(command.v, command.omega, mode, node_id, node.x, node.y, obstacle, d_node, command.lyapunov)

    def _note_mode(self, mode: str) -> None:
        old, new = self._memory.mode, mode
        if old != "stopped" and new != "stopped" and (old == "attract") != (new == "attract"):
            self.switches += 1
        self._memory.mode = mode
