"""Errors raised by the Khepera III protocol codec and driver.

Every error the package raises on purpose derives from :class:`KheperaError`.
Bad arguments (a speed outside the firmware's range, a sensor number that does
not exist) are :class:`ValueError`, raised before anything is sent.
"""

from __future__ import annotations


class KheperaError(Exception):
    """Root of every error about a Khepera III link or its answers."""


class ProtocolError(KheperaError):
    """An answer that does not follow the protocol (wrong letter, count or field).

    ``received`` holds the raw bytes, so a technician can see what came.
    """

    def __init__(self, message: str, received: bytes = b"") -> None:
        super().__init__(f"{message}; received {received!r}" if received else message)
        self.received = received


class CommandRejected(KheperaError):
    """The firmware answered ``$``: it did not accept the command."""


class LinkTimeout(KheperaError, TimeoutError):
    """No complete answer arrived within the driver's timeout (retries included)."""


class LinkClosed(KheperaError):
    """The link is closed, or the device disappeared (unplugged, disconnected)."""


class PortInUse(LinkClosed):
    """Another program holds the port (opened exclusively): a second one would interleave its commands."""
