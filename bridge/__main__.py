"""``python -m bridge`` is ``formation-bridge``."""

from .cli import main

raise SystemExit(main())
