"""formation-bridge --identify on emulated robots: which marker each robot wears, found by turning it."""

from __future__ import annotations

import copy

import pytest
import yaml

from bridge.cli import main
from bridge.control.pose import Pose
from bridge.pairing import MIN_TURN, TURN_RATE, TURN_TIME, turn_and_watch

SCENE = {
    "control_period": 0.02,
    "duration": 10.0,
    "arena": {"x_min": 0.0, "x_max": 2.0, "y_min": 0.0, "y_max": 1.5},
    "robots": [{"id": "1", "priority": 1}, {"id": "2", "priority": 2}, {"id": "3", "priority": 3}],
    "formation": {"nodes": [{"distance": 0.3, "angle": a} for a in (0.0, 2.1, -2.1)]},
    "trajectory": {"type": "line", "start": [1.0, 0.75], "heading": 0.0, "speed": 0.0},
    "pose_source": "camera",
    "camera": {"marker_size": 0.07, "synthetic": {"width": 640, "height": 480}},  # small frames: fast
    "simulation": {
        "seed": 1,
        "initial_poses": {"1": [0.5, 0.4, 0.0], "2": [1.0, 1.1, 1.0], "3": [1.5, 0.4, 2.0]},
        "markers": {"1": 17, "2": 4, "3": 30},  # what each robot physically wears
    },
}


def scene(tmp_path, **changes) -> str:
    data = copy.deepcopy(SCENE)
    data.update(changes)
    path = tmp_path / "scene.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return str(path)


def test_identify_turns_each_robot_and_writes_the_markers_it_wears(tmp_path, capsys):
    source = scene(tmp_path)
    written = tmp_path / "identified.yaml"
    assert main(["--mock", "--identify", "--scenario", source, "--write", str(written)]) == 0
    out = capsys.readouterr().out
    assert "robot 1 on kh3sim://1" in out and "wears marker 17 (not in the configuration)" in out
    data = yaml.safe_load(written.read_text())
    assert [(r["id"], r["marker"]) for r in data["robots"]] == [("1", 17), ("2", 4), ("3", 30)]
    assert all("port" not in r for r in data["robots"])  # an emulated link is not a port to keep
    assert data["simulation"] == SCENE["simulation"]  # the rest of the file is kept as it was
    assert yaml.safe_load((tmp_path / "scene.yaml").read_text()) == SCENE  # the original is untouched
    # the file it wrote runs, and passes the pairing check with the markers it found
    assert main(
        ["--mock", "--scenario", str(written), "--pairing-check", "--camera", "--out", str(tmp_path / "r")]
    ) in (0, 1)
    assert "pairing check: every robot turned its own marker (3 robots)" in capsys.readouterr().out
    # never over an existing file, and said before any robot turns (it turned every robot first)
    assert main(["--mock", "--identify", "--scenario", source, "--write", str(written)]) == 2
    said = capsys.readouterr()
    assert "already exists; choose another file (nothing is overwritten)" in said.err and "wears" not in said.out


def test_identify_says_where_the_configuration_is_wrong_and_prints_the_table(tmp_path, capsys):
    robots = [{**r, "marker": m} for r, m in zip(SCENE["robots"], (17, 30, 4), strict=True)]  # 2 and 3 swapped
    assert main(["--mock", "--identify", "--scenario", scene(tmp_path, robots=robots)]) == 0
    out = capsys.readouterr().out
    assert "robot 1 on kh3sim://1?world=" in out and "wears marker 17\n" in out
    assert "wears marker 4 (configured: 30)" in out and "wears marker 30 (configured: 4)" in out
    printed = yaml.safe_load(out.split("for the configuration (or pass --write FILE.yaml):\n", 1)[1])
    assert [r["marker"] for r in printed["robots"]] == [17, 4, 30]


def test_a_robot_whose_marker_is_not_seen_is_named_and_nothing_is_written(tmp_path, capsys):
    simulation = {**SCENE["simulation"], "markers": {"1": 17, "3": 30}}  # robot 2 wears none
    written = tmp_path / "identified.yaml"
    assert (
        main(["--mock", "--identify", "--scenario", scene(tmp_path, simulation=simulation), "--write", str(written)])
        == 1
    )
    err = capsys.readouterr().err
    assert "robot 2 (port kh3sim://2" in err and "no marker turned" in err
    assert "identified: robot 1 wears 17, robot 3 wears 30" in err
    assert not written.exists()


@pytest.mark.parametrize("argv", [["--mock", "--write", "x.yaml"], ["--config", "lab.yaml", "--write", "x.yaml"]])
def test_write_is_only_for_identify(argv, capsys):
    assert main(argv) == 2
    assert "--write is for --identify" in capsys.readouterr().err


def test_a_run_refuses_robots_without_markers_and_points_at_identify(tmp_path, capsys):
    assert main(["--mock", "--scenario", scene(tmp_path)]) == 2
    assert "robots[0].marker: missing; the camera identifies robots by their marker (--identify finds it)" in (
        capsys.readouterr().err
    )


class _TurnTable:
    """A platform for :func:`bridge.pairing.turn_and_watch`: robot 1 turns at the commanded rate,
    robot 2 stands still with its marker's heading jittering ±0.012 rad from frame to frame."""

    def __init__(self) -> None:
        self.t, self.rate, self.heading, self.frames = 0.0, 0.0, 0.0, 0

    def driver(self, robot_id: str) -> _TurnTable:
        return self

    def set_velocity(self, v: float, omega: float) -> None:
        self.rate = omega

    def stop(self) -> None:
        self.rate = 0.0

    def now(self) -> float:
        return self.t

    def wait_until(self, t: float) -> float:
        self.heading += self.rate * (t - self.t)
        self.t = t
        return 0.0

    def read(self) -> dict[str, Pose]:
        self.frames += 1
        jitter = 0.012 if self.frames % 2 else -0.012
        return {"1": Pose(0.5, 0.5, self.heading, self.t), "2": Pose(1.0, 1.0, 1.0 + jitter, self.t)}


def test_a_still_markers_jitter_is_not_a_turn():
    """The check summed every frame's heading change: a still marker's jitter added up past the
    0.25 rad threshold, and a right lab was refused about once in five runs (a newcomer's trial:
    'robot 3: other markers turned too (1)')."""
    table = _TurnTable()
    turned = turn_and_watch(table, "1", 0.02, table.read)  # type: ignore[arg-type]
    assert turned["1"] == pytest.approx(TURN_RATE * TURN_TIME, rel=0.05) and turned["1"] > MIN_TURN
    assert turned["2"] == pytest.approx(0.024) and turned["2"] < MIN_TURN
    assert table.rate == 0.0  # stopped
