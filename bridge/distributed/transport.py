"""A Zenoh session carrying the formation's messages, with injected delay and loss for tests.

:class:`Bus` opens one Zenoh session (``router`` on the bridge, ``client`` for an agent that only
connects, ``peer`` for one that also listens), encodes and decodes the messages of :mod:`.keys`,
and counts what it sent and received (messages, bytes) for the bench. Multicast scouting is off:
sessions find each other only through the endpoints given, so parallel runs on one machine never
hear each other.

Injected faults act on the sending side, message by message: each is dropped with probability
``loss`` (seeded) and otherwise sent ``delay`` seconds late by a scheduler thread, in order.
:meth:`Bus.partition` cuts the session off (nothing sent, nothing taken in) until a given time.

Zenoh's congestion control drops a message it cannot queue within a millisecond (its default for a
put), which a loaded machine's scheduler can cause in a burst. The periodic messages (poses, claims,
states, the structure) keep that: the next period's copy supersedes a lost one. A stop, an event
and a hello (once a second) are sent with ``BLOCK`` (a stop also at ``REAL_TIME`` priority):
nothing supersedes them (a stop is published a few times in a burst, an event once), and losing
them would leave a robot moving or a report out of the log.
"""

from __future__ import annotations

import heapq
import itertools
import json
import logging
import random
import re
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import zenoh

from .errors import DistributedError, MessageError
from .keys import EventMessage, HelloMessage, Message, StopMessage, decode, encode

__all__ = ["Bus", "BusStats", "delivery"]

log = logging.getLogger(__name__)


def delivery(message: Message) -> dict[str, Any]:
    """Zenoh put options for ``message``: express always; ``BLOCK`` congestion control for a stop
    (at ``REAL_TIME`` priority), an event and a hello, which are never superseded (module docstring)."""
    if isinstance(message, StopMessage):
        return {"congestion_control": zenoh.CongestionControl.BLOCK, "priority": zenoh.Priority.REAL_TIME}
    if isinstance(message, (EventMessage, HelloMessage)):
        return {"congestion_control": zenoh.CongestionControl.BLOCK}
    return {}


def zenoh_problem(text: str) -> str:
    """Zenoh's error ``text`` as a sentence for a user: the message inside a ``Json5Err``, without the
    Rust source locations of Zenoh's build (`` at /…/endpoint.rs:615.``)."""
    inner = re.search(r'msg: "(.*?)", location', text)
    text = inner.group(1) if inner else text
    return re.sub(r"\s+at /\S+\.rs:\d+\.?", "", text).strip()


Handler = Callable[[Message, float], None]
"""Called with a decoded message and its receipt time (s, wall clock), on a Zenoh thread."""


@dataclass
class BusStats:
    """What a session carried: messages and payload bytes, both ways; drops; undecodable messages."""

    sent: int = 0
    sent_bytes: int = 0
    dropped: int = 0
    received: int = 0
    received_bytes: int = 0
    bad: int = 0


def session_config(
    mode: str, listen: tuple[str, ...], connect: tuple[str, ...], connect_timeout: float = 10.0
) -> zenoh.Config:
    """A Zenoh configuration: ``mode`` (router, peer, client), its endpoints, no multicast scouting;
    opening fails when no ``connect`` endpoint answers within ``connect_timeout`` s."""
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(mode))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if connect:
        config.insert_json5("connect/timeout_ms", str(int(connect_timeout * 1000)))
        config.insert_json5("connect/exit_on_failure", "true")
    return config


class Bus:
    """One process's Zenoh session for the formation.

    Args:
        mode: ``router`` (the bridge), ``client`` or ``peer``.
        listen: endpoints to listen on (``tcp/HOST:PORT``).
        connect: endpoints to connect to.
        delay: s every message sent is held back (injected).
        loss: share of messages sent that are dropped (injected, seeded by ``seed``).
        connect_timeout: s to wait for a ``connect`` endpoint to answer.

    Raises:
        DistributedError: Zenoh refused the configuration or an endpoint (a port in use).
    """

    def __init__(
        self,
        mode: str,
        *,
        listen: tuple[str, ...] = (),
        connect: tuple[str, ...] = (),
        delay: float = 0.0,
        loss: float = 0.0,
        seed: int = 0,
        connect_timeout: float = 10.0,
    ) -> None:
        try:
            self.session = zenoh.open(session_config(mode, listen, connect, connect_timeout))
        except zenoh.ZError as error:
            where = ", ".join([*(f"listen {e}" for e in listen), *(f"connect {e}" for e in connect)])
            problem = zenoh_problem(str(error))
            if problem.startswith("Unable to connect"):  # "… to any of [Single(tcp/…)]. Timeout!"
                problem = (
                    f"no answer within {connect_timeout:g} s: is a bridge running and listening there (its "
                    "distributed.listen), and is that port reachable from this host?"
                )
            raise DistributedError(f"cannot open a Zenoh {mode} session ({where}): {problem}") from error
        self.stats = BusStats()
        self.delay = delay
        self.loss = loss
        self._rng = random.Random(seed)
        self._lock = threading.Condition()
        self._queue: list[tuple[float, int, str, bytes, dict[str, Any]]] = []
        self._order = itertools.count()
        self._cut_until = 0.0
        self._closed = False
        self._subscribers: list[Any] = []
        self._sender: threading.Thread | None = None
        if delay > 0:
            self._sender = threading.Thread(target=self._send_late, name="zenoh delayed sender", daemon=True)
            self._sender.start()

    def partition(self, until: float) -> None:
        """Send nothing and take nothing in until ``until`` (s, wall clock): a cut cable."""
        self._cut_until = until

    def cut(self) -> bool:
        return time.time() < self._cut_until

    def heard_by(self, key: str, within: float) -> bool:
        """Whether any session subscribes to ``key``, as Zenoh's matching status tells this session within
        ``within`` s (a new session learns the others' subscriptions a few hundred ms after it opens)."""
        publisher = self.session.declare_publisher(key)
        deadline = time.monotonic() + within
        try:
            while True:
                status = publisher.matching_status  # a MatchingStatus (the stubs say a bool: take either)
                matching = bool(getattr(status, "matching", status))
                if matching or time.monotonic() > deadline:
                    return matching
                time.sleep(0.05)
        finally:
            publisher.undeclare()

    def put(self, key: str, message: Message) -> None:
        """Send ``message`` on ``key`` (maybe dropped or held back, when injected)."""
        payload = encode(message)
        options = delivery(message)
        with self._lock:
            if self._closed or self.cut() or (self.loss > 0 and self._rng.random() < self.loss):
                self.stats.dropped += 1
                return
            self.stats.sent += 1
            self.stats.sent_bytes += len(payload)
            if self.delay > 0:
                late = (time.monotonic() + self.delay, next(self._order), key, payload, options)
                heapq.heappush(self._queue, late)
                self._lock.notify()
                return
        self._put(key, payload, options)

    def _put(self, key: str, payload: bytes, options: dict[str, Any]) -> None:
        try:
            self.session.put(key, payload, express=True, **options)
        except zenoh.ZError as error:  # a session closing under a late message
            log.info("message on %s not sent: %s", key, error)

    def _send_late(self) -> None:
        while True:
            with self._lock:
                while not self._closed and (not self._queue or self._queue[0][0] > time.monotonic()):
                    wait = self._queue[0][0] - time.monotonic() if self._queue else None
                    self._lock.wait(wait)
                if self._closed:
                    return
                _, _, key, payload, options = heapq.heappop(self._queue)
            self._put(key, payload, options)

    def subscribe(self, key_expr: str, handler: Handler) -> None:
        """Call ``handler`` with every message on ``key_expr`` (undecodable ones are counted and logged)."""

        def take(sample: zenoh.Sample) -> None:
            received = time.time()
            if self.cut():
                return
            payload = sample.payload.to_bytes()
            key = str(sample.key_expr)
            try:
                message = decode(key, payload)
            except MessageError as error:
                self.stats.bad += 1
                log.warning("%s", error)
                return
            self.stats.received += 1
            self.stats.received_bytes += len(payload)
            handler(message, received)

        self._subscribers.append(self.session.declare_subscriber(key_expr, take))

    def close(self) -> None:
        """Close the session (messages still held back are dropped); safe to call twice."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._lock.notify_all()
        if self._sender is not None:
            self._sender.join(timeout=1.0)
        for subscriber in self._subscribers:
            subscriber.undeclare()
        self.session.close()

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
