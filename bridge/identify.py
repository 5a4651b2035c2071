"""``formation-bridge --identify``: find out which marker each connected robot wears.

Each robot turns on the spot in turn while the camera watches every marker of the dictionary
(:func:`bridge.pairing.identify`, the routine of the start-up pairing check); the robot → port →
marker table is printed, and with ``--write FILE.yaml`` the configuration is written anew with each
robot's ``marker`` (and ``port``) filled in. The original file is never modified: its comments
would be lost.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import yaml

from .config import ConfigError
from .feedback import FIRST_POSES_TIMEOUT
from .pairing import identify
from .platform import Platform


class IdentifyError(Exception):
    """The robots could not all be identified; the message says which and why."""


def wait_for_markers(platform: Platform, timeout: float) -> int:
    """Read the camera every control period until it tracks a marker or ``timeout`` s pass; how many it sees."""
    deadline = platform.now() + timeout
    while True:
        seen = len(platform.markers() or {})
        if seen or platform.now() >= deadline:
            return seen
        platform.wait_until(platform.now() + platform.config.control_period)


def identify_robots(platform: Platform) -> dict[str, int]:
    """Robot id → the marker it wears, turning each robot in turn; :class:`IdentifyError` if any is unknown."""
    if platform.markers() is None:
        raise IdentifyError("--identify needs the camera (pose_source: camera, or --mock --camera)")
    if not wait_for_markers(platform, FIRST_POSES_TIMEOUT):
        raise IdentifyError(
            f"the camera saw no marker within {FIRST_POSES_TIMEOUT:.0f} s; check camera.source, the calibration "
            "and that the robots wear their markers; no robot was moved"
        )
    table, problems = identify(platform, platform.config.control_period)
    if problems:
        found = "; identified: " + ", ".join(f"robot {r} wears {m}" for r, m in table.items()) if table else ""
        raise IdentifyError("not every robot could be identified:\n  " + "\n  ".join(problems) + found)
    return table


def describe(table: dict[str, int], ports: dict[str, str], configured: dict[str, int | None]) -> str:
    """The table as lines for the terminal, saying where it differs from the configuration."""
    lines = []
    for robot_id, marker in table.items():
        was = configured.get(robot_id)
        note = "" if was == marker else (" (not in the configuration)" if was is None else f" (configured: {was})")
        lines.append(f"robot {robot_id} on {ports.get(robot_id, '?')} wears marker {marker}{note}")
    return "\n".join(lines)


def with_markers(data: Any, source: str, table: dict[str, int], ports: dict[str, str]) -> dict[str, Any]:
    """The raw configuration ``data`` with each identified robot's ``marker`` and ``port`` set. Pure."""
    if not isinstance(data, dict) or not isinstance(data.get("robots"), list):
        raise ConfigError(source, ["robots: expected a list of robots to write the markers into"])
    out = copy.deepcopy(data)
    for robot in out["robots"]:
        robot_id = str(robot.get("id")) if isinstance(robot, dict) else None
        if robot_id in table:
            robot["marker"] = table[robot_id]
            if robot_id in ports:
                robot["port"] = ports[robot_id]
    return out


def write_config(path: Path, data: dict[str, Any], source: str) -> None:
    """Write the identified configuration to a new file ``path`` (never over an existing one)."""
    header = f"# {source} with the markers found by formation-bridge --identify\n"
    try:
        with path.open("x", encoding="utf-8") as handle:
            handle.write(header + yaml.safe_dump(data, sort_keys=False))
    except FileExistsError:
        raise IdentifyError(f"{path} already exists; choose another --write file (nothing was written)") from None
    except OSError as error:
        raise IdentifyError(f"cannot write {path}: {error}") from error
