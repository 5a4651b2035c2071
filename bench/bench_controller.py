"""One agent's controller step against Robotarium's barrier-certificate QP, per robot, 4 to 1000 robots.

Ours: :meth:`bridge.control.agent.RobotAgent.step` (pure: assignment, perception, set-point
selection, control law) fed as the runtime feeds it, on realistic poses of a running formation:
the structure of ``bench/bench_scale.py`` (N nodes on concentric rings 0.3 m apart around a main
target moving at 4.2 cm/s), each robot started within a few centimetres of a node, its pose then
integrated (unicycle) from its own commands period after period. A round is what one period
costs the agents of the whole flotilla: every agent's claim and every agent's step, each given the
other robots in its reach as the runtime gives them (found with :class:`bridge.control.spatial.Grid`,
not timed: ``bench/bench_scale.py`` times the runtime); the figure per robot is a round's time
divided by N.

Baseline (issue 14): Robotarium's Python simulator's unicycle barrier certificates with the arena
boundary, as ``bench/bench_robotarium.py`` runs them
(``rps.utilities.barrier_certificates.create_unicycle_barrier_certificate_with_boundary``, its
boundary our arena: one cvxopt QP over all N robots, N(N-1)/2 pairwise and 4N boundary
constraints) on the same poses, its CLF position controller toward the same nodes giving the
nominal commands; the figure per robot is one call's time divided by N.
Its dense constraint matrix is N(N-1)/2 x 2N doubles: above ``--qp-max`` robots (default 300; 8 GB
at 1000) it is not run and the table says so.

Both are measured in this process, alternately, as the median of a few repeats. Printed: the table
(the mean number of other robots in an agent's reach, us per robot per step, ours and
Robotarium's, their ratio), the ratio at 10 robots against issue
14's goal (<= 0.1x), and the growth exponent of our per-robot cost (the slope of log cost over
log N, fitted from 30 robots up, or over every size when fewer than two reach 30; 0 is a constant
cost per robot, O(N log N) a round is a slope near 0.1 over this range, O(N^2) a round a slope of 1).
Robotarium's simulator is the ``bench`` extra; without it ``--quick`` (CI) prints ours alone.

Usage: python bench/bench_controller.py [--sizes 4,10,30,100,300,1000] [--repeat 3] [--quick]
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import os
import platform
import random
import statistics
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bridge.config.parse import parse_config  # noqa: E402
from bridge.control.agent import PerceivedRobot, RobotAgent  # noqa: E402
from bridge.control.formation import Formation  # noqa: E402
from bridge.control.spatial import Grid  # noqa: E402

SIZES = (4, 10, 30, 100, 300, 1000)
PERIOD = 0.02  # s, the control period the poses are integrated over
WHEEL_MAX = 0.196  # m/s, the Khepera III firmware profile's fastest wheel
NOISE = 0.02  # m, how far from its node a robot starts


def _scale_module() -> Any:
    path = ROOT / "bench" / "bench_scale.py"
    spec = importlib.util.spec_from_file_location("bench_scale", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


class Flotilla:
    """N agents on the bench_scale structure, started near their nodes, and their poses."""

    def __init__(self, n: int, seed: int = 14) -> None:
        config = parse_config(_scale_module().scenario(n, PERIOD, 10.0), f"bench_controller N={n}")
        self.params = config.controller
        a = config.arena
        self.arena = (a.x_min, a.x_max, a.y_min, a.y_max)
        self.formation = Formation(config.formation.trajectory, config.formation.nodes)
        self.agents = [
            RobotAgent(r.robot_id, r.priority, self.params, wheel_max=WHEEL_MAX, period=PERIOD) for r in config.robots
        ]
        self.priorities = {r.robot_id: r.priority for r in config.robots}
        rng = random.Random(seed)
        nodes = self.formation.active_nodes(0.0)
        self.poses = [
            [s.x + rng.gauss(0, NOISE), s.y + rng.gauss(0, NOISE), s.theta + rng.gauss(0, 0.2)] for s in nodes.values()
        ]
        self.reach = self.params.perception_range + self.params.robot_radius + 0.01  # as the runtime's
        self.t = 0.0
        self.neighbours = 0.0
        """Mean number of other robots handed to an agent in the last round (those in its reach)."""

    def round(self) -> float:
        """One control period of every agent; the seconds of the agents' own work (claims, steps),
        poses then moved. What the runtime does to feed them (the grid, the lists of robots in
        reach) is not counted: ``bench/bench_scale.py`` counts it with everything else."""
        agents, poses = self.agents, self.poses
        nodes = self.formation.active_nodes(self.t)
        grid = Grid([(p[0], p[1]) for p in poses], self.reach)
        bodies = [PerceivedRobot(a.robot_id, p[0], p[1], a.priority) for a, p in zip(agents, poses, strict=True)]
        near = [[bodies[j] for j in grid.within(p[0], p[1])] for p in poses]
        feeds = [[o for o in others if o.robot_id != a.robot_id] for a, others in zip(agents, near, strict=True)]
        self.neighbours = sum(map(len, feeds)) / len(feeds)
        start = time.perf_counter()
        claims = [a.claim(p[0], p[1], nodes) for a, p in zip(agents, poses, strict=True)]
        outputs = [
            a.step((p[0], p[1], p[2]), nodes, [], others, claims)
            for a, p, others in zip(agents, poses, feeds, strict=True)
        ]
        elapsed = time.perf_counter() - start
        for pose, out in zip(poses, outputs, strict=True):
            pose[0] += out.v * PERIOD * math.cos(pose[2])
            pose[1] += out.v * PERIOD * math.sin(pose[2])
            pose[2] += out.omega * PERIOD
        self.t += PERIOD
        return elapsed


def ours_per_robot(flotilla: Flotilla, rounds: int) -> float:
    """Seconds per robot per step over ``rounds`` periods of ``flotilla`` (which moves on)."""
    return sum(flotilla.round() for _ in range(rounds)) / (rounds * len(flotilla.agents))


def _robotarium() -> tuple[Any, Any, Any]:
    import numpy as np
    from rps.utilities.barrier_certificates import create_unicycle_barrier_certificate_with_boundary
    from rps.utilities.controllers import create_clf_unicycle_position_controller

    return np, create_unicycle_barrier_certificate_with_boundary, create_clf_unicycle_position_controller


def robotarium_missing() -> str:
    """Why Robotarium's simulator cannot be imported ('' when it can)."""
    try:
        _robotarium()
    except ImportError as exc:
        return f"{exc}; pip install robotarium-python-simulator cvxopt (or pip install -e '.[bench]')"
    return ""


def robotarium_per_robot(flotilla: Flotilla, calls: int) -> float:
    """Seconds per robot of one Robotarium unicycle barrier-certificate QP on the flotilla's poses."""
    np, barrier, controller = _robotarium()
    x = np.array(flotilla.poses, dtype=float).T  # 3 x N: x, y, theta
    nodes = flotilla.formation.active_nodes(flotilla.t)
    goals = np.array([[s.x, s.y] for s in nodes.values()], dtype=float).T
    uni_barrier_cert = barrier(boundary_points=np.array(flotilla.arena, dtype=float))
    position_controller = controller()
    dxu = position_controller(x, goals)
    if x.shape[1] <= 100:
        uni_barrier_cert(dxu, x)  # warm up (cvxopt's first call); above 100 robots a call takes seconds
    start = time.perf_counter()
    for _ in range(calls):
        uni_barrier_cert(dxu, x)
    return (time.perf_counter() - start) / (calls * x.shape[1])


def slope(points: list[tuple[int, float]]) -> float:
    """Least-squares slope of log(cost) over log(N)."""
    xs, ys = [math.log(n) for n, _ in points], [math.log(c) for _, c in points]
    mx, my = statistics.fmean(xs), statistics.fmean(ys)
    return sum((x - mx) * (y - my) for x, y in zip(xs, ys, strict=True)) / sum((x - mx) ** 2 for x in xs)


def measure(n: int, repeat: int, quick: bool, qp_max: int) -> tuple[float, float | None, float]:
    """(ours, Robotarium's) median seconds per robot per step at ``n`` robots (None: QP not run;
    ``qp_max`` 0: never), and the mean number of robots in an agent's reach."""
    flotilla = Flotilla(n)
    rounds = max(2, (200 if quick else 2000) // n)
    calls = max(1, (50 if quick else 500) // n)
    ours_per_robot(flotilla, max(2, rounds // 2))  # warm up: the agents' memory, the lazy imports
    ours: list[float] = []
    theirs: list[float] = []
    for _ in range(repeat):
        ours.append(ours_per_robot(flotilla, rounds))
        if n <= qp_max:
            theirs.append(robotarium_per_robot(flotilla, calls))
    return statistics.median(ours), statistics.median(theirs) if theirs else None, flotilla.neighbours


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default=",".join(map(str, SIZES)), help="comma-separated robot counts")
    parser.add_argument("--repeat", type=int, default=3, help="alternate repeats; medians are compared")
    parser.add_argument("--qp-max", type=int, default=300, help="largest N Robotarium's dense QP is run at")
    parser.add_argument(
        "--quick", action="store_true", help="CI: one repeat, few periods, up to 100 robots, Robotarium if installed"
    )
    args = parser.parse_args()
    sizes = [int(text) for text in args.sizes.split(",")]
    if args.quick:
        sizes, args.repeat = [n for n in sizes if n <= 100], 1
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"Python {platform.python_version()}"
    )
    missing = robotarium_missing()
    if missing and not args.quick:
        raise SystemExit(f"Robotarium's simulator is not installed: {missing}")
    if missing:
        print(f"Robotarium's simulator is not installed ({missing}): ours only")
        args.qp_max = 0
    print("robots  in reach  ours us/robot-step  Robotarium QP us/robot-step  ratio ours/Robotarium")
    results: dict[int, tuple[float, float | None]] = {}
    for n in sizes:
        ours, theirs, neighbours = measure(n, args.repeat, args.quick, args.qp_max)
        results[n] = ours, theirs
        qp = f"{theirs * 1e6:27.1f}" if theirs is not None else f"{'not run' if missing else 'not run (dense QP)':>27}"
        ratio = f"{ours / theirs:8.3f}x" if theirs is not None else "       -"
        print(f"{n:6d}  {neighbours:8.1f}  {ours * 1e6:19.1f}  {qp}  {ratio}")
    ten = results.get(10)
    if ten is not None and ten[1] is not None:
        print(f"at 10 robots: ours / Robotarium = {ten[0] / ten[1]:.3f}x (goal <= 0.1x)")
    grown = [(n, ours) for n, (ours, _) in results.items() if n >= 30]
    if len(grown) < 2:
        grown = list((n, ours) for n, (ours, _) in results.items())
    if len(grown) >= 2:
        print(
            f"growth of our cost per robot, {grown[0][0]} to {grown[-1][0]} robots: N^{slope(grown):.2f} "
            "(0: constant per robot; O(N log N) a round is about N^0.1 here)"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
