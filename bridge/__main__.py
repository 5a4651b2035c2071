"""``python -m bridge`` is ``formation-bridge``."""

from .cli import entry

entry()
