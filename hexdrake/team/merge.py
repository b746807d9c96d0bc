"""Merging a teammate's map updates into a robot's own map (issue 14), and masking teammates out
of a robot's cloud. Start poses are known, so both maps share the world frame and the tiles'
lattice: a received cell fills a cell the robot has not measured itself (its own measurements
win; a cell is fused once, so a teammate's repeated updates of it are not counted again), and
the teammate's visited marks are copied (its footprint is no frontier)."""

import numpy as np

from hexdrake.sharing.tiles import QuantizedTiles, dequantize


def received_cells(q: QuantizedTiles, height_step: float, resolution: float):
    """(points (N, 3) at the centres of the known cells, variances (N,), visited cells (M, 2)
    int64) of received quantised tiles."""
    if len(q) == 0:
        return np.zeros((0, 3)), np.zeros(0), np.zeros((0, 2), np.int64)
    elev, var, _, vis = dequantize(q, height_step)
    T = elev.shape[1]
    k, a, b = np.nonzero(np.isfinite(elev))
    i = q.coords[k, 0] * T + a
    j = q.coords[k, 1] * T + b
    pts = np.stack([(i + 0.5) * resolution, (j + 0.5) * resolution,
                    elev[k, a, b].astype(float)], axis=1)  # fmt: skip
    kv, av, bv = np.nonzero(vis > 0)
    visited = np.stack([q.coords[kv, 0] * T + av, q.coords[kv, 1] * T + bv], axis=1)
    return pts, var[k, a, b].astype(float), visited.astype(np.int64)


def unknown_in(m, points_W) -> np.ndarray:
    """(N,) bool: which points fall in cells the map `m` (ElevationMap) has no height for."""
    p = np.asarray(points_W, dtype=float).reshape(-1, 3)
    if len(p) == 0:
        return np.zeros(0, dtype=bool)
    res = m.params.resolution
    T = m.params.tile_cells
    i = np.floor(p[:, 0] / res).astype(np.int64)
    j = np.floor(p[:, 1] / res).astype(np.int64)
    ti, tj = np.floor_divide(i, T), np.floor_divide(j, T)
    lo_i, lo_j = int(ti.min()), int(tj.min())
    ni, nj = int(ti.max()) - lo_i + 1, int(tj.max()) - lo_j + 1
    coords, elev = m.read_tiles(lo_i, lo_j, ni, nj)[:2]
    known = np.zeros((ni * T, nj * T), dtype=bool)
    for k, (ci, cj) in enumerate(coords):
        a, b = (int(ci) - lo_i) * T, (int(cj) - lo_j) * T
        known[a : a + T, b : b + T] = np.isfinite(elev[k])
    return ~known[i - lo_i * T, j - lo_j * T]


def merge_received(m, q: QuantizedTiles, height_step: float, keep_out=None, X=None) -> int:
    """Fuses the received tiles' known cells into the cells of `m` it does not know yet, and
    copies their visited marks. keep_out: (x, y, radius) of a disc left alone (the robot's own
    footprint: a teammate's view of it is its body, not the ground). X: the pose of the
    sender's frame in the robot's (hexdrake.team.frames.Pose2; unknown start poses), the
    tiles' cell centres are moved by it (None: the frames are one). Returns the cells filled."""
    res = m.params.resolution
    pts, var, visited = received_cells(q, height_step, res)
    if X is not None:
        pts = X.apply(pts)
        if len(visited):
            c = X.apply((visited + 0.5) * res)
            visited = np.floor(c / res).astype(np.int64)
    n = 0
    if len(pts) and keep_out is not None:
        x, y, r = keep_out
        far = (pts[:, 0] - x) ** 2 + (pts[:, 1] - y) ** 2 > r * r
        pts, var = pts[far], var[far]
    if len(pts):
        new = unknown_in(m, pts)
        if new.any():
            n = m.insert_fused(pts[new], var[new])
    if len(visited):
        m.mark_visited_cells(visited[:, 0], visited[:, 1])
    return n


def mask_teammates(points_W: np.ndarray, teammates_W, radius: float, height: float) -> np.ndarray:
    """(N,) bool: the points (N, 3) to keep, i.e. not within `radius` (horizontally) of a
    teammate's body position (M, 3) and below `height` above it (its body and legs)."""
    p = np.asarray(points_W, dtype=float).reshape(-1, 3)
    t = np.asarray(teammates_W, dtype=float).reshape(-1, 3)
    keep = np.ones(len(p), dtype=bool)
    for q in t:
        d2 = (p[:, 0] - q[0]) ** 2 + (p[:, 1] - q[1]) ** 2
        keep &= ~((d2 <= radius * radius) & (p[:, 2] <= q[2] + height))
    return keep
