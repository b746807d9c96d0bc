"""Ray casting against the world's grids (issue 12: the LIDAR's simulation), compiled with numba.

The floor is the piecewise-constant Heightfield (flat square tops joined by vertical faces, the
very surface of the contact and render meshes); an optional roof grid on the same lattice gives
per sample the height of the roof's underside (NaN: open sky). A ray walks the samples its
(x, y) projection crosses (Amanatides & Woo's grid traversal) and stops at the first face or top
it meets, so a range is exact to rounding, not to a marching step.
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


def cast_rays(heightfield, origins, dirs, max_range: float, ceiling=None) -> np.ndarray:
    """(N,) distance along each unit direction (N, 3) from its origin (N, 3) to the first floor
    or roof surface, inf where none lies within max_range (or the ray leaves the grid).
    `ceiling`: None or an array of the heightfield's shape (roof underside heights, NaN open)."""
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
    _cast(h, roof, has, x0, y0, float(heightfield.resolution), origins, dirs,
          float(max_range), out)  # fmt: skip
    return out
