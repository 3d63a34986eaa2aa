# tunnelbot wire protocol — the single source of truth.
#
# Everything else is generated from or checked against this file: the Python message
# classes and codec, the boards' C (firmware_protocol/generated/), the Markdown reference
# (generated/protocol.md, the document a client is written from), the CAN database (.dbc)
# and the test vectors. Change it, regenerate, and the spec hash changes, so a PC and a
# board built from different versions refuse each other at HELLO ("spec mismatch").
#
# Field types: u8 u16 u24 u32 u64 i8 i16 i24 i32 i64 f32 f64, an array TYPE[N] (quote it in
# a flow mapping: "i16[2]"), or "str[N]" (UTF-8, zero-padded to N bytes). All integers are little-endian on the wire.
# A field's Python value is in `unit`; the wire carries round(value / scale) in `type`.
# `range` is in `unit` and is checked on encode (and on decode: an out-of-range value on
# the wire is refused). `enum` names a table below; `flags` names a bit table. `meanings`
# (optional, in enums and flags) says what each value means; the reference prints it.
# protocol_version changes only with the frame header or HELLO's layout (what two ends
# built from different specs must still read); every other change shows in the spec hash.

protocol_version: 1

serial:
  description: PC <-> host board, UART 8N1, COBS-framed with a 0x00 delimiter.
  default_baudrate: 1000000
  # the largest payload a receiver accepts (LOG's); every serial message must fit it
  max_payload: 97
  boot_time: 0.05            # s from power-on or reset until the board's HELLO; it does not listen before
  board_heartbeat_rate: 10.0 # Hz, the board's own HEARTBEAT
  pc_heartbeat_period: 0.02  # s, what a PC should beat at (the board needs one within watchdog_timeout)
  hello_retry_period: 0.25   # s, a PC repeats its HELLO this often until the board answers

can:
  description: host board <-> slave boards, classic CAN 2.0A (11-bit ids), 8-byte payloads.
  default_bitrate: 1000000
  slave_ids: [1, 2, 3]
  host_command_rate: 100.0   # Hz, SLAVE_TARGETS from the host to each slave
  slave_status_rate: 10.0    # Hz, each slave's SLAVE_STATUS
  slave_timeout: 0.1         # s without any frame from a slave: the host reports slave_lost and stops
  slave_host_timeout: 0.1    # s without SLAVE_TARGETS: a slave holds its motors at zero speed
  # The host firmware's wiring, in the motor order every six-motor field uses. `inverted`:
  # the motor turns backwards when the robot part moves forward / up, so the host negates
  # its target on CAN, and its encoder counts and current come back negated too.
  motors:
    - {name: left_track, kind: track, slave: 1, channel: 0, inverted: false}
    - {name: right_track, kind: track, slave: 1, channel: 1, inverted: true}
    - {name: front_left_flipper, kind: flipper, slave: 2, channel: 0, inverted: false}
    - {name: front_right_flipper, kind: flipper, slave: 2, channel: 1, inverted: true}
    - {name: rear_left_flipper, kind: flipper, slave: 3, channel: 0, inverted: false}
    - {name: rear_right_flipper, kind: flipper, slave: 3, channel: 1, inverted: true}

enums:
  board_kind:
    description: What kind of device sent a HELLO.
    values: {host: 0, slave: 1, simulator: 2, pc: 3}
    meanings:
      host: the robot's host board
      slave: a slave board (reserved; slaves speak CAN only)
      simulator: the host-board twin (hil_mocks)
      pc: the PC opening the link
  control_mode:
    description: How a motor's target is interpreted.
    values: {"off": 0, velocity: 1, position: 2}  # quoted: YAML 1.1 reads a bare off as false
    meanings:
      "off": motor unpowered, target ignored
      velocity: target is a speed (m/s for tracks, rad/s for flippers)
      position: target is an arm angle in rad (flippers only; a track in position mode is refused, bad_value)
  estop_source:
    description: Who asked for an emergency stop.
    values: {pc: 0, operator_button: 1, supervisor: 2}
  nack_code:
    description: Why the host refused a frame. A NACK answers a frame whose CRC is good (so its seq and id are trusted) that the board did not act on; a frame whose CRC fails is dropped unanswered.
    values:
      unknown_message: 1
      bad_value: 2
      estopped: 3
      unknown_param: 4
      read_only_param: 5
      bad_length: 6
      not_ready: 7
      no_hello: 8
      spec_mismatch: 9
    meanings:
      unknown_message: the message id is not in this spec, or it is a message the PC must not send (TELEMETRY, PARAM_VALUE, ACK, NACK, FAULT, LOG)
      bad_value: a field the spec does not allow (outside its range, a NaN or infinite float, an undefined enum value or flag bit, bytes after a string's terminator), or a value the command does not allow (a track in position mode, a SET_PARAM value outside the parameter's range)
      estopped: MOTOR_TARGETS while the e-stop is latched
      unknown_param: GET_PARAM or SET_PARAM of a parameter id that is not in the parameter table
      read_only_param: SET_PARAM of a read-only parameter
      bad_length: the len byte or the payload size is not the message's size
      not_ready: MOTOR_TARGETS while no PC HEARTBEAT arrived within watchdog_timeout
      no_hello: MOTOR_TARGETS, SET_PARAM or CLEAR_ESTOP before the PC's HELLO since the board started
      spec_mismatch: MOTOR_TARGETS, SET_PARAM or CLEAR_ESTOP after a PC HELLO with another spec hash or protocol version (until a matching HELLO), or any frame whose header names another protocol version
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
    meanings:
      board_reset: "the board restarted (sent after its boot HELLO, not after power-on); detail: 1 reset line, 2 brownout"
      watchdog_stop: "no PC heartbeat for watchdog_timeout: targets to zero; detail: watchdog_timeout in ms"
      overcurrent: "a slave holds a motor at its current limit; source: the slave; detail: its first motor's index"
      slave_lost: "a slave silent for slave_timeout: targets to zero; source: the slave; detail: ms since its last frame"
      can_bus_off: "a slave reports CAN bus-off; source: the slave; detail: 0"
      encoder_fault: "a driven motor's encoder does not move; source: the slave; detail: its first motor's index"
      range_stop: "obstacle closer than range_stop_distance while driving forward; detail: the range in mm"
      tilt_limit: "reserved for a tilt-limit stop (the reference firmware does not send it)"
      brownout: "reserved for a supply brownout warning (the reference firmware does not send it)"
      slave_spec_mismatch: "a slave built from another spec (SLAVE_STATUS.spec_hash16 differs); source: the slave; detail: its spec_hash16"
  log_level:
    description: Severity of a LOG message.
    values: {debug: 0, info: 1, warning: 2, error: 3}
  param_id:
    description: Parameters held by the host board (values are float32 in SI units; see the parameter table).
    values:
      track_kp: 1
      track_ki: 2
      track_kd: 3
      flipper_kp: 4
      flipper_ki: 5
      flipper_kd: 6
      watchdog_timeout: 7
      telemetry_rate: 8
      range_stop_distance: 9
      max_track_speed: 10
      slave_report_rate: 11
      max_flipper_speed: 12
      flipper_min_angle: 13
      flipper_max_angle: 14
  slave_state:
    description: A slave board's state machine.
    values: {boot: 0, ready: 1, running: 2, fault: 3, bus_off: 4}

# One entry per param_id: unit, the value the board boots with, the inclusive range SET_PARAM
# accepts (compared as float32: the bound itself is accepted), whether SET_PARAM may change it,
# and which slaves the host forwards it to (SLAVE_PARAM_SET).
parameters:
  track_kp: {unit: V/(m/s), default: 20.0, range: [0.0, 10000.0], forwarded_to: track, description: track speed loop proportional gain}
  track_ki: {unit: V/m, default: 150.0, range: [0.0, 100000.0], forwarded_to: track, description: track speed loop integral gain}
  track_kd: {unit: V/(m/s^2), default: 0.0, range: [0.0, 1000.0], forwarded_to: track, description: track speed loop derivative gain}
  flipper_kp: {unit: V/rad, default: 400.0, range: [0.0, 100000.0], forwarded_to: flipper, description: flipper position loop proportional gain}
  flipper_ki: {unit: V/(rad s), default: 200.0, range: [0.0, 100000.0], forwarded_to: flipper, description: flipper position loop integral gain}
  flipper_kd: {unit: V/(rad/s), default: 5.0, range: [0.0, 1000.0], forwarded_to: flipper, description: flipper position loop derivative gain}
  watchdog_timeout: {unit: s, default: 0.1, range: [0.005, 10.0], description: the motors stop this long after the PC's last HEARTBEAT}
  telemetry_rate: {unit: Hz, default: 100.0, range: [1.0, 1000.0], description: TELEMETRY rate}
  range_stop_distance: {unit: m, default: 0.35, range: [0.0, 10.0], description: hardware stop when driving forward closer than this to an obstacle}
  max_track_speed: {unit: m/s, default: 1.0, range: [0.01, 5.0], forwarded_to: track, description: track targets are clamped to plus or minus this (ACK flag track_speed_limited)}
  slave_report_rate: {unit: Hz, default: 100.0, range: [1.0, 1000.0], forwarded_to: all, description: rate of the slaves' SLAVE_ENCODERS and SLAVE_CURRENTS}
  max_flipper_speed: {unit: rad/s, default: 1.0, range: [0.01, 20.0], forwarded_to: flipper, description: flipper speed targets are clamped to plus or minus this (ACK flag flipper_speed_limited); position moves no faster}
  flipper_min_angle: {unit: rad, default: -1.5708, range: [-3.2, 3.2], read_only: true, description: lowest flipper position target (mechanical stop); lower targets are clamped to it (ACK flag flipper_angle_limited)}
  flipper_max_angle: {unit: rad, default: 1.5708, range: [-3.2, 3.2], read_only: true, description: highest flipper position target (mechanical stop); higher targets are clamped to it (ACK flag flipper_angle_limited)}

flags:
  status:
    description: TELEMETRY status bits.
    bits:
      estop: 0
      watchdog_stop: 1
      range_stop: 2
      motors_enabled: 3
      slave1_ok: 4
      slave2_ok: 5
      slave3_ok: 6
      tilt_valid: 7
      range_valid: 8
      overcurrent: 9
      encoder_fault: 10
    meanings:
      estop: e-stop latched; cleared only by CLEAR_ESTOP
      watchdog_stop: motors stopped because the PC heartbeat stopped; cleared by the next accepted MOTOR_TARGETS
      range_stop: "hardware stop: obstacle closer than range_stop_distance while driving forward"
      motors_enabled: an accepted MOTOR_TARGETS is in force with at least one motor not off
      slave1_ok: slave 1 heard within slave_timeout
      slave2_ok: slave 2 heard within slave_timeout
      slave3_ok: slave 3 heard within slave_timeout
      tilt_valid: pitch and roll hold a tilt-sensor reading (else 0)
      range_valid: range holds a range-sensor reading (else 0)
      overcurrent: a slave reports a motor at its current limit
      encoder_fault: a slave reports a driven motor whose encoder does not move
  ack_flags:
    description: What the board changed in a command it accepted (ACK.flags); 0 when it took the command as sent.
    bits:
      track_speed_limited: 0
      flipper_speed_limited: 1
      flipper_angle_limited: 2
      range_stop_held: 3
    meanings:
      track_speed_limited: a track velocity was beyond max_track_speed and is driven at plus or minus max_track_speed
      flipper_speed_limited: a flipper velocity target was beyond max_flipper_speed and is clamped to it
      flipper_angle_limited: a flipper position target was outside [flipper_min_angle, flipper_max_angle] and is clamped to it
      range_stop_held: the tracks were asked forward while the range stop holds; the track targets stay at zero
  slave_faults:
    description: SLAVE_STATUS fault bits.
    bits:
      overcurrent: 0
      encoder_fault: 1
      host_timeout: 2
      undervoltage: 3
    meanings:
      overcurrent: a motor held at its current limit
      encoder_fault: a motor driven hard whose encoder does not move
      host_timeout: no SLAVE_TARGETS for slave_host_timeout; the motors are held at zero speed
      undervoltage: reserved for a low-supply warning (the reference slave firmware does not raise it)

messages:
  # ---------------------------------------------------------------- serial: PC <-> host
  - name: HELLO
    id: 0x01
    link: serial
    direction: both
    description: Sent by the board as its first frame after power-on or a reset, and by the PC to open the link; the board answers every HELLO with its own. Its CRC is seeded with 0 and its layout never changes, so two ends built from different specs read each other's HELLO and refuse each other naming both hashes. The board accepts MOTOR_TARGETS, SET_PARAM and CLEAR_ESTOP only after a PC HELLO whose protocol_version and spec_hash match its own.
    fields:
      - {name: protocol_version, type: u8, description: "protocol_version of the sender's spec"}
      - {name: spec_hash, type: u32, description: "the sender's spec hash (CRC-32C of the canonical spec)"}
      - {name: board_kind, type: u8, enum: board_kind, description: "pc from the PC"}
      - {name: board_id, type: u8, description: "0 for the host (and from the PC), the slave id for a slave"}
      - {name: firmware_version, type: "str[16]", description: "the sender's software version, e.g. 1.4.2 (free text; the board ignores the PC's)"}
      - {name: uptime, type: u32, unit: s, scale: 0.001, range: [0, 4294967.295], description: "time since the sender started (the board's goes back after a reset; the PC may send 0)"}

  - name: HEARTBEAT
    id: 0x02
    link: serial
    direction: both
    description: Periodic keep-alive, both ways, never answered. The host stops the motors when the PC's heartbeats stop for watchdog_timeout.
    fields:
      - {name: sender_time, type: u64, unit: us, description: "the sender's monotonic clock"}
      - {name: echo_time, type: u64, unit: us, description: "sender_time of the last heartbeat received from the other end (for round-trip time), 0 if none"}

  - name: MOTOR_TARGETS
    id: 0x10
    link: serial
    direction: pc_to_board
    ack: true
    description: Targets for all six motors, in the robot's sense (positive forward, arms up). Tracks run in velocity mode (or off); flippers in position, velocity or off. Values beyond the board's limits are clamped and the ACK says so (ACK.flags). An accepted target clears a watchdog stop.
    fields:
      - {name: track_mode, type: "u8[2]", enum: control_mode, description: "left and right track mode"}
      - {name: track_velocity, type: "i16[2]", unit: m/s, scale: 0.001, range: [-5.0, 5.0], description: "left and right track surface speed, positive forward"}
      - {name: flipper_mode, type: "u8[4]", enum: control_mode, description: "front-left, front-right, rear-left, rear-right flipper mode"}
      - {name: flipper_target, type: "i16[4]", unit: rad or rad/s, scale: 0.001, range: [-3.2, 3.2], description: "arm angle (position mode, 0 = along the track, positive up) or angular speed (velocity mode)"}

  - name: ESTOP
    id: 0x11
    link: serial
    direction: pc_to_board
    ack: true
    description: Latch the emergency stop; motors off until CLEAR_ESTOP. Fail-safe - a frame with this id and a good CRC latches the stop whatever else it holds (a wrong length, an undefined source, no HELLO yet) and is ACKed.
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
      - {name: encoder, type: "i32[6]", unit: ticks, description: "accumulated quadrature counts per motor, in the motor's own sense (an inverted motor counts down while its part moves forward / up); wraps at 2^31; restart from the slaves' counts after a board reset"}
      - {name: current, type: "i16[6]", unit: A, scale: 0.001, range: [-32.0, 32.0], description: "motor currents, in the motor's own sense"}
      - {name: pitch, type: i16, unit: rad, scale: 0.0001, range: [-3.1416, 3.1416], description: "body pitch from the tilt sensor, positive nose down (REP-103 about y)"}
      - {name: roll, type: i16, unit: rad, scale: 0.0001, range: [-3.1416, 3.1416], description: "body roll, positive left side up (about x)"}
      - {name: range, type: u16, unit: m, scale: 0.001, range: [0.0, 65.535], description: "forward range sensor distance (valid when status.range_valid, else 0)"}
      - {name: status, type: u16, flags: status}

  - name: SET_PARAM
    id: 0x30
    link: serial
    direction: pc_to_board
    ack: true
    description: Set a host parameter; answered by PARAM_VALUE with the value now held, then ACK; or by NACK (never clamped).
    fields:
      - {name: param, type: u16, enum: param_id}
      - {name: value, type: f32}

  - name: GET_PARAM
    id: 0x31
    link: serial
    direction: pc_to_board
    ack: true
    description: Read a host parameter; answered by PARAM_VALUE, then ACK; or by NACK.
    fields:
      - {name: param, type: u16, enum: param_id}

  - name: PARAM_VALUE
    id: 0x32
    link: serial
    direction: board_to_pc
    description: A parameter's current value (the answer to GET_PARAM and SET_PARAM).
    fields:
      - {name: param, type: u16, enum: param_id}
      - {name: value, type: f32}

  - name: ACK
    id: 0x40
    link: serial
    direction: board_to_pc
    description: A command was accepted; flags say what the board changed in it.
    fields:
      - {name: acked_id, type: u8, description: "message id of the command"}
      - {name: acked_seq, type: u16, description: "frame sequence number of the command"}
      - {name: flags, type: u8, flags: ack_flags, description: "0 when the command was taken as sent"}

  - name: NACK
    id: 0x41
    link: serial
    direction: board_to_pc
    description: A frame with a good CRC was refused, with the reason. The board acted on nothing in it.
    fields:
      - {name: acked_id, type: u8, description: "message id of the refused frame (whatever it was, even one not in the spec)"}
      - {name: acked_seq, type: u16, description: "its frame sequence number"}
      - {name: code, type: u8, enum: nack_code}

  - name: FAULT
    id: 0x50
    link: serial
    direction: board_to_pc
    description: A fault or reset the board detected.
    fields:
      - {name: code, type: u16, enum: fault_code}
      - {name: source, type: u8, description: "0 for the host, the slave id for a slave"}
      - {name: detail, type: i32, description: "code-specific detail (see fault_code)"}
      - {name: board_time, type: u64, unit: us}

  - name: LOG
    id: 0x51
    link: serial
    direction: board_to_pc
    description: Board diagnostics text.
    fields:
      - {name: level, type: u8, enum: log_level}
      - {name: text, type: "str[96]", description: "UTF-8, cut at a character boundary"}

  # ------------------------------------------------------------- CAN: host <-> slaves
  # CAN id = base_id + slave id. Every frame ends with an 8-bit rolling counter per
  # (message, sender) so a receiver detects lost or repeated frames.
  - name: SLAVE_TARGETS
    base_id: 0x100
    link: can
    direction: host_to_slave
    description: Targets for the slave's two motors (channel 0, 1), sent at host_command_rate. Units as in MOTOR_TARGETS but in the motor's own sense - the host negates an inverted motor's target - and already clamped to the host's limits.
    fields:
      - {name: mode, type: "u8[2]", enum: control_mode}
      - {name: target, type: "i16[2]", unit: m/s or rad or rad/s, scale: 0.001, range: [-5.0, 5.0]}
      - {name: counter, type: u8}

  - name: SLAVE_ENCODERS
    base_id: 0x180
    link: can
    direction: slave_to_host
    description: The slave's two encoder counts (channel 0, 1; 24-bit, wrapping; the host accumulates the deltas), at slave_report_rate.
    fields:
      - {name: encoder, type: "i24[2]", unit: ticks}
      - {name: state, type: u8, enum: slave_state}
      - {name: counter, type: u8}

  - name: SLAVE_CURRENTS
    base_id: 0x200
    link: can
    direction: slave_to_host
    description: The slave's two motor currents (motor's own sense) and supply voltage, at slave_report_rate.
    fields:
      - {name: current, type: "i16[2]", unit: A, scale: 0.001, range: [-32.0, 32.0]}
      - {name: supply, type: u16, unit: V, scale: 0.01, range: [0.0, 655.35]}
      - {name: counter, type: u8}

  - name: SLAVE_STATUS
    base_id: 0x280
    link: can
    direction: slave_to_host
    description: The slave's heartbeat, at slave_status_rate. spec_hash16 (low 16 bits of the spec hash) catches a slave built from another spec.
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
