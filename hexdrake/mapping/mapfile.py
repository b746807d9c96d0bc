"""Map files: a versioned .npz archive of the quadtree's tiles, written atomically (temporary file
+ rename) and read without unpickling, with every array checked before use (thesis 4.3.6,
"save the current elevation map to a file").
"""

import dataclasses
import json
import math
import zipfile
import zlib
from collections.abc import Callable
from pathlib import Path

import numpy as np

from hexdrake.atomic import atomic_path
from hexdrake.mapping.params import MapParams, validate_params

MAGIC = "hexdrake-elevation-map"
FILE_VERSION = 1  # of the archive layout below; another version is refused


class MapFileError(ValueError):
    """A map file that cannot be read: truncated, corrupted, foreign or of another version."""


def save_map(m, path) -> None:
    """Writes ElevationMap m (its tiles, parameters, time and waypoints) to path, atomically."""
    path = Path(path)
    tr = m._tree
    n = tr.n_tiles
    arrays = {
        "magic": np.array(MAGIC),
        "version": np.array(FILE_VERSION, dtype=np.int64),
        "params": np.array(json.dumps(dataclasses.asdict(m.params))),
        "time": np.array(m.time, dtype=np.float64),
        "tile_coords": tr.tile_coords[1:n],
        "elevation": tr.elevation[1:n],
        "variance": tr.variance[1:n],
        "cell_class": tr.cell_class[1:n],
        "visited": tr.visited[1:n],
        "waypoints": m._waypoints,
    }
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.savez_compressed(f, **arrays)


# The arrays of a map file (version 1), in the order they are read: the small ones first, so the
# parameters (tile size) and the tile count are known before any tile layer is decompressed.
MEMBERS = ("magic", "version", "params", "time", "tile_coords")
MEMBERS += ("elevation", "variance", "cell_class", "visited", "waypoints")
# Cells a file may declare unless load_map(max_cells=...) says otherwise: 2^26 cells are 670 MB
# of layers in memory (a 600 x 600 m area mapped densely at 7.5 cm); a few hundred bytes of
# compressed zeros cannot make the loader allocate more than that.
MAX_FILE_CELLS = 2**26
INT32_MAX = 2**31 - 1  # tile coordinates are stored as int32 (ElevationMap refuses beyond)
_MAX_TEXT = 1 << 16  # characters of the magic and params strings


def _header(f, path, name: str):
    """(shape, fortran_order, dtype, header length) of the .npy member open as f."""
    fmt = np.lib.format
    version = fmt.read_magic(f)
    if version == (1, 0):
        shape, fortran, dtype = fmt.read_array_header_1_0(f)
    elif version == (2, 0):
        shape, fortran, dtype = fmt.read_array_header_2_0(f)
    else:
        raise MapFileError(f"{path}: invalid map file: {name} is a .npy of version {version}")
    if dtype.hasobject:
        raise MapFileError(
            f"{path}: invalid map file: {name} holds Python objects (dtype {dtype}); map files "
            "are never unpickled (allow_pickle=False)"
        )
    return tuple(int(k) for k in shape), fortran, dtype, f.tell()


def _member(zf: zipfile.ZipFile, path, name: str, check) -> np.ndarray:
    """Reads the member `name`.npy: its header first, then `check(shape, dtype)` (raises
    MapFileError), then the declared size against the header, and only then the data."""
    try:
        info = zf.getinfo(name + ".npy")
    except KeyError:
        raise MapFileError(f"{path}: invalid map file: missing array {name!r}") from None
    with zf.open(info) as f:
        shape, fortran, dtype, offset = _header(f, path, name)
        check(shape, dtype)
        nbytes = math.prod(shape) * dtype.itemsize
        _check(
            info.file_size == offset + nbytes,
            path,
            f"{name} declares {info.file_size} bytes, its header {shape} {dtype} needs "
            f"{offset + nbytes}",
        )
        out = np.empty(shape[::-1] if fortran else shape, dtype=dtype)
        if nbytes:
            got = f.readinto(memoryview(out.reshape(-1).view(np.uint8)))
            _check(got == nbytes, path, f"{name} is truncated")
        f.read(1)  # reaching the end checks the member's CRC
    return out.T if fortran else out


def _expect(path, name: str, ndim: int | None, kinds: str, shape=None, max_itemsize=None):
    def check(sh, dtype):
        if dtype.kind not in kinds or (shape is not None and sh != shape):
            want = f"shape {shape}" if shape is not None else f"{ndim}-D"
            raise MapFileError(
                f"{path}: invalid map file: {name} must be {want} of kind {kinds!r}, got "
                f"{sh} {dtype}"
            )
        if ndim is not None and len(sh) != ndim:
            raise MapFileError(f"{path}: invalid map file: {name} must be {ndim}-D, got {sh}")
        if max_itemsize is not None and dtype.itemsize > max_itemsize:
            raise MapFileError(f"{path}: invalid map file: {name} is too long ({dtype})")

    return check


def _read(path, max_cells: int | None) -> dict[str, np.ndarray]:
    """The named members of a map file, each checked from its header before it is read."""
    try:
        with zipfile.ZipFile(path) as zf:
            return _read_members(zf, path, max_cells)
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
        NotImplementedError,
        zlib.error,
    ) as e:
        raise MapFileError(f"{path}: truncated, corrupted or not a hexdrake map file ({e})") from e


def _read_members(zf, path, max_cells) -> dict[str, np.ndarray]:

    a = {}
    a["magic"] = _member(zf, path, "magic", _expect(path, "magic", 0, "U", max_itemsize=256))
    _check(str(a["magic"]) == MAGIC, path, "not a hexdrake map")
    a["version"] = _member(zf, path, "version", _expect(path, "version", 0, "iu"))
    version = int(a["version"])
    if version != FILE_VERSION:
        raise MapFileError(
            f"{path}: map file version {version}, this hexdrake reads version {FILE_VERSION}"
        )
    a["params"] = _member(
        zf, path, "params", _expect(path, "params", 0, "U", max_itemsize=4 * _MAX_TEXT)
    )
    params = _params(path, a["params"])
    a["time"] = _member(zf, path, "time", _expect(path, "time", 0, "f"))
    T = params.tile_cells
    c = a["tile_coords"] = _member(
        zf, path, "tile_coords", _expect(path, "tile_coords (n, 2)", 2, "i")
    )
    _check(c.shape[1] == 2, path, f"tile_coords (n, 2), got {c.shape}")
    n = c.shape[0]
    if max_cells is not None and n * T * T > max_cells:
        raise MapFileError(
            f"{path}: the map declares {n} tiles of {T} x {T} cells ({n * T * T} cells), more "
            f"than max_cells={max_cells}; pass a larger max_cells (or None) to load it"
        )
    _check(c.size == 0 or int(np.abs(c.astype(np.int64)).max()) <= INT32_MAX, path,
           "tile_coords out of range")  # fmt: skip
    _check(np.unique(c, axis=0).shape[0] == n, path, "duplicate tiles")
    for name, kinds in (("elevation", "f"), ("variance", "f"), ("cell_class", "u")):
        a[name] = _member(zf, path, name, _expect(path, name, 3, kinds, shape=(n, T, T)))
    a["visited"] = _member(zf, path, "visited", _expect(path, "visited", 3, "u", (n, T, T)))
    check_w = _expect(path, "waypoints", 2, "f")

    def check_waypoints(shape, dtype):  # one waypoint per frontier cluster: at most one a cell
        check_w(shape, dtype)
        _check(shape[0] <= n * T * T, path, f"{shape[0]} waypoints for {n * T * T} cells")

    a["waypoints"] = _member(zf, path, "waypoints", check_waypoints)
    a["params_obj"] = params
    return a


def _params(path, text: np.ndarray) -> MapParams:
    try:
        fields = json.loads(str(text))
        names = {f.name for f in dataclasses.fields(MapParams)}
        _check(isinstance(fields, dict) and set(fields) <= names, path, "unknown MapParams")
        params = MapParams(**fields)
        validate_params(params)
    except (json.JSONDecodeError, TypeError, ValueError) as e:
        if isinstance(e, MapFileError):
            raise
        raise MapFileError(f"{path}: invalid map parameters ({e})") from e
    return params


def _check(cond: bool, path, what: str) -> None:
    if not cond:
        raise MapFileError(f"{path}: invalid map file: {what}")


def load_map(path, new_map: Callable[[MapParams], object], max_cells: int | None = MAX_FILE_CELLS):
    """Reads a map written by save_map into `new_map(params)` (an empty ElevationMap: this
    module does not import the map, the map imports it). Only the arrays the format names are
    read, each one's header and declared size checked before it is decompressed; a file
    declaring more than max_cells cells is refused (None: no limit)."""
    a = _read(path, max_cells)
    try:
        return _build(path, a, new_map)
    except MapFileError:
        raise
    except (TypeError, ValueError, IndexError, OverflowError, AttributeError) as e:
        raise MapFileError(f"{path}: invalid map file ({e!r})") from e


def _build(path, a: dict[str, np.ndarray], new_map):
    params = a["params_obj"]
    m = new_map(params)
    c = a["tile_coords"]
    elev, var = a["elevation"], a["variance"]
    known = np.isfinite(elev)
    _check(np.array_equal(known, np.isfinite(var)), path, "elevation and variance disagree")
    _check(bool(np.all(var[known] > 0)), path, "non-positive variance")
    _check(not np.isnan(var).any() and bool(np.all(np.isinf(var[~known]))), path, "bad variance")
    _check(bool(np.all(a["cell_class"] <= 4)), path, "cell_class outside CellClass")
    w = a["waypoints"]
    _check(w.shape[1] == 2 and bool(np.all(np.isfinite(w))), path, "waypoints")
    _check(bool(np.isfinite(a["time"])), path, "time")
    tr = m._tree
    ids = tr.ensure_tiles(c[:, 0], c[:, 1])
    tr.elevation[ids] = elev
    tr.variance[ids] = var
    tr.cell_class[ids] = a["cell_class"]
    tr.visited[ids] = a["visited"]
    m._waypoints = w.astype(float)
    m.time = float(a["time"])
    return m


DENSE_MEMBERS = ("elevation", "variance", "cell_class", "cost", "origin", "resolution")


def load_dense_layers(path, max_cells: int | None = MAX_FILE_CELLS):
    """The DenseLayers arrays an `explore` run writes when its map has no tiles (the dense
    `map.npz`, `map convert --dense`): each member read as load() reads a map file's, its header
    checked before anything is allocated (shape, kind, at most max_cells cells, the declared
    size), never unpickled. Raises MapFileError naming the file and the member."""
    from hexdrake.mapping.layers import DenseLayers

    try:
        with zipfile.ZipFile(path) as zf:
            shape = {}

            def grid(name, kinds):
                def check(sh, dtype):
                    _expect(path, name, 2, kinds, max_itemsize=8)(sh, dtype)
                    too_many = f"{name} declares {sh[0]} x {sh[1]} cells, more than {max_cells}"
                    _check(max_cells is None or math.prod(sh) <= max_cells, path, too_many)
                    _check(shape.setdefault("grid", sh) == sh, path,
                           f"{name} is {sh}, the other layers {shape['grid']}")  # fmt: skip

                return _member(zf, path, name, check)

            a = {"cell_class": grid("cell_class", "iu")}
            a |= {n: grid(n, "fiu") for n in ("elevation", "variance", "cost")}
            origin = _member(zf, path, "origin", _expect(path, "origin", 1, "fi", shape=(2,)))
            res = _member(zf, path, "resolution", _expect(path, "resolution", 0, "fi", shape=()))
    except MapFileError:
        raise
    except FileNotFoundError:
        raise
    except (OSError, ValueError, EOFError, KeyError, MemoryError, zipfile.BadZipFile,
            NotImplementedError, zlib.error) as e:  # fmt: skip
        raise MapFileError(f"{path}: truncated, corrupted or not dense layers ({e})") from e
    from hexdrake.mapping.layers import CellClass

    cls = a["cell_class"]
    _check(cls.size == 0 or (int(cls.min()) >= 0 and int(cls.max()) < len(CellClass)), path,
           f"cell_class holds values outside 0..{len(CellClass) - 1}")  # fmt: skip
    try:
        return DenseLayers(
            a["elevation"].astype(float), a["variance"].astype(float),
            a["cell_class"].astype(np.uint8), a["cost"].astype(float), origin.astype(float),
            float(res),
        )  # fmt: skip
    except ValueError as e:
        raise MapFileError(f"{path}: {e}") from None
