"""The bridge's configuration: one YAML file, validated strictly before anything moves.

Every problem in a file is reported at once, each with the file, the key path
and what was expected (``fig7.yaml: robots[1].priority: expected an integer >= 1,
got 'high'``). Unknown keys are errors. The schema, with units and ranges, is in
docs/configuration.md; ``formation-bridge --print-config`` prints a commented
default.

Modules: :mod:`.schema` (the dataclasses and their defaults), :mod:`.checker` (reading
values, collecting problems), one parser per section (:mod:`.robots`, :mod:`.formation`,
:mod:`.tuning`, :mod:`.camera`, :mod:`.simulation`), :mod:`.checks` (impossible set-ups
across sections), :mod:`.parse` (:func:`parse_config`) and :mod:`.loader` (:func:`load_config`:
a bounded YAML reader that never gives a traceback).
"""

from .checks import check_duration
from .errors import ConfigError
from .loader import MAX_DEPTH, MAX_FILE_BYTES, MAX_INT_CHARS, MAX_NODES, load_config
from .parse import parse_config
from .schema import CameraConfig, Config, RobotConfig, SimulationConfig

__all__ = [
    "MAX_DEPTH",
    "MAX_FILE_BYTES",
    "MAX_INT_CHARS",
    "MAX_NODES",
    "CameraConfig",
    "Config",
    "ConfigError",
    "RobotConfig",
    "SimulationConfig",
    "check_duration",
    "load_config",
    "parse_config",
]
