"""tracker-calibrate rehearse: a whole calibration practised on rendered images, read against truth."""

from __future__ import annotations

import json
import math
import re

import yaml

from tracker.cli import main


def test_a_rehearsal_calibrates_and_every_step_reads_its_error_against_truth(tmp_path, capsys):
    out = tmp_path / "practice"
    assert main(["rehearse", "--output", str(out), "--views", "12"]) == 0
    printed = capsys.readouterr().out
    assert len(list((out / "charuco").glob("view_*.png"))) == 12
    assert all((out / name).exists() for name in ("ceiling.png", "refs.yaml", "lab.yaml", "truth.yaml"))
    steps = [
        line.split("tracker-calibrate ", 1)[1].split() for line in printed.splitlines() if "tracker-calibrate" in line
    ]
    assert [step[0] for step in steps] == ["intrinsics", "floor", "check"]  # the commands it tells the user to run

    assert main(steps[0]) == 0
    line = capsys.readouterr().out
    median, largest = map(float, re.search(r"median ([\d.]+) px, largest ([\d.]+) px", line).groups())
    assert median < 3.0 and largest < 60.0
    focal_errors = [abs(float(v)) for v in re.findall(r"f[xy] ([-+][\d.]+) px", line)]
    assert len(focal_errors) == 2 and max(focal_errors) < 5.0

    assert main(steps[1]) == 0
    off = float(re.search(r"camera centre off by ([\d.]+) mm", capsys.readouterr().out).group(1))
    assert off < 20.0

    assert main([*steps[2], "--json"]) == 0
    seen = {o["id"]: o for o in map(json.loads, capsys.readouterr().out.splitlines())}
    truth = yaml.safe_load((out / "truth.yaml").read_text())["markers"]
    assert set(seen) == set(truth)  # every robot, obstacle and reference marker located
    robots = [o for o in seen.values() if o["kind"] == "robot"]
    assert len(robots) == 3
    assert all(o["position_error"] < 0.002 and o["heading_error"] < math.radians(0.5) for o in robots)
    assert all(o["heading_error"] is None for o in seen.values() if o["kind"] == "obstacle")
    # the error it reports is the distance to the truth file's pose, not something else
    robot = robots[0]
    expected = math.hypot(robot["x"] - truth[robot["id"]]["x"], robot["y"] - truth[robot["id"]]["y"])
    assert abs(robot["position_error"] - expected) < 2e-5


def test_a_rehearsal_is_never_overwritten_and_a_wrong_truth_file_is_named(tmp_path, capsys):
    out = tmp_path / "practice"
    assert main(["rehearse", "--output", str(out), "--views", "1"]) == 0
    capsys.readouterr()
    assert main(["rehearse", "--output", str(out), "--views", "1"]) == 2
    assert "already exists" in capsys.readouterr().err
    assert main(["rehearse", "--output", str(out), "--views", "1", "--force"]) == 0
    capsys.readouterr()
    assert main(["rehearse", "--output", str(tmp_path / "none"), "--views", "0"]) == 2
    assert "--views" in capsys.readouterr().err
    wrong = ["floor", "--image", str(out / "ceiling.png"), "--intrinsics", str(out / "camera.yaml")]
    wrong += ["--reference", str(out / "refs.yaml"), "--output", str(tmp_path / "calib.yaml")]
    assert main([*wrong, "--truth", str(out / "lab.yaml")]) == 2  # refused before the (missing) intrinsics are read
    err = capsys.readouterr().err
    assert "lab.yaml: not a rehearsal truth file" in err and "camera.yaml" not in err


def test_a_rehearsal_interrupted_while_it_renders_leaves_nothing_that_the_next_refuses(tmp_path, capsys, monkeypatch):
    """Ctrl-C during ``rehearse`` left an empty charuco/, and the same command again was refused."""
    import sim.calibration

    real = sim.calibration.write_rehearsal

    def interrupted(folder, scene):
        (folder / "charuco").mkdir()
        (folder / "charuco" / "view_00.png").write_bytes(b"half")
        raise KeyboardInterrupt

    monkeypatch.setattr(sim.calibration, "write_rehearsal", interrupted)
    out = tmp_path / "practice"
    assert main(["rehearse", "--output", str(out), "--views", "1"]) == 130
    assert not (out / "charuco").exists() and [p.name for p in tmp_path.iterdir()] in ([], ["practice"])
    monkeypatch.setattr(sim.calibration, "write_rehearsal", real)
    capsys.readouterr()
    assert main(["rehearse", "--output", str(out), "--views", "1"]) == 0
