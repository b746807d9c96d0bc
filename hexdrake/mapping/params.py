"""Parameters of the elevation map (thesis 4.3, Table 7), one dataclass, loadable from a scenario."""

from dataclasses import dataclass


@dataclass
class MapParams:
    resolution: float = 0.075  # m, cell size (thesis Table 7: 75 mm for the hexapod)
    window_size: float = 20.0  # m, side of the robot-centred cache window (QPTRmatrix, 4.3.1)
    sensor_range: float = 3.0  # m, points farther than this from the sensor are dropped (Table 7)
    max_step: float = 0.08  # m, g_max of eq. (24) (Table 7: 80 mm, 120 mm on grass)
    robot_radius: float = 0.25  # m, radius for growing untraversable cells (4.3.2)
    d: float = 0.07  # cost decrease per cell of distance (Algorithm 1, Fig. 15, at 10 cm)
    d_obs: float = 0.7  # cost of untraversable/unknown cells (Algorithm 1, Fig. 15)
    c_radius: float = 0.5  # m, cluster radius of Algorithm 2 (ERRATA 6)
    c_min: int = 5  # cells, smallest cluster kept (ERRATA 6)
    visited_radius: float = 0.25  # m, frontier rule 4 (ERRATA 5: default the robot radius)
    # Height standard deviation of the D435 model of ERRATA 3: sigma = a + b (d - c)^2 + lateral d.
    noise_a: float = 0.000611  # m
    noise_b: float = 0.003587  # 1/m
    noise_c: float = 0.3515  # m
    noise_lateral: float = 0.01576  # m per m of depth
    # Self-filter: points within body_radius (horizontally) of the robot centre and higher than
    # body_height below the sensor are the robot's own body and legs (dropped).
    body_radius: float = 0.2  # m
    body_height: float = 0.25  # m, below the sensor origin
    tile_cells: int = 8  # cells per side of a quadtree leaf tile (docs/mapping.md: benchmark)
    # Not in the thesis: variance added to the window's known cells per metre travelled, so a
    # drifting pose estimate lets new measurements override old ones (0 = eq. 22-23 alone).
    variance_growth: float = 0.0  # m^2 per m
    # Not in the thesis (ETH's elevation mapping has the like: a Mahalanobis threshold): a reading
    # this many combined sigmas from its cell is not averaged in; the one with the smaller
    # variance (the nearer view) is kept. 0 = eq. (22)-(23) always. docs/mapping.md.
    conflict_gate: float = 3.0
