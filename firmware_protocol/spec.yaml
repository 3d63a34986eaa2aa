# tunnelbot wire protocol — the single source of truth.
#
# Everything else is generated from or checked against this file: the Python message
# classes and codec, the boards' C (firmware_protocol/generated/), the Markdown reference
# and the CAN database (.dbc). Change it, regenerate, and the spec hash changes, so a PC
# and a board built from different versions refuse each other at HELLO ("spec mismatch").
#
# Field types: u8 u16 u24 u32 u64 i8 i16 i24 i32 i64 f32 f64, an array TYPE[N] (quote it in
# a flow mapping: "i16[2]"), or "str[N]" (UTF-8, zero-padded to N bytes). All integers are little-endian on the wire.
# A field's Python value is in `unit`; the wire carries round(value / scale) in `type`.
# `range` is in `unit` and is checked on encode (and on decode: an out-of-range value on
# the wire is a corrupt frame). `enum` names a table below; `flags` names a bit table.
# Motor order everywhere: left_track, right_track, front_left_flipper,
# front_right_flipper, rear_left_flipper, rear_right_flipper.

protocol_version: 1

serial:
  description: PC <-> host board, UART 8N1, COBS-framed with a 0x00 delimiter.
  default_baudrate: 1000000
  max_payload: 200

can:
  description: host board <-> slave boards, classic CAN 2.0A (11-bit ids), 8-byte payloads.
  default_bitrate: 1000000
  slave_ids: [1, 2, 3]

enums:
  board_kind:
    description: What kind of board sent a HELLO.
    values: {host: 0, slave: 1, simulator: 2}
  control_mode:
    description: How a motor's target is interpreted.
    values: {"off": 0, velocity: 1, position: 2}  # quoted: YAML 1.1 reads a bare off as false
  estop_source:
    description: Who asked for an emergency stop.
    values: {pc: 0, operator_button: 1, supervisor: 2}
  nack_code:
    description: Why the host refused a command.
    values: {unknown_message: 1, bad_value: 2, estopped: 3, unknown_param: 4, read_only_param: 5, busy: 6, not_ready: 7}
  fault_code:
    description: Faults a board reports.
    values:
      board_reset: 1
      watchdog_stop: 2
      overcurrent: 3
      slave_lost: 4
      can_bus_off: 5
      encoder_fault: 6
      range_stop: 7
      tilt_limit: 8
      brownout: 9
      slave_spec_mismatch: 10
  log_level:
    description: Severity of a LOG message.
    values: {debug: 0, info: 1, warning: 2, error: 3}
  param_id:
    description: Parameters held by the host board (values are float32 in SI units).
    values:
      track_kp: 1            # V per (m/s) of track speed error
      track_ki: 2            # V per m of accumulated error
      track_kd: 3            # V per (m/s^2)
      flipper_kp: 4          # V per rad
      flipper_ki: 5          # V per (rad s)
      flipper_kd: 6          # V per (rad/s)
      watchdog_timeout: 7    # s, motors to zero without a PC heartbeat
      telemetry_rate: 8      # Hz
      range_stop_distance: 9 # m, hardware stop when driving forward closer than this
      max_track_speed: 10    # m/s, targets are clamped to this
      slave_report_rate: 11  # Hz, slaves' CAN report rate
      max_flipper_speed: 12  # rad/s
  slave_state:
    description: A slave board's state machine.
    values: {boot: 0, ready: 1, running: 2, fault: 3, bus_off: 4}

flags:
  status:
    description: TELEMETRY status bits.
    bits:
      estop: 0              # e-stop latched; cleared only by CLEAR_ESTOP
      watchdog_stop: 1      # motors stopped because the PC heartbeat stopped
      range_stop: 2         # hardware stop: obstacle closer than range_stop_distance
      motors_enabled: 3
      slave1_ok: 4
      slave2_ok: 5
      slave3_ok: 6
      tilt_valid: 7
      range_valid: 8
      overcurrent: 9
      encoder_fault: 10
  slave_faults:
    description: SLAVE_STATUS fault bits.
    bits:
      overcurrent: 0
      encoder_fault: 1
      host_timeout: 2
      undervoltage: 3

messages:
  # ---------------------------------------------------------------- serial: PC <-> host
  - name: HELLO
    id: 0x01
    link: serial
    direction: both
    description: Sent by the board on start and after every reset, and by the PC to open the link; the board answers with its own HELLO. Carries the spec hash so mismatched builds refuse each other.
    fields:
      - {name: protocol_version, type: u8, description: "protocol_version of the sender's spec"}
      - {name: spec_hash, type: u32, description: "the sender's spec hash (CRC-32C of the canonical spec)"}
      - {name: board_kind, type: u8, enum: board_kind}
      - {name: board_id, type: u8, description: "0 for the host, the slave id for a slave"}
      - {name: firmware_version, type: "str[16]", description: "semantic version of the firmware, e.g. 1.4.2"}
      - {name: uptime, type: u32, unit: s, scale: 0.001, range: [0, 4294967.295], description: "time since the board started"}

  - name: HEARTBEAT
    id: 0x02
    link: serial
    direction: both
    description: Periodic keep-alive. The host stops the motors when the PC's heartbeats stop for watchdog_timeout.
    fields:
      - {name: sender_time, type: u64, unit: us, description: "the sender's monotonic clock"}
      - {name: echo_time, type: u64, unit: us, description: "sender_time of the last heartbeat received from the other end (for round-trip time), 0 if none"}

  - name: MOTOR_TARGETS
    id: 0x10
    link: serial
    direction: pc_to_board
    ack: true
    description: Targets for all six motors. Tracks run in velocity mode; flippers in position or velocity mode. A target clears a watchdog stop.
    fields:
      - {name: track_mode, type: "u8[2]", enum: control_mode, description: "left and right track mode"}
      - {name: track_velocity, type: "i16[2]", unit: m/s, scale: 0.001, range: [-5.0, 5.0], description: "left and right track surface speed, positive forward"}
      - {name: flipper_mode, type: "u8[4]", enum: control_mode, description: "front-left, front-right, rear-left, rear-right"}
      - {name: flipper_target, type: "i16[4]", unit: rad or rad/s, scale: 0.001, range: [-3.2, 3.2], description: "arm angle (position mode, 0 = along the track, positive up) or angular speed (velocity mode)"}

  - name: ESTOP
    id: 0x11
    link: serial
    direction: pc_to_board
    ack: true
    description: Latch the emergency stop; motors off until CLEAR_ESTOP.
    fields:
      - {name: source, type: u8, enum: estop_source}

  - name: CLEAR_ESTOP
    id: 0x12
    link: serial
    direction: pc_to_board
    ack: true
    description: Release the e-stop latch. Motors stay at zero until a fresh MOTOR_TARGETS.
    fields: []

  - name: TELEMETRY
    id: 0x20
    link: serial
    direction: board_to_pc
    description: The host's periodic state report (telemetry_rate, 100 Hz by default).
    fields:
      - {name: board_time, type: u64, unit: us, description: "host board monotonic clock at sampling"}
      - {name: encoder, type: "i32[6]", unit: ticks, description: "accumulated quadrature counts per motor (wraps at 2^31)"}
      - {name: current, type: "i16[6]", unit: A, scale: 0.001, range: [-32.0, 32.0], description: "motor currents"}
      - {name: pitch, type: i16, unit: rad, scale: 0.0001, range: [-3.1416, 3.1416], description: "body pitch from the tilt sensor, positive nose down (REP-103 about y)"}
      - {name: roll, type: i16, unit: rad, scale: 0.0001, range: [-3.1416, 3.1416], description: "body roll, positive left side up (about x)"}
      - {name: range, type: u16, unit: m, scale: 0.001, range: [0.0, 65.535], description: "forward range sensor distance (valid when status.range_valid)"}
      - {name: status, type: u16, flags: status}

  - name: SET_PARAM
    id: 0x30
    link: serial
    direction: pc_to_board
    ack: true
    description: Set a host parameter; answered by PARAM_VALUE (then ACK), or NACK.
    fields:
      - {name: param, type: u16, enum: param_id}
      - {name: value, type: f32}

  - name: GET_PARAM
    id: 0x31
    link: serial
    direction: pc_to_board
    ack: true
    description: Read a host parameter; answered by PARAM_VALUE, or NACK.
    fields:
      - {name: param, type: u16, enum: param_id}

  - name: PARAM_VALUE
    id: 0x32
    link: serial
    direction: board_to_pc
    description: A parameter's current value.
    fields:
      - {name: param, type: u16, enum: param_id}
      - {name: value, type: f32}

  - name: ACK
    id: 0x40
    link: serial
    direction: board_to_pc
    description: A command was accepted.
    fields:
      - {name: acked_id, type: u8, description: "message id of the command"}
      - {name: acked_seq, type: u16, description: "frame sequence number of the command"}

  - name: NACK
    id: 0x41
    link: serial
    direction: board_to_pc
    description: A command was refused, with the reason.
    fields:
      - {name: acked_id, type: u8}
      - {name: acked_seq, type: u16}
      - {name: code, type: u8, enum: nack_code}

  - name: FAULT
    id: 0x50
    link: serial
    direction: board_to_pc
    description: A fault or reset the board detected.
    fields:
      - {name: code, type: u16, enum: fault_code}
      - {name: source, type: u8, description: "0 for the host, the slave id for a slave"}
      - {name: detail, type: i32, description: "code-specific detail (motor index, current in mA, ...)"}
      - {name: board_time, type: u64, unit: us}

  - name: LOG
    id: 0x51
    link: serial
    direction: board_to_pc
    description: Board diagnostics text.
    fields:
      - {name: level, type: u8, enum: log_level}
      - {name: text, type: "str[96]"}

  # ------------------------------------------------------------- CAN: host <-> slaves
  # CAN id = base_id + slave id. Every frame ends with an 8-bit rolling counter per
  # (message, sender) so a receiver detects lost or repeated frames.
  - name: SLAVE_TARGETS
    base_id: 0x100
    link: can
    direction: host_to_slave
    description: Targets for the slave's two motors (same units as MOTOR_TARGETS).
    fields:
      - {name: mode, type: "u8[2]", enum: control_mode}
      - {name: target, type: "i16[2]", unit: m/s or rad or rad/s, scale: 0.001, range: [-5.0, 5.0]}
      - {name: counter, type: u8}

  - name: SLAVE_ENCODERS
    base_id: 0x180
    link: can
    direction: slave_to_host
    description: The slave's two encoder counts (24-bit, wrapping; the host accumulates the deltas).
    fields:
      - {name: encoder, type: "i24[2]", unit: ticks}
      - {name: state, type: u8, enum: slave_state}
      - {name: counter, type: u8}

  - name: SLAVE_CURRENTS
    base_id: 0x200
    link: can
    direction: slave_to_host
    description: The slave's two motor currents and supply voltage.
    fields:
      - {name: current, type: "i16[2]", unit: A, scale: 0.001, range: [-32.0, 32.0]}
      - {name: supply, type: u16, unit: V, scale: 0.01, range: [0.0, 655.35]}
      - {name: counter, type: u8}

  - name: SLAVE_STATUS
    base_id: 0x280
    link: can
    direction: slave_to_host
    description: The slave's heartbeat. spec_hash16 (low 16 bits of the spec hash) catches a slave built from another spec.
    fields:
      - {name: state, type: u8, enum: slave_state}
      - {name: faults, type: u8, flags: slave_faults}
      - {name: uptime, type: u24, unit: s, scale: 0.1, range: [0, 1677721.5], description: "time since the slave started (the firmware sends it modulo 2^24 tenths, wrapping after 19.4 days; 8 CAN bytes hold no more)"}
      - {name: spec_hash16, type: u16}
      - {name: counter, type: u8}

  - name: SLAVE_PARAM_SET
    base_id: 0x300
    link: can
    direction: host_to_slave
    description: Set one of the slave's loop parameters (param ids as for the host); the slave answers SLAVE_PARAM_VALUE.
    fields:
      - {name: param, type: u8, enum: param_id}
      - {name: value, type: f32}
      - {name: get_only, type: u8, description: "1 to read without setting"}
      - {name: counter, type: u8}

  - name: SLAVE_PARAM_VALUE
    base_id: 0x380
    link: can
    direction: slave_to_host
    description: A slave parameter's current value.
    fields:
      - {name: param, type: u8, enum: param_id}
      - {name: value, type: f32}
      - {name: ok, type: u8, description: "1 when the parameter exists and was set/read"}
      - {name: counter, type: u8}
