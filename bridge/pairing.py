"""Start-up check that every robot's port drives the robot wearing its configured marker.

Each robot in turn turns on the spot for a moment; the camera must see *its*
marker turn and no other. Otherwise the run refuses to start and says which
pairing is wrong: a swapped cable or Bluetooth binding, or markers swapped
between robots, would otherwise send one robot's commands to another.
"""

from __future__ import annotations

from khepera import KheperaError
from khepera.units import wrap_angle

from .control.pose import Pose
from .platform import Platform

TURN_RATE = 0.8
"""rad/s of the test turn."""
TURN_TIME = 0.75
"""s of the test turn (about 35 degrees)."""
MIN_TURN = 0.25
"""rad: a marker turned if its heading changed more than this."""


def check_pairing(platform: Platform, period: float) -> list[str]:
    """Problems found (empty when every robot ↔ port ↔ marker pairing is right).

    Turns each robot of ``platform`` in turn at :data:`TURN_RATE` for :data:`TURN_TIME`, reading
    poses every ``period`` s, and stops it before the next one (also when the check is interrupted).
    """
    problems = []
    for robot_id in platform.robot_ids:
        port = platform.ports.get(robot_id)
        before = platform.poses()
        if robot_id not in before:
            problems.append(f"robot {robot_id} (port {port}): its marker is not seen by the camera")
            continue
        try:
            turned = _turn(platform, robot_id, period, before)
        except KheperaError as error:
            problems.append(f"robot {robot_id} (port {port}): link failed during the check: {error}")
            continue
        problem = _judge(robot_id, port, turned)
        if problem:
            problems.append(problem)
    return problems


def _turn(platform: Platform, robot_id: str, period: float, before: dict[str, Pose]) -> dict[str, float]:
    """Turn one robot on the spot, then stop it and let it settle; robot id → how far each marker turned (rad)."""
    driver = platform.driver(robot_id)
    turned = {rid: 0.0 for rid in before}
    last = dict(before)
    elapsed = 0.0
    try:
        while elapsed < TURN_TIME:
            driver.set_velocity(0.0, TURN_RATE)
            platform.wait_until(platform.now() + period)
            elapsed += period
            now = platform.poses()
            for rid, pose in now.items():
                if rid in last:
                    turned[rid] = turned.get(rid, 0.0) + abs(wrap_angle(pose.theta - last[rid].theta))
            last.update(now)
    finally:
        driver.stop()
    for _ in range(int(0.3 / period)):
        platform.wait_until(platform.now() + period)
        platform.poses()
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
    return f"robot {robot_id}: other markers turned too ({', '.join(m for m in movers if m != robot_id)})"
