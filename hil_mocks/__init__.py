"""Simulated twins of every device, speaking the real protocol behind real ports.

Imports ``firmware_protocol`` and ``typed_yaml`` only — never ``drivers`` or ``robot`` — so a driver bug
cannot hide behind a mock that shares its code.
"""

from .errors import SimError

__all__ = ["SimError"]
