"""PC-side device drivers: serial link, CAN, host and slave boards, Kinect v2, recordings.

May import ``firmware_protocol`` only.
"""

from .errors import CommandRejectedError, DeviceNotFoundError, DeviceTimeoutError, DriverError, LinkLostError

__all__ = ["CommandRejectedError", "DeviceNotFoundError", "DeviceTimeoutError", "DriverError", "LinkLostError"]
