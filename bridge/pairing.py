"""Start-up check that every robot's port drives the robot wearing its configured marker.

Each robot in turn turns on the spot for a moment; the camera must see *its*
marker turn and no other. Otherwise the run refuses to start and says which
pairing is wrong: a swapped cable or Bluetooth binding, or markers swapped
between robots, would otherwise send one robot's commands to another.
"""

from __future__ import annotations

from collections.abc import Callable

from khepera import Khepera3, KheperaError
from khepera.units import wrap_angle

TURN_RATE = 0.8
"""rad/s of the test turn."""
TURN_TIME = 0.75
"""s of the test turn (about 35 degrees)."""
MIN_TURN = 0.25
"""rad: a marker turned if its heading changed more than this."""


def check_pairing(
    drivers: dict[str, Khepera3],
    poses: Callable[[float], dict[str, tuple[float, float, float]]],
    wait: Callable[[float], None],
    period: float,
    ports: dict[str, str],
) -> list[str]:
    """Problems found (empty when every robot ↔ port ↔ marker pairing is right)."""
    problems = []
    t = 0.0
    for robot_id, driver in drivers.items():
        before = poses(t)
        if robot_id not in before:
            problems.append(f"robot {robot_id} (port {ports.get(robot_id)}): its marker is not seen by the camera")
            continue
        turned = {rid: 0.0 for rid in before}
        last = dict(before)
        elapsed = 0.0
        try:
            while elapsed < TURN_TIME:
                driver.set_velocity(0.0, TURN_RATE)
                wait(period)
                t += period
                elapsed += period
                now = poses(t)
                for rid, pose in now.items():
                    if rid in last:
                        turned[rid] = turned.get(rid, 0.0) + abs(wrap_angle(pose[2] - last[rid][2]))
                last.update(now)
            driver.stop()
            for _ in range(int(0.3 / period)):
                wait(period)
                t += period
                poses(t)
        except KheperaError as error:
            problems.append(f"robot {robot_id} (port {ports.get(robot_id)}): link failed during the check: {error}")
            continue
        movers = sorted(rid for rid, amount in turned.items() if amount > MIN_TURN)
        if movers == [robot_id]:
            continue
        if not movers:
            problems.append(
                f"robot {robot_id} (port {ports.get(robot_id)}) was told to turn but no marker turned: "
                "wrong port, motors off, or a marker not on that robot"
            )
        elif robot_id not in movers:
            problems.append(
                f"port {ports.get(robot_id)} (robot {robot_id}) turned the marker of robot "
                f"{', '.join(movers)}: ports or markers are swapped"
            )
        else:
            problems.append(
                f"robot {robot_id}: other markers turned too ({', '.join(m for m in movers if m != robot_id)})"
            )
    return problems
