"""The drivers' exception family."""


class DriverError(Exception):
    """Base of every error a PC-side device driver raises; the message names the device."""


class DeviceNotFoundError(DriverError):
    """The address names no device (no such port, no camera, no CAN channel)."""


class DeviceTimeoutError(DriverError):
    """The device did not answer in time."""


class LinkLostError(DriverError):
    """An open link went away (cable pulled, board reset) and did not come back in time."""
