# The mine of mine.yaml explored by a mixed team (issue 14): the tracked robot with its rotating
# LMS151 and LIDAR odometry in the main drift, and a hexapod with its D435 and tracking camera
# at the mouth of the drift north of it, sharing one 15 cm map lattice over the simulated radio
# (`hexdrake explore --scenario mine-mixed`; a robot's platform keys are its platform's:
# hexdrake.team.robots).
name: mine-mixed
terrain:
  kind: mine
  size: [64.0, 42.0]
  resolution: 0.05
  seed: 1
robot:
  platform: tracked
  start: [1.5, 21.0, 0.0]
robots:
  - {name: tracked}
  - {name: hexapod, platform: hexapod, start: [2.0, 31.0, 0.0]}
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
