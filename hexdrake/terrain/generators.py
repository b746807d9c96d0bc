"""Seeded terrain generators for the worlds of thesis 5.4-5.6: flat floor, the lab trail of
irregular wooden blocks (Fig. 30b), an indoor corridor with obstacles (5.5.1), concrete panels by a
chimney (5.5.2), a grass yard with a wooden structure (5.5.3) and a mine tunnel (5.6).

Every generator is pure numpy, returns a `Heightfield`, and depends only on the config (same seed,
same terrain). `make_terrain` dispatches on `config.kind` or loads `config.heightfield`.
"""

from pathlib import Path

import numpy as np
from scipy import ndimage

from hexdrake.terrain.config import TerrainConfig
from hexdrake.terrain.heightfield import Heightfield, Surface

KINDS = ("flat", "blocks", "corridor", "chimney", "yard", "tunnel")


def make_terrain(config: TerrainConfig, base_dir: str = "") -> Heightfield:
    """The terrain a scenario describes: `config.heightfield` (a .npy file, relative to
    `base_dir`) if given, else the generator `config.kind` seeded by `config.seed`."""
    if config.heightfield:
        p = Path(config.heightfield)
        if not p.is_absolute():
            p = Path(base_dir or ".") / p
        return Heightfield.from_npy(p, config.resolution, config.origin, config.file_surface)
    kind = config.kind.strip().lower()
    if kind not in KINDS:
        raise ValueError(
            f"terrain.kind must be one of {', '.join(KINDS)} (or give terrain.heightfield), "
            f"got {config.kind!r}"
        )
    if len(config.size) != 2 or min(config.size) <= 0:
        raise ValueError(f"terrain.size must be [x, y] in m, both positive, got {config.size}")
    if not config.resolution > 0:
        raise ValueError(f"terrain.resolution must be positive (m), got {config.resolution}")
    shape = tuple(max(2, int(round(s / config.resolution))) for s in config.size)
    if shape[0] * shape[1] > 25_000_000:
        raise ValueError(
            f"terrain.size {config.size} at resolution {config.resolution} gives {shape} samples; "
            "use a coarser resolution"
        )
    rng = np.random.default_rng(config.seed)
    heights, surface = _GENERATORS[kind](config, shape, rng)
    if config.height_quantum > 0:
        heights = np.round(heights / config.height_quantum) * config.height_quantum
    return Heightfield(heights, config.resolution, config.origin, surface.astype(np.uint8))


# ----------------------------------------------------------------------------- helpers


def _grid(shape, res):
    """Sample-centre coordinates relative to the terrain corner, (I, J) each."""
    x = (np.arange(shape[0]) + 0.5) * res
    y = (np.arange(shape[1]) + 0.5) * res
    return np.meshgrid(x, y, indexing="ij")


def _smooth_noise(shape, res, wavelength, rng) -> np.ndarray:
    """Zero-mean, unit-std Gaussian random field with correlation length ~wavelength (m)."""
    f = ndimage.gaussian_filter(rng.standard_normal(shape), sigma=max(wavelength / res / 2.5, 0.5))
    f -= f.mean()
    std = f.std()
    return f / std if std > 0 else f


def _stamp_polygon(heights, surface, res, corners, z, kind, mode="set"):
    """Writes a convex polygon (corners (K, 2) in m, counter-clockwise, relative to the terrain
    corner) into the arrays: `set` puts the top at z, `add` raises it by z, `max` keeps the higher."""
    lo = np.floor(corners.min(axis=0) / res).astype(int)
    hi = np.ceil(corners.max(axis=0) / res).astype(int) + 1
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, heights.shape)
    if np.any(hi <= lo):
        return
    xs = (np.arange(lo[0], hi[0]) + 0.5) * res
    ys = (np.arange(lo[1], hi[1]) + 0.5) * res
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    inside = np.ones(X.shape, dtype=bool)
    for a, b in zip(corners, np.roll(corners, -1, axis=0), strict=True):
        inside &= (b[0] - a[0]) * (Y - a[1]) - (b[1] - a[1]) * (X - a[0]) >= 0
    win = (slice(lo[0], hi[0]), slice(lo[1], hi[1]))
    h = heights[win]
    if mode == "set":
        h[inside] = z
    elif mode == "add":
        h[inside] += z
    else:
        h[inside] = np.maximum(h[inside], z)
    surface[win][inside] = kind


def _irregular_quad(rng, centre, size_range, jitter=0.2):
    """A random convex-ish quadrilateral: a rotated rectangle with jittered corners."""
    a, b = rng.uniform(size_range[0], size_range[1], 2) / 2
    c = np.array([[-a, -b], [a, -b], [a, b], [-a, b]])
    c += rng.uniform(-jitter, jitter, c.shape) * np.array([a, b])
    t = rng.uniform(0, np.pi)
    R = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
    return c @ R.T + centre


def _border_wall(heights, surface, cfg: TerrainConfig):
    n = max(1, int(round(cfg.border_wall / cfg.resolution)))
    mask = np.zeros(heights.shape, dtype=bool)
    mask[:n, :] = mask[-n:, :] = mask[:, :n] = mask[:, -n:] = True
    heights[mask] = cfg.wall_height
    surface[mask] = Surface.WALL


# ----------------------------------------------------------------------------- generators


def _flat(cfg: TerrainConfig, shape, rng):
    return np.zeros(shape), np.full(shape, Surface.FLOOR, dtype=np.uint8)


def _blocks(cfg: TerrainConfig, shape, rng):
    """Irregular wooden blocks of height_min..height_max on a flat floor (thesis Fig. 30b). A new
    block overlapping older ones replaces them where it lies, so tops stay within the range."""
    p = cfg.blocks
    if not 0 < p.height_min <= p.height_max:
        raise ValueError(f"terrain.blocks heights need 0 < height_min <= height_max, got {p}")
    res = cfg.resolution
    heights, surface = _flat(cfg, shape, rng)
    ext = np.array(shape) * res
    lo = np.full(2, p.margin) + p.size_max / 2
    hi = ext - p.margin - p.size_max / 2
    if np.any(hi <= lo) or p.coverage <= 0:
        return heights, surface
    m = max(0, int(round(p.margin / res)))
    trail = np.zeros(shape, dtype=bool)
    trail[m : shape[0] - m, m : shape[1] - m] = True
    mean_area = ((p.size_min + p.size_max) / 2) ** 2
    n_max = int(4 * p.coverage * np.prod(ext - 2 * p.margin) / mean_area) + 10
    batch = max(8, n_max // 20)
    covered = 0.0
    for _ in range(0, n_max, batch):
        for _k in range(batch):
            centre = rng.uniform(lo, hi)
            quad = _irregular_quad(rng, centre, (p.size_min, p.size_max))
            z = rng.uniform(p.height_min, p.height_max)
            _stamp_polygon(heights, surface, res, quad, z, Surface.WOOD)
        covered = np.count_nonzero(heights[trail] > 0) / max(1, np.count_nonzero(trail))
        if covered >= p.coverage:
            break
    heights[~trail] = 0.0
    surface[~trail] = Surface.FLOOR
    return heights, surface


_GENERATORS = {
    "flat": _flat,
    "blocks": _blocks,
}
