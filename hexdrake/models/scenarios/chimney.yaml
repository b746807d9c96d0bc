# Concrete panels near a chimney (thesis 5.5.2, Table 7): joints, cracks and misaligned panel
# edges, some too high to step over.
name: chimney
terrain:
  kind: chimney
  size: [12.0, 10.0]
  seed: 0
robot:
  start: [1.0, 1.0, 0.0]
mapping:
  resolution: 0.075
  max_step: 0.08
  sensor_range: 3.0
simulation:
  time_step: 0.004  # s: 4 ms runs ~2x faster than the 2 ms walking default (docs/robot.md)
time_limit_s: 3600
