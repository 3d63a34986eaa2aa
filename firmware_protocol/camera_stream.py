"""Wire format of the simulated Kinect v2 stream (``sim://``), shared by both ends.

The simulator (``hil_mocks.kinect_server``) and the driver (``drivers.sim_camera``) may
not import each other, so the format lives here, like the serial protocol. It runs over
a reliable byte stream (a Unix socket or loopback TCP), so framing is a fixed header
followed by a payload whose length the header states; no checksums.

Messages::

    header  <4s H H I q q d I H H H H Q>  (HEADER.size = 56 bytes, little-endian)
        magic "TBKS", version, kind, sequence, device_timestamp (ticks of 0.125 ms,
        as libfreenect2 counts), server_time_ns (the server's monotonic_ns at send,
        informational: another process's clock), sim_time (s, the twins' clock),
        flags (IR | COLOR | POSE), depth height/width, color height/width, payload length
    HELLO   payload = UTF-8 JSON: {"name", "calibration": {...}, "rate"}   (sent first)
    FRAME   payload = [T_world_base 16 x f64 if POSE] + depth f32 (h, w) mm
                      + [ir f32 (h, w) if IR] + [color u8 (ch, cw, 3) BGR if COLOR]
    BYE     payload empty: the server is shutting down cleanly

Arrays travel in C order, native little-endian, so both ends view them without copies.
"""

from __future__ import annotations

import json
import socket
import struct
from dataclasses import dataclass

import numpy as np

from .errors import ProtocolError

__all__ = [
    "BYE",
    "FLAG_COLOR",
    "FLAG_IR",
    "FLAG_POSE",
    "FRAME",
    "HEADER",
    "HELLO",
    "MAGIC",
    "TICK",
    "VERSION",
    "DecodedFrame",
    "StreamClosedError",
    "StreamHeader",
    "decode_frame",
    "decode_header",
    "decode_hello",
    "encode_bye",
    "encode_frame",
    "encode_hello",
    "read_exact",
    "read_message",
    "ticks_from_seconds",
]

MAGIC = b"TBKS"
VERSION = 1
HELLO, FRAME, BYE = 1, 2, 3
FLAG_IR, FLAG_COLOR, FLAG_POSE = 1, 2, 4
TICK = 1.25e-4  # s per device timestamp count (libfreenect2's 0.125 ms)
HEADER = struct.Struct("<4sHHIqqdIHHHHQ")
MAX_PAYLOAD = 64 << 20  # refuse absurd lengths instead of allocating them


class StreamClosedError(ProtocolError):
    """The peer closed the stream (cleanly between messages, or in the middle of one)."""


@dataclass(frozen=True, kw_only=True)
class StreamHeader:
    kind: int
    sequence: int = 0
    device_timestamp: int = 0
    server_time_ns: int = 0
    sim_time: float = 0.0
    flags: int = 0
    depth_shape: tuple[int, int] = (0, 0)
    color_shape: tuple[int, int] = (0, 0)
    payload_len: int = 0

    def expected_payload(self) -> int:
        """Payload bytes a FRAME with these flags and shapes must carry."""
        h, w = self.depth_shape
        n = h * w * 4
        if self.flags & FLAG_POSE:
            n += 128
        if self.flags & FLAG_IR:
            n += h * w * 4
        if self.flags & FLAG_COLOR:
            n += self.color_shape[0] * self.color_shape[1] * 3
        return n


@dataclass(frozen=True, kw_only=True)
class DecodedFrame:
    header: StreamHeader
    depth: np.ndarray
    ir: np.ndarray | None
    color: np.ndarray | None
    T_world_base: np.ndarray | None


def ticks_from_seconds(t: float) -> int:
    """Device timestamp ticks (0.125 ms) for a time in seconds."""
    return round(t / TICK)


def _pack(header: StreamHeader) -> bytes:
    return HEADER.pack(
        MAGIC,
        VERSION,
        header.kind,
        header.sequence & 0xFFFFFFFF,
        header.device_timestamp,
        header.server_time_ns,
        header.sim_time,
        header.flags,
        *header.depth_shape,
        *header.color_shape,
        header.payload_len,
    )


def encode_hello(info: dict) -> bytes:
    """A complete HELLO message carrying ``info`` as JSON."""
    body = json.dumps(info, sort_keys=True).encode("utf-8")
    return _pack(StreamHeader(kind=HELLO, payload_len=len(body))) + body


def encode_bye() -> bytes:
    return _pack(StreamHeader(kind=BYE))


def encode_frame(
    *,
    sequence: int,
    device_timestamp: int,
    server_time_ns: int,
    sim_time: float,
    depth: np.ndarray,
    ir: np.ndarray | None = None,
    color: np.ndarray | None = None,
    T_world_base: np.ndarray | None = None,
) -> list[bytes | memoryview]:
    """A FRAME message as a list of buffers (header first) to send in order without copying."""
    depth = np.ascontiguousarray(depth, dtype="<f4")
    if depth.ndim != 2:
        raise ProtocolError(f"camera stream: depth must be a 2-D array, got shape {depth.shape}")
    parts: list[bytes | memoryview] = []
    flags = 0
    if T_world_base is not None:
        pose = np.ascontiguousarray(T_world_base, dtype="<f8")
        if pose.shape != (4, 4):
            raise ProtocolError(f"camera stream: T_world_base must be 4x4, got shape {pose.shape}")
        flags |= FLAG_POSE
        parts.append(memoryview(pose).cast("B"))
    parts.append(memoryview(depth).cast("B"))
    if ir is not None:
        ir = np.ascontiguousarray(ir, dtype="<f4")
        if ir.shape != depth.shape:
            raise ProtocolError(f"camera stream: ir shape {ir.shape} differs from depth shape {depth.shape}")
        flags |= FLAG_IR
        parts.append(memoryview(ir).cast("B"))
    color_shape = (0, 0)
    if color is not None:
        color = np.ascontiguousarray(color, dtype=np.uint8)
        if color.ndim != 3 or color.shape[2] != 3:
            raise ProtocolError(f"camera stream: color must be (H, W, 3) uint8, got shape {color.shape}")
        flags |= FLAG_COLOR
        color_shape = (color.shape[0], color.shape[1])
        parts.append(memoryview(color).cast("B"))
    length = sum(p.nbytes if isinstance(p, memoryview) else len(p) for p in parts)
    header = StreamHeader(
        kind=FRAME,
        sequence=sequence,
        device_timestamp=device_timestamp,
        server_time_ns=server_time_ns,
        sim_time=sim_time,
        flags=flags,
        depth_shape=(depth.shape[0], depth.shape[1]),
        color_shape=color_shape,
        payload_len=length,
    )
    return [_pack(header), *parts]


def decode_header(data: bytes | bytearray | memoryview) -> StreamHeader:
    """Parse and check a header; ProtocolError naming the field that is wrong."""
    if len(data) != HEADER.size:
        raise ProtocolError(f"camera stream: header needs {HEADER.size} bytes, got {len(data)}")
    magic, version, kind, seq, ts, server_ns, sim_t, flags, dh, dw, ch, cw, length = HEADER.unpack(data)
    if magic != MAGIC:
        raise ProtocolError(f"camera stream: expected magic {MAGIC!r}, found {bytes(magic)!r} (not a sim:// server?)")
    if version != VERSION:
        raise ProtocolError(f"camera stream: expected version {VERSION}, found {version} (server and driver differ)")
    if kind not in (HELLO, FRAME, BYE):
        raise ProtocolError(f"camera stream: unknown message kind {kind}")
    if length > MAX_PAYLOAD:
        raise ProtocolError(f"camera stream: payload of {length} bytes exceeds the {MAX_PAYLOAD} byte limit")
    header = StreamHeader(
        kind=kind,
        sequence=seq,
        device_timestamp=ts,
        server_time_ns=server_ns,
        sim_time=sim_t,
        flags=flags,
        depth_shape=(dh, dw),
        color_shape=(ch, cw),
        payload_len=length,
    )
    if kind == FRAME and header.expected_payload() != length:
        raise ProtocolError(
            f"camera stream: frame {seq} payload is {length} bytes, its shapes need {header.expected_payload()}"
        )
    return header


def decode_hello(payload: bytes | bytearray) -> dict:
    try:
        info = json.loads(bytes(payload).decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ProtocolError(f"camera stream: HELLO is not UTF-8 JSON ({err})") from None
    if not isinstance(info, dict):
        raise ProtocolError("camera stream: HELLO must be a JSON object")
    return info


def decode_frame(header: StreamHeader, payload: bytes | bytearray | memoryview) -> DecodedFrame:
    """Arrays viewing ``payload`` (no copy; keep the buffer alive, or copy)."""
    buf = memoryview(payload)
    off = 0
    pose = None
    h, w = header.depth_shape
    if header.flags & FLAG_POSE:
        pose = np.frombuffer(buf[off : off + 128], dtype="<f8").reshape(4, 4)
        off += 128
    depth = np.frombuffer(buf[off : off + h * w * 4], dtype="<f4").reshape(h, w)
    off += h * w * 4
    ir = None
    if header.flags & FLAG_IR:
        ir = np.frombuffer(buf[off : off + h * w * 4], dtype="<f4").reshape(h, w)
        off += h * w * 4
    color = None
    if header.flags & FLAG_COLOR:
        ch, cw = header.color_shape
        color = np.frombuffer(buf[off : off + ch * cw * 3], dtype=np.uint8).reshape(ch, cw, 3)
    return DecodedFrame(header=header, depth=depth, ir=ir, color=color, T_world_base=pose)


def read_exact(sock: socket.socket, n: int, *, at_boundary: bool = False) -> bytearray:
    """Exactly ``n`` bytes from ``sock``; StreamClosedError if the peer closes first."""
    out = bytearray(n)
    view = memoryview(out)
    got = 0
    while got < n:
        k = sock.recv_into(view[got:], n - got)
        if k == 0:
            where = "between messages" if at_boundary and got == 0 else f"after {got} of {n} bytes"
            raise StreamClosedError(f"camera stream closed by the peer {where}")
        got += k
    return out


def read_message(sock: socket.socket) -> tuple[StreamHeader, bytearray]:
    """One whole message (header, payload) from a blocking socket."""
    header = decode_header(read_exact(sock, HEADER.size, at_boundary=True))
    payload = read_exact(sock, header.payload_len) if header.payload_len else bytearray()
    return header, payload
