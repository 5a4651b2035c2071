"""The ``distributed`` section: agents as processes over Zenoh (``--agents zenoh``, docs/distributed.md).

Every range is documented in docs/configuration.md (a test holds the two together).
"""

from __future__ import annotations

import argparse
import re
from dataclasses import dataclass, field, fields
from typing import Any

from .checker import MILLISECONDS, PERCENT, Bound, Checker, join

ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws)/[^/\s]\S*:\d{1,5}$")
"""A Zenoh locator: ``tcp/HOST:PORT`` (or udp, tls, quic, ws)."""
NAME = re.compile(r"^[A-Za-z0-9_.-]+$")

DISTRIBUTED_BOUNDS: dict[str, Bound] = {
    "claim_max_age": Bound(1.0, 100.0, "control periods", "control periods, not seconds or milliseconds"),
    "skew_bound": Bound(None, 10.0, "s", *MILLISECONDS),
    "agent_timeout": Bound(None, 60.0, "s", *MILLISECONDS),
    "start_timeout": Bound(None, 300.0, "s", *MILLISECONDS),
    "bridge_timeout": Bound(None, 3600.0, "s", *MILLISECONDS),
    "delay": Bound(0.0, 1.0, "s", *MILLISECONDS),
    "loss": Bound(0.0, 0.9, "1", "a share of the messages, not a percentage", PERCENT),
}
"""The accepted range of every numeric key of the section."""


@dataclass(frozen=True)
class DistributedConfig:
    """How agent processes talk (docs/distributed.md); times s, ``claim_max_age`` control periods."""

    name: str = "khepera"
    """The formation's name in the key space ``formation/<name>/…``."""
    claim_max_age: float = 3.0
    """Control periods: a robot whose latest claim is older is out (it gets way and room)."""
    skew_bound: float = 0.05
    """s: clock offsets between hosts up to this are tolerated; beyond, they are reported."""
    agent_timeout: float = 0.5
    """s: the bridge puts an agent it has not heard for this long out of the formation (readmitted as a
    newcomer when heard again); longer than ``claim_max_age`` periods, so a busy moment does not reshuffle ranks."""
    listen: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    """Where the bridge listens (Zenoh router); ``tcp/0.0.0.0:7447`` for agents on other hosts."""
    connect: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    """Where an agent connects (``formation-agent --connect`` overrides)."""
    start_timeout: float = 20.0
    """s the bridge waits for every agent to report before the run starts."""
    bridge_timeout: float = 60.0
    """s: an agent whose bridge, once heard, has been silent this long takes it as gone (killed, its
    host down): its robot is stopped already (a silent bridge stops it), and it says so and exits,
    giving the port back (it held it for good, so that no other stop could reach the robot). A
    partition that heals sooner is rejoined."""
    delay: float = 0.0
    """s added to every message sent (fault injection, for tests and the bench)."""
    loss: float = 0.0
    """Share of messages dropped at random when sent (fault injection)."""
    seed: int = 0
    """Seed of the injected loss."""
    partitions: dict[str, tuple[float, float]] = field(default_factory=dict)
    """Robot id → (start, stop) s of nominal run time during which its agent hears and says nothing (injected)."""


def endpoint(text: str) -> str:
    """``text`` if it is a Zenoh endpoint like ``tcp/HOST:PORT``: the ``argparse`` type of
    ``--connect`` and ``--listen``, which says what is expected otherwise."""
    if not ENDPOINT.match(text):
        raise argparse.ArgumentTypeError(f"expected an endpoint like tcp/HOST:7447, got {text!r}")
    return text


def _endpoints(c: Checker, value: Any, path: str) -> tuple[str, ...]:
    items = [value] if isinstance(value, str) else c.items(value, path, "a list of endpoints like tcp/HOST:PORT")
    for index, item in enumerate(items):
        if not isinstance(item, str) or not ENDPOINT.match(item):
            c.fail(f"{path}[{index}]", "an endpoint like tcp/HOST:PORT", item)
    return tuple(str(item) for item in items)


def _partitions(c: Checker, value: Any, robot_ids: list[str]) -> dict[str, tuple[float, float]]:
    path = "distributed.partitions"
    partitions = {}
    for robot_id, span in c.by_robot(value, path, robot_ids).items():
        before = c.count
        start, stop = c.point(span, join(path, robot_id))
        if c.count == before and not 0 <= start < stop:
            c.fail(join(path, robot_id), "[start, stop] s with 0 <= start < stop", span)
        partitions[robot_id] = (start, stop)
    return partitions


def parse_distributed(c: Checker, data: Any, robot_ids: list[str]) -> DistributedConfig:
    """The section (``robot_ids``: the configured robots); absent keys keep the :class:`DistributedConfig` defaults."""
    d = c.section(data, "distributed", [f.name for f in fields(DistributedConfig)])
    values: dict[str, Any] = {}
    for key, bound in DISTRIBUTED_BOUNDS.items():
        if key in d:
            values[key] = c.bounded(d[key], join("distributed", key), bound)
    if "name" in d:
        if not isinstance(d["name"], str) or not NAME.match(d["name"]):
            c.fail("distributed.name", "a word of letters, digits, '_', '.' or '-'", d["name"])
        values["name"] = str(d["name"])
    for key in ("listen", "connect"):
        if key in d:
            values[key] = _endpoints(c, d[key], join("distributed", key))
    if "seed" in d:
        values["seed"] = c.integer(d["seed"], "distributed.seed", 0)
    if "partitions" in d:
        values["partitions"] = _partitions(c, d["partitions"], robot_ids)
    return DistributedConfig(**values)
