"""The distributed formation's key space, codecs, asynchrony rules, config section and agent logic (fast)."""

from __future__ import annotations

import dataclasses
import math
import re
import time
from pathlib import Path
from typing import Any

import pytest
import yaml
import zenoh

from bridge.config import ConfigError, load_config
from bridge.config.distributed import DISTRIBUTED_BOUNDS, DistributedConfig
from bridge.control.formation import TargetState
from bridge.control.pose import Pose
from bridge.distributed import MessageError
from bridge.distributed.agent import FormationAgent
from bridge.distributed.keys import (
    VERSION,
    ClaimMessage,
    EventMessage,
    HelloMessage,
    KeySpace,
    PoseMessage,
    StateMessage,
    StopMessage,
    StructureMessage,
    config_digest,
    config_sections,
    decode,
    encode,
)
from bridge.distributed.lab import free_port
from bridge.distributed.timing import SKEW_SAMPLES, SkewTracker, message_age, split_claims
from bridge.distributed.transport import Bus, delivery
from bridge.mock import MockPlatform
from bridge.scenarios import scenario_path

KEYS = KeySpace("lab")
NODES = {0: TargetState(1.0, 1.0, 0.5, 0.042, 0.07), 2: TargetState(0.7, 1.0, 0.5, 0.042, 0.07)}


# ---------------------------------------------------------------------- key space and codecs


def test_the_key_space_of_a_formation() -> None:
    assert KEYS.pose("2") == "formation/lab/pose/2"
    assert KEYS.pose() == "formation/lab/pose/*"
    assert KEYS.structure == "formation/lab/structure"
    assert KEYS.claim("2") == "formation/lab/claim/2"
    assert KEYS.state("2") == "formation/lab/state/2"
    assert (KEYS.event, KEYS.stop, KEYS.everything) == ("formation/lab/event", "formation/lab/stop", "formation/lab/**")


@pytest.mark.parametrize("name", ["", "a/b", "a*", "two words", "x$"])
def test_a_formation_name_that_would_break_the_key_space_is_refused(name: str) -> None:
    with pytest.raises(ValueError, match="formation name"):
        KeySpace(name)


@pytest.mark.parametrize(
    ("key", "message"),
    [
        (KEYS.pose("2"), PoseMessage("2", 1.25, 0.5, -3.1, 1765700000.125)),
        (KEYS.structure, StructureMessage(12.5, 1765700000.5, NODES, {"1": 1, "2": 4}, "0123abcd", {"1": "h:7"})),
        (KEYS.hello("2"), HelloMessage("2", "robot-host:4242", 1765700000.5, {"controller": "89abcdef"})),
        (KEYS.claim("2"), ClaimMessage("2", 2, ((2, 0.1), (0, 0.4)), 2, 12.5, 1765700000.5)),
        (KEYS.claim("3"), ClaimMessage("3", 3, (), None, 0.0, 1765700000.5)),
        (
            KEYS.state("2"),
            StateMessage(
                "2", 12.5, 1765700000.5, "attract", {"x": 1.0, "node": 2, "d": 0.01, "safety": ""}, "h:7", "0123abcd"
            ),
        ),
        (KEYS.event, EventMessage("2", 1765700000.5, "link failed")),
        (KEYS.stop, StopMessage(1765700000.5, "end of the run")),
    ],
)
def test_every_message_decodes_to_what_was_encoded(key: str, message: Any) -> None:
    assert decode(key, encode(message)) == message


def test_an_unknown_number_travels_as_null_and_comes_back_nan() -> None:
    payload = encode(StateMessage("1", 0.0, 1.0, "stopped", {"d": math.nan}))
    assert b'"d":null' in payload
    decoded = decode(KEYS.state("1"), payload)
    assert isinstance(decoded, StateMessage)
    assert math.isnan(decoded.fields["d"])


def test_messages_are_small_and_carry_their_version() -> None:
    claim = encode(ClaimMessage("2", 2, ((2, 0.1), (0, 0.4), (1, 0.5), (3, 0.6)), 2, 12.5, 1765700000.5))
    assert claim.startswith(b'{"ver":%d,' % VERSION)
    assert len(claim) < 160


@pytest.mark.parametrize(
    ("key", "payload", "expected"),
    [
        (KEYS.pose("1"), b"\xff", "formation/lab/pose/1: not JSON"),
        (KEYS.pose("1"), b"[1]", "expected a JSON object, got list"),
        (KEYS.pose("1"), b'{"ver":1,"robot":"1"}', "version 1, this agent reads version 2"),
        (KEYS.pose("1"), b'{"ver":2,"robot":"1","x":"far","y":0,"theta":0,"stamp":1}', "field 'x': expected a finite"),
        (KEYS.pose("1"), b'{"ver":2,"robot":"2","x":0,"y":0,"theta":0,"stamp":1}', "the key names robot '1'"),
        (KEYS.pose("1"), b'{"ver":2,"robot":"1","x":0,"y":0,"theta":0}', "field 'stamp': expected a finite number"),
        (
            KEYS.claim("1"),
            b'{"ver":2,"robot":"1","priority":true,"distances":[]}',
            "field 'priority': expected an integer",
        ),
        (KEYS.structure, b'{"ver":2,"t":0,"stamp":1,"nodes":[[0,1]],"priorities":{}}', "field 'nodes': expected"),
        (
            KEYS.claim("1"),
            b'{"ver":2,"robot":"1","distances":[[0,0.1],[true,0.2]]}',
            "'distances': expected a list of [node id",
        ),
        (KEYS.claim("1"), b'{"ver":2,"robot":"1","distances":[[0,"far"]]}', "distance (finite number)]"),
        ("formation/lab/gossip", b'{"ver":2}', "not a key of the formation key space"),
    ],
)
def test_a_bad_message_is_refused_naming_its_key_and_field(key: str, payload: bytes, expected: str) -> None:
    with pytest.raises(MessageError, match=re.escape(expected)):
        decode(key, payload)


# ---------------------------------------------------------------------- ages, claims that are out, skew


def claim(robot: str, stamp: float) -> ClaimMessage:
    return ClaimMessage(robot, int(robot), ((0, 0.1),), None, 0.0, stamp)


def test_a_message_from_a_clock_ahead_is_just_sent() -> None:
    assert message_age(100.2, 100.0) == 0.0
    assert message_age(99.75, 100.0) == pytest.approx(0.25)


def test_a_robot_whose_latest_claim_is_too_old_or_who_never_claimed_is_out() -> None:
    claims = {"2": claim("2", 99.9), "3": claim("3", 99.8)}
    fresh, out = split_claims(claims, ["2", "3", "4"], now=100.0, max_age=0.15)
    assert [c.robot for c in fresh] == ["2"]
    assert out == ["3", "4"]


def test_a_clock_offset_within_the_bound_is_tolerated_and_beyond_it_reported_once() -> None:
    skew = SkewTracker(bound=0.05)
    for k in range(SKEW_SAMPLES):
        assert skew.note("agent 2", stamp=10.0 + k, received=10.03 + k) == ""
    reports = [skew.note("agent 3", stamp=10.0 + k, received=9.8 + k) for k in range(SKEW_SAMPLES + 3)]
    assert reports[: SKEW_SAMPLES - 1] == [""] * (SKEW_SAMPLES - 1)  # not judged on the first few
    assert reports[SKEW_SAMPLES - 1].startswith(
        "clock of agent 3 is at least 200 ms ahead of this host's (bound 50 ms)"
    )
    assert reports[SKEW_SAMPLES:] == ["", "", ""]  # said once
    assert skew.skewed() == {"agent 3": pytest.approx(-0.2)}
    assert skew.offset("agent 2") == pytest.approx(0.03)
    late = [skew.note("agent 4", stamp=10.0 + k, received=10.2 + k) for k in range(SKEW_SAMPLES)][-1]
    assert late.startswith("messages of agent 4 arrive at least 200 ms after their stamps (bound 50 ms): its clock")


def test_the_offset_is_the_smallest_apparent_delay_so_late_messages_do_not_look_like_skew() -> None:
    skew = SkewTracker(bound=0.05)
    reports = [skew.note("bridge", stamp=t, received=t + delay) for t, delay in ((1.0, 0.002), (1.1, 0.3), (1.2, 0.4))]
    assert reports == ["", "", ""]
    assert skew.offset("bridge") == pytest.approx(0.002)


# ---------------------------------------------------------------------- the distributed config section


def fig6(tmp_path: Path, **distributed: Any) -> Path:
    data = yaml.safe_load(scenario_path("fig6_triangle_to_diamond").read_text())
    data["distributed"] = distributed
    path = tmp_path / "fig6.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_the_distributed_section_defaults_and_values(tmp_path: Path) -> None:
    assert load_config(fig6(tmp_path)).distributed == DistributedConfig()
    config = load_config(fig6(tmp_path, name="lab-2", claim_max_age=5, connect="tcp/10.0.0.2:7447", loss=0.1))
    assert config.distributed.name == "lab-2"
    assert config.distributed.claim_max_age == 5
    assert config.distributed.connect == ("tcp/10.0.0.2:7447",)
    assert config.distributed.loss == 0.1


@pytest.mark.parametrize(
    ("values", "expected"),
    [
        ({"claim_max_age": 0.5}, "distributed.claim_max_age: expected a number from 1 to 100 (control periods)"),
        ({"skew_bound": 50}, "distributed.skew_bound: expected a number > 0 and <= 10 (s), got 50; seconds, not milli"),
        ({"loss": 10}, "distributed.loss: expected a number from 0 to 0.9 (1), got 10; a share of the messages"),
        ({"connect": ["10.0.0.2:7447"]}, "distributed.connect[0]: expected an endpoint like tcp/HOST:PORT"),
        ({"listen": 7447}, "distributed.listen: expected a list of endpoints like tcp/HOST:PORT, got 7447"),
        ({"name": "a/b"}, "distributed.name: expected a word of letters, digits"),
        ({"router": True}, "distributed.router: unknown key"),
    ],
)
def test_a_bad_distributed_value_is_refused_with_its_key_path(tmp_path: Path, values: dict, expected: str) -> None:
    with pytest.raises(ConfigError) as caught:
        load_config(fig6(tmp_path, **values))
    assert expected in str(caught.value)


def test_the_documentation_states_every_distributed_range() -> None:
    doc = (Path(__file__).parents[2] / "docs" / "configuration.md").read_text()
    for key, bound in DISTRIBUTED_BOUNDS.items():
        row = next((line for line in doc.splitlines() if line.startswith(f"| `distributed.{key}`")), "")
        low = "(0" if bound.minimum is None else f"[{bound.minimum:g}"
        assert f"{low}, {bound.maximum:g}]" in row, key
        assert bound.holds(getattr(DistributedConfig(), key)) or getattr(DistributedConfig(), key) == 0, key


# ---------------------------------------------------------------------- the transport's injected faults


def test_injected_loss_drops_that_share_and_injected_delay_holds_messages_back() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    heard: list[float] = []
    with Bus("router", listen=(endpoint,)) as bridge, Bus("client", connect=(endpoint,), loss=0.5, delay=0.1) as agent:
        bridge.subscribe(KEYS.stop, lambda message, received: heard.append(received))
        probe = agent.session.declare_publisher(KEYS.stop)
        deadline = time.monotonic() + 5.0
        while not probe.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.01)  # the subscription reaches the client
        sent = time.time()
        for _ in range(40):
            agent.put(KEYS.stop, StopMessage(sent, "test"))
        deadline = time.monotonic() + 5.0
        while len(heard) < agent.stats.sent and time.monotonic() < deadline:
            time.sleep(0.01)
    assert agent.stats.sent + agent.stats.dropped == 40
    assert 10 <= agent.stats.dropped <= 30
    assert len(heard) == agent.stats.sent
    assert min(heard) - sent >= 0.1


def test_stops_and_events_are_never_dropped_by_zenoh_congestion_control_and_periodic_messages_may_be() -> None:
    """Zenoh drops a put it cannot queue within 1 ms (its default): on a loaded machine the test above
    heard 2 of 25 stops in 3 of 20 runs. A stop or an event is sent once and must arrive; a pose, a
    claim, a state or the structure is superseded by the next period's."""
    assert delivery(StopMessage(0.0, "test")) == {
        "congestion_control": zenoh.CongestionControl.BLOCK,
        "priority": zenoh.Priority.REAL_TIME,
    }
    assert delivery(EventMessage("1", 0.0, "stuck")) == {"congestion_control": zenoh.CongestionControl.BLOCK}
    assert delivery(PoseMessage("1", 0.0, 0.0, 0.0, 0.0)) == {}
    assert delivery(StateMessage("1", 0.0, 0.0, "attract", {})) == {}


# ---------------------------------------------------------------------- the agent's rules, on an emulated robot


class FakeBus:
    """Records what an agent publishes."""

    def __init__(self) -> None:
        self.sent: list[tuple[str, Any]] = []
        self.cut_until = 0.0

    def partition(self, until: float) -> None:
        self.cut_until = until

    def put(self, key: str, message: Any) -> None:
        self.sent.append((key, message))

    def subscribe(self, key: str, handler: Any) -> None:
        pass

    def last(self, kind: type) -> Any:
        return next(message for _, message in reversed(self.sent) if isinstance(message, kind))


@pytest.fixture
def agent() -> Any:
    config = load_config(scenario_path("fig6_triangle_to_diamond"), require_simulation=True)
    config = dataclasses.replace(config, distributed=DistributedConfig(partitions={"2": (5.0, 7.0)}))
    with MockPlatform(config) as platform:
        bus = FakeBus()
        yield FormationAgent(config, "2", platform, bus), bus  # type: ignore[arg-type]


def structure(now: float, priorities: dict[str, int]) -> StructureMessage:
    return StructureMessage(1.0, now, NODES, priorities)


def test_an_agent_stands_still_until_the_bridge_speaks_and_admits_it(agent: Any) -> None:
    formation_agent, bus = agent
    now = 1000.0
    formation_agent.step(now)
    assert bus.last(StateMessage).fields["safety"] == "waiting for the bridge's structure"
    formation_agent._take(structure(now, {"1": 1}), now)
    formation_agent.step(now)
    assert bus.last(StateMessage).fields["safety"] == "waiting to be admitted by the bridge"
    formation_agent._take(structure(now - 1.0, {"1": 1, "2": 2}), now)
    formation_agent.step(now)
    assert bus.last(StateMessage).fields["safety"] == "structure 1000 ms old: the bridge is silent"
    assert not any(isinstance(message, ClaimMessage) for _, message in bus.sent)


def test_an_admitted_agent_claims_and_drives_toward_its_node(agent: Any) -> None:
    formation_agent, bus = agent
    now = 1000.0
    formation_agent._take(PoseMessage("2", 0.5, 1.0, 0.0, now), now)
    formation_agent._take(structure(now, {"1": 1, "2": 2}), now)
    formation_agent.step(now)
    sent = bus.last(ClaimMessage)
    assert (sent.robot, sent.priority, sent.distances[0][0]) == ("2", 2, 2)
    state = bus.last(StateMessage)
    assert state.mode == "attract" and state.fields["v"] > 0 and state.fields["node"] == 2


def test_an_agent_next_to_a_body_may_turn_in_place_as_the_in_process_runtime_does(agent: Any) -> None:
    from bridge.control.agent import AgentOutput

    formation_agent, bus = agent
    now = 1000.0
    own = PoseMessage("2", 0.5, 1.0, 0.0, now)
    ahead = PoseMessage("1", 0.5 + 0.13 + 0.002, 1.0, 0.0, now)  # 2 mm away, body to body, in front
    decided = AgentOutput(0.1, 1.0, "attract", 2, 1.0, 1.0, "", 0.5, 0.0, None)
    formation_agent._act(1.0, now, own, decided, {"1": ahead, "2": own}, [])
    state = bus.last(StateMessage)
    assert state.mode == "stopped" and state.fields["safety"].startswith("turn in place only: 0.2 cm from a robot")
    assert (state.fields["v"], state.fields["omega"]) == (0.0, 1.0)  # it may turn away, not close the gap


def test_a_robot_whose_claim_is_old_gets_way_and_room(agent: Any) -> None:
    formation_agent, _ = agent
    now = 1000.0
    params = formation_agent.params
    poses = {"1": PoseMessage("1", 0.6, 1.0, 0.0, now), "3": PoseMessage("3", 0.9, 1.0, 0.0, now)}
    fresh = [claim("1", now)]
    perceived = {p.robot_id: p for p in formation_agent._perceived(poses, fresh, ["3"])}
    assert perceived["1"].priority == 1
    assert perceived["3"].priority == 0 and perceived["3"].radius == params.robot_radius + 2 * params.delta


def test_readmitted_with_another_priority_an_agent_starts_afresh_as_a_newcomer(agent: Any) -> None:
    formation_agent, bus = agent
    now = 1000.0
    formation_agent._take(PoseMessage("2", 0.5, 1.0, 0.0, now), now)
    formation_agent._take(structure(now, {"1": 1, "2": 2}), now)
    formation_agent.step(now)
    first = formation_agent.agent
    formation_agent._take(structure(now, {"1": 1, "2": 5}), now)
    formation_agent.step(now)
    assert formation_agent.agent is not first and formation_agent.agent.priority == 5
    assert bus.last(EventMessage).event == "readmitted with priority 5"


def test_a_stop_message_ends_the_loop_and_stops_the_robot(agent: Any) -> None:
    formation_agent, bus = agent
    formation_agent._take(StopMessage(time.time(), "from the lab"), time.time())
    assert formation_agent.run() == "stop: from the lab"
    state = bus.last(StateMessage)
    assert state.mode == "stopped" and state.fields["safety"] == "stop: from the lab" and state.fields["left"] == 0


# ---------------------------------------------------------------------- the command line


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (["--agents", "zenoh", "--mock"], "--agents zenoh --mock runs the emulated robots in real time: add --realt"),
        (["--agents", "zenoh", "--mock", "--realtime", "--identify"], "--identify turns the robots from the bridge"),
        (["--agents", "zenoh", "--mock", "--realtime", "--speed-scale", "0.5"], "takes neither --camera nor --speed"),
    ],
)
def test_the_bridge_refuses_an_impossible_agents_option(argv: list[str], expected: str, capsys: Any) -> None:
    from bridge.cli import main

    assert main(argv) == 2
    assert expected in capsys.readouterr().err


def test_stop_needs_ports_or_zenoh(capsys: Any) -> None:
    from bridge.cli import main

    with pytest.raises(SystemExit) as exited:
        main(["stop"])
    assert exited.value.code == 2
    assert "give the robots' ports, or --zenoh" in capsys.readouterr().err


def test_the_agent_refuses_a_robot_the_file_does_not_have(capsys: Any) -> None:
    from bridge.distributed.cli import main

    assert main(["--robot", "9", "--config", str(scenario_path("fig6_triangle_to_diamond"))]) == 2
    assert "--robot 9: no such robot (robots: 1, 2, 3, 4)" in capsys.readouterr().err


def test_an_injected_partition_starts_at_its_time_and_lasts_its_span(agent: Any) -> None:
    formation_agent, bus = agent
    now = 1000.0
    formation_agent._take(StructureMessage(4.9, now, NODES, {"2": 2}), now)
    formation_agent.step(now)
    assert bus.cut_until == 0.0
    formation_agent._take(StructureMessage(5.0, now, NODES, {"2": 2}), now)
    formation_agent.step(now)
    assert bus.cut_until == pytest.approx(now + 2.0)
    assert bus.last(EventMessage).event == "partitioned from the others for 2.0 s (injected)"


@pytest.mark.parametrize(
    ("partitions", "expected"),
    [
        ({"2": [7, 5]}, "distributed.partitions.2: expected [start, stop] s with 0 <= start < stop, got [7, 5]"),
        ({"9": [1, 2]}, "distributed.partitions.9: unknown robot id"),
        ({"2": 3}, "distributed.partitions.2: expected a list of 2 numbers, got 3"),
    ],
)
def test_a_bad_partition_is_refused_with_its_key_path(tmp_path: Path, partitions: dict, expected: str) -> None:
    with pytest.raises(ConfigError) as caught:
        load_config(fig6(tmp_path, partitions=partitions))
    assert expected in str(caught.value)


# ---------------------------------------------------------------------- the bridge's loop, without processes


class StillFeed:
    """Robots standing where fig6 puts them."""

    def __init__(self, config: Any) -> None:
        self.poses = {rid: (x, y, theta) for rid, (x, y, theta) in config.simulation.initial_poses.items()}

    def sample(self) -> tuple[None, dict[str, Pose]]:
        now = time.time()
        return None, {rid: Pose(x, y, theta, now) for rid, (x, y, theta) in self.poses.items()}


def test_an_interrupted_bridge_still_publishes_the_stop_and_a_summary() -> None:
    from bridge.distributed.coordinator import Coordinator
    from bridge.runlog import RunLog
    from bridge.signals import RunInterrupted

    config = load_config(scenario_path("fig6_triangle_to_diamond"), require_simulation=True)
    config = dataclasses.replace(config, control_period=0.02)
    bus = FakeBus()
    coordinator = Coordinator(config, StillFeed(config), bus, RunLog(None))  # type: ignore[arg-type]

    def interrupt(_: Coordinator, t: float) -> None:
        if t >= 0.04:
            raise RunInterrupted("interrupted (SIGTERM)", 15)

    summary = coordinator.run(1.0, interrupt)
    assert summary["end_reason"] == "interrupted (SIGTERM)"
    assert sum(isinstance(message, StopMessage) for _, message in bus.sent) == 3
    structures = [message for _, message in bus.sent if isinstance(message, StructureMessage)]
    assert [s.t for s in structures] == [0.0, 0.02, 0.04]
    assert structures[0].priorities == {}  # no agent heard: nobody admitted, nobody moves


def test_a_failed_link_stops_claiming_and_is_reopened_with_backoff(agent: Any) -> None:
    formation_agent, bus = agent
    now = time.time()
    formation_agent._take(PoseMessage("2", 0.5, 1.0, 0.0, now), now)
    formation_agent._take(structure(now, {"1": 1, "2": 2}), now)
    formation_agent.platform.drop("2")  # the port is gone
    formation_agent.step(now)
    assert bus.last(StateMessage).fields["safety"].startswith("link failed: robot 2: its link is closed")
    claims = sum(isinstance(message, ClaimMessage) for _, message in bus.sent)
    formation_agent._take(structure(now + 0.1, {"1": 1, "2": 2}), now + 0.1)
    formation_agent.step(now + 0.1)  # before the first retry (0.5 s): still down, no claim
    assert sum(isinstance(message, ClaimMessage) for _, message in bus.sent) == claims
    down = bus.last(StateMessage).fields
    # its last stop could not go either (the port is gone): it may be moving, where it is seen
    assert down["safety"].startswith("link failed") and down["safety"].endswith("not stopped, may still be moving")
    assert (down["x"], down["y"]) == (0.5, 1.0)
    assert "may still be moving at its last speed" in bus.last(EventMessage).event
    later = time.time() + 0.6
    formation_agent._take(StructureMessage(1.0, later, NODES, {"1": 1, "2": 2}), later)
    formation_agent._take(PoseMessage("2", 0.5, 1.0, 0.0, later), later)
    formation_agent.step(later)
    assert bus.last(EventMessage).event == "link back after 1 attempt(s)"
    assert bus.last(StateMessage).mode == "attract"


def test_the_bridge_reports_an_agent_whose_clock_is_ahead() -> None:
    from bridge.distributed.coordinator import Coordinator
    from bridge.runlog import RunLog

    config = load_config(scenario_path("fig6_triangle_to_diamond"), require_simulation=True)
    coordinator = Coordinator(config, StillFeed(config), FakeBus(), RunLog(None))  # type: ignore[arg-type]
    now = time.time()
    for k in range(SKEW_SAMPLES):
        coordinator._take(StateMessage("3", 0.0, now + k + 0.4, "stopped", {}, "host:1", coordinator.digest), now + k)
    assert [e["event"] for e in coordinator.events] == [
        "clock of agent 3 is at least 400 ms ahead of this host's (bound 50 ms): its stamps are not to be trusted"
    ]


def on_odometry() -> Any:
    """Fig. 6 with ``pose_source: odometry``, every robot starting where the scenario puts it."""
    config = load_config(scenario_path("fig6_triangle_to_diamond"), require_simulation=True)
    robots = tuple(
        dataclasses.replace(r, initial_pose=config.simulation.initial_poses[r.robot_id]) for r in config.robots
    )
    return dataclasses.replace(config, pose_source="odometry", robots=robots)


def test_on_odometry_an_agent_publishes_its_own_pose_from_its_encoders_and_ignores_the_bridges() -> None:
    config = on_odometry()
    start = config.simulation.initial_poses["2"]
    with MockPlatform(config) as platform:
        bus = FakeBus()
        formation_agent = FormationAgent(config, "2", platform, bus)  # type: ignore[arg-type]
        now = time.time()
        formation_agent._take(PoseMessage("2", 9.0, 9.0, 0.0, now), now)  # not the bridge's to say
        formation_agent._take(structure(now, {"2": 2}), now)
        formation_agent.step(now)
    pose = next(m for k, m in bus.sent if k == KEYS_OF_FIG6.pose("2"))
    assert (pose.x, pose.y) == pytest.approx(start[:2])
    assert bus.last(StateMessage).fields["x"] == pytest.approx(start[0])


def test_on_odometry_a_second_agent_publishes_no_pose_before_or_after_it_stands_down() -> None:
    """A second agent for robot 2 (its encoders another robot's) would put that robot's pose on robot
    2's key: it says nothing before the bridge is heard, and nothing once it stands down."""
    config = on_odometry()
    with MockPlatform(config) as platform:
        bus = FakeBus()
        twin = FormationAgent(config, "2", platform, bus)  # type: ignore[arg-type]
        now = time.time()
        twin.step(now)  # before any structure
        twin._take(StructureMessage(1.0, now, NODES, {"2": 2}, twin.digest, {"2": "robot-host:1"}), now)
        twin.step(now)
        twin.step(now + 0.02)
    assert not any(isinstance(message, PoseMessage) for _, message in bus.sent)
    assert twin.stop_requested() == "stands down: robot 2 is driven by another agent (robot-host:1)"


KEYS_OF_FIG6 = KeySpace(DistributedConfig().name)


# ---------------------------------------------------------------------- one configuration, one agent per robot


def test_the_configuration_digest_is_the_shared_rules_not_each_hosts_own(tmp_path: Path) -> None:
    path = scenario_path("fig6_triangle_to_diamond")
    config = load_config(path, require_simulation=True)
    sections = config_sections(config)
    assert sections == config_sections(load_config(path))  # the agent loads it without the mock's checks
    data = yaml.safe_load(Path(path).read_text())
    local = {**data, "duration": 80.0, "distributed": {"listen": ["tcp/0.0.0.0:7448"], "connect": ["tcp/h:7448"]}}
    local["robots"] = [{**robot, "port": f"/dev/ttyUSB{k}"} for k, robot in enumerate(data["robots"])]
    (tmp_path / "host.yaml").write_text(yaml.safe_dump(local))
    assert config_sections(load_config(tmp_path / "host.yaml", require_simulation=True)) == sections
    faster = {**data, "controller": {**data.get("controller", {}), "v_max": 0.2}}
    (tmp_path / "faster.yaml").write_text(yaml.safe_dump(faster))
    changed = config_sections(load_config(tmp_path / "faster.yaml", require_simulation=True))
    assert [name for name in sections if changed[name] != sections[name]] == ["controller"]
    assert config_digest(changed) != config_digest(sections)


def fig6_coordinator() -> Any:
    from bridge.distributed.coordinator import Coordinator
    from bridge.runlog import RunLog

    config = load_config(scenario_path("fig6_triangle_to_diamond"), require_simulation=True)
    return Coordinator(config, StillFeed(config), FakeBus(), RunLog(None))  # type: ignore[arg-type]


def test_the_bridge_takes_no_state_from_an_agent_reading_another_configuration_and_names_what_differs() -> None:
    from bridge.distributed.errors import AgentRefused

    coordinator = fig6_coordinator()
    now = time.time()
    theirs = {**coordinator.sections, "controller": "00000000", "safety": "11111111"}
    coordinator._take(HelloMessage("2", "robot-host:88", now, theirs), now)
    coordinator._take(StateMessage("2", 0.0, now, "stopped", {}, "robot-host:88", config_digest(theirs)), now)
    assert "2" not in coordinator.states and not coordinator.events  # before the run: the run does not start
    for rid in ("1", "3", "4"):
        coordinator._take(StateMessage(rid, 0.0, now, "stopped", {}, f"h:{rid}", coordinator.digest), now)
    with pytest.raises(AgentRefused) as refused:  # status 2: a start-up check that refused
        coordinator.wait_for_agents(5.0)
    assert str(refused.value) == (
        "robot 2's agent (robot-host:88) reads another configuration than the bridge's "
        "fig6_triangle_to_diamond.yaml (controller, safety differ): not taken, its robot not driven; "
        "start it with the bridge's file"
    )
    last = coordinator.bus.last(StructureMessage)  # what makes the refused agent stand down, status 2
    assert last.config == coordinator.digest and last.priorities == {} and "2" not in last.agents
    # during the run: said once, not every period; without its hello, the digests are what can be said
    coordinator.started = True
    for k in range(3):
        coordinator._take(StateMessage("2", 0.0, now, "stopped", {}, "other:1", "cafe0000"), now + k)
    assert [e["event"] for e in coordinator.events] == [
        "robot 2's agent (other:1) reads another configuration than the bridge's fig6_triangle_to_diamond.yaml "
        f"(its digest cafe0000, the bridge's {coordinator.digest}): not taken, its robot not driven; start it "
        "with the bridge's file"
    ]
    # started again with the right file: taken
    coordinator._take(StateMessage("2", 0.0, now, "stopped", {}, "other:2", coordinator.digest), now + 1)
    assert coordinator.states["2"][0].agent == "other:2" and "2" not in coordinator.refused


def test_the_bridge_takes_one_agent_per_robot_and_names_it_in_the_structure() -> None:
    coordinator = fig6_coordinator()
    now = time.time()

    def state(agent: str, at: float) -> None:
        coordinator._take(StateMessage("2", 0.0, at, "stopped", {}, agent, coordinator.digest), at)

    state("a:1", now)
    state("b:2", now + 0.1)  # a second agent while the first is heard
    assert coordinator.states["2"][0].agent == "a:1"
    assert coordinator.events[-1]["event"] == "a second agent for robot 2 (b:2), not taken: its agent is a:1"
    coordinator._step(0.0, 0.0)
    published = coordinator.bus.last(StructureMessage)
    assert published.agents == {"2": "a:1"} and published.config == coordinator.digest
    state("a:1", now + 0.2)
    coordinator._step(0.02, 0.02)
    assert coordinator.priorities["2"] == 2
    # the first silent past agent_timeout (a restarted agent): the new one is taken, as a newcomer
    state("b:2", now + 0.2 + coordinator.timeout + 0.1)
    assert coordinator.states["2"][0].agent == "b:2"
    assert coordinator.events[-1]["event"].startswith("a new agent (b:2) in place of a:1 (silent ")
    assert "2" not in coordinator.priorities


def test_an_agent_stands_down_without_a_command_when_the_bridge_runs_another_configuration(agent: Any) -> None:
    from bridge.distributed.agent import STANDS_DOWN

    formation_agent, bus = agent
    now = 1000.0
    formation_agent.step(now)
    assert bus.last(HelloMessage).config == formation_agent.sections
    assert bus.last(StateMessage).config == formation_agent.digest
    assert bus.last(StateMessage).agent == formation_agent.instance
    formation_agent._take(StructureMessage(1.0, now, NODES, {"2": 2}, "0badc0de", {}), now)
    formation_agent._take(StopMessage(now, "the run did not start: robot 2's agent …"), now)  # the bridge's next
    sent = len(bus.sent)
    formation_agent.step(now)
    assert formation_agent.stop_requested().startswith(f"{STANDS_DOWN}: the bridge runs another configuration")
    # its hello (the bridge first heard: the bridge names what differs), why it stands down; no state, no command
    assert [type(message) for _, message in bus.sent[sent:]] == [HelloMessage, EventMessage]
    assert "0badc0de" in bus.last(EventMessage).event and formation_agent.digest in bus.last(EventMessage).event


def test_a_second_agent_for_a_robot_stands_down_when_the_bridge_names_the_other(agent: Any) -> None:
    formation_agent, bus = agent
    now = 1000.0
    ours = formation_agent.digest
    formation_agent._take(StructureMessage(1.0, now, NODES, {"1": 1}, ours, {"1": "h:1"}), now)
    formation_agent.step(now)  # not admitted yet: it waits, as any agent
    assert bus.last(StateMessage).fields["safety"] == "waiting to be admitted by the bridge"
    # before the run (no robot admitted yet), the bridge names the agents it heard: one it did not take
    # for robot 2 stands down at once, not when the bridge gives up waiting for the robot it forgot
    formation_agent._take(StructureMessage(0.0, now, NODES, {}, ours, {"1": "h:1", "2": "other-host:9"}), now)
    formation_agent.step(now)
    assert formation_agent.stop_requested() == "stands down: robot 2 is driven by another agent (other-host:9)"
    assert not any(isinstance(message, ClaimMessage) for _, message in bus.sent)


def test_zenoh_errors_are_said_without_its_build_paths_and_endpoints_are_checked_on_the_command_line(
    capsys: pytest.CaptureFixture[str],
) -> None:
    from bridge.cli import main as bridge_main
    from bridge.distributed.cli import main as agent_main
    from bridge.distributed.transport import zenoh_problem

    raw = (
        'Json5Err(Message { msg: "Endpoints must be of the form <protocol>/<address>: bogus at '
        '/root/.cargo/git/checkouts/zenoh-9c599d5ef3e0480e/cc83980/commons/zenoh-protocol/src/core/endpoint.rs:615.", '
        "location: Some(Location { line: 1, column: 2 }) }) at /root/.cargo/git/zenoh/src/api/config.rs:86."
    )
    assert zenoh_problem(raw) == "Endpoints must be of the form <protocol>/<address>: bogus"
    listener = "Can not create a new TCP listener bound to tcp/127.0.0.1:7449: [Address already in use] at /x/y.rs:9."
    assert (
        zenoh_problem(listener)
        == "Can not create a new TCP listener bound to tcp/127.0.0.1:7449: [Address already in use]"
    )
    with pytest.raises(SystemExit) as ended:
        bridge_main(["stop", "--zenoh", "--connect", "bogus"])
    assert ended.value.code == 2
    assert "argument --connect: expected an endpoint like tcp/HOST:7447, got 'bogus'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        agent_main(["--robot", "1", "--config", "lab.yaml", "--listen", "tcp/host"])
    assert "argument --listen: expected an endpoint like tcp/HOST:7447, got 'tcp/host'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        agent_main(["--robot", "1", "--config", "lab.yaml", "--connect", "tcp//host:7447"])
    assert "got 'tcp//host:7447'" in capsys.readouterr().err


def test_an_agent_that_stopped_its_robot_as_it_ended_is_not_called_possibly_moving() -> None:
    """A by-hand agent ended by SIGHUP stopped its robot (wheels read 0), yet the bridge said 'may still
    be moving: its agent runs elsewhere' (a newcomer's trial). Its last state says the wheels are 0."""
    coordinator = fig6_coordinator()
    coordinator.started = True
    now = time.time()
    for rid, fields in (("1", {"left": 0, "right": 0, "safety": "stop: SIGHUP"}), ("2", {"left": 900, "right": 900})):
        mode = "stopped" if rid == "1" else "attract"
        coordinator._take(StateMessage(rid, 1.0, now, mode, fields, f"h:{rid}", coordinator.digest), now)
        coordinator.priorities[rid] = int(rid)
    coordinator._admit(2.0, now + 1.0)  # both silent past agent_timeout
    said = {e["robot"]: e["event"] for e in coordinator.events if "agent out" not in e["event"]}
    assert said["1"] == "its robot was stopped when its agent was last heard (stop: SIGHUP)"
    assert said["2"].startswith("may still be moving: its agent runs elsewhere")
    assert "may still be moving" not in coordinator.failed["1"] and "may still be moving" in coordinator.failed["2"]


def test_a_zenoh_stop_that_reaches_nobody_says_so() -> None:
    """``formation-bridge stop --zenoh`` to a router whose formation has another name said 'stop
    published', exit 0, and every agent drove on (a newcomer's trial)."""
    from bridge.distributed.coordinator import publish_stop
    from bridge.distributed.errors import DistributedError

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with Bus("router", listen=(endpoint,)) as router:
        with pytest.raises(DistributedError, match=r"nobody listens on formation/khepera/stop through tcp/127"):
            publish_stop(None, [endpoint])
        heard: list[Any] = []
        router.subscribe(KeySpace("khepera").stop, lambda message, _: heard.append(message))
        assert publish_stop(None, [endpoint]).startswith("stop published on formation/khepera/stop")
        time.sleep(0.2)
    assert heard and heard[0].reason == "formation-bridge stop --zenoh"


def test_a_full_disk_ends_the_bridges_run_in_order_with_its_summary() -> None:
    """With agents, a full disk mid-run ended in a traceback from the last rows' write, with no summary
    and no verdict (a newcomer's re-check); in-process it ended in order."""
    import errno

    from bridge.distributed.coordinator import Coordinator
    from bridge.runlog import RunLog

    class FullDisk(RunLog):
        def write_step(self, rows: list[dict[str, Any]]) -> None:
            raise OSError(errno.ENOSPC, "No space left on device")

    config = load_config(scenario_path("fig6_triangle_to_diamond"), require_simulation=True)
    coordinator = Coordinator(config, StillFeed(config), FakeBus(), FullDisk(None))  # type: ignore[arg-type]
    summary = coordinator.run(0.1)
    assert summary["end_reason"] == "error: OSError: [Errno 28] No space left on device"
    assert summary["verdict"].startswith("FAILED: ended early (error: OSError")


def test_an_agent_on_another_configuration_is_refused_on_its_hello_when_its_state_is_lost() -> None:
    """Under load a standing-down agent's one state was lost and the bridge waited out start_timeout
    (CI): its hello, sent with BLOCK, refuses it as well."""
    from bridge.distributed.errors import AgentRefused

    coordinator = fig6_coordinator()
    now = time.time()
    theirs = {**coordinator.sections, "controller": "00000000"}
    coordinator._take(HelloMessage("2", "robot-host:88", now, theirs), now)
    for rid in ("1", "3", "4"):
        coordinator._take(StateMessage(rid, 0.0, now, "stopped", {}, f"h:{rid}", coordinator.digest), now)
    with pytest.raises(AgentRefused, match=r"robot 2's agent \(robot-host:88\) .* \(controller differ\)"):
        coordinator.wait_for_agents(5.0)


def test_an_agent_whose_robot_has_a_blocked_motor_stops_it_for_good_as_the_bridge_does(agent: Any) -> None:
    """The agent had no blocked-motor check: it drove on a stalled wheel (README said so)."""
    import sim
    from bridge.control.agent import AgentOutput

    formation_agent, bus = agent
    platform = formation_agent.platform
    platform.world.robot("2").faults = sim.FaultPlan(blocked="left")
    decided = AgentOutput(0.1, 0.0, "attract", 2, 1.0, 1.0, "", 0.5, 0.0, None)
    began = time.monotonic()
    while time.monotonic() - began < 1.6:  # blocked_time is 1 s of readings, every speed_check_period
        now = time.time()
        own = PoseMessage("2", 0.5, 1.0, 0.0, now)
        formation_agent._act(1.0, now, own, decided, {"2": own}, [])
        platform.wait_until(platform.now() + 0.05)
        time.sleep(0.05)
    events = [m.event for _, m in bus.sent if isinstance(m, EventMessage)]
    assert events == ["left motor blocked: measured speed under 30% of the set-point for 1.0 s"], events
    state = bus.last(StateMessage)
    assert state.mode == "stopped" and state.fields["safety"].startswith("left motor blocked"), state.fields
    assert (state.fields["v"], state.fields["omega"]) == (0.0, 0.0)
