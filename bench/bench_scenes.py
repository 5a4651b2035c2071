"""The scene sweep: N generated scenes across the classes of hil/scenes.py, judged on ground truth.

Each class gets an equal share of the N scenes (the first classes one more when N does not divide),
drawn from ``--seed`` upward; scenes impossible by construction are skipped and counted as rejected
(they do not count toward N). Every scene runs in mock mode on a virtual clock through the driver and
the emulated firmware. Prints a Markdown table per class: scenes run, rejected, scenes with a
collision, with a stuck robot, with a node not held at the end, whose summary verdict disagrees with
the truth (OK with a failure on truth, or FAILED without one), pass rate, and the wall time of its
runs (s, summed over the scenes, so it does not depend on ``--jobs``); then the machine.

``--failures FILE`` appends every failing scene (class, seed, the scene as YAML, what failed) to FILE.

Usage: python bench/bench_scenes.py [--scenes 1000] [--jobs 1] [--classes a,b] [--seed 0] [--failures F]
"""

from __future__ import annotations

import argparse
import itertools
import logging
import math
import multiprocessing
import os
import platform
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from hil.scenes import CLASSES, Rejected, Scene, failure_kind, generate, run_scene


@dataclass
class ClassTally:
    """One class's figures: counts of scenes, wall time s."""

    run: int = 0
    rejected: int = 0
    kinds: dict[str, int] = field(default_factory=dict)
    passed: int = 0
    wall: float = 0.0


def draw(classes: list[str], count: int, first_seed: int) -> tuple[list[Scene], dict[str, int]]:
    """``count`` runnable scenes over ``classes`` (taking turns) and the number rejected per class."""
    share = {c: count // len(classes) + (1 if k < count % len(classes) else 0) for k, c in enumerate(classes)}
    picked: list[Scene] = []
    rejected = dict.fromkeys(classes, 0)
    for scene_class in classes:
        seed, found = first_seed, 0
        while found < share[scene_class]:
            scene = generate(scene_class, seed)
            if isinstance(scene, Rejected):
                rejected[scene_class] += 1
            else:
                picked.append(scene)
                found += 1
            seed += 1
    by_class = [[s for s in picked if s.scene_class == c] for c in classes]
    interleaved = [s for group in itertools.zip_longest(*by_class) for s in group if s is not None]
    return interleaved, rejected  # round-robin: a sweep cut short still covers every class


def _run(scene: Scene) -> tuple[Scene, list[str], float]:
    logging.disable(logging.WARNING)  # the runtime's stuck/oscillating warnings: the judge reports them
    outcome = run_scene(scene)
    return scene, outcome.failures, outcome.wall_time


def outcomes(scenes: list[Scene], jobs: int) -> Iterator[tuple[Scene, list[str], float]]:
    """Each scene run and judged, in any order when ``jobs`` > 1."""
    if jobs <= 1:
        yield from map(_run, scenes)
        return
    with multiprocessing.Pool(jobs) as pool:
        yield from pool.imap_unordered(_run, scenes)


def append_failure(path: Path, scene: Scene, failures: list[str]) -> None:
    """Append one failing scene to ``path`` (Markdown: class, seed, what failed, the scene as YAML)."""
    text = [f"\n### {scene.scene_class}, seed {scene.seed} (bench/bench_scenes.py, hil/scenes.py)\n"]
    text += [f"- {f.split(': ', 1)[1]}" for f in failures]
    text += ["", "```yaml", yaml.safe_dump(scene.spec, sort_keys=False, default_flow_style=None, width=120).rstrip()]
    text += ["```", ""]
    with path.open("a", encoding="utf-8") as handle:
        handle.write("\n".join(text))


def table(tallies: dict[str, ClassTally]) -> list[str]:
    lines = [
        "| class | scenes run | rejected | collisions | stuck | not on node | summary disagrees | pass rate "
        "| wall time |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    total = ClassTally()
    for name, tally in [*tallies.items(), ("all", total)]:
        if name != "all":
            total.run += tally.run
            total.rejected += tally.rejected
            total.passed += tally.passed
            total.wall += tally.wall
            for kind, n in tally.kinds.items():
                total.kinds[kind] = total.kinds.get(kind, 0) + n
        rate = pass_rate(tally.passed, tally.run)
        k = tally.kinds
        lines.append(
            f"| {name} | {tally.run} | {tally.rejected} | {k.get('collision', 0)} | {k.get('stuck', 0)} | "
            f"{k.get('not on node', 0)} | {k.get('summary', 0)} | {rate} | {tally.wall:.0f} s |"
        )
    return lines


def pass_rate(passed: int, run: int) -> str:
    """The share of scenes passed, in %, to 0.1 and rounded down: "100 %" only when none failed
    (997 of 1000 is "99.7 %", not "100 %")."""
    if not run:
        return "-"
    return f"{math.floor(1000 * passed / run) / 10:g} %"


def machine() -> str:
    """The processor (``platform.processor()``, else the CPU model Linux reports), cores and Python."""
    name = platform.processor()
    cpuinfo = Path("/proc/cpuinfo")
    if not name and cpuinfo.exists():
        models = [
            line.split(":", 1)[1].strip() for line in cpuinfo.read_text().splitlines() if line.startswith("model name")
        ]
        name = models[0] if models else ""
    return f"{name or platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenes", type=int, default=1000, help="scenes to run (rejected ones not counted)")
    parser.add_argument("--jobs", type=int, default=1, help="processes (the machine is shared: default 1)")
    parser.add_argument("--classes", default=",".join(CLASSES), help="comma-separated classes")
    parser.add_argument("--seed", type=int, default=0, help="first seed of every class")
    parser.add_argument("--failures", type=Path, help="append failing scenes (YAML) to this Markdown file")
    args = parser.parse_args(argv)
    classes = [c.strip() for c in args.classes.split(",") if c.strip()]
    unknown = [c for c in classes if c not in CLASSES]
    if unknown or not classes or args.scenes < 1 or args.jobs < 1:
        parser.error(f"--classes: expected some of {', '.join(CLASSES)}; --scenes, --jobs >= 1 (got {unknown})")
    began = time.perf_counter()
    scenes, rejected = draw(classes, args.scenes, args.seed)
    tallies = {c: ClassTally(rejected=rejected[c]) for c in classes}
    for scene, failures, wall in outcomes(scenes, args.jobs):
        tally = tallies[scene.scene_class]
        tally.run += 1
        tally.wall += wall
        tally.passed += not failures
        for kind in {failure_kind(f) for f in failures}:
            tally.kinds[kind] = tally.kinds.get(kind, 0) + 1
        if failures and args.failures:
            append_failure(args.failures, scene, failures)
        kinds = ",".join(sorted({failure_kind(f) for f in failures})) or "pass"
        first = f": {failures[0].split(': ', 1)[1]}" if failures else ""
        print(f"{scene.label} [{kinds}] {wall:.1f} s{first}", file=sys.stderr, flush=True)
    print("\n".join(table(tallies)))
    print(
        f"\n{len(scenes)} scenes in {time.perf_counter() - began:.0f} s wall with --jobs {args.jobs}, "
        f"seeds from {args.seed}; machine: {machine()}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
