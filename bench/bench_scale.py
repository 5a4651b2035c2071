"""How the byte-faithful mock scales with the flotilla: 4 to 1000 emulated robots in one process.

For each size N a fresh interpreter (so that memory is its own) builds a scenario of N robots
joining a structure of N nodes (concentric rings, 0.3 m apart, around a main target moving at
4.2 cm/s), starting on a grid beside it, and runs it in mock mode: every command through the
driver, the ``kh3sim://`` bytes and the emulated firmware, the run log written to a file. Printed
per N: wall (and process CPU) seconds per simulated second, microseconds per robot-step (one
robot's share of one control period: controller, driver, bytes, firmware, world, log), the
real-time factor, and the process's peak resident memory. On a shared machine the CPU figures are
the steadier ones.

The control period is 20 ms (50 Hz) up to 300 robots and 100 ms at 1000 (issue 14's goals: 100
robots at >= 1x real time at 50 Hz, 1000 at >= 1x with a 100 ms period). Short simulated spans
(more for small N) keep the whole table within a few minutes on a shared 2-core machine; the
per-step figures are what matters. The cost per robot-step grows with N only as far as a larger
flotilla packs more robots into each robot's perception range (each agent is handed only those,
``bridge/control/spatial.py``; Algorithm 1 runs once a period): at 100 robots the agents' step is
about 42 % of the loop and the link exchange (driver, bytes, firmware) about 29 % (README, "Scale",
has the table).

Usage: python bench/bench_scale.py [--sizes 4,10,30,100,300,1000] [--quick]
       python bench/bench_scale.py --one N --period S --seconds S   (one size; prints JSON)
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
PLAN = {4: (0.02, 20.0), 10: (0.02, 10.0), 30: (0.02, 4.0), 100: (0.02, 1.0), 300: (0.02, 0.4), 1000: (0.1, 0.5)}
"""N robots → (control period s, simulated seconds)."""
SPACING = 0.3  # m between nodes on a ring and between rings
GRID = 0.35  # m between start poses


def scenario(n: int, period: float, duration: float) -> dict[str, Any]:
    """A configuration with its simulation section: ``n`` robots, ``n`` nodes, a start grid beside the structure."""
    nodes: list[dict[str, float]] = []
    ring = 1
    while len(nodes) < n:
        radius = SPACING * ring
        count = min(n - len(nodes), int(2 * math.pi * radius / SPACING))
        nodes += [{"distance": radius, "angle": 2 * math.pi * k / count - math.pi} for k in range(count)]
        ring += 1
    extent = SPACING * ring
    columns = math.ceil(math.sqrt(n))
    grid_width = columns * GRID
    size = 2 * extent + grid_width + 1.0
    centre = (extent + 0.5, size / 2)
    origin = (2 * extent + 0.75, size / 2 - grid_width / 2)
    poses = {
        str(i + 1): [origin[0] + (i % columns) * GRID, origin[1] + (i // columns) * GRID, math.pi] for i in range(n)
    }
    return {
        "control_period": period,
        "duration": duration,
        "arena": {"x_min": 0.0, "x_max": size, "y_min": 0.0, "y_max": size},
        "robots": [{"id": str(i + 1), "priority": i + 1, "marker": i + 1} for i in range(n)],
        "obstacles": [],
        "formation": {"assignment": "greedy", "nodes": nodes},
        "trajectory": {"type": "line", "start": list(centre), "heading": math.pi / 2, "speed": 0.042},
        "controller": {"v_max": 0.15, "sigma": 0.10, "k1": 3.0, "mu": 3.0, "robot_radius": 0.065, "delta": 0.04},
        "pose_source": "sim",
        "simulation": {"seed": 14, "initial_poses": poses},
    }


def run_one(n: int, period: float, seconds: float) -> dict[str, float]:
    """Run one size in this process; wall and CPU seconds of the run, peak RSS."""
    sys.path.insert(0, str(ROOT))
    from bridge.config.parse import parse_config
    from bridge.mock import MockPlatform
    from bridge.runlog import RunLog
    from bridge.runtime import Runtime

    config = parse_config(scenario(n, period, seconds), f"bench_scale N={n}", require_simulation=True)
    with tempfile.TemporaryDirectory() as out:
        setup = time.perf_counter()
        with MockPlatform(config) as mock:
            runtime = Runtime(config, mock, RunLog(Path(out) / "run.csv"))
            start, cpu = time.perf_counter(), time.process_time()
            runtime.run(seconds)
            wall, cpu = time.perf_counter() - start, time.process_time() - cpu
        setup = start - setup
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # Linux: kB
    return {"n": n, "period": period, "seconds": seconds, "wall": wall, "cpu": cpu, "setup": setup, "rss": rss}


def measure(n: int, period: float, seconds: float) -> dict[str, float]:
    """One size in a fresh interpreter."""
    command = [sys.executable, str(Path(__file__).resolve()), "--one", str(n), "--period", str(period)]
    done = subprocess.run([*command, "--seconds", str(seconds)], cwd=ROOT, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise SystemExit(f"N={n} failed ({done.returncode}): {done.stderr[-600:]}")
    result: dict[str, float] = json.loads(done.stdout.splitlines()[-1])
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default=",".join(map(str, PLAN)), help="comma-separated robot counts")
    parser.add_argument("--quick", action="store_true", help="CI: a tenth of the simulated time")
    parser.add_argument("--one", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--period", type=float, default=0.02, help=argparse.SUPPRESS)
    parser.add_argument("--seconds", type=float, default=1.0, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one is not None:
        print(json.dumps(run_one(args.one, args.period, args.seconds)))
        return 0
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"Python {platform.python_version()}"
    )
    print("robots  period  simulated  wall/sim s  CPU/sim s  CPU us/robot-step  real-time (CPU)  peak RSS")
    for n in (int(text) for text in args.sizes.split(",")):
        period, seconds = PLAN.get(n, (0.02, 1.0))
        if args.quick:
            seconds = max(10 * period, seconds / 10)
        r = measure(n, period, seconds)
        per_step = r["cpu"] / (round(seconds / period) * n)
        wall, cpu, mb = r["wall"] / seconds, r["cpu"] / seconds, r["rss"] / 2**20
        print(
            f"{n:6d}  {period * 1000:3.0f} ms  {seconds:7.1f} s  {wall:10.3f}  {cpu:9.3f}  "
            f"{per_step * 1e6:17.1f}  {1 / wall:5.2f}x ({1 / cpu:5.2f}x)  {mb:6.0f} MB"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
