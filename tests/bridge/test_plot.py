"""bridge.plot: panels that show what happened (stopped rows, every mode's distance, bodies, structure)."""

from __future__ import annotations

import dataclasses
import math

import pytest
import yaml

pytest.importorskip("matplotlib")

from matplotlib.patches import Circle as Disc
from matplotlib.patches import Polygon

from bridge import plot
from bridge.config import parse_config
from bridge.mock import run_mock
from bridge.runlog import RunLog
from bridge.runtime import scale_speeds
from bridge.scenarios import scenario_path


@pytest.fixture(scope="module")
def blocked_run(tmp_path_factory):
    """4 s of fig7 in which robot 3's motors are blocked from the start (stopped for good after 1 s)."""
    data = yaml.safe_load(scenario_path("fig7_obstacles").read_text())
    data["simulation"]["faults"] = {"3": {"blocked": "both", "start": 0.0}}
    config = parse_config(data, "fig7-blocked.yaml", require_simulation=True)
    log = tmp_path_factory.mktemp("run") / "run.csv"
    run_log = RunLog(log)
    try:
        run_mock(dataclasses.replace(config, duration=4.0), run_log)
    finally:
        run_log.close()
    return log, config


def test_spans_join_equal_neighbours_and_end_where_the_next_begins():
    assert plot.spans([0.0, 0.1, 0.2, 0.3], ["a", "a", "b", "a"]) == [(0.0, 0.2, "a"), (0.2, 0.3, "b"), (0.3, 0.3, "a")]
    assert plot.shade_of("stopped", "pose 300 ms old") == "stopped" and plot.shade_of("stopped", "") == "idle"


def test_stopped_rows_are_read_and_drawn_not_dropped(blocked_run, tmp_path):
    log, config = blocked_run
    series = plot._read(log)
    stopped = [
        t for t, mode, why in zip(series["3"]["t"], series["3"]["mode"], series["3"]["safety"], strict=True) if why
    ]
    assert stopped and min(stopped) < 1.5 and all(m == "stopped" for m in series["3"]["mode"] if m != "attract")
    fig = plot._trajectories(series, {"1": "C0", "2": "C1", "3": "C2"}, config)
    rings = [c for c in fig.axes[0].collections if c.get_label() == "safety-stopped"]
    assert len(rings) == 1 and len(rings[0].get_offsets()) == len(stopped)
    written = plot.plot_run(log, tmp_path, config)
    assert sorted(p.name for p in written) == ["distance.png", "formation.png", "lyapunov.png", "trajectories.png"]


def test_the_distance_panel_is_per_robot_on_a_log_axis_with_every_modes_distance_and_stops_shaded(blocked_run):
    log, _ = blocked_run
    series = plot._read(log)
    fig = plot._distances(series, {"1": "C0", "2": "C1", "3": "C2"})
    assert [ax.get_yscale() for ax in fig.axes] == ["log", "log", "log"]
    drawn = fig.axes[2].lines[0].get_ydata()
    expected = [max(d, plot.D_FLOOR) for d in series["3"]["d"]]  # nothing frozen or left out
    assert len(drawn) == len(expected)
    assert all(a == b or (math.isnan(a) and math.isnan(b)) for a, b in zip(drawn, expected, strict=True))
    shaded = [p for p in fig.axes[2].patches if p.get_facecolor()[:3] == pytest.approx((0.35, 0.35, 0.35))]
    assert shaded and shaded[0].get_x() < 1.5  # the stop, from when it began
    assert not [p for p in fig.axes[0].patches if p.get_facecolor()[:3] == pytest.approx((0.35, 0.35, 0.35))]


def test_the_formation_panel_draws_bodies_the_structure_and_its_target(blocked_run):
    log, config = blocked_run
    series = plot._read(log)
    colours = {"1": "C0", "2": "C1", "3": "C2"}
    ax = plot._formation(series, colours, config).axes[0]
    bodies = [p for p in ax.patches if isinstance(p, Disc) and p.get_radius() == config.geometry.body_radius]
    assert len(bodies) == 3 * plot.SNAPSHOTS
    assert sum(isinstance(p, Polygon) for p in ax.patches) == plot.SNAPSHOTS  # the triangle at each snapshot
    assert len(stars(ax)) == plot.SNAPSHOTS
    slower = scale_speeds(config, 0.5)  # a configuration whose target is not the one the log followed
    ax = plot._formation(series, colours, dataclasses.replace(config, formation=slower.formation)).axes[0]
    assert len(stars(ax)) == 1  # at t = 0 only, where both targets still agree
    assert sum(isinstance(p, Polygon) for p in ax.patches) == plot.SNAPSHOTS  # the nodes the robots followed


def test_snapshots_of_a_structure_standing_still_share_one_label(tmp_path):
    """A newcomer's plot of a run whose target had stopped: the snapshots' labels "t=38s" and "t=50s"
    were printed on top of each other; now one label names both times."""
    data = yaml.safe_load(scenario_path("fig7_obstacles").read_text())
    data["trajectory"]["speed"] = 0.0  # the structure never moves
    config = parse_config(data, "fig7-still.yaml", require_simulation=True)
    run_log = RunLog(tmp_path / "run.csv")
    try:
        run_mock(dataclasses.replace(config, duration=8.0), run_log)
    finally:
        run_log.close()
    ax = plot._formation(plot._read(tmp_path / "run.csv"), {"1": "C0", "2": "C1", "3": "C2"}, config).axes[0]
    assert [text.get_text() for text in ax.texts] == ["t=0, 2, 4, 6, 8s"]


def stars(ax):
    """The main targets drawn (the scatters of size 80)."""
    return [c for c in ax.collections if list(c.get_sizes()) == [80]]


def test_a_log_without_any_pose_is_a_clear_error(tmp_path):
    log = tmp_path / "run.csv"
    run_log = RunLog(log)
    run_log.write_step([{"t": 0.0, "robot": "1", "mode": "stopped", "safety": "no pose: robot not seen"}])
    run_log.close()
    with pytest.raises(ValueError, match=r"run\.csv: no row with a pose to plot"):
        plot.plot_run(log, tmp_path)


def test_a_binary_file_given_as_a_run_log_is_named_not_decoded(tmp_path, capsys):
    from bridge.cli import main

    (tmp_path / "run.csv").write_bytes(bytes(range(256)) * 8)
    assert main(["plot", str(tmp_path)]) == 2
    assert f"{tmp_path / 'run.csv'}: not a run log (binary, not UTF-8 text)" in capsys.readouterr().err
