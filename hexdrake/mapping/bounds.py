"""Exploration bounds: a polygon in world metres outside which cells are untraversable and never
frontiers (not in the thesis, whose worlds end at walls; as exploration stacks offer). By default
the terrain's extent: the world's edge is not unknown space."""

import numpy as np


def as_polygon(vertices, name: str = "planning.bounds") -> np.ndarray:
    """(K, 2) float vertices, K >= 3, finite, with a non-zero area; ValueError naming `name`."""
    try:
        P = np.asarray(vertices, dtype=float)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name} must be a list of [x, y] vertices in metres") from e
    if P.ndim != 2 or P.shape[1] != 2 or len(P) < 3:
        raise ValueError(f"{name} must be three or more [x, y] vertices, got shape {P.shape}")
    if not np.all(np.isfinite(P)):
        raise ValueError(f"{name} must be finite, got {P.tolist()}")
    x, y = P[:, 0], P[:, 1]
    if abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))) < 1e-12:
        raise ValueError(f"{name} encloses no area: {P.tolist()}")
    return P


def rectangle(extent) -> np.ndarray:
    """The polygon of an (xmin, ymin, xmax, ymax) extent."""
    x0, y0, x1, y1 = (float(v) for v in extent)
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])


def inside(polygon: np.ndarray, x, y) -> np.ndarray:
    """Boolean mask of the points (x, y) (broadcast) inside the polygon (even-odd rule)."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    x, y = np.broadcast_arrays(x, y)
    out = np.zeros(x.shape, dtype=bool)
    P = np.asarray(polygon, dtype=float)
    for k in range(len(P)):
        (xa, ya), (xb, yb) = P[k], P[(k + 1) % len(P)]
        if ya == yb:
            continue
        crosses = (ya > y) != (yb > y)
        xc = xa + (y - ya) * (xb - xa) / (yb - ya)
        out ^= crosses & (x < xc)
    return out
