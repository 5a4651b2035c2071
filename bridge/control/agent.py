"""One robot's onboard-equivalent controller: the paper's Fig. 2 architecture.

A :class:`RobotAgent` sees only what a robot would see: its own pose, the main
target and the formation's nodes, the obstacles it perceives (static ones and,
beyond the paper, the other robots as moving circles: :mod:`.perception`), and
the claims the other agents broadcast. Each period it broadcasts its own
:class:`Claim`, then :meth:`RobotAgent.step` runs the assignment, the
hierarchical set-point selection (attraction or limit-cycle avoidance), and the
one control law.

ω_S is set to zero on every discrete change (controller switch, obstacle
change, phase change, node change), where θ_S jumps (docs/controller.md §5.2).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import NamedTuple

from khepera.units import DEFAULT_GEOMETRY, Geometry

from .assignment import Claim, OptimalAssigner, node_distances, round_assignment
from .attraction import attraction_setpoint
from .avoidance import (
    Avoidance,
    Circle,
    avoidance_setpoint,
    cluster_sense,
    hard_override,
    hold_sense,
    hold_speed,
    leaves_arena,
    node_unreachable,
    obstacle_frame,
    orbit_blocked,
    relatch,
    select_obstacle,
)
from .control_law import Command, control
from .formation import TargetState
from .params import ControllerParams
from .parking import parking_point, unassigned_rank
from .perception import PerceivedRobot, Perception, perceive

__all__ = ["AgentOutput", "PerceivedRobot", "RobotAgent"]

STILL_SPEED = 1e-9
"""m/s: a node slower than this stands still."""
ATTRACTING = ("attract", "park")
"""Modes of the attraction controller (toward a node, toward a parking point)."""


class AgentOutput(NamedTuple):
    """What one step decided, for the driver and the log.

    Attributes:
        v: m/s, the linear speed command.
        omega: rad/s, the turn rate command.
        mode: ``"attract"``, ``"avoid-attractive"``, ``"avoid-repulsive"``, ``"avoid-hold"`` (orbiting an
            obstacle its node is inside), ``"park"`` (no node: toward its parking point, or standing
            where it is when no place is left for it) or ``"stopped"`` (no node, parking off).
        node: the node followed (None when stopped or parking).
        node_x: m, the node's position, or the parking point's (NaN when stopped, or parked with no place).
        node_y: m.
        obstacle: key of the circle avoided (``""`` while attracting).
        d: m, distance to the node or the parking point (NaN when there is neither).
        lyapunov: rad², V = ½ θ̃² of eq. (23).
        cycle: the limit cycle followed while avoiding: the avoided circle's key and centre (m), R_c (m).
    """

    v: float
    omega: float
    mode: str
    node: int | None
    node_x: float
    node_y: float
    obstacle: str
    d: float
    lyapunov: float
    cycle: Circle | None = None


class _Setpoint(NamedTuple):
    """What the active controller asks of the control law this period."""

    theta_s: float
    """rad, θ_S."""
    omega_s: float
    """rad/s, ω_S (before it is zeroed on a discrete change)."""
    v: float
    """m/s, eq. (20a)'s speed."""
    v_floor: float
    """m/s, the speed saturation must not go below (v_T while attracting off the node)."""
    mode: str
    obstacle: str
    jumped: bool
    """θ_S jumped inside the controller (avoidance phase change, on-node change)."""


@dataclass
class _Memory:
    """What an agent keeps from one period to the next."""

    node: int | None = None
    avoidance: Avoidance | None = None
    mode: str = "stopped"
    obstacle: str = ""
    v: float = 0.0
    """m/s, the last commanded linear speed (the robot's speed for the analytic ω_S)."""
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
        arena: (x_min, x_max, y_min, y_max) m, the floor the robot must stay on (None: unbounded). A
            limit cycle that would take the robot across its edge is followed the other way round,
            once a manoeuvre (:func:`bridge.control.avoidance.leaves_arena`).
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
        arena: tuple[float, float, float, float] | None = None,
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
        self.arena = arena
        self._optimal = OptimalAssigner()
        self._memory = _Memory()
        self._moving_params = params
        margin = min(params.unreachable_margin, params.target_margin)
        self._still_params = dataclasses.replace(params, unreachable_margin=margin)
        self._static: list[Circle] = []
        """The static obstacles of the current step."""
        self.switches = 0
        """Number of controller switches (attraction ↔ avoidance) so far."""

    def claim(self, x: float, y: float, nodes: dict[int, TargetState]) -> Claim:
        """The message this agent broadcasts this period, for the robot at (``x``, ``y``) (m)."""
        return Claim(self.robot_id, self.priority, node_distances((x, y), nodes), self._memory.node)

    def step(
        self,
        pose: tuple[float, float, float],
        nodes: dict[int, TargetState],
        obstacles: list[Circle],
        others: list[PerceivedRobot],
        claims: list[Claim],
    ) -> AgentOutput:
        """One control period: assignment, perception, set-point selection, control law.

        ``pose`` is the robot's (x (m), y (m), θ (rad)); ``nodes`` the active nodes by id;
        ``obstacles`` the static circles; ``others`` the other robots; ``claims`` every agent's
        claim of this period, this one's included.
        """
        x, y, _ = pose
        assignment = self._assignment(claims)
        node_id = assignment.get(self.robot_id)
        if node_id is None or node_id not in nodes:
            return self._park(pose, nodes, obstacles, others, claims, assignment)
        memory = self._memory
        node_changed = node_id != memory.node
        memory.node = node_id
        node = nodes[node_id]
        swapped = self._right_of_way(x, y, node, nodes, assignment, others)
        setpoint, command, cycle = self._follow(pose, node, obstacles, others, node_changed, swapped)
        d = math.hypot(node.x - x, node.y - y)
        mode, obstacle = setpoint.mode, setpoint.obstacle
        return AgentOutput(
            command.v, command.omega, mode, node_id, node.x, node.y, obstacle, d, command.lyapunov, cycle
        )

    def _follow(
        self,
        pose: tuple[float, float, float],
        target: TargetState,
        obstacles: list[Circle],
        others: list[PerceivedRobot],
        changed: bool,
        swapped: frozenset[str] = frozenset(),
    ) -> tuple[_Setpoint, Command, Circle | None]:
        """Perception, set-point selection and control law toward ``target`` (a node or a parking
        point; ``changed``: a different one from the last period's; ``swapped``: the robots that
        make way for this one or it for them); the limit cycle followed, if avoiding (its circle's
        key and centre (m), R_c (m))."""
        x, y, theta = pose
        memory = self._memory
        self._static = obstacles
        # a node that stands still is unreachable only within target_margin (docs/controller.md §13.2)
        self.params = self._still_params if target.v <= STILL_SPEED else self._moving_params
        try:
            perception = perceive(
                x, y, self.priority, (target.x, target.y), obstacles, others, self.params, swapped, self.arena
            )
            self._update_avoidance(x, y, target, perception)
            cycle = None
            if memory.avoidance is not None:
                setpoint = self._avoidance_setpoint(x, y, theta, target, memory.avoidance, perception)
                centre = perception.circle(memory.avoidance.key)
                cycle = Circle(memory.avoidance.key, centre.x, centre.y, memory.avoidance.rc)
            else:
                setpoint = self._attraction_setpoint(x, y, theta, target)
            return setpoint, self._command(theta, setpoint, changed), cycle
        finally:
            self.params = self._moving_params

    def _right_of_way(
        self,
        x: float,
        y: float,
        node: TargetState,
        nodes: dict[int, TargetState],
        assignment: dict[str, int | None],
        others: list[PerceivedRobot],
    ) -> frozenset[str]:
        """The robots near this one (at (``x``, ``y``) m, following ``node``) whose roles swap
        (docs/controller.md §13.6): a robot of higher priority that makes way for this one, or one
        of lower priority this one makes way for. Robot A makes way for robot B of lower priority
        when A stands within ``make_way`` of B's node and is nearer its own node than B is to its
        own by more than ``hysteresis``. Every agent decides the same from the same poses."""
        params = self.params
        near = 2.0 * params.influence_radius(params.robot_radius)  # farther, neither avoids the other
        close = [o for o in others if -near <= o[1] - x <= near and -near <= o[2] - y <= near]
        if not close:
            return frozenset()
        reach, margin = params.make_way, params.hysteresis
        mine = math.hypot(node.x - x, node.y - y)
        swapped = []
        hypot = math.hypot
        for robot_id, ox, oy, rank, _ in close:
            if rank == self.priority or hypot(ox - x, oy - y) > near:
                continue
            their_id = assignment.get(robot_id)
            their_node = None if their_id is None else nodes.get(their_id)
            if their_node is None:
                continue
            theirs = hypot(their_node.x - ox, their_node.y - oy)
            if rank < self.priority:  # it makes way for this robot
                makes_way = theirs + margin < mine and hypot(ox - node.x, oy - node.y) < reach
            else:  # this robot makes way for it
                makes_way = mine + margin < theirs and hypot(x - their_node.x, y - their_node.y) < reach
            if makes_way:
                swapped.append(robot_id)
        return frozenset(swapped)

    def _assignment(self, claims: list[Claim]) -> dict[str, int | None]:
        """Robot id → node (Algorithm 1, once per round of claims for all the agents, or the optimum)."""
        if self.assignment == "greedy":
            return round_assignment(claims, self.params.hysteresis, tie=self.params.tie_tolerance)
        return self._optimal.assign(claims)

    def _park(
        self,
        pose: tuple[float, float, float],
        nodes: dict[int, TargetState],
        obstacles: list[Circle],
        others: list[PerceivedRobot],
        claims: list[Claim],
        assignment: dict[str, int | None],
    ) -> AgentOutput:
        """No node for this robot: wait at its parking point behind the structure (:mod:`.parking`),
        or stop where it is when parking is off or there is no node at all."""
        if not self.params.parking or not nodes:
            return self._stop()
        priorities = {claim.robot_id: claim.priority for claim in claims}
        unassigned = {rid: (node if node in nodes else None) for rid, node in assignment.items()}
        unassigned.setdefault(self.robot_id, None)
        priorities.setdefault(self.robot_id, self.priority)
        rank = unassigned_rank(unassigned, priorities, self.robot_id)
        point = parking_point(nodes, rank, self.params, self.arena, obstacles)
        if point is None:  # no place left for its rank: it waits where it stands, parked all the same
            return self._stop()._replace(mode="park")
        memory = self._memory
        changed = memory.node is not None or memory.mode == "stopped"
        memory.node = None
        setpoint, command, cycle = self._follow(pose, point, obstacles, others, changed)
        mode = "park" if setpoint.mode == "attract" else setpoint.mode
        self._memory.mode = mode
        d = math.hypot(point.x - pose[0], point.y - pose[1])
        return AgentOutput(command.v, command.omega, mode, None, point.x, point.y, setpoint.obstacle, d, 0.0, cycle)

    def _stop(self) -> AgentOutput:
        """No node for this robot: forget the node and any manoeuvre, and stand still."""
        memory = self._memory
        memory.node, memory.avoidance, memory.v = None, None, 0.0
        self._note_mode("stopped")
        return AgentOutput(0.0, 0.0, "stopped", None, math.nan, math.nan, "", math.nan, 0.0)

    def _update_avoidance(self, x: float, y: float, node: TargetState, perception: Perception) -> None:
        """Keep, follow, end or start the avoidance manoeuvre, then let the hard override take over.

        The robot is at (``x``, ``y``) (m). A latched manoeuvre ends when its obstacle is out of
        sight or the robot is farther than R_I + exit_margin from it (the escape); then the
        closest constraining obstacle may start a new one (docs/controller.md §2).
        """
        memory, params = self._memory, self.params
        if memory.avoidance is not None:
            memory.avoidance = self._follow_latched(x, y, node, memory.avoidance, perception)
        if memory.avoidance is None:
            memory.avoidance = self._started(
                x, y, node, perception, select_obstacle(x, y, node.x, node.y, perception.circles, self.period, params)
            )
        latched = memory.avoidance
        held = perception.latched(latched) if latched is not None and latched.hard else None
        if latched is None:
            urgent = hard_override(x, y, node.x, node.y, perception.override_candidates(None), params)
        else:
            candidates = perception.override_candidates(latched.key, group=latched.group)
            urgent = hard_override(x, y, node.x, node.y, candidates, params, latched=held)
        if urgent is None and perception.giving_way:
            # robots making way for this one: only at a quarter of Δ (docs/controller.md §13.6)
            key, group = (None, False) if latched is None else (latched.key, latched.group)
            giving = perception.giving_way_candidates(key, group=group)
            urgent = hard_override(x, y, node.x, node.y, giving, params, latched=held, gap=params.delta / 4)
        if urgent is not None:
            memory.avoidance = self._started(x, y, node, perception, urgent)

    def _started(
        self, x: float, y: float, node: TargetState, perception: Perception, state: Avoidance | None
    ) -> Avoidance | None:
        """A manoeuvre ``state`` that starts now, its sense the shorter way to the node's exit point
        when the node is unreachable inside the avoided circle (docs/controller.md §13.2)."""
        if state is not None and not state.group:
            circle = perception.circle(state.key)
            if node_unreachable(circle, node.x, node.y, self.params):
                state.sense = hold_sense(x, y, circle, node, self.params)
            elif not state.hard and "+" in state.key:  # a merged cluster: round its members' shorter side
                self._round_shorter_side(x, y, node, state, perception)
        return state

    def _round_shorter_side(
        self, x: float, y: float, node: TargetState, state: Avoidance, perception: Perception
    ) -> None:
        """Set the sense of ``state``, latched on a merged cluster, to its members' shorter side
        toward ``node`` from (``x``, ``y``) (m) (:func:`~.avoidance.cluster_sense`), if one is."""
        sense = cluster_sense(x, y, node.x, node.y, perception.members(state.key), self.params)
        if sense is not None:
            state.sense = sense

    def _follow_latched(
        self, x: float, y: float, node: TargetState, state: Avoidance, perception: Perception
    ) -> Avoidance | None:
        """The latched manoeuvre ``state``, moved onto the circle that holds its obstacle now, or
        None once the robot at (``x``, ``y``) (m) has escaped it or no longer perceives it."""
        circle = perception.latched(state, x, y)
        if circle is None:
            return None
        if state.group:
            return state if self._near_group(x, y, state.key, perception) else None
        if circle.key != state.key:
            relatch(state, circle, x, y, node.x, node.y, self.params)
            if (
                not state.hard
                and not state.reversed
                and "+" in circle.key
                and not node_unreachable(circle, node.x, node.y, self.params)
            ):
                # the cluster changed: round the other side if it has become shorter by a passage's
                # width (not after turning round at the arena's edge or a blocked passage: that sense stays)
                self._round_shorter_side(x, y, node, state, perception)
        if node_unreachable(circle, node.x, node.y, self.params):
            return state  # held until the node comes out (docs/controller.md §13.2)
        if state.phase == "hold" and obstacle_frame(x, y, node.x, node.y, circle.x, circle.y)[0] > 0:
            return None  # the node came out, on the robot's side: no repulsive spiral away from it
        if math.hypot(x - circle.x, y - circle.y) > state.influence + self.params.exit_margin:
            return None
        return state

    def _near_group(self, x: float, y: float, key: str, perception: Perception) -> bool:
        """Whether the robot at (``x``, ``y``) (m) is still within R_I + exit_margin of a body of the
        hard-override group ``key``: the group is left as soon as it is out of every member's
        influence (its enclosing circle grows as the members move apart)."""
        members = set(key.split("+"))
        reach = self.params.exit_margin
        return any(
            math.hypot(x - c.x, y - c.y) <= self.params.influence_radius(c.radius) + reach
            for c in perception.bodies
            if c.key in members
        )

    def _avoidance_setpoint(
        self, x: float, y: float, theta: float, node: TargetState, state: Avoidance, perception: Perception
    ) -> _Setpoint:
        """The limit-cycle set-point (Algorithm 2) for the robot at (``x``, ``y``) (m), heading ``theta`` (rad)."""
        memory, params = self._memory, self.params
        memory.on_node = False
        circle = perception.circle(state.key)
        members = perception.members(state.key) if state.group else None
        setpoint = avoidance_setpoint(
            state, x, y, theta, memory.v, circle, node.x, node.y, self.period, params, members
        )
        d_s = setpoint.d_s
        # eq. (20a) with d_S = |p - c| (docs/controller.md §3.6), kept as sigma**2: for some sigma it
        # differs in the last bit from linear_speed's sigma * sigma
        v = params.v_max - (params.v_max - node.v) * math.exp(-(d_s * d_s) / (params.sigma**2))
        if state.phase == "hold":
            held = set(state.key.split("+"))
            others = [c for c in self._static if c.key not in held]  # robots move on: not a blocked passage
            if not state.reversed and orbit_blocked(state, x, y, circle, others, params):
                # a narrow passage ahead: round the other way, once (docs/controller.md §13.2)
                state.sense, state.reversed, state.detour = -state.sense, True, True
            v = hold_speed(state, x, y, circle, node, params, others)
        elif not state.reversed and self.arena is not None and leaves_arena(x, y, setpoint.theta_s, self.arena, params):
            # the orbit runs off the floor here: round the other way, once (docs/controller.md §13.2.1)
            state.sense, state.reversed = -state.sense, True
        mode = f"avoid-{state.phase}"
        return _Setpoint(setpoint.theta_s, setpoint.omega_s, v, 0.0, mode, state.key, setpoint.phase_changed)

    def _attraction_setpoint(self, x: float, y: float, theta: float, node: TargetState) -> _Setpoint:
        """Eq. (12)'s set-point toward ``node`` for the robot at (``x``, ``y``) (m), heading ``theta`` (rad)."""
        memory, params = self._memory, self.params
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
        jumped = attraction.on_node != memory.on_node
        memory.on_node = attraction.on_node
        v_floor = 0.0 if attraction.on_node else node.v
        return _Setpoint(attraction.theta_s, attraction.omega_s, attraction.v, v_floor, "attract", "", jumped)

    def _command(self, theta: float, setpoint: _Setpoint, node_changed: bool) -> Command:
        """The control law (eqs. 20-23) on ``setpoint`` for heading ``theta`` (rad), ω_S zeroed where θ_S jumps."""
        memory, params = self._memory, self.params
        discrete_change = (
            node_changed
            or setpoint.jumped
            or setpoint.mode.split("-")[0] != memory.mode.split("-")[0]  # a controller switch
            or setpoint.obstacle != memory.obstacle
        )
        memory.obstacle = setpoint.obstacle
        omega_s = 0.0 if discrete_change else setpoint.omega_s
        command = control(
            setpoint.theta_s,
            omega_s,
            theta,
            setpoint.v,
            k1=params.k1,
            wheel_max=self.wheel_max,
            v_floor=setpoint.v_floor,
            geometry=self.geometry,
        )
        memory.v = command.v
        self._note_mode(setpoint.mode)
        return command

    def _note_mode(self, mode: str) -> None:
        """Remember ``mode``, counting a controller switch (attraction ↔ avoidance; not to or from stopped)."""
        old, new = self._memory.mode, mode
        if old != "stopped" and new != "stopped" and (old in ATTRACTING) != (new in ATTRACTING):
            self.switches += 1
        self._memory.mode = mode
