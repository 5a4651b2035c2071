"""``python -m sim`` is ``khepera-sim``."""

from .cli import main

raise SystemExit(main())
