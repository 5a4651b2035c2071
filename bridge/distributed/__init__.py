"""One agent per robot as its own process, over Zenoh (issue 15).

Modules: :mod:`.keys` (the key space and the message codecs, pure), :mod:`.timing` (message ages,
claims that are out, clock skew; pure), :mod:`.transport` (a Zenoh session with optional injected
delay, loss and partition), :mod:`.agent` (one robot's agent: its link, safety and ``RobotAgent``),
:mod:`.cli` (the ``formation-agent`` command), :mod:`.coordinator` (the bridge's side: poses and
structure out, states in, one run log and summary; agent processes), :mod:`.lab` (the emulated
robots served over TCP on the real clock, for ``--mock --realtime``). The key space is in docs/distributed.md.
"""

from .errors import DistributedError, MessageError

__all__ = ["DistributedError", "MessageError"]
