"""The terrain as a piecewise-constant heightfield: one flat square top per sample, joined to its
neighbours by vertical faces (the worlds of thesis 5.4-5.5: lab blocks, corridor, chimney, yard).

Sample [i, j] covers [x0 + i res, x0 + (i+1) res) x [y0 + j res, y0 + (j+1) res) at height
heights[i, j]; `height_at` is exactly the surface that the contact and render meshes carry.
"""

from dataclasses import dataclass, field
from enum import IntEnum
from pathlib import Path

import numpy as np

# The largest heightfield, generated or loaded (25 M samples: 200 MB of float64 heights, e.g.
# 125 x 125 m at 2.5 cm); a file is checked from its .npy header before anything is read.
MAX_SAMPLES = 25_000_000
# Largest |height|: 10 km is beyond any relief on Earth; past it the meshes' float32 vertices and
# the contact solver lose the millimetres the robot walks on (1e30 would render as garbage).
MAX_ABS_HEIGHT = 1.0e4  # m


def check_ceiling(ceiling, heights: np.ndarray, name: str = "ceiling") -> np.ndarray:
    """The roof grid as float64, or a ValueError naming the problem: another lattice than the
    heightfield's (shape), values that are neither NaN (open sky) nor finite, or a roof at or
    below the floor."""
    c = np.asarray(ceiling)
    if c.shape != heights.shape:
        raise ValueError(
            f"{name} has shape {c.shape}, but the heightfield's lattice is {heights.shape}: the "
            "roof must be given on the same samples"
        )
    if not np.issubdtype(c.dtype, np.floating):
        raise ValueError(f"{name} must be float heights in metres (NaN: open sky), got {c.dtype}")
    c = np.ascontiguousarray(c, dtype=np.float64)
    if np.isinf(c).any():
        bad = tuple(int(k) for k in np.argwhere(np.isinf(c))[0])
        raise ValueError(f"{name} sample {bad} is {c[bad]}; use NaN for open sky")
    low = np.isfinite(c) & (c <= heights)
    if low.any():
        bad = tuple(int(k) for k in np.argwhere(low)[0])
        raise ValueError(
            f"{name} sample {bad} is {c[bad]:g} m, at or below the floor there ({heights[bad]:g} "
            f"m); {int(low.sum())} samples are"
        )
    return c


class Surface(IntEnum):
    """Surface kind of a sample: chooses the texture and tells the truth what the ground is."""

    FLOOR = 0  # indoor floor (lab, corridor)
    GRASS = 1
    CONCRETE = 2
    WOOD = 3
    WALL = 4  # painted walls
    ROCK = 5


def surface_from_name(name: str) -> Surface:
    """'grass' | 'GRASS' -> Surface.GRASS; a clear ValueError for anything else."""
    try:
        return Surface[name.strip().upper()]
    except KeyError:
        known = ", ".join(s.name.lower() for s in Surface)
        raise ValueError(f"unknown surface kind {name!r}; expected one of {known}") from None


@dataclass
class Heightfield:
    """Heights [i, j] in m on a regular lattice; see the module docstring for the geometry."""

    heights: np.ndarray  # (I, J) float, m
    resolution: float  # m, side of one sample
    origin: np.ndarray = field(default_factory=lambda: np.zeros(2))  # (2,) world (x, y), m
    surface: np.ndarray | None = None  # (I, J) uint8 Surface values; None -> all FLOOR
    # World (x, y, yaw) of a start pose the generator keeps on free, level ground, or None.
    start_hint: tuple[float, float, float] | None = None
    # Mesh export parameters (hexdrake.terrain.config.MeshParams) from the scenario, or None.
    mesh_params: object | None = None
    # (I, J) roof underside heights in m on the same lattice (NaN: open sky), or None (issue 12:
    # mines have roofs). Checked by check_ceiling.
    ceiling: np.ndarray | None = None

    def __post_init__(self):
        h = np.asarray(self.heights)
        if h.ndim != 2:
            raise ValueError(f"Heightfield.heights must be a 2-D (I, J) array, got shape {h.shape}")
        if not np.issubdtype(h.dtype, np.floating):
            raise ValueError(
                f"Heightfield.heights must be floating-point heights in metres, got dtype {h.dtype}"
            )
        if min(h.shape) < 2:
            raise ValueError(f"Heightfield.heights needs at least 2 x 2 samples, got {h.shape}")
        if not np.all(np.isfinite(h)):
            bad = tuple(int(k) for k in np.argwhere(~np.isfinite(h))[0])
            raise ValueError(
                f"Heightfield.heights must be finite everywhere; sample {bad} is {h[bad]}"
            )
        top = float(np.max(np.abs(h)))
        if top > MAX_ABS_HEIGHT:
            bad = tuple(int(k) for k in np.unravel_index(int(np.argmax(np.abs(h))), h.shape))
            raise ValueError(
                f"Heightfield.heights must lie within +-{MAX_ABS_HEIGHT:g} m; sample {bad} is "
                f"{h[bad]:g} m (heights are in metres: subtract a base level or rescale)"
            )
        self.heights = np.ascontiguousarray(h, dtype=np.float64)
        if not (np.isfinite(self.resolution) and self.resolution > 0):
            raise ValueError(
                f"Heightfield.resolution must be a positive length in m, got {self.resolution}"
            )
        self.resolution = float(self.resolution)
        o = np.asarray(self.origin, dtype=float)
        if o.shape != (2,) or not np.all(np.isfinite(o)):
            raise ValueError(f"Heightfield.origin must be a finite world (x, y), got {self.origin}")
        self.origin = o
        if self.surface is None:
            self.surface = np.full(h.shape, Surface.FLOOR, dtype=np.uint8)
        s = np.asarray(self.surface)
        if s.shape != h.shape:
            raise ValueError(
                f"Heightfield.surface has shape {s.shape}, expected {h.shape} like heights"
            )
        if s.size and (s.min() < 0 or s.max() > max(Surface)):
            raise ValueError(
                f"Heightfield.surface values must be Surface kinds 0..{int(max(Surface))}, "
                f"got range {s.min()}..{s.max()}"
            )
        self.surface = np.ascontiguousarray(s, dtype=np.uint8)
        if self.ceiling is not None:
            self.ceiling = check_ceiling(self.ceiling, self.heights)

    def clearance(self) -> np.ndarray:
        """(I, J) m between the floor and the roof per sample (inf under open sky)."""
        if self.ceiling is None:
            return np.full(self.heights.shape, np.inf)
        return np.where(np.isfinite(self.ceiling), self.ceiling - self.heights, np.inf)

    @classmethod
    def from_npy(
        cls,
        path: str | Path,
        resolution: float,
        origin=(0.0, 0.0),
        surface: Surface | str = Surface.ROCK,
    ) -> "Heightfield":
        """Loads a 2-D float array of heights in m ([i, j] <-> (x, y)) from a .npy file; every
        sample gets the surface kind `surface`. Raises ValueError naming the file and the problem."""
        p = Path(path)
        if not p.is_file():
            raise ValueError(f"heightfield file not found: {p}")
        shape, dtype = _npy_header(p)
        if len(shape) != 2:
            raise ValueError(
                f"{p}: heights must be a 2-D (I, J) array, got {len(shape)}-D shape {shape}"
            )
        if not np.issubdtype(dtype, np.floating):
            raise ValueError(f"{p}: heights must be float (metres), got dtype {dtype}")
        if shape[0] * shape[1] > MAX_SAMPLES:
            raise ValueError(
                f"{p}: {shape[0]} x {shape[1]} heights exceed the {MAX_SAMPLES} samples a "
                "heightfield may hold; resample it to a coarser resolution"
            )
        try:
            h = np.load(p, allow_pickle=False)
        except ValueError as e:
            raise ValueError(
                f"{p}: not a plain .npy array ({e}); expected a 2-D float array of heights in m"
            ) from None
        except OSError as e:
            raise ValueError(f"{p}: cannot be read as .npy ({e})") from None
        if not isinstance(h, np.ndarray):
            raise ValueError(f"{p}: holds {type(h).__name__}, expected one 2-D float array (.npy)")
        if h.ndim != 2:
            raise ValueError(
                f"{p}: heights must be a 2-D (I, J) array, got {h.ndim}-D shape {h.shape}"
            )
        if not np.issubdtype(h.dtype, np.floating):
            raise ValueError(f"{p}: heights must be float (metres), got dtype {h.dtype}")
        n_bad = int(np.count_nonzero(~np.isfinite(h)))
        if n_bad:
            bad = tuple(int(k) for k in np.argwhere(~np.isfinite(h))[0])
            raise ValueError(
                f"{p}: {n_bad} heights are NaN or infinite (first at sample {bad}); "
                "fill holes before loading"
            )
        kind = surface_from_name(surface) if isinstance(surface, str) else Surface(surface)
        try:
            return cls(h, resolution, origin, np.full(h.shape, kind, dtype=np.uint8))
        except ValueError as e:
            raise ValueError(f"{p}: {e}") from None

    @property
    def shape(self) -> tuple[int, int]:
        return self.heights.shape

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of the covered rectangle, m."""
        n_i, n_j = self.heights.shape
        x0, y0 = self.origin
        return (x0, y0, x0 + n_i * self.resolution, y0 + n_j * self.resolution)

    def index_of(self, x, y) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Sample indices (i, j) of world points and a mask of the points inside the extent."""
        i = np.floor((np.asarray(x, dtype=float) - self.origin[0]) / self.resolution).astype(
            np.int64
        )
        j = np.floor((np.asarray(y, dtype=float) - self.origin[1]) / self.resolution).astype(
            np.int64
        )
        n_i, n_j = self.heights.shape
        inside = (i >= 0) & (i < n_i) & (j >= 0) & (j < n_j)
        return np.clip(i, 0, n_i - 1), np.clip(j, 0, n_j - 1), inside

    def height_at(self, x, y, fill: float = np.nan):
        """Terrain height (m) under world points (vectorised; scalars give a float). Points outside
        the extent get `fill`; pass fill=None to clamp them to the nearest edge sample instead."""
        i, j, inside = self.index_of(x, y)
        z = self.heights[i, j]
        if fill is not None:
            z = np.where(inside, z, fill)
        return float(z) if np.ndim(z) == 0 else z

    def surface_at(self, x, y) -> np.ndarray:
        """Surface kind (uint8 Surface values) under world points, clamped to the edge samples."""
        i, j, _ = self.index_of(x, y)
        return self.surface[i, j]

    def sample_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """(I,) x and (J,) y world coordinates of the sample centres."""
        n_i, n_j = self.heights.shape
        return (
            self.origin[0] + (np.arange(n_i) + 0.5) * self.resolution,
            self.origin[1] + (np.arange(n_j) + 0.5) * self.resolution,
        )


def _npy_header(p: Path) -> tuple[tuple[int, ...], np.dtype]:
    """(shape, dtype) declared by a .npy file's header, read without reading the data; a clear
    ValueError naming the file for anything else (an .npz, text, pickled objects, a header that
    promises more data than the file holds)."""
    fmt = np.lib.format
    try:
        with open(p, "rb") as f:
            version = fmt.read_magic(f)
            if version == (1, 0):
                shape, fortran, dtype = fmt.read_array_header_1_0(f)
            elif version == (2, 0):
                shape, fortran, dtype = fmt.read_array_header_2_0(f)
            else:
                raise ValueError(f".npy format version {version} is not read here")
            offset = f.tell()
    except (ValueError, OSError, EOFError) as e:
        raise ValueError(
            f"{p}: not a plain .npy array ({e}); expected a 2-D float array of heights in m"
        ) from None
    if dtype.hasobject:
        raise ValueError(
            f"{p}: not a plain .npy array (it holds Python objects, dtype {dtype}); expected a "
            "2-D float array of heights in m"
        )
    n = 1
    for k in shape:
        n *= int(k)
    need = offset + n * dtype.itemsize
    have = p.stat().st_size
    if len(shape) == 2 and n <= MAX_SAMPLES and have < need:
        raise ValueError(
            f"{p}: truncated: its header declares {shape} {dtype} ({need} bytes), the file has "
            f"{have} bytes"
        )
    return tuple(int(k) for k in shape), dtype
