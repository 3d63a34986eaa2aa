# tunnelbot robot configuration — the shipped default.
# SI units throughout (m, s, rad) except where a key names a hardware unit (ticks).
# Frames follow REP-103: base x forward, y left, z up; camera optical z forward, x right, y down.
# Validate with:  tunnelbot config check FILE
name: tunnelbot-01

geometry:
  track_gauge: 0.50            # m, centre-to-centre of the two tracks
  steering_efficiency: 0.80    # measured turn rate / ideal no-slip turn rate (effective gauge = 0.625 m)
  sprocket_radius: 0.085       # m
  track_gear_ratio: 28.0       # motor turns per sprocket turn
  flipper_gear_ratio: 160.0    # motor turns per flipper-arm turn
  encoder_ticks_per_rev: 2048  # quadrature counts per motor turn (512-line encoder x4)
  track_length: 0.65           # m, ground contact of one track
  flipper_length: 0.30         # m, pivot to tip
  flipper_min_angle: -1.5708   # rad, arm pointing down (-90 deg)
  flipper_max_angle: 1.5708    # rad, arm pointing up (+90 deg)
  body_length: 0.80            # m
  body_width: 0.60             # m
  body_height: 0.30            # m
  mass: 65.0                   # kg

# The three slave boards on the CAN bus; each drives two motors and reads their encoders.
slaves:
  - {id: 1, name: tracks}
  - {id: 2, name: front-flippers}
  - {id: 3, name: rear-flippers}

motors:
  - {name: left_track,          slave: 1, channel: 0, inverted: false, max_current: 20.0}
  - {name: right_track,         slave: 1, channel: 1, inverted: true,  max_current: 20.0}
  - {name: front_left_flipper,  slave: 2, channel: 0, inverted: false, max_current: 8.0}
  - {name: front_right_flipper, slave: 2, channel: 1, inverted: true,  max_current: 8.0}
  - {name: rear_left_flipper,   slave: 3, channel: 0, inverted: false, max_current: 8.0}
  - {name: rear_right_flipper,  slave: 3, channel: 1, inverted: true,  max_current: 8.0}

sensors:
  # T_base_kinect: the depth (IR) camera's optical frame in the body frame. rpy (-pi/2, 0, -pi/2)
  # turns optical (z forward, x right, y down) into base (x forward, y left, z up): level, looking ahead.
  # Mounted pitched up 12 deg (roll -pi/2 + 0.2094): level, the 60 deg vertical field of view and the
  # 4.5 m depth range never reach the roof of a 3 m roadway (it would need 4.4 m ahead, 5.1 m away),
  # so the map has no roof and no cross-section; 12 deg up sees the crown from 2.8 m ahead and keeps
  # the floor in view from 1.4 m, where its incidence is still below the 75 deg of depth dropout.
  kinect:
    xyz: [0.30, 0.0, 0.45]
    rpy: [-1.3614, 0.0, -1.5708]
  tilt:
    mount: {xyz: [0.0, 0.0, 0.10], rpy: [0.0, 0.0, 0.0]}
    noise_std: 0.002           # rad
  range:
    mount: {xyz: [0.40, 0.0, 0.20], rpy: [0.0, 0.0, 0.0]}
    min_range: 0.05            # m
    max_range: 8.0             # m
    noise_std: 0.01            # m

# Kinect v2 calibration. Depth intrinsics and distortion are Table 1 of the primary source
# (k1 = "second order", k2 = "fourth order", k3 = "sixth order" radial terms). Its rotation
# R has 0.09998 where a rotation needs about 0.99998 (a typo), and its off-diagonal terms are
# symmetric rather than skew; the matrix below is the nearest rotation (polar decomposition)
# of the table with 0.99998 restored. Its translation T is taken as metres. The color
# camera has no intrinsics in the table: the values below are typical for a Kinect v2.
# Typical Kinect v2 IR distortion is nearer k1 0.09, k2 -0.27, k3 0.09; import a real
# calibration (iai_kinect2 files) rather than trusting these defaults.
kinect_calibration:
  source: "primary source, Table 1 (R re-orthonormalized)"
  depth:
    width: 512
    height: 424
    fx: 364.785
    fy: 365.491
    cx: 257.812
    cy: 207.425
    k1: -0.0410451
    k2: 0.271151
    p1: 0.0
    p2: 0.0
    k3: -0.0874618
  color:
    width: 1920
    height: 1080
    fx: 1081.37
    fy: 1081.37
    cx: 959.5
    cy: 539.5
  R_depth_color: [0.99999980, -0.00035939, -0.00051254,
                  0.00035967, 0.99999978, 0.00054950,
                  0.00051235, -0.00054968, 0.99999972]
  t_depth_color: [0.02504, 0.00179, 0.00229]   # m
  depth_shift: 0.0             # m, added to every depth reading
  depth_min: 0.5               # m, Kinect v2 valid range
  depth_max: 4.5               # m

devices:
  host_serial: /dev/ttyUSB0    # or a pyserial URL, or the pty path `tunnelbot sim` prints
  baudrate: 1000000            # bit/s, 8N1
  can_channel: socketcan:can0  # python-can INTERFACE:CHANNEL, for sniffing / direct slave access
  can_bitrate: 1000000         # bit/s, classic CAN
  kinect: "freenect2://"       # first Kinect v2; sim://HOST:PORT or replay://PATH for others

limits:
  max_track_speed: 1.0         # m/s
  max_linear_speed: 0.8        # m/s
  max_angular_speed: 1.2       # rad/s
  max_linear_accel: 0.8        # m/s^2
  max_angular_accel: 2.0       # rad/s^2
  max_flipper_speed: 1.0       # rad/s
  min_stop_distance: 0.35      # m, clearance kept ahead at rest
  braking_decel: 1.0           # m/s^2, stop distance = min + v*reaction + v^2/(2*decel)
  reaction_time: 0.15          # s
  max_pitch: 0.52              # rad (30 deg)
  max_roll: 0.35               # rad (20 deg)
  watchdog_timeout: 0.10       # s, the host board stops the motors without a heartbeat
  heartbeat_period: 0.02       # s
  link_timeout: 0.25           # s, the PC declares the link lost without telemetry

telemetry:
  rate: 100.0                  # Hz
