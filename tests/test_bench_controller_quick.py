"""CI's short run of ``bench/bench_controller.py`` (issue 14): the figures are printed, not judged."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_bench_controller_quick_prints_its_table() -> None:
    command = [sys.executable, str(ROOT / "bench" / "bench_controller.py"), "--quick", "--sizes", "4,10,30"]
    done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, check=False, timeout=120)
    print(done.stdout)  # the figures, in the CI log (pytest -s or on failure)
    assert done.returncode == 0, done.stderr[-2000:]
    lines = done.stdout.splitlines()
    assert any(line.startswith("robots") for line in lines)
    rows = [line.split()[0] for line in lines if line.strip() and line.split()[0].isdigit()]
    assert rows == ["4", "10", "30"]
    assert any("growth of our cost per robot" in line for line in lines)
