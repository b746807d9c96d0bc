# A winding mine tunnel with side drifts and rubble (thesis 5.6, DARPA SubT).
name: tunnel
terrain:
  kind: tunnel
  size: [20.0, 16.0]
  seed: 0
robot:
  start: [1.5, 8.0, 0.0]
mapping:
  resolution: 0.075
  max_step: 0.08
  sensor_range: 3.0
simulation:
  time_step: 0.004  # s: 4 ms runs ~2x faster than the 2 ms walking default (docs/robot.md)
time_limit_s: 3600
