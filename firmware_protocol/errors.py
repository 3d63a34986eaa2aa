"""The wire's exception family."""


class ProtocolError(Exception):
    """Base of every error the protocol layer raises (spec, encoding, framing)."""


class SpecError(ProtocolError):
    """The message spec itself is malformed or inconsistent."""


class EncodeError(ProtocolError):
    """A message could not be encoded: a value outside its field's range, a wrong type."""


class SpecMismatchError(ProtocolError):
    """The two ends of a link were built from different message specs."""
