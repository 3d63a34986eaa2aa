"""The boards' C source (``generated/tunnelbot_protocol.c``): CRC, COBS, framing, pack/unpack per message.

Plain C99 (see :mod:`.gen_c_header`): no malloc, fixed buffers, a table CRC-32C and a
byte-at-a-time decoder fed from a UART receive interrupt; every range, enum and flags check
of the spec is generated into the unpack functions, so the boards refuse what Python refuses.
"""

from __future__ import annotations

from .gen_c_header import C_TYPES, REFLECT, banner, crc_table, lower
from .spec import FieldSpec, MessageSpec, Spec

__all__ = ["c_source"]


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
    table = crc_table()
    out: list[str] = [banner(spec), '#include "tunnelbot_protocol.h"\n', "#include <float.h>", "#include <string.h>\n"]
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
        low = lower(msg.name)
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
        low = lower(msg.name)
        out.append(f"    case TB_MSG_{msg.name}:")
        out.append(f"        return tb_encode_{low}((const tb_{low}_t *)msg, seq, out, cap);")
    out.append("    default:\n        return 0;\n    }\n}\n")
    out.append("bool tb_unpack(uint8_t msg_id, const uint8_t *payload, size_t len, tb_message_t *msg) {")
    out.append("    switch (msg_id) {")
    for msg in spec.serial_messages:
        low = lower(msg.name)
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
        low = lower(msg.name)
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
        low = lower(msg.name)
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
        low = lower(msg.name)
        out.append(f"    case TB_CAN_{msg.name}_BASE:")
        out.append(f"        return tb_can_unpack_{low}(data, dlc, &msg->{low});")
    out.append("    default:\n        return false;\n    }\n}\n")
    # reflection
    out.append("#ifdef TB_PROTOCOL_REFLECTION\n#include <stddef.h>")
    for msg in spec.messages:
        low = lower(msg.name)
        if not msg.fields:
            continue
        out.append(f"static const tb_field_info_t tb_fields_{low}[] = {{")
        for f in msg.fields:
            out.append(
                f'    {{"{f.name}", {REFLECT[f.ftype.base]}, {f.ftype.count}, '
                f"(uint16_t)offsetof(tb_{low}_t, {f.name})}},"
            )
        out.append("};")
    out.append("const tb_message_info_t tb_messages[] = {")
    for msg in spec.messages:
        low = lower(msg.name)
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
    low = lower(msg.name)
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
    low = lower(msg.name)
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
        ctype = C_TYPES[ft.base]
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
