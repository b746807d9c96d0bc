# The small mine of mine-small.yaml explored by a mixed team (issue 14): the tracked robot with
# its rotating LMS151 and LIDAR odometry in the middle drift, and a hexapod with its D435 and
# tracking camera at the mouth of the drift north of it, on one 15 cm map lattice (a robot's
# platform keys are its platform's: hexdrake.team.robots).
name: mine-small-mixed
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
robots:
  - {name: tracked}
  - {name: hexapod, platform: hexapod, start: [2.0, 9.8, 0.0]}
mapping:
  c_min: 3
  sensor_range: 8.0
simulation:
  fidelity: kinematic
time_limit_s: 900
