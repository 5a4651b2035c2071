"""Plots from a recording (``formation-bridge plot RUN.mcap``) and the animated view (``--animate``)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from bridge.runfolder import PANELS

pytest.importorskip("matplotlib")

from matplotlib import animation
from PIL import Image

from bridge import plot
from bridge.cli import main
from bridge.scenarios import scenario_path

FIG7 = scenario_path("fig7_obstacles")


@pytest.fixture
def run(fig7_run: Path) -> Path:
    """A 2 s recorded mock run of Fig. 7 (tests/bridge/conftest.py)."""
    return fig7_run


def test_a_recording_gives_the_logs_series(run):
    from_log, from_recording = plot._read(run / "run.csv"), plot._read(run / "run.mcap")
    assert sorted(from_recording) == sorted(from_log) == ["1", "2", "3"]
    for robot, series in from_log.items():
        for key in ("node", "mode", "safety"):
            assert from_recording[robot][key] == series[key], key
        for key in plot.COLUMNS:
            recorded = from_recording[robot][key]
            assert [math.isnan(v) for v in recorded] == [math.isnan(v) for v in series[key]], key
            finite = [(a, b) for a, b in zip(recorded, series[key], strict=True) if not math.isnan(b)]
            assert all(a == pytest.approx(b, rel=1e-5, abs=1e-9) for a, b in finite), key


def test_plot_draws_the_panels_from_a_recording_alone(run, tmp_path, capsys):
    alone = tmp_path / "alone"
    alone.mkdir()
    (alone / "run.mcap").write_bytes((run / "run.mcap").read_bytes())  # no run.csv, no config.yaml beside it
    assert main(["plot", str(alone / "run.mcap")]) == 0
    assert sorted(p.name for p in alone.glob("*.png")) == sorted(PANELS)
    assert "obstacles are not drawn" not in capsys.readouterr().err  # the configuration came from the recording
    assert main(["plot", str(alone)]) == 2  # a folder with only a recording: plotted from it, nothing overwritten
    assert "nothing is overwritten" in capsys.readouterr().err


def test_animate_writes_a_gif_of_the_run(run, tmp_path, capsys):
    gif = tmp_path / "run.gif"
    written = plot.animate_run(run / "run.mcap", gif, None, frames=4)
    assert written == gif
    with Image.open(gif) as image:
        assert image.n_frames == 4
    assert main(["plot", str(run), "--out", str(tmp_path / "panels"), "--animate", str(gif)]) == 2
    assert "run.gif" in capsys.readouterr().err  # an existing animation is not overwritten either


def test_animate_alone_writes_the_default_animation_beside_the_panels(run, tmp_path, monkeypatch):
    monkeypatch.setattr(plot, "ANIMATION_FRAMES", 3)
    assert main(["plot", str(run / "run.mcap"), "--out", str(tmp_path), "--animate"]) == 0
    name = "run.mp4" if animation.writers.is_available("ffmpeg") else "run.gif"
    assert (tmp_path / name).exists() and name == plot.default_animation()


def test_animate_refuses_what_it_cannot_write(run, tmp_path):
    with pytest.raises(ValueError, match=r"expected a \.gif or \.mp4 file name"):
        plot.animate_run(run / "run.csv", tmp_path / "run.avi")
    if not animation.writers.is_available("ffmpeg"):
        with pytest.raises(ValueError, match=r"MP4 needs ffmpeg on PATH; install it, or write a \.gif"):
            plot.animate_run(run / "run.csv", tmp_path / "run.mp4")


def test_a_file_that_is_not_a_recording_is_a_clear_error(tmp_path, capsys):
    (tmp_path / "run.mcap").write_bytes(b"not an mcap")
    assert main(["plot", str(tmp_path / "run.mcap"), "--config", str(FIG7)]) == 2
    assert "not a readable MCAP recording" in capsys.readouterr().err


def test_an_animation_interrupted_leaves_no_short_file_and_says_so(run, tmp_path, monkeypatch, capsys):
    """Ctrl-C 8 s into ``plot --animate`` printed a matplotlib traceback and left a valid GIF of 64 of
    its 150 frames under its final name (a newcomer's trial)."""
    monkeypatch.setattr(plot, "ANIMATION_FRAMES", 6)
    saving = animation.Animation.save

    def interrupted(self, filename, *args, **kwargs):  # Ctrl-C once the writer has written 3 frames
        def stop(frame: int, total: int) -> None:
            if frame == 3:
                raise KeyboardInterrupt

        saving(self, filename, *args, progress_callback=stop, **kwargs)

    monkeypatch.setattr(animation.Animation, "save", interrupted)
    gif = tmp_path / "run.gif"
    assert main(["plot", str(run), "--out", str(tmp_path), "--animate", str(gif)]) == 130
    assert "interrupted (SIGINT)" in capsys.readouterr().err
    assert not gif.exists() and not list(tmp_path.glob(".*partial*"))
    assert sorted(p.name for p in tmp_path.glob("*.png")) == sorted(PANELS)  # the panels came first, whole
    monkeypatch.setattr(animation.Animation, "save", saving)
    assert plot.animate_run(run / "run.csv", gif, None, frames=3) == gif and gif.exists()  # a whole one is renamed
