"""Fuzzing: parsers and the configuration loader only ever fail with their documented errors.

The default run is short; ``pytest -m slow`` runs the long versions.
"""

from __future__ import annotations

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import sim
from bridge.cli import default_scenario
from bridge.config import ConfigError, load_config, parse_config
from khepera import VirtualClock
from khepera.errors import CommandRejected, ProtocolError
from tests.khepera.test_protocol import PARSERS

SCENARIO = yaml.safe_load(default_scenario().read_text())

VALUES = st.recursive(
    st.none() | st.booleans() | st.integers(-5, 5) | st.floats(allow_nan=True) | st.text(max_size=5),
    lambda children: st.lists(children, max_size=3) | st.dictionaries(st.text(max_size=6), children, max_size=3),
    max_leaves=8,
)


def mutate(data, path, value):
    """A copy of ``data`` with the item at ``path`` (a list of keys/indices) replaced by ``value``."""
    if not path:
        return value
    key, rest = path[0], path[1:]
    if isinstance(data, dict):
        copy = dict(data)
        copy[key] = mutate(copy.get(key), rest, value)
        return copy
    if isinstance(data, list) and isinstance(key, int) and data:
        copy = list(data)
        copy[key % len(copy)] = mutate(copy[key % len(copy)], rest, value)
        return copy
    return value


def paths(data, prefix=()):
    yield prefix
    if isinstance(data, dict):
        for k, v in data.items():
            yield from paths(v, (*prefix, k))
    elif isinstance(data, list):
        for i, v in enumerate(data):
            yield from paths(v, (*prefix, i))


ALL_PATHS = list(paths(SCENARIO))


def check_config(path_index, value):
    data = mutate(SCENARIO, list(ALL_PATHS[path_index % len(ALL_PATHS)]), value)
    try:
        parse_config(data, "fuzz.yaml", require_simulation=True)
    except ConfigError as error:
        assert error.problems and all(isinstance(problem, str) for problem in error.problems)
        assert str(error).startswith(f"{len(error.problems)} problem(s) in fuzz.yaml")


@settings(max_examples=300, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 10_000), VALUES)
def test_configuration_with_a_wrong_value_anywhere_gets_a_clear_error(path_index, value):
    check_config(path_index, value)


@given(st.text(max_size=200))
def test_malformed_yaml_text_gets_a_clear_error(tmp_path_factory, text):
    path = tmp_path_factory.mktemp("fuzz") / "bad.yaml"
    path.write_text(text)
    try:
        load_config(path, require_simulation=True)
    except ConfigError as error:
        assert "bad.yaml" in str(error)


def load_or_clear_error(path):
    """Loading ``path`` gives a scenario or a ConfigError naming the file, and nothing else."""
    try:
        load_config(path, require_simulation=True)
    except ConfigError as error:
        assert error.problems and str(error).startswith(f"{len(error.problems)} problem(s) in {path}")


@settings(max_examples=100)
@given(st.binary(max_size=300))
def test_any_bytes_in_a_file_get_a_clear_error(tmp_path_factory, data):
    path = tmp_path_factory.mktemp("fuzz") / "bytes.yaml"
    path.write_bytes(data)
    load_or_clear_error(path)


YAML_TOKENS = [
    "&a ",
    "&b ",
    "*a",
    "*b",
    "[",
    "]",
    "{",
    "}",
    ": ",
    ", ",
    "\n",
    "  ",
    "- ",
    "x",
    "1",
    "<<: ",
    "? ",
    "!!int ",
]


@settings(max_examples=200, deadline=1000)
@given(st.lists(st.sampled_from(YAML_TOKENS), max_size=60))
def test_yaml_built_of_anchors_aliases_and_nesting_gets_a_clear_error(tmp_path_factory, tokens):
    path = tmp_path_factory.mktemp("fuzz") / "tokens.yaml"
    path.write_text("".join(tokens))
    load_or_clear_error(path)


@pytest.mark.slow
@settings(max_examples=20_000, deadline=None)
@given(st.binary(max_size=200), st.sampled_from(range(len(PARSERS))))
def test_parsers_long_fuzz(data, which):
    try:
        PARSERS[which](data)
    except (ProtocolError, CommandRejected):
        pass


@pytest.mark.slow
@settings(max_examples=5_000, deadline=None)
@given(st.binary(max_size=300))
def test_emulator_long_fuzz(data):
    world = sim.World(VirtualClock())
    link = sim.LinkEndpoint(world, world.add_robot("1"))
    link.feed(data, 0.0)
    for byte in link.take(float("inf")).split(b"\r\n"):
        assert byte == b"" or byte[:1] in b"$abcdefghijklmnoprvz"


@pytest.mark.slow
@settings(max_examples=5_000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 10_000), VALUES)
def test_configuration_long_fuzz(path_index, value):
    check_config(path_index, value)
