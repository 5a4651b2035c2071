"""How far each pose source's poses are from the truth after 60 s of Fig. 6, in mock mode.

Runs the Fig. 6 scenario (four robots, 70 s) three times on the emulated robots, once per pose source:
``sim`` (the truth plus the scenario's 2 mm / 0.5° of noise: the baseline), ``camera`` (the synthetic
ceiling camera through the tracker) and ``odometry`` (each robot's encoders through the driver,
dead-reckoned from its start; the emulated wheels differ from nominal as ``simulation.wheels``
says). Prints, per robot, the distance between the pose the controller used and the truth at
t = 60 s (robot 4 joins at 40 s: 20 s of driving), the worst over the run, and the run's verdict, as a
Markdown table for README.

Usage: python bench/bench_odometry.py [--at 60] [--no-camera]
"""

from __future__ import annotations

import argparse
import csv
import math
import platform
import tempfile
from pathlib import Path

import yaml

from bridge.config import parse_config
from bridge.mock import run_mock
from bridge.runlog import RunLog
from bridge.scenarios import FOLDER


def run(source: str, at: float, folder: Path) -> tuple[dict[str, float], dict[str, float], str]:
    """Per robot: pose error (m) at ``at`` s, the worst over the run (m); and the verdict."""
    data = yaml.safe_load((FOLDER / "fig6_triangle_to_diamond.yaml").read_text())
    data["pose_source"] = "sim" if source == "sim" else source
    if source == "camera":
        data["camera"] = {}
    config = parse_config(data, f"fig6 ({source})", require_simulation=True)
    log_path = folder / f"{source}.csv"
    log = RunLog(log_path)
    try:
        summary = run_mock(config, log)
    finally:
        log.close()
    errors: dict[str, float] = {}
    with log_path.open(newline="") as handle:
        for row in csv.DictReader(handle):
            if row["x"] and row["x_true"] and abs(float(row["t"]) - at) < 1e-6:
                errors[row["robot"]] = math.hypot(
                    float(row["x"]) - float(row["x_true"]), float(row["y"]) - float(row["y_true"])
                )
    worst = {rid: stats["pose_error"]["max"] for rid, stats in summary["robots"].items() if stats["pose_error"]}
    return errors, worst, summary["verdict"]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--at", type=float, default=60.0, help="time of the reading, s (default 60)")
    parser.add_argument("--no-camera", action="store_true", help="skip the camera run (the slowest)")
    args = parser.parse_args()
    sources = ["sim", "odometry"] if args.no_camera else ["sim", "camera", "odometry"]
    print(f"Fig. 6 in mock mode, pose error against the truth at t = {args.at:g} s and the worst over 70 s")
    print(f"machine: {platform.processor() or platform.machine()}, Python {platform.python_version()}\n")
    print("| pose source | robot 1 | robot 2 | robot 3 | robot 4 (from 40 s) | worst | verdict |")
    print("|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for source in sources:
            errors, worst, verdict = run(source, args.at, Path(tmp))
            cells = [f"{errors[r] * 1000:.1f} mm" if r in errors else "—" for r in ("1", "2", "3", "4")]
            print(f"| {source} | {' | '.join(cells)} | {max(worst.values()) * 1000:.1f} mm | {verdict} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
