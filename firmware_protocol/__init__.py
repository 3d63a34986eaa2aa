"""The wire: message spec (one source of truth), framing, codec, generated C and docs.

Imports nothing else of tunnelbot, so the boards' C and the PC's Python can both be
checked against this package alone.
"""

from .errors import EncodeError, ProtocolError, SpecError, SpecMismatchError
from .schema import SchemaError

__all__ = ["EncodeError", "ProtocolError", "SchemaError", "SpecError", "SpecMismatchError"]
