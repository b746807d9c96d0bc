"""Parameters of the elevation map (thesis 4.3, Table 7), one dataclass, loadable from a scenario."""

import math
from dataclasses import dataclass

MAX_TILE_CELLS = 64  # a tile of 64 x 64 cells is 40 kB; docs/mapping.md measured 4-32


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
    # The sensor's noise model (issue 12): "d435" the depth camera's above, "lidar" a LIDAR's
    # range error along the beam and pointing error across it (fusion.lidar_height_sigma; the
    # tracked platform's default, from its LMS151's range_sigma and systematic_error).
    noise_model: str = "d435"
    lidar_range_sigma: float = 0.012  # m, 1-sigma statistical range error (LMS151 datasheet)
    lidar_systematic: float = 0.03  # m, +- systematic range error (a bias)
    lidar_angular_sigma: float = 0.003  # rad, the beam's pointing error: the pose's attitude
    # The slope a return's horizontal error is seen through in its height (fusion.
    # lidar_height_sigma): at a wall's edge a return a few cm off is a wall's height off, and
    # the map cannot tell an edge from flat ground. 1: as on a 45 deg slope (the height variance
    # is then the return's whole position variance); 0: the height error alone.
    lidar_edge_slope: float = 1.0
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
    # Not in the thesis (ETH's traversability filters): a least-squares plane over the robot's
    # footprint (a square of 2 k + 1 cells, k = floor(slope_radius / resolution)) at every
    # cell; a plane steeper than max_slope_deg or heights leaving it by more than max_roughness
    # (RMS) make the cell untraversable. The hexapod's limits are what its gait holds, measured
    # with `hexdrake walk` on ramps (docs/robot.md). slope_filter: false = eq. (24) alone.
    slope_filter: bool = True
    max_slope_deg: float = 13.0  # deg; docs/robot.md: turns in place on 12.5 (13.75 rocks 30)
    max_roughness: float = 0.04  # m, RMS residual of the footprint plane
    slope_radius: float = 0.19  # m, half-side of the footprint window (feet at +-0.16/0.19 m)
    slope_min_known: float = 0.5  # fraction of the window known before a cell is judged
    # m, too steep or rough cells grow by this (the path follower's error), not robot_radius:
    # their judgement spans the footprint already
    slope_margin: float = 0.1
    # Roofs (issue 12; ETH elevation_mapping's ignore_points_above): points higher than this
    # above the robot's base frame origin are ignored (0: none is). With min_clearance > 0 the
    # map keeps per cell the floor (the highest point up to the base origin's height plus
    # max_step) and the lowest overhead point above it; a cell whose clearance (overhead -
    # floor) is below min_clearance is untraversable (grown as a step). 0: no clearance layer.
    max_height_above_robot: float = 0.0  # m
    min_clearance: float = 0.0  # m, the platform's height plus a margin
    # the floor cut rises by this per metre from the robot (a mine's grade: its floor 10 m ahead
    # is not overhead); below the cut a low beam far off is a block, its edges steps
    floor_cut_slope: float = 0.0
    # Not in the thesis (explore_lite's min_frontier_size is the like): an unknown patch of at
    # most this area enclosed by known cells (a cell no point fell in, among measured ones) is
    # no frontier: nothing is to be explored there, and a re-fusion of the SLAM back end makes
    # and fills such holes, so their frontiers came and went (0: every unknown cell counts)
    max_hole_m2: float = 0.05  # m^2 (8 cells at 7.5 cm, 2 at 15 cm)

    def hole_cells(self) -> int:
        """The largest enclosed unknown patch, in cells, that is no frontier (max_hole_m2)."""
        return int(math.floor(self.max_hole_m2 / self.resolution**2 + 1e-9))


def validate_params(p: MapParams) -> None:
    """Raise ValueError naming the first MapParams field out of its domain."""
    positive = ("resolution", "window_size", "sensor_range", "max_step", "d", "c_radius")
    for name in positive:
        v = getattr(p, name)
        if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
            raise ValueError(f"MapParams.{name} must be a finite number > 0, got {v!r}")
    non_negative = ("robot_radius", "d_obs", "visited_radius", "body_radius", "body_height")
    non_negative += ("noise_a", "noise_b", "noise_c", "noise_lateral", "variance_growth")
    non_negative += ("conflict_gate", "max_height_above_robot", "min_clearance")
    non_negative += ("floor_cut_slope", "lidar_range_sigma", "lidar_systematic")
    non_negative += ("lidar_angular_sigma", "lidar_edge_slope", "max_hole_m2")
    for name in non_negative:
        v = getattr(p, name)
        if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
            raise ValueError(f"MapParams.{name} must be a finite number >= 0, got {v!r}")
    for name in ("c_min", "tile_cells"):
        v = getattr(p, name)
        if not (isinstance(v, int) and v >= 1):
            raise ValueError(f"MapParams.{name} must be an integer >= 1, got {v!r}")
    if p.tile_cells > MAX_TILE_CELLS:
        raise ValueError(
            f"MapParams.tile_cells must be at most {MAX_TILE_CELLS} (cells per tile side), "
            f"got {p.tile_cells}"
        )
    from hexdrake.mapping.fusion import NOISE_MODELS

    if p.noise_model not in NOISE_MODELS:
        raise ValueError(
            f"MapParams.noise_model must be one of {', '.join(NOISE_MODELS)}, got {p.noise_model!r}"
        )
    if not isinstance(p.slope_filter, bool):
        raise ValueError(f"MapParams.slope_filter must be true or false, got {p.slope_filter!r}")
    if not (isinstance(p.max_slope_deg, int | float) and 0 < p.max_slope_deg <= 90):
        raise ValueError(f"MapParams.max_slope_deg must be in (0, 90], got {p.max_slope_deg!r}")
    if not (isinstance(p.max_roughness, int | float) and p.max_roughness > 0):
        raise ValueError(
            f"MapParams.max_roughness must be > 0 m (inf: none), got {p.max_roughness!r}"
        )
    for name in ("slope_radius",):
        v = getattr(p, name)
        if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
            raise ValueError(f"MapParams.{name} must be a finite number >= 0, got {v!r}")
    if not (isinstance(p.slope_min_known, int | float) and 0 < p.slope_min_known <= 1):
        raise ValueError(f"MapParams.slope_min_known must be in (0, 1], got {p.slope_min_known!r}")
    if not (isinstance(p.slope_margin, int | float) and math.isfinite(p.slope_margin)):
        raise ValueError(
            f"MapParams.slope_margin must be a finite number >= 0, got {p.slope_margin!r}"
        )
    if p.slope_margin < 0:
        raise ValueError(
            f"MapParams.slope_margin must be a finite number >= 0, got {p.slope_margin!r}"
        )
    from hexdrake.mapping.traversability import class_reach_cells  # numba: only when checking

    margin = 2 * class_reach_cells(p) * p.resolution
    if p.window_size <= margin:
        raise ValueError(
            f"MapParams.window_size ({p.window_size} m) must exceed twice the consistency margin "
            f"(the cells a class depends on, robot_radius + 2 cells, on each side = "
            f"{margin:.3f} m)"
        )
