"""The key space and the messages of the distributed formation (docs/distributed.md). Pure.

Keys, for a formation called ``<name>`` (``distributed.name``)::

    formation/<name>/hello/<id>   HelloMessage      agent → bridge: which process it is, its configuration
    formation/<name>/pose/<id>    PoseMessage       bridge → agents: pose + capture time
    formation/<name>/structure    StructureMessage  bridge → agents: main target time, active nodes, priorities
    formation/<name>/claim/<id>   ClaimMessage      agent → agents: priority, sorted node distances, node
    formation/<name>/state/<id>   StateMessage      agent → bridge: mode, d, V, v, ω, safety (one log row)
    formation/<name>/event        EventMessage      anyone → bridge: something worth a line in the summary
    formation/<name>/stop         StopMessage       anyone → every agent: stop now

Messages are UTF-8 JSON objects with a version field ``"ver"`` (:data:`VERSION`); a decoder refuses
another version, and a missing or mistyped field, with a :class:`MessageError` naming the key and
the field. JSON rather than a compact binary because the messages are small (a claim of a
4-node formation is ~150 bytes, a state ~300: ``bench/bench_distributed.py`` measures them), the
rates are low (one of each per robot per period), every Zenoh tool (``z_sub``) and any language
on a robot's computer reads them without this package, and a field can be added without breaking
older agents. At 1000 robots the bandwidth is bench's to tell; a binary codec would be a new
version number, not a new key space.

One configuration: the bridge and every agent read "the same file", and a file edited on one host
only (a faster ``v_max``, another robot's priority) would have agents act on other rules than the
bridge's. :func:`config_sections` digests, section by section, what they must share; every state
carries the agent's digest (:func:`config_digest`) and the structure the bridge's, and neither side
acts with a robot whose digest differs. One agent per robot: an agent is a process
(``agent``: ``host:pid``); the bridge takes one robot's states from one agent at a time, names
that agent in the structure (``agents``), and any other agent for that robot stands down.

Times: ``stamp`` is the sender's wall clock (s since the epoch, :func:`time.time`), so that
stamps from different hosts compare up to their clocks' skew (:mod:`.timing`); ``t`` is the run's
nominal time (s since the run's start, the structure's clock).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from ..config import Config
from ..control.assignment import Claim
from ..control.formation import TargetState
from .errors import MessageError

__all__ = [
    "VERSION",
    "ClaimMessage",
    "EventMessage",
    "HelloMessage",
    "KeySpace",
    "PoseMessage",
    "StateMessage",
    "StopMessage",
    "StructureMessage",
    "config_digest",
    "config_sections",
    "decode",
    "differing",
    "encode",
]

VERSION = 2
"""The message format's version; a decoder refuses any other (2: agents name themselves and their
configuration's digest, the hello key)."""

ROOT = "formation"


@dataclass(frozen=True)
class KeySpace:
    """The Zenoh keys of one formation, named ``name`` (no ``/``, ``*``, ``$``, ``?`` or ``#``)."""

    name: str

    def __post_init__(self) -> None:
        if not self.name or any(ch in self.name for ch in "/*$?# "):
            raise ValueError(f"formation name {self.name!r}: expected a non-empty word without / * $ ? # or spaces")

    @property
    def prefix(self) -> str:
        return f"{ROOT}/{self.name}"

    def hello(self, robot_id: str = "*") -> str:
        return f"{self.prefix}/hello/{robot_id}"

    def pose(self, robot_id: str = "*") -> str:
        return f"{self.prefix}/pose/{robot_id}"

    @property
    def structure(self) -> str:
        return f"{self.prefix}/structure"

    def claim(self, robot_id: str = "*") -> str:
        return f"{self.prefix}/claim/{robot_id}"

    def state(self, robot_id: str = "*") -> str:
        return f"{self.prefix}/state/{robot_id}"

    @property
    def event(self) -> str:
        return f"{self.prefix}/event"

    @property
    def stop(self) -> str:
        return f"{self.prefix}/stop"

    @property
    def everything(self) -> str:
        return f"{self.prefix}/**"

    def robot_of(self, key: str) -> str:
        """The robot id a ``hello``/``pose``/``claim``/``state`` key ends with."""
        return key.rsplit("/", 1)[-1]


@dataclass(frozen=True)
class HelloMessage:
    """An agent for ``robot`` is up: which process it is (``agent``, ``host:pid``) and the digest of its
    configuration, section by section (:func:`config_sections`); sent at ``stamp`` (s), then every second."""

    robot: str
    agent: str
    stamp: float
    config: dict[str, str]


@dataclass(frozen=True)
class PoseMessage:
    """A robot's pose: x, y (m), θ (rad), captured at ``stamp`` (s, sender's wall clock)."""

    robot: str
    x: float
    y: float
    theta: float
    stamp: float


@dataclass(frozen=True)
class StructureMessage:
    """The virtual structure at nominal time ``t`` (s): its active nodes and the priorities of the
    robots admitted to the formation (robot id → rank, 1 highest; a robot not listed stands still)."""

    t: float
    stamp: float
    nodes: dict[int, TargetState]
    priorities: dict[str, int]
    config: str = ""
    """The bridge's :func:`config_digest`."""
    agents: dict[str, str] = field(default_factory=dict)
    """Robot id → the agent (``host:pid``) whose states the bridge takes for it, for every robot whose
    agent it heard within ``distributed.agent_timeout``: any other agent for that robot stands down."""


@dataclass(frozen=True)
class ClaimMessage:
    """One agent's claim of Algorithm 1, computed at nominal time ``t`` (s), sent at ``stamp`` (s)."""

    robot: str
    priority: int
    distances: tuple[tuple[int, float], ...]
    """(node id, distance m) ascending."""
    node: int | None
    t: float
    stamp: float

    def claim(self) -> Claim:
        """The controller's :class:`Claim`."""
        return Claim(self.robot, self.priority, self.distances, self.node)


@dataclass(frozen=True)
class StateMessage:
    """What an agent did at nominal time ``t`` (s): the log row's fields (``bridge.runlog.COLUMNS``)."""

    robot: str
    t: float
    stamp: float
    mode: str
    fields: dict[str, Any] = field(default_factory=dict)
    """x, y, theta, node, node_x, node_y, obstacle, d, V, v, omega, left, right, safety, priority, switches."""
    agent: str = ""
    """The agent process that sent it (``host:pid``)."""
    config: str = ""
    """Its :func:`config_digest`."""


@dataclass(frozen=True)
class EventMessage:
    """Something that happened to ``robot`` at ``stamp`` (s), said in ``event``."""

    robot: str
    stamp: float
    event: str


@dataclass(frozen=True)
class StopMessage:
    """Stop every robot now, for ``reason``."""

    stamp: float
    reason: str


Message = HelloMessage | PoseMessage | StructureMessage | ClaimMessage | StateMessage | EventMessage | StopMessage

STATE_FIELDS = {
    "x": float,
    "y": float,
    "theta": float,
    "node": int,
    "node_x": float,
    "node_y": float,
    "obstacle": str,
    "d": float,
    "V": float,
    "v": float,
    "omega": float,
    "left": int,
    "right": int,
    "safety": str,
    "priority": int,
    "switches": int,
}
"""The optional fields of a state and their types."""


def config_sections(config: Config) -> dict[str, str]:
    """What the bridge and its agents must share, section (the file's keys) → the first 8 hex digits of
    the SHA-256 of its parsed value. Left out, as each host's or the bridge's own: the robots' ports
    and the Zenoh endpoints (``listen``, ``connect``), the camera, the recording, the run's duration
    and the emulated world (``simulation``). A section that parses alike digests alike (comments,
    key order and spelling do not count); another version of this software may not."""
    values = {
        "arena": config.arena,
        "robots": tuple(dataclasses.replace(robot, port=None) for robot in config.robots),
        "formation, trajectory": config.formation,
        "control_period": config.control_period,
        "obstacles": config.obstacles,
        "assignment": config.assignment,
        "controller": config.controller,
        "robot_geometry": config.geometry,
        "pose_source": config.pose_source,
        "safety": config.safety,
        "distributed": dataclasses.replace(config.distributed, listen=(), connect=()),
    }
    return {name: hashlib.sha256(repr(value).encode()).hexdigest()[:8] for name, value in values.items()}


def config_digest(sections: dict[str, str]) -> str:
    """One digest (8 hex digits) of :func:`config_sections`."""
    return hashlib.sha256(json.dumps(sections, sort_keys=True).encode()).hexdigest()[:8]


def differing(ours: dict[str, str], theirs: dict[str, str]) -> list[str]:
    """The sections whose digests differ (or that one side lacks), in ``ours``' order."""
    return [name for name in {**ours, **theirs} if ours.get(name) != theirs.get(name)]


def _number(value: float) -> float | None:
    """JSON has no NaN: an unknown number is null."""
    return None if math.isnan(value) else round(value, 6)


def encode(message: Message) -> bytes:
    """The message as its JSON payload (compact, UTF-8)."""
    body: dict[str, Any]
    if isinstance(message, HelloMessage):
        body = {"robot": message.robot, "agent": message.agent, "stamp": message.stamp, "config": message.config}
    elif isinstance(message, PoseMessage):
        body = {"robot": message.robot, "x": _number(message.x), "y": _number(message.y)}
        body.update(theta=_number(message.theta), stamp=message.stamp)
    elif isinstance(message, StructureMessage):
        nodes = [[node_id, *(_number(value) for value in state)] for node_id, state in sorted(message.nodes.items())]
        body = {"t": message.t, "stamp": message.stamp, "nodes": nodes, "priorities": message.priorities}
        body.update(config=message.config, agents=message.agents)
    elif isinstance(message, ClaimMessage):
        distances = [[node_id, _number(d)] for node_id, d in message.distances]
        body = {"robot": message.robot, "priority": message.priority, "distances": distances}
        body.update(node=message.node, t=message.t, stamp=message.stamp)
    elif isinstance(message, StateMessage):
        extra = {k: _number(v) if isinstance(v, float) else v for k, v in message.fields.items() if v is not None}
        body = {"robot": message.robot, "t": message.t, "stamp": message.stamp, "mode": message.mode, **extra}
        body.update(agent=message.agent, config=message.config)
    elif isinstance(message, EventMessage):
        body = {"robot": message.robot, "stamp": message.stamp, "event": message.event}
    else:
        body = {"stamp": message.stamp, "reason": message.reason}
    return json.dumps({"ver": VERSION, **body}, separators=(",", ":"), allow_nan=False).encode()


class _Reader:
    """Typed fields out of one decoded message; a wrong one raises :class:`MessageError` naming it."""

    def __init__(self, key: str, body: dict[str, Any]) -> None:
        self.key = key
        self.body = body

    def fail(self, name: str, expected: str) -> MessageError:
        return MessageError(f"message on {self.key}: field {name!r}: expected {expected}, got {self.body.get(name)!r}")

    def number(self, name: str, value: Any = ..., *, nullable: bool = False) -> float:
        value = self.body.get(name) if value is ... else value
        if value is None and nullable:
            return math.nan
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise self.fail(name, "a finite number")
        return float(value)

    def integer(self, name: str, value: Any = ..., *, nullable: bool = False) -> int | None:
        value = self.body.get(name) if value is ... else value
        if value is None and nullable:
            return None
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(name, "an integer")
        return value

    def text(self, name: str) -> str:
        value = self.body.get(name)
        if not isinstance(value, str):
            raise self.fail(name, "a string")
        return value

    def words(self, name: str) -> dict[str, str]:
        value = self.body.get(name)
        if not isinstance(value, dict) or not all(isinstance(v, str) for v in value.values()):
            raise self.fail(name, "an object of strings")
        return value

    def rows(self, name: str, width: int) -> list[list[Any]]:
        value = self.body.get(name)
        if not isinstance(value, list) or not all(isinstance(row, list) and len(row) == width for row in value):
            raise self.fail(name, f"a list of [{width} values]")
        return value


def decode(key: str, payload: bytes) -> Message:
    """The message on ``key`` (its kind is the key's: ``…/pose/<id>``, ``…/structure``, …).

    Raises:
        MessageError: not JSON, another version, an unknown kind, a missing or mistyped field.
    """
    try:
        body = json.loads(payload)
    except (UnicodeDecodeError, ValueError) as error:
        raise MessageError(f"message on {key}: not JSON ({error})") from None
    if not isinstance(body, dict):
        raise MessageError(f"message on {key}: expected a JSON object, got {type(body).__name__}")
    if body.get("ver") != VERSION:
        raise MessageError(f"message on {key}: version {body.get('ver')!r}, this agent reads version {VERSION}")
    read = _Reader(key, body)
    parts = key.split("/")
    kind = parts[2] if len(parts) > 2 and parts[0] == ROOT else ""
    decoders: dict[str, Callable[[_Reader], Message]] = {
        "hello": _hello,
        "pose": _pose,
        "structure": _structure,
        "claim": _claim,
        "state": _state,
        "event": _event,
        "stop": _stop,
    }
    if kind not in decoders:
        raise MessageError(f"message on {key}: not a key of the formation key space ({ROOT}/<name>/<kind>)")
    message = decoders[kind](read)
    robot = getattr(message, "robot", None)
    if kind in ("hello", "pose", "claim", "state") and robot != parts[-1]:
        raise MessageError(f"message on {key}: field 'robot' is {robot!r}, the key names robot {parts[-1]!r}")
    return message


def _hello(read: _Reader) -> HelloMessage:
    return HelloMessage(read.text("robot"), read.text("agent"), read.number("stamp"), read.words("config"))


def _pose(read: _Reader) -> PoseMessage:
    return PoseMessage(
        read.text("robot"),
        read.number("x", nullable=True),
        read.number("y", nullable=True),
        read.number("theta", nullable=True),
        read.number("stamp"),
    )


def _structure(read: _Reader) -> StructureMessage:
    nodes = {}
    for row in read.rows("nodes", 6):
        node_id = read.integer("nodes", row[0])
        assert node_id is not None
        nodes[node_id] = TargetState(*(read.number("nodes", value) for value in row[1:]))
    priorities = read.body.get("priorities")
    if not isinstance(priorities, dict):
        raise read.fail("priorities", "an object robot id → priority")
    ranks = {}
    for robot_id, rank in priorities.items():
        value = read.integer("priorities", rank)
        assert value is not None
        ranks[robot_id] = value
    return StructureMessage(
        read.number("t"), read.number("stamp"), nodes, ranks, read.text("config"), read.words("agents")
    )


def _is_distance(row: list[Any]) -> bool:
    """A ``[node id, distance]`` pair as it should be (the fast check of a claim's many pairs)."""
    node_id, d = row
    return type(node_id) is int and type(d) in (int, float) and math.isfinite(d)


def _claim(read: _Reader) -> ClaimMessage:
    rows = read.rows("distances", 2)
    if not all(map(_is_distance, rows)):
        raise read.fail("distances", "a list of [node id (integer), distance (finite number)]")
    distances = [(node_id, float(d)) for node_id, d in rows]
    priority = read.integer("priority")
    assert priority is not None
    return ClaimMessage(
        read.text("robot"),
        priority,
        tuple(distances),
        read.integer("node", nullable=True),
        read.number("t"),
        read.number("stamp"),
    )


def _state(read: _Reader) -> StateMessage:
    fields: dict[str, Any] = {}
    for name, kind in STATE_FIELDS.items():
        if name not in read.body:
            continue
        if kind is float:
            fields[name] = read.number(name, nullable=True)
        elif kind is int:
            fields[name] = read.integer(name, nullable=True)
        else:
            fields[name] = read.text(name)
    return StateMessage(
        read.text("robot"),
        read.number("t"),
        read.number("stamp"),
        read.text("mode"),
        fields,
        read.text("agent"),
        read.text("config"),
    )


def _event(read: _Reader) -> EventMessage:
    return EventMessage(read.text("robot"), read.number("stamp"), read.text("event"))


def _stop(read: _Reader) -> StopMessage:
    return StopMessage(read.number("stamp"), read.text("reason"))
