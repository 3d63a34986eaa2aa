# A short roadway for fast tests (tunnelbot world file): 14 m, props, one debris pile,
# one obstacle and a 4 m featureless stretch. Units SI (m, rad).
seed: 7
length: 14.0
curvature: 0.03
curve_start: 3.0
curve_length: 4.0
slope: 0.03
section: arch
width: 3.6
height: 3.0
wall_roughness: 0.04
support_kind: props
support_spacing: 1.5
support_start: 1.0
featureless_start: 7.5
featureless_length: 4.0
wall_resolution: 0.12
floor_resolution: 0.06
debris:
  - {s: 4.5, offset: 0.8, length: 1.2, width: 0.8, height: 0.3}
obstacles:
  - {s: 12.8, offset: 0.0, kind: box, length: 0.4, width: 0.6, height: 0.4}
