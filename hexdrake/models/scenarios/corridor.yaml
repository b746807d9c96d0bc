# Indoor corridors with obstacles against the walls (thesis 5.5.1, Table 7): the RGB-D range is
# cut to 2.5 m so one view never sees both walls.
name: corridor
terrain:
  kind: corridor
  size: [24.0, 9.0]
  seed: 0
  corridor:
    width: 2.0
    pitch: 3.0
robot:
  start: [3.0, 3.0, 0.0]
mapping:
  resolution: 0.075
  max_step: 0.08
  sensor_range: 2.5
  # Pose-drift process noise (not in the thesis): over ~50 m the tracking drift would otherwise
  # close side bays with misregistered walls (coverage 0.86 without it, 0.95 with it).
  variance_growth: 1.0e-3
simulation:
  time_step: 0.004  # s: 4 ms runs ~2x faster than the 2 ms walking default (docs/robot.md)
time_limit_s: 3600
