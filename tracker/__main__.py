"""``python -m tracker``: the same as ``tracker-calibrate``."""

from .cli import main

raise SystemExit(main())
