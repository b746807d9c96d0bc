"""The elevation map: quadtree storage, robot-centred cache window and the five map operations
(thesis 4.3: insertion eq. (22)-(23), traversability eq. (24), growing, distance cost, frontiers
and clustering by Algorithm 2), plus clearing under the robot and map expansion (4.3.6).
"""

import copy
import itertools
import math
from typing import NamedTuple

import numpy as np

from hexdrake.mapping import fusion, mapfile, traversability
from hexdrake.mapping.bounds import as_polygon, inside
from hexdrake.mapping.depth import transform_points
from hexdrake.mapping.frontiers import (
    cluster_frontiers,
    cluster_waypoints,
    enclosed_holes,
    frontier_mask,
)
from hexdrake.mapping.layers import CellClass, DenseLayers, MapSnapshot
from hexdrake.mapping.mapfile import MAX_FILE_CELLS
from hexdrake.mapping.params import MapParams, validate_params
from hexdrake.mapping.quadtree import TileQuadtree

MAX_TILE_COORD = 2**31 - 1  # tile coordinates are stored as int32 (and so in map files)
# Largest dense() rectangle: 2^24 cells (4096^2, 307 x 307 m at 7.5 cm) take about 0.7 GB with
# the distance transform's work arrays. A sparse map's dense outputs stay proportional to
# what was asked; the tiled form of a bigger map is its file (save()).
MAX_DENSE_CELLS = 2**24
_instances = itertools.count(1)  # ElevationMap.instance: a new map (a clear) gets a new number


class _WindowCache(NamedTuple):
    """The layers process() read for its window (read-only arrays) and the variance growth
    it added to the tiles after reading them."""

    key: tuple  # (t0i, t0j, n, with_overhead)
    gen: int  # ElevationMap._wgen when read
    ids: np.ndarray
    elevation: np.ndarray
    variance: np.ndarray
    cell_class: np.ndarray
    visited: np.ndarray
    overhead: np.ndarray | None
    grown: np.float32
    frontier: np.ndarray  # (K, 2) window cells of the inner part, row-major


class MapTooLargeError(ValueError):
    """A dense view of the map would exceed MAX_DENSE_CELLS cells."""


def _as_point(value, name: str, sizes=(2, 3)) -> np.ndarray:
    try:
        p = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name} must be a numeric array of shape {_sizes_text(sizes)}") from e
    if p.size not in sizes or np.ndim(value) > 1:
        raise ValueError(f"{name} must have shape {_sizes_text(sizes)}, got {np.shape(value)}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"{name} must be finite, got {p}")
    return p


def _same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two arrays of one shape and dtype hold the same bytes (NaN and -0.0 included)."""
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


def _sizes_text(sizes) -> str:
    return " or ".join(f"({s},)" for s in sizes)


class ElevationMap:
    """A 2.5D elevation map on a lattice anchored at the world origin (global cell k spans
    [k res, (k + 1) res) on each axis), stored as a quadtree of T x T tiles that grows as data
    arrive, so no bounds are ever set.

    `insert` fuses clouds; `process` runs traversability, growing, distance cost, frontier
    detection and clustering on the cache window around the robot, writes the classes back, and
    marks the cells within `visited_radius` of the robot as visited (frontier rule 4) — so
    `mark_visited` is only needed for positions never passed to `process`.
    """

    FILE_VERSION = mapfile.FILE_VERSION

    def __init__(self, params: MapParams | None = None):
        self.params = MapParams() if params is None else params
        validate_params(self.params)
        self._tree = TileQuadtree(self.params.tile_cells)
        self._waypoints = np.zeros((0, 2))
        self.time = 0.0  # s, time of the last process() that was given one
        self._version = 0  # bumped by every change of the stored map
        self._window: DenseLayers | None = None
        self._window_key: tuple | None = None  # (t0i, t0j, n, version) of self._window
        # the last process()'s gathered window layers (_WindowCache), reused for its unchanged
        # tiles; _wgen is bumped by every write that does not flag its tiles dirty
        self._wcache: _WindowCache | None = None
        self._wgen = 0
        self._last_p: np.ndarray | None = None  # robot position at the last process()
        self._shared = False  # storage shared with a copy: copy it before the first write
        self.bounds: np.ndarray | None = None  # (K, 2) exploration bounds polygon (mapping.bounds)
        self.instance = next(_instances)  # kept by copies: tells a new map from a changed one

    # -- copies (the Drake Context copies its state at every update) ---------------------------
    def __deepcopy__(self, memo):
        """A copy sharing this map's storage until either one writes (copy-on-write): pydrake
        deep-copies a system's abstract state around each unrestricted update."""
        new = ElevationMap.__new__(ElevationMap)
        new.__dict__.update(self.__dict__)
        self._shared = new._shared = True
        memo[id(self)] = new
        return new

    def _own(self) -> None:
        """Before a write: take a private copy of shared storage."""
        if not self._shared:
            return
        self._tree = copy.deepcopy(self._tree)  # the window's arrays are never written: shared
        self._shared = False

    # -- lattice helpers ------------------------------------------------------------------------
    @property
    def resolution(self) -> float:
        return self.params.resolution

    @property
    def margin_cells(self) -> int:
        """Cells at the window border whose classes are not written back (reset area, 4.3.3):
        a class depends on heights at most this far (traversability.class_reach_cells: eq. (24),
        growing, frontier rules, the slope filter)."""
        return traversability.class_reach_cells(self.params)

    def _cost_pad(self) -> int:
        return math.ceil(self.params.d_obs / self.params.d) + 1

    def _window_tiles(self, center_W) -> tuple[int, int, int]:
        p = _as_point(center_W, "center_W")
        tile_m = self._tree.T * self.params.resolution
        n = max(1, math.ceil(self.params.window_size / tile_m - 1e-9))
        ct = np.floor(p[:2] / tile_m).astype(np.int64)
        return int(ct[0] - n // 2), int(ct[1] - n // 2), n

    def window_bounds(self, center_W, inner: bool = False) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax), m, of the cache window centred near center_W: whole tiles
        of the lattice, at least window_size wide. With inner=True, the part whose classes
        process() writes back (the window less margin_cells on each side)."""
        t0i, t0j, n = self._window_tiles(center_W)
        T, res = self._tree.T, self.params.resolution
        m = self.margin_cells if inner else 0
        return (
            (t0i * T + m) * res,
            (t0j * T + m) * res,
            ((t0i + n) * T - m) * res,
            ((t0j + n) * T - m) * res,
        )

    def _gather(self, t0i: int, t0j: int, ni: int, nj: int, names) -> tuple[np.ndarray, ...]:
        """Dense (ni T, nj T) copies of the named tile layers over a rectangle of tiles, through
        the QPTRmatrix of tile ids (absent tiles read as the unknown tile 0)."""
        ids = self._tree.lookup_grid(t0i, t0j, ni, nj)
        T = self._tree.T
        out = []
        for name in names:
            pool = getattr(self._tree, name)
            out.append(pool[ids].transpose(0, 2, 1, 3).reshape(ni * T, nj * T))
        return (ids, *out)

    def _gather_window(self, t0i: int, t0j: int, n: int, with_overhead: bool):
        """(ids, elevation, variance, cell_class, visited, overhead or None) of the n x n tile
        window at (t0i, t0j), as _gather gives them. The window of the last process() is reused
        when it is the same one: only its tiles written since (flagged dirty, 1) or new are read
        again, and its variances take the growth process() added after reading them (the same
        float32 sum as in the tiles). Arrays are new when they differ, never written in place."""
        names = ("elevation", "variance", "cell_class", "visited") + (
            ("overhead",) if with_overhead else ()
        )
        c = self._wcache
        if c is None or c.key != (t0i, t0j, n, with_overhead) or c.gen != self._wgen:
            got = self._gather(t0i, t0j, n, n, names)
            return got + ((None,) if not with_overhead else ())
        ids = self._tree.lookup_grid(t0i, t0j, n, n)
        redo = (ids != c.ids) | ((self._tree.dirty[ids] == 1) & (ids > 0))
        layers = [c.elevation, c.variance, c.cell_class, c.visited, c.overhead]
        fresh = [False] * 5
        if c.grown != 0:
            layers[1], fresh[1] = c.variance + c.grown, True
        if redo.any():
            T = self._tree.T
            ri, rj = np.nonzero(redo)
            sub = ids[ri, rj]
            for k, name in enumerate(names):
                new = getattr(self._tree, name)[sub]
                view = layers[k].reshape(n, T, n, T).transpose(0, 2, 1, 3)
                # a layer whose redone tiles hold the same bits is kept, not copied: a visit
                # (mark_visited, every update) flags its tiles dirty but changes only `visited`,
                # and each copy is the whole window (the full mine's 130 m: 0.8 M cells a layer)
                if not fresh[k] and _same_bits(view[ri, rj], new):
                    continue
                a = layers[k] if fresh[k] else layers[k].copy()
                a.reshape(n, T, n, T).transpose(0, 2, 1, 3)[ri, rj] = new
                layers[k] = a
        return (ids, *layers)

    def _check_extent(self, p_W: np.ndarray, name: str, reach: float = 0.0) -> None:
        """Refuse a position whose cells within `reach` lie beyond the tile coordinates the
        map stores (int32), so that every map it builds can be saved and loaded again."""
        limit = MAX_TILE_COORD * self._tree.T * self.params.resolution
        if max(abs(float(p_W[0])), abs(float(p_W[1]))) + reach >= limit:
            raise ValueError(
                f"{name} {p_W[:2].tolist()} is beyond the map's extent: |x|, |y| plus "
                f"{reach} m must stay below {limit:.4g} m (int32 tile coordinates)"
            )

    def _cells_to_flat(self, i: np.ndarray, j: np.ndarray, allocate: bool) -> np.ndarray:
        """Flat indices into the tile pools of global cells (i, j); tile 0 where absent."""
        T = self._tree.T
        ti = i // T
        tj = j // T
        if allocate and ti.size:
            si = ti - ti.min()
            sj = tj - tj.min()
            key = si * (int(sj.max()) + 1) + sj
            ukey, first, inverse = np.unique(key, return_index=True, return_inverse=True)
            ids = self._tree.ensure_tiles(ti[first], tj[first])[inverse]
        else:
            ids = self._tree.lookup(ti, tj)
        return ids.astype(np.int64) * (T * T) + (i - ti * T) * T + (j - tj * T)

    def _disc_cells(self, center, radius: float) -> tuple[np.ndarray, np.ndarray]:
        """Global cells whose centres lie within `radius` of center (x, y)."""
        res = self.params.resolution
        lo = np.floor((center[:2] - radius) / res).astype(np.int64)
        hi = np.floor((center[:2] + radius) / res).astype(np.int64)
        i, j = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1), indexing="ij")
        inside = ((i + 0.5) * res - center[0]) ** 2 + ((j + 0.5) * res - center[1]) ** 2
        inside = inside <= radius * radius + 1e-12
        return i[inside], j[inside]

    # -- the five operations ----------------------------------------------------------------------
    def insert(self, points_W, sensor_origin_W, R_WC=None, *, robot_position_W=None) -> int:
        """Fuse a cloud (N, 3) of world points seen from sensor_origin_W (3,) into the map.

        Drops non-finite points, points beyond sensor_range, and points on the robot body (within
        body_radius of robot_position_W, default the sensor, and above sensor z - body_height);
        keeps the highest point per cell and fuses it by eq. (22)-(23). The measurement noise
        (ERRATA 3) uses the depth along the camera's optical axis (+z of C) when R_WC (3, 3) is
        given, else the range; with noise_model "lidar", the range and the beam's vertical
        component (fusion.lidar_height_sigma). Returns the number of cells updated.
        """
        self._own()
        pts = np.asarray(points_W)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise ValueError(f"points_W must be an (N, 3) array of world points, got {pts.shape}")
        if not (np.issubdtype(pts.dtype, np.floating) or np.issubdtype(pts.dtype, np.integer)):
            raise ValueError(f"points_W must be numeric (N, 3), got dtype {pts.dtype}")
        p_WS = _as_point(sensor_origin_W, "sensor_origin_W", (3,))
        axis = None
        if R_WC is not None:
            R = R_WC.matrix() if hasattr(R_WC, "matrix") else R_WC
            R = np.asarray(R, dtype=float)
            if R.shape != (3, 3) or not np.all(np.isfinite(R)):
                raise ValueError(f"R_WC must be a finite (3, 3) rotation matrix, got {R.shape}")
            if not np.allclose(R.T @ R, np.eye(3), atol=1e-4):
                raise ValueError("R_WC must be a rotation matrix (R^T R = I)")
            axis = R[:, 2]
        p_WR = None
        if robot_position_W is not None:
            p_WR = _as_point(robot_position_W, "robot_position_W")
        self._check_extent(p_WS, "sensor_origin_W", self.params.sensor_range)
        if pts.shape[0] == 0:
            return 0
        p = self.params
        if (
            p_WR is not None
            and p_WR.size == 3
            and (p.max_height_above_robot > 0 or p.min_clearance > 0)
        ):
            pts = self._split_overhead(pts, p_WS, p_WR)
            if pts.shape[0] == 0:
                return 0
        lidar = p.noise_model == "lidar"
        i, j, z, depth, _ = fusion.highest_per_cell(
            pts,
            p_WS,
            p.resolution,
            p.sensor_range,
            optical_axis_W=None if lidar else axis,  # the LIDAR's model takes the range
            p_WR=p_WR,
            body_radius=p.body_radius,
            body_height=p.body_height,
        )
        if i.size == 0:
            return 0
        depth = np.maximum(depth, 0.0)
        if lidar:  # the range along the beam, its vertical part from the heights (issue 12)
            up = (z - p_WS[2]) / np.maximum(depth, 1e-9)
            sigma = fusion.lidar_height_sigma(
                depth, up, p.lidar_range_sigma, p.lidar_systematic, p.lidar_angular_sigma,
                p.lidar_edge_slope,
            )  # fmt: skip
        else:
            sigma = fusion.height_sigma(depth, p.noise_a, p.noise_b, p.noise_c, p.noise_lateral)
        var_z = np.maximum(sigma * sigma, 1e-12)
        flat = self._cells_to_flat(i, j, allocate=True)
        elev, var = self._tree.elevation, self._tree.variance
        h, v = fusion.fuse(elev.get_flat(flat), var.get_flat(flat), z, var_z, p.conflict_gate)
        elev.set_flat(flat, h)
        var.set_flat(flat, v)
        # classes within margin_cells of a changed height must be recomputed (process)
        self._tree.mark_dirty(
            flat // (self._tree.T**2), math.ceil(self.margin_cells / self._tree.T)
        )
        self._version += 1
        return int(i.size)

    def insert_from_camera(self, points_C, X_WC, robot_position_W=None) -> int:
        """insert() of a cloud (N, 3) in the camera frame C seen from the 4x4 pose X_WC (the
        noise model then uses the depth along the optical axis)."""
        X = np.asarray(X_WC, dtype=float)
        if X.shape != (4, 4):
            raise ValueError(f"X_WC must be a 4x4 pose, got {X.shape}")
        pts = np.asarray(points_C)
        if len(pts) == 0:
            return 0
        p_W = transform_points(X[:3, :3], X[:3, 3], pts)
        return self.insert(p_W, X[:3, 3], R_WC=X[:3, :3], robot_position_W=robot_position_W)

    def _split_overhead(self, pts: np.ndarray, p_WS: np.ndarray, p_WR: np.ndarray) -> np.ndarray:
        """Roofs (issue 12): drops the points higher than max_height_above_robot above the
        robot's base frame origin p_WR; with a clearance layer, the points higher than the
        floor cut (its z + max_step + floor_cut_slope times the horizontal distance: a floor
        rising ahead stays floor) are overhead: the lowest per cell (within sensor_range)
        lowers the cell's overhead height. Returns the floor's candidates."""
        p = self.params
        z_base = float(p_WR[2])
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        if p.max_height_above_robot > 0:
            pts = pts[pts[:, 2] <= z_base + p.max_height_above_robot]
        if p.min_clearance <= 0:
            return pts
        cut = z_base + p.max_step
        if p.floor_cut_slope > 0:
            cut = cut + p.floor_cut_slope * np.hypot(pts[:, 0] - p_WR[0], pts[:, 1] - p_WR[1])
        above = pts[:, 2] > cut
        over = pts[above]
        over = over[np.linalg.norm(over - p_WS, axis=1) <= p.sensor_range]
        self._lower_overhead(over)
        return pts[~above]

    def _lower_overhead(self, over: np.ndarray) -> None:
        """The overhead layer takes the lowest of its value and of these points (N, 3) per cell."""
        if len(over) == 0:
            return
        ij = np.floor(over[:, :2] / self.params.resolution).astype(np.int64)
        flat = self._cells_to_flat(ij[:, 0], ij[:, 1], allocate=True)
        u, inv = np.unique(flat, return_inverse=True)
        low = np.full(len(u), np.inf)
        np.minimum.at(low, inv, over[:, 2])
        pool = self._tree.ensure_overhead()
        old = pool.get_flat(u)
        new = np.minimum(old, low).astype(np.float32)
        changed = new < old
        if changed.any():
            pool.set_flat(u[changed], new[changed])
            self._tree.mark_dirty(
                u[changed] // (self._tree.T**2), math.ceil(self.margin_cells / self._tree.T)
            )
            self._version += 1

    def _split_by_gap(self, pts: np.ndarray, var: np.ndarray):
        """Roofs without the robot's height (insert_fused): per cell, the points above the
        lowest vertical gap of at least min_clearance are overhead (the lowest of them lowers
        the overhead layer); the ones below are the floor's. Returns (floor points, variances)."""
        res = self.params.resolution
        ij = np.floor(pts[:, :2] / res).astype(np.int64)
        key = ij[:, 0] * (2**32) + ij[:, 1]
        order = np.lexsort((pts[:, 2], key))
        k, z = key[order], pts[order, 2]
        same = np.r_[False, k[1:] == k[:-1]]
        start = same & (np.r_[0.0, np.diff(z)] >= self.params.min_clearance)
        cell = np.cumsum(~same) - 1  # cell number of each sorted point
        first = np.flatnonzero(~same)
        cs = np.cumsum(start)
        above = (cs - cs[first][cell]) > 0  # at or after the cell's first wide gap
        self._lower_overhead(pts[order[above & start]])
        keep = order[~above]
        return pts[keep], var[keep]

    def insert_fused(self, points_W, variance) -> int:
        """Fuse already-fused points (N, 3) with their height variances (N,) m^2 (a submap's
        cloud, hexdrake.slam.submap): the highest point per cell by eq. (22)-(23), no range or
        body filtering. Returns the number of cells updated."""
        self._own()
        pts = np.asarray(points_W, dtype=np.float64)
        var = np.asarray(variance, dtype=np.float64).reshape(-1)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(var) != len(pts):
            raise ValueError(f"insert_fused needs (N, 3) points and (N,) variances, got "
                             f"{pts.shape} and {var.shape}")  # fmt: skip
        if len(pts) == 0:
            return 0
        if self.params.min_clearance > 0:
            pts, var = self._split_by_gap(pts, var)
            if len(pts) == 0:
                return 0
        i, j, z, _, _, k = fusion.highest_per_cell(
            pts, np.zeros(3), self.params.resolution, np.inf, return_index=True
        )
        if i.size == 0:
            return 0
        var_z = np.maximum(var[k], 1e-12)
        flat = self._cells_to_flat(i, j, allocate=True)
        elev, v = self._tree.elevation, self._tree.variance
        h, vv = fusion.fuse(
            elev.get_flat(flat), v.get_flat(flat), z, var_z, self.params.conflict_gate
        )
        elev.set_flat(flat, h)
        v.set_flat(flat, vv)
        self._tree.mark_dirty(
            flat // (self._tree.T**2), math.ceil(self.margin_cells / self._tree.T)
        )
        self._version += 1
        return int(i.size)

    def tile_coords_of(self, points_W) -> np.ndarray:
        """(K, 2) the distinct lattice tiles (ti, tj) the points (N, 2+) fall in."""
        p = np.asarray(points_W, dtype=float)
        if len(p) == 0:
            return np.zeros((0, 2), np.int64)
        tile_m = self._tree.T * self.params.resolution
        return np.unique(np.floor(p[:, :2] / tile_m).astype(np.int64), axis=0)

    # -- tile access (map sharing, hexdrake.sharing) --------------------------------------------
    def read_tiles(self, t0i: int, t0j: int, ni: int, nj: int) -> tuple[np.ndarray, ...]:
        """The tiles holding data in the rectangle of ni x nj tiles from tile (t0i, t0j):
        (coords (K, 2) int64, elevation, variance (K, T, T) float32, cell_class, visited
        (K, T, T) uint8), copies, in row-major tile order."""
        ids = self._tree.lookup_grid(int(t0i), int(t0j), int(ni), int(nj))
        ii, jj = np.nonzero(ids)
        sel = ids[ii, jj]
        coords = np.stack([ii + int(t0i), jj + int(t0j)], axis=1).astype(np.int64)
        tr = self._tree
        return coords, tr.elevation[sel], tr.variance[sel], tr.cell_class[sel], tr.visited[sel]

    def write_tiles(self, coords, elevation, variance, cell_class, visited=None) -> None:
        """Sets whole tiles (K, 2) to the given layers (K, T, T), classes included as given (a
        map built from another's tiles, e.g. an operator station's: no process() needed)."""
        self._own()
        c = np.asarray(coords, dtype=np.int64).reshape(-1, 2)
        if len(c) == 0:
            return
        T = self._tree.T
        layers = {"elevation": elevation, "variance": variance, "cell_class": cell_class}
        if visited is not None:
            layers["visited"] = visited
        for name, a in layers.items():
            if np.shape(a) != (len(c), T, T):
                raise ValueError(f"write_tiles: {name} must be ({len(c)}, {T}, {T}), got "
                                 f"{np.shape(a)}")  # fmt: skip
        if np.abs(c).max() > MAX_TILE_COORD:
            raise ValueError(f"write_tiles: tile coordinates beyond int32: {c.tolist()[:3]}")
        ids = self._tree.ensure_tiles(c[:, 0], c[:, 1])
        for name, a in layers.items():
            getattr(self._tree, name)[ids] = a
        self._version += 1
        self._wgen += 1  # no tile flagged: the window must be read again

    def set_waypoints(self, waypoints_W) -> None:
        """Replaces the map-wide frontier waypoints ((K, 2) world m; a station's map)."""
        w = np.asarray(waypoints_W, dtype=float).reshape(-1, 2)
        if not np.all(np.isfinite(w)):
            raise ValueError("waypoints must be finite (K, 2) world points")
        self._waypoints = w.copy()
        self._wgen += 1  # the next process() recomputes the window's waypoints

    def replace_tiles(self, source: "ElevationMap", tiles) -> None:
        """Heights, variances and visit marks of `tiles` ((K, 2) tile coordinates) taken from
        `source` (same lattice), tiles absent there becoming unknown; classes are kept until
        the next process() covering them (the tiles are marked for it). The re-fusion of moved
        submaps swaps its result in this way."""
        self._own()
        tiles = np.asarray(tiles, dtype=np.int64).reshape(-1, 2)
        if len(tiles) == 0:
            return
        if source._tree.T != self._tree.T or source.params.resolution != self.params.resolution:
            raise ValueError("replace_tiles needs a map on the same lattice")
        src = source._tree.lookup(tiles[:, 0], tiles[:, 1])
        have = (src > 0) | (self._tree.lookup(tiles[:, 0], tiles[:, 1]) > 0)
        tiles, src = tiles[have], src[have]
        if len(tiles) == 0:
            return
        dst = self._tree.ensure_tiles(tiles[:, 0], tiles[:, 1])
        for name in ("elevation", "variance", "visited"):
            getattr(self._tree, name)[dst] = getattr(source._tree, name)[src]
        if source._tree.overhead is not None or self._tree.overhead is not None:
            src_over = source._tree.ensure_overhead()
            self._tree.ensure_overhead()[dst] = src_over[src]
        self._tree.mark_dirty(dst, math.ceil(self.margin_cells / self._tree.T))
        self._version += 1

    def process(
        self, robot_position_W, time: float | None = None, full: bool = False, *, visit=True
    ) -> None:
        """Run traversability, growing, distance cost, frontier detection and clustering on the
        cache window centred at the robot ((2,) or (3,) world position), write the classes of the
        window's inner part back, and update the map-wide waypoints.

        Only the tiles changed since they were last processed (and their neighbourhood) are
        recomputed, which gives the same classes as recomputing the whole window (full=True).
        visit=False: the position is only a window centre (no visit marked, no drift noise)."""
        self._own()
        p_W = _as_point(robot_position_W, "robot_position_W")
        if time is not None:
            self.time = float(time)
        if visit:
            self.mark_visited(p_W)
        prm = self.params
        T, res = self._tree.T, prm.resolution
        t0i, t0j, n = self._window_tiles(p_W)
        with_overhead = prm.min_clearance > 0 and self._tree.overhead is not None
        ids, elev, var, stored, visited, overhead = self._gather_window(t0i, t0j, n, with_overhead)
        N, m = n * T, self.margin_cells
        origin = np.array([t0i * T * res, t0j * T * res])
        valid = ids > 0
        grown = np.float32(0.0)
        if visit:
            grown = self._grow_variance(ids[valid], p_W)
        # tile flags: 1 = heights/visits changed since the last process(), 2 = only its cells in
        # the last window's margin are stale (they matter once the window has moved)
        flags = self._tree.dirty[ids]
        moved = self._window_key is None or self._window_key[:3] != (t0i, t0j, n)
        if full:
            dirty = valid
        else:
            dirty = valid & ((flags != 0) if moved else (flags == 1))
        changed = None  # cell rectangle (r0, r1, c0, c1) of the window whose classes were redone
        if dirty.any():
            rows = np.flatnonzero(dirty.any(axis=1))
            cols = np.flatnonzero(dirty.any(axis=0))
            rect = (
                max(rows[0] * T, m),
                min((rows[-1] + 1) * T, N - m),
                max(cols[0] * T, m),
                min((cols[-1] + 1) * T, N - m),
            )
            if rect[0] < rect[1] and rect[2] < rect[3]:
                changed = rect
                if not stored.flags.writeable:  # the last window's, shared
                    stored = stored.copy()
                stored[rect[0] : rect[1], rect[2] : rect[3]] = self._classes(
                    elev, visited, rect, m, origin, overhead
                )
            kt = math.ceil(m / T)  # tiles wholly inside the inner part are now up to date
            done = np.zeros_like(dirty)
            done[kt : n - kt, kt : n - kt] = dirty[kt : n - kt, kt : n - kt]
            self._tree.dirty[ids[dirty & ~done]] = 2
            self._tree.dirty[ids[done]] = 0
        if changed is not None:
            tiles = stored.reshape(n, T, n, T).transpose(0, 2, 1, 3)
            self._tree.cell_class[ids[valid]] = tiles[valid]
        cost = self._window_cost(stored, (t0i, t0j, n), changed, full)
        for a in (elev, var, stored, visited, overhead, cost):
            if a is not None:
                a.flags.writeable = False  # shared by snapshots and the next process()
        prev = self._wcache
        same = not moved and not full and prev is not None
        same = same and prev.key[:3] == (t0i, t0j, n) and prev.gen == self._wgen
        if same and changed is None:  # same classes: same waypoints
            self._wcache = prev._replace(
                ids=ids, elevation=elev, variance=var, cell_class=stored, visited=visited,
                overhead=overhead, grown=grown,
            )  # fmt: skip
            self._version += 1
            self._window = DenseLayers(elev, var, stored, cost, origin, res)
            self._window_key = (t0i, t0j, n, self._version)
            return
        # the frontier cells of the inner part: those of the last window outside the rectangle
        # whose classes were redone, and the rectangle's own, in row-major order (ERRATA 6)
        if same:
            r0, r1, c0, c1 = changed
            f = prev.frontier
            out = (f[:, 0] < r0) | (f[:, 0] >= r1) | (f[:, 1] < c0) | (f[:, 1] >= c1)
            ni, nj = np.nonzero(stored[r0:r1, c0:c1] == CellClass.FRONTIER)
            f_loc = np.concatenate([f[out], np.stack([ni + r0, nj + c0], axis=1)])
            f_loc = f_loc[np.lexsort((f_loc[:, 1], f_loc[:, 0]))]
        else:
            fi, fj = np.nonzero(stored[m : N - m, m : N - m] == CellClass.FRONTIER)
            f_loc = np.stack([fi + m, fj + m], axis=1)
        self._wcache = _WindowCache(
            (t0i, t0j, n, with_overhead), self._wgen, ids, elev, var, stored, visited, overhead,
            grown, f_loc,
        )  # fmt: skip
        base_i, base_j = t0i * T + m, t0j * T + m
        f_ij = f_loc + np.array([t0i * T, t0j * T])
        label = cluster_frontiers(f_ij, prm.c_radius / res, prm.c_min)
        new_wp = (cluster_waypoints(f_ij, label) + 0.5) * res
        old = self._waypoints
        if old.shape[0]:
            c = np.floor(old / res).astype(np.int64)
            in_inner = (
                (c[:, 0] >= base_i)
                & (c[:, 0] < (t0i + n) * T - m)
                & (c[:, 1] >= base_j)
                & (c[:, 1] < (t0j + n) * T - m)
            )
            still = self._tree.cell_class.get_flat(self._cells_to_flat(c[:, 0], c[:, 1], False))
            old = old[~in_inner & (still == CellClass.FRONTIER)]
        self._waypoints = np.concatenate([old, new_wp], axis=0)
        self._version += 1
        self._window = DenseLayers(elev, var, stored, cost, origin, res)
        self._window_key = (t0i, t0j, n, self._version)

    def process_all(self, robot_position_W, time: float | None = None) -> None:
        """process() everywhere the map holds data, window by window, then at the robot: after a
        rebuild (loop closure) no cell's class or frontier may be left out because it lies
        beyond the cache window."""
        b = self.known_bounds()
        if b is not None:
            x0, y0, x1, y1 = b
            w0 = self.window_bounds([0.0, 0.0], inner=True)
            tile_m = self._tree.T * self.params.resolution  # windows snap to whole tiles
            step = max(min(w0[2] - w0[0], w0[3] - w0[1]) - 2 * tile_m, tile_m)
            for x in np.arange(x0 + step / 2, x1 + step / 2, step):
                for y in np.arange(y0 + step / 2, y1 + step / 2, step):
                    self.process([x, y], full=True, visit=False)
        self.process(robot_position_W, time=time, full=True)

    def _classes(self, elev, visited, rect, m, origin=None, overhead=None) -> np.ndarray:
        """Classes of the window cells rect = (r0, r1, c0, c1), computed from the heights within
        m cells of it (clipped to the window and to the known part plus one unknown cell, beyond
        which every cell is UNKNOWN). With bounds (and the window's origin), cells outside them
        are UNTRAVERSABLE and those within robot_radius of them GROWN, before frontiers. With
        the overhead layer, cells whose clearance is below min_clearance are UNTRAVERSABLE."""
        prm = self.params
        r0, r1, c0, c1 = rect
        out = np.zeros((r1 - r0, c1 - c0), dtype=np.uint8)
        s0, s1 = max(r0 - m, 0), min(r1 + m, elev.shape[0])
        q0, q1 = max(c0 - m, 0), min(c1 + m, elev.shape[1])
        known = np.isfinite(elev[s0:s1, q0:q1])
        rows = np.flatnonzero(known.any(axis=1))
        if rows.size == 0:
            return out
        cols = np.flatnonzero(known.any(axis=0))
        s0, s1 = max(s0 + rows[0] - 1, s0), min(s0 + rows[-1] + 2, s1)
        q0, q1 = max(q0 + cols[0] - 1, q0), min(q0 + cols[-1] + 2, q1)
        low_roof = None
        if overhead is not None:
            e = elev[s0:s1, q0:q1]
            with np.errstate(invalid="ignore"):
                low_roof = (overhead[s0:s1, q0:q1] - e) < prm.min_clearance
        c = traversability.classify(
            elev[s0:s1, q0:q1],
            prm.max_step,
            prm.robot_radius / prm.resolution,
            traversability.slope_rule(prm),
            low_roof,
        )
        outside = None
        if self.bounds is not None and origin is not None:
            outside = self._apply_bounds(c, origin, s0, q0)
        holes = enclosed_holes(c == CellClass.UNKNOWN, prm.hole_cells())
        seen = np.where(holes, np.uint8(CellClass.TRAVERSABLE), c) if holes.any() else c
        c[frontier_mask(seen, visited[s0:s1, q0:q1]) & ~holes] = CellClass.FRONTIER
        if outside is not None:  # outside and never measured: unknown, as any unseen cell
            c[outside & ~np.isfinite(elev[s0:s1, q0:q1])] = CellClass.UNKNOWN
        a0, a1 = max(r0, s0), min(r1, s1)
        b0, b1 = max(c0, q0), min(c1, q1)
        if a0 < a1 and b0 < b1:
            out[a0 - r0 : a1 - r0, b0 - c0 : b1 - c0] = c[a0 - s0 : a1 - s0, b0 - q0 : b1 - q0]
        return out

    def _apply_bounds(self, c: np.ndarray, origin, s0: int, q0: int) -> np.ndarray | None:
        """Cells of the block c (window rows s0.., cols q0..) outside the bounds become
        UNTRAVERSABLE, and traversable ones within robot_radius of them GROWN (the robot's
        footprint must stay inside, as beside any untraversable cell). Returns the outside
        mask (None when the block is all inside)."""
        from scipy import ndimage

        res = self.params.resolution
        xs = origin[0] + (s0 + np.arange(c.shape[0]) + 0.5) * res
        ys = origin[1] + (q0 + np.arange(c.shape[1]) + 0.5) * res
        out = ~inside(self.bounds, xs[:, None], ys[None, :])
        if not out.any():
            return None
        near = ndimage.distance_transform_edt(~out) * res <= self.params.robot_radius
        free = (c == CellClass.TRAVERSABLE) | (c == CellClass.FRONTIER)
        c[near & free & ~out] = CellClass.GROWN
        c[out] = CellClass.UNTRAVERSABLE
        return out

    def set_bounds(self, polygon) -> None:
        """Exploration bounds (K, 2) world metres, or None: cells outside are untraversable and
        never frontiers from the next process() on (hexdrake.mapping.bounds)."""
        self._own()
        self.bounds = None if polygon is None else as_polygon(polygon, "bounds")
        self._tree.dirty[1 : self._tree.n_tiles] = 1

    def _window_cost(self, stored, key, changed, full) -> np.ndarray:
        """Distance cost of the window: recomputed around the changed rectangle when the window
        is the one processed last, else over its known part (unknown cells cost d_obs)."""
        prm = self.params
        same = self._window is not None and self._window_key[:3] == key and not full
        if same:
            cost = self._window.cost
            if changed is None:
                return cost
            k = self._cost_pad()
            r0, r1, c0, c1 = changed
            a0, a1 = max(r0 - k, 0), min(r1 + k, stored.shape[0])  # cost that may change
            b0, b1 = max(c0 - k, 0), min(c1 + k, stored.shape[1])
            s0, s1 = max(a0 - k, 0), min(a1 + k, stored.shape[0])  # classes it depends on
            q0, q1 = max(b0 - k, 0), min(b1 + k, stored.shape[1])
            sub = traversability.distance_cost(stored[s0:s1, q0:q1], prm.d, prm.d_obs)
            sub = sub[a0 - s0 : a1 - s0, b0 - q0 : b1 - q0]
            if _same_bits(np.ascontiguousarray(cost[a0:a1, b0:b1]), np.ascontiguousarray(sub)):
                return cost  # (a visit's redone classes, as a rule: the copy is the window's)
            cost = cost.copy()  # the last window's is shared by its snapshots
            cost[a0:a1, b0:b1] = sub
            return cost
        cost = np.full(stored.shape, prm.d_obs, dtype=np.float32)
        known = stored != CellClass.UNKNOWN
        rows = np.flatnonzero(known.any(axis=1))
        if rows.size:
            cols = np.flatnonzero(known.any(axis=0))
            sub = (
                slice(max(rows[0] - 1, 0), rows[-1] + 2),
                slice(max(cols[0] - 1, 0), cols[-1] + 2),
            )
            cost[sub] = traversability.distance_cost(stored[sub], prm.d, prm.d_obs)
        return cost

    def _grow_variance(self, tiles: np.ndarray, p_W: np.ndarray) -> None:
        """Pose-drift process noise: the known cells of the window gain variance_growth m^2 per
        metre the robot moved since the last process(), so that a drifting pose estimate lets
        new measurements override old ones instead of averaging with them (0: thesis eq. 22-23
        alone). Classes depend on heights only, so no tile needs reprocessing."""
        q = self.params.variance_growth
        moved = 0.0 if self._last_p is None else float(np.linalg.norm(p_W[:2] - self._last_p))
        self._last_p = np.array(p_W[:2], dtype=float)
        if q <= 0 or moved <= 0 or tiles.size == 0:
            return np.float32(0.0)
        d = np.float32(q * moved)
        v = self._tree.variance[tiles]
        v += d  # inf (unknown) stays inf
        self._tree.variance[tiles] = v
        return d

    def grow_variance(self, metres: float) -> None:
        """The pose-drift process noise process() adds in the window as the robot moves
        (variance_growth per metre), on every known cell: a map rebuilt from kept scans replays
        it between them so old readings give way to new ones as they did live."""
        self._own()
        q = self.params.variance_growth
        if q <= 0 or not metres > 0:
            return
        # every tile but tile 0, the unknown tile; inf (unknown) stays inf
        self._tree.variance.add_all(self._tree.n_tiles, np.float32(q * metres))
        self._wgen += 1  # no tile flagged: the window must be read again

    # -- exploration helpers -------------------------------------------------------------------
    def mark_visited(self, position_W) -> None:
        """Record that the robot centre was at position_W: cells within visited_radius can no
        longer be frontiers (rule 4, ERRATA 5). process() does this itself."""
        self._own()
        p = _as_point(position_W, "position_W")
        self._check_extent(p, "position_W", self.params.visited_radius)
        i, j = self._disc_cells(p, self.params.visited_radius)
        if i.size == 0:
            return
        flat = self._cells_to_flat(i, j, allocate=True)
        self._tree.visited.set_flat(flat, 1)
        self._tree.mark_dirty(flat // (self._tree.T**2))  # rule 4 depends on the cell only
        self._version += 1

    def mark_visited_many(self, positions_W) -> None:
        """mark_visited for many positions (N, 2+) at once (a re-fused submap's path)."""
        P = np.asarray(positions_W, dtype=float).reshape(len(positions_W), -1)
        if len(P) == 0:
            return
        if P.shape[1] < 2 or not np.all(np.isfinite(P[:, :2])):
            raise ValueError("positions_W must be finite (N, 2) or (N, 3) points")
        self._own()
        r = self.params.visited_radius
        res = self.params.resolution
        k = int(math.ceil(r / res)) + 1
        off = np.arange(-k, k + 1)
        base = np.floor(P[:, :2] / res).astype(np.int64)
        i = base[:, 0, None, None] + off[None, :, None]
        j = base[:, 1, None, None] + off[None, None, :]
        d2 = ((i + 0.5) * res - P[:, 0, None, None]) ** 2 + (
            (j + 0.5) * res - P[:, 1, None, None]
        ) ** 2
        i, j = np.broadcast_arrays(i, j)
        hit = d2 <= r * r + 1e-12
        cells = np.unique(np.c_[i[hit], j[hit]], axis=0)
        flat = self._cells_to_flat(cells[:, 0], cells[:, 1], allocate=True)
        self._tree.visited.set_flat(flat, 1)
        self._tree.mark_dirty(flat // (self._tree.T**2))
        self._version += 1

    def mark_visited_cells(self, i, j) -> None:
        """Sets the visited flag of exactly the cells (i, j) (int arrays; a teammate's visited
        cells merged into this map, issue 14)."""
        i = np.asarray(i, dtype=np.int64).reshape(-1)
        j = np.asarray(j, dtype=np.int64).reshape(-1)
        if i.size == 0:
            return
        self._own()
        flat = self._cells_to_flat(i, j, allocate=True)
        self._tree.visited.set_flat(flat, 1)
        self._tree.mark_dirty(flat // (self._tree.T**2))
        self._version += 1

    def clear_untraversable(self, center_W, radius: float) -> int:
        """Temporarily mark UNTRAVERSABLE and GROWN cells within `radius` of center_W as
        TRAVERSABLE (4.3.6) so a path out can be planned; the next process() covering them
        classifies them again. Returns the number of cells cleared."""
        self._own()
        p = _as_point(center_W, "center_W")
        if not (math.isfinite(radius) and radius >= 0):
            raise ValueError(f"radius must be a finite number >= 0 m, got {radius!r}")
        i, j = self._disc_cells(p, float(radius))
        flat = self._cells_to_flat(i, j, allocate=False)
        flat = flat[flat >= self._tree.T * self._tree.T]  # never write the unknown tile 0
        cls = self._tree.cell_class
        now = cls.get_flat(flat)
        hit = flat[(now == CellClass.UNTRAVERSABLE) | (now == CellClass.GROWN)]
        cls.set_flat(hit, CellClass.TRAVERSABLE)
        if hit.size:
            self._tree.mark_dirty(hit // (self._tree.T**2))  # the next process() undoes it
            self._version += 1
            if self._window is not None:
                t0i, t0j, n, _ = self._window_key
                _, stored = self._gather(t0i, t0j, n, n, ("cell_class",))
                w = self._window
                cost = traversability.distance_cost(stored, self.params.d, self.params.d_obs)
                self._window = DenseLayers(
                    w.elevation, w.variance, stored, cost, w.origin, w.resolution
                )
                self._window_key = (t0i, t0j, n, self._version)
        return int(hit.size)

    @property
    def waypoints(self) -> np.ndarray:
        """(K, 2) world positions, m: one waypoint per frontier cluster over the whole map."""
        return self._waypoints.copy()

    def snapshot(self, center_W=None, time: float | None = None) -> MapSnapshot:
        """An immutable copy of the cache window around center_W (default: the last processed
        window) with the waypoints and the time of the last update."""
        t = self.time if time is None else float(time)
        if center_W is None:
            if self._window is None:
                raise ValueError("snapshot() needs center_W before the first process()")
            t0i, t0j, n, _ = self._window_key
        else:
            t0i, t0j, n = self._window_tiles(center_W)
        if self._window is not None and self._window_key == (t0i, t0j, n, self._version):
            w = self._window  # read-only arrays, never written again: shared
            layers = DenseLayers(
                w.elevation, w.variance, w.cell_class, w.cost, w.origin.copy(), w.resolution
            )
        else:
            T, res = self._tree.T, self.params.resolution
            layers = self.dense(
                t0i * T * res, t0j * T * res, (t0i + n) * T * res, (t0j + n) * T * res
            )
        return MapSnapshot(layers=layers, waypoints=self.waypoints, time=t)

    # -- dense access --------------------------------------------------------------------------
    def _cell_range(self, lo: float, hi: float) -> tuple[int, int]:
        res = self.params.resolution
        a = math.floor(lo / res + 1e-9)
        b = math.ceil(hi / res - 1e-9)
        return a, max(b, a + 1)

    def dense(self, xmin=None, ymin=None, xmax=None, ymax=None) -> DenseLayers:
        """DenseLayers over the lattice cells covering [xmin, xmax) x [ymin, ymax) (m); the origin
        is a multiple of the resolution. The cost is computed from the stored classes with a
        margin, so it is exact inside. With no arguments, the whole known area (dense_all)."""
        if xmin is None and ymin is None and xmax is None and ymax is None:
            return self.dense_all()
        b = np.array([xmin, ymin, xmax, ymax], dtype=float)
        if not np.all(np.isfinite(b)) or b[2] <= b[0] or b[3] <= b[1]:
            raise ValueError(f"dense() needs finite xmin < xmax and ymin < ymax, got {b}")
        i0, i1 = self._cell_range(b[0], b[2])
        j0, j1 = self._cell_range(b[1], b[3])
        pad = self._cost_pad()
        T = self._tree.T
        ti0, tj0 = (i0 - pad) // T, (j0 - pad) // T
        ti1, tj1 = (i1 + pad - 1) // T + 1, (j1 + pad - 1) // T + 1
        cells = (ti1 - ti0) * (tj1 - tj0) * T * T
        if cells > MAX_DENSE_CELLS:
            raise MapTooLargeError(
                f"a dense map of [{b[0]:.6g}, {b[2]:.6g}] x [{b[1]:.6g}, {b[3]:.6g}] m needs "
                f"{cells} cells, more than MAX_DENSE_CELLS = {MAX_DENSE_CELLS}; save() the map "
                "(a tiled .hxmap file of the known tiles only) or take dense(xmin, ymin, xmax, "
                "ymax) of a part"
            )
        _, elev, var, cls = self._gather(
            ti0, tj0, ti1 - ti0, tj1 - tj0, ("elevation", "variance", "cell_class")
        )
        cost = traversability.distance_cost(cls, self.params.d, self.params.d_obs)
        s = (slice(i0 - ti0 * T, i1 - ti0 * T), slice(j0 - tj0 * T, j1 - tj0 * T))
        res = self.params.resolution
        return DenseLayers(
            np.ascontiguousarray(elev[s]),
            np.ascontiguousarray(var[s]),
            np.ascontiguousarray(cls[s]),
            np.ascontiguousarray(cost[s]),
            np.array([i0 * res, j0 * res]),
            res,
        )

    def known_bounds(self) -> tuple[float, float, float, float] | None:
        """(xmin, ymin, xmax, ymax), m, of the tiles holding data; None for an empty map."""
        tr = self._tree
        if tr.n_tiles <= 1:
            return None
        c = tr.tile_coords[1 : tr.n_tiles].astype(np.int64)
        step = tr.T * self.params.resolution
        lo, hi = c.min(axis=0), c.max(axis=0) + 1
        return (lo[0] * step, lo[1] * step, hi[0] * step, hi[1] * step)

    def dense_all(self) -> DenseLayers:
        """DenseLayers over every tile holding data (one unknown cell for an empty map); the
        bounding box of the known tiles, so MapTooLargeError past MAX_DENSE_CELLS (two mapped
        areas far apart)."""
        b = self.known_bounds()
        if b is None:
            res = self.params.resolution
            return self.dense(0.0, 0.0, res, res)
        return self.dense(*b)

    # -- size, files, pictures -----------------------------------------------------------------
    def memory_bytes(self) -> int:
        """Bytes held by the quadtree's node table and tile pools (allocated capacity) and the
        waypoints; the cache window is a transient and not counted."""
        return self._tree.memory_bytes() + int(self._waypoints.nbytes)

    def shrink_to_fit(self) -> None:
        """Release the spare capacity of the pools."""
        self._own()
        self._tree.shrink_to_fit()
        self._wgen += 1

    @property
    def tile_count(self) -> int:
        return self._tree.n_tiles - 1

    @property
    def node_count(self) -> int:
        return self._tree.n_nodes - 1

    def save(self, path) -> None:
        """Write the map to `path` (an .npz archive, versioned) atomically."""
        mapfile.save_map(self, path)

    @classmethod
    def load(cls, path, max_cells: int | None = MAX_FILE_CELLS) -> "ElevationMap":
        """Read a map written by save(); raises MapFileError (a ValueError) for a truncated,
        corrupted, foreign or wrong-version file, or one declaring more than max_cells cells
        (None: no limit). Never unpickles."""
        return mapfile.load_map(path, cls, max_cells)

    def to_image(self, layers: DenseLayers | None = None, **overlays) -> np.ndarray:
        """RGB picture (Fig. 4 colours) of `layers` (default: the whole known map) with the
        waypoints; see hexdrake.mapping.image.to_image for the overlays."""
        from hexdrake.mapping.image import to_image

        overlays.setdefault("waypoints", self._waypoints)
        return to_image(self.dense_all() if layers is None else layers, **overlays)

    def write_png(self, path, layers: DenseLayers | None = None, **overlays) -> None:
        """Write to_image() as a PNG (matplotlib)."""
        from hexdrake.mapping.image import write_png

        overlays.setdefault("waypoints", self._waypoints)
        write_png(path, self.dense_all() if layers is None else layers, **overlays)
