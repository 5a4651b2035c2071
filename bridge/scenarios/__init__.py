"""The paper's figures as scenario files (package data): a configuration plus its simulation section.

``fig6_triangle_to_diamond`` (the default of ``formation-bridge --mock``) and ``fig7_obstacles``.
"""

from __future__ import annotations

from pathlib import Path

FOLDER = Path(__file__).parent
DEFAULT = "fig6_triangle_to_diamond"


def names() -> list[str]:
    """The shipped scenarios, by name (the file name without ``.yaml``)."""
    return sorted(path.stem for path in FOLDER.glob("*.yaml"))


def scenario_path(name: str = DEFAULT) -> Path:
    """The file of a shipped scenario; raises ``KeyError`` naming the choices for an unknown name."""
    path = FOLDER / f"{name.removesuffix('.yaml')}.yaml"
    if not path.is_file():
        raise KeyError(f"no shipped scenario {name!r}; shipped: {', '.join(names())}")
    return path
