"""Map files: a versioned .npz archive of the quadtree's tiles, written atomically (temporary file
+ rename) and read without unpickling, with every array checked before use (thesis 4.3.6,
"save the current elevation map to a file").
"""

import dataclasses
import json
import os
import tempfile
import zipfile
import zlib
from pathlib import Path

import numpy as np

from hexdrake.mapping.params import MapParams

MAGIC = "hexdrake-elevation-map"


class MapFileError(ValueError):
    """A map file that cannot be read: truncated, corrupted, foreign or of another version."""


def save_map(m, path) -> None:
    from hexdrake.mapping.elevation_map import ElevationMap

    path = Path(path)
    tr = m._tree
    n = tr.n_tiles
    arrays = {
        "magic": np.array(MAGIC),
        "version": np.array(ElevationMap.FILE_VERSION, dtype=np.int64),
        "params": np.array(json.dumps(dataclasses.asdict(m.params))),
        "time": np.array(m.time, dtype=np.float64),
        "tile_coords": tr.tile_coords[1:n],
        "elevation": tr.elevation[1:n],
        "variance": tr.variance[1:n],
        "cell_class": tr.cell_class[1:n],
        "visited": tr.visited[1:n],
        "waypoints": m._waypoints,
    }
    directory = path.parent if str(path.parent) else Path(".")
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=directory)
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez_compressed(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _read(path) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as z:
            if not isinstance(z, np.lib.npyio.NpzFile):
                raise MapFileError(f"{path}: not a hexdrake map archive (.npz)")
            return {k: z[k] for k in z.files}
    except MapFileError:
        raise
    except FileNotFoundError:
        raise
    except (
        OSError,
        ValueError,
        EOFError,
        KeyError,
        MemoryError,
        zipfile.BadZipFile,
        zlib.error,
    ) as e:
        raise MapFileError(f"{path}: truncated, corrupted or not a hexdrake map file ({e})") from e


def _check(cond: bool, path, what: str) -> None:
    if not cond:
        raise MapFileError(f"{path}: invalid map file: {what}")


def load_map(path):
    a = _read(path)
    try:
        return _build(path, a)
    except MapFileError:
        raise
    except (TypeError, ValueError, IndexError, OverflowError, AttributeError) as e:
        raise MapFileError(f"{path}: invalid map file ({e!r})") from e


def _build(path, a: dict[str, np.ndarray]):
    from hexdrake.mapping.elevation_map import ElevationMap

    need = ("magic", "version", "params", "time", "tile_coords", "elevation", "variance")
    need += ("cell_class", "visited", "waypoints")
    missing = [k for k in need if k not in a]
    _check(not missing, path, f"missing arrays {missing}")
    _check(a["magic"].shape == () and str(a["magic"]) == MAGIC, path, "not a hexdrake map")
    _check(a["version"].shape == () and a["version"].dtype.kind == "i", path, "bad version")
    version = int(a["version"])
    if version != ElevationMap.FILE_VERSION:
        raise MapFileError(
            f"{path}: map file version {version}, this hexdrake reads version "
            f"{ElevationMap.FILE_VERSION}"
        )
    try:
        fields = json.loads(str(a["params"]))
        names = {f.name for f in dataclasses.fields(MapParams)}
        _check(isinstance(fields, dict) and set(fields) <= names, path, "unknown MapParams")
        params = MapParams(**fields)
        m = ElevationMap(params)
    except (json.JSONDecodeError, TypeError, ValueError) as e:
        if isinstance(e, MapFileError):
            raise
        raise MapFileError(f"{path}: invalid map parameters ({e})") from e
    T = params.tile_cells
    c = a["tile_coords"]
    _check(c.ndim == 2 and c.shape[1] == 2 and c.dtype.kind == "i", path, "tile_coords (n, 2)")
    _check(c.size == 0 or int(np.abs(c).max()) < 2**30, path, "tile_coords out of range")
    n = c.shape[0]
    layers = {"elevation": "f", "variance": "f", "cell_class": "u", "visited": "u"}
    for name, kind in layers.items():
        x = a[name]
        _check(x.shape == (n, T, T) and x.dtype.kind == kind, path, f"{name} must be (n, T, T)")
    elev, var = a["elevation"], a["variance"]
    known = np.isfinite(elev)
    _check(np.array_equal(known, np.isfinite(var)), path, "elevation and variance disagree")
    _check(bool(np.all(var[known] > 0)), path, "non-positive variance")
    _check(not np.isnan(var).any() and bool(np.all(np.isinf(var[~known]))), path, "bad variance")
    _check(bool(np.all(a["cell_class"] <= 4)), path, "cell_class outside CellClass")
    _check(len({tuple(r) for r in c.tolist()}) == n, path, "duplicate tiles")
    w = a["waypoints"]
    _check(w.ndim == 2 and w.shape[1] == 2 and bool(np.all(np.isfinite(w))), path, "waypoints")
    _check(a["time"].shape == () and bool(np.isfinite(a["time"])), path, "time")
    tr = m._tree
    ids = tr.ensure_tiles(c[:, 0], c[:, 1])
    tr.elevation[ids] = elev
    tr.variance[ids] = var
    tr.cell_class[ids] = a["cell_class"]
    tr.visited[ids] = a["visited"]
    m._waypoints = w.astype(float)
    m.time = float(a["time"])
    return m
