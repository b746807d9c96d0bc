# A 6 x 5 m corner of the yard for tests and quick demos.
name: yard-small
terrain:
  kind: yard
  size: [6.0, 5.0]
  seed: 0
  yard:
    structure_size: [1.2, 0.8]
robot:
  start: [1.0, 1.0, 0.0]
mapping:
  resolution: 0.075
  max_step: 0.12
  sensor_range: 3.0
simulation:
  time_step: 0.004  # s: 4 ms runs ~2x faster than the 2 ms walking default (docs/robot.md)
time_limit_s: 900
