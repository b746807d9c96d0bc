# A 6 x 5 m patch of the chimney site for tests and quick demos.
name: chimney-small
terrain:
  kind: chimney
  size: [6.0, 5.0]
  seed: 0
  chimney:
    chimney_radius: 0.4
robot:
  start: [1.0, 1.0, 0.0]
mapping:
  resolution: 0.075
  max_step: 0.08
  sensor_range: 3.0
simulation:
  time_step: 0.004  # s: 4 ms runs ~2x faster than the 2 ms walking default (docs/robot.md)
time_limit_s: 900
