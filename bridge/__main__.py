"""``python -m bridge`` is ``formation-bridge``."""

from .entry import main

main()
