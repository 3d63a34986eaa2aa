"""The boards' C header (``generated/tunnelbot_protocol.h``), and what the C generators share.

The C is plain C99 for a microcontroller: no malloc, fixed buffers, little-endian packing
by shifts (so host endianness does not matter), a table CRC-32C and a byte-at-a-time
decoder meant to be fed from a UART receive interrupt (:mod:`.gen_c_source` writes it).
"""

from __future__ import annotations

from .framing import max_encoded_size
from .spec import CAN_ID_SPACING, CRC_SIZE, HEADER_SIZE, FieldSpec, Spec

__all__ = ["C_TYPES", "REFLECT", "banner", "c_float", "c_header", "crc_table", "field_comment", "lower", "upper"]

C_TYPES = {
    "u8": "uint8_t",
    "u16": "uint16_t",
    "u24": "uint32_t",
    "u32": "uint32_t",
    "u64": "uint64_t",
    "i8": "int8_t",
    "i16": "int16_t",
    "i24": "int32_t",
    "i32": "int32_t",
    "i64": "int64_t",
    "f32": "float",
    "f64": "double",
}
REFLECT = {"u8": 1, "u16": 2, "u24": 3, "u32": 4, "u64": 5, "i8": 6, "i16": 7, "i24": 8, "i32": 9, "i64": 10}
REFLECT |= {"f32": 11, "f64": 12, "str": 13}


def banner(spec: Spec, comment: str = "//") -> str:
    return (
        f"{comment} Generated from firmware_protocol/spec.yaml by tunnelbot.firmware_protocol.generate; do not edit.\n"
        f"{comment} protocol_version {spec.protocol_version}, spec hash {spec.spec_hash:08x}\n"
    )


def crc_table() -> list[int]:
    poly = 0x82F63B78
    table = []
    for i in range(256):
        c = i
        for _ in range(8):
            c = (c >> 1) ^ poly if c & 1 else c >> 1
        table.append(c)
    return table


def lower(name: str) -> str:
    return name.lower()


def upper(name: str) -> str:
    return name.upper()


def max_serial_payload(spec: Spec) -> int:
    """The largest payload a receiver accepts: the spec's max_payload (every message fits it)."""
    return spec.serial.max_payload


def c_float(x: float) -> str:
    text = repr(float(x))
    return text + "f"


def field_comment(f: FieldSpec) -> str:
    parts = []
    if f.unit:
        parts.append(f.unit if f.scale is None else f"{f.unit} / {f.scale:g}")
    if f.range is not None:
        lo, hi = f.raw_bounds
        parts.append(f"raw {lo}..{hi}")
    if f.enum:
        parts.append(f"tb_{f.enum}_t")
    if f.flags:
        parts.append(f"TB_{upper(f.flags)}_* bits")
    if f.description:
        parts.append(f.description)
    return " /* " + "; ".join(parts).replace("*/", "* /") + " */" if parts else ""


# ============================================================================= C header
def c_header(spec: Spec) -> str:
    out: list[str] = [banner(spec)]
    max_payload = max_serial_payload(spec)
    body = HEADER_SIZE + max_payload + CRC_SIZE
    out.append(
        f"""#ifndef TUNNELBOT_PROTOCOL_H
#define TUNNELBOT_PROTOCOL_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {{
#endif

#define TB_PROTOCOL_VERSION {spec.protocol_version}u
#define TB_SPEC_HASH 0x{spec.spec_hash:08x}UL
#define TB_SPEC_HASH16 0x{spec.spec_hash & 0xFFFF:04x}u
#define TB_HEADER_SIZE {HEADER_SIZE}u
#define TB_CRC_SIZE {CRC_SIZE}u
/* Largest serial payload / frame body (header + payload + CRC) / encoded frame incl. both 0x00 delimiters */
#define TB_MAX_PAYLOAD {max_payload}u
#define TB_MAX_BODY {body}u
#define TB_MAX_FRAME {max_encoded_size(max_payload)}u
#define TB_SERIAL_DEFAULT_BAUDRATE {spec.serial.default_baudrate}UL
#define TB_CAN_DEFAULT_BITRATE {spec.can.default_bitrate}UL
#define TB_CAN_ID_SPACING 0x{CAN_ID_SPACING:x}u
/* Timing both ends keep to (s, Hz) */
#define TB_BOOT_TIME_S {c_float(spec.serial.boot_time)}
#define TB_BOARD_HEARTBEAT_RATE_HZ {c_float(spec.serial.board_heartbeat_rate)}
#define TB_PC_HEARTBEAT_PERIOD_S {c_float(spec.serial.pc_heartbeat_period)}
#define TB_HELLO_RETRY_PERIOD_S {c_float(spec.serial.hello_retry_period)}
#define TB_CAN_HOST_COMMAND_RATE_HZ {c_float(spec.can.host_command_rate)}
#define TB_CAN_SLAVE_STATUS_RATE_HZ {c_float(spec.can.slave_status_rate)}
#define TB_CAN_SLAVE_TIMEOUT_S {c_float(spec.can.slave_timeout)}
#define TB_CAN_SLAVE_HOST_TIMEOUT_S {c_float(spec.can.slave_host_timeout)}
"""
    )
    out.append(
        "/* ---- motor wiring (six-motor order): slave id, channel, inverted (target and counts negated on CAN) */"
    )
    for i, mo in enumerate(spec.can.motors):
        pre = f"TB_MOTOR_{upper(mo.name)}"
        out.append(f"#define {pre} {i}u")
        out.append(f"#define {pre}_SLAVE {mo.slave}u")
        out.append(f"#define {pre}_CHANNEL {mo.channel}u")
        out.append(f"#define {pre}_INVERTED {int(mo.inverted)}")
    out.append(f"#define TB_MOTOR_COUNT {len(spec.can.motors)}u")
    out.append("\n/* ---- host parameters: boot value, SET_PARAM range (inclusive, as float32), read-only */")
    for name, ps in spec.parameters.items():
        pre = f"TB_PARAM_{upper(name)}"
        out.append(f"#define {pre}_DEFAULT {c_float(ps.default)} /* {ps.unit} */")
        out.append(f"#define {pre}_MIN {c_float(ps.range[0])}")
        out.append(f"#define {pre}_MAX {c_float(ps.range[1])}")
        out.append(f"#define {pre}_READ_ONLY {int(ps.read_only)}")
    out.append("/* ---- enums */")
    for name, e in spec.enums.items():
        out.append(f"/* {e.description} */")
        out.append("typedef enum {")
        for key, value in e.values.items():
            out.append(f"    TB_{upper(name)}_{upper(key)} = {value},")
        out.append(f"}} tb_{name}_t;")
    out.append("\n/* ---- flags (bit masks) */")
    for name, fl in spec.flags.items():
        out.append(f"/* {fl.description} */")
        for key, bit in fl.bits.items():
            out.append(f"#define TB_{upper(name)}_{upper(key)} (1UL << {bit})")
        out.append(f"#define TB_{upper(name)}_MASK 0x{fl.mask:x}UL")
    out.append("\n/* ---- message ids and sizes */")
    for msg in spec.messages:
        if msg.link == "serial":
            out.append(f"#define TB_MSG_{msg.name} 0x{msg.id:02x}u")
        else:
            out.append(f"#define TB_CAN_{msg.name}_BASE 0x{msg.base_id:03x}u")
        out.append(f"#define TB_{msg.name}_SIZE {msg.size}u")
    out.append("\n/* ---- scaled fields: the wire carries round(value / SCALE); RAW_MIN..RAW_MAX is the valid range */")
    for msg in spec.messages:
        for f in msg.fields:
            if f.scale is not None or f.range is not None:
                pre = f"TB_{msg.name}_{upper(f.name)}"
                if f.scale is not None:
                    out.append(f"#define {pre}_SCALE {f.scale!r}")
                lo, hi = f.raw_bounds
                out.append(f"#define {pre}_RAW_MIN ({lo}LL)")
                out.append(f"#define {pre}_RAW_MAX ({hi}LL)")
    out.append("\n/* ---- messages (raw wire units; see the field comments) */")
    for msg in spec.messages:
        out.append(f"/* {msg.name}: {msg.description} */")
        out.append("typedef struct {")
        if not msg.fields:
            out.append("    uint8_t unused_; /* no fields (C99 has no empty structs) */")
        for f in msg.fields:
            ft = f.ftype
            if ft.is_str:
                out.append(f"    char {f.name}[{ft.count} + 1];{field_comment(f)}")
            elif ft.is_array:
                out.append(f"    {C_TYPES[ft.base]} {f.name}[{ft.count}];{field_comment(f)}")
            else:
                out.append(f"    {C_TYPES[ft.base]} {f.name};{field_comment(f)}")
        out.append(f"}} tb_{lower(msg.name)}_t;\n")
    out.append("typedef union {")
    for msg in spec.messages:
        out.append(f"    tb_{lower(msg.name)}_t {lower(msg.name)};")
    out.append("} tb_message_t;\n")
    out.append(
        """/* ---- payloads: pack returns the payload size, 0 when a value is outside the spec; unpack
 * returns false on a wrong length or a value outside the spec (range, enum, flags). */"""
    )
    for msg in spec.messages:
        low = lower(msg.name)
        out.append(f"size_t tb_pack_{low}(const tb_{low}_t *msg, uint8_t *out);")
        out.append(f"bool tb_unpack_{low}(const uint8_t *in, size_t len, tb_{low}_t *msg);")
    out.append(
        """
/* ---- serial framing: 0x00 COBS(ver u8 | seq u16 | msg_id u8 | len u8 | payload | CRC-32C u32) 0x00.
 * The CRC is seeded with TB_SPEC_HASH (0 for HELLO). Encoders return the bytes written to out,
 * or 0 when cap < TB_MAX_FRAME-sized need or a value is outside the spec. */
uint32_t tb_crc32c(uint32_t crc, const uint8_t *data, size_t len);
size_t tb_cobs_encode(const uint8_t *in, size_t len, uint8_t *out);
size_t tb_encode_frame(uint8_t msg_id, uint16_t seq, const uint8_t *payload, size_t len, uint8_t *out, size_t cap);
size_t tb_encode(uint8_t msg_id, const void *msg, uint16_t seq, uint8_t *out, size_t cap);
bool tb_unpack(uint8_t msg_id, const uint8_t *payload, size_t len, tb_message_t *msg);"""
    )
    for msg in spec.serial_messages:
        low = lower(msg.name)
        out.append(f"size_t tb_encode_{low}(const tb_{low}_t *msg, uint16_t seq, uint8_t *out, size_t cap);")
    out.append(
        """
typedef struct {
    uint32_t frames, crc_errors, oversize, bad_length, unknown_id, bad_value, cobs_errors, bad_version;
    uint32_t seq_gaps, lost_frames;
} tb_decoder_stats_t;

/* Why a frame with a good CRC was refused (the board answers it with NACK; see protocol.md) */
typedef enum {
    TB_REJECT_NONE = 0,
    TB_REJECT_UNKNOWN_ID = 1,
    TB_REJECT_BAD_LENGTH = 2,
    TB_REJECT_BAD_VERSION = 3,
    TB_REJECT_BAD_VALUE = 4,
} tb_reject_t;

/* Byte-at-a-time decoder: call tb_decoder_feed() from the UART RX interrupt (or a ring-buffer
 * drain). It returns true when the byte completed a valid frame; msg_id, seq and msg are then
 * valid until the next call. Never fails on garbage: it counts and resynchronises at 0x00.
 * When it returns false and `rejected` is set, the byte ended a frame whose CRC is good (so its
 * id and seq are trusted) that the spec refuses: reject_id, reject_seq and reject_reason say
 * which and why, and until the next call buf holds its body (header at 0, payload at TB_HEADER_SIZE). */
typedef struct {
    uint8_t buf[TB_MAX_BODY];
    size_t len;
    uint8_t code, left;
    bool in_block, overflow;
    uint32_t spec_hash;
    bool have_seq;
    uint16_t expect;
    uint8_t msg_id;
    uint16_t seq;
    tb_message_t msg;
    bool rejected;
    uint8_t reject_reason; /* tb_reject_t */
    uint8_t reject_id;
    uint16_t reject_seq;
    tb_decoder_stats_t stats;
} tb_decoder_t;

void tb_decoder_init(tb_decoder_t *d, uint32_t spec_hash);
bool tb_decoder_feed(tb_decoder_t *d, uint8_t byte);

/* ---- CAN: id = BASE + slave id, data = the packed message (DLC = its size). */"""
    )
    for msg in spec.can_messages:
        low = lower(msg.name)
        out.append(
            f"bool tb_can_pack_{low}(const tb_{low}_t *msg, uint8_t slave_id, uint16_t *can_id, uint8_t data[8], "
            "uint8_t *dlc);"
        )
        out.append(f"bool tb_can_unpack_{low}(const uint8_t *data, uint8_t dlc, tb_{low}_t *msg);")
    out.append(
        """bool tb_can_valid_slave(uint8_t slave_id);
bool tb_can_encode(uint16_t base_id, const void *msg, uint8_t slave_id, uint16_t *can_id, uint8_t data[8],
                   uint8_t *dlc);
bool tb_can_decode(uint16_t can_id, const uint8_t *data, uint8_t dlc, uint16_t *base_id, uint8_t *slave_id,
                   tb_message_t *msg);

#ifdef TB_PROTOCOL_REFLECTION
/* Field tables for tools and tests (define TB_PROTOCOL_REFLECTION to compile them in). */
enum { TB_T_U8 = 1, TB_T_U16, TB_T_U24, TB_T_U32, TB_T_U64, TB_T_I8, TB_T_I16, TB_T_I24, TB_T_I32, TB_T_I64,
       TB_T_F32, TB_T_F64, TB_T_STR };
typedef struct { const char *name; uint8_t type; uint8_t count; uint16_t offset; } tb_field_info_t;
typedef struct {
    const char *name; bool can; uint16_t id; uint8_t size; uint8_t n_fields; const tb_field_info_t *fields;
} tb_message_info_t;
extern const tb_message_info_t tb_messages[];
extern const size_t tb_message_count;
const tb_message_info_t *tb_message_info(bool can, uint16_t id);
#endif

#ifdef __cplusplus
}
#endif
#endif /* TUNNELBOT_PROTOCOL_H */
"""
    )
    return "\n".join(out)
