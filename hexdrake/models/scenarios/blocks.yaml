# Irregular wooden blocks of 1-6 cm on a flat floor (the thesis's lab trail, 5.4).
name: blocks
terrain:
  kind: blocks
  size: [8.0, 8.0]
robot:
  start: [1.0, 4.0, 0.0]
time_limit_s: 60
