# Flat ground, for walking demos and tests.
name: flat
terrain:
  kind: flat
  size: [8.0, 8.0]
robot:
  start: [1.0, 4.0, 0.0]
time_limit_s: 60
