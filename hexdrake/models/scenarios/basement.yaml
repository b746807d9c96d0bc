# The basement (issue 12, thesis 5.6): indoor corridors with obstacles standing against the walls,
# and a pair of them leaving a 0.85 m narrowing (narrowings, below); the LIDAR's range cut to 3 m
# (a tiled floor's low remission, as in the thesis). The tracked robot at 5 cm cells: at 15 cm the
# wall's neighbour cell and the 0.32 m growth close a 0.85 m passage (docs/tracked.md).
name: basement
terrain:
  kind: corridor
  size: [12.0, 9.0]
  seed: 2
  corridor:
    width: 1.8
    pitch: 3.0
    obstacles_per_m: 0.3
    min_passage: 0.85
    # one pair of obstacles leaving exactly 0.85 m (the thesis's narrowing under 90 cm; this
    # seed's random obstacles are all single, the narrowest leaving 1.08 m)
    narrowings: 1
robot:
  platform: tracked
  start: [3.0, 3.0, 0.0]
  tracked: {footprint_margin: 0.02}
mapping:
  resolution: 0.05
  c_min: 6
  sensor_range: 3.0
  # every unknown cell is a frontier: at 5 cm a 3 m LIDAR leaves single cells of floor unswept
  # between its scan planes, a fifth of the floor, which the hole rule (0.05 m^2 = 20 cells
  # here) took for explored (the run ended at coverage 0.78-0.87; with 0: 1.000, docs/tracked.md)
  max_hole_m2: 0.0
simulation:
  fidelity: kinematic
time_limit_s: 1800
