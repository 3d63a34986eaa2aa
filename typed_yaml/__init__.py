"""Typed YAML: a YAML file a user wrote -> validated, frozen dataclasses, or one line saying why not.

One mechanism serves every YAML file of the project (the protocol spec, the robot
configuration, routes, recon settings, the simulator's world and fault files). A wrong key
or value fails at load with the file, the key path, what was expected and what was found —
never later as a ``KeyError`` deep inside a driver thread; a hostile file (huge, deeply
nested, a FIFO, /proc/self/mem) fails the same way, bounded in time and memory.

A room of its own that imports nothing of ours, so every room may use it (recon does not:
its config dataclasses carry the same constraints as plain ``field(metadata=...)`` dicts,
which :func:`check_definition` checks). :mod:`.reader` reads and parses; :mod:`.schema`
converts and validates. docs/architecture-config.md says why it is home-made.
"""

from .errors import SchemaDefinitionError, SchemaError
from .reader import MAX_BYTES, MAX_DEPTH, MAX_NODES, MAX_NUMBER_CHARS, dump_yaml, parse_yaml, read_yaml
from .schema import CONSTRAINTS, FailFn, check_definition, from_mapping, load_yaml, param, to_mapping

__all__ = [
    "CONSTRAINTS",
    "MAX_BYTES",
    "MAX_DEPTH",
    "MAX_NODES",
    "MAX_NUMBER_CHARS",
    "FailFn",
    "SchemaDefinitionError",
    "SchemaError",
    "check_definition",
    "dump_yaml",
    "from_mapping",
    "load_yaml",
    "param",
    "parse_yaml",
    "read_yaml",
    "to_mapping",
]
