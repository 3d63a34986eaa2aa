"""Moved to :mod:`tunnelbot.typed_yaml` (the loader was never part of the wire).

This alias keeps working the modules that were being changed on other branches when it moved
(``hil_mocks/*.py``, ``robot/cli.py``, tests/test_{faults,vehicle,world}.py); import
:mod:`tunnelbot.typed_yaml` instead, and delete this file once nothing imports it.
"""

from ..typed_yaml import FailFn, SchemaError, from_mapping, load_yaml, param, read_yaml, to_mapping

__all__ = ["FailFn", "SchemaError", "from_mapping", "load_yaml", "param", "read_yaml", "to_mapping"]
