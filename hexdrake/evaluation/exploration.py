"""Ground-truth metrics of an exploration run (issue "honest metrics", thesis 5.5).

The truth is the simulated terrain itself: it is resampled onto the map lattice (the highest
surface point per cell, as the map keeps the highest point of each cloud), classified with the
same rule as the map (eq. (24) and, when on, the slope and roughness filters) and robot radius,
and compared with what the robot built. Beyond the terrain's extent there is no ground: it
counts as untraversable.
"""

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from hexdrake.mapping.layers import CellClass, DenseLayers
from hexdrake.mapping.traversability import SlopeRule, slope_untraversable


@dataclass
class TruthGrid:
    """True heights and classes on a rectangle of the map lattice (DenseLayers indexing)."""

    heights: np.ndarray  # (I, J) m, highest terrain point in each cell
    traversable: np.ndarray  # (I, J) bool, the map's rule (eq. (24) [+ slope]) on the heights
    origin: np.ndarray  # (2,) m, multiple of the resolution
    resolution: float  # m
    # (I, J) bool, the eq. (24) step cells, which the robot centre keeps robot_radius from
    # (too steep or rough cells are not grown: their judgement spans the footprint already);
    # None: every untraversable cell.
    steps: np.ndarray | None = None
    steep_margin: float = 0.0  # m, the centre keeps this from the other untraversable cells


def lattice_bounds(extent, resolution: float) -> tuple[np.ndarray, tuple[int, int]]:
    """Origin (a multiple of the resolution) and shape of the lattice cells inside an extent."""
    xmin, ymin, xmax, ymax = extent
    lo = np.ceil(np.array([xmin, ymin]) / resolution - 1e-9).astype(np.int64)
    hi = np.floor(np.array([xmax, ymax]) / resolution + 1e-9).astype(np.int64)
    return lo * resolution, (int(hi[0] - lo[0]), int(hi[1] - lo[1]))


def step_traversable(heights: np.ndarray, g_max: float) -> np.ndarray:
    """Thesis eq. (24): the largest 4-neighbour height difference must not exceed g_max.
    Neighbours outside the array or NaN are ignored."""
    h = np.asarray(heights, dtype=float)
    g = np.zeros_like(h)
    for axis in (0, 1):
        diff = np.abs(np.diff(h, axis=axis))
        diff = np.where(np.isnan(diff), 0.0, diff)
        lo = [slice(None)] * 2
        hi = [slice(None)] * 2
        lo[axis] = slice(0, -1)
        hi[axis] = slice(1, None)
        g[tuple(lo)] = np.maximum(g[tuple(lo)], diff)
        g[tuple(hi)] = np.maximum(g[tuple(hi)], diff)
    return (g <= g_max) & np.isfinite(h)


def truth_grid(
    heightfield,
    resolution: float,
    g_max: float,
    samples_per_cell: int = 4,
    rule: SlopeRule | None = None,
    min_clearance: float = 0.0,
) -> TruthGrid:
    """Resamples a heightfield (anything with `extent` and vectorised `height_at`) onto the map
    lattice, taking the highest point in each cell (exact for a Heightfield, else the highest
    of samples_per_cell^2 points), and classifies it by
    eq. (24) with g_max and, with a rule (traversability.slope_rule of the map's MapParams),
    the slope and roughness filters, as the map does. With min_clearance and a heightfield
    with a roof (`ceiling`), cells whose roof is lower than that above their floor are
    untraversable too."""
    origin, (ni, nj) = lattice_bounds(heightfield.extent, resolution)
    if all(hasattr(heightfield, a) for a in ("heights", "resolution", "origin")):
        heights = _cell_max(heightfield, origin, (ni, nj), resolution)
    else:
        s = samples_per_cell
        off = (np.arange(s) + 0.5) / s * resolution
        xs = origin[0] + (np.arange(ni)[:, None] * resolution + off[None, :]).ravel()
        ys = origin[1] + (np.arange(nj)[:, None] * resolution + off[None, :]).ravel()
        X, Y = np.meshgrid(xs, ys, indexing="ij")
        z = np.asarray(heightfield.height_at(X, Y), dtype=float).reshape(ni, s, nj, s)
        heights = z.max(axis=(1, 3))
    steps = ~step_traversable(heights, g_max)
    ceiling = getattr(heightfield, "ceiling", None)
    if min_clearance > 0 and ceiling is not None and hasattr(heightfield, "heights"):
        # roofs (issue 12): the lowest roof over a cell less its highest floor point; a cell
        # the robot does not fit under is untraversable, kept from as a step
        roof = np.where(np.isfinite(ceiling), ceiling, np.inf)
        low = -_cell_max(_Grid(-roof, heightfield.resolution, heightfield.origin), origin,
                         (ni, nj), resolution)  # fmt: skip
        steps |= (low - heights) < min_clearance
    steep = slope_untraversable(heights, steps, rule) & ~steps
    margin = 0.0 if rule is None else rule.margin
    return TruthGrid(heights, ~steps & ~steep, origin, resolution, steps, margin)


@dataclass
class _Grid:
    heights: np.ndarray
    resolution: float
    origin: np.ndarray


def _cell_max(hf, origin, shape, resolution: float) -> np.ndarray:
    """Exact highest point of a piecewise-constant heightfield (`heights`, `resolution`,
    `origin`: hexdrake.terrain.Heightfield) in each lattice cell: the max over every sample
    whose square overlaps the cell, whatever the alignment of the two lattices."""
    h = np.asarray(hf.heights, dtype=float)
    out = None
    ranges = []
    for axis in (0, 1):
        lo_w = origin[axis] + np.arange(shape[axis]) * resolution  # cell edges, world
        a = (lo_w - hf.origin[axis]) / hf.resolution
        b = (lo_w + resolution - hf.origin[axis]) / hf.resolution
        first = np.clip(np.floor(a + 1e-9).astype(np.int64), 0, h.shape[axis] - 1)
        last = np.clip(np.ceil(b - 1e-9).astype(np.int64) - 1, 0, h.shape[axis] - 1)
        ranges.append((first, np.maximum(last, first)))
    (fi, li), (fj, lj) = ranges
    rows = None  # max over the sample rows of each cell row: (ni, J)
    for m in range(int((li - fi).max()) + 1):
        r = h[np.minimum(fi + m, li), :]
        rows = r if rows is None else np.maximum(rows, r)
    for m in range(int((lj - fj).max()) + 1):
        c = rows[:, np.minimum(fj + m, lj)]
        out = c if out is None else np.maximum(out, c)
    return out


def reachable_cells(truth: TruthGrid, start_W, robot_radius: float) -> np.ndarray:
    """Cells the robot centre can truly reach: traversable, farther than robot_radius from any
    step cell (truth.steps; the outside of the terrain is one) and than truth.steep_margin from
    the other untraversable cells (too steep or rough), and 8-connected to the start cell
    through such cells."""
    steps = ~truth.traversable if truth.steps is None else truth.steps
    free = np.pad(~steps, 1, constant_values=False)  # no ground beyond the extent
    clear = ndimage.distance_transform_edt(free)[1:-1, 1:-1] * truth.resolution > robot_radius
    clear &= truth.traversable
    steep = ~truth.traversable & ~steps
    if steep.any():
        clear &= ndimage.distance_transform_edt(~steep) * truth.resolution > truth.steep_margin
    labels, _ = ndimage.label(clear, structure=np.ones((3, 3), dtype=bool))
    ij = np.floor((np.asarray(start_W, dtype=float)[:2] - truth.origin) / truth.resolution)
    i, j = ij.astype(int)
    if not (0 <= i < clear.shape[0] and 0 <= j < clear.shape[1]) or labels[i, j] == 0:
        # Start on a cell the rule calls unsafe (e.g. beside a wall): take the nearest component.
        if labels.max() == 0:
            return np.zeros_like(clear)
        ii, jj = np.nonzero(labels)
        k = np.argmin((ii - i) ** 2 + (jj - j) ** 2)
        return labels == labels[ii[k], jj[k]]
    return labels == labels[i, j]


class StartNotClearError(ValueError):
    """The robot would start on an obstacle or its edge (check_start_clear)."""


def check_start_clear(truth: TruthGrid, start, robot_radius: float, max_step: float) -> None:
    """Raises StartNotClearError when the robot would start on an obstacle: a step cell of the
    truth under its footprint (the disc of robot_radius about the start (x, y)) with the ground
    there, that cell's neighbours included, rising more than max_step. Such a robot stands on a
    block's edge or top and walks off it (issue 16: it "fell" at 9.5 s). Untraversable cells
    that are not a rise (the exploration bounds, a low roof) are not obstacles here."""
    steps = ~truth.traversable if truth.steps is None else truth.steps
    x, y = (float(v) for v in np.asarray(start, dtype=float)[:2])
    res = truth.resolution
    c = (np.arange(steps.shape[0]) + 0.5) * res + truth.origin[0]
    d = (np.arange(steps.shape[1]) + 0.5) * res + truth.origin[1]
    i = np.flatnonzero((c >= x - robot_radius - 2 * res) & (c <= x + robot_radius + 2 * res))
    j = np.flatnonzero((d >= y - robot_radius - 2 * res) & (d <= y + robot_radius + 2 * res))
    if i.size == 0 or j.size == 0:
        return
    dist = np.hypot(c[i][:, None] - x, d[j][None, :] - y)
    under = steps[np.ix_(i, j)] & (dist <= robot_radius)
    h = truth.heights[np.ix_(i, j)]
    ring = dist <= robot_radius + 1.5 * res  # the footprint and the cells beside it
    if not under.any() or not np.any(np.isfinite(h[ring])):
        return
    lo, hi = float(np.nanmin(h[ring])), float(np.nanmax(h[ring]))
    if hi - lo > max_step:
        raise StartNotClearError(
            f"robot.start ({x:g}, {y:g}): the ground under the robot (within its radius "
            f"{robot_radius:g} m) rises {hi - lo:.2f} m, more than max_step {max_step:g} m "
            f"(heights {lo:.2f}..{hi:.2f} m): it would start on an obstacle or its edge; move "
            "the start to open ground"
        )


def ground_cells(truth: TruthGrid, reachable: np.ndarray) -> np.ndarray:
    """The walkable ground: the 8-connected components of truly traversable cells that the
    reachable area lies in (floors up to the foot of the walls, but not flat wall tops)."""
    labels, _ = ndimage.label(truth.traversable, structure=np.ones((3, 3), dtype=bool))
    keep = np.unique(labels[reachable & (labels > 0)])
    return np.isin(labels, keep)


def _overlap(layers: DenseLayers, truth: TruthGrid):
    """Index slices of the common lattice rectangle of a map and the truth."""
    res = truth.resolution
    if abs(layers.resolution - res) > 1e-9:
        raise ValueError(f"map resolution {layers.resolution} differs from truth {res}")
    a0 = np.rint(layers.origin / res).astype(int)
    b0 = np.rint(truth.origin / res).astype(int)
    lo = np.maximum(a0, b0)
    hi = np.minimum(a0 + layers.shape, b0 + truth.heights.shape)
    if np.any(hi <= lo):
        return None
    sa = (slice(lo[0] - a0[0], hi[0] - a0[0]), slice(lo[1] - a0[1], hi[1] - a0[1]))
    sb = (slice(lo[0] - b0[0], hi[0] - b0[0]), slice(lo[1] - b0[1], hi[1] - b0[1]))
    return sa, sb


@dataclass
class MapScores:
    explored_area_m2: float
    coverage: float  # explored reachable cells / truly reachable cells
    map_rmse_m: float  # map vs true height on known cells of the walkable ground (ground_cells)
    map_rmse_all_m: float  # the same on every known cell, walls and step edges included
    misclassified_fraction: float  # known cells whose eq. (24) class disagrees with the truth


@dataclass
class ErrorCells:
    """The cells behind map_rmse_m and misclassified_fraction, on the map's lattice (the layers'
    shape); cells outside the truth's rectangle count in neither."""

    height_error: np.ndarray  # (I, J) m, map - true height where map_rmse_m counts it, else NaN
    compared: np.ndarray  # (I, J) bool, known cells inside the truth: misclassified's denominator
    false_untraversable: np.ndarray  # (I, J) bool, compared, map UNTRAVERSABLE, truly traversable
    missed_untraversable: np.ndarray  # (I, J) bool, compared, map not UNTRAVERSABLE, truly not


def error_cells(layers: DenseLayers, truth: TruthGrid, reachable: np.ndarray) -> ErrorCells:
    shape = layers.shape
    err = np.full(shape, np.nan)
    compared, false_u, missed_u = (np.zeros(shape, dtype=bool) for _ in range(3))
    ov = _overlap(layers, truth)
    if ov is not None:
        sa, sb = ov
        known = layers.cell_class[sa] != CellClass.UNKNOWN
        # A 2.5D cell on a vertical face has no single true height (the sensor sees part of the
        # face, rarely the top), so the headline error is over the ground the robot can walk on.
        ground = known & ground_cells(truth, reachable)[sb]
        err[sa] = np.where(ground, layers.elevation[sa] - truth.heights[sb], np.nan)
        map_untrav = layers.cell_class[sa] == CellClass.UNTRAVERSABLE
        true_untrav = ~truth.traversable[sb]
        compared[sa] = known
        false_u[sa] = known & map_untrav & ~true_untrav
        missed_u[sa] = known & ~map_untrav & true_untrav
    return ErrorCells(err, compared, false_u, missed_u)


def score_map(layers: DenseLayers, truth: TruthGrid, reachable: np.ndarray) -> MapScores:
    known_map = layers.cell_class != CellClass.UNKNOWN
    explored_area = float(known_map.sum()) * layers.resolution**2
    ov = _overlap(layers, truth)
    n_reach = int(reachable.sum())
    if ov is None:
        return MapScores(explored_area, 0.0, float("nan"), float("nan"), float("nan"))
    sa, sb = ov
    known = known_map[sa]
    cov = float((known & reachable[sb]).sum()) / n_reach if n_reach else 0.0
    cells = error_cells(layers, truth, reachable)
    rmse = _rms(cells.height_error[np.isfinite(cells.height_error)])
    rmse_all = _rms((layers.elevation[sa] - truth.heights[sb])[known])
    n = int(cells.compared.sum())
    mis = int((cells.false_untraversable | cells.missed_untraversable).sum())
    return MapScores(explored_area, cov, rmse, rmse_all, mis / n if n else float("nan"))


def _rms(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(e**2))) if e.size else float("nan")


def untraversable_entries(truth: TruthGrid, p_W: np.ndarray) -> int:
    """Times a trajectory of (N, 2+) true centre positions entered a truly untraversable cell."""
    p = np.asarray(p_W, dtype=float)[:, :2]
    ij = np.floor((p - truth.origin) / truth.resolution).astype(int)
    inside = (
        (ij[:, 0] >= 0)
        & (ij[:, 0] < truth.heights.shape[0])
        & (ij[:, 1] >= 0)
        & (ij[:, 1] < truth.heights.shape[1])
    )
    bad = np.zeros(len(p), dtype=bool)
    bad[inside] = ~truth.traversable[ij[inside, 0], ij[inside, 1]]
    return int(np.count_nonzero(bad[1:] & ~bad[:-1]) + (1 if len(bad) and bad[0] else 0))


# (step, the cells beside the straight line between the two centres that must be in the mask)
_STEPS = {
    8: (((0, 1), ()), ((1, 0), ()), ((1, 1), ((1, 0), (0, 1))), ((1, -1), ((1, 0), (0, -1)))),
}
_STEPS[16] = _STEPS[8] + (
    ((1, 2), ((0, 1), (1, 1))),
    ((2, 1), ((1, 0), (1, 1))),
    ((1, -2), ((0, -1), (1, -1))),
    ((2, -1), ((1, 0), (1, -1))),
)
# The most a connectivity's shortest path over an open grid is longer than the straight line:
# 8 (one cell or a diagonal) at 22.5 deg to the grid, sqrt(1 + (sqrt 2 - 1)^2) = 1.0824; 16
# (and the knight's moves) at atan(1/2) / 2, sqrt(1 + (sqrt 5 - 2)^2) = 1.0275.
GRID_OVER_EUCLIDEAN = {
    8: float(np.sqrt(1.0 + (np.sqrt(2.0) - 1.0) ** 2)),
    16: float(np.sqrt(1.0 + (np.sqrt(5.0) - 2.0) ** 2)),
}


def geodesic_distance(mask: np.ndarray, start_ij, resolution: float,
                      connectivity: int = 8) -> np.ndarray:  # fmt: skip
    """(ni, nj) m, the shortest path length from cell start_ij through the cells of mask, from
    centre to centre in steps of one cell or one diagonal (connectivity 8) or also a knight's
    move (16); a step needs the cells its straight line crosses in mask too, so no corner is
    cut; inf where mask is False or unconnected (Dijkstra, scipy.sparse.csgraph)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    if connectivity not in _STEPS:
        raise ValueError(f"connectivity must be 8 or 16, got {connectivity}")
    m = np.asarray(mask, dtype=bool)
    out = np.full(m.shape, np.inf)
    i0, j0 = (int(v) for v in start_ij)
    if not (0 <= i0 < m.shape[0] and 0 <= j0 < m.shape[1]) or not m[i0, j0]:
        return out
    n = int(m.sum())
    ids = np.full(m.shape, -1, dtype=np.int64)
    ids[m] = np.arange(n)
    ni, nj = m.shape
    pad = 2
    mp = np.pad(m, pad, constant_values=False)
    idp = np.pad(ids, pad, constant_values=-1)

    def at(a, di, dj):  # a[i + di, j + dj] for every cell (i, j)
        return a[pad + di : pad + di + ni, pad + dj : pad + dj + nj]

    rows, cols, w = [], [], []
    for (di, dj), via in _STEPS[connectivity]:
        ok = m & at(mp, di, dj)
        for vi, vj in via:
            ok &= at(mp, vi, vj)
        rows.append(ids[ok])
        cols.append(at(idp, di, dj)[ok])
        w.append(np.full(int(ok.sum()), resolution * float(np.hypot(di, dj))))
    g = coo_matrix((np.concatenate(w), (np.concatenate(rows), np.concatenate(cols))), (n, n))
    out[m] = dijkstra(g.tocsr(), directed=False, indices=int(ids[i0, j0]))
    return out


def _disc_min(values: np.ndarray, radius_cells: float) -> np.ndarray:
    """The least value within radius_cells (a disc) of each cell, or a lower bound of it: past
    60 cells the grid is reduced by block minima first and the disc grown by a block, so the
    region searched only grows (what is returned never exceeds the exact disc minimum)."""
    f = max(1, int(np.ceil(radius_cells / 60.0)))
    v = values
    if f > 1:
        ni, nj = v.shape
        pad = np.full((-(-ni // f) * f, -(-nj // f) * f), np.inf)
        pad[:ni, :nj] = v
        v = pad.reshape(pad.shape[0] // f, f, pad.shape[1] // f, f).min(axis=(1, 3))
    r = radius_cells / f + (np.sqrt(2.0) if f > 1 else 0.0)
    k = int(np.ceil(r))
    yy, xx = np.mgrid[-k : k + 1, -k : k + 1]
    out = ndimage.minimum_filter(v, footprint=xx * xx + yy * yy <= r * r + 1e-9, mode="constant",
                                 cval=np.inf)  # fmt: skip
    if f > 1:
        out = np.repeat(np.repeat(out, f, axis=0), f, axis=1)[: values.shape[0], : values.shape[1]]
    return out


def coverage_time_bound(reachable: np.ndarray, resolution: float, origin, robots,
                        fraction: float = 0.95) -> float:  # fmt: skip
    """s, a lower bound on the time any exploration of these robots takes to know `fraction` of
    the reachable cells, under this model: a cell is first seen when some robot's sensor comes
    within its range of it, and a robot (start (x, y), reach (ni, nj) bool: the cells its centre
    can truly reach, top speed v m/s, sensor range R m, and optionally the sensor's horizontal
    offset from the robot's centre, m) stands at q no earlier than geodesic(start, q) / v. So a
    cell can be known at t(c) = min over robots and reached q within R (grown by the sensor's
    offset and a cell diagonal: the robot's and the hit's places within their cells) of c of
    that time, and `fraction` of them no earlier than the k-th smallest t, k = ceil(fraction n).
    The geodesic is the 16-connected one (geodesic_distance) divided by its most over the
    straight line (GRID_OVER_EUCLIDEAN, 1.0275), so a straight run is never charged more than
    its length (and a run along the grid 2.7 % less). Turning, the sensor's field of
    view, line of sight and planning all make real runs slower; what the model leaves out can
    make one faster: a map drawn at a drifted pose, a robot crossing a cell the truth calls
    untraversable, a follower past its commanded top speed. robots: iterable of (start_xy,
    reach, speed, sensor_range[, sensor_offset])."""
    cells = np.asarray(reachable, dtype=bool)
    if not cells.any():
        return 0.0
    if not 0.0 < fraction <= 1.0:
        raise ValueError(f"fraction must be in (0, 1], got {fraction}")
    t = np.full(cells.shape, np.inf)
    for robot in robots:
        start, reach, speed, rng = robot[:4]
        offset = float(robot[4]) if len(robot) > 4 else 0.0
        if not speed > 0:
            raise ValueError(f"a robot's top speed must be positive, got {speed}")
        if not (np.isfinite(rng) and rng >= 0 and np.isfinite(offset) and offset >= 0):
            raise ValueError(f"a robot's sensor range and offset must be >= 0, got {rng}, {offset}")
        reach = np.asarray(reach, dtype=bool)
        if not reach.any():
            continue
        xy = np.asarray(start, float)[:2]
        ij = np.floor((xy - np.asarray(origin, float)) / resolution).astype(int)
        # a start off its reach (beside a wall: reachable_cells took the nearest component) walks
        # to the nearest reached cell first
        lead = 0.0
        inside = 0 <= ij[0] < reach.shape[0] and 0 <= ij[1] < reach.shape[1]
        if not (inside and reach[ij[0], ij[1]]):
            cand = np.argwhere(reach)
            centres = (cand + 0.5) * resolution + np.asarray(origin, float)
            k = int(np.argmin(np.hypot(*(centres - xy).T)))
            lead = max(float(np.hypot(*(centres[k] - xy))) - resolution / np.sqrt(2.0), 0.0)
            ij = cand[k]
        else:  # the geodesic runs from the start cell's centre: the start may be that much nearer
            lead = -float(np.hypot(*((ij + 0.5) * resolution + np.asarray(origin, float) - xy)))
        geo = lead + geodesic_distance(reach, ij, resolution, 16) / GRID_OVER_EUCLIDEAN[16]
        geo = np.maximum(geo, 0.0)
        radius = float(rng) + offset + np.sqrt(2.0) * resolution
        t = np.minimum(t, _disc_min(geo, radius / resolution) / float(speed))
    # the k-th smallest: the first moment `fraction` of the cells can be known (no interpolation)
    return float(np.quantile(t[cells], fraction, method="inverted_cdf"))
