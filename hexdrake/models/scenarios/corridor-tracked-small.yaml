# The tracked robot (issue 12) in the small corridor (9 x 7.5 m, clean 2 m corridors): the
# rotating LMS151 maps at 15 cm with its range cut to 5 m; kinematic fidelity (docs/tracked.md).
name: corridor-tracked-small
terrain:
  kind: corridor
  size: [9.0, 7.5]
  seed: 0
  corridor:
    width: 2.0
    pitch: 2.8
    obstacles_per_m: 0.0  # clean 2 m corridors (see docs/tracked.md: narrowings at 15 cm)
robot:
  platform: tracked
  start: [1.7, 2.35, 0.0]
mapping:
  c_min: 3  # cells: 45 cm of frontier at 15 cm cells (the hexapod's 5 cells are 37 cm)
  sensor_range: 5.0
simulation:
  fidelity: kinematic
time_limit_s: 600
