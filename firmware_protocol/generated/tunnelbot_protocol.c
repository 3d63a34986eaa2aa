// Generated from firmware_protocol/spec.yaml by tunnelbot.firmware_protocol.generate; do not edit.
// protocol_version 1, spec hash 19eb99aa

#include "tunnelbot_protocol.h"

#include <float.h>
#include <string.h>

typedef char tb_float_is_32_bits[(sizeof(float) == 4) ? 1 : -1];

static const uint32_t tb_crc_table[256] = {
    0x00000000UL, 0xf26b8303UL, 0xe13b70f7UL, 0x1350f3f4UL, 0xc79a971fUL, 0x35f1141cUL,
    0x26a1e7e8UL, 0xd4ca64ebUL, 0x8ad958cfUL, 0x78b2dbccUL, 0x6be22838UL, 0x9989ab3bUL,
    0x4d43cfd0UL, 0xbf284cd3UL, 0xac78bf27UL, 0x5e133c24UL, 0x105ec76fUL, 0xe235446cUL,
    0xf165b798UL, 0x030e349bUL, 0xd7c45070UL, 0x25afd373UL, 0x36ff2087UL, 0xc494a384UL,
    0x9a879fa0UL, 0x68ec1ca3UL, 0x7bbcef57UL, 0x89d76c54UL, 0x5d1d08bfUL, 0xaf768bbcUL,
    0xbc267848UL, 0x4e4dfb4bUL, 0x20bd8edeUL, 0xd2d60dddUL, 0xc186fe29UL, 0x33ed7d2aUL,
    0xe72719c1UL, 0x154c9ac2UL, 0x061c6936UL, 0xf477ea35UL, 0xaa64d611UL, 0x580f5512UL,
    0x4b5fa6e6UL, 0xb93425e5UL, 0x6dfe410eUL, 0x9f95c20dUL, 0x8cc531f9UL, 0x7eaeb2faUL,
    0x30e349b1UL, 0xc288cab2UL, 0xd1d83946UL, 0x23b3ba45UL, 0xf779deaeUL, 0x05125dadUL,
    0x1642ae59UL, 0xe4292d5aUL, 0xba3a117eUL, 0x4851927dUL, 0x5b016189UL, 0xa96ae28aUL,
    0x7da08661UL, 0x8fcb0562UL, 0x9c9bf696UL, 0x6ef07595UL, 0x417b1dbcUL, 0xb3109ebfUL,
    0xa0406d4bUL, 0x522bee48UL, 0x86e18aa3UL, 0x748a09a0UL, 0x67dafa54UL, 0x95b17957UL,
    0xcba24573UL, 0x39c9c670UL, 0x2a993584UL, 0xd8f2b687UL, 0x0c38d26cUL, 0xfe53516fUL,
    0xed03a29bUL, 0x1f682198UL, 0x5125dad3UL, 0xa34e59d0UL, 0xb01eaa24UL, 0x42752927UL,
    0x96bf4dccUL, 0x64d4cecfUL, 0x77843d3bUL, 0x85efbe38UL, 0xdbfc821cUL, 0x2997011fUL,
    0x3ac7f2ebUL, 0xc8ac71e8UL, 0x1c661503UL, 0xee0d9600UL, 0xfd5d65f4UL, 0x0f36e6f7UL,
    0x61c69362UL, 0x93ad1061UL, 0x80fde395UL, 0x72966096UL, 0xa65c047dUL, 0x5437877eUL,
    0x4767748aUL, 0xb50cf789UL, 0xeb1fcbadUL, 0x197448aeUL, 0x0a24bb5aUL, 0xf84f3859UL,
    0x2c855cb2UL, 0xdeeedfb1UL, 0xcdbe2c45UL, 0x3fd5af46UL, 0x7198540dUL, 0x83f3d70eUL,
    0x90a324faUL, 0x62c8a7f9UL, 0xb602c312UL, 0x44694011UL, 0x5739b3e5UL, 0xa55230e6UL,
    0xfb410cc2UL, 0x092a8fc1UL, 0x1a7a7c35UL, 0xe811ff36UL, 0x3cdb9bddUL, 0xceb018deUL,
    0xdde0eb2aUL, 0x2f8b6829UL, 0x82f63b78UL, 0x709db87bUL, 0x63cd4b8fUL, 0x91a6c88cUL,
    0x456cac67UL, 0xb7072f64UL, 0xa457dc90UL, 0x563c5f93UL, 0x082f63b7UL, 0xfa44e0b4UL,
    0xe9141340UL, 0x1b7f9043UL, 0xcfb5f4a8UL, 0x3dde77abUL, 0x2e8e845fUL, 0xdce5075cUL,
    0x92a8fc17UL, 0x60c37f14UL, 0x73938ce0UL, 0x81f80fe3UL, 0x55326b08UL, 0xa759e80bUL,
    0xb4091bffUL, 0x466298fcUL, 0x1871a4d8UL, 0xea1a27dbUL, 0xf94ad42fUL, 0x0b21572cUL,
    0xdfeb33c7UL, 0x2d80b0c4UL, 0x3ed04330UL, 0xccbbc033UL, 0xa24bb5a6UL, 0x502036a5UL,
    0x4370c551UL, 0xb11b4652UL, 0x65d122b9UL, 0x97baa1baUL, 0x84ea524eUL, 0x7681d14dUL,
    0x2892ed69UL, 0xdaf96e6aUL, 0xc9a99d9eUL, 0x3bc21e9dUL, 0xef087a76UL, 0x1d63f975UL,
    0x0e330a81UL, 0xfc588982UL, 0xb21572c9UL, 0x407ef1caUL, 0x532e023eUL, 0xa145813dUL,
    0x758fe5d6UL, 0x87e466d5UL, 0x94b49521UL, 0x66df1622UL, 0x38cc2a06UL, 0xcaa7a905UL,
    0xd9f75af1UL, 0x2b9cd9f2UL, 0xff56bd19UL, 0x0d3d3e1aUL, 0x1e6dcdeeUL, 0xec064eedUL,
    0xc38d26c4UL, 0x31e6a5c7UL, 0x22b65633UL, 0xd0ddd530UL, 0x0417b1dbUL, 0xf67c32d8UL,
    0xe52cc12cUL, 0x1747422fUL, 0x49547e0bUL, 0xbb3ffd08UL, 0xa86f0efcUL, 0x5a048dffUL,
    0x8ecee914UL, 0x7ca56a17UL, 0x6ff599e3UL, 0x9d9e1ae0UL, 0xd3d3e1abUL, 0x21b862a8UL,
    0x32e8915cUL, 0xc083125fUL, 0x144976b4UL, 0xe622f5b7UL, 0xf5720643UL, 0x07198540UL,
    0x590ab964UL, 0xab613a67UL, 0xb831c993UL, 0x4a5a4a90UL, 0x9e902e7bUL, 0x6cfbad78UL,
    0x7fab5e8cUL, 0x8dc0dd8fUL, 0xe330a81aUL, 0x115b2b19UL, 0x020bd8edUL, 0xf0605beeUL,
    0x24aa3f05UL, 0xd6c1bc06UL, 0xc5914ff2UL, 0x37faccf1UL, 0x69e9f0d5UL, 0x9b8273d6UL,
    0x88d28022UL, 0x7ab90321UL, 0xae7367caUL, 0x5c18e4c9UL, 0x4f48173dUL, 0xbd23943eUL,
    0xf36e6f75UL, 0x0105ec76UL, 0x12551f82UL, 0xe03e9c81UL, 0x34f4f86aUL, 0xc69f7b69UL,
    0xd5cf889dUL, 0x27a40b9eUL, 0x79b737baUL, 0x8bdcb4b9UL, 0x988c474dUL, 0x6ae7c44eUL,
    0xbe2da0a5UL, 0x4c4623a6UL, 0x5f16d052UL, 0xad7d5351UL,
};

uint32_t tb_crc32c(uint32_t crc, const uint8_t *data, size_t len) {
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


static bool tb_f32_ok(float v) { return v >= -FLT_MAX && v <= FLT_MAX; }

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


/* a str[N] field: at most N bytes before the NUL, zero-padded on the wire */
static bool tb_put_str(uint8_t *p, const char *s, size_t n) {
    size_t i = 0;
    while (i < n && s[i] != '\0') {
        p[i] = (uint8_t)s[i];
        i++;
    }
    if (i == n && s[n] != '\0') {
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
    s[n] = '\0';
    return true;
}

size_t tb_pack_hello(const tb_hello_t *msg, uint8_t *out) {
    if (!((int64_t)msg->board_kind <= 3
          && tb_put_str(out + 7, msg->firmware_version, 16))) {
        return 0;
    }
    tb_put(out + 0, (uint64_t)msg->protocol_version, 1);
    tb_put(out + 1, (uint64_t)msg->spec_hash, 4);
    tb_put(out + 5, (uint64_t)msg->board_kind, 1);
    tb_put(out + 6, (uint64_t)msg->board_id, 1);
    tb_put(out + 23, (uint64_t)msg->uptime, 4);
    return 27;
}

bool tb_unpack_hello(const uint8_t *in, size_t len, tb_hello_t *msg) {
    if (len != TB_HELLO_SIZE) {
        return false;
    }
    msg->protocol_version = (uint8_t)tb_get(in + 0, 1);
    msg->spec_hash = (uint32_t)tb_get(in + 1, 4);
    msg->board_kind = (uint8_t)tb_get(in + 5, 1);
    msg->board_id = (uint8_t)tb_get(in + 6, 1);
    if (!tb_get_str(in + 7, msg->firmware_version, 16)) {
        return false;
    }
    msg->uptime = (uint32_t)tb_get(in + 23, 4);
    return (int64_t)msg->board_kind <= 3;
}

size_t tb_pack_heartbeat(const tb_heartbeat_t *msg, uint8_t *out) {
    tb_put(out + 0, (uint64_t)msg->sender_time, 8);
    tb_put(out + 8, (uint64_t)msg->echo_time, 8);
    return 16;
}

bool tb_unpack_heartbeat(const uint8_t *in, size_t len, tb_heartbeat_t *msg) {
    if (len != TB_HEARTBEAT_SIZE) {
        return false;
    }
    msg->sender_time = (uint64_t)tb_get(in + 0, 8);
    msg->echo_time = (uint64_t)tb_get(in + 8, 8);
    return true;
}

size_t tb_pack_motor_targets(const tb_motor_targets_t *msg, uint8_t *out) {
    if (!((int64_t)msg->track_mode[0] <= 2
          && (int64_t)msg->track_mode[1] <= 2
          && (int64_t)msg->track_velocity[0] >= -5000LL
          && (int64_t)msg->track_velocity[0] <= 5000LL
          && (int64_t)msg->track_velocity[1] >= -5000LL
          && (int64_t)msg->track_velocity[1] <= 5000LL
          && (int64_t)msg->flipper_mode[0] <= 2
          && (int64_t)msg->flipper_mode[1] <= 2
          && (int64_t)msg->flipper_mode[2] <= 2
          && (int64_t)msg->flipper_mode[3] <= 2
          && (int64_t)msg->flipper_target[0] >= -3200LL
          && (int64_t)msg->flipper_target[0] <= 3200LL
          && (int64_t)msg->flipper_target[1] >= -3200LL
          && (int64_t)msg->flipper_target[1] <= 3200LL
          && (int64_t)msg->flipper_target[2] >= -3200LL
          && (int64_t)msg->flipper_target[2] <= 3200LL
          && (int64_t)msg->flipper_target[3] >= -3200LL
          && (int64_t)msg->flipper_target[3] <= 3200LL)) {
        return 0;
    }
    tb_put(out + 0, (uint64_t)msg->track_mode[0], 1);
    tb_put(out + 1, (uint64_t)msg->track_mode[1], 1);
    tb_put(out + 2, (uint64_t)msg->track_velocity[0], 2);
    tb_put(out + 4, (uint64_t)msg->track_velocity[1], 2);
    tb_put(out + 6, (uint64_t)msg->flipper_mode[0], 1);
    tb_put(out + 7, (uint64_t)msg->flipper_mode[1], 1);
    tb_put(out + 8, (uint64_t)msg->flipper_mode[2], 1);
    tb_put(out + 9, (uint64_t)msg->flipper_mode[3], 1);
    tb_put(out + 10, (uint64_t)msg->flipper_target[0], 2);
    tb_put(out + 12, (uint64_t)msg->flipper_target[1], 2);
    tb_put(out + 14, (uint64_t)msg->flipper_target[2], 2);
    tb_put(out + 16, (uint64_t)msg->flipper_target[3], 2);
    return 18;
}

bool tb_unpack_motor_targets(const uint8_t *in, size_t len, tb_motor_targets_t *msg) {
    if (len != TB_MOTOR_TARGETS_SIZE) {
        return false;
    }
    msg->track_mode[0] = (uint8_t)tb_get(in + 0, 1);
    msg->track_mode[1] = (uint8_t)tb_get(in + 1, 1);
    msg->track_velocity[0] = (int16_t)tb_get_signed(in + 2, 2);
    msg->track_velocity[1] = (int16_t)tb_get_signed(in + 4, 2);
    msg->flipper_mode[0] = (uint8_t)tb_get(in + 6, 1);
    msg->flipper_mode[1] = (uint8_t)tb_get(in + 7, 1);
    msg->flipper_mode[2] = (uint8_t)tb_get(in + 8, 1);
    msg->flipper_mode[3] = (uint8_t)tb_get(in + 9, 1);
    msg->flipper_target[0] = (int16_t)tb_get_signed(in + 10, 2);
    msg->flipper_target[1] = (int16_t)tb_get_signed(in + 12, 2);
    msg->flipper_target[2] = (int16_t)tb_get_signed(in + 14, 2);
    msg->flipper_target[3] = (int16_t)tb_get_signed(in + 16, 2);
    return (int64_t)msg->track_mode[0] <= 2
        && (int64_t)msg->track_mode[1] <= 2
        && (int64_t)msg->track_velocity[0] >= -5000LL
        && (int64_t)msg->track_velocity[0] <= 5000LL
        && (int64_t)msg->track_velocity[1] >= -5000LL
        && (int64_t)msg->track_velocity[1] <= 5000LL
        && (int64_t)msg->flipper_mode[0] <= 2
        && (int64_t)msg->flipper_mode[1] <= 2
        && (int64_t)msg->flipper_mode[2] <= 2
        && (int64_t)msg->flipper_mode[3] <= 2
        && (int64_t)msg->flipper_target[0] >= -3200LL
        && (int64_t)msg->flipper_target[0] <= 3200LL
        && (int64_t)msg->flipper_target[1] >= -3200LL
        && (int64_t)msg->flipper_target[1] <= 3200LL
        && (int64_t)msg->flipper_target[2] >= -3200LL
        && (int64_t)msg->flipper_target[2] <= 3200LL
        && (int64_t)msg->flipper_target[3] >= -3200LL
        && (int64_t)msg->flipper_target[3] <= 3200LL;
}

size_t tb_pack_estop(const tb_estop_t *msg, uint8_t *out) {
    if (!((int64_t)msg->source <= 2)) {
        return 0;
    }
    tb_put(out + 0, (uint64_t)msg->source, 1);
    return 1;
}

bool tb_unpack_estop(const uint8_t *in, size_t len, tb_estop_t *msg) {
    if (len != TB_ESTOP_SIZE) {
        return false;
    }
    msg->source = (uint8_t)tb_get(in + 0, 1);
    return (int64_t)msg->source <= 2;
}

size_t tb_pack_clear_estop(const tb_clear_estop_t *msg, uint8_t *out) {
    (void)msg;
    (void)out;
    return 0;
}

bool tb_unpack_clear_estop(const uint8_t *in, size_t len, tb_clear_estop_t *msg) {
    if (len != TB_CLEAR_ESTOP_SIZE) {
        return false;
    }
    (void)in;
    msg->unused_ = 0;
    return true;
}

size_t tb_pack_telemetry(const tb_telemetry_t *msg, uint8_t *out) {
    if (!((int64_t)msg->current[0] >= -32000LL
          && (int64_t)msg->current[0] <= 32000LL
          && (int64_t)msg->current[1] >= -32000LL
          && (int64_t)msg->current[1] <= 32000LL
          && (int64_t)msg->current[2] >= -32000LL
          && (int64_t)msg->current[2] <= 32000LL
          && (int64_t)msg->current[3] >= -32000LL
          && (int64_t)msg->current[3] <= 32000LL
          && (int64_t)msg->current[4] >= -32000LL
          && (int64_t)msg->current[4] <= 32000LL
          && (int64_t)msg->current[5] >= -32000LL
          && (int64_t)msg->current[5] <= 32000LL
          && (int64_t)msg->pitch >= -31416LL
          && (int64_t)msg->pitch <= 31416LL
          && (int64_t)msg->roll >= -31416LL
          && (int64_t)msg->roll <= 31416LL
          && (((uint64_t)msg->status) & ~(uint64_t)0x7ffULL) == 0)) {
        return 0;
    }
    tb_put(out + 0, (uint64_t)msg->board_time, 8);
    tb_put(out + 8, (uint64_t)msg->encoder[0], 4);
    tb_put(out + 12, (uint64_t)msg->encoder[1], 4);
    tb_put(out + 16, (uint64_t)msg->encoder[2], 4);
    tb_put(out + 20, (uint64_t)msg->encoder[3], 4);
    tb_put(out + 24, (uint64_t)msg->encoder[4], 4);
    tb_put(out + 28, (uint64_t)msg->encoder[5], 4);
    tb_put(out + 32, (uint64_t)msg->current[0], 2);
    tb_put(out + 34, (uint64_t)msg->current[1], 2);
    tb_put(out + 36, (uint64_t)msg->current[2], 2);
    tb_put(out + 38, (uint64_t)msg->current[3], 2);
    tb_put(out + 40, (uint64_t)msg->current[4], 2);
    tb_put(out + 42, (uint64_t)msg->current[5], 2);
    tb_put(out + 44, (uint64_t)msg->pitch, 2);
    tb_put(out + 46, (uint64_t)msg->roll, 2);
    tb_put(out + 48, (uint64_t)msg->range, 2);
    tb_put(out + 50, (uint64_t)msg->status, 2);
    return 52;
}

bool tb_unpack_telemetry(const uint8_t *in, size_t len, tb_telemetry_t *msg) {
    if (len != TB_TELEMETRY_SIZE) {
        return false;
    }
    msg->board_time = (uint64_t)tb_get(in + 0, 8);
    msg->encoder[0] = (int32_t)tb_get_signed(in + 8, 4);
    msg->encoder[1] = (int32_t)tb_get_signed(in + 12, 4);
    msg->encoder[2] = (int32_t)tb_get_signed(in + 16, 4);
    msg->encoder[3] = (int32_t)tb_get_signed(in + 20, 4);
    msg->encoder[4] = (int32_t)tb_get_signed(in + 24, 4);
    msg->encoder[5] = (int32_t)tb_get_signed(in + 28, 4);
    msg->current[0] = (int16_t)tb_get_signed(in + 32, 2);
    msg->current[1] = (int16_t)tb_get_signed(in + 34, 2);
    msg->current[2] = (int16_t)tb_get_signed(in + 36, 2);
    msg->current[3] = (int16_t)tb_get_signed(in + 38, 2);
    msg->current[4] = (int16_t)tb_get_signed(in + 40, 2);
    msg->current[5] = (int16_t)tb_get_signed(in + 42, 2);
    msg->pitch = (int16_t)tb_get_signed(in + 44, 2);
    msg->roll = (int16_t)tb_get_signed(in + 46, 2);
    msg->range = (uint16_t)tb_get(in + 48, 2);
    msg->status = (uint16_t)tb_get(in + 50, 2);
    return (int64_t)msg->current[0] >= -32000LL
        && (int64_t)msg->current[0] <= 32000LL
        && (int64_t)msg->current[1] >= -32000LL
        && (int64_t)msg->current[1] <= 32000LL
        && (int64_t)msg->current[2] >= -32000LL
        && (int64_t)msg->current[2] <= 32000LL
        && (int64_t)msg->current[3] >= -32000LL
        && (int64_t)msg->current[3] <= 32000LL
        && (int64_t)msg->current[4] >= -32000LL
        && (int64_t)msg->current[4] <= 32000LL
        && (int64_t)msg->current[5] >= -32000LL
        && (int64_t)msg->current[5] <= 32000LL
        && (int64_t)msg->pitch >= -31416LL
        && (int64_t)msg->pitch <= 31416LL
        && (int64_t)msg->roll >= -31416LL
        && (int64_t)msg->roll <= 31416LL
        && (((uint64_t)msg->status) & ~(uint64_t)0x7ffULL) == 0;
}

size_t tb_pack_set_param(const tb_set_param_t *msg, uint8_t *out) {
    if (!((int64_t)msg->param >= 1
          && (int64_t)msg->param <= 14
          && tb_f32_ok(msg->value))) {
        return 0;
    }
    tb_put(out + 0, (uint64_t)msg->param, 2);
    tb_put_f32(out + 2, msg->value);
    return 6;
}

bool tb_unpack_set_param(const uint8_t *in, size_t len, tb_set_param_t *msg) {
    if (len != TB_SET_PARAM_SIZE) {
        return false;
    }
    msg->param = (uint16_t)tb_get(in + 0, 2);
    msg->value = tb_get_f32(in + 2);
    return (int64_t)msg->param >= 1
        && (int64_t)msg->param <= 14
        && tb_f32_ok(msg->value);
}

size_t tb_pack_get_param(const tb_get_param_t *msg, uint8_t *out) {
    if (!((int64_t)msg->param >= 1
          && (int64_t)msg->param <= 14)) {
        return 0;
    }
    tb_put(out + 0, (uint64_t)msg->param, 2);
    return 2;
}

bool tb_unpack_get_param(const uint8_t *in, size_t len, tb_get_param_t *msg) {
    if (len != TB_GET_PARAM_SIZE) {
        return false;
    }
    msg->param = (uint16_t)tb_get(in + 0, 2);
    return (int64_t)msg->param >= 1
        && (int64_t)msg->param <= 14;
}

size_t tb_pack_param_value(const tb_param_value_t *msg, uint8_t *out) {
    if (!((int64_t)msg->param >= 1
          && (int64_t)msg->param <= 14
          && tb_f32_ok(msg->value))) {
        return 0;
    }
    tb_put(out + 0, (uint64_t)msg->param, 2);
    tb_put_f32(out + 2, msg->value);
    return 6;
}

bool tb_unpack_param_value(const uint8_t *in, size_t len, tb_param_value_t *msg) {
    if (len != TB_PARAM_VALUE_SIZE) {
        return false;
    }
    msg->param = (uint16_t)tb_get(in + 0, 2);
    msg->value = tb_get_f32(in + 2);
    return (int64_t)msg->param >= 1
        && (int64_t)msg->param <= 14
        && tb_f32_ok(msg->value);
}

size_t tb_pack_ack(const tb_ack_t *msg, uint8_t *out) {
    if (!((((uint64_t)msg->flags) & ~(uint64_t)0xfULL) == 0)) {
        return 0;
    }
    tb_put(out + 0, (uint64_t)msg->acked_id, 1);
    tb_put(out + 1, (uint64_t)msg->acked_seq, 2);
    tb_put(out + 3, (uint64_t)msg->flags, 1);
    return 4;
}

bool tb_unpack_ack(const uint8_t *in, size_t len, tb_ack_t *msg) {
    if (len != TB_ACK_SIZE) {
        return false;
    }
    msg->acked_id = (uint8_t)tb_get(in + 0, 1);
    msg->acked_seq = (uint16_t)tb_get(in + 1, 2);
    msg->flags = (uint8_t)tb_get(in + 3, 1);
    return (((uint64_t)msg->flags) & ~(uint64_t)0xfULL) == 0;
}

size_t tb_pack_nack(const tb_nack_t *msg, uint8_t *out) {
    if (!((int64_t)msg->code >= 1
          && (int64_t)msg->code <= 9)) {
        return 0;
    }
    tb_put(out + 0, (uint64_t)msg->acked_id, 1);
    tb_put(out + 1, (uint64_t)msg->acked_seq, 2);
    tb_put(out + 3, (uint64_t)msg->code, 1);
    return 4;
}

bool tb_unpack_nack(const uint8_t *in, size_t len, tb_nack_t *msg) {
    if (len != TB_NACK_SIZE) {
        return false;
    }
    msg->acked_id = (uint8_t)tb_get(in + 0, 1);
    msg->acked_seq = (uint16_t)tb_get(in + 1, 2);
    msg->code = (uint8_t)tb_get(in + 3, 1);
    return (int64_t)msg->code >= 1
        && (int64_t)msg->code <= 9;
}

size_t tb_pack_fault(const tb_fault_t *msg, uint8_t *out) {
    if (!((int64_t)msg->code >= 1
          && (int64_t)msg->code <= 10)) {
        return 0;
    }
    tb_put(out + 0, (uint64_t)msg->code, 2);
    tb_put(out + 2, (uint64_t)msg->source, 1);
    tb_put(out + 3, (uint64_t)msg->detail, 4);
    tb_put(out + 7, (uint64_t)msg->board_time, 8);
    return 15;
}

bool tb_unpack_fault(const uint8_t *in, size_t len, tb_fault_t *msg) {
    if (len != TB_FAULT_SIZE) {
        return false;
    }
    msg->code = (uint16_t)tb_get(in + 0, 2);
    msg->source = (uint8_t)tb_get(in + 2, 1);
    msg->detail = (int32_t)tb_get_signed(in + 3, 4);
    msg->board_time = (uint64_t)tb_get(in + 7, 8);
    return (int64_t)msg->code >= 1
        && (int64_t)msg->code <= 10;
}

size_t tb_pack_log(const tb_log_t *msg, uint8_t *out) {
    if (!((int64_t)msg->level <= 3
          && tb_put_str(out + 1, msg->text, 96))) {
        return 0;
    }
    tb_put(out + 0, (uint64_t)msg->level, 1);
    return 97;
}

bool tb_unpack_log(const uint8_t *in, size_t len, tb_log_t *msg) {
    if (len != TB_LOG_SIZE) {
        return false;
    }
    msg->level = (uint8_t)tb_get(in + 0, 1);
    if (!tb_get_str(in + 1, msg->text, 96)) {
        return false;
    }
    return (int64_t)msg->level <= 3;
}

size_t tb_pack_slave_targets(const tb_slave_targets_t *msg, uint8_t *out) {
    if (!((int64_t)msg->mode[0] <= 2
          && (int64_t)msg->mode[1] <= 2
          && (int64_t)msg->target[0] >= -5000LL
          && (int64_t)msg->target[0] <= 5000LL
          && (int64_t)msg->target[1] >= -5000LL
          && (int64_t)msg->target[1] <= 5000LL)) {
        return 0;
    }
    tb_put(out + 0, (uint64_t)msg->mode[0], 1);
    tb_put(out + 1, (uint64_t)msg->mode[1], 1);
    tb_put(out + 2, (uint64_t)msg->target[0], 2);
    tb_put(out + 4, (uint64_t)msg->target[1], 2);
    tb_put(out + 6, (uint64_t)msg->counter, 1);
    return 7;
}

bool tb_unpack_slave_targets(const uint8_t *in, size_t len, tb_slave_targets_t *msg) {
    if (len != TB_SLAVE_TARGETS_SIZE) {
        return false;
    }
    msg->mode[0] = (uint8_t)tb_get(in + 0, 1);
    msg->mode[1] = (uint8_t)tb_get(in + 1, 1);
    msg->target[0] = (int16_t)tb_get_signed(in + 2, 2);
    msg->target[1] = (int16_t)tb_get_signed(in + 4, 2);
    msg->counter = (uint8_t)tb_get(in + 6, 1);
    return (int64_t)msg->mode[0] <= 2
        && (int64_t)msg->mode[1] <= 2
        && (int64_t)msg->target[0] >= -5000LL
        && (int64_t)msg->target[0] <= 5000LL
        && (int64_t)msg->target[1] >= -5000LL
        && (int64_t)msg->target[1] <= 5000LL;
}

size_t tb_pack_slave_encoders(const tb_slave_encoders_t *msg, uint8_t *out) {
    if (!((int64_t)msg->encoder[0] >= -8388608LL
          && (int64_t)msg->encoder[0] <= 8388607LL
          && (int64_t)msg->encoder[1] >= -8388608LL
          && (int64_t)msg->encoder[1] <= 8388607LL
          && (int64_t)msg->state <= 4)) {
        return 0;
    }
    tb_put(out + 0, (uint64_t)msg->encoder[0], 3);
    tb_put(out + 3, (uint64_t)msg->encoder[1], 3);
    tb_put(out + 6, (uint64_t)msg->state, 1);
    tb_put(out + 7, (uint64_t)msg->counter, 1);
    return 8;
}

bool tb_unpack_slave_encoders(const uint8_t *in, size_t len, tb_slave_encoders_t *msg) {
    if (len != TB_SLAVE_ENCODERS_SIZE) {
        return false;
    }
    msg->encoder[0] = (int32_t)tb_get_signed(in + 0, 3);
    msg->encoder[1] = (int32_t)tb_get_signed(in + 3, 3);
    msg->state = (uint8_t)tb_get(in + 6, 1);
    msg->counter = (uint8_t)tb_get(in + 7, 1);
    return (int64_t)msg->encoder[0] >= -8388608LL
        && (int64_t)msg->encoder[0] <= 8388607LL
        && (int64_t)msg->encoder[1] >= -8388608LL
        && (int64_t)msg->encoder[1] <= 8388607LL
        && (int64_t)msg->state <= 4;
}

size_t tb_pack_slave_currents(const tb_slave_currents_t *msg, uint8_t *out) {
    if (!((int64_t)msg->current[0] >= -32000LL
          && (int64_t)msg->current[0] <= 32000LL
          && (int64_t)msg->current[1] >= -32000LL
          && (int64_t)msg->current[1] <= 32000LL)) {
        return 0;
    }
    tb_put(out + 0, (uint64_t)msg->current[0], 2);
    tb_put(out + 2, (uint64_t)msg->current[1], 2);
    tb_put(out + 4, (uint64_t)msg->supply, 2);
    tb_put(out + 6, (uint64_t)msg->counter, 1);
    return 7;
}

bool tb_unpack_slave_currents(const uint8_t *in, size_t len, tb_slave_currents_t *msg) {
    if (len != TB_SLAVE_CURRENTS_SIZE) {
        return false;
    }
    msg->current[0] = (int16_t)tb_get_signed(in + 0, 2);
    msg->current[1] = (int16_t)tb_get_signed(in + 2, 2);
    msg->supply = (uint16_t)tb_get(in + 4, 2);
    msg->counter = (uint8_t)tb_get(in + 6, 1);
    return (int64_t)msg->current[0] >= -32000LL
        && (int64_t)msg->current[0] <= 32000LL
        && (int64_t)msg->current[1] >= -32000LL
        && (int64_t)msg->current[1] <= 32000LL;
}

size_t tb_pack_slave_status(const tb_slave_status_t *msg, uint8_t *out) {
    if (!((int64_t)msg->state <= 4
          && (((uint64_t)msg->faults) & ~(uint64_t)0xfULL) == 0
          && (int64_t)msg->uptime <= 16777215LL)) {
        return 0;
    }
    tb_put(out + 0, (uint64_t)msg->state, 1);
    tb_put(out + 1, (uint64_t)msg->faults, 1);
    tb_put(out + 2, (uint64_t)msg->uptime, 3);
    tb_put(out + 5, (uint64_t)msg->spec_hash16, 2);
    tb_put(out + 7, (uint64_t)msg->counter, 1);
    return 8;
}

bool tb_unpack_slave_status(const uint8_t *in, size_t len, tb_slave_status_t *msg) {
    if (len != TB_SLAVE_STATUS_SIZE) {
        return false;
    }
    msg->state = (uint8_t)tb_get(in + 0, 1);
    msg->faults = (uint8_t)tb_get(in + 1, 1);
    msg->uptime = (uint32_t)tb_get(in + 2, 3);
    msg->spec_hash16 = (uint16_t)tb_get(in + 5, 2);
    msg->counter = (uint8_t)tb_get(in + 7, 1);
    return (int64_t)msg->state <= 4
        && (((uint64_t)msg->faults) & ~(uint64_t)0xfULL) == 0
        && (int64_t)msg->uptime <= 16777215LL;
}

size_t tb_pack_slave_param_set(const tb_slave_param_set_t *msg, uint8_t *out) {
    if (!((int64_t)msg->param >= 1
          && (int64_t)msg->param <= 14
          && tb_f32_ok(msg->value))) {
        return 0;
    }
    tb_put(out + 0, (uint64_t)msg->param, 1);
    tb_put_f32(out + 1, msg->value);
    tb_put(out + 5, (uint64_t)msg->get_only, 1);
    tb_put(out + 6, (uint64_t)msg->counter, 1);
    return 7;
}

bool tb_unpack_slave_param_set(const uint8_t *in, size_t len, tb_slave_param_set_t *msg) {
    if (len != TB_SLAVE_PARAM_SET_SIZE) {
        return false;
    }
    msg->param = (uint8_t)tb_get(in + 0, 1);
    msg->value = tb_get_f32(in + 1);
    msg->get_only = (uint8_t)tb_get(in + 5, 1);
    msg->counter = (uint8_t)tb_get(in + 6, 1);
    return (int64_t)msg->param >= 1
        && (int64_t)msg->param <= 14
        && tb_f32_ok(msg->value);
}

size_t tb_pack_slave_param_value(const tb_slave_param_value_t *msg, uint8_t *out) {
    if (!((int64_t)msg->param >= 1
          && (int64_t)msg->param <= 14
          && tb_f32_ok(msg->value))) {
        return 0;
    }
    tb_put(out + 0, (uint64_t)msg->param, 1);
    tb_put_f32(out + 1, msg->value);
    tb_put(out + 5, (uint64_t)msg->ok, 1);
    tb_put(out + 6, (uint64_t)msg->counter, 1);
    return 7;
}

bool tb_unpack_slave_param_value(const uint8_t *in, size_t len, tb_slave_param_value_t *msg) {
    if (len != TB_SLAVE_PARAM_VALUE_SIZE) {
        return false;
    }
    msg->param = (uint8_t)tb_get(in + 0, 1);
    msg->value = tb_get_f32(in + 1);
    msg->ok = (uint8_t)tb_get(in + 5, 1);
    msg->counter = (uint8_t)tb_get(in + 6, 1);
    return (int64_t)msg->param >= 1
        && (int64_t)msg->param <= 14
        && tb_f32_ok(msg->value);
}

size_t tb_cobs_encode(const uint8_t *in, size_t len, uint8_t *out) {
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

size_t tb_encode_hello(const tb_hello_t *msg, uint16_t seq, uint8_t *out, size_t cap) {
    uint8_t payload[TB_HELLO_SIZE + 1] = {0};
    if (tb_pack_hello(msg, payload) != TB_HELLO_SIZE) {
        return 0;
    }
    return tb_encode_frame(TB_MSG_HELLO, seq, payload, TB_HELLO_SIZE, out, cap);
}

size_t tb_encode_heartbeat(const tb_heartbeat_t *msg, uint16_t seq, uint8_t *out, size_t cap) {
    uint8_t payload[TB_HEARTBEAT_SIZE + 1] = {0};
    if (tb_pack_heartbeat(msg, payload) != TB_HEARTBEAT_SIZE) {
        return 0;
    }
    return tb_encode_frame(TB_MSG_HEARTBEAT, seq, payload, TB_HEARTBEAT_SIZE, out, cap);
}

size_t tb_encode_motor_targets(const tb_motor_targets_t *msg, uint16_t seq, uint8_t *out, size_t cap) {
    uint8_t payload[TB_MOTOR_TARGETS_SIZE + 1] = {0};
    if (tb_pack_motor_targets(msg, payload) != TB_MOTOR_TARGETS_SIZE) {
        return 0;
    }
    return tb_encode_frame(TB_MSG_MOTOR_TARGETS, seq, payload, TB_MOTOR_TARGETS_SIZE, out, cap);
}

size_t tb_encode_estop(const tb_estop_t *msg, uint16_t seq, uint8_t *out, size_t cap) {
    uint8_t payload[TB_ESTOP_SIZE + 1] = {0};
    if (tb_pack_estop(msg, payload) != TB_ESTOP_SIZE) {
        return 0;
    }
    return tb_encode_frame(TB_MSG_ESTOP, seq, payload, TB_ESTOP_SIZE, out, cap);
}

size_t tb_encode_clear_estop(const tb_clear_estop_t *msg, uint16_t seq, uint8_t *out, size_t cap) {
    uint8_t payload[TB_CLEAR_ESTOP_SIZE + 1] = {0};
    if (tb_pack_clear_estop(msg, payload) != TB_CLEAR_ESTOP_SIZE) {
        return 0;
    }
    return tb_encode_frame(TB_MSG_CLEAR_ESTOP, seq, payload, TB_CLEAR_ESTOP_SIZE, out, cap);
}

size_t tb_encode_telemetry(const tb_telemetry_t *msg, uint16_t seq, uint8_t *out, size_t cap) {
    uint8_t payload[TB_TELEMETRY_SIZE + 1] = {0};
    if (tb_pack_telemetry(msg, payload) != TB_TELEMETRY_SIZE) {
        return 0;
    }
    return tb_encode_frame(TB_MSG_TELEMETRY, seq, payload, TB_TELEMETRY_SIZE, out, cap);
}

size_t tb_encode_set_param(const tb_set_param_t *msg, uint16_t seq, uint8_t *out, size_t cap) {
    uint8_t payload[TB_SET_PARAM_SIZE + 1] = {0};
    if (tb_pack_set_param(msg, payload) != TB_SET_PARAM_SIZE) {
        return 0;
    }
    return tb_encode_frame(TB_MSG_SET_PARAM, seq, payload, TB_SET_PARAM_SIZE, out, cap);
}

size_t tb_encode_get_param(const tb_get_param_t *msg, uint16_t seq, uint8_t *out, size_t cap) {
    uint8_t payload[TB_GET_PARAM_SIZE + 1] = {0};
    if (tb_pack_get_param(msg, payload) != TB_GET_PARAM_SIZE) {
        return 0;
    }
    return tb_encode_frame(TB_MSG_GET_PARAM, seq, payload, TB_GET_PARAM_SIZE, out, cap);
}

size_t tb_encode_param_value(const tb_param_value_t *msg, uint16_t seq, uint8_t *out, size_t cap) {
    uint8_t payload[TB_PARAM_VALUE_SIZE + 1] = {0};
    if (tb_pack_param_value(msg, payload) != TB_PARAM_VALUE_SIZE) {
        return 0;
    }
    return tb_encode_frame(TB_MSG_PARAM_VALUE, seq, payload, TB_PARAM_VALUE_SIZE, out, cap);
}

size_t tb_encode_ack(const tb_ack_t *msg, uint16_t seq, uint8_t *out, size_t cap) {
    uint8_t payload[TB_ACK_SIZE + 1] = {0};
    if (tb_pack_ack(msg, payload) != TB_ACK_SIZE) {
        return 0;
    }
    return tb_encode_frame(TB_MSG_ACK, seq, payload, TB_ACK_SIZE, out, cap);
}

size_t tb_encode_nack(const tb_nack_t *msg, uint16_t seq, uint8_t *out, size_t cap) {
    uint8_t payload[TB_NACK_SIZE + 1] = {0};
    if (tb_pack_nack(msg, payload) != TB_NACK_SIZE) {
        return 0;
    }
    return tb_encode_frame(TB_MSG_NACK, seq, payload, TB_NACK_SIZE, out, cap);
}

size_t tb_encode_fault(const tb_fault_t *msg, uint16_t seq, uint8_t *out, size_t cap) {
    uint8_t payload[TB_FAULT_SIZE + 1] = {0};
    if (tb_pack_fault(msg, payload) != TB_FAULT_SIZE) {
        return 0;
    }
    return tb_encode_frame(TB_MSG_FAULT, seq, payload, TB_FAULT_SIZE, out, cap);
}

size_t tb_encode_log(const tb_log_t *msg, uint16_t seq, uint8_t *out, size_t cap) {
    uint8_t payload[TB_LOG_SIZE + 1] = {0};
    if (tb_pack_log(msg, payload) != TB_LOG_SIZE) {
        return 0;
    }
    return tb_encode_frame(TB_MSG_LOG, seq, payload, TB_LOG_SIZE, out, cap);
}

size_t tb_encode(uint8_t msg_id, const void *msg, uint16_t seq, uint8_t *out, size_t cap) {
    switch (msg_id) {
    case TB_MSG_HELLO:
        return tb_encode_hello((const tb_hello_t *)msg, seq, out, cap);
    case TB_MSG_HEARTBEAT:
        return tb_encode_heartbeat((const tb_heartbeat_t *)msg, seq, out, cap);
    case TB_MSG_MOTOR_TARGETS:
        return tb_encode_motor_targets((const tb_motor_targets_t *)msg, seq, out, cap);
    case TB_MSG_ESTOP:
        return tb_encode_estop((const tb_estop_t *)msg, seq, out, cap);
    case TB_MSG_CLEAR_ESTOP:
        return tb_encode_clear_estop((const tb_clear_estop_t *)msg, seq, out, cap);
    case TB_MSG_TELEMETRY:
        return tb_encode_telemetry((const tb_telemetry_t *)msg, seq, out, cap);
    case TB_MSG_SET_PARAM:
        return tb_encode_set_param((const tb_set_param_t *)msg, seq, out, cap);
    case TB_MSG_GET_PARAM:
        return tb_encode_get_param((const tb_get_param_t *)msg, seq, out, cap);
    case TB_MSG_PARAM_VALUE:
        return tb_encode_param_value((const tb_param_value_t *)msg, seq, out, cap);
    case TB_MSG_ACK:
        return tb_encode_ack((const tb_ack_t *)msg, seq, out, cap);
    case TB_MSG_NACK:
        return tb_encode_nack((const tb_nack_t *)msg, seq, out, cap);
    case TB_MSG_FAULT:
        return tb_encode_fault((const tb_fault_t *)msg, seq, out, cap);
    case TB_MSG_LOG:
        return tb_encode_log((const tb_log_t *)msg, seq, out, cap);
    default:
        return 0;
    }
}

bool tb_unpack(uint8_t msg_id, const uint8_t *payload, size_t len, tb_message_t *msg) {
    switch (msg_id) {
    case TB_MSG_HELLO:
        return tb_unpack_hello(payload, len, &msg->hello);
    case TB_MSG_HEARTBEAT:
        return tb_unpack_heartbeat(payload, len, &msg->heartbeat);
    case TB_MSG_MOTOR_TARGETS:
        return tb_unpack_motor_targets(payload, len, &msg->motor_targets);
    case TB_MSG_ESTOP:
        return tb_unpack_estop(payload, len, &msg->estop);
    case TB_MSG_CLEAR_ESTOP:
        return tb_unpack_clear_estop(payload, len, &msg->clear_estop);
    case TB_MSG_TELEMETRY:
        return tb_unpack_telemetry(payload, len, &msg->telemetry);
    case TB_MSG_SET_PARAM:
        return tb_unpack_set_param(payload, len, &msg->set_param);
    case TB_MSG_GET_PARAM:
        return tb_unpack_get_param(payload, len, &msg->get_param);
    case TB_MSG_PARAM_VALUE:
        return tb_unpack_param_value(payload, len, &msg->param_value);
    case TB_MSG_ACK:
        return tb_unpack_ack(payload, len, &msg->ack);
    case TB_MSG_NACK:
        return tb_unpack_nack(payload, len, &msg->nack);
    case TB_MSG_FAULT:
        return tb_unpack_fault(payload, len, &msg->fault);
    case TB_MSG_LOG:
        return tb_unpack_log(payload, len, &msg->log);
    default:
        return false;
    }
}

static int tb_payload_size(uint8_t msg_id) {
    switch (msg_id) {
    case TB_MSG_HELLO:
        return TB_HELLO_SIZE;
    case TB_MSG_HEARTBEAT:
        return TB_HEARTBEAT_SIZE;
    case TB_MSG_MOTOR_TARGETS:
        return TB_MOTOR_TARGETS_SIZE;
    case TB_MSG_ESTOP:
        return TB_ESTOP_SIZE;
    case TB_MSG_CLEAR_ESTOP:
        return TB_CLEAR_ESTOP_SIZE;
    case TB_MSG_TELEMETRY:
        return TB_TELEMETRY_SIZE;
    case TB_MSG_SET_PARAM:
        return TB_SET_PARAM_SIZE;
    case TB_MSG_GET_PARAM:
        return TB_GET_PARAM_SIZE;
    case TB_MSG_PARAM_VALUE:
        return TB_PARAM_VALUE_SIZE;
    case TB_MSG_ACK:
        return TB_ACK_SIZE;
    case TB_MSG_NACK:
        return TB_NACK_SIZE;
    case TB_MSG_FAULT:
        return TB_FAULT_SIZE;
    case TB_MSG_LOG:
        return TB_LOG_SIZE;
    default:
        return -1;
    }
}

void tb_decoder_init(tb_decoder_t *d, uint32_t spec_hash) {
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

bool tb_can_valid_slave(uint8_t slave_id) {
    return slave_id == 1u || slave_id == 2u || slave_id == 3u;
}

bool tb_can_pack_slave_targets(const tb_slave_targets_t *msg, uint8_t slave_id, uint16_t *can_id, uint8_t data[8],
    uint8_t *dlc) {
    if (!tb_can_valid_slave(slave_id) || tb_pack_slave_targets(msg, data) != TB_SLAVE_TARGETS_SIZE) {
        return false;
    }
    *can_id = (uint16_t)(TB_CAN_SLAVE_TARGETS_BASE + slave_id);
    *dlc = TB_SLAVE_TARGETS_SIZE;
    return true;
}

bool tb_can_unpack_slave_targets(const uint8_t *data, uint8_t dlc, tb_slave_targets_t *msg) {
    return tb_unpack_slave_targets(data, dlc, msg);
}

bool tb_can_pack_slave_encoders(const tb_slave_encoders_t *msg, uint8_t slave_id, uint16_t *can_id, uint8_t data[8],
    uint8_t *dlc) {
    if (!tb_can_valid_slave(slave_id) || tb_pack_slave_encoders(msg, data) != TB_SLAVE_ENCODERS_SIZE) {
        return false;
    }
    *can_id = (uint16_t)(TB_CAN_SLAVE_ENCODERS_BASE + slave_id);
    *dlc = TB_SLAVE_ENCODERS_SIZE;
    return true;
}

bool tb_can_unpack_slave_encoders(const uint8_t *data, uint8_t dlc, tb_slave_encoders_t *msg) {
    return tb_unpack_slave_encoders(data, dlc, msg);
}

bool tb_can_pack_slave_currents(const tb_slave_currents_t *msg, uint8_t slave_id, uint16_t *can_id, uint8_t data[8],
    uint8_t *dlc) {
    if (!tb_can_valid_slave(slave_id) || tb_pack_slave_currents(msg, data) != TB_SLAVE_CURRENTS_SIZE) {
        return false;
    }
    *can_id = (uint16_t)(TB_CAN_SLAVE_CURRENTS_BASE + slave_id);
    *dlc = TB_SLAVE_CURRENTS_SIZE;
    return true;
}

bool tb_can_unpack_slave_currents(const uint8_t *data, uint8_t dlc, tb_slave_currents_t *msg) {
    return tb_unpack_slave_currents(data, dlc, msg);
}

bool tb_can_pack_slave_status(const tb_slave_status_t *msg, uint8_t slave_id, uint16_t *can_id, uint8_t data[8],
    uint8_t *dlc) {
    if (!tb_can_valid_slave(slave_id) || tb_pack_slave_status(msg, data) != TB_SLAVE_STATUS_SIZE) {
        return false;
    }
    *can_id = (uint16_t)(TB_CAN_SLAVE_STATUS_BASE + slave_id);
    *dlc = TB_SLAVE_STATUS_SIZE;
    return true;
}

bool tb_can_unpack_slave_status(const uint8_t *data, uint8_t dlc, tb_slave_status_t *msg) {
    return tb_unpack_slave_status(data, dlc, msg);
}

bool tb_can_pack_slave_param_set(const tb_slave_param_set_t *msg, uint8_t slave_id, uint16_t *can_id, uint8_t data[8],
    uint8_t *dlc) {
    if (!tb_can_valid_slave(slave_id) || tb_pack_slave_param_set(msg, data) != TB_SLAVE_PARAM_SET_SIZE) {
        return false;
    }
    *can_id = (uint16_t)(TB_CAN_SLAVE_PARAM_SET_BASE + slave_id);
    *dlc = TB_SLAVE_PARAM_SET_SIZE;
    return true;
}

bool tb_can_unpack_slave_param_set(const uint8_t *data, uint8_t dlc, tb_slave_param_set_t *msg) {
    return tb_unpack_slave_param_set(data, dlc, msg);
}

bool tb_can_pack_slave_param_value(const tb_slave_param_value_t *msg, uint8_t slave_id, uint16_t *can_id, uint8_t data[8],
    uint8_t *dlc) {
    if (!tb_can_valid_slave(slave_id) || tb_pack_slave_param_value(msg, data) != TB_SLAVE_PARAM_VALUE_SIZE) {
        return false;
    }
    *can_id = (uint16_t)(TB_CAN_SLAVE_PARAM_VALUE_BASE + slave_id);
    *dlc = TB_SLAVE_PARAM_VALUE_SIZE;
    return true;
}

bool tb_can_unpack_slave_param_value(const uint8_t *data, uint8_t dlc, tb_slave_param_value_t *msg) {
    return tb_unpack_slave_param_value(data, dlc, msg);
}

bool tb_can_encode(uint16_t base_id, const void *msg, uint8_t slave_id, uint16_t *can_id, uint8_t data[8],
                   uint8_t *dlc) {
    switch (base_id) {
    case TB_CAN_SLAVE_TARGETS_BASE:
        return tb_can_pack_slave_targets((const tb_slave_targets_t *)msg, slave_id, can_id, data, dlc);
    case TB_CAN_SLAVE_ENCODERS_BASE:
        return tb_can_pack_slave_encoders((const tb_slave_encoders_t *)msg, slave_id, can_id, data, dlc);
    case TB_CAN_SLAVE_CURRENTS_BASE:
        return tb_can_pack_slave_currents((const tb_slave_currents_t *)msg, slave_id, can_id, data, dlc);
    case TB_CAN_SLAVE_STATUS_BASE:
        return tb_can_pack_slave_status((const tb_slave_status_t *)msg, slave_id, can_id, data, dlc);
    case TB_CAN_SLAVE_PARAM_SET_BASE:
        return tb_can_pack_slave_param_set((const tb_slave_param_set_t *)msg, slave_id, can_id, data, dlc);
    case TB_CAN_SLAVE_PARAM_VALUE_BASE:
        return tb_can_pack_slave_param_value((const tb_slave_param_value_t *)msg, slave_id, can_id, data, dlc);
    default:
        return false;
    }
}

bool tb_can_decode(uint16_t can_id, const uint8_t *data, uint8_t dlc, uint16_t *base_id, uint8_t *slave_id,
                   tb_message_t *msg) {
    uint16_t base = (uint16_t)(can_id & ~(uint16_t)(TB_CAN_ID_SPACING - 1u));
    uint8_t slave = (uint8_t)(can_id & (TB_CAN_ID_SPACING - 1u));
    if (!tb_can_valid_slave(slave)) {
        return false;
    }
    *base_id = base;
    *slave_id = slave;
    switch (base) {
    case TB_CAN_SLAVE_TARGETS_BASE:
        return tb_can_unpack_slave_targets(data, dlc, &msg->slave_targets);
    case TB_CAN_SLAVE_ENCODERS_BASE:
        return tb_can_unpack_slave_encoders(data, dlc, &msg->slave_encoders);
    case TB_CAN_SLAVE_CURRENTS_BASE:
        return tb_can_unpack_slave_currents(data, dlc, &msg->slave_currents);
    case TB_CAN_SLAVE_STATUS_BASE:
        return tb_can_unpack_slave_status(data, dlc, &msg->slave_status);
    case TB_CAN_SLAVE_PARAM_SET_BASE:
        return tb_can_unpack_slave_param_set(data, dlc, &msg->slave_param_set);
    case TB_CAN_SLAVE_PARAM_VALUE_BASE:
        return tb_can_unpack_slave_param_value(data, dlc, &msg->slave_param_value);
    default:
        return false;
    }
}

#ifdef TB_PROTOCOL_REFLECTION
#include <stddef.h>
static const tb_field_info_t tb_fields_hello[] = {
    {"protocol_version", 1, 1, (uint16_t)offsetof(tb_hello_t, protocol_version)},
    {"spec_hash", 4, 1, (uint16_t)offsetof(tb_hello_t, spec_hash)},
    {"board_kind", 1, 1, (uint16_t)offsetof(tb_hello_t, board_kind)},
    {"board_id", 1, 1, (uint16_t)offsetof(tb_hello_t, board_id)},
    {"firmware_version", 13, 16, (uint16_t)offsetof(tb_hello_t, firmware_version)},
    {"uptime", 4, 1, (uint16_t)offsetof(tb_hello_t, uptime)},
};
static const tb_field_info_t tb_fields_heartbeat[] = {
    {"sender_time", 5, 1, (uint16_t)offsetof(tb_heartbeat_t, sender_time)},
    {"echo_time", 5, 1, (uint16_t)offsetof(tb_heartbeat_t, echo_time)},
};
static const tb_field_info_t tb_fields_motor_targets[] = {
    {"track_mode", 1, 2, (uint16_t)offsetof(tb_motor_targets_t, track_mode)},
    {"track_velocity", 7, 2, (uint16_t)offsetof(tb_motor_targets_t, track_velocity)},
    {"flipper_mode", 1, 4, (uint16_t)offsetof(tb_motor_targets_t, flipper_mode)},
    {"flipper_target", 7, 4, (uint16_t)offsetof(tb_motor_targets_t, flipper_target)},
};
static const tb_field_info_t tb_fields_estop[] = {
    {"source", 1, 1, (uint16_t)offsetof(tb_estop_t, source)},
};
static const tb_field_info_t tb_fields_telemetry[] = {
    {"board_time", 5, 1, (uint16_t)offsetof(tb_telemetry_t, board_time)},
    {"encoder", 9, 6, (uint16_t)offsetof(tb_telemetry_t, encoder)},
    {"current", 7, 6, (uint16_t)offsetof(tb_telemetry_t, current)},
    {"pitch", 7, 1, (uint16_t)offsetof(tb_telemetry_t, pitch)},
    {"roll", 7, 1, (uint16_t)offsetof(tb_telemetry_t, roll)},
    {"range", 2, 1, (uint16_t)offsetof(tb_telemetry_t, range)},
    {"status", 2, 1, (uint16_t)offsetof(tb_telemetry_t, status)},
};
static const tb_field_info_t tb_fields_set_param[] = {
    {"param", 2, 1, (uint16_t)offsetof(tb_set_param_t, param)},
    {"value", 11, 1, (uint16_t)offsetof(tb_set_param_t, value)},
};
static const tb_field_info_t tb_fields_get_param[] = {
    {"param", 2, 1, (uint16_t)offsetof(tb_get_param_t, param)},
};
static const tb_field_info_t tb_fields_param_value[] = {
    {"param", 2, 1, (uint16_t)offsetof(tb_param_value_t, param)},
    {"value", 11, 1, (uint16_t)offsetof(tb_param_value_t, value)},
};
static const tb_field_info_t tb_fields_ack[] = {
    {"acked_id", 1, 1, (uint16_t)offsetof(tb_ack_t, acked_id)},
    {"acked_seq", 2, 1, (uint16_t)offsetof(tb_ack_t, acked_seq)},
    {"flags", 1, 1, (uint16_t)offsetof(tb_ack_t, flags)},
};
static const tb_field_info_t tb_fields_nack[] = {
    {"acked_id", 1, 1, (uint16_t)offsetof(tb_nack_t, acked_id)},
    {"acked_seq", 2, 1, (uint16_t)offsetof(tb_nack_t, acked_seq)},
    {"code", 1, 1, (uint16_t)offsetof(tb_nack_t, code)},
};
static const tb_field_info_t tb_fields_fault[] = {
    {"code", 2, 1, (uint16_t)offsetof(tb_fault_t, code)},
    {"source", 1, 1, (uint16_t)offsetof(tb_fault_t, source)},
    {"detail", 9, 1, (uint16_t)offsetof(tb_fault_t, detail)},
    {"board_time", 5, 1, (uint16_t)offsetof(tb_fault_t, board_time)},
};
static const tb_field_info_t tb_fields_log[] = {
    {"level", 1, 1, (uint16_t)offsetof(tb_log_t, level)},
    {"text", 13, 96, (uint16_t)offsetof(tb_log_t, text)},
};
static const tb_field_info_t tb_fields_slave_targets[] = {
    {"mode", 1, 2, (uint16_t)offsetof(tb_slave_targets_t, mode)},
    {"target", 7, 2, (uint16_t)offsetof(tb_slave_targets_t, target)},
    {"counter", 1, 1, (uint16_t)offsetof(tb_slave_targets_t, counter)},
};
static const tb_field_info_t tb_fields_slave_encoders[] = {
    {"encoder", 8, 2, (uint16_t)offsetof(tb_slave_encoders_t, encoder)},
    {"state", 1, 1, (uint16_t)offsetof(tb_slave_encoders_t, state)},
    {"counter", 1, 1, (uint16_t)offsetof(tb_slave_encoders_t, counter)},
};
static const tb_field_info_t tb_fields_slave_currents[] = {
    {"current", 7, 2, (uint16_t)offsetof(tb_slave_currents_t, current)},
    {"supply", 2, 1, (uint16_t)offsetof(tb_slave_currents_t, supply)},
    {"counter", 1, 1, (uint16_t)offsetof(tb_slave_currents_t, counter)},
};
static const tb_field_info_t tb_fields_slave_status[] = {
    {"state", 1, 1, (uint16_t)offsetof(tb_slave_status_t, state)},
    {"faults", 1, 1, (uint16_t)offsetof(tb_slave_status_t, faults)},
    {"uptime", 3, 1, (uint16_t)offsetof(tb_slave_status_t, uptime)},
    {"spec_hash16", 2, 1, (uint16_t)offsetof(tb_slave_status_t, spec_hash16)},
    {"counter", 1, 1, (uint16_t)offsetof(tb_slave_status_t, counter)},
};
static const tb_field_info_t tb_fields_slave_param_set[] = {
    {"param", 1, 1, (uint16_t)offsetof(tb_slave_param_set_t, param)},
    {"value", 11, 1, (uint16_t)offsetof(tb_slave_param_set_t, value)},
    {"get_only", 1, 1, (uint16_t)offsetof(tb_slave_param_set_t, get_only)},
    {"counter", 1, 1, (uint16_t)offsetof(tb_slave_param_set_t, counter)},
};
static const tb_field_info_t tb_fields_slave_param_value[] = {
    {"param", 1, 1, (uint16_t)offsetof(tb_slave_param_value_t, param)},
    {"value", 11, 1, (uint16_t)offsetof(tb_slave_param_value_t, value)},
    {"ok", 1, 1, (uint16_t)offsetof(tb_slave_param_value_t, ok)},
    {"counter", 1, 1, (uint16_t)offsetof(tb_slave_param_value_t, counter)},
};
const tb_message_info_t tb_messages[] = {
    {"HELLO", false, 0x1u, 27u, 6u, tb_fields_hello},
    {"HEARTBEAT", false, 0x2u, 16u, 2u, tb_fields_heartbeat},
    {"MOTOR_TARGETS", false, 0x10u, 18u, 4u, tb_fields_motor_targets},
    {"ESTOP", false, 0x11u, 1u, 1u, tb_fields_estop},
    {"CLEAR_ESTOP", false, 0x12u, 0u, 0u, NULL},
    {"TELEMETRY", false, 0x20u, 52u, 7u, tb_fields_telemetry},
    {"SET_PARAM", false, 0x30u, 6u, 2u, tb_fields_set_param},
    {"GET_PARAM", false, 0x31u, 2u, 1u, tb_fields_get_param},
    {"PARAM_VALUE", false, 0x32u, 6u, 2u, tb_fields_param_value},
    {"ACK", false, 0x40u, 4u, 3u, tb_fields_ack},
    {"NACK", false, 0x41u, 4u, 3u, tb_fields_nack},
    {"FAULT", false, 0x50u, 15u, 4u, tb_fields_fault},
    {"LOG", false, 0x51u, 97u, 2u, tb_fields_log},
    {"SLAVE_TARGETS", true, 0x100u, 7u, 3u, tb_fields_slave_targets},
    {"SLAVE_ENCODERS", true, 0x180u, 8u, 3u, tb_fields_slave_encoders},
    {"SLAVE_CURRENTS", true, 0x200u, 7u, 3u, tb_fields_slave_currents},
    {"SLAVE_STATUS", true, 0x280u, 8u, 5u, tb_fields_slave_status},
    {"SLAVE_PARAM_SET", true, 0x300u, 7u, 4u, tb_fields_slave_param_set},
    {"SLAVE_PARAM_VALUE", true, 0x380u, 7u, 4u, tb_fields_slave_param_value},
};
const size_t tb_message_count = 19;
const tb_message_info_t *tb_message_info(bool can, uint16_t id) {
    size_t i;
    for (i = 0; i < tb_message_count; i++) {
        if (tb_messages[i].can == can && tb_messages[i].id == id) {
            return &tb_messages[i];
        }
    }
    return NULL;
}
#endif /* TB_PROTOCOL_REFLECTION */
