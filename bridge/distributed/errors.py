"""The errors of the distributed runtime: one hierarchy."""

from __future__ import annotations


class DistributedError(Exception):
    """Something the distributed runtime cannot go on with (a session, an agent process, a message)."""


class MessageError(DistributedError):
    """A message that does not decode: wrong version, a missing or mistyped field (both named)."""


class AgentRefused(DistributedError):
    """The run did not start: an agent reads another configuration than the bridge's (no robot moved)."""
