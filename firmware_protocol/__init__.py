"""The wire: message spec (one source of truth), framing, codec, generated C, Python and docs.

Imports nothing else of tunnelbot but the typed-YAML loader (``typed_yaml``, for the spec
file), so the boards' C and the PC's Python can both be checked against this package alone.
"""

from ..typed_yaml import SchemaError
from .errors import EncodeError, ProtocolError, SpecError, SpecMismatchError

__all__ = ["EncodeError", "ProtocolError", "SchemaError", "SpecError", "SpecMismatchError"]
