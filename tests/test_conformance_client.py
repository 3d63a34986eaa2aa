"""A client written from the protocol reference alone, against the test vectors and the host-board twin.

Nothing of ``tunnelbot.firmware_protocol`` is imported (a test below checks this file's own imports):
the message layouts, enums, flags, parameters, wiring and constants are parsed from the generated
``protocol.md`` as data, and the framing (COBS, the seeded CRC-32C, the header) is implemented here
from that document's words. If the document leaves out or misstates a rule a client needs, this
client disagrees with the vectors or with the twin and a test fails. The twin is the device under
test: a real pty, paced like the UART, with its slaves on a real CAN bus.
"""

from __future__ import annotations

import ast
import json
import math
import re
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import serial
from waiting import run_for, run_until, wait_for

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "firmware_protocol" / "generated" / "protocol.md"
VECTORS = ROOT / "firmware_protocol" / "generated" / "test_vectors.json"


# ============================================================================ the document, as data
@dataclass(frozen=True)
class Field:
    name: str
    type: str
    base: str
    count: int  # items (arrays), bytes (str)
    scale: float | None
    raw_lo: int | None
    raw_hi: int | None
    enum: str | None
    flags: str | None


@dataclass(frozen=True)
class Message:
    name: str
    key: int  # serial id, or CAN base id
    direction: str
    size: int
    fields: tuple[Field, ...]


_TYPE = re.compile(r"^(u8|u16|u24|u32|u64|i8|i16|i24|i32|i64|f32|f64|str)(?:\[(\d+)\])?$")


def _rows(lines: list[str], start: int) -> list[list[str]]:
    """The body rows of the first Markdown table at or after ``start``."""
    i = start
    while not lines[i].startswith("|"):
        i += 1
    out = []
    for line in lines[i + 2 :]:
        if not line.startswith("|"):
            break
        out.append([c.strip() for c in line.strip().strip("|").split("|")])
    return out


def _section(lines: list[str], title: str) -> int:
    return next(i for i, line in enumerate(lines) if line.startswith(title))


def _ticked(cell: str) -> str:
    return cell.strip("`")


class Doc:
    """What the reference says, parsed from its text and tables."""

    def __init__(self, text: str) -> None:
        self.text = text
        lines = text.splitlines()
        self.spec_hash = int(re.search(r"spec hash \*\*`([0-9a-f]{8})`\*\*", text).group(1), 16)
        self.version = int(re.search(r"Protocol version \*\*(\d+)\*\*", text).group(1))
        self.max_payload = int(re.search(r"max_payload = (\d+) bytes", text).group(1))
        self.seed_register = int(
            re.search(r"register starts at `spec_hash XOR 0xFFFFFFFF` = `([0-9a-f]{8})`", text)[1], 16
        )
        self.check = int(re.search(r'CRC-32C\("123456789"\) = `([0-9a-f]{8})`', text)[1], 16)
        self.check_seeded = int(
            re.search(r'crc32c\("123456789", initial=0x[0-9a-f]{8}\) = `([0-9a-f]{8})`', text)[1], 16
        )
        self.residue = int(re.search(r"the result is always `([0-9a-f]{8})`", text)[1], 16)
        self.enums = self._tables(lines, "## 9. Enums", "## 10. Flags")
        self.flags = self._tables(lines, "## 10. Flags", None)
        self.serial: dict[str, Message] = {}
        self.can: dict[str, Message] = {}
        head = re.compile(
            r"^### ([A-Z_]+) \((id 0x([0-9a-f]+)|CAN id 0x([0-9a-f]+) \+ slave id), (\w+).*?, (\d+) bytes?\)$"
        )
        for i, line in enumerate(lines):
            mt = head.match(line)
            if not mt:
                continue
            name, sid, cid, direction, size = mt.group(1), mt.group(3), mt.group(4), mt.group(5), int(mt.group(6))
            fields = () if "No fields." in lines[i + 2 : i + 5] else tuple(self._field(r) for r in _rows(lines, i + 1))
            msg = Message(name, int(sid or cid, 16), direction, size, fields)
            (self.serial if sid else self.can)[name] = msg
        self.by_id = {msg.key: msg for msg in self.serial.values()}
        self.params = {}
        for row in _rows(lines, _section(lines, "## 5. Parameters")):
            pid, name, unit, default, rng, ro = row[:6]
            lo, hi = (float(x) for x in rng.strip("[]").split(","))
            self.params[_ticked(name)] = (int(pid), unit, float(default), lo, hi, ro == "yes")
        self.motors = [
            (_ticked(r[1]), r[2], int(r[3]), int(r[4]), r[5] == "yes")
            for r in _rows(lines, text_index(lines, "| index"))
        ]
        timing = {r[0]: r[1] for r in _rows(lines, text_index(lines, "| what | value |"))}
        self.pc_heartbeat_period = float(
            re.search(r"every ([\d.]+) s", timing["HEARTBEAT (PC → board), recommended"])[1]
        )
        self.watchdog_timeout = float(timing["`watchdog_timeout`, default"].split()[0])
        self.hello_retry = float(timing["PC HELLO repeat until answered"].split()[0])

    @staticmethod
    def _tables(lines: list[str], start: str, end: str | None) -> dict[str, dict[str, int]]:
        a = _section(lines, start)
        b = _section(lines, end) if end else len(lines)
        out = {}
        for i in range(a, b):
            mt = re.match(r"^### `(\w+)`$", lines[i])
            if mt:
                out[mt.group(1)] = {_ticked(r[1]): int(r[0]) for r in _rows(lines, i + 1)}
        return out

    @staticmethod
    def _field(row: list[str]) -> Field:
        _, name, ftype, _unit, scale, _rng, raw, meaning = row
        ftype = _ticked(ftype)
        base, count = _TYPE.match(ftype).groups()
        lo = hi = None
        if ".." in raw:
            lo, hi = (int(x) for x in raw.split(".."))
        enum = re.search(r"enum `(\w+)`", meaning)
        flags = re.search(r"flags `(\w+)`", meaning)
        return Field(
            _ticked(name),
            ftype,
            base,
            int(count) if count else 1,
            float(scale) if scale else None,
            lo,
            hi,
            enum and enum.group(1),
            flags and flags.group(1),
        )


def text_index(lines: list[str], prefix: str) -> int:
    return next(i for i, line in enumerate(lines) if line.startswith(prefix))


D = Doc(DOC.read_text(encoding="utf-8"))


# ============================================================================ framing, from section 2
def _crc_table() -> list[int]:
    table = []
    for i in range(256):
        c = i
        for _ in range(8):
            c = (c >> 1) ^ 0x82F63B78 if c & 1 else c >> 1  # the reflected polynomial
        table.append(c)
    return table


_T = _crc_table()


def crc32c(data: bytes, initial: int = 0) -> int:
    """CRC-32C with ``initial`` as a previous CRC value: the register starts at initial XOR 0xFFFFFFFF."""
    c = initial ^ 0xFFFFFFFF
    for b in data:
        c = _T[(c ^ b) & 0xFF] ^ (c >> 8)
    return c ^ 0xFFFFFFFF


def cobs_encode(data: bytes) -> bytes:
    out, block = bytearray(), bytearray()
    for b in data:
        if b == 0:
            out += bytes([len(block) + 1]) + block
            block = bytearray()
        else:
            block.append(b)
            if len(block) == 254:
                out += b"\xff" + block
                block = bytearray()
    out += bytes([len(block) + 1]) + block
    return bytes(out)


def cobs_decode(data: bytes) -> bytes:
    out, i = bytearray(), 0
    while i < len(data):
        code = data[i]
        if code == 0 or i + code > len(data):
            raise ValueError("not COBS: a block runs past the frame")
        out += data[i + 1 : i + code]
        i += code
        if code < 0xFF and i < len(data):
            out.append(0)
    return bytes(out)


_CODES = {"u8": "B", "u16": "H", "u32": "I", "u64": "Q", "i8": "b", "i16": "h", "i32": "i", "i64": "q", "f32": "f"}
_CODES["f64"] = "d"


def _pack_item(f: Field, value: Any) -> bytes:
    if f.base == "str":
        raw = value.encode("utf-8")
        assert len(raw) <= f.count and b"\x00" not in raw, f"{f.name}: {value!r} does not fit"
        return raw + bytes(f.count - len(raw))
    if f.base in ("f32", "f64"):
        assert math.isfinite(value), f"{f.name}: not finite"
        return struct.pack("<" + _CODES[f.base], value)
    raw = round(value / f.scale) if f.scale else int(value)
    if f.base in ("u24", "i24"):
        return raw.to_bytes(3, "little", signed=f.base == "i24")
    return struct.pack("<" + _CODES[f.base], raw)


def _unpack_item(f: Field, data: bytes) -> tuple[Any, int]:
    """(value in the unit, raw integer or None)."""
    if f.base == "str":
        return data.split(b"\x00")[0].decode("utf-8", "replace"), None
    if f.base in ("u24", "i24"):
        raw = int.from_bytes(data, "little", signed=f.base == "i24")
    else:
        raw = struct.unpack("<" + _CODES[f.base], data)[0]
    if f.base in ("f32", "f64"):
        return raw, None
    return (raw * f.scale if f.scale else raw), raw


def _item_size(f: Field) -> int:
    return f.count if f.base == "str" else int(f.base[1:]) // 8


def pack_payload(msg: Message, values: dict[str, Any]) -> bytes:
    out = b""
    for f in msg.fields:
        v = values[f.name]
        items = v if f.count > 1 and f.base != "str" else [v]
        for x in items:
            out += _pack_item(f, x)
    assert len(out) == msg.size
    return out


def unpack_payload(msg: Message, payload: bytes) -> dict[str, Any]:
    values, offset = {}, 0
    for f in msg.fields:
        n = 1 if f.base == "str" else f.count
        size = _item_size(f)
        items = []
        for _ in range(n):
            items.append(_unpack_item(f, payload[offset : offset + size])[0])
            offset += size
        values[f.name] = items if f.count > 1 and f.base != "str" else items[0]
    return values


def frame(msg_id: int, seq: int, payload: bytes, *, version: int | None = None, seed: int | None = None) -> bytes:
    """0x00, COBS(header, payload, CRC), 0x00; HELLO's CRC seeded with 0, the others with the spec hash."""
    ver = D.version if version is None else version
    body = bytes([ver]) + seq.to_bytes(2, "little") + bytes([msg_id, len(payload)]) + payload
    if seed is None:
        seed = 0 if msg_id == D.serial["HELLO"].key else D.spec_hash
    return b"\x00" + cobs_encode(body + crc32c(body, seed).to_bytes(4, "little")) + b"\x00"


def encode(name: str, seq: int, **values: Any) -> bytes:
    msg = D.serial[name]
    return frame(msg.key, seq, pack_payload(msg, values))


@dataclass(frozen=True)
class Rx:
    t: float
    name: str
    seq: int
    v: dict[str, Any]


def parse_frame(part: bytes) -> Rx | None:
    """One part between delimiters, or None when the document says to drop it."""
    try:
        body = cobs_decode(part)
    except ValueError:
        return None
    if len(body) < 9:
        return None
    msg_id = body[3]
    seed = 0 if msg_id == D.serial["HELLO"].key else D.spec_hash
    if crc32c(body, seed) != D.residue:
        return None
    msg = D.by_id.get(msg_id)
    if msg is None or body[4] != len(body) - 9 or body[4] != msg.size:
        return None
    seq = int.from_bytes(body[1:3], "little")
    return Rx(time.monotonic(), msg.name, seq, unpack_payload(msg, body[5:-4]))


# ============================================================================ the client over a pty
class Client:
    """The PC end: frames out, a reader thread that keeps every decoded frame, a heartbeat thread."""

    def __init__(self, port: str) -> None:
        self.ser = serial.Serial(port, 1_000_000, timeout=0.005)
        self.rx: list[Rx] = []
        self.seq = 0
        self.beating = threading.Event()
        self.running = True
        self.cond = threading.Condition()
        self.send_lock = threading.Lock()
        self.threads = [threading.Thread(target=t, daemon=True) for t in (self._read, self._beat)]
        for th in self.threads:
            th.start()

    def close(self) -> None:
        self.running = False
        for th in self.threads:
            th.join(2)
        self.ser.close()

    def write(self, data: bytes) -> None:
        with self.send_lock:
            self.ser.write(data)

    def next_seq(self) -> int:
        with self.send_lock:
            s, self.seq = self.seq, (self.seq + 1) & 0xFFFF
            return s

    def send(self, name: str, **values: Any) -> int:
        seq = self.next_seq()
        self.write(encode(name, seq, **values))
        return seq

    def mark(self) -> int:
        with self.cond:
            return len(self.rx)

    def wait(self, pred: Callable[[Rx], bool], since: int, timeout: float = 2.0) -> Rx:
        deadline = time.monotonic() + timeout
        with self.cond:
            i = since
            while True:
                while i < len(self.rx):
                    if pred(self.rx[i]):
                        return self.rx[i]
                    i += 1
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError("no matching frame from the board")
                self.cond.wait(left)

    def frames(self, name: str, since: int = 0) -> list[Rx]:
        with self.cond:
            return [r for r in self.rx[since:] if r.name == name]

    def answer(self, seq: int, timeout: float = 2.0, since: int = 0) -> Rx:
        """The ACK or NACK naming ``seq``."""
        return self.wait(lambda r: r.name in ("ACK", "NACK") and r.v["acked_seq"] == seq, since, timeout)

    def command(self, name: str, **values: Any) -> Rx:
        mark = self.mark()
        return self.answer(self.send(name, **values), since=mark)

    def raw_command(self, data_for_seq: Callable[[int], bytes]) -> Rx:
        mark = self.mark()
        seq = self.next_seq()
        self.write(data_for_seq(seq))
        return self.answer(seq, since=mark)

    def hello(self, *, spec_hash: int | None = None, version: int | None = None) -> Rx:
        """Section 3: say HELLO until the board answers; a board HELLO with seq 0 is its boot HELLO, not an answer."""
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline:
            mark = self.mark()
            self.send(
                "HELLO",
                protocol_version=D.version if version is None else version,
                spec_hash=D.spec_hash if spec_hash is None else spec_hash,
                board_kind=D.enums["board_kind"]["pc"],
                board_id=0,
                firmware_version="conformance",
                uptime=0.0,
            )
            try:
                got = self.wait(lambda r: r.name == "HELLO", mark, D.hello_retry)
            except AssertionError:
                continue
            if got.seq != 0:
                return got
        raise AssertionError("the board never answered HELLO")

    def _read(self) -> None:
        buf = b""
        while self.running:
            try:
                data = self.ser.read(self.ser.in_waiting or 1)
            except (OSError, serial.SerialException):
                return
            if not data:
                continue
            parts = (buf + data).split(b"\x00")
            buf = parts.pop()
            got = [r for r in (parse_frame(p) for p in parts if p) if r is not None]
            if got:
                with self.cond:
                    self.rx.extend(got)
                    self.cond.notify_all()

    def _beat(self) -> None:
        while self.running:
            if self.beating.wait(0.05):
                self.send("HEARTBEAT", sender_time=time.monotonic_ns() // 1000, echo_time=0)
                time.sleep(D.pc_heartbeat_period)


# ============================================================================ helpers for the tests
CODE = D.enums["nack_code"]
ACKF = D.flags["ack_flags"]
STATUS = D.flags["status"]
MODE = D.enums["control_mode"]
PARAM = {name: p[0] for name, p in D.params.items()}


def targets(left: float, right: float, flippers=(0.0,) * 4, flipper_mode: str = "position") -> dict[str, Any]:
    return {
        "track_mode": [MODE["velocity"]] * 2,
        "track_velocity": [left, right],
        "flipper_mode": [MODE[flipper_mode]] * 4,
        "flipper_target": list(flippers),
    }


def nack_code(r: Rx) -> str | None:
    if r.name != "NACK":
        return None
    return next(k for k, v in CODE.items() if v == r.v["code"])


def status_bits(r: Rx) -> set[str]:
    return {k for k, b in STATUS.items() if r.v["status"] >> b & 1}


def ack_flags(r: Rx) -> set[str]:
    assert r.name == "ACK", r
    return {k for k, b in ACKF.items() if r.v["flags"] >> b & 1}


def f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


def heartbeat_heard(client: Client) -> None:
    """Beat, and wait until the board's HEARTBEAT echoes one of ours: it has heard one (section: heartbeat)."""
    mark, since = client.mark(), time.monotonic_ns() // 1000
    client.beating.set()
    client.wait(lambda r: r.name == "HEARTBEAT" and r.v["echo_time"] >= since, mark, 2.0)


@pytest.fixture(scope="module")
def twin():
    from tunnelbot.hil_mocks.sim_config import SimConfig
    from tunnelbot.hil_mocks.simulation import Simulation
    from tunnelbot.hil_mocks.world_config import default_world_config

    world = default_world_config(support_kind="none", width=8.0)
    with Simulation(SimConfig(start_s=5.0), world=world, seed=4, realtime=True) as sim:
        yield sim


@pytest.fixture
def client(twin):
    run_until(twin, 0.2, "booted")
    c = Client(twin.serial_port)
    yield c
    c.close()


# ============================================================================ the tests
def test_this_client_imports_nothing_of_the_protocol_package() -> None:
    tree = ast.parse(Path(__file__).read_text(encoding="utf-8"))
    names = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    names += [n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    assert not [n for n in names if "firmware_protocol" in n], names


def test_the_documents_crc_statements_hold_for_a_crc_written_from_them() -> None:
    assert crc32c(b"123456789") == D.check == 0xE3069283  # the standard CRC-32C check value
    assert crc32c(b"123456789", D.spec_hash) == D.check_seeded
    assert D.seed_register == D.spec_hash ^ 0xFFFFFFFF
    body = b"\x01\x05\x00\x02\x10" + bytes(16)
    assert crc32c(body + crc32c(body, D.spec_hash).to_bytes(4, "little"), D.spec_hash) == D.residue
    assert crc32c(body + crc32c(body, 0).to_bytes(4, "little"), 0) == D.residue


def test_the_worked_examples_in_the_document_are_what_this_client_sends() -> None:
    hb = encode("HEARTBEAT", 5, sender_time=1_000_000, echo_time=0)
    assert f"frame  {hb.hex(' ')}" in D.text
    hello = encode(
        "HELLO", 0, protocol_version=D.version, spec_hash=D.spec_hash, board_kind=D.enums["board_kind"]["pc"],
        board_id=0, firmware_version="tunnelbot-pc", uptime=0.0,
    )  # fmt: skip
    assert f"frame  {hello.hex(' ')}" in D.text


def test_every_test_vector_encodes_and_decodes_as_the_document_says() -> None:
    vec = json.loads(VECTORS.read_text(encoding="utf-8"))
    assert int(vec["spec_hash"], 16) == D.spec_hash and vec["protocol_version"] == D.version
    assert {v["message"] for v in vec["serial"]} == set(D.serial)
    assert {v["message"] for v in vec["can"]} == set(D.can)
    assert max(msg.size for msg in D.serial.values()) <= D.max_payload
    for v in vec["serial"]:
        msg = D.serial[v["message"]]
        assert v["msg_id"] == msg.key
        got = frame(msg.key, v["seq"], pack_payload(msg, v["fields"]))
        assert got.hex() == v["frame"], v["message"]
        assert len(got) <= D.max_payload + 9 + 2 + (D.max_payload + 9 + 253) // 254
        rx = parse_frame(bytes.fromhex(v["frame"])[1:-1])
        assert rx is not None and rx.name == msg.name and rx.seq == v["seq"]
        _same(rx.v, v["fields"], msg.name)
    for v in vec["can"]:
        msg = D.can[v["message"]]
        assert v["can_id"] == msg.key + v["slave_id"]
        data = pack_payload(msg, v["fields"])
        assert data.hex() == v["data"], v["message"]
        _same(unpack_payload(msg, data), v["fields"], msg.name)


def _same(got: dict, want: dict, where: str) -> None:
    for k, w in want.items():
        g = got[k]
        for a, b in zip(g if isinstance(g, list) else [g], w if isinstance(w, list) else [w], strict=True):
            if isinstance(b, float):
                assert math.isclose(a, b, rel_tol=1e-12, abs_tol=1e-12), (where, k, a, b)
            else:
                assert a == b, (where, k, a, b)


def test_boot_hello_is_seq_0_and_telemetry_flows_before_any_hello(make_sim) -> None:
    twin = make_sim(start=False)  # the port exists, the clock does not run: listen from before the boot
    c = Client(twin.serial_port)
    try:
        twin.run()
        boot = c.wait(lambda r: r.name == "HELLO", 0, 3.0)
        assert boot.seq == 0 and boot.v["spec_hash"] == D.spec_hash and boot.v["protocol_version"] == D.version
        wait_for(
            lambda: len(c.frames("TELEMETRY")) >= 5 and c.frames("HEARTBEAT"),
            3.0,
            "5 TELEMETRY and a HEARTBEAT before any HELLO",
            clock=twin,
        )
        tel = c.frames("TELEMETRY")
        assert len(tel) >= 5 and c.frames("HEARTBEAT")  # no HELLO, no heartbeat from us: it talks anyway
        seqs = [r.seq for r in c.rx]
        assert seqs == list(range(len(seqs)))  # one counter for every frame the board sends, from 0
        # motion before a HELLO is refused with the reason, not dropped
        heartbeat_heard(c)
        assert nack_code(c.command("MOTOR_TARGETS", **targets(0.2, 0.2))) == "no_hello"
        assert nack_code(c.command("SET_PARAM", param=PARAM["telemetry_rate"], value=50.0)) == "no_hello"
        assert c.command("GET_PARAM", param=PARAM["telemetry_rate"]).name == "ACK"  # served regardless
        answer = c.hello()
        assert answer.seq > seqs[-1]  # answering a HELLO does not restart the board's seq
        assert c.command("MOTOR_TARGETS", **targets(0.0, 0.0)).name == "ACK"
    finally:
        c.close()


def test_handshake_heartbeat_drive_with_the_documented_signs(client, twin) -> None:
    client.hello()
    assert nack_code(client.command("MOTOR_TARGETS", **targets(0.3, 0.3))) == "not_ready"  # no heartbeat yet
    heartbeat_heard(client)
    start = client.frames("TELEMETRY")[-1]
    ack = client.command("MOTOR_TARGETS", **targets(0.3, 0.3))
    assert ack.name == "ACK" and ack_flags(ack) == set()
    run_for(twin, 0.6, "driving")
    now = client.wait(lambda r: r.name == "TELEMETRY", client.mark())
    assert "motors_enabled" in status_bits(now)
    moved = [b - a for a, b in zip(start.v["encoder"], now.v["encoder"], strict=True)]
    for i, (name, kind, _, _, inverted) in enumerate(D.motors):
        if kind == "track":  # forward: an inverted motor counts down (section 1, section 6)
            assert (moved[i] < -100) if inverted else (moved[i] > 100), (name, moved[i])
    hb = client.wait(lambda r: r.name == "HEARTBEAT" and r.v["echo_time"] > 0, client.mark())
    assert hb.v["echo_time"] <= time.monotonic_ns() // 1000  # it echoes our sender_time
    assert client.command("MOTOR_TARGETS", **targets(0.0, 0.0)).name == "ACK"


def test_frames_with_a_good_crc_the_board_cannot_act_on_are_nacked_with_the_documented_code(client) -> None:
    client.hello()
    heartbeat_heard(client)
    mt = D.serial["MOTOR_TARGETS"]
    good = pack_payload(mt, targets(0.1, 0.1))
    six = bytearray(good)
    six[2:4] = (6000).to_bytes(2, "little", signed=True)  # 6 m/s: outside the message's ±5 m/s
    bad_mode = bytearray(good)
    bad_mode[0] = 7  # no such control_mode
    get, put = D.serial["GET_PARAM"].key, D.serial["SET_PARAM"].key
    position = pack_payload(mt, targets(0.1, 0.1) | {"track_mode": [MODE["position"]] * 2})
    cases = [  # (what, id, payload, header version, the code the document gives)
        ("unknown id", 0x7E, b"\x01", None, "unknown_message"),
        ("a TELEMETRY from the PC", D.serial["TELEMETRY"].key, bytes(52), None, "unknown_message"),
        ("GET_PARAM of param 99", get, struct.pack("<H", 99), None, "unknown_param"),
        ("SET_PARAM of param 0", put, struct.pack("<Hf", 0, 1.0), None, "unknown_param"),
        ("SET_PARAM NaN", put, struct.pack("<Hf", PARAM["track_kp"], math.nan), None, "bad_value"),
        ("6 m/s", mt.key, bytes(six), None, "bad_value"),
        ("an out-of-range enum", mt.key, bytes(bad_mode), None, "bad_value"),
        ("a track in position mode", mt.key, position, None, "bad_value"),
        ("a short payload", get, b"\x07", None, "bad_length"),
        ("another header version", mt.key, good, 2, "spec_mismatch"),
    ]
    for what, msg_id, payload, version, code in cases:
        reply = client.raw_command(lambda s, i=msg_id, p=payload, v=version: frame(i, s, p, version=v))
        assert nack_code(reply) == code, (what, reply)
        assert reply.v["acked_id"] == msg_id, what
    # a frame whose CRC fails, and an ACK echoed back, get no answer at all
    mark = client.mark()
    seq = client.next_seq()
    client.write(frame(D.serial["GET_PARAM"].key, seq, struct.pack("<H", PARAM["track_kp"]), seed=D.spec_hash ^ 1))
    ack = D.serial["ACK"]
    echo_seq = client.next_seq()
    client.write(frame(ack.key, echo_seq, pack_payload(ack, {"acked_id": 1, "acked_seq": 1, "flags": 0})))
    assert client.command("GET_PARAM", param=PARAM["track_kp"]).name == "ACK"  # the board is still there
    answered = {r.v["acked_seq"] for r in client.rx[mark:] if r.name in ("ACK", "NACK")}
    assert seq not in answered and echo_seq not in answered


def test_the_hello_rule_refuses_motion_after_a_mismatching_hello_until_a_matching_one(client) -> None:
    client.beating.set()
    for wrong in ({"spec_hash": D.spec_hash ^ 0x1234}, {"version": D.version + 1}):
        mark = client.mark()
        answer = client.hello(**wrong)
        assert answer.v["spec_hash"] == D.spec_hash  # answered, so the PC can see the mismatch
        client.wait(lambda r: r.name == "LOG" and "spec mismatch" in r.v["text"], mark)
        assert nack_code(client.command("MOTOR_TARGETS", **targets(0.2, 0.2))) == "spec_mismatch"
        assert nack_code(client.command("SET_PARAM", param=PARAM["telemetry_rate"], value=50.0)) == "spec_mismatch"
        assert nack_code(client.command("CLEAR_ESTOP")) == "spec_mismatch"
        assert client.command("GET_PARAM", param=PARAM["telemetry_rate"]).name == "ACK"
    assert client.command("ESTOP", source=D.enums["estop_source"]["pc"]).name == "ACK"  # a stop always works
    client.hello()
    assert client.command("CLEAR_ESTOP").name == "ACK"
    assert client.command("MOTOR_TARGETS", **targets(0.0, 0.0)).name == "ACK"


def test_parameters_as_the_table_says(client) -> None:
    client.hello()
    for name, (pid, _unit, default, _lo, _hi, _ro) in D.params.items():
        mark = client.mark()
        seq = client.send("GET_PARAM", param=pid)
        value = client.wait(lambda r, pid=pid: r.name == "PARAM_VALUE" and r.v["param"] == pid, mark)
        assert client.answer(seq, since=mark).name == "ACK"
        if name != "max_track_speed" and name != "watchdog_timeout":  # the other tests may have set these two
            assert value.v["value"] == f32(default), name
    # the bounds are accepted as float32; one step outside is refused; read-only refuses any value
    _, _, default, lo, hi, _ = D.params["watchdog_timeout"]
    for ok in (lo, hi, default):
        mark = client.mark()
        seq = client.send("SET_PARAM", param=PARAM["watchdog_timeout"], value=ok)
        value = client.wait(lambda r: r.name == "PARAM_VALUE", mark)
        assert value.v["value"] == f32(ok)
        ack = client.answer(seq, since=mark)
        assert ack.name == "ACK" and client.rx.index(value) < client.rx.index(ack)  # PARAM_VALUE, then ACK
    for bad in (lo / 2, hi * 2, -1.0):
        assert nack_code(client.command("SET_PARAM", param=PARAM["watchdog_timeout"], value=bad)) == "bad_value"
    ro = [name for name, p in D.params.items() if p[5]]
    assert ro, "the document names no read-only parameter"
    for name in ro:
        assert nack_code(client.command("SET_PARAM", param=PARAM[name], value=0.0)) == "read_only_param"


def test_the_ack_says_what_the_board_clamped_and_to_what(client, twin) -> None:
    client.hello()
    heartbeat_heard(client)
    assert client.command("SET_PARAM", param=PARAM["max_track_speed"], value=1.0).name == "ACK"
    fast = client.command("MOTOR_TARGETS", **targets(3.0, 3.0))
    assert ack_flags(fast) == {"track_speed_limited"}
    run_for(twin, 1.5, "up to speed")
    assert max(twin.truth()["track_speed"]) < 1.05  # driven at max_track_speed, not 3 m/s
    hi = D.params["flipper_max_angle"][2]
    high = client.command("MOTOR_TARGETS", **targets(0.0, 0.0, flippers=(hi + 0.5, 0.0, 0.0, 0.0)))
    assert ack_flags(high) == {"flipper_angle_limited"}
    spin = client.command("MOTOR_TARGETS", **targets(0.0, 0.0, flippers=(3.0,) * 4, flipper_mode="velocity"))
    assert ack_flags(spin) == {"flipper_speed_limited"}
    assert ack_flags(client.command("MOTOR_TARGETS", **targets(0.5, 0.5))) == set()
    assert ack_flags(client.command("MOTOR_TARGETS", **targets(0.0, 0.0))) == set()


def test_estop_latches_even_from_a_malformed_frame_and_needs_fresh_targets(client) -> None:
    client.hello()
    heartbeat_heard(client)
    assert client.command("MOTOR_TARGETS", **targets(0.2, 0.2)).name == "ACK"
    mark = client.mark()
    reply = client.raw_command(lambda s: frame(D.serial["ESTOP"].key, s, b"\x09"))  # no such estop_source
    assert reply.name == "ACK"
    tel = client.wait(lambda r: r.name == "TELEMETRY", client.rx.index(reply))
    assert "estop" in status_bits(tel) and "motors_enabled" not in status_bits(tel)
    assert nack_code(client.command("MOTOR_TARGETS", **targets(0.2, 0.2))) == "estopped"
    assert client.command("CLEAR_ESTOP").name == "ACK"
    tel = client.wait(lambda r: r.name == "TELEMETRY", client.mark())
    assert not {"estop", "motors_enabled"} & status_bits(tel)  # zero until fresh targets
    assert client.command("MOTOR_TARGETS", **targets(0.0, 0.0)).name == "ACK"
    assert [r.name for r in client.rx[mark:]].count("NACK") == 1


def test_the_watchdog_stops_without_heartbeats_and_fresh_targets_restart(client) -> None:
    client.hello()
    assert client.command("SET_PARAM", param=PARAM["watchdog_timeout"], value=D.watchdog_timeout).name == "ACK"
    heartbeat_heard(client)
    assert client.command("MOTOR_TARGETS", **targets(0.2, 0.2)).name == "ACK"
    mark = client.mark()
    client.beating.clear()
    fault = client.wait(lambda r: r.name == "FAULT", mark, 2.0)
    assert fault.v["code"] == D.enums["fault_code"]["watchdog_stop"]
    assert fault.v["detail"] == round(D.watchdog_timeout * 1000)
    tel = client.wait(lambda r: r.name == "TELEMETRY" and "watchdog_stop" in status_bits(r), mark)
    assert "motors_enabled" not in status_bits(tel)
    heartbeat_heard(client)
    tel = client.wait(lambda r: r.name == "TELEMETRY", client.mark())
    assert "watchdog_stop" in status_bits(tel)  # heartbeats alone do not restart
    assert client.command("MOTOR_TARGETS", **targets(0.0, 0.0)).name == "ACK"
    tel = client.wait(lambda r: r.name == "TELEMETRY", client.mark())
    assert "watchdog_stop" not in status_bits(tel)


def test_a_board_reset_forgets_the_hello_and_says_so(client, twin) -> None:
    from tunnelbot.hil_mocks.faults import Fault

    client.hello()
    client.beating.set()
    mark = client.mark()
    twin.inject(Fault(kind="board_reset", duration=0.2))
    boot = client.wait(lambda r: r.name == "HELLO", mark, 5.0)
    assert boot.seq == 0  # a board HELLO with seq 0 while the link is up: the board reset
    fault = client.wait(lambda r: r.name == "FAULT", client.rx.index(boot))
    assert fault.v["code"] == D.enums["fault_code"]["board_reset"]
    assert nack_code(client.command("MOTOR_TARGETS", **targets(0.0, 0.0))) == "no_hello"
    client.hello()
    heartbeat_heard(client)  # the document: a HEARTBEAT must precede the first MOTOR_TARGETS
    assert client.command("MOTOR_TARGETS", **targets(0.0, 0.0)).name == "ACK"
