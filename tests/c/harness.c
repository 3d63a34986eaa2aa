/* Test harness for the generated C codec: line commands on stdin, results on stdout.
 *
 *   E <msg_id> <seq> <raw tokens...>    -> "F <frame hex>" | "F ERR"   (fills the struct, tb_encode)
 *   D <stream hex>                      -> "M <msg_id> <seq> <raw tokens...>" per frame, then
 *                                          "S frames crc oversize bad_length unknown bad_value cobs bad_version gaps lost"
 *   DR <stream hex>                     -> as D, plus "R <msg_id> <seq> <reason>" for each frame with a good CRC
 *                                          the decoder refused (tb_reject_t), in stream order
 *   CE <base_id> <slave> <raw tokens>   -> "C <can_id> <data hex>" | "C ERR"
 *   CD <can_id> <data hex>              -> "CM <base_id> <slave> <raw tokens...>" | "CM ERR"
 *
 * Raw tokens: integers in decimal, f32 as the 8 hex digits of its IEEE bits, str as hex bytes ('-' = empty).
 * The decoder is fed one byte at a time, as from a UART interrupt.
 */
#include <inttypes.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "tunnelbot_protocol.h"

static char line[1 << 20];
static uint8_t bytes[1 << 19];

static size_t field_item_size(uint8_t type) {
    switch (type) {
    case TB_T_U8: case TB_T_I8: return 1;
    case TB_T_U16: case TB_T_I16: return 2;
    case TB_T_U24: case TB_T_U32: case TB_T_I24: case TB_T_I32: case TB_T_F32: return 4;
    default: return 8;
    }
}

static int hex_nibble(char c) {
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
}

static size_t parse_hex(const char *s, uint8_t *out, size_t cap) {
    size_t n = 0;
    if (strcmp(s, "-") == 0) return 0;
    while (s[0] && s[1] && n < cap) {
        out[n++] = (uint8_t)(hex_nibble(s[0]) * 16 + hex_nibble(s[1]));
        s += 2;
    }
    return n;
}

/* Fill a message struct from tokens (strtok state continues from the caller). */
static int fill(const tb_message_info_t *info, uint8_t *base) {
    uint8_t i, k;
    for (i = 0; i < info->n_fields; i++) {
        const tb_field_info_t *f = &info->fields[i];
        uint8_t *p = base + f->offset;
        if (f->type == TB_T_STR) {
            char *tok = strtok(NULL, " \n");
            size_t n;
            if (!tok) return 0;
            memset(p, 0, (size_t)f->count + 1u);
            n = parse_hex(tok, p, f->count);
            (void)n;
            continue;
        }
        for (k = 0; k < f->count; k++) {
            char *tok = strtok(NULL, " \n");
            uint8_t *q = p + (size_t)k * field_item_size(f->type);
            if (!tok) return 0;
            switch (f->type) {
            case TB_T_U8: { uint8_t v = (uint8_t)strtoull(tok, NULL, 10); memcpy(q, &v, 1); break; }
            case TB_T_U16: { uint16_t v = (uint16_t)strtoull(tok, NULL, 10); memcpy(q, &v, 2); break; }
            case TB_T_U24: case TB_T_U32: { uint32_t v = (uint32_t)strtoull(tok, NULL, 10); memcpy(q, &v, 4); break; }
            case TB_T_U64: { uint64_t v = (uint64_t)strtoull(tok, NULL, 10); memcpy(q, &v, 8); break; }
            case TB_T_I8: { int8_t v = (int8_t)strtoll(tok, NULL, 10); memcpy(q, &v, 1); break; }
            case TB_T_I16: { int16_t v = (int16_t)strtoll(tok, NULL, 10); memcpy(q, &v, 2); break; }
            case TB_T_I24: case TB_T_I32: { int32_t v = (int32_t)strtoll(tok, NULL, 10); memcpy(q, &v, 4); break; }
            case TB_T_I64: { int64_t v = (int64_t)strtoll(tok, NULL, 10); memcpy(q, &v, 8); break; }
            case TB_T_F32: { uint32_t u = (uint32_t)strtoul(tok, NULL, 16); memcpy(q, &u, 4); break; }
            case TB_T_F64: { uint64_t u = (uint64_t)strtoull(tok, NULL, 16); memcpy(q, &u, 8); break; }
            default: return 0;
            }
        }
    }
    return 1;
}

static void print_fields(const tb_message_info_t *info, const uint8_t *base) {
    uint8_t i, k;
    for (i = 0; i < info->n_fields; i++) {
        const tb_field_info_t *f = &info->fields[i];
        const uint8_t *p = base + f->offset;
        if (f->type == TB_T_STR) {
            size_t n = strlen((const char *)p);
            putchar(' ');
            if (!n) putchar('-');
            for (k = 0; k < n; k++) printf("%02x", p[k]);
            continue;
        }
        for (k = 0; k < f->count; k++) {
            const uint8_t *q = p + (size_t)k * field_item_size(f->type);
            switch (f->type) {
            case TB_T_U8: { uint8_t v; memcpy(&v, q, 1); printf(" %u", (unsigned)v); break; }
            case TB_T_U16: { uint16_t v; memcpy(&v, q, 2); printf(" %u", (unsigned)v); break; }
            case TB_T_U24: case TB_T_U32: { uint32_t v; memcpy(&v, q, 4); printf(" %" PRIu32, v); break; }
            case TB_T_U64: { uint64_t v; memcpy(&v, q, 8); printf(" %" PRIu64, v); break; }
            case TB_T_I8: { int8_t v; memcpy(&v, q, 1); printf(" %d", (int)v); break; }
            case TB_T_I16: { int16_t v; memcpy(&v, q, 2); printf(" %d", (int)v); break; }
            case TB_T_I24: case TB_T_I32: { int32_t v; memcpy(&v, q, 4); printf(" %" PRId32, v); break; }
            case TB_T_I64: { int64_t v; memcpy(&v, q, 8); printf(" %" PRId64, v); break; }
            case TB_T_F32: { uint32_t u; memcpy(&u, q, 4); printf(" %08" PRIx32, u); break; }
            case TB_T_F64: { uint64_t u; memcpy(&u, q, 8); printf(" %016" PRIx64, u); break; }
            default: break;
            }
        }
    }
}

int main(void) {
    static tb_decoder_t dec;
    while (fflush(stdout) == 0 && fgets(line, sizeof line, stdin)) {
        char *cmd = strtok(line, " \n");
        if (!cmd) continue;
        if (strcmp(cmd, "E") == 0) {
            unsigned id = (unsigned)strtoul(strtok(NULL, " \n"), NULL, 10);
            uint16_t seq = (uint16_t)strtoul(strtok(NULL, " \n"), NULL, 10);
            const tb_message_info_t *info = tb_message_info(false, (uint16_t)id);
            tb_message_t msg;
            uint8_t frame[TB_MAX_FRAME];
            size_t n, i;
            memset(&msg, 0, sizeof msg);
            if (!info || !fill(info, (uint8_t *)&msg)) { puts("F ERR"); continue; }
            n = tb_encode((uint8_t)id, &msg, seq, frame, sizeof frame);
            if (!n) { puts("F ERR"); continue; }
            printf("F ");
            for (i = 0; i < n; i++) printf("%02x", frame[i]);
            putchar('\n');
        } else if (strcmp(cmd, "D") == 0 || strcmp(cmd, "DR") == 0) {
            int report = cmd[1] == 'R';
            char *hex = strtok(NULL, " \n");
            size_t n = hex ? parse_hex(hex, bytes, sizeof bytes) : 0, i;
            tb_decoder_init(&dec, TB_SPEC_HASH);
            for (i = 0; i < n; i++) {
                if (tb_decoder_feed(&dec, bytes[i])) {
                    const tb_message_info_t *info = tb_message_info(false, dec.msg_id);
                    printf("M %u %u", (unsigned)dec.msg_id, (unsigned)dec.seq);
                    if (info) print_fields(info, (const uint8_t *)&dec.msg);
                    putchar('\n');
                } else if (report && dec.rejected) {
                    printf("R %u %u %u\n", (unsigned)dec.reject_id, (unsigned)dec.reject_seq,
                           (unsigned)dec.reject_reason);
                }
            }
            printf("S %" PRIu32 " %" PRIu32 " %" PRIu32 " %" PRIu32 " %" PRIu32 " %" PRIu32 " %" PRIu32 " %" PRIu32
                   " %" PRIu32 " %" PRIu32 "\n",
                   dec.stats.frames, dec.stats.crc_errors, dec.stats.oversize, dec.stats.bad_length,
                   dec.stats.unknown_id, dec.stats.bad_value, dec.stats.cobs_errors, dec.stats.bad_version,
                   dec.stats.seq_gaps, dec.stats.lost_frames);
        } else if (strcmp(cmd, "CE") == 0) {
            unsigned base = (unsigned)strtoul(strtok(NULL, " \n"), NULL, 10);
            uint8_t slave = (uint8_t)strtoul(strtok(NULL, " \n"), NULL, 10);
            const tb_message_info_t *info = tb_message_info(true, (uint16_t)base);
            tb_message_t msg;
            uint8_t data[8], dlc = 0, i;
            uint16_t can_id = 0;
            memset(&msg, 0, sizeof msg);
            if (!info || !fill(info, (uint8_t *)&msg) ||
                !tb_can_encode((uint16_t)base, &msg, slave, &can_id, data, &dlc)) {
                puts("C ERR");
                continue;
            }
            printf("C %u ", (unsigned)can_id);
            for (i = 0; i < dlc; i++) printf("%02x", data[i]);
            putchar('\n');
        } else if (strcmp(cmd, "CD") == 0) {
            uint16_t can_id = (uint16_t)strtoul(strtok(NULL, " \n"), NULL, 10), base = 0;
            char *hex = strtok(NULL, " \n");
            uint8_t data[8], slave = 0;
            size_t n = hex ? parse_hex(hex, data, sizeof data) : 0;
            tb_message_t msg;
            const tb_message_info_t *info;
            if (!tb_can_decode(can_id, data, (uint8_t)n, &base, &slave, &msg)) { puts("CM ERR"); continue; }
            info = tb_message_info(true, base);
            printf("CM %u %u", (unsigned)base, (unsigned)slave);
            if (info) print_fields(info, (const uint8_t *)&msg);
            putchar('\n');
        } else {
            printf("? %s\n", cmd);
        }
    }
    return 0;
}
