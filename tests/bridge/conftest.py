"""Fixtures shared by the bridge's tests."""

from __future__ import annotations

from pathlib import Path

import pytest

from bridge.cli import main
from bridge.scenarios import scenario_path


@pytest.fixture(scope="session")
def fig7_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The run folder of a 2 s mock run of Fig. 7 (three robots, two obstacles) through the command
    line, recorded: run.csv, summary.json, run.mcap. Read it; write elsewhere."""
    folder = tmp_path_factory.mktemp("fig7") / "run"
    main(["--mock", "--scenario", str(scenario_path("fig7_obstacles")), "--duration", "2", "--out", str(folder)])
    return folder
