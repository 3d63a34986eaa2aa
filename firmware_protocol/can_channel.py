"""The CAN bus's address on a machine without CAN hardware: python-can's ``udp_multicast`` group and port.

The host board reaches its slaves on CAN; the twins put that bus on UDP multicast, one group
and port per simulation (a bus on a port of its own hears no other). Both ends — the twins
(``hil_mocks``) and the PC's drivers — read ``GROUP[:PORT]`` the same way, so the grammar lives
here, in the room both may import.
"""

from __future__ import annotations

import ipaddress

__all__ = ["split_udp_multicast"]


def split_udp_multicast(name: str) -> tuple[str, int | None]:
    """``GROUP[:PORT]`` (IPv6: ``[GROUP]:PORT`` or a bare ``GROUP``) -> (group, port or None).

    Raises ValueError with what is wrong and what was expected (the caller names the channel).
    """
    port_text: str | None = None
    if name.startswith("["):
        group, sep, rest = name[1:].partition("]")
        if not sep or (rest and not rest.startswith(":")):
            raise ValueError("expected [IPv6-GROUP]:PORT, e.g. [ff15::1]:43113")
        port_text = rest[1:] if rest else None
    elif name.count(":") == 1:
        group, port_text = name.split(":")
    else:
        group = name  # IPv4 without a port, or a bare IPv6 group
    try:
        is_multicast = ipaddress.ip_address(group).is_multicast
    except ValueError:
        is_multicast = False
    if not is_multicast:
        raise ValueError(
            f"{group!r} is not a multicast group; expected e.g. udp_multicast:239.74.163.2[:PORT] "
            "(224.0.0.0/4 or ff00::/8)"
        )
    if port_text is None:
        return group, None
    if not port_text.isdigit() or not 1 <= int(port_text) <= 65535:
        raise ValueError(f"port {port_text!r}: expected a UDP port 1-65535")
    return group, int(port_text)
