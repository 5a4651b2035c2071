"""Asynchrony rules: how old a message is, which robots are out, how far a sender's clock is off. Pure.

Every message carries its sender's wall-clock ``stamp``; a receiver measures its age against its
own clock. Clocks on different hosts differ: a message "from the future" by no more than
``skew_bound`` is taken as just sent (age 0); beyond that it is still used, with age 0, but the
sender's clock is reported. A sender whose clock is behind makes its messages look old: its
claims count as out (the robot gets way and room) and its poses stale (the safety supervisor
stops the robot): both safe, and :class:`SkewTracker` says why.

A robot is **out** when its latest claim is older than ``claim_max_age`` control periods (or it
has never claimed): every agent treats it as today's runtime treats a robot whose link failed.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field

from .keys import ClaimMessage

__all__ = ["SKEW_SAMPLES", "SKEW_WINDOW", "SkewTracker", "message_age", "split_claims"]

SKEW_WINDOW = 50
"""Messages of one sender over which its clock offset is estimated (the smallest apparent delay)."""
SKEW_SAMPLES = 10
"""Messages of a sender needed before its offset is judged (the first ones after start-up are slow)."""


def message_age(stamp: float, now: float) -> float:
    """s since ``stamp`` (sender's clock) at ``now`` (receiver's clock), never negative.

    A stamp ahead of ``now`` (the sender's clock is ahead) is age 0, whatever the skew: reporting
    a skew beyond the bound is :class:`SkewTracker`'s job.
    """
    return max(0.0, now - stamp)


def split_claims(
    claims: Mapping[str, ClaimMessage], robots: list[str], now: float, max_age: float
) -> tuple[list[ClaimMessage], list[str]]:
    """The claims of ``robots`` no older than ``max_age`` s at ``now`` (s), and the robots that are out.

    A robot without a claim, or whose latest claim is older than ``max_age``, is out.
    """
    fresh, out = [], []
    for robot_id in robots:
        claim = claims.get(robot_id)
        if claim is not None and message_age(claim.stamp, now) <= max_age:
            fresh.append(claim)
        else:
            out.append(robot_id)
    return fresh, out


@dataclass
class SkewTracker:
    """Estimates each sender's clock offset from the messages it sends; reports offsets beyond ``bound`` s.

    The apparent delay of a message (receipt time − stamp) is the true delay plus the offset of
    the receiver's clock over the sender's; the smallest over the last :data:`SKEW_WINDOW`
    messages is taken as the offset (the true delay is then near its minimum, a millisecond on a
    LAN), once it holds :data:`SKEW_SAMPLES` messages. An offset of more than ``bound`` either way is
    reported once, until it comes back. One
    way, a clock behind and a network constantly that slow look the same (only a round trip could
    tell them apart): the report says both.
    """

    bound: float
    _delays: dict[str, deque[float]] = field(default_factory=dict)
    _reported: set[str] = field(default_factory=set)

    def note(self, sender: str, stamp: float, received: float) -> str:
        """Note a message of ``sender`` stamped ``stamp`` and received at ``received`` (s); a report or ''."""
        delays = self._delays.setdefault(sender, deque(maxlen=SKEW_WINDOW))
        delays.append(received - stamp)
        offset = self.offset(sender)
        if len(delays) < SKEW_SAMPLES:
            return ""
        if abs(offset) <= self.bound:
            self._reported.discard(sender)
            return ""
        if sender in self._reported:
            return ""
        self._reported.add(sender)
        if offset > 0:
            return (
                f"messages of {sender} arrive at least {offset * 1000:.0f} ms after their stamps "
                f"(bound {self.bound * 1000:.0f} ms): its clock is behind this host's, or the network is that slow"
            )
        return (
            f"clock of {sender} is at least {-offset * 1000:.0f} ms ahead of this host's "
            f"(bound {self.bound * 1000:.0f} ms): its stamps are not to be trusted"
        )

    def offset(self, sender: str) -> float:
        """s by which this host's clock is ahead of ``sender``'s (0 before any message)."""
        delays = self._delays.get(sender)
        return min(delays) if delays else 0.0

    def skewed(self) -> dict[str, float]:
        """Sender → offset (s), for the senders beyond the bound now."""
        return {sender: self.offset(sender) for sender in self._reported}
