# The mine (issue 12, thesis 5.6: like the DARPA SubT STIX mine): 64 x 42 m of rock, a 3 m main
# drift with rails along x, side drifts every 10 m, crosscuts every ~12 m, rubble piles, a rough
# floor rising 2 % along x and a roof 2-3 m above it. The tracked robot with its rotating
# LMS151 (range cut to 10 m), 15 cm map, LIDAR odometry.
name: mine
terrain:
  kind: mine
  size: [64.0, 42.0]
  resolution: 0.05
  seed: 1
robot:
  platform: tracked
  start: [1.5, 21.0, 0.0]
mapping:
  c_min: 3
  sensor_range: 10.0
  # The explorer plans over the robot-centred cache window (4.3.1): a frontier outside it fails
  # `goal outside map`. With the default 20 m window the mine's far frontiers all did (the
  # exploration ended at coverage 0.55 with them blacklisted), with 70 m those at the other end
  # (0.925). 130 m holds the whole mine from anywhere in it: 867 cells a side at 15 cm.
  window_size: 130.0
simulation:
  fidelity: kinematic
time_limit_s: 3600
