"""What a device address may look like, checked without opening anything.

Devices are opened from strings (DESIGN: "a real port and a simulated one are the same call
with a different string"). This module is the one grammar of those strings: the drivers
parse with it before they open, and ``tunnelbot config check`` checks a configuration's
``devices`` with it, so a mistyped address fails at the check instead of first at ``scan``.
It checks form only: whether the port, bus or camera is there is for the driver to find out.

* serial (``devices.host_serial``): an absolute device path (``/dev/ttyUSB0``, the pty link
  ``tunnelbot sim`` prints; ``COM3`` on Windows), or a pyserial URL whose scheme the
  installed pyserial handles (``loop://``, ``socket://HOST:PORT``, ``rfc2217://HOST:PORT``,
  ``spy://PORT``, ``hwgrep://REGEXP``, ``alt://PORT?class=...``).
* CAN (``devices.can_channel``): ``INTERFACE:CHANNEL`` with a python-can interface name;
  ``socketcan:`` wants a Linux interface name, ``udp_multicast:`` a multicast group address and
  optionally its port (``GROUP:PORT``, ``[IPv6-GROUP]:PORT``: each twin's bus has a port of its own).
* camera (``devices.kinect``): ``freenect2://[SERIAL][?pipeline=...]``, ``sim://HOST:PORT``,
  ``sim:///path/to.sock`` or ``replay://PATH``.

Each refusal is an :class:`AddressError` (a :class:`DriverError`) that carries the reason and
the accepted forms separately, so the config check can word it as its one line.
"""

from __future__ import annotations

import importlib
import pkgutil
import re
from dataclasses import dataclass
from urllib.parse import parse_qs, urlsplit

import can
import serial

from ..firmware_protocol.can_channel import split_udp_multicast
from .errors import DriverError

__all__ = [
    "CAMERA_FORMS",
    "FREENECT2_PIPELINES",
    "SERIAL_URL_SCHEMES",
    "AddressError",
    "CameraAddress",
    "CanChannel",
    "check_freenect2_query",
    "parse_camera_address",
    "parse_can_channel",
    "parse_serial_address",
]

CAMERA_FORMS = (
    "freenect2://[SERIAL][?pipeline=cpu|opengl|opencl|cuda]",
    "sim://HOST:PORT",
    "sim:///path/to.sock",
    "replay://PATH",
)
#: libfreenect2's packet pipelines, fastest first (a requested one falls back along this order).
FREENECT2_PIPELINES = ("cuda", "opencl", "opengl", "cpu")
_CAN_FORM = "INTERFACE:CHANNEL, e.g. socketcan:can0 or udp_multicast:239.74.163.2"
_IFNAMSIZ = 16  # Linux network interface names are at most 15 bytes


class AddressError(DriverError):
    """An address no driver could open whatever is plugged in; ``why`` and ``expected`` apart."""

    def __init__(self, what: str, address: object, why: str, expected: str) -> None:
        self.address = address
        self.why = why
        self.expected = expected
        super().__init__(f"{what} {address!r}: {why}; expected {expected}")


# -- camera -------------------------------------------------------------------------------


@dataclass(frozen=True)
class CameraAddress:
    """A parsed camera address: ``scheme://rest?query``."""

    scheme: str
    rest: str
    query: dict[str, str]


def _camera_error(address: object, why: str, expected: str | None = None) -> AddressError:
    return AddressError("camera address", address, why, expected or "one of " + ", ".join(CAMERA_FORMS))


def parse_camera_address(address: str) -> CameraAddress:
    """Split and check a camera address (``replay://`` keeps any ``?`` as part of its path)."""
    if not isinstance(address, str) or "://" not in address:
        raise _camera_error(address, "no scheme")
    scheme, rest = address.split("://", 1)
    if scheme not in ("freenect2", "sim", "replay"):
        raise _camera_error(address, f"unknown scheme {scheme!r}")
    query: dict[str, str] = {}
    if "?" in rest and scheme != "replay":
        rest, q = rest.split("?", 1)
        for k, v in parse_qs(q, keep_blank_values=True).items():
            query[k] = v[-1]
    if scheme == "freenect2":
        check_freenect2_query(address, query)
    if scheme == "sim" and not rest.startswith("/") and _host_port(rest) is None:
        raise _camera_error(address, "sim:// needs HOST:PORT or an absolute socket path")
    if scheme in ("sim", "replay") and query:
        raise _camera_error(address, f"unknown option(s) {', '.join(sorted(query))}", f"no options after {scheme}://")
    if scheme == "replay" and not rest:
        raise _camera_error(address, "replay:// needs a PATH")
    return CameraAddress(scheme, rest, query)


def check_freenect2_query(address: str, query: dict[str, str]) -> None:
    """``freenect2://`` takes one option, ``pipeline``, naming one of :data:`FREENECT2_PIPELINES`."""
    unknown = sorted(set(query) - {"pipeline"})
    if unknown:
        raise _camera_error(address, f"unknown option(s) {', '.join(unknown)}", "only the option pipeline")
    pipeline = query.get("pipeline")
    if pipeline is not None and pipeline not in FREENECT2_PIPELINES:
        raise _camera_error(address, f"pipeline {pipeline!r}", f"pipeline one of {'|'.join(FREENECT2_PIPELINES)}")


def _host_port(text: str) -> tuple[str, int] | None:
    """``HOST:PORT`` (``[v6]:PORT`` too) with a port 1-65535, or None."""
    try:
        parts = urlsplit("//" + text)
        port = parts.port
    except ValueError:  # an unclosed [, a port that is no number
        return None
    if not parts.hostname or port is None or port == 0 or parts.path or parts.query or parts.username:
        return None
    return parts.hostname, port


# -- CAN ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class CanChannel:
    """``INTERFACE:CHANNEL`` as python-can's ``can.Bus(interface=..., channel=...)`` takes it."""

    interface: str
    channel: str


def parse_can_channel(address: str) -> CanChannel:
    """Split and check ``INTERFACE:CHANNEL``."""
    if not isinstance(address, str):
        raise AddressError("CAN channel", address, "not a string", _CAN_FORM)
    interface, sep, channel = address.partition(":")
    if not sep or not interface or not channel:
        raise AddressError("CAN channel", address, "no INTERFACE before ':' and CHANNEL after it", _CAN_FORM)
    known = can.interfaces.VALID_INTERFACES  # python-can's own list, with the interfaces plugins add
    if interface not in known:
        raise AddressError(
            "CAN channel", address, f"unknown python-can interface {interface!r}", "one of " + ", ".join(sorted(known))
        )
    if interface == "socketcan":
        if len(channel.encode()) >= _IFNAMSIZ or channel in (".", "..") or re.search(r"[/:\s]", channel):
            raise AddressError(
                "CAN channel",
                address,
                "not a Linux network interface name",
                "socketcan:NAME, NAME as `ip link` shows it",
            )
    elif interface == "udp_multicast":
        try:
            split_udp_multicast(channel)
        except ValueError as err:
            raise AddressError(
                "CAN channel", address, str(err), "udp_multicast:GROUP[:PORT], GROUP in 224.0.0.0/4 or ff00::/8"
            ) from None
    elif re.search(r"\s", channel):
        raise AddressError("CAN channel", address, "white space in the channel", _CAN_FORM)
    return CanChannel(interface, channel)


# -- serial -------------------------------------------------------------------------------

_SERIAL_FORM = (
    "an absolute device path (/dev/ttyUSB0, the pty link `tunnelbot sim` prints, COM3 on Windows)"
    " or a pyserial URL ({schemes})"
)
_WINDOWS_PORT = re.compile(r"(?:\\\\\.\\)?COM[0-9]+", re.IGNORECASE)


def _serial_url_schemes() -> tuple[str, ...]:
    """The URL schemes the installed pyserial opens (its ``protocol_<scheme>`` handler modules)."""
    schemes = set()
    for package_name in serial.protocol_handler_packages:
        try:
            package = importlib.import_module(package_name)
        except ImportError:
            continue
        for module in pkgutil.iter_modules(getattr(package, "__path__", [])):
            if module.name.startswith("protocol_"):
                schemes.add(module.name.removeprefix("protocol_"))
    return tuple(sorted(schemes))


#: Found once, at import: every config load checks a serial address.
SERIAL_URL_SCHEMES = _serial_url_schemes()


def _serial_error(address: object, why: str) -> AddressError:
    forms = ", ".join(f"{s}://" for s in SERIAL_URL_SCHEMES)
    return AddressError("serial port", address, why, _SERIAL_FORM.format(schemes=forms))


def parse_serial_address(address: str) -> str:
    """Check a serial address as ``serial.serial_for_url`` would take it; returns it unchanged."""
    if not isinstance(address, str) or not address:
        raise _serial_error(address, "an empty address")
    if "\x00" in address or address != address.strip():
        raise _serial_error(address, "a NUL byte or white space at an end")
    if "://" in address:
        scheme, rest = address.split("://", 1)
        scheme = scheme.lower()  # as pyserial compares it
        if scheme not in SERIAL_URL_SCHEMES:
            raise _serial_error(address, f"unknown URL scheme {scheme!r}")
        if scheme in ("socket", "rfc2217") and _host_port(rest.split("?", 1)[0]) is None:
            raise _serial_error(address, f"{scheme}:// needs HOST:PORT with a port 1-65535")
        if scheme in ("spy", "alt", "hwgrep", "cp2110") and not rest.split("?", 1)[0]:
            raise _serial_error(address, f"{scheme}:// needs a port after it")
        return address
    if address.startswith("/") or _WINDOWS_PORT.fullmatch(address):
        return address
    raise _serial_error(address, "a relative path, which depends on the directory the command runs in")
