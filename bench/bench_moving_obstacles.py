"""Moving obstacles: the least clearance to an obstacle crossing the formation, with and without the rule.

The triangle of hil/labs.py's ``CROSSING`` (4.2 cm/s along +x) is crossed by an obstacle at 2, 3.5 and
5 cm/s, from below and from above, in mock mode through the driver and the emulated firmware. Each
crossing runs with the project's rule (the obstacle avoided around where it is now, R_O grown by
|v| × ``controller.reaction_time``, 2 s) and with the paper's static rule (no growth: reaction_time
1 ms), and once at 5 cm/s through the synthetic camera. Prints, as a Markdown table for README, the
least clearance between any robot body and the obstacle on the world's truth, and each run's verdict.

Usage: python bench/bench_moving_obstacles.py [--no-camera]
"""

from __future__ import annotations

import argparse
import platform
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bridge.config import parse_config
from bridge.mock import run_mock
from bridge.runlog import RunLog
from hil.labs import DOWN, UP, crossing

PAPER = 0.001
"""s: the reaction time that stands for the paper's static rule (the circle grows by 0.05 mm at 5 cm/s)."""


def least_clearance(data: dict, camera: bool) -> tuple[float, str]:
    """m, the least robot-obstacle clearance on truth, and the verdict of one run."""
    summary = run_mock(parse_config(data, "crossing", require_simulation=True), RunLog(None), camera=camera)
    return min(s["min_obstacle_clearance"] for s in summary["robots"].values()), summary["verdict"]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--no-camera", action="store_true", help="skip the camera run (the slowest)")
    args = parser.parse_args()
    print(f"machine: {platform.processor() or platform.machine()}, Python {platform.python_version()}\n")
    print("| obstacle speed | from | poses | swept circle (2 s) | paper's static circle |")
    print("|---|---|---|---|---|")
    runs = [(v, h, False) for v in (0.02, 0.035, 0.05) for h in (UP, DOWN)]
    runs += [] if args.no_camera else [(0.05, UP, True)]
    for speed, heading, camera in runs:
        ours, verdict = least_clearance(crossing(speed, heading), camera)
        paper, paper_verdict = least_clearance(crossing(speed, heading, controller={"reaction_time": PAPER}), camera)
        side = "below" if heading == UP else "above"
        poses = "camera" if camera else "truth + 2 mm noise"
        print(
            f"| {speed * 100:.1f} cm/s | {side} | {poses} | {ours * 100:.1f} cm ({verdict}) | "
            f"{paper * 100:.1f} cm ({paper_verdict.split(':')[0]}) |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
