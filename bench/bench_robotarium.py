"""The mock run and the controller against Robotarium's Python simulator, side by side, A B A B.

Baseline (issue 14): Robotarium's simulator (``pip install robotarium-python-simulator cvxopt``,
kept out of the project's dependencies: the ``bench`` extra) driving 4 unicycles for 66 s of
simulated time at its 30 Hz step (2000 steps of 0.033 s) toward goal points with its CLF position
controller and its unicycle barrier certificates with the arena boundary (one QP per step, cvxopt),
no figure. Ours: a whole ``formation-bridge --mock`` process on the Fig. 6 scenario for 66 s at
50 Hz (3300 periods, every command through the driver, the ``kh3sim://`` bytes and the emulated
firmware, the run log written), started as a subprocess so its interpreter start is counted too.

Both are timed in this process's session, alternately (A B A B ...), in wall time and in CPU time
(the process's own for Robotarium, the child's for the mock process), and the ratios of the medians
are printed. On a shared machine the CPU ratio is the steadier one; the absolute times do not hold.

Also printed, for the controller goal that comes later: Robotarium's barrier QP step at 10 robots
per robot (wall time of one ``uni_barrier_cert`` call divided by 10).

Usage: python bench/bench_robotarium.py [--repeat 3] [--quick]
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
ROBOTARIUM_STEP = 0.033  # s, Robotarium's fixed time step
SIM_SECONDS = 66.0  # s of simulated time on both sides


def _robotarium_modules():  # type: ignore[no-untyped-def]
    try:
        import numpy as np
        import rps.robotarium as robotarium
        from rps.utilities.barrier_certificates import create_unicycle_barrier_certificate_with_boundary
        from rps.utilities.controllers import create_clf_unicycle_position_controller
        from rps.utilities.misc import generate_initial_conditions
    except ImportError as exc:  # pragma: no cover - depends on the optional extra
        raise SystemExit(
            f"Robotarium's simulator is not installed ({exc}); pip install robotarium-python-simulator cvxopt"
        ) from exc
    barrier, controller = create_unicycle_barrier_certificate_with_boundary, create_clf_unicycle_position_controller
    return np, robotarium, barrier, controller, generate_initial_conditions


def robotarium_run(n: int, sim_seconds: float, seed: int = 6) -> tuple[float, float]:
    """(wall, CPU) seconds of Robotarium's simulator: ``n`` robots, ``sim_seconds`` simulated, barriers on."""
    np, robotarium, barrier, controller, initial = _robotarium_modules()
    np.random.seed(seed)
    start, cpu = time.perf_counter(), time.process_time()
    r = robotarium.Robotarium(
        number_of_robots=n,
        show_figure=False,
        sim_in_real_time=False,
        initial_conditions=initial(n, spacing=0.3, width=2.5, height=1.5),
    )
    uni_barrier_cert = barrier()
    position_controller = controller()
    goals = initial(n, spacing=0.3, width=2.5, height=1.5)[:2, :]
    for _ in range(round(sim_seconds / ROBOTARIUM_STEP)):
        x = r.get_poses()
        dxu = position_controller(x, goals)
        dxu = uni_barrier_cert(dxu, x)
        r.set_velocities(np.arange(n), dxu)
        r.step()
    return time.perf_counter() - start, time.process_time() - cpu


def robotarium_qp_per_robot(n: int, calls: int, seed: int = 10) -> float:
    """Seconds per robot of one barrier-certificate QP step at ``n`` robots."""
    np, _, barrier, controller, initial = _robotarium_modules()
    np.random.seed(seed)
    x = initial(n, spacing=0.2, width=2.5, height=1.5)
    goals = initial(n, spacing=0.2, width=2.5, height=1.5)[:2, :]
    uni_barrier_cert, position_controller = barrier(), controller()
    dxu = position_controller(x, goals)
    start = time.perf_counter()
    for _ in range(calls):
        uni_barrier_cert(dxu, x)
    return (time.perf_counter() - start) / (calls * n)


def _children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def mock_run(sim_seconds: float) -> tuple[float, float]:
    """(wall, CPU) seconds of a whole ``python -m bridge --mock`` Fig. 6 process for ``sim_seconds``."""
    with tempfile.TemporaryDirectory() as out:
        command = [
            sys.executable,
            "-m",
            "bridge",
            "--mock",
            "--scenario",
            "fig6_triangle_to_diamond",
            "--duration",
            str(sim_seconds),
            "--out",
            out,
        ]
        start, cpu = time.perf_counter(), _children_cpu()
        done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, check=False)
        wall, cpu = time.perf_counter() - start, _children_cpu() - cpu
    if done.returncode != 0:
        raise SystemExit(f"formation-bridge --mock failed ({done.returncode}): {done.stderr[-400:]}")
    return wall, cpu


def _runs(label: str, runs: list[tuple[float, float]]) -> tuple[float, float]:
    wall, cpu = statistics.median(w for w, _ in runs), statistics.median(c for _, c in runs)
    print(f"{label}: {wall:.3f} s wall, {cpu:.3f} s CPU (runs: {', '.join(f'{w:.3f}/{c:.3f}' for w, c in runs)})")
    return wall, cpu


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="A B pairs; medians are compared")
    parser.add_argument("--quick", action="store_true", help="CI: one pair, a short QP sample")
    args = parser.parse_args()
    repeat = 1 if args.quick else args.repeat
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"Python {platform.python_version()}"
    )
    robotarium_runs, mock_runs = [], []
    for _ in range(repeat):
        robotarium_runs.append(robotarium_run(4, SIM_SECONDS))
        mock_runs.append(mock_run(SIM_SECONDS))
    a_wall, a_cpu = _runs(
        f"Robotarium simulator, 4 robots, {SIM_SECONDS:.0f} s at 30 Hz, barrier certificates, no figure",
        robotarium_runs,
    )
    b_wall, b_cpu = _runs(
        f"formation-bridge --mock fig6, 4 robots, {SIM_SECONDS:.0f} s at 50 Hz, whole process", mock_runs
    )
    print(f"ratio mock / Robotarium: {b_wall / a_wall:.3f}x wall, {b_cpu / a_cpu:.3f}x CPU (goal <= 0.15x)")
    qp = robotarium_qp_per_robot(10, 20 if args.quick else 200)
    print(f"Robotarium barrier-certificate QP step at 10 robots: {qp * 1e6:.1f} us per robot")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
