"""Benchmark: agents as processes over Zenoh (issue 15): message rates, delay/loss tolerance, scale.

Every run is ``bridge.distributed.coordinator.run_mock``, the path of
``formation-bridge --agents zenoh --mock --realtime``: one ``formation-agent`` process per robot on
its emulated robot's TCP port, the bridge a Zenoh router on a free local port, real time.

* ``rates``: the Fig. 6-like triangle (3 robots); messages and bytes per robot per second, from the
  bridge's counters and the sizes of the messages as encoded;
* ``sweep``: the triangle with injected delay and loss on every message; whether it converges (every
  robot within 3 cm of its node at the end), collisions, the closest two robots came;
* ``scale``: ``--robots`` agents (30) at a 100 ms period on this machine: admitted throughout?
  convergence, overruns, how old the states were when the bridge logged them;
* ``paper``: what ``N`` robots cost in messages and bandwidth (no run: the key space's arithmetic,
  with the measured message sizes), against the one-process loop.

Usage: python bench/bench_distributed.py [rates|sweep|scale|paper|all] [--full] [--claim-max-age 3] [--delay S]
       [--robots 30] [--duration S]
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bridge.config import load_config
from bridge.control.formation import TargetState
from bridge.distributed.coordinator import Coordinator, run_mock
from bridge.distributed.keys import (
    ClaimMessage,
    HelloMessage,
    PoseMessage,
    StateMessage,
    StructureMessage,
    config_sections,
    encode,
)
from bridge.runlog import RunLog
from bridge.scenarios import scenario_path
from hil.labs import triangle

TRIANGLE: dict[str, Any] = triangle()
CONVERGED = 0.03
"""m: a robot this close to its node at the end has converged."""
AGENT_HOST, AGENT_PID = "khepera3", 123456
"""How an agent names itself (``host-<id>:pid``): a host name of a robot's computer, a six-digit pid."""
IN_PROCESS_STEP = 478e-6
"""s per robot-step of the one-process loop at 100 robots (issue 12's measure)."""


def crowd(robots: int) -> dict[str, Any]:
    """``robots`` robots on a grid joining two rings of nodes around a slowly circling target (6 m × 6 m)."""
    inner = min(10, robots)
    nodes = [{"distance": 0.8, "angle": 2 * math.pi * k / inner} for k in range(inner)]
    outer = robots - inner
    nodes += [{"distance": 1.6, "angle": 2 * math.pi * k / max(1, outer)} for k in range(outer)]
    columns = math.ceil(math.sqrt(robots))
    rows = math.ceil(robots / columns)
    poses = {
        str(i + 1): [
            0.6 + (i % columns) * 4.8 / max(1, columns - 1),
            0.6 + (i // columns) * 4.8 / max(1, rows - 1),
            0.0,
        ]
        for i in range(robots)
    }
    return {
        **TRIANGLE,
        "control_period": 0.1,
        "arena": {"x_min": 0.0, "x_max": 6.0, "y_min": 0.0, "y_max": 6.0},
        "robots": [{"id": str(i + 1), "priority": i + 1} for i in range(robots)],
        "formation": {"assignment": "greedy", "nodes": nodes},
        "trajectory": {"type": "circle", "center": [3.0, 3.0], "radius": 0.3, "start_angle": 0.0, "speed": 0.02},
        "simulation": {"seed": 1, "pose_noise": {"position": 0.002, "heading": 0.0087}, "initial_poses": poses},
    }


def run(scenario: dict[str, Any], duration: float, on_step: Any = None, **distributed: Any) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="bench-distributed-") as folder:
        path = Path(folder) / "scenario.yaml"
        path.write_text(yaml.safe_dump({**scenario, "distributed": distributed}))
        config = load_config(path, require_simulation=True)
        run_log = RunLog(None)
        started = time.monotonic()
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        bridge_cpu = time.process_time()
        summary, _ = run_mock(config, path, run_log, duration, on_step=on_step)
        summary["bridge_cpu"] = time.process_time() - bridge_cpu
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        summary["wall"] = time.monotonic() - started
        summary["agents_cpu"] = after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime
        return summary


def sizes(nodes: int, robots: int) -> dict[str, int]:
    """Bytes of each message as encoded, for a formation of ``nodes`` nodes and ``robots`` robots."""
    stamp = time.time()
    structure = StructureMessage(
        12.34,
        stamp,
        {k: TargetState(1.2345, 0.9876, 1.5707, 0.042, 0.07) for k in range(nodes)},
        {str(i + 1): i + 1 for i in range(robots)},
        "0123abcd",
        {str(i + 1): f"{AGENT_HOST}-{i + 1}:{AGENT_PID}" for i in range(robots)},
    )
    agent = f"{AGENT_HOST}-12:{AGENT_PID}"
    sections = config_sections(load_config(scenario_path("fig6_triangle_to_diamond")))
    claim = ClaimMessage("12", 12, tuple((k, 0.123456) for k in range(nodes)), 3, 12.34, stamp)
    state_fields = {"x": 1.23456, "y": 0.98765, "theta": -2.1234, "node": 3, "node_x": 1.2, "node_y": 0.9}
    state_fields.update(obstacle="", d=0.012345, V=0.000123, v=0.0421, omega=0.0712, left=9123, right=9456)
    state_fields.update(safety="", priority=12, switches=0)
    return {
        "pose": len(encode(PoseMessage("12", 1.23456, 0.98765, -2.1234, stamp))),
        "structure": len(encode(structure)),
        "claim": len(encode(claim)),
        "state": len(encode(StateMessage("12", 12.34, stamp, "attract", state_fields, agent, "0123abcd"))),
        "hello (once a second)": len(encode(HelloMessage("12", agent, stamp, {name: "0123abcd" for name in sections}))),
    }


def rates(duration: float) -> None:
    summary = run(TRIANGLE, duration)
    messages = summary["messages"]
    seconds = summary["end_time"] or duration
    n, rate = 3, 1 / TRIANGLE["control_period"]
    size = sizes(3, n)
    print(f"rates: {n} robots, {rate:.0f} Hz, {seconds:.0f} s; verdict {summary['verdict']}")
    print(
        f"  bridge sent {messages['sent'] / seconds:.0f} msg/s ({messages['sent_bytes'] / seconds / 1000:.1f} kB/s), "
        f"received {messages['received'] / seconds:.0f} msg/s ({messages['received_bytes'] / seconds / 1000:.1f} kB/s)"
    )
    print(f"  message sizes (bytes): {size}")
    print(
        f"  CPU of the agent processes: {summary['agents_cpu'] / n:.1f} s each for {summary['wall']:.0f} s of wall time"
    )
    out = rate * (size["claim"] + size["state"])
    into = rate * (n * size["pose"] + size["structure"] + (n - 1) * size["claim"])
    print(
        f"  per robot: sends 2 msg/period = {2 * rate:.0f} msg/s, {out / 1000:.1f} kB/s; "
        f"receives {n + n:.0f} msg/period = {2 * n * rate:.0f} msg/s, {into / 1000:.1f} kB/s"
    )


def sweep(full: bool, duration: float, claim_max_age: float, delays: tuple[float, ...] | None) -> None:
    delays = delays or ((0.0, 0.05, 0.1, 0.2, 0.3) if full else (0.0, 0.05, 0.1))
    losses = (0.0, 0.1, 0.3, 0.5) if full else (0.0, 0.1, 0.3)
    print(
        f"sweep: triangle, 50 ms period, claim_max_age {claim_max_age:g} periods, {duration:.0f} s; "
        f"converged = every robot within {CONVERGED * 100:.0f} cm"
    )
    print(
        "| delay | loss | converged | last robot settled (2 cm) | worst final error | collisions "
        "| min robot clearance | agents out |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for delay in delays:
        for loss in losses:
            summary = run(TRIANGLE, duration, delay=delay, loss=loss, seed=3, claim_max_age=claim_max_age)
            errors = [s["final_error"] for s in summary["robots"].values()]
            worst = math.inf if None in errors else max(errors)
            clearance = min(s["min_robot_clearance"] for s in summary["robots"].values())
            out = sum(1 for e in summary["events"] if e["event"].startswith("agent out"))
            settles = [s["settle_time_after_start"] for s in summary["robots"].values()]
            settled = "never" if None in settles else f"{max(settles):.1f} s"
            print(
                f"| {delay * 1000:.0f} ms | {loss:.0%} | {'yes' if worst <= CONVERGED else 'NO'} | {settled} | "
                f"{worst * 100:.1f} cm | {summary['collisions']['total']} | {clearance * 100:.1f} cm | {out} |",
                flush=True,
            )


def scale(robots: int, duration: float) -> None:
    ages: list[float] = []
    last: dict[str, float] = {}
    repeats = [0, 0]

    def sample(coordinator: Coordinator, t: float) -> None:
        now = time.time()
        for rid, (message, _) in list(coordinator.states.items()):
            ages.append(now - message.stamp)
            repeats[0] += last.get(rid) == message.stamp  # no new state since the bridge's last step: a late agent
            repeats[1] += 1
            last[rid] = message.stamp

    load_before = os.getloadavg()[0]
    summary = run(crowd(robots), duration, sample, start_timeout=180.0)  # 30 interpreters start on 2 cores
    errors = [s["final_error"] for s in summary["robots"].values()]
    converged = sum(1 for e in errors if e is not None and e <= CONVERGED)
    out = [e for e in summary["events"] if e["event"].startswith("agent out")]
    print(
        f"scale: {robots} agent processes, 100 ms period, {duration:.0f} s (load before {load_before:.1f}, "
        f"after {os.getloadavg()[0]:.1f}); wall {summary['wall']:.0f} s including start-up"
    )
    print(
        f"  {converged} of {robots} within {CONVERGED * 100:.0f} cm at the end; "
        f"collisions {summary['collisions']['total']}; agents put out {len(out)}; overruns {summary['overruns']}"
    )
    print(f"  bridge steps at which an agent had published no new state since the last: {repeats[0]} of {repeats[1]}")
    if ages:
        ages.sort()
        print(
            f"  age of the latest state when logged: median {statistics.median(ages) * 1000:.0f} ms, "
            f"95 % {ages[int(0.95 * len(ages))] * 1000:.0f} ms, max {ages[-1] * 1000:.0f} ms"
        )
    print(
        f"  CPU: agent processes {summary['agents_cpu'] / robots:.1f} s each, the bridge (with the emulated robots) "
        f"{summary['bridge_cpu']:.1f} s, for {summary['wall']:.0f} s wall"
    )
    messages = summary["messages"]
    seconds = summary["end_time"] or duration
    print(f"  bridge: sent {messages['sent'] / seconds:.0f} msg/s, received {messages['received'] / seconds:.0f} msg/s")


def paper(robots: int = 1000, period: float = 0.02) -> None:
    """The key space's arithmetic at ``robots`` robots (one node each), against the one-process loop."""
    size = sizes(robots, robots)
    rate = 1 / period
    pose_out = robots * rate
    delivered = robots * rate * (robots * 2 + 1)  # every agent takes every pose, every claim, the structure
    per_agent_in = rate * (robots * (size["pose"] + size["claim"]) + size["structure"])
    print(f"paper: {robots} robots at {period * 1000:.0f} ms, one node each, every agent subscribing to everything")
    print(f"  sizes at that scale (bytes): {size}")
    print(f"  bridge publishes {pose_out + rate:.0f} msg/s; agents publish {2 * robots * rate:.0f} msg/s")
    print(
        f"  delivered to agents: {delivered:.2e} msg/s; each agent takes {per_agent_in / 1e6:.1f} MB/s "
        f"(the structure alone: {size['structure'] * rate / 1e6:.2f} MB/s)"
    )
    local = 20  # neighbours within the 1 m perception range, in a dense flotilla
    print(
        f"  with claims and poses by region (formation/<name>/cell/<i>/<j>/…, {local} neighbours): "
        f"{robots * rate * (2 * local + 1):.2e} msg/s delivered, "
        f"{rate * local * (size['pose'] + size['claim']) / 1e3:.0f} kB/s "
        "per agent; but greedy Algorithm 1 needs the claims of every higher-priority robot, so a claim "
        "stays global (O(N) per agent) unless the assignment is made local too"
    )
    print(
        f"  one-process loop: {robots} x {IN_PROCESS_STEP * 1e6:.0f} us = {robots * IN_PROCESS_STEP * 1000:.0f} ms "
        f"per step against a {period * 1000:.0f} ms period (and its per-robot cost grows with N)"
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("what", nargs="?", default="all", choices=("rates", "sweep", "scale", "paper", "all"))
    parser.add_argument("--full", action="store_true", help="sweep: the whole grid of delays and losses")
    parser.add_argument("--claim-max-age", type=float, default=3.0, help="sweep: distributed.claim_max_age (periods)")
    parser.add_argument(
        "--delay", type=float, action="append", default=[], help="sweep: only this delay (s), repeatable"
    )
    parser.add_argument("--robots", type=int, default=30, help="scale: agent processes (default 30)")
    parser.add_argument("--duration", type=float, help="s per run (default: 12 rates, 20 sweep, 60 scale)")
    args = parser.parse_args()
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"Python {platform.python_version()}"
    )
    if args.what in ("rates", "all"):
        rates(args.duration or 12.0)
    if args.what in ("sweep", "all"):
        sweep(args.full, args.duration or 20.0, args.claim_max_age, tuple(args.delay) or None)
    if args.what in ("scale", "all"):
        scale(args.robots, args.duration or 60.0)
    if args.what in ("paper", "all"):
        paper()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
