"""The device address grammar (drivers/addresses.py): any string is an address or one AddressError."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from tunnelbot.drivers.addresses import (
    SERIAL_URL_SCHEMES,
    AddressError,
    parse_camera_address,
    parse_can_channel,
    parse_serial_address,
)
from tunnelbot.drivers.errors import DriverError

PARSERS = [parse_camera_address, parse_can_channel, parse_serial_address]
PREFIXES = ["", "sim://", "replay://", "freenect2://", "socket://", "rfc2217://", "loop://", "socketcan:",
            "udp_multicast:", "virtual:", "spy://", "/dev/"]  # fmt: skip


@settings(max_examples=300, deadline=None)
@given(prefix=st.sampled_from(PREFIXES), rest=st.text(max_size=40), parse=st.sampled_from(PARSERS))
def test_any_string_parses_or_gives_one_address_error(prefix, rest, parse):
    address = prefix + rest
    try:
        parse(address)
    except AddressError as err:
        assert isinstance(err, DriverError) and "\n" not in err.why + err.expected
        assert err.why and err.expected and repr(address) in str(err)


def test_the_serial_schemes_are_the_installed_pyserial_handlers():
    assert {"loop", "socket", "rfc2217", "spy", "hwgrep", "alt"} <= set(SERIAL_URL_SCHEMES)


@pytest.mark.parametrize(
    ("parse", "address", "why"),
    [
        (parse_camera_address, "sim://[::1:5000", "HOST:PORT"),
        (parse_camera_address, "sim://host:5000/x", "HOST:PORT"),
        (parse_camera_address, "sim://host:0", "HOST:PORT"),
        (parse_camera_address, "sim://host:1?x=1", "unknown option(s) x"),
        (parse_serial_address, "rfc2217://[::1", "HOST:PORT"),
        (parse_serial_address, " /dev/ttyUSB0", "white space"),
        (parse_serial_address, "dev/ttyUSB0", "relative path"),
        (parse_can_channel, "socketcan:averyveryverylongname", "Linux network interface name"),
        (parse_can_channel, "udp_multicast:239.0.0.256", "multicast group"),
        (parse_can_channel, "virtual:a b", "white space"),
        (parse_can_channel, ":can0", "INTERFACE"),
    ],
)
def test_refusals_say_why(parse, address, why):
    with pytest.raises(AddressError) as info:
        parse(address)
    assert why in info.value.why, info.value.why


def test_accepted_forms_split_as_the_drivers_use_them():
    assert parse_camera_address("sim://[::1]:5000").rest == "[::1]:5000"
    assert parse_camera_address("replay:///d/run?1").rest == "/d/run?1"
    can = parse_can_channel("udp_multicast:ff15::1")
    assert (can.interface, can.channel) == ("udp_multicast", "ff15::1")
    assert parse_serial_address("SOCKET://h:1") == "SOCKET://h:1"  # pyserial compares schemes in lower case
