# A small corridor (9 x 7.5 m: a loop of 2 m corridors around an inner wall, obstacles against
# the walls) for tests and quick demos; the RGB-D range is cut to 2.5 m as in thesis 5.5.1.
name: corridor-small
terrain:
  kind: corridor
  size: [9.0, 7.5]
  seed: 0
  corridor:
    width: 2.0
    pitch: 2.8
robot:
  start: [1.7, 2.35, 0.0]
mapping:
  resolution: 0.075
  max_step: 0.08
  sensor_range: 2.5
simulation:
  time_step: 0.004  # s: 4 ms runs ~2x faster than the 2 ms walking default (docs/robot.md)
time_limit_s: 900
