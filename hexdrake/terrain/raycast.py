"""Ray casting against the world's grids (issue 12: the LIDAR's simulation), compiled with numba.

The floor is the piecewise-constant Heightfield (flat square tops joined by vertical faces, the
very surface of the contact and render meshes); an optional roof grid on the same lattice gives
per sample the height of the roof's underside (NaN: open sky). A ray walks the samples its
(x, y) projection crosses (Amanatides & Woo's grid traversal) and stops at the first face or top
it meets, so a range is exact to rounding, not to a marching step. Other robots are oriented
boxes (a slab test in each box's frame); a ray stops at the nearer of the grid and the boxes.
"""

import math

import numpy as np
from numba import njit


@njit(cache=True)
def _cast(heights, ceiling, has_ceiling, x0, y0, res, origins, dirs, t_max, out):
    ni, nj = heights.shape
    x1 = x0 + ni * res
    y1 = y0 + nj * res
    for k in range(origins.shape[0]):
        ox, oy, oz = origins[k, 0], origins[k, 1], origins[k, 2]
        dx, dy, dz = dirs[k, 0], dirs[k, 1], dirs[k, 2]
        out[k] = math.inf
        # the part of the ray over the grid: slab test in x and y
        t0, t1 = 0.0, t_max
        if abs(dx) < 1e-12:
            if ox < x0 or ox >= x1:
                continue
        else:
            a, b = (x0 - ox) / dx, (x1 - ox) / dx
            t0, t1 = max(t0, min(a, b)), min(t1, max(a, b))
        if abs(dy) < 1e-12:
            if oy < y0 or oy >= y1:
                continue
        else:
            a, b = (y0 - oy) / dy, (y1 - oy) / dy
            t0, t1 = max(t0, min(a, b)), min(t1, max(a, b))
        if t0 >= t1:
            continue
        t = t0
        px, py = ox + t * dx, oy + t * dy
        i = min(max(int(math.floor((px - x0) / res)), 0), ni - 1)
        j = min(max(int(math.floor((py - y0) / res)), 0), nj - 1)
        if dx > 0:
            si, tnx, tdx = 1, (x0 + (i + 1) * res - ox) / dx, res / dx
        elif dx < 0:
            si, tnx, tdx = -1, (x0 + i * res - ox) / dx, -res / dx
        else:
            si, tnx, tdx = 0, math.inf, math.inf
        if dy > 0:
            sj, tny, tdy = 1, (y0 + (j + 1) * res - oy) / dy, res / dy
        elif dy < 0:
            sj, tny, tdy = -1, (y0 + j * res - oy) / dy, -res / dy
        else:
            sj, tny, tdy = 0, math.inf, math.inf
        while True:
            t_exit = min(tnx, tny, t1)
            z_in, z_out = oz + t * dz, oz + t_exit * dz
            h = heights[i, j]
            if z_in <= h:  # a vertical face at the sample's edge (or the origin underground)
                out[k] = t
                break
            if z_out <= h:  # the flat top
                out[k] = (h - oz) / dz
                break
            if has_ceiling:
                c = ceiling[i, j]
                if c == c:  # not NaN: a roof over this sample
                    if z_in >= c:
                        out[k] = t
                        break
                    if z_out >= c:
                        out[k] = (c - oz) / dz
                        break
            if t_exit >= t1:
                break
            if tnx < tny:
                i += si
                t = tnx
                tnx += tdx
            else:
                j += sj
                t = tny
                tny += tdy
            if i < 0 or i >= ni or j < 0 or j >= nj:
                break


@njit(cache=True)
def _cast_boxes(origins, dirs, R, p, half, out):  # pragma: no cover - compiled
    """out[k] = min(out[k], the distance to the first of the boxes (rotation R (K, 3, 3) and
    centre p (K, 3) in the world, half-sides half (K, 3)) the ray enters; a ray starting inside
    a box hits it at 0)."""
    for k in range(origins.shape[0]):
        for b in range(R.shape[0]):
            t0, t1 = 0.0, out[k]
            for a in range(3):  # the ray in the box's frame: R^T (o - p), R^T d
                o = 0.0
                d = 0.0
                for c in range(3):
                    o += R[b, c, a] * (origins[k, c] - p[b, c])
                    d += R[b, c, a] * dirs[k, c]
                if abs(d) < 1e-12:
                    if o < -half[b, a] or o > half[b, a]:
                        t0, t1 = 1.0, 0.0
                        break
                else:
                    lo, hi = (-half[b, a] - o) / d, (half[b, a] - o) / d
                    if lo > hi:
                        lo, hi = hi, lo
                    t0, t1 = max(t0, lo), min(t1, hi)
                if t0 > t1:
                    break
            if t0 <= t1 and t0 < out[k]:
                out[k] = t0


def as_boxes(boxes):
    """(R (K, 3, 3), centre (K, 3), half-sides (K, 3)) from K boxes given as (X_WO (K, 4, 4),
    half-sides (K, 3)); raises ValueError naming what is wrong."""
    X, half = boxes
    X = np.asarray(X, dtype=np.float64).reshape(-1, 4, 4)
    half = np.asarray(half, dtype=np.float64).reshape(-1, 3)
    if len(X) != len(half):
        raise ValueError(f"boxes: {len(X)} poses but {len(half)} half-sides")
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(half)) and np.all(half > 0)):
        raise ValueError("boxes: poses must be finite and half-sides finite and positive")
    return (np.ascontiguousarray(X[:, :3, :3]), np.ascontiguousarray(X[:, :3, 3]),
            np.ascontiguousarray(half))  # fmt: skip


def cast_rays(heightfield, origins, dirs, max_range: float, ceiling=None,
              boxes=None) -> np.ndarray:  # fmt: skip
    """(N,) distance along each unit direction (N, 3) from its origin (N, 3) to the first floor
    or roof surface, inf where none lies within max_range (or the ray leaves the grid).
    `ceiling`: None or an array of the heightfield's shape (roof underside heights, NaN open).
    `boxes`: None or (X_WO (K, 4, 4), half-sides (K, 3)) of K oriented boxes (other robots)."""
    origins = np.ascontiguousarray(np.asarray(origins, dtype=np.float64).reshape(-1, 3))
    dirs = np.ascontiguousarray(np.asarray(dirs, dtype=np.float64).reshape(-1, 3))
    if origins.shape != dirs.shape:
        raise ValueError(f"origins {origins.shape} and dirs {dirs.shape} differ in shape")
    h = heightfield.heights
    if ceiling is None:
        roof, has = np.zeros((1, 1)), False
    else:
        roof = np.ascontiguousarray(np.asarray(ceiling, dtype=np.float64))
        if roof.shape != h.shape:
            raise ValueError(f"ceiling shape {roof.shape} differs from the heightfield's {h.shape}")
        has = True
    out = np.empty(len(origins))
    x0, y0 = (float(v) for v in heightfield.origin)
    # a ray with a non-finite origin or direction has no return (its grid walk would not end):
    # cast from outside the grid, away from it, and answered inf
    bad = ~(np.all(np.isfinite(origins), axis=1) & np.all(np.isfinite(dirs), axis=1))
    if bad.any():
        origins, dirs = origins.copy(), dirs.copy()
        origins[bad] = [x0 - 1.0, y0 - 1.0, 0.0]
        dirs[bad] = [-1.0, 0.0, 0.0]
    _cast(h, roof, has, x0, y0, float(heightfield.resolution), origins, dirs,
          float(max_range), out)  # fmt: skip
    if boxes is not None:
        R, p, half = as_boxes(boxes)
        if len(R):
            lim = np.minimum(out, float(max_range))
            hit = lim.copy()
            _cast_boxes(origins, dirs, R, p, half, hit)
            out = np.where(hit < lim, hit, out)
    out[bad] = np.inf
    return out
