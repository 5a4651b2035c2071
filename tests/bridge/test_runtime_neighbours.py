"""The runtime hands each agent and the safety check only the robots near it (issue 14): never one
that perception or the safety check would have kept, in the poses' order."""

from __future__ import annotations

import math
import random

from hypothesis import given, settings
from hypothesis import strategies as st

from bridge.control.pose import Pose
from bridge.runtime import _Neighbours


def _poses(seed: int, count: int) -> dict[str, Pose]:
    rng = random.Random(seed)
    ids = [str(i) for i in rng.sample(range(1, 10 * count + 2), count)]
    poses = {rid: Pose(rng.uniform(0, 6), rng.uniform(0, 6), 0.0, 0.0) for rid in ids}
    if count > 2:
        poses[ids[1]] = Pose(math.nan, 1.0, 0.0, 0.0)  # a pose gone wrong: near everyone, as before
    return poses


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 80), st.floats(0.2, 2.0))
def test_every_robot_within_reach_is_handed_over_in_order(seed: int, count: int, reach: float) -> None:
    poses = _poses(seed, count)
    robots = {rid: None for rid in poses if rid != next(iter(poses))}  # the first is not in the run
    near = _Neighbours(poses, robots, dict.fromkeys(poses, 1), reach)
    order = [rid for rid in poses if rid in robots]
    for rid in [*poses, "absent"]:
        found = [o for o, _ in near.around(rid)]
        assert rid not in found and all(o in robots for o in found)
        assert found == [o for o in order if o in found]  # the poses' order
        pose = poses.get(rid)
        if pose is None or not math.isfinite(pose.x):
            assert found == [o for o in order if o != rid]
            continue
        within = [o for o in order if o != rid and not math.hypot(poses[o].x - pose.x, poses[o].y - pose.y) > reach]
        assert set(within) <= set(found)
        assert near.around(rid) is near.around(rid)  # found once a step


def test_a_robot_the_poses_miss_is_stopped_and_the_others_still_see_each_other(tmp_path) -> None:
    from bridge.cli import default_scenario
    from bridge.config import load_config
    from bridge.mock import MockPlatform
    from bridge.runlog import RunLog
    from bridge.runtime import Runtime

    config = load_config(default_scenario(), require_simulation=True)
    with MockPlatform(config) as mock:
        seen = mock.poses
        mock.poses = lambda: {rid: p for rid, p in seen().items() if rid != "2"}  # type: ignore[method-assign]
        runtime = Runtime(config, mock, RunLog(None))
        rows: list[dict] = []
        runtime.run_log.write_step = rows.extend  # type: ignore[method-assign]
        summary = runtime.run(0.2)
    assert summary["end_reason"] == "duration reached", summary["end_reason"]
    missed = [r for r in rows if r["robot"] == "2" and r["t"] > 0]
    assert missed and all(r["safety"] == "no pose: robot not seen" for r in missed[:-1])
    assert any(r["robot"] == "1" and r["mode"] != "stopped" for r in rows)
