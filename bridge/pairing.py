"""Which robot wears which marker: the start-up pairing check and ``--identify``, one routine.

Each robot in turn turns on the spot for a moment (:func:`turn_and_watch`) while the camera
watches every marker. The check (:func:`check_pairing`) needs the camera to see *its* configured
marker turn and no other; otherwise the run refuses to start and says which pairing is wrong: a
swapped cable or Bluetooth binding, or markers swapped between robots, would otherwise send one
robot's commands to another. :func:`identify` records which marker turned for each robot, for a
configuration that does not know yet (or knows wrong).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

from khepera import KheperaError
from khepera.units import wrap_angle

from .control.pose import Pose
from .platform import Platform

TURN_RATE = 0.8
"""rad/s of the test turn."""
TURN_TIME = 0.75
"""s of the test turn (about 35 degrees)."""
MIN_TURN = 0.25
"""rad: a marker turned if its heading got more than this far from where it was when the turn began
(the turn is about 0.6 rad; a still marker's heading jitters by a few hundredths)."""
SETTLE_TIME = 0.3
"""s the turned robot is given to stop before the next one turns."""

K = TypeVar("K")


def check_pairing(platform: Platform, period: float) -> list[str]:
    """Problems found (empty when every robot ↔ port ↔ marker pairing is right).

    Turns each robot of ``platform`` in turn at :data:`TURN_RATE` for :data:`TURN_TIME`, reading
    poses every ``period`` s, and stops it before the next one (also when the check is interrupted).
    """
    problems = []
    # robots whose link failed while they turned may turn on (no stop reaches them): their markers say
    # nothing of the robots checked after them (each was blamed for not keeping the others still)
    lost: set[str] = set()
    for robot_id in platform.robot_ids:
        port = platform.ports.get(robot_id)
        if robot_id not in platform.poses():
            problems.append(f"robot {robot_id} (port {port}): its marker is not seen by the camera")
            continue
        try:
            turned = turn_and_watch(platform, robot_id, period, platform.poses)
        except KheperaError as error:
            problems.append(f"robot {robot_id} (port {port}): link failed during the check: {error}")
            lost.add(robot_id)
            continue
        problem = _judge(robot_id, port, {rid: amount for rid, amount in turned.items() if rid not in lost})
        if problem:
            problems.append(problem)
    return problems


def turn_and_watch(
    platform: Platform, robot_id: str, period: float, read: Callable[[], dict[K, Pose]]
) -> dict[K, float]:
    """Turn ``robot_id`` on the spot, then stop it and let it settle; how far (rad) each pose that
    ``read`` returns (by robot id or by marker id) turned meanwhile: the farthest its heading got from
    the one it had first (a sum of every read's change would add up a still marker's jitter, and
    refused a right pairing about once in five runs). The robot is stopped on every exit."""
    driver = platform.driver(robot_id)
    first = dict(read())
    turned = dict.fromkeys(first, 0.0)
    elapsed = 0.0
    try:
        while elapsed < TURN_TIME:
            driver.set_velocity(0.0, TURN_RATE)
            platform.wait_until(platform.now() + period)
            elapsed += period
            for key, pose in read().items():
                start = first.setdefault(key, pose)
                turned[key] = max(turned.get(key, 0.0), abs(wrap_angle(pose.theta - start.theta)))
    finally:
        driver.stop()
    for _ in range(int(SETTLE_TIME / period)):
        platform.wait_until(platform.now() + period)
        read()
    return turned


def _judge(robot_id: str, port: str | None, turned: dict[str, float]) -> str:
    """What is wrong when ``robot_id`` was told to turn and ``turned`` (rad per robot) came of it ('' if right)."""
    movers = sorted(rid for rid, amount in turned.items() if amount > MIN_TURN)
    if movers == [robot_id]:
        return ""
    if not movers:
        return (
            f"robot {robot_id} (port {port}) was told to turn but no marker turned: "
            "wrong port, motors off, or a marker not on that robot"
        )
    if robot_id not in movers:
        return (
            f"port {port} (robot {robot_id}) turned the marker of robot {', '.join(movers)}: "
            "ports or markers are swapped"
        )
    others = ", ".join(f"robot {m} ({turned[m]:.2f} rad)" for m in movers if m != robot_id)
    return (
        f"robot {robot_id} (port {port}) turned, and so did the marker of {others}: "
        "keep the other robots still during the check"
    )


def identify(platform: Platform, period: float) -> tuple[dict[str, int], list[str]]:
    """Robot id → the marker that turned when that robot was told to, and the problems found.

    Needs a platform whose camera tracks every marker (``identify=True``): each robot turns in turn
    (:func:`turn_and_watch` over :meth:`Platform.markers`); exactly one marker must turn for each
    robot, and no marker for two robots.
    """
    table: dict[str, int] = {}
    problems: list[str] = []
    for robot_id in platform.robot_ids:
        port = platform.ports.get(robot_id)
        try:
            turned = turn_and_watch(platform, robot_id, period, lambda: platform.markers() or {})
        except KheperaError as error:
            problems.append(f"robot {robot_id} (port {port}): link failed while it turned: {error}")
            continue
        movers = sorted(marker for marker, amount in turned.items() if amount > MIN_TURN)
        if len(movers) == 1:
            table[robot_id] = movers[0]
        elif not movers:
            problems.append(
                f"robot {robot_id} (port {port}) was told to turn but no marker turned: "
                "wrong port, motors off, or its marker out of view"
            )
        else:
            problems.append(
                f"robot {robot_id} (port {port}): markers {', '.join(map(str, movers))} turned together; "
                "turn it again with the other robots still"
            )
    for robot_id, marker in table.items():
        others = [rid for rid, m in table.items() if m == marker and rid != robot_id]
        if others and robot_id < others[0]:
            problems.append(f"marker {marker} turned for robots {robot_id} and {', '.join(others)}: ports swapped?")
    return table, problems
