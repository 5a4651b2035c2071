"""Benchmarks of the bridge: controller cost per robot per step, and mock-mode real-time factor.

1. Controller cost: N robots (3, 10, 30, 100) on a ring of nodes, each agent's
   full step (claim, assignment over all claims, set-point selection, control
   law) timed over many periods with pure kinematics, no I/O. Baseline: the
   20 ms control period every robot's step must fit in.
2. Real-time factor of ``formation-bridge --mock`` on the fig6 scenario (4
   robots, 70 s) through the driver and the emulated firmware: simulated
   seconds per wall-clock second, and per second of process CPU time (steadier
   on a shared VM), without and with the synthetic camera and the tracker in
   the loop. Baseline: real time (1x).

Usage: python bench/bench_bridge.py [--repeat 3]
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import time
from pathlib import Path

from bridge.cli import default_scenario
from bridge.config import load_config
from bridge.control.agent import PerceivedRobot, RobotAgent
from bridge.control.formation import Formation, LinePath, Node, Trajectory
from bridge.control.params import ControllerParams
from bridge.mock import MockPlatform
from bridge.runlog import RunLog
from bridge.runtime import Runtime


def controller_cost(n: int, steps: int) -> float:
    """Mean seconds per robot per step for ``n`` robots."""
    params = ControllerParams()
    dt = 0.02
    radius = max(0.35, 0.2 * n / (2 * math.pi))
    nodes = tuple(Node(k, radius, 2 * math.pi * k / n) for k in range(n))
    formation = Formation(Trajectory(LinePath(0, 0, 0), 0.042), nodes)
    agents = [RobotAgent(str(i), i + 1, params, wheel_max=0.196, period=dt) for i in range(n)]
    poses = [
        [2 * radius * math.cos(2 * math.pi * i / n + 0.3) - 1, 2 * radius * math.sin(2 * math.pi * i / n), 0.0]
        for i in range(n)
    ]
    elapsed = 0.0
    for k in range(steps):
        t = k * dt
        start = time.perf_counter()
        node_states = formation.active_nodes(t)
        claims = [a.claim(p[0], p[1], node_states) for a, p in zip(agents, poses, strict=True)]
        outputs = []
        for i, agent in enumerate(agents):
            others = [PerceivedRobot(str(j), poses[j][0], poses[j][1], j + 1) for j in range(n) if j != i]
            outputs.append(agent.step(tuple(poses[i]), node_states, [], others, claims))
        elapsed += time.perf_counter() - start
        for pose, out in zip(poses, outputs, strict=True):
            pose[0] += out.v * dt * math.cos(pose[2])
            pose[1] += out.v * dt * math.sin(pose[2])
            pose[2] += out.omega * dt
    return elapsed / (steps * n)


def mock_real_time_factor(scenario: Path, camera: bool = False) -> tuple[float, float]:
    """(wall-clock, process-CPU) real-time factors of one mock run of ``scenario``."""
    config = load_config(scenario, require_simulation=True)
    with MockPlatform(config, camera=camera) as mock:
        runtime = Runtime(config, mock, RunLog(None))
        start, cpu = time.perf_counter(), time.process_time()
        runtime.run(config.duration)
        wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    return config.duration / wall, config.duration / cpu


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="repetitions; the median is reported")
    args = parser.parse_args()
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"Python {platform.python_version()}"
    )
    print("controller cost per robot per step (median of repeats), vs the 20 ms control period:")
    for n in (3, 10, 30, 100):
        steps = max(20, 3000 // n)
        cost = statistics.median(controller_cost(n, steps) for _ in range(args.repeat))
        print(
            f"  {n:4d} robots: {cost * 1e6:8.1f} us per robot per step; all robots {cost * n * 1e3:7.2f} ms "
            f"per step = {cost * n / 0.02:6.1%} of the period"
        )
    runs = [mock_real_time_factor(default_scenario()) for _ in range(args.repeat)]
    walls, cpus = [w for w, _ in runs], [c for _, c in runs]
    print(
        f"mock-mode real-time factor, fig6 (4 robots, 70 s) through driver + emulated firmware: "
        f"wall clock median {statistics.median(walls):.1f}x (range {min(walls):.1f}-{max(walls):.1f}x), "
        f"process CPU median {statistics.median(cpus):.1f}x"
    )
    runs = [mock_real_time_factor(default_scenario(), camera=True) for _ in range(max(1, args.repeat // 2))]
    print(
        "with --camera (1280x960 frames rendered at 25 Hz, tracker in the loop): wall clock median "
        f"{statistics.median(w for w, _ in runs):.1f}x, process CPU median {statistics.median(c for _, c in runs):.1f}x"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
