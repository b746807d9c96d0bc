"""Seeded terrain generators for the worlds of thesis 5.4-5.6: flat floor, the lab trail of
irregular wooden blocks (Fig. 30b), an indoor corridor with obstacles (5.5.1), concrete panels by a
chimney (5.5.2), a grass yard with a wooden structure (5.5.3), a mine tunnel (5.6), and a ramp
of a given slope (what the gait holds and the map's slope filter refuses).

Every generator is pure numpy, returns a `Heightfield`, and depends only on the config (same seed,
same terrain). `make_terrain` dispatches on `config.kind` or loads `config.heightfield`.
"""

import math
from pathlib import Path

import numpy as np
from scipy import ndimage

from hexdrake.terrain.config import TerrainConfig
from hexdrake.terrain.heightfield import MAX_SAMPLES, Heightfield, Surface

KINDS = ("flat", "blocks", "corridor", "chimney", "yard", "tunnel", "ramp", "mine")


def make_terrain(config: TerrainConfig, base_dir: str = "") -> Heightfield:
    """The terrain a scenario describes: `config.heightfield` (a .npy file, relative to
    `base_dir`) if given, else the generator `config.kind` seeded by `config.seed`."""
    if config.heightfield:
        p = Path(config.heightfield)
        if not p.is_absolute():
            p = Path(base_dir or ".") / p
        hf = Heightfield.from_npy(p, config.resolution, config.origin, config.file_surface)
        hf.mesh_params = config.mesh
        return _with_ceiling(hf, config, base_dir)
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
    if shape[0] * shape[1] > MAX_SAMPLES:
        raise ValueError(
            f"terrain.size {config.size} at resolution {config.resolution} gives {shape} samples; "
            "use a coarser resolution"
        )
    rng = np.random.default_rng(config.seed)
    heights, surface, start, *roof = _GENERATORS[kind](config, shape, rng)
    if config.height_quantum > 0:
        heights = np.round(heights / config.height_quantum) * config.height_quantum
    x0, y0 = float(config.origin[0]), float(config.origin[1])
    start_hint = (x0 + float(start[0]), y0 + float(start[1]), float(start[2]))
    hf = Heightfield(
        heights, config.resolution, config.origin, surface.astype(np.uint8), start_hint, config.mesh,
        roof[0] if roof else None,
    )  # fmt: skip
    return _with_ceiling(hf, config, base_dir)


def _with_ceiling(hf: Heightfield, config: TerrainConfig, base_dir: str) -> Heightfield:
    """hf with the roof of `config.ceiling` (a .npy on hf's lattice), if one is given; it
    replaces a generated roof."""
    from hexdrake.terrain.heightfield import check_ceiling

    if not config.ceiling:
        return hf
    p = Path(config.ceiling)
    if not p.is_absolute():
        p = Path(base_dir or ".") / p
    if not p.is_file():
        raise ValueError(f"terrain.ceiling file not found: {p}")
    try:
        c = np.load(p, allow_pickle=False)
    except (ValueError, OSError) as e:
        raise ValueError(f"{p}: not a plain .npy array of roof heights ({e})") from None
    if not isinstance(c, np.ndarray):
        raise ValueError(f"{p}: holds {type(c).__name__}, expected one 2-D float array (.npy)")
    hf.ceiling = check_ceiling(c, hf.heights, f"terrain.ceiling {p}")
    return hf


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


def _centre(cfg, shape):
    return (shape[0] * cfg.resolution / 2, shape[1] * cfg.resolution / 2, 0.0)


def _flat(cfg: TerrainConfig, shape, rng):
    return np.zeros(shape), np.full(shape, Surface.FLOOR, dtype=np.uint8), _centre(cfg, shape)


def _blocks(cfg: TerrainConfig, shape, rng):
    """Irregular wooden blocks of height_min..height_max on a flat floor (thesis Fig. 30b). A new
    block overlapping older ones replaces them where it lies, so tops stay within the range. The
    start hint is the terrain centre, in a flat clearing of radius start_clear."""
    p = cfg.blocks
    if not 0 < p.height_min <= p.height_max:
        raise ValueError(f"terrain.blocks heights need 0 < height_min <= height_max, got {p}")
    res = cfg.resolution
    heights, surface, start = _flat(cfg, shape, rng)
    ext = np.array(shape) * res
    lo = np.full(2, p.margin) + p.size_max / 2
    hi = ext - p.margin - p.size_max / 2
    if np.any(hi <= lo) or p.coverage <= 0:
        return heights, surface, start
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
    keep_flat = ~trail | _disc_mask(shape, res, start, cfg.start_clear)
    heights[keep_flat] = 0.0
    surface[keep_flat] = Surface.FLOOR
    return heights, surface, start


def _disc_mask(shape, res, centre, radius):
    X, Y = _grid(shape, res)
    return (X - centre[0]) ** 2 + (Y - centre[1]) ** 2 <= radius**2


def _corridor(cfg: TerrainConfig, shape, rng):
    """A maze of corridors (random spanning tree of a grid of cells plus a few loops) between
    walls; obstacles stand against the walls, some in pairs that narrow the passage to
    min_passage. The start hint is the centre of maze cell (0, 0), facing +x."""
    p = cfg.corridor
    res = cfg.resolution
    if not 0 < p.width < p.pitch:
        raise ValueError(f"terrain.corridor needs 0 < width < pitch, got {p.width}, {p.pitch}")
    if p.min_passage > p.width:
        raise ValueError(f"terrain.corridor.min_passage {p.min_passage} exceeds width {p.width}")
    if isinstance(p.narrowings, bool) or not isinstance(p.narrowings, int) or p.narrowings < 0:
        raise ValueError(
            f"terrain.corridor.narrowings must be a whole number >= 0, got {p.narrowings!r}"
        )
    ext = np.array(shape) * res
    n = np.maximum(1, np.floor((ext - 2 * cfg.border_wall) / p.pitch).astype(int))
    off = (ext - n * p.pitch) / 2
    heights = np.full(shape, cfg.wall_height)
    surface = np.full(shape, Surface.WALL, dtype=np.uint8)

    def centre(c):
        return off + (np.asarray(c) + 0.5) * p.pitch

    def carve(a, b):  # axis-aligned floor rectangle [a, b] in m
        lo = np.clip(np.floor(np.minimum(a, b) / res + 0.5).astype(int), 0, shape)
        hi = np.clip(np.floor(np.maximum(a, b) / res + 0.5).astype(int), 0, shape)
        heights[lo[0] : hi[0], lo[1] : hi[1]] = 0.0
        surface[lo[0] : hi[0], lo[1] : hi[1]] = Surface.FLOOR

    # Randomised Kruskal over the cell grid, then a few extra edges for loops.
    cells = [(i, j) for i in range(n[0]) for j in range(n[1])]
    edges = [((i, j), (i + 1, j)) for i in range(n[0] - 1) for j in range(n[1])]
    edges += [((i, j), (i, j + 1)) for i in range(n[0]) for j in range(n[1] - 1)]
    order = rng.permutation(len(edges))
    parent = {c: c for c in cells}

    def root(c):
        while parent[c] != c:
            parent[c] = parent[parent[c]]
            c = parent[c]
        return c

    tree, rest = [], []
    for k in order:
        a, b = edges[k]
        ra, rb = root(a), root(b)
        if ra != rb:
            parent[ra] = rb
            tree.append(edges[k])
        else:
            rest.append(edges[k])
    chosen = tree + rest[: int(round(p.loop_fraction * len(rest)))]
    half = p.width / 2
    for c in cells:
        carve(centre(c) - half, centre(c) + half)
    for a, b in chosen:
        carve(centre(a) - half, centre(b) + half)

    # Obstacles: in slots along each corridor piece, clear of the junction squares.
    slot = 0.6
    h_lo, h_hi = p.obstacle_height
    s_lo, s_hi = p.obstacle_size
    budget = p.width - p.min_passage  # m of the corridor width obstacles may take
    start = (*centre((0, 0)), 0.0)
    length = p.pitch - p.width
    n_slots = int(length // slot)
    free_slots = []  # (piece, slot) with no obstacle: where the narrowings may go

    def place(rng, ca, axis, s_idx, sides, depths):
        along0 = ca[axis] + half + (length - n_slots * slot) / 2 + s_idx * slot
        ln = rng.uniform(s_lo, min(s_hi, slot - 0.05))
        a0 = along0 + rng.uniform(0, slot - ln)
        if sides is None:
            sides = [rng.integers(2)] if rng.random() < 0.7 else [0, 1]  # pair = narrowing
        for side in sides:
            depth = (
                rng.uniform(min(s_lo, budget / len(sides)), budget / len(sides))
                if depths is None
                else depths
            )
            other = 1 - axis
            w0 = ca[other] - half if side == 0 else ca[other] + half - depth
            lo, hi = np.zeros(2), np.zeros(2)
            lo[axis], hi[axis] = a0, a0 + ln
            lo[other], hi[other] = w0, w0 + depth
            i_lo = np.clip(np.floor(lo / res + 0.5).astype(int), 0, shape)
            i_hi = np.clip(np.floor(hi / res + 0.5).astype(int), 0, shape)
            win = (slice(i_lo[0], i_hi[0]), slice(i_lo[1], i_hi[1]))
            heights[win] = rng.uniform(h_lo, h_hi)
            surface[win] = Surface.WOOD if rng.random() < 0.6 else Surface.CONCRETE

    for a, b in chosen:
        ca = centre(a)
        axis = 0 if a[0] != b[0] else 1
        if n_slots <= 0 or budget <= 0.05:
            continue
        k = min(n_slots, rng.poisson(p.obstacles_per_m * p.pitch))
        taken = rng.choice(n_slots, size=k, replace=False)
        for s_idx in taken:
            place(rng, ca, axis, s_idx, None, None)
        # a free slot between two taken ones would make a pair next to an obstacle: only
        # slots whose neighbours are free too
        busy = np.zeros(n_slots + 2, bool)
        busy[np.asarray(taken, int) + 1] = True
        free_slots += [(ca, axis, s) for s in range(n_slots) if not busy[s : s + 3].any()]
    if p.narrowings:
        if budget <= 0.05 or len(free_slots) < p.narrowings:
            raise ValueError(
                f"terrain.corridor.narrowings {p.narrowings}: the maze has room for "
                f"{len(free_slots) if budget > 0.05 else 0} (free obstacle slots with free "
                "neighbours)"
            )
        # a stream of their own: the random obstacles above are the seed's, with or without
        rng_n = np.random.default_rng([int(cfg.seed), 0x6E61])
        for k in rng_n.choice(len(free_slots), size=p.narrowings, replace=False):
            ca, axis, s_idx = free_slots[k]
            # each wall's obstacle a whole number of samples deep, so the gap is min_passage
            depth = np.floor(budget / 2 / res + 1e-9) * res
            place(rng_n, ca, axis, s_idx, [0, 1], depth)
    _border_wall(heights, surface, cfg)
    return heights, surface, start


def _chimney(cfg: TerrainConfig, shape, rng):
    """Concrete panels (thesis Fig. 32): per-panel height misalignment, joints, cracks (some with
    an untraversable step across them), whole panels raised or sunk by a step, the chimney, and a
    border wall. The start hint (1 m, 1 m) keeps its panel and neighbours level."""
    p = cfg.chimney
    res = cfg.resolution
    ext = np.array(shape) * res
    X, Y = _grid(shape, res)
    start = (min(1.0, ext[0] / 2), min(1.0, ext[1] / 2), 0.0)
    pi = np.floor(X / p.panel_size).astype(int)
    pj = np.floor(Y / p.panel_size).astype(int)
    npi, npj = pi.max() + 1, pj.max() + 1
    offset = rng.normal(0.0, p.offset_std, (npi, npj))
    step = rng.random((npi, npj)) < p.step_fraction
    step_h = rng.uniform(*p.step_height, (npi, npj)) * rng.choice([-1.0, 1.0], (npi, npj))
    si, sj = int(start[0] // p.panel_size), int(start[1] // p.panel_size)
    step[max(0, si - 1) : si + 2, max(0, sj - 1) : sj + 2] = False
    offset = offset + np.where(step, step_h, 0.0)
    heights = offset[pi, pj]
    surface = np.full(shape, Surface.CONCRETE, dtype=np.uint8)
    # Cracks: wiggly lines through a panel, lowered, with the part on one side shifted.
    near_start = _disc_mask(shape, res, start, cfg.start_clear)
    for a in range(npi):
        for b in range(npj):
            for _ in range(rng.poisson(p.cracks_per_panel)):
                c = (np.array([a, b]) + rng.uniform(0.2, 0.8, 2)) * p.panel_size
                t = rng.uniform(0, np.pi)
                nrm = np.array([-np.sin(t), np.cos(t)])
                panel = (pi == a) & (pj == b)
                along = (X - c[0]) * np.cos(t) + (Y - c[1]) * np.sin(t)
                wiggle = 0.04 * np.sin(along * rng.uniform(3, 8) + rng.uniform(0, 6))
                wiggle += 0.02 * np.sin(along * rng.uniform(10, 20))
                dist = (X - c[0]) * nrm[0] + (Y - c[1]) * nrm[1] - wiggle
                big = rng.random() < p.crack_step_fraction and not (si == a and sj == b)
                shift = rng.uniform(*p.step_height) if big else rng.uniform(-1, 1) * p.crack_shift
                side = panel & (dist > 0) & ~near_start
                heights[side] += shift
                crack = panel & (np.abs(dist) < p.crack_width / 2) & ~near_start
                heights[crack] -= p.crack_depth
    # Joints between panels.
    jx = np.abs(X - np.round(X / p.panel_size) * p.panel_size) < p.joint_width / 2
    jy = np.abs(Y - np.round(Y / p.panel_size) * p.panel_size) < p.joint_width / 2
    joint = jx | jy
    heights[joint] = heights[joint] - p.joint_depth
    heights -= np.median(heights)
    if p.chimney_radius > 0:
        c = ext * np.array([0.68, 0.62])
        m = _disc_mask(shape, res, c, p.chimney_radius)
        heights[m] = p.chimney_height
        surface[m] = Surface.WALL
    _border_wall(heights, surface, cfg)
    return heights, surface, start


def _yard(cfg: TerrainConfig, shape, rng):
    """Uneven grass (smooth random field plus small tufts, rounded to `quantum`), stones, a
    wooden deck with corner posts in the middle, and a border fence (thesis 5.5.3)."""
    p = cfg.yard
    res = cfg.resolution
    ext = np.array(shape) * res
    start = (min(1.0, ext[0] / 2), min(1.0, ext[1] / 2), 0.0)
    heights = p.amplitude * _smooth_noise(shape, res, p.wavelength, rng)
    heights += p.tufts * _smooth_noise(shape, res, p.tuft_size, rng)
    if p.quantum > 0:
        heights = np.round(heights / p.quantum) * p.quantum
    surface = np.full(shape, Surface.GRASS, dtype=np.uint8)
    clear = _disc_mask(shape, res, start, cfg.start_clear)
    n_rocks = rng.poisson(p.rocks_per_m2 * ext[0] * ext[1])
    for _ in range(n_rocks):
        c = rng.uniform(0, ext)
        if np.hypot(*(c - start[:2])) < cfg.start_clear + p.rock_size[1]:
            continue
        quad = _irregular_quad(rng, c, p.rock_size, jitter=0.35)
        g = heights[tuple(np.clip((c / res).astype(int), 0, np.array(shape) - 1))]
        _stamp_polygon(
            heights,
            surface,
            res,
            quad,
            g + rng.uniform(0.3, 0.6) * p.rock_size[1],
            Surface.ROCK,
            "max",
        )
    # The wooden structure: a deck in the middle with four corner posts.
    half = np.minimum(np.array(p.structure_size), ext / 3) / 2
    c = ext / 2
    deck = np.array(
        [c + [-half[0], -half[1]], c + [half[0], -half[1]], c + half, c + [-half[0], half[1]]]
    )
    top = heights[tuple((c / res).astype(int))] + p.structure_height
    _stamp_polygon(heights, surface, res, deck, top, Surface.WOOD)
    for sx in (-1, 1):
        for sy in (-1, 1):
            pc = c + np.array([sx, sy]) * (half - 0.08)
            post = np.array(
                [pc + [-0.06, -0.06], pc + [0.06, -0.06], pc + [0.06, 0.06], pc + [-0.06, 0.06]]
            )
            _stamp_polygon(heights, surface, res, post, top + 0.6, Surface.WOOD)
    heights[clear & (surface == Surface.GRASS)] = np.median(heights[clear])
    _border_wall(heights, surface, cfg)
    return heights, surface, start


def _polyline_distance(X, Y, pts):
    """Distance from every sample to a polyline (K, 2) and the fraction along it (0..K-1)."""
    best = np.full(X.shape, np.inf)
    frac = np.zeros(X.shape)
    for k in range(len(pts) - 1):
        a, b = pts[k], pts[k + 1]
        d = b - a
        t = np.clip(((X - a[0]) * d[0] + (Y - a[1]) * d[1]) / max(d @ d, 1e-12), 0, 1)
        dist = np.hypot(X - a[0] - t * d[0], Y - a[1] - t * d[1])
        closer = dist < best
        best = np.where(closer, dist, best)
        frac = np.where(closer, k + t, frac)
    return best, frac


MIN_TUNNEL_ROOM = 0.5  # m, the least room the tunnel's centre line gets inside its margins


def _tunnel_walk(rng, p0, heading, n_seg, seg, turn_std, lo, hi):
    pts = [np.asarray(p0, dtype=float)]
    for _ in range(n_seg):
        for _try in range(20):
            h = heading + rng.normal(0, turn_std)
            q = pts[-1] + seg * np.array([np.cos(h), np.sin(h)])
            if np.all(q >= lo) and np.all(q <= hi):
                heading = h
                break
            heading += rng.choice([-1, 1]) * np.pi / 4  # turn away from the boundary
        else:
            break
        pts.append(q)
    return np.array(pts)


def _tunnel(cfg: TerrainConfig, shape, rng):
    """A winding mine tunnel (random walk of straight pieces) with side drifts, a rough rock floor
    and rubble, cut through rock walls of wall_height. Start hint: the tunnel mouth, facing in."""
    p = cfg.tunnel
    res = cfg.resolution
    ext = np.array(shape) * res
    X, Y = _grid(shape, res)
    margin = cfg.border_wall + p.width[1] / 2 + 0.05
    lo, hi = np.full(2, margin), ext - margin
    min_side = 2 * margin + MIN_TUNNEL_ROOM
    if np.any(hi - lo < MIN_TUNNEL_ROOM):
        raise ValueError(
            f"terrain.size {cfg.size} is too small for a tunnel of width {p.width} inside a "
            f"{cfg.border_wall} m border wall: each side needs at least {min_side:.2f} m"
        )
    # The centre line stays in [lo, hi]; in a world smaller than one segment, shorter segments.
    seg = min(p.segment, 0.9 * float(np.min(hi - lo)))
    p0 = np.array([lo[0], ext[1] / 2])
    length = max(seg, p.area_fraction * ext[0] * ext[1] / np.mean(p.width))
    main = _tunnel_walk(rng, p0, 0.0, int(length / seg), seg, p.turn_std, lo, hi)
    lines = [main]
    for _ in range(p.drifts if len(main) > 1 else 0):
        k = rng.integers(1, max(2, len(main) - 1))
        d = main[min(k + 1, len(main) - 1)] - main[k - 1]
        h = np.arctan2(d[1], d[0]) + rng.choice([-1, 1]) * np.pi / 2
        n_seg = max(1, int(length / 3 / seg))
        lines.append(_tunnel_walk(rng, main[k], h, n_seg, seg, p.turn_std, lo, hi))
    floor = np.zeros(shape, dtype=bool)
    for pts in lines:
        dist, frac = _polyline_distance(X, Y, pts)
        widths = rng.uniform(*p.width, len(pts))
        w = np.interp(frac, np.arange(len(pts)), widths)
        floor |= dist <= w / 2
    heights = np.full(shape, cfg.wall_height)
    rough = p.roughness * _smooth_noise(shape, res, p.roughness_size, rng)
    if p.quantum > 0:
        rough = np.round(rough / p.quantum) * p.quantum
    heights[floor] = rough[floor]
    surface = np.full(shape, Surface.ROCK, dtype=np.uint8)
    start = (float(p0[0]), float(p0[1]), 0.0)
    floor_idx = np.argwhere(floor)
    n_rub = rng.poisson(p.rubble_per_m2 * len(floor_idx) * res * res)
    for _ in range(n_rub):
        c = (floor_idx[rng.integers(len(floor_idx))] + 0.5) * res
        if np.hypot(*(c - p0)) < cfg.start_clear + p.rubble_size[1]:
            continue
        quad = _irregular_quad(rng, c, p.rubble_size, jitter=0.35)
        _stamp_polygon(
            heights,
            surface,
            res,
            quad,
            rng.uniform(0.3, 0.6) * p.rubble_size[1],
            Surface.ROCK,
            "max",
        )
    _border_wall(heights, surface, cfg)
    surface[:] = Surface.ROCK
    return heights, surface, start


def _ramp(cfg: TerrainConfig, shape, rng):
    """Flat approach, a ramp of slope_deg rising along +x to `height`, then a plateau; the
    start hint is in the middle of the approach, facing the ramp."""
    p = cfg.ramp
    if not (0.0 < p.slope_deg < 90.0 and p.height >= 0.0 and p.approach >= 0.0):
        raise ValueError(
            f"terrain.ramp needs 0 < slope_deg < 90, height >= 0 and approach >= 0, got {p}"
        )
    X, _ = _grid(shape, cfg.resolution)
    heights = np.clip((X - p.approach) * np.tan(np.deg2rad(p.slope_deg)), 0.0, p.height)
    surface = np.full(shape, Surface.CONCRETE, dtype=np.uint8)
    if p.walls:
        _border_wall(heights, surface, cfg)
    start = (p.approach / 2, shape[1] * cfg.resolution / 2, 0.0)
    return heights, surface, start


def _mine(cfg: TerrainConfig, shape, rng):
    """The room-and-pillar mine of MineParams (issue 12): drifts along x at drift_spacing
    (the main one in the middle, with rails), crosscuts along y between neighbours, rubble
    piles, a rough floor rising along x, and a roof 2-3 m above it (the fourth value: the
    ceiling grid, NaN over the rock). Start hint: the main drift's west end, facing east."""
    p = cfg.mine
    lo_deg, hi_deg = (list(p.rubble_slope_deg) + [None, None])[:2]
    if len(p.rubble_slope_deg) != 2 or not 0 < lo_deg <= hi_deg < 90:
        raise ValueError(
            "terrain.mine.rubble_slope_deg must be [low, high] deg with 0 < low <= high < 90, "
            f"got {p.rubble_slope_deg}"
        )
    res = cfg.resolution
    ext = np.array(shape) * res
    X, Y = _grid(shape, res)
    margin = cfg.border_wall + 0.3
    y_main = ext[1] / 2
    half_main = p.main_width / 2
    if ext[1] < 2 * (margin + half_main) or ext[0] < 2 * margin + 4.0:
        raise ValueError(
            f"terrain.size {cfg.size} is too small for a mine with a {p.main_width} m main drift"
        )
    rows = [y_main]  # drift centre lines (y)
    k = 1
    while True:
        added = False
        for y in (y_main - k * p.drift_spacing, y_main + k * p.drift_spacing):
            if margin + p.drift_width[1] / 2 <= y <= ext[1] - margin - p.drift_width[1] / 2:
                rows.append(y)
                added = True
        if not added:
            break
        k += 1
    rows.sort()
    x0, x1 = margin, ext[0] - margin
    floor = np.zeros(shape, dtype=bool)
    for y in rows:  # drifts: walls wandering along x
        w = p.main_width if y == y_main else rng.uniform(*p.drift_width)
        wander = p.wall_jitter * _smooth_noise((shape[0], 1), res, 3.0, rng)[:, 0] / 2
        lo = y - w / 2 + np.clip(wander, -p.wall_jitter, p.wall_jitter)
        hi = y + w / 2 + np.clip(-wander, -p.wall_jitter, p.wall_jitter)
        floor |= (Y >= lo[:, None]) & (Y <= hi[:, None]) & (X >= x0) & (X <= x1)
    for a, b in zip(rows[:-1], rows[1:], strict=True):  # crosscuts between neighbours
        x = x0 + 2.0
        while x < x1 - 2.0:
            xc = x + rng.uniform(-0.2, 0.2) * p.crosscut_spacing
            if rng.uniform() < p.crosscut_probability and x0 + 1.5 < xc < x1 - 1.5:
                w = rng.uniform(*p.crosscut_width)
                floor |= (np.abs(X - xc) <= w / 2) & (Y >= a) & (Y <= b)
            x += p.crosscut_spacing
    if len(rows) == 1:  # no side drift fits: a crosscut stub each side of the main drift
        for xc in (ext[0] / 3, 2 * ext[0] / 3):
            w = rng.uniform(*p.crosscut_width)
            floor |= (np.abs(X - xc) <= w / 2) & (Y >= margin) & (Y <= ext[1] - margin)
    base = p.floor_slope * X + p.roughness * _smooth_noise(shape, res, p.roughness_size, rng)
    if p.quantum > 0:
        base = np.round(base / p.quantum) * p.quantum
    start = (x0 + 1.0, y_main, 0.0)
    s_xy = np.array(start[:2])
    # a level pad at the start (the rails end before it)
    pad = floor & (np.hypot(X - s_xy[0], Y - s_xy[1]) <= cfg.start_clear)
    base = np.where(pad, base[int(s_xy[0] / res), int(s_xy[1] / res)], base)
    heights = np.where(floor, base, 0.0)
    if p.rails:
        for side in (-1, 1):
            yr = y_main + side * p.rail_gauge / 2
            rail = floor & (np.abs(Y - yr) <= 0.035) & (X > s_xy[0] + cfg.start_clear)
            heights[rail] = base[rail] + p.rail_height
    floor_idx = np.argwhere(floor)
    n_rub = rng.poisson(p.rubble_per_m2 * len(floor_idx) * res * res)
    widest = max(p.rubble_height) / math.tan(math.radians(min(p.rubble_slope_deg)))
    for _ in range(n_rub):
        c = (floor_idx[rng.integers(len(floor_idx))] + 0.5) * res
        if np.hypot(*(c - s_xy)) < cfg.start_clear + widest:
            continue
        top = rng.uniform(*p.rubble_height)
        r = top / math.tan(math.radians(rng.uniform(*p.rubble_slope_deg)))
        d = np.hypot(X - c[0], Y - c[1])
        pile = floor & (d <= r)
        # a cone of broken rock at its angle of repose, highest at its centre
        heights[pile] = np.maximum(heights[pile], base[pile] + top * (1 - d[pile] / r))
    roof_h = p.roof[0] + (p.roof[1] - p.roof[0]) * (
        0.5 + 0.5 * np.tanh(_smooth_noise(shape, res, 6.0, rng))
    )
    ceiling = np.where(floor, base + roof_h, np.nan)
    rock_top = float(np.nanmax(ceiling)) + 0.2 if floor.any() else cfg.wall_height
    heights[~floor] = max(cfg.wall_height, rock_top)
    surface = np.full(shape, Surface.ROCK, dtype=np.uint8)
    return heights, surface, start, ceiling


_GENERATORS = {
    "flat": _flat,
    "blocks": _blocks,
    "corridor": _corridor,
    "chimney": _chimney,
    "yard": _yard,
    "tunnel": _tunnel,
    "ramp": _ramp,
    "mine": _mine,
}
