"""The wire's exception family."""


class ProtocolError(Exception):
    """Base of every error the protocol layer raises (spec, encoding, framing)."""


class SpecError(ProtocolError):
    """The message spec itself is malformed or inconsistent."""


class EncodeError(ProtocolError):
    """A message could not be encoded: a value outside its field's range, a wrong type."""


class DecodeError(ProtocolError):
    """Bytes are not a valid message: unknown CAN id, wrong length, a value the spec does not allow."""


class SpecMismatchError(ProtocolError):
    """The two ends of a link were built from different message specs.

    ``pc`` and ``board`` hold the two hashes (or versions) so a caller can log them.
    """

    def __init__(self, message: str, *, pc: int | None = None, board: int | None = None) -> None:
        super().__init__(message)
        self.pc = pc
        self.board = board


class VersionMismatchError(SpecMismatchError):
    """The two ends speak different protocol versions (a kind of spec mismatch)."""
