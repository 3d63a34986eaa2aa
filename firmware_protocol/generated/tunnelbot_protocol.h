// Generated from firmware_protocol/spec.yaml by tunnelbot.firmware_protocol.generate; do not edit.
// protocol_version 1, spec hash 19eb99aa

#ifndef TUNNELBOT_PROTOCOL_H
#define TUNNELBOT_PROTOCOL_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define TB_PROTOCOL_VERSION 1u
#define TB_SPEC_HASH 0x19eb99aaUL
#define TB_SPEC_HASH16 0x99aau
#define TB_HEADER_SIZE 5u
#define TB_CRC_SIZE 4u
/* Largest serial payload / frame body (header + payload + CRC) / encoded frame incl. both 0x00 delimiters */
#define TB_MAX_PAYLOAD 97u
#define TB_MAX_BODY 106u
#define TB_MAX_FRAME 109u
#define TB_SERIAL_DEFAULT_BAUDRATE 1000000UL
#define TB_CAN_DEFAULT_BITRATE 1000000UL
#define TB_CAN_ID_SPACING 0x80u
/* Timing both ends keep to (s, Hz) */
#define TB_BOOT_TIME_S 0.05f
#define TB_BOARD_HEARTBEAT_RATE_HZ 10.0f
#define TB_PC_HEARTBEAT_PERIOD_S 0.02f
#define TB_HELLO_RETRY_PERIOD_S 0.25f
#define TB_CAN_HOST_COMMAND_RATE_HZ 100.0f
#define TB_CAN_SLAVE_STATUS_RATE_HZ 10.0f
#define TB_CAN_SLAVE_TIMEOUT_S 0.1f
#define TB_CAN_SLAVE_HOST_TIMEOUT_S 0.1f

/* ---- motor wiring (six-motor order): slave id, channel, inverted (target and counts negated on CAN) */
#define TB_MOTOR_LEFT_TRACK 0u
#define TB_MOTOR_LEFT_TRACK_SLAVE 1u
#define TB_MOTOR_LEFT_TRACK_CHANNEL 0u
#define TB_MOTOR_LEFT_TRACK_INVERTED 0
#define TB_MOTOR_RIGHT_TRACK 1u
#define TB_MOTOR_RIGHT_TRACK_SLAVE 1u
#define TB_MOTOR_RIGHT_TRACK_CHANNEL 1u
#define TB_MOTOR_RIGHT_TRACK_INVERTED 1
#define TB_MOTOR_FRONT_LEFT_FLIPPER 2u
#define TB_MOTOR_FRONT_LEFT_FLIPPER_SLAVE 2u
#define TB_MOTOR_FRONT_LEFT_FLIPPER_CHANNEL 0u
#define TB_MOTOR_FRONT_LEFT_FLIPPER_INVERTED 0
#define TB_MOTOR_FRONT_RIGHT_FLIPPER 3u
#define TB_MOTOR_FRONT_RIGHT_FLIPPER_SLAVE 2u
#define TB_MOTOR_FRONT_RIGHT_FLIPPER_CHANNEL 1u
#define TB_MOTOR_FRONT_RIGHT_FLIPPER_INVERTED 1
#define TB_MOTOR_REAR_LEFT_FLIPPER 4u
#define TB_MOTOR_REAR_LEFT_FLIPPER_SLAVE 3u
#define TB_MOTOR_REAR_LEFT_FLIPPER_CHANNEL 0u
#define TB_MOTOR_REAR_LEFT_FLIPPER_INVERTED 0
#define TB_MOTOR_REAR_RIGHT_FLIPPER 5u
#define TB_MOTOR_REAR_RIGHT_FLIPPER_SLAVE 3u
#define TB_MOTOR_REAR_RIGHT_FLIPPER_CHANNEL 1u
#define TB_MOTOR_REAR_RIGHT_FLIPPER_INVERTED 1
#define TB_MOTOR_COUNT 6u

/* ---- host parameters: boot value, SET_PARAM range (inclusive, as float32), read-only */
#define TB_PARAM_TRACK_KP_DEFAULT 20.0f /* V/(m/s) */
#define TB_PARAM_TRACK_KP_MIN 0.0f
#define TB_PARAM_TRACK_KP_MAX 10000.0f
#define TB_PARAM_TRACK_KP_READ_ONLY 0
#define TB_PARAM_TRACK_KI_DEFAULT 150.0f /* V/m */
#define TB_PARAM_TRACK_KI_MIN 0.0f
#define TB_PARAM_TRACK_KI_MAX 100000.0f
#define TB_PARAM_TRACK_KI_READ_ONLY 0
#define TB_PARAM_TRACK_KD_DEFAULT 0.0f /* V/(m/s^2) */
#define TB_PARAM_TRACK_KD_MIN 0.0f
#define TB_PARAM_TRACK_KD_MAX 1000.0f
#define TB_PARAM_TRACK_KD_READ_ONLY 0
#define TB_PARAM_FLIPPER_KP_DEFAULT 400.0f /* V/rad */
#define TB_PARAM_FLIPPER_KP_MIN 0.0f
#define TB_PARAM_FLIPPER_KP_MAX 100000.0f
#define TB_PARAM_FLIPPER_KP_READ_ONLY 0
#define TB_PARAM_FLIPPER_KI_DEFAULT 200.0f /* V/(rad s) */
#define TB_PARAM_FLIPPER_KI_MIN 0.0f
#define TB_PARAM_FLIPPER_KI_MAX 100000.0f
#define TB_PARAM_FLIPPER_KI_READ_ONLY 0
#define TB_PARAM_FLIPPER_KD_DEFAULT 5.0f /* V/(rad/s) */
#define TB_PARAM_FLIPPER_KD_MIN 0.0f
#define TB_PARAM_FLIPPER_KD_MAX 1000.0f
#define TB_PARAM_FLIPPER_KD_READ_ONLY 0
#define TB_PARAM_WATCHDOG_TIMEOUT_DEFAULT 0.1f /* s */
#define TB_PARAM_WATCHDOG_TIMEOUT_MIN 0.005f
#define TB_PARAM_WATCHDOG_TIMEOUT_MAX 10.0f
#define TB_PARAM_WATCHDOG_TIMEOUT_READ_ONLY 0
#define TB_PARAM_TELEMETRY_RATE_DEFAULT 100.0f /* Hz */
#define TB_PARAM_TELEMETRY_RATE_MIN 1.0f
#define TB_PARAM_TELEMETRY_RATE_MAX 1000.0f
#define TB_PARAM_TELEMETRY_RATE_READ_ONLY 0
#define TB_PARAM_RANGE_STOP_DISTANCE_DEFAULT 0.35f /* m */
#define TB_PARAM_RANGE_STOP_DISTANCE_MIN 0.0f
#define TB_PARAM_RANGE_STOP_DISTANCE_MAX 10.0f
#define TB_PARAM_RANGE_STOP_DISTANCE_READ_ONLY 0
#define TB_PARAM_MAX_TRACK_SPEED_DEFAULT 1.0f /* m/s */
#define TB_PARAM_MAX_TRACK_SPEED_MIN 0.01f
#define TB_PARAM_MAX_TRACK_SPEED_MAX 5.0f
#define TB_PARAM_MAX_TRACK_SPEED_READ_ONLY 0
#define TB_PARAM_SLAVE_REPORT_RATE_DEFAULT 100.0f /* Hz */
#define TB_PARAM_SLAVE_REPORT_RATE_MIN 1.0f
#define TB_PARAM_SLAVE_REPORT_RATE_MAX 1000.0f
#define TB_PARAM_SLAVE_REPORT_RATE_READ_ONLY 0
#define TB_PARAM_MAX_FLIPPER_SPEED_DEFAULT 1.0f /* rad/s */
#define TB_PARAM_MAX_FLIPPER_SPEED_MIN 0.01f
#define TB_PARAM_MAX_FLIPPER_SPEED_MAX 20.0f
#define TB_PARAM_MAX_FLIPPER_SPEED_READ_ONLY 0
#define TB_PARAM_FLIPPER_MIN_ANGLE_DEFAULT -1.5708f /* rad */
#define TB_PARAM_FLIPPER_MIN_ANGLE_MIN -3.2f
#define TB_PARAM_FLIPPER_MIN_ANGLE_MAX 3.2f
#define TB_PARAM_FLIPPER_MIN_ANGLE_READ_ONLY 1
#define TB_PARAM_FLIPPER_MAX_ANGLE_DEFAULT 1.5708f /* rad */
#define TB_PARAM_FLIPPER_MAX_ANGLE_MIN -3.2f
#define TB_PARAM_FLIPPER_MAX_ANGLE_MAX 3.2f
#define TB_PARAM_FLIPPER_MAX_ANGLE_READ_ONLY 1
/* ---- enums */
/* What kind of device sent a HELLO. */
typedef enum {
    TB_BOARD_KIND_HOST = 0,
    TB_BOARD_KIND_SLAVE = 1,
    TB_BOARD_KIND_SIMULATOR = 2,
    TB_BOARD_KIND_PC = 3,
} tb_board_kind_t;
/* How a motor's target is interpreted. */
typedef enum {
    TB_CONTROL_MODE_OFF = 0,
    TB_CONTROL_MODE_VELOCITY = 1,
    TB_CONTROL_MODE_POSITION = 2,
} tb_control_mode_t;
/* Who asked for an emergency stop. */
typedef enum {
    TB_ESTOP_SOURCE_PC = 0,
    TB_ESTOP_SOURCE_OPERATOR_BUTTON = 1,
    TB_ESTOP_SOURCE_SUPERVISOR = 2,
} tb_estop_source_t;
/* Why the host refused a frame. A NACK answers a frame whose CRC is good (so its seq and id are trusted) that the board did not act on; a frame whose CRC fails is dropped unanswered. */
typedef enum {
    TB_NACK_CODE_UNKNOWN_MESSAGE = 1,
    TB_NACK_CODE_BAD_VALUE = 2,
    TB_NACK_CODE_ESTOPPED = 3,
    TB_NACK_CODE_UNKNOWN_PARAM = 4,
    TB_NACK_CODE_READ_ONLY_PARAM = 5,
    TB_NACK_CODE_BAD_LENGTH = 6,
    TB_NACK_CODE_NOT_READY = 7,
    TB_NACK_CODE_NO_HELLO = 8,
    TB_NACK_CODE_SPEC_MISMATCH = 9,
} tb_nack_code_t;
/* Faults a board reports. */
typedef enum {
    TB_FAULT_CODE_BOARD_RESET = 1,
    TB_FAULT_CODE_WATCHDOG_STOP = 2,
    TB_FAULT_CODE_OVERCURRENT = 3,
    TB_FAULT_CODE_SLAVE_LOST = 4,
    TB_FAULT_CODE_CAN_BUS_OFF = 5,
    TB_FAULT_CODE_ENCODER_FAULT = 6,
    TB_FAULT_CODE_RANGE_STOP = 7,
    TB_FAULT_CODE_TILT_LIMIT = 8,
    TB_FAULT_CODE_BROWNOUT = 9,
    TB_FAULT_CODE_SLAVE_SPEC_MISMATCH = 10,
} tb_fault_code_t;
/* Severity of a LOG message. */
typedef enum {
    TB_LOG_LEVEL_DEBUG = 0,
    TB_LOG_LEVEL_INFO = 1,
    TB_LOG_LEVEL_WARNING = 2,
    TB_LOG_LEVEL_ERROR = 3,
} tb_log_level_t;
/* Parameters held by the host board (values are float32 in SI units; see the parameter table). */
typedef enum {
    TB_PARAM_ID_TRACK_KP = 1,
    TB_PARAM_ID_TRACK_KI = 2,
    TB_PARAM_ID_TRACK_KD = 3,
    TB_PARAM_ID_FLIPPER_KP = 4,
    TB_PARAM_ID_FLIPPER_KI = 5,
    TB_PARAM_ID_FLIPPER_KD = 6,
    TB_PARAM_ID_WATCHDOG_TIMEOUT = 7,
    TB_PARAM_ID_TELEMETRY_RATE = 8,
    TB_PARAM_ID_RANGE_STOP_DISTANCE = 9,
    TB_PARAM_ID_MAX_TRACK_SPEED = 10,
    TB_PARAM_ID_SLAVE_REPORT_RATE = 11,
    TB_PARAM_ID_MAX_FLIPPER_SPEED = 12,
    TB_PARAM_ID_FLIPPER_MIN_ANGLE = 13,
    TB_PARAM_ID_FLIPPER_MAX_ANGLE = 14,
} tb_param_id_t;
/* A slave board's state machine. */
typedef enum {
    TB_SLAVE_STATE_BOOT = 0,
    TB_SLAVE_STATE_READY = 1,
    TB_SLAVE_STATE_RUNNING = 2,
    TB_SLAVE_STATE_FAULT = 3,
    TB_SLAVE_STATE_BUS_OFF = 4,
} tb_slave_state_t;

/* ---- flags (bit masks) */
/* TELEMETRY status bits. */
#define TB_STATUS_ESTOP (1UL << 0)
#define TB_STATUS_WATCHDOG_STOP (1UL << 1)
#define TB_STATUS_RANGE_STOP (1UL << 2)
#define TB_STATUS_MOTORS_ENABLED (1UL << 3)
#define TB_STATUS_SLAVE1_OK (1UL << 4)
#define TB_STATUS_SLAVE2_OK (1UL << 5)
#define TB_STATUS_SLAVE3_OK (1UL << 6)
#define TB_STATUS_TILT_VALID (1UL << 7)
#define TB_STATUS_RANGE_VALID (1UL << 8)
#define TB_STATUS_OVERCURRENT (1UL << 9)
#define TB_STATUS_ENCODER_FAULT (1UL << 10)
#define TB_STATUS_MASK 0x7ffUL
/* What the board changed in a command it accepted (ACK.flags); 0 when it took the command as sent. */
#define TB_ACK_FLAGS_TRACK_SPEED_LIMITED (1UL << 0)
#define TB_ACK_FLAGS_FLIPPER_SPEED_LIMITED (1UL << 1)
#define TB_ACK_FLAGS_FLIPPER_ANGLE_LIMITED (1UL << 2)
#define TB_ACK_FLAGS_RANGE_STOP_HELD (1UL << 3)
#define TB_ACK_FLAGS_MASK 0xfUL
/* SLAVE_STATUS fault bits. */
#define TB_SLAVE_FAULTS_OVERCURRENT (1UL << 0)
#define TB_SLAVE_FAULTS_ENCODER_FAULT (1UL << 1)
#define TB_SLAVE_FAULTS_HOST_TIMEOUT (1UL << 2)
#define TB_SLAVE_FAULTS_UNDERVOLTAGE (1UL << 3)
#define TB_SLAVE_FAULTS_MASK 0xfUL

/* ---- message ids and sizes */
#define TB_MSG_HELLO 0x01u
#define TB_HELLO_SIZE 27u
#define TB_MSG_HEARTBEAT 0x02u
#define TB_HEARTBEAT_SIZE 16u
#define TB_MSG_MOTOR_TARGETS 0x10u
#define TB_MOTOR_TARGETS_SIZE 18u
#define TB_MSG_ESTOP 0x11u
#define TB_ESTOP_SIZE 1u
#define TB_MSG_CLEAR_ESTOP 0x12u
#define TB_CLEAR_ESTOP_SIZE 0u
#define TB_MSG_TELEMETRY 0x20u
#define TB_TELEMETRY_SIZE 52u
#define TB_MSG_SET_PARAM 0x30u
#define TB_SET_PARAM_SIZE 6u
#define TB_MSG_GET_PARAM 0x31u
#define TB_GET_PARAM_SIZE 2u
#define TB_MSG_PARAM_VALUE 0x32u
#define TB_PARAM_VALUE_SIZE 6u
#define TB_MSG_ACK 0x40u
#define TB_ACK_SIZE 4u
#define TB_MSG_NACK 0x41u
#define TB_NACK_SIZE 4u
#define TB_MSG_FAULT 0x50u
#define TB_FAULT_SIZE 15u
#define TB_MSG_LOG 0x51u
#define TB_LOG_SIZE 97u
#define TB_CAN_SLAVE_TARGETS_BASE 0x100u
#define TB_SLAVE_TARGETS_SIZE 7u
#define TB_CAN_SLAVE_ENCODERS_BASE 0x180u
#define TB_SLAVE_ENCODERS_SIZE 8u
#define TB_CAN_SLAVE_CURRENTS_BASE 0x200u
#define TB_SLAVE_CURRENTS_SIZE 7u
#define TB_CAN_SLAVE_STATUS_BASE 0x280u
#define TB_SLAVE_STATUS_SIZE 8u
#define TB_CAN_SLAVE_PARAM_SET_BASE 0x300u
#define TB_SLAVE_PARAM_SET_SIZE 7u
#define TB_CAN_SLAVE_PARAM_VALUE_BASE 0x380u
#define TB_SLAVE_PARAM_VALUE_SIZE 7u

/* ---- scaled fields: the wire carries round(value / SCALE); RAW_MIN..RAW_MAX is the valid range */
#define TB_HELLO_UPTIME_SCALE 0.001
#define TB_HELLO_UPTIME_RAW_MIN (0LL)
#define TB_HELLO_UPTIME_RAW_MAX (4294967295LL)
#define TB_MOTOR_TARGETS_TRACK_VELOCITY_SCALE 0.001
#define TB_MOTOR_TARGETS_TRACK_VELOCITY_RAW_MIN (-5000LL)
#define TB_MOTOR_TARGETS_TRACK_VELOCITY_RAW_MAX (5000LL)
#define TB_MOTOR_TARGETS_FLIPPER_TARGET_SCALE 0.001
#define TB_MOTOR_TARGETS_FLIPPER_TARGET_RAW_MIN (-3200LL)
#define TB_MOTOR_TARGETS_FLIPPER_TARGET_RAW_MAX (3200LL)
#define TB_TELEMETRY_CURRENT_SCALE 0.001
#define TB_TELEMETRY_CURRENT_RAW_MIN (-32000LL)
#define TB_TELEMETRY_CURRENT_RAW_MAX (32000LL)
#define TB_TELEMETRY_PITCH_SCALE 0.0001
#define TB_TELEMETRY_PITCH_RAW_MIN (-31416LL)
#define TB_TELEMETRY_PITCH_RAW_MAX (31416LL)
#define TB_TELEMETRY_ROLL_SCALE 0.0001
#define TB_TELEMETRY_ROLL_RAW_MIN (-31416LL)
#define TB_TELEMETRY_ROLL_RAW_MAX (31416LL)
#define TB_TELEMETRY_RANGE_SCALE 0.001
#define TB_TELEMETRY_RANGE_RAW_MIN (0LL)
#define TB_TELEMETRY_RANGE_RAW_MAX (65535LL)
#define TB_SLAVE_TARGETS_TARGET_SCALE 0.001
#define TB_SLAVE_TARGETS_TARGET_RAW_MIN (-5000LL)
#define TB_SLAVE_TARGETS_TARGET_RAW_MAX (5000LL)
#define TB_SLAVE_CURRENTS_CURRENT_SCALE 0.001
#define TB_SLAVE_CURRENTS_CURRENT_RAW_MIN (-32000LL)
#define TB_SLAVE_CURRENTS_CURRENT_RAW_MAX (32000LL)
#define TB_SLAVE_CURRENTS_SUPPLY_SCALE 0.01
#define TB_SLAVE_CURRENTS_SUPPLY_RAW_MIN (0LL)
#define TB_SLAVE_CURRENTS_SUPPLY_RAW_MAX (65535LL)
#define TB_SLAVE_STATUS_UPTIME_SCALE 0.1
#define TB_SLAVE_STATUS_UPTIME_RAW_MIN (0LL)
#define TB_SLAVE_STATUS_UPTIME_RAW_MAX (16777215LL)

/* ---- messages (raw wire units; see the field comments) */
/* HELLO: Sent by the board as its first frame after power-on or a reset, and by the PC to open the link; the board answers every HELLO with its own. Its CRC is seeded with 0 and its layout never changes, so two ends built from different specs read each other's HELLO and refuse each other naming both hashes. The board accepts MOTOR_TARGETS, SET_PARAM and CLEAR_ESTOP only after a PC HELLO whose protocol_version and spec_hash match its own. */
typedef struct {
    uint8_t protocol_version; /* protocol_version of the sender's spec */
    uint32_t spec_hash; /* the sender's spec hash (CRC-32C of the canonical spec) */
    uint8_t board_kind; /* tb_board_kind_t; pc from the PC */
    uint8_t board_id; /* 0 for the host (and from the PC), the slave id for a slave */
    char firmware_version[16 + 1]; /* the sender's software version, e.g. 1.4.2 (free text; the board ignores the PC's) */
    uint32_t uptime; /* s / 0.001; raw 0..4294967295; time since the sender started (the board's goes back after a reset; the PC may send 0) */
} tb_hello_t;

/* HEARTBEAT: Periodic keep-alive, both ways, never answered. The host stops the motors when the PC's heartbeats stop for watchdog_timeout. */
typedef struct {
    uint64_t sender_time; /* us; the sender's monotonic clock */
    uint64_t echo_time; /* us; sender_time of the last heartbeat received from the other end (for round-trip time), 0 if none */
} tb_heartbeat_t;

/* MOTOR_TARGETS: Targets for all six motors, in the robot's sense (positive forward, arms up). Tracks run in velocity mode (or off); flippers in position, velocity or off. Values beyond the board's limits are clamped and the ACK says so (ACK.flags). An accepted target clears a watchdog stop. */
typedef struct {
    uint8_t track_mode[2]; /* tb_control_mode_t; left and right track mode */
    int16_t track_velocity[2]; /* m/s / 0.001; raw -5000..5000; left and right track surface speed, positive forward */
    uint8_t flipper_mode[4]; /* tb_control_mode_t; front-left, front-right, rear-left, rear-right flipper mode */
    int16_t flipper_target[4]; /* rad or rad/s / 0.001; raw -3200..3200; arm angle (position mode, 0 = along the track, positive up) or angular speed (velocity mode) */
} tb_motor_targets_t;

/* ESTOP: Latch the emergency stop; motors off until CLEAR_ESTOP. Fail-safe - a frame with this id and a good CRC latches the stop whatever else it holds (a wrong length, an undefined source, no HELLO yet) and is ACKed. */
typedef struct {
    uint8_t source; /* tb_estop_source_t */
} tb_estop_t;

/* CLEAR_ESTOP: Release the e-stop latch. Motors stay at zero until a fresh MOTOR_TARGETS. */
typedef struct {
    uint8_t unused_; /* no fields (C99 has no empty structs) */
} tb_clear_estop_t;

/* TELEMETRY: The host's periodic state report (telemetry_rate, 100 Hz by default). */
typedef struct {
    uint64_t board_time; /* us; host board monotonic clock at sampling */
    int32_t encoder[6]; /* ticks; accumulated quadrature counts per motor, in the motor's own sense (an inverted motor counts down while its part moves forward / up); wraps at 2^31; restart from the slaves' counts after a board reset */
    int16_t current[6]; /* A / 0.001; raw -32000..32000; motor currents, in the motor's own sense */
    int16_t pitch; /* rad / 0.0001; raw -31416..31416; body pitch from the tilt sensor, positive nose down (REP-103 about y) */
    int16_t roll; /* rad / 0.0001; raw -31416..31416; body roll, positive left side up (about x) */
    uint16_t range; /* m / 0.001; raw 0..65535; forward range sensor distance (valid when status.range_valid, else 0) */
    uint16_t status; /* TB_STATUS_* bits */
} tb_telemetry_t;

/* SET_PARAM: Set a host parameter; answered by PARAM_VALUE with the value now held, then ACK; or by NACK (never clamped). */
typedef struct {
    uint16_t param; /* tb_param_id_t */
    float value;
} tb_set_param_t;

/* GET_PARAM: Read a host parameter; answered by PARAM_VALUE, then ACK; or by NACK. */
typedef struct {
    uint16_t param; /* tb_param_id_t */
} tb_get_param_t;

/* PARAM_VALUE: A parameter's current value (the answer to GET_PARAM and SET_PARAM). */
typedef struct {
    uint16_t param; /* tb_param_id_t */
    float value;
} tb_param_value_t;

/* ACK: A command was accepted; flags say what the board changed in it. */
typedef struct {
    uint8_t acked_id; /* message id of the command */
    uint16_t acked_seq; /* frame sequence number of the command */
    uint8_t flags; /* TB_ACK_FLAGS_* bits; 0 when the command was taken as sent */
} tb_ack_t;

/* NACK: A frame with a good CRC was refused, with the reason. The board acted on nothing in it. */
typedef struct {
    uint8_t acked_id; /* message id of the refused frame (whatever it was, even one not in the spec) */
    uint16_t acked_seq; /* its frame sequence number */
    uint8_t code; /* tb_nack_code_t */
} tb_nack_t;

/* FAULT: A fault or reset the board detected. */
typedef struct {
    uint16_t code; /* tb_fault_code_t */
    uint8_t source; /* 0 for the host, the slave id for a slave */
    int32_t detail; /* code-specific detail (see fault_code) */
    uint64_t board_time; /* us */
} tb_fault_t;

/* LOG: Board diagnostics text. */
typedef struct {
    uint8_t level; /* tb_log_level_t */
    char text[96 + 1]; /* UTF-8, cut at a character boundary */
} tb_log_t;

/* SLAVE_TARGETS: Targets for the slave's two motors (channel 0, 1), sent at host_command_rate. Units as in MOTOR_TARGETS but in the motor's own sense - the host negates an inverted motor's target - and already clamped to the host's limits. */
typedef struct {
    uint8_t mode[2]; /* tb_control_mode_t */
    int16_t target[2]; /* m/s or rad or rad/s / 0.001; raw -5000..5000 */
    uint8_t counter;
} tb_slave_targets_t;

/* SLAVE_ENCODERS: The slave's two encoder counts (channel 0, 1; 24-bit, wrapping; the host accumulates the deltas), at slave_report_rate. */
typedef struct {
    int32_t encoder[2]; /* ticks */
    uint8_t state; /* tb_slave_state_t */
    uint8_t counter;
} tb_slave_encoders_t;

/* SLAVE_CURRENTS: The slave's two motor currents (motor's own sense) and supply voltage, at slave_report_rate. */
typedef struct {
    int16_t current[2]; /* A / 0.001; raw -32000..32000 */
    uint16_t supply; /* V / 0.01; raw 0..65535 */
    uint8_t counter;
} tb_slave_currents_t;

/* SLAVE_STATUS: The slave's heartbeat, at slave_status_rate. spec_hash16 (low 16 bits of the spec hash) catches a slave built from another spec. */
typedef struct {
    uint8_t state; /* tb_slave_state_t */
    uint8_t faults; /* TB_SLAVE_FAULTS_* bits */
    uint32_t uptime; /* s / 0.1; raw 0..16777215; time since the slave started (the firmware sends it modulo 2^24 tenths, wrapping after 19.4 days; 8 CAN bytes hold no more) */
    uint16_t spec_hash16;
    uint8_t counter;
} tb_slave_status_t;

/* SLAVE_PARAM_SET: Set one of the slave's loop parameters (param ids as for the host); the slave answers SLAVE_PARAM_VALUE. */
typedef struct {
    uint8_t param; /* tb_param_id_t */
    float value;
    uint8_t get_only; /* 1 to read without setting */
    uint8_t counter;
} tb_slave_param_set_t;

/* SLAVE_PARAM_VALUE: A slave parameter's current value. */
typedef struct {
    uint8_t param; /* tb_param_id_t */
    float value;
    uint8_t ok; /* 1 when the parameter exists and was set/read */
    uint8_t counter;
} tb_slave_param_value_t;

typedef union {
    tb_hello_t hello;
    tb_heartbeat_t heartbeat;
    tb_motor_targets_t motor_targets;
    tb_estop_t estop;
    tb_clear_estop_t clear_estop;
    tb_telemetry_t telemetry;
    tb_set_param_t set_param;
    tb_get_param_t get_param;
    tb_param_value_t param_value;
    tb_ack_t ack;
    tb_nack_t nack;
    tb_fault_t fault;
    tb_log_t log;
    tb_slave_targets_t slave_targets;
    tb_slave_encoders_t slave_encoders;
    tb_slave_currents_t slave_currents;
    tb_slave_status_t slave_status;
    tb_slave_param_set_t slave_param_set;
    tb_slave_param_value_t slave_param_value;
} tb_message_t;

/* ---- payloads: pack returns the payload size, 0 when a value is outside the spec; unpack
 * returns false on a wrong length or a value outside the spec (range, enum, flags). */
size_t tb_pack_hello(const tb_hello_t *msg, uint8_t *out);
bool tb_unpack_hello(const uint8_t *in, size_t len, tb_hello_t *msg);
size_t tb_pack_heartbeat(const tb_heartbeat_t *msg, uint8_t *out);
bool tb_unpack_heartbeat(const uint8_t *in, size_t len, tb_heartbeat_t *msg);
size_t tb_pack_motor_targets(const tb_motor_targets_t *msg, uint8_t *out);
bool tb_unpack_motor_targets(const uint8_t *in, size_t len, tb_motor_targets_t *msg);
size_t tb_pack_estop(const tb_estop_t *msg, uint8_t *out);
bool tb_unpack_estop(const uint8_t *in, size_t len, tb_estop_t *msg);
size_t tb_pack_clear_estop(const tb_clear_estop_t *msg, uint8_t *out);
bool tb_unpack_clear_estop(const uint8_t *in, size_t len, tb_clear_estop_t *msg);
size_t tb_pack_telemetry(const tb_telemetry_t *msg, uint8_t *out);
bool tb_unpack_telemetry(const uint8_t *in, size_t len, tb_telemetry_t *msg);
size_t tb_pack_set_param(const tb_set_param_t *msg, uint8_t *out);
bool tb_unpack_set_param(const uint8_t *in, size_t len, tb_set_param_t *msg);
size_t tb_pack_get_param(const tb_get_param_t *msg, uint8_t *out);
bool tb_unpack_get_param(const uint8_t *in, size_t len, tb_get_param_t *msg);
size_t tb_pack_param_value(const tb_param_value_t *msg, uint8_t *out);
bool tb_unpack_param_value(const uint8_t *in, size_t len, tb_param_value_t *msg);
size_t tb_pack_ack(const tb_ack_t *msg, uint8_t *out);
bool tb_unpack_ack(const uint8_t *in, size_t len, tb_ack_t *msg);
size_t tb_pack_nack(const tb_nack_t *msg, uint8_t *out);
bool tb_unpack_nack(const uint8_t *in, size_t len, tb_nack_t *msg);
size_t tb_pack_fault(const tb_fault_t *msg, uint8_t *out);
bool tb_unpack_fault(const uint8_t *in, size_t len, tb_fault_t *msg);
size_t tb_pack_log(const tb_log_t *msg, uint8_t *out);
bool tb_unpack_log(const uint8_t *in, size_t len, tb_log_t *msg);
size_t tb_pack_slave_targets(const tb_slave_targets_t *msg, uint8_t *out);
bool tb_unpack_slave_targets(const uint8_t *in, size_t len, tb_slave_targets_t *msg);
size_t tb_pack_slave_encoders(const tb_slave_encoders_t *msg, uint8_t *out);
bool tb_unpack_slave_encoders(const uint8_t *in, size_t len, tb_slave_encoders_t *msg);
size_t tb_pack_slave_currents(const tb_slave_currents_t *msg, uint8_t *out);
bool tb_unpack_slave_currents(const uint8_t *in, size_t len, tb_slave_currents_t *msg);
size_t tb_pack_slave_status(const tb_slave_status_t *msg, uint8_t *out);
bool tb_unpack_slave_status(const uint8_t *in, size_t len, tb_slave_status_t *msg);
size_t tb_pack_slave_param_set(const tb_slave_param_set_t *msg, uint8_t *out);
bool tb_unpack_slave_param_set(const uint8_t *in, size_t len, tb_slave_param_set_t *msg);
size_t tb_pack_slave_param_value(const tb_slave_param_value_t *msg, uint8_t *out);
bool tb_unpack_slave_param_value(const uint8_t *in, size_t len, tb_slave_param_value_t *msg);

/* ---- serial framing: 0x00 COBS(ver u8 | seq u16 | msg_id u8 | len u8 | payload | CRC-32C u32) 0x00.
 * The CRC is seeded with TB_SPEC_HASH (0 for HELLO). Encoders return the bytes written to out,
 * or 0 when cap < TB_MAX_FRAME-sized need or a value is outside the spec. */
uint32_t tb_crc32c(uint32_t crc, const uint8_t *data, size_t len);
size_t tb_cobs_encode(const uint8_t *in, size_t len, uint8_t *out);
size_t tb_encode_frame(uint8_t msg_id, uint16_t seq, const uint8_t *payload, size_t len, uint8_t *out, size_t cap);
size_t tb_encode(uint8_t msg_id, const void *msg, uint16_t seq, uint8_t *out, size_t cap);
bool tb_unpack(uint8_t msg_id, const uint8_t *payload, size_t len, tb_message_t *msg);
size_t tb_encode_hello(const tb_hello_t *msg, uint16_t seq, uint8_t *out, size_t cap);
size_t tb_encode_heartbeat(const tb_heartbeat_t *msg, uint16_t seq, uint8_t *out, size_t cap);
size_t tb_encode_motor_targets(const tb_motor_targets_t *msg, uint16_t seq, uint8_t *out, size_t cap);
size_t tb_encode_estop(const tb_estop_t *msg, uint16_t seq, uint8_t *out, size_t cap);
size_t tb_encode_clear_estop(const tb_clear_estop_t *msg, uint16_t seq, uint8_t *out, size_t cap);
size_t tb_encode_telemetry(const tb_telemetry_t *msg, uint16_t seq, uint8_t *out, size_t cap);
size_t tb_encode_set_param(const tb_set_param_t *msg, uint16_t seq, uint8_t *out, size_t cap);
size_t tb_encode_get_param(const tb_get_param_t *msg, uint16_t seq, uint8_t *out, size_t cap);
size_t tb_encode_param_value(const tb_param_value_t *msg, uint16_t seq, uint8_t *out, size_t cap);
size_t tb_encode_ack(const tb_ack_t *msg, uint16_t seq, uint8_t *out, size_t cap);
size_t tb_encode_nack(const tb_nack_t *msg, uint16_t seq, uint8_t *out, size_t cap);
size_t tb_encode_fault(const tb_fault_t *msg, uint16_t seq, uint8_t *out, size_t cap);
size_t tb_encode_log(const tb_log_t *msg, uint16_t seq, uint8_t *out, size_t cap);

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

/* ---- CAN: id = BASE + slave id, data = the packed message (DLC = its size). */
bool tb_can_pack_slave_targets(const tb_slave_targets_t *msg, uint8_t slave_id, uint16_t *can_id, uint8_t data[8], uint8_t *dlc);
bool tb_can_unpack_slave_targets(const uint8_t *data, uint8_t dlc, tb_slave_targets_t *msg);
bool tb_can_pack_slave_encoders(const tb_slave_encoders_t *msg, uint8_t slave_id, uint16_t *can_id, uint8_t data[8], uint8_t *dlc);
bool tb_can_unpack_slave_encoders(const uint8_t *data, uint8_t dlc, tb_slave_encoders_t *msg);
bool tb_can_pack_slave_currents(const tb_slave_currents_t *msg, uint8_t slave_id, uint16_t *can_id, uint8_t data[8], uint8_t *dlc);
bool tb_can_unpack_slave_currents(const uint8_t *data, uint8_t dlc, tb_slave_currents_t *msg);
bool tb_can_pack_slave_status(const tb_slave_status_t *msg, uint8_t slave_id, uint16_t *can_id, uint8_t data[8], uint8_t *dlc);
bool tb_can_unpack_slave_status(const uint8_t *data, uint8_t dlc, tb_slave_status_t *msg);
bool tb_can_pack_slave_param_set(const tb_slave_param_set_t *msg, uint8_t slave_id, uint16_t *can_id, uint8_t data[8], uint8_t *dlc);
bool tb_can_unpack_slave_param_set(const uint8_t *data, uint8_t dlc, tb_slave_param_set_t *msg);
bool tb_can_pack_slave_param_value(const tb_slave_param_value_t *msg, uint8_t slave_id, uint16_t *can_id, uint8_t data[8], uint8_t *dlc);
bool tb_can_unpack_slave_param_value(const uint8_t *data, uint8_t dlc, tb_slave_param_value_t *msg);
bool tb_can_valid_slave(uint8_t slave_id);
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
