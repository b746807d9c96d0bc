"""Procedural textures per surface kind (grass, concrete, wood, painted wall, floor, rock) for the
render meshes, so that the simulated cameras see the corner features that feature-based visual
odometry needs (thesis 2.2 / 5.4: ORB features). Pure numpy/scipy, seeded per kind; written as PNG
by a small writer of our own and cached by (kind, size, version).
"""

import struct
import zlib
from pathlib import Path

import numpy as np
from scipy import ndimage

from hexdrake.terrain.heightfield import Surface

TEXTURE_VERSION = 2  # bump when a texture recipe changes (invalidates caches)


def write_png(path: Path, rgb: np.ndarray) -> None:
    """Writes an (H, W, 3) uint8 image as an 8-bit RGB PNG (no dependency beyond zlib)."""
    img = np.ascontiguousarray(rgb, dtype=np.uint8)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"write_png needs an (H, W, 3) uint8 image, got shape {img.shape}")
    h, w, _ = img.shape
    raw = np.concatenate([np.zeros((h, 1), np.uint8), img.reshape(h, 3 * w)], axis=1)

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data))

    png = b"\x89PNG\r\n\x1a\n"
    png += chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
    png += chunk(b"IDAT", zlib.compress(raw.tobytes(), 6))
    png += chunk(b"IEND", b"")
    Path(path).write_bytes(png)


def toned(rgb: np.ndarray, strength: float, grey=(0.86, 0.85, 0.82)) -> np.ndarray:
    """An (H, W, 3) uint8 image blended `strength` (0..1) of the way toward a light grey: the
    view-only copy of a feature texture, so a map drawn over it stays readable."""
    if not 0.0 <= strength <= 1.0:
        raise ValueError(f"toned: strength must be in [0, 1], got {strength}")
    img = np.asarray(rgb, dtype=float) / 255.0
    out = (1.0 - strength) * img + strength * np.asarray(grey, dtype=float)
    return np.clip(np.round(out * 255.0), 0, 255).astype(np.uint8)


def read_png(path: Path) -> np.ndarray:
    """Reads back a PNG written by write_png (8-bit RGB, filter 0 rows); for tests and tools."""
    data = Path(path).read_bytes()
    pos, idat, w, h = 8, b"", 0, 0
    while pos < len(data):
        (n,) = struct.unpack(">I", data[pos : pos + 4])
        tag, body = data[pos + 4 : pos + 8], data[pos + 8 : pos + 8 + n]
        if tag == b"IHDR":
            w, h = struct.unpack(">II", body[:8])
        elif tag == b"IDAT":
            idat += body
        pos += 12 + n
    raw = np.frombuffer(zlib.decompress(idat), np.uint8).reshape(h, 1 + 3 * w)
    return raw[:, 1:].reshape(h, w, 3).copy()


# ----------------------------------------------------------------------------- building blocks


def _fbm(px: int, rng, base: int = 4, octaves: int = 6, gain: float = 0.55) -> np.ndarray:
    """Fractal value noise in [0, 1]: octaves of upsampled random grids."""
    out = np.zeros((px, px))
    amp, n, total = 1.0, base, 0.0
    for _ in range(octaves):
        g = rng.random((n + 3, n + 3))
        z = ndimage.zoom(g, (px + 2 * px / n) / (n + 3), order=1, prefilter=False)[:px, :px]
        out += amp * z[: out.shape[0], : out.shape[1]]
        total += amp
        amp *= gain
        n = min(2 * n, px)
    out /= total
    lo, hi = np.percentile(out, [1, 99])
    return np.clip((out - lo) / max(hi - lo, 1e-9), 0, 1)


def _disk(r: int) -> np.ndarray:
    y, x = np.mgrid[-r : r + 1, -r : r + 1]
    return x * x + y * y <= r * r + r


def _line(length: int, angle: float) -> np.ndarray:
    k = 2 * length + 1
    fp = np.zeros((k, k), dtype=bool)
    t = np.linspace(-length, length, 4 * k)
    fp[
        np.round(length + t * np.sin(angle)).astype(int),
        np.round(length + t * np.cos(angle)).astype(int),
    ] = True
    return fp


def _splats(px, rng, density, radius, footprint=None) -> np.ndarray:
    """Random blobs: (px, px) float in [0, 1], 0 outside; each blob has its own random value."""
    n = int(density * px * px)
    img = np.zeros((px, px))
    idx = rng.integers(0, px, (n, 2))
    img[idx[:, 0], idx[:, 1]] = rng.uniform(0.2, 1.0, n)
    return ndimage.grey_dilation(
        img, footprint=footprint if footprint is not None else _disk(radius)
    )


def _mix(a, b, t):
    t = np.asarray(t)[..., None]
    return a * (1 - t) + b * t


def _to_u8(rgb) -> np.ndarray:
    return np.clip(np.asarray(rgb) * 255, 0, 255).astype(np.uint8)


# ----------------------------------------------------------------------------- recipes


def _grass(px, rng):
    dark, light, dry = np.array([0.12, 0.28, 0.07]), np.array([0.35, 0.6, 0.18]), [0.55, 0.55, 0.25]
    img = _mix(dark, light, _fbm(px, rng, 4, 7))
    img = _mix(img, np.array(dry), 0.5 * (_fbm(px, rng, 3, 4) > 0.7))
    for angle in np.linspace(0, np.pi, 7)[:-1]:  # blades: short strokes at six angles
        blades = _splats(px, rng, 0.004, 0, footprint=_line(int(rng.integers(3, 7)), angle))
        shade = rng.uniform(0.2, 0.8)
        img = np.where(blades[..., None] > 0, _mix(dark, light * 1.3, blades * shade + 0.2), img)
    soil = _splats(px, rng, 0.0006, 2)
    img = np.where(
        soil[..., None] > 0, _mix(np.array([0.2, 0.14, 0.08]), np.array([0.4, 0.3, 0.2]), soil), img
    )
    flowers = _splats(px, rng, 0.00008, 2)
    return np.where(flowers[..., None] > 0, np.array([0.95, 0.9, 0.4]), img)


def _concrete(px, rng):
    img = _mix(np.array([0.42, 0.42, 0.40]), np.array([0.68, 0.67, 0.64]), _fbm(px, rng, 4, 7))
    stains = ndimage.gaussian_filter(_fbm(px, rng, 3, 4), 3) > 0.72
    img = img * np.where(stains[..., None], 0.78, 1.0)
    for r, dens, col in ((1, 0.01, 0.25), (2, 0.002, 0.85), (3, 0.0006, 0.3), (1, 0.006, 0.9)):
        s = _splats(px, rng, dens, r)
        img = np.where(s[..., None] > 0, _mix(img, np.full(3, col), 0.5 + 0.5 * s), img)
    return img


def _wood(px, rng):
    img = np.zeros((px, px, 3))
    edges = np.cumsum(rng.integers(px // 40, px // 18, px))  # planks along v, widths 25-55 px
    edges = np.concatenate([[0], edges[edges < px], [px]])
    warp = _fbm(px, rng, 4, 5)
    rows = np.arange(px)[:, None]
    cols = np.arange(px)[None, :]
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        base = np.array([0.55, 0.36, 0.18]) * rng.uniform(0.75, 1.2) + rng.uniform(-0.04, 0.04, 3)
        freq = rng.uniform(0.15, 0.4)
        grain = 0.5 + 0.5 * np.sin(freq * (rows[a:b] - a) * 6 + 18 * warp[a:b] + rng.uniform(0, 6))
        img[a:b] = base * (0.72 + 0.35 * grain[..., None] ** 3)
        img[a : a + 2] *= 0.35  # seam between planks
        for c in rng.integers(0, px, 3):  # butt joints and nail heads
            img[a:b, c : c + 2] *= 0.35
            img[a + 3 : a + 6, (c + 6) % px : (c + 6) % px + 3] = 0.12
        n_knots = rng.poisson(2)
        for _ in range(n_knots):
            cy, cx = rng.integers(a, b), rng.integers(0, px)
            ry, rx = rng.uniform(2, 6), rng.uniform(5, 14)
            m = ((rows[a:b] - cy) / ry) ** 2 + ((cols - cx) / rx) ** 2 < 1
            img[a:b][m] *= 0.45
    return img


def _wall(px, rng):
    paint = np.array([0.82, 0.8, 0.72]) + rng.uniform(-0.05, 0.05, 3)
    img = paint * (0.9 + 0.1 * _fbm(px, rng, 6, 6))[..., None]
    # Posters, signs, sockets and scuffs: many random rectangles of random colour and detail.
    for _ in range(int(px * px / 1200)):
        h, w = rng.integers(4, px // 12, 2)
        r, c = rng.integers(0, px - h), rng.integers(0, px - w)
        col = rng.uniform(0.05, 0.95, 3)
        img[r : r + h, c : c + w] = col
        if h > 12 and w > 12 and rng.random() < 0.6:  # "text" lines inside
            for k in range(r + 3, r + h - 3, 5):
                img[k : k + 2, c + 3 : c + 3 + int(rng.integers(3, w - 5))] = 1 - col
    scuffs = _splats(px, rng, 0.001, 1)
    return np.where(scuffs[..., None] > 0, img * 0.4, img)


def _floor(px, rng):
    img = _mix(np.array([0.55, 0.52, 0.46]), np.array([0.7, 0.67, 0.6]), _fbm(px, rng, 5, 6))
    for r, dens in ((1, 0.02), (2, 0.004), (3, 0.0008)):  # terrazzo chips of many colours
        s = _splats(px, rng, dens, r)
        hue = rng.uniform(0, 1, (px, px, 3)) * (s[..., None] > 0)
        chips = ndimage.grey_dilation(hue, footprint=_disk(r)[..., None])
        img = np.where(s[..., None] > 0, 0.15 + 0.8 * chips, img)
    for angle in rng.uniform(0, np.pi, 4):  # scuff marks
        s = _splats(px, rng, 0.0003, 0, footprint=_line(int(rng.integers(5, 15)), angle))
        img = np.where(s[..., None] > 0, img * 0.35, img)
    return img


def _rock(px, rng):
    n = _fbm(px, rng, 4, 7, 0.6)
    img = _mix(np.array([0.22, 0.19, 0.16]), np.array([0.62, 0.55, 0.48]), n)
    ridges = np.abs(_fbm(px, rng, 6, 5) - 0.5) < 0.02  # cracks
    img = np.where(ridges[..., None], img * 0.3, img)
    for r, dens, col in ((1, 0.01, 0.15), (2, 0.003, 0.75), (4, 0.0004, 0.35)):
        s = _splats(px, rng, dens, r)
        img = np.where(s[..., None] > 0, _mix(img, np.full(3, col), 0.3 + 0.7 * s), img)
    return img


_RECIPES = {
    Surface.GRASS: _grass,
    Surface.CONCRETE: _concrete,
    Surface.WOOD: _wood,
    Surface.WALL: _wall,
    Surface.FLOOR: _floor,
    Surface.ROCK: _rock,
}


def make_texture(kind: Surface, px: int = 1024, seed: int = 0) -> np.ndarray:
    """(px, px, 3) uint8 texture of a surface kind; the same (kind, px, seed) gives the same image."""
    if px < 64:
        raise ValueError(f"texture size must be at least 64 px, got {px}")
    rng = np.random.default_rng([int(kind), px, seed, TEXTURE_VERSION])
    return _to_u8(_RECIPES[Surface(kind)](px, rng))


def texture_png(kind: Surface, px: int, folder: Path) -> Path:
    """Path of the cached PNG of a surface kind, generating it on first use."""
    folder = Path(folder)
    path = folder / f"{Surface(kind).name.lower()}_{px}_v{TEXTURE_VERSION}.png"
    if not path.is_file():
        folder.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{np.random.default_rng().integers(1 << 30)}.tmp")
        write_png(tmp, make_texture(kind, px))
        tmp.replace(path)
    return path
