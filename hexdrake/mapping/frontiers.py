"""Frontier cells (thesis 4.3.4, four rules on the 4-neighbourhood) and their clustering by
Algorithm 2 (ERRATA 6: deterministic row-major order, c_radius 0.5 m, c_min 5 cells), with one
waypoint per cluster: the frontier cell closest to the cluster mean.
"""

import numba
import numpy as np

from hexdrake.mapping.layers import CellClass

_UNKNOWN = np.uint8(CellClass.UNKNOWN)
_TRAV = np.uint8(CellClass.TRAVERSABLE)
_UNTRAV = np.uint8(CellClass.UNTRAVERSABLE)
_GROWN = np.uint8(CellClass.GROWN)


@numba.njit(cache=True, nogil=True)
def _frontier_mask(cls, visited):  # pragma: no cover - compiled
    ni, nj = cls.shape
    out = np.zeros((ni, nj), np.bool_)
    for i in range(ni):
        for j in range(nj):
            if cls[i, j] != _TRAV or visited[i, j]:
                continue
            any_trav = False
            any_unknown = False
            any_bad = False
            for k in range(4):
                a = i + (k == 0) - (k == 1)
                b = j + (k == 2) - (k == 3)
                if a < 0 or a >= ni or b < 0 or b >= nj:
                    continue  # beyond the edge: none of the classes
                c = cls[a, b]
                any_trav |= c == _TRAV
                any_unknown |= c == _UNKNOWN
                any_bad |= (c == _UNTRAV) | (c == _GROWN)
            out[i, j] = any_trav and any_unknown and not any_bad
    return out


def frontier_mask(cell_class: np.ndarray, visited: np.ndarray) -> np.ndarray:
    """Frontier cells of a class array without FRONTIER entries (4.3.4):

    1. the cell is TRAVERSABLE and at least one 4-neighbour is TRAVERSABLE;
    2. at least one 4-neighbour is UNKNOWN;
    3. no 4-neighbour is UNTRAVERSABLE or GROWN (a grown cell is untraversable for the centre);
    4. the robot centre has not been close to the cell (`visited` is False; ERRATA 5).
    Cells beyond the array edge count as none of these classes.
    """
    cls = np.ascontiguousarray(cell_class, dtype=np.uint8)
    vis = np.ascontiguousarray(visited, dtype=np.bool_)
    if cls.shape != vis.shape:
        raise ValueError(f"visited has shape {vis.shape}, expected {cls.shape} like cell_class")
    return _frontier_mask(cls, vis)


def enclosed_holes(unknown: np.ndarray, max_cells: int) -> np.ndarray:
    """(I, J) bool: the cells of the unknown patches (8-connected components of `unknown`) of
    at most max_cells cells that do not touch the array's edge (beyond it: not known to be
    enclosed). Such a patch is a hole in measured ground, no frontier."""
    unknown = np.asarray(unknown, dtype=bool)
    if max_cells < 1 or unknown.size == 0 or not unknown.any():
        return np.zeros(unknown.shape, dtype=bool)
    from scipy import ndimage

    label, n = ndimage.label(unknown, structure=np.ones((3, 3), dtype=bool))
    size = np.bincount(label.ravel(), minlength=n + 1)
    small = size <= max_cells
    small[0] = False
    edge = np.concatenate([label[0], label[-1], label[:, 0], label[:, -1]])
    small[edge] = False
    return small[label]


@numba.njit(cache=True, nogil=True)
def _cluster(ij, radius2, c_min):  # pragma: no cover - compiled
    n = ij.shape[0]
    label = np.full(n, -1, np.int64)
    first = np.empty(n, np.int64)  # index of the first cell of each cluster
    k = 0
    for f in range(n):
        best = -1
        best_d2 = radius2
        for c in range(k):  # compare with the first cell of each cluster (Algorithm 2, line 3)
            di = ij[f, 0] - ij[first[c], 0]
            dj = ij[f, 1] - ij[first[c], 1]
            d2 = di * di + dj * dj
            if d2 <= best_d2 and (best < 0 or d2 < best_d2):
                best = c
                best_d2 = d2
        if best < 0:
            first[k] = f
            label[f] = k
            k += 1
        else:
            label[f] = best
    size = np.zeros(k, np.int64)
    for f in range(n):
        size[label[f]] += 1
    new_id = np.full(k, -1, np.int64)
    m = 0
    for c in range(k):  # drop clusters smaller than c_min (Algorithm 2, lines 8-10)
        if size[c] >= c_min:
            new_id[c] = m
            m += 1
    for f in range(n):
        label[f] = new_id[label[f]]
    return label, m


def cluster_frontiers(ij: np.ndarray, radius_cells: float, c_min: int) -> np.ndarray:
    """Algorithm 2 on frontier cells `ij` (F, 2) in the given order: each cell joins the cluster
    whose first cell is nearest and within `radius_cells` (so a cluster spans at most 2 c_radius),
    else starts one; clusters under `c_min` cells are dropped. Returns (F,) labels, -1 dropped."""
    ij = np.ascontiguousarray(ij, dtype=np.float64).reshape(-1, 2)
    label, _ = _cluster(ij, float(radius_cells) ** 2 + 1e-9, int(c_min))
    return label


def cluster_waypoints(ij: np.ndarray, label: np.ndarray) -> np.ndarray:
    """(K, 2) cell indices (float) of the waypoint of each cluster: its cell closest to the mean
    (first such cell on ties)."""
    ij = np.asarray(ij, dtype=np.float64).reshape(-1, 2)
    k = int(label.max()) + 1 if label.size else 0
    if k == 0:
        return np.zeros((0, 2))
    keep = label >= 0
    lab = label[keep]
    pts = ij[keep]
    count = np.bincount(lab, minlength=k)
    mean = np.stack(
        [np.bincount(lab, pts[:, 0], k) / count, np.bincount(lab, pts[:, 1], k) / count], axis=1
    )
    d2 = ((pts - mean[lab]) ** 2).sum(axis=1)
    order = np.lexsort((np.arange(lab.size), d2, lab))  # by cluster, then distance, then order
    first = np.ones(order.size, dtype=bool)
    first[1:] = lab[order][1:] != lab[order][:-1]
    return pts[order[first]]
