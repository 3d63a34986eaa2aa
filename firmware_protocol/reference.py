"""The Markdown protocol reference (``generated/protocol.md``), written from the spec.

The reference is the document a client is written from without reading our code, so it
states every rule a client needs: byte order, COBS, the CRC register's start value, what
goes in the PC's HELLO, timing and rates, signs and wiring, the parameter table, and which
frame gets which answer. Tables (messages, enums, flags, parameters, motors) are machine-
readable: tests/test_conformance_client.py builds its client from them. The worked examples
are encoded by the codec at generation time, so they cannot drift from the wire.
"""

from __future__ import annotations

from . import codec, framing
from . import messages as m
from .spec import CRC_SIZE, HEADER_SIZE, FieldSpec, MessageSpec, Spec

__all__ = ["markdown", "num"]


def num(x: float) -> str:
    """A number as written in the spec: exact, shortest round-trip form (1677721.5, not 1.67772e+06)."""
    x = float(x)
    if x.is_integer() and abs(x) < 1e15:
        return str(int(x))
    return repr(x)


def _bytes(n: int) -> str:
    return "1 byte" if n == 1 else f"{n} bytes"


def _cell(text: str) -> str:
    return text.replace("|", "/").replace("\n", " ")


def _range(f: FieldSpec, spec: Spec) -> tuple[str, str]:
    """(range in the unit, raw range on the wire) for a message table."""
    ft = f.ftype
    if ft.is_str:
        return "", f"{ft.count} bytes"
    if ft.is_float:
        return "finite", "IEEE-754, not NaN or ±inf"
    if f.enum:
        return "", "a value of the enum"
    if f.flags:
        return "", f"defined bits only (mask 0x{spec.flags[f.flags].mask:x})"
    lo, hi = f.raw_bounds
    raw = f"{lo}..{hi}"
    if f.range is not None:
        return f"[{num(f.range[0])}, {num(f.range[1])}]", raw
    return "", raw


def _message_table(msg: MessageSpec, spec: Spec) -> list[str]:
    o = [
        "| offset | field | type | unit | scale | range | raw | meaning |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    offset = 0
    for f in msg.fields:
        meaning = f.description
        if f.enum:
            meaning = (meaning + "; " if meaning else "") + f"enum `{f.enum}`"
        if f.flags:
            meaning = (meaning + "; " if meaning else "") + f"flags `{f.flags}`"
        rng, raw = _range(f, spec)
        scale = num(f.scale) if f.scale else ""
        o.append(
            f"| {offset} | `{f.name}` | `{f.type}` | {f.unit or ''} | {scale} | {rng} | {raw} | {_cell(meaning)} |"
        )
        offset += f.ftype.size
    return o


def _example_frames(spec: Spec) -> list[str]:
    """Two frames encoded by the codec, byte by byte: a client checks its encoder against them."""
    hb = m.Heartbeat(sender_time=1_000_000, echo_time=0)
    seq = 5
    payload = codec.encode_payload(hb)
    body = bytes([spec.protocol_version, seq & 0xFF, seq >> 8, hb.MSG_ID, len(payload)]) + payload
    crc = framing.crc(body, spec.spec_hash)
    frame = codec.encode_frame(hb, seq)
    hello = m.Hello(board_kind=m.BoardKind.PC, board_id=0, firmware_version="tunnelbot-pc", uptime=0.0)
    hello_frame = codec.encode_frame(hello, 0)
    hello_body = _body_of(hello_frame)
    return [
        f"HEARTBEAT, seq {seq}, `sender_time` = 1000000 µs, `echo_time` = 0:\n",
        "```",
        f"body   {body.hex(' ')}",
        f"CRC    {crc:08x} = crc32c(body, initial=0x{spec.spec_hash:08x}), "
        f"sent as {crc.to_bytes(4, 'little').hex(' ')}",
        f"frame  {frame.hex(' ')}",
        "```\n",
        "The PC's HELLO, seq 0 (`protocol_version` 1, this spec's hash, `board_kind` pc, `board_id` 0, "
        '`firmware_version` "tunnelbot-pc", `uptime` 0), CRC seeded with 0:\n',
        "```",
        f"body   {hello_body[:-CRC_SIZE].hex(' ')}",
        f"CRC    {int.from_bytes(hello_body[-CRC_SIZE:], 'little'):08x} = crc32c(body, initial=0)",
        f"frame  {hello_frame.hex(' ')}",
        "```\n",
    ]


def _body_of(frame: bytes) -> bytes:
    from cobs import cobs

    return cobs.decode(frame[1:-1])


def _names(spec: Spec, direction: str) -> str:
    return ", ".join(msg.name for msg in spec.serial_messages if msg.direction == direction)


def markdown(spec: Spec) -> str:
    """The whole reference for ``spec`` (the package's spec: the examples use its codec)."""
    ser, can = spec.serial, spec.can
    par = spec.parameters
    wd = par["watchdog_timeout"].default
    tel = par["telemetry_rate"].default
    hb_period = ser.pc_heartbeat_period
    largest = max(spec.serial_messages, key=lambda msg: msg.size)
    max_body = HEADER_SIZE + ser.max_payload + CRC_SIZE
    seed_register = spec.spec_hash ^ 0xFFFFFFFF
    check = framing.crc(b"123456789", 0)
    check_seeded = framing.crc(b"123456789", spec.spec_hash)
    o: list[str] = [
        "<!-- Generated from firmware_protocol/spec.yaml by tunnelbot.firmware_protocol.generate; do not edit. -->",
        f"<!-- protocol_version {spec.protocol_version}, spec hash {spec.spec_hash:08x} -->\n",
        "# tunnelbot wire protocol reference\n",
        f"Protocol version **{spec.protocol_version}**, spec hash **`{spec.spec_hash:08x}`** (CRC-32C of the "
        "canonical, comment-free, key-sorted spec; any change to the spec changes it). This document is generated "
        "from `firmware_protocol/spec.yaml` and is meant to be enough to write a client from: every rule below is "
        "what the board firmware and its twin do. `protocol_version` changes only with the frame header's or "
        "HELLO's layout; every other change shows in the spec hash.\n",
        "## 1. Encoding\n",
        "- **Byte order**: little-endian for every multi-byte value (fields, the header's `seq`, the CRC).",
        "- **Integers**: `uN` unsigned, `iN` two's complement, N bits; `u24` / `i24` are 3 bytes. `TYPE[N]` is N "
        "items back to back.",
        "- **Floats**: `f32` is IEEE-754 binary32, `f64` binary64. NaN and ±infinity are not allowed anywhere.",
        "- **Scaled fields**: the wire carries `raw = round(value / scale)` (nearest integer, ties to even) in the "
        "field's integer type; `value = raw × scale`. `range` is inclusive, in the unit; the `raw` column gives the "
        "integer bounds. A value outside them is refused (NACK `bad_value`), never wrapped or clamped by the codec.",
        "- **Enums and flags**: an enum field holds one of its table's values; a flags field only the defined bits.",
        "- **Strings** `str[N]`: UTF-8, exactly N bytes on the wire, zero-padded; a string of N bytes has no "
        "terminator. No 0x00 inside the text, and every byte after the first 0x00 must be 0x00 (else `bad_value`). "
        "A sender cuts text at a character boundary; a receiver decodes invalid UTF-8 with replacement "
        "characters rather than refusing it.",
        "- **Units** are SI (m, s, rad, A, V) unless the table says otherwise (µs clocks, encoder ticks).",
        "- **Signs**: the robot body is REP-103 (x forward, y left, z up). MOTOR_TARGETS are in the robot's sense: "
        "tracks positive forward, flipper arms positive up (0 = along the track). TELEMETRY `encoder` and "
        "`current` are in each motor's own sense: an inverted motor (see section 6) counts down while its part "
        "moves forward / up. Pitch is positive nose down, roll positive left side up.\n",
        "## 2. Serial framing (PC ↔ host board)\n",
        f"{ser.description} Default {ser.default_baudrate} baud, 8 data bits, no parity, 1 stop bit.\n",
        "```\n0x00 COBS( ver/flags u8 | seq u16 | msg_id u8 | len u8 | payload[len] | CRC-32C u32 ) 0x00\n```\n",
        "| body offset | size | field | meaning |",
        "| --- | --- | --- | --- |",
        f"| 0 | 1 | `ver/flags` | low nibble the protocol version ({spec.protocol_version}), high nibble 0 |",
        "| 1 | 2 | `seq` | the sender's frame counter (below) |",
        "| 3 | 1 | `msg_id` | the message id (section 7) |",
        "| 4 | 1 | `len` | payload length; must equal the message's size |",
        "| 5 | len | `payload` | the message's fields, packed with no padding, in table order |",
        "| 5 + len | 4 | `crc` | CRC-32C of bytes 0 .. 4 + len (below), little-endian |",
        "",
        "- **COBS**: Consistent Overhead Byte Stuffing (Cheshire & Baker), the standard form: each block is a code "
        "byte n (1..255) followed by n − 1 non-zero bytes; a code below 255 stands for a 0x00 after its block, "
        "except after the last block. No trailing zero is appended to the body before encoding.",
        "- **Delimiters**: every frame is sent as 0x00, COBS(body), 0x00. A receiver splits the stream at every "
        "0x00 and skips empty parts, so garbage or a truncated frame costs only itself and the next frame decodes.",
        f"- **Size**: payloads are at most **max_payload = {ser.max_payload} bytes** (the largest message, "
        f"{largest.name}, has {largest.size}); a body at most {max_body} bytes; a frame at most "
        f"{codec.max_encoded_size(ser.max_payload)} bytes on the line, both delimiters included. A receiver "
        f"drops anything longer than {codec.max_encoded_size(ser.max_payload) - 2} bytes between two delimiters.",
        "- **CRC-32C** (Castagnoli; as in iSCSI, ext4, SSE4.2 `crc32`): reflected polynomial 0x82F63B78 (normal "
        "form 0x1EDC6F41), input and output reflected, final XOR 0xFFFFFFFF, over header and payload. Its check "
        f'value: CRC-32C("123456789") = `{check:08x}`.',
        "  - HELLO frames: the plain CRC-32C (the register starts at 0xFFFFFFFF).",
        f"  - Every other frame: **seeded with the spec hash**, `crc = crc32c(body, initial=spec_hash)` where "
        "`initial` is a previous CRC value (the `crc32c` Python package's second argument, zlib-style "
        f"`crc32(data, value)`): the register starts at `spec_hash XOR 0xFFFFFFFF` = `{seed_register:08x}` for "
        f'this spec. Check value: crc32c("123456789", initial=0x{spec.spec_hash:08x}) = `{check_seeded:08x}`.',
        "  - A receiver may instead run the CRC over body and CRC together: with the right seed the result is "
        f"always `{framing.CRC_RESIDUE:08x}`.",
        "  - A frame whose CRC fails is dropped **unanswered**: corruption, or a peer built from another spec. "
        "Nothing in it can be trusted, not even its `seq` or id, so there is nobody to answer. HELLO's zero seed "
        "and fixed layout let two ends built from different specs still read each other's HELLO and report "
        '"spec mismatch: PC <hash>, board <hash>" instead of dropping every frame.',
        "- **seq**: each sender counts its own frames, +1 per frame, wrapping at 65536; receivers count gaps. "
        "The board starts at 0 when it boots, so its boot HELLO is seq 0, and it does **not** restart its count "
        "when it answers a PC HELLO: a board HELLO with seq 0 while the link is up is a board that reset (or, once "
        "in 65536 frames, a wrap). The PC may start anywhere. A receiver restarts its gap counting at every HELLO "
        "it receives.\n",
        "### Worked examples\n",
        *_example_frames(spec),
        "## 3. Session\n",
        "### Boot\n",
        f"After power-on or a reset the board is silent and does not listen for **{num(ser.boot_time)} s** "
        "(bytes sent then are lost), then sends, in this order: its HELLO (seq 0), a FAULT `board_reset` (after "
        "a reset, not after power-on), a LOG line. From then on it sends TELEMETRY at `telemetry_rate` "
        f"(default **{num(tel)} Hz**) and HEARTBEAT at **{num(ser.board_heartbeat_rate)} Hz**, **whether or not a "
        "PC has said HELLO**: a client may read telemetry before, or without, opening the link. All parameters "
        "return to their defaults at every boot.\n",
        "### Opening the link: HELLO\n",
        f"The PC sends HELLO, repeating it every {num(ser.hello_retry_period)} s until the board's HELLO arrives. "
        "The PC's HELLO holds:\n",
        "| field | value |",
        "| --- | --- |",
        f"| `protocol_version` | {spec.protocol_version} (the PC's spec's) |",
        f"| `spec_hash` | `{spec.spec_hash:08x}` (the PC's spec's hash) |",
        "| `board_kind` | `pc` (3) |",
        "| `board_id` | 0 |",
        "| `firmware_version` | the PC software's version, free text up to 16 bytes (ours: `tunnelbot-pc`) |",
        "| `uptime` | seconds since the PC program started, or 0 |",
        "",
        "The board answers **every** valid HELLO with its own (also when the PC's names another spec; a board answer "
        "never resets the board's `seq`). The PC checks the answer's `protocol_version` and `spec_hash` against "
        "its own and refuses a board built from another spec, naming both hashes. Of the PC's HELLO the board "
        "uses only `protocol_version` and `spec_hash` (the other fields must still be valid values).\n",
        "**The HELLO rule.** The board accepts MOTOR_TARGETS, SET_PARAM and CLEAR_ESTOP only after a PC HELLO "
        "*since its own boot* whose `protocol_version` and `spec_hash` equal its own. Before any PC HELLO they are "
        "refused with NACK `no_hello`; after a HELLO that does not match (logged as an error LOG) with NACK "
        "`spec_mismatch`, until a matching HELLO arrives. ESTOP, GET_PARAM and HEARTBEAT are served regardless. "
        "(A PC built from another spec seeds its CRCs with its own hash, so the board cannot even decode its "
        "other frames; the rule guards against a client that sends the wrong hash or version in a HELLO but the "
        "right CRC seed.) A board that reset has forgotten the PC's HELLO: when a board HELLO arrives while the "
        "link is up and the board's `uptime` went back (or its `seq` restarted at 0), the PC sends its HELLO "
        "again before commanding motion; a NACK `no_hello` says the same.\n",
        "### Heartbeats and the watchdog\n",
        f"The PC sends HEARTBEAT every **{num(hb_period)} s** ({num(1 / hb_period)} Hz; any period well below "
        f"`watchdog_timeout` works), `sender_time` = its monotonic clock in µs, `echo_time` = the `sender_time` "
        "of the board's last HEARTBEAT (0 before one arrived). The board's HEARTBEAT echoes the PC's last "
        "`sender_time` the same way. A valid HEARTBEAT is never answered.\n",
        f"`watchdog_timeout` (default **{num(wd)} s**): while a MOTOR_TARGETS is in force and no PC HEARTBEAT "
        "arrived for longer than that, the board sets every target to zero (tracks held at 0 m/s, flippers hold "
        "their angle), sets `status.watchdog_stop` and sends at once a FAULT `watchdog_stop`, a LOG line and a "
        "TELEMETRY frame. Driving again needs heartbeats again *and* a fresh accepted MOTOR_TARGETS (which clears "
        "the flag). MOTOR_TARGETS while no PC HEARTBEAT arrived within `watchdog_timeout` is refused with NACK "
        "`not_ready`, so the first HEARTBEAT must precede the first MOTOR_TARGETS.\n",
        "### E-stop and the range stop\n",
        "ESTOP latches `status.estop`, zeroes every target, is ACKed and is followed at once by a TELEMETRY "
        "frame. It is fail-safe: any frame with ESTOP's id and a good CRC latches the stop, whatever else it holds "
        "(a wrong length, an undefined `source`, another header version, no HELLO yet), and is ACKed. While "
        "latched, MOTOR_TARGETS is refused (NACK `estopped`). CLEAR_ESTOP releases the latch; the motors stay at "
        "zero until a fresh MOTOR_TARGETS.\n",
        "When the range sensor reads below `range_stop_distance` while the tracks are commanded forward (left "
        "plus right track target, in velocity mode, above 0.001 m/s), the track targets drop to zero, "
        "`status.range_stop` is set and a FAULT `range_stop` goes out; a MOTOR_TARGETS that asks forward "
        "then is ACKed with the flag `range_stop_held` and its track targets stay at zero. Reversing and "
        "turning on the spot stay allowed. The flag clears when the obstacle is 10 % (at least 5 cm) farther "
        "than the limit, or when a non-forward command is accepted.\n",
        "### Retries\n",
        "Every command is idempotent (MOTOR_TARGETS and SET_PARAM set a state, ESTOP / CLEAR_ESTOP a latch). A "
        "PC that hears nothing resends the command with a new `seq`; an answer names the `seq` it answers.\n",
        "## 4. Answers\n",
        f"Commands ({_names(spec, 'pc_to_board')}) are answered; HELLO is answered by a HELLO; HEARTBEAT is not "
        "answered.\n",
        "| frame from the PC | answer |",
        "| --- | --- |",
        "| MOTOR_TARGETS, ESTOP, CLEAR_ESTOP accepted | ACK (`flags`: what the board changed, see `ack_flags`) |",
        "| GET_PARAM accepted | PARAM_VALUE (the value held), then ACK |",
        "| SET_PARAM accepted | PARAM_VALUE (the value now held: exactly the value sent, never clamped), then ACK |",
        "| any frame with a good CRC the board does not act on | NACK with the code below; nothing in it was done |",
        "| a frame whose CRC fails, or not valid COBS, or longer than the limit | nothing (dropped and counted) |",
        "| an ACK or a NACK (an echo) | nothing: answers are never answered, so an echoing peer cannot loop |",
        "",
        "**NACK codes**, in the order the board checks them (the first that applies is sent):\n",
        "1. the frame: `unknown_message` (id not in the spec, or one the PC must not send: "
        f"{_names(spec, 'board_to_pc')}), then `bad_length`, then `spec_mismatch` (another header version), then "
        "`bad_value` (a field the spec refuses), except that a GET_PARAM or SET_PARAM whose `param` is not in "
        "the parameter table gets `unknown_param`. (ESTOP is the exception: it latches, see above.)",
        "2. the HELLO rule: `no_hello`, `spec_mismatch` (MOTOR_TARGETS, SET_PARAM, CLEAR_ESTOP).",
        "3. the command: MOTOR_TARGETS `estopped`, then `not_ready`, then `bad_value` (a track in position mode); "
        "SET_PARAM `read_only_param`, then `bad_value` (outside the parameter's range).\n",
        "**Clamping.** MOTOR_TARGETS values inside the message's ranges but beyond the board's limits are "
        "clamped and the ACK says so in `flags`: a track speed beyond ±`max_track_speed` runs at "
        "±`max_track_speed` (`track_speed_limited`), a flipper speed beyond ±`max_flipper_speed` "
        "(`flipper_speed_limited`), a flipper position outside [`flipper_min_angle`, `flipper_max_angle`] "
        "(`flipper_angle_limited`). The limits are parameters, so a client can read what it was clamped to. "
        "A value counts as beyond a limit when it exceeds the limit (held as float32) by more than 1e-6 of it.\n",
        "## 5. Parameters\n",
        "Parameter values are `f32` in the unit given. SET_PARAM accepts a value in the range, inclusive, the "
        "bounds compared as float32 (so the bound itself as float32 is accepted), and refuses anything else "
        "(NACK `bad_value`; NaN and ±inf already fail decoding). Read-only parameters answer GET_PARAM and refuse "
        "SET_PARAM (NACK `read_only_param`). `forwarded to`: the host passes the value on to those slaves with "
        "SLAVE_PARAM_SET (at every boot too). Every parameter returns to its default when the board boots.\n",
        "| id | name | unit | default | range | read-only | forwarded to | meaning |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name, pid in spec.enums["param_id"].values.items():
        ps = par[name]
        ro = "yes" if ps.read_only else "no"
        fwd = {"none": "", "track": "track slaves", "flipper": "flipper slaves", "all": "every slave"}[ps.forwarded_to]
        o.append(
            f"| {pid} | `{name}` | {ps.unit} | {num(ps.default)} | [{num(ps.range[0])}, {num(ps.range[1])}] | {ro} "
            f"| {fwd} | {_cell(ps.description)} |"
        )
    o += [
        "",
        "## 6. Timing, rates, wiring\n",
        "| what | value |",
        "| --- | --- |",
        f"| board boot to its HELLO (not listening before) | {num(ser.boot_time)} s |",
        f"| TELEMETRY (board → PC) | `telemetry_rate`, default {num(tel)} Hz |",
        f"| HEARTBEAT (board → PC) | {num(ser.board_heartbeat_rate)} Hz |",
        f"| HEARTBEAT (PC → board), recommended | every {num(hb_period)} s |",
        f"| `watchdog_timeout`, default | {num(wd)} s |",
        f"| PC HELLO repeat until answered | {num(ser.hello_retry_period)} s |",
        "| ACK, NACK, PARAM_VALUE | as each command is received |",
        "| FAULT, LOG | when something happens |",
        f"| SLAVE_TARGETS (host → each slave) | {num(can.host_command_rate)} Hz |",
        f"| SLAVE_ENCODERS, SLAVE_CURRENTS (each slave) | `slave_report_rate`, default "
        f"{num(par['slave_report_rate'].default)} Hz |",
        f"| SLAVE_STATUS (each slave) | {num(can.slave_status_rate)} Hz |",
        f"| a slave silent this long is lost (FAULT `slave_lost`, targets to zero) | {num(can.slave_timeout)} s |",
        f"| a slave without SLAVE_TARGETS this long holds its motors | {num(can.slave_host_timeout)} s |",
        "",
        "**Motors** — the order of every six-motor field, and the host firmware's wiring. For an inverted motor "
        "the host negates the target it sends on CAN (SLAVE_TARGETS), and the encoder counts and currents it "
        "reports (slave and TELEMETRY) are the motor's own, so they come back negated for forward motion.\n",
        "| index | motor | kind | slave | channel | inverted |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for i, mo in enumerate(can.motors):
        o.append(f"| {i} | `{mo.name}` | {mo.kind} | {mo.slave} | {mo.channel} | {'yes' if mo.inverted else 'no'} |")
    o += [
        "",
        "## 7. Serial messages\n",
    ]
    for msg in spec.serial_messages:
        ack = ", answered" if msg.ack else ""
        o.append(f"### {msg.name} (id 0x{msg.id:02x}, {msg.direction}{ack}, {_bytes(msg.size)})\n")
        o.append(f"{msg.description}\n")
        o.extend(_message_table(msg, spec) if msg.fields else ["No fields."])
        o.append("")
    o += [
        "## 8. CAN bus (host ↔ slave boards)\n",
        f"{can.description} Default {can.default_bitrate} bit/s. Arbitration id = base id + slave id (slaves "
        f"{', '.join(map(str, can.slave_ids))}); data = the packed fields (same encoding as section 1), DLC = the "
        "message's size. The last byte is a rolling 8-bit counter per (message, sender): lost or repeated frames "
        "are detectable. Targets are in the motor's own sense (section 6). The CAN database `tunnelbot.dbc` "
        "describes the same frames for CAN tools.\n",
    ]
    for msg in spec.can_messages:
        o.append(f"### {msg.name} (CAN id 0x{msg.base_id:03x} + slave id, {msg.direction}, {_bytes(msg.size)})\n")
        o.append(f"{msg.description}\n")
        o.extend(_message_table(msg, spec))
        o.append("")
    enums = {n: (e.description, e.values, e.meanings) for n, e in spec.enums.items()}
    o += _named_tables("## 9. Enums", "value", enums)
    o += _named_tables("## 10. Flags", "bit", {n: (f.description, f.bits, f.meanings) for n, f in spec.flags.items()})
    return "\n".join(o)


def _named_tables(title: str, column: str, tables: dict[str, tuple[str, dict[str, int], dict[str, str]]]) -> list[str]:
    """One value | name | meaning table per enum (or bit table per flags set)."""
    o = [f"{title}\n"]
    for name, (description, values, meanings) in tables.items():
        o.append(f"### `{name}`\n\n{description}\n")
        o += [f"| {column} | name | meaning |", "| --- | --- | --- |"]
        o += [f"| {v} | `{k}` | {_cell(meanings.get(k, ''))} |" for k, v in values.items()]
        o.append("")
    return o
