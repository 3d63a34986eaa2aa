"""Generate the boards' C, the Markdown reference, the CAN database and test vectors from the spec.

``python -m tunnelbot.firmware_protocol.generate`` rewrites ``generated/``;
``--check`` exits 1 (naming the stale files) when a committed file differs from what the
spec gives, which the test suite also checks.

The C is plain C99 for a microcontroller: no malloc, fixed buffers, little-endian packing
by shifts (so host endianness does not matter), a table CRC-32C and a byte-at-a-time
decoder meant to be fed from a UART receive interrupt.
"""

from __future__ import annotations

import argparse
import json
import random
import sys
from collections.abc import Callable
from pathlib import Path

from . import codec
from . import messages as m
from .reference import markdown
from .spec import CAN_ID_SPACING, CRC_SIZE, F32_MAX, HEADER_SIZE, FieldSpec, MessageSpec, Spec

GENERATED = Path(__file__).with_name("generated")
C_HEADER = "tunnelbot_protocol.h"
C_SOURCE = "tunnelbot_protocol.c"
MARKDOWN = "protocol.md"
DBC = "tunnelbot.dbc"
VECTORS = "test_vectors.json"

_C_TYPES = {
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
_REFLECT = {"u8": 1, "u16": 2, "u24": 3, "u32": 4, "u64": 5, "i8": 6, "i16": 7, "i24": 8, "i32": 9, "i64": 10}
_REFLECT |= {"f32": 11, "f64": 12, "str": 13}


def _banner(spec: Spec, comment: str = "//") -> str:
    return (
        f"{comment} Generated from firmware_protocol/spec.yaml by tunnelbot.firmware_protocol.generate; do not edit.\n"
        f"{comment} protocol_version {spec.protocol_version}, spec hash {spec.spec_hash:08x}\n"
    )


def _crc_table() -> list[int]:
    poly = 0x82F63B78
    table = []
    for i in range(256):
        c = i
        for _ in range(8):
            c = (c >> 1) ^ poly if c & 1 else c >> 1
        table.append(c)
    return table


def _lower(name: str) -> str:
    return name.lower()


def _upper(name: str) -> str:
    return name.upper()


def _max_serial_payload(spec: Spec) -> int:
    """The largest payload a receiver accepts: the spec's max_payload (every message fits it)."""
    return spec.serial.max_payload


def _c_float(x: float) -> str:
    text = repr(float(x))
    return text + "f"


def _field_comment(f: FieldSpec) -> str:
    parts = []
    if f.unit:
        parts.append(f.unit if f.scale is None else f"{f.unit} / {f.scale:g}")
    if f.range is not None:
        lo, hi = f.raw_bounds
        parts.append(f"raw {lo}..{hi}")
    if f.enum:
        parts.append(f"tb_{f.enum}_t")
    if f.flags:
        parts.append(f"TB_{_upper(f.flags)}_* bits")
    if f.description:
        parts.append(f.description)
    return " /* " + "; ".join(parts).replace("*/", "* /") + " */" if parts else ""


# ============================================================================= C header
def c_header(spec: Spec) -> str:
    out: list[str] = [_banner(spec)]
    max_payload = _max_serial_payload(spec)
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
#define TB_MAX_FRAME {codec.max_encoded_size(max_payload)}u
#define TB_SERIAL_DEFAULT_BAUDRATE {spec.serial.default_baudrate}UL
#define TB_CAN_DEFAULT_BITRATE {spec.can.default_bitrate}UL
#define TB_CAN_ID_SPACING 0x{CAN_ID_SPACING:x}u
/* Timing both ends keep to (s, Hz) */
#define TB_BOOT_TIME_S {_c_float(spec.serial.boot_time)}
#define TB_BOARD_HEARTBEAT_RATE_HZ {_c_float(spec.serial.board_heartbeat_rate)}
#define TB_PC_HEARTBEAT_PERIOD_S {_c_float(spec.serial.pc_heartbeat_period)}
#define TB_HELLO_RETRY_PERIOD_S {_c_float(spec.serial.hello_retry_period)}
#define TB_CAN_HOST_COMMAND_RATE_HZ {_c_float(spec.can.host_command_rate)}
#define TB_CAN_SLAVE_STATUS_RATE_HZ {_c_float(spec.can.slave_status_rate)}
#define TB_CAN_SLAVE_TIMEOUT_S {_c_float(spec.can.slave_timeout)}
#define TB_CAN_SLAVE_HOST_TIMEOUT_S {_c_float(spec.can.slave_host_timeout)}
"""
    )
    out.append(
        "/* ---- motor wiring (six-motor order): slave id, channel, inverted (target and counts negated on CAN) */"
    )
    for i, mo in enumerate(spec.can.motors):
        pre = f"TB_MOTOR_{_upper(mo.name)}"
        out.append(f"#define {pre} {i}u")
        out.append(f"#define {pre}_SLAVE {mo.slave}u")
        out.append(f"#define {pre}_CHANNEL {mo.channel}u")
        out.append(f"#define {pre}_INVERTED {int(mo.inverted)}")
    out.append(f"#define TB_MOTOR_COUNT {len(spec.can.motors)}u")
    out.append("\n/* ---- host parameters: boot value, SET_PARAM range (inclusive, as float32), read-only */")
    for name, ps in spec.parameters.items():
        pre = f"TB_PARAM_{_upper(name)}"
        out.append(f"#define {pre}_DEFAULT {_c_float(ps.default)} /* {ps.unit} */")
        out.append(f"#define {pre}_MIN {_c_float(ps.range[0])}")
        out.append(f"#define {pre}_MAX {_c_float(ps.range[1])}")
        out.append(f"#define {pre}_READ_ONLY {int(ps.read_only)}")
    out.append("/* ---- enums */")
    for name, e in spec.enums.items():
        out.append(f"/* {e.description} */")
        out.append("typedef enum {")
        for key, value in e.values.items():
            out.append(f"    TB_{_upper(name)}_{_upper(key)} = {value},")
        out.append(f"}} tb_{name}_t;")
    out.append("\n/* ---- flags (bit masks) */")
    for name, fl in spec.flags.items():
        out.append(f"/* {fl.description} */")
        for key, bit in fl.bits.items():
            out.append(f"#define TB_{_upper(name)}_{_upper(key)} (1UL << {bit})")
        out.append(f"#define TB_{_upper(name)}_MASK 0x{fl.mask:x}UL")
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
                pre = f"TB_{msg.name}_{_upper(f.name)}"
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
                out.append(f"    char {f.name}[{ft.count} + 1];{_field_comment(f)}")
            elif ft.is_array:
                out.append(f"    {_C_TYPES[ft.base]} {f.name}[{ft.count}];{_field_comment(f)}")
            else:
                out.append(f"    {_C_TYPES[ft.base]} {f.name};{_field_comment(f)}")
        out.append(f"}} tb_{_lower(msg.name)}_t;\n")
    out.append("typedef union {")
    for msg in spec.messages:
        out.append(f"    tb_{_lower(msg.name)}_t {_lower(msg.name)};")
    out.append("} tb_message_t;\n")
    out.append(
        """/* ---- payloads: pack returns the payload size, 0 when a value is outside the spec; unpack
 * returns false on a wrong length or a value outside the spec (range, enum, flags). */"""
    )
    for msg in spec.messages:
        low = _lower(msg.name)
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
        low = _lower(msg.name)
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
        low = _lower(msg.name)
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


# ============================================================================= C source
def _int_checks(f: FieldSpec, expr: str, spec: Spec) -> list[str]:
    """C conditions that are true for a valid raw value (no always-true comparisons: -Wtype-limits)."""
    ft = f.ftype
    conds = []
    if f.enum:
        values = sorted(spec.enums[f.enum].values.values())
        if values == list(range(values[0], values[-1] + 1)):
            if values[0] > 0 or ft.base[0] == "i":
                conds.append(f"(int64_t){expr} >= {values[0]}")
            conds.append(f"(int64_t){expr} <= {values[-1]}")
        else:
            conds.append("(" + " || ".join(f"{expr} == {v}" for v in values) + ")")
        return conds
    if f.flags:
        conds.append(f"(((uint64_t){expr}) & ~(uint64_t)0x{spec.flags[f.flags].mask:x}ULL) == 0")
        return conds
    lo, hi = f.raw_bounds
    tlo, thi = ft.int_bounds
    if ft.base in ("u24", "i24"):
        tlo, thi = (0, 0xFFFFFFFF) if ft.base == "u24" else (-(2**31), 2**31 - 1)
    if lo != tlo:
        conds.append(f"(int64_t){expr} >= {lo}LL")
    if hi != thi:
        conds.append(f"(int64_t){expr} <= {hi}LL" if hi < 2**63 else f"(uint64_t){expr} <= {hi}ULL")
    return conds


F32_HELPERS = """static bool tb_f32_ok(float v) { return v >= -FLT_MAX && v <= FLT_MAX; }

static void tb_put_f32(uint8_t *p, float v) {
    uint32_t u;
    memcpy(&u, &v, 4);
    tb_put(p, u, 4);
}

static float tb_get_f32(const uint8_t *p) {
    uint32_t u = (uint32_t)tb_get(p, 4);
    float v;
    memcpy(&v, &u, 4);
    return v;
}

"""

F64_HELPERS = """static bool tb_f64_ok(double v) { return v >= -DBL_MAX && v <= DBL_MAX; }

static void tb_put_f64(uint8_t *p, double v) {
    uint64_t u;
    memcpy(&u, &v, 8);
    tb_put(p, u, 8);
}

static double tb_get_f64(const uint8_t *p) {
    uint64_t u = tb_get(p, 8);
    double v;
    memcpy(&v, &u, 8);
    return v;
}

"""

STR_HELPERS = """/* a str[N] field: at most N bytes before the NUL, zero-padded on the wire */
static bool tb_put_str(uint8_t *p, const char *s, size_t n) {
    size_t i = 0;
    while (i < n && s[i] != '\\0') {
        p[i] = (uint8_t)s[i];
        i++;
    }
    if (i == n && s[n] != '\\0') {
        return false;
    }
    for (; i < n; i++) {
        p[i] = 0;
    }
    return true;
}

static bool tb_get_str(const uint8_t *p, char *s, size_t n) {
    size_t i;
    bool ended = false;
    for (i = 0; i < n; i++) {
        if (p[i] == 0) {
            ended = true;
        } else if (ended) {
            return false; /* bytes after the terminator: not what an encoder writes */
        }
        s[i] = (char)p[i];
    }
    s[n] = '\\0';
    return true;
}
"""


def c_source(spec: Spec) -> str:
    table = _crc_table()
    out: list[str] = [_banner(spec), '#include "tunnelbot_protocol.h"\n', "#include <float.h>", "#include <string.h>\n"]
    out.append("typedef char tb_float_is_32_bits[(sizeof(float) == 4) ? 1 : -1];\n")
    out.append("static const uint32_t tb_crc_table[256] = {")
    for i in range(0, 256, 6):
        out.append("    " + " ".join(f"0x{v:08x}UL," for v in table[i : i + 6]))
    out.append("};\n")
    out.append(
        """uint32_t tb_crc32c(uint32_t crc, const uint8_t *data, size_t len) {
    size_t i;
    crc = ~crc;
    for (i = 0; i < len; i++) {
        crc = tb_crc_table[(crc ^ data[i]) & 0xFFu] ^ (crc >> 8);
    }
    return ~crc;
}

static void tb_put(uint8_t *p, uint64_t v, unsigned n) {
    unsigned i;
    for (i = 0; i < n; i++) {
        p[i] = (uint8_t)(v >> (8u * i));
    }
}

static uint64_t tb_get(const uint8_t *p, unsigned n) {
    uint64_t v = 0;
    unsigned i;
    for (i = 0; i < n; i++) {
        v |= (uint64_t)p[i] << (8u * i);
    }
    return v;
}

static int64_t tb_get_signed(const uint8_t *p, unsigned n) {
    uint64_t v = tb_get(p, n);
    uint64_t sign = (uint64_t)1 << (8u * n - 1u);
    return (int64_t)(v ^ sign) - (int64_t)sign;
}

"""
    )
    used = {f.ftype.base for msg in spec.messages for f in msg.fields}
    if "f32" in used:
        out.append(F32_HELPERS)
    if "f64" in used:
        out.append(F64_HELPERS)
    if "str" in used:
        out.append(STR_HELPERS)
    for msg in spec.messages:
        out.append(_c_pack(msg, spec))
        out.append(_c_unpack(msg, spec))
    # framing
    out.append(
        """size_t tb_cobs_encode(const uint8_t *in, size_t len, uint8_t *out) {
    size_t code_at = 0, o = 1, i;
    uint8_t code = 1;
    for (i = 0; i < len; i++) {
        if (in[i] == 0) {
            out[code_at] = code;
            code_at = o++;
            code = 1;
        } else {
            out[o++] = in[i];
            code++;
            if (code == 0xFFu && i + 1 < len) {
                out[code_at] = code;
                code_at = o++;
                code = 1;
            }
        }
    }
    out[code_at] = code;
    return o;
}

size_t tb_encode_frame(uint8_t msg_id, uint16_t seq, const uint8_t *payload, size_t len, uint8_t *out, size_t cap) {
    uint8_t body[TB_MAX_BODY];
    size_t n, body_len = TB_HEADER_SIZE + len + TB_CRC_SIZE;
    uint32_t crc;
    if (len > TB_MAX_PAYLOAD || cap < body_len + body_len / 254u + 3u) {
        return 0; /* 2 delimiters + at most one COBS code byte per 254 bytes */
    }
    body[0] = (uint8_t)TB_PROTOCOL_VERSION;
    tb_put(body + 1, seq, 2);
    body[3] = msg_id;
    body[4] = (uint8_t)len;
    if (len) {
        memcpy(body + TB_HEADER_SIZE, payload, len);
    }
    crc = tb_crc32c(msg_id == TB_MSG_HELLO ? 0u : (uint32_t)TB_SPEC_HASH, body, TB_HEADER_SIZE + len);
    tb_put(body + TB_HEADER_SIZE + len, crc, 4);
    out[0] = 0;
    n = tb_cobs_encode(body, TB_HEADER_SIZE + len + TB_CRC_SIZE, out + 1);
    out[1 + n] = 0;
    return n + 2;
}
"""
    )
    for msg in spec.serial_messages:
        low = _lower(msg.name)
        out.append(
            f"""size_t tb_encode_{low}(const tb_{low}_t *msg, uint16_t seq, uint8_t *out, size_t cap) {{
    uint8_t payload[TB_{msg.name}_SIZE + 1] = {{0}};
    if (tb_pack_{low}(msg, payload) != TB_{msg.name}_SIZE) {{
        return 0;
    }}
    return tb_encode_frame(TB_MSG_{msg.name}, seq, payload, TB_{msg.name}_SIZE, out, cap);
}}
"""
        )
    out.append("size_t tb_encode(uint8_t msg_id, const void *msg, uint16_t seq, uint8_t *out, size_t cap) {")
    out.append("    switch (msg_id) {")
    for msg in spec.serial_messages:
        low = _lower(msg.name)
        out.append(f"    case TB_MSG_{msg.name}:")
        out.append(f"        return tb_encode_{low}((const tb_{low}_t *)msg, seq, out, cap);")
    out.append("    default:\n        return 0;\n    }\n}\n")
    out.append("bool tb_unpack(uint8_t msg_id, const uint8_t *payload, size_t len, tb_message_t *msg) {")
    out.append("    switch (msg_id) {")
    for msg in spec.serial_messages:
        low = _lower(msg.name)
        out.append(f"    case TB_MSG_{msg.name}:")
        out.append(f"        return tb_unpack_{low}(payload, len, &msg->{low});")
    out.append("    default:\n        return false;\n    }\n}\n")
    out.append("static int tb_payload_size(uint8_t msg_id) {\n    switch (msg_id) {")
    for msg in spec.serial_messages:
        out.append(f"    case TB_MSG_{msg.name}:\n        return TB_{msg.name}_SIZE;")
    out.append("    default:\n        return -1;\n    }\n}\n")
    out.append(
        """void tb_decoder_init(tb_decoder_t *d, uint32_t spec_hash) {
    memset(d, 0, sizeof *d);
    d->spec_hash = spec_hash;
}

static bool tb_decoder_refuse(tb_decoder_t *d, tb_reject_t reason) {
    d->rejected = true;
    d->reject_reason = (uint8_t)reason;
    d->reject_id = d->buf[3];
    d->reject_seq = (uint16_t)tb_get(d->buf + 1, 2);
    return false;
}

static bool tb_decoder_finish(tb_decoder_t *d) {
    const uint8_t *b = d->buf;
    size_t n = d->len;
    int size;
    uint16_t seq;
    if (n < TB_HEADER_SIZE + TB_CRC_SIZE) {
        d->stats.bad_length++;
        return false;
    }
    if (tb_crc32c(b[3] == TB_MSG_HELLO ? 0u : d->spec_hash, b, n) != 0x48674BC7UL) {
        d->stats.crc_errors++; /* corruption, or a peer built from another spec: nothing to answer */
        return false;
    }
    size = tb_payload_size(b[3]);
    if (size < 0) {
        d->stats.unknown_id++;
        return tb_decoder_refuse(d, TB_REJECT_UNKNOWN_ID);
    }
    if ((size_t)b[4] != n - TB_HEADER_SIZE - TB_CRC_SIZE || b[4] != (uint8_t)size) {
        d->stats.bad_length++;
        return tb_decoder_refuse(d, TB_REJECT_BAD_LENGTH);
    }
    if (b[0] != TB_PROTOCOL_VERSION && b[3] != TB_MSG_HELLO) {
        d->stats.bad_version++;
        return tb_decoder_refuse(d, TB_REJECT_BAD_VERSION);
    }
    if (!tb_unpack(b[3], b + TB_HEADER_SIZE, b[4], &d->msg)) {
        d->stats.bad_value++;
        return tb_decoder_refuse(d, TB_REJECT_BAD_VALUE);
    }
    seq = (uint16_t)tb_get(b + 1, 2);
    if (d->have_seq && seq != d->expect && b[3] != TB_MSG_HELLO) {
        uint16_t gap = (uint16_t)(seq - d->expect);
        d->stats.seq_gaps++;
        if (gap < 0x8000u) {
            d->stats.lost_frames += gap;
        }
    }
    d->have_seq = true;
    d->expect = (uint16_t)(seq + 1u);
    d->msg_id = b[3];
    d->seq = seq;
    d->stats.frames++;
    return true;
}

bool tb_decoder_feed(tb_decoder_t *d, uint8_t byte) {
    bool ok = false;
    d->rejected = false;
    if (byte == 0) { /* delimiter: end of a frame (an empty one between back-to-back frames is skipped) */
        if (d->overflow) {
            d->stats.oversize++;
        } else if (d->left != 0) {
            d->stats.cobs_errors++; /* a COBS block promised more bytes than arrived */
        } else if (d->in_block) {
            ok = tb_decoder_finish(d);
        }
        d->len = 0;
        d->left = 0;
        d->in_block = false;
        d->overflow = false;
        return ok;
    }
    if (d->overflow) {
        return false;
    }
    if (d->left == 0) { /* a COBS code byte: the previous block (if not 0xFF) ended with a zero */
        if (d->in_block && d->code != 0xFFu) {
            if (d->len >= TB_MAX_BODY) {
                d->overflow = true;
                return false;
            }
            d->buf[d->len++] = 0;
        }
        d->code = byte;
        d->left = (uint8_t)(byte - 1u);
        d->in_block = true;
        return false;
    }
    if (d->len >= TB_MAX_BODY) {
        d->overflow = true;
        return false;
    }
    d->buf[d->len++] = byte;
    d->left--;
    return false;
}
"""
    )
    # CAN
    out.append("bool tb_can_valid_slave(uint8_t slave_id) {")
    out.append("    return " + " || ".join(f"slave_id == {s}u" for s in spec.can.slave_ids) + ";\n}\n")
    for msg in spec.can_messages:
        low = _lower(msg.name)
        out.append(
            f"""bool tb_can_pack_{low}(const tb_{low}_t *msg, uint8_t slave_id, uint16_t *can_id, uint8_t data[8],
    uint8_t *dlc) {{
    if (!tb_can_valid_slave(slave_id) || tb_pack_{low}(msg, data) != TB_{msg.name}_SIZE) {{
        return false;
    }}
    *can_id = (uint16_t)(TB_CAN_{msg.name}_BASE + slave_id);
    *dlc = TB_{msg.name}_SIZE;
    return true;
}}

bool tb_can_unpack_{low}(const uint8_t *data, uint8_t dlc, tb_{low}_t *msg) {{
    return tb_unpack_{low}(data, dlc, msg);
}}
"""
        )
    out.append(
        "bool tb_can_encode(uint16_t base_id, const void *msg, uint8_t slave_id, uint16_t *can_id, uint8_t data[8],\n"
        "                   uint8_t *dlc) {\n    switch (base_id) {"
    )
    for msg in spec.can_messages:
        low = _lower(msg.name)
        out.append(f"    case TB_CAN_{msg.name}_BASE:")
        out.append(f"        return tb_can_pack_{low}((const tb_{low}_t *)msg, slave_id, can_id, data, dlc);")
    out.append("    default:\n        return false;\n    }\n}\n")
    out.append(
        "bool tb_can_decode(uint16_t can_id, const uint8_t *data, uint8_t dlc, uint16_t *base_id, uint8_t *slave_id,\n"
        "                   tb_message_t *msg) {\n"
        "    uint16_t base = (uint16_t)(can_id & ~(uint16_t)(TB_CAN_ID_SPACING - 1u));\n"
        "    uint8_t slave = (uint8_t)(can_id & (TB_CAN_ID_SPACING - 1u));\n"
        "    if (!tb_can_valid_slave(slave)) {\n        return false;\n    }\n"
        "    *base_id = base;\n    *slave_id = slave;\n    switch (base) {"
    )
    for msg in spec.can_messages:
        low = _lower(msg.name)
        out.append(f"    case TB_CAN_{msg.name}_BASE:")
        out.append(f"        return tb_can_unpack_{low}(data, dlc, &msg->{low});")
    out.append("    default:\n        return false;\n    }\n}\n")
    # reflection
    out.append("#ifdef TB_PROTOCOL_REFLECTION\n#include <stddef.h>")
    for msg in spec.messages:
        low = _lower(msg.name)
        if not msg.fields:
            continue
        out.append(f"static const tb_field_info_t tb_fields_{low}[] = {{")
        for f in msg.fields:
            out.append(
                f'    {{"{f.name}", {_REFLECT[f.ftype.base]}, {f.ftype.count}, '
                f"(uint16_t)offsetof(tb_{low}_t, {f.name})}},"
            )
        out.append("};")
    out.append("const tb_message_info_t tb_messages[] = {")
    for msg in spec.messages:
        low = _lower(msg.name)
        fields = f"tb_fields_{low}" if msg.fields else "NULL"
        can = "true" if msg.link == "can" else "false"
        key = msg.id if msg.link == "serial" else msg.base_id
        out.append(f'    {{"{msg.name}", {can}, 0x{key:x}u, {msg.size}u, {len(msg.fields)}u, {fields}}},')
    out.append("};")
    out.append(f"const size_t tb_message_count = {len(spec.messages)};")
    out.append(
        """const tb_message_info_t *tb_message_info(bool can, uint16_t id) {
    size_t i;
    for (i = 0; i < tb_message_count; i++) {
        if (tb_messages[i].can == can && tb_messages[i].id == id) {
            return &tb_messages[i];
        }
    }
    return NULL;
}
#endif /* TB_PROTOCOL_REFLECTION */
"""
    )
    return "\n".join(out)


def _c_items(f: FieldSpec, prefix: str) -> list[str]:
    if f.ftype.is_array:
        return [f"{prefix}{f.name}[{i}]" for i in range(f.ftype.count)]
    return [f"{prefix}{f.name}"]


def _c_pack(msg: MessageSpec, spec: Spec) -> str:
    low = _lower(msg.name)
    lines = [f"size_t tb_pack_{low}(const tb_{low}_t *msg, uint8_t *out) {{"]
    if not msg.fields:
        lines += ["    (void)msg;", "    (void)out;", "    return 0;", "}\n"]
        return "\n".join(lines)
    conds: list[str] = []
    puts: list[str] = []
    offset = 0
    for f in msg.fields:
        ft = f.ftype
        if ft.is_str:
            conds.append(f"tb_put_str(out + {offset}, msg->{f.name}, {ft.count})")
            offset += ft.count
            continue
        for item in _c_items(f, "msg->"):
            if ft.base == "f32":
                conds.append(f"tb_f32_ok({item})")
                puts.append(f"    tb_put_f32(out + {offset}, {item});")
            elif ft.base == "f64":
                conds.append(f"tb_f64_ok({item})")
                puts.append(f"    tb_put_f64(out + {offset}, {item});")
            else:
                conds.extend(_int_checks(f, item, spec))
                puts.append(f"    tb_put(out + {offset}, (uint64_t){item}, {ft.item_size});")
            offset += ft.item_size
    if conds:
        lines.append("    if (!(" + "\n          && ".join(conds) + ")) {")
        lines.append("        return 0;")
        lines.append("    }")
    lines.extend(puts)
    lines.append(f"    return {offset};")
    lines.append("}\n")
    return "\n".join(lines)


def _c_unpack(msg: MessageSpec, spec: Spec) -> str:
    low = _lower(msg.name)
    lines = [f"bool tb_unpack_{low}(const uint8_t *in, size_t len, tb_{low}_t *msg) {{"]
    lines.append(f"    if (len != TB_{msg.name}_SIZE) {{\n        return false;\n    }}")
    if not msg.fields:
        lines += ["    (void)in;", "    msg->unused_ = 0;", "    return true;", "}\n"]
        return "\n".join(lines)
    conds: list[str] = []
    offset = 0
    for f in msg.fields:
        ft = f.ftype
        if ft.is_str:
            lines.append(
                f"    if (!tb_get_str(in + {offset}, msg->{f.name}, {ft.count})) {{\n        return false;\n    }}"
            )
            offset += ft.count
            continue
        ctype = _C_TYPES[ft.base]
        for item in _c_items(f, "msg->"):
            if ft.base == "f32":
                lines.append(f"    {item} = tb_get_f32(in + {offset});")
                conds.append(f"tb_f32_ok({item})")
            elif ft.base == "f64":
                lines.append(f"    {item} = tb_get_f64(in + {offset});")
                conds.append(f"tb_f64_ok({item})")
            elif ft.base[0] == "i":
                lines.append(f"    {item} = ({ctype})tb_get_signed(in + {offset}, {ft.item_size});")
                conds.extend(_int_checks(f, item, spec))
            else:
                lines.append(f"    {item} = ({ctype})tb_get(in + {offset}, {ft.item_size});")
                conds.extend(_int_checks(f, item, spec))
            offset += ft.item_size
    lines.append("    return " + ("\n        && ".join(conds) if conds else "true") + ";")
    lines.append("}\n")
    return "\n".join(lines)


# ============================================================================= test vectors
def payload_tokens(cls: type, payload: bytes) -> list[str]:
    """The raw field values of a payload as the C harness prints them: ints in decimal,
    floats as their IEEE bits in hex, strings as hex bytes up to the NUL ('-' when empty)."""
    tokens: list[str] = []
    offset = 0
    for f in cls.SPEC.fields:
        ft = f.ftype
        if ft.is_str:
            raw = payload[offset : offset + ft.count].split(b"\x00")[0]
            tokens.append(raw.hex() or "-")
            offset += ft.count
            continue
        for _ in range(ft.count):
            chunk = payload[offset : offset + ft.item_size]
            if ft.is_float:
                tokens.append(chunk[::-1].hex())
            else:
                tokens.append(str(int.from_bytes(chunk, "little", signed=ft.base[0] == "i")))
            offset += ft.item_size
    return tokens


def _json_value(v: object) -> object:
    if isinstance(v, tuple):
        return [_json_value(x) for x in v]
    if isinstance(v, int):
        return int(v)
    return v


def _edge_message(cls: type, which: str, ms: m.MessageSet) -> object:
    kwargs = {}
    for f in cls.SPEC.fields:
        ft = f.ftype
        if ft.is_str:
            one: object = "" if which == "min" else ("é" * (ft.count // 2) + "x" * (ft.count % 2))
        elif ft.is_float:
            one = codec.round_f32(-F32_MAX if which == "min" else F32_MAX) if ft.base == "f32" else 0.0
        elif f.enum:
            members = list(ms.enums[f.enum])
            one = members[0] if which == "min" else members[-1]
        elif f.flags:
            one = ms.flags[f.flags](0 if which == "min" else ms.spec.flags[f.flags].mask)
        else:
            lo, hi = f.raw_bounds
            one = codec.raw_to_value(f, lo if which == "min" else hi)
        kwargs[f.name] = tuple([one] * ft.count) if ft.is_array else one
    return cls(**kwargs)


def test_vectors(spec: Spec | None = None, *, seed: int = 1234, per_message: int = 4) -> dict:
    """Deterministic vectors: every message at its min and max edges and at random values."""
    from .fault_injection import random_message

    ms = m.DEFAULT
    rng = random.Random(seed)
    serial, can = [], []
    for cls in ms.messages:
        msgs = [_edge_message(cls, "min", ms), _edge_message(cls, "max", ms)]
        msgs += [random_message(rng, cls) for _ in range(per_message)]
        for k, msg in enumerate(msgs):
            payload = codec.encode_payload(msg)
            entry = {
                "message": cls.NAME,
                "fields": {f.name: _json_value(getattr(msg, f.name)) for f in cls.SPEC.fields},
                "raw": payload_tokens(cls, payload),
            }
            if cls.LINK == "serial":
                seq = (0, 0xFFFF)[k] if k < 2 else rng.randrange(0x10000)
                entry |= {"msg_id": cls.MSG_ID, "seq": seq, "frame": codec.encode_frame(msg, seq).hex()}
                serial.append(entry)
            else:
                slave = spec_slave = rng.choice(ms.spec.can.slave_ids)
                can_id, data = codec.can_encode(msg, spec_slave)
                entry |= {"base_id": cls.BASE_ID, "slave_id": slave, "can_id": can_id, "data": data.hex()}
                can.append(entry)
    return {"spec_hash": f"{ms.spec_hash:08x}", "protocol_version": ms.protocol_version, "serial": serial, "can": can}


def message_from_fields(name: str, fields: dict) -> object:
    """Rebuild a message from a vector's JSON fields."""
    cls = m.MESSAGES_BY_NAME[name]
    ms = m.DEFAULT
    kwargs = {}
    for f in cls.SPEC.fields:
        v = fields[f.name]

        def conv(x: object, f: FieldSpec = f) -> object:
            if f.enum:
                return ms.enums[f.enum](x)
            if f.flags:
                return ms.flags[f.flags](x)
            return x

        kwargs[f.name] = tuple(conv(x) for x in v) if f.ftype.is_array else conv(v)
    return cls(**kwargs)


# ============================================================================= DBC
def _dbc_name(text: str) -> str:
    return "".join(ch if ch.isalnum() or ch == "_" else "_" for ch in text)


def dbc(spec: Spec) -> str:
    o = [
        'VERSION ""\n',
        "NS_ :\n",
        "BS_:\n",
        "BU_: HOST " + " ".join(f"SLAVE{s}" for s in spec.can.slave_ids) + "\n",
    ]
    comments: list[str] = []
    values: list[str] = []
    for msg in spec.can_messages:
        for slave in spec.can.slave_ids:
            can_id = msg.base_id + slave
            sender = "HOST" if msg.direction == "host_to_slave" else f"SLAVE{slave}"
            receiver = f"SLAVE{slave}" if msg.direction == "host_to_slave" else "HOST"
            o.append(f"BO_ {can_id} {msg.name}_{slave}: {msg.size} {sender}")
            bit = 0
            for f in msg.fields:
                ft = f.ftype
                for i in range(ft.count):
                    sig = f"{f.name}_{i}" if ft.is_array else f.name
                    width = ft.item_size * 8
                    signed = "-" if ft.base[0] == "i" else "+"
                    scale = f.scale or 1
                    if ft.is_float:
                        lo, hi = -F32_MAX, F32_MAX
                    else:
                        rlo, rhi = f.raw_bounds
                        lo, hi = rlo * scale, rhi * scale
                    unit = (f.unit or "").replace('"', "'")
                    o.append(f' SG_ {sig} : {bit}|{width}@1{signed} ({scale!r},0) [{lo!r}|{hi!r}] "{unit}" {receiver}')
                    if ft.is_float:
                        values.append(f"SIG_VALTYPE_ {can_id} {sig} : 1;")
                    if f.enum:
                        table = " ".join(f'{v} "{k}"' for k, v in spec.enums[f.enum].values.items())
                        values.append(f"VAL_ {can_id} {sig} {table} ;")
                    if f.description:
                        comments.append(f'CM_ SG_ {can_id} {sig} "{f.description.replace(chr(34), chr(39))}";')
                    bit += width
            o.append("")
            comments.append(f'CM_ BO_ {can_id} "{msg.description.replace(chr(34), chr(39))}";')
    o.append("")
    o.extend(comments)
    o.extend(values)
    return "\n".join(o) + "\n"


# ============================================================================= entry point
def outputs(spec: Spec | None = None) -> dict[str, str]:
    """File name -> content for everything in generated/."""
    spec = spec or m.SPEC
    vectors = json.dumps(test_vectors(spec), indent=1, ensure_ascii=False) + "\n"
    builders: dict[str, Callable[[Spec], str]] = {C_HEADER: c_header, C_SOURCE: c_source, MARKDOWN: markdown, DBC: dbc}
    files = {name: build(spec) for name, build in builders.items()}
    files[VECTORS] = vectors
    return files


def stale(directory: Path = GENERATED) -> list[str]:
    """Generated files whose committed content differs from what the spec gives."""
    return [
        name
        for name, text in outputs().items()
        if not (directory / name).is_file() or (directory / name).read_text(encoding="utf-8") != text
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tunnelbot.firmware_protocol.generate", description=__doc__)
    parser.add_argument("--check", action="store_true", help="only check that generated/ is up to date")
    parser.add_argument("--out", type=Path, default=GENERATED, help="output directory (default: the package's)")
    args = parser.parse_args(argv)
    if args.check:
        bad = stale(args.out)
        if bad:
            print(f"{args.out}: out of date with spec.yaml: {', '.join(bad)} (run without --check)", file=sys.stderr)
            return 1
        print(f"{args.out}: up to date (spec hash {m.SPEC_HASH:08x})")
        return 0
    args.out.mkdir(parents=True, exist_ok=True)
    for name, text in outputs().items():
        (args.out / name).write_text(text, encoding="utf-8")
        print(f"wrote {args.out / name}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
