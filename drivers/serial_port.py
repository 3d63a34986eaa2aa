"""Opening the link's serial port from an address, and finding the descriptor its writes go to.

Apart from the link so that one place turns pyserial's failures into one line naming the
address, and one place decides whether the native heartbeat thread may write beside pyserial.
"""

from __future__ import annotations

import errno

import serial

from .errors import DeviceNotFoundError, DriverError

__all__ = ["open_serial_port", "plain_descriptor"]


def open_serial_port(address: str, baudrate: int, *, timeout: float = 0.02) -> serial.SerialBase:
    """Open ``address`` (path or pyserial URL), turning every failure into one line naming it."""
    is_url = "://" in address
    try:
        port = serial.serial_for_url(address, baudrate=baudrate, timeout=timeout, write_timeout=1.0, do_not_open=True)
        if not is_url:
            port.exclusive = True
        port.open()
        return port
    except ValueError as err:  # unknown URL scheme, bad settings
        raise DriverError(f"{address}: not a usable serial address ({err})") from None
    except (serial.SerialException, OSError) as err:
        code = getattr(err, "errno", None)
        text = str(err)
        if code is None and isinstance(err.args[0] if err.args else None, int):
            code = err.args[0]
        if code == errno.ENOENT or "No such file" in text:
            raise DeviceNotFoundError(
                f"{address}: no such serial port (is the robot connected? check the address)"
            ) from None
        if code == errno.EACCES or "Permission denied" in text:
            raise DriverError(
                f"{address}: permission denied opening the serial port (add the user to the 'dialout' group)"
            ) from None
        if code in (errno.EBUSY, errno.EAGAIN, errno.EWOULDBLOCK) or "exclusively lock" in text:
            raise DriverError(f"{address}: serial port in use by another program") from None
        if code == errno.ENOTTY or "Inappropriate ioctl" in text:
            raise DriverError(f"{address}: not a serial port (a tty was expected)") from None
        raise DriverError(f"{address}: cannot open the serial port: {text}") from None


def plain_descriptor(port: serial.SerialBase) -> tuple[int | None, str]:
    """The descriptor ``port.write()`` puts its bytes on unchanged (a tty or a socket), or None and why not.

    Only then may the native thread write beside pyserial: ``spy://`` logs in its ``write``,
    ``rfc2217://`` escapes bytes, ``loop://`` has no descriptor at all.
    """
    try:
        from serial import serialposix
        from serial.urlhandler import protocol_socket
    except ImportError as err:  # not a POSIX system
        return None, f"pyserial has no POSIX backend here ({err})"
    cls = type(port)
    if cls.write not in (serialposix.Serial.write, protocol_socket.Serial.write):
        return None, f"a {cls.__module__}.{cls.__qualname__} port does not write straight to a file descriptor"
    try:
        return port.fileno(), ""
    except Exception as err:
        return None, f"the port has no file descriptor ({err})"
