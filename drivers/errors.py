"""The drivers' exception family."""

from __future__ import annotations

from typing import Any


class DriverError(Exception):
    """Base of every error a PC-side device driver raises; the message names the device."""


class DeviceNotFoundError(DriverError):
    """The address names no device (no such port, no camera, no CAN channel)."""


class DeviceTimeoutError(DriverError):
    """The device did not answer in time."""


class LinkLostError(DriverError):
    """An open link went away (cable pulled, board reset) and did not come back in time."""


class CommandRejectedError(DriverError):
    """The board answered a command with NACK; ``code`` is the :class:`messages.NackCode`."""

    def __init__(self, message: str, code: Any) -> None:
        super().__init__(message)
        self.code = code
