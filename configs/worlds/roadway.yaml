# A coal-mine roadway for the demo and the reconstruction benches (tunnelbot world file).
# Load with tunnelbot.hil_mocks.world_config.load_world(PATH); all units SI (m, rad).
# 80 m long: straight start, a gentle left curve, a 15 m featureless stretch (smooth walls,
# no props: ICP cannot observe translation along the axis there), props in rows, debris piles
# of known volume, a timber chock and a barrel as obstacles.
seed: 42
length: 80.0
curvature: 0.025          # 1/m (40 m radius), turns left ...
curve_start: 12.0         # ... from 12 m ...
curve_length: 20.0        # ... to 32 m (0.5 rad total)
slope: 0.04               # rad, climbing
cross_slope: 0.02         # rad, left side up
undulation: 0.06          # m
floor_roughness: 0.015    # m RMS
section: arch
width: 4.2
height: 3.2
arch_rise: 1.3
wall_roughness: 0.05      # m RMS
support_kind: props       # hydraulic props carrying a crossbar
support_spacing: 1.2
support_start: 2.0
prop_radius: 0.09
featureless_start: 40.0
featureless_length: 15.0
debris:
  - {s: 8.0,  offset: 0.9,  length: 1.6, width: 1.1, height: 0.40, roughness: 0.25}
  - {s: 26.0, offset: -1.0, length: 1.2, width: 0.9, height: 0.30, roughness: 0.20}
  - {s: 62.0, offset: 0.6,  length: 2.0, width: 1.4, height: 0.45, roughness: 0.30}
obstacles:
  - {s: 34.0, offset: -0.3, kind: box, length: 0.5, width: 0.8, height: 0.35, yaw: 0.3}
  - {s: 70.0, offset: 1.1,  kind: cylinder, length: 0.6, height: 0.9}
