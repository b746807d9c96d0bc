"""Traversability eq. (24), growing untraversable cells and the distance cost (thesis 4.3.2-4.3.3).

Growing and the distance cost both use one exact Euclidean distance transform (Felzenszwalb and
Huttenlocher, compiled), so obstacles grow by a true circle and the cost of Algorithm 1 has no D8
octagon artefacts (ERRATA 4). All functions work on dense arrays indexed [i, j].
"""

import numba
import numpy as np

from hexdrake.mapping.layers import CellClass

_INF = 1e18


@numba.njit(cache=True, nogil=True)
def _edt_1d(f, d, v, z, n):  # pragma: no cover - compiled
    k = 0
    v[0] = 0
    z[0] = -_INF
    z[1] = _INF
    for q in range(1, n):
        s = ((f[q] + q * q) - (f[v[k]] + v[k] * v[k])) / (2.0 * q - 2.0 * v[k])
        while s <= z[k]:
            k -= 1
            s = ((f[q] + q * q) - (f[v[k]] + v[k] * v[k])) / (2.0 * q - 2.0 * v[k])
        k += 1
        v[k] = q
        z[k] = s
        z[k + 1] = _INF
    k = 0
    for q in range(n):
        while z[k + 1] < q:
            k += 1
        d[q] = (q - v[k]) * (q - v[k]) + f[v[k]]


@numba.njit(cache=True, nogil=True)
def _edt_sq(feature):  # pragma: no cover - compiled
    ni, nj = feature.shape
    g = np.empty((ni, nj), np.float64)
    dist = np.full(nj, _INF)
    for i in range(ni):  # exact 1-D distances along each column, swept row by row (cache)
        for j in range(nj):
            if feature[i, j]:
                dist[j] = 0.0
            elif dist[j] < _INF:
                dist[j] += 1.0
            g[i, j] = dist[j]
    dist[:] = _INF
    for i in range(ni - 1, -1, -1):
        for j in range(nj):
            if feature[i, j]:
                dist[j] = 0.0
            elif dist[j] < _INF:
                dist[j] += 1.0
            best = min(dist[j], g[i, j])
            g[i, j] = best * best if best < _INF else _INF
    out = np.empty((ni, nj), np.float64)
    n = max(ni, nj)
    f = np.empty(n, np.float64)
    d = np.empty(n, np.float64)
    v = np.empty(n, np.int64)
    z = np.empty(n + 1, np.float64)
    for i in range(ni):  # lower envelope of parabolas along each row
        for j in range(nj):
            f[j] = g[i, j]
        _edt_1d(f, d, v, z, nj)
        for j in range(nj):
            out[i, j] = d[j]
    return out


def squared_distance(feature: np.ndarray) -> np.ndarray:
    """Squared Euclidean distance, in cells, from each cell to the nearest True cell of
    `feature` (0 on them; >= 1e18 when there is none)."""
    return _edt_sq(np.ascontiguousarray(feature, dtype=np.bool_))


def max_height_difference(elevation: np.ndarray) -> np.ndarray:
    """Eq. (24): g_h(i, j), the largest |h(i, j) - h(n)| over the known 4-neighbours n; 0 for a
    cell with no known neighbour and for unknown cells."""
    h = elevation
    g = np.zeros(h.shape, dtype=h.dtype)
    with np.errstate(invalid="ignore"):
        di = np.abs(h[1:, :] - h[:-1, :])
        dj = np.abs(h[:, 1:] - h[:, :-1])
    np.fmax(g[1:, :], di, out=g[1:, :])  # fmax ignores the NaN of unknown neighbours
    np.fmax(g[:-1, :], di, out=g[:-1, :])
    np.fmax(g[:, 1:], dj, out=g[:, 1:])
    np.fmax(g[:, :-1], dj, out=g[:, :-1])
    return g


def untraversable(elevation: np.ndarray, max_step: float) -> np.ndarray:
    """Known cells whose eq. (24) height difference exceeds g_max."""
    return np.isfinite(elevation) & (max_height_difference(elevation) > max_step)


def grown_mask(known: np.ndarray, untrav: np.ndarray, radius_cells: float) -> np.ndarray:
    """Known, traversable cells whose centre lies within `radius_cells` (Euclidean, cell centres)
    of an untraversable cell's centre: the true circle of ERRATA 4."""
    if not untrav.any():
        return np.zeros(untrav.shape, dtype=bool)
    d2 = squared_distance(untrav)
    return known & ~untrav & (d2 <= radius_cells * radius_cells + 1e-9)


def classify(elevation: np.ndarray, max_step: float, grow_radius_cells: float) -> np.ndarray:
    """Cell classes UNKNOWN / TRAVERSABLE / UNTRAVERSABLE / GROWN of a dense elevation array."""
    known = np.isfinite(elevation)
    untrav = untraversable(elevation, max_step)
    grown = grown_mask(known, untrav, grow_radius_cells)
    cls = known.astype(np.uint8)  # TRAVERSABLE = 1, UNKNOWN = 0
    cls[untrav] = CellClass.UNTRAVERSABLE
    cls[grown] = CellClass.GROWN
    return cls


def distance_cost(cell_class: np.ndarray, d: float, d_obs: float) -> np.ndarray:
    """Algorithm 1 with the exact Euclidean distance (ERRATA 4): max(0, d_obs - d dist), dist in
    cells to the nearest UNTRAVERSABLE or UNKNOWN cell; d_obs on those cells. float32."""
    obstacle = (cell_class == CellClass.UNTRAVERSABLE) | (cell_class == CellClass.UNKNOWN)
    if not obstacle.any():
        return np.zeros(cell_class.shape, dtype=np.float32)
    dist = np.sqrt(squared_distance(obstacle))
    return np.maximum(0.0, d_obs - d * dist).astype(np.float32)
