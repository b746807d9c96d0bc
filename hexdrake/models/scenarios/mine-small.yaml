# A small mine (issue 12, thesis 5.6) for tests: 15 x 12 m of rock, a 3 m main drift with rails,
# two side drifts 3.8 m off it, crosscuts, rubble, a rough floor and a roof 2-3 m above it. The
# tracked robot with its rotating LMS151 (range cut to 8 m), 15 cm map, LIDAR odometry.
name: mine-small
terrain:
  kind: mine
  size: [15.0, 12.0]
  resolution: 0.05
  seed: 3
  mine:
    drift_spacing: 3.8
    rubble_per_m2: 0.04
    crosscut_spacing: 5.0
robot:
  platform: tracked
  start: [1.5, 6.0, 0.0]
mapping:
  c_min: 3
  sensor_range: 8.0
simulation:
  fidelity: kinematic
time_limit_s: 900
