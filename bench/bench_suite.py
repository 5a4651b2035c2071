"""The default test suite's wall time: the way it runs now against the way it ran before.

Issue 14's goal: the default ``python -m pytest -q`` in <= 150 s on a 2-core machine. Each
configuration is one whole run of the suite in a fresh process, the configurations alternating
(A B A B) so that the machine's load falls on all of them alike. A configuration is
WORKERS:DIST:IDLE: the number of pytest-xdist workers, the distribution (``worksteal``: any test on
any worker, as before; ``loadgroup``: the wall-clock tests in their two lanes, ``conftest.py``) and
whether the tests outside the lanes run at idle CPU priority (``TESTS_IDLE_PRIORITY``). The
baseline, first, is the suite as it ran before: 2 workers, worksteal, no idle priority. Printed per
run: wall seconds, passed, failed, and the failing tests' names: on a loaded machine a real-time
test may miss its period, and a run that is fast but fails does not count.

Usage: python bench/bench_suite.py [--runs 2] [--configs 2:worksteal:off,4:loadgroup:on]
"""

from __future__ import annotations

import argparse
import os
import platform
import re
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SUMMARY = re.compile(r"(\d+) (passed|failed|error|errors)")
Config = tuple[int, str, bool]
"""Workers, distribution, idle priority."""


def run_suite(workers: int, dist: str, idle: bool) -> tuple[float, dict[str, int], list[str]]:
    """One whole default suite on ``workers`` workers distributed by ``dist``: wall seconds, outcome
    counts, failing tests."""
    env = dict(os.environ, TESTS_IDLE_PRIORITY="1" if idle else "0")
    command = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-n", str(workers), "--dist", dist]
    start = time.perf_counter()
    done = subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - start
    last = done.stdout.strip().splitlines()[-1] if done.stdout.strip() else done.stderr[-300:]
    counts = {kind: int(n) for n, kind in SUMMARY.findall(last)}
    summary = (line.split() for line in done.stdout.splitlines() if line.startswith(("FAILED ", "ERROR ")))
    failing = [words[1] for words in summary if "::" in words[1]]  # not the captured log's ERROR lines
    return wall, counts, failing


def _label(config: Config) -> str:
    workers, dist, idle = config
    return f"{workers} workers, {dist}, idle priority {'on' if idle else 'off'}"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=2, help="runs of each configuration")
    parser.add_argument(
        "--configs",
        default="2:worksteal:off,4:loadgroup:on",
        help="comma-separated WORKERS:DIST:IDLE, DIST worksteal or loadgroup, IDLE on or off",
    )
    args = parser.parse_args()
    configs: list[Config] = []
    for item in args.configs.split(","):
        workers, dist, idle = ([*item.split(":"), "", ""])[:3]
        if not workers.isdigit() or dist not in ("worksteal", "loadgroup") or idle not in ("on", "off"):
            parser.error(f"--configs: {item!r} is not WORKERS:DIST:IDLE (e.g. 4:loadgroup:on)")
        configs.append((int(workers), dist, idle == "on"))
    machine = platform.processor() or platform.machine()
    print(f"machine: {machine}, {os.cpu_count()} cores, Python {platform.python_version()}")
    walls: dict[Config, list[float]] = {c: [] for c in configs}
    clean: dict[Config, int] = dict.fromkeys(configs, 0)
    for run in range(args.runs):
        for config in configs:
            wall, counts, failing = run_suite(*config)
            walls[config].append(wall)
            clean[config] += not failing and counts.get("failed", 0) == 0
            print(f"run {run + 1}: {_label(config):42s} {wall:6.1f} s  {counts}  {' '.join(failing)}", flush=True)
    base = statistics.median(walls[configs[0]])
    print(f"\n{'configuration':42s} {'median wall':>11s} {'ratio':>6s} {'runs without a failure':>23s}")
    for config in configs:
        median = statistics.median(walls[config])
        print(f"{_label(config):42s} {median:9.1f} s {median / base:6.2f} {clean[config]:>10d} of {args.runs}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
