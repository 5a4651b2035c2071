"""Reading a configuration file: bounded in size, depth and expansion, never a traceback.

A file that cannot be a configuration is refused with a :class:`ConfigError` naming the file,
where (line, column) and what was expected, before anything large is built: a file over
:data:`MAX_FILE_BYTES`, binary or non-UTF-8 text, nesting deeper than :data:`MAX_DEPTH`,
aliases that expand to more than :data:`MAX_NODES` values ("billion laughs"), a recursive
alias, an integer literal over :data:`MAX_INT_CHARS` characters, a key written twice in one
mapping, or a value its YAML tag cannot hold (``2001-13-45``, ``!!int abc``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml
from yaml.error import Mark
from yaml.nodes import MappingNode, Node, ScalarNode, SequenceNode

from .checker import shown
from .errors import ConfigError
from .parse import parse_config
from .schema import Config

MAX_FILE_BYTES = 1 << 20
"""A configuration is a few KiB; a larger file is refused unread."""
MAX_DEPTH = 50
"""Deepest nesting of mappings and lists, counted through aliases (a configuration needs 5)."""
MAX_NODES = 100_000
"""Most values (scalars, lists, mappings) the document may hold once every alias is expanded."""
MAX_INT_CHARS = 40
"""Longest integer literal: a seed of 2**128 has 39 digits; 5000 digits are not a configuration."""
MERGE_TAG = "tag:yaml.org,2002:merge"


class _Refused(yaml.MarkedYAMLError):
    """A document the bounded loader will not build; ``problem`` says why, at ``problem_mark``."""

    def __init__(self, problem: str, mark: Mark) -> None:
        super().__init__(problem=problem, problem_mark=mark)
        self.where = f"line {mark.line + 1}, column {mark.column + 1}"


class BoundedLoader(yaml.SafeLoader):
    """A :class:`yaml.SafeLoader` that measures the document while composing it.

    Every node's expanded size and depth are known when it is composed (an alias reuses the
    measure of its anchor), so a document whose aliases would expand past :data:`MAX_NODES`
    is refused after reading only its text, and nesting past :data:`MAX_DEPTH` before Python's
    recursion limit is near. Duplicate keys are refused while composing each mapping.
    """

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._depth = 0
        self._measures: dict[int, tuple[int, int]] = {}
        """id(node) → (expanded values, expanded depth) of every node composed so far."""

    def compose_node(self, parent: Node | None, index: Any) -> Node | None:
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            target = self.anchors.get(event.anchor)
            if target is not None and id(target) not in self._measures:
                raise _Refused(
                    f"alias *{event.anchor} lies inside its own anchor (a recursive structure)", event.start_mark
                )
            return super().compose_node(parent, index)
        if self._depth >= MAX_DEPTH:
            raise _Refused(
                f"nested deeper than {MAX_DEPTH} levels; expected a configuration", self.peek_event().start_mark
            )
        self._depth += 1
        try:
            node = super().compose_node(parent, index)
        finally:
            self._depth -= 1
        if node is not None:
            self._measure(node)
        return node

    def _measure(self, node: Node) -> None:
        if isinstance(node, SequenceNode):
            children = list(node.value)
        elif isinstance(node, MappingNode):
            children = [child for pair in node.value for child in pair]
            self._refuse_duplicate_keys(node)
        else:
            children = []
        size = 1 + sum(self._measures[id(child)][0] for child in children)
        depth = 1 + max((self._measures[id(child)][1] for child in children), default=0)
        if size > MAX_NODES:
            raise _Refused(
                f"aliases expand to more than {MAX_NODES} values (a YAML alias bomb?); expected a configuration",
                node.start_mark,
            )
        if depth > MAX_DEPTH:
            raise _Refused(f"aliases nest deeper than {MAX_DEPTH} levels; expected a configuration", node.start_mark)
        self._measures[id(node)] = (size, depth)

    @staticmethod
    def _refuse_duplicate_keys(node: MappingNode) -> None:
        first: dict[tuple[str, str], int] = {}
        for key, _ in node.value:
            if not isinstance(key, ScalarNode) or key.tag == MERGE_TAG:
                continue
            if (key.tag, key.value) in first:
                raise _Refused(
                    f"duplicate key {key.value!r} (first on line {first[key.tag, key.value] + 1}); "
                    "the second would silently replace the first",
                    key.start_mark,
                )
            first[key.tag, key.value] = key.start_mark.line

    def construct_object(self, node: Node, deep: bool = False) -> Any:
        try:
            return super().construct_object(node, deep)
        except (ValueError, TypeError, LookupError, AttributeError, ArithmeticError) as error:
            value = shown(node.value) if isinstance(node, ScalarNode) else "this value"
            tag = node.tag.rsplit(":", 1)[-1]
            raise _Refused(f"{value} is not a valid {tag} ({error})", node.start_mark) from None

    def construct_yaml_int(self, node: ScalarNode) -> int:
        if len(node.value) > MAX_INT_CHARS:
            raise _Refused(
                f"an integer of {len(node.value)} characters; expected at most {MAX_INT_CHARS}", node.start_mark
            )
        return int(super().construct_yaml_int(node))


BoundedLoader.add_constructor("tag:yaml.org,2002:int", BoundedLoader.construct_yaml_int)


def read_text(path: str | Path, source: str) -> str:
    """The file's text: at most :data:`MAX_FILE_BYTES` of UTF-8 without NUL bytes."""
    try:
        with open(path, "rb") as handle:
            raw = handle.read(MAX_FILE_BYTES + 1)
    except OSError as error:
        raise ConfigError(source, [f"cannot read the file: {error.strerror or error}"]) from error
    if len(raw) > MAX_FILE_BYTES:
        raise ConfigError(source, [f"larger than {MAX_FILE_BYTES // 1024} KiB; expected a YAML configuration"])
    if b"\0" in raw:
        raise ConfigError(source, [f"a binary file (NUL byte at offset {raw.index(0)}); expected YAML text"])
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as error:
        raise ConfigError(
            source, [f"not UTF-8 text (byte 0x{raw[error.start]:02x} at offset {error.start}); expected YAML in UTF-8"]
        ) from None


def load_yaml(text: str, source: str) -> Any:
    """Parse ``text`` with :class:`BoundedLoader`; raise :class:`ConfigError` (with line and column) if it cannot."""
    try:
        loader = BoundedLoader(text)
        try:
            return loader.get_single_data()
        finally:
            loader.dispose()
    except _Refused as error:
        raise ConfigError(source, [f"{error.where}: {error.problem}"]) from None
    except yaml.YAMLError as error:
        raise ConfigError(source, [_yaml_problem(error)]) from error


def _yaml_problem(error: yaml.YAMLError) -> str:
    if isinstance(error, yaml.reader.ReaderError):
        return f"character U+{error.character:04X} at position {error.position}: not allowed in YAML text"
    mark = getattr(error, "problem_mark", None)
    where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark else ""
    return f"{where}not valid YAML ({getattr(error, 'problem', None) or error})"


def load_config(path: str | Path, *, require_simulation: bool = False, identify: bool = False) -> Config:
    """Read and validate a configuration (or, with ``require_simulation``, a scenario) file; ``identify``:
    robots may have no marker yet (``--identify``)."""
    source = str(path)
    data = load_yaml(read_text(path, source), source)
    return parse_config(data, source, require_simulation=require_simulation, identify=identify)
