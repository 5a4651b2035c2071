"""The one error of the configuration package."""

from __future__ import annotations


class ConfigError(Exception):
    """A configuration or scenario file that cannot be used; lists every problem."""

    def __init__(self, source: str, problems: list[str]) -> None:
        self.source = source
        self.problems = problems
        lines = "\n".join(f"  {source}: {problem}" for problem in problems)
        super().__init__(f"{len(problems)} problem(s) in {source}:\n{lines}")
