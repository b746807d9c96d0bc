"""Real terrain for the robot: a digital elevation model resampled and scaled to hexapod size.

A DEM's shape is kept (isotropic scaling preserves slopes), only its size changes, so a
kilometre-scale landscape becomes a few metres of rough ground for the 2.5D map (thesis 4.3).
"""

import numpy as np
from scipy import ndimage


def dem_to_heightfield_array(
    elevation: np.ndarray,
    size_m: float,
    resolution: float = 0.025,
    relief_m: float | None = None,
) -> np.ndarray:
    """Resamples a (rows, cols) DEM to a square of side size_m at `resolution` (m per sample),
    heights from 0 up. Heights scale with the horizontal scale (slopes kept) unless relief_m
    (the new max - min) is given."""
    e = np.asarray(elevation, dtype=float)
    if e.ndim != 2 or min(e.shape) < 2 or not np.all(np.isfinite(e)):
        raise ValueError(f"elevation must be a finite 2-D array, got shape {e.shape}")
    n = int(round(size_m / resolution))
    if n < 2:
        raise ValueError(f"size_m / resolution must give at least 2 samples, got {n}")
    side = min(e.shape)
    crop = e[:side, :side]
    z = ndimage.zoom(crop, n / side, order=1)[:n, :n]
    z = z - z.min()
    if relief_m is not None:
        span = z.max()
        z = z * (relief_m / span) if span > 0 else z
    return z
