"""The paper's figure panels from a run log: formation, trajectories, distance errors, V.

matplotlib is an optional extra (``pip install 'khepera-formation[plot]'``);
importing this module without it raises ImportError, which the CLI turns into
an install hint.
"""

from __future__ import annotations

import csv
import math
from collections import defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from .config import Config

SNAPSHOTS = 5


def _read(log_path: str | Path) -> dict[str, dict[str, list]]:
    series: dict[str, dict[str, list]] = defaultdict(lambda: defaultdict(list))
    with open(log_path, newline="", encoding="utf-8") as handle:
        reader = csv.DictReader(handle)
        for row in reader:
            if row["mode"] == "stopped" or not row["x"]:
                continue
            robot = series[row["robot"]]
            for key in ("t", "x", "y", "node_x", "node_y", "d", "V"):
                robot[key].append(float(row[key]) if row[key] else math.nan)
            robot["mode"].append(row["mode"])
    if not series:
        raise ValueError(f"{log_path}: no controlled rows to plot")
    return series


def plot_run(log_path: str | Path, out_dir: str | Path, config: Config | None = None) -> list[Path]:
    """Write formation.png, trajectories.png, distance.png and lyapunov.png into ``out_dir``."""
    series = _read(log_path)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    obstacles = list(config.obstacles) if config is not None else []
    written = []

    fig, ax = plt.subplots(figsize=(8, 5.5))
    t_end = max(max(s["t"]) for s in series.values())
    for k in range(SNAPSHOTS):
        t_snap = t_end * k / (SNAPSHOTS - 1)
        xs, ys, nx, ny = [], [], [], []
        for s in series.values():
            if not s["t"] or s["t"][0] > t_snap:
                continue
            i = min(range(len(s["t"])), key=lambda j: abs(s["t"][j] - t_snap))
            xs.append(s["x"][i])
            ys.append(s["y"][i])
            nx.append(s["node_x"][i])
            ny.append(s["node_y"][i])
        ax.scatter(nx, ny, marker="x", color="black", s=40, label="nodes" if k == 0 else None)
        ax.scatter(
            xs, ys, marker="o", facecolors="none", edgecolors="tab:blue", s=60, label="robots" if k == 0 else None
        )
        ax.annotate(f"t={t_snap:.0f}s", (min(nx or [0]), max(ny or [0]) + 0.05), fontsize=8)
    _obstacles(ax, obstacles, config)
    ax.set(title="(a) formation and its targets", xlabel="x (m)", ylabel="y (m)", aspect="equal")
    ax.legend(loc="best", fontsize=8)
    written.append(_save(fig, out / "formation.png"))

    fig, ax = plt.subplots(figsize=(8, 5.5))
    for robot, s in sorted(series.items()):
        ax.plot(s["x"], s["y"], label=f"robot {robot}")
        ax.plot(s["node_x"], s["node_y"], linestyle=":", color="grey", linewidth=0.8)
        ax.plot(s["x"][0], s["y"][0], marker="s", color="black", markersize=4)
    _obstacles(ax, obstacles, config)
    ax.set(title="(b) trajectories (dotted: nodes)", xlabel="x (m)", ylabel="y (m)", aspect="equal")
    ax.legend(loc="best", fontsize=8)
    written.append(_save(fig, out / "trajectories.png"))

    fig, ax = plt.subplots(figsize=(8, 4))
    for robot, s in sorted(series.items()):
        frozen, last = [], math.nan
        for d, mode in zip(s["d"], s["mode"], strict=True):
            last = d if mode == "attract" else last  # during avoidance the paper plots the frozen distance
            frozen.append(last)
        ax.plot(s["t"], frozen, label=f"robot {robot}")
    ax.axhline(0.02, color="grey", linestyle="--", linewidth=0.8, label="2 cm")
    ax.set(title="(c) distance to the node (frozen during avoidance)", xlabel="t (s)", ylabel="d (m)")
    ax.legend(loc="best", fontsize=8)
    written.append(_save(fig, out / "distance.png"))

    fig, ax = plt.subplots(figsize=(8, 4))
    for robot, s in sorted(series.items()):
        ax.plot(s["t"], s["V"], label=f"robot {robot}")
    ax.set(title="(d) Lyapunov function V = θ̃²/2", xlabel="t (s)", ylabel="V (rad²)", yscale="symlog", ylim=(0, None))
    ax.set_yscale("symlog", linthresh=1e-3)
    ax.legend(loc="best", fontsize=8)
    written.append(_save(fig, out / "lyapunov.png"))
    return written


def _obstacles(ax, obstacles, config) -> None:
    for o in obstacles:
        ax.add_patch(plt.Circle((o.x, o.y), o.radius, color="tab:red", alpha=0.6))
        if config is not None:
            r_i = o.radius + config.controller.robot_radius + config.controller.delta
            ax.add_patch(plt.Circle((o.x, o.y), r_i, color="tab:red", fill=False, linestyle="--", linewidth=0.8))
    if config is not None:
        a = config.arena
        ax.plot(
            [a.x_min, a.x_max, a.x_max, a.x_min, a.x_min],
            [a.y_min, a.y_min, a.y_max, a.y_max, a.y_min],
            color="black",
            linewidth=0.8,
        )


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
