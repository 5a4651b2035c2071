"""Errors of the emulator: bad world set-ups, unknown robots or worlds, bad URL options."""

from __future__ import annotations


class SimError(Exception):
    """Root of every error the simulator raises on purpose."""
