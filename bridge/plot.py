"""The paper's figure panels from a run log: formation, trajectories, distance errors, V.

Every logged row is drawn, stopped ones included: a robot the safety stopped is drawn where it
stood (red on the trajectories, grey on its distance panel), not left out. The distance panel
shows the distance the controller had, in every mode (not the paper's distance frozen during
avoidance, which hid robots a metre from their nodes), on a log scale so that millimetres and
metres both read, with each robot's mode shaded behind it. The formation panel draws the robots
as bodies of ``robot_geometry.body_radius`` and, at each snapshot, the structure's polygon and its
main target.

matplotlib is an optional extra (``pip install 'khepera-formation[plot]'``);
importing this module without it raises ImportError, which the CLI turns into
an install hint.
"""

from __future__ import annotations

import csv
import math
import os
from collections import defaultdict
from collections.abc import Iterable
from pathlib import Path
from typing import Any, NamedTuple

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.patches import Circle as Disc
from matplotlib.patches import Patch, Polygon

from .config import Config
from .control.formation import Formation
from .runlog import SETTLE_TOLERANCE

SNAPSHOTS = 5
BODY_RADIUS = 0.065
"""m: the body drawn when the run's configuration is not known (a Khepera III is 13 cm across)."""
D_FLOOR = 1e-4
"""m: distances below this are drawn at it (a log axis has no zero)."""
NODE_MATCH = 0.01
"""m: the log's node positions must lie this close to the configuration's for its target to be drawn."""
SHADES = {
    "avoid-attractive": ("tab:orange", "avoid-attractive"),
    "avoid-repulsive": ("tab:red", "avoid-repulsive"),
    "avoid-hold": ("tab:purple", "holding the orbit (node inside an obstacle)"),
    "park": ("tab:green", "parked (no node)"),
    "stopped": ("0.35", "safety-stopped"),
    "idle": ("tab:blue", "no node"),
}
"""Shaded mode → (colour, legend label); ``attract`` is not shaded."""
COLUMNS = ("t", "x", "y", "theta", "node_x", "node_y", "d", "V")


def _read(log_path: str | Path) -> dict[str, dict[str, list[Any]]]:
    """Robot id → column → values (floats, NaN when empty; ``node``, ``mode`` and ``safety`` as text).

    From a run log (CSV) or a recording (``.mcap``: its ``/robot/<id>/control`` messages, the same rows).
    """
    if Path(log_path).suffix == ".mcap":
        from .replay import recorded_rows

        return _series(recorded_rows(log_path), log_path)
    with open(log_path, newline="", encoding="utf-8") as handle:
        reader = csv.DictReader(handle)
        missing = [c for c in ("robot", "t", "x", "y") if c not in (reader.fieldnames or [])]
        if missing:
            raise ValueError(f"{log_path}: not a run log: it has no {', '.join(missing)} column (a run's run.csv has)")
        return _series(reader, log_path)


def _series(rows: Iterable[dict[str, Any]], log_path: str | Path) -> dict[str, dict[str, list[Any]]]:
    """:func:`_read`'s series from rows whose values are text (a CSV's) or numbers (a recording's, None for none)."""
    series: dict[str, dict[str, list[Any]]] = defaultdict(lambda: defaultdict(list))
    for row in rows:
        robot = series[str(row["robot"])]
        for key in COLUMNS:
            value = row.get(key)
            robot[key].append(math.nan if value is None or value == "" else float(value))
        for key in ("node", "mode", "safety"):
            value = row.get(key)
            robot[key].append("" if value is None else str(value))
    if not any(not math.isnan(x) for s in series.values() for x in s["x"]):
        raise ValueError(f"{log_path}: no row with a pose to plot")
    return series


def shade_of(mode: str, safety: str) -> str:
    """The shade of one row: its mode, ``stopped`` for a safety stop, ``idle`` stopped without a node."""
    if mode == "stopped":
        return "stopped" if safety else "idle"
    return mode


def spans(times: list[float], values: list[str]) -> list[tuple[float, float, str]]:
    """Consecutive rows of equal value as (start s, end s, value); a span ends where the next begins."""
    result: list[tuple[float, float, str]] = []
    for i, (t, value) in enumerate(zip(times, values, strict=True)):
        end = times[i + 1] if i + 1 < len(times) else t
        if result and result[-1][2] == value:
            result[-1] = (result[-1][0], end, value)
        else:
            result.append((t, end, value))
    return result


def plot_run(log_path: str | Path, out_dir: str | Path, config: Config | None = None) -> list[Path]:
    """Write the :data:`PANELS` (formation.png, trajectories.png, distance.png, lyapunov.png) into ``out_dir``.

    ``log_path`` is a run log (CSV) or a recording (``run.mcap``)."""
    series = _read(log_path)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    colours = {robot: f"C{i % 10}" for i, robot in enumerate(sorted(series))}
    return [
        _save(_formation(series, colours, config), out / "formation.png"),
        _save(_trajectories(series, colours, config), out / "trajectories.png"),
        _save(_distances(series, colours), out / "distance.png"),
        _save(_lyapunov(series, colours), out / "lyapunov.png"),
    ]


class _Snap(NamedTuple):
    """One robot at a snapshot: pose (m, m, rad), the node it follows and where (m), safety-stopped."""

    x: float
    y: float
    theta: float
    node: str
    node_x: float
    node_y: float
    stopped: bool


def _formation(series: dict[str, dict[str, list[Any]]], colours: dict[str, str], config: Config | None) -> Any:
    fig, ax = plt.subplots(figsize=(8, 5.5))
    radius = config.geometry.body_radius if config is not None else BODY_RADIUS
    formation = Formation(config.formation.trajectory, config.formation.nodes) if config is not None else None
    t_end = max(t for s in series.values() for t in s["t"])
    labels: list[tuple[tuple[float, float], list[float]]] = []  # where, and the snapshots' times there
    for k in range(SNAPSHOTS):
        t_snap = t_end * k / (SNAPSHOTS - 1)
        snaps = _snapshot(series, t_snap)
        top = _structure(ax, snaps, formation, t_snap, labelled=k == 0)
        if top is not None:
            # a structure that stood still between snapshots: one label with both times, not two on top of each other
            same = next((times for at, times in labels if math.dist(at, top) < radius), None)
            if same is None:
                labels.append(((top[0], top[1]), [t_snap]))
            else:
                same.append(t_snap)
        for robot, snap in sorted(snaps.items()):
            _body(ax, snap, colours[robot], radius, alpha=0.3, widths=(1.2, 1.0))
    for (x, y), times in labels:
        text = "t=" + ", ".join(f"{t:.0f}" for t in times) + "s"
        ax.annotate(text, (x, y + radius), ha="center", va="bottom", fontsize=8)
    _obstacles(ax, config)
    ax.set(title="(a) robots (bodies; red edge: stopped), structure and main target", xlabel="x (m)", ylabel="y (m)")
    ax.set_aspect("equal")
    ax.autoscale_view()
    handles, _ = ax.get_legend_handles_labels()
    handles += [Patch(color=colour, alpha=0.3, label=f"robot {robot}") for robot, colour in colours.items()]
    ax.legend(handles=handles, loc="best", fontsize=7)
    return fig


def _body(ax: Any, snap: _Snap, colour: str, radius: float, *, alpha: float, widths: tuple[float, float]) -> None:
    """A robot's body (``radius`` m, its edge red when stopped) and its heading; ``widths``: the edge's
    and the heading's lines, points."""
    edge = "tab:red" if snap.stopped else colour
    ax.add_patch(Disc((snap.x, snap.y), radius, facecolor=colour, alpha=alpha, edgecolor=edge, lw=widths[0]))
    if not math.isnan(snap.theta):
        tip = (snap.x + radius * math.cos(snap.theta), snap.y + radius * math.sin(snap.theta))
        ax.plot([snap.x, tip[0]], [snap.y, tip[1]], color=edge, linewidth=widths[1])


def _snapshot(series: dict[str, dict[str, list[Any]]], t_snap: float) -> dict[str, _Snap]:
    """Robot id → its row nearest ``t_snap`` s that has a pose (robots not started yet are left out)."""
    snaps = {}
    for robot, s in series.items():
        seen = [i for i, x in enumerate(s["x"]) if not math.isnan(x)]
        if not seen or s["t"][seen[0]] > t_snap:
            continue
        i = min(seen, key=lambda j: abs(s["t"][j] - t_snap))
        stopped = s["mode"][i] == "stopped" and bool(s["safety"][i])
        snaps[robot] = _Snap(s["x"][i], s["y"][i], s["theta"][i], s["node"][i], s["node_x"][i], s["node_y"][i], stopped)
    return snaps


def _target(formation: Formation | None, snaps: dict[str, _Snap], t: float) -> tuple[float, float] | None:
    """The main target at ``t`` s from the configuration, when the log's nodes agree with it (a run with
    ``--speed-scale`` has a slower target than its configuration: then no target is drawn)."""
    if formation is None:
        return None
    nodes = formation.active_nodes(t)
    for snap in snaps.values():
        if snap.node and not math.isnan(snap.node_x):
            state = nodes.get(int(snap.node))
            if state is None or math.hypot(state.x - snap.node_x, state.y - snap.node_y) > NODE_MATCH:
                return None
    target = formation.target(t)
    return target.x, target.y


def _structure(
    ax: Any, snaps: dict[str, _Snap], formation: Formation | None, t: float, labelled: bool
) -> tuple[float, float] | None:
    """The structure at one snapshot: its nodes, their polygon (ordered around the target) and the target;
    returns the top middle of its nodes (m), where its time goes (None: no node to draw).

    From the configuration when the log agrees with it; else from the nodes the robots followed."""
    target = _target(formation, snaps, t)
    if target is not None and formation is not None:
        points = [(n.x, n.y) for n in formation.active_nodes(t).values()]
    else:
        points = [(p.node_x, p.node_y) for p in snaps.values() if p.node and not math.isnan(p.node_x)]
    if not points:
        return None
    centre = target or (sum(x for x, _ in points) / len(points), sum(y for _, y in points) / len(points))
    points.sort(key=lambda p: math.atan2(p[1] - centre[1], p[0] - centre[0]))
    if len(points) > 2:
        ax.add_patch(Polygon(points, closed=True, fill=False, edgecolor="0.4", linestyle="--", linewidth=0.8))
    elif len(points) == 2:
        ax.plot(*zip(*points, strict=True), color="0.4", linestyle="--", linewidth=0.8)
    ax.scatter(*zip(*points, strict=True), marker="x", color="black", s=30, label="nodes" if labelled else None)
    if target is not None:
        ax.scatter(*target, marker="*", color="black", s=80, label="main target" if labelled else None)
    return centre[0], max(y for _, y in points)


def _trajectories(series: dict[str, dict[str, list[Any]]], colours: dict[str, str], config: Config | None) -> Any:
    fig, ax = plt.subplots(figsize=(8, 5.5))
    stopped_label: str | None = "safety-stopped"
    for robot, s in sorted(series.items()):
        ax.plot(s["x"], s["y"], color=colours[robot], label=f"robot {robot}")
        ax.plot(s["node_x"], s["node_y"], linestyle=":", color="grey", linewidth=0.8)
        first = next((i for i, x in enumerate(s["x"]) if not math.isnan(x)), None)
        if first is not None:
            ax.plot(s["x"][first], s["y"][first], marker="s", color="black", markersize=4)
        stops = [i for i, (m, why) in enumerate(zip(s["mode"], s["safety"], strict=True)) if m == "stopped" and why]
        if stops:
            xs, ys = [s["x"][i] for i in stops], [s["y"][i] for i in stops]
            ax.scatter(xs, ys, s=40, facecolors="none", edgecolors="tab:red", linewidths=1.0, label=stopped_label)
            stopped_label = None
    _obstacles(ax, config)
    ax.set(title="(b) trajectories (dotted: nodes; red rings: safety-stopped)", xlabel="x (m)", ylabel="y (m)")
    ax.set_aspect("equal")
    ax.legend(loc="best", fontsize=8)
    return fig


def _distances(series: dict[str, dict[str, list[Any]]], colours: dict[str, str]) -> Any:
    robots = sorted(series)
    fig, axes = plt.subplots(len(robots), 1, figsize=(8, 1.1 + 1.3 * len(robots)), sharex=True, squeeze=False)
    for ax, robot in zip(axes[:, 0], robots, strict=True):
        s = series[robot]
        for start, end, shade in spans(s["t"], [shade_of(m, w) for m, w in zip(s["mode"], s["safety"], strict=True)]):
            if shade in SHADES:
                ax.axvspan(start, end, color=SHADES[shade][0], alpha=0.25, linewidth=0)
        ax.plot(s["t"], [max(d, D_FLOOR) for d in s["d"]], color=colours[robot], linewidth=1)
        ax.axhline(SETTLE_TOLERANCE, color="grey", linestyle="--", linewidth=0.8)
        ax.set_yscale("log")
        ax.set_ylim(D_FLOOR, max(2.0, *(d for d in s["d"] if not math.isnan(d))))
        ax.set_ylabel(f"robot {robot}\nd (m)", fontsize=8)
    handles: list[Any] = [Patch(color=colour, alpha=0.25, label=label) for colour, label in SHADES.values()]
    handles.append(plt.Line2D([], [], color="grey", linestyle="--", label=f"{SETTLE_TOLERANCE * 100:.0f} cm"))
    axes[0, 0].set_title("(c) distance to the node, every mode (shaded), log scale")
    axes[-1, 0].set_xlabel("t (s)")
    # under the panels, where it hides no curve and the figure's layout makes room for it
    axes[-1, 0].legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.5), fontsize=7, ncol=4)
    return fig


def _lyapunov(series: dict[str, dict[str, list[Any]]], colours: dict[str, str]) -> Any:
    fig, ax = plt.subplots(figsize=(8, 4))
    for robot, s in sorted(series.items()):
        ax.plot(s["t"], s["V"], color=colours[robot], label=f"robot {robot}")
    ax.set(title="(d) Lyapunov function V = θ̃²/2", xlabel="t (s)", ylabel="V (rad²)")
    ax.set_yscale("symlog", linthresh=1e-3)
    ax.set_ylim(0, None)
    ax.legend(loc="best", fontsize=8)
    return fig


def _obstacles(ax: Any, config: Config | None) -> None:
    if config is None:
        return
    for o in config.obstacles:
        ax.add_patch(Disc((o.x, o.y), o.radius, color="tab:red", alpha=0.6))
        r_i = o.radius + config.controller.robot_radius + config.controller.delta
        ax.add_patch(Disc((o.x, o.y), r_i, color="tab:red", fill=False, linestyle="--", linewidth=0.8))
    a = config.arena
    ax.plot(
        [a.x_min, a.x_max, a.x_max, a.x_min, a.x_min],
        [a.y_min, a.y_min, a.y_max, a.y_max, a.y_min],
        color="black",
        linewidth=0.8,
    )


def _save(fig: Any, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


ANIMATION_FRAMES = 150
"""The most frames an animation has (a long run is sampled: its frames stay seconds apart)."""
ANIMATION_FPS = 15
TRAIL = 10.0
"""s of trajectory drawn behind each robot in an animation."""


def animate_run(
    log_path: str | Path,
    out_path: str | Path,
    config: Config | None = None,
    *,
    frames: int | None = None,
    fps: int = ANIMATION_FPS,
) -> Path:
    """One animated view of a run (a log or a recording) into ``out_path``: ``.gif`` (Pillow) or ``.mp4`` (ffmpeg).

    Each frame is the arena at one time: robots as bodies with heading (red edge: safety-stopped) and
    their last :data:`TRAIL` s, the structure's nodes, polygon and main target, the obstacles with
    their influence circles. At most ``frames`` frames (default :data:`ANIMATION_FRAMES`), ``fps`` per second.

    Raises ValueError for another suffix, or MP4 without ffmpeg (GIF needs nothing more).
    """
    from matplotlib import animation

    out = Path(out_path)
    writers = {".gif": "pillow", ".mp4": "ffmpeg"}
    if out.suffix.lower() not in writers:
        raise ValueError(f"--animate {out}: expected a .gif or .mp4 file name")
    writer = writers[out.suffix.lower()]
    if not animation.writers.is_available(writer):
        raise ValueError(f"--animate {out}: writing MP4 needs ffmpeg on PATH; install it, or write a .gif")
    series = _read(log_path)
    times = sorted({t for s in series.values() for t in s["t"]})
    count = max(1, min(ANIMATION_FRAMES if frames is None else frames, len(times)))
    shown = [times[round(k * (len(times) - 1) / max(1, count - 1))] for k in range(count)]
    fig, ax = plt.subplots(figsize=(8, 5.5))
    colours = {robot: f"C{i % 10}" for i, robot in enumerate(sorted(series))}
    formation = Formation(config.formation.trajectory, config.formation.nodes) if config is not None else None
    radius = config.geometry.body_radius if config is not None else BODY_RADIUS
    limits = _extent(series, config, radius)

    def draw(t: float) -> None:
        ax.clear()
        ax.set(xlim=limits[:2], ylim=limits[2:], xlabel="x (m)", ylabel="y (m)", title=f"t = {t:5.1f} s")
        ax.set_aspect("equal")
        _obstacles(ax, config)
        snaps = _snapshot(series, t)
        _structure(ax, snaps, formation, t, labelled=False)
        for robot, s in sorted(series.items()):
            trail = [i for i, ti in enumerate(s["t"]) if t - TRAIL <= ti <= t]
            ax.plot([s["x"][i] for i in trail], [s["y"][i] for i in trail], color=colours[robot], linewidth=1)
        for robot, snap in sorted(snaps.items()):
            _body(ax, snap, colours[robot], radius, alpha=0.4, widths=(1.5, 1.2))
            ax.annotate(robot, (snap.x, snap.y), ha="center", va="center", fontsize=8)

    movie = animation.FuncAnimation(fig, draw, frames=shown, interval=1000 / fps)
    partial = out.with_name(f".{out.stem}.partial{out.suffix}")  # the writer needs the suffix
    try:
        movie.save(str(partial), writer=writer, fps=fps, dpi=80)
        os.replace(partial, out)  # whole or not at all: an interrupted save leaves no short animation
    finally:
        plt.close(fig)
        partial.unlink(missing_ok=True)
    return out


def default_animation() -> str:
    """The animation's file name when none is given: ``run.mp4`` where ffmpeg is installed, else ``run.gif``."""
    from matplotlib import animation

    return "run.mp4" if animation.writers.is_available("ffmpeg") else "run.gif"


def _extent(
    series: dict[str, dict[str, list[Any]]], config: Config | None, margin: float
) -> tuple[float, float, float, float]:
    """(x_min, x_max, y_min, y_max) m: the arena when known, else what the robots covered, with ``margin`` m."""
    if config is not None:
        a = config.arena
        return a.x_min - margin, a.x_max + margin, a.y_min - margin, a.y_max + margin
    xs = [x for s in series.values() for x in s["x"] if not math.isnan(x)]
    ys = [y for s in series.values() for y in s["y"] if not math.isnan(y)]
    return min(xs) - margin, max(xs) + margin, min(ys) - margin, max(ys) + margin
