"""Path smoothing by a sliding average, validity-checked against the map (thesis 4.3.5).

The window shrinks (by 2 cells at a time) until the smoothed polyline crosses only cells a path
may enter; window 1 is the A* path itself. The ends of the path stay fixed.
"""

import numpy as np

from hexdrake.mapping.layers import DenseLayers
from hexdrake.planning.enterable import enterable_codes


def sliding_average(path: np.ndarray, window: int) -> np.ndarray:
    """Centred moving average of a (K, 2) path; near the ends the window shrinks symmetrically,
    so the first and last points are kept exactly."""
    path = np.asarray(path, dtype=float)
    k = len(path)
    half = max(0, (int(window) - 1) // 2)
    if half == 0 or k < 3:
        return path.copy()
    idx = np.arange(k)
    h = np.minimum(half, np.minimum(idx, k - 1 - idx))
    csum = np.vstack([np.zeros((1, 2)), np.cumsum(path, axis=0)])
    return (csum[idx + h + 1] - csum[idx - h]) / (2 * h + 1)[:, None]


def polyline_cells(layers: DenseLayers, points: np.ndarray, step_fraction: float = 0.25):
    """Cell indices (M, 2) visited by a polyline: its vertices, and samples at most
    step_fraction * resolution apart. Each segment gets an even number of samples at the
    middles of equal parts, so the midpoint of a diagonal step between two cell centres (the
    corner shared with the two cells beside the step) is never sampled."""
    points = np.asarray(points, dtype=float)
    if len(points) < 2:
        return layers.world_to_index(points)
    seg = np.diff(points, axis=0)
    length = np.linalg.norm(seg, axis=1)
    n = 2 * np.maximum(1, np.ceil(length / (2 * step_fraction * layers.resolution)))
    n = n.astype(np.int64)
    seg_id = np.repeat(np.arange(len(seg)), n)
    starts = np.cumsum(n) - n
    frac = (np.arange(n.sum()) - np.repeat(starts, n) + 0.5) / np.repeat(n, n)
    samples = points[seg_id] + frac[:, None] * seg[seg_id]
    return layers.world_to_index(np.vstack([points, samples]))


def path_is_valid(layers: DenseLayers, points: np.ndarray, codes: np.ndarray) -> bool:
    """True when every sample of the polyline lies on a cell with a non-zero enterable code."""
    ij = polyline_cells(layers, points)
    inside = layers.contains_index(ij)
    if not np.all(inside):
        return False
    return bool(np.all(codes[ij[:, 0], ij[:, 1]] != 0))


def smooth_path(
    layers: DenseLayers, path: np.ndarray, window: int, *, codes: np.ndarray | None = None
) -> tuple[np.ndarray, int]:
    """Smoothed copy of an A* path and the window used (odd, >= 1), 4.3.5.

    codes is the enterable mask of the search (planning.enterable.enterable_codes); by default it is built
    for a search starting at the first point of the path.
    """
    path = np.asarray(path, dtype=float)
    if path.ndim != 2 or path.shape[1] != 2:
        raise ValueError(f"path must be a (K, 2) array of world points, got shape {path.shape}")
    if int(window) < 1:
        raise ValueError(f"smoothing window must be >= 1 cell, got {window}")
    if codes is None:
        codes = enterable_codes(layers.cell_class, layers.world_to_index(path[0]))
    w = int(window) if int(window) % 2 == 1 else int(window) - 1
    while w > 1:
        smoothed = sliding_average(path, w)
        if path_is_valid(layers, smoothed, codes):
            return smoothed, w
        w -= 2
    return path.copy(), 1
