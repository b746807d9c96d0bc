# A few square metres of concrete panels inside a wall: the CI's end-to-end exploration.
name: tiny
terrain:
  kind: chimney
  size: [4.0, 3.0]
  seed: 1
  chimney:
    chimney_radius: 0.0
    step_fraction: 0.0
robot:
  start: [1.0, 1.0, 0.0]
mapping:
  resolution: 0.075
  max_step: 0.08
  sensor_range: 3.0
simulation:
  time_step: 0.004  # s: 4 ms runs ~2x faster than the 2 ms walking default (docs/robot.md)
time_limit_s: 300
